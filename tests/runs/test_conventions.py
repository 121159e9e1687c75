"""Conventions (MODEL.md's and the authors'), initial tissues from files, regularised tissues,
and relaxation stops that name their cause."""

import shutil
import tomllib
from pathlib import Path

import numpy as np
import pytest
from typer.testing import CliRunner

import vertexflow as vf
from vertexflow.cli import app
from vertexflow.runs.config import CONVENTIONS, FORMAT_VERSION, load_config_file
from vertexflow.errors import ConfigError, UnstableError
from vertexflow.engine.simulation import Simulation

DATA = Path(__file__).parents[1] / "data" / "topospam"
AUTHORS_FILE = DATA / "random100v0.txt"
runner = CliRunner()


# --- the presets ---------------------------------------------------------------------------

def test_model_conventions_are_the_field_defaults():
    cfg = vf.make_config()
    assert cfg.conventions == "model" and CONVENTIONS["model"] == {}
    assert cfg.polarity_transport == "corotate" and cfg.Lambda == 0.1 and cfg.l_T1 == 0.002
    # The one default that departs from MODEL.md's text, by the study of docs/conventions.md.
    assert (cfg.initial_points, cfg.lloyd_steps) == ("lloyd", None)
    # Lloyd steps by the size rule: one below 400 cells (the tissues of earlier versions), two
    # from there on; an explicit value wins.
    assert [vf.make_config(n_cells=n).resolved().lloyd_steps for n in (100, 399, 400, 1600)] == [1, 1, 2, 2]
    assert vf.make_config(n_cells=800, lloyd_steps=1).resolved().lloyd_steps == 1


def test_authors_preset_sets_every_item_and_explicit_values_win():
    cfg = vf.make_config(conventions="authors")
    assert (cfg.Lambda, cfg.polarity_transport, cfg.l_T1, cfg.t1_ratio, cfg.relax) == (0.2, "project", 0.04,
                                                                                        1.25, 50.0)
    cfg = vf.make_config(conventions="authors", Lambda=0.1, polarity_transport="corotate")
    assert (cfg.Lambda, cfg.polarity_transport, cfg.l_T1) == (0.1, "corotate", 0.04)
    # The resolved configuration records every item, so reading it back changes nothing.
    again = vf.make_config(**cfg.resolved().model_dump())
    assert again == cfg.resolved()


@pytest.mark.parametrize("key, value, words", [
    ("conventions", "paper", "conventions"), ("polarity_transport", "rotate", "polarity_transport"),
    ("initial_points", "poisson", "initial_points"), ("lloyd_steps", 0, "lloyd_steps"),
    ("polarity_transport", 1, "polarity_transport: must be a name"),
])
def test_bad_convention_values_name_the_parameter(key, value, words):
    with pytest.raises(ConfigError, match=words):
        vf.make_config(**{key: value})


def test_configs_of_earlier_formats_keep_what_they_ran(tmp_path):
    p = tmp_path / "config.toml"
    p.write_text("format_version = 2\n[config]\nn_cells = 40\n")
    values = load_config_file(p)
    assert values["polarity_transport"] == "corotate" and values["initial_points"] == "voronoi"
    assert FORMAT_VERSION == 3


# --- polarity transport in the engine --------------------------------------------------------

def test_project_and_corotate_part_in_a_driven_step_but_not_in_the_forces():
    t = vf.sphere_tissue(80, seed=2)
    t.traction[:] = 0.05
    kw = dict(kappa=0.01, v=0.01, dt=0.01, l_T1=0.002)
    a = Simulation(t, polarity_transport="corotate", **kw)
    b = Simulation(t, polarity_transport="project", **kw)
    a.advance(1)
    b.advance(1)
    # The first move is the same (same forces); only the polarity update differs.
    np.testing.assert_array_equal(a.tissue.vertices, b.tissue.vertices)
    assert np.abs(a.tissue.polarity - b.tissue.polarity).max() > 0
    for s in (a, b):
        np.testing.assert_allclose(np.linalg.norm(s.tissue.polarity, axis=1), 1.0, rtol=1e-12)
        c = s.tissue.centres()
        assert np.abs((s.tissue.polarity * c).sum(axis=1)).max() < 1e-12 * np.abs(c).max()


def test_state_of_an_earlier_version_resumes_co_rotating():
    t = vf.sphere_tissue(40, seed=1)
    sim = Simulation(t, kappa=0.01, v=0.01, dt=0.01, l_T1=0.002, polarity_transport="project")
    state = sim.get_state()
    old = dict(state, fparams=state["fparams"][:8])  # 0.1.0 had no transport entry
    assert Simulation.from_state(old, t.geometry).polarity_transport == "corotate"
    assert Simulation.from_state(state, t.geometry).polarity_transport == "project"


# --- relaxation stops ----------------------------------------------------------------------

def test_a_cell_that_collapses_in_the_relaxation_is_named_without_traction_advice():
    # Seed 104: a triangle of area 0.036 shrinks under Lambda = 0.2 and turns over at t = 1.5.
    t = vf.sphere_tissue(100, 104, Lambda=0.2)
    sim = Simulation(t, kappa=0.01, v=0.1, dt=0.01, l_T1=0.04, t1_ratio=1.25, record_stride=10 ** 6)
    with pytest.raises(UnstableError) as err:
        sim.advance(500, active=False)
    msg = str(err.value)
    assert "cell 61 (3 sides; area 0.0356 at t = 0)" in msg
    assert "passive relaxation" in msg and "Lambda = 0.2" in msg and "lloyd" in msg
    assert "lower v or kappa" not in msg
    assert "no traction acts" in msg  # says why traction is not the cause
    # Under traction the advice stays the traction advice.
    bad = vf.sphere_tissue(50, seed=1)
    cell = bad.cell_vertices[7, : bad.cell_sides[7]]
    bad.cell_vertices[7, : bad.cell_sides[7]] = cell[::-1]
    with pytest.raises(UnstableError, match="lower v or kappa"):
        Simulation(bad, kappa=0.01, v=0.01, dt=0.01, l_T1=0.002).advance(2)


# --- regularised initial tissues ------------------------------------------------------------

@pytest.mark.parametrize("make, n", [(vf.sphere_tissue, 100), (vf.periodic_tissue, 64)])
def test_lloyd_tissue_keeps_the_invariants_and_the_random_streams(make, n):
    plain = make(n, 5)
    t = make(n, 5, points="lloyd", lloyd_steps=2)
    vf.validate(t)
    assert t.meta["points"] == "lloyd" and t.meta["lloyd_steps"] == 2
    # Flat: the cells tile the box exactly; sphere: chord polygons, a little short of 4 pi R^2
    # and closer to it for rounder cells.
    assert plain.areas().sum() <= t.areas().sum() <= n * (1 + 1e-12)
    assert t.areas().sum() == pytest.approx(n, rel=0.05)
    assert t.areas().min() > plain.areas().min()
    np.testing.assert_allclose(np.linalg.norm(t.polarity, axis=1), 1.0, rtol=1e-12)
    # Different seeds, different tissues: the regularisation keeps the ensemble random.
    assert not np.array_equal(make(n, 6, points="lloyd").cell_sides, t.cell_sides)
    with pytest.raises(ValueError, match="points must be one of"):
        make(n, 5, points="hardcore")


def test_lloyd_tissues_survive_the_authors_relaxation():
    """50 seeds at Lambda = 0.2, l_T1 = 0.04, 50 time units of relaxation: no stop (plain
    Voronoi tissues stop in 4 of seeds 0-99 at N = 100 and 3 of 30 at N = 200 under these
    settings; one Lloyd step in none of 260; docs/conventions.md)."""
    stops = []
    for seed in range(50):
        t = vf.sphere_tissue(100, seed, Lambda=0.2, points="lloyd", lloyd_steps=1)
        sim = Simulation(t, kappa=0.01, v=0.01, dt=0.02, l_T1=0.04, t1_ratio=1.25, record_stride=10 ** 6)
        try:
            sim.advance(2500, active=False)
        except UnstableError as err:
            stops.append((seed, str(err)))
    assert stops == []


def _relax_default_tissue(job):
    """The passive relaxation of a preset run (relax 100, dt 0.02) of the default tissue of
    ``(conventions, n_cells, seed)``; None or the stop message."""
    conventions, n, seed = job
    cfg = vf.make_config(n_cells=n, seed=seed, conventions=conventions, v=2e-4, until=120.0, dt=0.02,
                         relax=100.0).resolved()
    from vertexflow.runs.runner import initial_tissue

    sim = Simulation(initial_tissue(cfg), kappa=cfg.kappa, v=cfg.v, dt=cfg.dt, l_T1=cfg.l_T1,
                     t1_ratio=cfg.t1_ratio, record_stride=10 ** 6)
    try:
        sim.advance(cfg.steps(cfg.relax), active=False)
    except UnstableError as err:
        return f"{conventions} N = {n} seed {seed}: {err}"
    return None


@pytest.mark.slow
def test_every_preset_size_survives_its_relaxation_over_50_seeds():
    """The default initial tissue of every size of every preset (100 to 1600 cells) under both
    conventions, 50 seeds each, relaxed as the presets relax: no stop. With one Lloyd step at
    every size, seed 3 at N = 800 and seed 5 at 1600 stopped under the authors' conventions."""
    from concurrent.futures import ProcessPoolExecutor

    from vertexflow.study.reproduce import PRESETS

    sizes = sorted({n for p in PRESETS.values() for n in p.sizes})
    assert max(sizes) >= 1600
    jobs = [(c, n, seed) for c in ("authors", "model") for n in sizes for seed in range(1, 51)]
    with ProcessPoolExecutor(2) as ex:
        stops = [s for s in ex.map(_relax_default_tissue, jobs, chunksize=5) if s]
    assert stops == []


# --- runs from a tissue file -----------------------------------------------------------------

def test_run_with_the_authors_conventions_from_their_tissue(tmp_path):
    out = tmp_path / "a"
    res = runner.invoke(app, ["run", "--conventions", "authors", "--initial", str(AUTHORS_FILE), "--v", "0.05",
                              "--until", "0.5", "--relax", "1", "--dt", "0.02", "--seed", "7", "-q", "--out", str(out)])
    assert res.exit_code == 0, res.output
    cfg = tomllib.loads((out / "config.toml").read_text())["config"]
    assert cfg["conventions"] == "authors" and cfg["polarity_transport"] == "project"
    assert (cfg["Lambda"], cfg["l_T1"], cfg["t1_ratio"], cfg["relax"]) == (0.2, 0.04, 1.25, 1.0)
    assert cfg["n_cells"] == 100 and cfg["initial_format"] == "topospam"
    assert cfg["initial_sha256"] == vf.formats.tissue_io.file_sha256(AUTHORS_FILE)
    run = vf.open_run(out)
    assert run.config["initial_sha256"] == cfg["initial_sha256"] and run.config["conventions"] == "authors"
    # The run starts from the file's network, rescaled to R = sqrt(N / 4 pi).
    start = vf.read_tissue(AUTHORS_FILE)
    relaxed = run.state(0)
    assert np.array_equal(start.cell_sides, vf.read_tissue(AUTHORS_FILE).cell_sides)
    np.testing.assert_allclose(np.linalg.norm(relaxed.vertices, axis=1), np.sqrt(100 / (4 * np.pi)), rtol=1e-12)
    # Polarities drawn from the seed, as for a random tissue.
    np.testing.assert_allclose(np.linalg.norm(relaxed.polarity, axis=1), 1.0, rtol=1e-12)


def test_a_vtk_tissue_with_polarities_is_run_with_them(tmp_path):
    t = vf.sphere_tissue(60, seed=4, points="lloyd")
    path = vf.write_tissue(t, tmp_path / "t.vtu")
    cfg = vf.make_config(initial_file=str(path), v=0.05, until=0.05, relax=0.0, dt=0.01)
    assert cfg.n_cells == 60 and cfg.initial_format == "vtu"
    vf.run_simulation(cfg, tmp_path / "r")
    np.testing.assert_array_equal(vf.open_run(tmp_path / "r").state(0).polarity, t.polarity)


def test_initial_file_errors_are_one_line_and_nothing_is_written(tmp_path):
    with pytest.raises(ConfigError, match="initial_file: .* does not exist"):
        vf.make_config(initial_file=str(tmp_path / "missing.txt"))
    with pytest.raises(ConfigError, match="n_cells: 50 was given, but initial_file"):
        vf.make_config(initial_file=str(AUTHORS_FILE), n_cells=50)
    with pytest.raises(ConfigError, match="initial_format"):
        vf.make_config(initial_file=str(AUTHORS_FILE), initial_format="obj")
    bad = tmp_path / "bad.txt"
    bad.write_text("3\n3\n0 0 1\n")
    with pytest.raises(ConfigError, match="not a usable tissue"):
        vf.make_config(initial_file=str(bad))
    # A file that changed after the run was configured is refused before anything is written.
    copy = tmp_path / "copy.txt"
    shutil.copy(AUTHORS_FILE, copy)
    cfg = vf.make_config(initial_file=str(copy), v=0.05, until=0.05, relax=0.0, dt=0.01).resolved()
    copy.write_text(copy.read_text().replace("100\n", "100\n\n", 1))
    with pytest.raises(ConfigError, match="has changed since"):
        vf.run_simulation(cfg, tmp_path / "r")
    assert not (tmp_path / "r").exists()
    res = runner.invoke(app, ["run", "--initial", str(tmp_path / "nope.vtu"), "--out", str(tmp_path / "x")])
    assert res.exit_code == 2 and "initial_file" in res.output and "Traceback" not in res.output


def test_version_flag_prints_the_recorded_version():
    res = runner.invoke(app, ["--version"])
    assert res.exit_code == 0 and res.output.strip() == f"vertexflow {vf.__version__}"


def test_a_fold_of_a_cell_drawn_out_into_a_tether_is_reported_as_a_tear():
    t = vf.sphere_tissue(50, seed=1, numbering="voronoi")  # cell 7 as chosen
    sim = Simulation(t, kappa=0.01, v=0.01, dt=0.01, l_T1=0.002)
    msg, cause = sim._inverted_message(7, True)
    assert cause == "crushed" and "lower v or kappa" in msg
    # Stretch cell 7 along one tangent direction, six times: perimeter > 8 sqrt(A0).
    tis = sim.tissue
    vs = tis.cell_vertices[7, : tis.cell_sides[7]]
    x = tis.vertices[vs]
    c = x.mean(axis=0)
    n = c / np.linalg.norm(c)
    e = np.cross(n, [0.0, 0.0, 1.0])
    e /= np.linalg.norm(e)
    y = x - c
    tis.vertices[vs] = tis.geometry.put_back(c + y + 5.0 * (y @ e)[:, None] * e)
    perimeter = tis.perimeters()[7]
    assert perimeter > 8.0
    msg, cause = sim._inverted_message(7, True)
    assert cause == "torn"
    assert "the tissue tore" in msg and f"perimeter {perimeter:.3g} sqrt(A0)" in msg and "Lambda = 0.1" in msg
    assert "not the time step" in msg

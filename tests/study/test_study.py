"""Presets of the study and the report made from a study's runs."""

import base64
import json
import re
from pathlib import Path

import numpy as np
import pandas as pd
import pytest
from typer.testing import CliRunner

import vertexflow as vf
from vertexflow.study import reproduce as st
from vertexflow.study import sweep as sw
from vertexflow.analysis._base import round_to_error
from vertexflow.cli import app

TINY = st.Preset("tiny", (30, 40), ((0.05, 3.0), (0.02, 2.0)), 2,
                 {"relax": 5.0, "dt": 0.02, "snapshot_every_vt": 1.0, "record_every": 0.5, "movie_every_vt": 0.1},
                 "test")


@pytest.mark.parametrize("name", list(st.PRESETS))
@pytest.mark.parametrize("conventions", ["model", "authors"])
def test_presets_are_valid_sweeps(name, conventions):
    s = st.preset_sweep(name, conventions)
    p = st.PRESETS[name]
    cfgs = [r.config for r in s.runs]
    assert {c.conventions for c in cfgs} == {conventions}
    if conventions == "authors":
        assert {c.Lambda for c in cfgs} == {0.2} and {c.polarity_transport for c in cfgs} == {"project"}
    driven = [c for c in cfgs if not c.quasistatic]
    speeds = sorted({c.v for c in driven})
    # The paper's fastest speed under the authors' conventions; below the tearing limit of
    # Lambda = 0.1 (F ~ 2.3 Lambda, reached near v = 5e-3) under MODEL.md's.
    assert speeds[-1] == pytest.approx(1e-2 if conventions == "authors" else 3e-3)
    # Every run is driven until steady long enough, and the cap leaves room for it beyond the
    # start of the steady state (v t = 2 <F>/kappa ~ 30-40; D ~ 25 quasistatic).
    assert all(c.steady_window >= 20 and c.until >= 40 + c.steady_window for c in driven)
    assert all(c.steady_window >= 20 and c.until >= 25 + c.steady_window for c in cfgs if c.quasistatic)
    if p.blocks is None:
        assert len(s.runs) == len(p.sizes) * len(p.speeds_for(conventions)) * p.seeds
        assert all(re.fullmatch(r"N\d+-v[0-9.e-]+-seed\d+", r.name) for r in s.runs)
        return
    # What the paper-type presets must measure (docs/study.md, "The presets"):
    adaptive = [c for c in driven if c.dt_mode == "adaptive"]
    slowest = min(c.v for c in adaptive)
    assert slowest == pytest.approx(2e-4)
    at_slowest = sorted({c.n_cells for c in adaptive if c.v == slowest})
    assert len(at_slowest) >= 4 and at_slowest[-1] >= 8 * at_slowest[0]          # d_f
    per_size = {n: {c.v for c in adaptive if c.n_cells == n} for n in at_slowest}
    assert sum(len(v) >= 6 for v in per_size.values()) >= 2                        # beta, F_c(N)
    qs = {c.n_cells for c in cfgs if c.quasistatic}
    assert len(qs) >= 2 and qs <= {n for n, v in per_size.items() if len(v) >= 6}  # F_qs(N) on the flow curve
    # The fixed-step runs repeat adaptive runs, same seed and all, but for the step.
    keys = {(c.n_cells, c.v, c.seed) for c in adaptive}
    fixed = [c for c in driven if c.dt_mode == "fixed"]
    assert fixed and all((c.n_cells, c.v, c.seed) in keys for c in fixed)
    assert any(c.v == slowest for c in fixed)
    assert all(re.fullmatch(r"N\d+(-v[0-9.e-]+)?-seed\d+-(adaptive|fixed|quasistatic)", r.name) for r in s.runs)
    # One movie run, the slowest and largest.
    movie = [c for c in cfgs if not c.quasistatic and c.snapshot_every * c.v < 1.0]
    assert len(movie) == 1 and (movie[0].v, movie[0].n_cells) == (slowest, max(at_slowest))


def test_unknown_preset_is_refused():
    with pytest.raises(sw.SweepError, match="preset: must be one of"):
        st.preset_sweep("full")
    with pytest.raises(sw.SweepError, match="geometry: a preset runs on one of sphere, periodic, sheared \\(got 'cube'\\)"):
        st.preset_sweep("paper", "model", "cube")


@pytest.mark.parametrize("name", list(st.PRESETS))
def test_a_preset_on_the_flat_box_is_the_spheres_runs_on_the_box(name):
    """The sphere-versus-flat comparison compares geometry only: the same runs, every one on
    the flat bi-periodic box of the same number of cells."""
    sphere = st.preset_sweep(name, "model")
    flat = st.preset_sweep(name, "model", "periodic")
    assert flat.spec["name"] == sphere.spec["name"] + "-flat"
    assert [r.name for r in flat.runs] == [r.name for r in sphere.runs]
    for a, b in zip(sphere.runs, flat.runs):
        assert (a.config.geometry, b.config.geometry) == ("sphere", "periodic")
        assert a.config.model_dump(exclude={"geometry"}) == b.config.model_dump(exclude={"geometry"})


@pytest.mark.parametrize("name", list(st.SHEAR_PRESETS))
def test_a_shear_preset_is_the_traction_presets_twin_in_the_sheared_box(name):
    """The same sizes as the traction preset, shear rates for speeds (and faster ones, up to where
    the flow curve rises), fixed steps, every driven
    run capped beyond its onset plus its window, and athermal quasistatic shear at every size
    (``paper``: four sizes over a factor of 8, for d_f)."""
    shear, traction = st.preset_sweep(name, "model", "sheared"), st.preset_sweep(name, "model")
    assert shear.spec["name"] == traction.spec["name"] + "-shear"
    cfgs = [r.config for r in shear.runs]
    assert {c.geometry for c in cfgs} == {"sheared"} and {c.dt_mode for c in cfgs} == {"fixed"}
    assert {c.n_cells for c in cfgs} == {c.n_cells for c in (r.config for r in traction.runs)}
    driven = [c for c in cfgs if not c.quasistatic]
    aqs = [c for c in cfgs if c.quasistatic]
    speeds = {c.v for c in (r.config for r in traction.runs) if not c.quasistatic}
    rates = {c.shear_rate for c in driven}
    if name == "quick":
        assert len(rates) == len(speeds)
    else:  # the traction's speeds, and the faster rates where the shear stress rises with the rate
        assert rates == speeds | {v for v, _ in st.FAST_SHEAR_RATES}
    assert max(rates) >= 3e-2 and min(rates) == min(speeds)
    # The onset 2 <sigma> / kappa_gamma is near 5-8 (docs/shear.md): room for the window beyond it.
    assert all(c.until >= 10 + c.steady_window for c in cfgs)
    assert {c.n_cells for c in aqs} == {c.n_cells for c in driven if c.shear_rate == min(d.shear_rate for d in driven)}
    assert all(c.delta_gamma <= 1e-3 for c in aqs)
    if name == "paper":
        sizes = sorted({c.n_cells for c in aqs})
        assert len(sizes) >= 4 and sizes[-1] / sizes[0] >= 8
    assert all(re.fullmatch(r"N\d+(-rate[0-9.e-]+)?-seed\d+(-quasistatic)?", r.name) for r in shear.runs)
    movie = [c for c in driven if c.snapshot_every * c.shear_rate < 1.0]
    assert len(movie) == 1


SHEAR_TINY = st.Preset("tiny", (36, 49), ((0.02, 1.5), (0.01, 1.0)), 2,
                       {"relax": 5.0, "dt": 0.02, "record_every": 0.5, "snapshot_every_vt": 0.5,
                        "movie_every_vt": 0.1}, "test",
                       blocks=(st.Block((36, 49), "all", 2),
                               st.Block((36,), "none", 1, {"driver": "quasistatic", "delta_gamma": 2e-3,
                                                           "until": 0.4})))


def test_a_shear_study_is_analysed_by_the_traction_studys_estimators(tmp_path, client):
    """A study in the sheared box goes through the sweep, its digests and the report unchanged:
    its flow points are the shear rates and the mean stress of the steady state."""
    s = st.preset_sweep(SHEAR_TINY, "model", "sheared")
    out = tmp_path / "shear"
    assert sw.run_sweep(s, out, client=client).ok
    summary = st.build_report(out, n_boot=20)
    assert list(summary["groups"]) == ["model"] and summary["groups"]["model"]["runs"] == len(s.runs)
    flow = pd.read_csv(out / st.REPORT_DIR / "model" / "flow_points.csv")
    assert set(flow["v"]) == {0.0, 0.01, 0.02}  # the rates, and the quasistatic limit
    run = vf.open_run(sw.run_dir(out, "N49-rate0.02-seed1"))
    from vertexflow.analysis.report import run_data_from_run

    d = run_data_from_run(run)
    assert d.F is not None and np.array_equal(d.F, run.series["sigma"].values)
    row = flow[(flow["n_cells"] == 49) & (flow["v"] == 0.02)].iloc[0]
    assert 0 < row["F_mean"] < 0.1 and row["n_runs"] == 2
    md = (out / "report.md").read_text()
    assert "tau" in md and "**Uniform shear**" in md and "Not measured: the collapse tension" in md


@pytest.fixture(scope="module")
def study(tmp_path_factory, client):
    """A tiny study, run and reported once: (sweep, directory, summary)."""
    out = tmp_path_factory.mktemp("study") / "study"
    s = st.preset_sweep(TINY, "model")
    assert sw.run_sweep(s, out, client=client).ok
    return s, out, st.build_report(out, n_boot=20)


def test_report_of_a_study_equals_the_analysis_of_its_runs(study):
    from vertexflow.analysis.report import AnalysisOptions, analyze_runs, run_data_from_run

    s, out, summary = study
    md = (out / "report.md").read_text()
    page = (out / "report.html").read_text()
    assert "Conventions: model (8 runs)" in md and "core-hours" in md and vf.__version__ in md
    # The page is self-contained: every figure of the Markdown is embedded as a PNG.
    figures = re.findall(r"!\[[^\]]*\]\(([^)]+)\)", md)
    images = re.findall(r'src="data:image/png;base64,([^"]+)"', page)
    images += re.findall(r'src="data:image/gif;base64,([^"]+)"', page)
    assert figures and len(images) == len(figures)
    pngs = [f for f in figures if f.endswith(".png")]
    assert all(base64.b64decode(x)[:8] == b"\x89PNG\r\n\x1a\n" for x in images[:len(pngs)])
    assert all((out / f).is_file() and (out / f).with_suffix(".pdf").is_file() for f in pngs)
    # The movie: the run with the most snapshots (the one the preset gives them to), as a GIF.
    (movie,) = [f for f in figures if f.endswith(".gif")]
    assert (out / movie).read_bytes()[:6] in (b"GIF89a", b"GIF87a")
    assert summary["movie"]["run"] == "N40-v0.02-seed1" and "## Movie" in md
    # The same numbers as the analysis objects on the same runs.
    runs = [vf.open_run(sw.run_dir(out, r.name)) for r in s.runs]
    rep = analyze_runs([run_data_from_run(r, label=r.path.name) for r in runs],
                       AnalysisOptions(n_boot=20, seed=0))
    assert summary["groups"]["model"]["exponents"] == {r["name"]: [r["value"], r["err"]] for r in rep.exponents_rows}
    folder = out / st.REPORT_DIR / "model"
    for name, table in rep.tables.items():
        pd.testing.assert_frame_equal(pd.read_csv(folder / f"{name}.csv"), table.reset_index(drop=True),
                                      check_dtype=False)
    saved = json.loads((folder / "exponents.json").read_text())
    assert set(saved["exponents"]) == {r["name"] for r in rep.exponents_rows}
    # The collapse tension on steady snapshots of the slowest, largest runs (N = 40, v = 0.02),
    # as the survey gives it on the same runs.
    from vertexflow.drivers.collapse import survey

    ct = summary["groups"]["model"]["collapse_tension"]
    assert ct["snapshots"] >= 1 and ct["measured"] >= 5, ct
    ref = survey([r for r in runs if r.path.name.startswith("N40-v0.02")], per_run=st.COLLAPSE_PER_RUN,
                 max_snapshots=st.COLLAPSE_SNAPSHOTS, n_bonds=st.COLLAPSE_BONDS)
    assert [ct["slope"], ct["slope_err"]] == pytest.approx([ref.slope, ref.slope_err])
    assert "collapse_tension.png" in {Path(f).name for f in figures} and "### Collapse tension" in md
    # `vertexflow report` makes it again without simulating, with the same numbers.
    res = CliRunner().invoke(app, ["report", str(out), "-q"])
    assert res.exit_code == 0, res.output
    assert json.loads((out / st.REPORT_DIR / "summary.json").read_text())["groups"]["model"]["exponents"] == \
        summary["groups"]["model"]["exponents"]


def test_report_refuses_what_is_not_a_study(tmp_path):
    res = CliRunner().invoke(app, ["report", str(tmp_path)])
    assert res.exit_code == 2 and "not a study directory" in res.output
    res = CliRunner().invoke(app, ["report", str(tmp_path / "none")])
    assert res.exit_code == 2 and "does not exist" in res.output
    res = CliRunner().invoke(app, ["reproduce", "--preset", "huge", "--out", str(tmp_path / "s"), "--yes"])
    assert res.exit_code == 2 and "preset: must be one of" in res.output


CHROMIUM_FLAGS = ["--headless", "--no-sandbox", "--disable-gpu", "--disable-quic", "--no-first-run",
                  "--disable-background-networking", "--disable-component-update", "--disable-sync"]


def test_report_page_opens_in_a_real_browser(study, tmp_path):
    import os
    import shutil

    exe = shutil.which("chromium") or shutil.which("chromium-browser")
    if exe is None:
        pytest.skip("no Chromium installed (Debian's chromium package; .ci/run installs it)")
    sync_api = pytest.importorskip("playwright.sync_api", reason="playwright is not installed")
    _, out, _ = study
    errors = []
    shots = Path(os.environ.get("VERTEXFLOW_ARTIFACTS", tmp_path))
    shots.mkdir(parents=True, exist_ok=True)
    with sync_api.sync_playwright() as p:
        browser = p.chromium.launch(executable_path=exe, args=CHROMIUM_FLAGS)
        page = browser.new_page(viewport={"width": 1100, "height": 900})
        page.on("console", lambda m: errors.append(m.text) if m.type == "error" else None)
        page.on("pageerror", lambda e: errors.append(str(e)))
        page.goto((out / "report.html").resolve().as_uri())
        page.wait_for_load_state("load")
        decoded = page.evaluate("Array.from(document.images).map(i => i.complete && i.naturalWidth > 0)")
        title = page.title()
        page.screenshot(path=str(shots / "report.png"), full_page=True)
        browser.close()
    assert decoded and all(decoded), decoded
    assert errors == [] and "report" in title
    assert (shots / "report.png").stat().st_size > 10_000


def test_runs_the_physics_stopped_are_listed_with_their_cause(study, tmp_path):
    import shutil
    import tomllib

    from vertexflow.runs.io import STATUS_FILE, write_toml

    s, out, _ = study
    copy = tmp_path / "study"
    shutil.copytree(out, copy)
    victim = sw.run_dir(copy, s.runs[0].name)
    status = tomllib.loads((victim / STATUS_FILE).read_text())
    status["status"].update(finished=False, state="unstable", cause="torn", time=40.0,
                            reason="UnstableError: cell 3 ... the tissue tore")
    write_toml(victim / STATUS_FILE, status)
    summary = st.build_report(copy, n_boot=20)
    md = (copy / "report.md").read_text()
    v = s.runs[0].config.v
    assert "**1 runs were stopped by the physics**, 1 because the tissue tore" in md
    # Torn 40 time units into its driving: nothing is left 500 before the tear to analyse.
    assert f"| {s.runs[0].name} | torn | {v * 40.0:.1f} | left out |" in md
    assert summary["runs"] == len(s.runs) - 1 and "not finished" not in md
    # Torn later, it is analysed up to 500 time units before the tear (censored, not dropped).
    end = float(vf.open_run(victim).series["time"][-1])
    status["status"]["time"] = end + 500.0 - 10.0
    write_toml(victim / STATUS_FILE, status)
    st.build_report(copy, n_boot=20)
    md = (copy / "report.md").read_text()
    used = float(vf.open_run(victim).series["vt"].values[vf.open_run(victim).series["time"].values <= end - 10.0][-1])
    assert f"| {s.runs[0].name} | torn | {v * (end + 490.0):.1f} | {used:.1f} |" in md
    assert "and 1 torn runs up to their tear" in md


def _reports_written(monkeypatch) -> list:
    """The analyses ``build_report`` writes, kept (their figures drawn) as each is written."""
    from vertexflow.analysis.report import Report

    seen, write = [], Report.write

    def keep(self, *args, **kw):
        seen.append(self)
        return write(self, *args, **kw)

    monkeypatch.setattr(Report, "write", keep)
    return seen


def _title(fig) -> str:
    return " ".join(fig.get_suptitle().split())  # wrapped to the figure's width


def test_the_report_marks_a_torn_run_in_its_figures_and_nowhere_else(study, tmp_path, monkeypatch):
    """A run that tore and enters up to its tear is drawn dashed to a cross, named in the
    legend and counted in the titles; the choices and the numbers are those of a report that
    does not mark it."""
    import shutil
    import tomllib

    from vertexflow.analysis.report import Report
    from vertexflow.runs.io import STATUS_FILE, write_toml

    s, out, _ = study
    copy = tmp_path / "study"
    shutil.copytree(out, copy)
    name = s.runs[0].name  # not one of the collapse survey's runs, whose survey is kept
    victim = sw.run_dir(copy, name)
    end = float(vf.open_run(victim).series["time"][-1])
    status = tomllib.loads((victim / STATUS_FILE).read_text())
    status["status"].update(finished=False, state="unstable", cause="torn", time=end + 500.0 - 10.0,
                            reason="UnstableError: cell 3 ... the tissue tore")
    write_toml(victim / STATUS_FILE, status)
    seen = _reports_written(monkeypatch)
    summary = st.build_report(copy, n_boot=20)
    (rep,) = seen
    (used,) = [r["used_vt"] for r in summary["stopped"] if r["name"] == name]
    ax = rep.figures["loading"].axes[0]
    lines = {ln.get_gid(): ln for ln in ax.get_lines()}
    assert lines[f"run:{name}"].get_linestyle() == "--"
    assert {ln.get_linestyle() for g, ln in lines.items() if (g or "").startswith("run:") and g != f"run:{name}"} == {"-"}
    cross = lines[f"torn:{name}"]
    assert cross.get_marker() == "x" and np.allclose(cross.get_xydata()[0], lines[f"run:{name}"].get_xydata()[-1])
    assert f"torn: analysed up to the cross (v t = {used:.1f})" in [t.get_text() for t in ax.get_legend().get_texts()]
    assert "(1 torn, up to its tear)" in _title(rep.figures["loading"])
    # What was written is what a report that marks nothing writes: the choices and every number.
    folder = copy / st.REPORT_DIR / "model"
    marked = {p.name: p.read_bytes() for p in folder.iterdir() if p.suffix in (".json", ".csv", ".md")}
    assert "censored" not in json.loads(marked["exponents.json"])["choices"]
    monkeypatch.setattr(Report, "mark_torn", lambda self, censored=None: None)
    plain = tmp_path / "plain"
    again = st.build_report(copy, n_boot=20, to=plain)
    assert {p.name: p.read_bytes() for p in (plain / st.REPORT_DIR / "model").iterdir()
            if p.suffix in (".json", ".csv", ".md")} == marked
    assert again["groups"] == summary["groups"]
    assert (plain / "report.md").read_text() == (copy / "report.md").read_text()


def test_the_tissue_figure_says_what_it_shows(study):
    """The report's tissue figure: its run's N and v in the title, the outlined cells named in a
    legend, the loading curve's axes in the model's units."""
    from vertexflow.analysis._base import UNITS

    s, out, _ = study
    _, digests, _ = st.study_digests(out, write=False)
    fig = st._snapshot_figure(digests)
    best = max(digests, key=lambda d: (-d.config["v"], d.config["n_cells"], d.name))
    assert best.name.startswith("N40-v0.02")
    title = _title(fig)
    assert title.startswith(f"N = 40, v = 0.02: the last snapshot of {best.name}"), title
    tissue, curve = [ax for ax in fig.axes if ax.get_label() != "<colorbar>"]
    (key,) = [t.get_text() for t in tissue.get_legend().get_texts()]
    outlined = len(best.snapshot_highlight)
    assert key == "cells of the T1s since the snapshot before" + ("" if outlined else " (none)"), key
    assert curve.get_xlabel() == f"v t ({UNITS['length']})" and curve.get_ylabel() == f"F ({UNITS['force']})"
    import matplotlib.pyplot as plt

    plt.close(fig)


def test_the_collapse_figure_of_the_report_names_its_N_and_v(study, tmp_path, monkeypatch):
    """The collapse-tension figure is titled with the N and v of the runs the survey used (the
    largest N at the slowest v); its slope is rounded to its error."""
    s, out, _ = study
    seen = _reports_written(monkeypatch)
    summary = st.build_report(out, n_boot=20, to=tmp_path / "again")  # the survey kept: not simulated again
    (rep,) = seen
    ax = rep.figures["collapse_tension"].axes[0]
    assert ax.get_title().startswith("N = 40, v = 0.02: "), ax.get_title()
    ct = summary["groups"]["model"]["collapse_tension"]
    (text,) = [t.get_text() for t in ax.get_legend().get_texts()]
    assert text.endswith(f"s = {round_to_error(ct['slope'], ct['slope_err'])}")


def test_a_two_size_study_shows_d_f_as_not_measured(study):
    """N = 30 and 40 at the slowest speed (and a few avalanches each): d_f and the collapse need
    three sizes spanning a factor of 4, so they have no row, the report says why, and no
    relation that needs d_f is evaluated. (tests/analysis/test_report_cli.py has a two-size
    study with avalanches enough.)"""
    _, out, summary = study
    ex = summary["groups"]["model"]["exponents"]
    assert not {"d_f", "tau_collapse", "d_f_collapse"} & set(ex)
    saved = json.loads((out / st.REPORT_DIR / "model" / "exponents.json").read_text())
    why = saved["skipped"]["d_f"]
    assert "N = 30, 40" in why and " at v = 0.02" in why, why
    assert why.endswith("; needs 3 or more spanning a factor of 4")
    assert saved["skipped"]["tau_collapse"] == saved["skipped"]["d_f_collapse"] == why
    md = (out / "report.md").read_text()
    assert f"* d_f, tau_collapse, d_f_collapse: {why}" in md
    assert "| d_f " not in md.split("### Exponents")[1].split("**Not measured**")[0]
    relations = md.split("### Scaling relations")[1].split("###")[0]
    for q in ("tau", "beta", "nu"):
        row = next(ln for ln in relations.splitlines() if ln.startswith(f"| {q} "))
        assert "not evaluated: " in row and "d_f not measured" in row, row
    assert "**How the numbers were chosen.**" in md and "delta_t" in md
    # every shown estimate is rounded to its error, and what is not measured says so
    assert "| `d_f` | not measured |" in st.headline_table(summary)
    for name, (v, e) in ex.items():
        assert f"| {name} " in md and round_to_error(v, e) in md, name


def test_analyze_and_report_agree_with_a_torn_run(study, tmp_path):
    """One answer for one question: 'vertexflow analyze' on a study's runs reads them as the
    report does (a torn run censored before its tear, through its digest), and gives the same
    numbers and the same reasons for what it cannot measure. (The tiny study measures little;
    tests/analysis/test_report_cli.py compares tau on fake runs with avalanches enough.)"""
    import shutil
    import tomllib

    from vertexflow.runs.io import STATUS_FILE, write_toml

    s, out, _ = study
    copy = tmp_path / "study"
    shutil.copytree(out, copy)
    victim = sw.run_dir(copy, s.runs[-1].name)  # a run of the reference group (N = 40, v = 0.02)
    end = float(vf.open_run(victim).series["time"][-1])
    status = tomllib.loads((victim / STATUS_FILE).read_text())
    status["status"].update(finished=False, state="unstable", cause="torn", time=end + 500.0 - 20.0,
                            reason="UnstableError: cell 3 ... the tissue tore")
    write_toml(victim / STATUS_FILE, status)
    summary = st.build_report(copy, n_boot=20)
    md = (copy / "report.md").read_text()
    assert f"1 run tore and enters up to its tear, censored ({s.runs[-1].name} up to v t =" in md
    dirs = [str(sw.run_dir(copy, r.name)) for r in s.runs]  # the study's order
    res = CliRunner().invoke(app, ["analyze", *dirs, "--out", str(tmp_path / "a"), "--n-boot", "20",
                                   "--formats", "png"])
    assert res.exit_code == 0, res.output
    assert f"censored: {s.runs[-1].name} tore at t = " in res.output
    assert "1 run tore and enters up to its tear" in res.output
    analysed = json.loads((tmp_path / "a" / "exponents.json").read_text())
    assert {k: [x["value"], x["err"]] for k, x in analysed["exponents"].items()} == \
        summary["groups"]["model"]["exponents"]
    reported = json.loads((copy / st.REPORT_DIR / "model" / "exponents.json").read_text())
    assert analysed["skipped"] == reported["skipped"]
    assert analysed["choices"]["steady_state"][dirs[-1]] == reported["choices"]["steady_state"][s.runs[-1].name]
    # a run stopped for another cause is left out by both, and analyze says so
    status["status"].update(cause="unstable", reason="UnstableError: a cell folded")
    write_toml(victim / STATUS_FILE, status)
    res = CliRunner().invoke(app, ["analyze", *dirs, "--out", str(tmp_path / "b"), "--n-boot", "20",
                                   "--formats", "png", "-q"])
    assert res.exit_code == 0, res.output
    assert f"left out: {s.runs[-1].name} stopped (unstable: UnstableError: a cell folded)" in res.output
    summary = st.build_report(copy, n_boot=20)
    again = json.loads((tmp_path / "b" / "exponents.json").read_text())
    assert {k: [x["value"], x["err"]] for k, x in again["exponents"].items()} == \
        summary["groups"]["model"]["exponents"]
    assert dirs[-1] not in again["choices"]["steady_state"]


def _survey(n_snapshots: int, slope: float, slope_err: float):
    from vertexflow.drivers.collapse import Survey

    rows = [dict(bond=b, length=0.01 * (b + 1), df=0.02 * (b + 1), status="collapsed", run="N40-v0.02-seed1",
                 snapshot=k, vt=1.0, F=0.02, settle_time=500.0, settle_t1=0) for k in range(n_snapshots) for b in range(6)]
    return Survey(pd.DataFrame(rows), slope, slope_err)


def test_the_collapse_tension_slope_from_one_snapshot_is_not_measured():
    md = "\n".join(st._collapse_markdown(_survey(1, 1.02, 0.0)))
    assert "The slope s of df ~ l^s is not measured: its error comes from resampling whole snapshots, and 1 " \
           "snapshot gives none (it needs 2 or more)." in md
    assert "1.02" not in md
    md = "\n".join(st._collapse_markdown(_survey(3, 1.0234, float("nan"))))
    assert "not measured: its error could not be estimated (error from resampling 3 snapshots)" in md
    md = "\n".join(st._collapse_markdown(_survey(3, 1.0234, 0.0151)))
    assert "**df ~ l^s with s = 1.023 ± 0.015**" in md and "not measured" not in md


def test_the_headline_table_shows_what_is_not_measured():
    summary = {"groups": {"model": {"runs": 24, "exponents": {"tau": [1.4367, 0.031], "d_f": [0.61, 0.93],
                                                               "theta": [0.2627, 0.01822], "F_c(N=100)": [0.1408, 0.0043]}},
                          "authors": {"runs": 24, "exponents": {"tau": [1.61, 0.05], "d_f": [1.2, float("nan")]}}}}
    t = st.headline_table(summary)
    assert "| `tau` | 1.61 ± 0.05 | 1.44 ± 0.03 |" in t  # columns in label order: authors, model
    # a row of a summary written before 0.13 whose error exceeds its value is not a measurement
    assert "| `d_f` | not measured | not measured |" in t
    assert "| `theta` | not measured | 0.263 ± 0.018 |" in t and "| `z_over_df` | not measured | not measured |" in t
    assert "| `F_c(N=100)` | not measured | 0.141 ± 0.004 |" in t


def test_two_studies_side_by_side(study, tmp_path):
    s, out, summary = study
    res = CliRunner().invoke(app, ["compare", str(out), str(out), "--out", str(tmp_path / "c.md")])
    assert res.exit_code == 0, res.output
    md = (tmp_path / "c.md").read_text()
    assert "## model (8 runs) against model (8 runs)" in md
    assert "Steady `<F>` where both have runs" in md and "| 40 | 0.02 |" in md
    # A study without a report: one line, exit code 2.
    (tmp_path / "bare").mkdir()
    res = CliRunner().invoke(app, ["compare", str(out), str(tmp_path / "bare")])
    assert res.exit_code == 2 and "has no report yet" in res.output and "Traceback" not in res.output


def test_a_comparison_gives_each_difference_in_combined_errors(tmp_path):
    def fake(name, label, tau, theta, F):
        d = tmp_path / name / st.REPORT_DIR
        (d / label).mkdir(parents=True)
        (d / "summary.json").write_text(json.dumps(
            {"groups": {label: {"runs": 6, "exponents": {"tau": tau, "theta": theta}}}}))
        pd.DataFrame({"n_cells": [100], "v": [1e-3], "n_runs": [3], "F_mean": [F], "F_err": [0.002]}).to_csv(
            d / label / "flow_points.csv", index=False)
        return tmp_path / name

    a = fake("a", "model", [1.40, 0.03], [0.25, 0.02], 0.150)
    b = fake("b", "authors", [1.44, 0.04], [0.31, 0.02], 0.140)
    md = st.compare_studies(a, b)
    # every number rounded to its error, a difference to the combined error
    assert "| tau | 1.40 ± 0.03 | 1.44 ± 0.04 | +0.04 | 0.8 |" in md  # 0.04 / 0.05
    assert "| theta | 0.250 ± 0.020 | 0.310 ± 0.020 | +0.060 | 2.1 |" in md  # 0.06 / 0.0283
    assert "| 100 | 0.001 | 0.1500 ± 0.0020 | 0.1400 ± 0.0020 | -0.0100 |" in md
    # a quantity one study does not measure (absent, or an error larger than its value) says so
    summary = json.loads((b / st.REPORT_DIR / "summary.json").read_text())
    summary["groups"]["authors"]["exponents"]["d_f"] = [2.107, 3.2]
    (b / st.REPORT_DIR / "summary.json").write_text(json.dumps(summary))
    md = st.compare_studies(a, b)
    assert "| d_f | not measured | not measured | | |" in md and "2.107" not in md and "3.2" not in md


def test_several_studies_in_one_table_and_one_figure(tmp_path):
    """The sphere, the flat box and uniform shear side by side: one column each, each later one's
    difference from the first in combined errors (bold beyond two), and one figure of P(S) and
    the flow curves from the reports' sizes and flow points."""
    rng = np.random.default_rng(1)

    def fake(name, tau, beta, F_c, S_scale, geometry="sphere"):
        d = tmp_path / name / st.REPORT_DIR
        (d / "model").mkdir(parents=True)
        (d / "summary.json").write_text(json.dumps({"sweep": {"base": {"geometry": geometry}}, "groups": {"model": {
            "runs": 6, "exponents": {"tau": tau, "beta": beta, "F_c(N=100)": [F_c, 0.001]}}}}))
        S = S_scale * (1 - rng.random(500)) ** (-1 / (tau[0] - 1))
        pd.DataFrame({"S": S, "n_cells": 100, "v": 2e-4}).to_csv(d / "model" / "sizes.csv", index=False)
        v = np.array([2e-4, 1e-3, 3e-3])
        pd.DataFrame({"n_cells": 100, "v": v, "n_runs": 3, "F_mean": F_c * (1 + (v / 1e-2) ** (1 / beta[0])),
                      "F_err": 0.001}).to_csv(d / "model" / "flow_points.csv", index=False)
        return tmp_path / name

    studies = [fake("sphere", [1.50, 0.03], [1.1, 0.1], 0.12, 1.0),
               fake("flat", [1.52, 0.03], [1.2, 0.1], 0.11, 1.0, "periodic"),
               fake("shear", [1.30, 0.02], [2.0, 0.2], 0.025, 2.0, "sheared")]
    md = st.compare_studies(*studies)
    head = ("| quantity | sphere (model, 6 runs, random traction) | flat (model, 6 runs, random traction) "
            "| shear (model, 6 runs, uniform shear) |")
    assert md.count(head) == 1
    assert "| tau | 1.50 ± 0.03 | 1.52 ± 0.03 | 1.300 ± 0.020 | 0.5 | **5.5** |" in md  # 0.02/0.042, 0.20/0.036
    assert "| shear (model) from sphere (model), in errors |" in md
    assert "# sphere against flat" in md and "# sphere against shear" in md
    # a yield traction and a yield stress are other quantities: no difference between the drivings
    assert "| F_c(N=100) | 0.1200 ± 0.0010 | 0.1100 ± 0.0010 | 0.0250 ± 0.0010 | **7.1** | another quantity |" in md
    pair = md.split("# sphere against shear")[1]
    assert "| F_c(N=100) | 0.1200 ± 0.0010 | 0.0250 ± 0.0010 | another quantity | |" in pair
    assert "driven by random traction, shear by uniform shear" in pair and "Steady `<F>`" not in pair
    assert "Steady `<F>`" in md.split("# sphere against flat")[1].split("# sphere against shear")[0]
    res = CliRunner().invoke(app, ["compare", *map(str, studies), "--figure", str(tmp_path / "cmp.png"),
                                   "--out", str(tmp_path / "cmp.md")])
    assert res.exit_code == 0, res.output
    assert (tmp_path / "cmp.png").stat().st_size > 10_000 and (tmp_path / "cmp.pdf").is_file()
    res = CliRunner().invoke(app, ["compare", str(studies[0])])
    assert res.exit_code == 2 and "two or more study directories" in res.output


#: A reduced quick preset, for CI's slow step: the authors' conventions (Lambda = 0.2 holds
#: together up to v = 1e-2, so the speeds can be fast and the runs short), three speeds at
#: N = 100 for the flow curve, a second size at the two slower ones for the finite-size rows and
#: the speed check at the reference N (and a flow curve with more points than its N + 2
#: parameters), two seeds for the errors. Adaptive steps (docs/convergence.md), which the preset
#: leaves at fixed ones: the machinery, not the step, is what this tests. About 2 minutes on 2
#: cores; it fills what the quick preset fills.
REDUCED_SPEEDS = (1e-2, 6e-3, 3.5e-3)


@pytest.mark.slow
def test_a_reduced_quick_preset_fills_every_figure_and_every_row(tmp_path, client):
    base = {"relax": 20.0, "dt": 0.02, "steady_window": 20.0, "conventions": "authors", "dt_mode": "adaptive"}
    runs = [{"n_cells": n, "v": v, "until": 90.0, "seed": seed, "snapshot_every": (2.0 if (n, seed) == (150, 1) else 10.0) / v}
            for v in REDUCED_SPEEDS for n in ((100,) if v == REDUCED_SPEEDS[0] else (100, 150)) for seed in (1, 2)]
    s = sw.Sweep.from_dict({"name": "reduced-authors", "name_keys": ["n_cells", "v", "seed"], "base": base,
                            "runs": runs}, source="test")
    out = tmp_path / "study"
    assert sw.run_sweep(s, out, client=client).ok
    summary = st.build_report(out, n_boot=50)
    md = (out / "report.md").read_text()
    assert "not finished" not in md
    # Two sizes (a factor of 1.5) cannot fix d_f: it and the collapse are not measured, and so
    # no relation (each needs d_f) is evaluated, and there is no relations figure.
    skipped = json.loads((out / st.REPORT_DIR / "authors" / "exponents.json").read_text())["skipped"]
    why = skipped["d_f"]
    assert "N = 100, 150" in why and why.endswith("needs 3 or more spanning a factor of 4"), why
    assert f"* d_f, tau_collapse, d_f_collapse: {why}" in md
    folder = out / st.REPORT_DIR / "authors"
    for name in st.CAPTIONS:
        if name == "relations":
            continue
        assert (folder / f"{name}.png").is_file() and (folder / f"{name}.pdf").is_file(), name
        assert f"*{st.CAPTIONS[name]}*" in md, name
    assert (out / summary["movie"]["path"]).is_file()
    rows = summary["groups"]["authors"]["exponents"]
    want = {"tau", "z_over_df", "beta"}
    assert want <= set(rows), (want - set(rows), skipped)
    # theta under the authors' l_T1 = 0.04 (less than a decade above the T1 floor) and the
    # flow curve's F_c are measured or not measured with their reason, never silently absent.
    for name in ("theta", "theta_mle", "F_c(N=100)", "F_c(N=150)"):
        assert name in rows or name in skipped or any(name.startswith(k) or k.startswith(name.split("(")[0])
                                                      for k in skipped), (name, skipped)
    assert "theta" not in rows and "less than 1 decade" in skipped["theta"]
    assert not {"d_f", "tau_collapse", "d_f_collapse"} & set(rows)
    bad = {k: rows[k] for k in rows if not (np.isfinite(rows[k][0]) and 0 < rows[k][1] <= abs(rows[k][0]))}
    assert not bad, bad
    assert "### Scaling relations" in md and "tau = 2 - theta/(1+theta) d/d_f" in md
    assert "not evaluated: d_f not measured" in md
    ct = summary["groups"]["authors"]["collapse_tension"]
    assert ct["measured"] >= 5 and np.isfinite(ct["slope"]) and ct["slope"] > 0

"""Run directories: no overwriting, one writer at a time, instability, old configs, --check-every."""

import os

import numpy as np
import pytest
from typer.testing import CliRunner

import vertexflow as vf
from vertexflow.runs import checkpoint
from vertexflow.cli import app
from vertexflow.runs.config import FORMAT_VERSION, read_run_config
from vertexflow.errors import ConfigError, RunLockedError, TopologyError, UnstableError
from vertexflow.runs.io import RunLock
from vertexflow.runs.runner import check_state, resume_run, run_simulation
from vertexflow.engine.simulation import Simulation

cli = CliRunner()
SMALL = dict(n_cells=40, seed=3, v=0.01, until=0.5, relax=2.0, dt=0.02)
FLAGS = ["--cells", "40", "--seed", "3", "--v", "0.01", "--until", "0.5", "--relax", "2", "--dt", "0.02", "-q"]
#: Valid, but drives so hard that a cell is crushed within a few steps.
CRUSH = dict(n_cells=40, seed=1, v=3.0, kappa=10.0, dt=0.1, relax=1.0, until=30.0)


def test_a_partial_run_is_not_overwritten_and_says_how_to_resume(tmp_path):
    out = tmp_path / "x"
    run_simulation(vf.make_config(**SMALL), out, stop_at=20.0)
    res = cli.invoke(app, ["run", "--out", str(out), *FLAGS])
    assert res.exit_code == 2
    assert "partial run" in res.output and f"vertexflow resume {out}" in res.output and "--force" in res.output
    assert vf.open_run(out).status["status"]["state"] == "stopped"


def test_two_writers_are_refused_and_a_stale_lock_is_taken_over(tmp_path):
    out = tmp_path / "x"
    run_simulation(vf.make_config(**SMALL), out, stop_at=20.0)
    with RunLock(out):  # another live writer
        for args in (["resume", str(out), "-q"], ["run", "--out", str(out), "--force", *FLAGS]):
            res = cli.invoke(app, args)
            assert res.exit_code == 2, res.output
            assert "being written by another process" in res.output and f"PID {os.getpid()}" in res.output
        with pytest.raises(RunLockedError):
            resume_run(out)
    assert vf.open_run(out).status["status"]["state"] == "stopped"  # untouched
    # A lock file left by a process that was killed (no flock held): taken over.
    (out / "run.lock").write_text('pid = 999999999\nhost = "elsewhere"\nstarted = "2020-01-01T00:00:00+00:00"\n')
    lock = RunLock(out).acquire()
    assert "stale lock" in lock.stale and "999999999" in lock.stale
    lock.release()
    (out / "run.lock").write_text("pid = 999999999\n")
    resume_run(out)
    assert vf.open_run(out).status["status"]["finished"] and not (out / "run.lock").exists()


def test_an_unstable_run_stops_keeps_its_checkpoint_and_exits_1(tmp_path):
    out = tmp_path / "x"
    args = ["--cells", "40", "--seed", "1", "--v", "3", "--kappa", "10", "--dt", "0.1", "--l-t1", "0.04", "--relax", "1",
            "--until", "30", "-q", "--out", str(out)]
    res = cli.invoke(app, ["run", *args])
    assert res.exit_code == 1
    assert "UnstableError" in res.output and "step" in res.output and "dt = 0.1" in res.output
    st = vf.open_run(out).status["status"]
    assert st["state"] == "unstable" and "inverted" in st["reason"] and not st["finished"]
    ck = checkpoint.load(out)
    assert ck is not None and ck.time <= st["time"]
    assert vf.open_run(out).series.sizes["time"] >= 1  # output up to the failure is kept
    # Deterministic: resuming stops at the same step with the same reason.
    with pytest.raises(UnstableError) as again:
        resume_run(out)
    assert f"at step {st['steps']}" in str(again.value)


def test_check_every_runs_the_validator(tmp_path):
    out = tmp_path / "x"
    res = cli.invoke(app, ["run", "--out", str(out), *FLAGS, "--check-every", "50"])
    assert res.exit_code == 0, res.output
    for bad in ("0", "-3"):
        res = cli.invoke(app, ["run", "--out", str(tmp_path / "y"), *FLAGS, "--check-every", bad])
        assert res.exit_code == 2 and "check_every" in res.output and not (tmp_path / "y").exists()


def _sim():
    return Simulation(vf.sphere_tissue(40, 2), kappa=0.01, v=0.01, dt=0.02, l_T1=0.002)


def test_check_state_names_the_broken_vertex_cell_or_table():
    sim = _sim()
    check_state(sim)
    sim.tissue.vertices[5] *= 1.01
    with pytest.raises(UnstableError, match=r"vertex 5 left the sphere .* at step 0"):
        check_state(sim)
    sim = _sim()
    sim.tissue.traction[7] = np.nan
    with pytest.raises(UnstableError, match="non-finite traction of cell 7"):
        check_state(sim)
    sim = _sim()
    t = sim.tissue
    c = 4
    cyc = t.cell_vertices[c, : t.cell_sides[c]]
    # Swap two vertices of a cell in its cycle: a bow tie (sides cross) or an inversion.
    a, b = t.vertices[cyc[1]].copy(), t.vertices[cyc[2]].copy()
    t.vertices[cyc[1]], t.vertices[cyc[2]] = b, a
    with pytest.raises(UnstableError, match=r"cell \d+ (self-intersects|inverted)"):
        check_state(sim)
    sim = _sim()
    sim.tissue.vertex_cells[3] = sim.tissue.vertex_cells[4]
    with pytest.raises(TopologyError, match="at step 0"):
        check_state(sim)


def test_self_intersection_is_found_on_a_bow_tie():
    from vertexflow.runs.runner import _self_intersecting

    sim = _sim()
    t = sim.tissue
    assert len(_self_intersecting(t)) == 0
    c = int(np.argmax(t.cell_sides))
    cyc = t.cell_vertices[c, : t.cell_sides[c]]
    centre = t.vertices[cyc].mean(axis=0)
    # Pull one vertex across the cell, past the opposite side: two sides cross.
    k = len(cyc) // 2
    t.vertices[cyc[0]] = t.geometry.put_back(centre + 2.5 * (t.vertices[cyc[k]] - centre))
    assert c in _self_intersecting(t)


def test_config_of_an_older_version_loads_or_says_why(tmp_path):
    out = tmp_path / "x"
    run_simulation(vf.make_config(**SMALL), out, stop_at=20.0)
    text = (out / "config.toml").read_text()
    assert text.startswith(f"format_version = {FORMAT_VERSION}")
    # Format 1: the same layout without format_version. It loads and resumes.
    (out / "config.toml").write_text(text.split("\n", 1)[1])
    assert read_run_config(out / "config.toml").n_cells == 40
    assert vf.open_run(out).config["n_cells"] == 40
    # A newer format, and one no version wrote, are refused with the reason.
    (out / "config.toml").write_text("format_version = 99\n" + text.split("\n", 1)[1])
    with pytest.raises(ConfigError, match="format_version 99, written by a newer vertexflow"):
        read_run_config(out / "config.toml")
    res = cli.invoke(app, ["resume", str(out), "-q"])
    assert res.exit_code == 2 and "newer vertexflow" in res.output
    (out / "config.toml").write_text("format_version = 0\n" + text.split("\n", 1)[1])
    with pytest.raises(ConfigError, match="which no vertexflow wrote"):
        read_run_config(out / "config.toml")
    # A format-1 file whose parameters this version no longer accepts says which.
    (out / "config.toml").write_text(text.split("\n", 1)[1].replace("n_cells = 40", "n_cells = 40\nspeed = 3"))
    with pytest.raises(ConfigError, match="cannot be used by this vertexflow: unknown parameter 'speed'"):
        read_run_config(out / "config.toml")
    (out / "config.toml").write_text(text.split("\n", 1)[1])
    resume_run(out)
    assert vf.open_run(out).status["status"]["finished"]


def test_a_changed_config_is_not_resumed(tmp_path):
    out = tmp_path / "x"
    run_simulation(vf.make_config(**SMALL), out, stop_at=20.0)
    f = out / "config.toml"
    f.write_text(f.read_text().replace("until = 0.5", "until = 0.7"))
    res = cli.invoke(app, ["resume", str(out), "-q"])
    assert res.exit_code == 1 and "no longer matches the checkpoint (until: 0.5 -> 0.7)" in res.output


def test_resume_flags_are_checked(tmp_path):
    res = cli.invoke(app, ["run", "--resume", str(tmp_path / "x"), "--cells", "50"])
    assert res.exit_code == 2 and "drop --cells" in res.output
    res = cli.invoke(app, ["resume", str(tmp_path / "nothing")])
    assert res.exit_code == 2 and "does not exist" in res.output
    (tmp_path / "empty").mkdir()
    res = cli.invoke(app, ["resume", str(tmp_path / "empty")])
    assert res.exit_code == 1 and "not a run directory" in res.output
    res = cli.invoke(app, ["run", *FLAGS])
    assert res.exit_code == 2 and "--out" in res.output


def test_stricter_types_and_the_spring_bound():
    for bad, words in ((dict(n_cells=True), "must be an integer"), (dict(kappa="0.1"), "must be a number"),
                       (dict(v=float("nan")), "finite"), (dict(kappa=100.0, dt=0.1, l_T1=0.04), "kappa = 100"),
                       (dict(record_every=5000.0), "no sample"), (dict(until=1e-6), "shorter than one step")):
        with pytest.raises(ConfigError, match=words):
            vf.make_config(**bad)
    assert vf.make_config(kappa=100.0, dt=0.03, l_T1=0.04).dt == 0.03


@pytest.mark.parametrize("complete", [0, 1])
def test_a_snapshot_append_cut_by_a_kill_is_dropped_on_reading(tmp_path, complete):
    # kill -9 while a snapshot is appended leaves its arrays with different lengths (measured in
    # the kill -9 test: cell_sides one row ahead of the others). The rows that status.toml
    # records as complete are read; a group with none complete (the first append cut) is empty.
    import tomli_w
    import tomllib
    import zarr

    out = tmp_path / "x"
    run_simulation(vf.make_config(**SMALL, snapshot_every=0.5), out)
    before = vf.open_run(out)
    assert before.n_snapshots >= 2
    first = before.state(0)
    arr = zarr.open_group(str(out / "run.zarr"), mode="r+", path="snapshots")["cell_sides"]
    arr.resize((arr.shape[0] + 1,) + arr.shape[1:])  # one array a row ahead: a cut append
    status = tomllib.loads((out / "status.toml").read_text())
    status["status"]["rows"]["snapshots"] = complete
    (out / "status.toml").write_text(tomli_w.dumps(status))
    run = vf.open_run(out)
    assert run.n_snapshots == complete
    if complete:
        np.testing.assert_array_equal(run.state(0).cell_sides, first.cell_sides)
        np.testing.assert_array_equal(run.state(0).vertices, first.vertices)
        vf.validate(run.state(0))


def test_the_last_good_checkpoint_is_said_in_words():
    from vertexflow.runs.runner import _checkpoint_words

    assert _checkpoint_words(-50.0, 50.0) == "last good checkpoint: the start of the passive relaxation"
    assert "in the passive relaxation (20 time units before the driving)" in _checkpoint_words(-20.0, 50.0)
    assert _checkpoint_words(120.0, 50.0) == "last good checkpoint at t = 120 into the driving"

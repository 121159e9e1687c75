"""Checkpoints and resume: equivalence with the uninterrupted run, kill -9, SIGINT, corruption."""

import os
import signal
import subprocess
import sys
import time

import numpy as np
import pandas as pd
import pytest

import vertexflow as vf
from vertexflow.runs import checkpoint
from vertexflow.errors import RunStoreError
from vertexflow.runs.runner import resume_run, run_simulation
from vertexflow.engine.simulation import Simulation

#: A tiny protocol: 100 relaxation steps, 5000 driving steps, snapshots on the way.
SMALL = dict(n_cells=40, seed=5, dt=0.02, relax=2.0, v=0.01, until=1.0, record_every=0.04,
             snapshot_every=30.0)
#: The same, long enough (about 3 s) for kills to land in the middle of it.
LONG = dict(SMALL, until=10.0, snapshot_every=100.0)


def cli(*args, **kw):
    """``vertexflow ARGS`` as a new Python process."""
    return subprocess.Popen([sys.executable, "-c", "from vertexflow.cli import main; main()", *args],
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, **kw)


def flags(cfg: dict) -> list[str]:
    names = {"n_cells": "--cells", "seed": "--seed", "dt": "--dt", "relax": "--relax", "v": "--v",
             "until": "--until", "record_every": "--record-every", "snapshot_every": "--snapshot-every"}
    return [x for k, val in cfg.items() for x in (names[k], str(val))] + ["-q"]


def assert_same_run(a, b):
    """Same series, events, bond lengths and snapshots, bit for bit.

    W alone is compared to 1e-13: its last bit can differ between Python processes with
    different import histories (the engine's energy sum, not the state: F, positions and
    events stay bit-identical).
    """
    for group in ("series", "relax"):
        x, y = getattr(a, group), getattr(b, group)
        np.testing.assert_array_equal(x["time"].values, y["time"].values)
        for k in x.data_vars:
            if k == "W":
                np.testing.assert_allclose(x[k].values, y[k].values, rtol=1e-13, atol=0)
            else:
                np.testing.assert_array_equal(x[k].values, y[k].values, err_msg=f"{group}.{k}")
    pd.testing.assert_frame_equal(a.events, b.events)
    np.testing.assert_array_equal(a.bond_lengths.values, b.bond_lengths.values)
    assert a.n_snapshots == b.n_snapshots
    np.testing.assert_array_equal(a.snapshot_times, b.snapshot_times)
    for i in range(a.n_snapshots):
        sa, sb = a.state(i), b.state(i)
        for k in ("vertices", "cell_vertices", "bonds", "vertex_cells", "polarity", "traction"):
            np.testing.assert_array_equal(getattr(sa, k), getattr(sb, k), err_msg=f"snapshot {i} {k}")


@pytest.fixture(scope="module")
def reference(tmp_path_factory):
    """The uninterrupted SMALL and LONG runs."""
    d = tmp_path_factory.mktemp("ref")
    run_simulation(vf.make_config(**SMALL), d / "small")
    run_simulation(vf.make_config(**LONG), d / "long")
    return {"small": vf.open_run(d / "small"), "long": vf.open_run(d / "long")}


def test_simulation_state_round_trip_continues_bit_identically():
    t = vf.sphere_tissue(40, 2)
    a = Simulation(t, kappa=0.05, v=0.01, dt=0.02, l_T1=0.04, record_stride=7)
    a.advance(300)
    b = Simulation.from_state(a.get_state(), t.geometry)
    ca, cb = a.advance(700), b.advance(700)
    np.testing.assert_array_equal(ca.series, cb.series)
    np.testing.assert_array_equal(ca.events, cb.events)
    np.testing.assert_array_equal(a.tissue.vertices, b.tissue.vertices)
    np.testing.assert_array_equal(a.counters, b.counters)


def test_checkpoint_is_atomic_and_falls_back_to_the_previous(tmp_path):
    t = vf.sphere_tissue(20, 1)
    sim = Simulation(t, kappa=0.01, v=0.01, dt=0.02, l_T1=0.002)
    cfg = vf.make_config(n_cells=20).model_dump()
    for done in (10, 20):
        checkpoint.save(tmp_path, checkpoint.Checkpoint(sim.get_state(), "drive", done, 3, {"series": done}, cfg))
    assert sorted(p.name for p in tmp_path.iterdir()) == ["checkpoint.npz", "checkpoint.prev.npz"]
    assert checkpoint.load(tmp_path).done == 20
    (tmp_path / "checkpoint.npz").write_bytes((tmp_path / "checkpoint.npz").read_bytes()[:100])
    assert checkpoint.load(tmp_path).done == 10  # the last good one
    (tmp_path / "checkpoint.prev.npz").write_bytes(b"")
    with pytest.raises(checkpoint.CheckpointError, match="truncated or corrupt"):
        checkpoint.load(tmp_path)


def test_resume_in_a_new_process_is_identical_to_the_uninterrupted_run(tmp_path, reference):
    out = tmp_path / "x"
    run_simulation(vf.make_config(**SMALL), out, stop_at=50.0)  # half of the 100 driving time units
    st = vf.open_run(out).status["status"]
    assert st["state"] == "stopped" and st["time"] == 50.0 and not st["finished"]
    p = cli("resume", str(out), "-q")
    _, err = p.communicate(timeout=120)
    assert p.returncode == 0, err
    run = vf.open_run(out)
    assert run.status["status"]["finished"] and run.status["status"]["resumes"] == 1
    assert_same_run(reference["small"], run)


def test_an_append_cut_short_by_a_kill_is_read_and_resumed(tmp_path, reference):
    """kill -9 in the middle of an append: one variable of a group longer than the others."""
    import zarr

    out = tmp_path / "x"
    run_simulation(vf.make_config(**SMALL), out, stop_at=50.0)
    rows = vf.open_run(out).status["status"]["rows"]["series"]
    g = zarr.open_group(str(out / "run.zarr"), mode="r+", path="series")
    g["n_t1"].resize((rows + 13,))  # written past the checkpoint, the other variables not
    run = vf.open_run(out)
    assert run.series.sizes["time"] == rows
    resume_run(out)
    assert_same_run(reference["small"], vf.open_run(out))


def test_resume_from_the_relaxation_and_twice(tmp_path, reference):
    out = tmp_path / "x"
    run_simulation(vf.make_config(**SMALL), out, stop_at=-1.0)   # half-way through the relaxation
    assert vf.open_run(out).status["status"]["phase"] == "relax"
    resume_run(out, stop_at=20.0)
    resume_run(out)
    assert_same_run(reference["small"], vf.open_run(out))


def test_resume_of_a_finished_run_does_nothing(tmp_path):
    out = tmp_path / "x"
    run_simulation(vf.make_config(**SMALL), out)
    before = {p.name: p.stat().st_mtime_ns for p in out.iterdir()}
    from typer.testing import CliRunner

    from vertexflow.cli import app

    for args in (["resume", str(out)], ["run", "--resume", str(out)]):
        res = CliRunner().invoke(app, args)
        assert res.exit_code == 0 and "finished run; nothing to do" in res.output
    assert {p.name: p.stat().st_mtime_ns for p in out.iterdir()} == before


def test_kill_9_at_random_moments_then_resume(tmp_path, reference):
    """kill -9 a run three times at random moments; each resume picks up; the end is identical."""
    rng = np.random.default_rng(7)
    out = tmp_path / "x"
    args = ["run", *flags(LONG), "--out", str(out), "--checkpoint-every", "0.2"]
    kills = 0
    for attempt in range(3):
        p = cli(*args)
        t0 = time.monotonic()
        while not (out / "config.toml").exists() and time.monotonic() - t0 < 60 and p.poll() is None:
            time.sleep(0.02)
        time.sleep(rng.uniform(0.0, 2.0))
        if p.poll() is None:
            os.kill(p.pid, signal.SIGKILL)
            kills += 1
        p.communicate(timeout=60)
        run = vf.open_run(out)  # readable after every kill
        assert run.config["n_cells"] == 40
        if run.status.get("status", {}).get("finished"):
            break
        args = ["resume", str(out), "--checkpoint-every", "0.2", "-q"]
    assert kills >= 1
    resume_run(out)
    assert_same_run(reference["long"], vf.open_run(out))


def test_sigint_writes_a_checkpoint_and_names_the_resume_command(tmp_path, reference):
    out = tmp_path / "x"
    p = cli("run", *flags(LONG), "--out", str(out), "--checkpoint-every", "0.2")
    t0 = time.monotonic()
    while not (out / "checkpoint.npz").exists() and time.monotonic() - t0 < 60:
        time.sleep(0.02)
    time.sleep(0.3)
    p.send_signal(signal.SIGINT)
    _, err = p.communicate(timeout=60)
    if p.returncode == 0:
        pytest.skip("the run finished before the signal arrived")
    assert p.returncode == 128 + signal.SIGINT, err
    assert f"vertexflow resume {out}" in " ".join(err.split()) and "Traceback" not in err
    st = vf.open_run(out).status["status"]
    assert st["state"] == "interrupted" and "SIGINT" in st["reason"]
    ck = checkpoint.load(out)
    assert ck.time == pytest.approx(st["time"]) and ck.phase in ("relax", "drive")
    assert not (out / "run.lock").exists()
    resume_run(out)
    assert_same_run(reference["long"], vf.open_run(out))


@pytest.mark.parametrize("damage", ["chunk", "metadata", "rows"])
def test_a_truncated_store_is_detected_on_open_and_resume(tmp_path, damage):
    out = tmp_path / "x"
    run_simulation(vf.make_config(**SMALL), out, stop_at=50.0)
    store = out / "run.zarr" / "series"
    if damage == "chunk":
        f = next((store / "F" / "c").iterdir())
        f.write_bytes(f.read_bytes()[:10])
    elif damage == "metadata":
        f = store / "time" / "zarr.json"
        f.write_text(f.read_text()[:40])
    else:  # the store lost rows that status.toml and the checkpoint count
        import zarr

        for name, arr in zarr.open_group(str(out / "run.zarr"), mode="r+", path="series").arrays():
            arr.resize((10,))
    with pytest.raises(RunStoreError, match="series.*(truncated|corrupt)"):
        vf.open_run(out)
    from typer.testing import CliRunner

    from vertexflow.cli import app

    res = CliRunner().invoke(app, ["resume", str(out), "-q"])
    assert res.exit_code == 1, res.output
    assert "series" in res.output and ("truncated" in res.output or "corrupt" in res.output)
    assert res.exception is None or isinstance(res.exception, SystemExit)


def test_a_truncated_checkpoint_is_refused_with_a_clear_message(tmp_path):
    out = tmp_path / "x"
    run_simulation(vf.make_config(**SMALL), out, stop_at=50.0, checkpoint_every=1e-6)
    for name in ("checkpoint.npz", "checkpoint.prev.npz"):
        f = out / name
        f.write_bytes(f.read_bytes()[: f.stat().st_size // 2])
    from typer.testing import CliRunner

    from vertexflow.cli import app

    res = CliRunner().invoke(app, ["resume", str(out), "-q"])
    assert res.exit_code == 1
    assert "checkpoint" in res.output and "truncated or corrupt" in res.output
    assert isinstance(res.exception, SystemExit)

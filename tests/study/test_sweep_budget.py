"""A sweep's wall-clock budget (``--hours``): runs pause at the deadline, runs not started wait,
and the same sweep run again ends exactly as an uninterrupted one."""

import json
import os
import re
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest
from typer.testing import CliRunner

import vertexflow as vf
from vertexflow.study import sweep as sw
from vertexflow.cli import app
from vertexflow.errors import ConfigError
from vertexflow.runs.io import read_status
from vertexflow.runs.runner import resume_run, run_simulation

from ..runs.test_checkpoint import assert_same_run
from .test_sweep import _sweep, _wait_for

#: Three runs: the adaptive one goes first (the largest estimate, and twice as long as the
#: others), then N80, then N60, which two workers start only when one of the others is done.
BUDGET = """
name = "budget"
[base]
kappa = 0.01
v = 0.003
until = 5.0
relax = 2.0
dt = 0.02
record_every = 0.5
snapshot_every = 1000.0
[product]
n_cells = [60, 80]
seed = [1]
[[runs]]
n_cells = 80
seed = 3
v = 0.002
until = 20.0
dt = 0.01
dt_mode = "adaptive"
"""
#: The budget of the sliced sweeps, as a fraction of the uninterrupted sweep's wall time (and at
#: least ``BUDGET_MIN_S``): less than any run takes, so that the first runs are paused mid-way and
#: the last is not started, on a fast machine and on a loaded one alike.
BUDGET_FRACTION = 0.45
BUDGET_MIN_S = 0.3


def _same_study(ref: Path, out: Path, s: sw.Sweep) -> None:
    for r in s.runs:
        assert_same_run(vf.open_run(sw.run_dir(ref, r.name)), vf.open_run(sw.run_dir(out, r.name)))


@pytest.fixture(scope="module")
def budget_reference(tmp_path_factory, client):
    """The budget sweep run without a budget (which also warms the shared workers), and the
    budget in seconds of the sliced sweeps, from the wall time of a second uninterrupted sweep
    on the warm workers."""
    root = tmp_path_factory.mktemp("budget-ref")
    s = _sweep(BUDGET, root)
    res = sw.run_sweep(s, root / "study", client=client)
    assert res.ok and len(res.finished) == 3 and not res.paused
    (root / "timed").mkdir()
    t0 = time.perf_counter()
    assert sw.run_sweep(_sweep(BUDGET, root / "timed"), root / "timed" / "study", client=client).ok
    budget_s = max(BUDGET_MIN_S, BUDGET_FRACTION * (time.perf_counter() - t0))
    return s, root / "study", budget_s


def test_a_sweep_cut_by_its_budget_continues_to_the_uninterrupted_results(tmp_path, budget_reference, client):
    s, ref, budget_s = budget_reference
    out = tmp_path / "study"
    res = sw.run_sweep(s, out, client=client, hours=budget_s / 3600)
    assert res.ok and res.paused and not res.failed and len(res.finished) < len(s.runs)
    status = {n: read_status(sw.run_dir(out, n)) for n in res.paused}
    mid = [n for n, st in status.items() if st.get("state") == "paused" and st["phase"] == "drive"]
    adaptive = next(r.name for r in s.runs if r.values.get("dt_mode") == "adaptive")
    assert adaptive in mid, status  # an adaptive run paused in its driving: _on_grid matters
    for n in mid:
        assert not status[n]["finished"] and "wall-clock budget" in status[n]["reason"]
        assert sw.run_state(sw.run_dir(out, n)) == "partial"
    log = [json.loads(x) for x in (out / sw.LOG_FILE).read_text().splitlines()]
    assert sorted(e["run"] for e in log if e["event"] == "paused") == sorted(res.paused)
    assert all(e["attempt"] == 1 for e in log if e["event"] == "submitted")  # not retried
    rest = sw.run_sweep(s, out, client=client)
    assert rest.ok and not rest.paused and sorted(rest.finished) == sorted(res.paused)
    _same_study(ref, out, s)


def _checkpointed_in_drive(out: Path) -> bool:
    runs = out / sw.RUNS_DIR
    return runs.is_dir() and any(read_status(p).get("phase") == "drive" and (p / "checkpoint.npz").is_file()
                                 for p in runs.glob("*"))


@pytest.mark.timing
@pytest.mark.slow
def test_a_sweep_killed_mid_slice_continues_to_the_uninterrupted_results(tmp_path, budget_reference):
    s, ref, _ = budget_reference
    p = tmp_path / "s.toml"
    p.write_text(BUDGET)
    out = tmp_path / "study"
    cmd = [sys.executable, "-m", "vertexflow", "sweep", str(p), "--out", str(out), "--workers", "2", "-q",
           "--checkpoint-every", "0.3", "--hours", "0.01"]
    # Its own process group: the kill takes the driver and its Dask workers, as a crashed node would.
    proc = subprocess.Popen(cmd, start_new_session=True, stdout=subprocess.PIPE, stderr=subprocess.STDOUT)
    try:
        assert _wait_for(lambda: _checkpointed_in_drive(out) or proc.poll() is not None), "no checkpoint came"
        assert proc.poll() is None, proc.communicate(timeout=5)  # mid-slice: the 36 s are far off
    finally:
        os.killpg(proc.pid, signal.SIGKILL)
        proc.wait(timeout=60)

    def group_gone():
        try:
            os.killpg(proc.pid, 0)
        except ProcessLookupError:
            return True
        return False

    assert _wait_for(group_gone, timeout=60), "a worker of the killed sweep survived"
    assert not all(vf.runs.runner.is_finished(sw.run_dir(out, r.name)) for r in s.runs)
    for _ in range(5):  # the same command, until it no longer says to run it again
        again = subprocess.run(cmd, capture_output=True, text=True, timeout=300)
        assert again.returncode == 0, again.stdout + again.stderr
        if "run the same command again" not in again.stderr:
            break
    assert all(vf.runs.runner.is_finished(sw.run_dir(out, r.name)) for r in s.runs)
    _same_study(ref, out, s)


@pytest.mark.parametrize("hours", ["0", "-1", "nan"])
@pytest.mark.parametrize("command", ["sweep", "reproduce"])
def test_a_bad_budget_is_refused_in_one_line_before_anything(tmp_path, command, hours):
    p = tmp_path / "s.toml"
    p.write_text(BUDGET)
    out = tmp_path / "study"
    args = ["sweep", str(p)] if command == "sweep" else ["reproduce", "--preset", "quick", "--yes"]
    res = CliRunner().invoke(app, [*args, "--out", str(out), "--hours", hours])
    assert res.exit_code == 2, res.output
    assert res.output.strip().count("\n") == 0 and "--hours" in res.output and "> 0" in res.output
    assert not out.exists()


_LINE = re.compile(r"budget of ([0-9.e-]+) h reached: (\d+) of 3 runs done \((\d+) paused, (\d+) not started\); "
                   r"run the same command again to continue")


def test_a_budget_ended_sweep_exits_0_and_says_to_run_it_again(tmp_path, budget_reference, client):
    # (what the same command does next is the test above's second sweep)
    p = tmp_path / "s.toml"
    p.write_text(BUDGET)
    out = tmp_path / "study"
    hours = f"{budget_reference[2] / 3600:.6g}"
    args = ["sweep", str(p), "--out", str(out), "--scheduler", client.scheduler.address, "--hours", hours, "-q"]
    res = CliRunner().invoke(app, args)
    assert res.exit_code == 0, res.output
    m = _LINE.search(res.output)
    assert m, res.output
    assert float(m[1]) == float(hours) and int(m[3]) >= 1 and sum(map(int, m.groups()[1:])) == 3
    print(res.output)


def test_reproduce_at_its_budget_writes_no_report_and_says_how_to_make_one(tmp_path, budget_reference, client,
                                                                          monkeypatch):
    from vertexflow.study import reproduce as st

    monkeypatch.setattr(st, "preset_sweep", lambda preset, conventions, geometry="sphere": budget_reference[0])
    out = tmp_path / "study"
    res = CliRunner().invoke(app, ["reproduce", "--out", str(out), "--scheduler", client.scheduler.address,
                                   "--yes", "-q", "--hours", f"{budget_reference[2] / 3600:.6g}"])
    assert res.exit_code == 0, res.output
    assert _LINE.search(res.output) and f"vertexflow report {out}" in res.output, res.output
    assert not (out / "report.md").exists() and not (out / st.REPORT_DIR).exists()


def test_a_task_after_the_deadline_returns_paused_and_touches_nothing(tmp_path):
    values = vf.make_config(n_cells=40, seed=5, dt=0.02, relax=2.0, v=0.01, until=1.0).model_dump()
    new = tmp_path / "new"
    r = sw.run_task(values, str(new), deadline=time.time() - 1.0)
    assert r["state"] == "paused" and "not started" in r["reason"] and not new.exists()
    # A run paused at its first pass (the deadline is now), then a task for it after the deadline.
    old = tmp_path / "old"
    run_simulation(vf.make_config(**values), old, deadline=time.time())
    assert read_status(old)["state"] == "paused" and sw.run_state(old) == "partial"
    before = {p.name: (p.stat().st_mtime_ns, p.stat().st_size) for p in old.iterdir()}
    assert sw.run_task(values, str(old), deadline=time.time() - 1.0)["state"] == "paused"
    assert {p.name: (p.stat().st_mtime_ns, p.stat().st_size) for p in old.iterdir()} == before
    assert sw.run_task(values, str(old))["state"] == "finished"
    ref = tmp_path / "ref"
    run_simulation(vf.make_config(**values), ref)
    assert_same_run(vf.open_run(ref), vf.open_run(old))


@pytest.mark.parametrize("mode, v, until", [("fixed", 0.003, 3.0), ("adaptive", 0.002, 8.0)])
def test_slices_of_a_run_at_deadlines_make_the_uninterrupted_run(tmp_path, monkeypatch, mode, v, until):
    """Paused wherever the wall clock ends each slice, and resumed, a run is the uninterrupted one
    (in slices of a quarter of the uninterrupted run's wall time, then longer)."""
    cfg = vf.make_config(n_cells=60, seed=4, dt=0.01, relax=2.0, v=v, until=until, record_every=0.5,
                         snapshot_every=1000.0, dt_mode=mode)
    ref, out = tmp_path / "ref", tmp_path / "sliced"
    t0 = time.perf_counter()
    run_simulation(cfg, ref)
    # A slice from the run's own wall time here, so that a fast machine does not finish the run
    # within the first slice and a slow one does not spend every slice resuming.
    slice_s = 0.25 * (time.perf_counter() - t0)
    # Calls of a tenth of a slice, not 1 s: each slice is cut after several calls, at no set step.
    monkeypatch.setattr(vf.runs.drive, "CALL_SECONDS", slice_s / 10)
    run_simulation(cfg, out, deadline=time.time() + slice_s)
    paused_at = []
    while not vf.runs.runner.is_finished(out):
        st = read_status(out)
        assert st["state"] == "paused" and "continue with the same command" in st["reason"]
        paused_at.append(st["time"])
        # Longer slices each time: a slow machine's resume never eats a whole slice for ever.
        resume_run(out, deadline=time.time() + slice_s * (len(paused_at) + 1))
    assert any(0.0 < t < cfg.duration for t in paused_at), paused_at  # paused in the driving
    assert_same_run(vf.open_run(ref), vf.open_run(out))


def test_a_deadline_that_is_not_a_time_is_refused(tmp_path):
    with pytest.raises(ConfigError, match="deadline: must be a finite time"):
        run_simulation(vf.make_config(n_cells=20), tmp_path / "x", deadline=float("nan"))
    with pytest.raises(sw.SweepError, match="hours: must be a finite number of hours > 0"):
        sw.run_sweep(sw.Sweep.from_dict({"product": {"seed": [1]}}), tmp_path / "s", hours=0)
    assert not (tmp_path / "x").exists() and not (tmp_path / "s").exists()

"""Sweeps on Dask: the sweep file, idempotent and resumable execution, failures reported."""

import json
import os
import shutil
import signal
import subprocess
import sys
import threading
import time
from pathlib import Path

import numpy as np
import pytest
from typer.testing import CliRunner

import vertexflow as vf
from vertexflow.study import sweep as sw
from vertexflow.cli import app

TINY = """
name = "tiny"
[base]
kappa = 0.01
until = 0.2
relax = 2.0
dt = 0.02
record_every = 0.05
[product]
n_cells = [30, 40]
v = [0.02, 0.05]
seed = [1, 2]
"""


def _sweep(text: str, tmp_path: Path, name: str = "s.toml") -> sw.Sweep:
    p = tmp_path / name
    p.write_text(text)
    return sw.Sweep.from_file(p)


def _same_run(a: Path, b: Path) -> None:
    ra, rb = vf.open_run(a), vf.open_run(b)
    for k in ("time", "vt", "F", "n_t1"):
        np.testing.assert_array_equal(ra.series[k].values, rb.series[k].values)
    assert ra.events.equals(rb.events)
    np.testing.assert_array_equal(ra.state(-1).vertices, rb.state(-1).vertices)


# --- the sweep file -----------------------------------------------------------------------------

def test_several_zip_groups_multiply(tmp_path):
    s = _sweep("[product]\nn_cells = [40, 50]\n[[zip]]\nv = [0.1, 0.2]\nuntil = [1.0, 2.0]\n"
               "[[zip]]\nseed = [3, 4, 5]\nrelax = [1.0, 2.0, 3.0]\n", tmp_path)
    assert len(s.runs) == 2 * 2 * 3
    pairs = {(r.values["v"], r.values["until"], r.values["seed"], r.values["relax"]) for r in s.runs}
    assert (0.2, 2.0, 4, 2.0) in pairs and (0.2, 1.0, 4, 2.0) not in pairs


def test_product_zip_and_explicit_runs_with_names_that_say_their_parameters(tmp_path):
    s = _sweep(TINY + "[zip]\nLambda = [0.1, 0.2]\nrelax = [1.0, 3.0]\n[[runs]]\nn_cells = 100\nv = 0.01\n", tmp_path)
    assert len(s.runs) == 2 * 2 * 2 * 2 + 1
    names = [r.name for r in s.runs]
    assert names[0] == "N30-v0.02-seed1-Lambda0.1-relax1" and names[-1] == "N100-v0.01"
    assert len(set(names)) == len(names)
    first = s.runs[0].config
    assert (first.n_cells, first.v, first.seed, first.Lambda, first.relax, first.kappa) == (30, 0.02, 1, 0.1, 1.0, 0.01)
    assert s.runs[-1].config.until == 0.2  # explicit runs sit on the base too


@pytest.mark.parametrize("text, words", [
    ("[product]\nkapa = [1]\n", "unknown parameter.*kapa"),
    ("[zip]\nv = [0.1, 0.2]\nseed = [1]\n", "one length"),
    ("[[zip]]\nv = [0.1]\n[[zip]]\nseed = [1, 2]\ndt = [0.01]\n", "one length"),
    ("[product]\nv = 0.1\n", "non-empty list"),
    ("[base]\nv = 0.1\n", "no runs"),
    ("[product]\nv = [0.1, 0.1]\n", "same parameters"),
    ("[grid]\nv = [0.1]\n", "unknown section"),
])
def test_bad_sweep_files_are_refused_in_one_line(tmp_path, text, words):
    with pytest.raises(sw.SweepError, match=words):
        _sweep(text, tmp_path)


def test_dry_run_prints_runs_and_cost_and_writes_nothing(tmp_path):
    p = tmp_path / "s.toml"
    p.write_text(TINY + "[[runs]]\nn_cells = 40\nv = 0.02\ndt = 0.5\n")
    res = CliRunner().invoke(app, ["sweep", str(p), "--out", str(tmp_path / "study"), "--dry-run"],
                             env={"COLUMNS": "250"})
    assert res.exit_code == 0, res.output
    assert "N30-v0.02-seed1" in res.output and "invalid: dt = 0.5" in res.output and "8 runs to do" in res.output
    assert "ns per cell and step" in res.output
    assert not (tmp_path / "study").exists()
    bad = CliRunner().invoke(app, ["sweep", str(tmp_path / "none.toml"), "--out", str(tmp_path / "x")])
    assert bad.exit_code == 2 and "does not exist" in bad.output


# --- execution -----------------------------------------------------------------------------------

def test_a_sweep_runs_everything_then_nothing_then_only_what_was_deleted(tmp_path, client):
    s = _sweep(TINY, tmp_path)
    out = tmp_path / "study"
    res = sw.run_sweep(s, out, client=client)
    assert res.ok and sorted(res.finished) == sorted(r.name for r in s.runs) and not res.skipped
    for r in s.runs:
        run = vf.open_run(sw.run_dir(out, r.name))
        assert run.status["status"]["finished"] and run.config["n_cells"] == r.config.n_cells
    index = (out / sw.INDEX_FILE).read_text()
    assert "N40-v0.05-seed2" in index and "[sweep.product]" in index
    again = sw.run_sweep(s, out, client=client)
    assert again.finished == [] and len(again.skipped) == 8
    victim = s.runs[5].name
    keep = tmp_path / "kept"
    shutil.copytree(sw.run_dir(out, victim), keep)
    shutil.rmtree(sw.run_dir(out, victim))
    (out / "digests" / f"{victim}.digest.npz").unlink()  # the digest alone would stand for the run
    third = sw.run_sweep(s, out, client=client)
    assert third.finished == [victim] and len(third.skipped) == 7
    _same_run(keep, sw.run_dir(out, victim))
    log = [json.loads(x) for x in (out / sw.LOG_FILE).read_text().splitlines()]
    assert sum(e["event"] == "finished" for e in log) == 9


def test_a_run_the_physics_stops_is_reported_kept_and_not_run_again(tmp_path, client):
    # Seed 104 under Lambda = 0.2: a triangle of its Voronoi tissue collapses in the relaxation.
    s = _sweep(TINY.replace("[30, 40]", "[30]") + "[[runs]]\nn_cells = 100\nseed = 104\nLambda = 0.2\nl_T1 = 0.04\n"
               "initial_points = 'voronoi'\n"
               "v = 0.02\n[[runs]]\nn_cells = 40\nv = 0.02\ndt = 0.5\n", tmp_path)
    out = tmp_path / "study"
    res = sw.run_sweep(s, out, client=client)
    assert len(res.finished) == 4 and not res.failed and not res.ok
    (unstable,) = res.stopped
    assert unstable.startswith("N100-seed104") and "UnstableError: cell 61 (3 sides; area 0.0356" in res.stopped[unstable]
    (invalid,) = res.invalid
    assert "dt = 0.5 is too large" in res.invalid[invalid]
    log = [json.loads(x) for x in (out / sw.LOG_FILE).read_text().splitlines()]
    # Deterministic: one attempt, not a retry that would stop at the same step.
    assert [e["attempt"] for e in log if e["run"] == unstable and e["event"] == "submitted"] == [1]
    assert [e["event"] for e in log if e["run"] == unstable][-1] == "stopped"
    status = vf.open_run(sw.run_dir(out, unstable)).status["status"]
    assert status["state"] == "unstable" and status["cause"] == "crushed"
    assert sw.run_state(sw.run_dir(out, unstable)) == "stopped"
    again = sw.run_sweep(s, out, client=client)
    assert again.finished == [] and list(again.stopped) == [unstable] and len(again.skipped) == 4
    assert sum(e["event"] == "submitted" for e in
               (json.loads(x) for x in (out / sw.LOG_FILE).read_text().splitlines())) == 5


def test_a_run_made_with_another_configuration_is_not_taken(tmp_path, client):
    s = _sweep(TINY.replace("[30, 40]", "[30]").replace("[1, 2]", "[1]"), tmp_path)
    out = tmp_path / "study"
    sw.run_sweep(s, out, client=client)
    other = _sweep(TINY.replace("[30, 40]", "[30]").replace("[1, 2]", "[1]").replace("kappa = 0.01", "kappa = 0.02"),
                   tmp_path, "o.toml")
    with pytest.raises(sw.SweepError, match="another configuration"):
        sw.run_sweep(other, out, client=client)


def test_a_run_lost_with_its_machine_but_whose_digest_was_kept_is_done(tmp_path, client):
    s = _sweep(TINY.replace("[30, 40]", "[30]").replace("[1, 2]", "[1]"), tmp_path)
    out = tmp_path / "study"
    first = sw.run_sweep(s, out, client=client)
    assert len(first.finished) == 2
    lost, kept = (r.name for r in s.runs)
    shutil.rmtree(sw.run_dir(out, lost))
    rows = {r["name"]: r for r in sw.plan(s, out)}
    assert rows[lost]["state"] == "finished" and "digest" in rows[lost] and "digest" not in rows[kept]
    again = sw.run_sweep(s, out, client=client)
    assert again.finished == [] and sorted(again.skipped) == sorted([lost, kept])
    assert again.core_seconds == pytest.approx(first.core_seconds)
    assert not sw.run_dir(out, lost).exists()  # nothing was run again
    # A digest of another configuration, or a damaged one, stands for nothing: the run is new.
    cfg = next(r.config for r in s.runs if r.name == lost)
    assert sw.kept_digest(out, lost, cfg.model_copy(update={"kappa": 0.02})) is None
    log = [json.loads(x) for x in (out / sw.LOG_FILE).read_text().splitlines()]
    assert {"run": lost, "event": "digest of another configuration", "fields": ["kappa"]}.items() <= log[-1].items()
    path = out / "digests" / f"{lost}.digest.npz"
    path.write_bytes(path.read_bytes()[:200])
    assert sw.kept_digest(out, lost, cfg) is None
    third = sw.run_sweep(s, out, client=client)
    assert third.finished == [lost]
    _same_run(sw.run_dir(out, lost), sw.run_dir(out, lost))


# --- kills ------------------------------------------------------------------------------------------

LONGER = """
name = "longer"
[base]
until = 6.0
relax = 2.0
dt = 0.02
record_every = 0.5
[product]
n_cells = [80, 100]
v = [0.02]
seed = [1, 2, 3]
"""


@pytest.fixture(scope="module")
def reference(tmp_path_factory, client):
    root = tmp_path_factory.mktemp("ref")
    s = _sweep(LONGER, root)
    res = sw.run_sweep(s, root / "study", client=client)
    assert res.ok
    return s, root / "study"


def _wait_for(pred, timeout=120.0):
    t0 = time.time()
    while time.time() - t0 < timeout:
        if pred():
            return True
        time.sleep(0.05)
    return False


def _checkpointed(out: Path) -> bool:
    return any((p / "checkpoint.npz").is_file() and not vf.runs.runner.is_finished(p)
               for p in (out / sw.RUNS_DIR).glob("*")) if (out / sw.RUNS_DIR).is_dir() else False


@pytest.mark.timing
@pytest.mark.slow
@pytest.mark.parametrize("sig", [signal.SIGINT, signal.SIGKILL], ids=["sigint", "sigkill"])
def test_a_killed_sweep_reruns_to_the_same_results(tmp_path, reference, sig):
    s, ref = reference
    p = tmp_path / "s.toml"
    p.write_text(LONGER)
    out = tmp_path / "study"
    cmd = [sys.executable, "-m", "vertexflow", "sweep", str(p), "--out", str(out), "--workers", "2", "-q",
           "--checkpoint-every", "0.3"]
    proc = subprocess.Popen(cmd, start_new_session=True, stdout=subprocess.PIPE, stderr=subprocess.STDOUT)
    assert _wait_for(lambda: _checkpointed(out)), proc.communicate(timeout=5)
    if sig == signal.SIGKILL:
        os.killpg(proc.pid, signal.SIGKILL)  # the driver and its workers, as a crashed node would
    else:
        proc.send_signal(sig)
    proc.wait(timeout=60)
    finished_before = [r.name for r in s.runs if vf.runs.runner.is_finished(sw.run_dir(out, r.name))]
    assert len(finished_before) < len(s.runs)
    rerun = subprocess.run(cmd, capture_output=True, text=True, timeout=300)
    assert rerun.returncode == 0, rerun.stdout + rerun.stderr
    for r in s.runs:
        _same_run(sw.run_dir(ref, r.name), sw.run_dir(out, r.name))


@pytest.mark.timing
@pytest.mark.slow
def test_a_killed_worker_loses_at_most_a_checkpoint_and_the_sweep_completes(tmp_path, reference, client):
    s, ref = reference
    out = tmp_path / "study"
    box = {}
    th = threading.Thread(target=lambda: box.setdefault("res", sw.run_sweep(s, out, client=client,
                                                                             checkpoint_every=0.3)))
    th.start()
    assert _wait_for(lambda: _checkpointed(out))
    # Kill the worker that holds a running, checkpointed run.
    busy = [p for p in (out / sw.RUNS_DIR).glob("*") if (p / "checkpoint.npz").is_file()
            and not vf.runs.runner.is_finished(p)]
    lock = busy[0] / "run.lock"
    pid = vf.runs.io._lock_info(lock.read_text())["pid"] if lock.is_file() else None
    assert pid is not None and pid != os.getpid()
    os.kill(pid, signal.SIGKILL)
    th.join(timeout=300)
    res = box["res"]
    assert res.ok, res.failed
    for r in s.runs:
        _same_run(sw.run_dir(ref, r.name), sw.run_dir(out, r.name))
    st = vf.open_run(busy[0]).status["status"]
    assert st["resumes"] >= 1


@pytest.mark.parametrize("system, directive", [("slurm", "#SBATCH"), ("pbs", "#PBS")])
def test_batch_system_recipe_gives_single_threaded_workers(system, directive, monkeypatch):
    pytest.importorskip("dask_jobqueue")
    submitted = []
    import dask_jobqueue

    cls = getattr(dask_jobqueue, sw.JOBQUEUE[system])
    # No batch system here: record the scaling instead of submitting jobs.
    monkeypatch.setattr(cls, "scale", lambda self, jobs=None, **kw: submitted.append(jobs))
    cluster = sw.jobqueue_cluster(system, jobs=8, cores_per_job=4, memory_per_core="2GB", walltime="02:00:00",
                                  queue="compute", scheduler_options={"host": "127.0.0.1"})
    try:
        script = cluster.job_script()
        assert directive in script and "--nthreads 1" in script and "--nworkers 4" in script
        assert submitted == [8]
    finally:
        cluster.close()
    with pytest.raises(sw.SweepError, match="cluster: must be one of"):
        sw.jobqueue_cluster("condor", jobs=1)


def test_a_running_simulation_lets_other_threads_run():
    """The kernels release the GIL: a Dask worker's event loop (a thread beside the run) keeps
    answering the scheduler while the run computes. Held, the other thread would stand still for
    the whole call."""
    from vertexflow.engine.simulation import Simulation

    sim = Simulation(vf.sphere_tissue(100, 1), kappa=0.01, v=0.01, dt=0.01, l_T1=0.002, record_stride=10**6)
    sim.advance(100)  # loaded and warm
    t0 = time.perf_counter()
    sim.advance(20000)
    call = time.perf_counter() - t0
    worker = threading.Thread(target=sim.advance, args=(20000,))
    gaps, last = [], time.perf_counter()
    worker.start()
    while worker.is_alive():
        now = time.perf_counter()
        gaps.append(now - last)
        last = now
        time.sleep(0.001)
    worker.join()
    assert len(gaps) > 20 and max(gaps) < 0.5 * call, (call, max(gaps), len(gaps))

"""Sweeps on clusters: lost batch jobs replaced (against a fake cluster), interrupts, TLS, the
study directory's visibility."""

import os
import signal
import subprocess
import sys
from pathlib import Path

import pytest

import vertexflow as vf
from vertexflow.study import sweep as sw

from .test_sweep_budget import BUDGET, _checkpointed_in_drive, _same_study
from .test_sweep import _wait_for


class _Job:
    def __init__(self, job_id):
        self.job_id = job_id


class FakeCluster:
    """What ``JobWatch`` uses of a dask-jobqueue cluster: ``worker_spec``, ``workers`` (job
    objects with a ``job_id``) and ``scale(jobs=)``, named as dask-jobqueue names them."""

    def __init__(self, jobs: int):
        self.worker_spec, self.workers, self._i, self.asked = {}, {}, 0, []
        self.scale(jobs=jobs)

    def scale(self, jobs):
        self.asked.append(jobs)
        while len(self.worker_spec) < jobs:
            name = f"SLURMCluster-{self._i}"
            self.worker_spec[name] = {"group": ["-0", "-1"]}
            self.workers[name] = _Job(1000 + self._i)
            self._i += 1

    def scheduler_workers(self, alive):
        """The scheduler's worker table with both workers of each job in ``alive``."""
        return {f"tls://w{j}-{k}": {"name": f"{j}-{k}"} for j in alive for k in (0, 1)}


def _progress(out: Path, k: int) -> None:
    """A run of the study advancing: a new checkpoint."""
    p = out / sw.RUNS_DIR / f"run{k}"
    p.mkdir(parents=True, exist_ok=True)
    (p / "checkpoint.npz").write_bytes(b"x")


def test_a_job_the_batch_system_ends_is_replaced(tmp_path):
    c = FakeCluster(2)
    states = {}
    w = sw.JobWatch(c, 2, tmp_path, describe=lambda job_id: states.get(job_id, "ended CANCELLED"),
                    ended=lambda job_id: False)
    assert w.check(c.scheduler_workers([])) == []            # queued: not lost
    assert w.check(c.scheduler_workers(["SLURMCluster-0", "SLURMCluster-1"])) == []
    # The batch system ends job 0 (its workers leave the scheduler): a new job is asked for.
    lost = w.check(c.scheduler_workers(["SLURMCluster-1"]))
    assert [e["job_id"] for e in lost] == [1000] and lost[0]["state"] == "ended CANCELLED"
    assert sorted(c.worker_spec) == ["SLURMCluster-1", "SLURMCluster-2"] and c.asked[-1] == 2
    # The new job starts and works; a job never seen is not lost, however long it waits.
    assert w.check(c.scheduler_workers(["SLURMCluster-1", "SLURMCluster-2"])) == []
    assert sw.LOG_FILE in os.listdir(tmp_path)


def test_jobs_that_keep_ending_without_progress_stop_the_sweep_in_one_line(tmp_path):
    c = FakeCluster(1)
    w = sw.JobWatch(c, 1, tmp_path, describe=lambda job_id: "ended TIMEOUT (TimeLimit)", ended=lambda job_id: False)
    # Each job starts and ends; progress between the first two losses resets the count.
    for k in range(2):
        job = next(iter(c.worker_spec))
        w.check(c.scheduler_workers([job]))
        w.check(c.scheduler_workers([]))
        _progress(tmp_path, k)
    for _ in range(2):
        job = next(iter(c.worker_spec))
        w.check(c.scheduler_workers([job]))
        w.check(c.scheduler_workers([]))  # no progress since the loss before
    job = next(iter(c.worker_spec))
    w.check(c.scheduler_workers([job]))
    with pytest.raises(sw.SweepError) as err:
        w.check(c.scheduler_workers([]))
    msg = str(err.value)
    assert "\n" not in msg and "3 batch jobs in a row" in msg and "ended TIMEOUT (TimeLimit)" in msg
    assert "run the same command again" in msg and "job 1004" in msg


def test_a_worker_that_cannot_see_the_study_fails_once_naming_the_path_and_node(tmp_path):
    r = sw.run_task({"n_cells": 40, "v": 0.05, "until": 0.2}, str(tmp_path / "nowhere" / "runs" / "x"))
    assert r["state"] == "unreachable" and str(tmp_path / "nowhere") in r["reason"] and "node" in r["reason"]
    assert not (tmp_path / "nowhere").exists()


def test_an_unreachable_study_directory_stops_the_sweep_with_that_line(tmp_path, client, monkeypatch):
    real = sw.run_task

    def blind(values, path, *a, **kw):  # a node that does not mount the study's file system
        return real(values, "/nonexistent-study/runs/" + Path(path).name, *a, **kw)

    monkeypatch.setattr(sw, "run_task", blind)
    p = tmp_path / "s.toml"
    p.write_text(BUDGET)
    with pytest.raises(sw.SweepError, match="is not visible on node .*every node of the cluster sees"):
        sw.run_sweep(sw.Sweep.from_file(p), tmp_path / "study", client=client)


def test_the_pause_file_pauses_a_run_between_calls_and_it_resumes_bit_for_bit(tmp_path):
    from vertexflow.runs.runner import resume_run, run_simulation

    cfg = vf.make_config(n_cells=60, v=0.01, until=3.0, relax=1.0, dt=0.02, record_every=0.5, seed=2)
    ref = tmp_path / "ref"
    run_simulation(cfg, ref, checkpoint_every=1e9)
    pause = tmp_path / "pause"
    pause.touch()
    out = tmp_path / "run"
    run_simulation(cfg, out, checkpoint_every=1e9, pause_file=pause)
    st = vf.open_run(out).status["status"]
    assert st["state"] == "paused" and not st["finished"] and "interrupted" in st["reason"]
    pause.unlink()
    resume_run(out, pause_file=pause)
    from ..runs.test_checkpoint import assert_same_run

    assert_same_run(vf.open_run(ref), vf.open_run(out))


@pytest.fixture(scope="module")
def local_reference(tmp_path_factory, client):
    s = sw.Sweep.from_dict(__import__("tomllib").loads(BUDGET), source="test")
    ref = tmp_path_factory.mktemp("interrupt-ref") / "ref"
    assert sw.run_sweep(s, ref, client=client).ok
    return s, ref


@pytest.mark.timing
@pytest.mark.slow
@pytest.mark.parametrize("sig, code", [(signal.SIGINT, 130), (signal.SIGTERM, 143)])
def test_an_interrupted_local_sweep_checkpoints_says_how_to_continue_and_continues(tmp_path, local_reference, sig,
                                                                                   code):
    s, ref = local_reference
    p = tmp_path / "s.toml"
    p.write_text(BUDGET)
    out = tmp_path / "study"
    cmd = [sys.executable, "-m", "vertexflow", "sweep", str(p), "--out", str(out), "--workers", "2", "-q",
           "--checkpoint-every", "0.3"]
    proc = subprocess.Popen(cmd, start_new_session=True, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    try:
        assert _wait_for(lambda: _checkpointed_in_drive(out) or proc.poll() is not None), "no checkpoint came"
        assert proc.poll() is None
        proc.send_signal(sig)
        _, err = proc.communicate(timeout=120)
    finally:
        if proc.poll() is None:
            os.killpg(proc.pid, signal.SIGKILL)
    assert proc.returncode == code, err
    lines = [ln for ln in err.strip().splitlines() if ln.strip()]
    assert lines[-1].startswith(f"interrupted by {signal.Signals(sig).name}: ") and "continue with: vertexflow sweep" in lines[-1]
    assert "paused at their checkpoints" in lines[-1]
    assert not (out / sw.PAUSE_FILE).exists()
    states = {r.name: vf.open_run(sw.run_dir(out, r.name)).status.get("status", {}).get("state")
              for r in s.runs if (sw.run_dir(out, r.name) / "config.toml").is_file()}
    assert "paused" in states.values() and "running" not in states.values()
    again = subprocess.run(cmd, capture_output=True, text=True, timeout=300)
    assert again.returncode == 0, again.stderr
    _same_study(ref, out, s)


def test_a_batch_system_scheduler_refuses_a_client_without_the_sweeps_certificate(tmp_path, monkeypatch):
    pytest.importorskip("dask_jobqueue")
    import dask_jobqueue
    from distributed import Client

    cls = getattr(dask_jobqueue, sw.JOBQUEUE["slurm"])
    monkeypatch.setattr(cls, "scale", lambda self, jobs=None, **kw: None)  # no batch system here
    cluster = sw.jobqueue_cluster("slurm", jobs=1, shared_dir=tmp_path, scheduler_options={"host": "127.0.0.1"})
    try:
        address = cluster.scheduler_address
        assert address.startswith("tls://")
        # The dashboard is on localhost only.
        assert "127.0.0.1" in str(cluster.dashboard_link) or "localhost" in str(cluster.dashboard_link)
        # With the sweep's certificate: in.
        with Client(cluster, security=cluster.security, timeout="10s") as c:
            assert c.scheduler_info()["address"] == address
        # Without it, plain TCP or TLS without a certificate: refused.
        with pytest.raises((OSError, TimeoutError)):
            Client(address.replace("tls://", "tcp://"), timeout="3s")
        with pytest.raises(TypeError, match="TLS expects"):  # no certificate to offer
            Client(address, timeout="3s")
        from distributed import Security

        with pytest.raises((OSError, TimeoutError)):  # a certificate of another sweep
            Client(address, security=Security.temporary(), timeout="3s")
        # The workers' keys were written for the jobs into the shared directory, for the user only.
        keys = list(tmp_path.glob(".dask-jobqueue.worker.*"))
        assert keys and all(oct(k.stat().st_mode)[-3:] == "600" for k in keys)
        assert "--tls-key" in cluster.job_script() or "tls" in cluster.job_script()
    finally:
        cluster.close()


@pytest.mark.parametrize("tls, words", [("a.pem,b.pem", "--tls must be three PEM files"),
                                        ("ca.pem,cert.pem,key.pem", "--tls: no such file")])
def test_own_certificates_are_checked_before_anything(tmp_path, tls, words):
    from typer.testing import CliRunner

    from vertexflow.cli import app

    p = tmp_path / "s.toml"
    p.write_text(BUDGET)
    res = CliRunner().invoke(app, ["sweep", str(p), "--out", str(tmp_path / "study"), "--cluster", "slurm",
                                   "--tls", tls])
    assert res.exit_code == 2 and words in res.output
    assert len([ln for ln in res.output.strip().splitlines() if ln.strip()]) == 1
    assert not (tmp_path / "study").exists()


def test_a_job_that_ends_between_two_checks_is_lost_too(tmp_path):
    c = FakeCluster(1)
    done = {1000}
    w = sw.JobWatch(c, 1, tmp_path, describe=lambda job_id: "ended CANCELLED", ended=lambda job_id: job_id in done)
    lost = w.check(c.scheduler_workers([]))  # never seen connected, but the batch system says it ended
    assert [e["job_id"] for e in lost] == [1000] and list(c.worker_spec) == ["SLURMCluster-1"]
    assert w.check(c.scheduler_workers([])) == []  # the new one is queued: not lost


def test_a_local_cluster_takes_no_fixed_port_and_warns_of_none():
    """Another cluster holding Dask's default port 8787 (a sweep beside a notebook) makes a new
    one say 'Port 8787 is already in use'; the sweep's cluster asks for a free port instead,
    with its dashboard or without."""
    import socket
    import warnings

    pytest.importorskip("distributed")
    from vertexflow.study.sweep import local_cluster

    holder = socket.socket()
    holder.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
    try:
        holder.bind(("127.0.0.1", 8787))
        holder.listen()
    except OSError:
        holder.close()
        holder = None  # something holds it already: the case itself
    try:
        for dashboard in (True, False):
            with warnings.catch_warnings(record=True) as caught:
                warnings.simplefilter("always")
                cluster = local_cluster(1, dashboard=dashboard, silence_logs=50)
                cluster.close()
            assert not [w for w in caught if "8787" in str(w.message)], [str(w.message) for w in caught]
    finally:
        if holder is not None:
            holder.close()

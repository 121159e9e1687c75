"""Sweeps through a live SLURM (``--cluster slurm``): scripts/slurm-single-node.sh starts one on
this machine (CI does); without a responding scheduler every test here skips, saying why."""

import os
import shutil
import signal
import subprocess
import sys
import tomllib
from pathlib import Path

import pytest

import vertexflow as vf
from vertexflow.study import sweep as sw

from .test_sweep import _wait_for
from .test_sweep_budget import BUDGET, _checkpointed_in_drive, _same_study

pytestmark = [pytest.mark.slow, pytest.mark.timing]


def _slurm_reason() -> str | None:
    """Why no live SLURM is usable here, or None."""
    if shutil.which("sinfo") is None or shutil.which("sbatch") is None:
        return "no SLURM here (sudo bash scripts/slurm-single-node.sh starts one)"
    try:
        out = subprocess.run(["sinfo", "-h", "-o", "%T"], capture_output=True, text=True, timeout=10)
    except (OSError, subprocess.SubprocessError) as err:
        return f"sinfo does not answer ({err})"
    if out.returncode != 0 or not any(s.startswith(("idle", "mixed", "alloc")) for s in out.stdout.split()):
        return f"no SLURM node is up (sinfo: {out.stdout.strip() or out.stderr.strip()})"
    return None


@pytest.fixture(scope="module")
def slurm():
    why = _slurm_reason()
    if why:
        pytest.skip(why)
    subprocess.run(["scancel", "--user", str(os.getuid())], capture_output=True)
    yield
    subprocess.run(["scancel", "--user", str(os.getuid())], capture_output=True)


def _queue() -> list[str]:
    out = subprocess.run(["squeue", "-h", "-u", str(os.getuid()), "-o", "%i %T"], capture_output=True, text=True)
    return [ln for ln in out.stdout.splitlines() if ln.strip()]


def _running_jobs() -> list[str]:
    return [ln.split()[0] for ln in _queue() if ln.split()[1] == "RUNNING"]


@pytest.fixture(scope="module")
def reference(tmp_path_factory, client):
    """The tiny sweep on a LocalCluster: what every SLURM sweep must give bit for bit."""
    s = sw.Sweep.from_dict(tomllib.loads(BUDGET), source="test")
    ref = tmp_path_factory.mktemp("slurm-ref") / "ref"
    assert sw.run_sweep(s, ref, client=client).ok
    return s, ref


def _cmd(sweep_file: Path, out: Path, *extra: str) -> list[str]:
    return [sys.executable, "-m", "vertexflow", "sweep", str(sweep_file), "--out", str(out), "--cluster", "slurm",
            "--jobs", "1", "--cores-per-job", "2", "-q", *extra]


def test_a_sweep_on_slurm_gives_the_local_runs_bit_for_bit(slurm, reference, tmp_path):
    s, ref = reference
    p = tmp_path / "s.toml"
    p.write_text(BUDGET)
    res = subprocess.run(_cmd(p, tmp_path / "study"), capture_output=True, text=True, timeout=600, cwd=tmp_path)
    assert res.returncode == 0, res.stderr
    _same_study(ref, tmp_path / "study", s)
    assert _wait_for(lambda: not _queue(), timeout=60), _queue()  # the job was ended with the sweep


def _sweep_mid_run(tmp_path: Path):
    """A SLURM sweep of BUDGET started in its own session, returned once a run has checkpointed
    in its driving: (process, study directory)."""
    p = tmp_path / "s.toml"
    p.write_text(BUDGET)
    out = tmp_path / "study"
    proc = subprocess.Popen(_cmd(p, out, "--checkpoint-every", "0.3"), cwd=tmp_path, start_new_session=True,
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    if not _wait_for(lambda: _checkpointed_in_drive(out) or proc.poll() is not None, timeout=240):
        os.killpg(proc.pid, signal.SIGKILL)
        pytest.fail("no checkpoint came")
    return proc, out


def test_a_job_cancelled_mid_run_is_replaced_and_the_sweep_completes(slurm, reference, tmp_path):
    s, ref = reference
    proc, out = _sweep_mid_run(tmp_path)
    try:
        assert proc.poll() is None
        first = _running_jobs()
        assert first
        subprocess.run(["scancel", *first], check=True)  # what a wall time, a preemption, a lost node do
        _, err = proc.communicate(timeout=600)
    finally:
        if proc.poll() is None:
            os.killpg(proc.pid, signal.SIGKILL)
    assert proc.returncode == 0, err
    log = (out / sw.LOG_FILE).read_text()
    assert '"event": "job lost"' in log and first[0] in log
    _same_study(ref, out, s)


def test_an_interrupted_slurm_sweep_leaves_no_job_and_exits_130(slurm, tmp_path):
    proc, out = _sweep_mid_run(tmp_path)
    try:
        assert proc.poll() is None and _queue()
        proc.send_signal(signal.SIGINT)
        _, err = proc.communicate(timeout=180)
    finally:
        if proc.poll() is None:
            os.killpg(proc.pid, signal.SIGKILL)
    assert proc.returncode == 130, err
    last = [ln for ln in err.strip().splitlines() if ln.strip()][-1]
    assert last.startswith("interrupted by SIGINT: ") and "the batch jobs cancelled" in last
    assert "continue with: vertexflow sweep" in last
    assert _wait_for(lambda: not _queue(), timeout=60), _queue()

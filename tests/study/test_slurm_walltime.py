"""A run longer than the wall time of its SLURM jobs completes across jobs (a live SLURM, as in
``test_slurm``). Its job mostly keeps one core busy for two minutes: CI runs it beside the
second stage of the kernel cache, which compiles on the other (beside the slow physics tests
its job made a third process on two cores and slowed them more than it saved)."""

import subprocess
import tomllib

import pytest

import vertexflow as vf
from vertexflow.study import sweep as sw

from .test_slurm import _cmd, slurm  # noqa: F401  (the fixture)

pytestmark = [pytest.mark.slow, pytest.mark.timing]


#: One run of about 90 s here, longer than the one-minute wall time of its jobs (at until = 20
#: it took 57 s on an idle machine and fitted in one job).
LONG = """
name = "longer-than-a-job"
[base]
kappa = 0.01
v = 0.001
until = 30.0
relax = 2.0
dt = 0.02
record_every = 1.0
[[runs]]
n_cells = 400
seed = 1
"""


def test_a_run_longer_than_the_wall_time_completes_across_jobs(slurm, tmp_path):
    s = sw.Sweep.from_dict(tomllib.loads(LONG), source="test")
    p = tmp_path / "s.toml"
    p.write_text(LONG)
    out = tmp_path / "study"
    res = subprocess.run(_cmd(p, out, "--walltime", "00:01:00", "--checkpoint-every", "15"), cwd=tmp_path,
                         capture_output=True, text=True, timeout=900)
    assert res.returncode == 0, res.stderr
    st = vf.open_run(sw.run_dir(out, s.runs[0].name)).status["status"]
    assert st["finished"]
    if st["resumes"] == 0:
        pytest.skip(f"the run took {st['wall_seconds']:.0f} s here: it fitted in one job of a minute")
    assert '"event": "job lost"' in (out / sw.LOG_FILE).read_text()  # and it spanned two jobs or more

"""The compiled kernels: one trajectory per configuration, whichever process runs it."""

import os
import subprocess
import sys
from pathlib import Path

import pytest

SCRIPT = """
import hashlib, numpy as np, vertexflow as vf
from vertexflow.engine.simulation import Simulation
t = vf.sphere_tissue(60, seed=3)
sim = Simulation(t, kappa=0.01, v=1e-2, dt=0.01, l_T1=0.002, record_stride=100)
sim.advance(300, active=False)
sim.advance(700)
assert vf.__file__.startswith(__import__("os").environ.get("PYTHONPATH", "") or "/"), vf.__file__
print(hashlib.sha256(sim.tissue.vertices.tobytes() + sim.tissue.traction.tobytes()).hexdigest())
"""

# Kernels that the time loop calls, called from Python first (as a test or an analysis would).
DIRECT_CALLS_FIRST = """
import numpy as np, vertexflow as vf
from vertexflow.engine import kernels as kn
t = vf.sphere_tissue(40, seed=1)
(order, batches, gv, ca, cs, fo, vslot, w, lr, G, E, acc, lane_of, batch_of, open_batch, lay, bint, bl2,
 affected) = kn.batch_buffers(t.n_vertices, t.n_cells, t.cell_vertices.shape[1], kn.overflow_share(t.n_cells))
nb = kn.build_batches(t.cell_vertices, t.cell_sides, t.vertex_cells, order, batches, gv, vslot, lane_of,
                      batch_of, open_batch, lay)
g = t.geometry
kn.step_batches(t.vertices, order, batches, 0, nb, gv, ca, cs, fo, t.polarity, t.traction + 0.05, g.kind,
                g.params, t.K, t.A0, t.Lambda, 0.01, 0.05, 0.01, 0.0, True, False, 1.0, w, lr, G, E, acc,
                bint, bl2)
""" + SCRIPT


def _run(cache, **env):
    return _run_env({**os.environ, "NUMBA_CACHE_DIR": str(cache), **env})


def _run_default():
    return _run_env(dict(os.environ))


def _run_env(e, script=SCRIPT):
    e.pop("VERTEXFLOW_WARMING", None)
    r = subprocess.run([sys.executable, "-c", script], env=e, capture_output=True, text=True, timeout=1800)
    assert r.returncode == 0, r.stderr
    assert "RuntimeWarning" not in r.stderr, r.stderr
    return r.stdout.strip()


def test_a_kernel_called_from_python_first_does_not_change_the_time_loop():
    # A kernel's cached code carries copies of the kernels it calls, and a process links each
    # call to the first definition of a name it loaded: before the entry points were loaded at
    # the first kernel call, calling step_batches first gave the loop its copy, and another
    # trajectory (measured on a 4000-step run at N = 300).
    assert _run_env(dict(os.environ), DIRECT_CALLS_FIRST) == _run_default()


@pytest.mark.slow
def test_the_process_that_fills_the_cache_runs_the_cached_code(tmp_path):
    # Under fast-math, code compiled in the running process rounds differently from the same
    # kernels loaded from the cache; the first process fills the cache in a subprocess, so it
    # runs the cached code too, and gives what every later process gives. The reference is
    # this installation with its usual cache (complete after the suite: a load, no compile).
    import shutil

    import vertexflow

    reference = _run_default()
    # Another installation of the same sources (a fresh virtual environment, as in CI), with an
    # empty cache: it fills its own entries in a subprocess, and runs the same code.
    cache = tmp_path / "cache"
    copy = tmp_path / "install"
    shutil.copytree(Path(vertexflow.__file__).parent, copy / "vertexflow")
    assert _run(cache, PYTHONPATH=str(copy)) == reference
    # A driven run on the sphere needs only the first stage of the cache: the rest is not compiled.
    assert [p.name.rsplit("-", 1)[-1] for p in cache.iterdir() if p.name.startswith(".entries-")] == ["driven.pkl"]
    # A second process of that installation loads what the first one filled.
    assert _run(cache, PYTHONPATH=str(copy)) == reference
    # The second stage is filled by the same subprocess path (CI fills both so before the
    # suite); compiling it again here would cost a minute and a half of the slow step for no new
    # path. What it adds is the order of loading, which the next test checks on the usual cache.


def test_a_process_that_needs_the_second_stage_first_runs_the_same_driven_trajectory():
    # A quasistatic run on the flat box first: the process loads stage 1, then stage 2, then the
    # driven run on the sphere gives what a process that loaded stage 1 alone gives.
    qs_first = """
import tempfile, pathlib
from vertexflow.runs.config import make_config
from vertexflow.runs.runner import run_simulation
cfg = make_config(geometry="periodic", n_cells=20, driver="quasistatic", delta=0.05, until=0.1, relax=1.0, seed=1)
run_simulation(cfg, pathlib.Path(tempfile.mkdtemp()) / "qs", checkpoint_every=1e9)
""" + SCRIPT
    assert _run_env(dict(os.environ), qs_first) == _run_default()


def test_the_first_compile_says_what_it_does(tmp_path, monkeypatch, capsys):
    """A new machine's first command compiles the kernels it needs for about a minute: it says so
    at once, and how long it took, instead of sitting silent."""
    import pickle
    import subprocess

    from vertexflow.engine import _jit

    def fake_fill(cmd, env=None, **kw):  # the filling process, without its two minutes
        Path(cmd[-1]).write_bytes(pickle.dumps([("vertexflow.engine.kernels", "step_batches", ())]))
        return subprocess.CompletedProcess(cmd, 0, "", "")

    monkeypatch.setattr(subprocess, "run", fake_fill)
    assert _jit._fill(tmp_path) == [("vertexflow.engine.kernels", "step_batches", ())]
    err = capsys.readouterr().err
    assert "compiling the kernels of a driven run on the sphere for this CPU, once" in err
    assert "compiled in" in err
    # the next command finds them: not a word
    assert _jit._fill(tmp_path) and capsys.readouterr().err == ""

"""Errors carry what the raising site knew as data (cell, vertex, step, time), and keep it
across processes."""

import importlib.util
import pickle
import sys
from pathlib import Path

import numpy as np
import pytest

import vertexflow as vf
from vertexflow.errors import UnstableError
from vertexflow.runs.runner import check_state
from vertexflow.engine.simulation import Simulation

ROOT = Path(__file__).resolve().parents[1]


def test_unstable_error_keeps_its_fields_through_pickling():
    err = UnstableError("cell 61 (3 sides; ...) inverted", "crushed", cell=61, step=150, time=1.5)
    back = pickle.loads(pickle.dumps(err))
    assert type(back) is UnstableError and str(back) == str(err)
    assert (back.cause, back.cell, back.vertex, back.bond, back.step, back.time) == ("crushed", 61, None, None, 150, 1.5)
    bond = pickle.loads(pickle.dumps(UnstableError("bond 7 collapsed", bond=7)))
    assert bond.bond == 7 and bond.cell is None
    # The message alone, as before: every field None.
    old = pickle.loads(pickle.dumps(UnstableError("a cell folded")))
    assert (old.cause, old.cell, old.vertex, old.bond, old.step, old.time) == (None,) * 6


def test_the_message_is_built_from_the_fields():
    err = UnstableError(what="cell 12 inverted (signed area -0.01)", cause="crushed", cell=12, step=30,
                        time=0.3, dt=0.01)
    assert str(err) == ("cell 12 inverted (signed area -0.01) at step 30 (t = 0.3): the time step dt = 0.01 "
                        "is probably too large, or the cell was crushed by strong traction (lower v or kappa)")
    assert (err.what, err.cell, err.step, err.time, err.dt) == ("cell 12 inverted (signed area -0.01)", 12, 30,
                                                                0.3, 0.01)
    back = pickle.loads(pickle.dumps(err))
    assert str(back) == str(err)
    assert {k: getattr(back, k) for k in vars(err)} == vars(err)
    # An explanation of its own replaces the cause's; no cause, no explanation; a place only as known.
    assert str(UnstableError(what="bond 7 collapsed", why="it had no room", bond=7, step=3)) == \
        "bond 7 collapsed at step 3: it had no room"
    assert str(UnstableError(what="vertex 5 left the sphere", vertex=5, time=2.0)) == "vertex 5 left the sphere at t = 2"
    # A whole message, structured or not, is kept exactly.
    whole = "non-finite velocity at step 4 (t = 0.04): the time step dt = 0.01 is probably too large"
    assert str(UnstableError(whole, "nonfinite", step=4, time=0.04)) == whole
    with pytest.raises(TypeError):
        UnstableError()


def _collapse():
    """Seed 104: a triangle of area 0.036 shrinks under Lambda = 0.2 and turns over at t = 1.5
    (tests/runs/test_conventions.py)."""
    t = vf.sphere_tissue(100, 104, Lambda=0.2)
    sim = Simulation(t, kappa=0.01, v=0.1, dt=0.01, l_T1=0.04, t1_ratio=1.25, record_stride=10 ** 6)
    with pytest.raises(UnstableError) as err:
        sim.advance(500, active=False)
    return sim, err.value


def test_a_real_collapse_names_its_cell_step_and_time():
    sim, err = _collapse()
    assert err.cell == 61 and err.cause == "crushed" and err.vertex is None
    assert err.step == sim.step and err.time == pytest.approx(sim.time)
    msg = str(err)
    assert msg.startswith(f"cell {err.cell} (3 sides; area 0.0356 at t = 0)")
    assert f"at step {err.step}" in msg
    back = pickle.loads(pickle.dumps(err))
    assert (back.cell, back.step, back.time, back.cause, str(back)) == (61, err.step, err.time, "crushed", msg)


def test_non_finite_velocity_names_its_step():
    t = vf.sphere_tissue(50, seed=1)
    t.traction[3] = np.nan
    with pytest.raises(UnstableError, match="non-finite velocity at step 0") as err:
        Simulation(t, dt=0.01, kappa=0.01, v=0.01, l_T1=0.002).advance(5)
    assert (err.value.cause, err.value.step, err.value.time, err.value.cell) == ("nonfinite", 0, 0.0, None)


def _sim():
    return Simulation(vf.sphere_tissue(40, 2), kappa=0.01, v=0.01, dt=0.02, l_T1=0.002)


def test_the_validator_names_the_vertex_or_cell():
    sim = _sim()
    sim.tissue.vertices[5] *= 1.01
    with pytest.raises(UnstableError, match="vertex 5 left the sphere") as err:
        check_state(sim)
    assert (err.value.vertex, err.value.cell, err.value.step, err.value.time) == (5, None, 0, 0.0)
    sim = _sim()
    sim.tissue.traction[7] = np.nan
    with pytest.raises(UnstableError, match="non-finite traction of cell 7") as err:
        check_state(sim)
    assert (err.value.cell, err.value.vertex) == (7, None)
    sim = _sim()
    sim.tissue.vertices[11, 0] = np.inf
    with pytest.raises(UnstableError, match="non-finite vertices of vertex 11") as err:
        check_state(sim)
    assert (err.value.vertex, err.value.cell) == (11, None)
    sim = _sim()
    t = sim.tissue
    cyc = t.cell_vertices[4, : t.cell_sides[4]]
    a, b = t.vertices[cyc[1]].copy(), t.vertices[cyc[2]].copy()
    t.vertices[cyc[1]], t.vertices[cyc[2]] = b, a
    with pytest.raises(UnstableError, match=r"cell \d+ (self-intersects|inverted)") as err:
        check_state(sim)
    assert str(err.value).startswith(f"cell {err.value.cell} ")


def test_the_initial_tissue_study_reads_the_cell_from_the_error():
    spec = importlib.util.spec_from_file_location("vertexflow_initial_tissues_study",
                                                  ROOT / "experiments" / "initial_tissues.py")
    mod = importlib.util.module_from_spec(spec)
    sys.modules[spec.name] = mod
    spec.loader.exec_module(mod)
    job = {"source": "voronoi", "points": "voronoi", "lloyd_steps": 1, "n_cells": 100, "seed": 104,
           "Lambda": 0.2, "setting": "authors"}
    out = mod.relax_one(job)
    assert out["stopped"]["cell"] == 61 and out["stopped"]["sides"] == 3
    assert out["stopped"]["area0"] == pytest.approx(0.0356, abs=5e-5)


def test_an_interrupted_run_keeps_its_signal_through_pickling():
    import pickle
    import signal

    from vertexflow.errors import RunInterrupted

    e = pickle.loads(pickle.dumps(RunInterrupted("stopped by SIGTERM at t = 3", signal.SIGTERM)))
    assert isinstance(e, RunInterrupted) and e.signal == signal.SIGTERM and str(e) == "stopped by SIGTERM at t = 3"

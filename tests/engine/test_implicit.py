"""Implicit steps (``dt_mode = "implicit"``, ``engine.implicit``): the elastic ramp, fallback to the
explicit moves, and runs cut into calls or resumed from a state bit for bit."""

import numpy as np
import pytest

from vertexflow.engine import dynamics as dyn
from vertexflow.engine import implicit as im
from vertexflow.engine.mesh import periodic_tissue, sphere_tissue
from vertexflow.engine.simulation import Simulation

DT = 0.01
CAP = 0.1 / 1.1


@pytest.fixture(scope="module")
def relaxed():
    """A 60-cell sphere at rest (MODEL.md's Lambda = 0.1), its tractions zero."""
    sim = Simulation(sphere_tissue(60, 4, points="lloyd"), kappa=0.01, v=0.0, dt=0.02, l_T1=0.002,
                     record_stride=100, dt_cap=CAP)
    sim.advance(int(200 / 0.02), active=False)
    return sim.tissue


def driven(tissue, *, v=1e-3, record=500, tol=None, cap=CAP, kappa=0.01):
    return Simulation(tissue, kappa=kappa, v=v, dt=DT, l_T1=0.002, record_stride=record,
                      dt_cap=cap, implicit_tol=tol)


def force_evaluations(sim: Simulation, implicit_moves: int) -> int:
    """Forces computed: the implicit solver's (velocities and residuals), two cell passes for each
    implicit move (``move_prescribed``), one for each explicit move."""
    moves = int(sim.counters[dyn.C_MOVES])
    return sim.implicit.n_forces + 2 * implicit_moves + (moves - implicit_moves)


def test_elastic_ramp_matches_fixed_steps_with_far_fewer_forces(relaxed):
    """A quiet elastic ramp (v t = 0.02, far below yielding): F(t) of the implicit steps equals the
    fixed steps' to 1e-3 of F (the licence asks <F> to 1 %), with at least 20 times fewer force
    evaluations."""
    n = 20_000  # 200 time units, a sample every 5
    fixed = Simulation(relaxed, kappa=0.01, v=1e-4, dt=DT, l_T1=0.002, record_stride=500)
    a = fixed.advance(n).series
    sim = driven(relaxed, v=1e-4, tol=1e-4)
    b = sim.advance(n).series
    np.testing.assert_array_equal(a[:, 0], b[:, 0])  # the same recording grid
    rise = a[-1, 2] - a[0, 2] + 1e-300
    assert rise > 0
    assert np.abs(a[:, 2] - b[:, 2]).max() <= 1e-3 * abs(a[-1, 2])
    be = sim.implicit
    implicit_moves = be.n_accepted
    assert implicit_moves > 0
    assert force_evaluations(sim, implicit_moves) * 20 <= n
    assert int(sim.counters[dyn.C_T1]) == int(fixed.counters[dyn.C_T1]) == 0


def test_a_step_that_cannot_converge_falls_back_to_explicit_moves(relaxed, monkeypatch):
    """With Newton allowed no iteration every implicit step fails: the run goes on with the adaptive
    explicit moves, bit for bit the adaptive run, and the solver says why it fell back."""
    monkeypatch.setattr(im, "NEWTON_MAX", 0)
    n = 4000
    ref = driven(relaxed, v=1e-3)
    a = ref.advance(n)
    sim = driven(relaxed, v=1e-3, tol=1e-4)
    b = sim.advance(n)
    np.testing.assert_array_equal(a.series, b.series)
    np.testing.assert_array_equal(ref.tissue.vertices, sim.tissue.vertices)
    be = sim.implicit
    assert be.n_accepted == 0 and be.n_rejected > 0
    assert any("Newton" in r for r in be.reasons)
    assert "fell back" in be.summary()


def test_implicit_run_cut_into_calls_and_resumed_from_its_state_is_the_same(relaxed):
    """Cut at recording steps, through ``get_state``/``from_state``: bit for bit."""
    n, rs = 6000, 500
    whole = driven(relaxed, v=5e-3, record=rs, tol=1e-4)
    a = whole.advance(n)
    first = driven(relaxed, v=5e-3, record=rs, tol=1e-4)
    b1 = first.advance(2 * rs)
    state = first.get_state()
    assert float(state["implicit_tol"]) == 1e-4
    again = Simulation.from_state(state, relaxed.geometry)
    assert again.implicit_tol == 1e-4
    b2 = again.advance(n - 2 * rs)
    np.testing.assert_array_equal(a.series, np.concatenate([b1.series, b2.series]))
    np.testing.assert_array_equal(whole.tissue.vertices, again.tissue.vertices)
    np.testing.assert_array_equal(whole.tissue.traction, again.tissue.traction)
    assert whole.implicit.n_accepted > 0


def test_flat_box_elastic_ramp():
    t = periodic_tissue(40, 3, points="lloyd")
    sim = Simulation(t, kappa=0.01, v=0.0, dt=0.02, l_T1=0.002, record_stride=100, dt_cap=CAP)
    sim.advance(int(200 / 0.02), active=False)
    t = sim.tissue
    fixed = Simulation(t, kappa=0.01, v=1e-4, dt=DT, l_T1=0.002, record_stride=500)
    a = fixed.advance(10_000).series
    imp = driven(t, v=1e-4, record=500, tol=1e-4)
    b = imp.advance(10_000).series
    assert np.abs(a[:, 2] - b[:, 2]).max() <= 1e-3 * abs(a[-1, 2])
    assert imp.implicit.n_accepted > 0


def test_implicit_needs_adaptive_moves_and_a_positive_tolerance(relaxed):
    with pytest.raises(ValueError, match="dt_cap"):
        Simulation(relaxed, kappa=0.01, v=1e-3, dt=DT, l_T1=0.002, implicit_tol=1e-4)
    with pytest.raises(ValueError, match="positive"):
        driven(relaxed, tol=-1.0)

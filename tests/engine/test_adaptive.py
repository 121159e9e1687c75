"""Adaptive time steps (``dt_mode = "adaptive"``): the controller, the recording grid, the
elastic loading and the spring identity, T1s that are never stepped over, and resume."""

import numpy as np
import pytest

import vertexflow as vf
from vertexflow.engine import dynamics as dyn
from vertexflow.errors import ConfigError
from vertexflow.runs.runner import resume_run, run_simulation
from vertexflow.engine.mesh import validate
from vertexflow.engine.simulation import Simulation

from ..flat import honeycomb
from ..runs.test_checkpoint import assert_same_run

CAP = 0.0909  # the default cap at Lambda = 0.1


@pytest.fixture(scope="module")
def relaxed():
    """A relaxed 60-cell sphere (fixed steps), the start of every driven test here."""
    sim = Simulation(vf.sphere_tissue(60, seed=2, points="lloyd"), kappa=0.01, v=1e-3, dt=0.01, l_T1=0.002)
    sim.advance(3000, active=False)
    return sim.tissue.copy()


# ----------------------------------------------------------------------------- controller

def test_controller_bounds():
    dt, lt1 = 0.01, 0.002
    # At rest only the cap counts: the short bonds' stiffness is taken implicitly.
    assert dyn.adaptive_moves(0.0, dt, CAP, lt1) == 9
    assert dyn.LAM_H_MAX == 2 * dyn.STIFF_SHARE == 1.4
    # Speeds: 2 u h <= l_T1.
    u = 0.03
    assert dyn.adaptive_moves(u * u, dt, CAP, lt1) == int(lt1 / (2 * u) / dt)  # 3
    assert dyn.adaptive_moves(0.1 ** 2, dt, CAP, lt1) == 1  # at u = Lambda: the fixed dt
    assert dyn.adaptive_moves(100.0, dt, CAP, lt1) == 1  # never below dt
    for u2 in (1e-8, 1e-4, 1e-2):
        h = dyn.adaptive_moves(u2, dt, CAP, lt1) * dt
        if h > dt:
            assert 2 * np.sqrt(u2) * h <= lt1 * (1 + 1e-9) and h <= CAP


def _pair(l, u_i, u_j):
    """Two vertices of one bond of length ``l`` along x on the flat sheet, with velocities."""
    from vertexflow.engine.geometry import PeriodicBox

    X = np.array([[1.0, 1.0, 0.0], [1.0 + l, 1.0, 0.0]])
    U = np.array([u_i, u_j], dtype=float)
    g = PeriodicBox(10.0, 10.0)
    return X, U, np.array([[0, 1]], dtype=np.int32), g


def test_a_short_bond_turns_implicitly_and_keeps_its_mean_and_its_length_motion():
    from vertexflow.engine.kernels import implicit_short_bonds

    lam, h = 0.1, 0.09
    for l in (0.002, 0.005, 0.01):
        X, U, bonds, g = _pair(l, [0.01, 0.03, 0.0], [-0.02, -0.05, 0.0])
        U0 = U.copy()
        implicit_short_bonds(X, U, bonds, g.kind, g.params, h, lam, dyn.LAM_H_MAX)
        lh = 2 * lam * h / l
        # the pair's mean velocity and the relative motion along the bond are kept
        np.testing.assert_allclose(U.sum(0), U0.sum(0), atol=1e-15)
        assert (U[1] - U[0])[0] == pytest.approx((U0[1] - U0[0])[0], abs=1e-15)
        # the turn across it is divided by 1 + lambda h: linearly implicit Euler
        assert (U[1] - U[0])[1] == pytest.approx((U0[1] - U0[0])[1] / (1 + lh), rel=1e-12)
    # a bond whose mode is stable explicitly at this step is left alone
    X, U, bonds, g = _pair(1.0, [0.01, 0.03, 0.0], [-0.02, -0.05, 0.0])
    U0 = U.copy()
    assert implicit_short_bonds(X, U, bonds, g.kind, g.params, h, lam, dyn.LAM_H_MAX) == 0.0
    np.testing.assert_array_equal(U, U0)


def test_the_stiffest_mode_is_the_shortest_bonds_turn_and_the_steps_stay_stable_on_it(relaxed):
    # The controller's stiffness bound rests on this: the largest eigenvalue of the Hessian of W
    # is the turning mode of the shortest bond, 2 Lambda / l_min (power iteration on finite
    # differences of the gradient, tangent to the sphere), so a step of STIFF_SHARE l_min /
    # Lambda is within the explicit stability limit 2 / lambda_max with room to spare.
    from vertexflow.engine.energy import energy_gradient_kernel

    # One bond of the relaxed tissue shortened to 0.005 about its middle, as a bond in the
    # pseudo-gap is (the Hessian does not need a state at rest). Measured in a flowing N = 200
    # tissue at v = 2e-4 over 40 states: lambda_max (0.975 to 1.07) 2 Lambda / l_min.
    t = relaxed.copy()
    g = t.geometry
    b = int(np.argmin(t.bond_lengths()))
    i, j = t.bonds[b]
    mid, e = 0.5 * (t.vertices[i] + t.vertices[j]), t.vertices[j] - t.vertices[i]
    e /= np.linalg.norm(e)
    X = t.vertices.copy()
    X[i], X[j] = mid - 0.0025 * e, mid + 0.0025 * e
    X = g.put_back(X)
    l_min = float(np.linalg.norm(X[j] - X[i]))
    assert l_min == pytest.approx(0.005, rel=1e-3)

    def grad(Y):
        out = np.zeros_like(Y)
        energy_gradient_kernel(Y, t.cell_vertices, t.cell_sides, g.kind, g.params, t.K, t.A0, t.Lambda, out,
                               np.zeros((t.n_cells, 3)), np.zeros(t.n_cells),
                               np.zeros((4, t.cell_vertices.shape[1], 3)))
        return out

    n = X / np.linalg.norm(X, axis=1, keepdims=True)

    def tangent(w):
        return w - (w * n).sum(1)[:, None] * n

    w = tangent(np.random.default_rng(0).normal(size=X.shape))
    w /= np.linalg.norm(w)
    for _ in range(300):
        Hw = tangent((grad(X + 1e-7 * w) - grad(X - 1e-7 * w)) / 2e-7)
        lam_max = float((w * Hw).sum())
        w = Hw / np.linalg.norm(Hw)
    assert lam_max == pytest.approx(2 * t.Lambda / l_min, rel=0.1)  # 0.969
    # Explicitly, the largest step that keeps the mode decaying by 40 % per step is
    # STIFF_SHARE l_min / Lambda; beyond it (lambda h > LAM_H_MAX) the bond turns implicitly.
    h = dyn.STIFF_SHARE * l_min / t.Lambda
    assert abs(1 - lam_max * h) <= 0.6


def test_steps_at_the_cap_relax_a_tissue_with_a_very_short_bond(relaxed):
    # A bond of 0.005 turned off its rest direction: its mode has lambda = 40, so explicit
    # steps at the cap (h = 0.09, lambda h = 3.6) would amplify the turn 2.6-fold per step.
    # With the implicit turn the passive relaxation goes at the cap and W only falls.
    t = relaxed.copy()
    b = int(np.argmin(t.bond_lengths()))
    i, j = t.bonds[b]
    mid, e = 0.5 * (t.vertices[i] + t.vertices[j]), t.vertices[j] - t.vertices[i]
    e /= np.linalg.norm(e)
    n = mid / np.linalg.norm(mid)
    side = np.cross(n, e)
    t.vertices[i] = mid - 0.0025 * e - 0.001 * side
    t.vertices[j] = mid + 0.0025 * e + 0.001 * side
    t.vertices[:] = t.geometry.put_back(t.vertices)
    sim = Simulation(t, kappa=0.01, v=1e-3, dt=0.01, l_T1=0.002, dt_cap=CAP, record_stride=10 ** 6)
    W = [sim.sample(active=False)[0]]
    turn = []
    for _ in range(40):
        sim.advance(10 ** 5, active=False, max_moves=1)
        W.append(sim.sample(active=False)[0])
        x = sim.tissue.vertices
        d = x[j] - x[i]
        turn.append(abs(float(d @ side)) / np.linalg.norm(d))
    assert sim.step >= 40 * 8  # moves of 8 and 9 base steps: the cap, not the bond, sets them
    assert np.all(np.diff(W) <= 1e-12)
    # The same relaxation at the fixed dt (explicitly stable: lambda dt = 0.4) turns the bond
    # the same way.
    ref = Simulation(t, kappa=0.01, v=1e-3, dt=0.01, l_T1=0.002, record_stride=10 ** 6)
    ref.advance(sim.step, active=False)
    x = ref.tissue.vertices
    d = x[j] - x[i]
    # measured: 0.10 at the start, 0.005397 against 0.005381, positions within 5e-5
    assert turn[-1] < 0.1 * turn[0]
    assert turn[-1] == pytest.approx(abs(float(d @ side)) / np.linalg.norm(d), abs=0.01 * turn[0])
    np.testing.assert_allclose(sim.tissue.vertices, ref.tissue.vertices, atol=5e-4)


def test_config_options_and_errors():
    cfg = vf.make_config(dt_mode="adaptive").resolved()
    assert cfg.dt_cap == pytest.approx(0.1 / 1.1)
    assert vf.make_config().resolved().dt_cap is None
    for kw, words in ((dict(dt_cap=0.05), "dt_mode = 'adaptive'"),
                      (dict(dt_mode="adaptive", dt_cap=0.005), "between dt"),
                      (dict(dt_mode="adaptive", dt_cap=0.5), "stability bound"),
                      (dict(dt_mode="adaptive", driver="quasistatic"), "quasistatic"),
                      (dict(dt_mode="sometimes"), "dt_mode")):
        with pytest.raises(ConfigError, match=words):
            vf.make_config(**kw)


# ------------------------------------------------------------------------------- dynamics

def test_samples_land_on_the_recording_grid_and_steps_grow(relaxed):
    sim = Simulation(relaxed, kappa=0.01, v=1e-3, dt=0.01, l_T1=0.002, record_stride=37, dt_cap=CAP)
    out = sim.advance(3700)
    assert sim.step == 3700
    np.testing.assert_array_equal(out.series[:, 0], np.arange(1, 101) * 37 * 0.01)
    # Slow elastic loading: most moves span several base steps.
    assert sim.counters[dyn.C_MOVES] < 3700 / 4


def test_elastic_loading_follows_the_fixed_step_curve(relaxed):
    """Without T1s the adaptive run follows the fixed-step loading curve (the lag of a
    quasistatic drift does not depend on the step), with F ~ kappa v t."""
    runs = {}
    for cap in (None, CAP):
        sim = Simulation(relaxed, kappa=0.01, v=1e-3, dt=0.01, l_T1=0.002, record_stride=100, dt_cap=cap)
        runs[cap] = sim, sim.advance(50_000).series
    (fs, a), (ad, b) = runs[None], runs[CAP]
    assert fs.counters[dyn.C_T1] == ad.counters[dyn.C_T1] == 0
    assert ad.counters[dyn.C_MOVES] < 50_000 / 5
    np.testing.assert_array_equal(a[:, 0], b[:, 0])
    assert np.abs(a[:, 2] - b[:, 2]).max() <= 1e-3 * np.abs(a[:, 2]).max()
    # F = kappa v t to within 5 % once the first transient has passed (5 % at v t = 0.1,
    # 1.4 % at v t = 0.5).
    vt = b[:, 1]
    assert np.all(np.abs(b[vt >= 0.2, 2] / (0.01 * vt[vt >= 0.2]) - 1) < 0.05)


def test_the_spring_identity_holds_exactly_with_adaptive_steps():
    """Flat sheet, polarities fixed (re-projected only), no T1s:
    F = kappa v t - kappa <p . (Xc - Xc(0))> to rounding, however long the steps."""
    rest = Simulation(honeycomb(6, 6, noise=0.05, seed=3), kappa=0.01, v=0.0, dt=0.02, l_T1=0.002)
    rest.advance(5000, active=False)
    t0 = rest.tissue
    sim = Simulation(t0, kappa=0.01, v=1e-3, dt=0.01, l_T1=0.002, record_stride=100, dt_cap=CAP,
                     polarity_transport="project")
    p, xc0, f0 = t0.polarity.copy(), t0.centres(), t0.traction.mean()
    for _ in range(5):
        out = sim.advance(4000)
        t = sim.tissue
        d = np.array([t.geometry.displacement(a, b) for a, b in zip(xc0, t.centres())])
        rhs = f0 + 0.01 * out.series[-1, 1] - 0.01 * np.mean(np.sum(p * d, axis=1))
        assert t.traction.mean() == pytest.approx(rhs, rel=1e-9, abs=1e-15)
    assert sim.counters[dyn.C_T1] == 0 and sim.counters[dyn.C_MOVES] < 20_000 / 4


def test_no_bond_steps_through_zero_length_without_a_t1(relaxed):
    """Move by move through a driven run with T1s: every bond that was not flipped keeps its
    direction (a bond that stepped through zero length would reverse), and moves do span
    several base steps between the avalanches."""
    sim = Simulation(relaxed, kappa=0.01, v=5e-2, dt=0.01, l_T1=0.002, record_stride=50, dt_cap=CAP)
    t = sim.tissue
    g = t.geometry
    spans = []
    n_t1 = 0
    while sim.step < 40_000:
        d0 = g.displacement(t.vertices[t.bonds[:, 0]], t.vertices[t.bonds[:, 1]])
        s0 = sim.step
        out = sim.advance(40_000 - sim.step, max_moves=1)
        spans.append(sim.step - s0)
        flipped = np.unique(out.events[:, 1]) if len(out.events) else np.array([], int)
        n_t1 += len(flipped)
        d1 = g.displacement(t.vertices[t.bonds[:, 0]], t.vertices[t.bonds[:, 1]])
        keep = np.ones(t.n_bonds, bool)
        keep[flipped] = False
        assert np.all(np.einsum("ij,ij->i", d0[keep], d1[keep]) > 0), sim.step
    assert n_t1 >= 20
    assert max(spans) >= 5 and min(spans) == 1
    validate(t)


def test_a_run_cut_into_calls_at_recording_steps_is_the_same(relaxed):
    one = Simulation(relaxed, kappa=0.01, v=5e-2, dt=0.01, l_T1=0.002, record_stride=40, dt_cap=CAP)
    a = one.advance(30_000)
    two = Simulation(relaxed, kappa=0.01, v=5e-2, dt=0.01, l_T1=0.002, record_stride=40, dt_cap=CAP)
    parts = [two.advance(n) for n in (40, 12_000, 8000, 9960)]
    np.testing.assert_array_equal(a.series, np.concatenate([p.series for p in parts]))
    np.testing.assert_array_equal(a.events, np.concatenate([p.events for p in parts]))
    np.testing.assert_array_equal(one.tissue.vertices, two.tissue.vertices)
    assert one.counters[dyn.C_T1] > 0


# --------------------------------------------------------------------------------- runner

SMALL = dict(n_cells=40, seed=5, dt=0.02, relax=2.0, v=0.01, until=1.0, record_every=0.04,
             snapshot_every=30.0, dt_mode="adaptive")


def test_resume_is_bit_identical_with_adaptive_steps(tmp_path):
    ref = tmp_path / "ref"
    run_simulation(vf.make_config(**SMALL), ref)
    out = tmp_path / "cut"
    # 50.03 is not a recording time: the stop moves up to the next one.
    run_simulation(vf.make_config(**SMALL), out, stop_at=50.03, checkpoint_every=1e-6)
    resume_run(out)
    assert_same_run(vf.open_run(ref), vf.open_run(out))
    st = vf.open_run(ref).status["status"]
    assert st["moves"] < st["steps"]


def test_bench_protocol_times_both_modes_side_by_side():
    from vertexflow.study.benchmark import bench_protocol

    fixed, adaptive = bench_protocol(n_cells=40, until=0.1, relax=10.0)
    assert (fixed["mode"], adaptive["mode"]) == ("fixed", "adaptive")
    assert fixed["steps"] == adaptive["steps"] == 50_000 and fixed["moves"] == fixed["steps"]
    assert adaptive["moves"] < fixed["moves"] / 3
    assert fixed["speedup"] == 1.0 and adaptive["speedup"] == pytest.approx(fixed["core_s"] / adaptive["core_s"])
    assert adaptive["F_end"] == pytest.approx(fixed["F_end"], rel=1e-2)

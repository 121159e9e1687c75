import numpy as np
import pytest

import vertexflow as vf
from vertexflow.engine.simulation import Simulation, concat_chunks


@pytest.fixture(scope="module")
def relaxed():
    t = vf.sphere_tissue(100, 6)
    sim = Simulation(t, kappa=0.01, v=0.0, dt=0.02, l_T1=0.002, record_stride=100)
    sim.advance(20000, active=False)  # 400 time units: mean speed down 1e4-fold
    return sim.tissue.copy()


def test_passive_relaxation_decreases_the_energy():
    t = vf.sphere_tissue(80, 1)
    sim = Simulation(t, kappa=0.01, v=0.0, dt=0.005, l_T1=0.002, record_stride=20)
    sim.record(active=False)
    W = sim.advance(4000, active=False).series[:, 3]
    # Gradient flow: W decreases between samples (T1s release energy too).
    assert np.all(np.diff(W) <= 1e-12)
    assert W[-1] < W[0]


@pytest.mark.parametrize("dt", [0.01, 0.02])
def test_elastic_loading_F_equals_kappa_v_t(relaxed, dt):
    kappa, v = 0.01, 1e-2
    sim = Simulation(relaxed, kappa=kappa, v=v, dt=dt, l_T1=0.002, record_stride=25)
    sim.record()
    X0 = relaxed.centres()
    p0 = relaxed.polarity.copy()
    out = sim.advance(int(round(10 / dt)))  # v t = 0.1
    t, F = out.series[:, 0], out.series[:, 2]
    np.testing.assert_allclose(F[1:], kappa * v * t[1:], rtol=0.03)
    # Spring identity: F - kappa v t = -kappa < p . (Xc(t) - Xc(0)) > (p nearly constant here).
    disp = sim.tissue.centres() - X0
    rhs = -kappa * np.mean(np.sum(p0 * disp, axis=1))
    lhs = F[-1] - kappa * v * t[-1]
    assert lhs == pytest.approx(rhs, rel=0.05, abs=1e-9)
    assert lhs < 0  # the tissue yields a little along the traction: F lags behind kappa v t


def test_runs_are_deterministic_and_independent_of_chunking(relaxed):
    a = Simulation(relaxed, kappa=0.05, v=0.01, dt=0.02, l_T1=0.04, record_stride=10)
    b = Simulation(relaxed, kappa=0.05, v=0.01, dt=0.02, l_T1=0.04, record_stride=10)
    ca = a.advance(3000)
    parts = [b.advance(n) for n in (7, 993, 1, 1999)]
    np.testing.assert_array_equal(a.tissue.vertices, b.tissue.vertices)
    np.testing.assert_array_equal(a.tissue.traction, b.tissue.traction)
    np.testing.assert_array_equal(ca.series, np.concatenate([p.series for p in parts]))
    np.testing.assert_array_equal(ca.events, np.concatenate([p.events for p in parts]))


def test_too_large_a_step_stops_with_unstable_error():
    t = vf.sphere_tissue(100, 3)
    sim = Simulation(t, kappa=0.01, v=1e-3, dt=0.6, l_T1=0.002, record_stride=10)
    with pytest.raises(vf.UnstableError, match="step"):
        sim.advance(200, active=False)
    assert np.all(np.isfinite(sim.tissue.vertices))  # the state is the last one integrated


def test_bond_lengths_are_recorded_at_the_end_of_each_decrease(relaxed):
    sim = Simulation(relaxed, kappa=0.05, v=0.002, dt=0.02, l_T1=0.04, record_stride=5)
    F = [0.0, 2.0, 1.5, 1.2, 1.3, 1.0, 1.1, 1.1, 0.9, 1.4]
    for k, f in enumerate(F):
        sim.step = 5 * k
        sim.tissue.traction[:] = f
        sim.tissue.vertices[0] *= 1.0 + 1e-3 * k  # make each sample's bond lengths distinct
        sim.record(active=True)
    out = sim.drain()
    # Decreases end at samples 3 (1.2), 5 (1.0) and 8 (0.9).
    np.testing.assert_array_equal(out.bond_length_steps, [15, 25, 40])
    assert out.bond_lengths.dtype == np.float32 and out.bond_lengths.shape == (3, relaxed.n_bonds)
    assert len({tuple(r) for r in out.bond_lengths}) == 3
    np.testing.assert_allclose(out.series[:, 2], F)


@pytest.mark.parametrize("cap", [None, 0.05], ids=["fixed", "adaptive"])
def test_the_overflow_batches_change_the_speed_never_the_result(cap):
    # After a flip the four cells move to overflow batches and only the batches they left and
    # joined are redone; a full rebuild comes when the overflow is full. Every capacity (0: a
    # rebuild at every flip; 16: a rebuild every few flips; 10 000: never) gives the same run.
    from vertexflow.engine import kernels

    # The work arrays are kept between calls: the run is also cut into calls here.
    t = vf.sphere_tissue(300, seed=4, points="lloyd")
    runs = []
    for cells in (-1, 0, 16, 10_000):
        sim = Simulation(t, kappa=0.01, v=0.05, dt=0.005, l_T1=0.04, record_stride=50, dt_cap=cap)
        sim.overflow_cells = cells
        out = [sim.advance(n) for n in ((4000,) if cells == -1 else (1000, 50, 2950))]
        runs.append((sim, concat_chunks(out)))
    (a, oa) = runs[0]
    # Enough flips to fill the default capacity several times over.
    assert 4 * a.counters[0] > 2 * kernels.overflow_share(t.n_cells)
    for b, ob in runs[1:]:
        for name in ("vertices", "polarity", "traction", "cell_vertices", "vertex_cells", "bonds"):
            np.testing.assert_array_equal(getattr(a.tissue, name), getattr(b.tissue, name), err_msg=name)
        np.testing.assert_array_equal(oa.series, ob.series)
        np.testing.assert_array_equal(oa.events, ob.events)
        np.testing.assert_array_equal(a.counters, b.counters)

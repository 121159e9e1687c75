"""The fused step kernels (``vertexflow.kernels``) against the readable reference kernels.

One step of the fast path must equal, to rounding, the composition of the reference kernels
(``energy_gradient_kernel`` + ``add_traction`` + tangent projection + ``corotate_and_load``),
on the sphere and on a flat periodic tissue; and a short run of ``Simulation.advance`` must
follow a step-by-step reference loop, T1 events included.
"""

import numpy as np
import pytest

from vertexflow import kernels as kn
from vertexflow.active import corotate_and_load, reproject_polarity, rotate
from vertexflow.dynamics import velocities
from vertexflow.energy import energy_gradient_kernel
from vertexflow.errors import UnstableError
from vertexflow.mesh import Tissue, periodic_tissue, sphere_tissue, validate
from vertexflow.simulation import Simulation
from vertexflow.topology import T1_DONE, bond_cells, t1_flip


def periodic_voronoi(n_cells: int, seed: int = 0) -> Tissue:
    """Voronoi cells of ``n_cells`` random points in the periodic square box of area N."""
    return periodic_tissue(n_cells, seed)


@pytest.fixture(scope="module")
def tissues():
    sph = sphere_tissue(120, seed=3)
    flat = periodic_voronoi(64, seed=2)
    out = []
    for t in (sph, flat):
        t = t.copy()
        t.traction[:] = np.random.default_rng(5).normal(0.0, 0.1, t.n_cells)
        out.append(t)
    return out


def _reference_step(t, dt, kappa, v, active):
    """One smooth step (no T1) by the reference kernels; returns (F, X, U, polarity, traction)."""
    g = t.geometry
    X = t.vertices.copy()
    V, N = t.n_vertices, t.n_cells
    grad, force, centres, sa = np.zeros((V, 3)), np.zeros((V, 3)), np.zeros((N, 3)), np.zeros(N)
    scratch = np.zeros((4, t.cell_vertices.shape[1], 3))
    energy_gradient_kernel(X, t.cell_vertices, t.cell_sides, g.kind, g.params, t.K, t.A0,
                           t.Lambda, grad, centres, sa, scratch)
    velocities(X, grad, force, t.cell_vertices, t.cell_sides, t.polarity, t.traction, g.kind,
               g.params, active)
    F = -grad
    if active:
        for c in range(N):
            m = t.cell_sides[c]
            F[t.cell_vertices[c, :m]] += t.traction[c] * t.polarity[c] / m
    X_new = g.put_back(X + force * dt)
    U = g.displacement(X, X_new) / dt
    pol, tr = t.polarity.copy(), t.traction.copy()
    corotate_and_load(X, U, t.cell_vertices, t.cell_sides, centres, g.kind, g.params, pol, tr,
                      kappa, v, dt, active)
    return F, X_new, U, pol, tr


def _fast_step(t, dt, kappa, v, active):
    g = t.geometry
    X = t.vertices.copy()
    V, N = t.n_vertices, t.n_cells
    F, U, X_old = np.zeros((V, 3)), np.zeros((V, 3)), np.zeros((V, 3))
    corners, cellw, fs = kn.fast_buffers(V, N, t.cell_vertices.shape[1])
    kn.perimeter_pass(X, t.bonds, g.kind, g.params, t.Lambda, F)
    bad = kn.cell_pass(X, t.cell_vertices, t.cell_sides, t.polarity, t.traction, g.kind, g.params,
                       t.K, t.A0, active, F, corners, cellw, fs)
    assert bad == -1
    F_copy = F.copy()
    s2 = kn.vertex_pass(X, F, U, X_old, g.kind, g.params, dt)
    assert np.isfinite(s2)
    pol, tr = t.polarity.copy(), t.traction.copy()
    kn.corotate_pass(U, t.cell_vertices, t.cell_sides, corners, cellw, g.kind, g.params, pol, tr,
                     kappa, v, dt, active)
    return F_copy, X, U, pol, tr


@pytest.mark.parametrize("which", [0, 1], ids=["sphere", "periodic"])
@pytest.mark.parametrize("active", [True, False], ids=["active", "relax"])
def test_fused_step_matches_reference(tissues, which, active):
    t = tissues[which]
    ref = _reference_step(t, 0.01, 0.01, 0.05, active)
    fast = _fast_step(t, 0.01, 0.01, 0.05, active)
    for name, a, b in zip(("force", "X", "U", "polarity", "traction"), ref, fast):
        scale = max(np.abs(a).max(), 1e-300)
        assert np.abs(a - b).max() <= 1e-12 * scale, name


def test_rotate_fast_matches_rodrigues():
    rng = np.random.default_rng(0)
    for th in (0.0, 1e-9, 1e-5, 3e-3, 9.9e-3, 1.01e-2, 0.3, 2.0):
        for _ in range(20):
            p = rng.normal(size=3)
            w = rng.normal(size=3)
            w *= th / max(np.linalg.norm(w), 1e-300)
            a = np.array(rotate(*p, *w))
            b = np.array(kn.rotate_fast(*p, *w))
            assert np.abs(a - b).max() <= 2e-15 * np.linalg.norm(p)


def _reference_run(t, n_steps, dt, kappa, v, l_T1, t1_ratio, active):
    """Step-by-step loop of the reference kernels with the T1 rules of ``dynamics``."""
    t = t.copy()
    g = t.geometry
    events = []
    out4 = np.zeros(4, dtype=np.int32)
    for step in range(n_steps):
        _, X, _, pol, tr = _reference_step(t, dt, kappa, v, active)
        t.vertices[:] = X
        t.polarity[:] = pol
        t.traction[:] = tr
        d = g.displacement(t.vertices[t.bonds[:, 0]], t.vertices[t.bonds[:, 1]])
        l2 = np.einsum("ij,ij->i", d, d)
        cand = np.flatnonzero(l2 < l_T1 ** 2)
        cand = cand[np.lexsort((cand, l2[cand]))]
        touched: list[int] = []
        for b in cand:
            assert bond_cells(b, t.bonds, t.vertex_cells, t.cell_vertices, t.cell_sides, out4)
            if any(int(c) in touched for c in out4):
                continue
            code = t1_flip(int(b), t.vertices, t.cell_vertices, t.cell_sides, t.vertex_cells,
                           t.bonds, t.vertex_bonds, g.kind, g.params, t1_ratio * l_T1, out4)
            if code == T1_DONE:
                events.append((step, int(b), *map(int, out4)))
                touched.extend(int(c) for c in out4)
        if touched:
            cells = np.array(touched, dtype=np.int32)
            reproject_polarity(t.vertices, t.cell_vertices, t.cell_sides, g.kind, g.params,
                               t.polarity, cells, len(cells))
    return t, np.array(events, dtype=np.int64).reshape(-1, 6)


@pytest.mark.parametrize("active", [True, False], ids=["active", "relax"])
def test_short_run_matches_reference_loop(active):
    t = sphere_tissue(200, seed=1)
    t.traction[:] = 0.05
    kw = dict(dt=0.01, kappa=0.01, v=0.01, l_T1=0.04, t1_ratio=1.25)
    ref, ref_events = _reference_run(t, 150, active=active, **kw)
    sim = Simulation(t, record_stride=50, **kw)
    chunk = sim.advance(150, active=active)
    assert len(ref_events) > 0
    np.testing.assert_array_equal(chunk.events, ref_events)
    s = sim.tissue
    np.testing.assert_array_equal(s.cell_vertices, ref.cell_vertices)
    for a, b in ((s.vertices, ref.vertices), (s.polarity, ref.polarity), (s.traction, ref.traction)):
        assert np.abs(a - b).max() <= 1e-10 * max(np.abs(b).max(), 1e-300)
    validate(s)


def test_flat_run_matches_reference_loop():
    t = periodic_voronoi(64, seed=2)
    t.traction[:] = 0.05
    kw = dict(dt=0.01, kappa=0.01, v=0.01, l_T1=0.05, t1_ratio=1.25)
    ref, ref_events = _reference_run(t, 100, active=True, **kw)
    sim = Simulation(t, record_stride=50, **kw)
    chunk = sim.advance(100)
    np.testing.assert_array_equal(chunk.events, ref_events)
    d = t.geometry.displacement(ref.vertices, sim.tissue.vertices)
    assert np.abs(d).max() <= 1e-10 * t.geometry.Lx
    assert np.abs(sim.tissue.polarity - ref.polarity).max() <= 1e-10


def test_nonfinite_velocity_leaves_state_unmoved():
    t = sphere_tissue(50, seed=1)
    t.traction[3] = np.nan
    sim = Simulation(t, dt=0.01, kappa=0.01, v=0.01, l_T1=0.002)
    X0 = sim.tissue.vertices.copy()
    with pytest.raises(UnstableError, match="non-finite"):
        sim.advance(5)
    assert sim.step == 0
    np.testing.assert_array_equal(sim.tissue.vertices, X0)


def test_inverted_cell_is_reported():
    t = sphere_tissue(50, seed=1)
    cell = t.cell_vertices[7, : t.cell_sides[7]]
    t.cell_vertices[7, : t.cell_sides[7]] = cell[::-1]  # clockwise: negative signed area
    sim = Simulation(t, dt=0.01, kappa=0.01, v=0.01, l_T1=0.002)
    with pytest.raises(UnstableError, match="cell 7 inverted"):
        sim.advance(3)
    assert sim.step == 0


@pytest.mark.parametrize("which", [0, 1], ids=["sphere", "periodic"])
def test_batched_cell_pass_matches_the_scalar_one(tissues, which):
    t = tissues[which].copy()
    rng = np.random.default_rng(4)
    t.traction[:] = rng.normal(0.05, 0.02, t.n_cells)
    # Cells of several side numbers, some batches partly filled: flip a few short bonds.
    for b in np.argsort(t.bond_lengths())[:3]:
        out4 = np.zeros(4, dtype=np.int32)
        t1_flip(int(b), t.vertices, t.cell_vertices, t.cell_sides, t.vertex_cells, t.bonds,
                t.vertex_bonds, t.geometry.kind, t.geometry.params, 0.05, out4)
    g = t.geometry
    V, N, ms = t.n_vertices, t.n_cells, t.cell_vertices.shape[1]
    corners_a, cellw_a, fs = kn.fast_buffers(V, N, ms)
    corners_b, cellw_b, _ = kn.fast_buffers(V, N, ms)
    Fa, Fb = np.zeros((V, 3)), np.zeros((V, 3))
    bad_a = kn.cell_pass(t.vertices, t.cell_vertices, t.cell_sides, t.polarity, t.traction, g.kind,
                         g.params, t.K, t.A0, True, Fa, corners_a, cellw_a, fs)
    order, batches, cell_off, gv, ca, gbuf, acc = kn.batch_buffers(V, N, ms)
    nb = kn.build_batches(t.cell_vertices, t.cell_sides, order, batches, cell_off, gv)
    assert len(set(batches[:nb, 0])) >= 3  # several side numbers
    bad_b = kn.cell_pass_batched(t.vertices, order, batches, nb, cell_off, gv, t.polarity, t.traction,
                                 g.kind, g.params, t.K, t.A0, True, Fb, corners_b, cellw_b, ca, gbuf, acc)
    assert bad_a == bad_b
    assert np.abs(Fa - Fb).max() <= 1e-13 * np.abs(Fa).max()
    np.testing.assert_allclose(cellw_b, cellw_a, rtol=1e-12, atol=1e-14)
    np.testing.assert_allclose(corners_b, corners_a, rtol=1e-12, atol=1e-14)

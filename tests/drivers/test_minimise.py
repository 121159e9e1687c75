"""Relaxation with frozen tractions: the force is minus the gradient of the enthalpy, FIRE and
overdamped steps reach the same rest, and a driven snapshot is brought to rest."""

import numpy as np
import pytest

import vertexflow as vf
from vertexflow.drivers import minimise as mn
from vertexflow.engine.simulation import Simulation


def _loaded(tissue, f: float, seed: int):
    """``tissue`` relaxed passively, then given tractions of about ``f`` (random signs and sizes)."""
    sim = Simulation(tissue, kappa=0.01, v=0.0, dt=0.02, l_T1=0.002, record_stride=1000)
    sim.advance(5000, active=False)
    t = sim.tissue.copy()
    t.traction[:] = f * np.random.default_rng(seed).uniform(0.5, 1.5, t.n_cells)
    return t


@pytest.fixture(scope="module", params=["sphere", "periodic"])
def network(request):
    make = vf.sphere_tissue if request.param == "sphere" else vf.periodic_tissue
    return _loaded(make(60, 3, numbering="voronoi"), 0.01, 1)  # tractions drawn in this cell order


def _aligned(geometry, A, B):
    """``B - A`` after the rigid motion (rotation on the sphere, translation on the sheet) that
    best brings ``B`` onto ``A``."""
    d = geometry.displacement(A, B)
    if isinstance(geometry, vf.Sphere):
        U, _, Vt = np.linalg.svd(B.T @ A)
        R = U @ Vt
        return B @ R - A
    return d - d.mean(axis=0)


def _at(tissue, X):
    t = tissue.copy()
    t.vertices = X
    return t


def test_the_force_is_minus_the_gradient_of_the_enthalpy(network):
    t = network
    X = np.ascontiguousarray(t.vertices).copy()
    g = t.geometry
    bond, df = 7, 0.03
    buf = (np.zeros_like(X), np.zeros_like(X), np.zeros((t.n_cells, 3)), np.zeros(t.n_cells),
           np.zeros((4, t.cell_vertices.shape[1], 3)))
    mn.net_force(X, t.cell_vertices, t.cell_sides, t.polarity, t.traction, g.kind, g.params, 1.0, 1.0,
                 float(t.Lambda), t.bonds, bond, df, *buf)
    u = buf[1].copy()
    # Along u itself (tangent, zero mode removed: orthogonal to what was removed), dH/de = -|u|^2.
    eps = 1e-6
    Hp = mn.enthalpy(t, g.put_back(X + eps * u), bond, df)
    Hm = mn.enthalpy(t, g.put_back(X - eps * u), bond, df)
    assert (Hp - Hm) / (2 * eps) == pytest.approx(-np.sum(u * u), rel=1e-4)


def test_fire_and_overdamped_steps_reach_the_same_rest(network):
    t = network
    rests = {}
    for method in ("fire", "overdamped"):
        X = np.ascontiguousarray(t.vertices).copy()
        steps, status, _, u = mn.Relaxation(t, method=method, tol=1e-8, max_steps=400_000)(X)
        assert status == mn.CONVERGED and u < 1e-8, (method, steps, mn.STATUS[status], u)
        rests[method] = (X, steps)
    (Xf, nf), (Xo, no) = rests["fire"], rests["overdamped"]
    # The same state: positions to 5e-6 (sqrt(A0) = 1; the residual 1e-8 over the softest
    # stiffness, about 1e-2, allows ~1e-6) once the zero mode, along which the two paths may end
    # a little apart, is taken out (best rigid rotation or translation); the energy W, which
    # that motion leaves alone (the traction term of H does not: p_alpha is fixed in space), to
    # 2e-8 of its 11.5: its gradient at rest, the tractions (0.01), times the positions' 1e-6.
    assert np.abs(_aligned(t.geometry, Xo, Xf)).max() < 5e-6
    W = {k: vf.energy(_at(t, X)) for k, X in (("fire", Xf), ("overdamped", Xo))}
    assert W["fire"] == pytest.approx(W["overdamped"], abs=2e-8)
    assert mn.enthalpy(t, Xf) < mn.enthalpy(t)
    # And FIRE in far fewer force evaluations (counts, not timings).
    assert nf * 5 < no, (nf, no)
    assert mn.residual(t, Xf) < 1e-8


def test_relaxation_stops_on_a_collapsing_bond_and_refuses_bad_steps(network):
    t = network
    L = t.bond_lengths()
    b = int(np.argmin(L))
    X = np.ascontiguousarray(t.vertices).copy()
    # A tension far above what the bond holds: it collapses, and the relaxation says which bond.
    _, status, other, _ = mn.Relaxation(t, l_T1=0.5 * L[b])(X, b, 1.0)
    assert status == mn.TARGET_COLLAPSED and other == b
    with pytest.raises(ValueError, match="dt_max"):
        mn.Relaxation(t, dt=0.05, dt_max=0.01)
    with pytest.raises(ValueError, match="method"):
        mn.Relaxation(t, method="lbfgs")


def test_minimise_goes_through_t1s_to_rest_and_fire_needs_far_fewer_steps():
    from vertexflow.engine.energy import energy
    from vertexflow.engine.mesh import validate
    from vertexflow.drivers.minimise import minimise

    t = vf.sphere_tissue(60, 2, points="voronoi")  # plain Voronoi cells: short bonds collapse
    got = {m: minimise(t, method=m, tol=1e-6, max_steps=2_000_000, l_T1=0.01) for m in ("fire", "overdamped")}
    for m, r in got.items():
        assert r.converged, m
        assert len(r.t1) >= 3, m
        validate(r.tissue)
        assert r.tissue.bond_lengths().min() >= 0.01
        assert mn.residual(r.tissue) < 1e-6
    assert t.bond_lengths().min() < 0.03  # the input is untouched
    f, o = got["fire"], got["overdamped"]
    assert f.steps * 10 < o.steps
    # Different paths may flip different bonds late on: the minima differ, but not by much.
    assert energy(f.tissue) == pytest.approx(energy(o.tissue), rel=0.01)
    assert f.t1[0] == o.t1[0]

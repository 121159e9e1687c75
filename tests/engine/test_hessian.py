"""The Hessian of W (``engine.hessian``) against finite differences of the analytic gradient, on the
sphere, the flat box and the sheared box, and the reduced tangent matrix of the implicit step."""

import numpy as np
import pytest

from vertexflow.drivers.shear import sheared_tissue
from vertexflow.engine import hessian as hs
from vertexflow.engine.energy import energy_and_gradient
from vertexflow.engine.mesh import periodic_tissue, sphere_tissue


def fd_hessian(t, eps=1e-6):
    """Central differences of ``energy``'s gradient, column by column (3V, 3V)."""
    X = t.vertices.copy()
    w = t.copy()
    n = 3 * t.n_vertices
    out = np.zeros((n, n))
    for v in range(t.n_vertices):
        for d in range(3):
            w.vertices = X.copy()
            w.vertices[v, d] += eps
            gp = energy_and_gradient(w)[1].ravel()
            w.vertices[v, d] -= 2 * eps
            gm = energy_and_gradient(w)[1].ravel()
            out[:, 3 * v + d] = (gp - gm) / (2 * eps)
    return out


def assert_hessian_matches(t, planar=False):
    H = hs.energy_hessian(t).toarray()
    fd = fd_hessian(t)
    if planar:  # the flat boxes' z is not a degree of freedom (and W ignores it)
        keep = [i for i in range(H.shape[0]) if i % 3 != 2]
        H, fd = H[np.ix_(keep, keep)], fd[np.ix_(keep, keep)]
    scale = np.abs(fd).max()
    assert np.abs(H - H.T).max() <= 1e-12 * scale
    assert np.abs(H - fd).max() <= 2e-7 * scale, np.abs(H - fd).max() / scale


def shaken(t, amplitude, seed, planar):
    rng = np.random.default_rng(seed)
    d = amplitude * rng.standard_normal(t.vertices.shape)
    if planar:
        d[:, 2] = 0.0
    t = t.copy()
    t.vertices = t.vertices + d
    return t


@pytest.mark.parametrize("seed", [1, 2])
def test_sphere_hessian_matches_finite_differences(seed):
    assert_hessian_matches(shaken(sphere_tissue(40, seed), 0.02, seed, planar=False))


def test_sphere_hessian_with_tilted_triangles():
    # Shaken off the sphere, some centroid triangles tilt into the area's blend (|s| < TILT),
    # where the normal's turn with the centre enters the second derivatives.
    t = shaken(sphere_tissue(60, 3), 0.04, 0, planar=False)
    X = t.vertices
    tilted = 0
    for c in range(t.n_cells):
        m = t.cell_sides[c]
        y = X[t.cell_vertices[c, :m]]
        xc = y.mean(0)
        a = y - xc
        cr = np.cross(a, np.roll(a, -1, 0))
        s = cr @ (xc / np.linalg.norm(xc)) / np.linalg.norm(cr, axis=1)
        tilted += int(np.sum(np.abs(s) < 0.25))
    assert tilted > 0
    assert_hessian_matches(t)


@pytest.mark.parametrize("Lambda", [0.1, 0.2])
def test_flat_hessian_matches_finite_differences(Lambda):
    assert_hessian_matches(shaken(periodic_tissue(30, 2, Lambda=Lambda), 0.03, 4, planar=True), planar=True)


def test_sheared_hessian_matches_finite_differences():
    t = shaken(sheared_tissue(periodic_tissue(30, 5), gamma=0.37), 0.03, 5, planar=True)
    assert t.geometry.params[2] != 0.0  # bonds across the top edge see the Lees-Edwards shift
    assert_hessian_matches(t, planar=True)


@pytest.mark.parametrize("make", [lambda: sphere_tissue(40, 7), lambda: periodic_tissue(30, 7)])
def test_hessian_with_a_bond_near_the_T1_threshold(make):
    t = make()
    planar = t.geometry.kind != 0
    i, j = t.bonds[0]
    d = t.geometry.displacement(t.vertices[i], t.vertices[j])
    # pull both ends towards the midpoint until the bond is 0.003 long (l_T1 = 0.002 near by)
    X = t.vertices.copy()
    shrink = 0.5 * (1 - 0.003 / np.linalg.norm(d))
    X[i] += shrink * d
    X[j] -= shrink * d
    t.vertices = t.geometry.put_back(X)
    d = t.geometry.displacement(t.vertices[i], t.vertices[j])
    assert np.linalg.norm(d) < 0.0035
    assert_hessian_matches(t, planar=planar)


def test_reduced_matrix_is_the_projected_hessian_plus_springs():
    t = shaken(sphere_tissue(30, 1), 0.01, 1, planar=False)
    t.vertices = t.geometry.put_back(t.vertices)
    rng = np.random.default_rng(2)
    p = rng.standard_normal((t.n_cells, 3))
    kappa = 0.3
    g = t.geometry
    V, ms = t.n_vertices, t.cell_vertices.shape[1]
    T = np.zeros((V, 2, 3))
    hs.tangent_bases(t.vertices, g.kind, g.params, T)
    n = t.vertices / np.linalg.norm(t.vertices, axis=1)[:, None]
    assert np.allclose(np.einsum("vij,vkj->vik", T, T), np.eye(2)[None], atol=1e-14)
    assert np.abs(np.einsum("vij,vj->vi", T, n)).max() < 1e-14
    blocks = np.zeros((t.n_cells, 2 * ms, 2 * ms))
    hs.reduced_blocks(t.vertices, t.cell_vertices, t.cell_sides, p, g.kind, g.params, t.K, t.A0, t.Lambda,
                      kappa, T, blocks)
    pat = hs.Pattern(t.cell_vertices, t.cell_sides, V)
    data = np.zeros(pat.nnz)
    hs.scatter_blocks(blocks, pat.where, data)
    J = pat.matrix(data).toarray()
    # the same from the full Hessian: B (3V, N) has p_alpha / M_alpha on each of alpha's vertices
    H = hs.energy_hessian(t).toarray()
    B = np.zeros((3 * V, t.n_cells))
    for c in range(t.n_cells):
        m = t.cell_sides[c]
        for v in t.cell_vertices[c, :m]:
            B[3 * v:3 * v + 3, c] = p[c] / m
    Tm = np.zeros((3 * V, 2 * V))
    for v in range(V):
        Tm[3 * v:3 * v + 3, 2 * v:2 * v + 2] = T[v].T
    expect = Tm.T @ (H + kappa * B @ B.T) @ Tm
    assert np.abs(J - expect).max() <= 1e-12 * np.abs(expect).max()
    assert np.all(J[np.arange(2 * V), np.arange(2 * V)] == data[pat.diag])

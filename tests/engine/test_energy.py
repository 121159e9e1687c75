import numpy as np
import pytest

import vertexflow as vf
from vertexflow.engine.energy import energy_and_gradient
from vertexflow.engine.topology import t1


def reference_energy(t):
    return 0.5 * t.K * np.sum((t.areas() - t.A0) ** 2) + 0.5 * t.Lambda * t.perimeters().sum()


def finite_difference_gradient(t, h=1e-6):
    fd = np.zeros_like(t.vertices)
    work = t.copy()
    for v in range(t.n_vertices):
        for d in range(3):
            x0 = work.vertices[v, d]
            work.vertices[v, d] = x0 + h
            wp = vf.energy(work)
            work.vertices[v, d] = x0 - h
            wm = vf.energy(work)
            work.vertices[v, d] = x0
            fd[v, d] = (wp - wm) / (2 * h)
    return fd


def assert_gradient_matches(t):
    g = vf.energy_gradient(t)
    fd = finite_difference_gradient(t)
    err = np.abs(g - fd).max() / np.abs(g).max()
    assert err < 1e-6, err


def test_energy_matches_cell_sums():
    t = vf.sphere_tissue(80, 2)
    assert vf.energy(t) == pytest.approx(reference_energy(t), rel=1e-12)


@pytest.mark.parametrize("Lambda", [0.0, 0.1, 1.0])
def test_gradient_against_finite_differences(Lambda):
    t = vf.sphere_tissue(40, 11, Lambda=Lambda)
    assert_gradient_matches(t)


def test_gradient_against_finite_differences_after_t1s():
    t = vf.sphere_tissue(40, 12)
    for _ in range(4):
        b = int(np.argmin(t.bond_lengths()))
        t1(t, b, 0.05)
    vf.validate(t)
    assert_gradient_matches(t)


def test_gradient_of_a_flat_periodic_polygon_energy():
    # A flat hexagonal honeycomb perturbed at random, in a periodic box: same kernel, other metric.
    from tests.flat import honeycomb

    t = honeycomb(4, 4, noise=0.05, seed=3)
    assert_gradient_matches(t)


def test_energy_invariant_under_rotation_and_gradient_rotates():
    t = vf.sphere_tissue(60, 4)
    W, g = energy_and_gradient(t)
    a = 0.7
    Rz = np.array([[np.cos(a), -np.sin(a), 0], [np.sin(a), np.cos(a), 0], [0, 0, 1]])
    r = t.copy()
    r.vertices = t.vertices @ Rz.T
    W2, g2 = energy_and_gradient(r)
    assert W2 == pytest.approx(W, rel=1e-12)
    np.testing.assert_allclose(g2, g @ Rz.T, atol=1e-12)


def test_gradient_sums_to_zero():
    # W is translation invariant: the total force vanishes.
    t = vf.sphere_tissue(100, 5)
    assert np.abs(vf.energy_gradient(t).sum(axis=0)).max() < 1e-12


def test_gradient_against_finite_differences_with_a_triangle_tilted_past_the_blend():
    from tests.tilted import tilted_sphere

    t = tilted_sphere()
    assert_gradient_matches(t)
    assert vf.energy(t) == pytest.approx(reference_energy(t), rel=1e-12)  # Tissue.areas: the same weight


def test_the_area_is_continuous_where_a_centroid_triangle_turns_edge_on_on_the_sphere():
    # A vertex pulled through its cell's centre: one centroid triangle goes from positive
    # through edge-on (c.n = 0 at |c| of about 0.14) to inverted. Refining the path around that
    # point shrinks the largest step of a continuous function tenfold, not that of a jump: the
    # plain sign(c.n) |c| jumps there; the weighted area, the energy and the force do not.
    from tests.tilted import pull_vertex, triangle_tilts

    t0 = vf.sphere_tissue(40, 11, numbering="voronoi")  # the path below was chosen on this numbering
    fs = np.linspace(0.8, 1.4, 121)
    s_min = np.array([triangle_tilts(*pull_vertex(t0, f))[0].min() for f in fs])
    assert s_min.max() > 0.5 and s_min.min() < -0.5  # the path crosses the whole blend
    f0 = fs[np.flatnonzero(s_min < 0)[0]]  # just past edge-on

    def along(n):
        out = []
        for f in np.linspace(f0 - 0.01, f0 + 0.01, n):
            t, c = pull_vertex(t0, f)
            s, r = triangle_tilts(t, c)
            v = int(t.cell_vertices[c, 0])
            out.append((vf.energy(t), t.areas()[c], 0.5 * np.sum(np.sign(s) * r), *vf.energy_gradient(t)[v]))
        return np.abs(np.diff(np.array(out), axis=0)).max(axis=0)

    coarse, fine = along(21), along(201)
    W, area, plain, grad = 0, 1, 2, slice(3, 6)
    assert fine[plain] > 0.5 * coarse[plain] > 0.05  # the plain sign jumps: refining does not help
    for k in (W, area):
        assert fine[k] < 0.2 * coarse[k], k
    assert np.all(fine[grad] < 0.2 * coarse[grad] + 1e-12)


def test_the_blend_weight_is_odd_and_twice_continuously_differentiable():
    # h(s) replaces sign(s) for |s| < TILT. Its stiffness (h'') must not jump at the edge of
    # the blend: the cubic of 0.9 jumped there from -3/TILT^2 to 0, and a small triangle sitting
    # at s = 0.249 held relaxations in an oscillation no step size damped.
    from vertexflow.engine.geometry import TILT, tilt_weight

    s = np.linspace(-1.5 * TILT, 1.5 * TILT, 3001)
    h = np.array([tilt_weight(x)[0] for x in s])
    hp = np.array([tilt_weight(x)[1] for x in s])
    np.testing.assert_allclose(h, -h[::-1], atol=1e-15)
    np.testing.assert_array_equal(h[np.abs(s) >= TILT], np.sign(s[np.abs(s) >= TILT]))
    ds = s[1] - s[0]
    np.testing.assert_allclose(np.gradient(h, ds)[1:-1], hp[1:-1], atol=2e-3 * hp.max())
    for edge in (-TILT, TILT):  # h, h', h'' continuous across the edge
        e = 1e-6
        assert abs(tilt_weight(edge - e)[0] - tilt_weight(edge + e)[0]) < 1e-9
        assert abs(tilt_weight(edge - e)[1] - tilt_weight(edge + e)[1]) < 1e-6
        hpp_in = (tilt_weight(np.sign(edge) * (TILT - e))[1] - tilt_weight(np.sign(edge) * (TILT - 2 * e))[1]) / e
        assert abs(hpp_in) < 0.01, hpp_in  # h'' -> 0 from inside, as it is outside (the cubic: 48)
    assert np.all(hp >= 0) and hp.max() == pytest.approx(1.875 / TILT)

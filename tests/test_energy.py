import numpy as np
import pytest

import vertexflow as vf
from vertexflow.energy import energy_and_gradient
from vertexflow.topology import t1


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

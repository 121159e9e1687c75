"""The sheared box (Lees–Edwards): one new space on the flat box's primitives, its shear stress,
and the invariants of a tissue sheared in it (docs/model.md, "The sheared box")."""

import dataclasses

import numpy as np
import pytest

import vertexflow as vf
from vertexflow.engine import spaces
from vertexflow.engine.energy import energy, energy_and_gradient
from vertexflow.engine.mesh import validate
from vertexflow.engine.spaces import PeriodicBox, ShearedBox, flat, sheared
from vertexflow.engine.topology import t1


def _sheared_tissue(n=64, seed=2, gamma=0.0):
    """A relaxed-enough random flat tissue moved into a sheared box and sheared affinely to ``gamma``."""
    t = vf.periodic_tissue(n, seed, points="lloyd", lloyd_steps=3)
    box = ShearedBox(t.geometry.Lx, t.geometry.Ly)
    t = dataclasses.replace(t, geometry=box)
    if gamma:
        X, box = box.affine(t.vertices, gamma)
        t = dataclasses.replace(t, vertices=X, geometry=box)
    return t


def _sheared_to(t, d_gamma):
    X, box = t.geometry.affine(t.vertices, d_gamma)
    return dataclasses.replace(t, vertices=X, geometry=box)


def _crossing_bonds(t):
    """Bonds whose two vertices sit at the top and the bottom of the box (the bond crosses y = 0)."""
    y = t.vertices[:, 1]
    dy = y[t.bonds[:, 1]] - y[t.bonds[:, 0]]
    return np.flatnonzero(np.abs(dy) > 0.5 * t.geometry.Ly)


def test_the_sheared_box_is_one_registered_space_on_the_flat_primitives():
    assert spaces.SPACES["sheared"] is ShearedBox and spaces.space_of_kind(sheared.SHEARED) is ShearedBox
    box = spaces.space_named("sheared", 100)
    assert isinstance(box, ShearedBox) and (box.Lx, box.Ly, box.gamma, box.shear_offset) == (10.0, 10.0, 0.0, 0.0)
    # Same params length as the flat box: the kernels of the flat box serve it.
    assert box.n_params == PeriodicBox.n_params and spaces._base._PRIMITIVES[box.n_params] is flat
    assert (box.chi, box.euler_counts(100)) == (0, (200, 300))


def test_the_shift_is_the_strain_wound_back_into_the_box():
    b = ShearedBox(4.0, 5.0, 0.3)
    assert b.shear_offset == pytest.approx(1.5) and b.params == (4.0, 5.0, b.shear_offset)
    assert ShearedBox(4.0, 5.0, 0.3 + 4 * b.strain_period).shear_offset == pytest.approx(1.5, abs=1e-12)
    assert ShearedBox(4.0, 5.0, -0.3).shear_offset == pytest.approx(4.0 - 1.5)
    for g in np.linspace(-7.0, 7.0, 57):
        assert 0.0 <= ShearedBox(4.0, 5.0, g).shear_offset < 4.0
    with pytest.raises(ValueError, match="gamma must be finite"):
        ShearedBox(4.0, 5.0, np.inf).check()


def test_an_affine_shear_keeps_the_topology_areas_and_every_invariant():
    t = _sheared_tissue()
    areas, sides = t.areas(), t.cell_sides.copy()
    for gamma in (0.05, 0.37, 1.3, -0.8):
        s = _sheared_to(t, gamma)
        validate(s)
        np.testing.assert_array_equal(s.cell_sides, sides)
        # det = 1: every centroid-triangulated area is the same; the box's area too.
        np.testing.assert_allclose(s.areas(), areas, rtol=0, atol=1e-11)
        assert s.areas().sum() == pytest.approx(s.geometry.area, rel=1e-12)
        assert (s.signed_areas() > 0).all()
        assert not s.geometry.off_manifold(s.vertices).any()
        # bond vectors are the affine images of the unsheared ones
        d0 = t.geometry.displacement(t.vertices[t.bonds[:, 0]], t.vertices[t.bonds[:, 1]])
        d1 = s.geometry.displacement(s.vertices[s.bonds[:, 0]], s.vertices[s.bonds[:, 1]])
        np.testing.assert_allclose(d1[:, 0], d0[:, 0] + gamma * d0[:, 1], atol=1e-11)
        np.testing.assert_allclose(d1[:, 1:], d0[:, 1:], atol=1e-11)


def test_winding_the_strain_back_by_one_box_length_gives_the_same_tissue():
    t = _sheared_tissue(gamma=0.4)
    box = t.geometry
    wound = dataclasses.replace(t, geometry=box.at_strain(box.gamma - box.strain_period))
    assert wound.geometry.shear_offset == pytest.approx(box.shear_offset, abs=1e-12)
    W, G = energy_and_gradient(t)
    W2, G2 = energy_and_gradient(wound)
    assert W2 == pytest.approx(W, rel=1e-13)
    np.testing.assert_allclose(G2, G, atol=1e-12)
    np.testing.assert_allclose(wound.bond_lengths(), t.bond_lengths(), atol=1e-12)
    # the box recorded and read back (VTK field data) is the same box
    back = ShearedBox.from_field_data(lambda name, size: box.field_data()[name][:size])
    assert back == box and back.params == box.params


def test_the_gradient_in_a_sheared_box_is_the_energys_across_the_sheared_boundary():
    t = _sheared_tissue(gamma=0.37)
    W, G = energy_and_gradient(t)
    crossing = _crossing_bonds(t)
    assert len(crossing) >= 4
    h = 1e-6
    for m in np.unique(t.bonds[crossing].ravel())[:12]:  # vertices on bonds across y = 0
        for k in (0, 1):
            Xp, Xm = t.vertices.copy(), t.vertices.copy()
            Xp[m, k] += h
            Xm[m, k] -= h
            fd = (energy(dataclasses.replace(t, vertices=Xp)) - energy(dataclasses.replace(t, vertices=Xm))) / (2 * h)
            assert G[m, k] == pytest.approx(fd, rel=1e-6, abs=1e-8), (m, k)


@pytest.mark.parametrize("gamma", [0.0, 0.21, 0.9])
def test_the_shear_stress_is_the_strain_derivative_of_the_energy(gamma):
    t = _sheared_tissue(gamma=gamma)
    # a distorted network, so that the stress is not small
    rng = np.random.default_rng(5)
    X = t.vertices + np.c_[rng.normal(scale=0.05, size=(t.n_vertices, 2)), np.zeros(t.n_vertices)]
    t = dataclasses.replace(t, vertices=t.geometry.put_back(X))
    box = t.geometry
    sigma = box.stress(t.vertices, t.bonds, t.Lambda)
    h = 1e-5
    fd = (energy(_sheared_to(t, h)) - energy(_sheared_to(t, -h))) / (2 * h * box.area)
    assert abs(sigma) > 1e-4
    assert sigma == pytest.approx(fd, rel=1e-6, abs=1e-10)
    # NumPy form of the same sum
    d = box.displacement(t.vertices[t.bonds[:, 0]], t.vertices[t.bonds[:, 1]])
    numpy_sigma = t.Lambda * np.sum(d[:, 0] * d[:, 1] / np.linalg.norm(d, axis=1)) / box.area
    assert sigma == pytest.approx(numpy_sigma, rel=1e-12)


def test_a_t1_across_the_sheared_boundary_keeps_every_invariant():
    t = _sheared_tissue(gamma=0.63)
    area = t.areas().sum()
    done = 0
    for b in _crossing_bonds(t):
        try:
            cells = t1(t, int(b), 0.05)
        except vf.TopologyError:
            continue
        done += 1
        validate(t)
        assert (t.cell_sides >= 3).all() and (t.signed_areas() > 0).all()
        assert t.areas().sum() == pytest.approx(area, rel=1e-12)
        assert t.bond_lengths()[b] == pytest.approx(0.05, rel=1e-9)
        # the cells that gained the bond are neighbours now, across the shifted image
        assert tuple(sorted(cells[2:])) in t.neighbour_pairs()
        if done == 3:
            break
    assert done >= 1

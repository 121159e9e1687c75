import numpy as np
import pytest

import vertexflow as vf
from vertexflow.engine.active import add_traction, corotate_and_load, rotate
from vertexflow.engine.energy import energy_and_gradient


def rotation_matrix(axis, angle):
    axis = np.asarray(axis, float) / np.linalg.norm(axis)
    K = np.array([[0, -axis[2], axis[1]], [axis[2], 0, -axis[0]], [-axis[1], axis[0], 0]])
    return np.eye(3) + np.sin(angle) * K + (1 - np.cos(angle)) * K @ K


def corotate(t, X_new, dt, kappa=0.0, v=0.0, load=False, rot=1.0):
    """One co-rotation step of ``t``'s polarities for prescribed new positions
    (``rot = 0.0``: the ``project`` transport, re-projection only)."""
    _, _ = energy_and_gradient(t)
    centres = t.centres()
    U = (X_new - t.vertices) / dt
    pol, tr = t.polarity.copy(), t.traction.copy()
    g = t.geometry
    corotate_and_load(t.vertices, U, t.cell_vertices, t.cell_sides, centres, g.kind, g.params,
                      pol, tr, kappa, v, dt, load, rot)
    return pol, tr


@pytest.mark.parametrize("omega", [1e-3, 0.05])
def test_rigid_rotation_rotates_every_polarity_alike(omega):
    t = vf.sphere_tissue(150, 7)
    axis = np.array([0.3, -0.5, 0.8])
    dt = 0.01
    Rm = rotation_matrix(axis, omega * dt)
    pol = t.polarity.copy()
    work = t.copy()
    for _ in range(20):
        X_new = work.vertices @ Rm.T
        new_pol, _ = corotate(work, X_new, dt)
        work.vertices = X_new
        work.polarity = new_pol
        pol = pol @ Rm.T
    # Chord velocities of a rotation carry an O(|omega|^2 dt) error per step.
    err = np.abs(work.polarity - pol).max()
    assert err < 20 * (omega * dt) ** 2 + 1e-12, err
    np.testing.assert_allclose(np.linalg.norm(work.polarity, axis=1), 1.0, rtol=1e-12)


@pytest.mark.parametrize("cell", [0, 17, 63])
def test_project_leaves_polarity_under_a_rotation_about_the_cell_centre(cell):
    """A rigid rotation about the axis through a cell's centre keeps that centre and its
    tangent plane: ``project`` leaves the polarity exactly as it was, ``corotate`` turns it by
    the rotation angle about the normal."""
    t = vf.sphere_tissue(100, 4)
    angle, dt = 0.02, 0.01
    axis = t.centres()[cell]
    Rm = rotation_matrix(axis, angle)
    X_new = t.vertices @ Rm.T
    proj, _ = corotate(t, X_new, dt, rot=0.0)
    co, _ = corotate(t, X_new, dt, rot=1.0)
    # The centre of the rotated cell is where it was: only a re-projection onto the same plane.
    n = axis / np.linalg.norm(axis)
    p = t.polarity[cell]
    want = p - (p @ n) * n
    np.testing.assert_allclose(proj[cell], want / np.linalg.norm(want), atol=1e-13)
    np.testing.assert_allclose(co[cell], Rm @ p, atol=0.02 * angle ** 2)  # chord velocities: O(angle^3)
    assert np.arccos(np.clip(co[cell] @ proj[cell], -1, 1)) == pytest.approx(angle, rel=1e-3)
    # Every other cell: tangent at its new centre and unit, nothing more.
    c_new = t.centres() @ Rm.T
    for c in range(t.n_cells):
        nc = c_new[c] / np.linalg.norm(c_new[c])
        q = t.polarity[c] - (t.polarity[c] @ nc) * nc
        np.testing.assert_allclose(proj[c], q / np.linalg.norm(q), atol=1e-12)


def test_static_tissue_leaves_polarities_unchanged():
    t = vf.sphere_tissue(100, 2)
    new_pol, tr = corotate(t, t.vertices.copy(), 0.01, kappa=0.01, v=0.0, load=True)
    np.testing.assert_allclose(new_pol, t.polarity, atol=1e-14)
    np.testing.assert_array_equal(tr, t.traction)


def test_spring_loads_at_kappa_v_for_a_static_tissue():
    t = vf.sphere_tissue(60, 2)
    kappa, v, dt = 0.02, 0.003, 0.01
    _, tr = corotate(t, t.vertices.copy(), dt, kappa=kappa, v=v, load=True)
    np.testing.assert_allclose(tr, kappa * v * dt, rtol=1e-12)


def test_polarities_stay_unit_and_tangent_in_a_driven_run():
    from vertexflow.engine.simulation import Simulation

    t = vf.sphere_tissue(100, 4)
    sim = Simulation(t, kappa=0.05, v=0.01, dt=0.02, l_T1=0.04, record_stride=100)
    sim.advance(20000, active=True)
    s = sim.tissue
    assert sim.counters[0] > 0  # T1s happened, so re-projection after flips was exercised
    n = s.geometry.normal(s.centres())
    np.testing.assert_allclose(np.linalg.norm(s.polarity, axis=1), 1.0, rtol=1e-12)
    assert np.abs(np.sum(s.polarity * n, axis=1)).max() < 1e-10


def test_traction_spread_over_vertices_sums_to_cell_forces():
    t = vf.sphere_tissue(80, 3)
    t.traction[:] = np.random.default_rng(1).normal(size=t.n_cells)
    force = np.zeros_like(t.vertices)
    add_traction(t.cell_vertices, t.cell_sides, t.polarity, t.traction, force)
    np.testing.assert_allclose(force.sum(axis=0), (t.traction[:, None] * t.polarity).sum(axis=0), atol=1e-12)
    c = 5
    expect = t.traction[c] * t.polarity[c] / t.cell_sides[c]
    v = t.cells[c][0]
    contrib = sum(t.traction[a] * t.polarity[a] / t.cell_sides[a] for a in t.vertex_cells[v])
    np.testing.assert_allclose(force[v], contrib, atol=1e-14)
    assert np.linalg.norm(expect) > 0


def test_rotate_is_a_rotation():
    rng = np.random.default_rng(0)
    for _ in range(50):
        p, w = rng.normal(size=3), rng.normal(size=3)
        q = np.array(rotate(*p, *w))
        Rm = rotation_matrix(w, np.linalg.norm(w))
        np.testing.assert_allclose(q, Rm @ p, atol=1e-12)

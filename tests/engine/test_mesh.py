import numpy as np
import pytest

import vertexflow as vf
from vertexflow.engine.mesh import random_streams, validate


@pytest.mark.parametrize("n_cells,seed", [(12, 0), (50, 3), (200, 1), (801, 7)])
def test_sphere_tissue_invariants(n_cells, seed):
    t = vf.sphere_tissue(n_cells, seed)
    assert t.n_vertices == 2 * (n_cells - 2)
    assert t.n_bonds == 3 * (n_cells - 2)
    assert t.cell_sides.min() >= 3
    # mean number of sides exactly 6 - 12/N
    assert t.cell_sides.sum() == 6 * n_cells - 12
    assert np.all(np.bincount(t.vertex_cells.ravel(), minlength=n_cells) == t.cell_sides)
    assert np.all(t.signed_areas() > 0)
    R = np.sqrt(n_cells / (4 * np.pi))
    np.testing.assert_allclose(np.linalg.norm(t.vertices, axis=1), R, rtol=1e-12)
    # polarities: unit and tangent at the cell centres
    n = t.geometry.normal(t.centres())
    np.testing.assert_allclose(np.linalg.norm(t.polarity, axis=1), 1.0, rtol=1e-12)
    assert np.abs(np.sum(t.polarity * n, axis=1)).max() < 1e-12
    assert np.all(t.traction == 0)
    vf.validate(t)


def test_total_area_close_to_sphere():
    t = vf.sphere_tissue(400, 2)
    # chord polygons lie inside the sphere: a little less than 4 pi R^2 = N
    assert 0.97 * 400 < t.areas().sum() < 400


def test_same_seed_same_tissue_and_different_seed_differs():
    a, b, c = vf.sphere_tissue(60, 5), vf.sphere_tissue(60, 5), vf.sphere_tissue(60, 6)
    np.testing.assert_array_equal(a.vertices, b.vertices)
    np.testing.assert_array_equal(a.polarity, b.polarity)
    assert not np.allclose(a.vertices[: c.n_vertices], c.vertices)


def test_streams_are_independent_children_of_one_seed():
    s1, s2 = random_streams(9), random_streams(9)
    assert s1[0].random() == s2[0].random()
    # The polarity stream is not the centres stream shifted or reused.
    a = random_streams(9)[0].normal(size=1000)
    b = random_streams(9)[1].normal(size=1000)
    assert abs(np.corrcoef(a, b)[0, 1]) < 0.1


def test_polarities_uncorrelated_with_cell_shapes():
    t = vf.sphere_tissue(1600, 4)
    centres = t.centres()
    n = t.geometry.normal(centres)
    # Shape axis of each cell: principal axis of its vertex cloud in the tangent plane.
    cos2 = []
    sides = []
    for c, cell in enumerate(t.cells):
        r = t.vertices[cell] - centres[c]
        r = r - np.outer(r @ n[c], n[c])
        w, vecs = np.linalg.eigh(r.T @ r)
        axis = vecs[:, -1]
        cos2.append(2 * (t.polarity[c] @ axis) ** 2 - 1)  # cos of twice the angle
        sides.append(len(cell))
    cos2 = np.array(cos2)
    # Nematic alignment with the shape axis averages to 0 (std of the mean ~ 0.7/sqrt(N) = 0.018).
    assert abs(cos2.mean()) < 0.06
    assert abs(np.corrcoef(cos2, sides)[0, 1]) < 0.08


def test_validate_rejects_broken_networks(tissue200):
    t = tissue200.copy()
    t.cell_sides[0] -= 1
    with pytest.raises(vf.TopologyError):
        vf.validate(t)
    t = tissue200.copy()
    t.cell_vertices[3, : t.cell_sides[3]] = t.cell_vertices[3, : t.cell_sides[3]][::-1]
    with pytest.raises(vf.TopologyError, match="orient|direction"):
        vf.validate(t)
    t = tissue200.copy()
    t.vertices[5] = np.nan
    with pytest.raises(vf.TopologyError, match="finite"):
        vf.validate(t)


def test_bad_cell_count_is_refused():
    with pytest.raises(ValueError, match="n_cells"):
        vf.sphere_tissue(2, 0)


@pytest.mark.parametrize("n_cells,seed", [(16, 0), (100, 3), (500, 2)])
def test_periodic_tissue_invariants(n_cells, seed):
    from vertexflow.engine.mesh import periodic_tissue

    t = periodic_tissue(n_cells, seed)
    assert t.n_vertices == 2 * n_cells and t.n_bonds == 3 * n_cells
    assert t.cell_sides.sum() == 6 * n_cells  # mean number of sides exactly 6 on the torus
    assert t.cell_sides.min() >= 3 and np.all(t.signed_areas() > 0)
    assert t.areas().sum() == pytest.approx(n_cells, rel=1e-9)  # the cells tile the box exactly
    assert np.all(t.vertices[:, 2] == 0) and np.all(t.polarity[:, 2] == 0)
    np.testing.assert_allclose(np.linalg.norm(t.polarity, axis=1), 1.0, rtol=1e-12)
    L = t.geometry.Lx
    assert np.all((t.vertices[:, :2] >= 0) & (t.vertices[:, :2] < L))
    vf.validate(t)
    with pytest.raises(ValueError, match="at least 16|>= 16"):
        periodic_tissue(9, 0)


@pytest.mark.parametrize("make", [vf.sphere_tissue, vf.periodic_tissue], ids=["sphere", "periodic"])
def test_the_spatial_numbering_renumbers_the_same_tissue(make):
    a = make(200, 5, numbering="voronoi")
    b = make(200, 5)
    validate(b)
    # The same cells: matched by their centres, with the same polygons, polarities and sides.
    ca, cb = a.centres(), b.centres()
    match = np.array([int(np.argmin(np.linalg.norm(a.geometry.displacement(ca, x), axis=1))) for x in cb])
    assert sorted(match) == list(range(a.n_cells))
    np.testing.assert_array_equal(b.cell_sides, a.cell_sides[match])
    np.testing.assert_array_equal(b.polarity, a.polarity[match])
    for k in (0, 17, 199):
        np.testing.assert_array_equal(b.vertices[b.cells[k]], a.vertices[a.cells[match[k]]])
    # Neighbours in space are near in memory: the mean index gap across a bond shrinks.
    def gap(t):
        cells = [sorted(set(t.vertex_cells[i]) & set(t.vertex_cells[j]))[:2] for i, j in t.bonds]
        return np.mean([abs(p - q) for p, q in cells])
    assert gap(b) < 0.5 * gap(a)
    with pytest.raises(ValueError, match="numbering"):
        make(200, 5, numbering="hilbert")


def test_a_renumbered_tissue_takes_the_same_step():
    # Positions compared after undoing the permutation: the same step to rounding, and the same
    # T1s in the original cell ids.
    from vertexflow.engine.simulation import Simulation

    t = vf.sphere_tissue(300, 4, points="lloyd", numbering="voronoi")
    rng = np.random.default_rng(0)
    cell_order = rng.permutation(t.n_cells)
    r, vertex_order = t.renumbered(cell_order)
    validate(r)
    runs = []
    for tis in (t, r):
        sim = Simulation(tis, kappa=0.01, v=0.05, dt=0.005, l_T1=0.04, record_stride=50)
        runs.append((sim, sim.advance(400)))
    (a, oa), (b, ob) = runs
    np.testing.assert_allclose(b.tissue.vertices, a.tissue.vertices[vertex_order], atol=1e-9)
    np.testing.assert_allclose(b.tissue.traction, a.tissue.traction[cell_order], atol=1e-12)
    ev_a = {tuple(sorted(e[2:])) for e in oa.events.tolist()}
    ev_b = {tuple(sorted(cell_order[e[2:]])) for e in ob.events.tolist()}
    assert len(ev_a) > 5 and ev_a == ev_b
    with pytest.raises(ValueError, match="permutation"):
        t.renumbered(np.zeros(t.n_cells, dtype=int))


# The whole-tissue (vectorised) measures and tables against a loop over one cell at a time,
# as they were computed before: the same numbers bit for bit where the sums run in the same
# order (centres, perimeters, centroids, tables), to rounding where they need not (areas).

def _loop_topology(cells, n_vertices):
    n = len(cells)
    cv = np.full((n, vf.engine.mesh.MAX_SIDES), -1, dtype=np.int32)
    cs = np.zeros(n, dtype=np.int32)
    vc = np.full((n_vertices, 3), -1, dtype=np.int32)
    filled = np.zeros(n_vertices, dtype=np.int64)
    index = {}
    for c, cell in enumerate(cells):
        m = len(cell)
        cv[c, :m], cs[c] = cell, m
        for k in range(m):
            v, w = int(cell[k]), int(cell[(k + 1) % m])
            vc[v, filled[v]] = c
            filled[v] += 1
            index.setdefault((min(v, w), max(v, w)), len(index))
    bonds = np.array(sorted(index, key=index.get), dtype=np.int32).reshape(-1, 2)
    vb = np.full((n_vertices, 3), -1, dtype=np.int32)
    nb = np.zeros(n_vertices, dtype=np.int64)
    for b, (i, j) in enumerate(bonds):
        for v in (i, j):
            vb[v, nb[v]] = b
            nb[v] += 1
    return cv, cs, vc, bonds, vb


@pytest.mark.parametrize("geometry", ["sphere", "periodic"])
def test_the_whole_tissue_measures_are_those_of_one_cell_at_a_time(geometry):
    t = vf.make_tissue(geometry, 300, 2, points="lloyd", lloyd_steps=2)
    assert len(set(t.cell_sides.tolist())) >= 4  # several side numbers, so several groups
    g = t.geometry
    centres, perimeters, areas, signed = [], [], [], []
    for cell in t.cells:
        x = t.vertices[cell]
        y = g.displacement(x[0], x)
        centres.append(x[0] + y.mean(axis=0))
        perimeters.append(np.linalg.norm(g.displacement(x, np.roll(x, -1, axis=0)), axis=1).sum())
        areas.append(g.cell_area(x))
        a = y - y.mean(axis=0)
        signed.append(0.5 * np.sum(np.cross(a, np.roll(a, -1, axis=0)) @ g.normal(x[0] + y.mean(axis=0))))
    np.testing.assert_array_equal(t.centres(), np.array(centres))
    np.testing.assert_array_equal(t.perimeters(), np.array(perimeters))
    np.testing.assert_allclose(t.areas(), areas, rtol=1e-13)
    np.testing.assert_allclose(t.signed_areas(), signed, rtol=1e-12)
    # centroids of the Lloyd step
    from vertexflow.engine.mesh import _polygon_centroids

    want = []
    for cell in t.cells:
        x = t.vertices[cell]
        y = x[0] + g.displacement(x[0], x)
        m = y.mean(axis=0)
        a, b = y - m, np.roll(y, -1, axis=0) - m
        w = np.linalg.norm(np.cross(a, b), axis=1)
        want.append(m + ((a + b) / 3.0 * w[:, None]).sum(axis=0) / w.sum())
    np.testing.assert_array_equal(_polygon_centroids(t.vertices, t.cells, g), g.put_back(np.array(want)))


@pytest.mark.parametrize("geometry", ["sphere", "periodic"])
def test_the_tables_are_those_of_a_loop_over_the_cells(geometry):
    t = vf.make_tissue(geometry, 200, 4, numbering="voronoi")
    cells = t.cells
    rng = np.random.default_rng(0)
    cells = [cells[c] for c in rng.permutation(len(cells))]  # any cell order
    for got, want in zip(vf.engine.mesh.build_topology(cells, t.n_vertices), _loop_topology(cells, t.n_vertices)):
        np.testing.assert_array_equal(got, want)
    # renumbering: vertices in the order the reordered cells first meet them
    order = rng.permutation(t.n_cells)
    r, vertex_order = t.renumbered(order)
    seen = []
    for c in order:
        seen.extend(v for v in t.cells[c] if v not in set(seen))
    np.testing.assert_array_equal(vertex_order, seen)
    validate(r)


def test_build_topology_names_what_is_wrong():
    from vertexflow.engine.mesh import build_topology

    tri = [np.array([0, 1, 2]), np.array([0, 2, 3]), np.array([0, 3, 1]), np.array([1, 3, 2])]
    for got, want in zip(build_topology(tri, 4), _loop_topology(tri, 4)):  # a tetrahedron
        np.testing.assert_array_equal(got, want)
    with pytest.raises(vf.TopologyError, match="cell 1 has 2 sides"):
        build_topology([tri[0], np.array([0, 1])], 4)
    with pytest.raises(vf.TopologyError, match="vertex 7"):
        build_topology([np.array([0, 1, 7])], 4)
    with pytest.raises(vf.TopologyError, match="vertex 0 belongs to more than 3 cells"):
        build_topology(tri + [np.array([0, 1, 2])], 4)
    with pytest.raises(vf.TopologyError, match="vertex 1 belongs to 2 cells"):
        build_topology(tri[:2] + [np.array([0, 3, 1])], 4)


def test_validate_names_each_broken_table(tissue200):
    t = tissue200.copy()
    t.vertex_cells[10, 0] = (t.vertex_cells[10, 0] + 1) % t.n_cells
    with pytest.raises(vf.TopologyError, match="vertex_cells of vertex 10"):
        validate(t)
    t = tissue200.copy()
    v = int(t.bonds[0, 0])
    k = int(np.flatnonzero(t.vertex_bonds[v] == 0)[0])
    far = int(np.flatnonzero(~np.any(t.bonds == v, axis=1))[0])
    t.vertex_bonds[v, k] = far
    with pytest.raises(vf.TopologyError, match=f"vertex_bonds of vertex {v} lists bond {far}"):
        validate(t)
    t = tissue200.copy()
    t.bonds[[0, 1]] = t.bonds[[1, 0]][:, ::-1]  # the same set of bonds: still valid
    t.vertex_bonds[t.vertex_bonds == 0] = -2
    t.vertex_bonds[t.vertex_bonds == 1] = 0
    t.vertex_bonds[t.vertex_bonds == -2] = 1
    validate(t)
    t.bonds[0] = t.bonds[2]
    with pytest.raises(vf.TopologyError, match="bond table"):
        validate(t)
    t = tissue200.copy()
    t.cell_vertices[4, 1] = t.cell_vertices[4, 0]
    with pytest.raises(vf.TopologyError):
        validate(t)
    t = tissue200.copy()
    t.cell_vertices[4, 0] = t.n_vertices
    with pytest.raises(vf.TopologyError, match=f"cell 4 names a vertex outside 0 to {t.n_vertices - 1}"):
        validate(t)


def test_a_periodic_voronoi_edge_far_shorter_than_a_cell_keeps_its_two_vertices():
    # Four generators almost on one circle give a Voronoi edge of length ~ their offset from it;
    # two vertices 1e-8 L apart are two vertices (an identification on a grid of 1e-7 L, as
    # before 0.12, merged them into one vertex of four cells).
    from vertexflow.engine.geometry import PeriodicBox
    from vertexflow.engine.mesh import _periodic_cells, build_topology

    n = 64
    box = PeriodicBox.for_cells(n)
    L = box.Lx
    rng = np.random.default_rng(3)
    pts = rng.uniform(0.0, L, size=(n, 2))
    c = np.array([0.5 * L, 0.5 * L])
    pts[:4] = c + np.array([[1.0, 0.0], [0.0, 1.0], [-1.0, 0.0], [0.0, -1.0]]) * 0.9
    pts[0, 0] += 2e-8 * L
    keep = np.ones(n, bool)
    keep[4:] = np.linalg.norm(pts[4:] - c, axis=1) > 2.5
    pts = pts[keep]
    X, cells = _periodic_cells(pts, box)
    t = vf.Tissue(X, *build_topology(cells, X.shape[0]), np.zeros((len(pts), 3)), np.zeros(len(pts)), box)
    validate(t)
    assert 1e-9 * L < t.bond_lengths().min() < 1e-7 * L

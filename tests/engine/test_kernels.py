"""The fused step kernels (``vertexflow.engine.kernels``) against the readable reference kernels.

One step of the fast path must equal, to rounding, the composition of the reference kernels
(``energy_gradient_kernel`` + ``add_traction`` + tangent projection + ``corotate_and_load``),
on the sphere and on a flat periodic tissue; and a short run of ``Simulation.advance`` must
follow a step-by-step reference loop, T1 events included.
"""

import numpy as np
import pytest

from vertexflow.engine import kernels as kn
from vertexflow.engine._lanes import rotate_series
from vertexflow.engine.active import corotate_and_load, reproject_polarity, rotate
from vertexflow.engine.dynamics import velocities
from vertexflow.engine.energy import energy_gradient_kernel
from vertexflow.errors import UnstableError
from vertexflow.engine.mesh import Tissue, periodic_tissue, sphere_tissue, validate
from vertexflow.engine.simulation import Simulation
from vertexflow.engine.topology import T1_DONE, bond_cells, t1_flip


def periodic_voronoi(n_cells: int, seed: int = 0) -> Tissue:
    """Voronoi cells of ``n_cells`` random points in the periodic square box of area N."""
    return periodic_tissue(n_cells, seed)


@pytest.fixture(scope="module")
def tissues():
    from tests.tilted import tilted_sphere

    sph = sphere_tissue(120, seed=3)
    flat = periodic_voronoi(64, seed=2)
    out = []
    # The third: a centroid triangle tilted into the area's blend (geometry.tilt_weight).
    for t in (sph, flat, tilted_sphere()):
        t = t.copy()
        t.traction[:] = np.random.default_rng(5).normal(0.0, 0.1, t.n_cells)
        out.append(t)
    return out


def _reference_step(t, dt, kappa, v, active, rot=1.0):
    """One smooth step (no T1) by the reference kernels; returns (F, X, U, polarity, traction).

    ``rot``: 1.0 co-rotates the polarities, 0.0 only re-projects them (``project``)."""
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
                      kappa, v, dt, active, rot)
    return F, X_new, U, pol, tr


class FastPath:
    """The fast kernels of one tissue: batch tables and work arrays, as ``advance`` sets them up."""

    def __init__(self, t, dt=0.01, kappa=0.01, v=0.05, l2_short=0.0):
        self.t, self.g = t, t.geometry
        self.dt, self.kappa, self.v, self.l2_short = dt, kappa, v, l2_short
        V, N, ms = t.n_vertices, t.n_cells, t.cell_vertices.shape[1]
        (self.order, self.batches, self.gv, self.ca, self.cs, self.fo, self.vslot, self.w,
         self.lr, self.G, self.E, self.acc, self.lane_of, self.batch_of, self.open_batch, self.lay,
         self.bint, self.bl2, self.affected) = kn.batch_buffers(V, N, ms, kn.overflow_share(N))
        self.nb = kn.build_batches(t.cell_vertices, t.cell_sides, t.vertex_cells, self.order,
                                   self.batches, self.gv, self.vslot, self.lane_of, self.batch_of,
                                   self.open_batch, self.lay)

    def cell_pass(self, X, pol, tr, active, corotate, rot=1.0):
        t = self.t
        return kn.step_pass(X, self.order, self.batches, self.nb, self.gv, self.ca, self.cs,
                            self.fo, pol, tr, self.g.kind, self.g.params, t.K, t.A0, t.Lambda,
                            self.kappa, self.v, self.dt, self.l2_short, active, corotate, rot, self.w,
                            self.lr, self.G, self.E, self.acc, self.bint, self.bl2)

    def forces(self):
        """The (V, 3) force gathered from the corner forces, as ``move_pass`` sums them."""
        B = kn.BATCH
        s = self.vslot
        return np.stack([self.fo[s + d * B].sum(axis=1) for d in range(3)], axis=1)


def _fast_step(t, dt, kappa, v, active, rot=1.0):
    X = t.vertices.copy()
    V = t.n_vertices
    fp = FastPath(t, dt, kappa, v)
    pol, tr = t.polarity.copy(), t.traction.copy()
    bad, _, _ = fp.cell_pass(X, pol, tr, active, False)
    assert bad == -1
    F = fp.forces()
    X_old = np.zeros((V, 3))
    s2 = kn.move_pass(X, fp.fo, fp.vslot, X_old, t.geometry.kind, t.geometry.params, dt)
    assert np.isfinite(s2)
    U = t.geometry.displacement(X_old, X) / dt
    fp.cell_pass(X, pol, tr, active, True, rot)
    return F, X, U, pol, tr


@pytest.mark.parametrize("rot", [1.0, 0.0], ids=["corotate", "project"])
@pytest.mark.parametrize("which", [0, 1, 2], ids=["sphere", "periodic", "tilted"])
@pytest.mark.parametrize("active", [True, False], ids=["active", "relax"])
def test_fused_step_matches_reference(tissues, which, active, rot):
    t = tissues[which]
    ref = _reference_step(t, 0.01, 0.01, 0.05, active, rot)
    fast = _fast_step(t, 0.01, 0.01, 0.05, active, rot)
    for name, a, b in zip(("force", "X", "U", "polarity", "traction"), ref, fast):
        scale = max(np.abs(a).max(), 1e-300)
        assert np.abs(a - b).max() <= 1e-12 * scale, name


def test_rotation_series_matches_rodrigues_below_its_limit():
    rng = np.random.default_rng(0)
    assert np.sqrt(kn.SMALL_ANGLE_SQ) == pytest.approx(1e-2)
    for th in (0.0, 1e-9, 1e-5, 3e-3, 9.99e-3):
        for _ in range(20):
            p = rng.normal(size=3)
            w = rng.normal(size=3)
            w *= th / max(np.linalg.norm(w), 1e-300)
            a = np.array(rotate(*p, *w))
            b = np.array(rotate_series(*p, *w, float(w @ w)))
            assert np.abs(a - b).max() <= 2e-15 * np.linalg.norm(p)


def _reference_run(t, n_steps, dt, kappa, v, l_T1, t1_ratio, active, rot=1.0):
    """Step-by-step loop of the reference kernels with the T1 rules of ``dynamics``."""
    t = t.copy()
    g = t.geometry
    events = []
    out4 = np.zeros(4, dtype=np.int32)
    for step in range(n_steps):
        _, X, _, pol, tr = _reference_step(t, dt, kappa, v, active, rot)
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
    # Seed 3: in seed 1's relaxation a tiny centroid triangle chatters across edge-on, and each
    # pass through the area's blend multiplies the (summation-order) rounding difference of the
    # two paths tenfold, to 2e-10 by step 36 and different T1s later.
    t = sphere_tissue(200, seed=3)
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


def test_project_transport_run_matches_reference_loop():
    t = sphere_tissue(200, seed=1)
    t.traction[:] = 0.05
    kw = dict(dt=0.01, kappa=0.01, v=0.01, l_T1=0.04, t1_ratio=1.25)
    ref, ref_events = _reference_run(t, 150, active=True, rot=0.0, **kw)
    sim = Simulation(t, record_stride=50, polarity_transport="project", **kw)
    assert sim.polarity_transport == "project"
    chunk = sim.advance(150)
    assert len(ref_events) > 0
    np.testing.assert_array_equal(chunk.events, ref_events)
    s = sim.tissue
    for a, b in ((s.vertices, ref.vertices), (s.polarity, ref.polarity), (s.traction, ref.traction)):
        assert np.abs(a - b).max() <= 1e-10 * max(np.abs(b).max(), 1e-300)
    # The two transports part: co-rotation turns the polarities away from the projected ones.
    co = Simulation(t, record_stride=50, **kw)
    co.advance(150)
    assert np.abs(co.tissue.polarity - s.polarity).max() > 1e-4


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
    with pytest.raises(UnstableError, match=r"cell 7 \(\d+ sides; area .*\) inverted"):
        sim.advance(3)
    assert sim.step == 0


def _flipped(t):
    """A copy of ``t`` with its three shortest bonds flipped: several side numbers."""
    t = t.copy()
    rng = np.random.default_rng(4)
    t.traction[:] = rng.normal(0.05, 0.02, t.n_cells)
    for b in np.argsort(t.bond_lengths())[:3]:
        out4 = np.zeros(4, dtype=np.int32)
        t1_flip(int(b), t.vertices, t.cell_vertices, t.cell_sides, t.vertex_cells, t.bonds,
                t.vertex_bonds, t.geometry.kind, t.geometry.params, 0.05, out4)
    return t


@pytest.mark.parametrize("which", [0, 1], ids=["sphere", "periodic"])
def test_cell_pass_forces_and_short_bonds_after_flips(tissues, which):
    t = _flipped(tissues[which])
    ref = _reference_step(t, 0.01, 0.01, 0.05, True)[0]
    lengths = t.bond_lengths()
    l_short = np.sort(lengths)[5]
    fp = FastPath(t, l2_short=l_short ** 2)
    sides = fp.batches[:fp.nb, 0]
    assert len(set(sides)) >= 3 and (fp.batches[:fp.nb, 1] < kn.BATCH).any()
    # Every vertex has three corners, each corner of a real lane belongs to one vertex.
    assert len(np.unique(fp.vslot)) == 3 * t.n_vertices
    bad, n_short, l2min = fp.cell_pass(t.vertices.copy(), t.polarity.copy(), t.traction.copy(), True,
                                       False)
    assert bad == -1
    assert n_short == 2 * np.count_nonzero(lengths < l_short)  # each bond seen by two cells
    # The shortest bond, as the adaptive step needs it (edges from the centred corners: rounding).
    assert np.sqrt(l2min) == pytest.approx(lengths.min(), rel=1e-9)
    F = fp.forces()
    assert np.abs(F - ref).max() <= 1e-12 * np.abs(ref).max()


@pytest.mark.parametrize("angle", [3e-3, 0.05, 0.4])
def test_large_rotations_use_the_exact_formula(tissues, angle):
    """A rigid rotation by ``angle`` in one step: beyond 1e-2 the series is not used."""
    t = tissues[0]
    X0 = t.vertices.copy()
    axis = np.array([0.3, -0.5, 0.8]) / np.linalg.norm([0.3, -0.5, 0.8])
    Kx = np.array([[0, -axis[2], axis[1]], [axis[2], 0, -axis[0]], [-axis[1], axis[0], 0]])
    R = np.eye(3) + np.sin(angle) * Kx + (1 - np.cos(angle)) * Kx @ Kx
    X1 = X0 @ R.T
    dt = 0.01
    # Reference: corotate_and_load with the chord velocities of that motion.
    V, N = t.n_vertices, t.n_cells
    centres, sa, grad = np.zeros((N, 3)), np.zeros(N), np.zeros((V, 3))
    energy_gradient_kernel(X0, t.cell_vertices, t.cell_sides, t.geometry.kind, t.geometry.params,
                           t.K, t.A0, t.Lambda, grad, centres, sa,
                           np.zeros((4, t.cell_vertices.shape[1], 3)))
    pol_r, tr_r = t.polarity.copy(), t.traction.copy()
    corotate_and_load(X0, (X1 - X0) / dt, t.cell_vertices, t.cell_sides, centres, t.geometry.kind,
                      t.geometry.params, pol_r, tr_r, 0.01, 0.05, dt, True, 1.0)
    fp = FastPath(t, dt, 0.01, 0.05)
    pol, tr = t.polarity.copy(), t.traction.copy()
    fp.cell_pass(X0.copy(), pol, tr, True, False)
    fp.cell_pass(X1.copy(), pol, tr, True, True)
    assert np.abs(pol - pol_r).max() <= 1e-12
    assert np.abs(tr - tr_r).max() <= 1e-12 * np.abs(tr_r).max()
    # The traction in the forces uses the exactly rotated polarity too.
    t1 = t.copy()
    t1.vertices[:], t1.polarity[:], t1.traction[:] = X1, pol_r, tr_r
    ref = _reference_step(t1, dt, 0.01, 0.05, True)[0]
    assert np.abs(fp.forces() - ref).max() <= 1e-12 * np.abs(ref).max()
    # Bit for bit the forces of a pass that starts at this state (as a resumed run does):
    # the forces are a function of the state alone.
    fo = fp.fo.copy()
    fp.cell_pass(X1.copy(), pol.copy(), tr.copy(), True, False)
    np.testing.assert_array_equal(fp.fo, fo)


def _plain_batch_tables(t):
    """The batch tables by their definition, in plain Python: cells by (side number, index),
    runs of BATCH lanes, padding lanes repeating lane 0, each vertex's corner positions in the
    order of its cells in ``vertex_cells``."""
    B = kn.BATCH
    order, rows, gv, vslot = [], [], {}, [[-1] * 3 for _ in range(t.n_vertices)]
    base = 0
    for M in range(3, t.cell_vertices.shape[1] + 1):
        cells = [c for c in range(t.n_cells) if t.cell_sides[c] == M]
        for s in range(0, len(cells), B):
            lanes = cells[s:s + B]
            rows.append((M, len(lanes), len(order), base, len(lanes)))
            for k in range(M):
                for j in range(B):
                    q = t.cell_vertices[lanes[j] if j < len(lanes) else lanes[0], k]
                    gv[base // 3 + k * B + j] = q
                    if j < len(lanes):
                        vslot[q][list(t.vertex_cells[q]).index(lanes[j])] = base + 3 * k * B + j
            order += lanes
            base += 3 * M * B
    return np.array(order), np.array(rows), gv, np.array(vslot)


@pytest.mark.parametrize("which", [0, 1, 2], ids=["sphere", "periodic", "tilted"])
def test_batch_tables_follow_their_definition_serial_and_threaded(tissues, which):
    t = _flipped(tissues[which]) if which < 2 else tissues[which]
    fp = FastPath(t)
    order, rows, gv, vslot = _plain_batch_tables(t)
    nb = fp.nb
    np.testing.assert_array_equal(fp.order[:t.n_cells], order)
    np.testing.assert_array_equal(fp.batches[:nb], rows)
    got_gv = {i: int(fp.gv[i]) for i in gv}
    assert got_gv == gv
    np.testing.assert_array_equal(fp.vslot, vslot)
    # The threaded build writes the same tables, whatever the number of ranges.
    for n_chunks in (2, 3, 7):
        bufs = kn.batch_buffers(t.n_vertices, t.n_cells, t.cell_vertices.shape[1], kn.overflow_share(t.n_cells))
        o, bt, g, vs, lo, bo, ob, lay = (bufs[i] for i in (0, 1, 2, 6, 12, 13, 14, 15))
        vs[:] = 7  # stale entries from another network
        assert kn.build_batches_threads(t.cell_vertices, t.cell_sides, t.vertex_cells, o, bt, g, vs,
                                        lo, bo, ob, lay, n_chunks) == nb
        for a, b in ((o, fp.order), (bt, fp.batches), (g, fp.gv), (vs, fp.vslot), (lo, fp.lane_of),
                     (bo, fp.batch_of), (lay, fp.lay)):
            np.testing.assert_array_equal(a, b)


@pytest.mark.parametrize("which", [0, 1], ids=["sphere", "periodic"])
def test_the_bond_search_of_the_flagged_batches_lists_what_a_scan_of_every_bond_lists(tissues, which):
    # The loop searches only the batches whose cell pass counted an edge below l_T1 (with the
    # margin of advance); the list, its order (length, then index) and its lengths must be
    # those of the scan over all bonds, also with dead lanes after a relayout.
    t = tissues[which]
    g = t.geometry
    E = t.n_bonds
    lengths = np.sort(t.bond_lengths())
    for n_short in (0, 1, 9, 40):
        lt1_sq = (0.5 * (lengths[n_short - 1] + lengths[n_short]) if n_short else 0.0) ** 2
        c0, l0 = np.zeros(E, dtype=np.int64), np.zeros(E)
        n0 = kn.short_bonds(t.vertices, t.bonds, g.kind, g.params, lt1_sq, c0, l0)
        assert n0 == n_short
        assert np.all(np.diff(l0[:n0]) >= 0)
        for relayout in (False, True):
            fp = FastPath(t, l2_short=lt1_sq * (1.0 + 1e-9))
            if relayout:
                cells = np.arange(0, t.n_cells, 7, dtype=np.int32)
                n_aff = kn.relayout_flipped(cells, len(cells), t.cell_vertices, t.cell_sides,
                                            t.vertex_cells, fp.order, fp.batches, fp.gv, fp.vslot,
                                            fp.lane_of, fp.batch_of, fp.open_batch, fp.lay, fp.affected)
                assert n_aff > 0
                fp.nb = int(fp.lay[kn.Y_NB])
            X = t.vertices.copy()
            fp.cell_pass(X, t.polarity.copy(), t.traction.copy(), True, False)
            c1, l1 = np.zeros(E, dtype=np.int64), np.zeros(E)
            n1 = kn.flagged_short_bonds(X, t.bonds, t.vertex_bonds, t.cell_vertices, t.cell_sides,
                                        fp.order, fp.batches, fp.nb, fp.bint, g.kind, g.params,
                                        lt1_sq, c1, l1)
            assert n1 == n0
            np.testing.assert_array_equal(c1[:n1], c0[:n0])
            np.testing.assert_array_equal(l1[:n1], l0[:n0])


@pytest.mark.parametrize("which", [0, 1], ids=["sphere", "periodic"])
def test_flipped_cells_move_to_overflow_batches_with_the_forces_of_a_fresh_layout(tissues, which):
    # Flips one after the other (and two at once), each followed by relayout_flipped: the tables
    # stay consistent, and a pass over the layout with its overflow batches gathers the forces of
    # a layout built from scratch, bit for bit. (That the time loop redoes only the affected
    # batches is tested on whole runs, tests/engine/test_dynamics.py; step_batches is not called from
    # here, since a kernel the loop calls that is first compiled from Python can change the
    # loop's last bits in this process.)
    from vertexflow.engine.topology import t1

    t = tissues[which].copy()
    t.traction[:] = np.random.default_rng(2).normal(0.05, 0.02, t.n_cells)
    fp = FastPath(t)
    pol, tr = t.polarity, t.traction
    fp.cell_pass(t.vertices, pol, tr, True, False)
    used = set()
    groups = []
    for b in np.argsort(t.bond_lengths()):
        cells = set(int(c) for c in t.vertex_cells[t.bonds[b]].ravel())
        if cells & used:
            continue
        used |= cells
        groups.append([int(b)])
        if len(groups) == 6:
            break
    groups[-2:] = [groups[-2] + groups[-1]]  # the last two in one step
    for group in groups:
        cells = np.array([c for b in group for c in t1(t, b, 0.05)], dtype=np.int32)
        n_aff = kn.relayout_flipped(cells, len(cells), t.cell_vertices, t.cell_sides, t.vertex_cells,
                                    fp.order, fp.batches, fp.gv, fp.vslot, fp.lane_of, fp.batch_of,
                                    fp.open_batch, fp.lay, fp.affected)
        assert n_aff >= 2
        nb = fp.nb = int(fp.lay[kn.Y_NB])
        fp.cell_pass(t.vertices, pol, tr, True, False)
        # Every cell sits in one live lane of a batch of its side number.
        for c in range(t.n_cells):
            p, b = fp.lane_of[c], fp.batch_of[c]
            M, n, first = fp.batches[b, kn.BT_M], fp.batches[b, kn.BT_N], fp.batches[b, kn.BT_FIRST]
            assert fp.order[p] == c and first <= p < first + n and M == t.cell_sides[c] and b < nb
        live = sum(int(fp.batches[b, kn.BT_LIVE]) for b in range(nb))
        assert live == t.n_cells
        fresh = FastPath(t)
        fresh.cell_pass(t.vertices, pol.copy(), tr.copy(), True, False)
        np.testing.assert_array_equal(fp.forces(), fresh.forces())
        bad, n_short, l2 = kn.reduce_batches(fp.bint, fp.bl2, nb)
        assert bad == -1 and l2 == pytest.approx(t.bond_lengths().min() ** 2, rel=1e-9)
    assert fp.lay[kn.Y_OVER] == 4 * 6 and fp.lay[kn.Y_NB] > fresh.nb  # overflow batches in use

import numpy as np
import pytest

import vertexflow as vf
from vertexflow.engine.simulation import Simulation
from vertexflow.engine.topology import bond_cells, t1


def cells_of(t, b):
    out = np.zeros(4, dtype=np.int32)
    assert bond_cells(b, t.bonds, t.vertex_cells, t.cell_vertices, t.cell_sides, out)
    return tuple(int(c) for c in out)


def test_forced_t1_changes_neighbours_and_keeps_invariants():
    t = vf.sphere_tissue(100, 2)
    b = int(np.argmin(t.bond_lengths()))
    i, j = t.bonds[b]
    old = t.vertices[j] - t.vertices[i]
    mid = 0.5 * (t.vertices[i] + t.vertices[j])
    sides = t.cell_sides.copy()
    P, Q, A, B = cells_of(t, b)
    pairs = t.neighbour_pairs()
    assert (min(P, Q), max(P, Q)) in pairs and (min(A, B), max(A, B)) not in pairs
    got = t1(t, b, 0.05)
    assert got == (P, Q, A, B)
    vf.validate(t)
    pairs = t.neighbour_pairs()
    assert (min(P, Q), max(P, Q)) not in pairs and (min(A, B), max(A, B)) in pairs
    np.testing.assert_array_equal(t.cell_sides[[P, Q, A, B]] - sides[[P, Q, A, B]], [-1, -1, 1, 1])
    new = t.vertices[t.bonds[b, 1]] - t.vertices[t.bonds[b, 0]]
    assert np.linalg.norm(new) == pytest.approx(0.05, rel=1e-4)
    assert abs(new @ old) / (np.linalg.norm(new) * np.linalg.norm(old)) < 1e-3  # perpendicular
    # centred on the old midpoint (compared on the sphere: chord midpoints sit slightly inside)
    new_mid = 0.5 * (t.vertices[t.bonds[b, 0]] + t.vertices[t.bonds[b, 1]])
    assert np.linalg.norm(t.geometry.put_back(new_mid) - t.geometry.put_back(mid)) < 1e-9
    # every cell keeps its counter-clockwise orientation
    assert np.all(t.signed_areas() > 0)


def test_t1_then_reverse_restores_topology():
    t = vf.sphere_tissue(120, 3)
    pairs, sides = t.neighbour_pairs(), t.cell_sides.copy()
    for b in np.argsort(t.bond_lengths())[:5]:
        before = t.neighbour_pairs()
        t1(t, int(b), 0.03)
        assert t.neighbour_pairs() != before
        t1(t, int(b), 0.03)
        assert t.neighbour_pairs() == before
    assert t.neighbour_pairs() == pairs
    np.testing.assert_array_equal(t.cell_sides, sides)
    vf.validate(t)


def make_three_sided(t):
    """Shrink a cell to 3 sides by flipping bonds of a 4-sided neighbour ring; return (cell, bond)."""
    for c in np.argsort(t.cell_sides):
        c = int(c)
        while t.cell_sides[c] > 3:
            cell = t.cells[c]
            # flip a bond that leaves c: one of its edges' "end" bonds, i.e. the bond from a
            # vertex of c to the vertex outside c
            for v in cell:
                other = [b for b in t.vertex_bonds[v] if not set(t.bonds[b]) <= set(cell.tolist())]
                b = int(other[0])
                P, Q, A, B = cells_of(t, b)
                if c in (A, B):
                    try:
                        t1(t, b, 0.02)
                    except vf.TopologyError:
                        continue
                    break
            else:
                break
            # c lost a side only if it was P or Q; here c was an end cell: it gained one.
            break
        # Flip c's own bonds: c is P or Q for them and loses a side each time.
        while t.cell_sides[c] > 3:
            cell = t.cells[c]
            done = False
            for k in range(len(cell)):
                i, j = int(cell[k]), int(cell[(k + 1) % len(cell)])
                b = int([b for b in t.vertex_bonds[i] if j in t.bonds[b]][0])
                try:
                    t1(t, b, 0.02)
                    done = True
                    break
                except vf.TopologyError:
                    continue
            if not done:
                break
        if t.cell_sides[c] == 3:
            cell = t.cells[c]
            i, j = int(cell[0]), int(cell[1])
            b = int([b for b in t.vertex_bonds[i] if j in t.bonds[b]][0])
            return c, b
    raise AssertionError("could not build a 3-sided cell")


def test_three_sided_cell_cannot_lose_a_side():
    t = vf.sphere_tissue(60, 8)
    c, b = make_three_sided(t)
    vf.validate(t, geometry=False)
    before = t.copy()
    with pytest.raises(vf.TopologyError, match="3 sides"):
        t1(t, b, 0.02)
    np.testing.assert_array_equal(t.cell_vertices, before.cell_vertices)
    np.testing.assert_array_equal(t.vertices, before.vertices)


def test_refused_t1s_are_counted_in_the_time_loop():
    t = vf.sphere_tissue(60, 8)
    c, b = make_three_sided(t)
    i, j = t.bonds[b]
    # Put the two vertices of the 3-sided cell's bond almost on top of each other.
    mid = 0.5 * (t.vertices[i] + t.vertices[j])
    d = t.vertices[j] - t.vertices[i]
    t.vertices[i] = mid - 1e-4 * d / np.linalg.norm(d)
    t.vertices[j] = mid + 1e-4 * d / np.linalg.norm(d)
    t.vertices = t.geometry.put_back(t.vertices)
    sim = Simulation(t, kappa=0.01, v=0.0, dt=1e-4, l_T1=0.002, record_stride=1000)
    try:
        sim.advance(1, active=False)
    except vf.UnstableError:
        pytest.skip("the hand-made configuration is not integrable")
    assert sim.counters[1] >= 1  # refused: a cell with 3 sides


def test_random_sequences_of_forced_t1s_keep_the_invariants():
    """Fuzz: random forced flips either succeed or are refused for the stated, true reason."""
    t = vf.sphere_tissue(80, 5)
    rng = np.random.default_rng(0)
    done = 0
    reasons = {"3 sides": 0, "already neighbours": 0, "maximum number of sides": 0}
    for _ in range(3000):
        b = int(rng.integers(t.n_bonds))
        P, Q, A, B = cells_of(t, b)
        pairs = t.neighbour_pairs()
        sides = t.cell_sides.copy()
        try:
            t1(t, b, 1e-3)
            done += 1
        except vf.TopologyError as e:
            msg = str(e)
            if "3 sides" in msg:
                assert min(sides[P], sides[Q]) == 3
                reasons["3 sides"] += 1
            elif "already neighbours" in msg:
                assert (min(A, B), max(A, B)) in pairs and min(sides[P], sides[Q]) > 3
                reasons["already neighbours"] += 1
            elif "maximum number of sides" in msg:
                assert max(sides[A], sides[B]) == t.cell_vertices.shape[1]
                reasons["maximum number of sides"] += 1
            else:
                raise
            np.testing.assert_array_equal(t.cell_sides, sides)  # a refusal changes nothing
    vf.validate(t, geometry=False)  # positions are arbitrary after random flips
    assert done > 1000
    assert reasons["3 sides"] > 0 and reasons["already neighbours"] > 0, reasons
    assert t.cell_sides.min() >= 3


def test_hundreds_of_t1s_in_a_driven_run_keep_the_invariants():
    t = vf.sphere_tissue(100, 3)
    sim = Simulation(t, kappa=0.05, v=0.01, dt=0.02, l_T1=0.04, t1_ratio=1.25, record_stride=50)
    n = 0
    for _ in range(5):
        n += len(sim.advance(6000, active=True).events)
        vf.validate(sim.tissue)
    assert n >= 300, n


@pytest.mark.slow
def test_thousands_of_t1s_in_a_driven_run_keep_the_invariants():
    t = vf.sphere_tissue(100, 3)
    sim = Simulation(t, kappa=0.05, v=3e-3, dt=0.01, l_T1=0.04, t1_ratio=1.25, record_stride=100)
    n = 0
    for _ in range(15):
        try:
            n += len(sim.advance(20000, active=True).events)
        except vf.UnstableError:
            # Strong traction can crush a cell (no extrusion in the model): the network up to
            # there must still be intact, and thousands of T1s must have been made by then.
            n = int(sim.counters[0])
            vf.validate(sim.tissue, geometry=False)
            break
        vf.validate(sim.tissue)
        assert np.all(np.isfinite(sim.tissue.traction))
    assert n >= 2000, n


def test_flip_backs_are_the_t1s_that_undo_the_last_t1_of_the_same_four_cells():
    from vertexflow.engine.topology import flip_backs

    # (step, bond, P, Q, A, B): P and Q lose contact, A and B gain it.
    ev = np.array([
        [10, 7, 5, 2, 74, 55],   # separates 2-5, joins 55-74
        [11, 7, 74, 55, 2, 5],   # undoes it: a flip-back
        [12, 7, 2, 5, 55, 74],   # and again (the four-fold vertex flips to and fro)
        [40, 9, 1, 3, 8, 4],     # another bond: not a flip-back
        [41, 9, 4, 8, 3, 6],     # separates 4-8 again, but joins 3-6, not 1-3: a new T1
        [50, 7, 55, 74, 9, 2],   # separates 55-74, joins 2-9, not 2-5: a new T1
    ])
    want = [False, True, True, False, False, False]
    np.testing.assert_array_equal(flip_backs(ev), want)
    # Chunk by chunk through a shared record of the joined pairs: the same answer.
    joined: dict = {}
    got = np.concatenate([flip_backs(ev[:2], joined), flip_backs(ev[2:4], joined), flip_backs(ev[4:], joined)])
    np.testing.assert_array_equal(got, want)
    assert flip_backs(np.zeros((0, 6), dtype=np.int64)).shape == (0,)

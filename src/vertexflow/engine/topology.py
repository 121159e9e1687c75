"""T1 transitions: the neighbour exchange that lets the tissue flow.

Bond (i, j) is shared by cells P (which traverses it i -> j, counter-clockwise) and Q
(j -> i); A is the third cell at i, B the third at j. In P's cycle ``p_prev, i, j, p_next``;
in Q's ``q_prev, j, i, q_next``. The flip keeps both vertex indices and the bond index:

* P loses j (``p_prev, i, p_next``), Q loses i (``q_prev, j, q_next``);
* A gains j before i (``q_next, j, i, p_prev``), B gains i before j (``p_next, i, j, q_prev``);
* bond (j, p_next) becomes (i, p_next) and bond (i, q_next) becomes (j, q_next);
* i moves to ``mid + (l_new/2) d`` on P's side and j to ``mid - (l_new/2) d`` on Q's side,
  with ``d = n x e / |n x e|`` perpendicular to the old bond ``e = X_j - X_i`` in the tangent
  plane, ``l_new = t1_ratio * l_T1``.

Every cell stays counter-clockwise. A flip is refused when P or Q has 3 sides, when A and B
already share a bond, or when A or B would exceed ``MAX_SIDES``.
"""

from __future__ import annotations

import numpy as np
from ._jit import kernel

from ..errors import TopologyError
from .spaces import disp, normal, put_back

T1_DONE = 0
T1_REFUSED_THREE_SIDED = 1
T1_REFUSED_NEIGHBOURS = 2
T1_REFUSED_MAX_SIDES = 3
T1_BAD_TOPOLOGY = 4

REFUSAL_REASONS = {
    T1_REFUSED_THREE_SIDED: "a cell sharing the bond has only 3 sides",
    T1_REFUSED_NEIGHBOURS: "the two end cells are already neighbours",
    T1_REFUSED_MAX_SIDES: "an end cell already has the maximum number of sides",
    T1_BAD_TOPOLOGY: "the tables around the bond are inconsistent",
}


@kernel
def _index_in(cell_vertices, c, m, v):
    for k in range(m):
        if cell_vertices[c, k] == v:
            return k
    return -1


@kernel
def bond_cells(b, bonds, vertex_cells, cell_vertices, cell_sides, out):
    """Write the cells (P, Q, A, B) around bond ``b`` into ``out`` (4,); return False if broken."""
    i = bonds[b, 0]
    j = bonds[b, 1]
    n_common = 0
    c1 = -1
    c2 = -1
    A = -1
    for s in range(3):
        ci = vertex_cells[i, s]
        shared = False
        for t in range(3):
            if vertex_cells[j, t] == ci:
                shared = True
        if shared:
            if n_common == 0:
                c1 = ci
            else:
                c2 = ci
            n_common += 1
        else:
            A = ci
    if n_common != 2 or A < 0:
        return False
    B = -1
    for t in range(3):
        cj = vertex_cells[j, t]
        if cj != c1 and cj != c2:
            B = cj
    if B < 0:
        return False
    m1 = cell_sides[c1]
    k = _index_in(cell_vertices, c1, m1, i)
    if k < 0:
        return False
    if cell_vertices[c1, (k + 1) % m1] == j:
        P = c1
        Q = c2
    else:
        P = c2
        Q = c1
    out[0] = P
    out[1] = Q
    out[2] = A
    out[3] = B
    return True


@kernel
def _remove_at(cell_vertices, cell_sides, c, k):
    m = cell_sides[c]
    for s in range(k, m - 1):
        cell_vertices[c, s] = cell_vertices[c, s + 1]
    cell_vertices[c, m - 1] = -1
    cell_sides[c] = m - 1


@kernel
def _insert_at(cell_vertices, cell_sides, c, k, v):
    m = cell_sides[c]
    for s in range(m, k, -1):
        cell_vertices[c, s] = cell_vertices[c, s - 1]
    cell_vertices[c, k] = v
    cell_sides[c] = m + 1


@kernel
def _bond_between(vertex_bonds, bonds, a, b):
    for s in range(3):
        e = vertex_bonds[a, s]
        if (bonds[e, 0] == a and bonds[e, 1] == b) or (bonds[e, 0] == b and bonds[e, 1] == a):
            return e
    return -1


@kernel
def _replace(arr, row, old, new):
    for s in range(arr.shape[1]):
        if arr[row, s] == old:
            arr[row, s] = new
            return


@kernel
def t1_flip(b, X, cell_vertices, cell_sides, vertex_cells, bonds, vertex_bonds,
            kind, params, l_new, cells_out):
    """Flip bond ``b`` in place; return a T1_* code; the four cells go to ``cells_out`` (4,)."""
    if not bond_cells(b, bonds, vertex_cells, cell_vertices, cell_sides, cells_out):
        return T1_BAD_TOPOLOGY
    P = cells_out[0]
    Q = cells_out[1]
    A = cells_out[2]
    B = cells_out[3]
    if cell_sides[P] <= 3 or cell_sides[Q] <= 3:
        return T1_REFUSED_THREE_SIDED
    for k in range(cell_sides[A]):
        q = cell_vertices[A, k]
        for s in range(3):
            if vertex_cells[q, s] == B:
                return T1_REFUSED_NEIGHBOURS
    if cell_sides[A] >= cell_vertices.shape[1] or cell_sides[B] >= cell_vertices.shape[1]:
        return T1_REFUSED_MAX_SIDES
    i = bonds[b, 0]
    j = bonds[b, 1]
    mp = cell_sides[P]
    kp = _index_in(cell_vertices, P, mp, i)
    p_next = cell_vertices[P, (kp + 2) % mp]
    mq = cell_sides[Q]
    kq = _index_in(cell_vertices, Q, mq, j)
    q_next = cell_vertices[Q, (kq + 2) % mq]
    b1 = _bond_between(vertex_bonds, bonds, j, p_next)
    b2 = _bond_between(vertex_bonds, bonds, i, q_next)
    if b1 < 0 or b2 < 0:
        return T1_BAD_TOPOLOGY

    # Geometry first, from the old positions.
    ex, ey, ez = disp(kind, params, X[i, 0], X[i, 1], X[i, 2], X[j, 0], X[j, 1], X[j, 2])
    mx = X[i, 0] + 0.5 * ex
    my = X[i, 1] + 0.5 * ey
    mz = X[i, 2] + 0.5 * ez
    nx, ny, nz = normal(kind, params, mx, my, mz)
    dx = ny * ez - nz * ey
    dy = nz * ex - nx * ez
    dz = nx * ey - ny * ex
    dn = np.sqrt(dx * dx + dy * dy + dz * dz)
    h = 0.5 * l_new / dn
    X[i, 0] = mx + h * dx
    X[i, 1] = my + h * dy
    X[i, 2] = mz + h * dz
    X[j, 0] = mx - h * dx
    X[j, 1] = my - h * dy
    X[j, 2] = mz - h * dz
    put_back(kind, params, X, i)
    put_back(kind, params, X, j)

    # Topology.
    _remove_at(cell_vertices, cell_sides, P, (kp + 1) % mp)        # j leaves P
    _remove_at(cell_vertices, cell_sides, Q, (kq + 1) % mq)        # i leaves Q
    _insert_at(cell_vertices, cell_sides, A, _index_in(cell_vertices, A, cell_sides[A], i), j)
    _insert_at(cell_vertices, cell_sides, B, _index_in(cell_vertices, B, cell_sides[B], j), i)
    _replace(vertex_cells, i, Q, B)
    _replace(vertex_cells, j, P, A)
    if bonds[b1, 0] == j:
        bonds[b1, 0] = i
    else:
        bonds[b1, 1] = i
    if bonds[b2, 0] == i:
        bonds[b2, 0] = j
    else:
        bonds[b2, 1] = j
    _replace(vertex_bonds, i, b2, b1)
    _replace(vertex_bonds, j, b1, b2)
    return T1_DONE


def t1(tissue, bond: int, l_new: float) -> tuple[int, int, int, int]:
    """Force a T1 on ``bond`` of ``tissue`` (in place), new bond length ``l_new``.

    Returns the four cells ``(P, Q, A, B)``: P and Q shared the bond and lose contact, A and B
    (the end cells at its first and second vertex) gain it. Raises ``TopologyError`` with the
    reason if the flip is refused. Polarities of the four cells are re-projected.
    """
    from .active import reproject_polarity

    if not 0 <= bond < tissue.n_bonds:
        raise ValueError(f"bond must be in [0, {tissue.n_bonds - 1}], got {bond}")
    out = np.zeros(4, dtype=np.int32)
    g = tissue.geometry
    code = t1_flip(int(bond), tissue.vertices, tissue.cell_vertices, tissue.cell_sides,
                   tissue.vertex_cells, tissue.bonds, tissue.vertex_bonds, g.kind, g.params,
                   float(l_new), out)
    if code != T1_DONE:
        raise TopologyError(f"T1 on bond {bond} refused: {REFUSAL_REASONS[code]} (cells P, Q, A, B = {tuple(out)})")
    reproject_polarity(tissue.vertices, tissue.cell_vertices, tissue.cell_sides, g.kind, g.params,
                       tissue.polarity, out, 4)
    return tuple(int(c) for c in out)


def flip_backs(events: np.ndarray, joined: dict | None = None) -> np.ndarray:
    """Which T1s undo the previous T1 of the same four cells: a **flip-back**.

    ``events`` : (k, 6) int rows in ``dynamics.EVENT_COLS`` order (step, bond, P, Q, A, B),
    in the order they happened. A T1 separates P and Q and joins A and B; it is a flip-back when
    the last T1 that joined P and Q had separated exactly A and B, so the two together leave
    the network as it was. A bond that keeps flipping back is a four-fold vertex that neither
    resolution lowers: the T1 rule cannot hold a four-fold vertex, so it flips it to and fro
    about once per ``(t1_ratio - 1) l_T1 / (2 Lambda)`` time units.

    ``joined`` : the pairs joined so far (``{(A, B): (P, Q)}``, each sorted), updated in place,
    so that one can go through a run chunk by chunk. Returns (k,) bool.
    """
    joined = {} if joined is None else joined
    ev = np.asarray(events)
    out = np.zeros(len(ev), dtype=bool)
    for k, row in enumerate(ev):
        p, q, a, b = (int(x) for x in row[2:6])
        sep = (p, q) if p < q else (q, p)
        join = (a, b) if a < b else (b, a)
        out[k] = joined.get(sep) == join
        joined.pop(sep, None)
        joined[join] = sep
    return out

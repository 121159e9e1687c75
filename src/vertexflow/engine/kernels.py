"""The fused fast path of one time step: the optimised twin of the reference kernels.

``dynamics.advance`` runs these instead of composing the readable reference kernels
(``energy.energy_gradient_kernel``, ``active.add_traction``, the tangent projection of
``dynamics.velocities`` and ``active.corotate_and_load``). The physics and the step order are
the same (see ``dynamics``); only the bookkeeping differs, and ``tests/engine/test_kernels.py`` checks
that both give the same step to rounding. A step is two passes:

* **Cell pass** (``step_pass``), over cells batched by side number so that the arithmetic of
  BATCH cells runs in vector registers. Per cell it first finishes the previous step (springs,
  polarity rotation and tangent re-projection, from the corners ``a_k(t)`` it kept) and then
  computes the centre, area, area gradient, the perimeter forces (``Lambda/2`` per cell and
  bond: each bond is in two cells) and the traction ``f_alpha p_alpha / M``, and writes the
  force on each corner. It also counts the edges shorter than ``l_T1`` per batch, so that the
  T1 search (``flagged_short_bonds``) runs only on steps that need it, over the cells of the
  batches that need it.
* **Move pass** (``move_pass``): each vertex's force as the sum of its three corner forces
  (a gather, not a scatter), tangent projection, the move and ``put_back``, with ``n = X/R``
  on the sphere (``|X| = R`` there after ``put_back``).

The co-rotation needs no velocities: with ``a_k = X_k - Xc``, ``u_m = (X_m(t+dt) - X_m(t))/dt``
and ``sum_k a_k = 0``, ``dt sum_k a_k(t) x (u_k - u_alpha) = sum_k a_k(t) x a_k(t + dt)``, and
``u_alpha dt`` is the move of the centre. So the polarity step of step t is done in the cell
pass of step t + 1, which sees both corner sets; before T1 flips and at the end of a call the
state is complete (the loop in ``dynamics`` is arranged so).

Every kernel is compiled once per geometry (the geometry tuple ``params`` has a length per
geometry, see geometry.py), and goes through the geometry primitives of ``geometry``, so the
same code serves the sphere and the flat box.
"""

from __future__ import annotations

import math

import numpy as np
from numba import prange

from ._jit import kernel
from .active import rotate, solve3, tangent_unit
from .geometry import TILT, tilt_weight
from .spaces import disp, normal_dir, put_back, tangent_on
from ._lanes import (BATCH, CS_ROWS, L_CN, L_F, L_FN, L_P, L_PN, L_TH, L_W, LR_ROWS, S_I, S_XC,
                     SMALL_ANGLE_SQ, rotate_series, rsqrt)


@kernel
def is_finite(x):
    """``x`` is neither NaN nor infinite.

    Written as ``|x| < inf`` on purpose: under the package's fast-math flags, LLVM folds
    ``np.isfinite`` to True once it is inlined next to arithmetic on ``x``, whereas this
    comparison survives (no 'nnan'/'ninf' flag lets it assume the answer).
    """
    return abs(x) < np.inf


# --- The cell pass over batches of cells with the same side number (SIMD layout) ------------
#
# The layout is that of ``_lanes``; the last batch of a side number is padded with copies of
# its first cell, whose results are never written out. Every lane loop runs over all BATCH
# lanes, a compile-time trip count, so that LLVM turns it into straight vector code.

# Rows of the per-lane scratch ``acc`` (ACC_ROWS, BATCH) of ``batch_cells``: mean offset,
# centre, area, summed c.n, summed gradient, normal, rolling q, second moments, torque,
# force coefficients, shortest edge, TILT^2 |normal|^2, and the edges' sum of e_x e_y / |e|
# (the shear stress of the sheared box, ``batches_shear_sum``).
(R_S, R_XC, R_AREA, R_CN, R_GS, R_N, R_Q, R_MOM, R_GAM, R_K, R_H, R_LMIN, R_IN, R_SXY) = (
    0, 3, 6, 7, 8, 11, 14, 17, 23, 26, 29, 30, 31, 32)
ACC_ROWS = 33
#: Fixed-point unit of a cell's sum of ``e_x e_y / |e|`` (at most its perimeter, a few
#: sqrt(A0)): 2^40 keeps 1e-12 per cell and room for 10^6 cells in an int64.
SXY_SCALE = float(2 ** 40)


# Entries of the int64 ``lay`` array of a batch layout: batches in use, positions of ``order``
# in use, corner base in use (``ca`` units), cells put in overflow batches since the last
# rebuild, and the capacities of the four.
(Y_NB, Y_POS, Y_BASE, Y_OVER, Y_NB_CAP, Y_POS_CAP, Y_BASE_CAP, Y_OVER_CAP) = range(8)
N_LAY = 8
#: Batch table columns: side number, lanes (real cells and the copies of dead lanes), first
#: position in ``order``, corner base, live lanes (0: the batch is skipped).
BT_M, BT_N, BT_FIRST, BT_BASE, BT_LIVE = range(5)


@kernel
def overflow_share(n_cells):
    """Default capacity of the overflow batches (cells between two full rebuilds, see
    ``relayout_flipped``): a 16th of the tissue, at least 4 batches' worth. Between rebuilds the
    pass computes up to twice that many lanes in vain (the dead lanes and the overflow's), on
    average one 16th of the tissue; a rebuild costs about a full pass. Measured at N = 12 800
    (about 3 flips per step): 333 ns per cell and step with a rebuild at every flip, 177 with a
    64th, 166 with a 32nd, 149 with a 16th, 152 with an 8th (benchmarks/README.md)."""
    return max(4 * BATCH, n_cells // 16)


@kernel
def batch_buffers(n_vertices, n_cells, max_sides, over_cap):
    """Work arrays of ``step_pass``, sized for any side numbers up to ``max_sides`` and for
    ``over_cap`` cells in overflow batches (``relayout_flipped``; 0: every flip rebuilds).

    order (positions,) int32, batch table (rows, 5) int32 (columns ``BT_*``), gv (bound,)
    int32, ca (3 bound,) float64 (each batch's corners ``a_k = X_k - Xc``, kept from one step
    to the next), cs (rows CS_ROWS BATCH,) float64 (their centres and inertia, kept too), fo
    (3 bound,) float64 (the force on each corner, same layout as ca), vslot (V, 3) int32 (each
    vertex's corners in fo); scratch: w, G, E (3 max_sides BATCH,), Lr (LR_ROWS BATCH,), acc
    (ACC_ROWS BATCH,) float64; the layout's bookkeeping: lane_of, batch_of (N,) int32 (each
    cell's position in ``order`` and its batch), open_batch (max_sides + 1,) int32 (the
    overflow batch of each side number that takes new cells), lay (N_LAY,) int64 (``Y_*``),
    bint (rows, 3) int64 and bl2 (rows,) float64 (each batch's returns of the cell pass:
    first inverted cell, short edges, the sum over its cells' edges of ``e_x e_y / |e|`` in
    units of ``1 / SXY_SCALE``; shortest edge squared), affected (rows,) int32 scratch.
    """
    n_over_batches = over_cap // BATCH + max_sides + 1
    # a fresh layout has at most one partly filled batch per side number
    nb = n_cells // BATCH + 1 + max_sides + n_over_batches
    pos = n_cells + BATCH + BATCH * n_over_batches
    bound = (3 * n_vertices + BATCH * (max_sides * (max_sides + 1)) // 2
             + BATCH * max_sides * n_over_batches)
    ms = 3 * max_sides * BATCH
    lay = np.zeros(N_LAY, dtype=np.int64)
    lay[Y_NB_CAP] = nb
    lay[Y_POS_CAP] = pos
    lay[Y_BASE_CAP] = 3 * bound
    lay[Y_OVER_CAP] = over_cap
    return (np.zeros(pos, dtype=np.int32), np.zeros((nb, 5), dtype=np.int32),
            np.zeros(bound, dtype=np.int32), np.zeros(3 * bound), np.zeros(nb * CS_ROWS * BATCH),
            np.zeros(3 * bound), np.zeros((n_vertices, 3), dtype=np.int32), np.zeros(ms),
            np.zeros(LR_ROWS * BATCH), np.zeros(ms), np.zeros(ms), np.zeros(ACC_ROWS * BATCH),
            np.zeros(n_cells, dtype=np.int32), np.zeros(n_cells, dtype=np.int32),
            np.zeros(max_sides + 1, dtype=np.int32), lay, np.zeros((nb, 3), dtype=np.int64),
            np.zeros(nb), np.zeros(nb, dtype=np.int32))


@kernel
def batch_rows(cell_sides, max_sides, order, batches):
    """The batch table and ``order`` (a counting sort of the cells by side number, then index);
    returns the number of batches. Cells with side numbers outside 3..max_sides are left out."""
    N = cell_sides.shape[0]
    count = np.zeros(max_sides + 1, dtype=np.int64)
    for c in range(N):
        M = cell_sides[c]
        if M >= 3 and M <= max_sides:
            count[M] += 1
    fill = np.zeros(max_sides + 1, dtype=np.int64)
    n = 0
    for M in range(3, max_sides + 1):
        fill[M] = n
        n += count[M]
    for c in range(N):
        M = cell_sides[c]
        if M >= 3 and M <= max_sides:
            order[fill[M]] = c
            fill[M] += 1
    nb = 0
    base = 0
    s = 0
    for M in range(3, max_sides + 1):
        end = s + count[M]
        while s < end:
            cnt = min(BATCH, end - s)
            batches[nb, BT_M] = M
            batches[nb, BT_N] = cnt
            batches[nb, BT_FIRST] = s
            batches[nb, BT_BASE] = base
            batches[nb, BT_LIVE] = cnt
            base += 3 * M * BATCH
            nb += 1
            s += cnt
    return nb


@kernel
def batch_corners(cell_vertices, order, batches, b0, b1, gv):
    """Batches ``b0`` to ``b1``: their corners' vertices into ``gv``."""
    for b in range(b0, b1):
        M = batches[b, BT_M]
        cnt = batches[b, BT_N]
        s = batches[b, BT_FIRST]
        base = batches[b, BT_BASE]
        g0 = base // 3
        for k in range(M):
            for j in range(BATCH):
                c = order[s + j] if j < cnt else order[s]
                gv[g0 + k * BATCH + j] = cell_vertices[c, k]


@kernel(inline="always")
def cell_column(vertex_cells, q, c):
    """The column of cell ``c`` in vertex ``q``'s row of ``vertex_cells``."""
    r = 0
    while r < 2 and vertex_cells[q, r] != c:
        r += 1
    return r


@kernel
def corner_slots(cell_vertices, vertex_cells, order, batches, b0, b1, vslot):
    """Batches ``b0`` to ``b1``: each real corner's position in the layout into its vertex's row
    of ``vslot``, in the column of its cell in ``vertex_cells``. A vertex sums its three corner
    forces in that order, which does not depend on the layout, so a step is the same whatever
    batches its cells sit in (``relayout_flipped`` moves cells between full rebuilds, and a
    resumed run starts from a fresh layout). No two corners share an entry: ranges of batches
    can run at the same time."""
    B = BATCH
    for b in range(b0, b1):
        M = batches[b, BT_M]
        cnt = batches[b, BT_N]
        s = batches[b, BT_FIRST]
        base = batches[b, BT_BASE]
        for k in range(M):
            for j in range(cnt):
                c = order[s + j]
                q = cell_vertices[c, k]
                vslot[q, cell_column(vertex_cells, q, c)] = base + 3 * k * B + j


@kernel
def lane_table(order, batches, b0, b1, lane_of, batch_of):
    """Batches ``b0`` to ``b1`` of a fresh layout: each cell's position and batch."""
    for b in range(b0, b1):
        s = batches[b, BT_FIRST]
        for j in range(batches[b, BT_N]):
            c = order[s + j]
            lane_of[c] = s + j
            batch_of[c] = b


@kernel
def layout_top(batches, nb, open_batch, lay):
    """``lay`` and ``open_batch`` of a fresh layout of ``nb`` batches (no overflow yet)."""
    open_batch[:] = -1
    lay[Y_NB] = nb
    lay[Y_OVER] = 0
    if nb > 0:
        lay[Y_POS] = batches[nb - 1, BT_FIRST] + batches[nb - 1, BT_N]
        lay[Y_BASE] = batches[nb - 1, BT_BASE] + 3 * batches[nb - 1, BT_M] * BATCH
    else:
        lay[Y_POS] = 0
        lay[Y_BASE] = 0


@kernel
def build_batches(cell_vertices, cell_sides, vertex_cells, order, batches, gv, vslot, lane_of,
                  batch_of, open_batch, lay):
    """Group the cells by side number into batches of BATCH lanes; returns the number of batches.

    ``order`` lists the cells by side number (then index); batch row (M, lanes, first, base,
    live): lane j < lanes is cell ``order[first + j]``, its corner k's vertex is
    ``gv[base/3 + k BATCH + j]``; lanes from ``lanes`` to BATCH repeat lane 0. ``vslot``
    (V, 3) gets, for each vertex, the positions ``base + 3 k BATCH + j`` of its three corners
    in the batch layout (coordinate d at ``+ d BATCH``), in the order of its cells in
    ``vertex_cells``, so that the move pass can gather the corner forces instead of the cell
    pass scattering them. ``lane_of``, ``batch_of``, ``open_batch`` and ``lay`` start afresh
    (no overflow batches).
    """
    nb = batch_rows(cell_sides, cell_vertices.shape[1], order, batches)
    batch_corners(cell_vertices, order, batches, 0, nb, gv)
    vslot[:, :] = -1
    corner_slots(cell_vertices, vertex_cells, order, batches, 0, nb, vslot)
    lane_table(order, batches, 0, nb, lane_of, batch_of)
    layout_top(batches, nb, open_batch, lay)
    return nb


@kernel(parallel=True)
def build_batches_threads(cell_vertices, cell_sides, vertex_cells, order, batches, gv, vslot,
                          lane_of, batch_of, open_batch, lay, n_chunks):
    """``build_batches`` with the corner tables filled in ``n_chunks`` ranges of batches, then of
    vertices, in parallel; every entry is written by one range, so the tables are the serial
    ones."""
    nb = batch_rows(cell_sides, cell_vertices.shape[1], order, batches)
    V = vertex_cells.shape[0]
    for c in prange(n_chunks):
        q0 = c * V // n_chunks
        q1 = (c + 1) * V // n_chunks
        vslot[q0:q1, :] = -1
    for c in prange(n_chunks):
        b0 = c * nb // n_chunks
        b1 = (c + 1) * nb // n_chunks
        batch_corners(cell_vertices, order, batches, b0, b1, gv)
        corner_slots(cell_vertices, vertex_cells, order, batches, b0, b1, vslot)
        lane_table(order, batches, b0, b1, lane_of, batch_of)
    layout_top(batches, nb, open_batch, lay)
    return nb


@kernel(inline="always")
def _add_unique(a, n, x):
    for i in range(n):
        if a[i] == x:
            return n
    a[n] = x
    return n + 1


@kernel
def refill_batch(b, cell_vertices, order, batches, gv, lane_of):
    """Batch ``b`` after cells left or joined it: its live lanes' corners from ``cell_vertices``,
    and every other lane (dead, or padding) a copy of the first live one, in ``gv`` and, below
    the lane count, in ``order`` (so that it computes and writes exactly what that lane does).
    A lane is live when its cell's ``lane_of`` is its position."""
    B = BATCH
    M = batches[b, BT_M]
    n = batches[b, BT_N]
    s = batches[b, BT_FIRST]
    g0 = batches[b, BT_BASE] // 3
    L = -1
    for j in range(n):
        c = order[s + j]
        if lane_of[c] == s + j:
            if L < 0:
                L = j
            for k in range(M):
                gv[g0 + k * B + j] = cell_vertices[c, k]
    if L < 0:
        return
    cL = order[s + L]
    for j in range(B):
        if j >= n or lane_of[order[s + j]] != s + j:
            if j < n:
                order[s + j] = cL
            for k in range(M):
                gv[g0 + k * B + j] = gv[g0 + k * B + L]


@kernel
def relayout_flipped(cells, n, cell_vertices, cell_sides, vertex_cells, order, batches, gv,
                     vslot, lane_of, batch_of, open_batch, lay, affected):
    """After T1 flips: move the ``n`` flipped cells ``cells`` to overflow batches, in place.

    A flip changes the side numbers of its four cells and moves only the two vertices of its
    bond, which belong to those four cells alone: every other cell's forces stand. So instead of
    a full rebuild, each flipped cell's lane dies (it becomes a copy of a live lane of its batch,
    ``refill_batch``; a batch with no live lane is skipped) and the cell joins the open overflow
    batch of its new side number (a fresh one when that is full), and the vertices of the
    flipped cells get their new corner slots. The batches whose lanes changed are listed in
    ``affected``; the cell pass must be redone on them alone. Returns their number, or -1 when
    the overflow capacity (``lay``) is used up: then rebuild the layout from scratch.
    """
    B = BATCH
    n_aff = 0
    for i in range(n):
        c = cells[i]
        b = batch_of[c]
        lane_of[c] = -1
        batches[b, BT_LIVE] -= 1
        n_aff = _add_unique(affected, n_aff, b)
    for i in range(n):
        c = cells[i]
        M = cell_sides[c]
        if lay[Y_OVER] >= lay[Y_OVER_CAP]:
            return -1
        ob = open_batch[M]
        if ob < 0 or batches[ob, BT_N] == B:
            nb = lay[Y_NB]
            pos = lay[Y_POS]
            base = lay[Y_BASE]
            if nb + 1 > lay[Y_NB_CAP] or pos + B > lay[Y_POS_CAP] or base + 3 * M * B > lay[Y_BASE_CAP]:
                return -1
            batches[nb, BT_M] = M
            batches[nb, BT_N] = 0
            batches[nb, BT_FIRST] = pos
            batches[nb, BT_BASE] = base
            batches[nb, BT_LIVE] = 0
            lay[Y_NB] = nb + 1
            lay[Y_POS] = pos + B
            lay[Y_BASE] = base + 3 * M * B
            open_batch[M] = nb
            ob = nb
        p = batches[ob, BT_FIRST] + batches[ob, BT_N]
        order[p] = c
        lane_of[c] = p
        batch_of[c] = ob
        batches[ob, BT_N] += 1
        batches[ob, BT_LIVE] += 1
        lay[Y_OVER] += 1
        n_aff = _add_unique(affected, n_aff, ob)
    for a in range(n_aff):
        refill_batch(affected[a], cell_vertices, order, batches, gv, lane_of)
    for i in range(n):
        c = cells[i]
        b = batch_of[c]
        j = lane_of[c] - batches[b, BT_FIRST]
        base = batches[b, BT_BASE]
        for k in range(cell_sides[c]):
            q = cell_vertices[c, k]
            vslot[q, cell_column(vertex_cells, q, c)] = base + 3 * k * B + j
    return n_aff


@kernel
def reduce_batches(bint, bl2, nb):
    """The cell pass's returns (first inverted cell or -1, short edges, shortest edge squared)
    from its per-batch ones: a minimum and an integer sum, whatever the order."""
    bad = -1
    n_short = 0
    l2min = np.inf
    for b in range(nb):
        if bint[b, 0] >= 0 and (bad < 0 or bint[b, 0] < bad):
            bad = bint[b, 0]
        n_short += bint[b, 1]
        if bl2[b] < l2min:
            l2min = bl2[b]
    return bad, n_short, l2min


@kernel
def batches_shear_sum(bint, nb):
    """The sum over every cell's edges of ``e_x e_y / |e|`` from the cell pass's per-batch sums
    (``bint[:, 2]``, fixed point; a passive pass only, ``active`` False, as the sheared box's
    are: a traction run's pass does not pay for it): the same in any layout of the cells in batches, serial or
    on threads, to ``1 / SXY_SCALE`` per cell. Each bond is an edge of two cells, so
    ``Lambda / (2 A)`` times it is the shear stress ``sigma_xy`` of the positions of the pass
    (``spaces.sheared.shear_stress``, summed over the bonds)."""
    s = np.int64(0)
    for b in range(nb):
        s += bint[b, 2]
    return s / SXY_SCALE


@kernel
def tilt_correction(M, n, kind, prm, A, G, acc):
    """The area weight of triangles near edge-on, for one batch of ``batch_cells``.

    The main loop counts every triangle ``|s|`` below ``TILT`` with ``sign(s)``; for those
    triangles this replaces it by ``geometry.tilt_weight`` (as ``energy.energy_gradient_kernel``
    does): the area gains ``|c| (h - sign s)``, the triangle's ``t`` gains ``(h - s h' - sign s)
    c/|c| + h' n``, which goes to the corner sums ``G`` and ``R_GS``, and on the sphere the
    turning normal adds ``sum h' (I - n n^T) c / |Xc|`` to ``R_GS`` with a minus sign (the
    uniform term of every corner). ``A`` holds the batch's corners ``a_k``.
    """
    B = BATCH
    for j in range(n):
        inn = TILT / np.sqrt(acc[R_IN * B + j])
        nux = acc[R_N * B + j] * inn
        nuy = acc[(R_N + 1) * B + j] * inn
        nuz = acc[(R_N + 2) * B + j] * inn
        dnx = 0.0
        dny = 0.0
        dnz = 0.0
        for k in range(M):
            kp = k + 1 if k + 1 < M else 0
            ax = A[3 * k * B + j]
            ay = A[(3 * k + 1) * B + j]
            az = A[(3 * k + 2) * B + j]
            bx = A[3 * kp * B + j]
            by = A[(3 * kp + 1) * B + j]
            bz = A[(3 * kp + 2) * B + j]
            cx = ay * bz - az * by
            cy = az * bx - ax * bz
            cz = ax * by - ay * bx
            c2 = cx * cx + cy * cy + cz * cz
            cn = cx * nux + cy * nuy + cz * nuz
            if not (c2 > 0.0 and cn * cn < TILT * TILT * c2):
                continue
            ic = 1.0 / np.sqrt(c2)
            so = cn * ic
            h, hp = tilt_weight(so)
            sg = math.copysign(1.0, so)
            acc[R_AREA * B + j] += c2 * ic * (h - sg)
            w = ic * (h - so * hp - sg)
            tx = cx * w + hp * nux
            ty = cy * w + hp * nuy
            tz = cz * w + hp * nuz
            px = by * tz - bz * ty
            py = bz * tx - bx * tz
            pz = bx * ty - by * tx
            qx = ty * az - tz * ay
            qy = tz * ax - tx * az
            qz = tx * ay - ty * ax
            G[3 * k * B + j] += px
            G[(3 * k + 1) * B + j] += py
            G[(3 * k + 2) * B + j] += pz
            G[3 * kp * B + j] += qx
            G[(3 * kp + 1) * B + j] += qy
            G[(3 * kp + 2) * B + j] += qz
            acc[R_GS * B + j] += px + qx
            acc[(R_GS + 1) * B + j] += py + qy
            acc[(R_GS + 2) * B + j] += pz + qz
            dnx += hp * (cx - cn * nux)
            dny += hp * (cy - cn * nuy)
            dnz += hp * (cz - cn * nuz)
        if len(prm) == 1:
            ir = inn
            acc[R_GS * B + j] -= dnx * ir
            acc[(R_GS + 1) * B + j] -= dny * ir
            acc[(R_GS + 2) * B + j] -= dnz * ir


@kernel
def batch_cells(M, n, kind, prm, w, A, C, Lr, Fo, K, A0, hl, kappa, vdt, l2_short, active,
                corotate, rot, G, E, acc):
    """The cell pass of one batch of BATCH cells with M sides (the first ``n`` lanes real).

    ``w`` (3 M BATCH) holds the lanes' vertex positions, ``A`` (3 M BATCH) their corners
    ``a_k(t)`` from the last call (replaced by the new ones), ``C`` (CS_ROWS BATCH) their centres
    and inertia (replaced), ``Lr`` (LR_ROWS BATCH) polarity and traction in and out. With
    ``corotate`` the last step is finished first: springs (when ``active``) and the rotation
    ``Omega dt = I^-1 sum_k a_k(t) x a_k(t + dt)`` by its series (``L_TH`` and ``L_W`` keep the
    angle^2 and Omega dt for the exact formula where the series does not hold), then the
    projection on the tangent plane at the new centre. ``rot`` (1.0 or 0.0) scales the
    rotation: 0.0 is the ``project`` polarity transport (only the re-projection). Writes the force on each corner
    (area, perimeter and traction) to ``Fo`` (3 M BATCH) and the summed ``c.n`` (twice the
    signed area) to ``L_CN``; returns the number of the lanes' edges with a squared length
    below ``l2_short`` and the smallest squared edge length of the batch (padding lanes copy a
    real cell, so they cannot lower it). ``G``, ``E`` (3 M BATCH) and ``acc`` (ACC_ROWS BATCH)
    are scratch.
    """
    B = BATCH
    inv_m = 1.0 / M
    n_short = 0
    n_tilt = 0
    for j in range(B):
        acc[R_S * B + j] = 0.0
        acc[(R_S + 1) * B + j] = 0.0
        acc[(R_S + 2) * B + j] = 0.0
    for k in range(1, M):
        for j in range(B):
            dx, dy, dz = disp(kind, prm, w[j], w[B + j], w[2 * B + j], w[3 * k * B + j],
                              w[(3 * k + 1) * B + j], w[(3 * k + 2) * B + j])
            acc[R_S * B + j] += dx
            acc[(R_S + 1) * B + j] += dy
            acc[(R_S + 2) * B + j] += dz
    for j in range(B):
        sx = acc[R_S * B + j] * inv_m
        sy = acc[(R_S + 1) * B + j] * inv_m
        sz = acc[(R_S + 2) * B + j] * inv_m
        acc[R_S * B + j] = sx
        acc[(R_S + 1) * B + j] = sy
        acc[(R_S + 2) * B + j] = sz
        cx0 = w[j] + sx
        cy0 = w[B + j] + sy
        cz0 = w[2 * B + j] + sz
        acc[R_XC * B + j] = cx0
        acc[(R_XC + 1) * B + j] = cy0
        acc[(R_XC + 2) * B + j] = cz0
        nx, ny, nz = normal_dir(kind, prm, cx0, cy0, cz0)
        acc[R_N * B + j] = nx
        acc[(R_N + 1) * B + j] = ny
        acc[(R_N + 2) * B + j] = nz
        for r in range(R_AREA, R_N):
            acc[r * B + j] = 0.0
        for r in range(R_Q, ACC_ROWS):
            acc[r * B + j] = 0.0
        acc[R_LMIN * B + j] = np.inf
        acc[R_IN * B + j] = TILT * TILT * (nx * nx + ny * ny + nz * nz)
    # Triangle k = (a_k, a_{k+1}) with unit normal t_k gives a_{k+1} x t_k / 2 to corner k
    # and t_k x a_k / 2 to corner k+1 (dA/da); G_k = p_k + q_{k-1} sums both (times 2).
    # Bond k runs from corner k to k+1: its unit vector goes to E_k.
    for k in range(M):
        kp = k + 1 if k + 1 < M else 0
        for j in range(B):
            x0 = w[j]
            y0 = w[B + j]
            z0 = w[2 * B + j]
            ax, ay, az = disp(kind, prm, x0, y0, z0, w[3 * k * B + j], w[(3 * k + 1) * B + j],
                              w[(3 * k + 2) * B + j])
            ax -= acc[R_S * B + j]
            ay -= acc[(R_S + 1) * B + j]
            az -= acc[(R_S + 2) * B + j]
            bx, by, bz = disp(kind, prm, x0, y0, z0, w[3 * kp * B + j], w[(3 * kp + 1) * B + j],
                              w[(3 * kp + 2) * B + j])
            bx -= acc[R_S * B + j]
            by -= acc[(R_S + 1) * B + j]
            bz -= acc[(R_S + 2) * B + j]
            cx = ay * bz - az * by
            cy = az * bx - ax * bz
            cz = ax * by - ay * bx
            c2 = cx * cx + cy * cy + cz * cz
            cn = cx * acc[R_N * B + j] + cy * acc[(R_N + 1) * B + j] + cz * acc[(R_N + 2) * B + j]
            # An inverted triangle counts negatively (oriented area, as in
            # energy.energy_gradient_kernel); copysign keeps the loop free of branches. A triangle
            # near edge-on (|s| < TILT) is only counted here; ``tilt_correction`` then puts in
            # its weight (geometry.tilt_weight), in the rare batches that have one.
            ic = math.copysign(1.0 / np.sqrt(c2) if c2 > 0.0 else 0.0, cn)
            acc[R_AREA * B + j] += c2 * ic
            acc[R_CN * B + j] += cn
            # (padding lanes copy a real cell: counting them too changes nothing)
            n_tilt += np.int64(cn * cn < c2 * acc[R_IN * B + j])
            tx = cx * ic
            ty = cy * ic
            tz = cz * ic
            px = by * tz - bz * ty
            py = bz * tx - bx * tz
            pz = bx * ty - by * tx
            G[3 * k * B + j] = px + acc[R_Q * B + j]
            G[(3 * k + 1) * B + j] = py + acc[(R_Q + 1) * B + j]
            G[(3 * k + 2) * B + j] = pz + acc[(R_Q + 2) * B + j]
            qx = ty * az - tz * ay
            qy = tz * ax - tx * az
            qz = tx * ay - ty * ax
            acc[R_Q * B + j] = qx
            acc[(R_Q + 1) * B + j] = qy
            acc[(R_Q + 2) * B + j] = qz
            acc[R_GS * B + j] += px + qx
            acc[(R_GS + 1) * B + j] += py + qy
            acc[(R_GS + 2) * B + j] += pz + qz
            acc[R_MOM * B + j] += ax * ax
            acc[(R_MOM + 1) * B + j] += ay * ay
            acc[(R_MOM + 2) * B + j] += az * az
            acc[(R_MOM + 3) * B + j] += ax * ay
            acc[(R_MOM + 4) * B + j] += ax * az
            acc[(R_MOM + 5) * B + j] += ay * az
            ex = bx - ax
            ey = by - ay
            ez = bz - az
            l2 = ex * ex + ey * ey + ez * ez
            # An integer sum (it vectorises) over the real lanes (copies would count twice).
            n_short += np.int64(l2 < l2_short) * np.int64(j < n)
            # A lane-wise minimum (a vector select), reduced over the lanes after the loop.
            lm = acc[R_LMIN * B + j]
            acc[R_LMIN * B + j] = l2 if l2 < lm else lm
            il = rsqrt(l2)
            if not active:  # the sheared box's passes: no traction acts (its stress, below)
                acc[R_SXY * B + j] += ex * ey * il
            E[3 * k * B + j] = ex * il
            E[(3 * k + 1) * B + j] = ey * il
            E[(3 * k + 2) * B + j] = ez * il
            # Torque of the last step, a_k(t) x a_k(t + dt); then keep a_k(t + dt).
            ox = A[3 * k * B + j]
            oy = A[(3 * k + 1) * B + j]
            oz = A[(3 * k + 2) * B + j]
            acc[R_GAM * B + j] += oy * az - oz * ay
            acc[(R_GAM + 1) * B + j] += oz * ax - ox * az
            acc[(R_GAM + 2) * B + j] += ox * ay - oy * ax
            A[3 * k * B + j] = ax
            A[(3 * k + 1) * B + j] = ay
            A[(3 * k + 2) * B + j] = az
    l2min = np.inf
    for j in range(B):
        G[j] += acc[R_Q * B + j]
        G[B + j] += acc[(R_Q + 1) * B + j]
        G[2 * B + j] += acc[(R_Q + 2) * B + j]
        if acc[R_LMIN * B + j] < l2min:
            l2min = acc[R_LMIN * B + j]
    if n_tilt:
        tilt_correction(M, n, kind, prm, A, G, acc)
    for j in range(B):
        px = Lr[L_P * B + j]
        py = Lr[(L_P + 1) * B + j]
        pz = Lr[(L_P + 2) * B + j]
        f = Lr[L_F * B + j]
        cx0 = acc[R_XC * B + j]
        cy0 = acc[(R_XC + 1) * B + j]
        cz0 = acc[(R_XC + 2) * B + j]
        if corotate:
            wx, wy, wz = solve3(C[S_I * B + j], C[(S_I + 1) * B + j], C[(S_I + 2) * B + j],
                                C[(S_I + 3) * B + j], C[(S_I + 4) * B + j],
                                C[(S_I + 5) * B + j], acc[R_GAM * B + j],
                                acc[(R_GAM + 1) * B + j], acc[(R_GAM + 2) * B + j])
            # A factor, not a branch, so that the lane loop stays straight vector code.
            wx *= rot
            wy *= rot
            wz *= rot
            if active:
                dcx, dcy, dcz = disp(kind, prm, C[S_XC * B + j], C[(S_XC + 1) * B + j],
                                     C[(S_XC + 2) * B + j], cx0, cy0, cz0)
                f -= kappa * (px * dcx + py * dcy + pz * dcz - vdt)
            th2 = wx * wx + wy * wy + wz * wz
            Lr[L_TH * B + j] = th2
            Lr[L_W * B + j] = wx
            Lr[(L_W + 1) * B + j] = wy
            Lr[(L_W + 2) * B + j] = wz
            px, py, pz = rotate_series(px, py, pz, wx, wy, wz, th2)
            px, py, pz = tangent_unit(px, py, pz, acc[R_N * B + j], acc[(R_N + 1) * B + j],
                                      acc[(R_N + 2) * B + j])
        Lr[L_PN * B + j] = px
        Lr[(L_PN + 1) * B + j] = py
        Lr[(L_PN + 2) * B + j] = pz
        Lr[L_FN * B + j] = f
        Lr[L_CN * B + j] = acc[R_CN * B + j]
        pref = K * (0.5 * acc[R_AREA * B + j] - A0)
        acc[R_H * B + j] = -0.5 * pref
        kx = 0.5 * pref * inv_m * acc[R_GS * B + j]
        ky = 0.5 * pref * inv_m * acc[(R_GS + 1) * B + j]
        kz = 0.5 * pref * inv_m * acc[(R_GS + 2) * B + j]
        if active:
            s = f * inv_m
            kx += s * px
            ky += s * py
            kz += s * pz
        acc[R_K * B + j] = kx
        acc[(R_K + 1) * B + j] = ky
        acc[(R_K + 2) * B + j] = kz
        sxx = acc[R_MOM * B + j]
        syy = acc[(R_MOM + 1) * B + j]
        szz = acc[(R_MOM + 2) * B + j]
        C[S_XC * B + j] = cx0
        C[(S_XC + 1) * B + j] = cy0
        C[(S_XC + 2) * B + j] = cz0
        C[S_I * B + j] = syy + szz
        C[(S_I + 1) * B + j] = -acc[(R_MOM + 3) * B + j]
        C[(S_I + 2) * B + j] = -acc[(R_MOM + 4) * B + j]
        C[(S_I + 3) * B + j] = sxx + szz
        C[(S_I + 4) * B + j] = -acc[(R_MOM + 5) * B + j]
        C[(S_I + 5) * B + j] = sxx + syy
    for k in range(M):
        km = k - 1 if k > 0 else M - 1
        for d in range(3):
            for j in range(B):
                Fo[(3 * k + d) * B + j] = (acc[R_H * B + j] * G[(3 * k + d) * B + j]
                                           + acc[(R_K + d) * B + j]
                                           + hl * (E[(3 * k + d) * B + j] - E[(3 * km + d) * B + j]))
    return n_short, l2min


@kernel(inline="always")
def load_lanes(order, c0, n, polarity, traction, Lr):
    """A batch's polarities and tractions into its lanes (padding lanes: lane 0's)."""
    B = BATCH
    for j in range(B):
        c = order[c0 + j] if j < n else order[c0]
        Lr[L_P * B + j] = polarity[c, 0]
        Lr[(L_P + 1) * B + j] = polarity[c, 1]
        Lr[(L_P + 2) * B + j] = polarity[c, 2]
        Lr[L_F * B + j] = traction[c]


@kernel
def step_batches(X, order, batches, b0, b1, gv, ca, cs, fo, polarity, traction, kind, params, K,
                 A0, Lam, kappa, v, dt, l2_short, active, corotate, rot, w, Lr, G, E, acc, bint,
                 bl2):
    """``step_pass`` over the batches ``b0 <= b < b1`` only (same returns, and each batch's own
    in ``bint``, ``bl2``): the batches write disjoint parts of every output, so ranges of them
    can run on different threads. A batch with no live lane is skipped."""
    prm = params  # a tuple: already in registers
    B = BATCH
    hl = 0.5 * Lam  # each bond is in two cells, Lambda/2 each
    vdt = v * dt
    bad = -1
    n_short = 0
    l2min = np.inf
    for b in range(b0, b1):
        if batches[b, BT_LIVE] == 0:
            bint[b, 0] = -1
            bint[b, 1] = 0
            bint[b, 2] = 0
            bl2[b] = np.inf
            continue
        M = batches[b, BT_M]
        n = batches[b, BT_N]
        c0 = batches[b, BT_FIRST]
        base = batches[b, BT_BASE]
        A = ca[base:base + 3 * M * B]
        Fo = fo[base:base + 3 * M * B]
        vv = gv[base // 3:base // 3 + M * B]
        C = cs[b * CS_ROWS * B:(b + 1) * CS_ROWS * B]
        for k in range(M):
            for j in range(B):
                q = np.uint32(vv[k * B + j])
                w[3 * k * B + j] = X[q, 0]
                w[(3 * k + 1) * B + j] = X[q, 1]
                w[(3 * k + 2) * B + j] = X[q, 2]
        load_lanes(order, c0, n, polarity, traction, Lr)
        ns, lm = batch_cells(M, n, kind, prm, w, A, C, Lr, Fo, K, A0, hl, kappa, vdt, l2_short,
                             active, corotate, rot, G, E, acc)
        n_short += ns
        if lm < l2min:
            l2min = lm
        bad_b = -1
        redo = False
        for j in range(n):
            c = order[c0 + j]
            if not Lr[L_CN * B + j] > 0.0 and (bad_b < 0 or c < bad_b):
                bad_b = c
            px = Lr[L_PN * B + j]
            py = Lr[(L_PN + 1) * B + j]
            pz = Lr[(L_PN + 2) * B + j]
            f = Lr[L_FN * B + j]
            if corotate and Lr[L_TH * B + j] >= SMALL_ANGLE_SQ:
                # Rare: an angle beyond the series, the exact formula (the forces redone below).
                rx, ry, rz = rotate(Lr[L_P * B + j], Lr[(L_P + 1) * B + j],
                                    Lr[(L_P + 2) * B + j], Lr[L_W * B + j],
                                    Lr[(L_W + 1) * B + j], Lr[(L_W + 2) * B + j])
                nx, ny, nz = normal_dir(kind, prm, C[S_XC * B + j], C[(S_XC + 1) * B + j],
                                        C[(S_XC + 2) * B + j])
                rx, ry, rz = tangent_unit(rx, ry, rz, nx, ny, nz)
                redo = True
                px = rx
                py = ry
                pz = rz
            if corotate:
                polarity[c, 0] = px
                polarity[c, 1] = py
                polarity[c, 2] = pz
                traction[c] = f
        if redo and active:
            # The corner forces of the new polarities, as a pass at these positions computes
            # them: the forces are a function of the state alone, however it was reached.
            load_lanes(order, c0, n, polarity, traction, Lr)
            batch_cells(M, n, kind, prm, w, A, C, Lr, Fo, K, A0, hl, kappa, vdt, l2_short,
                        active, False, rot, G, E, acc)
        bint[b, 0] = bad_b
        bint[b, 1] = ns
        bl2[b] = lm
        # Each cell once, in fixed point: an integer sum is the same in any order, so the
        # stress does not depend on how the cells were laid out in batches. Only a batch with
        # fewer live lanes than lanes holds copies (the lanes flipped cells left, which
        # relayout_flipped fills with live ones), and only there is a lane compared with the
        # lanes before it.
        q = np.int64(0)
        copies = batches[b, BT_LIVE] < n
        for j in range(n if not active else 0):
            once = True
            if copies:
                c = order[c0 + j]
                for i in range(j):
                    if order[c0 + i] == c:
                        once = False
            if once:
                q += np.int64(math.floor(acc[R_SXY * B + j] * SXY_SCALE + 0.5))
        bint[b, 2] = q
        if bad_b >= 0 and (bad < 0 or bad_b < bad):
            bad = bad_b
    return bad, n_short, l2min


@kernel
def step_pass(X, order, batches, n_batches, gv, ca, cs, fo, polarity, traction, kind, params, K,
              A0, Lam, kappa, v, dt, l2_short, active, corotate, rot, w, Lr, G, E, acc, bint, bl2):
    """Every cell's forces at the positions ``X``, and (``corotate``) the end of the last step.

    With ``corotate`` it first finishes the step that moved the vertices from the corners
    ``a_k(t)`` kept in ``ca`` to ``X``: springs ``f -= kappa (p.u_alpha - v) dt`` (when
    ``active``) and the polarity rotation ``Rot(Omega dt)`` with
    ``Omega dt = I^-1 sum_k a_k(t) x a_k(t + dt)`` (the chord-velocity torque times dt: the
    ``u_alpha`` and ``a_k(t)`` parts vanish by ``sum a_k = 0``), then the tangent
    re-projection at the new centre (``rot`` = 0.0 drops the rotation and keeps the
    re-projection: the ``project`` polarity transport). Then it writes to ``fo`` (batch layout) each cell's area,
    perimeter and traction forces on its corners, for ``move_pass`` to gather, and keeps the
    corners, centres and inertia of these positions (``ca``, ``cs``) for the next call
    (``batch_cells`` per batch).

    Returns (first cell with a non-positive signed area or -1, the number of cell edges with
    a squared length below ``l2_short``: each short bond counts twice, the smallest squared
    edge length: the shortest bond, squared).
    """
    return step_batches(X, order, batches, 0, n_batches, gv, ca, cs, fo, polarity, traction, kind,
                        params, K, A0, Lam, kappa, v, dt, l2_short, active, corotate, rot, w, Lr, G,
                        E, acc, bint, bl2)


@kernel(parallel=True)
def step_pass_threads(X, order, batches, n_batches, gv, ca, cs, fo, polarity, traction, kind, params,
                      K, A0, Lam, kappa, v, dt, l2_short, active, corotate, rot, max_sides, n_chunks,
                      bint, bl2):
    """``step_pass`` with the batches cut into ``n_chunks`` contiguous ranges run in parallel
    (``prange``), each with its own scratch. Every batch does the same arithmetic as in the
    serial pass, writes its own cells and corners and its own returns (``bint``, ``bl2``), which
    ``reduce_batches`` combines by minimum and by an integer sum, whatever the order: the
    result is the serial one bit for bit.
    """
    ms = 3 * max_sides * BATCH
    for c in prange(n_chunks):
        b0 = c * n_batches // n_chunks
        b1 = (c + 1) * n_batches // n_chunks
        w = np.empty(ms)
        G = np.empty(ms)
        E = np.empty(ms)
        Lr = np.empty(LR_ROWS * BATCH)
        acc = np.empty(ACC_ROWS * BATCH)
        step_batches(X, order, batches, b0, b1, gv, ca, cs, fo, polarity, traction, kind, params, K,
                     A0, Lam, kappa, v, dt, l2_short, active, corotate, rot, w, Lr, G, E, acc, bint,
                     bl2)
    return reduce_batches(bint, bl2, n_batches)


@kernel
def vertex_velocity(m, X, fo, vslot, kind, prm):
    """Vertex ``m``'s velocity: the sum of its three corner forces ``fo`` (``vslot``), projected
    on the tangent plane (zeta = 1)."""
    B = BATCH
    s0 = np.uint32(vslot[m, 0])
    s1 = np.uint32(vslot[m, 1])
    s3 = np.uint32(vslot[m, 2])
    fx = fo[s0] + fo[s1] + fo[s3]
    fy = fo[s0 + B] + fo[s1 + B] + fo[s3 + B]
    fz = fo[s0 + 2 * B] + fo[s1 + 2 * B] + fo[s3 + 2 * B]
    return tangent_on(kind, prm, X[m, 0], X[m, 1], X[m, 2], fx, fy, fz)


@kernel
def displace_vertex(m, X, X_old, ux, uy, uz, h, kind, prm):
    """``X_m <- put_back(X_m + u h)``, the old position kept in ``X_old``."""
    x = X[m, 0]
    y = X[m, 1]
    z = X[m, 2]
    X_old[m, 0] = x
    X_old[m, 1] = y
    X_old[m, 2] = z
    X[m, 0] = x + ux * h
    X[m, 1] = y + uy * h
    X[m, 2] = z + uz * h
    put_back(kind, prm, X, m)


@kernel
def move_vertex(m, X, fo, vslot, X_old, kind, prm, dt):
    """Vertex ``m``'s move of ``move_pass``; returns its ``|u|^2``."""
    ux, uy, uz = vertex_velocity(m, X, fo, vslot, kind, prm)
    displace_vertex(m, X, X_old, ux, uy, uz, dt, kind, prm)
    return ux * ux + uy * uy + uz * uz


@kernel
def restore(X, X_old):
    """``X <- X_old``: a move whose speeds were not finite is undone."""
    for m in range(X.shape[0]):
        X[m, 0] = X_old[m, 0]
        X[m, 1] = X_old[m, 1]
        X[m, 2] = X_old[m, 2]


@kernel
def move_pass(X, fo, vslot, X_old, kind, params, dt):
    """Velocity and move of every vertex from the corner forces ``fo`` of ``step_pass``.

    ``F_m`` is the sum of vertex m's three corner forces (``vslot``), ``u = (I - n n^T) F``
    (zeta = 1), ``X <- put_back(X + u dt)``; the old positions go to ``X_old``. Returns
    ``sum |u|^2``; when it is not finite, ``X`` is restored from ``X_old`` before returning,
    so nothing has moved.
    """
    prm = params  # a tuple: already in registers
    s2 = 0.0
    for m in range(X.shape[0]):
        s2 += move_vertex(m, X, fo, vslot, X_old, kind, prm, dt)
    if not is_finite(s2):
        restore(X, X_old)
    return s2


@kernel(parallel=True)
def move_pass_threads(X, fo, vslot, X_old, kind, params, dt):
    """``move_pass`` over the vertices in parallel: each vertex's move is its own, so ``X`` is
    the serial result bit for bit; the returned sum is only tested for being finite (its
    rounding depends on the threads)."""
    prm = params
    s2 = 0.0
    for m in prange(X.shape[0]):
        s2 += move_vertex(m, X, fo, vslot, X_old, kind, prm, dt)
    if not is_finite(s2):
        restore(X, X_old)
    return s2


@kernel(inline="always")
def store_velocity(m, X, fo, vslot, kind, prm, U):
    """Vertex ``m``'s velocity (``vertex_velocity``) into ``U[m]``; returns ``|u|^2``."""
    ux, uy, uz = vertex_velocity(m, X, fo, vslot, kind, prm)
    U[m, 0] = ux
    U[m, 1] = uy
    U[m, 2] = uz
    return ux * ux + uy * uy + uz * uz


@kernel
def gather_velocities(X, fo, vslot, kind, params, U):
    """The velocity of every vertex into ``U`` (V, 3), as ``move_pass`` computes it (the sum of
    its three corner forces, projected on the tangent plane; zeta = 1), without moving.
    Returns the largest ``|u|^2``; it is not finite when any velocity is not.
    """
    prm = params
    u2max = 0.0
    s2 = 0.0
    for m in range(X.shape[0]):
        u2 = store_velocity(m, X, fo, vslot, kind, prm, U)
        s2 += u2
        if u2 > u2max:
            u2max = u2
    # A NaN never wins the comparison above; the sum carries it.
    return u2max if is_finite(s2) else s2


@kernel(parallel=True)
def gather_velocities_threads(X, fo, vslot, kind, params, U):
    """``gather_velocities`` over the vertices in parallel: ``U`` and the largest ``|u|^2`` (a
    maximum, whatever the order) are the serial ones bit for bit."""
    prm = params
    u2max = 0.0
    s2 = 0.0
    for m in prange(X.shape[0]):
        u2 = store_velocity(m, X, fo, vslot, kind, prm, U)
        s2 += u2
        u2max = max(u2max, u2)
    return u2max if is_finite(s2) else s2


@kernel
def move_by(X, U, X_old, kind, params, h):
    """``X <- put_back(X + U h)`` for the velocities ``U`` (V, 3) of ``gather_velocities``; the
    old positions go to ``X_old``. The same move as ``move_pass`` with a step ``h``."""
    prm = params
    for m in range(X.shape[0]):
        displace_vertex(m, X, X_old, U[m, 0], U[m, 1], U[m, 2], h, kind, prm)


@kernel(parallel=True)
def move_by_threads(X, U, X_old, kind, params, h):
    """``move_by`` over the vertices in parallel (each move is its own: the serial result)."""
    prm = params
    for m in prange(X.shape[0]):
        displace_vertex(m, X, X_old, U[m, 0], U[m, 1], U[m, 2], h, kind, prm)


@kernel
def implicit_short_bonds(X, U, bonds, kind, params, h, Lam, lam_h_max):
    """Take the turning mode of every short bond implicitly in a step ``h``: ``U`` (V, 3), the
    velocities of ``gather_velocities``, becomes the displacement per unit time of a linearly
    implicit Euler step for the line tension of each bond with ``lambda h > lam_h_max``.

    A bond ``i -> j`` of length ``l`` pulls its ends together along ``e`` with the tension
    ``Lambda``; turning it by ``d`` across ``e`` costs ``lambda = 2 Lambda / l`` in the relative
    coordinate (the stiffest mode of the network: ``dynamics.adaptive_moves``), so an explicit
    step is unstable beyond ``lambda h = 2``. Solving ``(1 + lambda h P) D = h u`` for the
    relative displacement ``D`` (``P`` the projector across ``e``) keeps the pair's mean motion
    and its motion along ``e`` (which makes the T1) explicit and divides the turn across ``e`` by
    ``1 + lambda h``: each end moves ``k = (1 - 1 / (1 + lambda h)) / 2`` of the pair's relative
    velocity across the bond towards the other's. Bonds are taken in index order (a vertex on
    two short bonds gets both, one after the other). Returns the largest ``|u|^2`` of the
    corrected vertices (0 if none): a vertex may end up to 12 % faster than before.
    """
    prm = params
    ls = 2.0 * Lam * h / lam_h_max
    ls2 = ls * ls
    u2max = 0.0
    for b in range(bonds.shape[0]):
        i = bonds[b, 0]
        j = bonds[b, 1]
        dx, dy, dz = disp(kind, prm, X[i, 0], X[i, 1], X[i, 2], X[j, 0], X[j, 1], X[j, 2])
        l2 = dx * dx + dy * dy + dz * dz
        if l2 >= ls2 or l2 <= 0.0:
            continue
        ln = np.sqrt(l2)
        ex = dx / ln
        ey = dy / ln
        ez = dz / ln
        k = 0.5 * (1.0 - 1.0 / (1.0 + 2.0 * Lam * h / ln))
        rx = U[j, 0] - U[i, 0]
        ry = U[j, 1] - U[i, 1]
        rz = U[j, 2] - U[i, 2]
        par = rx * ex + ry * ey + rz * ez
        px = k * (rx - par * ex)
        py = k * (ry - par * ey)
        pz = k * (rz - par * ez)
        U[i, 0] += px
        U[i, 1] += py
        U[i, 2] += pz
        U[j, 0] -= px
        U[j, 1] -= py
        U[j, 2] -= pz
        for m in (i, j):
            u2 = U[m, 0] * U[m, 0] + U[m, 1] * U[m, 1] + U[m, 2] * U[m, 2]
            if u2 > u2max:
                u2max = u2
    return u2max


@kernel(inline="always")
def bond_l2(b, X, bonds, kind, prm):
    """Squared length of bond ``b``."""
    i = bonds[b, 0]
    j = bonds[b, 1]
    dx, dy, dz = disp(kind, prm, X[i, 0], X[i, 1], X[i, 2], X[j, 0], X[j, 1], X[j, 2])
    return dx * dx + dy * dy + dz * dz


@kernel
def short_bonds(X, bonds, kind, params, lt1_sq, cand, cand_len):
    """Bonds with l^2 < ``lt1_sq`` into ``cand`` (squared lengths in ``cand_len``), sorted by
    (length, index); returns their number."""
    prm = params
    n_cand = 0
    for b in range(bonds.shape[0]):
        l2 = bond_l2(b, X, bonds, kind, prm)
        if l2 < lt1_sq:
            cand[n_cand] = b
            cand_len[n_cand] = l2
            n_cand += 1
    sort_candidates(cand, cand_len, n_cand)  # candidates are few
    return n_cand


@kernel
def sort_candidates(cand, cand_len, n_cand):
    """Insertion sort of the first ``n_cand`` candidates by length, then index (for a list
    made by index, the stable sort by length)."""
    for i in range(1, n_cand):
        b = cand[i]
        l2 = cand_len[i]
        p = i
        while p > 0 and (cand_len[p - 1] > l2 or (cand_len[p - 1] == l2 and cand[p - 1] > b)):
            cand[p] = cand[p - 1]
            cand_len[p] = cand_len[p - 1]
            p -= 1
        cand[p] = b
        cand_len[p] = l2


@kernel(inline="always")
def bond_between(q0, q1, vertex_bonds, bonds):
    """The bond joining vertices ``q0`` and ``q1`` (-1: none)."""
    for r in range(3):
        e = vertex_bonds[q0, r]
        if e >= 0 and (bonds[e, 0] == q1 or bonds[e, 1] == q1):
            return e
    return -1


@kernel
def flagged_short_bonds(X, bonds, vertex_bonds, cell_vertices, cell_sides, order, batches,
                        n_batches, bint, kind, params, lt1_sq, cand, cand_len):
    """``short_bonds`` without a scan of every bond: the same list (bonds with l^2 <
    ``lt1_sq``, sorted by length, then index), from the bonds of the cells of the batches whose
    cell pass counted a short edge (``bint[b, 1] > 0``).

    The cell pass counts an edge below ``lt1_sq (1 + 1e-9)``, a margin over the rounding
    between its centred corners and ``bond_l2``, so both cells of every bond the scan would
    list sit in counted batches; their bonds are measured with ``bond_l2`` as the scan measures
    them. At 51 200 cells the scan cost about 6 ns per cell on almost every step (a flip is
    due somewhere in the tissue on almost every step); this costs what the few counted batches
    hold."""
    prm = params
    n_cand = 0
    for b in range(n_batches):
        if bint[b, 1] <= 0 or batches[b, BT_LIVE] == 0:
            continue
        s = batches[b, BT_FIRST]
        for j in range(batches[b, BT_N]):
            c = order[s + j]  # a dead lane repeats a live one: listed once below
            M = cell_sides[c]
            for k in range(M):
                e = bond_between(cell_vertices[c, k], cell_vertices[c, (k + 1) % M], vertex_bonds,
                                 bonds)
                if e < 0:
                    continue
                l2 = bond_l2(e, X, bonds, kind, prm)
                if l2 < lt1_sq:
                    new = True
                    for i in range(n_cand):
                        if cand[i] == e:
                            new = False
                            break
                    if new:
                        cand[n_cand] = e
                        cand_len[n_cand] = l2
                        n_cand += 1
    sort_candidates(cand, cand_len, n_cand)  # by (length, index), as the scan's list
    return n_cand

"""The fused fast path of one time step: the optimised twin of the reference kernels.

``dynamics.advance`` runs these instead of composing the readable reference kernels
(``energy.energy_gradient_kernel``, ``active.add_traction``, the tangent projection of
``dynamics.velocities`` and ``active.corotate_and_load``). The physics and the step order are
the same (see ``dynamics``); only the bookkeeping differs, and ``tests/test_kernels.py`` checks
that both give the same step to rounding. What is fused or reused:

* **Perimeter forces per bond.** ``W`` holds ``Lambda l_b`` per bond (each bond is in two cells
  with ``Lambda/2`` each), so bond (i, j) pushes ``+Lambda e_hat`` on i and ``-Lambda e_hat`` on j
  (``e_hat`` from i to j). ``bond_pass`` computes them in the end-of-step pass over bonds that
  also looks for T1 candidates, for the next step's force; it is redone after T1 flips.
* **Cell pass** (``cell_pass``): centres, areas, the area gradient and the traction
  ``f_alpha p_alpha / M`` are scattered into the force in one pass. It keeps each corner's
  ``a_k = X_k - Xc`` (in a compact corner array: the cells' corners are stored one cell after
  the other, ``sum_alpha M_alpha = 3 V`` corners in all) and the inertia tensor
  ``sum (|a|^2 Id - a a^T)`` of each cell, which depend on positions at t only.
* **Vertex pass** (``vertex_pass``): tangent projection, the move, ``put_back`` and the chord
  velocity, with ``n = X/R`` on the sphere (``|X| = R`` there after ``put_back``).
* **Co-rotation** (``corotate_pass``): ``Gamma0 = sum a_k x u_k`` (``sum a_k = 0``, so
  subtracting ``u_alpha`` changes nothing but rounding), ``Omega = I^-1 Gamma0``, the spring
  update, the rotation ``Rot(Omega dt)`` (``rotate_fast``: short series for small angles), and
  the re-projection on the tangent plane at the new centre.

Every kernel is compiled once per geometry (the geometry tuple `params` has a length per geometry, see geometry.py), and goes through the
geometry primitives of ``geometry``, so the same code serves the sphere and the flat box.
"""

from __future__ import annotations

import math

import numpy as np

from ._jit import kernel
from .active import rotate, solve3
from .geometry import disp, normal_dir, put_back, tangent_on

# Columns of the per-cell work array ``cellw`` (N, CELLW_COLS) filled by ``cell_pass``.
CW_CX, CW_CY, CW_CZ, CW_I00, CW_I01, CW_I02, CW_I11, CW_I12, CW_I22 = range(9)
CELLW_COLS = 9

#: Below this squared angle ``rotate_fast`` uses the Taylor series (|theta| < 1e-2: the
#: series to theta^6 is exact in double precision).
SMALL_ANGLE_SQ = 1e-4


def fast_buffers(n_vertices: int, n_cells: int, max_sides: int) -> tuple[np.ndarray, ...]:
    """Work arrays of the fast path: corners (3V, 3), cellw (N, CELLW_COLS), scratch (2, MS, 3)."""
    return (np.zeros((3 * n_vertices, 3)), np.zeros((n_cells, CELLW_COLS)),
            np.zeros((2, max_sides, 3)))


@kernel
def is_finite(x):
    """``x`` is neither NaN nor infinite.

    Written as ``|x| < inf`` on purpose: under the package's fast-math flags, LLVM folds
    ``np.isfinite`` to True once it is inlined next to arithmetic on ``x``, whereas this
    comparison survives (no 'nnan'/'ninf' flag lets it assume the answer).
    """
    return abs(x) < np.inf


@kernel
def rotate_fast(px, py, pz, wx, wy, wz):
    """``active.rotate`` (Rodrigues, angle |w| about w/|w|) with a series for small angles.

    With ``th2 = |w|^2``: ``cos th``, ``sin th / th`` and ``(1 - cos th)/th2`` to order th^6,
    which is exact in double precision for |th| < 1e-2; larger angles use the exact formula.
    """
    th2 = wx * wx + wy * wy + wz * wz
    if th2 >= SMALL_ANGLE_SQ:
        return rotate(px, py, pz, wx, wy, wz)
    c = 1.0 - th2 * (0.5 - th2 * (1.0 / 24.0 - th2 * (1.0 / 720.0)))
    sc = 1.0 - th2 * (1.0 / 6.0 - th2 * (1.0 / 120.0 - th2 * (1.0 / 5040.0)))
    oc = 0.5 - th2 * (1.0 / 24.0 - th2 * (1.0 / 720.0 - th2 * (1.0 / 40320.0)))
    wdp = (wx * px + wy * py + wz * pz) * oc
    cx = wy * pz - wz * py
    cy = wz * px - wx * pz
    cz = wx * py - wy * px
    return (px * c + cx * sc + wx * wdp,
            py * c + cy * sc + wy * wdp,
            pz * c + cz * sc + wz * wdp)


@kernel
def perimeter_pass(X, bonds, kind, params, Lam, F):
    """Add the perimeter force of every bond to ``F`` (V, 3): ``+Lambda e_hat`` on its first vertex.

    ``bond_pass`` without looking for T1 candidates (no bond is shorter than 0).
    """
    bond_pass(X, bonds, kind, params, Lam, F, 0.0, np.empty(0, np.int64), np.empty(0))


@kernel
def bond_pass(X, bonds, kind, params, Lam, F, lt1_sq, cand, cand_len):
    """``perimeter_pass`` plus the T1 candidates: bonds with l^2 < ``lt1_sq``.

    Candidates go to ``cand`` / ``cand_len`` (squared lengths) sorted by (length, index);
    returns their number.
    """
    prm = params  # a tuple: already in registers
    n_cand = 0
    for b in range(bonds.shape[0]):
        i = bonds[b, 0]
        j = bonds[b, 1]
        dx, dy, dz = disp(kind, prm, X[i, 0], X[i, 1], X[i, 2], X[j, 0], X[j, 1], X[j, 2])
        l2 = dx * dx + dy * dy + dz * dz
        s = Lam / np.sqrt(l2) if l2 > 0.0 else 0.0
        F[i, 0] += s * dx
        F[i, 1] += s * dy
        F[i, 2] += s * dz
        F[j, 0] -= s * dx
        F[j, 1] -= s * dy
        F[j, 2] -= s * dz
        if l2 < lt1_sq:
            # Insertion sort by (length, index): candidates are few.
            p = n_cand
            while p > 0 and cand_len[p - 1] > l2:
                cand[p] = cand[p - 1]
                cand_len[p] = cand_len[p - 1]
                p -= 1
            cand[p] = b
            cand_len[p] = l2
            n_cand += 1
    return n_cand


@kernel
def cell_pass(X, cell_vertices, cell_sides, polarity, traction, kind, params, K, A0, active,
              F, corners, cellw, scratch):
    """Area forces and traction of every cell added to ``F`` (V, 3); corners and inertia kept.

    ``F`` must already hold the perimeter forces (``bond_pass``). Writes ``corners`` (3V, 3)
    with each cell's ``a_k = X_k - Xc`` (cells one after the other: ``sum M = 3V``) and ``cellw`` (N, CELLW_COLS) with
    the centre and the inertia tensor ``sum(|a|^2 Id - a a^T)``. ``scratch`` is
    (2, MAX_SIDES, 3). Returns the first cell whose signed area is not positive, or -1.
    """
    prm = params  # a tuple: already in registers
    G = scratch[0]
    bad = -1
    off = 0
    for c in range(cell_sides.shape[0]):
        m = cell_sides[c]
        a = corners[off:off + m]
        off += m
        v0 = np.uint32(cell_vertices[c, 0])
        x0 = X[v0, 0]
        y0 = X[v0, 1]
        z0 = X[v0, 2]
        sx = 0.0
        sy = 0.0
        sz = 0.0
        for k in range(m):
            v = np.uint32(cell_vertices[c, k])
            dx, dy, dz = disp(kind, prm, x0, y0, z0, X[v, 0], X[v, 1], X[v, 2])
            a[k, 0] = dx
            a[k, 1] = dy
            a[k, 2] = dz
            sx += dx
            sy += dy
            sz += dz
        inv_m = 1.0 / m
        sx *= inv_m
        sy *= inv_m
        sz *= inv_m
        cx0 = x0 + sx
        cy0 = y0 + sy
        cz0 = z0 + sz
        # Triangle k = (a_k, a_{k+1}) with unit normal t_k gives a_{k+1} x t_k / 2 to corner k
        # and t_k x a_k / 2 to corner k+1 (dA/da); G_k sums both (times 2).
        area = 0.0
        csx = 0.0
        csy = 0.0
        csz = 0.0
        gsx = 0.0
        gsy = 0.0
        gsz = 0.0
        sxx = 0.0
        syy = 0.0
        szz = 0.0
        sxy = 0.0
        sxz = 0.0
        syz = 0.0
        ax = a[0, 0] - sx
        ay = a[0, 1] - sy
        az = a[0, 2] - sz
        a0x = ax
        a0y = ay
        a0z = az
        qx = 0.0
        qy = 0.0
        qz = 0.0
        onx, ony, onz = normal_dir(kind, prm, cx0, cy0, cz0)
        for k in range(m):
            a[k, 0] = ax
            a[k, 1] = ay
            a[k, 2] = az
            if k + 1 < m:
                bx = a[k + 1, 0] - sx
                by = a[k + 1, 1] - sy
                bz = a[k + 1, 2] - sz
            else:
                bx = a0x
                by = a0y
                bz = a0z
            cx = ay * bz - az * by
            cy = az * bx - ax * bz
            cz = ax * by - ay * bx
            c2 = cx * cx + cy * cy + cz * cz
            ic = 1.0 / np.sqrt(c2) if c2 > 0.0 else 0.0
            # An inverted triangle counts negatively (oriented area, as in
            # energy.energy_gradient_kernel); copysign keeps the loop free of branches.
            ic = math.copysign(ic, cx * onx + cy * ony + cz * onz)
            area += c2 * ic
            csx += cx
            csy += cy
            csz += cz
            tx = cx * ic
            ty = cy * ic
            tz = cz * ic
            px = by * tz - bz * ty
            py = bz * tx - bx * tz
            pz = bx * ty - by * tx
            G[k, 0] = px + qx
            G[k, 1] = py + qy
            G[k, 2] = pz + qz
            qx = ty * az - tz * ay
            qy = tz * ax - tx * az
            qz = tx * ay - ty * ax
            gsx += px + qx
            gsy += py + qy
            gsz += pz + qz
            sxx += ax * ax
            syy += ay * ay
            szz += az * az
            sxy += ax * ay
            sxz += ax * az
            syz += ay * az
            ax = bx
            ay = by
            az = bz
        G[0, 0] += qx
        G[0, 1] += qy
        G[0, 2] += qz
        nx, ny, nz = normal_dir(kind, prm, cx0, cy0, cz0)
        if not csx * nx + csy * ny + csz * nz > 0.0 and bad < 0:
            bad = c
        # dA/dX_k = (G_k - mean G)/2; force -K (A - A0) dA/dX_k + f p / M.
        pref = K * (0.5 * area - A0)
        h = -0.5 * pref
        kx = 0.5 * pref * inv_m * gsx
        ky = 0.5 * pref * inv_m * gsy
        kz = 0.5 * pref * inv_m * gsz
        if active:
            s = traction[c] * inv_m
            kx += s * polarity[c, 0]
            ky += s * polarity[c, 1]
            kz += s * polarity[c, 2]
        for k in range(m):
            v = np.uint32(cell_vertices[c, k])
            F[v, 0] += h * G[k, 0] + kx
            F[v, 1] += h * G[k, 1] + ky
            F[v, 2] += h * G[k, 2] + kz
        cellw[c, CW_CX] = cx0
        cellw[c, CW_CY] = cy0
        cellw[c, CW_CZ] = cz0
        cellw[c, CW_I00] = syy + szz
        cellw[c, CW_I01] = -sxy
        cellw[c, CW_I02] = -sxz
        cellw[c, CW_I11] = sxx + szz
        cellw[c, CW_I12] = -syz
        cellw[c, CW_I22] = sxx + syy
    return bad


@kernel
def vertex_pass(X, F, U, X_old, kind, params, dt):
    """Velocity, move and chord velocity of every vertex; ``F`` is read and zeroed.

    ``u = (I - n n^T) F`` (zeta = 1), ``X <- put_back(X + u dt)``, ``U = (X(t+dt) - X(t))/dt``;
    the old positions go to ``X_old``. Returns ``sum |u|^2``; when it is not finite, ``X`` is
    restored from ``X_old`` before returning, so nothing has moved.
    """
    prm = params  # a tuple: already in registers
    inv_dt = 1.0 / dt
    s2 = 0.0
    V = X.shape[0]
    for m in range(V):
        x = X[m, 0]
        y = X[m, 1]
        z = X[m, 2]
        ux, uy, uz = tangent_on(kind, prm, x, y, z, F[m, 0], F[m, 1], F[m, 2])
        F[m, 0] = 0.0
        F[m, 1] = 0.0
        F[m, 2] = 0.0
        s2 += ux * ux + uy * uy + uz * uz
        X_old[m, 0] = x
        X_old[m, 1] = y
        X_old[m, 2] = z
        X[m, 0] = x + ux * dt
        X[m, 1] = y + uy * dt
        X[m, 2] = z + uz * dt
        put_back(kind, prm, X, m)
        dx, dy, dz = disp(kind, prm, x, y, z, X[m, 0], X[m, 1], X[m, 2])
        U[m, 0] = dx * inv_dt
        U[m, 1] = dy * inv_dt
        U[m, 2] = dz * inv_dt
    if not is_finite(s2):
        for m in range(V):
            X[m, 0] = X_old[m, 0]
            X[m, 1] = X_old[m, 1]
            X[m, 2] = X_old[m, 2]
    return s2


@kernel
def corotate_pass(U, cell_vertices, cell_sides, corners, cellw, kind, params, polarity, traction,
                  kappa, v, dt, load):
    """``active.corotate_and_load`` from the corners and inertia kept by ``cell_pass``."""
    prm = params  # a tuple: already in registers
    off = 0
    for c in range(cell_sides.shape[0]):
        m = cell_sides[c]
        a = corners[off:off + m]
        off += m
        ux = 0.0
        uy = 0.0
        uz = 0.0
        gx = 0.0
        gy = 0.0
        gz = 0.0
        for k in range(m):
            q = np.uint32(cell_vertices[c, k])
            wx = U[q, 0]
            wy = U[q, 1]
            wz = U[q, 2]
            rx = a[k, 0]
            ry = a[k, 1]
            rz = a[k, 2]
            ux += wx
            uy += wy
            uz += wz
            gx += ry * wz - rz * wy
            gy += rz * wx - rx * wz
            gz += rx * wy - ry * wx
        inv_m = 1.0 / m
        ux *= inv_m
        uy *= inv_m
        uz *= inv_m
        # The 1/M of Gamma0 and I_alpha cancel in Omega = I^-1 Gamma0.
        ox, oy, oz = solve3(cellw[c, CW_I00], cellw[c, CW_I01], cellw[c, CW_I02],
                            cellw[c, CW_I11], cellw[c, CW_I12], cellw[c, CW_I22], gx, gy, gz)
        px = polarity[c, 0]
        py = polarity[c, 1]
        pz = polarity[c, 2]
        if load:
            traction[c] -= kappa * (px * ux + py * uy + pz * uz - v) * dt
        px, py, pz = rotate_fast(px, py, pz, ox * dt, oy * dt, oz * dt)
        nx, ny, nz = normal_dir(kind, prm, cellw[c, CW_CX] + ux * dt,
                                cellw[c, CW_CY] + uy * dt, cellw[c, CW_CZ] + uz * dt)
        pn = (px * nx + py * ny + pz * nz) / (nx * nx + ny * ny + nz * nz)
        px -= pn * nx
        py -= pn * ny
        pz -= pn * nz
        ip = 1.0 / np.sqrt(px * px + py * py + pz * pz)
        polarity[c, 0] = px * ip
        polarity[c, 1] = py * ip
        polarity[c, 2] = pz * ip


# --- Cell pass over batches of cells with the same side number (SIMD layout) -----------------
#
# Cells are grouped by side number M and cut into batches of at most BATCH cells. A batch's
# corners are stored as structure of arrays with a fixed row stride BATCH: coordinate d of
# corner k of lane j at ``base + (3 k + d) * BATCH + j``. The passes below loop over the lanes
# innermost, so that the arithmetic of BATCH cells runs in vector registers; with the row
# stride a compile-time constant, LLVM sees that the rows do not overlap and needs only a few
# run-time alias checks between the arrays.

#: Lanes per batch (the row stride of the batch layout).
BATCH = 32
#: Rows of the per-lane accumulator array ``acc`` (ACC_ROWS, BATCH).
ACC_ROWS = 25


@kernel
def batch_buffers(n_vertices, n_cells, max_sides):
    """Work arrays of the batched cell pass, sized for any side numbers up to ``max_sides``.

    order (N,) int32, batch table (N + max_sides, 4) int32 (M, lanes, first cell in ``order``,
    corner base), cell_off (N,) int64, gv (bound,) int32, ca (bound,) float64, G (3 max_sides
    BATCH,) float64, acc (ACC_ROWS BATCH,) float64.
    """
    bound = 3 * n_vertices + BATCH * (max_sides * (max_sides + 1)) // 2
    return (np.zeros(n_cells, dtype=np.int32), np.zeros((n_cells + max_sides, 4), dtype=np.int32),
            np.zeros(n_cells, dtype=np.int64), np.zeros(bound, dtype=np.int32),
            np.zeros(3 * bound), np.zeros(3 * max_sides * BATCH), np.zeros(ACC_ROWS * BATCH))


@kernel
def build_batches(cell_vertices, cell_sides, order, batches, cell_off, gv):
    """Group the cells by side number into batches; returns the number of batches.

    ``order`` lists the cells by side number (then index); batch row (M, lanes, first, base):
    lane j is cell ``order[first + j]``, its corner k's vertex is ``gv[base/3 + k BATCH + j]``
    and its coordinates are at ``ca[base + (3 k + d) BATCH + j]``. ``cell_off`` gets each
    cell's first row in the compact corner array (cells one after the other).
    """
    N = cell_sides.shape[0]
    ms = cell_vertices.shape[1]
    off = 0
    for c in range(N):
        cell_off[c] = off
        off += cell_sides[c]
    n = 0
    nb = 0
    base = 0
    for M in range(3, ms + 1):
        start = n
        for c in range(N):
            if cell_sides[c] == M:
                order[n] = c
                n += 1
        s = start
        while s < n:
            cnt = min(BATCH, n - s)
            batches[nb, 0] = M
            batches[nb, 1] = cnt
            batches[nb, 2] = s
            batches[nb, 3] = base
            g0 = base // 3
            for k in range(M):
                for j in range(cnt):
                    gv[g0 + k * BATCH + j] = cell_vertices[order[s + j], k]
            base += 3 * M * BATCH
            nb += 1
            s += cnt
    return nb


@kernel
def cell_pass_batched(X, order, batches, n_batches, cell_off, gv, polarity, traction, kind,
                      params, K, A0, active, F, corners, cellw, ca, G, acc):
    """``cell_pass`` over the batches of ``build_batches``: the same outputs, to rounding.

    Adds the area forces and traction to ``F``, writes ``corners`` (compact, cells one after
    the other) and ``cellw``. Returns the lowest-numbered cell whose signed area is not
    positive, or -1.
    """
    prm = params  # a tuple: already in registers
    B = BATCH
    bad = -1
    for b in range(n_batches):
        M = batches[b, 0]
        n = batches[b, 1]
        c0 = batches[b, 2]
        base = batches[b, 3]
        w = ca[base:base + 3 * M * B]
        vv = gv[base // 3:base // 3 + M * B]
        # Gather the positions.
        for k in range(M):
            for j in range(n):
                v = np.uint32(vv[k * B + j])
                w[3 * k * B + j] = X[v, 0]
                w[(3 * k + 1) * B + j] = X[v, 1]
                w[(3 * k + 2) * B + j] = X[v, 2]
        # Rows of acc: 0-2 first corner, 3-5 mean offset, 6 area, 7-9 summed cross products,
        # 10-12 summed gradient, 13-15 normal, 16-18 rolling q, 19-24 second moments.
        for j in range(n):
            acc[j] = w[j]
            acc[B + j] = w[B + j]
            acc[2 * B + j] = w[2 * B + j]
            acc[3 * B + j] = 0.0
            acc[4 * B + j] = 0.0
            acc[5 * B + j] = 0.0
        for k in range(M):
            for j in range(n):
                dx, dy, dz = disp(kind, prm, acc[j], acc[B + j], acc[2 * B + j],
                                  w[3 * k * B + j], w[(3 * k + 1) * B + j], w[(3 * k + 2) * B + j])
                w[3 * k * B + j] = dx
                w[(3 * k + 1) * B + j] = dy
                w[(3 * k + 2) * B + j] = dz
                acc[3 * B + j] += dx
                acc[4 * B + j] += dy
                acc[5 * B + j] += dz
        inv_m = 1.0 / M
        for j in range(n):
            sx = acc[3 * B + j] * inv_m
            sy = acc[4 * B + j] * inv_m
            sz = acc[5 * B + j] * inv_m
            acc[3 * B + j] = sx
            acc[4 * B + j] = sy
            acc[5 * B + j] = sz
            cx0 = acc[j] + sx
            cy0 = acc[B + j] + sy
            cz0 = acc[2 * B + j] + sz
            acc[j] = cx0
            acc[B + j] = cy0
            acc[2 * B + j] = cz0
            nx, ny, nz = normal_dir(kind, prm, cx0, cy0, cz0)
            acc[13 * B + j] = nx
            acc[14 * B + j] = ny
            acc[15 * B + j] = nz
            for r in range(6, 13):
                acc[r * B + j] = 0.0
            for r in range(16, 25):
                acc[r * B + j] = 0.0
        for k in range(M):
            for j in range(n):
                w[3 * k * B + j] -= acc[3 * B + j]
                w[(3 * k + 1) * B + j] -= acc[4 * B + j]
                w[(3 * k + 2) * B + j] -= acc[5 * B + j]
        # Triangles (a_k, a_{k+1}); G_k = p_k + q_{k-1} as in cell_pass.
        for k in range(M):
            kp = k + 1 if k + 1 < M else 0
            for j in range(n):
                ax = w[3 * k * B + j]
                ay = w[(3 * k + 1) * B + j]
                az = w[(3 * k + 2) * B + j]
                bx = w[3 * kp * B + j]
                by = w[(3 * kp + 1) * B + j]
                bz = w[(3 * kp + 2) * B + j]
                cx = ay * bz - az * by
                cy = az * bx - ax * bz
                cz = ax * by - ay * bx
                c2 = cx * cx + cy * cy + cz * cz
                ic = 1.0 / np.sqrt(c2) if c2 > 0.0 else 0.0
                ic = math.copysign(ic, cx * acc[13 * B + j] + cy * acc[14 * B + j]
                                   + cz * acc[15 * B + j])
                acc[6 * B + j] += c2 * ic
                acc[7 * B + j] += cx
                acc[8 * B + j] += cy
                acc[9 * B + j] += cz
                tx = cx * ic
                ty = cy * ic
                tz = cz * ic
                px = by * tz - bz * ty
                py = bz * tx - bx * tz
                pz = bx * ty - by * tx
                G[3 * k * B + j] = px + acc[16 * B + j]
                G[(3 * k + 1) * B + j] = py + acc[17 * B + j]
                G[(3 * k + 2) * B + j] = pz + acc[18 * B + j]
                qx = ty * az - tz * ay
                qy = tz * ax - tx * az
                qz = tx * ay - ty * ax
                acc[16 * B + j] = qx
                acc[17 * B + j] = qy
                acc[18 * B + j] = qz
                acc[10 * B + j] += px + qx
                acc[11 * B + j] += py + qy
                acc[12 * B + j] += pz + qz
                acc[19 * B + j] += ax * ax
                acc[20 * B + j] += ay * ay
                acc[21 * B + j] += az * az
                acc[22 * B + j] += ax * ay
                acc[23 * B + j] += ax * az
                acc[24 * B + j] += ay * az
        for j in range(n):
            G[j] += acc[16 * B + j]
            G[B + j] += acc[17 * B + j]
            G[2 * B + j] += acc[18 * B + j]
        # Per cell: inversion check, force coefficients, centre and inertia.
        for j in range(n):
            c = order[c0 + j]
            if not (acc[7 * B + j] * acc[13 * B + j] + acc[8 * B + j] * acc[14 * B + j]
                    + acc[9 * B + j] * acc[15 * B + j]) > 0.0 and (bad < 0 or c < bad):
                bad = c
            pref = K * (0.5 * acc[6 * B + j] - A0)
            kx = 0.5 * pref * inv_m * acc[10 * B + j]
            ky = 0.5 * pref * inv_m * acc[11 * B + j]
            kz = 0.5 * pref * inv_m * acc[12 * B + j]
            if active:
                s = traction[c] * inv_m
                kx += s * polarity[c, 0]
                ky += s * polarity[c, 1]
                kz += s * polarity[c, 2]
            acc[6 * B + j] = -0.5 * pref
            acc[10 * B + j] = kx
            acc[11 * B + j] = ky
            acc[12 * B + j] = kz
            sxx = acc[19 * B + j]
            syy = acc[20 * B + j]
            szz = acc[21 * B + j]
            cellw[c, CW_CX] = acc[j]
            cellw[c, CW_CY] = acc[B + j]
            cellw[c, CW_CZ] = acc[2 * B + j]
            cellw[c, CW_I00] = syy + szz
            cellw[c, CW_I01] = -acc[22 * B + j]
            cellw[c, CW_I02] = -acc[23 * B + j]
            cellw[c, CW_I11] = sxx + szz
            cellw[c, CW_I12] = -acc[24 * B + j]
            cellw[c, CW_I22] = sxx + syy
        # Scatter the forces; keep the corners in the compact cell order.
        for j in range(n):
            c = order[c0 + j]
            h = acc[6 * B + j]
            kx = acc[10 * B + j]
            ky = acc[11 * B + j]
            kz = acc[12 * B + j]
            o = cell_off[c]
            for k in range(M):
                v = np.uint32(vv[k * B + j])
                F[v, 0] += h * G[3 * k * B + j] + kx
                F[v, 1] += h * G[(3 * k + 1) * B + j] + ky
                F[v, 2] += h * G[(3 * k + 2) * B + j] + kz
                corners[o + k, 0] = w[3 * k * B + j]
                corners[o + k, 1] = w[(3 * k + 1) * B + j]
                corners[o + k, 2] = w[(3 * k + 2) * B + j]
    return bad

"""Second derivatives of the energy ``W`` (``energy``), cell by cell, and their sparse assembly.

Each cell's energy ``1/2 K (A - A0)^2 + 1/2 Lambda L`` depends on its own ``M`` vertices only, so
the Hessian of ``W`` is a sum of dense ``3M x 3M`` cell blocks. With ``a_k = y_k - Xc`` the
corners about the vertex mean (``a = Q y``, ``Q = I - 1 1^T / M`` on each coordinate) and
``c_k = a_k x a_{k+1}`` the centroid triangles (``energy``'s notation, ``t(c) = |c| h(s)`` the
weighted triangle area, ``s = c.n/|c|``):

* area: ``d2/dy2 [K/2 (A - A0)^2] = K gA gA^T + K (A - A0) Q^T (d2A/da2) Q``, with ``gA = dA/dy``
  (``energy``'s gradient, normal turn included) and, per triangle k, with ``w = dt/dc`` and
  ``P = I - c c^T/|c|^2``,

      d2t/dc2 = (h - s h') P / |c| + h'' (P n)(P n)^T / |c|,
      d2A/da_k da_k       += 1/2 [a_{k+1}]x^T (d2t/dc2) [a_{k+1}]x
      d2A/da_{k+1} da_{k+1} += 1/2 [a_k]x^T (d2t/dc2) [a_k]x
      d2A/da_k da_{k+1}   += -1/2 [a_{k+1}]x^T (d2t/dc2) [a_k]x - 1/2 [w]x

  (``dc/da_k = -[a_{k+1}]x``, ``dc/da_{k+1} = [a_k]x``; the last term is the bilinear part
  ``w . (x_k x x_{k+1})`` of ``c``);
* perimeter: ``1/2 Lambda`` times ``(I - e e^T/|e|^2)/|e|`` on the two ends of every edge ``e``
  (``+`` on the diagonal blocks, ``-`` between the ends).

On the sphere the normal ``n = Xc/|Xc|`` turns with the centre, which the area feels through
the triangles tilted past ``geometry.TILT`` (``h' != 0``: ``energy``'s ``d_n``). With ``u = dA/dn =
1/2 sum h' c``, ``N1 = dn/dXc = (I - n n^T)/|Xc|``, ``dXc/dy_l = I/M`` and the mixed and normal
derivatives of a triangle ``d2t/dc dn = h' I + h'' (n - s c/|c|) c^T/|c|``, ``d2t/dn2 = h'' c c^T/|c|``,
the blocks ``(l, m)`` of ``d2A/dy2`` gain

    (1/M) (C_l N1 + N1 C_m^T) + (1/M^2) (N1 (d2A/dn2) N1 + u . d2n/dXc2),
    C_l = d2A/da_l dn - mean_k d2A/da_k dn,
    (u . d2n/dXc2)_jk = -(u_j n_k + u_k n_j + (u.n) delta_jk - 3 (u.n) n_j n_k) / |Xc|^2,

so the blocks are exact everywhere; a cell with no tilted triangle (every cell of a relaxed or
flowing tissue, and always on the flat sheet) skips these terms. The tests check the blocks
against finite differences of ``energy``'s gradient, tilted triangles included.

**The reduced matrix.** The overdamped motion is tangential, so the implicit step works on two
tangent coordinates per vertex (``tangent_bases``: an orthonormal pair ``t1, t2`` at each vertex,
``T`` the ``3V x 2V`` block-diagonal basis). ``reduced_blocks`` writes, for every cell, the
``2M x 2M`` block of ``T^T (H_c + kappa b b^T) T``: ``H_c`` the cell's Hessian above and
``kappa b b^T`` the traction spring's stiffness seen through the eliminated traction
(``f_alpha(t + h) = f_alpha(t) - kappa (p_alpha . dXc_alpha - v h)``, ``b`` the column
``p_alpha / M`` on each of the cell's vertices). ``Pattern`` turns the blocks into one sparse
``2V x 2V`` matrix in compressed-column form, the map from block entries to its data found once
per topology.
"""

from __future__ import annotations

import numpy as np

from ._jit import kernel
from .geometry import TILT
from .spaces import disp, normal, normal_turn


@kernel
def tilt_weight2(s):
    """``(h, h', h'')`` of ``geometry.tilt_weight`` at orientation ``s``: the weight, its slope and
    its curvature (all three continuous; ``h'' = 0`` outside the blend ``|s| < TILT``)."""
    x = s * (1.0 / TILT)
    if x >= 1.0:
        return 1.0, 0.0, 0.0
    if x <= -1.0:
        return -1.0, 0.0, 0.0
    x2 = x * x
    h = 0.125 * x * (15.0 - x2 * (10.0 - 3.0 * x2))
    hp = (1.875 / TILT) * (1.0 - x2) * (1.0 - x2)
    hpp = (-7.5 / (TILT * TILT)) * x * (1.0 - x2)
    return h, hp, hpp


@kernel(inline="always")
def _cross_left(ax, ay, az, M, r):
    """``[a]x^T M`` rows into ``r`` (3, 3): ``[a]x^T = -[a]x``, so row i of ``-[a]x M``."""
    # [a]x = [[0, -az, ay], [az, 0, -ax], [-ay, ax, 0]]
    for j in range(3):
        m0 = M[0, j]
        m1 = M[1, j]
        m2 = M[2, j]
        r[0, j] = -(-az * m1 + ay * m2)
        r[1, j] = -(az * m0 - ax * m2)
        r[2, j] = -(-ay * m0 + ax * m1)


@kernel(inline="always")
def _times_cross(R, bx, by, bz, out, scale):
    """``out += scale R [b]x`` (3, 3)."""
    for i in range(3):
        r0 = R[i, 0]
        r1 = R[i, 1]
        r2 = R[i, 2]
        # (R [b]x)[i, j] = sum_k R[i, k] [b]x[k, j]
        out[i, 0] += scale * (r1 * bz - r2 * by)
        out[i, 1] += scale * (-r0 * bz + r2 * bx)
        out[i, 2] += scale * (r0 * by - r1 * bx)


@kernel
def cell_hessian(X, cell_vertices, cell_sides, c, kind, params, K, A0, Lam, a, G, Ha, Hc):
    """The Hessian of cell ``c``'s energy with respect to its vertices, into ``Hc`` (3M, 3M).

    ``a`` (ms, 3), ``G`` (ms, 3) and ``Ha`` (3 ms, 3 ms) are work space; returns the cell's
    signed area (as ``energy`` computes it: non-positive for an inverted cell). Row ``3 k + i``
    is coordinate ``i`` of the cell's ``k``-th vertex.
    """
    m = cell_sides[c]
    n3 = 3 * m
    v0 = cell_vertices[c, 0]
    x0 = X[v0, 0]
    y0 = X[v0, 1]
    z0 = X[v0, 2]
    sx = 0.0
    sy = 0.0
    sz = 0.0
    for k in range(m):
        v = cell_vertices[c, k]
        dx, dy, dz = disp(kind, params, x0, y0, z0, X[v, 0], X[v, 1], X[v, 2])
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
    for k in range(m):
        a[k, 0] -= sx
        a[k, 1] -= sy
        a[k, 2] -= sz
    cx0 = x0 + sx
    cy0 = y0 + sy
    cz0 = z0 + sz
    nx, ny, nz = normal(kind, params, cx0, cy0, cz0)
    for i in range(n3):
        for j in range(n3):
            Ha[i, j] = 0.0
            Hc[i, j] = 0.0
    for k in range(m):
        G[k, 0] = 0.0
        G[k, 1] = 0.0
        G[k, 2] = 0.0
    area = 0.0
    sarea = 0.0
    dnx = 0.0
    dny = 0.0
    dnz = 0.0
    Hw = np.empty((3, 3))
    R = np.empty((3, 3))
    Mcn = np.empty((3, 3))
    An = np.zeros((m, 3, 3))
    Ann = np.zeros((3, 3))
    ux_n = 0.0
    uy_n = 0.0
    uz_n = 0.0
    tilted = False
    for k in range(m):
        kp = k + 1 if k + 1 < m else 0
        ax = a[k, 0]
        ay = a[k, 1]
        az = a[k, 2]
        bx = a[kp, 0]
        by = a[kp, 1]
        bz = a[kp, 2]
        cx = ay * bz - az * by
        cy = az * bx - ax * bz
        cz = ax * by - ay * bx
        cn = np.sqrt(cx * cx + cy * cy + cz * cz)
        cdn = cx * nx + cy * ny + cz * nz
        sarea += 0.5 * cdn
        if cn == 0.0:
            continue
        ic = 1.0 / cn
        so = cdn * ic
        h, hp, hpp = tilt_weight2(so)
        area += 0.5 * cn * h
        wf = ic * (h - so * hp)
        wx = cx * wf + hp * nx
        wy = cy * wf + hp * ny
        wz = cz * wf + hp * nz
        dnx += hp * (cx - cdn * nx)
        dny += hp * (cy - cdn * ny)
        dnz += hp * (cz - cdn * nz)
        # dA/da_k and dA/da_{k+1} of this triangle (1/2 of dt/da)
        G[k, 0] += 0.5 * (by * wz - bz * wy)
        G[k, 1] += 0.5 * (bz * wx - bx * wz)
        G[k, 2] += 0.5 * (bx * wy - by * wx)
        G[kp, 0] += 0.5 * (wy * az - wz * ay)
        G[kp, 1] += 0.5 * (wz * ax - wx * az)
        G[kp, 2] += 0.5 * (wx * ay - wy * ax)
        # d2t/dc2 = (h - s h') P/|c| + h'' (P n)(P n)^T/|c|
        ux = cx * ic
        uy = cy * ic
        uz = cz * ic
        pnx = nx - so * ux
        pny = ny - so * uy
        pnz = nz - so * uz
        f1 = (h - so * hp) * ic
        f2 = hpp * ic
        Hw[0, 0] = f1 * (1.0 - ux * ux) + f2 * pnx * pnx
        Hw[0, 1] = f1 * (-ux * uy) + f2 * pnx * pny
        Hw[0, 2] = f1 * (-ux * uz) + f2 * pnx * pnz
        Hw[1, 1] = f1 * (1.0 - uy * uy) + f2 * pny * pny
        Hw[1, 2] = f1 * (-uy * uz) + f2 * pny * pnz
        Hw[2, 2] = f1 * (1.0 - uz * uz) + f2 * pnz * pnz
        Hw[1, 0] = Hw[0, 1]
        Hw[2, 0] = Hw[0, 2]
        Hw[2, 1] = Hw[1, 2]
        # J_k = dc/da_k = -[b]x, J_{k+1} = [a]x: blocks 1/2 J_i^T Hw J_j
        ik = 3 * k
        ip = 3 * kp
        if hp != 0.0 or hpp != 0.0:
            # the normal's share: d2t/dc dn = h' I + h'' (n - s c^) c^T, d2t/dn2 = h'' c c^T/|c|
            tilted = True
            ux_n += 0.5 * hp * cx
            uy_n += 0.5 * hp * cy
            uz_n += 0.5 * hp * cz
            for i in range(3):
                qi = pnx if i == 0 else (pny if i == 1 else pnz)
                ci = cx if i == 0 else (cy if i == 1 else cz)
                for j in range(3):
                    uj = ux if j == 0 else (uy if j == 1 else uz)
                    cj = cx if j == 0 else (cy if j == 1 else cz)
                    Mcn[i, j] = (hp if i == j else 0.0) + hpp * qi * uj
                    Ann[i, j] += 0.5 * hpp * ci * cj * ic
            # d2A/da_k dn += 1/2 (-[b]x)^T Mcn = -1/2 [b]x^T Mcn ; d2A/da_{k+1} dn += 1/2 [a]x^T Mcn
            _cross_left(bx, by, bz, Mcn, R)
            for i in range(3):
                for j in range(3):
                    An[k, i, j] -= 0.5 * R[i, j]
            _cross_left(ax, ay, az, Mcn, R)
            for i in range(3):
                for j in range(3):
                    An[kp, i, j] += 0.5 * R[i, j]
        # R = [b]x^T Hw ; (k,k) += 1/2 R [b]x ; (k,k+1) += -1/2 R [a]x
        _cross_left(bx, by, bz, Hw, R)
        blk = Ha[ik:ik + 3, ik:ik + 3]
        _times_cross(R, bx, by, bz, blk, 0.5)
        blk = Ha[ik:ik + 3, ip:ip + 3]
        _times_cross(R, ax, ay, az, blk, -0.5)
        # R = [a]x^T Hw ; (k+1,k+1) += 1/2 R [a]x ; (k+1,k) += -1/2 R [b]x
        _cross_left(ax, ay, az, Hw, R)
        blk = Ha[ip:ip + 3, ip:ip + 3]
        _times_cross(R, ax, ay, az, blk, 0.5)
        blk = Ha[ip:ip + 3, ik:ik + 3]
        _times_cross(R, bx, by, bz, blk, -0.5)
        # the bilinear part: (k,k+1) += -1/2 [w]x, (k+1,k) += 1/2 [w]x
        Ha[ik + 0, ip + 1] -= -0.5 * wz
        Ha[ik + 0, ip + 2] -= 0.5 * wy
        Ha[ik + 1, ip + 0] -= 0.5 * wz
        Ha[ik + 1, ip + 2] -= -0.5 * wx
        Ha[ik + 2, ip + 0] -= -0.5 * wy
        Ha[ik + 2, ip + 1] -= 0.5 * wx
        Ha[ip + 0, ik + 1] += -0.5 * wz
        Ha[ip + 0, ik + 2] += 0.5 * wy
        Ha[ip + 1, ik + 0] += 0.5 * wz
        Ha[ip + 1, ik + 2] += -0.5 * wx
        Ha[ip + 2, ik + 0] += -0.5 * wy
        Ha[ip + 2, ik + 1] += 0.5 * wx
    # gA = Q^T G (+ the normal's turn, as in energy's gradient)
    gx = 0.0
    gy = 0.0
    gz = 0.0
    for k in range(m):
        gx += G[k, 0]
        gy += G[k, 1]
        gz += G[k, 2]
    gx *= inv_m
    gy *= inv_m
    gz *= inv_m
    ir = normal_turn(kind, params, cx0, cy0, cz0, inv_m)
    gx -= 0.5 * dnx * ir
    gy -= 0.5 * dny * ir
    gz -= 0.5 * dnz * ir
    for k in range(m):
        G[k, 0] -= gx
        G[k, 1] -= gy
        G[k, 2] -= gz
    # Q^T Ha Q: subtract the block-row and block-column means, add the total mean
    rowm = np.zeros((n3, 3))
    colm = np.zeros((3, n3))
    tot = np.zeros((3, 3))
    for i in range(n3):
        for j in range(n3):
            rowm[i, j % 3] += Ha[i, j] * inv_m
            colm[i % 3, j] += Ha[i, j] * inv_m
    for i in range(n3):
        for q in range(3):
            tot[i % 3, q] += rowm[i, q] * inv_m
    pref = K * (area - A0)
    for i in range(n3):
        gi = G[i // 3, i % 3]
        for j in range(n3):
            q = Ha[i, j] - rowm[i, j % 3] - colm[i % 3, j] + tot[i % 3, j % 3]
            Hc[i, j] = pref * q + K * gi * G[j // 3, j % 3]
    rho = normal_turn(kind, params, cx0, cy0, cz0, 1.0)  # 1/|Xc| on the sphere, 0 on a flat sheet
    if tilted and rho != 0.0:
        N1 = np.empty((3, 3))
        for i in range(3):
            ni = nx if i == 0 else (ny if i == 1 else nz)
            for j in range(3):
                nj = nx if j == 0 else (ny if j == 1 else nz)
                N1[i, j] = rho * ((1.0 if i == j else 0.0) - ni * nj)
        # C_l = An_l - mean An, then C_l N1
        mean_an = np.zeros((3, 3))
        for k in range(m):
            for i in range(3):
                for j in range(3):
                    mean_an[i, j] += An[k, i, j] * inv_m
        CN = np.zeros((m, 3, 3))
        for k in range(m):
            for i in range(3):
                for j in range(3):
                    acc = 0.0
                    for q in range(3):
                        acc += (An[k, i, q] - mean_an[i, q]) * N1[q, j]
                    CN[k, i, j] = acc
        # the part common to every block: N1 Ann N1 + u . d2n
        un = ux_n * nx + uy_n * ny + uz_n * nz
        S = np.zeros((3, 3))
        for i in range(3):
            ni = nx if i == 0 else (ny if i == 1 else nz)
            ui = ux_n if i == 0 else (uy_n if i == 1 else uz_n)
            for j in range(3):
                nj = nx if j == 0 else (ny if j == 1 else nz)
                uj = ux_n if j == 0 else (uy_n if j == 1 else uz_n)
                acc = 0.0
                for p in range(3):
                    for q in range(3):
                        acc += N1[i, p] * Ann[p, q] * N1[q, j]
                S[i, j] = acc - rho * rho * (ui * nj + uj * ni + (un if i == j else 0.0) - 3.0 * un * ni * nj)
        for k in range(m):
            for l in range(m):
                for i in range(3):
                    for j in range(3):
                        Hc[3 * k + i, 3 * l + j] += pref * (inv_m * (CN[k, i, j] + CN[l, j, i])
                                                           + inv_m * inv_m * S[i, j])
    # perimeter: 1/2 Lambda (I - e e^T/|e|^2)/|e| on the ends of each edge
    half_lam = 0.5 * Lam
    for k in range(m):
        kp = k + 1 if k + 1 < m else 0
        ex = a[kp, 0] - a[k, 0]
        ey = a[kp, 1] - a[k, 1]
        ez = a[kp, 2] - a[k, 2]
        le = np.sqrt(ex * ex + ey * ey + ez * ez)
        if le == 0.0:
            continue
        il = 1.0 / le
        ex *= il
        ey *= il
        ez *= il
        ik = 3 * k
        ip = 3 * kp
        for i in range(3):
            ei = ex if i == 0 else (ey if i == 1 else ez)
            for j in range(3):
                ej = ex if j == 0 else (ey if j == 1 else ez)
                s = half_lam * il * ((1.0 if i == j else 0.0) - ei * ej)
                Hc[ik + i, ik + j] += s
                Hc[ip + i, ip + j] += s
                Hc[ik + i, ip + j] -= s
                Hc[ip + i, ik + j] -= s
    return sarea


@kernel
def hessian_blocks(X, cell_vertices, cell_sides, kind, params, K, A0, Lam, out):
    """Every cell's Hessian (``cell_hessian``) into ``out`` (N, 3 ms, 3 ms); returns the index of
    an inverted cell (non-positive signed area), -1 when none."""
    ms = cell_vertices.shape[1]
    a = np.empty((ms, 3))
    G = np.empty((ms, 3))
    Ha = np.empty((3 * ms, 3 * ms))
    bad = -1
    for c in range(cell_sides.shape[0]):
        sa = cell_hessian(X, cell_vertices, cell_sides, c, kind, params, K, A0, Lam, a, G, Ha, out[c])
        if sa <= 0.0 and bad < 0:
            bad = c
    return bad


@kernel
def tangent_bases(X, kind, params, T):
    """An orthonormal tangent pair at every vertex into ``T`` (V, 2, 3): ``t1`` the coordinate axis
    least aligned with the normal ``n``, made tangent and unit; ``t2 = n x t1``. On the flat sheet
    (``n = z``) that is ``(x, y)`` at every vertex."""
    for m in range(X.shape[0]):
        nx, ny, nz = normal(kind, params, X[m, 0], X[m, 1], X[m, 2])
        ax = abs(nx)
        ay = abs(ny)
        az = abs(nz)
        # e = the coordinate axis least aligned with n; t1 = normalise(e - (e.n) n)
        if ax <= ay and ax <= az:
            ex, ey, ez = 1.0, 0.0, 0.0
        elif ay <= az:
            ex, ey, ez = 0.0, 1.0, 0.0
        else:
            ex, ey, ez = 0.0, 0.0, 1.0
        d = ex * nx + ey * ny + ez * nz
        t1x = ex - d * nx
        t1y = ey - d * ny
        t1z = ez - d * nz
        s = 1.0 / np.sqrt(t1x * t1x + t1y * t1y + t1z * t1z)
        t1x *= s
        t1y *= s
        t1z *= s
        T[m, 0, 0] = t1x
        T[m, 0, 1] = t1y
        T[m, 0, 2] = t1z
        T[m, 1, 0] = ny * t1z - nz * t1y
        T[m, 1, 1] = nz * t1x - nx * t1z
        T[m, 1, 2] = nx * t1y - ny * t1x


@kernel
def reduced_blocks(X, cell_vertices, cell_sides, polarity, kind, params, K, A0, Lam, kappa, T, out):
    """For every cell, the ``2M x 2M`` block of ``T^T (H_c + kappa b b^T) T`` into ``out`` (N, 2 ms,
    2 ms): row ``2 k + i`` is tangent coordinate ``i`` (``T[v, i]``) of the cell's ``k``-th vertex
    ``v``. ``kappa = 0`` leaves the springs out. Returns an inverted cell's index, -1 when none."""
    ms = cell_vertices.shape[1]
    a = np.empty((ms, 3))
    G = np.empty((ms, 3))
    Ha = np.empty((3 * ms, 3 * ms))
    Hc = np.empty((3 * ms, 3 * ms))
    bad = -1
    for c in range(cell_sides.shape[0]):
        m = cell_sides[c]
        sa = cell_hessian(X, cell_vertices, cell_sides, c, kind, params, K, A0, Lam, a, G, Ha, Hc)
        if sa <= 0.0 and bad < 0:
            bad = c
        if kappa != 0.0:
            s = kappa / (m * m)
            for i in range(3 * m):
                pi = polarity[c, i % 3]
                for j in range(3 * m):
                    Hc[i, j] += s * pi * polarity[c, j % 3]
        blk = out[c]
        for k in range(m):
            vk = cell_vertices[c, k]
            for l in range(m):
                vl = cell_vertices[c, l]
                for i in range(2):
                    for j in range(2):
                        acc = 0.0
                        for p in range(3):
                            tp = T[vk, i, p]
                            for q in range(3):
                                acc += tp * Hc[3 * k + p, 3 * l + q] * T[vl, j, q]
                        blk[2 * k + i, 2 * l + j] = acc
    return bad


@kernel
def block_keys(cell_vertices, cell_sides, n_dof, keys):
    """The column-major key ``col * n_dof + row`` of every entry of ``reduced_blocks``' blocks into
    ``keys`` (N, 2 ms, 2 ms) int64 (-1 beyond a cell's ``2M``)."""
    for c in range(cell_sides.shape[0]):
        m = cell_sides[c]
        kb = keys[c]
        for i in range(kb.shape[0]):
            for j in range(kb.shape[1]):
                kb[i, j] = -1
        for k in range(m):
            vk = cell_vertices[c, k]
            for l in range(m):
                vl = cell_vertices[c, l]
                for i in range(2):
                    for j in range(2):
                        kb[2 * k + i, 2 * l + j] = (2 * vl + j) * n_dof + (2 * vk + i)


@kernel
def scatter_blocks(blocks, where, data):
    """``data[where] += blocks`` over the valid entries (``where`` >= 0) of (N, 2 ms, 2 ms)."""
    for i in range(data.shape[0]):
        data[i] = 0.0
    for c in range(blocks.shape[0]):
        b = blocks[c]
        w = where[c]
        for i in range(b.shape[0]):
            for j in range(b.shape[1]):
                k = w[i, j]
                if k >= 0:
                    data[k] += b[i, j]


class Pattern:
    """The sparsity of the reduced ``2V x 2V`` matrix for one topology (cell tables), and the map
    from every block entry to its place in the compressed-column data.

    ``indptr`` (2V + 1,), ``indices`` (nnz,): the CSC structure; ``where`` (N, 2 ms, 2 ms) int64:
    the data index of each block entry (-1: padding); ``diag`` (2V,): the data index of each
    diagonal entry (every row has one: a vertex is in its own cells).
    """

    def __init__(self, cell_vertices: np.ndarray, cell_sides: np.ndarray, n_vertices: int):
        n = 2 * int(n_vertices)
        ms = cell_vertices.shape[1]
        keys = np.empty((cell_sides.shape[0], 2 * ms, 2 * ms), dtype=np.int64)
        block_keys(cell_vertices, cell_sides, n, keys)
        flat = keys.ravel()
        valid = flat >= 0
        uniq, inverse = np.unique(flat[valid], return_inverse=True)
        where = np.full(flat.shape, -1, dtype=np.int64)
        where[valid] = inverse
        self.where = where.reshape(keys.shape)
        cols = uniq // n
        self.indices = (uniq % n).astype(np.int32)
        self.indptr = np.zeros(n + 1, dtype=np.int32)
        np.cumsum(np.bincount(cols, minlength=n), out=self.indptr[1:])
        self.n = n
        self.nnz = uniq.size
        diag_keys = np.arange(n, dtype=np.int64) * (n + 1)
        self.diag = np.searchsorted(uniq, diag_keys)
        if not np.array_equal(uniq[self.diag], diag_keys):
            raise ValueError("a vertex belongs to no cell: the reduced matrix has an empty row")
        self.cell_vertices = cell_vertices.copy()
        self.cell_sides = cell_sides.copy()

    def matches(self, cell_vertices: np.ndarray, cell_sides: np.ndarray) -> bool:
        """Whether the topology is still the one this pattern was made for."""
        return (np.array_equal(cell_sides, self.cell_sides)
                and np.array_equal(cell_vertices, self.cell_vertices))

    def matrix(self, data: np.ndarray):
        """The ``scipy.sparse.csc_matrix`` of ``data`` (nnz,) on this pattern."""
        from scipy.sparse import csc_matrix

        return csc_matrix((data, self.indices, self.indptr), shape=(self.n, self.n))


def cell_blocks(tissue) -> np.ndarray:
    """Every cell's Hessian ``d2 W_c / dy dy`` (N, 3 ms, 3 ms), ``W_c`` the cell's energy with the
    tissue's ``K``, ``A0``, ``Lambda``; rows ``3 k + i`` (vertex k of the cell, coordinate i)."""
    g = tissue.geometry
    ms = tissue.cell_vertices.shape[1]
    out = np.zeros((tissue.n_cells, 3 * ms, 3 * ms))
    hessian_blocks(np.ascontiguousarray(tissue.vertices, dtype=np.float64), tissue.cell_vertices,
                   tissue.cell_sides, g.kind, g.params, float(tissue.K), float(tissue.A0),
                   float(tissue.Lambda), out)
    return out


def energy_hessian(tissue):
    """The full Hessian ``d2W/dX dX`` (3V, 3V) of a tissue as a ``scipy.sparse.csr_matrix``: the
    cell blocks of ``cell_blocks`` summed (row ``3 m + i``: coordinate i of vertex m). For tests and
    analysis; the implicit step assembles the reduced form (``reduced_blocks``, ``Pattern``)."""
    from scipy.sparse import coo_matrix

    blocks = cell_blocks(tissue)
    rows, cols, vals = [], [], []
    for c in range(tissue.n_cells):
        m = int(tissue.cell_sides[c])
        idx = (3 * tissue.cell_vertices[c, :m][:, None] + np.arange(3)[None, :]).ravel()
        rows.append(np.repeat(idx, 3 * m))
        cols.append(np.tile(idx, 3 * m))
        vals.append(blocks[c, :3 * m, :3 * m].ravel())
    n = 3 * tissue.n_vertices
    return coo_matrix((np.concatenate(vals), (np.concatenate(rows), np.concatenate(cols))), shape=(n, n)).tocsr()

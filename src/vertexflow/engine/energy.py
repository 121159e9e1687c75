"""The energy ``W`` of MODEL.md and its analytic gradient.

    W = sum_cells 1/2 K (A - A0)^2 + sum_cells 1/2 Lambda L

with the centroid-triangulation area ``A = 1/2 sum_i h(s_i) |a_i x a_{i+1}|``, ``a_i = X_i - Xc``,
``Xc`` the vertex mean, ``s_i = (a_i x a_{i+1}) . n / |a_i x a_{i+1}|`` the orientation of
triangle i about the tissue normal ``n`` at ``Xc``, and ``h = geometry.tilt_weight``: the sign
of ``s_i`` wherever ``|s_i| >= TILT = 0.25``. For every cell whose centroid triangles are all
positively oriented and more than 14 degrees from edge-on (every cell of a relaxed tissue) this is
exactly MODEL.md's ``1/2 sum_i |a_i x a_{i+1}|``. It differs once a triangle inverts: MODEL.md's
form then still counts it positively, so a cell can fold onto itself at no cost in energy (seen
in the passive relaxation of ``sphere_tissue(100, 3)`` at t = 3.2, at every dt from 0.02 to
0.002), whereas the oriented area resists folding like the true area of a planar polygon. The
plain sign would jump on the sphere, where a triangle can turn edge-on (``s = 0``) at finite
``|c|``; ``h`` passes through zero continuously there, with a continuous derivative
(docs/model.md records both decisions).

Writing ``t_i = s_i |a_i x a_{i+1}|/2`` and ``n_i = s_i (a_i x a_{i+1})/|a_i x a_{i+1}|``,
``dt_i/da_i = (a_{i+1} x n_i)/2`` and ``dt_i/da_{i+1} = (n_i x a_i)/2``; with the weight,
``n_i`` becomes ``w_i = (h - s h') c_i/|c_i| + h' n`` (``c_i/|c_i|`` times the sign when
``h' = 0``). Vertex k enters as ``a_k`` directly and, through ``Xc``, in every ``a_i`` with
weight ``-1/M``, so

    dA/dX_k = g_k - mean_i(g_i) + d_n,   g_k = (a_{k+1} x w_k + w_{k-1} x a_{k-1}) / 2,

where ``d_n = sum_i h'_i (I - n n^T) c_i / (2 M |Xc|)`` on the sphere (the normal turns with
``Xc``), zero on the flat sheet and wherever no triangle is tilted past ``TILT``.

The perimeter gives ``dL/dX_k = e_{k-1}/|e_{k-1}| - e_k/|e_k|`` with ``e_k = X_{k+1} - X_k``.
"""

from __future__ import annotations

import numpy as np
from ._jit import kernel

from .geometry import tilt_weight
from .spaces import disp, normal, normal_turn


@kernel
def energy_gradient_kernel(X, cell_vertices, cell_sides, kind, params, K, A0, Lam,
                           grad, centres, signed_area, scratch):
    """Energy W and its gradient, one pass over the cells.

    Parameters
    ----------
    X : (V, 3) float64 vertex positions.
    cell_vertices, cell_sides : topology tables.
    kind, params : geometry code and parameters (see ``geometry``).
    K, A0, Lam : area stiffness, preferred area, perimeter tension Lambda.
    grad : (V, 3) float64, overwritten with dW/dX.
    centres : (N, 3) float64, overwritten with the cell centres Xc (unwrapped next to the
        cell's first vertex on the torus).
    signed_area : (N,) float64, overwritten with each cell's signed area (positive when
        counter-clockwise about the outward normal); a non-positive value means an inverted cell.
    scratch : (4, MAX_SIDES, 3) float64 work space.

    Returns
    -------
    W : float, the energy.
    """
    grad[:, :] = 0.0
    a = scratch[0]
    tn = scratch[1]
    eu = scratch[2]
    g = scratch[3]
    W = 0.0
    n_cells = cell_sides.shape[0]
    for c in range(n_cells):
        m = cell_sides[c]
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
        centres[c, 0] = cx0
        centres[c, 1] = cy0
        centres[c, 2] = cz0
        nx, ny, nz = normal(kind, params, cx0, cy0, cz0)
        area = 0.0
        sarea = 0.0
        perim = 0.0
        # sum h'(s_k) (c_k - (c_k.n) n): the area's dependence on the normal, through Xc.
        dnx = 0.0
        dny = 0.0
        dnz = 0.0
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
            # An inverted triangle counts negatively, a strongly tilted one in between
            # (oriented area; see the module doc and geometry.tilt_weight).
            ic = 1.0 / cn if cn != 0.0 else 0.0
            so = cdn * ic
            h, hp = tilt_weight(so)
            area += 0.5 * cn * h
            # d(|c| h)/dc = (h - s h') c/|c| + h' n
            w = ic * (h - so * hp)
            tn[k, 0] = cx * w + hp * nx
            tn[k, 1] = cy * w + hp * ny
            tn[k, 2] = cz * w + hp * nz
            dnx += hp * (cx - cdn * nx)
            dny += hp * (cy - cdn * ny)
            dnz += hp * (cz - cdn * nz)
            ex = bx - ax
            ey = by - ay
            ez = bz - az
            le = np.sqrt(ex * ex + ey * ey + ez * ez)
            perim += le
            il = 1.0 / le if le > 0.0 else 0.0
            eu[k, 0] = ex * il
            eu[k, 1] = ey * il
            eu[k, 2] = ez * il
        gx = 0.0
        gy = 0.0
        gz = 0.0
        for k in range(m):
            kp = k + 1 if k + 1 < m else 0
            km = k - 1 if k > 0 else m - 1
            # (a_{k+1} x n_k + n_{k-1} x a_{k-1}) / 2
            qx = (a[kp, 1] * tn[k, 2] - a[kp, 2] * tn[k, 1]) + (tn[km, 1] * a[km, 2] - tn[km, 2] * a[km, 1])
            qy = (a[kp, 2] * tn[k, 0] - a[kp, 0] * tn[k, 2]) + (tn[km, 2] * a[km, 0] - tn[km, 0] * a[km, 2])
            qz = (a[kp, 0] * tn[k, 1] - a[kp, 1] * tn[k, 0]) + (tn[km, 0] * a[km, 1] - tn[km, 1] * a[km, 0])
            g[k, 0] = 0.5 * qx
            g[k, 1] = 0.5 * qy
            g[k, 2] = 0.5 * qz
            gx += g[k, 0]
            gy += g[k, 1]
            gz += g[k, 2]
        gx *= inv_m
        gy *= inv_m
        gz *= inv_m
        # Where the normal turns with the centre, every vertex gets sum h' (I - n n^T) c / (2 M |Xc|).
        ir = normal_turn(kind, params, cx0, cy0, cz0, inv_m)
        gx -= 0.5 * dnx * ir
        gy -= 0.5 * dny * ir
        gz -= 0.5 * dnz * ir
        pref = K * (area - A0)
        half_lam = 0.5 * Lam
        for k in range(m):
            km = k - 1 if k > 0 else m - 1
            v = cell_vertices[c, k]
            grad[v, 0] += pref * (g[k, 0] - gx) + half_lam * (eu[km, 0] - eu[k, 0])
            grad[v, 1] += pref * (g[k, 1] - gy) + half_lam * (eu[km, 1] - eu[k, 1])
            grad[v, 2] += pref * (g[k, 2] - gz) + half_lam * (eu[km, 2] - eu[k, 2])
        signed_area[c] = sarea
        W += 0.5 * K * (area - A0) ** 2 + half_lam * perim
    return W


def _buffers(tissue):
    n = tissue.n_cells
    return (np.zeros((tissue.n_vertices, 3)), np.zeros((n, 3)), np.zeros(n),
            np.zeros((4, tissue.cell_vertices.shape[1], 3)))


def energy_and_gradient(tissue) -> tuple[float, np.ndarray]:
    """``(W, dW/dX)`` for a tissue with its own ``K``, ``A0``, ``Lambda``; gradient (V, 3)."""
    grad, centres, sa, scratch = _buffers(tissue)
    g = tissue.geometry
    W = energy_gradient_kernel(np.ascontiguousarray(tissue.vertices, dtype=np.float64),
                               tissue.cell_vertices, tissue.cell_sides, g.kind, g.params,
                               float(tissue.K), float(tissue.A0), float(tissue.Lambda),
                               grad, centres, sa, scratch)
    return float(W), grad


def energy(tissue) -> float:
    """The energy ``W`` (units K A0^2) of a tissue, with the tissue's ``K``, ``A0``, ``Lambda``."""
    return energy_and_gradient(tissue)[0]


def energy_gradient(tissue) -> np.ndarray:
    """``dW/dX`` (V, 3), the gradient of ``W`` with respect to every vertex position.

    It is the full 3D gradient, not projected on the tangent plane; the elastic force on
    vertex m is ``-dW/dX_m``.
    """
    return energy_and_gradient(tissue)[1]

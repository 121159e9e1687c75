"""Active traction: polarities, traction springs and the polarity co-rotation of MODEL.md.

Each cell alpha pulls with force ``f_alpha p_alpha`` spread evenly over its M vertices.
Its traction magnitude follows a spring whose anchor moves at speed ``v`` along ``p_alpha``:
``d f_alpha/dt = -kappa (p_alpha . u_alpha - v)``. Polarities are carried by the cell's own
rotation ``Omega = I_alpha^-1 Gamma0`` (a zero co-rotational derivative) and kept unit and
tangent at the cell centre. The ``project`` polarity transport (the authors' code) drops the
rotation and keeps only the re-projection onto the tangent plane and the normalisation.
"""

from __future__ import annotations

import numpy as np
from ._jit import kernel

from .spaces import disp, normal


@kernel
def add_traction(cell_vertices, cell_sides, polarity, traction, force):
    """Add ``f_m^a = sum_{alpha around m} f_alpha p_alpha / M_alpha`` to ``force`` (V, 3)."""
    for c in range(cell_sides.shape[0]):
        m = cell_sides[c]
        s = traction[c] / m
        fx = s * polarity[c, 0]
        fy = s * polarity[c, 1]
        fz = s * polarity[c, 2]
        for k in range(m):
            v = cell_vertices[c, k]
            force[v, 0] += fx
            force[v, 1] += fy
            force[v, 2] += fz


@kernel
def rotate(px, py, pz, wx, wy, wz):
    """Rotate (px, py, pz) by the rotation vector w (angle |w| about w/|w|), Rodrigues' formula."""
    th = np.sqrt(wx * wx + wy * wy + wz * wz)
    if th < 1e-300:
        return px, py, pz
    kx = wx / th
    ky = wy / th
    kz = wz / th
    c = np.cos(th)
    s = np.sin(th)
    kdp = kx * px + ky * py + kz * pz
    cx = ky * pz - kz * py
    cy = kz * px - kx * pz
    cz = kx * py - ky * px
    return (px * c + cx * s + kx * kdp * (1.0 - c),
            py * c + cy * s + ky * kdp * (1.0 - c),
            pz * c + cz * s + kz * kdp * (1.0 - c))


@kernel
def solve3(i00, i01, i02, i11, i12, i22, bx, by, bz):
    """Solve the symmetric 3x3 system I w = b by Cramer's rule."""
    c00 = i11 * i22 - i12 * i12
    c01 = i02 * i12 - i01 * i22
    c02 = i01 * i12 - i02 * i11
    det = i00 * c00 + i01 * c01 + i02 * c02
    if det == 0.0:
        return 0.0, 0.0, 0.0
    c11 = i00 * i22 - i02 * i02
    c12 = i01 * i02 - i00 * i12
    c22 = i00 * i11 - i01 * i01
    inv = 1.0 / det
    return ((c00 * bx + c01 * by + c02 * bz) * inv,
            (c01 * bx + c11 * by + c12 * bz) * inv,
            (c02 * bx + c12 * by + c22 * bz) * inv)


@kernel
def tangent_unit(px, py, pz, nx, ny, nz):
    """``p - (p.n) n / |n|^2``, normalised: p projected on the plane normal to ``n`` (any length)."""
    pn = (px * nx + py * ny + pz * nz) / (nx * nx + ny * ny + nz * nz)
    px -= pn * nx
    py -= pn * ny
    pz -= pn * nz
    ip = 1.0 / np.sqrt(px * px + py * py + pz * pz)
    return px * ip, py * ip, pz * ip


@kernel
def set_tangent_unit(polarity, c, px, py, pz, nx, ny, nz):
    """``polarity[c]`` <- ``tangent_unit(p, n)``: tangent at the normal n, unit length."""
    qx, qy, qz = tangent_unit(px, py, pz, nx, ny, nz)
    polarity[c, 0] = qx
    polarity[c, 1] = qy
    polarity[c, 2] = qz


@kernel
def corotate_and_load(X_old, U, cell_vertices, cell_sides, centres, kind, params,
                      polarity, traction, kappa, v, dt, load, rot):
    """Polarity co-rotation and spring update for one step, in place.

    Parameters
    ----------
    X_old : (V, 3) positions at t.
    U : (V, 3) chord velocities ``(X(t+dt) - X(t))/dt``.
    centres : (N, 3) cell centres Xc at t.
    polarity : (N, 3) p_alpha at t, overwritten with p at t+dt (rotated by ``Omega dt``,
        projected on the tangent plane at the new centre, normalised).
    traction : (N,) f_alpha, advanced by ``-kappa (p(t) . u_alpha - v) dt`` when ``load``.
    kappa, v, dt : spring stiffness, anchor speed, time step.
    load : bool, False during passive relaxation (springs frozen).
    rot : float, factor of the rotation ``Omega dt``: 1.0 co-rotates (``corotate``), 0.0 keeps
        only the re-projection and normalisation (``project``, the authors' transport).
    """
    for c in range(cell_sides.shape[0]):
        m = cell_sides[c]
        inv_m = 1.0 / m
        cx = centres[c, 0]
        cy = centres[c, 1]
        cz = centres[c, 2]
        ux = 0.0
        uy = 0.0
        uz = 0.0
        for k in range(m):
            q = cell_vertices[c, k]
            ux += U[q, 0]
            uy += U[q, 1]
            uz += U[q, 2]
        ux *= inv_m
        uy *= inv_m
        uz *= inv_m
        gx = 0.0
        gy = 0.0
        gz = 0.0
        i00 = 0.0
        i01 = 0.0
        i02 = 0.0
        i11 = 0.0
        i12 = 0.0
        i22 = 0.0
        for k in range(m):
            q = cell_vertices[c, k]
            rx, ry, rz = disp(kind, params, cx, cy, cz, X_old[q, 0], X_old[q, 1], X_old[q, 2])
            wx = U[q, 0] - ux
            wy = U[q, 1] - uy
            wz = U[q, 2] - uz
            gx += ry * wz - rz * wy
            gy += rz * wx - rx * wz
            gz += rx * wy - ry * wx
            r2 = rx * rx + ry * ry + rz * rz
            i00 += r2 - rx * rx
            i11 += r2 - ry * ry
            i22 += r2 - rz * rz
            i01 -= rx * ry
            i02 -= rx * rz
            i12 -= ry * rz
        # The 1/M of Gamma0 and I_alpha cancel in Omega = I^-1 Gamma0.
        ox, oy, oz = solve3(i00, i01, i02, i11, i12, i22, gx, gy, gz)
        px = polarity[c, 0]
        py = polarity[c, 1]
        pz = polarity[c, 2]
        if load:
            traction[c] -= kappa * (px * ux + py * uy + pz * uz - v) * dt
        px, py, pz = rotate(px, py, pz, rot * ox * dt, rot * oy * dt, rot * oz * dt)
        nx, ny, nz = normal(kind, params, cx + ux * dt, cy + uy * dt, cz + uz * dt)
        set_tangent_unit(polarity, c, px, py, pz, nx, ny, nz)


@kernel
def reproject_polarity(X, cell_vertices, cell_sides, kind, params, polarity, cells, n):
    """Re-project the polarity of ``cells[:n]`` onto the tangent plane at their centre, normalised."""
    for idx in range(n):
        c = cells[idx]
        m = cell_sides[c]
        v0 = cell_vertices[c, 0]
        sx = 0.0
        sy = 0.0
        sz = 0.0
        for k in range(m):
            q = cell_vertices[c, k]
            dx, dy, dz = disp(kind, params, X[v0, 0], X[v0, 1], X[v0, 2], X[q, 0], X[q, 1], X[q, 2])
            sx += dx
            sy += dy
            sz += dz
        nx, ny, nz = normal(kind, params, X[v0, 0] + sx / m, X[v0, 1] + sy / m, X[v0, 2] + sz / m)
        set_tangent_unit(polarity, c, polarity[c, 0], polarity[c, 1], polarity[c, 2], nx, ny, nz)

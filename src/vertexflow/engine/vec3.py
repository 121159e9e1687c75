"""Compiled algebra of 3-vectors that the engine and the spaces share: rotations and 3x3 solves."""

import numpy as np

from ._jit import kernel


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

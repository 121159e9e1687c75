"""The batch layout of the cell pass: lanes, rows, and the small per-lane helpers.

Cells are grouped by side number M and cut into batches of BATCH lanes, one cell a lane.
Per-corner arrays of a batch are structures of arrays with the row stride BATCH: coordinate d
of corner k of lane j at ``(3 k + d) * BATCH + j``. Per-lane arrays hold one row per quantity:
row r of lane j at ``r * BATCH + j``.
"""

import numpy as np

from ._jit import kernel

#: Lanes per batch (the row stride of the batch layout).
BATCH = 16

# Rows of the per-batch lane state ``C`` kept from one cell pass to the next: the centre and
# the inertia tensor (00, 01, 02, 11, 12, 22) of the corners at t.
S_XC = 0
S_I = 3
CS_ROWS = 9

# Rows of the per-lane work array ``Lr``: polarity and traction in (L_P, L_F) and out
# (L_PN, L_FN), the rotation vector Omega dt (L_W) and its square (L_TH), summed c.n (L_CN).
L_P = 0
L_F = 3
L_PN = 4
L_FN = 7
L_TH = 8
L_W = 9
L_CN = 12
LR_ROWS = 13

#: Below this squared angle the rotation uses the Taylor series (|theta| < 1e-2: the
#: series to theta^6 is exact in double precision).
SMALL_ANGLE_SQ = 1e-4


@kernel
def rsqrt(x):
    """``1/sqrt(x)`` for ``x >= 0``, to rounding: a single-precision estimate, two Newton steps.

    On x86 the estimate compiles to ``rsqrtps`` plus one refinement, so that a vector of these
    needs neither the double square root nor the division unit. Arguments below 1e-30 start
    from the estimate of 1e-30, below ``1/sqrt(x)``, and Newton's steps stay below it:
    ``v * rsqrt(|v|^2)`` is then at most a unit vector, and 0 for ``v = 0``, never NaN.
    """
    y = np.float64(np.float32(1.0) / np.sqrt(np.float32(max(x, 1e-30))))
    h = 0.5 * x
    y = y * (1.5 - h * y * y)
    return y * (1.5 - h * y * y)


@kernel
def rotate_series(px, py, pz, wx, wy, wz, th2):
    """``active.rotate`` by its series to order th^6, ``th2 = |w|^2``: exact in double
    precision for |th| < 1e-2 (``cos th``, ``sin th / th`` and ``(1 - cos th)/th2``)."""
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


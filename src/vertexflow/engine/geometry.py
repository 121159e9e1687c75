"""The area of a cell, written once for every space, and the names of the spaces.

The spaces themselves (sphere, flat box) live in ``engine.spaces``, one module each with its
compiled primitives and its NumPy form; this module keeps what does not depend on the space:
the weight ``tilt_weight`` by which a centroid triangle enters the cell area, and the NumPy
area ``polygon_area`` built on it. The space names are re-exported here so that
``vertexflow.engine.geometry.Sphere`` and friends keep working.
"""

from __future__ import annotations

import numpy as np

from ._jit import kernel
from .spaces import (PERIODIC, SPHERE, PeriodicBox, Space, Sphere, disp, normal, normal_dir,  # noqa: F401
                     put_back, space_named, tangent_on)

#: A centroid triangle ``c = a_k x a_{k+1}`` whose orientation ``s = c.n / |c|`` about the cell
#: normal is below this in magnitude (edge-on to within 14 degrees) has its area weighted by
#: ``tilt_weight(s)`` instead of ``sign(s)``: see ``tilt_weight``.
TILT = 0.25


@kernel
def tilt_weight(s):
    """``(h(s), dh/ds)``: the weight of a centroid triangle's area ``|c|`` in the cell area.

    ``s = c.n / |c|`` is its orientation about the cell normal. ``h = sign(s)`` (MODEL.md's
    area, with inverted triangles counted negatively) whenever ``|s| >= TILT`` (the triangle
    is more than 14 degrees from edge-on); in between,
    ``h = (15 x - 10 x^3 + 3 x^5) / 8`` with ``x = s / TILT``: odd, with ``h``, ``dh/ds`` and
    ``d2h/ds2`` continuous. Until 0.10 it was ``(3 x - x^3) / 2``, whose second derivative
    jumps from ``-3 / TILT^2`` to 0 at ``|s| = TILT``: the force was continuous but its
    stiffness was not, and a small triangle (``|c|`` = 0.01 to 0.04) sitting at the edge of the
    blend (``s = 0.249``) held relaxations at ``v = 0`` in a step-to-step oscillation that no
    step size damped (measured: three stalls of the quasistatic driver, each with no T1, the
    largest force 2e-3 to 3e-2 for thousands of time units; with this blend each comes to rest
    in a few hundred). See docs/model.md.
    On a flat sheet ``s`` is always +-1. On the sphere a triangle can pass through
    ``c.n = 0`` with ``|c|`` still finite (edge-on to the tangent plane, the curvature sag of a
    concave cell): there ``sign(s) |c|`` jumps by ``2 |c|``, and the force with it. At ``v = 0``
    a vertex then chatters across the jump for ever (measured: a concave 8-sided cell at
    ``|c| = 0.19`` held an N = 100 tissue at a force of 0.04 to 0.13 for 80 000 time units).
    """
    x = s * (1.0 / TILT)
    x = min(max(x, -1.0), 1.0)
    x2 = x * x
    return 0.125 * x * (15.0 - x2 * (10.0 - 3.0 * x2)), (1.875 / TILT) * (1.0 - x2) * (1.0 - x2)


def polygon_area(y: np.ndarray, n: np.ndarray):
    """Centroid-triangulation area ``1/2 sum h(s_i) |c_i|`` of vertices y (..., M, 3), with
    ``c_i = (y_i - yc) x (y_{i+1} - yc)`` and ``s_i = c_i . n / |c_i|`` about the unit normal
    ``n`` (..., 3); ``h`` is ``tilt_weight``: 1 for every triangle of an unfolded cell, where this
    is MODEL.md's area exactly (see ``energy``). A float for one polygon, else an array (...).
    """
    a = y - y.mean(axis=-2, keepdims=True)
    c = np.cross(a, np.roll(a, -1, axis=-2))
    r = np.linalg.norm(c, axis=-1)
    nn = np.asarray(n)[..., None, :]
    cn = c[..., 0] * nn[..., 0] + c[..., 1] * nn[..., 1] + c[..., 2] * nn[..., 2]
    s = np.divide(cn, r, out=np.zeros_like(r), where=r > 0)
    sg = np.clip(s / TILT, -1.0, 1.0)
    h = 0.125 * sg * (15.0 - sg * sg * (10.0 - 3.0 * sg * sg))  # tilt_weight's h, for arrays
    area = 0.5 * np.sum(h * r, axis=-1)
    return float(area) if np.ndim(area) == 0 else area


def geometry_from_config(name: str, n_cells: int, A0: float = 1.0) -> Space:
    """The space called ``name`` (``'sphere'`` or ``'periodic'``) sized for ``n_cells`` cells."""
    return space_named(name, n_cells, A0)

"""Metrics of the tissue: where vertices live and how bond vectors are measured.

A geometry is a small protocol (after jax-md's *space*): a displacement between two points,
the unit normal of the tissue at a point, the projection onto the tangent plane, and putting
a point back onto the manifold. Everything else (energy, traction, polarity, T1) is written
once against these primitives, so the flat periodic box shares the engine with the sphere.

Both geometries store positions as 3-vectors. The flat box keeps ``z = 0`` and its normal is
``e_z``, so cross products, areas and rotations are the same code on both.

The compiled kernels cannot hold Python objects, so each geometry is also described by an
integer ``kind`` and a tuple of floats ``params`` that the compiled primitives below branch on:

* ``SPHERE``:   ``params = (R,)``
* ``PERIODIC``: ``params = (Lx, Ly, shear_offset)``; ``shear_offset`` is the Lees–Edwards
  shift of the image above the box along x (0 for the plain torus).

The primitives branch on ``len(params)``, which Numba knows at compile time: each geometry
gets its own specialisation of every kernel with the branches folded away, and calls from
Python dispatch on the tuple's type at no cost. (``numba.literally(kind)`` does the same
folding but re-runs type inference on every call from Python, ~0.2 s a call: do not use it.)
``kind`` is kept in the signatures for readability and for Python-side checks.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from ._jit import kernel

SPHERE = 0
PERIODIC = 1

#: A centroid triangle ``c = a_k x a_{k+1}`` whose orientation ``s = c.n / |c|`` about the cell
#: normal is below this in magnitude (edge-on to within 14 degrees) has its area weighted by
#: ``tilt_weight(s)`` instead of ``sign(s)``: see ``tilt_weight``.
TILT = 0.25


@kernel
def disp(kind, params, ax, ay, az, bx, by, bz):
    """Displacement ``b - a`` (minimum image on the periodic box). Returns (dx, dy, dz)."""
    dx = bx - ax
    dy = by - ay
    dz = bz - az
    if len(params) == 3:  # periodic box (folded at compile time)
        lx = params[0]
        ly = params[1]
        ny = np.floor(dy / ly + 0.5)
        dy -= ny * ly
        dx -= ny * params[2]
        dx -= lx * np.floor(dx / lx + 0.5)
    return dx, dy, dz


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


@kernel
def normal(kind, params, x, y, z):
    """Unit normal of the tissue at the point (x, y, z): radial on the sphere, e_z when flat."""
    if len(params) == 1:  # sphere (folded at compile time)
        r = np.sqrt(x * x + y * y + z * z)
        return x / r, y / r, z / r
    return 0.0, 0.0, 1.0


@kernel
def normal_dir(kind, params, x, y, z):
    """A vector along the tissue normal at (x, y, z), not normalised: (x, y, z) on the sphere, e_z flat.

    For signs and projections that need no unit vector (``v - (v.d) d / |d|^2``), saving the
    square root of ``normal``.
    """
    if len(params) == 1:  # sphere (folded at compile time)
        return x, y, z
    return 0.0, 0.0, 1.0


@kernel
def tangent_on(kind, params, x, y, z, vx, vy, vz):
    """Projection ``(I - n n^T) v`` at a point (x, y, z) that lies on the manifold.

    On the sphere the point is at radius ``R`` (as after ``put_back``), so ``n = X/R``.
    """
    if len(params) == 1:  # sphere (folded at compile time)
        s = (vx * x + vy * y + vz * z) / (params[0] * params[0])
        return vx - s * x, vy - s * y, vz - s * z
    return vx, vy, 0.0


@kernel
def put_back(kind, params, X, m):
    """Put vertex ``m`` of ``X`` (V, 3) back on the manifold, in place."""
    if len(params) == 1:  # sphere (folded at compile time)
        r = np.sqrt(X[m, 0] ** 2 + X[m, 1] ** 2 + X[m, 2] ** 2)
        s = params[0] / r
        X[m, 0] *= s
        X[m, 1] *= s
        X[m, 2] *= s
    else:
        lx = params[0]
        ly = params[1]
        ny = np.floor(X[m, 1] / ly)
        X[m, 1] -= ny * ly
        X[m, 0] -= ny * params[2]
        X[m, 0] -= lx * np.floor(X[m, 0] / lx)
        X[m, 2] = 0.0


@dataclass(frozen=True)
class Sphere:
    """Vertices on a sphere of radius ``radius`` (length units of sqrt(A0)); bonds are chords."""

    radius: float

    kind = SPHERE
    name = "sphere"

    @classmethod
    def for_cells(cls, n_cells: int, A0: float = 1.0) -> "Sphere":
        """The sphere of total area ``n_cells * A0``: ``R = sqrt(N A0 / (4 pi))``."""
        return cls(float(np.sqrt(n_cells * A0 / (4.0 * np.pi))))

    @property
    def params(self) -> np.ndarray:
        return (float(self.radius),)

    def displacement(self, a: np.ndarray, b: np.ndarray) -> np.ndarray:
        """Bond vectors ``b - a``; ``a, b`` of shape (..., 3)."""
        return np.asarray(b, float) - np.asarray(a, float)

    def normal(self, x: np.ndarray) -> np.ndarray:
        """Outward unit normals at points ``x`` (..., 3)."""
        x = np.asarray(x, float)
        return x / np.linalg.norm(x, axis=-1, keepdims=True)

    def tangent(self, x: np.ndarray, vec: np.ndarray) -> np.ndarray:
        """Projection ``(I - n n^T) vec`` of vectors ``vec`` (..., 3) at points ``x`` (..., 3)."""
        n = self.normal(x)
        return vec - np.sum(vec * n, axis=-1, keepdims=True) * n

    def put_back(self, x: np.ndarray) -> np.ndarray:
        """Radially project points (..., 3) onto the sphere."""
        return self.radius * self.normal(x)

    def cell_area(self, x: np.ndarray):
        """Centroid-triangulation area of polygons ``x`` (..., M, 3), vertices in cyclic order:
        a float for one polygon (M, 3), an array (...) for a stack of them."""
        return _polygon_area(self.displacement(x[..., :1, :], x), self.normal(np.mean(x, axis=-2)))


@dataclass(frozen=True)
class PeriodicBox:
    """Flat bi-periodic box ``[0, Lx) x [0, Ly)`` with an optional Lees–Edwards shift."""

    Lx: float
    Ly: float
    shear_offset: float = 0.0

    kind = PERIODIC
    name = "periodic"

    @classmethod
    def for_cells(cls, n_cells: int, A0: float = 1.0) -> "PeriodicBox":
        """The square box of area ``n_cells * A0``."""
        side = float(np.sqrt(n_cells * A0))
        return cls(side, side)

    @property
    def params(self) -> np.ndarray:
        return (float(self.Lx), float(self.Ly), float(self.shear_offset))

    def displacement(self, a: np.ndarray, b: np.ndarray) -> np.ndarray:
        d = np.asarray(b, float) - np.asarray(a, float)
        d = np.array(d, copy=True)
        ny = np.floor(d[..., 1] / self.Ly + 0.5)
        d[..., 1] -= ny * self.Ly
        d[..., 0] -= ny * self.shear_offset
        d[..., 0] -= self.Lx * np.floor(d[..., 0] / self.Lx + 0.5)
        return d

    def normal(self, x: np.ndarray) -> np.ndarray:
        x = np.asarray(x, float)
        n = np.zeros_like(x)
        n[..., 2] = 1.0
        return n

    def tangent(self, x: np.ndarray, vec: np.ndarray) -> np.ndarray:
        out = np.array(vec, float, copy=True)
        out[..., 2] = 0.0
        return out

    def put_back(self, x: np.ndarray) -> np.ndarray:
        x = np.array(x, float, copy=True)
        ny = np.floor(x[..., 1] / self.Ly)
        x[..., 1] -= ny * self.Ly
        x[..., 0] -= ny * self.shear_offset
        x[..., 0] -= self.Lx * np.floor(x[..., 0] / self.Lx)
        x[..., 2] = 0.0
        return x

    def cell_area(self, x: np.ndarray):
        return _polygon_area(self.displacement(x[..., :1, :], x), np.array([0.0, 0.0, 1.0]))


def _polygon_area(y: np.ndarray, n: np.ndarray):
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


def geometry_from_config(name: str, n_cells: int, A0: float = 1.0):
    """The geometry called ``name`` ('sphere' or 'periodic') sized for ``n_cells`` cells."""
    if name == "sphere":
        return Sphere.for_cells(n_cells, A0)
    if name == "periodic":
        return PeriodicBox.for_cells(n_cells, A0)
    raise ValueError(f"geometry must be 'sphere' or 'periodic', got {name!r}")

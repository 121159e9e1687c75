"""The sphere: vertices on a sphere of radius ``R``, bonds measured as chords.

``params = (R,)``. The normal is radial, so it turns with the point: a cell's area, measured
about the normal at its centre, has a gradient term from that turning (``normal_turn``). The
energy is unchanged by a rigid rotation of the whole tissue (three zero modes).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from .._jit import kernel
from ..active import rotate, solve3
from ._base import Space, register

SPHERE = 0
#: Relative distance from the sphere within which a vertex counts as on it (kept bit for bit when
#: a tissue is read; one farther is put back).
ON_SPHERE_RTOL = 1e-12


# --------------------------------------------------------------------------- compiled primitives

@kernel
def disp(kind, params, ax, ay, az, bx, by, bz):
    """The chord ``b - a``."""
    return bx - ax, by - ay, bz - az


@kernel
def normal(kind, params, x, y, z):
    """Radial unit normal ``X / |X|``."""
    r = np.sqrt(x * x + y * y + z * z)
    return x / r, y / r, z / r


@kernel
def normal_dir(kind, params, x, y, z):
    """``X`` itself: radial, not normalised."""
    return x, y, z


@kernel
def tangent_on(kind, params, x, y, z, vx, vy, vz):
    """``v - (v.X) X / R^2``: the point is at radius ``R`` (as after ``put_back``), so ``n = X/R``."""
    s = (vx * x + vy * y + vz * z) / (params[0] * params[0])
    return vx - s * x, vy - s * y, vz - s * z


@kernel
def put_back(kind, params, X, m):
    """Radial projection onto the sphere."""
    r = np.sqrt(X[m, 0] ** 2 + X[m, 1] ** 2 + X[m, 2] ** 2)
    s = params[0] / r
    X[m, 0] *= s
    X[m, 1] *= s
    X[m, 2] *= s


@kernel(inline="always")
def normal_turn(kind, params, cx, cy, cz, inv_m):
    """The normal ``n = Xc/|Xc|`` turns with the centre: ``dn = (I - n n^T) dXc / |Xc|`` with
    ``dXc = sum dX / M``: ``1 / (M |Xc|)``."""
    return inv_m / np.sqrt(cx * cx + cy * cy + cz * cz)


@kernel(inline="always")
def drop_normal(kind, params, X, vel, m):
    """The velocity stays tangent: its part along the new radius is dropped."""
    r2 = X[m, 0] ** 2 + X[m, 1] ** 2 + X[m, 2] ** 2
    vr = (vel[m, 0] * X[m, 0] + vel[m, 1] * X[m, 1] + vel[m, 2] * X[m, 2]) / r2
    vel[m, 0] -= vr * X[m, 0]
    vel[m, 1] -= vr * X[m, 1]
    vel[m, 2] -= vr * X[m, 2]


@kernel(inline="always")
def remove_rigid(kind, params, X, force):
    """The rigid rotation ``omega = I^-1 sum X x u`` taken out of the forces."""
    V = X.shape[0]
    lx = 0.0
    ly = 0.0
    lz = 0.0
    i00 = 0.0
    i01 = 0.0
    i02 = 0.0
    i11 = 0.0
    i12 = 0.0
    i22 = 0.0
    for m in range(V):
        x0 = X[m, 0]
        x1 = X[m, 1]
        x2 = X[m, 2]
        lx += x1 * force[m, 2] - x2 * force[m, 1]
        ly += x2 * force[m, 0] - x0 * force[m, 2]
        lz += x0 * force[m, 1] - x1 * force[m, 0]
        r2 = x0 * x0 + x1 * x1 + x2 * x2
        i00 += r2 - x0 * x0
        i11 += r2 - x1 * x1
        i22 += r2 - x2 * x2
        i01 -= x0 * x1
        i02 -= x0 * x2
        i12 -= x1 * x2
    w0, w1, w2 = solve3(i00, i01, i02, i11, i12, i22, lx, ly, lz)
    for m in range(V):
        force[m, 0] -= w1 * X[m, 2] - w2 * X[m, 1]
        force[m, 1] -= w2 * X[m, 0] - w0 * X[m, 2]
        force[m, 2] -= w0 * X[m, 1] - w1 * X[m, 0]


@kernel(inline="always")
def release_rigid(kind, params, X, cell_vertices, cell_sides, polarity, traction, kappa):
    """The rotation ``theta = (kappa sum c c^T)^-1 sum f c`` with ``c_alpha = Xc_alpha x p_alpha``
    (``Xc`` the vertex mean); vertices and polarities turn by ``theta``, ``f_alpha -= kappa
    theta . c_alpha``. Returns ``|theta|``."""
    N = cell_sides.shape[0]
    c = np.empty((N, 3))
    a00 = a01 = a02 = a11 = a12 = a22 = 0.0
    b0 = b1 = b2 = 0.0
    for a in range(N):
        m = cell_sides[a]
        x = 0.0
        y = 0.0
        z = 0.0
        for k in range(m):
            v = cell_vertices[a, k]
            x += X[v, 0]
            y += X[v, 1]
            z += X[v, 2]
        x /= m
        y /= m
        z /= m
        c0 = y * polarity[a, 2] - z * polarity[a, 1]
        c1 = z * polarity[a, 0] - x * polarity[a, 2]
        c2 = x * polarity[a, 1] - y * polarity[a, 0]
        c[a, 0] = c0
        c[a, 1] = c1
        c[a, 2] = c2
        f = traction[a]
        b0 += f * c0
        b1 += f * c1
        b2 += f * c2
        a00 += c0 * c0
        a01 += c0 * c1
        a02 += c0 * c2
        a11 += c1 * c1
        a12 += c1 * c2
        a22 += c2 * c2
    tx, ty, tz = solve3(kappa * a00, kappa * a01, kappa * a02, kappa * a11, kappa * a12, kappa * a22,
                        b0, b1, b2)
    for v in range(X.shape[0]):
        X[v, 0], X[v, 1], X[v, 2] = rotate(X[v, 0], X[v, 1], X[v, 2], tx, ty, tz)
        put_back(kind, params, X, v)
    for a in range(N):
        polarity[a, 0], polarity[a, 1], polarity[a, 2] = rotate(polarity[a, 0], polarity[a, 1],
                                                                polarity[a, 2], tx, ty, tz)
        traction[a] -= kappa * (c[a, 0] * tx + c[a, 1] * ty + c[a, 2] * tz)
    return np.sqrt(tx * tx + ty * ty + tz * tz)


# --------------------------------------------------------------------------- NumPy form

@dataclass(frozen=True)
class Sphere(Space):
    """Vertices on a sphere of radius ``radius`` (sqrt(A0)); bonds are chords."""

    radius: float

    name = "sphere"
    kind = SPHERE
    chi = 2
    n_params = 1

    @classmethod
    def for_cells(cls, n_cells: int, A0: float = 1.0) -> "Sphere":
        """The sphere of total area ``n_cells * A0``: ``R = sqrt(N A0 / (4 pi))``."""
        return cls(float(np.sqrt(n_cells * A0 / (4.0 * np.pi))))

    @property
    def params(self) -> tuple:
        return (float(self.radius),)

    def displacement(self, a: np.ndarray, b: np.ndarray) -> np.ndarray:
        return np.asarray(b, float) - np.asarray(a, float)

    def normal(self, x: np.ndarray) -> np.ndarray:
        x = np.asarray(x, float)
        return x / np.linalg.norm(x, axis=-1, keepdims=True)

    def put_back(self, x: np.ndarray) -> np.ndarray:
        return self.radius * self.normal(x)

    def cell_area(self, x: np.ndarray):
        from ..geometry import polygon_area

        return polygon_area(self.displacement(x[..., :1, :], x), self.normal(np.mean(x, axis=-2)))

    def check(self) -> None:
        if not (np.isfinite(self.radius) and self.radius > 0):
            raise ValueError(f"the sphere's radius must be finite and > 0, got {self.radius!r}")

    def off_manifold(self, X: np.ndarray) -> np.ndarray:
        r = np.linalg.norm(X, axis=1)
        if np.any(r == 0):
            raise ValueError(f"vertex {int(np.flatnonzero(r == 0)[0])} is at the centre of the sphere")
        return ~(np.abs(r / self.radius - 1.0) <= ON_SPHERE_RTOL)

    def manifold_error(self, X: np.ndarray) -> tuple[float, int]:
        dev = np.abs(np.linalg.norm(X, axis=1) / self.radius - 1.0)
        m = int(np.argmax(dev))
        return float(dev[m]), m

    def rescaled(self, X: np.ndarray, old: "Sphere") -> np.ndarray:
        return self.put_back(X * (self.radius / old.radius))

    def field_data(self) -> dict[str, np.ndarray]:
        return {"radius": np.array([self.radius], dtype=float)}

    @classmethod
    def from_field_data(cls, field) -> "Sphere":
        return cls(float(field("radius", 1)[0]))


import sys as _sys  # noqa: E402  (the module is its own namespace of primitives)

register(Sphere, _sys.modules[__name__])

"""The flat bi-periodic box ``[0, Lx) x [0, Ly)``, with an optional Lees–Edwards shift.

``params = (Lx, Ly, shear_offset)``; ``shear_offset`` is the shift along x of the image above
the box (0 for the plain torus). Positions keep ``z = 0`` and the normal is ``e_z`` everywhere,
so a cell's area has no normal-turning term. The energy is unchanged by a rigid translation in
the plane (two zero modes).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from .._jit import kernel
from ._base import Space, register

PERIODIC = 1


# --------------------------------------------------------------------------- compiled primitives

@kernel
def disp(kind, params, ax, ay, az, bx, by, bz):
    """``b - a`` to the nearest image: across y first (which shifts x by the Lees–Edwards
    offset), then across x."""
    dx = bx - ax
    dy = by - ay
    dz = bz - az
    lx = params[0]
    ly = params[1]
    ny = np.floor(dy / ly + 0.5)
    dy -= ny * ly
    dx -= ny * params[2]
    dx -= lx * np.floor(dx / lx + 0.5)
    return dx, dy, dz


@kernel
def normal(kind, params, x, y, z):
    """``e_z``."""
    return 0.0, 0.0, 1.0


@kernel
def normal_dir(kind, params, x, y, z):
    """``e_z``."""
    return 0.0, 0.0, 1.0


@kernel
def tangent_on(kind, params, x, y, z, vx, vy, vz):
    """The in-plane part of ``v``."""
    return vx, vy, 0.0


@kernel
def put_back(kind, params, X, m):
    """Into the box (y first, shifting x by the offset for every box height crossed), onto z = 0."""
    lx = params[0]
    ly = params[1]
    ny = np.floor(X[m, 1] / ly)
    X[m, 1] -= ny * ly
    X[m, 0] -= ny * params[2]
    X[m, 0] -= lx * np.floor(X[m, 0] / lx)
    X[m, 2] = 0.0


@kernel(inline="always")
def normal_turn(kind, params, cx, cy, cz, inv_m):
    """The normal is constant: 0."""
    return 0.0


@kernel(inline="always")
def drop_normal(kind, params, X, vel, m):
    """Velocities stay in the plane by construction: nothing to drop."""
    return


@kernel(inline="always")
def remove_rigid(kind, params, X, force):
    """The uniform translation taken out of the forces: the mean force."""
    V = X.shape[0]
    mx = 0.0
    my = 0.0
    for m in range(V):
        mx += force[m, 0]
        my += force[m, 1]
    mx /= V
    my /= V
    for m in range(V):
        force[m, 0] -= mx
        force[m, 1] -= my


@kernel(inline="always")
def release_rigid(kind, params, X, cell_vertices, cell_sides, polarity, traction, kappa):
    """The translation ``U = (kappa sum p p^T)^-1 sum f p`` in the plane: vertices move by ``U``,
    ``f_alpha -= kappa p_alpha . U``. Returns ``|U|``."""
    N = cell_sides.shape[0]
    A2 = np.zeros((2, 2))
    b2 = np.zeros(2)
    for a in range(N):
        for i in range(2):
            b2[i] += traction[a] * polarity[a, i]
            for j in range(2):
                A2[i, j] += kappa * polarity[a, i] * polarity[a, j]
    U = np.linalg.solve(A2, b2)
    for v in range(X.shape[0]):
        X[v, 0] += U[0]
        X[v, 1] += U[1]
        put_back(kind, params, X, v)
    for a in range(N):
        traction[a] -= kappa * (polarity[a, 0] * U[0] + polarity[a, 1] * U[1])
    return np.sqrt(U[0] * U[0] + U[1] * U[1])


# --------------------------------------------------------------------------- NumPy form

@dataclass(frozen=True)
class PeriodicBox(Space):
    """Flat bi-periodic box ``[0, Lx) x [0, Ly)`` (sqrt(A0)) with an optional Lees–Edwards shift."""

    Lx: float
    Ly: float
    shear_offset: float = 0.0

    name = "periodic"
    kind = PERIODIC
    chi = 0
    n_params = 3

    @classmethod
    def for_cells(cls, n_cells: int, A0: float = 1.0) -> "PeriodicBox":
        """The square box of area ``n_cells * A0``."""
        side = float(np.sqrt(n_cells * A0))
        return cls(side, side)

    @property
    def params(self) -> tuple:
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
        from ..geometry import polygon_area

        return polygon_area(self.displacement(x[..., :1, :], x), np.array([0.0, 0.0, 1.0]))

    def order_coordinates(self, points: np.ndarray) -> np.ndarray:
        return points[:, :2]

    def check(self) -> None:
        for name in ("Lx", "Ly"):
            value = getattr(self, name)
            if not (np.isfinite(value) and value > 0):
                raise ValueError(f"the box's {name} must be finite and > 0, got {value!r}")
        if not np.isfinite(self.shear_offset):
            raise ValueError(f"the box's shear_offset must be finite, got {self.shear_offset!r}")

    def off_manifold(self, X: np.ndarray) -> np.ndarray:
        x, y = X[:, 0], X[:, 1]
        return ~((x >= 0) & (x < self.Lx) & (y >= 0) & (y < self.Ly) & (X[:, 2] == 0))

    def rescaled(self, X: np.ndarray, old: "PeriodicBox") -> np.ndarray:
        if old.shear_offset != 0.0:
            raise ValueError("a sheared periodic box cannot be rescaled to another box")
        return self.put_back(X * np.array([self.Lx / old.Lx, self.Ly / old.Ly, 1.0]))

    def field_data(self) -> dict[str, np.ndarray]:
        return {"box": np.array([self.Lx, self.Ly, self.shear_offset], dtype=float)}

    @classmethod
    def from_field_data(cls, field) -> "PeriodicBox":
        return cls(*map(float, field("box", 3)))


import sys as _sys  # noqa: E402  (the module is its own namespace of primitives)

register(PeriodicBox, _sys.modules[__name__])

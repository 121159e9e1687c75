"""The sheared box: the flat bi-periodic box under Lees–Edwards boundary conditions at strain ``gamma``.

The image of the box above (below) it is shifted along x by ``+gamma Ly`` (``-gamma Ly``), so a
tissue whose vertices are carried by the affine shear ``x -> x + d_gamma y`` and whose box strain
grows by ``d_gamma`` is the same network, sheared: bond vectors across the top and bottom edges
see the shift, all others are those of the plain box. The shift is only defined modulo ``Lx``
(an image shifted by a whole box length is the same image), so the box keeps the strain
``gamma`` (unbounded: the loading curve's abscissa) and hands the kernels the shift wound back
into ``[0, Lx)``: coordinates stay bounded however far the tissue is sheared, and winding the
strain back by ``Lx / Ly`` gives the same tissue (the same shift, to its last bit of rounding).

Its compiled primitives are the flat box's (``flat``: its ``params = (Lx, Ly, shear_offset)``
already carry the shift), so every kernel compiled for the flat box serves the sheared one and
nothing here is compiled but the shear stress.

The shear stress (``shear_stress``) is ``sigma_xy = (1/A) dW/dgamma`` at fixed positions relative
to the affine flow, ``A = Lx Ly``. Under the affine map every cell's vertices (measured from one
another by ``displacement``) move by one matrix of determinant 1, so every centroid-triangulated
area is unchanged and only the perimeters contribute:

    sigma_xy = (1/A) sum_bonds T_b l_x l_y / |l|,        T_b = Lambda (each bond in two cells),

the bond-tension part of the virial stress of a vertex model (the pressure part is isotropic
and has no xy component). See docs/model.md, "The sheared box".
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from .._jit import kernel
from . import flat
from ._base import disp, register
from .flat import PeriodicBox

SHEARED = 2


@kernel
def shear_stress(X, bonds, kind, params, Lam):
    """``sigma_xy`` (K A0^(3/2) / sqrt(A0)) of a tissue in a sheared (or plain) box: ``(Lambda /
    (Lx Ly)) sum_b l_x l_y / |l|`` over the bonds ``bonds`` (E, 2) of positions ``X`` (V, 3)."""
    s = 0.0
    for b in range(bonds.shape[0]):
        i = bonds[b, 0]
        j = bonds[b, 1]
        dx, dy, dz = disp(kind, params, X[i, 0], X[i, 1], X[i, 2], X[j, 0], X[j, 1], X[j, 2])
        # no test for a bond of zero length: the T1s keep every bond above l_T1 > 0, and a branch
        # here would keep the sum from being vectorised
        s += dx * dy / np.sqrt(dx * dx + dy * dy + dz * dz)
    return Lam * s / (params[0] * params[1])


def wound_offset(gamma: float, Lx: float, Ly: float) -> float:
    """The Lees–Edwards shift ``gamma Ly`` wound back into ``[0, Lx)`` (sqrt(A0)); NaN where the
    strain or the box is not finite (``ShearedBox.check`` says which)."""
    if not (math.isfinite(gamma * Ly) and math.isfinite(Lx) and Lx > 0):
        return math.nan
    s = gamma * Ly
    off = s - Lx * math.floor(s / Lx)
    return 0.0 if off >= Lx else off


@kernel(fastmath=False)
def offset_of(gamma, Lx, Ly):
    """``wound_offset`` in the time loop of the driven shear: the same formula in plain IEEE
    arithmetic (no fast-math contraction), so that both hand the kernels the same shift to the
    last bit."""
    s = gamma * Ly
    off = s - Lx * np.floor(s / Lx)
    if off >= Lx:
        off = 0.0
    return off


@dataclass(frozen=True)
class ShearedBox(PeriodicBox):
    """The box ``[0, Lx) x [0, Ly)`` (sqrt(A0)) at shear strain ``gamma`` (dimensionless, unbounded).

    ``shear_offset`` is derived: ``gamma Ly`` wound back into ``[0, Lx)`` (``wound_offset``).
    """

    shear_offset: float = field(init=False, default=0.0)
    gamma: float = 0.0

    name = "sheared"
    kind = SHEARED

    def __post_init__(self):
        object.__setattr__(self, "shear_offset", wound_offset(float(self.gamma), float(self.Lx), float(self.Ly)))

    @classmethod
    def for_cells(cls, n_cells: int, A0: float = 1.0) -> "ShearedBox":
        """The square box of area ``n_cells * A0``, unstrained."""
        side = float(np.sqrt(n_cells * A0))
        return cls(side, side)

    @property
    def area(self) -> float:
        """``Lx Ly`` (A0)."""
        return float(self.Lx) * float(self.Ly)

    @property
    def strain_period(self) -> float:
        """The strain ``Lx / Ly`` after which the shift has come round to the same image."""
        return float(self.Lx) / float(self.Ly)

    def at_strain(self, gamma: float) -> "ShearedBox":
        """This box at strain ``gamma``."""
        return ShearedBox(self.Lx, self.Ly, float(gamma))

    def affine(self, X: np.ndarray, d_gamma: float) -> tuple[np.ndarray, "ShearedBox"]:
        """Positions ``X`` (V, 3) carried by the affine shear ``x += d_gamma y`` (y from the box's
        lower edge) and put back into the box at strain ``gamma + d_gamma``; and that box."""
        box = self.at_strain(self.gamma + d_gamma)
        Y = np.array(X, float, copy=True)
        Y[:, 0] += d_gamma * Y[:, 1]
        return box.put_back(Y), box

    def check(self) -> None:
        if not np.isfinite(self.gamma):
            raise ValueError(f"the box's gamma must be finite, got {self.gamma!r}")
        super().check()

    def rescaled(self, X: np.ndarray, old: PeriodicBox) -> np.ndarray:
        if self.shear_offset != 0.0:
            raise ValueError("a tissue can be rescaled into a sheared box only at a whole strain period")
        return super().rescaled(X, old)

    def field_data(self) -> dict[str, np.ndarray]:
        return {"box": np.array([self.Lx, self.Ly, self.shear_offset], dtype=float),
                "gamma": np.array([self.gamma], dtype=float)}

    @classmethod
    def from_field_data(cls, field) -> "ShearedBox":
        Lx, Ly, _ = map(float, field("box", 3))
        return cls(Lx, Ly, float(field("gamma", 1)[0]))

    def stress(self, X: np.ndarray, bonds: np.ndarray, Lambda: float) -> float:
        """``sigma_xy`` of positions ``X`` (V, 3) with bonds ``bonds`` (E, 2) and line tension
        ``Lambda``: the compiled ``shear_stress``."""
        return float(shear_stress(np.ascontiguousarray(X, dtype=float), np.ascontiguousarray(bonds),
                                  self.kind, self.params, float(Lambda)))


# The flat box's primitives serve it: the shift is already in their params.
register(ShearedBox, flat)

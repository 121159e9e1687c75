"""Cell quantities that a tissue picture can be coloured by.

Each quantity is one value per cell, shape (N,), with a label for the colour bar and a *kind*
that picks the colour map and normalisation:

* ``"discrete"``: integers (number of sides), discrete colour map with one colour per integer;
* ``"signed"``: may take both signs (traction ``f_alpha``), diverging map centred on 0;
* ``"positive"``: non-negative (area, local speed), sequential map.

Local speed
-----------
Vertex velocities are not stored in a run, so the *local speed* of a cell at snapshot ``i`` is
the distance its centre ``Xc`` moved since snapshot ``i - 1`` divided by the time between the
two snapshots, ``|Xc(t_i) - Xc(t_{i-1})| / (t_i - t_{i-1})`` (straight chord on the sphere,
minimum image on the periodic box), in velocity units ``K A0^(3/2)/zeta``. It is an average
over the interval, not the instantaneous speed, and a T1 in the interval moves the centre by
the jump of the vertices it rewires. It is NaN at the first snapshot (drawn grey).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

__all__ = ["Quantity", "QUANTITIES", "cell_quantity", "local_speed", "resolve_name"]


@dataclass(frozen=True)
class Quantity:
    name: str
    label: str
    kind: str  # "discrete", "signed" or "positive"
    cmap: str


QUANTITIES = {
    "sides": Quantity("sides", "number of sides $M_\\alpha$", "discrete", "RdBu_r"),
    "area": Quantity("area", "cell area $A_\\alpha$", "positive", "viridis"),
    "perimeter": Quantity("perimeter", "cell perimeter $L_\\alpha$", "positive", "viridis"),
    "traction": Quantity("traction", "traction $f_\\alpha$", "signed", "PuOr_r"),
    "speed": Quantity("speed", "local speed $|\\Delta X_c|/\\Delta t$", "positive", "YlOrRd"),
}

_ALIASES = {
    "sides": "sides", "m": "sides", "n_sides": "sides", "cell_sides": "sides",
    "area": "area", "a": "area", "areas": "area",
    "perimeter": "perimeter", "l": "perimeter",
    "traction": "traction", "f": "traction", "f_alpha": "traction",
    "speed": "speed", "local_speed": "speed", "v": "speed",
}


def resolve_name(name: str) -> str:
    """Canonical quantity name for ``name`` (aliases: ``f_alpha`` for traction, ...)."""
    key = str(name).strip().lower()
    if key not in _ALIASES:
        raise ValueError(f"unknown cell quantity {name!r}; choose from {sorted(QUANTITIES)}")
    return _ALIASES[key]


def local_speed(tissue, previous, dt: float | None) -> np.ndarray:
    """Local speed (N,) of each cell between ``previous`` and ``tissue`` (module docstring).

    NaN everywhere when ``previous`` is None or ``dt`` is not positive.
    """
    if previous is None or dt is None or not dt > 0:
        return np.full(tissue.n_cells, np.nan)
    d = tissue.geometry.displacement(previous.centres(), tissue.centres())
    return np.linalg.norm(d, axis=1) / float(dt)


def cell_quantity(tissue, name: str, *, previous=None, dt: float | None = None):
    """Values (N,) float64 of the quantity ``name`` and its ``Quantity`` description.

    ``previous`` and ``dt`` (the snapshot before and the time between them) are needed only for
    ``"speed"``.
    """
    q = QUANTITIES[resolve_name(name)]
    if q.name == "sides":
        values = np.asarray(tissue.cell_sides, dtype=float)
    elif q.name == "area":
        values = tissue.areas()
    elif q.name == "perimeter":
        values = tissue.perimeters()
    elif q.name == "traction":
        values = np.asarray(tissue.traction, dtype=float)
    else:
        values = local_speed(tissue, previous, dt)
    return values, q

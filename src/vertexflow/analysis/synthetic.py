"""Synthetic data with known answers, for tests and documentation examples.

These generators are part of the public analysis API so that every fit can be tried on data
whose exponent is known before it is trusted on simulation output.
"""

from __future__ import annotations

import math

import numpy as np

from ._base import as_rng

__all__ = ["sample_power_law", "sawtooth", "herschel_bulkley"]


def sample_power_law(tau: float, n: int, xmin: float = 1.0, xmax: float | None = None,
                     cutoff: float | None = None, rng=None) -> np.ndarray:
    """Samples of ``p(x) ∝ x^-tau exp(-x/cutoff)`` on ``[xmin, xmax]``.

    ``xmax=None`` means unbounded (needs ``tau > 1`` unless a cutoff is given, in which case
    the support is truncated at ``xmin + 60 cutoff``); ``cutoff=None`` means a pure power law.
    Returns an array of shape (n,), float64. The cutoff is imposed by rejection from the
    pure (bounded) power law with acceptance ``exp(-(x - xmin)/cutoff)``.
    """
    rng = as_rng(rng)
    if xmax is None and (tau <= 1.0):
        if cutoff is None:
            raise ValueError("an unbounded power law needs tau > 1")
        xmax = xmin + 60.0 * cutoff
    b = 1.0 - tau

    def draw(m: int) -> np.ndarray:
        u = rng.random(m)
        if xmax is None:
            return xmin * (1.0 - u) ** (1.0 / b)
        r = xmax / xmin
        if abs(b) < 1e-12:
            return xmin * r**u
        return xmin * (1.0 + u * math.expm1(b * math.log(r))) ** (1.0 / b)

    if cutoff is None:
        return draw(n)
    out: list[np.ndarray] = []
    have = 0
    while have < n:
        m = max(1024, 2 * (n - have))
        x = draw(m)
        keep = x[rng.random(m) < np.exp(-(x - xmin) / cutoff)]
        out.append(keep)
        have += len(keep)
    return np.concatenate(out)[:n]


def sawtooth(breakpoints, values, dt_raw: float) -> tuple[np.ndarray, np.ndarray]:
    """Piecewise-linear signal through ``(breakpoints, values)`` sampled every ``dt_raw``.

    Returns ``(time, F)``, each shape (n,), float64; ``time`` runs from ``breakpoints[0]`` to
    ``breakpoints[-1]`` inclusive, computed as integer multiples of ``dt_raw``.
    """
    tb = np.asarray(breakpoints, float)
    fb = np.asarray(values, float)
    n = int(round((tb[-1] - tb[0]) / dt_raw)) + 1
    t = tb[0] + dt_raw * np.arange(n)
    return t, np.interp(t, tb, fb)


def herschel_bulkley(v, F_c, A: float, beta: float) -> np.ndarray:
    """Mean traction ``F = F_c + (v/A)^(1/beta)`` solving ``v = A (F - F_c)^beta``.

    ``v`` and ``F_c`` broadcast; returns float64 array.
    """
    v = np.asarray(v, float)
    return np.asarray(F_c, float) + (v / A) ** (1.0 / beta)

"""Pseudo-gap of the bond-length distribution: ``C(l) ~ l^(1+theta)`` at small ``l``."""

from __future__ import annotations

import math
from typing import Sequence

import numpy as np
import pandas as pd

from ._base import AnalysisBase, Results, as_rng, axis_label, get_axis, quote

__all__ = ["BondHistogram", "PseudoGap", "PseudoGapWindows", "binned_theta_mle", "EDGES"]


#: The bond-length grid every C(l) is measured on: ``PER_DECADE`` log-spaced bins per decade
#: from ``L_LO`` to ``L_HI`` (units of sqrt(A0)), with one bin below and one above. Lengths are
#: counted per sample on this grid (``BondHistogram``), so that a run's digest holds a few
#: hundred counts per sample instead of every bond, and the estimators see the same numbers
#: from a digest as from the run: C(l) at the grid's edges is exact, and windows are whole bins
#: (a relative resolution of 10^(1/40) - 1 = 5.9 % in l).
L_LO, L_HI, PER_DECADE = 1e-4, 10.0, 40
N_EDGES = int(round(math.log10(L_HI / L_LO) * PER_DECADE)) + 1
EDGES = L_LO * 10.0 ** (np.arange(N_EDGES) / PER_DECADE)
#: Columns of a histogram row: below the first edge, the N_EDGES - 1 bins, above the last edge.
N_COLS = N_EDGES + 1


def edge_index(l: float, how: str = "nearest") -> int:
    """Index of the grid edge nearest ``l`` in ratio (``how = "up"``: the first at or above)."""
    x = math.log10(float(l) / L_LO) * PER_DECADE
    k = math.ceil(x - 1e-6) if how == "up" else int(round(x))
    return int(min(max(k, 0), N_EDGES - 1))


class BondHistogram:
    """Bond lengths counted on the grid ``EDGES``, one row per sample (snapshot).

    ``counts`` (n_samples, N_COLS) integers: column 0 counts lengths below ``EDGES[0]``,
    column k (1 <= k < N_EDGES) those in ``[EDGES[k-1], EDGES[k])``, the last those at or above
    ``EDGES[-1]``. ``C`` at edge i is then the cumulative count of columns 0..i over the total.
    """

    def __init__(self, counts: np.ndarray):
        counts = np.asarray(counts)
        if counts.ndim != 2 or counts.shape[1] != N_COLS:
            raise ValueError(f"bond histogram counts must have shape (n_samples, {N_COLS})")
        self.counts = counts.astype(np.int64)

    @classmethod
    def from_lengths(cls, lengths) -> "BondHistogram":
        """From a 2D array (sample, bond), a list of 1D arrays (one per sample, ragged allowed)
        or a 1D array (each length its own sample). Non-finite lengths are dropped."""
        if isinstance(lengths, BondHistogram):
            return lengths
        if isinstance(lengths, (list, tuple)) and len(lengths) and np.ndim(lengths[0]) == 1:
            rows = [np.asarray(a, float).ravel() for a in lengths]
            v = np.concatenate(rows) if rows else np.zeros(0)
            rid = np.concatenate([np.full(len(a), i) for i, a in enumerate(rows)]) if rows else np.zeros(0, int)
            n = len(rows)
        else:
            a = np.asarray(lengths, float)
            if a.ndim == 1:
                v, rid, n = a, np.arange(a.size), a.size
            elif a.ndim == 2:
                v, rid, n = a.ravel(), np.repeat(np.arange(a.shape[0]), a.shape[1]), a.shape[0]
            else:
                raise ValueError("lengths must be 1D, 2D (sample, bond) or a list of 1D arrays")
        ok = np.isfinite(v)
        col = np.searchsorted(EDGES, v[ok], side="right")
        counts = np.bincount(rid[ok].astype(np.int64) * N_COLS + col, minlength=n * N_COLS).reshape(n, N_COLS)
        return cls(counts)

    @classmethod
    def concat(cls, hists: Sequence["BondHistogram"]) -> "BondHistogram":
        return cls(np.concatenate([h.counts for h in hists]) if hists else np.zeros((0, N_COLS), np.int64))

    @property
    def n_samples(self) -> int:
        return int(self.counts.shape[0])

    @property
    def totals(self) -> np.ndarray:
        """Lengths per sample, shape (n_samples,)."""
        return self.counts.sum(axis=1)

    @property
    def cumulative(self) -> np.ndarray:
        """Per sample, the count below each edge: shape (n_samples, N_EDGES)."""
        return np.cumsum(self.counts, axis=1)[:, :N_EDGES]

    def C(self) -> np.ndarray:
        """Pooled fraction of lengths below each edge, shape (N_EDGES,)."""
        tot = self.counts.sum()
        return self.cumulative.sum(axis=0) / max(int(tot), 1)

    def weights(self, n_boot: int, rng, max_cells: int = 10_000_000):
        """Yield bootstrap row weights in chunks, each of shape (c, n_samples), c total n_boot."""
        n = self.n_samples
        c = max(1, min(n_boot, max_cells // max(n, 1)))
        done = 0
        while done < n_boot:
            m = min(c, n_boot - done)
            yield rng.multinomial(n, np.full(n, 1.0 / n), size=m).astype(float)
            done += m


def _slopes(lx: np.ndarray, lyy: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Row-wise straight-line fits of lyy (m, k) against lx (k,): slope, intercept, msr."""
    xm = lx.mean()
    dx = lx - xm
    sxx = float(dx @ dx)
    ym = lyy.mean(axis=1)
    slope = (lyy - ym[:, None]) @ dx / sxx
    inter = ym - slope * xm
    res = lyy - (inter[:, None] + slope[:, None] * lx[None, :])
    return slope, inter, np.mean(res**2, axis=1)


def _geometric_mean_index(b: float, K: int, h: float) -> float:
    """Mean bin index k = 0..K-1 of ``P_k ∝ exp(b h k)``: the binned power law ``l^(b-1)``."""
    x = b * h
    if abs(x) < 1e-9:
        return (K - 1) / 2.0
    k = np.arange(K)
    w = np.exp(x * (k - (K - 1 if x > 0 else 0)))  # scaled against overflow
    return float((k * w).sum() / w.sum())


def binned_theta_mle(mean_index: float, K: int) -> float:
    """Maximum-likelihood ``theta`` of ``P(l) ∝ l^theta`` from lengths counted in ``K`` whole
    bins of the grid: the binned likelihood is a truncated geometric law in the bin index, whose
    mean index ``mean_index`` fixes it. NaN when the mean is at an end."""
    from scipy import optimize

    h = math.log(10.0) / PER_DECADE
    if not (0.0 < mean_index < K - 1) or K < 2:
        return math.nan
    f = lambda b: _geometric_mean_index(b, K, h) - mean_index  # noqa: E731
    lo, hi = -1.0, 1.0
    while f(lo) > 0 and lo > -1e4:
        lo *= 2.0
    while f(hi) < 0 and hi < 1e4:
        hi *= 2.0
    if f(lo) > 0 or f(hi) < 0:
        return math.nan
    return float(optimize.brentq(f, lo, hi, xtol=1e-12, rtol=1e-12) - 1.0)


class PseudoGap(AnalysisBase):
    """Fit the cumulative bond-length distribution ``C(l) = A l^(1+theta)`` in ``[lmin, lmax]``.

    Parameters
    ----------
    lengths : BondHistogram, or array (n_samples, n_bonds), list of 1D arrays, or 1D array
        Bond lengths (units of ``sqrt(A0)``) recorded just after avalanches, each row one sample
        (snapshot), counted on the grid ``EDGES`` (a 1D array counts each length as its own
        sample).
    lmin, lmax : float
        Fitting window, clear of the T1 pile-up (``auto_window`` chooses one from ``C(l)``);
        moved to the nearest grid edges (``results.lmin``, ``results.lmax``).
    n_boot : int
        Bootstrap replicates over samples (rows resampled with replacement).

    Estimator: ``C(l)`` is the fraction of all bonds (pooled over samples) shorter than ``l``,
    at every grid edge in the window (``PER_DECADE`` per decade, so every part of the window
    weighs the same); ``log10 C`` is fitted by least squares against ``log10 l``, and
    ``theta = slope - 1``. ``residual`` is the mean squared residual of ``log10 C`` about the
    line. A second estimate, ``theta_mle``, is the maximum-likelihood exponent of
    ``P(l) ∝ l^theta`` from the counts of the window's bins (``binned_theta_mle``), with its
    bootstrap error.

    Results
    -------
    theta, theta_err (bootstrap standard deviation), residual, amplitude ``A``, theta_mle,
    theta_mle_err, n_in_window, n_samples, lmin, lmax, curve (DataFrame l, C).
    """

    def __init__(self, lengths, lmin: float, lmax: float, *, n_boot: int = 200, seed: int | None = 0):
        super().__init__()
        if not (0 < lmin < lmax):
            raise ValueError("need 0 < lmin < lmax")
        self.hist = BondHistogram.from_lengths(lengths)
        self.i0, self.i1 = edge_index(lmin), edge_index(lmax)
        if self.i1 - self.i0 < 2:
            raise ValueError(f"the window [{lmin:.4g}, {lmax:.4g}] spans fewer than two bins of the grid")
        self.lmin, self.lmax = float(EDGES[self.i0]), float(EDGES[self.i1])
        self.n_boot = int(n_boot)
        self.seed = seed

    def run(self) -> "PseudoGap":
        r = self.results
        h, i0, i1 = self.hist, self.i0, self.i1
        pts = EDGES[i0:i1 + 1]
        cum = h.cumulative[:, i0:i1 + 1].astype(float)
        tot = h.totals.astype(float)
        C = cum.sum(axis=0) / max(tot.sum(), 1.0)
        ok = C > 0
        if ok.sum() < 3:
            raise ValueError("fewer than three points with C(l) > 0 in the window")
        lx = np.log10(pts[ok])
        s, a, msr = _slopes(lx, np.log10(C[ok])[None, :])
        r.theta = float(s[0] - 1.0)
        r.amplitude = float(10 ** a[0])
        r.residual = float(msr[0])
        r.lmin, r.lmax = self.lmin, self.lmax
        r.n_samples = h.n_samples
        # the window's bins are columns i0 + 1 .. i1; k their index from the bottom
        win = h.counts[:, i0 + 1:i1 + 1].astype(float)
        K = i1 - i0
        n_in = win.sum(axis=1)
        sum_k = win @ np.arange(K, dtype=float)
        r.n_in_window = int(n_in.sum())
        r.curve = pd.DataFrame({"l": pts, "C": C})
        r.theta_mle = binned_theta_mle(sum_k.sum() / n_in.sum(), K) if n_in.sum() > 1 else math.nan
        rng = as_rng(self.seed)
        if self.n_boot > 1:
            Cb_parts, mb_parts = [], []
            for W in h.weights(self.n_boot, rng):
                Cb_parts.append(((W @ cum) / (W @ tot)[:, None])[:, ok])
                mb_parts.append((W @ sum_k) / np.maximum(W @ n_in, 1))
            Cb, mb = np.concatenate(Cb_parts), np.concatenate(mb_parts)
            good = np.all(Cb > 0, axis=1)
            sb, _, _ = _slopes(lx, np.log10(Cb[good]))
            r.theta_boot = sb - 1.0
            r.theta_err = float(np.std(r.theta_boot, ddof=1))
            tb = np.array([binned_theta_mle(m, K) for m in mb])
            tb = tb[np.isfinite(tb)]
            r.theta_mle_err = float(np.std(tb, ddof=1)) if len(tb) > 1 else math.nan
        else:
            r.theta_boot = np.array([])
            r.theta_err = math.nan
            r.theta_mle_err = math.nan
        self._done = True
        return self

    def plot(self, ax=None):
        """Cumulative distribution ``C(l)`` (log-log, at the grid's edges) with the window and
        the fitted law."""
        self._require_run()
        ax = get_axis(ax)
        r = self.results
        C = self.hist.C()
        ok = C > 0
        ax.loglog(EDGES[ok], C[ok], "-", color="0.4", lw=1, label="C(l)")
        l = np.geomspace(r.lmin, r.lmax, 50)
        ax.loglog(l, r.amplitude * l ** (1 + r.theta), "r-", gid="quote:theta",
                  label=quote("theta", r.theta, r.theta_err))
        ax.axvspan(r.lmin, r.lmax, color="tab:red", alpha=0.08, lw=0)
        ax.set_xlabel(axis_label("bond length l", "length"))
        ax.set_ylabel("C(l), fraction of bonds shorter than l")
        ax.legend(fontsize="small")
        return ax

    @staticmethod
    def auto_window(lengths, floor: float, *, decades: float = 1.0, per_decade: int = 20) -> tuple[float, float, str]:
        """A fitting window chosen from ``C(l)`` itself: ``(lmin, lmax, note)``.

        Among the windows ``[lmin, lmin 10^decades]`` inside ``[floor, median length]`` (both
        moved onto the grid: the floor up, the median down), the one over which the local slope
        ``d ln C / d ln l`` (that is ``1 + theta`` where the power law holds) varies least: the
        straightest stretch of ``C`` on log-log axes, on a grid of ``per_decade`` points per
        decade (a divisor of ``PER_DECADE``). ``floor`` keeps the window clear of the pile-up
        that T1 flips leave just above ``t1_ratio l_T1`` (the analysis passes
        ``2 t1_ratio l_T1``). If less than ``decades`` fits above the floor, the widest window
        there is is returned and the note says so. Raises ``ValueError`` if not even half a
        decade fits.
        """
        h = BondHistogram.from_lengths(lengths)
        C = h.C()
        if h.counts.sum() < 100:
            raise ValueError("fewer than 100 bond lengths for the pseudo-gap window")
        below = np.flatnonzero(C <= 0.5)
        i_top = int(below[-1]) if len(below) else 0
        top = float(EDGES[i_top])
        if not floor > 0 or top / floor < 10 ** 0.5:
            raise ValueError(f"less than half a decade between the T1 floor {floor:.3g} and the median bond "
                             f"length {top:.3g}: no pseudo-gap window clear of the T1 pile-up")
        stride = max(1, PER_DECADE // per_decade)
        i_f = edge_index(floor, "up")
        idx = np.arange(i_f, i_top + 1, stride)
        if len(idx) < 2:
            raise ValueError(f"less than half a decade between the T1 floor {floor:.3g} and the median bond "
                             f"length {top:.3g}: no pseudo-gap window clear of the T1 pile-up")
        g = EDGES[idx]
        span = min(decades, math.log10(g[-1] / g[0]))
        with np.errstate(divide="ignore"):
            lnC = np.log(C[idx])
        slope = np.gradient(lnC, np.log(g))
        width = int(math.floor(span * per_decade + 1e-9))
        span = width / per_decade
        best, best_sd = None, math.inf
        for i in range(0, len(idx) - width):
            seg = slope[i:i + width + 1]
            if not np.all(np.isfinite(seg)):
                continue
            sd = float(np.std(seg))
            if sd < best_sd:
                best, best_sd = i, sd
        if best is None:
            raise ValueError("no window with bond lengths in every bin above the T1 floor")
        lmin, lmax = float(g[best]), float(g[best + width])
        note = f"straightest {span:.2g} decade(s) of C(l) above {floor:.3g} (slope spread {best_sd:.2g})"
        if span < decades:
            note += f"; less than {decades:g} decade(s) fits below the median bond length {top:.3g}"
        return lmin, lmax, note

    @classmethod
    def window_grid(cls, lengths, lmins: Sequence[float], lmaxs: Sequence[float], *,
                    n_boot: int = 100, seed: int | None = 0, decade: float = 10.0) -> "PseudoGapWindows":
        """``theta`` and the mean squared residual over a grid of fitting windows.

        Evaluates every ``(lmin, lmax)`` pair with ``lmin < lmax`` (the heat map), the
        fixed-lower / growing-upper sequence (``lmin = lmins[0]``, every ``lmax``) and a
        sliding window ``[lmin, decade * lmin]`` for every ``lmin`` (one decade by default),
        every limit moved to its nearest grid edge. Errors by the same bootstrap over samples as
        :class:`PseudoGap` (``n_boot = 0``: none). Returns a :class:`PseudoGapWindows`.
        """
        h = BondHistogram.from_lengths(lengths)
        lmins = np.asarray([EDGES[edge_index(x)] for x in lmins], float)
        lmaxs = np.asarray([EDGES[edge_index(x)] for x in lmaxs], float)
        windows = [("grid", a, b) for a in lmins for b in lmaxs if a < b]
        windows += [("fixed_lower", lmins[0], b) for b in lmaxs if b > lmins[0]]
        windows += [("sliding", a, EDGES[edge_index(decade * a)]) for a in lmins]
        cum = h.cumulative.astype(float)
        tot = h.totals.astype(float)
        C = cum.sum(axis=0) / max(tot.sum(), 1.0)
        rng = as_rng(seed)
        Cb = None
        if n_boot > 1:
            Cb = np.concatenate([(W @ cum) / (W @ tot)[:, None] for W in h.weights(n_boot, rng)])
        rows = []
        for kind, a, b in windows:
            i0, i1 = edge_index(a), edge_index(b)
            sl = slice(i0, i1 + 1)
            c = C[sl]
            ok = c > 0
            row = dict(kind=kind, lmin=a, lmax=b, theta=math.nan, theta_err=math.nan,
                       msr=math.nan, n_points=int(ok.sum()))
            if ok.sum() >= 3:
                lx = np.log10(EDGES[sl][ok])
                s, _, msr = _slopes(lx, np.log10(c[ok])[None, :])
                row.update(theta=float(s[0] - 1), msr=float(msr[0]))
                if Cb is not None:
                    cb = Cb[:, sl][:, ok]
                    g = np.all(cb > 0, axis=1)
                    if g.sum() > 1:
                        sb, _, _ = _slopes(lx, np.log10(cb[g]))
                        row["theta_err"] = float(np.std(sb, ddof=1))
            rows.append(row)
        return PseudoGapWindows(pd.DataFrame(rows), lmins, lmaxs)


class PseudoGapWindows:
    """Result of :meth:`PseudoGap.window_grid`.

    Attributes: ``table`` (DataFrame kind, lmin, lmax, theta, theta_err, msr, n_points; kind is
    "grid", "fixed_lower" or "sliding"), ``grid``, ``fixed_lower``, ``sliding`` (its three
    parts), ``theta`` and ``msr`` (arrays (len(lmins), len(lmaxs)), NaN where lmin >= lmax),
    ``results`` (a Results with the same entries, for uniformity).
    """

    def __init__(self, table: pd.DataFrame, lmins: np.ndarray, lmaxs: np.ndarray):
        self.table = table
        self.lmins, self.lmaxs = lmins, lmaxs
        self.grid = table[table.kind == "grid"].reset_index(drop=True)
        self.fixed_lower = table[table.kind == "fixed_lower"].reset_index(drop=True)
        self.sliding = table[table.kind == "sliding"].reset_index(drop=True)
        th = np.full((len(lmins), len(lmaxs)), np.nan)
        ms = np.full_like(th, np.nan)
        for row in self.grid.itertuples():
            i = int(np.argmin(np.abs(lmins - row.lmin)))
            j = int(np.argmin(np.abs(lmaxs - row.lmax)))
            th[i, j], ms[i, j] = row.theta, row.msr
        self.theta, self.msr = th, ms
        self.results = Results(table=table, theta=th, msr=ms, lmins=lmins, lmaxs=lmaxs)

    def plot(self, ax=None, quantity: str = "theta"):
        """Heat map of ``theta`` (or ``"msr"``, on a log colour scale) over (lmin, lmax)."""
        from matplotlib.colors import LogNorm

        ax = get_axis(ax)
        z = self.theta if quantity == "theta" else self.msr
        norm = LogNorm() if quantity == "msr" and np.nanmin(z) > 0 else None

        def edges(c):
            lc = np.log(c)
            mid = 0.5 * (lc[1:] + lc[:-1])
            first = lc[0] - (mid[0] - lc[0]) if len(c) > 1 else lc[0] - 0.5
            last = lc[-1] + (lc[-1] - mid[-1]) if len(c) > 1 else lc[0] + 0.5
            return np.exp(np.concatenate([[first], mid, [last]]))

        m = ax.pcolormesh(edges(self.lmaxs), edges(self.lmins), np.ma.masked_invalid(z),
                          norm=norm, shading="flat", cmap="viridis")
        ax.set_xscale("log")
        ax.set_yscale("log")
        ax.set_xlabel(axis_label(r"window's upper end $l_{max}$", "length"))
        ax.set_ylabel(axis_label(r"window's lower end $l_{min}$", "length"))
        ax.figure.colorbar(m, ax=ax, label=r"$\theta$" if quantity == "theta" else "mean sq. residual")
        return ax

    def plot_windows(self, ax=None):
        """``theta`` against the upper limit (fixed lower) and the window centre (sliding)."""
        ax = get_axis(ax)
        f, s = self.fixed_lower, self.sliding
        ax.errorbar(f.lmax, f.theta, yerr=f.theta_err, fmt="o-", ms=3,
                    label=rf"fixed $l_{{min}}={self.lmins[0]:.3g}$, vs $l_{{max}}$")
        ax.errorbar(np.sqrt(s.lmin * s.lmax), s.theta, yerr=s.theta_err, fmt="s-", ms=3,
                    label="sliding decade, vs centre")
        ax.set_xscale("log")
        ax.set_xlabel(axis_label("bond length l", "length"))
        ax.set_ylabel(axis_label(r"$\theta$", "dimensionless"))
        ax.legend(fontsize="small")
        return ax

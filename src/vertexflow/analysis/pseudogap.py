"""Pseudo-gap of the bond-length distribution: ``C(l) ~ l^(1+theta)`` at small ``l``."""

from __future__ import annotations

import math
from typing import Sequence

import numpy as np
import pandas as pd

from ._base import AnalysisBase, Results, as_rng, get_axis
from .powerlaw_fit import bounded_power_law_mle

__all__ = ["PseudoGap", "PseudoGapWindows"]


def _as_rows(lengths) -> tuple[np.ndarray, np.ndarray, int]:
    """Flatten lengths to (values, row_id, n_rows).

    ``lengths`` is a 2D array (sample, bond), a list of 1D arrays (one per sample, ragged
    allowed), or a 1D array (each length its own sample). Non-finite values are dropped.
    """
    if isinstance(lengths, (list, tuple)) and len(lengths) and np.ndim(lengths[0]) == 1:
        vals = [np.asarray(a, float).ravel() for a in lengths]
        rid = [np.full(len(a), i) for i, a in enumerate(vals)]
        v, rid, n = np.concatenate(vals), np.concatenate(rid), len(vals)
    else:
        a = np.asarray(lengths, float)
        if a.ndim == 1:
            v, rid, n = a, np.arange(a.size), a.size
        elif a.ndim == 2:
            v = a.ravel()
            rid = np.repeat(np.arange(a.shape[0]), a.shape[1])
            n = a.shape[0]
        else:
            raise ValueError("lengths must be 1D, 2D (sample, bond) or a list of 1D arrays")
    ok = np.isfinite(v)
    return v[ok], rid[ok], n


class _Cumulative:
    """Pooled cumulative counts of lengths, with bootstrap over rows (samples).

    ``v`` shape (n,) lengths, ``rid`` shape (n,) row ids in ``[0, n_rows)``.
    """

    _MAX_MATRIX = 5_000_000

    def __init__(self, v: np.ndarray, rid: np.ndarray, n_rows: int):
        order = np.argsort(v, kind="stable")
        self.vs = v[order]
        self.rs = rid[order]
        self.n_rows = n_rows

    def C(self, points: np.ndarray) -> np.ndarray:
        """Fraction of lengths <= each point, shape like points."""
        return np.searchsorted(self.vs, points, side="right") / max(len(self.vs), 1)

    def weights(self, n_boot: int, rng, max_cells: int = 10_000_000):
        """Yield bootstrap row weights in chunks, each of shape (c, n_rows), c total n_boot."""
        n = self.n_rows
        c = max(1, min(n_boot, max_cells // max(n, 1)))
        done = 0
        while done < n_boot:
            m = min(c, n_boot - done)
            yield rng.multinomial(n, np.full(n, 1.0 / n), size=m).astype(float)
            done += m

    def C_boot_all(self, points: np.ndarray, n_boot: int, rng) -> np.ndarray:
        """Bootstrap C at ``points``, shape (n_boot, k)."""
        return np.concatenate([self.C_boot(points, W) for W in self.weights(n_boot, rng)])

    def C_boot(self, points: np.ndarray, W: np.ndarray) -> np.ndarray:
        """Bootstrap C at ``points`` (k,) for row weights ``W`` (n_boot, n_rows): (n_boot, k)."""
        idx = np.searchsorted(self.vs, points, side="right")
        k = len(points)
        if self.n_rows * (k + 1) <= self._MAX_MATRIX:
            # per-row counts below each point: bin every length by the first point >= it
            order = np.argsort(points)
            p = points[order]
            b = np.searchsorted(p, self.vs, side="left")
            nb = k + 1
            h = np.bincount(self.rs * nb + b, minlength=self.n_rows * nb).reshape(self.n_rows, nb)
            cum = np.cumsum(h, axis=1)[:, :-1].astype(float)
            cnt = np.empty_like(cum)
            cnt[:, order] = cum
            tot = h.sum(axis=1).astype(float)
            return (W @ cnt) / (W @ tot)[:, None]
        out = np.empty((W.shape[0], k))
        for j, w in enumerate(W):
            cw = np.concatenate([[0.0], np.cumsum(w[self.rs])])
            out[j] = cw[idx] / cw[-1]
        return out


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


class PseudoGap(AnalysisBase):
    """Fit the cumulative bond-length distribution ``C(l) = A l^(1+theta)`` in ``[lmin, lmax]``.

    Parameters
    ----------
    lengths : array (n_samples, n_bonds), list of 1D arrays, or 1D array
        Bond lengths (units of ``sqrt(A0)``) recorded just after avalanches; each row is one
        sample (snapshot). A 1D array counts each length as its own sample.
    lmin, lmax : float
        Fitting window, clear of the T1 pile-up (``auto_window`` chooses one from ``C(l)``).
    n_points : int
        ``C(l)`` is evaluated at ``n_points`` log-spaced lengths in the window.
    n_boot : int
        Bootstrap replicates over samples (rows resampled with replacement).

    Estimator: ``C(l)`` is the fraction of all bonds (pooled over samples) with length
    ``<= l``; ``log10 C`` is fitted by least squares against ``log10 l`` at the ``n_points``
    log-spaced lengths (so every part of the window weighs the same); ``theta = slope - 1``.
    ``residual`` is the mean squared residual of ``log10 C`` about the line. A second estimate,
    ``theta_mle``, is the maximum-likelihood exponent of ``P(l) ∝ l^theta`` for the lengths in
    the window (bounded power law, see :mod:`.powerlaw_fit`), with its bootstrap error.

    Results
    -------
    theta, theta_err (bootstrap standard deviation), residual, amplitude ``A``, theta_mle,
    theta_mle_err, n_in_window, n_samples, lmin, lmax, curve (DataFrame l, C).
    """

    def __init__(self, lengths, lmin: float, lmax: float, *, n_points: int = 20,
                 n_boot: int = 200, seed: int | None = 0):
        super().__init__()
        if not (0 < lmin < lmax):
            raise ValueError("need 0 < lmin < lmax")
        self.v, self.rid, self.n_rows = _as_rows(lengths)
        self.lmin, self.lmax = float(lmin), float(lmax)
        self.n_points = int(n_points)
        self.n_boot = int(n_boot)
        self.seed = seed

    def run(self) -> "PseudoGap":
        r = self.results
        pts = np.geomspace(self.lmin, self.lmax, self.n_points)
        cum = _Cumulative(self.v, self.rid, self.n_rows)
        C = cum.C(pts)
        ok = C > 0
        if ok.sum() < 3:
            raise ValueError("fewer than three points with C(l) > 0 in the window")
        lx = np.log10(pts[ok])
        s, a, msr = _slopes(lx, np.log10(C[ok])[None, :])
        r.theta = float(s[0] - 1.0)
        r.amplitude = float(10 ** a[0])
        r.residual = float(msr[0])
        r.lmin, r.lmax = self.lmin, self.lmax
        r.n_samples = int(self.n_rows)
        inwin = (self.v >= self.lmin) & (self.v <= self.lmax)
        r.n_in_window = int(inwin.sum())
        r.curve = pd.DataFrame({"l": pts, "C": C})
        vin = self.v[inwin]
        r.theta_mle = (float(-bounded_power_law_mle(vin, self.lmin, self.lmax))
                       if len(vin) > 1 else math.nan)
        rng = as_rng(self.seed)
        if self.n_boot > 1:
            rin = self.rid[inwin]
            sum_ln = np.bincount(rin, weights=np.log(vin / self.lmin), minlength=self.n_rows)
            n_in = np.bincount(rin, minlength=self.n_rows).astype(float)
            Cb_parts, mb_parts = [], []
            for W in cum.weights(self.n_boot, rng):
                Cb_parts.append(cum.C_boot(pts, W)[:, ok])
                mb_parts.append((W @ sum_ln) / np.maximum(W @ n_in, 1))
            Cb, mb = np.concatenate(Cb_parts), np.concatenate(mb_parts)
            good = np.all(Cb > 0, axis=1)
            sb, _, _ = _slopes(lx, np.log10(Cb[good]))
            r.theta_boot = sb - 1.0
            r.theta_err = float(np.std(r.theta_boot, ddof=1))
            # MLE bootstrap with the same row weights
            from .powerlaw_fit import _solve_b
            Lw = math.log(self.lmax / self.lmin)
            tb = np.array([_solve_b(m, Lw) - 1.0 for m in mb])  # theta = -a = b - 1
            tb = tb[np.isfinite(tb)]
            r.theta_mle_err = float(np.std(tb, ddof=1)) if len(tb) > 1 else math.nan
        else:
            r.theta_boot = np.array([])
            r.theta_err = math.nan
            r.theta_mle_err = math.nan
        self._done = True
        return self

    def plot(self, ax=None):
        """Cumulative distribution ``C(l)`` (log-log) with the window and the fitted law."""
        self._require_run()
        ax = get_axis(ax)
        r = self.results
        v = np.sort(self.v[self.v > 0])
        step = max(1, len(v) // 2000)
        ax.loglog(v[::step], (np.arange(len(v)) + 1)[::step] / len(self.v), "-", color="0.4",
                  lw=1, label="C(l)")
        l = np.geomspace(r.lmin, r.lmax, 50)
        ax.loglog(l, r.amplitude * l ** (1 + r.theta), "r-",
                  label=rf"$\theta={r.theta:.3f}\pm{r.theta_err:.3f}$")
        ax.axvspan(r.lmin, r.lmax, color="tab:red", alpha=0.08, lw=0)
        ax.set_xlabel("bond length l")
        ax.set_ylabel("C(l)")
        ax.legend(fontsize="small")
        return ax

    @staticmethod
    def auto_window(lengths, floor: float, *, decades: float = 1.0, per_decade: int = 20) -> tuple[float, float, str]:
        """A fitting window chosen from ``C(l)`` itself: ``(lmin, lmax, note)``.

        Among the windows ``[lmin, lmin 10^decades]`` inside ``[floor, median length]``, the one
        over which the local slope ``d ln C / d ln l`` (that is ``1 + theta`` where the power law
        holds) varies least: the straightest stretch of ``C`` on log-log axes. ``floor`` keeps the
        window clear of the pile-up that T1 flips leave just above ``t1_ratio l_T1`` (the
        analysis passes ``2 t1_ratio l_T1``). If less than ``decades`` fits above the floor,
        the widest window there is is returned and the note says so. Raises ``ValueError`` if
        not even half a decade fits.
        """
        v, _, _ = _as_rows(lengths)
        v = np.sort(v[v > 0])
        if v.size < 100:
            raise ValueError("fewer than 100 bond lengths for the pseudo-gap window")
        top = float(np.median(v))
        if not floor > 0 or top / floor < 10 ** 0.5:
            raise ValueError(f"less than half a decade between the T1 floor {floor:.3g} and the median bond "
                             f"length {top:.3g}: no pseudo-gap window clear of the T1 pile-up")
        span = min(decades, math.log10(top / floor))
        # A grid of per_decade points per decade from the floor, so a window spans whole steps.
        n = int(math.floor(math.log10(top / floor) * per_decade + 1e-9)) + 1
        g = floor * 10.0 ** (np.arange(n) / per_decade)
        C = np.searchsorted(v, g, side="right") / v.size
        with np.errstate(divide="ignore"):
            lnC = np.log(C)
        slope = np.gradient(lnC, np.log(g))
        width = int(math.floor(span * per_decade + 1e-9))
        span = width / per_decade
        best, best_sd = None, math.inf
        for i in range(0, n - width):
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
                    n_points: int = 20, n_boot: int = 100, seed: int | None = 0,
                    decade: float = 10.0) -> "PseudoGapWindows":
        """``theta`` and the mean squared residual over a grid of fitting windows.

        Evaluates every ``(lmin, lmax)`` pair with ``lmin < lmax`` (the heat map), the
        fixed-lower / growing-upper sequence (``lmin = lmins[0]``, every ``lmax``) and a
        sliding window ``[lmin, decade * lmin]`` for every ``lmin`` (one decade by default).
        Errors by the same bootstrap over samples as :class:`PseudoGap` (``n_boot = 0``: none).
        Returns a :class:`PseudoGapWindows`.
        """
        v, rid, n_rows = _as_rows(lengths)
        lmins = np.asarray(lmins, float)
        lmaxs = np.asarray(lmaxs, float)
        windows = [("grid", a, b) for a in lmins for b in lmaxs if a < b]
        windows += [("fixed_lower", lmins[0], b) for b in lmaxs if b > lmins[0]]
        windows += [("sliding", a, decade * a) for a in lmins]
        allpts = np.concatenate([np.geomspace(a, b, n_points) for _, a, b in windows])
        cum = _Cumulative(v, rid, n_rows)
        C = cum.C(allpts)
        rng = as_rng(seed)
        Cb = None
        if n_boot > 1:
            Cb = cum.C_boot_all(allpts, n_boot, rng)
        rows = []
        for w, (kind, a, b) in enumerate(windows):
            sl = slice(w * n_points, (w + 1) * n_points)
            c = C[sl]
            ok = c > 0
            row = dict(kind=kind, lmin=a, lmax=b, theta=math.nan, theta_err=math.nan,
                       msr=math.nan, n_points=int(ok.sum()))
            if ok.sum() >= 3:
                lx = np.log10(allpts[sl][ok])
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
        ax.set_xlabel(r"$l_{max}$")
        ax.set_ylabel(r"$l_{min}$")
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
        ax.set_xlabel("l")
        ax.set_ylabel(r"$\theta$")
        ax.legend(fontsize="small")
        return ax

"""Finite-size scaling of the avalanche cutoff, ``S_c ~ N^(d_f/d)``, and the collapse of P(S)."""

from __future__ import annotations

import itertools
import math
from typing import Mapping

import numpy as np
import pandas as pd
from scipy import optimize

from ._base import AnalysisBase, as_rng, axis_label, get_axis, quote, weighted_linear_fit

__all__ = ["FiniteSizeScaling"]


class FiniteSizeScaling(AnalysisBase):
    """Cutoff ``S_c = <S^3>/<S^2>`` against system size and the scaling collapse of ``P(S)``.

    Parameters
    ----------
    sizes_by_N : mapping N -> array of shape (n_N,)
        Avalanche sizes (dimensionless) for each number of cells ``N`` (at least two sizes).
    d : int
        Dimension of the tissue (2).
    moments : sequence of int
        Moment orders ``m`` of the ratios ``<S^(m+1)>/<S^m>`` reported (``m = 2`` is ``S_c``).
    smin : float or None
        Sizes below ``smin`` are ignored in the moments and in the collapse (lower cutoff).
    n_boot : int
        Bootstrap replicates (avalanches resampled within each ``N``).

    Estimator: weighted least squares of ``ln S_c`` against ``ln N`` (weights from the
    bootstrap variance of ``ln S_c``); ``d_f = d * slope``. ``d_f_err`` is the standard
    deviation of the slope over bootstrap replicates (each refits all ``N`` at once);
    ``d_f_err_fit`` the least-squares value.

    Results
    -------
    N (n_sizes,), S_c, S_c_err (n_sizes,), ratios (DataFrame: N, m, ratio, ratio_err),
    d_f, d_f_err, d_f_err_fit, amplitude (``S_c = amplitude N^(d_f/d)``),
    d_f_by_moment (DataFrame: m, d_f, d_f_err), d_f_boot. After :meth:`optimise_collapse`:
    collapse_tau, collapse_tau_err, collapse_d_f, collapse_d_f_err, collapse_quality.

    norm_window : (float, float), "auto" or None
        Normalisation of ``P(S)`` in the collapse. None: each histogram is a probability
        density (divided by its total count). A window ``(s_lo, s_hi)`` well below every
        cutoff: divided by the count in that window instead, which removes the N dependence
        of the normalisation ``int S^-tau g(S/S_c) dS`` (a correction ``~ S_c^(1-tau)`` that
        biases the collapse strongly when ``tau`` is near 1). "auto" (default): the window
        ``[s0, 2 s0)`` with ``s0 = smin`` or the smallest size.

    Collapse quality (:meth:`collapse_quality`): for every ordered pair of curves
    ``ln[S^tau P(S)]`` against ``ln[S / N^(d_f/d)]`` (log-binned histograms, bins with at
    least ``min_count`` avalanches), the points of one curve inside the range of the other
    are compared with the other's linear interpolation, in units of their combined Poisson
    errors ``1/sqrt(count)``; the quality is the mean squared deviation per compared point
    (about 1 for a perfect collapse; ``inf`` when fewer than ``min_overlap`` points overlap).
    """

    def __init__(self, sizes_by_N: Mapping[int, np.ndarray], *, d: int = 2,
                 moments=(1, 2, 3), smin: float | None = None, n_boot: int = 200,
                 seed: int | None = 0, per_decade: float = 5.0, min_count: int = 5,
                 norm_window: tuple[float, float] | str | None = "auto"):
        super().__init__()
        if len(sizes_by_N) < 2:
            raise ValueError("finite-size scaling needs at least two system sizes")
        self.Ns = np.array(sorted(sizes_by_N), dtype=float)
        self.sizes = {}
        for n in sorted(sizes_by_N):
            s = np.asarray(sizes_by_N[n], float).ravel()
            s = s[np.isfinite(s) & (s > 0)]
            if smin is not None:
                s = s[s >= smin]
            self.sizes[int(n)] = s
        self.d = d
        self.moments = tuple(int(m) for m in moments)
        if 2 not in self.moments:
            self.moments = tuple(sorted(set(self.moments) | {2}))
        self.smin = smin
        self.n_boot = int(n_boot)
        self.seed = seed
        self.per_decade = float(per_decade)
        self.min_count = int(min_count)
        self.norm_window = norm_window
        self._hist = None

    # -- moments ------------------------------------------------------------------------
    def run(self) -> "FiniteSizeScaling":
        r = self.results
        rng = as_rng(self.seed)
        Ns = self.Ns
        k = len(Ns)
        ms = self.moments
        val = np.zeros((len(ms), k))
        boot = np.full((len(ms), k, self.n_boot), np.nan)
        orders = sorted({m for m in ms} | {m + 1 for m in ms})
        for j, n in enumerate(Ns):
            s = self.sizes[int(n)]
            if len(s) < 2:
                raise ValueError(f"fewer than two sizes for N={int(n)}")
            sc = float(np.max(s))
            x = s / sc  # scaled to avoid overflow of high moments
            P = np.stack([x**k for k in orders])  # (n_orders, n)
            mom = P.sum(axis=1)
            pos = {k: i for i, k in enumerate(orders)}
            for a, m in enumerate(ms):
                val[a, j] = sc * mom[pos[m + 1]] / mom[pos[m]]
            done = 0
            ns = len(s)
            chunk = max(1, min(self.n_boot, 4_000_000 // ns))
            while done < self.n_boot:
                c = min(chunk, self.n_boot - done)
                idx = rng.integers(0, ns, (c, ns)) + ns * np.arange(c)[:, None]
                W = np.bincount(idx.ravel(), minlength=c * ns).reshape(c, ns).astype(float)
                M = W @ P.T  # (c, n_orders)
                for a, m in enumerate(ms):
                    boot[a, j, done:done + c] = sc * M[:, pos[m + 1]] / M[:, pos[m]]
                done += c
        err = np.std(boot, axis=2, ddof=1) if self.n_boot > 1 else np.full_like(val, np.nan)
        ia = ms.index(2)
        r.N = Ns.astype(int)
        r.S_c = val[ia]
        r.S_c_err = err[ia]
        r.ratios = pd.DataFrame([dict(N=int(Ns[j]), m=m, ratio=val[a, j], ratio_err=err[a, j])
                                 for a, m in enumerate(ms) for j in range(k)])
        lx = np.log(Ns)
        rows = []
        for a, m in enumerate(ms):
            ly = np.log(val[a])
            sig = None
            if self.n_boot > 1:
                sig = np.std(np.log(boot[a]), axis=1, ddof=1)
                sig = np.where(sig > 0, sig, np.nan)
                if np.any(~np.isfinite(sig)):
                    sig = None
            p, cov = weighted_linear_fit(lx, ly, sig)
            bs = np.array([weighted_linear_fit(lx, np.log(boot[a, :, b]), sig)[0][1]
                           for b in range(self.n_boot)]) if self.n_boot > 1 else np.array([])
            d_f = self.d * p[1]
            d_err = self.d * float(np.std(bs, ddof=1)) if len(bs) > 1 else self.d * math.sqrt(cov[1, 1])
            rows.append(dict(m=m, d_f=d_f, d_f_err=d_err, d_f_err_fit=self.d * math.sqrt(cov[1, 1]),
                             amplitude=math.exp(p[0])))
            if m == 2:
                r.d_f = float(d_f)
                r.d_f_err = float(d_err)
                r.d_f_err_fit = float(self.d * math.sqrt(cov[1, 1]))
                r.amplitude = float(math.exp(p[0]))
                r.d_f_boot = self.d * bs
        r.d_f_by_moment = pd.DataFrame(rows)
        self._done = True
        return self

    # -- collapse -----------------------------------------------------------------------
    def _histograms(self):
        if self._hist is None:
            allS = np.concatenate(list(self.sizes.values()))
            lo = self.smin if self.smin is not None else allS.min()
            lo_all = lo
            edges = np.geomspace(lo, allS.max() * (1 + 1e-12),
                                 max(2, int(math.ceil(self.per_decade * math.log10(allS.max() / lo)))) + 1)
            centres = np.sqrt(edges[:-1] * edges[1:])
            widths = np.diff(edges)
            out = {}
            for n, s in self.sizes.items():
                c, _ = np.histogram(s, edges)
                keep = c >= self.min_count
                if self.norm_window is None:
                    norm = len(s)
                else:
                    lo, hi = ((lo_all, 2.0 * lo_all) if self.norm_window == "auto"
                              else self.norm_window)
                    norm = max(int(np.sum((s >= lo) & (s < hi))), 1)
                out[n] = (centres[keep], c[keep] / (norm * widths[keep]), c[keep])
            self._hist = out
        return self._hist

    def collapse_curves(self, tau: float, d_f: float) -> dict[int, tuple[np.ndarray, np.ndarray, np.ndarray]]:
        """For each N: ``(x, y, count)`` with ``x = S/N^(d_f/d)``, ``y = S^tau P(S)`` per log bin."""
        out = {}
        for n, (c, p, cnt) in self._histograms().items():
            out[n] = (c / n ** (d_f / self.d), c**tau * p, cnt)
        return out

    def collapse_quality(self, tau: float, d_f: float, min_overlap: int = 5) -> float:
        """Mean squared deviation between collapsed curves in Poisson error units (see class doc)."""
        curves = self.collapse_curves(tau, d_f)
        total, npts = 0.0, 0
        for (_, (xi, yi, ci)), (_, (xj, yj, cj)) in itertools.permutations(curves.items(), 2):
            if len(xi) == 0 or len(xj) < 2:
                continue
            lxi, lxj = np.log(xi), np.log(xj)
            inside = (lxi >= lxj[0]) & (lxi <= lxj[-1])
            if not inside.any():
                continue
            lyj = np.interp(lxi[inside], lxj, np.log(yj))
            vj = np.interp(lxi[inside], lxj, 1.0 / cj)
            dev = np.log(yi[inside]) - lyj
            total += float(np.sum(dev**2 / (1.0 / ci[inside] + vj)))
            npts += int(inside.sum())
        if npts < min_overlap:
            return math.inf
        return total / npts

    def _optimise(self, tau0: float, d_f0: float) -> tuple[float, float, float]:
        f = lambda p: self.collapse_quality(p[0], p[1])
        simplex = [[tau0, d_f0], [tau0 + 0.1, d_f0], [tau0, d_f0 + 0.2]]
        start = [f(p) for p in simplex]
        if not any(math.isfinite(q) for q in start):
            # No point of the start overlaps: Nelder-Mead would compare inf with inf (SciPy's
            # 'invalid value' warning) and never move; the caller reports it as not measured.
            return tau0, d_f0, math.inf
        res = optimize.minimize(f, [tau0, d_f0], method="Nelder-Mead",
                                options={"xatol": 1e-4, "fatol": 1e-6, "maxiter": 2000, "initial_simplex": simplex})
        return float(res.x[0]), float(res.x[1]), float(res.fun)

    def optimise_collapse(self, tau0: float | None = None, d_f0: float | None = None,
                          n_boot: int = 0, seed: int | None = 0) -> "FiniteSizeScaling":
        """Estimate ``(tau, d_f)`` by minimising :meth:`collapse_quality` (Nelder–Mead).

        Starts from ``tau0`` (default 1.5) and ``d_f0`` (default: the moment-ratio ``d_f``).
        Errors: with ``n_boot > 0``, the standard deviation over bootstrap replicates (sizes
        resampled within each N, collapse re-optimised); otherwise from the curvature of the
        total chi-square ``quality * n_points`` (``Delta chi2 = 1``), which ignores the
        correlation between overlapping pairs and so is only indicative.
        """
        self._require_run()
        r = self.results
        tau0 = 1.5 if tau0 is None else tau0
        d_f0 = r.d_f if d_f0 is None else d_f0
        tau, d_f, q = self._optimise(tau0, d_f0)
        r.collapse_tau, r.collapse_d_f, r.collapse_quality = tau, d_f, q
        if not math.isfinite(q):
            # The curves never overlap in enough points: the optimiser never left its start,
            # which is no estimate at all.
            r.collapse_tau = r.collapse_d_f = r.collapse_tau_err = r.collapse_d_f_err = math.nan
            r.collapse_err_method = "not measured: the collapsed curves overlap in too few points"
        elif n_boot > 0:
            rng = as_rng(seed)
            keep = self.sizes
            reps = []
            for _ in range(n_boot):
                self.sizes = {n: s[rng.integers(0, len(s), len(s))] for n, s in keep.items()}
                self._hist = None
                reps.append(self._optimise(tau, d_f)[:2])
            self.sizes = keep
            self._hist = None
            reps = np.array(reps)
            r.collapse_tau_err = float(np.std(reps[:, 0], ddof=1))
            r.collapse_d_f_err = float(np.std(reps[:, 1], ddof=1))
            r.collapse_err_method = "bootstrap"
        else:
            npts = self._overlap_points(tau, d_f)
            h = np.array([0.01, 0.02])
            f0 = q * npts
            errs = []
            for a in range(2):
                e = np.zeros(2)
                e[a] = h[a]
                p = np.array([tau, d_f])
                fp = self.collapse_quality(*(p + e)) * npts
                fm = self.collapse_quality(*(p - e)) * npts
                curv = (fp + fm - 2 * f0) / h[a] ** 2
                errs.append(math.sqrt(2.0 / curv) if curv > 0 else math.nan)
            r.collapse_tau_err, r.collapse_d_f_err = errs
            r.collapse_err_method = "curvature"
        return self

    def _overlap_points(self, tau, d_f) -> int:
        curves = self.collapse_curves(tau, d_f)
        n = 0
        for (_, (xi, _, _)), (_, (xj, _, _)) in itertools.permutations(curves.items(), 2):
            if len(xi) and len(xj):
                n += int(np.sum((xi >= xj[0]) & (xi <= xj[-1])))
        return n

    # -- plots --------------------------------------------------------------------------
    def plot(self, ax=None, tau: float | None = None, d_f: float | None = None):
        """Collapse plot ``S^tau P(S)`` against ``S/N^(d_f/d)``. Defaults: the optimised
        collapse when it was measured (the legend quotes it, rounded to its errors), else
        ``tau = 1.5`` and the moment-ratio ``d_f``; given values are quoted as given. Returns
        the axis."""
        self._require_run()
        ax = get_axis(ax)
        r = self.results
        measured = tau is None and d_f is None and math.isfinite(getattr(r, "collapse_tau", math.nan))
        if tau is None:
            tau = r.collapse_tau if math.isfinite(getattr(r, "collapse_tau", math.nan)) else 1.5
        if d_f is None:
            d_f = r.collapse_d_f if math.isfinite(getattr(r, "collapse_d_f", math.nan)) else r.d_f
        for n, (x, y, _) in self.collapse_curves(tau, d_f).items():
            ax.loglog(x, y, "o-", ms=3, lw=0.8, label=f"N={n}")
        if measured:
            ax.plot([], [], " ", gid="quote:tau_collapse,d_f_collapse",
                    label=f"{quote('tau_collapse', r.collapse_tau, r.collapse_tau_err)}, "
                          f"{quote('d_f_collapse', r.collapse_d_f, r.collapse_d_f_err)}")
        else:
            ax.plot([], [], " ", label=f"tau = {tau:.3g}, d_f = {d_f:.3g} (not fitted)")
        ax.set_xlabel(axis_label(rf"$S/N^{{d_f/{self.d}}}$", "dimensionless"))
        ax.set_ylabel(axis_label(r"$S^\tau P(S)$", "dimensionless"))
        ax.legend(fontsize="small")
        return ax

    def plot_cutoff(self, ax=None, fit: bool = True):
        """``<S^(m+1)>/<S^m>`` against N with the power-law fit for ``S_c`` (``fit=False``: the
        ratios alone, for sizes that do not fix ``d_f``); returns the axis."""
        self._require_run()
        ax = get_axis(ax)
        r = self.results
        for m, g in r.ratios.groupby("m"):
            ax.errorbar(g.N, g.ratio, yerr=g.ratio_err, fmt="o", ms=4,
                        label=rf"$\langle S^{{{m + 1}}}\rangle/\langle S^{{{m}}}\rangle$")
        if fit:
            n = np.geomspace(r.N.min(), r.N.max(), 50)
            ax.plot(n, r.amplitude * n ** (r.d_f / self.d), "k-", gid="quote:d_f",
                    label=quote("d_f", r.d_f, r.d_f_err))
        ax.set_xscale("log")
        ax.set_yscale("log")
        ax.set_xlabel(axis_label("N", "cells"))
        ax.set_ylabel(axis_label("moment ratio", "dimensionless"))
        ax.legend(fontsize="small")
        return ax

"""Duration–size scaling of avalanches, ``T ~ S^(z/d_f)``."""

from __future__ import annotations

import math

import numpy as np
import pandas as pd

from ._base import AnalysisBase, as_rng, axis_label, get_axis, log_bins, quote, weighted_linear_fit

__all__ = ["DurationScaling"]


class DurationScaling(AnalysisBase):
    """Fit ``<T>(S) = c S^(z/d_f)`` to log-binned mean durations.

    Parameters
    ----------
    sizes : array, shape (n,)
        Avalanche sizes ``S`` (dimensionless, as in :class:`Avalanches`).
    durations : array, shape (n,)
        Avalanche durations ``T`` (time units), paired with ``sizes``.
    smin, smax : float or None
        Fit window in ``S`` (default: all positive sizes).
    per_decade : float
        Logarithmic bins per decade of ``S``.
    min_count : int
        Bins with fewer avalanches are left out of the fit.
    n_boot : int
        Bootstrap replicates (resampling (S, T) pairs with replacement, same bins).

    Estimator: unweighted least squares of ``log10 <T>_bin`` against ``log10`` of the
    geometric mean size in the bin. Unweighted because at coarse sampling the durations of
    small avalanches are all one sample, so within-bin scatter can be zero.

    Results
    -------
    z_over_df, z_over_df_err (bootstrap standard deviation), z_over_df_err_fit (least-squares
    covariance), prefactor ``c`` (time units) with prefactor_err, n_bins_used, bins
    (DataFrame: s_lo, s_hi, s_center, count, T_mean, T_sem), boot (replicate slopes).

    Example
    -------
    >>> import numpy as np
    >>> from vertexflow.analysis import DurationScaling
    >>> rng = np.random.default_rng(0)
    >>> S = 10 ** rng.uniform(0, 4, 4000)
    >>> T = 2.0 * S**0.6 * rng.lognormal(0, 0.3, S.size)
    >>> r = DurationScaling(S, T, n_boot=100).run().results
    >>> abs(r.z_over_df - 0.6) < 0.02
    True
    """

    def __init__(self, sizes, durations, *, smin: float | None = None, smax: float | None = None,
                 per_decade: float = 5.0, min_count: int = 5, n_boot: int = 200,
                 seed: int | None = 0):
        super().__init__()
        S = np.asarray(sizes, float).ravel()
        T = np.asarray(durations, float).ravel()
        if S.shape != T.shape:
            raise ValueError("sizes and durations must have the same length")
        m = np.isfinite(S) & np.isfinite(T) & (S > 0) & (T > 0)
        if smin is not None:
            m &= S >= smin
        if smax is not None:
            m &= S <= smax
        self.S, self.T = S[m], T[m]
        self.smin, self.smax = smin, smax
        self.per_decade = float(per_decade)
        self.min_count = int(min_count)
        self.n_boot = int(n_boot)
        self.seed = seed

    def _fit_from_counts(self, cnt, sum_t, sum_ls):
        use = cnt >= self.min_count
        if use.sum() < 3:
            return math.nan, math.nan
        x = sum_ls[use] / cnt[use] / math.log(10)
        y = np.log10(sum_t[use] / cnt[use])
        p, _ = weighted_linear_fit(x, y)
        return p[1], p[0]

    def run(self) -> "DurationScaling":
        r = self.results
        S, T = self.S, self.T
        if len(S) < 3 * self.min_count:
            raise ValueError("too few avalanches for duration scaling")
        edges = log_bins(S, self.per_decade, self.smin, self.smax)
        nb = len(edges) - 1
        idx = np.clip(np.searchsorted(edges, S, side="right") - 1, 0, nb - 1)
        lS = np.log(S)
        cnt = np.bincount(idx, minlength=nb).astype(float)
        st = np.bincount(idx, weights=T, minlength=nb)
        st2 = np.bincount(idx, weights=T * T, minlength=nb)
        sls = np.bincount(idx, weights=lS, minlength=nb)
        with np.errstate(invalid="ignore", divide="ignore"):
            mean_t = st / cnt
            var_t = np.maximum(st2 / cnt - mean_t**2, 0.0) * cnt / np.maximum(cnt - 1, 1)
            sem = np.sqrt(var_t / cnt)
            center = np.exp(sls / cnt)
        use = cnt >= self.min_count
        r.bins = pd.DataFrame({"s_lo": edges[:-1], "s_hi": edges[1:], "s_center": center,
                               "count": cnt.astype(int), "T_mean": mean_t, "T_sem": sem,
                               "used": use})
        if use.sum() < 3:
            raise ValueError("fewer than three populated bins for duration scaling")
        x = np.log10(center[use])
        y = np.log10(mean_t[use])
        p, cov = weighted_linear_fit(x, y)
        r.z_over_df = float(p[1])
        r.z_over_df_err_fit = float(math.sqrt(cov[1, 1]))
        r.prefactor = float(10 ** p[0])
        r.n_bins_used = int(use.sum())
        r.n_avalanches = int(len(S))
        rng = as_rng(self.seed)
        n = len(S)
        slopes = np.full(self.n_boot, np.nan)
        inter = np.full(self.n_boot, np.nan)
        for k in range(self.n_boot):
            w = np.bincount(rng.integers(0, n, n), minlength=n).astype(float)
            c = np.bincount(idx, weights=w, minlength=nb)
            slopes[k], inter[k] = self._fit_from_counts(
                c, np.bincount(idx, weights=w * T, minlength=nb),
                np.bincount(idx, weights=w * lS, minlength=nb))
        r.boot = slopes
        good = np.isfinite(slopes)
        if good.sum() > 1:
            r.z_over_df_err = float(np.std(slopes[good], ddof=1))
            r.prefactor_err = float(r.prefactor * math.log(10) * np.std(inter[good], ddof=1))
        else:
            r.z_over_df_err = r.z_over_df_err_fit
            r.prefactor_err = math.nan
        self._done = True
        return self

    def plot(self, ax=None, raw: bool = True):
        """Scatter of (S, T) (optional) with binned means and the fitted line, log-log; the
        legend quotes ``z/d_f`` rounded to its error, as the exponents table does."""
        self._require_run()
        ax = get_axis(ax)
        r = self.results
        if raw:
            ax.loglog(self.S, self.T, ".", ms=1.5, color="0.75", alpha=0.5, rasterized=True)
        b = r.bins[r.bins.used]
        ax.errorbar(b.s_center, b.T_mean, yerr=b.T_sem, fmt="o", ms=4, label="binned mean")
        s = np.geomspace(b.s_center.min(), b.s_center.max(), 50)
        ax.loglog(s, r.prefactor * s**r.z_over_df, "-", gid="quote:z_over_df",
                  label=quote("z_over_df", r.z_over_df, r.z_over_df_err))
        ax.set_xscale("log")
        ax.set_yscale("log")
        ax.set_xlabel(axis_label("avalanche size S", "dimensionless"))
        ax.set_ylabel(axis_label("duration T", "time"))
        ax.legend(fontsize="small")
        return ax

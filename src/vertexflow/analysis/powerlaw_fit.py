"""Maximum-likelihood power-law fits with an explicit lower (and optional upper) cutoff.

Estimator: our own continuous maximum-likelihood estimator (Clauset, Shalizi & Newman 2009),
written out here because it is short, vectorises for the bootstrap, and honours an upper
cutoff ``xmax`` exactly (the density is normalised on ``[xmin, xmax]``). The ``powerlaw``
package gives the same exponent at fixed ``xmin`` (checked in the tests); we do not call it
at run time.
"""

from __future__ import annotations

import math

import numpy as np
from scipy import optimize, special, stats

from ._base import AnalysisBase, as_rng, axis_label, get_axis, quote

__all__ = ["PowerLawFit", "bounded_power_law_mle", "power_law_ks"]


# --------------------------------------------------------------------------------------
# Bounded power law p(x) = x^-a / Z on [xmin, xmax] (xmax may be inf).
# Work in y = x/xmin in [1, r], r = xmax/xmin, b = 1 - a. The mean of ln y is sufficient.
# --------------------------------------------------------------------------------------

def _mean_log(b: float, L: float) -> float:
    """E[ln y] for the bounded power law with b = 1 - a on [1, e^L] (L may be inf)."""
    if math.isinf(L):
        return -1.0 / b  # requires b < 0
    bl = b * L
    if abs(bl) < 1e-6:
        return L / 2.0 + b * L * L / 12.0
    return L / (-math.expm1(-bl)) - 1.0 / b


def _log_z1(b: float, L: float) -> float:
    """log of int_1^{e^L} y^(b-1) dy (b = 1 - a)."""
    if math.isinf(L):
        return -math.log(-b)
    bl = b * L
    if abs(bl) < 1e-12:
        return math.log(L)
    if bl > 0:
        return bl + math.log(-math.expm1(-bl)) - math.log(b)
    return math.log(-math.expm1(bl)) - math.log(-b)


def _solve_b(m: float, L: float) -> float:
    """Invert E[ln y](b) = m for b (monotonic increasing in b)."""
    if math.isinf(L):
        return -1.0 / m if m > 0 else -np.inf
    if m <= 0:
        return -np.inf
    if m >= L:
        return np.inf
    lo, hi = -1.0, 1.0
    while _mean_log(lo, L) > m:
        lo *= 2.0
        if lo < -1e6:
            return lo
    while _mean_log(hi, L) < m:
        hi *= 2.0
        if hi > 1e6:
            return hi
    return optimize.brentq(lambda b: _mean_log(b, L) - m, lo, hi, xtol=1e-12, rtol=1e-12)


def bounded_power_law_mle(x: np.ndarray, xmin: float, xmax: float | None = None) -> float:
    """MLE exponent ``a`` of ``p(x) ∝ x^-a`` on ``[xmin, xmax]`` from samples ``x`` (shape (n,)).

    Samples outside the interval must already be removed. ``xmax=None`` means no upper
    bound (then ``a = 1 + n / sum ln(x/xmin)``). With a finite ``xmax`` the exponent may be
    any real number (negative for a rising density, as for bond lengths near zero).
    """
    x = np.asarray(x, float)
    L = math.inf if xmax is None or not np.isfinite(xmax) else math.log(xmax / xmin)
    m = float(np.mean(np.log(x / xmin)))
    return 1.0 - _solve_b(m, L)


def _bounded_loglik(a: float, x: np.ndarray, xmin: float, L: float) -> np.ndarray:
    """Per-sample log density of the bounded power law, shape like x."""
    b = 1.0 - a
    return -a * np.log(x / xmin) - math.log(xmin) - _log_z1(b, L)


def _bounded_cdf(a: float, y: np.ndarray, L: float) -> np.ndarray:
    b = 1.0 - a
    if math.isinf(L):
        return 1.0 - y ** b
    bl = b * L
    if abs(bl) < 1e-12:
        return np.log(y) / L
    return np.expm1(b * np.log(y)) / math.expm1(bl)


def power_law_ks(x_sorted: np.ndarray, a: float, xmin: float, xmax: float | None) -> float:
    """Kolmogorov–Smirnov distance between sorted samples (shape (n,)) and the fitted law."""
    L = math.inf if xmax is None else math.log(xmax / xmin)
    n = len(x_sorted)
    cdf = _bounded_cdf(a, x_sorted / xmin, L)
    i = np.arange(1, n + 1)
    return float(max(np.max(i / n - cdf), np.max(cdf - (i - 1) / n)))


# --------------------------------------------------------------------------------------
# Alternatives: exponential and power law with exponential cutoff, on the same support.
# --------------------------------------------------------------------------------------

def _exp_loglik(lam: float, x: np.ndarray, xmin: float, xmax: float | None) -> np.ndarray:
    if xmax is None:
        lognorm = 0.0
    else:
        lognorm = math.log(-math.expm1(-lam * (xmax - xmin)))
    return math.log(lam) - lam * (x - xmin) - lognorm


def _fit_exponential(x: np.ndarray, xmin: float, xmax: float | None) -> float:
    m = float(np.mean(x)) - xmin
    lam0 = 1.0 / max(m, 1e-300)
    if xmax is None:
        return lam0
    res = optimize.minimize_scalar(
        lambda t: -np.sum(_exp_loglik(math.exp(t), x, xmin, xmax)),
        bounds=(math.log(lam0) - 20, math.log(lam0) + 10), method="bounded")
    return math.exp(res.x)


_U_NODES = 4001


def _tpl_log_norm(a: float, mu: float, xmin: float, L: float) -> float:
    """log int_xmin^xmax x^-a exp(-lam x) dx with mu = lam * xmin, by Simpson's rule in ln x."""
    if mu <= 0.0:
        if math.isinf(L) and a <= 1.0:
            return math.inf
        return (1.0 - a) * math.log(xmin) + _log_z1(1.0 - a, L)
    umax = math.log(max(1.0, 60.0 / mu)) + 2.0
    if not math.isinf(L):
        umax = min(umax, L)
    u = np.linspace(0.0, umax, _U_NODES)
    expo = (1.0 - a) * u - mu * np.exp(u)
    top = float(np.max(expo))
    f = np.exp(expo - top)
    h = u[1] - u[0]
    integral = h / 3.0 * (f[0] + f[-1] + 4.0 * f[1:-1:2].sum() + 2.0 * f[2:-1:2].sum())
    if math.isinf(L) and umax < 40 and (1.0 - a) * umax - mu * math.exp(umax) > top - 40:
        pass  # tail beyond umax is negligible by construction (mu e^u >= 60)
    return (1.0 - a) * math.log(xmin) + top + math.log(integral)


def _tpl_loglik(a: float, mu: float, x: np.ndarray, xmin: float, L: float) -> np.ndarray:
    return -a * np.log(x) - (mu / xmin) * x - _tpl_log_norm(a, mu, xmin, L)


def _fit_tpl(x: np.ndarray, xmin: float, xmax: float | None, a0: float
             ) -> tuple[float, float, float]:
    """Fit p(x) ∝ x^-a exp(-lam x) on [xmin, xmax]; returns (a, lam, a_err).

    ``a_err`` is from the observed Fisher information (numerical Hessian of the negative
    log-likelihood in (a, ln lam)); at the boundary lam = 0 it is the pure power-law value.
    """
    L = math.inf if xmax is None else math.log(xmax / xmin)
    slx = float(np.sum(np.log(x)))
    sx = float(np.sum(x)) / xmin
    n = len(x)

    def nll(p):
        a, lmu = p
        mu = math.exp(lmu)
        val = a * slx + mu * sx + n * _tpl_log_norm(a, mu, xmin, L)
        return val if np.isfinite(val) else 1e300

    best = None
    mean_y = float(np.mean(x)) / xmin
    for lmu0 in (math.log(1.0 / (10 * mean_y)), math.log(1.0 / mean_y), math.log(1e-4 / mean_y)):
        r = optimize.minimize(nll, x0=[a0 if np.isfinite(a0) else 1.5, lmu0], method="Nelder-Mead",
                              options={"xatol": 1e-7, "fatol": 1e-9, "maxiter": 4000})
        if best is None or r.fun < best.fun:
            best = r
    a, lmu = best.x
    # the pure power law (lam = 0) is the boundary of this family: keep whichever is better
    if not (math.isinf(L) and a0 <= 1.0):
        if a0 * slx + n * _tpl_log_norm(a0, 0.0, xmin, L) < best.fun:
            b = 1.0 - a0
            var_ln = (1.0 / b**2 if math.isinf(L)
                      else (_mean_log(b + 1e-5, L) - _mean_log(b - 1e-5, L)) / 2e-5)
            return a0, 0.0, 1.0 / math.sqrt(n * var_ln)
    h = np.array([1e-3, 1e-2])
    p0 = np.array([a, lmu])
    H = np.zeros((2, 2))
    f0 = nll(p0)
    for i in range(2):
        for j in range(2):
            ei, ej = np.eye(2)[i] * h[i], np.eye(2)[j] * h[j]
            if i == j:
                H[i, i] = (nll(p0 + ei) - 2 * f0 + nll(p0 - ei)) / h[i] ** 2
            else:
                H[i, j] = (nll(p0 + ei + ej) - nll(p0 + ei - ej) - nll(p0 - ei + ej)
                           + nll(p0 - ei - ej)) / (4 * h[i] * h[j])
    try:
        cov = np.linalg.inv(H)
        a_err = math.sqrt(cov[0, 0]) if cov[0, 0] > 0 else math.nan
    except np.linalg.LinAlgError:
        a_err = math.nan
    return float(a), math.exp(lmu) / xmin, float(a_err)


# --------------------------------------------------------------------------------------

class PowerLawFit(AnalysisBase):
    """Maximum-likelihood fit of ``P(S) ∝ S^-tau`` on ``[xmin, xmax]``.

    Parameters
    ----------
    sizes : array, shape (n,)
        Positive samples (avalanche sizes, dimensionless). Non-finite and non-positive
        values are dropped.
    xmin : float or None
        Lower cutoff. None: chosen by minimising the Kolmogorov–Smirnov distance between the
        tail and the fitted law (Clauset et al.), over at most ``max_candidates`` candidate
        values among the data, keeping at least ``min_tail`` samples in the tail.
    xmax : float or None
        Upper cutoff, honoured exactly: samples above it are dropped and the density is
        normalised on ``[xmin, xmax]``.
    n_boot : int
        Bootstrap replicates for ``tau_err`` (resampling the whole data set with replacement
        and refitting at the same ``xmin``; set ``bootstrap_xmin=True`` to re-select ``xmin``
        in every replicate as well, which is slower).
    compare : bool
        Also compute the log-likelihood ratios against an exponential and against a power
        law with exponential cutoff on the same support.

    Results
    -------
    tau, tau_err (bootstrap standard deviation), tau_err_analytic (Fisher information),
    tau_boot (replicates), xmin, xmax, n_tail, n_total, ks_distance, and, with ``compare``:
    ``llr_exponential``, ``p_exponential`` (Vuong's normalised test, two-sided; positive llr
    favours the power law), ``llr_truncated``, ``p_truncated`` (nested test: llr <= 0, the
    p-value is for the null "no cutoff" from the boundary-corrected ½χ²₁ law; a small value
    means the cutoff is significant), ``truncated_tau``, ``truncated_tau_err`` (Fisher information),
    ``truncated_lambda`` (cutoff rate, 1/size), ``exponential_lambda`` and ``comparison`` (a DataFrame of the same numbers).

    Example
    -------
    >>> from vertexflow.analysis import PowerLawFit
    >>> from vertexflow.analysis.synthetic import sample_power_law
    >>> s = sample_power_law(1.5, 5000, xmin=1.0, rng=1)
    >>> r = PowerLawFit(s, xmin=1.0, n_boot=100, compare=False).run().results
    >>> abs(r.tau - 1.5) < 3 * r.tau_err
    True
    """

    def __init__(self, sizes, xmin: float | None = None, xmax: float | None = None, *,
                 n_boot: int = 200, bootstrap_xmin: bool = False, compare: bool = True,
                 min_tail: int = 50, max_candidates: int = 100, seed: int | None = 0):
        super().__init__()
        s = np.asarray(sizes, dtype=float).ravel()
        self.sizes = np.sort(s[np.isfinite(s) & (s > 0)])
        self.xmin = xmin
        self.xmax = None if xmax is None or not np.isfinite(xmax) else float(xmax)
        self.n_boot = int(n_boot)
        self.bootstrap_xmin = bool(bootstrap_xmin)
        self.compare = bool(compare)
        self.min_tail = int(min_tail)
        self.max_candidates = int(max_candidates)
        self.seed = seed

    # -- core pieces -------------------------------------------------------------------
    def _tail(self, x: np.ndarray, xmin: float) -> np.ndarray:
        hi = np.inf if self.xmax is None else self.xmax
        return x[(x >= xmin) & (x <= hi)]

    def _select_xmin(self, x: np.ndarray) -> tuple[float, float]:
        """KS choice of xmin on sorted data x. Returns (xmin, D)."""
        hi = np.inf if self.xmax is None else self.xmax
        cand = np.unique(x[x < hi])
        # keep at least min_tail samples above (and including) the candidate
        n_above = len(x[x <= hi]) - np.searchsorted(x[x <= hi], cand, side="left")
        cand = cand[n_above >= max(self.min_tail, 2)]
        if len(cand) == 0:
            return float(x[0]), math.nan
        if len(cand) > self.max_candidates:
            idx = np.unique(np.linspace(0, len(cand) - 1, self.max_candidates).round().astype(int))
            cand = cand[idx]
        best = (float(cand[0]), math.inf)
        for c in cand:
            t = self._tail(x, c)
            if len(t) < 2 or np.all(t == t[0]):
                continue
            a = bounded_power_law_mle(t, c, self.xmax)
            if not np.isfinite(a):
                continue
            d = power_law_ks(t, a, c, self.xmax)
            if d < best[1]:
                best = (float(c), d)
        return best

    def _fit(self, x_sorted: np.ndarray, xmin: float) -> float:
        t = self._tail(x_sorted, xmin)
        if len(t) < 2:
            return math.nan
        return bounded_power_law_mle(t, xmin, self.xmax)

    def run(self) -> "PowerLawFit":
        x = self.sizes
        if len(x) < 2:
            raise ValueError("PowerLawFit needs at least two positive sizes")
        r = self.results
        if self.xmin is None:
            xmin, D = self._select_xmin(x)
            r.xmin_method = "ks"
        else:
            xmin = float(self.xmin)
            r.xmin_method = "given"
        tail = self._tail(x, xmin)
        if len(tail) < 2:
            raise ValueError(f"fewer than two samples in [xmin={xmin}, xmax={self.xmax}]")
        a = bounded_power_law_mle(tail, xmin, self.xmax)
        L = math.inf if self.xmax is None else math.log(self.xmax / xmin)
        r.tau = float(a)
        r.xmin = xmin
        r.xmax = self.xmax
        r.n_tail = int(len(tail))
        r.n_total = int(len(x))
        r.ks_distance = power_law_ks(tail, a, xmin, self.xmax)
        # Fisher information: var(ln y) under the model = d E[ln y]/db
        b = 1.0 - a
        eps = 1e-5 * max(1.0, abs(b))
        if math.isinf(L):
            var_ln = 1.0 / b**2
        else:
            var_ln = (_mean_log(b + eps, L) - _mean_log(b - eps, L)) / (2 * eps)
        r.tau_err_analytic = float(1.0 / math.sqrt(len(tail) * var_ln))

        # bootstrap
        rng = as_rng(self.seed)
        boots = np.full(self.n_boot, np.nan)
        n = len(x)
        for k in range(self.n_boot):
            xb = np.sort(x[rng.integers(0, n, n)])
            xm = self._select_xmin(xb)[0] if self.bootstrap_xmin else xmin
            boots[k] = self._fit(xb, xm)
        r.tau_boot = boots
        good = boots[np.isfinite(boots)]
        r.tau_err = float(np.std(good, ddof=1)) if len(good) > 1 else r.tau_err_analytic
        r.tau_err_method = "bootstrap" if len(good) > 1 else "fisher"

        if self.compare:
            self._compare(tail, xmin, a, L)
        self._done = True
        return self

    def _compare(self, t: np.ndarray, xmin: float, a: float, L: float) -> None:
        import pandas as pd

        r = self.results
        n = len(t)
        lpl = _bounded_loglik(a, t, xmin, L)
        # exponential (non-nested): Vuong's test
        lam = _fit_exponential(t, xmin, self.xmax)
        lex = _exp_loglik(lam, t, xmin, self.xmax)
        d = lpl - lex
        R = float(np.sum(d))
        sd = float(np.std(d))
        p_exp = float(special.erfc(abs(R) / (math.sqrt(2 * n) * sd))) if sd > 0 else 0.0
        # truncated power law (nested, boundary lam = 0)
        a_t, lam_t, a_t_err = _fit_tpl(t, xmin, self.xmax, a)
        ltp = _tpl_loglik(a_t, lam_t * xmin, t, xmin, L)
        Rt = min(0.0, float(np.sum(lpl) - np.sum(ltp)))
        p_tpl = float(0.5 * stats.chi2.sf(-2.0 * Rt, 1)) if Rt < 0 else 1.0
        r.exponential_lambda = float(lam)
        r.llr_exponential = R
        r.p_exponential = p_exp
        r.truncated_tau = float(a_t)
        r.truncated_tau_err = float(a_t_err)
        r.truncated_lambda = float(lam_t)
        r.llr_truncated = Rt
        r.p_truncated = p_tpl
        r.comparison = pd.DataFrame({
            "alternative": ["exponential", "truncated_power_law"],
            "llr": [R, Rt],
            "p": [p_exp, p_tpl],
            "test": ["Vuong (non-nested, two-sided)", "nested LR, 1/2 chi2_1"],
            "favoured": [
                ("power_law" if R > 0 else "exponential") if p_exp < 0.1 else "undecided",
                "truncated_power_law" if p_tpl < 0.1 else "power_law",
            ],
        })

    # -- plotting ----------------------------------------------------------------------
    def plot(self, ax=None, label: str | None = None):
        """Complementary CDF of the tail (log-log) with the fitted law (and the cutoff fit)."""
        self._require_run()
        ax = get_axis(ax)
        r = self.results
        t = self._tail(self.sizes, r.xmin)
        n = len(t)
        ccdf = 1.0 - np.arange(n) / n
        line = ax.loglog(t, ccdf, ".", ms=2, alpha=0.6, label=label or "data")[0]
        y = np.geomspace(t[0], t[-1], 200)
        L = math.inf if r.xmax is None else math.log(r.xmax / r.xmin)
        model = 1.0 - _bounded_cdf(r.tau, y / r.xmin, L)
        ax.loglog(y, np.clip(model, 1e-300, None), "-", color=line.get_color(), gid="quote:tau",
                  label=quote("tau", r.tau, r.tau_err))
        if getattr(r, "truncated_lambda", 0.0) > 0:
            lt = _tpl_log_norm(r.truncated_tau, r.truncated_lambda * r.xmin, r.xmin, L)
            u = np.log(y)
            # ccdf of the cutoff law by cumulative trapezoid of its density in ln x
            dens = np.exp((1 - r.truncated_tau) * u - r.truncated_lambda * y - lt)
            cdf = np.concatenate([[0], np.cumsum(0.5 * (dens[1:] + dens[:-1]) * np.diff(u))])
            ax.loglog(y, np.clip(1 - cdf, 1e-300, None), "--", color="0.4", gid="quote:tau_cutoff_fit",
                      label=quote("tau_cutoff_fit", r.truncated_tau, getattr(r, "truncated_tau_err", math.nan)))
        ax.set_xlabel(axis_label("avalanche size S", "dimensionless"))
        ax.set_ylabel(r"$P(S' \geq S)$")
        ax.legend(fontsize="small")
        return ax

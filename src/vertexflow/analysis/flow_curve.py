"""Flow curve: Herschel–Bulkley fit ``v = A (F - F_c(N))^beta`` and finite-size ``F_c(N)``."""

from __future__ import annotations

import math

import numpy as np
import pandas as pd
from scipy import optimize

from ._base import AnalysisBase, as_rng, axis_label, get_axis, quote

__all__ = ["FlowCurve"]


def _glm(X: np.ndarray, y: np.ndarray, Winv_sqrt) -> tuple[np.ndarray, float]:
    """Generalised linear least squares; ``Winv_sqrt`` whitens (matrix or vector of 1/sigma)."""
    if Winv_sqrt.ndim == 1:
        Xw, yw = X * Winv_sqrt[:, None], y * Winv_sqrt
    else:
        Xw, yw = Winv_sqrt @ X, Winv_sqrt @ y
    # column scaling for conditioning
    cs = np.sqrt(np.sum(Xw**2, axis=0))
    cs[cs == 0] = 1.0
    p, *_ = np.linalg.lstsq(Xw / cs, yw, rcond=None)
    p = p / cs
    res = yw - Xw @ p
    return p, float(res @ res)


def _cov_from_jac(Jw: np.ndarray) -> np.ndarray:
    """Parameter covariance ``(Jw^T Jw)^-1`` for a whitened Jacobian, with column scaling
    so that parameters of very different magnitude (F_c ~ 0.1, A^(-1/beta) ~ 1e-6) keep
    their precision."""
    cs = np.sqrt(np.sum(Jw**2, axis=0))
    cs[cs == 0] = 1.0
    Js = Jw / cs
    M = Js.T @ Js
    try:
        Mi = np.linalg.inv(M)
    except np.linalg.LinAlgError:
        Mi = np.linalg.pinv(M)
    return Mi / np.outer(cs, cs)


def _whiten(X: np.ndarray, W) -> np.ndarray:
    return X * W[:, None] if W.ndim == 1 else W @ X


def _profile_min(design, grid: np.ndarray, Y: np.ndarray, W) -> np.ndarray:
    """Minimiser over a uniform ``grid`` of the profiled chi-square, for every row of ``Y``.

    ``design(g)`` gives the (m, p) design matrix at grid value ``g``; the linear parameters
    are profiled out exactly. ``Y`` has shape (n_rep, m) (data, not whitened). The minimum
    is refined by a parabola through the three grid points around it. Returns (n_rep,).
    """
    Yw = Y * W[None, :] if W.ndim == 1 else Y @ W.T
    yy = np.sum(Yw * Yw, axis=1)
    chi = np.empty((Y.shape[0], len(grid)))
    for k, g in enumerate(grid):
        Xw = _whiten(design(g), W)
        Q = Xw @ np.linalg.pinv(Xw)
        chi[:, k] = yy - np.sum((Yw @ Q) * Yw, axis=1)
    j = np.clip(np.argmin(chi, axis=1), 1, len(grid) - 2)
    r = np.arange(len(j))
    cm, c0, cp = chi[r, j - 1], chi[r, j], chi[r, j + 1]
    den = cp - 2 * c0 + cm
    h = grid[1] - grid[0]
    shift = np.where(den > 0, -0.5 * h * (cp - cm) / np.where(den > 0, den, 1.0), 0.0)
    return grid[j] + np.clip(shift, -h, h)


class FlowCurve(AnalysisBase):
    """Herschel–Bulkley fit of the steady-state flow curve over several system sizes at once.

    Model: ``v = A (F - F_c(N))^beta``, i.e. ``<F> = F_c(N) + (v/A)^(1/beta)``, with one
    ``beta`` and one ``A`` for all sizes and one ``F_c`` per ``N``. It is fitted to ``<F>``
    (which carries the errors) by weighted least squares; for fixed ``beta`` the model is
    linear in the ``F_c(N)`` and in ``A^(-1/beta)``, so those are solved exactly and only
    ``beta`` is optimised (grid + bounded Brent). ``F`` is centred on its mean before the
    solve, so float64 values that differ by ~1e-8 on ~0.1 keep their digits.

    A point at ``v = 0`` is the quasistatic limit of its size (``vertexflow.drivers.quasistatic``: the
    steady mean of a quasistatic run): the model gives ``<F> = F_c(N)`` there, so it measures
    ``F_c(N)`` directly, and the driven points of that size then fix how ``<F>`` approaches it,
    ``<F> - F_c ~ v^(1/beta)``.

    Parameters
    ----------
    v : array, shape (m,)
        Driving speeds (>= 0; 0 for a quasistatic point), one per (N, v) point.
    F_mean, F_err : array, shape (m,)
        Steady-state mean traction and its standard error (force units).
    n_cells : array, shape (m,) or int
        Number of cells of each point.
    beta : float or None
        None: fitted. A number: held fixed (``beta_err = 0``), e.g. the scaling-relation value.
    errors : {"covariance", "bootstrap"}
        Uncertainties from the covariance (inverse Hessian of chi-square, ``F_err`` taken as
        absolute) or from a parametric bootstrap (``F`` redrawn about the fit with ``F_err``).
    beta_bounds : (float, float)
        Search interval for ``beta``.
    d : int
        Dimension, for ``F_c(N) - F_c(inf) ~ N^(-1/(d nu))``.

    Results
    -------
    beta, beta_err, A, A_err, F_c (dict N -> value), F_c_err (dict N -> error), F_c_table
    (DataFrame N, F_c, F_c_err), F_c_cov (covariance of the F_c, ordered by N), chi2, dof,
    and with at least three sizes: F_c_inf, F_c_inf_err, nu, nu_err (covariance),
    nu_err_mc (Monte Carlo over the correlated F_c), fss_exponent ``1/(d nu)`` with its error,
    fss_amplitude. ``F_c(N) - F_c(inf)`` is fitted by generalised least squares using the
    full F_c covariance (they share beta and A).
    """

    def __init__(self, v, F_mean, F_err, n_cells, *, beta: float | None = None,
                 errors: str = "covariance", n_boot: int = 200, seed: int | None = 0,
                 beta_bounds: tuple[float, float] = (0.2, 10.0), d: int = 2, n_mc: int = 400):
        super().__init__()
        self.v = np.asarray(v, np.float64).ravel()
        self.F = np.asarray(F_mean, np.float64).ravel()
        self.F_err = np.asarray(F_err, np.float64).ravel()
        self.N = np.broadcast_to(np.asarray(n_cells), self.v.shape).astype(int)
        if not (self.v.shape == self.F.shape == self.F_err.shape):
            raise ValueError("v, F_mean and F_err must have the same shape")
        if np.any(self.v < 0) or not np.any(self.v > 0) or np.any(self.F_err <= 0):
            raise ValueError("v must be >= 0 (0: a quasistatic point) with at least one driven speed, "
                             "and F_err positive")
        self.beta_fixed = beta
        if errors not in ("covariance", "bootstrap"):
            raise ValueError("errors must be 'covariance' or 'bootstrap'")
        self.errors = errors
        self.n_boot = int(n_boot)
        self.seed = seed
        self.beta_bounds = beta_bounds
        self.d = d
        self.n_mc = int(n_mc)
        self.sizes = np.unique(self.N)

    # -- core fit -----------------------------------------------------------------------
    def _design(self, beta: float) -> np.ndarray:
        X = (self.N[:, None] == self.sizes[None, :]).astype(float)
        return np.column_stack([X, self.v ** (1.0 / beta)])

    def _solve(self, y: np.ndarray, beta: float | None):
        w = 1.0 / self.F_err
        if beta is not None:
            p, chi2 = _glm(self._design(beta), y, w)
            return beta, p, chi2
        lo, hi = np.log(self.beta_bounds)
        grid = np.linspace(lo, hi, 60)
        chis = [_glm(self._design(math.exp(g)), y, w)[1] for g in grid]
        k = int(np.argmin(chis))
        a, b = grid[max(k - 1, 0)], grid[min(k + 1, len(grid) - 1)]
        res = optimize.minimize_scalar(lambda g: _glm(self._design(math.exp(g)), y, w)[1],
                                       bounds=(a, b), method="bounded",
                                       options={"xatol": 1e-10})
        beta = math.exp(res.x)
        p, chi2 = _glm(self._design(beta), y, w)
        return beta, p, chi2

    def run(self) -> "FlowCurve":
        r = self.results
        F0 = float(np.mean(self.F))
        y = self.F - F0
        beta, p, chi2 = self._solve(y, self.beta_fixed)
        k = len(self.sizes)
        Fc, B = p[:k] + F0, p[k]
        r.beta = float(beta)
        r.beta_fixed = self.beta_fixed is not None
        r.chi2 = chi2
        r.dof = int(len(y) - k - 1 - (0 if r.beta_fixed else 1))
        if B <= 0:
            A = math.nan
        else:
            A = B ** (-beta)
        # covariance from the Jacobian of the model (params: F_c..., B, [beta])
        e = 1.0 / beta
        vb = self.v**e
        J = self._design(beta)
        if not r.beta_fixed:
            driven = self.v > 0
            log_v = np.log(np.where(driven, self.v, 1.0))  # v^e log v -> 0 at v = 0
            J = np.column_stack([J, -B * vb * np.where(driven, log_v, 0.0) / beta**2])
        cov = _cov_from_jac(J / self.F_err[:, None])
        if self.errors == "bootstrap":
            rng = as_rng(self.seed)
            fit = (J[:, : k + 1] @ p)
            Yb = fit[None, :] + self.F_err[None, :] * rng.standard_normal((self.n_boot, len(y)))
            w = 1.0 / self.F_err
            if r.beta_fixed:
                betas = np.full(self.n_boot, beta)
            else:
                lo, hi = np.log(self.beta_bounds)
                grid = np.linspace(lo, hi, 400)
                betas = np.exp(_profile_min(lambda g: self._design(math.exp(g)), grid, Yb, w))
            reps = []
            for bb, yb in zip(betas, Yb):
                pb, _ = _glm(self._design(bb), yb, w)
                reps.append(np.concatenate([pb, [] if r.beta_fixed else [bb]]))
            reps = np.array(reps)
            cov = np.cov(reps, rowvar=False)
            r.boot = reps
        perr = np.sqrt(np.diag(cov))
        r.error_method = self.errors
        r.beta_err = 0.0 if r.beta_fixed else float(perr[k + 1])
        # A = B^-beta: propagate through (B, beta)
        if np.isfinite(A):
            g = np.zeros(len(perr))
            g[k] = -beta * A / B
            if not r.beta_fixed:
                g[k + 1] = -A * math.log(B)
            r.A = float(A)
            r.A_err = float(math.sqrt(max(g @ cov @ g, 0.0)))
        else:
            r.A, r.A_err = math.nan, math.nan
        r.F_c = {int(n): float(Fc[i]) for i, n in enumerate(self.sizes)}
        r.F_c_err = {int(n): float(perr[i]) for i, n in enumerate(self.sizes)}
        r.F_c_cov = cov[:k, :k]
        r.F_c_table = pd.DataFrame({"N": self.sizes.astype(int), "F_c": Fc, "F_c_err": perr[:k]})
        if k >= 3:
            self._finite_size(Fc - F0, cov[:k, :k], F0)
        self._done = True
        return self

    # -- finite size ----------------------------------------------------------------------
    def _fss_solve(self, y: np.ndarray, L: np.ndarray):
        """GLS fit of y = c + a N^-w over w; returns (w, [c, a], chi2)."""
        Ns = self.sizes.astype(float)

        def chi(w):
            X = np.column_stack([np.ones_like(Ns), Ns ** (-w)])
            return _glm(X, y, L)

        grid = np.linspace(0.01, 3.0, 120)
        chis = [chi(w)[1] for w in grid]
        j = int(np.argmin(chis))
        a, b = grid[max(j - 1, 0)], grid[min(j + 1, len(grid) - 1)]
        res = optimize.minimize_scalar(lambda w: chi(w)[1], bounds=(a, b), method="bounded",
                                       options={"xatol": 1e-10})
        w = float(res.x)
        p, c2 = chi(w)
        return w, p, c2

    def _finite_size(self, y: np.ndarray, cov: np.ndarray, F0: float) -> None:
        r = self.results
        Ns = self.sizes.astype(float)
        # whitening matrix L with L^T L = cov^-1
        try:
            Linv = np.linalg.cholesky(cov)
            L = np.linalg.inv(Linv)
        except np.linalg.LinAlgError:
            L = 1.0 / np.sqrt(np.diag(cov))
        w, p, c2 = self._fss_solve(y, L)
        c, a = p
        J = np.column_stack([np.ones_like(Ns), Ns ** (-w), -a * np.log(Ns) * Ns ** (-w)])
        pc = _cov_from_jac(L @ J if L.ndim == 2 else J * L[:, None])
        r.F_c_inf = float(c + F0)
        r.F_c_inf_err = float(math.sqrt(pc[0, 0]))
        r.fss_amplitude = float(a)
        r.fss_exponent = w
        r.fss_exponent_err = float(math.sqrt(pc[2, 2]))
        r.nu = 1.0 / (self.d * w)
        r.nu_err = r.nu * r.fss_exponent_err / w
        r.fss_chi2 = c2
        # Monte Carlo over the correlated F_c (profiled grid search, vectorised)
        rng = as_rng(None if self.seed is None else self.seed + 1)
        draws = rng.multivariate_normal(y, cov, size=self.n_mc)
        grid = np.linspace(0.005, 3.0, 600)
        wb = _profile_min(lambda w_: np.column_stack([np.ones_like(Ns), Ns ** (-w_)]),
                          grid, draws, L)
        nus = 1.0 / (self.d * wb)
        r.nu_mc = nus
        r.nu_err_mc = float(np.std(nus, ddof=1))

    # -- plots --------------------------------------------------------------------------
    def plot(self, ax=None):
        """``v`` against ``F - F_c(N)`` (log-log) per N with the common Herschel–Bulkley law."""
        self._require_run()
        ax = get_axis(ax)
        r = self.results
        for n in self.sizes:
            m = (self.N == n) & (self.v > 0)  # a quasistatic point sits at F - F_c ~ 0, v = 0
            x = self.F[m] - r.F_c[int(n)]
            ax.errorbar(x, self.v[m], xerr=self.F_err[m], fmt="o", ms=4, label=f"N={int(n)}")
        xs = (self.F - np.array([r.F_c[int(n)] for n in self.N]))[self.v > 0]
        xs = xs[xs > 0]
        if len(xs) and np.isfinite(r.A):
            g = np.geomspace(xs.min(), xs.max(), 50)
            ax.plot(g, r.A * g**r.beta, "k-", gid="quote:beta", label=quote("beta", r.beta, r.beta_err))
        ax.set_xscale("log")
        ax.set_yscale("log")
        ax.set_xlabel(axis_label(r"$\langle F\rangle - F_c(N)$", "force"))
        ax.set_ylabel(axis_label("v", "speed"))
        ax.legend(fontsize="small")
        return ax

    def plot_fss(self, ax=None):
        """``F_c(N)`` against ``N^(-1/(d nu))`` with the finite-size fit (needs >= 3 sizes)."""
        self._require_run()
        ax = get_axis(ax)
        r = self.results
        t = r.F_c_table
        if not hasattr(r, "nu"):
            ax.errorbar(t.N, t.F_c, yerr=t.F_c_err, fmt="o")
            ax.set_xscale("log")
            ax.set_xlabel(axis_label("N", "cells"))
        else:
            x = t.N.to_numpy(float) ** (-r.fss_exponent)
            ax.errorbar(x, t.F_c, yerr=t.F_c_err, fmt="o")
            g = np.linspace(0, x.max() * 1.05, 50)
            ax.plot(g, r.F_c_inf + r.fss_amplitude * g, "k-", gid="quote:nu,F_c_inf",
                    label=f"{quote('nu', r.nu, r.nu_err)}, {quote('F_c_inf', r.F_c_inf, r.F_c_inf_err)}")
            ax.set_xlabel(axis_label(r"$N^{-1/(d\nu)}$", "dimensionless"))
            ax.legend(fontsize="small")
        ax.set_ylabel(axis_label(r"$F_c(N)$", "force"))
        return ax

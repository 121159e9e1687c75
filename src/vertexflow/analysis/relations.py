"""Scaling relations between the exponents (MODEL.md measurement 8), with error propagation."""

from __future__ import annotations

import math
from typing import Callable, Mapping, Sequence

import numpy as np
import pandas as pd

from ._base import AnalysisBase, as_rng, axis_label, get_axis, round_to_error, round_value, to_markdown_table

__all__ = ["ScalingRelations", "verdict"]

_NAMES = ("tau", "theta", "d_f", "z", "z_over_df", "beta", "nu")
#: Two sides further apart than this many combined standard errors: the relation is violated.
VIOLATED_SIGMA = 3.0


def verdict(deviation: float, n_sigma: float = 2.0) -> str:
    """The words for a deviation between the two sides of a relation, in combined standard
    errors: ``consistent`` below ``n_sigma``, ``tension`` up to ``VIOLATED_SIGMA``, ``violated``
    beyond (``"violated: 26 sigma"``)."""
    if not math.isfinite(deviation):
        return "no direct measurement"
    word = "consistent" if deviation < n_sigma else "tension" if deviation <= VIOLATED_SIGMA else "violated"
    return f"{word}: {deviation:.1f} sigma" if deviation < 10 else f"{word}: {deviation:.0f} sigma"


class ScalingRelations(AnalysisBase):
    """Evaluate ``tau = 2 - theta/(1+theta) d/d_f``, ``beta = 1 + z/(d - d_f)``,
    ``nu = 1/(d - d_f)`` from measured exponents and compare with direct measurements.

    Parameters
    ----------
    tau, theta, d_f, z, beta, nu, z_over_df : (value, err) or None
        Measured exponents with one-standard-deviation errors; None (or a value or error that
        is not finite) where not measured. A relation is evaluated only when every one of its
        inputs is measured; otherwise its row says which is not ("not evaluated: d_f not
        measured"). When ``z`` is None but ``z_over_df`` and ``d_f`` are given, ``z = (z/d_f) d_f`` is
        derived (a row of the table) and used in the beta relation *as a function of the
        base quantities*, so that the correlation through ``d_f`` is kept.
    d : int
        Dimension (2).
    cov : mapping (name_a, name_b) -> covariance, optional
        Extra covariances between inputs (symmetric; diagonal entries override ``err**2``).
    samples : mapping name -> array (n_samples,), optional
        Paired bootstrap samples of some inputs (same length and order for all names given,
        e.g. ``d_f`` and ``z_over_df`` bootstrapped together). They define the covariance of
        those inputs for the linear propagation, and when every input of a relation has
        samples, its Monte Carlo uses them directly instead of Gaussian draws.
    n_mc : int
        Gaussian Monte Carlo draws.

    Propagation: linear (gradient by central differences, ``g^T Sigma g``) and Monte Carlo
    (standard deviation of the relation over draws; the 16-84 % interval is also reported,
    since e.g. ``1/(d - d_f)`` is skewed when ``d_f`` is near ``d``).

    Results
    -------
    table (DataFrame, one row per relation, evaluated or not: quantity, relation, inputs,
    status (``evaluated`` or ``not evaluated: <input> not measured``), predicted,
    predicted_err_linear, predicted_err_mc, mc_median, mc_lo, mc_hi, mc_method, measured,
    measured_err, deviation_sigma, consistent, verdict (in words: ``consistent: 0.8 sigma``,
    ``tension: 2.4 sigma``, ``violated: 26 sigma`` beyond ``VIOLATED_SIGMA``, ``no direct
    measurement``, or why it was not evaluated)), cov (DataFrame, input covariance).
    """

    def __init__(self, tau=None, theta=None, d_f=None, z=None, beta=None, nu=None,
                 z_over_df=None, *, d: int = 2, cov: Mapping | None = None,
                 samples: Mapping[str, np.ndarray] | None = None, n_mc: int = 20000,
                 n_sigma: float = 2.0, seed: int | None = 0):
        super().__init__()
        given = dict(tau=tau, theta=theta, d_f=d_f, z=z, beta=beta, nu=nu, z_over_df=z_over_df)
        self.values: dict[str, tuple[float, float]] = {}
        for k, v in given.items():
            if v is None:
                continue
            val, err = (float(v[0]), float(v[1])) if np.ndim(v) else (float(v), 0.0)
            if math.isfinite(val) and math.isfinite(err):  # an error that is not finite: not measured
                self.values[k] = (val, err)
        self.d = d
        self.samples = {k: np.asarray(s, float).ravel() for k, s in (samples or {}).items()
                        if k in self.values}
        lens = {len(s) for s in self.samples.values()}
        if len(lens) > 1:
            raise ValueError("paired samples must all have the same length")
        self.extra_cov = dict(cov or {})
        self.n_mc = int(n_mc)
        self.n_sigma = float(n_sigma)
        self.seed = seed

    def _covariance(self) -> tuple[list[str], np.ndarray]:
        names = [n for n in _NAMES if n in self.values]
        S = np.diag([self.values[n][1] ** 2 for n in names])
        idx = {n: i for i, n in enumerate(names)}
        sn = [n for n in names if n in self.samples]
        if len(sn) >= 1:
            M = np.vstack([self.samples[n] for n in sn])
            C = np.atleast_2d(np.cov(M))
            for a, na in enumerate(sn):
                for b, nb in enumerate(sn):
                    if a != b:
                        S[idx[na], idx[nb]] = C[a, b]
        for (na, nb), c in self.extra_cov.items():
            if na in idx and nb in idx:
                S[idx[na], idx[nb]] = S[idx[nb], idx[na]] = float(c)
        return names, S

    def _relations(self) -> list[tuple[str, str, Sequence[str], Callable]]:
        """Every relation, whether or not its inputs are measured (``run`` says which are not)."""
        d = self.d
        have = self.values
        rel = []
        if "z" not in have:
            rel.append(("z", "z = (z/d_f) d_f", ("z_over_df", "d_f"),
                        lambda p: p["z_over_df"] * p["d_f"]))
        rel.append(("tau", "tau = 2 - theta/(1+theta) d/d_f", ("theta", "d_f"),
                    lambda p: 2.0 - p["theta"] / (1.0 + p["theta"]) * d / p["d_f"]))
        if "z" in have:
            rel.append(("beta", "beta = 1 + z/(d - d_f)", ("z", "d_f"),
                        lambda p: 1.0 + p["z"] / (d - p["d_f"])))
        else:
            rel.append(("beta", "beta = 1 + (z/d_f) d_f/(d - d_f)", ("z_over_df", "d_f"),
                        lambda p: 1.0 + p["z_over_df"] * p["d_f"] / (d - p["d_f"])))
        rel.append(("nu", "nu = 1/(d - d_f)", ("d_f",), lambda p: 1.0 / (d - p["d_f"])))
        return rel

    @staticmethod
    def linear_error(f: Callable, mean: Mapping[str, float], names: Sequence[str],
                     cov: np.ndarray) -> float:
        """Linear propagation ``sqrt(g^T cov g)``, ``g`` by central differences of ``f``."""
        g = np.zeros(len(names))
        for i, n in enumerate(names):
            h = 1e-6 * max(abs(mean[n]), math.sqrt(max(cov[i, i], 0.0)), 1e-12)
            up, dn = dict(mean), dict(mean)
            up[n] += h
            dn[n] -= h
            g[i] = (f(up) - f(dn)) / (2 * h)
        return float(math.sqrt(max(g @ cov @ g, 0.0)))

    def run(self) -> "ScalingRelations":
        r = self.results
        names, S = self._covariance()
        idx = {n: i for i, n in enumerate(names)}
        mean = {n: self.values[n][0] for n in names}
        rng = as_rng(self.seed)
        rows = []
        for qty, text, inputs, f in self._relations():
            missing = [n for n in inputs if n not in self.values]
            row = dict(quantity=qty, relation=text, inputs=", ".join(inputs), status="evaluated",
                       predicted=math.nan, predicted_err_linear=math.nan, predicted_err_mc=math.nan,
                       mc_median=math.nan, mc_lo=math.nan, mc_hi=math.nan, mc_method="none",
                       measured=math.nan, measured_err=math.nan, deviation_sigma=math.nan,
                       consistent=math.nan, verdict="")
            if qty in self.values:
                row.update(measured=self.values[qty][0], measured_err=self.values[qty][1])
            if missing:
                row["status"] = row["verdict"] = f"not evaluated: {' and '.join(missing)} not measured"
                rows.append(row)
                continue
            ii = [idx[n] for n in inputs]
            sub = S[np.ix_(ii, ii)]
            pred = float(f(mean))
            lin = self.linear_error(f, mean, inputs, sub)
            if all(n in self.samples for n in inputs):
                draws = {n: self.samples[n] for n in inputs}
                method = "bootstrap samples"
            else:
                x = rng.multivariate_normal([mean[n] for n in inputs], sub, size=self.n_mc,
                                            method="eigh")
                draws = {n: x[:, j] for j, n in enumerate(inputs)}
                method = "gaussian"
            with np.errstate(divide="ignore", invalid="ignore"):
                y = np.asarray(f(draws), float)
            y = y[np.isfinite(y)]
            lo, med, hi = np.percentile(y, [15.865, 50, 84.135]) if len(y) else (math.nan,) * 3
            row.update(predicted=pred, predicted_err_linear=lin,
                       predicted_err_mc=float(np.std(y, ddof=1)) if len(y) > 1 else math.nan,
                       mc_median=float(med), mc_lo=float(lo), mc_hi=float(hi), mc_method=method)
            if qty in self.values:
                mv, me = self.values[qty]
                comb = math.sqrt(me**2 + lin**2)
                if comb > 0:
                    row["deviation_sigma"] = abs(pred - mv) / comb
                    row["consistent"] = bool(row["deviation_sigma"] < self.n_sigma)
            if math.isfinite(lin) and lin > abs(pred):
                row["verdict"] = "not tested: the prediction's error exceeds its value"
            else:
                row["verdict"] = verdict(row["deviation_sigma"], self.n_sigma)
            rows.append(row)
        r.table = pd.DataFrame(rows)
        r.cov = pd.DataFrame(S, index=names, columns=names)
        r.inputs = dict(self.values)
        self._done = True
        return self

    def to_markdown(self) -> str:
        """The table as Markdown: relation, predicted ± linear error, Monte Carlo median and
        68 % interval, measured value, and the verdict in words, every number rounded to its
        error (``round_to_error``). A relation not evaluated says which input is not measured;
        a prediction whose error exceeds its value is not shown as a number."""
        self._require_run()
        rows = []
        for t in self.results.table.itertuples():
            meas = round_to_error(t.measured, t.measured_err) if math.isfinite(t.measured) else "—"
            if t.status != "evaluated":
                rows.append([t.quantity, t.relation, "—", "—", meas, t.verdict])
                continue
            if math.isfinite(t.predicted_err_linear) and t.predicted_err_linear > abs(t.predicted):
                pred = mc = "not fixed (error exceeds value)"
            else:
                pred = round_to_error(t.predicted, t.predicted_err_linear)
                # the interval's half-width sets the place (the draws' standard deviation can be
                # dominated by a far tail, as for 1/(d - d_f))
                e = 0.5 * (t.mc_hi - t.mc_lo) if math.isfinite(t.mc_hi - t.mc_lo) else t.predicted_err_linear
                mc = (f"{round_value(t.mc_median, e)} [{round_value(t.mc_lo, e)}, {round_value(t.mc_hi, e)}]"
                      if math.isfinite(t.mc_median) else "—")
            rows.append([t.quantity, t.relation, pred, mc, meas, t.verdict])
        return to_markdown_table(
            rows, ["quantity", "relation", "predicted ± linear err", "MC median [16 %, 84 %]",
                   "measured", "verdict"], align=["l", "l", "r", "r", "r", "l"])

    def plot(self, ax=None):
        """Predicted (from the relation) and measured values side by side, with errors."""
        self._require_run()
        ax = get_axis(ax)
        t = self.results.table
        t = t[t.status == "evaluated"].reset_index(drop=True)
        x = np.arange(len(t))
        ax.errorbar(x - 0.1, t.predicted, yerr=t.predicted_err_linear, fmt="o", label="relation")
        ax.errorbar(x + 0.1, t.measured, yerr=t.measured_err, fmt="s", label="measured")
        ax.set_xticks(x, t.quantity)
        ax.set_xlabel("exponent")
        ax.set_ylabel(axis_label("value", "dimensionless"))
        ax.legend(fontsize="small")
        return ax

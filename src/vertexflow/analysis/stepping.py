"""The time-stepping section of a study's report: do adaptive steps give the fixed steps' physics?

A study that takes adaptive steps repeats some of its runs at fixed steps, same seed and all
(``study.split_pairs``: the *pairs*). :func:`time_stepping` sets, for every quantity the
report measures, the adaptive value against the fixed one, their difference with its error,
and the statistical error the study reports for that quantity:

* at each ``(N, v)`` that has pairs: the steady ``<F>`` and the T1 rate (of the T1s that are
  not flip-backs where the runs count them), the mean of all adaptive runs there against the
  mean of the fixed twins (two ensembles: the twins part within a few avalanches, see
  ``_ensembles``), and ``tau``, ``z/d_f`` and ``theta`` measured on the paired adaptive runs
  and on their fixed twins alone, with the study's ``delta_t``, ``xmin`` and pseudo-gap window
  (difference error: the two bootstrap errors combined);
* for the quantities of the whole study (``tau``, ``z/d_f``, ``d_f``, ``theta``, ``beta``,
  ``F_c(N)``, ``nu``, ...): the study analysed again with every paired adaptive run replaced by
  its fixed twin, with the same ``delta_t`` and ``xmin`` (a *substitution*). Its difference has
  no error of its own (the two analyses share most of their runs); it is set against the
  study's statistical error.

A difference is *resolved* when it exceeds twice its error (paired rows) and *beyond the study*
when it also exceeds the statistical error the study reports for the quantity (substitution
rows: when it exceeds that error). For a quantity beyond the study the headline table takes the
substituted value, the one of the fixed-step runs, and says so in its notes. A flow point
``<F>`` beyond the study takes the fixed twins' value in the ``flow_points`` table, and the
flow curve is fitted again with it (*flow curve* rows); a flow-curve quantity that this moves
beyond its error takes the refitted value.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Sequence

import numpy as np
import pandas as pd

from ._base import round_error, round_to_error, round_value

__all__ = ["TimeStepping", "time_stepping"]

#: Quantities of the whole study compared by substitution, in the order they are shown (and
#: ``F_c(N)`` of every size); a quantity the study does not measure gets a row that says so.
STUDY_QUANTITIES = ("tau", "z_over_df", "d_f", "d_f_collapse", "theta", "beta", "beta_qs", "nu", "F_c_inf")
#: Quantities measured on the paired runs of one (N, v) alone.
GROUP_FITS = ("tau", "z_over_df", "theta")


@dataclass
class TimeStepping:
    """``table`` (DataFrame: quantity, where, pairs, adaptive, adaptive_err, fixed, fixed_err,
    difference, difference_err, study_err, verdict), ``markdown`` and ``beyond`` (the
    quantities whose difference exceeds what the study resolves)."""

    table: pd.DataFrame
    markdown: str
    beyond: list[str] = field(default_factory=list)


def _ensembles(quantity: str, where: str, adaptive: Sequence[tuple], fixed: Sequence[tuple],
               study_err: float) -> dict:
    """A row comparing one quantity of the adaptive runs of one (N, v) (all of them) with that of
    the fixed-step twins: ``adaptive`` and ``fixed`` are (value, error) per run.

    The twins part within a few avalanches (the dynamics is chaotic; measured on the paper
    study, the steady ``F(t)`` of twin and partner correlate by -0.14 to 0.63), so in the steady
    window they are realisations of two ensembles, not one run twice: the row compares the two
    ensembles' means. Each mean's error is the spread over its runs over sqrt(runs); the fixed
    twins are few, so theirs is no less than the adaptive runs' spread over sqrt(twins), nor
    than their own errors combined. ``study_err`` (NaN: the adaptive mean's error) is the
    statistical error the study reports."""
    def mean(rows):
        x = np.array([r[0] for r in rows], float)
        e = np.array([r[1] for r in rows], float)
        ok = np.isfinite(x)
        x, e = x[ok], e[ok]
        if not len(x):
            return math.nan, math.nan, math.nan
        own = float(np.sqrt(np.nansum(e ** 2)) / len(x))
        spread = float(np.std(x, ddof=1)) if len(x) >= 2 else math.nan
        return float(x.mean()), own, spread

    a, a_own, s_a = mean(adaptive)
    f, f_own, s_f = mean(fixed)
    n_a = sum(1 for r in adaptive if np.isfinite(r[0]))
    n_f = sum(1 for r in fixed if np.isfinite(r[0]))
    a_err = s_a / math.sqrt(n_a) if np.isfinite(s_a) else a_own
    spread = s_a if np.isfinite(s_a) else s_f
    bounds = [f_own] + [x / math.sqrt(n_f) for x in (spread, s_f) if n_f and np.isfinite(x)]
    bounds = [x for x in bounds if np.isfinite(x)]
    f_err = max(bounds) if bounds else math.nan
    return dict(quantity=quantity, where=where, pairs=n_f, adaptive=a, adaptive_err=a_err, fixed=f, fixed_err=f_err,
                difference=a - f, difference_err=float(math.hypot(a_err, f_err)),
                study_err=study_err if np.isfinite(study_err) else a_err)


def _rate(d, rearranging: bool = False) -> tuple[float, float]:
    """The steady T1 rate of a run (per time unit) and its Poisson error: of all T1s, or with
    ``rearranging`` of those that are not flip-backs (NaN where the run does not say)."""
    t1 = d.t1_steady
    if not t1 or not t1.get("time"):
        return math.nan, math.nan
    n = t1["n"]
    if rearranging:
        if "flip_backs" not in t1:
            return math.nan, math.nan
        n = n - t1["flip_backs"]
    return n / t1["time"], math.sqrt(max(n, 1)) / t1["time"]


def _group_fits(data: Sequence, dt: float, xmin, window, n_boot: int, seed) -> dict:
    """tau, z/d_f and theta of one set of runs of one (N, v), with the study's choices."""
    from .avalanches import Avalanches
    from .durations import DurationScaling
    from .powerlaw_fit import PowerLawFit
    from .pseudogap import BondHistogram, PseudoGap
    from .report import FIT_ERRORS

    out = {}
    r0 = data[0]
    av = Avalanches([d.time for d in data], [d.F for d in data], r0.n_cells, r0.kappa, dt).run().results
    try:
        p = PowerLawFit(av.sizes, xmin=xmin, n_boot=n_boot, seed=seed, compare=False).run().results
        out["tau"] = (p.tau, p.tau_err)
    except FIT_ERRORS:
        pass
    try:
        ds = DurationScaling(av.sizes, av.durations, smin=xmin, n_boot=n_boot, seed=seed).run().results
        out["z_over_df"] = (ds.z_over_df, ds.z_over_df_err)
    except FIT_ERRORS:
        pass
    if window is not None:
        h = BondHistogram.concat([d.bond_hist for d in data if d.bond_hist.n_samples])
        if h.n_samples:
            try:
                g = PseudoGap(h, window[0], window[1], n_boot=n_boot, seed=seed).run().results
                out["theta"] = (g.theta, g.theta_err)
            except FIT_ERRORS:
                pass
    return out


def _verdict(diff: float, err: float, study: float) -> str:
    if not np.isfinite(diff):
        return "not measured"  # a fit the pairs alone cannot make
    resolved = np.isfinite(err) and abs(diff) > 2 * err
    beyond_study = np.isfinite(study) and abs(diff) > study
    if resolved and beyond_study:
        return "beyond the study"
    if resolved:
        return "resolved, within the study's error"
    return "not resolved"


def time_stepping(rep, main: Sequence, pairs: Sequence[tuple], options) -> TimeStepping:
    """The time-stepping comparison of a study: ``rep`` the main ``Report`` (of the reduced
    ``main`` runs, adaptive where pairs exist), ``pairs`` the (adaptive, fixed) digests,
    ``options`` the main ``AnalysisOptions``. Substituted values of quantities beyond the
    study replace their headline rows in ``rep`` (with a note)."""
    from dataclasses import replace

    from .report import FIT_ERRORS, analyze_runs, block_mean, reduce_run_data

    opt = options
    by_label = {d.label: d for d in main}
    fixed_of: dict[str, object] = {}
    groups: dict[tuple[int, float], list[tuple]] = {}
    for a, f in pairs:
        da = by_label.get(a.name) or reduce_run_data(a.run_data())
        df = reduce_run_data(f.run_data(), opt.steady_from, opt.steady_factor)
        fixed_of[da.label] = df
        groups.setdefault((da.n_cells, da.v), []).append((da, df))
    rows = []
    fixed_F: dict[tuple[int, float], tuple[float, float, int]] = {}  # the fixed twins' <F> of each (N, v)
    flow = rep.tables.get("flow_points")
    dt = rep.choices.get("dt_sample")
    xmin = rep.choices.get("xmin")
    window = rep.choices.get("pseudogap_window")
    for (n, v), ps in sorted(groups.items()):
        where = f"N = {n}, v = {v:g}"
        group = [d for d in main if (d.n_cells, d.v) == (n, v)]
        twins = [f for _, f in ps]
        study = math.nan
        if flow is not None and len(flow):
            sel = flow[(flow.n_cells == n) & (flow.v == v)]
            study = float(sel.F_err.iloc[0]) if len(sel) else math.nan
        row = _ensembles("<F>", where, [block_mean(d.F) for d in group], [block_mean(f.F) for f in twins], study)
        rows.append(row)
        fixed_F[(n, v)] = (row["fixed"], row["fixed_err"], len(twins))
        # Flip-backs (a T1 undone by the next T1 of its four cells) rearrange nothing, and how
        # many a four-fold vertex makes depends on the step: compare the T1s that are not
        # flip-backs where every run counts them, all T1s otherwise (and say which).
        rearranging = all("flip_backs" in (d.t1_steady or {}) for d in [*group, *twins])
        label = ("T1 rate without flip-backs (per time unit)" if rearranging
                 else "T1 rate, flip-backs included (per time unit)")
        ra = [_rate(d, rearranging) for d in group]
        rows.append(_ensembles(label, where, ra, [_rate(f, rearranging) for f in twins], math.nan))
        if v > 0 and dt is not None and np.isfinite(dt):
            nb = min(opt.n_boot, 100)
            fa_fits = _group_fits([a for a, _ in ps], dt, xmin, window, nb, opt.seed)
            ff_fits = _group_fits([f for _, f in ps], dt, xmin, window, nb, opt.seed)
        else:
            fa_fits = ff_fits = {}
        for q in GROUP_FITS:
            nan = (math.nan, math.nan)
            (va, sa), (vf, sf) = fa_fits.get(q, nan), ff_fits.get(q, nan)
            st = rep.get(q)
            rows.append(dict(quantity=q, where=where, pairs=len(ps), adaptive=va, adaptive_err=sa, fixed=vf,
                             fixed_err=sf, difference=va - vf, difference_err=float(math.hypot(sa, sf)),
                             study_err=st[1] if st else math.nan))
    # The whole study again with the fixed twins in place of their adaptive runs.
    sub = [fixed_of.get(d.label, d) for d in main]
    sub_rep = None
    try:
        sub_opt = replace(opt, dt_sample=dt if dt is not None and np.isfinite(dt) else None, dt_values=None,
                          xmin=xmin, n_boot=min(opt.n_boot, 50))
        sub_rep = analyze_runs(sub, sub_opt)
        import matplotlib.pyplot as plt

        for fig in sub_rep.figures.values():  # only its numbers are used: its figures are never drawn
            plt.close(fig)
    except FIT_ERRORS:
        sub_rep = None
    # Every quantity the study reports, measured or not (a row says which).
    names = list(STUDY_QUANTITIES)
    sizes = sorted({d.n_cells for d in main if d.v > 0})
    names += [f"F_c(N={n})" for n in sizes]
    names += sorted(r["name"] for r in rep.exponents_rows if r["name"].startswith("F_c(N=") and r["name"] not in names)
    n_sub = sum(1 for d in main if d.label in fixed_of)
    for q in names:
        a = rep.get(q) or (math.nan, math.nan)
        f = (sub_rep.get(q) if sub_rep is not None else None) or (math.nan, math.nan)
        rows.append(dict(quantity=q, where=f"study, {n_sub} of {len(main)} runs substituted", pairs=n_sub,
                         adaptive=a[0], adaptive_err=a[1], fixed=f[0], fixed_err=f[1], difference=a[0] - f[0],
                         difference_err=math.nan, study_err=a[1]))
    table = pd.DataFrame(rows, columns=["quantity", "where", "pairs", "adaptive", "adaptive_err", "fixed", "fixed_err",
                                        "difference", "difference_err", "study_err"])
    verdicts = []
    for r in table.itertuples():
        if r.where.startswith("study"):
            if not np.isfinite(r.difference):
                verdicts.append("not measured" + ("" if np.isfinite(r.adaptive) else " by the study"))
            else:
                verdicts.append("beyond the study" if np.isfinite(r.study_err) and abs(r.difference) > r.study_err
                                else "within the study's error")
        else:
            verdicts.append(_verdict(r.difference, r.difference_err, r.study_err))
    table["verdict"] = verdicts
    # Where the step moves a flow point beyond its error, the flow curve takes the fixed-step
    # value of that point, and is fitted again.
    moved = [(n, v) for (n, v) in fixed_F if any(
        (r.quantity == "<F>") and (r.where == f"N = {n}, v = {v:g}") and r.verdict == "beyond the study"
        for r in table.itertuples())]
    refit_rows, refit = _refit_flow(rep, fixed_F, moved, opt) if moved else ([], None)
    if refit_rows:
        table = pd.concat([table, pd.DataFrame(refit_rows)], ignore_index=True)
    beyond = sorted({r.quantity for r in table.itertuples() if r.verdict == "beyond the study"})
    # Where the step moves a quantity of the study beyond its error, the fixed runs give it.
    for row in rep.exponents_rows:
        sel = table[(table.quantity == row["name"]) & table["where"].str.startswith("study")]
        if len(sel) and sel.verdict.iloc[0] == "beyond the study" and sub_rep is not None:
            f = sub_rep.get(row["name"])
            note = (f"adaptive steps gave {round_to_error(row['value'], row['err'])}, beyond the study's error: the "
                    "value with the fixed-step twins in place of their adaptive runs")
            row.update(value=f[0], err=f[1], notes=(row["notes"] + "; " if row["notes"] else "") + note)
    for row in rep.exponents_rows:  # and a flow-curve quantity moved by the fixed-step flow points
        sel = table[(table.quantity == row["name"]) & table["where"].str.startswith("flow curve")]
        if len(sel) and sel.verdict.iloc[0] == "beyond the study" and refit is not None:
            note = (f"{round_to_error(row['value'], row['err'])} with the adaptive flow points: the fit with the "
                    "fixed-step <F> where the adaptive one is beyond the study")
            row.update(value=sel.fixed.iloc[0], err=sel.fixed_err.iloc[0],
                       notes=(row["notes"] + "; " if row["notes"] else "") + note)
    return TimeStepping(table, _markdown(table, len(pairs)), beyond)


FLOW_QUANTITIES = ("beta", "nu", "F_c_inf")


def _refit_flow(rep, fixed_F: dict, moved: list, opt) -> tuple[list[dict], object]:
    """Put the fixed twins' ``<F>`` in place of the adaptive flow points in ``moved`` (the
    report's ``flow_points`` table gains a ``source`` column), fit the flow curve again, and
    return rows comparing its quantities with the headline ones (and the fit, or None)."""
    from .flow_curve import FlowCurve
    from .report import FIT_ERRORS

    flow = rep.tables["flow_points"].copy()
    if "source" not in flow:
        flow["source"] = "adaptive runs"
    for n, v in moved:
        m, e, k = fixed_F[(n, v)]
        sel = (flow.n_cells == n) & (flow.v == v)
        flow.loc[sel, "F_mean"] = m
        flow.loc[sel, "F_err"] = e
        flow.loc[sel, "source"] = f"fixed-step twins ({k})"
    rep.tables["flow_points"] = flow
    if rep.get("beta") is None:
        return [], None  # no flow curve was fitted: there is nothing to fit again
    pts = flow[flow.v > 0].reset_index(drop=True)
    try:
        fc = FlowCurve(pts.v, pts.F_mean, pts.F_err, pts.n_cells, d=opt.d, seed=opt.seed).run()
    except FIT_ERRORS:
        return [], None
    c = fc.results
    values = {"beta": (c.beta, c.beta_err)}
    if hasattr(c, "nu"):
        values.update(nu=(c.nu, c.nu_err), F_c_inf=(c.F_c_inf, c.F_c_inf_err))
    for n, val in c.F_c.items():
        values[f"F_c(N={n})"] = (val, c.F_c_err[n])
    where = "flow curve, fixed-step <F> at " + "; ".join(f"N = {n}, v = {v:g}" for n, v in moved)
    rows = []
    for q, (vf, ef) in values.items():
        a = rep.get(q)
        if a is None:
            continue
        diff = a[0] - vf
        rows.append(dict(quantity=q, where=where, pairs=len(moved), adaptive=a[0], adaptive_err=a[1], fixed=vf,
                         fixed_err=ef, difference=diff, difference_err=math.nan, study_err=a[1],
                         verdict="beyond the study" if abs(diff) > a[1] else "within the study's error"))
    return rows, fc


def _fmt(x: float, e: float | None = None) -> str:
    """``x ± e`` rounded to the error (``_base.round_to_error``); four significant digits
    without one; "—" without a value."""
    if x is None or not np.isfinite(x):
        return "—"
    return round_to_error(x, e)


def _markdown(table: pd.DataFrame, n_pairs: int) -> str:
    lines = [f"{n_pairs} runs were repeated at fixed steps (same seed and all); adaptive minus fixed, next to the "
             "statistical error the study reports for the quantity. At one (N, v), <F> and the T1 rate compare "
             "the mean of all adaptive runs with that of the fixed twins (the twins part within a few avalanches, "
             "so they are two ensembles, not one run twice), and the fits compare the paired runs alone; *study* "
             "rows compare the whole study with every paired adaptive run replaced by its fixed twin (same "
             "delta_t and xmin); *flow curve* rows, the flow curve fitted again with the fixed twins' <F> where "
             "the adaptive one is beyond the study.", "",
             "| quantity | where | adaptive | fixed | difference | study's error | verdict |",
             "| --- | --- | ---: | ---: | ---: | ---: | --- |"]
    for r in table.itertuples():
        # A substitution's difference has no error of its own: it is shown to the place of the
        # study's error, which is what it is set against.
        diff = (_fmt(r.difference, r.difference_err) if np.isfinite(r.difference_err)
                else round_value(r.difference, r.study_err, sign=True))
        lines.append(f"| {r.quantity} | {r.where} | {_fmt(r.adaptive, r.adaptive_err)} | {_fmt(r.fixed, r.fixed_err)} | "
                     f"{diff} | {round_error(r.study_err)} | {r.verdict} |")
    beyond = table[table.verdict == "beyond the study"]
    lines.append("")
    if len(beyond):
        study = beyond[beyond["where"].str.startswith("study")]
        refit = beyond[beyond["where"].str.startswith("flow curve")]
        local = beyond[~beyond["where"].str.startswith("study") & ~beyond["where"].str.startswith("flow curve")]
        if len(local):
            lines.append("**Adaptive steps move " + ", ".join(sorted(set(local.quantity))) + " beyond what the study "
                         "resolves** at " + "; ".join(sorted(set(local["where"]))) + ": the adaptive steps are not "
                         "licensed for " + ("those quantities." if len(set(local.quantity)) > 1 else "that quantity."))
        if len(refit):
            lines.append("With the fixed twins' <F> in the flow curve, " + ", ".join(sorted(set(refit.quantity))) +
                         " move beyond their errors: their headline values are those of that fit.")
        if len(study):
            lines.append("Of the quantities of the whole study, " + ", ".join(sorted(set(study.quantity))) + " move "
                         "beyond their errors when the fixed-step twins replace their adaptive runs: their headline "
                         "values are the fixed-step ones.")
        else:
            lines.append("Every quantity of the whole study stays within its error when the fixed-step twins replace "
                         "their adaptive runs, so its headline value stands.")
    else:
        lines.append("No difference exceeds what the study resolves: the adaptive steps are licensed for every "
                     "quantity compared here.")
    return "\n".join(lines)

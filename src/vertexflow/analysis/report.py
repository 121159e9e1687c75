"""The analysis pipeline on already-loaded arrays: steady state, every measurement, outputs.

:func:`analyze_runs` takes :class:`RunData` records (plain numpy arrays, one per run) and an
:class:`AnalysisOptions`, and returns a :class:`Report` whose :meth:`Report.write` puts the
figures (PNG and PDF), ``exponents.csv``, ``exponents.json`` and ``relations.md`` in a folder.
The command line (:mod:`vertexflow.analysis.cli`) only loads runs and calls this.

Choices and their defaults (all recorded in ``exponents.json`` under ``choices``):

* steady state: samples with ``v t >= steady_from``; by default
  ``steady_from = steady_factor * <F>_late / kappa`` with ``<F>_late`` the mean of ``F`` over the
  second half of the run and ``steady_factor = 2``. Loading from rest raises ``F`` by at most
  ``kappa v t``, so the steady value cannot be reached before ``v t = <F>/kappa``; twice that
  leaves one more loading length for the transient. If that would leave less than a fifth of
  the run, the last fifth is used instead (and the fallback is recorded).
* reference group: the smallest ``v``, and at that ``v`` the largest ``N``; the size
  distribution, durations and pseudo-gap are measured there. Finite-size scaling uses every
  ``N`` at the slowest speed (the quasistatic runs if three or more of their sizes span a
  factor of 4, else the slowest driven speed); the flow curve every (N, v).

What the data cannot fix is not measured (docs/analysis.md, "When a number is not measured"):
a row of the exponents table needs a finite value with a finite, positive error no larger than
the value (``Report.add``); ``d_f`` and the collapse need ``FSS_MIN_SIZES`` sizes spanning
``FSS_MIN_SPAN``; ``theta`` needs ``THETA_MIN_DECADES`` of ``C(l)`` between the T1 floor and the
median bond length, and its error includes its spread over fit windows; a scaling relation is
evaluated only when all its inputs are measured. Each is then in ``Report.skipped`` with the
reason. Two estimators of ``tau`` or ``d_f`` that differ by more than ``DISAGREE_SIGMA``
combined errors are flagged in both rows; :func:`choices_text` says how the numbers were
chosen, in words.
* ``dt_sample``: by default the ``recommended_dt`` of an :meth:`Avalanches.scan` of the
  reference group over ``dt_values`` (default 9 values from the median recording interval to
  256 times it); if no value passes, 4 recording intervals.
* ``xmin``: KS choice of :class:`PowerLawFit` unless given; ``xmax`` none unless given. The
  duration fit uses ``S >= xmin``.
* pseudo-gap window: unless given, chosen from ``C(l)`` itself (``PseudoGap.auto_window``):
  the decade above ``2 t1_ratio l_T1`` (clear of the pile-up that flips leave just above
  ``t1_ratio l_T1``) and below the median bond length over which the local slope of
  ``ln C`` against ``ln l`` varies least; less than a decade if less fits (then noted). With a
  given ``lmin``, ``lmax = 10 lmin`` unless given.
* flow curve: mean ``F`` of each run over its steady state with a block-average error (10
  blocks); runs at the same (N, v) are averaged (error: spread of run means over sqrt(n) with
  three or more runs, else the combined block errors).
"""

from __future__ import annotations

import json
import math
import warnings
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any, Sequence

import numpy as np
import pandas as pd

from ..schema import LOADING_COLUMNS, SHEAR_AS_LOAD_STEP, series_vars
from ..runs.steady import late_mean_onset, steady_state_start
from ._base import (axis_label, jsonable, quote, round_error, round_to_error, sigma_apart, to_markdown_table,
                    unmeasured_reason)

__all__ = ["RunData", "AnalysisOptions", "Report", "analyze_runs", "run_data_from_run", "reduce_run_data",
           "steady_state_start", "block_mean", "summary_markdown", "choices_text", "not_measured_text",
           "FSS_MIN_SIZES", "FSS_MIN_SPAN", "DISAGREE_SIGMA"]

#: d_f (moment ratios) and the collapse need this many sizes at the slowest speed ...
FSS_MIN_SIZES = 3
#: ... spanning at least this factor in N.
FSS_MIN_SPAN = 4.0
#: Two estimators of one exponent further apart than this many combined errors are flagged.
DISAGREE_SIGMA = 2.0
#: The pseudo-gap window must span this many decades of C(l) between the T1 floor and the median.
THETA_MIN_DECADES = 1.0


@dataclass
class RunData:
    """One run as plain arrays.

    time (n,) and F (n,) float64 of the driving phase; vt (n,) the spring displacement
    ``v t`` (default ``v * time``); bond_lengths (n_samples, n_bonds) with bond_time
    (n_samples,): bond lengths recorded just after avalanches, counted per sample on the
    pseudo-gap grid as ``bond_hist`` (a ``BondHistogram``; give it instead of the lengths);
    n_t1 (n,) the cumulative T1 count, when known.

    ``reduce_run_data`` keeps the steady state of a run (``reduced`` then says how it was
    chosen), a coarse loading curve (``coarse``: v t and F) and the T1s of the steady state
    (``t1_steady``); every measurement of :func:`analyze_runs` reads only that reduction, which
    is what a study's digest holds (``vertexflow.study.digest``).
    """

    n_cells: int
    kappa: float
    v: float
    time: np.ndarray
    F: np.ndarray
    vt: np.ndarray | None = None
    bond_lengths: np.ndarray | None = None
    bond_time: np.ndarray | None = None
    l_T1: float | None = None
    label: str = ""
    config: dict = field(default_factory=dict)
    #: A quasistatic run's load steps (columns D, F_before, F_after, n_t1, relax_time); its
    #: ``v`` is 0, ``vt`` the displacement D, and its avalanches those of the load steps.
    load_steps: pd.DataFrame | None = None
    bond_hist: Any = None
    n_t1: np.ndarray | None = None
    reduced: dict | None = None
    coarse: tuple | None = None
    t1_steady: dict | None = None
    #: The time (n,) of every T1 of the run, in order, and whether it is a flip-back (n,) bool
    #: (``topology.flip_backs``: it undoes the last T1 of the same four cells); None if unknown.
    t1_flip_backs: tuple | None = None

    @property
    def quasistatic(self) -> bool:
        return self.load_steps is not None

    def __post_init__(self):
        from .pseudogap import N_COLS, BondHistogram

        self.time = np.asarray(self.time, np.float64)
        self.F = np.asarray(self.F, np.float64)
        self.vt = self.v * self.time if self.vt is None else np.asarray(self.vt, np.float64)
        if self.bond_hist is None:
            if self.bond_lengths is None or np.size(self.bond_lengths) == 0:
                n = 0 if self.bond_lengths is None else int(np.shape(self.bond_lengths)[0])
                self.bond_hist = BondHistogram(np.zeros((n, N_COLS), np.int64))
            else:
                self.bond_hist = BondHistogram.from_lengths(np.asarray(self.bond_lengths))
        if self.bond_time is None:
            self.bond_time = np.zeros(self.bond_hist.n_samples)
        self.bond_time = np.asarray(self.bond_time, np.float64)
        self.bond_lengths = None  # counted: the histogram is what the analysis reads


#: Points of the coarse loading curve that the figures draw (every k-th record and the last).
COARSE_POINTS = 4000


def reduce_run_data(d: RunData, steady_from: float | None = None, steady_factor: float = 2.0) -> RunData:
    """The reduction of ``d`` that every measurement reads: its steady state (by
    ``steady_state_start``), a coarse loading curve and the T1s of the steady state. A run
    already reduced with the same rule is returned as it is; with another rule,
    ``ValueError`` (its transient is gone)."""
    from .pseudogap import BondHistogram

    if d.reduced is not None:
        if (d.reduced.get("steady_from"), d.reduced.get("steady_factor")) != (steady_from, steady_factor):
            raise ValueError(f"{d.label or 'a run'} holds only its steady state by the rule steady_from = "
                             f"{d.reduced.get('steady_from')}, steady_factor = {d.reduced.get('steady_factor')}; "
                             "another rule needs the full run")
        return d
    vts, rule = steady_state_start(d.vt, d.F, d.kappa, steady_from, steady_factor)
    m = d.vt >= vts
    t_start = float(d.time[m][0]) if m.any() else math.inf
    bm = d.bond_time >= t_start if len(d.bond_time) else np.zeros(0, bool)
    step = max(1, len(d.vt) // COARSE_POINTS)
    idx = np.arange(0, len(d.vt), step)
    if len(d.vt) and idx[-1] != len(d.vt) - 1:
        idx = np.append(idx, len(d.vt) - 1)
    t1 = None
    if d.n_t1 is not None and m.sum() >= 2:
        n = np.asarray(d.n_t1)[m]
        t1 = {"n": int(round(float(n[-1] - n[0]))), "time": float(d.time[m][-1] - d.time[m][0])}
        if d.t1_flip_backs is not None:
            # The T1s of the same window (after the first sample, up to the last) that undo the last
            # one of their four cells: their number depends on the step (docs/convergence.md), so
            # the time-stepping section compares the T1s that are not flip-backs.
            tt, back = d.t1_flip_backs
            w = (tt > d.time[m][0]) & (tt <= d.time[m][-1])
            t1["flip_backs"] = int(np.count_nonzero(np.asarray(back)[w]))
    ls = None if d.load_steps is None else d.load_steps[d.load_steps.D >= vts].reset_index(drop=True)
    out = RunData(n_cells=d.n_cells, kappa=d.kappa, v=d.v, time=d.time[m], F=d.F[m], vt=d.vt[m],
                  bond_hist=BondHistogram(d.bond_hist.counts[bm]), bond_time=d.bond_time[bm], l_T1=d.l_T1,
                  label=d.label, config=d.config, load_steps=ls)
    out.reduced = {"vt_start": float(vts), "rule": rule, "n_samples": int(m.sum()), "t_start": t_start,
                   "steady_from": steady_from, "steady_factor": steady_factor}
    out.coarse = (d.vt[idx].copy(), d.F[idx].copy())
    out.t1_steady = t1
    return out


#: A run that tore enters the analysis up to this long before its tear (time units), or one
#: loading length (v t = 1) if that is longer: a tether forms and folds within about 150 time
#: units (measured at N = 100, v = 1e-2: the most-sided cell had 8 sides 174 time units before
#: the fold, 14 just 74 before it), and the tissue before it is a flowing tissue like any other.
#: Leaving torn runs out would keep only the runs that happened to hold together: a bias.
TEAR_MARGIN = 500.0


def censor_time(stop_time: float, v: float) -> float:
    """The time up to which a torn run is analysed: ``TEAR_MARGIN`` before its tear, or one
    loading length (``1/v``) if that is longer."""
    return stop_time - max(TEAR_MARGIN, 1.0 / v) if v > 0 else stop_time - TEAR_MARGIN


def trim_run_data(d: RunData, t_end: float) -> RunData:
    """``d`` (not reduced) cut to the samples at times <= ``t_end``."""
    from dataclasses import replace

    from .pseudogap import BondHistogram

    keep = d.time <= t_end
    bkeep = d.bond_time <= t_end if len(d.bond_time) else np.zeros(0, bool)
    return replace(d, time=d.time[keep], F=d.F[keep], vt=d.vt[keep],
                   bond_hist=BondHistogram(d.bond_hist.counts[bkeep]), bond_time=d.bond_time[bkeep],
                   n_t1=None if d.n_t1 is None else np.asarray(d.n_t1)[keep])


def drive_stiffness(cfg: dict) -> float:
    """The stiffness of a run's drive from its configuration: ``kappa``, or ``kappa_gamma`` for
    the shear spring of the sheared box."""
    return float(cfg["kappa_gamma"] if cfg.get("geometry") == "sheared" else cfg["kappa"])


def run_data_from_run(run, label: str = "") -> RunData:
    """Adapter from a run object of ``vertexflow.open_run`` (``.config``, ``.series``,
    ``.bond_lengths``) to :class:`RunData`."""
    cfg = dict(run.config)
    s = run.series
    time = np.asarray(s["time"].values, np.float64)
    # In the sheared box the drive is the shear spring's: its strain gamma_drive and stress sigma
    # stand where v t and F stand, kappa_gamma for kappa and shear_rate for v (the box's area is
    # N A0, so S = N dF / kappa reads S = A d sigma / kappa_gamma).
    sheared = cfg.get("geometry") == "sheared"
    x_name, y_name = series_vars(cfg.get("geometry"))[LOADING_COLUMNS]
    kappa = drive_stiffness(cfg)
    vt = np.asarray(s[x_name].values, np.float64) if x_name in s else None
    bl = run.bond_lengths
    bt = np.asarray(bl["time"].values, np.float64) if "time" in bl.coords else np.zeros(bl.shape[0])
    ls = None
    flips = None
    ev = getattr(run, "events", None)
    if ev is not None and len(ev) and {"time", "step", "bond", "cell_P", "cell_Q", "cell_A", "cell_B"} <= set(ev):
        from ..engine.topology import flip_backs

        rows = ev[["step", "bond", "cell_P", "cell_Q", "cell_A", "cell_B"]].to_numpy(np.int64)
        flips = (np.asarray(ev["time"].values, np.float64), flip_backs(rows))
    if cfg.get("driver", "driven") == "quasistatic":
        g = getattr(run, "load_steps", None)
        cols = ("D", "F_before", "F_after", "n_t1", "relax_time")
        # A strain step of quasistatic shear is read as a load step (schema.SHEAR_AS_LOAD_STEP).
        stored = {v: k for k, v in SHEAR_AS_LOAD_STEP.items()} if sheared else {c: c for c in cols}
        ls = (pd.DataFrame({c: np.asarray(g[stored[c]].values) for c in cols}) if g is not None
              else pd.DataFrame({c: np.zeros(0) for c in cols}))
    return RunData(n_cells=int(cfg["n_cells"]), kappa=kappa,
                   v=0.0 if ls is not None else float(cfg["shear_rate" if sheared else "v"]), load_steps=ls,
                   time=time, F=np.asarray(s[y_name].values, np.float64), vt=vt,
                   bond_lengths=np.asarray(bl.values), bond_time=bt,
                   l_T1=float(cfg["l_T1"]) if "l_T1" in cfg else None,
                   label=label or str(getattr(run, "path", "")), config=cfg,
                   n_t1=np.asarray(s["n_t1"].values, np.float64) if "n_t1" in s else None,
                   t1_flip_backs=flips)


@dataclass
class AnalysisOptions:
    """Choices of the pipeline (see the module docstring for the defaults)."""

    steady_from: float | None = None
    steady_factor: float = 2.0
    dt_sample: float | None = None
    dt_values: Sequence[float] | None = None
    xmin: float | None = None
    xmax: float | None = None
    lmin: float | None = None
    lmax: float | None = None
    n_boot: int = 200
    seed: int = 0
    d: int = 2


def _mean_loading_figure(rep: Report, runs: Sequence[RunData], keys: Sequence[str]) -> None:
    """<F>(v t) over the runs of each v at the largest N (at each v t, the runs that reach it),
    with F_c(N) of the flow curve dashed. ``keys``: the runs' labels (``rep.line_runs``)."""
    n = max(r.n_cells for r in runs)
    by_v: dict[float, list] = {}
    for r, key in zip(runs, keys):
        if r.n_cells == n and len(r.coarse[0]) > 1:
            by_v.setdefault(r.v, []).append((r.coarse, key))
    if not by_v:
        return
    fig, ax = _fig()
    for v, rs in sorted(by_v.items(), reverse=True):
        # Over the runs that reach each v t (runs that stopped early drop out of the mean).
        grid = np.linspace(0.0, max(float(vt[-1]) for (vt, _), _ in rs), 600)
        vals = np.array([np.where(grid <= vt[-1], np.interp(grid, vt, F), np.nan) for (vt, F), _ in rs])
        mean = np.nanmean(vals, axis=0)
        gid = f"mean:{v!r}"
        rep.line_runs[gid] = [k for _, k in rs]
        ax.plot(grid, mean, lw=0.9, gid=gid, label=f"{_speed(v)} ({_runs_phrase(len(rs))})")
    fc = rep.objects.get("flow_curve")
    if fc is not None and n in fc.results.F_c:
        ax.axhline(fc.results.F_c[n], color="k", ls="--", lw=0.8, gid=f"quote:F_c(N={n})",
                   label=rep.quote(f"F_c(N={n})"))
    ax.set_xlabel(axis_label("v t", "length"))
    ax.set_ylabel(axis_label(r"$\langle F\rangle$", "force"))
    ax.legend(fontsize="x-small")
    rep.figures["mean_loading"] = fig
    rep.caption("mean_loading", f"the mean over the runs of each v at N = {n}, {_speeds(by_v)}: {{runs}}",
                [k for rs in by_v.values() for _, k in rs])


#: What a fit of the analysis may raise on data it cannot fit: the quantity is then skipped.
FIT_ERRORS = (ValueError, np.linalg.LinAlgError, FloatingPointError, ZeroDivisionError)


def _flow_curve_through_the_limit(rep: Report, flow_all: pd.DataFrame, opt) -> None:
    """The Herschel-Bulkley fit with each size's quasistatic mean as its ``v = 0`` point
    (``F_c(N)`` measured, not extrapolated), for the sizes that have one and at least two
    driven speeds: ``beta_qs``, and ``F_c_qs(N)``, from how ``<F>`` approaches the limit."""
    from .flow_curve import FlowCurve

    if flow_all.empty or not (flow_all.v == 0).any():
        return
    driven = flow_all[flow_all.v > 0].groupby("n_cells").v.nunique()
    sizes = [n for n in flow_all.n_cells[flow_all.v == 0].unique() if driven.get(n, 0) >= 2]
    pts = flow_all[flow_all.n_cells.isin(sizes)].reset_index(drop=True)
    if not sizes or not np.all(pts.F_err > 0):
        rep.skipped["flow_curve_qs"] = "needs a quasistatic point and two or more v at one N (with errors)"
        return
    try:
        fq = FlowCurve(pts.v, pts.F_mean, pts.F_err, pts.n_cells, d=opt.d, seed=opt.seed).run()
    except FIT_ERRORS as e:
        rep.skipped["flow_curve_qs"] = str(e)
        return
    c = fq.results
    rep.add("beta_qs", c.beta, c.beta_err, "Herschel-Bulkley through the quasistatic F_c, covariance", len(pts),
            f"dof {c.dof}")
    for n, val in c.F_c.items():
        rep.add(f"F_c_qs(N={n})", val, c.F_c_err[n], "Herschel-Bulkley through the quasistatic F_c", None)
    rep.objects["flow_curve_qs"] = fq
    fig, ax = _fig()
    fq.plot(ax)
    for line in ax.get_lines():  # this figure's beta is beta_qs of the table
        if line.get_gid() == "quote:beta":
            line.set_gid("quote:beta_qs")
    ax.set_title("through the quasistatic limit", fontsize=8)
    rep.figures["flow_curve_qs"] = fig
    rep.caption("flow_curve_qs", f"{_sizes(sizes)}; {_speeds(pts.v)}: {{runs}}, {len(pts)} (N, v) points",
                [k for (n, _), ks in rep.group_runs.items() if n in sizes for k in ks])


def block_mean(x: np.ndarray, n_blocks: int = 10) -> tuple[float, float]:
    """Mean of ``x`` (n,) and its standard error from ``n_blocks`` contiguous block means."""
    x = np.asarray(x, np.float64)
    if len(x) < 2:
        return (float(x[0]) if len(x) else math.nan), math.nan
    if len(x) < 2 * n_blocks:
        return float(np.mean(x)), float(np.std(x, ddof=1) / math.sqrt(len(x)))
    m = len(x) // n_blocks
    b = x[: m * n_blocks].reshape(n_blocks, m).mean(axis=1)
    return float(np.mean(x)), float(np.std(b, ddof=1) / math.sqrt(n_blocks))


class Report:
    """Everything :func:`analyze_runs` measured.

    ``exponents`` (DataFrame: name, value, err, method, n, notes): the measurements only;
    ``choices`` (dict); ``skipped`` (dict quantity or section -> why it is not measured);
    ``objects`` (the analysis objects by name), ``tables`` (DataFrames by name), ``figures``
    (matplotlib figures by file stem), ``relations_markdown``.

    Every figure of :func:`analyze_runs` is titled with what it shows (:meth:`caption`: its
    ``N``, ``v`` and counts of runs and avalanches) and knows the runs it draws
    (``figure_runs``, ``line_runs``, ``group_runs``: labels), so that :meth:`mark_torn` can
    mark the runs that tore (``choices["censored"]``) when the report is written.

    :meth:`add` keeps a row only if it is a measurement (``_base.unmeasured_reason``: a finite
    value with a finite, positive error no larger than the value's magnitude); otherwise the
    quantity goes to ``skipped`` with the reason, and its would-be value only to
    ``choices["not_measured"]`` (the JSON), never to the table.
    """

    def __init__(self):
        self.exponents_rows: list[dict] = []
        self.choices: dict[str, Any] = {}
        self.skipped: dict[str, str] = {}
        self.objects: dict[str, Any] = {}
        self.tables: dict[str, pd.DataFrame] = {}
        self.figures: dict[str, Any] = {}
        self.relations_markdown = ""
        #: The caption of each figure (stem) and the labels of the runs it draws.
        self.figure_runs: dict[str, tuple[str, list[str]]] = {}
        #: The labels of the runs each line of a figure draws, by the line's gid ("run:<label>"
        #: for one run, "mean:<v>" for a mean).
        self.line_runs: dict[str, list[str]] = {}
        #: The labels of the runs of each (N, v) with a steady state.
        self.group_runs: dict[tuple[int, float], list[str]] = {}

    def add(self, name, value, err, method, n=None, notes="") -> bool:
        """A row of the exponents table if ``value ± err`` is a measurement (returns True);
        otherwise ``not_measured`` with the reason (returns False)."""
        value, err = float(value), float(err)
        why = unmeasured_reason(value, err)
        if why is not None:
            self.not_measured(name, why, value=value, err=err, method=method)
            return False
        self.exponents_rows.append(dict(name=name, value=value, err=err, method=method, n=n, notes=notes))
        return True

    def not_measured(self, name: str, reason: str, *, value: float | None = None, err: float | None = None,
                     method: str = "") -> None:
        """``name`` is not measured, and ``reason`` says why (``skipped``); a would-be value goes
        to ``choices["not_measured"]`` only."""
        self.exponents_rows = [r for r in self.exponents_rows if r["name"] != name]
        self.skipped[name] = reason
        if value is not None:
            self.choices.setdefault("not_measured", {})[name] = {"value": value, "err": err, "method": method,
                                                                 "why": reason}

    def note(self, name: str, text: str) -> None:
        """Append ``text`` to the notes of the row ``name``."""
        for r in self.exponents_rows:
            if r["name"] == name:
                r["notes"] = (r["notes"] + "; " if r["notes"] else "") + text

    def quote(self, name: str) -> str:
        """``"tau = 1.43 ± 0.03"`` as the table has it, or ``"tau not measured"``."""
        x = self.get(name)
        return quote(name, *(x if x is not None else (None, None)))

    def quote_figures(self) -> None:
        """Make every figure quote the numbers of the table: the artists marked
        ``gid="quote:<name>[,<name>...]"`` get the table's value of each name, rounded to its
        error (or "not measured"), and their legends are drawn again."""
        for fig in self.figures.values():
            for ax in fig.axes:
                changed = False
                for line in ax.get_lines():
                    gid = line.get_gid() or ""
                    if gid.startswith("quote:"):
                        line.set_label(", ".join(self.quote(n) for n in gid[len("quote:"):].split(",")))
                        changed = True
                leg = ax.get_legend()
                if changed and leg is not None:
                    texts = leg.get_texts()
                    ax.legend(fontsize=texts[0].get_fontsize() if texts else None)

    def caption(self, stem: str, text: str, runs: Sequence[str]) -> None:
        """Title the figure ``stem`` with ``text``, what it shows (its ``N``, ``v`` and counts);
        ``{runs}`` in the text becomes the number of ``runs`` (their labels) and, once
        :meth:`mark_torn` knows them, how many of those tore."""
        self.figure_runs[stem] = (text, list(runs))
        _suptitle(self.figures[stem], text.replace("{runs}", _runs_phrase(len(runs))))

    def mark_torn(self, censored: Sequence[dict] | None = None) -> None:
        """Mark the runs that tore and enter up to their tear (``censored``: dicts with ``run``,
        the label, and ``used_vt``; default ``choices["censored"]``) in the figures: each one's
        loading curve dashed, with a cross where it was cut and a legend entry saying so; the
        mean curves they enter, and every caption, count them."""
        cens = {x["run"]: float(x["used_vt"]) for x in
                (censored if censored is not None else self.choices.get("censored", []))}
        if not cens or getattr(self, "_torn_marked", None) == cens:
            return
        self._torn_marked = cens
        for stem, (text, runs) in self.figure_runs.items():
            torn = sum(1 for r in runs if r in cens)
            _suptitle(self.figures[stem], text.replace("{runs}", _runs_phrase(len(runs), torn)))
        for fig in self.figures.values():
            for ax in fig.axes:
                cut, changed = [], False
                for line in list(ax.get_lines()):
                    gid = line.get_gid() or ""
                    torn = [r for r in self.line_runs.get(gid, []) if r in cens]
                    if not torn:
                        continue
                    if gid.startswith("run:"):
                        x, y = line.get_data()
                        line.set_linestyle("--")
                        ax.plot([x[-1]], [y[-1]], "x", color=line.get_color(), ms=5, mew=1.2, zorder=5,
                                gid=f"torn:{gid[4:]}")
                        cut.append(cens[gid[4:]])
                    elif gid.startswith("mean:"):
                        k = len(torn)
                        line.set_label(line.get_label().removesuffix(")")
                                       + f"; {k} torn, in the mean up to {'its' if k == 1 else 'their'} tear)")
                        changed = True
                if cut:
                    ax.plot([], [], ls="--", marker="x", color="0.3", ms=5, mew=1.2, gid="torn",
                            label=(f"torn: analysed up to the cross (v t = {cut[0]:.1f})" if len(cut) == 1
                                   else f"torn ({len(cut)} runs): each analysed up to its cross"))
                    changed = True
                leg = ax.get_legend()
                if changed and leg is not None:
                    texts = leg.get_texts()
                    ax.legend(fontsize=texts[0].get_fontsize() if texts else None)

    @property
    def exponents(self) -> pd.DataFrame:
        return pd.DataFrame(self.exponents_rows, columns=["name", "value", "err", "method", "n", "notes"])

    def get(self, name: str) -> tuple[float, float] | None:
        for r in self.exponents_rows:
            if r["name"] == name:
                return r["value"], r["err"]
        return None

    def write(self, out: Path, formats: Sequence[str] = ("png", "pdf")) -> list[Path]:
        """Write figures (``formats``, default PNG and PDF), exponents.csv/json/md, the tables
        (CSV) and relations.md into ``out``; returns the paths written."""
        import matplotlib.pyplot as plt

        out = Path(out)
        out.mkdir(parents=True, exist_ok=True)
        written = []
        self.mark_torn()
        self.quote_figures()
        for stem, fig in self.figures.items():
            if fig.get_layout_engine() is not None:
                fig.get_layout_engine().execute(fig)  # lay out once, then freeze for all formats
                fig.set_layout_engine("none")
            else:
                with warnings.catch_warnings():
                    warnings.simplefilter("ignore")
                    fig.tight_layout()
            for ext in formats:
                p = out / f"{stem}.{ext}"
                fig.savefig(p, dpi=150)
                written.append(p)
            plt.close(fig)
        p = out / "exponents.csv"
        self.exponents.to_csv(p, index=False)
        written.append(p)
        for name, tab in self.tables.items():
            p = out / f"{name}.csv"
            tab.to_csv(p, index=False)
            written.append(p)
        payload = {
            "exponents": {r["name"]: {k: v for k, v in r.items() if k != "name"}
                          for r in self.exponents_rows},
            "choices": self.choices,
            "skipped": self.skipped,
        }
        p = out / "exponents.json"
        p.write_text(json.dumps(jsonable(payload), indent=2))
        written.append(p)
        p = out / "exponents.md"
        text = [summary_markdown(self)]
        if choices_text(self):
            text += ["How the numbers were chosen: " + " ".join(choices_text(self)), ""]
        if self.skipped:
            text += ["Not measured:", "", *(f"* {line}" for line in not_measured_text(self)), ""]
        p.write_text("\n".join(text))
        written.append(p)
        p = out / "relations.md"
        p.write_text(self.relations_markdown or "No scaling relation could be evaluated.\n")
        written.append(p)
        return written


def _suptitle(fig, text: str) -> None:
    """``text`` over ``fig``, wrapped to its width (7 pt: about 16 characters an inch)."""
    import textwrap

    fig.suptitle("\n".join(textwrap.wrap(text, width=max(40, int(16 * fig.get_figwidth())))), fontsize=7)


def _where(key: tuple[int, float]) -> str:
    """``"N = 200, v = 0.001"``: the (N, v) of a group of runs."""
    return f"N = {key[0]}, {_speed(key[1])}"


def _loading_figure(rep: Report, runs: Sequence[RunData], keys: Sequence[str]) -> None:
    """F(v t) of every run (its coarse loading curve), one colour per (N, v), whose legend
    entry counts its runs; dotted, the start of each run's steady state. A run that tore is
    marked when the report is written (:meth:`Report.mark_torn`)."""
    import matplotlib.pyplot as plt

    fig, ax = _fig()
    by_group: dict[tuple[int, float], list] = {}
    for r, key in zip(runs, keys):
        by_group.setdefault((r.n_cells, r.v), []).append((r, key))
    cmap = plt.get_cmap("tab10" if len(by_group) <= 10 else "tab20")
    for j, ((n, v), rs) in enumerate(sorted(by_group.items(), key=lambda x: (x[0][0], -x[0][1]))):
        for i, (r, key) in enumerate(rs):
            cvt, cF = r.coarse
            gid = f"run:{key}"
            rep.line_runs[gid] = [key]
            ax.plot(cvt, cF, lw=0.6, color=cmap(j % cmap.N), gid=gid,
                    label=f"{_where((n, v))} ({_runs_phrase(len(rs))})" if i == 0 else None)
            ax.axvline(r.reduced["vt_start"], color="0.6", lw=0.5, ls=":")
    ax.plot([], [], color="0.6", lw=0.5, ls=":", label="start of the steady state")
    qs = any(r.quasistatic for r in runs)
    ax.set_xlabel(axis_label("v t" + (" (quasistatic: D)" if qs else ""), "length"))
    ax.set_ylabel(axis_label("F", "force"))
    ax.legend(fontsize="x-small")
    rep.figures["loading"] = fig
    rep.caption("loading", f"{_sizes(n for n, _ in by_group)}; {_speeds(v for _, v in by_group)}: "
                           "{runs}", keys)


def _speed(v: float) -> str:
    return "v = 0 (quasistatic)" if v == 0 else f"v = {v:g}"


def _speeds(vs) -> str:
    """``"v = 0 (quasistatic), 0.001, 0.01"``: the distinct speeds of ``vs``, slowest first."""
    vs = sorted({float(v) for v in vs})
    return "v = " + ", ".join("0 (quasistatic)" if v == 0 else f"{v:g}" for v in vs)


def _sizes(ns) -> str:
    return "N = " + ", ".join(str(int(n)) for n in sorted({int(n) for n in ns}))


def _runs_phrase(n: int, torn: int = 0) -> str:
    """``"3 runs"``, or with torn runs among them ``"3 runs (1 torn, up to its tear)"``."""
    text = f"{n} run{'' if n == 1 else 's'}"
    if torn:
        text += f" ({torn} torn, up to {'its' if torn == 1 else 'their'} tear)"
    return text


def _fig(ncols: int = 1, size=(4.5, 3.5)):
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(1, ncols, figsize=(size[0] * ncols, size[1]))
    return fig, axes


def analyze_runs(runs: Sequence[RunData], options: AnalysisOptions | None = None) -> Report:
    """Run every measurement that the given runs allow (see the module docstring).

    The steps, in this order (each adds its numbers, figures and choices to the report): the
    steady state of each run, the groups of runs of one (N, v) and the reference group, the
    sampling interval of the avalanches, the avalanches of every group, their size distribution
    and durations, the finite-size scaling, the velocity check, the pseudo-gap, the flow curve
    and the scaling relations.
    """
    opt = options or AnalysisOptions()
    if not runs:
        raise ValueError("no runs to analyse")
    rep = Report()
    rep.choices["options"] = asdict(opt)
    runs, keys, steady = _steady_states(rep, runs, opt)
    groups, ref_key = _groups(rep, steady)
    dt = _sampling_interval(rep, groups, ref_key, opt)
    av = _group_avalanches(rep, groups, dt)
    sizes, durations = av[ref_key].results.sizes, av[ref_key].results.durations
    pl = _size_distribution(rep, sizes, ref_key, opt)
    # The smallest avalanche of the duration fit and the velocity check: the size fit's xmin.
    smin = pl.results.xmin if pl is not None else opt.xmin
    _durations(rep, sizes, durations, smin, ref_key, opt)
    _finite_size(rep, groups, av, pl, opt)
    _estimator_agreement(rep)
    _velocity_check(rep, groups, ref_key, dt, smin, opt)
    _pseudogap(rep, groups[ref_key], opt)
    flow_all = _flow_points(rep, groups)
    _flow_curve(rep, flow_all, opt)
    _flow_curve_through_the_limit(rep, flow_all, opt)
    _mean_loading_figure(rep, runs, keys)
    _scaling_relations(rep, groups, flow_all, opt)
    rep.choices["groups"] = [dict(n_cells=n, v=v, n_runs=len(g)) for (n, v), g in sorted(groups.items())]
    return rep


def _steady_states(rep: Report, runs: Sequence[RunData], opt: AnalysisOptions) -> tuple[list, list, list]:
    """Each run reduced to its steady state (``reduce_run_data``), its key (label, else its
    index) and its steady part as a dict; the loading figure and each run's rule."""
    runs = [reduce_run_data(r, opt.steady_from, opt.steady_factor) for r in runs]
    keys = [r.label or str(k) for k, r in enumerate(runs)]
    steady, rule_by_run = [], {}
    for r, key in zip(runs, keys):
        red = r.reduced
        steady.append(dict(run=r, key=key, t=r.time, F=r.F, bl=r.bond_hist, vt_start=red["vt_start"],
                           t_start=red["t_start"], load_steps=r.load_steps))
        rule_by_run[key] = dict(vt_start=red["vt_start"], rule=red["rule"], n_samples=red["n_samples"])
    _loading_figure(rep, runs, keys)
    rep.choices["steady_state"] = rule_by_run
    return runs, keys, steady


def _groups(rep: Report, steady: list[dict]) -> tuple[dict, tuple[int, float]]:
    """The runs with a steady state grouped by (N, v), and the key of the reference group."""
    groups: dict[tuple[int, float], list[dict]] = {}
    for s in steady:
        if len(s["t"]) >= 2:
            groups.setdefault((s["run"].n_cells, s["run"].v), []).append(s)
    if not groups:
        raise ValueError("no run has a steady state to analyse")
    rep.group_runs = {k: [s["key"] for s in g] for k, g in groups.items()}
    # The reference group: the slowest driven speed at its largest size. Quasistatic runs
    # (v = 0) are the reference only of a study that has no driven run: they end the flow
    # curve, but a study designs its statistics (seeds, sizes) at its slowest speed.
    pool = [k for k in groups if k[1] > 0] or list(groups)
    v_min = min(v for _, v in pool)
    N_ref = max(n for n, v in pool if v == v_min)
    ref = groups[(N_ref, v_min)]
    rep.choices["reference_group"] = {"n_cells": N_ref, "v": v_min, "n_runs": len(ref)}
    rep.choices["reference_runs"] = [s["run"].label for s in ref]
    return groups, (N_ref, v_min)


def _avalanches(groups: dict, key: tuple[int, float], dt: float):
    """The avalanches of group ``key``: of its load steps (quasistatic), else sampled every ``dt``."""
    from .avalanches import Avalanches, QuasistaticAvalanches

    g = groups[key]
    if g[0]["run"].quasistatic:
        return QuasistaticAvalanches.from_frames([s["load_steps"] for s in g], key[0], g[0]["run"].kappa)
    return Avalanches([s["t"] for s in g], [s["F"] for s in g], key[0], g[0]["run"].kappa, dt)


def _sampling_interval(rep: Report, groups: dict, ref_key: tuple[int, float], opt: AnalysisOptions) -> float:
    """``dt_sample``: given, or the one the scan over ``dt_values`` recommends (module docstring)."""
    from .avalanches import plot_scan

    # Quasistatic runs (v = 0) need no sampling interval; the scan runs on the slowest driven
    # group at the largest N, when there is one.
    driven = [k for k in groups if k[1] > 0]
    scan_key = ref_key
    if ref_key[1] == 0:
        rep.choices["avalanche_rule"] = "quasistatic: each load step whose relaxation made T1s"
        if driven:
            vd = min(v for _, v in driven)
            scan_key = (max(n for n, v in driven if v == vd), vd)
    raw_dt = (float(np.median(np.concatenate([np.diff(s["t"]) for s in groups[scan_key]])))
              if scan_key[1] > 0 else math.nan)
    dt = opt.dt_sample
    if scan_key[1] == 0:
        rep.choices["dt_sample_rule"] = "none: quasistatic runs only"
    elif dt is None or opt.dt_values is not None:
        dts = (np.asarray(opt.dt_values, float) if opt.dt_values is not None
               else raw_dt * 2.0 ** np.arange(9))
        try:
            scan = _avalanches(groups, scan_key, dts[0]).scan(dts, xmin=opt.xmin, xmax=opt.xmax,
                                                              n_boot=min(opt.n_boot, 100), seed=opt.seed)
            rep.tables["avalanche_scan"] = scan
            rep.choices["dt_scan"] = dict(scan.attrs)
            axes = plot_scan(scan)
            rep.figures["avalanche_scan"] = axes[0].figure
            rep.caption("avalanche_scan", f"{_where(scan_key)}: {{runs}}, their avalanches at each delta_t "
                                          "(top left: how many)", rep.group_runs[scan_key])
            if dt is None:
                rec = scan.attrs.get("recommended_dt", math.nan)
                dt = float(rec) if np.isfinite(rec) else 4 * raw_dt
                rep.choices["dt_sample_rule"] = ("scan recommended" if np.isfinite(rec)
                                                 else "fallback: 4 recording intervals")
        except FIT_ERRORS as e:
            rep.skipped["avalanche_scan"] = str(e)
            dt = 4 * raw_dt if dt is None else dt
            rep.choices.setdefault("dt_sample_rule", "fallback: 4 recording intervals")
    else:
        rep.choices["dt_sample_rule"] = "given"
    rep.choices["dt_sample"] = dt
    rep.choices["recording_interval"] = raw_dt
    return dt


def _group_avalanches(rep: Report, groups: dict, dt: float) -> dict:
    """The avalanches of every group, and the table of their counts."""
    av = {key: _avalanches(groups, key, dt).run() for key in groups}
    rep.objects["avalanches"] = av
    rep.tables["avalanche_counts"] = pd.DataFrame(
        [dict(n_cells=k[0], v=k[1], n_runs=len(groups[k]), n_avalanches=a.results.n_avalanches,
              mean_size=a.results.mean_size, mean_size_err=a.results.mean_size_err)
         for k, a in sorted(av.items())])
    return av


def _size_distribution(rep: Report, sizes: np.ndarray, ref_key: tuple[int, float], opt: AnalysisOptions):
    """``tau`` (and its cutoff fit) from the reference group's sizes; the fit, or None if it failed."""
    from .powerlaw_fit import PowerLawFit

    pl = None
    # The sizes themselves, for figures that set studies side by side (study.reproduce.compare_figure).
    rep.tables["sizes"] = pd.DataFrame({"S": np.asarray(sizes, np.float64), "n_cells": ref_key[0], "v": ref_key[1]})
    try:
        pl = PowerLawFit(sizes, xmin=opt.xmin, xmax=opt.xmax, n_boot=opt.n_boot, seed=opt.seed).run()
        p = pl.results
        rep.add("tau", p.tau, p.tau_err, "MLE, bootstrap", p.n_tail,
                f"xmin={p.xmin:.4g} ({p.xmin_method}), xmax={p.xmax}")
        if hasattr(p, "truncated_tau"):
            rep.add("tau_cutoff_fit", p.truncated_tau, p.truncated_tau_err,
                    "MLE power law x exponential cutoff, Fisher information", p.n_tail,
                    f"cutoff 1/lambda={1 / p.truncated_lambda if p.truncated_lambda > 0 else math.inf:.4g}; "
                    f"LR p={p.p_truncated:.3g}")
        rep.choices["xmin"] = p.xmin
        rep.choices["xmin_rule"] = p.xmin_method
        rep.choices["xmax"] = p.xmax
        rep.tables["powerlaw_comparison"] = p.comparison
        rep.objects["powerlaw"] = pl
        fig, ax = _fig()
        pl.plot(ax)
        rep.figures["size_distribution"] = fig
        rep.caption("size_distribution", f"{_where(ref_key)}: {{runs}}, {p.n_tail} of {p.n_total} avalanches "
                                         f"with S >= xmin = {p.xmin:.3g}", rep.group_runs[ref_key])
    except FIT_ERRORS as e:
        rep.not_measured("tau", str(e))
    return pl


def _durations(rep: Report, sizes: np.ndarray, durations: np.ndarray, smin: float | None,
               ref_key: tuple[int, float], opt: AnalysisOptions) -> None:
    """``z / d_f`` from the durations of the reference group's avalanches of size ``smin`` or more."""
    from .durations import DurationScaling

    try:
        ds = DurationScaling(sizes, durations, smin=smin, n_boot=opt.n_boot, seed=opt.seed).run()
        rep.add("z_over_df", ds.results.z_over_df, ds.results.z_over_df_err,
                "log-binned means, bootstrap", ds.results.n_avalanches,
                f"S >= {smin:.4g}" if smin is not None else "all S")
        rep.objects["durations"] = ds
        fig, ax = _fig()
        ds.plot(ax)
        rep.figures["durations"] = fig
        rep.caption("durations", f"{_where(ref_key)}: {{runs}}, {ds.results.n_avalanches} avalanches"
                                 + (f" with S >= {smin:.3g}" if smin is not None else "")
                                 + f" in {ds.results.n_bins_used} bins", rep.group_runs[ref_key])
    except FIT_ERRORS as e:
        rep.not_measured("z_over_df", str(e))


def _velocity_check(rep: Report, groups: dict, ref_key: tuple[int, float], dt: float, smin: float | None,
                    opt: AnalysisOptions) -> None:
    """The avalanche statistics at each driven v of the reference N, side by side."""
    from .avalanches import compare_velocities, plot_velocity_check

    N_ref = ref_key[0]
    vs = sorted(v for n, v in groups if n == N_ref and v > 0)
    if len(vs) < 2:
        rep.skipped["velocity_check"] = "one v only at the reference N"
        return
    try:
        data = {v: ([s["t"] for s in groups[(N_ref, v)]], [s["F"] for s in groups[(N_ref, v)]])
                for v in vs}
        vc = compare_velocities(data, N_ref, groups[ref_key][0]["run"].kappa, dt, xmin=smin, xmax=opt.xmax,
                                duration_smin=smin, n_boot=min(opt.n_boot, 100), seed=opt.seed)
        rep.tables["velocity_check"] = vc
        fig, ax = _fig()
        plot_velocity_check(vc, ax)
        rep.figures["velocity_check"] = fig
        counts = ", ".join(f"{r.n_avalanches} at v = {r.v:g}" for r in vc.itertuples())
        rep.caption("velocity_check", f"N = {N_ref}; {_speeds(vs)}: {{runs}}; avalanches: {counts}",
                    [k for v in vs for k in rep.group_runs[(N_ref, v)]])
    except FIT_ERRORS as e:
        rep.skipped["velocity_check"] = str(e)


def _flow_points(rep: Report, groups: dict) -> pd.DataFrame:
    """The steady mean ``F`` of every (N, v) with its error (module docstring), and the
    quasistatic ones as ``F_qs(N)``."""
    rows = []
    for (n, v), g in sorted(groups.items()):
        ms = [block_mean(s["F"]) for s in g]
        means = np.array([m for m, _ in ms])
        errs = np.array([e for _, e in ms])
        if len(g) >= 3:
            err = float(np.std(means, ddof=1) / math.sqrt(len(g)))
        else:
            err = float(np.sqrt(np.nansum(errs**2)) / len(g))
        rows.append(dict(n_cells=n, v=v, n_runs=len(g), F_mean=float(np.mean(means)), F_err=err))
        if v == 0:  # the quasistatic limit of the flow curve: the yield traction of size n
            rep.add(f"F_qs(N={n})", rows[-1]["F_mean"], err, "quasistatic steady mean, block means", len(g))
    flow_all = pd.DataFrame(rows)
    rep.tables["flow_points"] = flow_all
    return flow_all


def _driven_points(flow_all: pd.DataFrame) -> pd.DataFrame:
    """The flow points of the driven runs (v > 0), those a Herschel-Bulkley fit takes."""
    return flow_all[flow_all.v > 0].reset_index(drop=True)


def _flow_curve(rep: Report, flow_all: pd.DataFrame, opt: AnalysisOptions) -> None:
    """The Herschel-Bulkley fit of the driven flow points: ``beta``, ``F_c(N)``, ``nu``, ``F_c_inf``."""
    from .flow_curve import FlowCurve

    flow = _driven_points(flow_all)
    n_sizes = flow.n_cells.nunique()
    if not (flow.groupby("n_cells").v.nunique().max() >= 3 and len(flow) >= n_sizes + 3
            and np.all(flow.F_err > 0)):
        # F_c per size, the amplitude and beta, and a degree of freedom to judge the fit
        rep.skipped["flow_curve"] = (f"needs three or more v at one N and {n_sizes + 3} or more "
                                     f"points with errors ({n_sizes} sizes: an F_c each, the "
                                     f"amplitude, beta and one degree of freedom); has {len(flow)}")
        return
    try:
        fc = FlowCurve(flow.v, flow.F_mean, flow.F_err, flow.n_cells, d=opt.d, seed=opt.seed).run()
        c = fc.results
        rep.add("beta", c.beta, c.beta_err, "Herschel-Bulkley, covariance", len(flow))
        for n, val in c.F_c.items():
            rep.add(f"F_c(N={n})", val, c.F_c_err[n], "Herschel-Bulkley", None)
        if hasattr(c, "nu"):
            rep.add("nu", c.nu, c.nu_err, "F_c(N) - F_c(inf) ~ N^(-1/(d nu))", n_sizes,
                    f"Monte Carlo err {round_error(c.nu_err_mc)}")
            rep.add("F_c_inf", c.F_c_inf, c.F_c_inf_err, "finite-size extrapolation", n_sizes)
        rep.objects["flow_curve"] = fc
        fig, axes = _fig(2)
        fc.plot(axes[0])
        fc.plot_fss(axes[1])
        rep.figures["flow_curve"] = fig
        rep.caption("flow_curve", f"{_sizes(flow.n_cells)}; {_speeds(flow.v)}: {{runs}}, {len(flow)} (N, v) "
                                  "points, each the mean over its runs",
                    [k for (n, v), ks in rep.group_runs.items() if v > 0 for k in ks])
    except FIT_ERRORS as e:
        rep.not_measured("beta", str(e))
        rep.skipped["flow_curve"] = str(e)


def _scaling_relations(rep: Report, groups: dict, flow_all: pd.DataFrame, opt: AnalysisOptions) -> None:
    """Every scaling relation has a row: evaluated when all its inputs are measured, else the
    row says which input is not. Then ``nu`` again with ``beta`` fixed to its relation's value,
    when that value is a measurement."""
    from .flow_curve import FlowCurve
    from .relations import ScalingRelations

    try:
        kw = {k: rep.get(k) for k in ("tau", "theta", "d_f", "z_over_df", "beta", "nu")}
        sr = ScalingRelations(**kw, d=opt.d, seed=opt.seed).run()
        table = sr.results.table
        rep.tables["scaling_relations"] = table
        rep.relations_markdown = sr.to_markdown()
        rep.objects["relations"] = sr
        if (table.status == "evaluated").any():
            fig, ax = _fig()
            sr.plot(ax)
            rep.figures["relations"] = fig
            rep.caption("relations", f"exponents of {_sizes(n for n, _ in groups)}; {_speeds(v for _, v in groups)}: "
                                     "{runs}", [k for ks in rep.group_runs.values() for k in ks])
        t = table.set_index("quantity")
        if "flow_curve" in rep.objects and "beta" in t.index and t.loc["beta", "status"] == "evaluated":
            b, be = float(t.loc["beta", "predicted"]), float(t.loc["beta", "predicted_err_linear"])
            why = unmeasured_reason(b, be)
            if why is not None or not 0.2 < b < 10:
                rep.skipped["nu_beta_fixed"] = (f"the relation's beta {why}" if why is not None
                                                else "the relation's beta lies outside [0.2, 10]")
            else:
                flow = _driven_points(flow_all)
                fcf = FlowCurve(flow.v, flow.F_mean, flow.F_err, flow.n_cells, beta=b, d=opt.d).run()
                rep.tables["flow_fixed_beta"] = fcf.results.F_c_table
                if hasattr(fcf.results, "nu"):
                    rep.add("nu_beta_fixed", fcf.results.nu, fcf.results.nu_err,
                            f"flow curve with beta fixed to {round_to_error(b, be)}", flow.n_cells.nunique())
    except FIT_ERRORS as e:
        rep.skipped["scaling_relations"] = str(e)


#: Sizes with fewer avalanches than this at a speed stay out of the finite-size scaling.
FSS_MIN_AVALANCHES = 20


def _sizes_phrase(Ns: Sequence[int], few: Sequence[int], v: float) -> str:
    k = len(Ns)
    where = "v = 0 (quasistatic)" if v == 0 else f"v = {v:g}"
    text = (f"{k} size{'s' if k != 1 else ''} (N = {', '.join(str(n) for n in Ns)}) at {where}" if k
            else f"no size with {FSS_MIN_AVALANCHES} or more avalanches at {where}")
    if few:
        text += f" (N = {', '.join(str(n) for n in few)} with fewer than {FSS_MIN_AVALANCHES} avalanches)"
    return text


def _finite_size(rep: Report, groups: dict, av: dict, pl, opt: AnalysisOptions) -> None:
    """d_f from the moment ratios and the collapse, measured only from ``FSS_MIN_SIZES`` sizes or
    more spanning ``FSS_MIN_SPAN`` in N at the slowest speed (the quasistatic runs when their
    sizes qualify, else the slowest driven speed); otherwise not measured, with the sizes
    there are, and the moment ratios of what there is drawn without a fit."""
    from .finite_size import FiniteSizeScaling

    speeds = sorted({v for _, v in groups})
    cands = ([0.0] if speeds[0] == 0 else []) + [v for v in speeds if v > 0][:1]
    smin = pl.results.xmin if pl is not None else opt.xmin
    chosen, by_N, phrases, widest, widest_v = None, {}, [], {}, None
    for v in cands:
        have = {n: av[(n, w)].results.sizes for (n, w) in groups
                if w == v and av[(n, w)].results.n_avalanches >= FSS_MIN_AVALANCHES}
        few = sorted(n for (n, w) in groups if w == v and av[(n, w)].results.n_avalanches < FSS_MIN_AVALANCHES)
        Ns = sorted(have)
        if len(Ns) >= FSS_MIN_SIZES and Ns[-1] >= FSS_MIN_SPAN * Ns[0]:
            chosen, by_N = v, have
            break
        phrases.append(_sizes_phrase(Ns, few, v))
        if len(have) > len(widest):
            widest, widest_v = have, v
    if chosen is None:
        reason = (" and ".join(phrases) + f"; needs {FSS_MIN_SIZES} or more spanning a factor of {FSS_MIN_SPAN:g}")
        for q in ("d_f", "tau_collapse", "d_f_collapse"):
            rep.not_measured(q, reason)
        if len(widest) >= 2:  # the moment ratios of the sizes there are, drawn without a fit
            try:
                fss = FiniteSizeScaling(widest, smin=smin, n_boot=opt.n_boot, seed=opt.seed, d=opt.d).run()
                rep.tables["moment_ratios"] = fss.results.ratios
                rep.objects["finite_size"] = fss
                fig, axes = _fig(2)
                fss.plot_cutoff(axes[0], fit=False)
                axes[0].set_title("d_f not measured: " + reason.split(";")[0], fontsize=7)
                tau = rep.get("tau")
                fss.plot(axes[1], tau=tau[0] if tau else 1.5, d_f=0.0)
                for line in axes[1].get_lines():  # P(S) scaled by the MLE tau of the table, unscaled in S
                    if line.get_label().endswith("(not fitted)"):
                        line.set_gid("quote:tau" if tau else None)
                        line.set_label(rep.quote("tau") if tau else "tau = 1.5 (assumed)")
                axes[1].legend(fontsize="small")
                axes[1].set_xlabel(axis_label("avalanche size S", "dimensionless"))
                axes[1].set_title("collapse not measured: S^tau P(S) against S", fontsize=7)
                rep.figures["finite_size"] = fig
                _finite_size_caption(rep, widest, widest_v, smin)
            except FIT_ERRORS:
                pass
        return
    Ns = sorted(by_N)
    rule = f"{len(Ns)} sizes spanning a factor of {Ns[-1] / Ns[0]:g} at the slowest speed"
    if chosen != cands[0]:  # the quasistatic runs do not qualify
        rule = (f"{len(Ns)} sizes spanning a factor of {Ns[-1] / Ns[0]:g} at the slowest driven speed "
                f"(only {phrases[0]})")
    rep.choices["finite_size"] = {"v": chosen, "n_cells": Ns, "rule": rule}
    try:
        fss = FiniteSizeScaling(by_N, smin=smin, n_boot=opt.n_boot, seed=opt.seed, d=opt.d).run()
    except FIT_ERRORS as e:
        for q in ("d_f", "tau_collapse", "d_f_collapse"):
            rep.not_measured(q, str(e))
        return
    f = fss.results
    where = f"N={Ns}" + (f" at v = {chosen:g}" if chosen != rep.choices["reference_group"]["v"] else "")
    rep.add("d_f", f.d_f, f.d_f_err, "S_c=<S^3>/<S^2> vs N, bootstrap", len(by_N), where)
    rep.tables["moment_ratios"] = f.ratios
    tau0 = pl.results.tau if pl is not None else 1.5
    # Sizes whose cutoffs did not grow with N give a d_f <= 0, from which the collapsed curves
    # do not overlap at all: start from the dimension instead.
    d_f0 = f.d_f if np.isfinite(f.d_f) and f.d_f > 0 else float(opt.d)
    try:
        fss.optimise_collapse(tau0=tau0, d_f0=d_f0)
        if np.isfinite(f.collapse_tau):
            rep.add("tau_collapse", f.collapse_tau, f.collapse_tau_err, "collapse optimum", len(by_N),
                    f.collapse_err_method)
            rep.add("d_f_collapse", f.collapse_d_f, f.collapse_d_f_err, "collapse optimum", len(by_N),
                    f.collapse_err_method)
        else:
            why = f.collapse_err_method.removeprefix("not measured: ")
            rep.not_measured("tau_collapse", why)
            rep.not_measured("d_f_collapse", why)
    except FIT_ERRORS as e:
        rep.not_measured("tau_collapse", str(e))
        rep.not_measured("d_f_collapse", str(e))
    rep.objects["finite_size"] = fss
    fig, axes = _fig(2)
    fss.plot_cutoff(axes[0], fit="d_f" in {r["name"] for r in rep.exponents_rows})
    fss.plot(axes[1])
    rep.figures["finite_size"] = fig
    _finite_size_caption(rep, by_N, chosen, smin)


def _finite_size_caption(rep: Report, by_N: dict, v: float, smin: float | None) -> None:
    """The finite-size figure's caption: its speed, runs and avalanches per size (those the
    moment ratios use, ``S >= smin``)."""
    counts = ", ".join(f"{int(np.sum(S >= smin)) if smin is not None else len(S)} at N = {n}"
                       for n, S in sorted(by_N.items()))
    rep.caption("finite_size", f"{_sizes(by_N)}; {_speed(v)}: {{runs}}; avalanches"
                               + (f" with S >= {smin:.3g}" if smin is not None else "") + f": {counts}",
                [k for n in by_N for k in rep.group_runs[(n, v)]])


#: The headline's estimator of each exponent with two, and why (docs/analysis.md).
HEADLINE_ESTIMATOR = {
    "tau": ("tau_collapse", "the maximum-likelihood fit of the reference group, whose bootstrap error is tested on "
                            "synthetic data; the collapse's tau moves with its d_f and its binning, and its error is "
                            "indicative"),
    "d_f": ("d_f_collapse", "the moment ratios need neither tau nor a binning; the collapse's d_f moves with its tau"),
}


def _estimator_agreement(rep: Report) -> None:
    """Where two estimators of one exponent differ by more than ``DISAGREE_SIGMA`` combined
    errors, both rows say so and ``choices["disagreements"]`` says which the headline uses."""
    for head, (other, why) in HEADLINE_ESTIMATOR.items():
        a, b = rep.get(head), rep.get(other)
        if a is None or b is None:
            continue
        n = sigma_apart(a, b)
        if not n > DISAGREE_SIGMA:
            continue
        rep.note(head, f"differs from {other} by {n:.1f} combined errors; the headline uses {head}")
        rep.note(other, f"differs from {head} by {n:.1f} combined errors; the headline uses {head}")
        rep.choices.setdefault("disagreements", []).append(
            f"{rep.quote(head)} and {rep.quote(other)} differ by {n:.1f} combined errors: the headline is {head}, "
            f"{why}.")


def _pseudogap(rep: Report, ref: list, opt: AnalysisOptions) -> None:
    """theta from C(l) of the reference group. Not measured when less than
    ``THETA_MIN_DECADES`` of C(l) lies between the T1 floor and the median bond length (a
    window chosen from C(l)), or when its spread over fit windows cannot be estimated; its
    error is the bootstrap error and that spread in quadrature."""
    from .pseudogap import EDGES, BondHistogram, PseudoGap

    bls = [s["bl"] for s in ref if s["bl"].n_samples]
    l_T1 = ref[0]["run"].l_T1
    t1_ratio = float(ref[0]["run"].config.get("t1_ratio", 1.25))
    if not bls or not (opt.lmin is not None or l_T1):
        why = "no bond lengths in the steady state" if not bls else "no l_T1 and no --lmin"
        rep.not_measured("theta", why)
        rep.not_measured("theta_mle", why)
        return
    try:
        L = BondHistogram.concat(bls)
        short = None
        if opt.lmin is not None:
            lmin = opt.lmin
            lmax = opt.lmax if opt.lmax is not None else 10 * lmin
            how = "given"
        else:
            # From C(l) itself, clear of the flips' pile-up just above t1_ratio l_T1.
            floor = 2.0 * t1_ratio * l_T1
            lmin, lmax, how = PseudoGap.auto_window(L, floor)
            decades = math.log10(lmax / lmin)
            if decades < THETA_MIN_DECADES - 1e-9:
                below = np.flatnonzero(L.C() <= 0.5)
                median = float(EDGES[below[-1]]) if len(below) else math.nan
                short = (f"less than {THETA_MIN_DECADES:g} decade of C(l) between the T1 floor 2 t1_ratio l_T1 = "
                         f"{floor:.3g} and the median bond length {median:.3g} (the widest window, "
                         f"[{lmin:.3g}, {lmax:.3g}], spans {decades:.2g} decade)")
            if opt.lmax is not None:
                lmax = opt.lmax
        rep.choices["pseudogap_window"] = [lmin, lmax]
        rep.choices["pseudogap_window_rule"] = how
        pg = PseudoGap(L, lmin, lmax, n_boot=opt.n_boot, seed=opt.seed).run()
        g = pg.results
        rep.objects["pseudogap"] = pg
        lmins = np.geomspace(lmin, 10 * lmin, 5)
        lmaxs = np.geomspace(2 * lmin, 100 * lmin, 7)
        win = PseudoGap.window_grid(L, lmins, lmaxs, n_boot=min(opt.n_boot, 50), seed=opt.seed)
        rep.tables["pseudogap_windows"] = win.table
        # The spread over the windows a careful choice could have made: inside [the chosen
        # window's lower end, the median bond length], at least half a decade wide (the grid
        # also reaches windows into the bulk, which measure something else).
        below = np.flatnonzero(L.C() <= 0.5)
        top = float(EDGES[below[-1]]) if len(below) else math.inf
        t = win.table
        admissible = (t.lmax <= top * (1 + 1e-9)) & (t.lmax / t.lmin >= 10 ** 0.5 * (1 - 1e-9))
        ok = t[admissible & np.isfinite(t.theta)]
        spread = float(np.std(ok.theta)) if len(ok) > 1 else math.nan
        rep.choices["theta_window_spread"] = spread
        total = math.hypot(g.theta_err, spread)
        method = "cumulative fit; error: bootstrap over samples and spread over fit windows, in quadrature"
        window = f"window [{lmin:.4g}, {lmax:.4g}]"
        if short is not None:
            rep.not_measured("theta", short, value=g.theta, err=total, method=method)
            rep.not_measured("theta_mle", short, value=g.theta_mle, err=g.theta_mle_err, method="MLE in window")
        else:
            if np.isfinite(spread):
                rep.add("theta", g.theta, total, method, g.n_samples,
                        f"{window}, residual {g.residual:.3g}; bootstrap {round_error(g.theta_err)}, "
                        f"spread over {len(ok)} windows {round_error(spread)}")
            else:
                rep.not_measured("theta", f"its spread over fit windows could not be estimated ({len(ok)} of "
                                          f"{len(win.table)} windows of the grid fitted)",
                                 value=g.theta, err=g.theta_err, method=method)
            rep.add("theta_mle", g.theta_mle, g.theta_mle_err, "MLE in window, bootstrap", g.n_in_window, window)
        fig, axes = _fig(3)
        pg.plot(axes[0])
        win.plot(axes[1])
        win.plot_windows(axes[2])
        rep.figures["pseudogap"] = fig
        rep.caption("pseudogap", f"{_where((ref[0]['run'].n_cells, ref[0]['run'].v))}: {{runs}}, "
                                 f"{g.n_samples} samples of the bond lengths just after avalanches",
                    [s["key"] for s in ref])
    except FIT_ERRORS as e:
        rep.not_measured("theta", str(e))
        rep.not_measured("theta_mle", str(e))


def choices_text(rep: Report, censored: Sequence[tuple[str, float]] | None = None) -> list[str]:
    """How the numbers were chosen, in sentences, from ``rep.choices``: the reference group,
    steady-state fallbacks, ``delta_t`` (and a fallback of the scan), ``xmin``, the pseudo-gap
    window, the sizes of ``d_f``, the runs censored at a tear (``censored``: (run, used v t)
    pairs, default ``choices["censored"]``) and estimators that disagree."""
    c = rep.choices
    out = []
    ref = c.get("reference_group")
    if ref:
        where = "v = 0 (quasistatic)" if ref["v"] == 0 else f"v = {ref['v']:g}"
        out.append(f"tau, z/d_f and theta come from the reference group N = {ref['n_cells']}, {where} "
                   f"({ref['n_runs']} run{'s' if ref['n_runs'] != 1 else ''}), the slowest speed's largest size.")
    ss = c.get("steady_state", {})
    fb = [k for k, x in ss.items() if str(x.get("rule", "")).startswith("fallback")]
    if fb:
        out.append(f"The steady state of {len(fb)} of {len(ss)} runs is their last fifth "
                   f"({', '.join(Path(k).name for k in fb[:6])}{' ...' if len(fb) > 6 else ''}): the rule "
                   "2 <F>_late / kappa would have left less.")
    rule, dt = c.get("dt_sample_rule"), c.get("dt_sample")
    if rule == "scan recommended":
        scan = c.get("dt_scan", {})
        out.append(f"delta_t = {dt:.3g}, the delta_t scan's recommendation (split up to "
                   f"{scan.get('split_limit', math.nan):.3g}, merged from {scan.get('merge_limit', math.nan):.3g}).")
    elif rule and rule.startswith("fallback"):
        out.append(f"**The delta_t scan found no delta_t that neither splits nor merges avalanches (with 30 or more "
                   f"of them): delta_t falls back to 4 recording intervals, {dt:.3g}**; tau, z/d_f, d_f and the "
                   "collapse depend on it.")
    elif rule == "given":
        out.append(f"delta_t = {dt:.3g} (given).")
    if c.get("xmin") is not None:
        how = {"ks": "the Kolmogorov-Smirnov choice", "given": "given"}.get(c.get("xmin_rule"), c.get("xmin_rule"))
        out.append(f"xmin = {c['xmin']:.3g} ({how}): tau, z/d_f and the moment ratios use S >= xmin.")
    if c.get("pseudogap_window"):
        a, b = c["pseudogap_window"]
        out.append(f"theta's window [{a:.3g}, {b:.3g}]: {c.get('pseudogap_window_rule', '')}.")
    fss = c.get("finite_size")
    if fss:
        where = "v = 0 (quasistatic)" if fss["v"] == 0 else f"v = {fss['v']:g}"
        out.append(f"d_f and the collapse from N = {', '.join(str(n) for n in fss['n_cells'])} at {where} "
                   f"({fss['rule']}).")
    cens = list(censored) if censored is not None else [(x["run"], x["used_vt"]) for x in c.get("censored", [])]
    if cens:
        refs = set(c.get("reference_runs", []))
        n_ref = sum(1 for name, _ in cens if name in refs)
        one = len(cens) == 1
        out.append(f"{len(cens)} run{'' if one else 's'} tore and enter{'s' if one else ''} up to "
                   f"{'its' if one else 'their'} tear, censored "
                   f"({', '.join(f'{Path(n).name} up to v t = {vt:.1f}' for n, vt in cens[:6])}"
                   f"{' ...' if len(cens) > 6 else ''})"
                   + (f"; {n_ref} of them in the reference group" if n_ref else "") + ".")
    out += c.get("disagreements", [])
    return out


def not_measured_text(rep: Report) -> list[str]:
    """One line per reason in ``rep.skipped``, the quantities that share it named together."""
    by_reason: dict[str, list[str]] = {}
    for name, why in rep.skipped.items():
        by_reason.setdefault(why, []).append(name)
    return [f"{', '.join(names)}: {why}" for why, names in by_reason.items()]


def summary_markdown(rep: Report) -> str:
    """The exponents table as Markdown, every value rounded to its error (``round_to_error``);
    only measurements have rows (what is not measured is in ``rep.skipped``)."""
    rows = [[r["name"], round_to_error(r["value"], r["err"]), r["method"], r["n"], r["notes"]]
            for r in rep.exponents_rows]
    return to_markdown_table(rows, ["name", "value ± err", "method", "n", "notes"],
                             align=["l", "r", "l", "r", "l"])

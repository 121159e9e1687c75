"""Avalanches of the tissue traction ``F(t)``: detection, the ``delta_t`` scan, the v check.

Definitions (MODEL.md, measurement 2). ``F`` is resampled every ``dt_sample`` time units.
An avalanche is a maximal run of consecutive decreases of the resampled ``F``. With ``i`` the
sample before the first decrease and ``j`` the last decreasing sample:

* size ``S = N [F_i - F_j] / kappa`` (the observed net drop, no correction for the loading
  that goes on during the avalanche), dimensionless;
* duration ``T = (j - i) dt_sample``, the number of decreasing samples times ``dt_sample``;
* start time ``t_i`` and end time ``t_j``.

Resampling: by default "previous" (zero-order hold): the value at grid time ``t0 + k dt`` is
the last recorded sample at or before it (with a tolerance of ``1e-9 dt`` for round-off in
the grid). It never invents values between records, so a recorded plateau stays a plateau;
``resample="linear"`` interpolates linearly instead.
"""

from __future__ import annotations

import math
from typing import Mapping, Sequence

import numpy as np
import pandas as pd

from ..runs.steady import runs_of_decrease
from ._base import AnalysisBase, axis_label, get_axis

__all__ = ["Avalanches", "QuasistaticAvalanches", "compare_velocities", "plot_scan", "plot_velocity_check"]


def _as_runs(time, F) -> list[tuple[np.ndarray, np.ndarray]]:
    """Normalise (time, F) given as arrays or lists of arrays to a list of pairs."""
    def is_seq_of_arrays(x):
        return isinstance(x, (list, tuple)) and len(x) > 0 and np.ndim(x[0]) == 1

    if is_seq_of_arrays(time) or is_seq_of_arrays(F):
        if not (is_seq_of_arrays(time) and is_seq_of_arrays(F)) or len(time) != len(F):
            raise ValueError("time and F must both be arrays or lists of arrays of equal length")
        pairs = list(zip(time, F))
    else:
        pairs = [(time, F)]
    out = []
    for t, f in pairs:
        t = np.asarray(t, dtype=np.float64).ravel()
        f = np.asarray(f, dtype=np.float64).ravel()
        if t.shape != f.shape:
            raise ValueError("each time array must match its F array")
        if len(t) > 1 and np.any(np.diff(t) <= 0):
            raise ValueError("time must be strictly increasing")
        out.append((t, f))
    return out


def resample(t: np.ndarray, F: np.ndarray, dt: float, method: str = "previous"
             ) -> tuple[np.ndarray, np.ndarray]:
    """Resample ``F(t)`` (shapes (n,)) on the grid ``t[0] + k dt``, ``k = 0..floor((t[-1]-t[0])/dt)``.

    Returns ``(grid, F_grid)``. ``method`` is "previous" (zero-order hold) or "linear".
    """
    if dt <= 0:
        raise ValueError("dt_sample must be positive")
    span = t[-1] - t[0]
    n = int(math.floor(span / dt * (1 + 1e-12) + 1e-9)) + 1
    grid = t[0] + dt * np.arange(n)
    if method == "previous":
        idx = np.searchsorted(t, grid + 1e-9 * dt, side="right") - 1
        return grid, F[np.clip(idx, 0, len(t) - 1)]
    if method == "linear":
        return grid, np.interp(grid, t, F)
    raise ValueError(f"unknown resampling method {method!r}")


_runs_of_decrease = runs_of_decrease  # the steady-state rule's, one definition (vertexflow.runs.steady)


def _loaded(gaps: pd.DataFrame, rate: float, load_frac: float, dt: float) -> np.ndarray:
    """Loaded-gap test of :meth:`Avalanches.split_merge` for a gaps table."""
    allowance = np.maximum(gaps.duration.to_numpy() - dt, 0.0)
    return gaps.rise.to_numpy() >= load_frac * rate * allowance * (1 - 1e-9)


class Avalanches(AnalysisBase):
    """Avalanches of ``F(t)`` sampled every ``dt_sample``.

    Parameters
    ----------
    time : array, shape (n,), or list of such arrays
        Recorded times (time units), strictly increasing within each run.
    F : array, shape (n,), or list of such arrays
        Tissue traction ``F(t)`` (float64, force units) at those times. Several runs may be
        given as lists; an avalanche is never joined across two runs.
    n_cells : int
        Number of cells ``N``.
    kappa : float
        Traction spring stiffness.
    dt_sample : float
        Sampling interval (time units).
    resample : {"previous", "linear"}
        Resampling rule (see module docstring). Default "previous".
    threshold : float
        A step counts as a decrease when ``F_{k+1} < F_k - threshold`` (default 0, exactly the
        MODEL.md definition).
    drop_incomplete : bool
        Drop avalanches that touch either end of a run (starting at its first sample or still
        decreasing at its last), since they may not be maximal. Default True.

    Results
    -------
    sizes (n_av,), durations (n_av,), starts (n_av,), ends (n_av,) (times), run_index (n_av,),
    n_avalanches, n_incomplete, dt_sample, mean_size, mean_size_err, loading_rate (median
    rise of ``F`` per unit time over non-decreasing samples), and gaps (DataFrame of the
    intervals between consecutive avalanches in a run: run, t_from, t_to, duration, rise).

    Example
    -------
    >>> from vertexflow.analysis import Avalanches
    >>> from vertexflow.analysis.synthetic import sawtooth
    >>> t, F = sawtooth([0, 10, 11, 20, 22, 30], [0, 1e-3, 0.0, 9e-4, 1e-4, 9e-4], 0.01)
    >>> r = Avalanches(t, F, n_cells=100, kappa=0.01, dt_sample=0.1).run().results
    >>> r.sizes.round(6).tolist(), r.durations.round(6).tolist()
    ([10.0, 8.0], [1.0, 2.0])
    """

    def __init__(self, time, F, n_cells: int, kappa: float, dt_sample: float, *,
                 resample: str = "previous", threshold: float = 0.0,
                 drop_incomplete: bool = True):
        super().__init__()
        self.runs = _as_runs(time, F)
        self.n_cells = int(n_cells)
        self.kappa = float(kappa)
        self.dt_sample = float(dt_sample)
        self.resample = resample
        self.threshold = float(threshold)
        self.drop_incomplete = bool(drop_incomplete)
        self.resampled: list[tuple[np.ndarray, np.ndarray]] = []
        self.scan_table: pd.DataFrame | None = None

    @property
    def recording_interval(self) -> float:
        """Median spacing of the recorded times over all runs (time units)."""
        d = [np.diff(t) for t, _ in self.runs if len(t) > 1]
        return float(np.median(np.concatenate(d))) if d else math.nan

    def _with_dt(self, dt: float) -> "Avalanches":
        return Avalanches([t for t, _ in self.runs], [f for _, f in self.runs], self.n_cells,
                          self.kappa, dt, resample=self.resample, threshold=self.threshold,
                          drop_incomplete=self.drop_incomplete)

    def run(self) -> "Avalanches":
        r = self.results
        dt = self.dt_sample
        sizes, durs, t0s, t1s, runid, complete = [], [], [], [], [], []
        gaps = []
        rises = []
        self.resampled = []
        for k, (t, f) in enumerate(self.runs):
            g, fs = resample(t, f, dt, self.resample)
            self.resampled.append((g, fs))
            if len(g) < 2:
                continue
            inc = np.diff(fs)
            rises.append(inc[inc >= -self.threshold])
            i, j = runs_of_decrease(fs, self.threshold)
            sizes.append(self.n_cells * (fs[i] - fs[j]) / self.kappa)
            durs.append((j - i) * dt)
            t0s.append(g[i])
            t1s.append(g[j])
            runid.append(np.full(len(i), k))
            complete.append((i > 0) & (j < len(g) - 1))
            if len(i) > 1:
                gaps.append(pd.DataFrame({"run": k, "t_from": g[j[:-1]], "t_to": g[i[1:]],
                                          "duration": (i[1:] - j[:-1]) * dt,
                                          "rise": fs[i[1:]] - fs[j[:-1]]}))
        cat = (lambda a, dtype=float: np.concatenate(a).astype(dtype) if a else np.zeros(0, dtype))
        sizes, durs, t0s, t1s = cat(sizes), cat(durs), cat(t0s), cat(t1s)
        runid, complete = cat(runid, int), cat(complete, bool)
        keep = complete if self.drop_incomplete else np.ones(len(sizes), bool)
        r.dt_sample = dt
        r.sizes = sizes[keep]
        r.durations = durs[keep]
        r.starts = t0s[keep]
        r.ends = t1s[keep]
        r.run_index = runid[keep]
        r.n_avalanches = int(keep.sum())
        r.n_incomplete = int((~complete).sum())
        r.gaps = (pd.concat(gaps, ignore_index=True) if gaps else
                  pd.DataFrame(columns=["run", "t_from", "t_to", "duration", "rise"]))
        n = r.n_avalanches
        r.mean_size = float(np.mean(r.sizes)) if n else math.nan
        r.mean_size_err = float(np.std(r.sizes, ddof=1) / math.sqrt(n)) if n > 1 else math.nan
        allr = cat(rises)
        pos = allr[allr > 0]
        r.loading_rate = float(np.median(pos) / dt) if len(pos) else math.nan
        self._done = True
        return self

    # -- sampling diagnostics -----------------------------------------------------------
    def split_merge(self, reference: "Avalanches", loading_rate: float | None = None,
                    load_frac: float = 0.5) -> tuple[float, float]:
        """Splitting and merging fractions of this sampling relative to a finer ``reference``.

        A gap of ``g`` samples between two consecutive avalanches (from the last decreasing
        sample of one to the sample before the first decrease of the next) is *loaded* when
        ``F`` rises over it by at least ``load_frac * loading_rate * (g - 1) * dt``: in a
        genuine quiet interval the springs load the tissue at the steady rate, a pause inside
        one drop does not. One sample interval is allowed for the end of the drop and the
        start of the loading sharing an interval, so a one-sample gap always counts as loaded
        (a pause shorter than about two samples cannot be told from a short quiet interval).

        * split fraction: share of this sampling's gaps that are not loaded (a drop cut in two);
        * merge fraction: share of this sampling's avalanches whose interval ``(start, end)``
          contains the midpoint of a loaded gap of the reference sampling (two drops joined).

        ``loading_rate`` defaults to the reference's ``results.loading_rate``.
        """
        self._require_run()
        reference._require_run()
        rate = reference.results.loading_rate if loading_rate is None else loading_rate
        g = self.results.gaps
        if len(g) and np.isfinite(rate):
            split = float(np.mean(~_loaded(g, rate, load_frac, self.dt_sample)))
        else:
            split = 0.0
        gr = reference.results.gaps
        r = self.results
        if r.n_avalanches == 0:
            return split, 0.0
        if len(gr) == 0 or not np.isfinite(rate):
            return split, 0.0
        loaded = _loaded(gr, rate, load_frac, reference.dt_sample)
        mids = 0.5 * (gr.t_from.to_numpy() + gr.t_to.to_numpy())
        runs = gr.run.to_numpy()
        merged = np.zeros(r.n_avalanches, bool)
        for k in np.unique(r.run_index):
            m = np.sort(mids[loaded & (runs == k)])
            sel = r.run_index == k
            a = np.searchsorted(m, r.starts[sel], side="right")
            b = np.searchsorted(m, r.ends[sel], side="left")
            merged[sel] = b > a
        return split, float(np.mean(merged))

    def scan(self, dt_values: Sequence[float], *, reference_dt: float | None = None,
             xmin: float | None = None, xmax: float | None = None, n_boot: int = 100,
             load_frac: float = 0.5, max_split_frac: float = 0.05, max_merge_frac: float = 0.05,
             min_avalanches: int = 30, duration_smin: float | None = None,
             seed: int | None = 0) -> pd.DataFrame:
        """How the avalanche statistics move with ``dt_sample``.

        For each ``dt`` in ``dt_values`` (time units): number of avalanches, mean size (± s.e.),
        fitted ``tau`` (:class:`PowerLawFit`, ``xmin`` fixed if given, else KS per ``dt``;
        ``xmax`` honoured), ``z/d_f`` (:class:`DurationScaling` above ``duration_smin``), and the split / merge fractions of
        :meth:`split_merge` against the finest ``dt`` (or ``reference_dt``).

        Criterion: a ``dt`` is flagged ``split`` when its split fraction exceeds
        ``max_split_frac`` and ``merged`` when its merge fraction exceeds ``max_merge_frac``;
        it is ``ok`` when neither holds and it has at least ``min_avalanches`` avalanches.
        A ``dt`` below the recording interval (median spacing of ``time``) repeats records,
        which splits every drop: it is flagged ``split`` (column ``below_recording``), and the
        reference is the smallest ``dt`` at or above the recording interval.
        ``table.attrs`` holds ``split_limit`` (largest split ``dt``), ``merge_limit`` (smallest
        merged ``dt``), ``recommended_dt`` (the ok ``dt`` closest to the geometric centre of
        the ok range), ``loading_rate`` and the criterion. The table is also kept as
        ``self.scan_table``; draw it with :func:`plot_scan`.
        """
        from .durations import DurationScaling
        from .powerlaw_fit import PowerLawFit

        dts = np.sort(np.asarray(dt_values, float))
        rec = self.recording_interval
        below = dts < rec * (1 - 1e-9)
        if reference_dt is None:
            # the finest sampling that still sees a new record in every interval
            ref_dt = float(dts[~below][0]) if (~below).any() else rec
        else:
            ref_dt = float(reference_dt)
        ref = self._with_dt(ref_dt).run()
        rate = ref.results.loading_rate
        rows = []
        for dt in dts:
            av = ref if dt == ref_dt else self._with_dt(float(dt)).run()
            r = av.results
            split, merge = av.split_merge(ref, rate, load_frac)
            row = dict(dt_sample=float(dt), n_avalanches=r.n_avalanches, mean_size=r.mean_size,
                       mean_size_err=r.mean_size_err, tau=math.nan, tau_err=math.nan,
                       xmin=math.nan, z_over_df=math.nan, z_over_df_err=math.nan,
                       split_frac=split, merge_frac=merge)
            if r.n_avalanches >= min_avalanches:
                try:
                    pf = PowerLawFit(r.sizes, xmin=xmin, xmax=xmax, n_boot=n_boot,
                                     compare=False, min_tail=min(50, max(10, r.n_avalanches // 4)),
                                     seed=seed).run().results
                    row.update(tau=pf.tau, tau_err=pf.tau_err, xmin=pf.xmin)
                except ValueError:
                    pass
                try:
                    ds = DurationScaling(r.sizes, r.durations, n_boot=n_boot,
                                         smin=duration_smin, seed=seed).run().results
                    row.update(z_over_df=ds.z_over_df, z_over_df_err=ds.z_over_df_err)
                except ValueError:
                    pass
            rows.append(row)
        tab = pd.DataFrame(rows)
        tab["below_recording"] = below
        tab["split"] = (tab.split_frac > max_split_frac) | below
        tab["merged"] = tab.merge_frac > max_merge_frac
        tab["ok"] = ~tab.split & ~tab.merged & (tab.n_avalanches >= min_avalanches)
        split_dts = tab.dt_sample[tab.split]
        merge_dts = tab.dt_sample[tab.merged]
        ok = tab.dt_sample[tab.ok].to_numpy()
        rec = math.nan
        if len(ok):
            centre = math.exp(0.5 * (math.log(ok.min()) + math.log(ok.max())))
            rec = float(ok[np.argmin(np.abs(np.log(ok) - math.log(centre)))])
        tab.attrs.update(
            split_limit=float(split_dts.max()) if len(split_dts) else math.nan,
            merge_limit=float(merge_dts.min()) if len(merge_dts) else math.nan,
            recommended_dt=rec, reference_dt=ref_dt, loading_rate=rate,
            criterion=(f"gap loaded if rise >= {load_frac} * loading_rate * (duration - dt); "
                       f"split if unloaded-gap fraction > {max_split_frac}; merged if fraction "
                       f"of avalanches spanning a loaded gap at dt={ref_dt:g} > {max_merge_frac}"),
        )
        self.scan_table = tab
        return tab

    # -- plotting ----------------------------------------------------------------------
    def plot(self, ax=None, run: int = 0):
        """Resampled ``F(t)`` of one run with the decreasing samples of avalanches in red."""
        self._require_run()
        ax = get_axis(ax)
        g, fs = self.resampled[run]
        ax.plot(g, fs, "-", lw=0.8, color="0.3", label=f"F, dt_sample={self.dt_sample:g}")
        r = self.results
        for a, b in zip(r.starts[r.run_index == run], r.ends[r.run_index == run]):
            m = (g >= a - 1e-12) & (g <= b + 1e-12)
            ax.plot(g[m], fs[m], "-", lw=1.2, color="tab:red")
        ax.set_xlabel(axis_label("t", "time"))
        ax.set_ylabel(axis_label("F", "force"))
        return ax


class QuasistaticAvalanches(AnalysisBase):
    """Avalanches of quasistatic runs: every load step whose relaxation made T1s is one.

    No sampling interval enters: the quasistatic driver relaxes to rest after each load, so
    avalanches never overlap (``vertexflow.drivers.quasistatic``).

    Parameters
    ----------
    D, F_before, F_after, n_t1, relax_time : arrays, shape (n,), or lists of such arrays (one
        per run): the load steps (anchor displacement after each, mean traction just after
        the load and at rest, T1s in the relaxation, its duration in time units).
    n_cells : int
        Number of cells ``N``.
    kappa : float
        Traction spring stiffness.

    Results
    -------
    sizes ``S = N (F_before - F_after) / kappa`` (n_av,), durations (relaxation times, n_av,),
    n_t1 (n_av,), starts and ends (the displacement ``D`` of each, n_av,), run_index (n_av,),
    n_avalanches, n_load_steps, n_incomplete (0: a relaxation is always complete), mean_size,
    mean_size_err, dt_sample (nan: none is used) and gaps (the load steps between avalanches:
    run, t_from, t_to (displacements), duration (load steps), rise of F).
    """

    def __init__(self, D, F_before, F_after, n_t1, relax_time, n_cells: int, kappa: float):
        super().__init__()
        cols = [D, F_before, F_after, n_t1, relax_time]
        if len(D) and np.ndim(D[0]) == 1:
            self.runs = [tuple(np.asarray(c[k], np.float64) for c in cols) for k in range(len(D))]
        else:
            self.runs = [tuple(np.asarray(c, np.float64) for c in cols)]
        for r in self.runs:
            if len({len(a) for a in r}) != 1:
                raise ValueError("D, F_before, F_after, n_t1 and relax_time must have the same length")
        self.n_cells = int(n_cells)
        self.kappa = float(kappa)

    @classmethod
    def from_frames(cls, frames: Sequence[pd.DataFrame], n_cells: int, kappa: float) -> "QuasistaticAvalanches":
        """From load-step tables (columns ``D``, ``F_before``, ``F_after``, ``n_t1``, ``relax_time``)."""
        return cls(*[[np.asarray(f[c]) for f in frames] for c in ("D", "F_before", "F_after", "n_t1", "relax_time")],
                   n_cells=n_cells, kappa=kappa)

    def run(self) -> "QuasistaticAvalanches":
        r = self.results
        sizes, durs, nt1, Ds, runid, gaps = [], [], [], [], [], []
        for k, (D, Fb, Fa, n, T) in enumerate(self.runs):
            av = np.flatnonzero(n > 0)
            sizes.append(self.n_cells * (Fb[av] - Fa[av]) / self.kappa)
            durs.append(T[av])
            nt1.append(n[av].astype(np.int64))
            Ds.append(D[av])
            runid.append(np.full(len(av), k))
            if len(av) > 1:
                gaps.append(pd.DataFrame({"run": k, "t_from": D[av[:-1]], "t_to": D[av[1:]],
                                          "duration": np.diff(av).astype(float),
                                          "rise": Fb[av[1:]] - Fa[av[:-1]]}))
        cat = (lambda a, dtype=float: np.concatenate(a).astype(dtype) if a else np.zeros(0, dtype))
        r.sizes, r.durations, r.n_t1 = cat(sizes), cat(durs), cat(nt1, np.int64)
        r.starts = r.ends = cat(Ds)
        r.run_index = cat(runid, int)
        r.n_avalanches = int(len(r.sizes))
        r.n_load_steps = int(sum(len(x[0]) for x in self.runs))
        r.n_incomplete = 0
        r.dt_sample = math.nan
        n = r.n_avalanches
        r.mean_size = float(np.mean(r.sizes)) if n else math.nan
        r.mean_size_err = float(np.std(r.sizes, ddof=1) / math.sqrt(n)) if n > 1 else math.nan
        r.gaps = (pd.concat(gaps, ignore_index=True) if gaps else
                  pd.DataFrame(columns=["run", "t_from", "t_to", "duration", "rise"]))
        self._done = True
        return self


def plot_scan(table: pd.DataFrame, axes=None):
    """Supplementary figure of a ``delta_t`` scan: four panels (count, mean size, tau, z/d_f).

    ``axes``: sequence of four matplotlib axes, or None to make a 2x2 figure. Split region
    (``dt <= split_limit``) and merge region (``dt >= merge_limit``) are shaded. Returns the axes.
    """
    if axes is None:
        import matplotlib.pyplot as plt

        _, axes = plt.subplots(2, 2, figsize=(8, 6), constrained_layout=True, sharex=True)
    axes = np.ravel(axes)
    dt = table.dt_sample.to_numpy()
    panels = [("n_avalanches", None, "number of avalanches"),
              ("mean_size", "mean_size_err", axis_label(r"$\langle S\rangle$", "dimensionless")),
              ("tau", "tau_err", axis_label(r"$\tau$", "dimensionless")),
              ("z_over_df", "z_over_df_err", axis_label(r"$z/d_f$", "dimensionless"))]
    sl = table.attrs.get("split_limit", math.nan)
    ml = table.attrs.get("merge_limit", math.nan)
    for ax, (col, err, lab) in zip(axes, panels):
        y = table[col].to_numpy(float)
        e = None if err is None else table[err].to_numpy(float)
        ax.errorbar(dt, y, yerr=e, fmt="o-", ms=3)
        ax.set_xscale("log")
        if col in ("n_avalanches", "mean_size") and np.any(np.nan_to_num(y) > 0):
            ax.set_yscale("log")
        ax.set_ylabel(lab)
        if np.isfinite(sl):
            ax.axvspan(dt.min() / 1.2, sl, color="tab:blue", alpha=0.12, lw=0)
        if np.isfinite(ml):
            ax.axvspan(ml, dt.max() * 1.2, color="tab:red", alpha=0.12, lw=0)
        rec = table.attrs.get("recommended_dt", math.nan)
        if np.isfinite(rec):
            ax.axvline(rec, color="k", ls=":", lw=1)
    for ax in axes[-2:]:
        ax.set_xlabel(axis_label(r"sampling interval $\delta t$", "time"))
    axes[0].set_title("shaded: split (blue) / merged (red)", fontsize="small")
    return axes


def compare_velocities(series_by_v: Mapping[float, tuple], n_cells: int, kappa: float,
                       dt_sample: float, *, xmin: float | None = None, xmax: float | None = None,
                       duration_smin: float | None = None, reference_factor: float = 4.0,
                       n_boot: int = 100, load_frac: float = 0.5, n_sigma: float = 2.0,
                       seed: int | None = 0, **avalanche_kwargs) -> pd.DataFrame:
    """Do the avalanche statistics at one ``dt_sample`` hold as ``v`` decreases?

    ``series_by_v`` maps each driving speed ``v`` to ``(time, F)`` (arrays or lists of arrays
    per run, as for :class:`Avalanches`). For each ``v``: number of avalanches, mean size,
    ``tau`` and ``z/d_f`` with errors, and the split / merge fractions at ``dt_sample`` against
    ``max(dt_sample / reference_factor, recording interval)``; ``xmin``/``xmax`` go to :class:`PowerLawFit`,
    ``duration_smin`` to :class:`DurationScaling`. ``tau_dev_sigma`` and ``z_dev_sigma`` are the deviations
    from the smallest ``v`` in combined standard errors; ``consistent`` is True when both are
    below ``n_sigma`` (the smallest-v row is its own reference). Rows sorted by decreasing v.
    """
    from .durations import DurationScaling
    from .powerlaw_fit import PowerLawFit

    rows = []
    for v in sorted(series_by_v, reverse=True):
        t, F = series_by_v[v]
        av = Avalanches(t, F, n_cells, kappa, dt_sample, **avalanche_kwargs).run()
        ref_dt = max(dt_sample / reference_factor, av.recording_interval)
        ref = av._with_dt(ref_dt).run()
        split, merge = av.split_merge(ref, None, load_frac)
        r = av.results
        row = dict(v=float(v), n_avalanches=r.n_avalanches, mean_size=r.mean_size,
                   mean_size_err=r.mean_size_err, tau=math.nan, tau_err=math.nan,
                   z_over_df=math.nan, z_over_df_err=math.nan, split_frac=split,
                   merge_frac=merge)
        try:
            pf = PowerLawFit(r.sizes, xmin=xmin, xmax=xmax, n_boot=n_boot, compare=False,
                             min_tail=min(50, max(10, r.n_avalanches // 4)), seed=seed).run().results
            row.update(tau=pf.tau, tau_err=pf.tau_err)
        except ValueError:
            pass
        try:
            ds = DurationScaling(r.sizes, r.durations, smin=duration_smin, n_boot=n_boot,
                                 seed=seed).run().results
            row.update(z_over_df=ds.z_over_df, z_over_df_err=ds.z_over_df_err)
        except ValueError:
            pass
        rows.append(row)
    tab = pd.DataFrame(rows)
    low = tab.iloc[-1]
    for q, col in (("tau", "tau_dev_sigma"), ("z_over_df", "z_dev_sigma")):
        err = np.sqrt(tab[q + "_err"] ** 2 + low[q + "_err"] ** 2)
        dev = (tab[q] - low[q]).abs() / err
        dev.iloc[-1] = 0.0
        tab[col] = dev
    tab["consistent"] = (tab.tau_dev_sigma < n_sigma) & (tab.z_dev_sigma < n_sigma)
    tab.attrs.update(dt_sample=dt_sample, reference_v=float(low.v), n_sigma=n_sigma)
    return tab


def plot_velocity_check(table: pd.DataFrame, ax=None):
    """``tau`` and ``z/d_f`` against ``v`` from :func:`compare_velocities`; returns the axis."""
    ax = get_axis(ax)
    ax.errorbar(table.v, table.tau, yerr=table.tau_err, fmt="o-", label=r"$\tau$")
    ax.errorbar(table.v, table.z_over_df, yerr=table.z_over_df_err, fmt="s-", label=r"$z/d_f$")
    ax.set_xscale("log")
    ax.set_xlabel(axis_label("v", "speed"))
    ax.set_ylabel(axis_label("exponent", "dimensionless"))
    ax.set_title(f"dt_sample = {table.attrs.get('dt_sample', float('nan')):g}", fontsize="small")
    ax.legend(fontsize="small")
    return ax


Avalanches.compare_velocities = staticmethod(compare_velocities)
Avalanches.plot_scan = staticmethod(plot_scan)

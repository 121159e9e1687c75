"""Convergence of the loading curve F(v t) in the time step dt and the T1 threshold l_T1.

The study behind ``docs/convergence.md``. Its runs are a sweep like any other
(``experiments/convergence.toml``, written by ``--write-sweep``), run by the sweep machinery
(``vertexflow.study.sweep``: Dask workers, finished runs skipped, partial ones resumed, runs the
physics stopped kept with their series) and analysed here from the study directory. Every run
follows the reference protocol of ``vertexflow.runs.runner`` on a plain Voronoi tissue from ``seed``
(the study predates the Lloyd-relaxed default): passive relaxation for ``relax`` time units
with T1s on and springs frozen, then driving from v t = 0.

Studies (each an ensemble of ``--seeds`` seeds; the same seeds in every configuration, so the
comparisons are paired: the quenched polarity field and the initial tissue are shared):

* ``dt``    : the loading curve for each dt of ``--dt`` at l_T1 = ``--l-t1-ref``, at ``--v``;
              and at ``--v-slow`` (0: skip) for each dt of ``--dt-slow``, until ``--until-slow``;
* ``lt1``   : for each l_T1 of ``--l-t1`` at dt = ``--lt1-dt``;
* ``relax`` : the mean vertex speed of the passive relaxation against time (the runner's 200
              samples of it), to ``--relax-study`` time units, for N = ``--n-cells`` and
              ``--n-big``, and the T1 count (with the repeated flips of one bond, "ping-pong")
              against dt;
* ``big``   : an ensemble at N = ``--n-big`` at the reference dt, for the fold frequency and
              the wall time per time unit;
* ``stuck`` : a step-by-step diagnostic of bonds that pass through zero length within one step
              (not a run: Python per step, cached as ``OUT/diagnostics/<tag>.npz``).

The summary goes to ``OUT/summary.json`` and ``OUT/table.csv``; the figure to ``--figure``.

    python experiments/convergence.py --write-sweep                       # experiments/convergence.toml
    vertexflow sweep experiments/convergence.toml --out runs/convergence  # or let the script run it:
    python experiments/convergence.py --out runs/convergence --workers 2
    python experiments/convergence.py --out runs/convergence --report-only
"""

from __future__ import annotations

import argparse
import csv
import json
import os
import time
from pathlib import Path

import numpy as np

from vertexflow.runs.config import RunConfig, make_config
from vertexflow.schema import N_SERIES, SERIES_VARS

SWEEP_FILE = Path(__file__).resolve().with_suffix(".toml")

#: Column of each series quantity in the study's rows, which hold ``SERIES_VARS`` in order.
S_TIME, S_VT, S_F, S_W, S_NT1, S_SPEED = map(SERIES_VARS.index, ("time", "vt", "F", "W", "n_t1", "mean_speed"))

#: The study's values of the run parameters where they are not ``RunConfig``'s defaults: the
#: reference protocol on a plain Voronoi tissue of 100 cells, driven at v = 0.01 to v t = 20.
CASE_DEFAULTS = {"n_cells": 100, "v": 1e-2, "until": 20.0, "record_every": 1.0, "initial_points": "voronoi"}
#: The parameters a case gives its sweep entry (in this order), beside ``record_every``.
RUN_KEYS = ("n_cells", "seed", "v", "dt", "l_T1", "relax", "until", "Lambda", "kappa", "t1_ratio",
            "initial_points")


def make_case(**values) -> RunConfig:
    """One case of the study: the configuration of its driven run, ``CASE_DEFAULTS`` where not
    given. A step beyond the T1 bound (``dt > l_T1 / Lambda``) is allowed: the study shows what
    it does."""
    values = {**CASE_DEFAULTS, **values}
    given = RunConfig.model_construct(**values)  # the defaults filled in, not yet checked
    if given.dt > given.l_T1 / given.Lambda:
        values.setdefault("allow_large_dt", True)
    return make_config(**values)


def case_tag(case: RunConfig) -> str:
    """The file name stem of a case's cached diagnostic."""
    return (f"N{case.n_cells}_v{case.v:g}_dt{case.dt:g}_l{case.l_T1:g}_r{case.relax:g}"
            f"_u{case.until:g}_s{case.seed}")


#: A relaxation-only run drives this far (v t) after its relaxation: just enough to be a run.
RELAX_ONLY_UNTIL = 1e-3

#: The sweep parameters that name a run (together they tell every case of the study apart).
NAME_KEYS = ["n_cells", "v", "dt", "l_T1", "relax", "until", "seed"]


def case_run(case: RunConfig, relax_only: bool = False) -> dict:
    """The sweep entry (run parameters) of ``case``: the runner's protocol on a plain Voronoi
    tissue. A relaxation-only run (the relaxation study) drives for ``RELAX_ONLY_UNTIL``."""
    run = {k: getattr(case, k) for k in RUN_KEYS}
    if relax_only:
        run["until"] = RELAX_ONLY_UNTIL
    run["record_every"] = min(case.record_every, run["until"] / case.v)
    if case.allow_large_dt:
        run["allow_large_dt"] = True
    return run


def results_from_run(run, case: RunConfig | None = None) -> dict:
    """A run read back (``vertexflow.open_run``, finished or stopped by the physics) as the
    study's dict of arrays and scalars: ``relax`` and ``drive`` series rows (time, vt, F, W,
    n_t1, mean_speed), ``relax_events`` / ``drive_events`` (step, bond), ``status`` ('ok', 'fold'
    for a crushed or torn cell, 'error' otherwise), ``stop_time``, ``relax_t1``, ``message``,
    the wall time of the run (``wall_drive``) and its ``case`` (the case's parameters; the run's
    own when no case is given)."""

    def rows(ds):
        if ds is None or not len(ds.get("time", [])):
            return np.zeros((0, N_SERIES))
        return np.column_stack([np.asarray(ds[k].values, float) for k in SERIES_VARS])

    st = run.status.get("status", {})
    state = st.get("state", "")
    cause = st.get("cause", "")
    ev = run.events
    if len(ev):
        step = ev["step"].to_numpy(np.int64)
        bond = ev["bond"].to_numpy(np.int64)
        rel = (ev["phase"] == "relax").to_numpy()
        relax_events = np.column_stack([step[rel], bond[rel]])
        drive_events = np.column_stack([step[~rel], bond[~rel]])
    else:
        relax_events = drive_events = np.zeros((0, 2), np.int64)
    if case is None:
        case = make_config(**run.config)
    out = {"status": "ok" if state == "finished" else ("fold" if cause in ("crushed", "torn") else "error"),
           "stop_time": float(st.get("time", np.nan)) if state != "finished" else np.nan,
           "stop_cell": -1, "stop_sides": -1, "message": str(st.get("reason", "")),
           "relax_t1": int(st.get("t1_relax", len(relax_events))),
           "wall_relax": 0.0, "wall_drive": float(st.get("wall_seconds", 0.0)),
           "relax": rows(run.relax), "drive": rows(run.series),
           "relax_events": relax_events, "drive_events": drive_events, "case": case.model_dump()}
    out["phase_stopped"] = "" if state == "finished" else str(st.get("phase", ""))
    return out


def count_reversals(case: RunConfig, drive_until: float | None = None) -> dict:
    """Step ``case`` one step at a time and count the bonds that pass through zero length
    within one step (missed T1s: the bond vector reverses, ``e_new . e_old < 0``, without a
    T1 on it in that step), in the relaxation and in the driving (to ``drive_until`` in v t).

    A bond that shrinks by more than ``l_T1`` in one step can jump over the T1 window; this
    measures how often that happens for the (dt, l_T1) of ``case``. Slow (Python per step):
    a diagnostic, not part of the reference protocol.
    """
    from vertexflow.errors import VertexflowError
    from vertexflow.engine.mesh import sphere_tissue
    from vertexflow.engine.simulation import Simulation

    tissue = sphere_tissue(case.n_cells, case.seed, Lambda=case.Lambda)
    sim = Simulation(tissue, kappa=case.kappa, v=case.v, dt=case.dt, l_T1=case.l_T1,
                     t1_ratio=case.t1_ratio, record_stride=10**9)
    t = sim.tissue
    b = t.bonds

    def vec():
        return t.geometry.displacement(t.vertices[b[:, 0]], t.vertices[b[:, 1]])

    out = {"relax_reversals": 0, "drive_reversals": 0, "relax_t1": 0, "drive_t1": 0, "status": "ok",
           "drive_time": 0.0}
    n_relax = int(round(case.relax / case.dt))
    n_drive = int(round((case.until if drive_until is None else drive_until) / case.v / case.dt))
    e_old = vec()
    try:
        for phase, n, active in (("relax", n_relax, False), ("drive", n_drive, True)):
            if phase == "drive":
                sim.step = 0
                sim.counters[:] = 0
            for _ in range(n):
                c = sim.advance(1, active=active)
                e_new = vec()
                rev = np.einsum("ij,ij->i", e_new, e_old) < 0
                if len(c.events):
                    rev[c.events[:, 1]] = False
                    out[f"{phase}_t1"] += len(c.events)
                out[f"{phase}_reversals"] += int(rev.sum())
                e_old = e_new
            if phase == "drive":
                out["drive_time"] = sim.time
    except VertexflowError as err:
        out["status"] = type(err).__name__
        out["drive_time"] = sim.time
    return out


# --------------------------------------------------------------------------------------------
# Analysis helpers (also used by the tests).

def on_grid(drive: np.ndarray, grid: np.ndarray, col: int = S_F) -> np.ndarray:
    """Column ``col`` of a drive series at the v t values of ``grid`` (NaN past the run's end)."""
    vt, y = drive[:, S_VT], drive[:, col]
    res = np.interp(grid, vt, y) if len(vt) else np.full(len(grid), np.nan)
    if len(vt):
        res[grid > vt[-1] * (1 + 1e-3) + 1e-12] = np.nan      # the last sample may fall just short
    else:
        res[:] = np.nan
    return res


def ensemble(curves: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Mean, standard error and count over seeds (axis 0) of curves with NaN where absent."""
    n = np.sum(np.isfinite(curves), axis=0)
    with np.errstate(invalid="ignore", divide="ignore"):
        mean = np.nanmean(curves, axis=0) if curves.size else np.full(curves.shape[1:], np.nan)
        sd = np.nanstd(curves, axis=0, ddof=1) if curves.size else mean
        se = sd / np.sqrt(np.maximum(n, 1))
    se = np.where(n > 1, se, np.nan)
    return mean, se, n


def window_means(curves: np.ndarray, grid: np.ndarray, lo: float, hi: float) -> np.ndarray:
    """Per-seed mean of each curve over lo <= v t <= hi (NaN for runs that do not cover it)."""
    sel = (grid >= lo) & (grid <= hi)
    part = curves[:, sel]
    ok = np.all(np.isfinite(part), axis=1)
    res = np.full(curves.shape[0], np.nan)
    res[ok] = part[ok].mean(axis=1)
    return res


def compare(curves: np.ndarray, ref: np.ndarray, grid: np.ndarray, elastic: tuple[float, float],
            late: tuple[float, float]) -> dict:
    """Deviation of an ensemble from the reference ensemble (same seeds, rows aligned).

    ``elastic_max_rel``: max over the elastic window of |<F> - <F>_ref| / <F>_ref.
    ``late_*``: the late-window mean of F, its difference from the reference, the unpaired
    standard error of that difference, and the paired one (seed by seed), with z = diff / se.
    """
    m, _, _ = ensemble(curves)
    mr, _, _ = ensemble(ref)
    sel = (grid >= elastic[0]) & (grid <= elastic[1])
    with np.errstate(invalid="ignore", divide="ignore"):
        el = np.nanmax(np.abs(m[sel] - mr[sel]) / np.abs(mr[sel]))
    a = window_means(curves, grid, *late)
    b = window_means(ref, grid, *late)
    fa, fb = np.isfinite(a), np.isfinite(b)
    both = fa & fb
    mean_a, mean_b = np.mean(a[fa]), np.mean(b[fb])
    se_a = np.std(a[fa], ddof=1) / np.sqrt(fa.sum()) if fa.sum() > 1 else np.nan
    se_b = np.std(b[fb], ddof=1) / np.sqrt(fb.sum()) if fb.sum() > 1 else np.nan
    d = a[both] - b[both]
    diff_p = float(np.mean(d)) if both.sum() else np.nan
    se_p = float(np.std(d, ddof=1) / np.sqrt(both.sum())) if both.sum() > 1 else np.nan
    diff = float(mean_a - mean_b)
    se_u = float(np.hypot(se_a, se_b))
    return {"elastic_max_rel": float(el), "late_mean": float(mean_a), "late_se": float(se_a),
            "late_ref": float(mean_b), "late_diff": diff, "late_se_unpaired": se_u,
            "late_rel": diff / float(mean_b), "late_diff_paired": diff_p, "late_se_paired": se_p,
            "late_z_paired": diff_p / se_p if se_p and np.isfinite(se_p) else np.nan,
            "n_late": int(fa.sum()), "n_paired": int(both.sum())}


def repeat_flips(events: np.ndarray, dt: float, within: float) -> int:
    """Number of T1s on a bond that the same bond had already flipped less than ``within``
    time units before (the 'ping-pong' of a bond at a near-fourfold vertex)."""
    if len(events) == 0:
        return 0
    order = np.lexsort((events[:, 0], events[:, 1]))
    e = events[order]
    same = e[1:, 1] == e[:-1, 1]
    gap = (e[1:, 0] - e[:-1, 0]) * dt
    return int(np.sum(same & (gap < within)))


# --------------------------------------------------------------------------------------------
# Running the plan.

def _diagnostic(case: RunConfig, path: str) -> tuple[str, float]:
    t0 = time.perf_counter()
    res = count_reversals(case)
    meta = {k: v for k, v in res.items() if not isinstance(v, np.ndarray)}
    meta["case"] = case.model_dump()
    tmp = path + ".tmp.npz"
    np.savez_compressed(tmp, meta=json.dumps(meta))
    os.replace(tmp, path)
    return path, time.perf_counter() - t0


def _load_npz(path: Path) -> dict:
    with np.load(path, allow_pickle=False) as z:
        d = {k: z[k] for k in z.files if k != "meta"}
        d.update(json.loads(str(z["meta"])))
    return d


def sweep_dict(plan: dict[str, list[tuple]]) -> dict:
    """The study's runs (every job of ``plan`` but the step-by-step diagnostics) as a sweep."""
    runs, seen = [], set()
    for jobs in plan.values():
        for case, mode, name in jobs:
            if mode == "reversals" or name in seen:
                continue
            seen.add(name)
            runs.append(case_run(case, relax_only=mode == "relax"))
    return {"name": "convergence", "description": "convergence of the loading curve in dt and l_T1 "
            "(docs/convergence.md)", "name_keys": NAME_KEYS, "runs": runs}


def job_name(case: RunConfig, mode: str) -> str:
    """The run directory name of a job (``sweep.run_name`` of its name keys)."""
    from vertexflow.study.sweep import run_name

    r = case_run(case, relax_only=mode == "relax")
    return run_name({k: r[k] for k in NAME_KEYS})


def execute(plan: dict[str, list[tuple]], out: Path, workers: int, only=None) -> None:
    """Run the plan's runs as a sweep into ``out`` (resumable: finished runs are skipped) and its
    diagnostics, cached in ``out/diagnostics``, both on the sweep's cluster of ``workers``
    processes (``sweep.local_cluster``)."""
    from distributed import Client, as_completed

    from vertexflow.study.sweep import Sweep, local_cluster, run_sweep

    chosen = {k: v for k, v in plan.items() if only is None or k in only}
    sweep = Sweep.from_dict(sweep_dict(chosen), source="convergence study")
    diag = out / "diagnostics"
    diag.mkdir(parents=True, exist_ok=True)
    todo = [(c, str(diag / f"{case_tag(c)}_reversals.npz")) for jobs in chosen.values()
            for c, mode, _ in jobs if mode == "reversals"]
    todo = [j for j in todo if not Path(j[1]).exists()]
    if not sweep.runs and not todo:
        return
    with local_cluster(workers) as cluster, Client(cluster) as client:
        if sweep.runs:
            res = run_sweep(sweep, out, client=client)
            print(f"sweep: {len(res.finished)} finished, {len(res.skipped)} already done, "
                  f"{len(res.stopped)} stopped by the physics, {len(res.failed)} failed", flush=True)
        futures = [client.submit(_diagnostic, c, p, pure=False) for c, p in todo]
        for i, f in enumerate(as_completed(futures), 1):
            path, wall = f.result()
            print(f"[{i}/{len(todo)}] {Path(path).stem}  {wall:.1f} s", flush=True)


def load_results(plan: dict[str, list[tuple]], out: Path) -> dict[str, list[dict]]:
    """Every job of ``plan`` that has a result in ``out``: runs finished or stopped by the
    physics (read back from their directories) and cached diagnostics."""
    import vertexflow as vf
    from vertexflow.study.sweep import run_dir, run_state

    res: dict[str, list[dict]] = {}
    for key, jobs in plan.items():
        got = []
        for case, mode, name in jobs:
            if mode == "reversals":
                p = out / "diagnostics" / f"{case_tag(case)}_reversals.npz"
                if p.exists():
                    got.append(_load_npz(p))
                continue
            path = run_dir(out, name)
            if run_state(path) in ("finished", "stopped"):
                got.append(results_from_run(vf.open_run(path), case))
        res[key] = got
    return res


def floats(s: str) -> list[float]:
    return [float(x) for x in s.split(",") if x.strip()]


def build_plan(a) -> dict[str, list[tuple]]:
    seeds = list(range(a.seed0, a.seed0 + a.seeds))
    base = dict(n_cells=a.n_cells, relax=a.relax, Lambda=a.Lambda, kappa=a.kappa)
    plan: dict[str, list] = {}

    def job(case, mode="run"):
        return (case, mode, job_name(case, mode) if mode != "reversals" else case_tag(case))

    plan["dt"] = [job(make_case(seed=s, v=a.v, dt=dt, l_T1=a.l_t1_ref, until=a.until, **base))
                  for dt in a.dt for s in (seeds[:a.seeds_fine] if a.seeds_fine and dt < a.dt_ref else seeds)]
    if a.v_slow > 0:
        plan["dt_slow"] = [job(make_case(seed=s, v=a.v_slow, dt=dt, l_T1=a.l_t1_ref, until=a.until_slow,
                                    record_every=a.record_slow, **base))
                           for dt in a.dt_slow for s in seeds[:a.seeds_slow]]
    plan["lt1"] = [job(make_case(seed=s, v=a.v, dt=a.lt1_dt, l_T1=l, until=a.until, **base))
                   for l in a.l_t1 for s in seeds]
    if a.relax_scan:
        plan["relax_scan"] = [job(make_case(seed=s, v=a.v, dt=a.dt_default, l_T1=a.l_t1_ref, until=a.until,
                                       **{**base, "relax": r}))
                              for r in a.relax_scan for s in seeds[:a.seeds_relax_scan]]
    if a.relax_study > 0:
        rs = []
        for n in (a.n_cells, a.n_big) if a.n_big > 0 else (a.n_cells,):
            for s in seeds[:a.relax_seeds]:
                for dt in a.relax_dt:
                    rs.append(job(make_case(n_cells=n, seed=s, v=a.v, dt=dt, l_T1=a.l_t1_ref,
                                       relax=a.relax_study, Lambda=a.Lambda, kappa=a.kappa),
                                  mode="relax"))
                for l in (min(a.l_t1), max(a.l_t1)):
                    if l != a.l_t1_ref:
                        rs.append(job(make_case(n_cells=n, seed=s, v=a.v, dt=a.dt_default, l_T1=l,
                                           relax=a.relax_study, Lambda=a.Lambda, kappa=a.kappa),
                                      mode="relax"))
        plan["relax_study"] = rs
    if a.stuck:
        plan["stuck"] = [job(make_case(seed=a.seed0, v=a.v, dt=dt, l_T1=l, until=a.until, **base), mode="reversals")
                         for l, dt in (tuple(map(float, x.split(":"))) for x in a.stuck)]
    if a.n_big > 0 and a.seeds_big > 0:
        plan["big"] = [job(make_case(n_cells=a.n_big, seed=s, v=a.v, dt=dt, l_T1=a.l_t1_ref, until=a.until,
                                relax=a.relax, Lambda=a.Lambda, kappa=a.kappa))
                       for dt in a.big_dt for s in range(a.seed0, a.seed0 + a.seeds_big)]
    return plan


# --------------------------------------------------------------------------------------------
# Report.

def _stack(results: list[dict], grid: np.ndarray, col: int = S_F) -> np.ndarray:
    return np.array([on_grid(r["drive"], grid, col) for r in results])


def t1_rates(results: list[dict], late: tuple[float, float], n_cells: int) -> np.ndarray:
    """Per run: T1s per cell per unit of v t over the late window (NaN if the run stopped)."""
    rates = np.full(len(results), np.nan)
    for k, r in enumerate(results):
        d = r["drive"]
        if len(d) == 0 or d[-1, S_VT] < late[1] * (1 - 1e-3) - 1e-9:
            continue
        n0 = np.interp(late[0], d[:, S_VT], d[:, S_NT1])
        n1 = np.interp(late[1], d[:, S_VT], d[:, S_NT1])
        rates[k] = (n1 - n0) / n_cells / (late[1] - late[0])
    return rates


def _mean_se(x: np.ndarray) -> tuple[float, float]:
    x = x[np.isfinite(x)]
    if len(x) < 2:
        return (float(x.mean()) if len(x) else np.nan), np.nan
    return float(x.mean()), float(x.std(ddof=1) / np.sqrt(len(x)))


def summarise_group(results: list[dict], ref: list[dict], grid, elastic, late, n_cells) -> dict:
    curves, rcurves = _stack(results, grid), _stack(ref, grid)
    # Pair runs by seed.
    seeds = [r["case"]["seed"] for r in results]
    rseeds = {r["case"]["seed"]: i for i, r in enumerate(ref)}
    idx = [rseeds.get(s) for s in seeds]
    aligned = np.array([rcurves[i] if i is not None else np.full(len(grid), np.nan) for i in idx])
    out = compare(curves, aligned, grid, elastic, late)
    wl = window_means(_stack(results, grid, S_W), grid, *late)
    out["W_late"] = float(np.nanmean(wl)) / n_cells
    out["W_late_se"] = float(np.nanstd(wl, ddof=1) / np.sqrt(np.isfinite(wl).sum())) / n_cells
    ra = t1_rates(results, late, n_cells)
    rb = t1_rates([ref[i] if i is not None else {"drive": np.zeros((0, N_SERIES))} for i in idx], late, n_cells)
    out["t1_rate"], out["t1_rate_se"] = _mean_se(ra)
    out["t1_rate_ref"], _ = _mean_se(rb)
    out["t1_rate_diff_paired"], out["t1_rate_se_paired"] = _mean_se(ra - rb)
    out["t1_rate_rel"] = (out["t1_rate_diff_paired"] / out["t1_rate_ref"] if out["t1_rate_ref"] else np.nan)
    out["n_runs"] = len(results)
    out["n_fold"] = sum(r["status"] == "fold" for r in results)
    out["n_error"] = sum(r["status"] == "error" for r in results)
    out["fold_vt"] = [float(r["stop_time"] * r["case"]["v"]) for r in results if r["status"] == "fold"]
    out["fold_sides"] = [int(r["stop_sides"]) for r in results if r["status"] == "fold"]
    out["relax_t1_per_cell"] = float(np.mean([r["relax_t1"] for r in results])) / n_cells
    dt = results[0]["case"]["dt"]
    out["relax_pingpong_per_cell"] = float(np.mean([repeat_flips(r["relax_events"], dt, 1.0)
                                                    for r in results])) / n_cells
    out["drive_pingpong_per_cell"] = float(np.mean([repeat_flips(r["drive_events"], dt, 1.0)
                                                    for r in results])) / n_cells
    out["wall_per_time_unit"] = float(np.median([r["wall_drive"] / max(r["drive"][-1, S_TIME], 1e-9)
                                                 for r in results if len(r["drive"])]))
    return out


def report(a, plan) -> dict:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    res = load_results(plan, a.out)
    grid = np.arange(0.0, a.until + 1e-9, a.grid_step)
    el, late = tuple(a.elastic), tuple(a.late)
    summary: dict = {"settings": {k: (str(v) if isinstance(v, Path) else v) for k, v in vars(a).items()},
                     "dt": {}, "lt1": {}, "dt_slow": {}, "relax_scan": {}, "big": {}}
    rows = []

    def group(results, key, val):
        return [r for r in results if np.isclose(r["case"][key], val)]

    ref_dt = group(res["dt"], "dt", a.dt_ref)
    for dt in a.dt:
        g = group(res["dt"], "dt", dt)
        if g:
            s = summarise_group(g, ref_dt, grid, el, late, a.n_cells)
            summary["dt"][f"{dt:g}"] = s
            rows.append({"study": "dt", "v": a.v, "dt": dt, "l_T1": a.l_t1_ref, **_flat(s)})
    ref_l = group(res["lt1"], "l_T1", a.l_t1_ref)
    for l in a.l_t1:
        g = group(res["lt1"], "l_T1", l)
        if g:
            s = summarise_group(g, ref_l, grid, el, late, a.n_cells)
            summary["lt1"][f"{l:g}"] = s
            rows.append({"study": "lt1", "v": a.v, "dt": a.lt1_dt, "l_T1": l, **_flat(s)})
    if "relax_scan" in res and res["relax_scan"]:
        ref_r = group(res["relax_scan"], "relax", a.relax)
        if not ref_r:
            ref_r = ref_dt
        for r_ in a.relax_scan:
            g = group(res["relax_scan"], "relax", r_)
            if g:
                s = summarise_group(g, ref_r, grid, el, late, a.n_cells)
                summary["relax_scan"][f"{r_:g}"] = s
                rows.append({"study": "relax", "v": a.v, "dt": a.dt_default, "l_T1": a.l_t1_ref, "relax": r_,
                             **_flat(s)})
    grid_s = np.arange(0.0, a.until_slow + 1e-9, a.grid_step)
    if "dt_slow" in res and res["dt_slow"]:
        ref_s = group(res["dt_slow"], "dt", min(a.dt_slow))
        for dt in a.dt_slow:
            g = group(res["dt_slow"], "dt", dt)
            if g and ref_s:
                s = summarise_group(g, ref_s, grid_s, el, tuple(a.late_slow), a.n_cells)
                summary["dt_slow"][f"{dt:g}"] = s
                rows.append({"study": "dt_slow", "v": a.v_slow, "dt": dt, "l_T1": a.l_t1_ref, **_flat(s)})
    if "big" in res and res["big"]:
        ref_b = group(res["big"], "dt", a.big_dt[0])
        for dt in a.big_dt:
            g = group(res["big"], "dt", dt)
            if g:
                s = summarise_group(g, ref_b, grid, el, late, a.n_big)
                summary["big"][f"{dt:g}"] = s
                rows.append({"study": f"N{a.n_big}", "v": a.v, "dt": dt, "l_T1": a.l_t1_ref, **_flat(s)})

    # Relaxation: speed against time, T1s and repeated flips against dt and l_T1.
    relax_info = {}
    if "relax_study" in res:
        for r in res["relax_study"]:
            c = r["case"]
            key = f"N{c['n_cells']}_dt{c['dt']:g}_l{c['l_T1']:g}"
            rel = r["relax"]
            t = rel[:, S_TIME]
            sp = rel[:, S_SPEED]
            d = relax_info.setdefault(key, {"n_cells": c["n_cells"], "dt": c["dt"], "l_T1": c["l_T1"],
                                            "t1": [], "pingpong": [], "pingpong_2steps": [], "drop": {},
                                            "status": [], "t1_after": {}})
            d["t1"].append(int(r["relax_t1"]))
            d["pingpong"].append(repeat_flips(r["relax_events"], c["dt"], 1.0))
            d["pingpong_2steps"].append(repeat_flips(r["relax_events"], c["dt"], 2.5 * c["dt"]))
            d["status"].append(r["status"])
            for tt in a.relax_marks:
                if len(t) and t[-1] >= tt - 1e-9:
                    d["drop"].setdefault(f"{tt:g}", []).append(float(sp[0] / np.interp(tt, t, sp)))
                    ev = r["relax_events"]
                    d["t1_after"].setdefault(f"{tt:g}", []).append(int(np.sum((ev[:, 0] + 1) * c["dt"] > tt)))
        for d in relax_info.values():
            d["drop_median"] = {k: float(np.median(v)) for k, v in d["drop"].items()}
            d["drop_min"] = {k: float(np.min(v)) for k, v in d["drop"].items()}
            d["t1_per_cell"] = float(np.mean(d["t1"])) / d["n_cells"]
            d["pingpong_per_cell"] = float(np.mean(d["pingpong"])) / d["n_cells"]
            d["pingpong_2steps_per_cell"] = float(np.mean(d["pingpong_2steps"])) / d["n_cells"]
    summary["relax_study"] = relax_info
    summary["stuck"] = [{"l_T1": r["case"]["l_T1"], "dt": r["case"]["dt"], "seed": r["case"]["seed"],
                         "Lambda_dt_over_l_T1": r["case"]["Lambda"] * r["case"]["dt"] / r["case"]["l_T1"],
                         **{k: r[k] for k in ("relax_reversals", "drive_reversals", "relax_t1", "drive_t1",
                                              "status", "drive_time")}}
                        for r in res.get("stuck", [])]

    (a.out / "summary.json").write_text(json.dumps(summary, indent=1, default=float))
    (a.out / "table.md").write_text(markdown_table(summary))
    if rows:
        keys = sorted({k for r in rows for k in r}, key=lambda k: list(rows[0]).index(k) if k in rows[0] else 99)
        with open(a.out / "table.csv", "w", newline="") as f:
            w = csv.DictWriter(f, fieldnames=keys)
            w.writeheader()
            w.writerows(rows)

    # Figure: loading curves (row 0), their paired differences from the reference (row 1),
    # late-window summaries and the relaxation (row 2).
    fig, axs = plt.subplots(3, 3, figsize=(14, 12))
    cmap = plt.get_cmap("viridis")

    def bands(ax, axd, results_by, ref, label_fmt, grid_, title):
        n = len(results_by)
        rseed = {r["case"]["seed"]: r for r in ref}
        for i, (val, rs) in enumerate(results_by):
            if not rs:
                continue
            cur = _stack(rs, grid_)
            m, se, _ = ensemble(cur)
            col = cmap(i / max(n - 1, 1))
            ax.plot(grid_, m, color=col, lw=1.2, label=label_fmt(val, rs))
            ax.fill_between(grid_, m - 2 * se, m + 2 * se, color=col, alpha=0.15, lw=0)
            paired = [k for k, r in enumerate(rs) if r["case"]["seed"] in rseed]
            if paired:
                refc = _stack([rseed[rs[k]["case"]["seed"]] for k in paired], grid_)
                dm, dse, _ = ensemble(cur[paired] - refc)
                axd.plot(grid_, dm, color=col, lw=1.2)
                axd.fill_between(grid_, dm - 2 * np.nan_to_num(dse), dm + 2 * np.nan_to_num(dse),
                                 color=col, alpha=0.15, lw=0)
        ax.plot(grid_, a.kappa * grid_, "k:", lw=0.8, label=r"$\kappa v t$")
        ax.set_ylim(0, None)
        ax.set_xlabel("$v t$")
        ax.set_ylabel(r"$\langle F \rangle$")
        ax.set_title(title, fontsize=10)
        ax.legend(fontsize=7, loc="upper left")
        axd.axhline(0, color="k", lw=0.6)
        for lo, hi in (el, late):
            axd.axvspan(lo, hi, color="grey", alpha=0.08, lw=0)
        axd.set_xlabel("$v t$")
        axd.set_ylabel(r"$\langle F - F_{ref} \rangle$ (same seeds), band 2 s.e.")

    bands(axs[0, 0], axs[1, 0], [(dt, group(res["dt"], "dt", dt)) for dt in a.dt], ref_dt,
          lambda v, rs: f"dt = {v:g} ({len(rs)} seeds)", grid,
          f"N = {a.n_cells}, v = {a.v:g}, l_T1 = {a.l_t1_ref:g}; band: 2 s.e.")
    axs[1, 0].set_title(f"minus dt = {a.dt_ref:g}; shaded: elastic and late windows", fontsize=10)
    bands(axs[0, 1], axs[1, 1], [(l, group(res["lt1"], "l_T1", l)) for l in a.l_t1], ref_l,
          lambda v, rs: f"l_T1 = {v:g} ({len(rs)} seeds)", grid,
          f"N = {a.n_cells}, v = {a.v:g}, dt = {a.lt1_dt:g}")
    axs[1, 1].set_title(f"minus l_T1 = {a.l_t1_ref:g}", fontsize=10)
    if "dt_slow" in res and res["dt_slow"]:
        bands(axs[0, 2], axs[1, 2], [(dt, group(res["dt_slow"], "dt", dt)) for dt in a.dt_slow],
              group(res["dt_slow"], "dt", min(a.dt_slow)),
              lambda v, rs: f"dt = {v:g} ({len(rs)} seeds)", grid_s,
              f"N = {a.n_cells}, v = {a.v_slow:g}, l_T1 = {a.l_t1_ref:g}")
        axs[1, 2].set_title(f"minus dt = {min(a.dt_slow):g}", fontsize=10)

    # Late-window deviation against dt and l_T1.
    ax = axs[2, 0]
    ax2 = ax.twinx()
    for key, xs, lab, mk in (("dt", a.dt, f"v = {a.v:g}", "o"), ("dt_slow", a.dt_slow, f"v = {a.v_slow:g}", "s")):
        pts = [(float(x), summary[key][f"{x:g}"]) for x in xs if f"{x:g}" in summary.get(key, {})]
        if pts:
            x = np.array([p[0] for p in pts])
            ref = np.array([p[1]["late_ref"] for p in pts])
            y = 100 * np.array([p[1]["late_diff_paired"] for p in pts]) / ref
            e = 100 * np.nan_to_num(np.array([p[1]["late_se_paired"] for p in pts])) / ref
            ax.errorbar(x, y, yerr=2 * e, fmt=mk + "-", ms=4, capsize=2, label=f"F, {lab}")
            y2 = 100 * np.array([p[1]["t1_rate_rel"] for p in pts])
            e2 = 100 * np.nan_to_num(np.array([p[1]["t1_rate_se_paired"] / p[1]["t1_rate_ref"]
                                               if p[1]["t1_rate_ref"] else np.nan for p in pts]))
            ax2.errorbar(x * 1.04, y2, yerr=2 * e2, fmt=mk + "--", color="r", ms=3, capsize=2, alpha=0.7,
                         label=f"T1 rate, {lab}")
    ax.axhline(0, color="k", lw=0.6)
    ax.set_xscale("log")
    ax.set_xlabel("dt")
    ax.set_ylabel(r"late $\langle F\rangle$ minus smallest dt (%), 2 s.e.")
    ax2.set_ylabel("late T1 rate minus smallest dt (%)", color="r")
    ax.set_title(f"late window v t in [{late[0]:g}, {late[1]:g}] (v = {a.v:g}), "
                 f"[{a.late_slow[0]:g}, {a.late_slow[1]:g}] (v = {a.v_slow:g})", fontsize=9)
    h1, l1 = ax.get_legend_handles_labels()
    h2, l2 = ax2.get_legend_handles_labels()
    ax.legend(h1 + h2, l1 + l2, fontsize=7, loc="upper left")
    ax = axs[2, 1]
    pts = [(float(x), summary["lt1"][f"{x:g}"]) for x in a.l_t1 if f"{x:g}" in summary["lt1"]]
    if pts:
        x = np.array([p[0] for p in pts])
        ref = np.array([p[1]["late_ref"] for p in pts])
        ax.errorbar(x, 100 * np.array([p[1]["late_diff_paired"] for p in pts]) / ref,
                    yerr=200 * np.nan_to_num(np.array([p[1]["late_se_paired"] for p in pts])) / ref,
                    fmt="o-", ms=4, capsize=2, label=r"late $\langle F\rangle$ (left)")
        ax.axhline(0, color="k", lw=0.6)
        ax.set_xscale("log")
        ax.set_xlabel("$l_{T1}$")
        ax.set_ylabel(r"late $\langle F\rangle$ minus $l_{T1}$ = " + f"{a.l_t1_ref:g} (%), 2 s.e.")
        ax2 = ax.twinx()
        ax2.errorbar(x * 1.04, [p[1]["t1_rate"] for p in pts], yerr=[2 * p[1]["t1_rate_se"] for p in pts],
                     fmt="r^--", ms=4, capsize=2, alpha=0.7, label="T1 rate (right)")
        ax2.set_ylabel("T1s per cell per unit v t (late)", color="r")
        ax.set_title(f"l_T1 scan at dt = {a.lt1_dt:g}, late window v t in [{late[0]:g}, {late[1]:g}]", fontsize=10)
        h1, l1 = ax.get_legend_handles_labels()
        h2, l2 = ax2.get_legend_handles_labels()
        ax.legend(h1 + h2, l1 + l2, fontsize=7, loc="lower left")
    ax = axs[2, 2]
    shown = 0
    for r in res.get("relax_study", []):
        c = r["case"]
        if np.isclose(c["dt"], a.dt_default) and np.isclose(c["l_T1"], a.l_t1_ref) and shown < 2 * a.relax_seeds:
            rel = r["relax"]
            col = "C0" if c["n_cells"] == a.n_cells else "C3"
            ax.semilogy(rel[1:, S_TIME], rel[1:, S_SPEED], color=col, lw=0.7, alpha=0.8,
                        label=f"N = {c['n_cells']}" if c["seed"] == a.seed0 else None)
            shown += 1
    ax.set_xscale("log")
    ax.set_xlabel("relaxation time t")
    ax.set_ylabel("mean vertex speed")
    ax.set_title(f"passive relaxation, dt = {a.dt_default:g}, l_T1 = {a.l_t1_ref:g}", fontsize=10)
    for tt in a.relax_marks:
        ax.axvline(tt, color="grey", lw=0.5, ls="--")
    ax.legend(fontsize=7)
    fig.tight_layout()
    a.figure.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(a.figure, dpi=a.dpi)
    plt.close(fig)
    print(f"wrote {a.out / 'summary.json'}, {a.out / 'table.csv'}, {a.figure}")
    return summary


def markdown_table(summary: dict) -> str:
    """The comparison table of docs/convergence.md (one row per configuration)."""
    head = ("| scan | value | runs (folds) | elastic max dev. | late <F> | late dF (paired) | z "
            "| late T1 rate | dT1 (paired) | W / cell | relax T1 / cell | relax repeats / cell |\n"
            "| --- | --- | --- | --- | --- | --- | --- | --- | --- | --- | --- | --- |\n")
    lines = []
    names = {"dt": "dt", "lt1": "l_T1", "relax_scan": "relax", "dt_slow": "dt (v slow)", "big": "N = big, dt"}
    for key, label in names.items():
        for val, r in summary.get(key, {}).items():
            ref = r["late_diff_paired"] == 0 and r["late_se_paired"] == 0
            dF = "reference" if ref else f"{100 * r['late_diff_paired'] / r['late_ref']:+.2f} ± {100 * r['late_se_paired'] / r['late_ref']:.2f} %"
            t1se = r["t1_rate_se_paired"] / r["t1_rate_ref"] if r["t1_rate_ref"] else np.nan
            dT = "reference" if ref else f"{100 * r['t1_rate_rel']:+.0f} ± {100 * t1se:.0f} %"
            z = "" if ref else f"{r['late_z_paired']:+.1f}"
            el = "" if ref else f"{100 * r['elastic_max_rel']:.2f} %"
            lines.append(f"| {label} | {val} | {r['n_runs']} ({r['n_fold']}) | {el} | {r['late_mean']:.4f} ± {r['late_se']:.4f} "
                         f"| {dF} | {z} | {r['t1_rate']:.3f} ± {r['t1_rate_se']:.3f} | {dT} | {r['W_late']:.4f} "
                         f"| {r['relax_t1_per_cell']:.2f} | {r['relax_pingpong_per_cell']:.3f} |")
    return head + "\n".join(lines) + "\n"


def _flat(s: dict) -> dict:
    return {k: (json.dumps(v) if isinstance(v, list) else v) for k, v in s.items()}


def parse(argv=None):
    p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    p.add_argument("--out", type=Path, default=None, help="the study directory (a sweep's: study.toml, runs/)")
    p.add_argument("--write-sweep", action="store_true", help=f"write the sweep file {SWEEP_FILE.name} and stop")
    p.add_argument("--figure", type=Path, default=Path(__file__).resolve().parents[1] / "docs/img/convergence.png")
    p.add_argument("--dpi", type=int, default=80)
    p.add_argument("--n-cells", type=int, default=100)
    p.add_argument("--v", type=float, default=1e-2)
    p.add_argument("--until", type=float, default=20.0, help="end of driving in v t")
    p.add_argument("--seeds", type=int, default=8)
    p.add_argument("--seed0", type=int, default=1)
    p.add_argument("--relax", type=float, default=100.0)
    p.add_argument("--Lambda", type=float, default=0.1)
    p.add_argument("--kappa", type=float, default=0.01)
    p.add_argument("--dt", type=floats, default=floats("0.0025,0.005,0.01,0.02,0.04,0.1"))
    p.add_argument("--dt-ref", type=float, default=0.0025, help="reference dt of the comparisons")
    p.add_argument("--seeds-fine", type=int, default=None, help="fewer seeds for the dt below --dt-ref")
    p.add_argument("--dt-default", type=float, default=0.01,
                   help="dt of the relax scan, the relaxation figure and the l_T1 extremes of the relaxation study")
    p.add_argument("--l-t1", type=floats, default=floats("0.001,0.002,0.005,0.01,0.02,0.04"))
    p.add_argument("--l-t1-ref", type=float, default=0.002)
    p.add_argument("--lt1-dt", type=float, default=0.01, help="dt of the l_T1 scan")
    p.add_argument("--v-slow", type=float, default=3e-3, help="second, slower v (0: skip)")
    p.add_argument("--dt-slow", type=floats, default=floats("0.005,0.01,0.02"))
    p.add_argument("--seeds-slow", type=int, default=4)
    p.add_argument("--until-slow", type=float, default=20.0)
    p.add_argument("--record-slow", type=float, default=2.0)
    p.add_argument("--late-slow", type=floats, default=floats("14,20"))
    p.add_argument("--relax-scan", type=floats, default=floats("0,50,100,300"),
                   help="relaxation times whose loading curves are compared (empty: skip)")
    p.add_argument("--seeds-relax-scan", type=int, default=6)
    p.add_argument("--stuck", type=lambda s: [x for x in s.split(",") if x.strip()],
                   default="0.002:0.01,0.002:0.02,0.002:0.04,0.001:0.01".split(","),
                   help="l_T1:dt pairs of the missed-T1 (bond reversal) diagnostic, one seed each")
    p.add_argument("--relax-study", type=float, default=300.0, help="length of the relaxation study (0: skip)")
    p.add_argument("--relax-seeds", type=int, default=3)
    p.add_argument("--relax-dt", type=floats, default=floats("0.0025,0.005,0.01,0.02"))
    p.add_argument("--relax-marks", type=floats, default=floats("20,50,100,200,300"))
    p.add_argument("--n-big", type=int, default=200)
    p.add_argument("--seeds-big", type=int, default=8)
    p.add_argument("--big-dt", type=floats, default=floats("0.01"))
    p.add_argument("--grid-step", type=float, default=0.1)
    p.add_argument("--elastic", type=floats, default=floats("0.5,6"), help="elastic window in v t")
    p.add_argument("--late", type=floats, default=floats("14,20"), help="late window in v t")
    p.add_argument("--workers", type=int, default=2)
    p.add_argument("--only", type=lambda s: s.split(","), default=None,
                   help="run only these studies (dt,dt_slow,lt1,relax_scan,relax_study,big,stuck)")
    p.add_argument("--report-only", action="store_true")
    return p.parse_args(argv)


def main(argv=None):
    a = parse(argv)
    if a.write_sweep:
        import tomli_w

        plan = build_plan(a)
        SWEEP_FILE.write_text("# Written by experiments/convergence.py --write-sweep.\n"
                              + tomli_w.dumps(sweep_dict(plan)))
        print(f"wrote {SWEEP_FILE}")
        return
    if a.out is None:
        raise SystemExit("--out: the study directory is required (or --write-sweep)")
    a.out.mkdir(parents=True, exist_ok=True)
    plan = build_plan(a)
    if not a.report_only:
        execute(plan, a.out, a.workers, a.only)
    report(a, plan)


if __name__ == "__main__":
    main()

"""Adaptive against fixed time steps: late <F>, T1 rate, avalanche sizes and core time.

    vertexflow sweep experiments/adaptive_dt.toml --out study-dt
    python experiments/adaptive_dt.py study-dt            # -> study-dt/adaptive/
    python experiments/adaptive_dt.py study-dt --partial  # runs not yet finished too

Per speed ``v``, the runs of each ``dt_mode`` are paired by seed (same initial tissue). For each
pair: the mean F and the T1 rate (T1s per unit ``v t``) over the late window, the second half
of the driving both runs reached; their relative differences are averaged over the pairs with
their standard error. The avalanche sizes of each mode come from the standard pipeline
(``analysis.report.analyze_runs``, with its steady-state rule and ``delta_t`` scan) and are
compared by a two-sample Kolmogorov-Smirnov test and by ``tau``. Core time is the runs' wall
time (single-threaded workers). Writes ``adaptive.md`` (the table) and ``adaptive.json``.

Criteria (issue: licensing the adaptive step as a default): late ``<F>`` within 0.5 %, T1 rate
within 10 % (each beyond two standard errors of the paired difference counts as a miss; the
rate of T1s that are not flip-backs, since a four-fold vertex flipping to and fro, up to 87 %
of all T1s at ``v = 1e-2`` and N = 200, is counted once per flip and its count depends on the
step, while it rearranges nothing; the raw rate is reported beside it), the
size distributions indistinguishable (KS p > 0.05) and ``tau`` within the combined error.
"""

from __future__ import annotations

import json
import math
import sys
import warnings
from pathlib import Path

import numpy as np

TOL_F = 0.005
TOL_T1 = 0.10


def late(run, lo: float, hi: float) -> tuple[float, float]:
    """(mean F, T1s per unit v t) of ``run`` over ``lo <= v t <= hi``."""
    s = run.series
    vt, F, n = (np.asarray(s[k].values, float) for k in ("vt", "F", "n_t1"))
    w = (vt >= lo) & (vt <= hi)
    if w.sum() < 2:
        return math.nan, math.nan
    return float(F[w].mean()), float((n[w][-1] - n[w][0]) / (vt[w][-1] - vt[w][0]))


def lasting_rate(run, lo: float, hi: float) -> float:
    """T1s per unit ``v t`` over ``lo <= v t <= hi`` that are not flip-backs
    (``topology.flip_backs``: a T1 that undoes the last one of the same four cells)."""
    from vertexflow.engine.topology import flip_backs

    ev = run.events
    ev = ev[ev["phase"] == "drive"]
    if hi <= lo:
        return math.nan
    rows = ev[["step", "bond", "cell_P", "cell_Q", "cell_A", "cell_B"]].to_numpy()
    back = flip_backs(rows)
    vt = float(run.config["v"]) * ev["time"].to_numpy()
    w = (vt >= lo) & (vt <= hi)
    return float((w & ~back).sum() / (hi - lo))


def paired(values: list[tuple[float, float]]) -> tuple[float, float, int]:
    """Mean relative difference (adaptive / fixed - 1) and its standard error over the pairs."""
    d = np.array([a / f - 1.0 for f, a in values if np.isfinite(f) and np.isfinite(a) and f != 0])
    if len(d) == 0:
        return math.nan, math.nan, 0
    se = float(d.std(ddof=1) / np.sqrt(len(d))) if len(d) > 1 else math.nan
    return float(d.mean()), se, len(d)


def analyse(study: Path, partial: bool = False, n_boot: int = 200) -> list[dict]:
    from scipy.stats import ks_2samp

    from vertexflow.analysis.report import AnalysisOptions, analyze_runs, run_data_from_run
    from vertexflow.runs.io import open_run

    runs: dict[tuple[float, int, str], object] = {}
    for d in sorted((study / "runs").iterdir()):
        run = open_run(d)
        state = run.status.get("status", {}).get("state")
        usable = state in ("finished", "unstable") or (partial and state in ("running", "stopped", "interrupted"))
        if usable and len(run.series["vt"]):
            c = run.config
            runs[float(c["v"]), int(c["seed"]), c.get("dt_mode", "fixed")] = run
    rows = []
    for v in sorted({k[0] for k in runs}, reverse=True):
        seeds = sorted({k[1] for k in runs if k[0] == v and (v, k[1], "fixed") in runs and (v, k[1], "adaptive") in runs})
        if not seeds:
            continue
        Fs, rates, lasting, torn = [], [], [], 0
        for s in seeds:
            a, f = runs[v, s, "adaptive"], runs[v, s, "fixed"]
            reach = min(float(a.series["vt"].values[-1]), float(f.series["vt"].values[-1]))
            torn += sum(r.status["status"].get("state") == "unstable" for r in (a, f))
            la, lf = late(a, reach / 2, reach), late(f, reach / 2, reach)
            Fs.append((lf[0], la[0]))
            rates.append((lf[1], la[1]))
            lasting.append((lasting_rate(f, reach / 2, reach), lasting_rate(a, reach / 2, reach)))
        row = dict(v=v, pairs=len(seeds), torn=torn)
        row["dF"], row["dF_err"], _ = paired(Fs)
        row["dT1"], row["dT1_err"], _ = paired(rates)
        row["dT1_lasting"], row["dT1_lasting_err"], _ = paired(lasting)
        sizes = {}
        for mode in ("fixed", "adaptive"):
            group = [runs[v, s, mode] for s in seeds]
            core = sum(float(r.status["status"].get("wall_seconds", math.nan)) for r in group)
            row[f"core_{mode}"] = core
            row[f"moves_{mode}"] = sum(int(r.status["status"].get("moves", 0)) for r in group)
            row[f"steps_{mode}"] = sum(int(r.status["status"].get("steps", 0)) for r in group)
            with warnings.catch_warnings():
                warnings.simplefilter("ignore")
                rep = analyze_runs([run_data_from_run(r) for r in group], AnalysisOptions(n_boot=n_boot))
            av = next(iter(rep.objects["avalanches"].values())).results
            sizes[mode] = np.asarray(av.sizes, float)
            row[f"n_av_{mode}"] = int(av.n_avalanches)
            got = rep.get("tau")
            row[f"tau_{mode}"], row[f"tau_err_{mode}"] = got if got is not None else (math.nan, math.nan)
        if len(sizes["fixed"]) > 1 and len(sizes["adaptive"]) > 1:
            row["ks_p"] = float(ks_2samp(sizes["fixed"], sizes["adaptive"]).pvalue)
        else:
            row["ks_p"] = math.nan
        row["speedup"] = row["core_fixed"] / row["core_adaptive"] if row["core_adaptive"] else math.nan
        row["pass"] = bool(abs(row["dF"]) <= TOL_F + 2 * row["dF_err"]
                           and abs(row["dT1_lasting"]) <= TOL_T1 + 2 * row["dT1_lasting_err"]
                           and row["ks_p"] > 0.05
                           and abs(row["tau_fixed"] - row["tau_adaptive"])
                           <= math.hypot(row["tau_err_fixed"], row["tau_err_adaptive"]))
        rows.append(row)
    return rows


def table(rows: list[dict]) -> str:
    lines = ["| v | pairs (torn runs) | late <F>: adaptive / fixed - 1 | T1 rate: adaptive / fixed - 1 "
             "| T1s that are not flip-backs | avalanches fixed, adaptive "
             "| KS p | tau fixed | tau adaptive | moves per 100 steps | core s fixed | core s adaptive | speed-up |",
             "|---|---|---|---|---|---|---|---|---|---|---|---|---|"]
    for r in rows:
        lines.append(
            f"| {r['v']:g} | {r['pairs']} ({r['torn']}) | {100 * r['dF']:+.2f} ± {100 * r['dF_err']:.2f} % "
            f"| {100 * r['dT1']:+.1f} ± {100 * r['dT1_err']:.1f} % "
            f"| {100 * r['dT1_lasting']:+.1f} ± {100 * r['dT1_lasting_err']:.1f} % | {r['n_av_fixed']}, {r['n_av_adaptive']} "
            f"| {r['ks_p']:.2f} | {r['tau_fixed']:.2f} ± {r['tau_err_fixed']:.2f} "
            f"| {r['tau_adaptive']:.2f} ± {r['tau_err_adaptive']:.2f} "
            f"| {100 * r['moves_adaptive'] / max(r['steps_adaptive'], 1):.1f} "
            f"| {r['core_fixed']:.0f} | {r['core_adaptive']:.0f} | {r['speedup']:.2f} |")
    return "\n".join(lines)


def main(argv: list[str]) -> int:
    partial = "--partial" in argv
    args = [a for a in argv if a != "--partial"]
    if len(args) != 1:
        print(__doc__)
        return 2
    rows = analyse(Path(args[0]), partial=partial)
    out = Path(args[0]) / "adaptive"
    out.mkdir(exist_ok=True)
    (out / "adaptive.json").write_text(json.dumps(rows, indent=1))
    md = table(rows)
    (out / "adaptive.md").write_text(md + "\n")
    print(md)
    return 0


if __name__ == "__main__":
    raise SystemExit(main(sys.argv[1:]))

"""The quasistatic limit against slow driving: P(S), tau, z/d_f, <F> and the cost per avalanche.

    vertexflow sweep experiments/quasistatic_limit.toml --out study-qs
    python experiments/quasistatic_limit.py study-qs            # -> study-qs/limit/
    python experiments/quasistatic_limit.py study-qs --partial  # runs not yet finished too
    python experiments/quasistatic_limit.py study-a study-b     # several study directories

    vertexflow sweep experiments/quasistatic_limit_n200.toml --out study-qs200   # N = 200

Each size and protocol (the quasistatic driver at each ``delta``, driven runs at each ``v``) is analysed
on its own by the standard pipeline (``analysis.report.analyze_runs``): steady state by the
usual rule, ``delta_t`` from the scan for driven runs, none for the quasistatic ones. Then, per
size and quasistatic ``delta``, how the driven ``<F>`` approach the quasistatic one: the
Herschel-Bulkley fit ``<F> = F_c + (v/A)^(1/beta)`` with the quasistatic mean as its ``v = 0``
point (``analysis.FlowCurve``). Writes ``limit.md`` (both tables), ``limit.json`` and
``size_distributions.png``.
"""

from __future__ import annotations

import json
import math
import sys
import warnings
from pathlib import Path

import numpy as np


def protocol(run) -> tuple[int, str, float]:
    """(N, driver, delta or v): the runs that are analysed together."""
    cfg = run.config
    n = int(cfg["n_cells"])
    if cfg.get("driver", "driven") == "quasistatic":
        return n, "quasistatic", float(cfg["delta"])
    return n, "driven", float(cfg["v"])


def analyse(study: Path, n_boot: int = 200, partial: bool = False) -> list[dict]:
    from vertexflow.analysis.report import AnalysisOptions, analyze_runs, run_data_from_run
    from vertexflow.runs.io import open_run

    groups: dict[tuple[str, float], list] = {}
    for d in sorted((study / "runs").iterdir()):
        run = open_run(d)
        state = run.status.get("status", {}).get("state")
        if state == "finished" or (partial and state in ("running", "stopped", "interrupted")):
            groups.setdefault(protocol(run), []).append(run)
    rows = []
    for key in sorted(groups, key=lambda k: (k[0], k[1] != "quasistatic", -k[2])):
        runs = groups[key]
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            rep = analyze_runs([run_data_from_run(r) for r in runs], AnalysisOptions(n_boot=n_boot))
        av = next(iter(rep.objects["avalanches"].values())).results
        flow = rep.tables["flow_points"].iloc[0]
        wall = sum(float(r.status["status"].get("wall_seconds", math.nan)) for r in runs)
        reach = ", ".join(f"{float(r.series['vt'].values[-1]):.0f}" for r in runs)
        if key[1] == "quasistatic":
            conv = np.concatenate([np.asarray(r.load_steps["converged"].values, bool) for r in runs])
            not_at_rest = f"{int((~conv).sum())} of {len(conv)}"
        else:
            not_at_rest = "-"
        versions = sorted({str(r.provenance.get("vertexflow", "?")) for r in runs})
        row = dict(n_cells=key[0], protocol=key[1], param=key[2], version=", ".join(versions), n_runs=len(runs),
                   n_avalanches=av.n_avalanches, reach=reach, not_at_rest=not_at_rest,
                   F_mean=float(flow.F_mean), F_err=float(flow.F_err), core_seconds=wall,
                   s_per_avalanche=wall / av.n_avalanches if av.n_avalanches else math.nan,
                   dt_sample=rep.choices.get("dt_sample"), sizes=av.sizes.tolist())
        for name in ("tau", "z_over_df"):
            got = rep.get(name)
            row[name], row[name + "_err"] = got if got is not None else (math.nan, math.nan)
        rows.append(row)
    return rows


def table(rows: list[dict]) -> str:
    lines = ["| N | protocol | vertexflow | runs | reached v t (D) | avalanches | <F> | tau | z/d_f | delta_t "
             "| core s per avalanche | load steps not at rest |",
             "|---|---|---|---|---|---|---|---|---|---|---|---|"]
    for r in rows:
        what = f"quasistatic, delta = {r['param']:g}" if r["protocol"] == "quasistatic" else f"v = {r['param']:g}"
        dt = "none" if r["protocol"] == "quasistatic" else f"{r['dt_sample']:.3g}"
        lines.append(f"| {r['n_cells']} | {what} | {r.get('version', '?')} | {r['n_runs']} | {r['reach']} | {r['n_avalanches']} | {r['F_mean']:.4f} ± {r['F_err']:.4f} | "
                     f"{r['tau']:.2f} ± {r['tau_err']:.2f} | {r['z_over_df']:.2f} ± {r['z_over_df_err']:.2f} | "
                     f"{dt} | {r['s_per_avalanche']:.3g} | {r.get('not_at_rest', '-')} |")
    return "\n".join(lines)


def approach(rows: list[dict]) -> list[dict]:
    """Per (N, delta): the fit of the driven <F> (two speeds or more) through the quasistatic one."""
    from vertexflow.analysis import FlowCurve

    out = []
    for q in (r for r in rows if r["protocol"] == "quasistatic"):
        driven = [r for r in rows if r["protocol"] == "driven" and r["n_cells"] == q["n_cells"]]
        if len(driven) < 2:
            continue
        pts = [q, *driven]
        c = FlowCurve([0.0] + [r["param"] for r in driven], [r["F_mean"] for r in pts],
                      [r["F_err"] for r in pts], q["n_cells"]).run().results
        out.append(dict(n_cells=q["n_cells"], delta=q["param"], speeds=[r["param"] for r in driven],
                        beta=c.beta, beta_err=c.beta_err, inv_beta=1 / c.beta, inv_beta_err=c.beta_err / c.beta**2,
                        F_c=c.F_c[q["n_cells"]], F_c_err=c.F_c_err[q["n_cells"]], chi2=c.chi2, dof=c.dof))
    return out


def approach_table(fits: list[dict]) -> str:
    lines = ["| N | quasistatic delta | driven speeds | F_c | 1/beta (<F> - F_c ~ v^(1/beta)) | beta | chi2 (dof) |",
             "|---|---|---|---|---|---|---|"]
    for f in fits:
        lines.append(f"| {f['n_cells']} | {f['delta']:g} | {', '.join(f'{v:g}' for v in f['speeds'])} | "
                     f"{f['F_c']:.4f} ± {f['F_c_err']:.4f} | {f['inv_beta']:.2f} ± {f['inv_beta_err']:.2f} | "
                     f"{f['beta']:.2f} ± {f['beta_err']:.2f} | {f['chi2']:.2f} ({f['dof']}) |")
    return "\n".join(lines)


def figure(rows: list[dict], path: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(4.5, 3.5))
    for r in rows:
        S = np.asarray(r["sizes"])
        S = S[S > 0]
        if len(S) < 5:
            continue
        edges = np.geomspace(S.min(), S.max() * 1.0001, 12)
        h, _ = np.histogram(S, edges)
        mid = np.sqrt(edges[1:] * edges[:-1])
        dens = h / np.diff(edges) / len(S)
        ok = h > 0
        label = f"qs, delta={r['param']:g}" if r["protocol"] == "quasistatic" else f"v={r['param']:g}"
        label = f"N={r['n_cells']} {label}"
        ax.loglog(mid[ok], dens[ok], "o-" if r["protocol"] == "quasistatic" else ".--", ms=3, lw=0.8, label=label)
    ax.set_xlabel("S")
    ax.set_ylabel("P(S)")
    ax.legend(fontsize="x-small")
    fig.tight_layout()
    fig.savefig(path, dpi=150)
    plt.close(fig)


def main(argv: list[str]) -> int:
    partial = "--partial" in argv
    args = [a for a in argv if a != "--partial"]
    if len(args) < 1:
        print(__doc__)
        return 2
    rows = [r for study in args for r in analyse(Path(study), partial=partial)]
    out = Path(args[0]) / "limit"
    out.mkdir(exist_ok=True)
    fits = approach(rows)
    (out / "limit.json").write_text(json.dumps(dict(protocols=rows, approach=fits), indent=1))
    md = table(rows) + "\n\n" + approach_table(fits)
    (out / "limit.md").write_text(md + "\n")
    figure(rows, out / "size_distributions.png")
    print(md)
    return 0


if __name__ == "__main__":
    raise SystemExit(main(sys.argv[1:]))

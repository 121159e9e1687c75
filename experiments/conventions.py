"""MODEL.md's conventions against the authors': the comparison behind docs/conventions.md.

All 41 N = 100 tissues of the authors (``shared/data/topospam-initial/random100v*.txt``), under
the four combinations of the line tension ``Lambda`` (0.1: MODEL.md's text; 0.2: the authors'
dynamics) and the polarity transport (``corotate``: MODEL.md; ``project``: the authors' code),
everything else as the authors set it (``--conventions authors``: l_T1 = 0.04, new bond
1.25 l_T1, 50 time units of passive relaxation), driven at ``v = 0.01`` to ``v t = 20`` and at
``v = 1e-3`` to ``v t = 30``, with a snapshot every unit of ``v t`` (for the polarity statistics
of the mechanism).

The runs are a sweep, ``experiments/conventions.toml`` (written by ``--write-sweep``; its tissue
paths are relative to the repository root, beside which the specification's ``shared/`` lies),
run by the sweep machinery like any other, and analysed here from the study directory:

    vertexflow sweep experiments/conventions.toml --out runs/conventions
    python experiments/conventions.py --out runs/conventions          # (runs the sweep if needed)
    python experiments/conventions.py --out runs/conventions --report-only

Writes ``OUT/summary.json``, ``OUT/table.md`` and the figure ``--figure``.
"""

from __future__ import annotations

import argparse
import json
import time
from pathlib import Path

import numpy as np

HERE = Path(__file__).resolve().parent
DEFAULT_AUTHORS = HERE.parents[1] / "shared" / "data" / "topospam-initial"
#: (v, until, record_every): the two driving speeds.
SPEEDS = ((1e-2, 20.0, 1.0), (1e-3, 30.0, 10.0))
LAMBDAS = (0.1, 0.2)
TRANSPORTS = ("corotate", "project")
#: The time step of every run: converged in docs/convergence.md (dt = 0.02 moves the late F
#: by -0.05 +- 0.17 % at l_T1 = 0.002, where the T1 window is the tighter constraint).
DT = 0.02
VT_TABLE = (5.0, 10.0, 15.0, 20.0, 25.0, 30.0)


SWEEP_FILE = HERE / "conventions.toml"
AUTHORS_REL = "../shared/data/topospam-initial"


def tag(v: float, lam: float, transport: str, r: int) -> str:
    """The sweep's name of a run (name_keys v, Lambda, polarity_transport, initial_file)."""
    return f"v{v:g}-Lambda{lam:g}-{transport}-random100v{r}"


def sweep_dict(tissues: list[int], authors: str = AUTHORS_REL) -> dict:
    return {
        "name": "conventions",
        "description": "MODEL.md's conventions against the authors' on their 41 N = 100 tissues",
        "name_keys": ["v", "Lambda", "polarity_transport", "initial_file"],
        "base": {"conventions": "authors", "dt": DT},
        "product": {"Lambda": list(LAMBDAS), "polarity_transport": list(TRANSPORTS)},
        # Each tissue draws its polarities from its own seed (the files hold none).
        "zip": [{"initial_file": [f"{authors}/random100v{r}.txt" for r in tissues], "seed": list(tissues)},
                {"v": [s[0] for s in SPEEDS], "until": [s[1] for s in SPEEDS],
                 "record_every": [s[2] for s in SPEEDS], "snapshot_every": [1.0 / s[0] for s in SPEEDS]}],
    }


def cases(sweep) -> list[dict]:
    out = []
    for r in sweep.runs:
        v, lam, tr = r.values["v"], r.values["Lambda"], r.values["polarity_transport"]
        k = int(Path(r.values["initial_file"]).stem.split("v")[-1])
        out.append({"tag": tag(v, lam, tr, k), "r": k, "v": v, "Lambda": lam, "transport": tr,
                    "config": {**r.values, "until": r.values["until"]}})
    return out


def _polarity_stats(run) -> dict:
    """Per snapshot: mean angle between p and p(0) carried to the new centre (projection), and
    the mean cosine between p and the centre's displacement since v t = 0."""
    t0 = run.state(0)
    c0 = t0.centres()
    rot, align = [], []
    for i in range(run.n_snapshots):
        t = run.state(i)
        c = t.centres()
        n = c / np.linalg.norm(c, axis=1, keepdims=True)
        q = t0.polarity - (t0.polarity * n).sum(axis=1, keepdims=True) * n
        q /= np.linalg.norm(q, axis=1, keepdims=True)
        rot.append(float(np.mean(np.arccos(np.clip((q * t.polarity).sum(axis=1), -1.0, 1.0)))))
        d = c - c0
        d -= (d * n).sum(axis=1, keepdims=True) * n
        nd = np.linalg.norm(d, axis=1)
        ok = nd > 1e-12
        align.append(float(np.mean((t.polarity[ok] * d[ok]).sum(axis=1) / nd[ok])) if ok.any() else 0.0)
    return {"snapshot_vt": (np.asarray(run.snapshot_times) * run.config["v"]).tolist(), "rotation": rot,
            "alignment": align}


def collect(root: Path, all_cases: list[dict]) -> dict:
    import vertexflow as vf
    from vertexflow.study.sweep import run_dir

    data = {}
    for case in all_cases:
        out = run_dir(root, case["tag"])
        try:
            run = vf.open_run(out)
        except vf.VertexflowError:
            continue
        s = run.series
        vt, F, nt1 = s["vt"].values, s["F"].values, s["n_t1"].values
        if not run.status.get("status", {}).get("finished"):
            data[case["tag"]] = dict(case, finished=False, reason=run.status.get("status", {}).get("reason"))
            continue
        until = run.config["until"]
        late = vt >= until - 5.0
        rate = (nt1[late][-1] - nt1[late][0]) / (run.config["n_cells"] * (vt[late][-1] - vt[late][0]))
        i_max = int(np.argmax(F))
        ps = _polarity_stats(run)
        data[case["tag"]] = dict(case, finished=True, rot5=float(np.interp(5.0, ps["snapshot_vt"], ps["rotation"])),
                                 D20=float(20.0 - np.interp(20.0, vt, F) / run.config["kappa"]), vt=vt[::max(1, len(vt) // 600)].tolist(),
                                 F=F[::max(1, len(vt) // 600)].tolist(),
                                 F_at={f"{x:g}": float(np.interp(x, vt, F)) for x in VT_TABLE if x <= until},
                                 late_t1_rate=float(rate), F_max=float(F[i_max]), vt_at_F_max=float(vt[i_max]),
                                 F_late=float(F[late].mean()), **ps)
    return data


def summarise(data: dict, tissues: list[int]) -> dict:
    summary = {}
    for v, until, _ in SPEEDS:
        rows = {}
        for lam in LAMBDAS:
            for tr in TRANSPORTS:
                runs = [data.get(tag(v, lam, tr, r)) for r in tissues]
                ok = [d for d in runs if d and d.get("finished")]
                row = {"runs": len(ok), "failed": [d["tag"] for d in runs if d and not d.get("finished")]}
                for key in [f"{x:g}" for x in VT_TABLE if x <= until] + ["late_t1_rate", "F_max", "vt_at_F_max", "F_late",
                                                                         "rot5", "D20"]:
                    vals = np.array([d["F_at"][key] if key in d["F_at"] else d[key] for d in ok])
                    if len(vals):
                        row[key] = [float(vals.mean()), float(vals.std(ddof=1) / np.sqrt(len(vals)))]
                rows[f"L{lam:g}-{tr}"] = row
        # Paired differences: each convention against MODEL.md's (Lambda 0.1, corotate), and
        # the transport at fixed Lambda, over the tissues both finished.
        pairs = {}
        for a, b in ((("0.1", "corotate"), ("0.2", "corotate")), (("0.1", "corotate"), ("0.1", "project")),
                     (("0.2", "corotate"), ("0.2", "project")), (("0.1", "corotate"), ("0.2", "project"))):
            da = {r: data.get(tag(v, float(a[0]), a[1], r)) for r in tissues}
            db = {r: data.get(tag(v, float(b[0]), b[1], r)) for r in tissues}
            both = [r for r in tissues if da[r] and db[r] and da[r].get("finished") and db[r].get("finished")]
            p = {"n": len(both)}
            for key in ([f"{x:g}" for x in VT_TABLE if x <= until] + ["late_t1_rate", "F_late", "rot5", "D20"]
                        if len(both) > 1 else []):
                def get(d, key=key):
                    return d["F_at"][key] if key in d["F_at"] else d[key]

                diff = np.array([get(db[r]) - get(da[r]) for r in both])
                p[key] = [float(diff.mean()), float(diff.std(ddof=1) / np.sqrt(len(diff)))]
            pairs[f"L{a[0]}-{a[1]} -> L{b[0]}-{b[1]}"] = p
        summary[f"v={v:g}"] = {"conventions": rows, "paired": pairs}
    return summary


def table(summary: dict) -> str:
    lines = []
    for speed, block in summary.items():
        rows = block["conventions"]
        keys = [k for k in ("5", "10", "15", "20", "25", "30") if any(k in r for r in rows.values())]
        lines.append(f"\n**{speed}** (mean ± standard error over the tissues)\n")
        lines.append("| Lambda, transport | runs | " + " | ".join(f"<F>(v t = {k})" for k in keys)
                     + " | late T1 rate | max F | v t at max F | p turned by v t = 5 [rad] | D(v t = 20) |")
        lines.append("| --- | ---: | " + " | ".join("---:" for _ in keys) + " | ---: | ---: | ---: | ---: | ---: |")
        for name, r in rows.items():
            cells = [f"{r[k][0]:.4f} ± {r[k][1]:.4f}" if k in r else "" for k in keys]
            lines.append(f"| {name} | {r['runs']} | " + " | ".join(cells)
                         + f" | {r['late_t1_rate'][0]:.3f} ± {r['late_t1_rate'][1]:.3f} | "
                           f"{r['F_max'][0]:.4f} ± {r['F_max'][1]:.4f} | {r['vt_at_F_max'][0]:.1f} ± {r['vt_at_F_max'][1]:.1f} | "
                           f"{r['rot5'][0]:.3f} ± {r['rot5'][1]:.3f} | {r['D20'][0]:.2f} ± {r['D20'][1]:.2f} |"
                         if "late_t1_rate" in r else f"| {name} | 0 | |")
        lines.append("\nPaired differences (second minus first, same tissue):\n")
        lines.append("| change | n | " + " | ".join(f"Δ<F>(v t = {k})" for k in keys) + " | Δ late T1 rate |")
        lines.append("| --- | ---: | " + " | ".join("---:" for _ in keys) + " | ---: |")
        for name, p in block["paired"].items():
            cells = [f"{p[k][0]:+.4f} ± {p[k][1]:.4f}" if k in p else "" for k in keys]
            lr = p.get("late_t1_rate")
            lines.append(f"| {name} | {p['n']} | " + " | ".join(cells) + (f" | {lr[0]:+.3f} ± {lr[1]:.3f} |" if lr else " | |"))
    return "\n".join(lines) + "\n"


def figure(data: dict, tissues: list[int], path: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(1, 4, figsize=(14, 3.3))
    style = {(0.1, "corotate"): ("C0", "-"), (0.1, "project"): ("C0", "--"),
             (0.2, "corotate"): ("C3", "-"), (0.2, "project"): ("C3", "--")}
    for ax, (v, until, _) in zip(axes[:2], SPEEDS):
        for (lam, tr), (c, ls) in style.items():
            ok = [data[tag(v, lam, tr, r)] for r in tissues if data.get(tag(v, lam, tr, r), {}).get("finished")]
            if not ok:
                continue
            grid = np.linspace(0, until, 400)
            F = np.array([np.interp(grid, d["vt"], d["F"]) for d in ok])
            m, se = F.mean(axis=0), F.std(axis=0, ddof=1) / np.sqrt(len(F)) if len(F) > 1 else 0 * grid
            ax.plot(grid, m, ls, color=c, lw=1.2, label=f"Λ = {lam:g}, {tr}")
            ax.fill_between(grid, m - se, m + se, color=c, alpha=0.15, lw=0)
        ax.plot([0, until], [0, 0.01 * until], ":", color="0.6", lw=0.8)
        ax.set_ylim(0, None)
        ax.set_xlabel("v t")
        ax.set_ylabel("<F>")
        ax.set_title(f"v = {v:g}, 41 authors' tissues", fontsize=9)
    axes[0].legend(fontsize=7, frameon=False)
    v = SPEEDS[1][0]
    for ax, key, label in ((axes[2], "rotation", "mean angle between p and p(0) [rad]"),
                           (axes[3], "alignment", "<p · Δx_c / |Δx_c|>")):
        for (lam, tr), (c, ls) in style.items():
            ok = [data[tag(v, lam, tr, r)] for r in tissues if data.get(tag(v, lam, tr, r), {}).get("finished")]
            if not ok:
                continue
            n = min(len(d[key]) for d in ok)
            y = np.mean([d[key][:n] for d in ok], axis=0)
            ax.plot(ok[0]["snapshot_vt"][:n], y, ls, color=c, lw=1.2, label=f"Λ = {lam:g}, {tr}")
        ax.set_xlabel("v t")
        ax.set_ylabel(label)
        ax.set_title(f"polarities, v = {v:g}", fontsize=9)
    fig.tight_layout()
    fig.savefig(path, dpi=150)
    plt.close(fig)


def main() -> None:
    import tomli_w

    from vertexflow.study.sweep import Sweep, run_sweep

    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--out", type=Path, default=Path("runs/conventions"))
    ap.add_argument("--tissues", type=int, default=41, help="use random100v0 ... v(n-1)")
    ap.add_argument("--workers", type=int, default=2)
    ap.add_argument("--figure", type=Path, default=HERE.parent / "docs" / "img" / "conventions.png")
    ap.add_argument("--write-sweep", action="store_true", help=f"write {SWEEP_FILE.name} and stop")
    ap.add_argument("--report-only", action="store_true")
    args = ap.parse_args()
    tissues = list(range(args.tissues))
    spec = sweep_dict(tissues)
    if args.write_sweep:
        SWEEP_FILE.write_text("# Written by experiments/conventions.py --write-sweep; run from the repository root.\n"
                              + tomli_w.dumps(spec))
        return
    sweep = Sweep.from_dict(spec, source="conventions")
    all_cases = cases(sweep)
    if not args.report_only:
        t0 = time.perf_counter()
        res = run_sweep(sweep, args.out, workers=args.workers)
        print(f"{len(res.finished)} runs made, {len(res.skipped)} already there, failed: {res.failed or 'none'} "
              f"({time.perf_counter() - t0:.0f} s)")
    data = collect(args.out, all_cases)
    (args.out / "data.json").write_text(json.dumps(data))
    summary = summarise(data, tissues)
    (args.out / "summary.json").write_text(json.dumps(summary, indent=1))
    text = table(summary)
    (args.out / "table.md").write_text(text)
    figure(data, tissues, args.figure)
    print(text)


if __name__ == "__main__":
    main()

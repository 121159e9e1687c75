"""Initial tissues that a relaxation does not destroy: the study behind docs/conventions.md.

Poisson points on the sphere give Voronoi cells of every size, tiny triangles included; under
the line tension of the authors' dynamics (Lambda = 0.2) such a triangle shrinks, its T1s are
refused (a triangle cannot lose a side) and it turns over during the passive relaxation. This
study relaxes many random tissues of each initial point process, and the authors' own
tissues, under both line tensions, and records:

* how often the relaxation stops (and the side number and initial area of the cell that
  turned over);
* the side-number histogram and the area distribution before and after the relaxation;
* ``<F>(v t)`` of paired driven ensembles (same seeds, so the same polarity field), to say how
  much the choice of initial tissue moves the loading curve.

Relaxation: ``relax`` = 50 time units at dt = 0.01, T1s on with the authors' l_T1 = 0.04 and
new bond 1.25 l_T1 ('authors'), and MODEL.md's l_T1 = 0.002 for 100 time units ('model').

    python experiments/initial_tissues.py --out runs/initial --workers 2
    python experiments/initial_tissues.py --out runs/initial --report-only

The relaxations and the driven runs share one cluster of ``--workers`` processes, the sweep's
(``vertexflow.study.sweep.local_cluster``); the driven runs are a sweep (``OUT/drive``, a study
directory: finished runs are kept and not run again).

The authors' tissues are read from ``--authors`` (default: ``shared/data/topospam-initial``
beside the repository; skipped when absent).
"""

from __future__ import annotations

import argparse
import json
import time
from pathlib import Path

import numpy as np

#: (name, points, lloyd_steps) of the point processes compared.
PROCESSES = (("voronoi", "voronoi", 1), ("lloyd1", "lloyd", 1), ("lloyd2", "lloyd", 2))
#: Relaxation settings: (l_T1, relax).
SETTINGS = {"authors": (0.04, 50.0), "model": (0.002, 100.0)}
LAMBDAS = (0.1, 0.2)
DT = 0.01
HERE = Path(__file__).resolve().parent
DEFAULT_AUTHORS = HERE.parents[1] / "shared" / "data" / "topospam-initial"


def _stats(t) -> dict:
    sides = np.bincount(t.cell_sides, minlength=13)[:13]
    a = t.areas()
    return {"sides": sides.tolist(), "area_min": float(a.min()), "area_cv": float(a.std() / a.mean()),
            "mu2": float(np.mean((t.cell_sides - t.cell_sides.mean()) ** 2)),
            "areas": np.round(a, 5).tolist()}


def relax_one(job: dict) -> dict:
    """Relax one tissue; the record of what happened (stop, statistics before and after)."""
    import vertexflow as vf
    from vertexflow.errors import UnstableError
    from vertexflow.engine.simulation import Simulation

    l_T1, relax = SETTINGS[job["setting"]]
    if job["source"] == "authors":
        from vertexflow.formats.tissue_io import read_tissue

        t = read_tissue(job["file"])
        t.Lambda = job["Lambda"]
    else:
        t = vf.sphere_tissue(job["n_cells"], job["seed"], Lambda=job["Lambda"], points=job["points"],
                             lloyd_steps=job["lloyd_steps"])
    out = dict(job, before=_stats(t))
    sim = Simulation(t, kappa=0.01, v=1e-3, dt=DT, l_T1=l_T1, t1_ratio=1.25,
                     record_stride=10 ** 9)
    t0 = time.perf_counter()
    try:
        sim.advance(int(round(relax / DT)), active=False)
        out["stopped"] = None
        out["after"] = _stats(sim.tissue)
    except UnstableError as err:
        cell = err.cell
        out["stopped"] = {"time": err.time, "cell": cell,
                          "sides": None if cell is None else int(t.cell_sides[cell]),
                          "area0": None if cell is None else float(t.areas()[cell]), "message": str(err)}
    out["t1"] = int(sim.counters[0])
    out["seconds"] = time.perf_counter() - t0
    return out


#: The parameters that name a driven run of the sweep (its point process and seed).
DRIVE_NAME_KEYS = ["initial_points", "seed"]


def drive(client, items: list[dict], out: Path) -> list[dict]:
    """The driven runs of ``items`` (``drive_jobs``) as a sweep into the study directory ``out``
    on ``client``; each job with its F(v t) series and T1 count, or why the physics stopped it."""
    import vertexflow as vf
    from vertexflow.study.sweep import Sweep, run_dir, run_state, run_sweep

    spec = {"name": "initial-tissues-drive", "description": "paired driven runs of the initial-tissue study",
            "name_keys": DRIVE_NAME_KEYS, "runs": [j["config"] for j in items]}
    sweep = Sweep.from_dict(spec, source="initial-tissue study")
    res = run_sweep(sweep, out, client=client)
    if res.failed or res.invalid:
        raise SystemExit(f"driven runs that failed: {res.failed or res.invalid}")
    done = []
    for job, spec_run in zip(items, sweep.runs):  # the sweep's runs are its entries, in order
        path = run_dir(out, spec_run.name)
        run = vf.open_run(path)
        if run_state(path) != "finished":
            done.append(dict(job, stopped=str(run.status["status"].get("reason", "stopped"))))
            continue
        done.append(dict(job, vt=run.series["vt"].values.tolist(), F=run.series["F"].values.tolist(),
                         n_t1=int(run.series["n_t1"].values[-1]), stopped=None))
    return done


def jobs(n_seeds: int, n_seeds_200: int, authors: Path | None) -> list[dict]:
    out = []
    for setting in SETTINGS:
        for lam in LAMBDAS:
            for name, points, steps in PROCESSES:
                for n, seeds in ((100, n_seeds), (200, n_seeds_200)):
                    for seed in range(seeds):
                        out.append({"source": name, "points": points, "lloyd_steps": steps, "n_cells": n,
                                    "seed": seed, "Lambda": lam, "setting": setting})
            if authors is not None:
                for f in sorted(authors.glob("random*v*.txt")):
                    n = int(f.name[len("random"):].split("v")[0])
                    out.append({"source": "authors", "file": str(f), "n_cells": n, "seed": -1,
                                "Lambda": lam, "setting": setting})
    return out


def drive_jobs(n_seeds: int) -> list[dict]:
    out = []
    for name, points, steps in PROCESSES[:2]:
        for seed in range(n_seeds):
            out.append({"source": name, "seed": seed, "config": {
                "n_cells": 100, "seed": seed, "v": 1e-2, "until": 20.0, "record_every": 1.0,
                "initial_points": points, "lloyd_steps": steps}})
    return out


def summarise(relaxed: list[dict], driven: list[dict]) -> dict:
    summary: dict = {"relax": {}, "drive": {}}
    groups: dict[tuple, list[dict]] = {}
    for r in relaxed:
        groups.setdefault((r["setting"], r["Lambda"], r["source"], r["n_cells"]), []).append(r)
    for (setting, lam, source, n), rs in sorted(groups.items()):
        ok = [r for r in rs if r["stopped"] is None]
        key = f"{setting}/Lambda={lam}/{source}/N={n}"
        named = [r["stopped"] for r in rs if r["stopped"] and r["stopped"]["cell"] is not None]
        row = {"runs": len(rs), "stops": len(rs) - len(ok),
               "stopped_sides": sorted({st["sides"] for st in named}),
               "stopped_area0_max": max((st["area0"] for st in named), default=None)}
        for when in ("before", "after"):
            have = rs if when == "before" else ok
            if not have:
                continue
            sides = np.sum([r[when]["sides"] for r in have], axis=0)
            areas = np.concatenate([r[when]["areas"] for r in have])
            row[when] = {"sides": sides.tolist(), "side_fraction": (sides / sides.sum()).round(4).tolist(),
                         "mu2": float(np.mean([r[when]["mu2"] for r in have])),
                         "area_cv": float(areas.std() / areas.mean()),
                         "area_min": float(areas.min()),
                         "area_p01": float(np.quantile(areas, 0.01))}
        if ok:
            row["t1_relax_mean"] = float(np.mean([r["t1"] for r in ok]))
        summary["relax"][key] = row
    by = {}
    for d in driven:
        by.setdefault(d["source"], {})[d["seed"]] = d
    if len(by) == 2:
        a, b = (by[k] for k in ("voronoi", "lloyd1"))
        seeds = sorted(s for s in set(a) & set(b) if a[s]["stopped"] is None and b[s]["stopped"] is None)
        vt = np.asarray(a[seeds[0]]["vt"]) if seeds else np.zeros(0)
        rows = {}
        for x in (5.0, 10.0, 15.0, 20.0):
            i = int(np.argmin(np.abs(vt - x)))
            fa = np.array([a[s]["F"][i] for s in seeds])
            fb = np.array([b[s]["F"][i] for s in seeds])
            diff = fb - fa
            rows[f"{x:g}"] = {"F_voronoi": float(fa.mean()), "se_voronoi": float(fa.std(ddof=1) / np.sqrt(len(fa))),
                              "F_lloyd1": float(fb.mean()), "se_lloyd1": float(fb.std(ddof=1) / np.sqrt(len(fb))),
                              "paired_diff": float(diff.mean()),
                              "paired_se": float(diff.std(ddof=1) / np.sqrt(len(diff)))}
        summary["drive"] = {"seeds": len(seeds), "by_vt": rows,
                            "stopped": {k: sum(v[s]["stopped"] is not None for s in v) for k, v in by.items()}}
    return summary


def figure(relaxed: list[dict], path: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(1, 3, figsize=(11, 3.2))
    colours = {"voronoi": "C0", "lloyd1": "C1", "lloyd2": "C2", "authors": "k"}
    sel = [r for r in relaxed if r["setting"] == "authors" and r["Lambda"] == 0.1 and r["n_cells"] == 100]
    for source, c in colours.items():
        rs = [r for r in sel if r["source"] == source]
        if not rs:
            continue
        for ax, when, ls in ((axes[0], "before", "--"), (axes[0], "after", "-")):
            ok = [r for r in rs if when in r]
            s = np.sum([r[when]["sides"] for r in ok], axis=0)
            ax.plot(np.arange(len(s)), s / s.sum(), ls, color=c, marker="o", ms=3,
                    label=f"{source} ({when})" if when == "after" else None)
        for ax, when in ((axes[1], "before"), (axes[2], "after")):
            ok = [r for r in rs if when in r]
            a = np.concatenate([r[when]["areas"] for r in ok])
            bins = np.linspace(0, 2.5, 51) if when == "before" else np.linspace(0.8, 1.15, 36)
            ax.hist(a, bins=bins, histtype="step", density=True, color=c, label=source)
    axes[0].set_xlim(2.5, 10.5)
    axes[0].set_xlabel("sides")
    axes[0].set_ylabel("fraction of cells")
    axes[0].set_title("side numbers (dashed: before relaxation)", fontsize=9)
    axes[0].legend(fontsize=7, frameon=False)
    for ax, when in ((axes[1], "before"), (axes[2], "after")):
        ax.set_xlabel("cell area A / A0")
        ax.set_yscale("log")
        ax.set_title(f"areas {when} relaxation (N = 100, Lambda = 0.1)", fontsize=9)
    axes[1].legend(fontsize=7, frameon=False)
    fig.tight_layout()
    fig.savefig(path, dpi=150)
    plt.close(fig)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--out", type=Path, default=Path("runs/initial"))
    ap.add_argument("--seeds", type=int, default=100, help="random tissues of N = 100 per case")
    ap.add_argument("--seeds-200", type=int, default=50, help="random tissues of N = 200 per case")
    ap.add_argument("--drive-seeds", type=int, default=24, help="paired driven runs per point process")
    ap.add_argument("--authors", type=Path, default=DEFAULT_AUTHORS)
    ap.add_argument("--workers", type=int, default=2)
    ap.add_argument("--figure", type=Path, default=HERE.parent / "docs" / "img" / "initial_tissues.png")
    ap.add_argument("--report-only", action="store_true")
    args = ap.parse_args()
    args.out.mkdir(parents=True, exist_ok=True)
    raw = args.out / "raw.json"
    if args.report_only:
        data = json.loads(raw.read_text())
    else:
        from distributed import Client

        from vertexflow.study.sweep import local_cluster

        authors = args.authors if args.authors.is_dir() else None
        t0 = time.perf_counter()
        with local_cluster(args.workers) as cluster, Client(cluster) as client:
            relaxed = client.gather(client.map(relax_one, jobs(args.seeds, args.seeds_200, authors), pure=False))
            driven = drive(client, drive_jobs(args.drive_seeds), args.out / "drive") if args.drive_seeds else []
        data = {"relaxed": relaxed, "driven": driven, "wall_seconds": time.perf_counter() - t0}
        raw.write_text(json.dumps(data))
    summary = summarise(data["relaxed"], data["driven"])
    summary["wall_seconds"] = data.get("wall_seconds")
    (args.out / "summary.json").write_text(json.dumps(summary, indent=1))
    figure(data["relaxed"], args.figure)
    for key, row in summary["relax"].items():
        after = row.get("after", {})
        print(f"{key:40s} stops {row['stops']:3d}/{row['runs']:3d}  mu2 before {row['before']['mu2']:.3f} "
              f"after {after.get('mu2', float('nan')):.3f}  area cv after {after.get('area_cv', float('nan')):.3f}")
    print(json.dumps(summary["drive"], indent=1))


if __name__ == "__main__":
    main()

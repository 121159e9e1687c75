"""The tearing limit: at which traction a tissue of line tension Lambda tears (docs/study.md).

MODEL.md's conventions (co-rotating polarities, l_T1 = 0.002) at N = 100, kappa = 0.01, driven
at v = 1e-2 and 5e-3 to v t = 50, for Lambda = 0.1, 0.125, 0.15 and 0.2, two seeds each: the
sweep ``experiments/tearing.toml``, run by the sweep machinery, then tabulated here:

    vertexflow sweep experiments/tearing.toml --out runs/tearing
    python experiments/tearing.py runs/tearing

A run that tears stops with ``cause = "torn"`` (a cell drawn out into a tether folded over).
For each run the table gives where it ended, the largest F it reached, F at the end and the
ratio F / (2 Lambda). Writes ``OUT/table.md`` and ``OUT/summary.json``.
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

import numpy as np


def main(argv=None) -> None:
    import vertexflow as vf
    from vertexflow.study.sweep import INDEX_FILE, run_dir

    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("out", type=Path, help="the study directory of experiments/tearing.toml")
    args = ap.parse_args(argv)
    import tomllib

    names = [r["name"] for r in tomllib.loads((args.out / INDEX_FILE).read_text())["runs"]]
    rows = []
    for name in names:
        run = vf.open_run(run_dir(args.out, name))
        st, cfg = run.status["status"], run.config
        vt, F = np.asarray(run.series["vt"]), np.asarray(run.series["F"])
        rows.append({"run": name, "Lambda": cfg["Lambda"], "v": cfg["v"], "seed": cfg["seed"],
                     "torn": st["state"] == "unstable", "vt_end": float(vt[-1]), "F_max": float(F.max()),
                     "F_end": float(F[-1]), "ratio_max": float(F.max() / (2 * cfg["Lambda"]))})
    rows.sort(key=lambda r: (r["Lambda"], -r["v"], r["seed"]))
    lines = ["| Lambda | v | seed | outcome | v t at the end | largest F | F / (2 Lambda), largest |",
             "| ---: | ---: | ---: | --- | ---: | ---: | ---: |"]
    for r in rows:
        lines.append(f"| {r['Lambda']:g} | {r['v']:g} | {r['seed']} | {'tore' if r['torn'] else 'finished'} | "
                     f"{r['vt_end']:.1f} | {r['F_max']:.3f} | {r['ratio_max']:.2f} |")
    torn = [r["ratio_max"] for r in rows if r["torn"]]
    whole = [r["ratio_max"] for r in rows if not r["torn"]]
    lines += ["", f"Torn: {len(torn)} runs, F / (2 Lambda) at the tear {min(torn, default=np.nan):.2f} to "
                  f"{max(torn, default=np.nan):.2f}; whole: {len(whole)} runs, largest F / (2 Lambda) "
                  f"{min(whole, default=np.nan):.2f} to {max(whole, default=np.nan):.2f}."]
    (args.out / "table.md").write_text("\n".join(lines) + "\n")
    (args.out / "summary.json").write_text(json.dumps(rows, indent=1))
    print("\n".join(lines))


if __name__ == "__main__":
    main()

"""Throughput of the sweep machinery: runs per hour on 1 and 2 workers, and its overhead.

The same sweep of ``--runs`` runs (N = 100, v = ``--v``, to v t = ``--until``) three times on the
same machine in one invocation:

* ``serial``: each run by ``run_simulation`` in this process, one after the other (the
  baseline: no Dask at all);
* ``2 processes``: the same runs split between two plain processes started side by side (no
  Dask; each warmed, then both start together): the machine's own two-core scaling, against
  which the 2-worker sweep is measured;
* ``1 worker`` and ``2 workers``: ``run_sweep`` on the sweep's own ``LocalCluster``
  (``sweep.local_cluster``) of that many single-threaded worker processes (each sweep into a fresh directory; the cluster is started
  and its workers warmed, the package imported and the kernels loaded, before the clock
  starts; that start-up is reported apart).

Reported: wall time and runs per hour of each, the speed-up of 2 workers over 1, and the
overhead of the sweep, ``1 - (CPU seconds inside the runs) / (workers x wall time)``: what the
scheduling, the index and log writing and the idle tail cost per core.

    python benchmarks/bench_sweep.py --runs 8 --until 20
"""

from __future__ import annotations

import argparse
import json
import shutil
import tempfile
import time
from pathlib import Path


def _warm() -> None:
    """Import the package and load the compiled kernels in a worker (as the serial baseline is
    warmed in this process), so that the timed sweep measures runs, not start-up."""
    import vertexflow as vf
    from vertexflow.engine.simulation import Simulation

    Simulation(vf.sphere_tissue(100, seed=0), kappa=0.01, v=1e-2, dt=0.01, l_T1=0.002).advance(10)


def _plain_worker(configs, root, barrier, queue) -> None:
    """One of the side-by-side processes: warm, wait for the other, run ``configs`` in turn."""
    import vertexflow as vf

    _warm()
    barrier.wait()
    c0 = time.process_time()
    for name, cfg in configs:
        vf.run_simulation(cfg, Path(root) / name, checkpoint_every=1e9)
    queue.put(time.process_time() - c0)


def two_processes(runs, root: Path) -> dict:
    """Wall and CPU time of ``runs`` split between two plain processes (spawned, warmed first)."""
    import multiprocessing as mp

    ctx = mp.get_context("spawn")
    barrier, queue = ctx.Barrier(3), ctx.Queue()
    halves = [[(r.name, r.config) for r in runs[k::2]] for k in (0, 1)]
    procs = [ctx.Process(target=_plain_worker, args=(h, str(root), barrier, queue)) for h in halves]
    for p in procs:
        p.start()
    barrier.wait()
    t0 = time.perf_counter()
    cpu = [queue.get() for _ in procs]
    wall = time.perf_counter() - t0
    for p in procs:
        p.join()
    return {"wall": wall, "cpu": sum(cpu), "runs_per_hour": 3600.0 * len(runs) / wall,
            "overhead": 1.0 - sum(cpu) / (2 * wall)}


def sweep_spec(n_runs: int, until: float, v: float = 1e-2) -> dict:
    return {"name": "bench", "base": {"n_cells": 100, "v": v, "until": until, "relax": 10.0},
            "product": {"seed": list(range(1, n_runs + 1))}}


def main() -> None:
    from distributed import Client

    import vertexflow as vf
    from vertexflow.study.sweep import LOG_FILE, Sweep, local_cluster, run_sweep

    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--runs", type=int, default=8)
    ap.add_argument("--until", type=float, default=20.0)
    ap.add_argument("--v", type=float, default=1e-2, help="driving speed (runs 1/v long per unit of v t; "
                    "MODEL.md's tissue tears beyond v t ~ 40 at 1e-2)")
    ap.add_argument("--json", type=Path, default=None, help="also write the numbers here")
    args = ap.parse_args()
    sweep = Sweep.from_dict(sweep_spec(args.runs, args.until, args.v), source="bench")
    root = Path(tempfile.mkdtemp(prefix="bench-sweep-"))
    out = {"runs": args.runs, "until": args.until, "v": args.v, "n_cells": 100}
    try:
        # Warm the compiled kernels in this process (and the on-disk cache for the workers).
        vf.run_simulation(vf.make_config(n_cells=100, v=1e-2, until=0.1, relax=1.0), root / "warm")
        t0, c0 = time.perf_counter(), time.process_time()
        for r in sweep.runs:
            vf.run_simulation(r.config, root / "serial" / r.name, checkpoint_every=1e9)
        out["serial"] = {"wall": time.perf_counter() - t0, "cpu": time.process_time() - c0}
        out["processes_2"] = two_processes(sweep.runs, root / "plain")
        for n in (1, 2):
            t_start = time.perf_counter()
            cluster = local_cluster(n, dashboard=False, silence_logs=50)
            client = Client(cluster)
            client.run(_warm)
            startup = time.perf_counter() - t_start
            study = root / f"w{n}"
            t0 = time.perf_counter()
            res = run_sweep(sweep, study, client=client, checkpoint_every=1e9)
            wall = time.perf_counter() - t0
            client.close()
            cluster.close()
            assert res.ok, res.failed
            cpu = sum(json.loads(x).get("cpu_seconds", 0.0)
                      for x in (study / LOG_FILE).read_text().splitlines() if '"finished"' in x)
            out[f"workers_{n}"] = {"wall": wall, "startup": startup, "cpu_in_runs": cpu,
                                   "runs_per_hour": 3600.0 * args.runs / wall,
                                   "overhead": 1.0 - cpu / (n * wall)}
    finally:
        shutil.rmtree(root, ignore_errors=True)
    w1, w2 = out["workers_1"], out["workers_2"]
    out["speedup_2_over_1"] = w1["wall"] / w2["wall"]
    print(f"{args.runs} runs of N = 100 at v = {args.v:g} to v t = {args.until:g} (one machine, one invocation)")
    print(f"  serial, no Dask : {out['serial']['wall']:7.1f} s wall, "
          f"{3600 * args.runs / out['serial']['wall']:6.0f} runs/h")
    p2 = out["processes_2"]
    print(f"  2 processes     : {p2['wall']:7.1f} s wall, {p2['runs_per_hour']:6.0f} runs/h, "
          f"idle {100 * p2['overhead']:4.1f} % (no Dask: the machine's own two-core scaling)")
    for n, w in ((1, w1), (2, w2)):
        print(f"  {n} worker{'s' if n > 1 else ' '}      : {w['wall']:7.1f} s wall, {w['runs_per_hour']:6.0f} runs/h, "
              f"overhead {100 * w['overhead']:4.1f} % (cluster start-up {w['startup']:.1f} s, not counted)")
    print(f"  2 workers / 1 worker: {out['speedup_2_over_1']:.2f}x; 2 processes / serial: "
          f"{out['serial']['wall'] / p2['wall']:.2f}x; 2 workers / 2 processes: {p2['wall'] / w2['wall']:.2f}x")
    if args.json:
        args.json.write_text(json.dumps(out, indent=1))


if __name__ == "__main__":
    main()

"""Speed of the compiled time loop: microseconds per active step against the number of cells.

``bench()`` builds a random spherical tissue per size (tractions 0, as at the start of a run), warms the loop up, then times
``Simulation.advance`` (active: traction on, springs loading, T1s on) and reports the best
of a few repeats. Every size is timed over the same stretch of the run (the same steps from
the same start), where a fresh tissue makes the same number of T1s per cell whatever its size. The first call in the process also measures the JIT warm-up: compile
time, or the load of the on-disk cache (``cache=True``) when it hits.
"""

from __future__ import annotations

import time

import numpy as np

from ..engine import dynamics as dyn
from ..engine.mesh import sphere_tissue
from ..errors import ConfigError, UnstableError
from ..engine.simulation import Simulation

DEFAULT_SIZES = (100, 200, 400, 800, 3200, 12800, 51200)

#: Time step and T1 length of the benchmark protocol: stable on fresh random Voronoi tissues
#: (their shortest bonds are tiny); kappa = 0.01, v = 0.01 as in MODEL.md.
BENCH_DT = 0.005
BENCH_LT1 = 0.04


#: A fresh random Voronoi tissue can fold a cell while it relaxes (seed 1 at N = 400 does
#: near t = 5.5 whatever dt): the benchmark then moves on to seed + SEED_STRIDE.
MAX_ATTEMPTS = 5
SEED_STRIDE = 1000


def _simulation(n_cells: int, seed: int, threads: int = 1) -> Simulation:
    tissue = sphere_tissue(n_cells, seed)  # f_alpha = 0: the springs load from rest
    return Simulation(tissue, kappa=0.01, v=0.01, dt=BENCH_DT, l_T1=BENCH_LT1, record_stride=100,
                      threads=threads)


def _cache_hits() -> int:
    return int(sum(dyn.advance.stats.cache_hits.values()))


#: Steps of every tissue before it is timed (caches, branch predictors).
WARMUP_STEPS = 200


def _steps_for(n_cells: int) -> int:
    """About 0.4 s of stepping per repeat at ~100 ns per cell and step."""
    return int(np.clip(4_000_000 // n_cells, 50, 20_000))


def bench(sizes=DEFAULT_SIZES, steps=None, seed: int = 1, repeats: int = 3, threads=(1,)) -> list[dict]:
    """Time the active step for each number of cells in ``sizes`` and each count of ``threads``.

    Parameters
    ----------
    sizes : numbers of cells N (sphere).
    steps : steps per timed repeat, the same for every size (default: about 4e6 / N for the
        largest N, between 50 and 20000). A fresh tissue relaxes its shortest bonds through a
        burst of T1s that fades over the first thousands of steps, and the T1s cost the step
        more in a large tissue (serial, and out of cache): sizes timed over different stretches
        of the run would compare different T1 rates (with about 4e6 / N steps each, 0.004 T1s
        per 1000 cells and step at N = 3 200 against 0.13 at 51 200; benchmarks/README.md).
    seed : seed of the tissues.
    repeats : timed rounds over all cases (sizes and thread counts in turn); each case's
        fastest is reported.
    threads : thread counts to time (``Simulation.threads``); counts above 1 only for sizes of
        at least ``simulation.THREADS_MIN_CELLS``, below which the step stays serial.

    Returns
    -------
    One dict per size: ``n_cells``, ``n_vertices``, ``seed`` (the tissue's), ``steps``,
    ``us_per_step`` (CPU time of the stepping thread per step, so that other processes on a
    shared machine do not inflate it; the loop is single-threaded), ``ns_per_cell_step``,
    ``steps_per_second``, ``wall_us_per_step`` (wall clock; equal to ``us_per_step`` on an
    idle machine), ``t1_per_kcell_step`` (the T1s of the timed steps per 1000 cells and step),
    and, the same on every row, ``jit_warmup_s``
    (the first ``advance`` call of this process: compilation, or loading the on-disk cache)
    and ``cache_hit`` (whether that first call loaded the compiled loop from the cache; None
    when the loop was already loaded in this process before ``bench`` ran), and ``threads``.
    With threads, ``us_per_step`` is wall time (the CPU time of one thread would not count the
    others), and ``speedup`` is the serial row's time over this one.
    """
    from ..engine.simulation import THREADS_MIN_CELLS

    warm = {}

    def ready(n, k, attempt0):
        """A simulation of ``n`` cells on ``k`` threads past its first steps (another seed when a
        cell of the random tissue folds); the first one made times the JIT warm-up."""
        for attempt in range(attempt0, MAX_ATTEMPTS):
            s = seed + SEED_STRIDE * attempt
            sim = _simulation(int(n), s, k)
            if not warm:
                loaded = bool(dyn.advance.signatures)
                hits = _cache_hits()
                t0 = time.perf_counter()
                sim.advance(1)
                warm["s"] = time.perf_counter() - t0
                warm["hit"] = None if loaded else _cache_hits() > hits
            try:
                sim.advance(WARMUP_STEPS)
                return sim, attempt
            except UnstableError:
                continue  # a cell of this random tissue folded: time another one
        raise UnstableError(f"no stable benchmark tissue of {n} cells in {MAX_ATTEMPTS} seeds")

    cases = [(int(n), int(k)) for n in sizes for k in threads if k == 1 or int(n) >= THREADS_MIN_CELLS]
    sims = {c: ready(*c, 0) for c in cases}
    best = {c: np.inf for c in cases}
    best_wall = {c: np.inf for c in cases}
    n_steps = int(steps) if steps is not None else _steps_for(max(n for n, _ in cases))
    flips = {c: 0 for c in cases}
    # Repeats go round all cases in turn, so that a slow spell of a shared machine (its memory
    # bandwidth and caches are shared with other guests) hits every size alike: the ratios
    # between sizes are what the bench is for.
    timed = {c: 0 for c in cases}
    while min(timed.values()) < repeats:  # a tissue started afresh needs its own repeats
        for c in cases:
            sim, attempt = sims[c]
            try:
                k0 = int(sim.counters[dyn.C_T1])
                w0 = time.perf_counter()
                t0 = time.thread_time()
                sim.advance(n_steps)
                best[c] = min(best[c], time.thread_time() - t0)
                best_wall[c] = min(best_wall[c], time.perf_counter() - w0)
                flips[c] += int(sim.counters[dyn.C_T1]) - k0
                timed[c] += 1
            except UnstableError:
                sims[c] = ready(*c, attempt + 1)
                best[c] = best_wall[c] = np.inf
                timed[c] = flips[c] = 0
    rows = []
    for c in cases:
        n, k = c
        sim, attempt = sims[c]
        us = (best[c] if k == 1 else best_wall[c]) / n_steps * 1e6
        rows.append(dict(n_cells=n, threads=k, n_vertices=sim.tissue.n_vertices, seed=seed + SEED_STRIDE * attempt,
                         steps=n_steps, us_per_step=us, ns_per_cell_step=us * 1e3 / n,
                         steps_per_second=1e6 / us, wall_us_per_step=best_wall[c] / n_steps * 1e6,
                         t1_per_kcell_step=flips[c] * 1e3 / (timed[c] * n_steps * n)))
    warmup, cache_hit = warm.get("s"), warm.get("hit")
    serial = {r["n_cells"]: r["us_per_step"] for r in rows if r["threads"] == 1}
    for r in rows:
        r["jit_warmup_s"] = warmup
        r["cache_hit"] = cache_hit
        r["speedup"] = serial[r["n_cells"]] / r["us_per_step"] if r["n_cells"] in serial else float("nan")
    return rows


#: Allowed ranges of the benchmark's inputs: cells of a timed size (a sphere needs 4), of the
#: renumbering flow (a smaller tissue has too few T1s to reorder), and of the --protocol run.
LEAST_SIZE = 4
LEAST_RENUMBER = 100
LEAST_PROTOCOL_CELLS = 16
MOST_PROTOCOL_UNTIL = 100.0
MOST_STEPS = 1_000_000
MOST_REPEATS = 100


def cell_counts(option: str, text: str, least: int) -> list[int]:
    """``text`` as comma-separated numbers of cells, each at least ``least``; ``ConfigError``
    naming ``option`` otherwise. An empty ``text`` is no sizes."""
    try:
        ns = [int(x) for x in text.split(",") if x.strip()]
    except ValueError:
        raise ConfigError(f"{option} must be comma-separated integers, got {text!r}") from None
    if any(n < least for n in ns):
        raise ConfigError(f"{option}: every number of cells must be at least {least}, got {text!r}")
    return ns


def check_inputs(*, sizes: str, threads: str, steps: int | None, repeats: int, protocol: bool,
                 protocol_cells: int, protocol_until: float, renumber: str) -> dict:
    """Check the inputs of ``vertexflow bench`` before anything is timed, in the order of its
    options, and return them parsed: ``sizes``, ``threads`` and ``renumber`` as lists of ints
    (``threads`` empty: 1 and all cores). A bad input raises ``ConfigError`` with one line
    naming the option and its allowed range."""
    import numba

    ns = cell_counts("--sizes", sizes, LEAST_SIZE)
    cores = numba.config.NUMBA_NUM_THREADS
    try:
        ks = [int(x) for x in threads.split(",") if x.strip()] or sorted({1, cores})
    except ValueError:
        raise ConfigError(f"--threads must be comma-separated integers, got {threads!r}") from None
    if any(not 1 <= k <= cores for k in ks):
        raise ConfigError(f"--threads: every count must be between 1 and {cores} (the cores available), "
                          f"got {threads!r}")
    if protocol and not (protocol_cells >= LEAST_PROTOCOL_CELLS and 0 < protocol_until <= MOST_PROTOCOL_UNTIL):
        raise ConfigError(f"--protocol-cells must be at least {LEAST_PROTOCOL_CELLS} and --protocol-until in "
                          f"(0, {MOST_PROTOCOL_UNTIL:g}]")
    rn = cell_counts("--renumber", renumber, LEAST_RENUMBER)
    if steps is not None and not 1 <= steps <= MOST_STEPS:
        raise ConfigError(f"--steps must be from 1 to {MOST_STEPS}, got {steps}")
    if not 1 <= repeats <= MOST_REPEATS:
        raise ConfigError(f"--repeats must be from 1 to {MOST_REPEATS}, got {repeats}")
    return {"sizes": ns, "threads": ks, "renumber": rn}


def format_table(rows: list[dict]) -> str:
    """A plain-text table of ``bench`` rows."""
    lines = [f"{'N':>7} {'thr':>4} {'V':>7} {'steps':>7} {'us/step':>10} {'ns/cell':>9} {'steps/s':>10} "
             f"{'wall us':>10} {'speed-up':>9} {'T1/kcell':>9}"]
    for r in rows:
        lines.append(f"{r['n_cells']:>7} {r.get('threads', 1):>4} {r['n_vertices']:>7} {r['steps']:>7} "
                     f"{r['us_per_step']:>10.2f} {r['ns_per_cell_step']:>9.1f} "
                     f"{r['steps_per_second']:>10.0f} {r['wall_us_per_step']:>10.2f} {r.get('speedup', 1.0):>9.2f} "
                     f"{r['t1_per_kcell_step']:>9.4f}")
    if rows:
        hit = rows[0]["cache_hit"]
        how = "already loaded" if hit is None else ("cache hit" if hit else "compiled")
        lines.append(f"JIT warm-up (first call): {rows[0]['jit_warmup_s']:.2f} s ({how})")
    return "\n".join(lines)


def bench_protocol(n_cells: int = 200, v: float = 2e-4, until: float = 2.0, seed: int = 1,
                   relax: float = 100.0) -> list[dict]:
    """Core time of one short slow-driving run at fixed and at adaptive steps, side by side.

    The run of the paper's protocol in small: a regularised (Lloyd) sphere of ``n_cells``,
    MODEL.md's parameters (kappa = 0.01, Lambda = 0.1, l_T1 = 0.002, dt = 0.01), relaxed once
    for ``relax`` time units, then driven at ``v`` to ``v t = until`` from that same state with
    ``dt_mode`` fixed and adaptive (default cap). Returns one dict per mode: ``mode``,
    ``core_s`` (CPU time of the stepping thread), ``steps`` (base steps), ``moves`` (steps
    taken), ``n_t1``, ``F_end``, and ``speedup`` (fixed core time over this one).
    """
    from ..runs.config import adaptive_dt_cap

    dt, lam, kappa = 0.01, 0.1, 0.01
    base = Simulation(sphere_tissue(n_cells, seed, points="lloyd"), kappa=kappa, v=v, dt=dt, l_T1=0.002)
    base.advance(int(round(relax / dt)), active=False)
    n_steps = int(round(until / v / dt))
    rows = []
    for mode, cap in (("fixed", None), ("adaptive", adaptive_dt_cap(lam, kappa))):
        sim = Simulation(base.tissue, kappa=kappa, v=v, dt=dt, l_T1=0.002, record_stride=100, dt_cap=cap)
        sim.advance(1)  # the JIT is not what is timed
        t0 = time.thread_time()
        sim.advance(n_steps)
        core = time.thread_time() - t0
        rows.append(dict(mode=mode, n_cells=int(n_cells), v=v, until=until, core_s=core, steps=n_steps,
                         moves=int(sim.counters[dyn.C_MOVES]) - 1, n_t1=int(sim.counters[dyn.C_T1]),
                         F_end=float(sim.tissue.traction.mean())))
    for r in rows:
        r["speedup"] = rows[0]["core_s"] / r["core_s"]
    return rows


def bench_renumber(n_cells: int = 12800, v: float = 0.05, until: float = 16.0, seed: int = 1,
                   steps: int | None = None, repeats: int = 2) -> list[dict]:
    """What renumbering in memory wins back once a flow has scrambled a tissue's Z-order.

    A regularised (Lloyd) sphere, built in Z-order, is driven at ``v`` to ``v t = until``
    (``dt = 0.01``, ``l_T1 = 0.04``, kappa = 0.01) without renumbering, well into the flow;
    from that same state the step is then timed in the order the flow left, and renumbered
    afresh (``mesh.Numbering``), alternated ``repeats`` times. Returns one dict per order:
    ``order`` ('as flowed' or 'renumbered'), ``n_cells``, ``until``, ``n_t1`` (T1s of the
    flow), ``bond_gap`` (mean index gap between the two cells of a bond: a measure of order),
    ``ns_per_cell_step`` (best CPU time of the stepping thread) and ``speedup`` (as flowed
    over this one).
    """
    from ..engine.mesh import Numbering

    for attempt in range(MAX_ATTEMPTS):
        tissue = sphere_tissue(n_cells, seed + SEED_STRIDE * attempt, points="lloyd")
        flow = Simulation(tissue, kappa=0.01, v=v, dt=0.01, l_T1=BENCH_LT1, record_stride=100, renumber_every=0)
        try:
            flow.advance(int(round(until / v / 0.01)))
            break
        except UnstableError:
            continue
    else:
        raise UnstableError(f"no benchmark tissue of {n_cells} cells held together to v t = {until:g} "
                            f"in {MAX_ATTEMPTS} seeds")
    state = flow.get_state()
    n_steps = int(steps) if steps is not None else max(50, _steps_for(n_cells))
    sims = {}
    for order in ("as flowed", "renumbered"):
        sim = Simulation.from_state(state, tissue.geometry)
        sim.renumber_every = 0
        if order == "renumbered":
            sim.numbering = Numbering.for_tissue(sim.tissue)
        sim.advance(min(n_steps, 200))  # warm caches; the renumbered copy is made here
        sims[order] = (sim, np.inf)
    for _ in range(repeats):
        for order, (sim, best) in sims.items():
            t0 = time.thread_time()
            sim.advance(n_steps)
            sims[order] = (sim, min(best, time.thread_time() - t0))
    rows = []
    for order, (sim, best) in sims.items():
        t = sim._working()[0]
        cells = np.sort(t.vertex_cells[t.bonds[:, 0]], axis=1)
        other = np.sort(t.vertex_cells[t.bonds[:, 1]], axis=1)
        gap = [abs(int(a) - int(b)) for ra, rb in zip(cells, other) for a, b in [sorted(set(ra) & set(rb))[:2]]]
        rows.append(dict(order=order, n_cells=int(n_cells), until=until, n_t1=int(flow.counters[dyn.C_T1]),
                         bond_gap=float(np.mean(gap)), ns_per_cell_step=best / n_steps * 1e9 / n_cells))
    for r in rows:
        r["speedup"] = rows[0]["ns_per_cell_step"] / r["ns_per_cell_step"]
    return rows

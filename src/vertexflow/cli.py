"""Command line: a thin shell over the Python API.

    vertexflow run --cells 200 --seed 1 --v 1e-3 --kappa 0.01 --until 2 --out runs/x
    vertexflow resume runs/x            (or: vertexflow run --resume runs/x)
    vertexflow demo
    vertexflow bench
"""

from __future__ import annotations

import sys
from pathlib import Path
from typing import Optional

import typer
from rich.console import Console
from rich.progress import BarColumn, Progress, TextColumn, TimeElapsedColumn, TimeRemainingColumn

from .errors import ConfigError, VertexflowError

# Help texts are plain text, not rich markup: a sweep file's [base] and [[runs]] and every
# "[default: X]" stay as written, and flags show no type.
app = typer.Typer(add_completion=False, no_args_is_help=True, rich_markup_mode=None,
                  help="Vertex-model simulations of epithelial tissues driven by random cell traction.")
err_console = Console(stderr=True, soft_wrap=True)

#: CLI flag name -> RunConfig field.
FLAGS = {
    "cells": "n_cells", "lambda_": "Lambda", "kappa": "kappa", "v": "v", "dt": "dt", "l_t1": "l_T1",
    "t1_ratio": "t1_ratio", "seed": "seed", "until": "until", "relax": "relax",
    "record_every": "record_every", "snapshot_every": "snapshot_every", "geometry": "geometry",
    "conventions": "conventions", "polarity_transport": "polarity_transport", "points": "initial_points",
    "lloyd_steps": "lloyd_steps", "initial": "initial_file", "initial_format": "initial_format",
    "steady_window": "steady_window", "steady_avalanches": "steady_avalanches",
    "driver": "driver", "delta": "delta", "rest_tol": "rest_tol", "rest_max_time": "rest_max_time",
    "dt_mode": "dt_mode", "dt_cap": "dt_cap",
}


def _version(value: bool) -> None:
    if value:
        from . import __version__

        typer.echo(f"vertexflow {__version__}")
        raise typer.Exit()


@app.callback()
def _main(version: bool = typer.Option(False, "--version", callback=_version, is_eager=True,
                                       help="Print the version that every run records, and exit.")):
    """Vertex-model simulations of epithelial tissues driven by random cell traction."""


def _fail(message: str, code: int = 2) -> None:
    err_console.print(f"[bold red]error:[/] {message}", highlight=False)
    raise typer.Exit(code)


def _progress_bar(quiet: bool):
    if quiet:
        return None, None
    progress = Progress(
        TextColumn("[bold]{task.fields[phase]:<5}"), BarColumn(), TextColumn("{task.percentage:>5.1f}%"),
        TimeElapsedColumn(), TextColumn("eta"), TimeRemainingColumn(),
        TextColumn("{task.fields[xlabel]} = {task.fields[vt]:.4g}  F = {task.fields[F]:.5g}  T1s = {task.fields[n_t1]}"),
        console=err_console, transient=False)
    tasks = {}

    def update(phase, done, total, info):
        if phase not in tasks:
            tasks[phase] = progress.add_task(phase, total=total, phase=phase, vt=0.0, F=0.0, n_t1=0, xlabel="v t")
        progress.update(tasks[phase], completed=done, total=total, **info)

    return progress, update


def _build_config(config_file: Optional[Path], overrides: dict):
    from .runs.config import load_config_file, make_config

    values = load_config_file(config_file) if config_file else {}
    values.update({FLAGS[k]: v for k, v in overrides.items() if v is not None})
    return make_config(**values)


def _run_options(checkpoint_every, check_every, threads=1):
    from .runs.runner import _check_options

    try:
        _check_options(checkpoint_every, check_every, threads)
    except ConfigError as e:
        _fail(str(e))


def _report_stop(out: Path) -> None:
    from .runs.io import read_status

    st = read_status(out)
    if st.get("finished"):
        err_console.print(f"run written to [bold]{out}[/]")
    else:
        err_console.print(st.get("reason") or f"run in [bold]{out}[/] stopped ({st.get('state')})", highlight=False)


def _execute(start, out: Path, quiet: bool) -> None:
    """Run ``start(progress)``; turn the package's errors into one line and an exit code."""
    from .errors import RunInterrupted, RunLockedError, RunStoreError
    from .runs.runner import RunExistsError

    progress, update = _progress_bar(quiet)
    try:
        if progress:
            with progress:
                start(update)
        else:
            start(None)
    except (RunExistsError, RunLockedError, ConfigError) as e:
        _fail(str(e))
    except RunInterrupted as e:
        err_console.print(str(e), highlight=False)
        raise typer.Exit(128 + int(e.signal))
    except RunStoreError as e:
        _fail(str(e), code=1)
    except VertexflowError as e:
        _fail(f"{type(e).__name__}: {e}", code=1)
    _report_stop(out)


#: Below this many cells a run is for tests only: at N = 30 and 40, 9 of 12 driven runs crushed a
#: cell within a few thousand time units (docs/study.md, "Sizes start at 100").
SAFE_CELLS = 100


def _warn_small(cfg, name: str) -> None:
    """One line on stderr when the tissue is smaller than a run can be trusted at; not a refusal."""
    from .runs.config import RunConfig

    n = getattr(cfg, "n_cells", None)
    if isinstance(n, int) and n < SAFE_CELLS:
        top = next((m.le for m in RunConfig.model_fields["n_cells"].metadata if hasattr(m, "le")), None)
        err_console.print(f"warning: {name} {n} is below the safe range of {SAFE_CELLS}"
                          + (f" to {top}" if top else "") + " cells (smaller tissues crush cells within a few "
                          "thousand time units; docs/study.md); fine for a test", highlight=False)


def _resume(run_dir: Path, checkpoint_every: float, check_every: Optional[int], stop_at: Optional[float],
            quiet: bool, threads: int = 1) -> None:
    from .runs.runner import describe_run_dir, is_finished, resume_run

    _run_options(checkpoint_every, check_every, threads)
    if not run_dir.is_dir():
        _fail(f"{run_dir} does not exist; nothing to resume")
    if is_finished(run_dir):
        err_console.print(f"{run_dir} holds {describe_run_dir(run_dir)}; nothing to do")
        return
    _execute(lambda update: resume_run(run_dir, progress=update, checkpoint_every=checkpoint_every,
                                       check_every=check_every, stop_at=stop_at, threads=threads), run_dir, quiet)


CHECKPOINT_HELP = "Wall-clock seconds between checkpoints."
THREADS_HELP = ("Threads for one tissue's step (tissues of 2000 cells or more; the same result bit for bit).")
CHECK_HELP = "Run the full mesh validator every K steps [default: off]."
STOP_HELP = ("Checkpoint and stop when the run clock reaches T (negative: during the relaxation; "
             "quasistatic runs: when the anchor displacement D reaches T); resume later.")
HOURS_HELP = ("Wall-clock budget in hours: at its end the running runs checkpoint and pause, the rest wait; "
              "the same command again continues.")


@app.command()
def run(
    out: Optional[Path] = typer.Option(None, "--out", "-o", help="Run directory to create."),
    config: Optional[Path] = typer.Option(None, "--config", help="TOML file of parameters; flags override it."),
    geometry: Optional[str] = typer.Option(None, "--geometry", help="'sphere' or 'periodic' (flat bi-periodic box) [default: sphere]."),
    cells: Optional[int] = typer.Option(None, "--cells", help="Number of cells N (safe from 100; see docs/study.md) [default: 200]."),
    lambda_: Optional[float] = typer.Option(None, "--lambda", help="Perimeter tension Lambda [default: 0.1]."),
    kappa: Optional[float] = typer.Option(None, "--kappa", help="Traction spring stiffness kappa [default: 0.01]."),
    v: Optional[float] = typer.Option(None, "--v", help="Anchor speed v [default: 1e-3]."),
    dt: Optional[float] = typer.Option(None, "--dt", help="Time step; with --dt-mode adaptive the smallest step [default: 0.01]."),
    dt_mode: Optional[str] = typer.Option(None, "--dt-mode", help="'fixed' (every step dt) or 'adaptive' (whole "
                                          "multiples of dt, as large as the vertex speeds and the shortest bond "
                                          "allow, up to --dt-cap) [default: fixed]."),
    dt_cap: Optional[float] = typer.Option(None, "--dt-cap", help="Largest adaptive step [default: 0.1 / (1 + Lambda)]."),
    l_t1: Optional[float] = typer.Option(None, "--l-t1", help="T1 threshold bond length l_T1 [default: 0.002]."),
    t1_ratio: Optional[float] = typer.Option(None, "--t1-ratio", help="New bond length after a T1 / l_T1 [default: 1.25]."),
    seed: Optional[int] = typer.Option(None, "--seed", help="Seed of all random streams [default: 0]."),
    until: Optional[float] = typer.Option(None, "--until", help="End of driving, in units of v t; with "
                                          "--steady-window or --steady-avalanches, the most it is driven "
                                          "[default: 2]."),
    steady_window: Optional[float] = typer.Option(None, "--steady-window", help="End the driving once the run has "
                                                  "been in steady state this long (v t) [default: off]."),
    steady_avalanches: Optional[int] = typer.Option(None, "--steady-avalanches", help="End the driving once the "
                                                    "steady part holds this many avalanches (with --steady-window: "
                                                    "both) [default: off]."),
    relax: Optional[float] = typer.Option(None, "--relax", help="Passive relaxation time before driving [default: 100]."),
    record_every: Optional[float] = typer.Option(None, "--record-every", help="Time between samples [default: min(1, run/1000)]."),
    snapshot_every: Optional[float] = typer.Option(None, "--snapshot-every", help="Time between snapshots [default: start and end only]."),
    conventions: Optional[str] = typer.Option(None, "--conventions", help="'model' (MODEL.md) or 'authors' (Lambda 0.2, "
                                              "project, l_T1 0.04, t1_ratio 1.25, relax 50); flags override [default: model]."),
    polarity_transport: Optional[str] = typer.Option(None, "--polarity-transport",
                                                     help="'corotate' (turn with the cell) or 'project' (re-project only) [default: corotate]."),
    points: Optional[str] = typer.Option(None, "--points", help="Initial centres: 'voronoi' (Poisson) or 'lloyd' (regularised) [default: lloyd]."),
    lloyd_steps: Optional[int] = typer.Option(None, "--lloyd-steps", help="Lloyd iterations of --points lloyd [default: 1 below 400 cells, 2 from 400]."),
    initial: Optional[Path] = typer.Option(None, "--initial", help="Start from this tissue file (.txt: the authors' format, .vtu, .vtk)."),
    initial_format: Optional[str] = typer.Option(None, "--initial-format", help="Format of --initial: topospam, vtu or vtk [default: from the extension]."),
    driver: Optional[str] = typer.Option(None, "--driver", help="'driven' (anchors at speed v) or 'quasistatic' "
                                         "(advance every anchor by --delta, relax to rest, repeat to D = --until) "
                                         "[default: driven]."),
    delta: Optional[float] = typer.Option(None, "--delta", help="Quasistatic anchor advance per load step [default: 0.02]."),
    rest_tol: Optional[float] = typer.Option(None, "--rest-tol", help="Quasistatic rest: largest tangential vertex "
                                             "force [default: kappa delta / 100]."),
    rest_max_time: Optional[float] = typer.Option(None, "--rest-max-time", help="Quasistatic: longest stretch of a "
                                                  "relaxation without a new T1 before the load step is recorded as not at rest "
                                                  "[default: 5000]."),
    force: bool = typer.Option(False, "--force", help="Overwrite an existing run directory."),
    resume: Optional[Path] = typer.Option(None, "--resume", help="Continue this run directory from its last checkpoint."),
    checkpoint_every: float = typer.Option(300.0, "--checkpoint-every", help=CHECKPOINT_HELP),
    check_every: Optional[int] = typer.Option(None, "--check-every", help=CHECK_HELP),
    stop_at: Optional[float] = typer.Option(None, "--stop-at", help=STOP_HELP),
    threads: int = typer.Option(1, "--threads", help=THREADS_HELP),
    quiet: bool = typer.Option(False, "--quiet", "-q", help="No progress bar."),
):
    """Run the reference protocol: relax, then drive the traction springs until v t = UNTIL."""
    from .runs.runner import run_simulation

    params = {k: v_ for k, v_ in locals().items() if k in FLAGS}
    if resume is not None:
        given = [f"--{k.rstrip('_').replace('_', '-')}" for k, v_ in params.items() if v_ is not None]
        if config is not None:
            given.insert(0, "--config")
        if force:
            given.append("--force")
        if out is not None and out != resume:
            given.append("--out")
        if given:
            _fail(f"--resume continues a run with the configuration it started with; drop {', '.join(given)}")
        _resume(resume, checkpoint_every, check_every, stop_at, quiet, threads)
        return
    if out is None:
        _fail("give the run directory to create with --out (or --resume DIR to continue one)")
    try:
        cfg = _build_config(config, params)
    except ConfigError as e:
        _fail(str(e))
    _run_options(checkpoint_every, check_every, threads)
    _warn_small(cfg, "--cells" if cells is not None else "n_cells")
    _execute(lambda update: run_simulation(cfg, out, force=force, progress=update,
                                           checkpoint_every=checkpoint_every, check_every=check_every,
                                           stop_at=stop_at, threads=threads), out, quiet)


@app.command("resume")
def resume_cmd(
    run_dir: Path = typer.Argument(..., help="Run directory to continue from its last checkpoint."),
    checkpoint_every: float = typer.Option(300.0, "--checkpoint-every", help=CHECKPOINT_HELP),
    check_every: Optional[int] = typer.Option(None, "--check-every", help=CHECK_HELP),
    stop_at: Optional[float] = typer.Option(None, "--stop-at", help=STOP_HELP),
    threads: int = typer.Option(1, "--threads", help=THREADS_HELP),
    quiet: bool = typer.Option(False, "--quiet", "-q", help="No progress bar."),
):
    """Continue a run from its last checkpoint (bit-identical to an uninterrupted run)."""
    _resume(run_dir, checkpoint_every, check_every, stop_at, quiet, threads)


@app.command()
def demo(
    out: Optional[Path] = typer.Option(None, "--out", "-o",
                                       help="Run directory [default: demo-run, or demo-run-2, -3, ... if taken]."),
    force: bool = typer.Option(False, "--force", help="Overwrite --out if it exists."),
    quiet: bool = typer.Option(False, "--quiet", "-q", help="No progress bar."),
):
    """A small, quick run (N = 100, about 20 s once the kernels are compiled) and a PNG of F against v t."""
    from .runs.config import make_config
    from .runs.io import open_run
    from .runs.runner import run_simulation

    # Elastic rise, yielding and flow of a small tissue, quickly: v is large (1e-2).
    cfg = make_config(n_cells=100, seed=1, v=1e-2, kappa=0.01, until=30.0, relax=100.0,
                      record_every=0.5, snapshot_every=250.0)
    if out is None:
        # A demo run of earlier is never overwritten: the next free name is taken.
        out, k = Path("demo-run"), 1
        while out.exists():
            k += 1
            out = Path(f"demo-run-{k}")
    # The same refusals, interruptions and messages as `run` (an existing --out needs --force).
    _execute(lambda update: run_simulation(cfg, out, force=force, progress=update), out, quiet)
    png = out / "loading.png"
    _demo_figure(open_run(out), png)
    err_console.print(f"loading curve in [bold]{png}[/]")


def _demo_figure(run, png: Path, t1_window: float = 10.0) -> None:
    """The demo's PNG: the last snapshot, the cells of the T1s of the driving's last
    ``t1_window`` time units outlined (and named in a legend), beside ``F`` and ``kappa v t``
    against ``v t``, in the model's units (MODEL.md: lengths in ``sqrt(A0)``, forces in
    ``K A0^(3/2)``)."""
    import matplotlib
    import numpy as np

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    try:
        from .viz import plot_state
    except ImportError:
        plot_state = None
    s = run.series
    kappa = run.config["kappa"]
    if plot_state is not None:
        fig = plt.figure(figsize=(7.0, 3.4))
        ax0 = fig.add_subplot(1, 2, 1)
        ev = run.events
        t_end = float(run.series["time"].values[-1])
        recent = ev[(ev["phase"] == "drive") & (ev["time"] > t_end - t1_window)]
        cells = np.unique(recent[["cell_P", "cell_Q", "cell_A", "cell_B"]].values)
        n_t1 = len(recent)
        plot_state(run, -1, ax=ax0, highlight_cells=cells,
                   highlight_label=f"cells of the {n_t1} T1{'' if n_t1 == 1 else 's'} in the last "
                                   f"{t1_window:g} time units")
        ax = fig.add_subplot(1, 2, 2)
    else:
        fig, ax = plt.subplots(figsize=(4.0, 3.0))
    ax.plot(s["vt"], s["F"], lw=1.0, color="C0", label="F")
    vt_max = float(s["vt"].max())
    ax.plot([0, vt_max], [0, kappa * vt_max], ls="--", lw=0.8, color="0.5", label=r"$\kappa v t$ (elastic loading)")
    ax.set_xlabel(r"spring displacement $v t$ ($\sqrt{A_0}$)")
    ax.set_ylabel(r"traction $F = \langle f_\alpha \rangle$ ($K A_0^{3/2}$)")
    ax.set_ylim(0, 1.15 * float(s["F"].max()))
    ax.legend(frameon=False, loc="lower right")
    ax.set_title(f"N = {run.config['n_cells']}, v = {run.config['v']:g} $K A_0^{{3/2}}/\\zeta$, "
                 rf"$\kappa$ = {kappa:g} $K A_0$", fontsize=9)
    fig.tight_layout()
    fig.savefig(png, dpi=150)
    plt.close(fig)


def _cell_counts(option: str, text: str, least: int) -> list[int]:
    """``text`` as comma-separated numbers of cells of at least ``least``, or a clear error."""
    try:
        ns = [int(x) for x in text.split(",") if x.strip()]
    except ValueError:
        _fail(f"{option} must be comma-separated integers, got {text!r}")
    if any(n < least for n in ns):
        _fail(f"{option}: every number of cells must be at least {least}, got {text!r}")
    return ns


@app.command()
def bench(
    sizes: str = typer.Option("100,200,400,800,3200,12800,51200", "--sizes", help="Comma-separated numbers of cells "
                              "('' with --protocol: the protocol run only)."),
    threads: str = typer.Option("", "--threads", help="Comma-separated thread counts to time [default: 1 and all cores]."),
    steps: Optional[int] = typer.Option(None, "--steps", help="Steps per timed repeat, the same for every size "
                                        "[default: about 4e6 / N of the largest N, 50 to 20000]."),
    repeats: int = typer.Option(3, "--repeats", help="Timed rounds over all cases; each case's fastest is kept."),
    protocol: bool = typer.Option(False, "--protocol", help="Also time one short slow-driving run (N = 200, "
                                  "v = 2e-4 to v t = 2) at fixed and at adaptive steps, side by side."),
    protocol_cells: int = typer.Option(200, "--protocol-cells", help="Cells of the --protocol run."),
    protocol_until: float = typer.Option(2.0, "--protocol-until", help="v t the --protocol run is driven to."),
    renumber: str = typer.Option("", "--renumber", help="Comma-separated numbers of cells: drive each to v t = 16 "
                                 "at v = 0.05, then time the step in the order the flow left and renumbered afresh."),
):
    """Microseconds per active step and steps per second on one core, JIT warm-up apart."""
    from rich.table import Table

    from .study.benchmark import bench as run_bench
    from .study.benchmark import bench_protocol

    ns = _cell_counts("--sizes", sizes, 4)
    import numba

    cores = numba.config.NUMBA_NUM_THREADS
    try:
        ks = [int(x) for x in threads.split(",") if x.strip()] or sorted({1, cores})
    except ValueError:
        _fail(f"--threads must be comma-separated integers, got {threads!r}")
    if any(not 1 <= k <= cores for k in ks):
        _fail(f"--threads: every count must be between 1 and {cores} (the cores available), got {threads!r}")
    if protocol and not (protocol_cells >= 16 and 0 < protocol_until <= 100):
        _fail("--protocol-cells must be at least 16 and --protocol-until in (0, 100]")
    rn = _cell_counts("--renumber", renumber, 100)
    if steps is not None and not 1 <= steps <= 1_000_000:
        _fail(f"--steps must be from 1 to 1000000, got {steps}")
    if not 1 <= repeats <= 100:
        _fail(f"--repeats must be from 1 to 100, got {repeats}")
    rows = run_bench(sizes=tuple(ns), steps=steps, repeats=repeats, threads=tuple(ks)) if ns else []
    table = Table(title="active step, sphere (serial: CPU time of the stepping thread; threaded: wall time)")
    for col in ("N", "threads", "µs/step", "ns/cell/step", "steps/s", "wall µs/step", "speed-up",
                "T1s/1000 cells/step"):
        table.add_column(col, justify="right")
    for r in rows:
        table.add_row(str(r["n_cells"]), str(r["threads"]), f"{r['us_per_step']:.1f}", f"{r['ns_per_cell_step']:.0f}",
                      f"{r['steps_per_second']:.0f}", f"{r['wall_us_per_step']:.1f}", f"{r['speedup']:.2f}",
                      f"{r['t1_per_kcell_step']:.3f}")
    if rows:
        Console().print(table)
        hit = rows[0]["cache_hit"]
        how = "already loaded" if hit is None else ("from the on-disk cache" if hit else "compiled")
        Console().print(f"JIT warm-up (first call in this process): {rows[0]['jit_warmup_s']:.2f} s ({how})")
    if protocol:
        prow = bench_protocol(n_cells=protocol_cells, until=protocol_until)
        t = Table(title=f"slow driving, N = {protocol_cells}, v = 2e-4 to v t = {protocol_until:g}: fixed against "
                        "adaptive steps (CPU time)")
        for col in ("dt_mode", "core s", "steps", "moves", "T1s", "F at the end", "speed-up"):
            t.add_column(col, justify="right")
        for r in prow:
            t.add_row(r["mode"], f"{r['core_s']:.2f}", str(r["steps"]), str(r["moves"]), str(r["n_t1"]),
                      f"{r['F_end']:.5f}", f"{r['speedup']:.2f}")
        Console().print(t)
    if rn:
        from .study.benchmark import bench_renumber

        t = Table(title="after a flow to v t = 16 at v = 0.05: the step in the order the flow left, and renumbered "
                        "(serial, CPU time)")
        for col in ("N", "order", "T1s of the flow", "bond index gap", "ns/cell/step", "speed-up"):
            t.add_column(col, justify="right")
        for n in rn:
            for r in bench_renumber(n_cells=n):
                t.add_row(str(n), r["order"], str(r["n_t1"]), f"{r['bond_gap']:.0f}", f"{r['ns_per_cell_step']:.1f}",
                          f"{r['speedup']:.3f}")
        Console().print(t)


TLS_HELP = ("With --cluster: your own certificates for the scheduler's TLS, as CA,CERT,KEY (three PEM files) "
            "[default: a temporary certificate made for this sweep].")


class Where:
    """The options of ``sweep`` and ``reproduce`` that say where the runs go (local workers, a
    running scheduler, or batch jobs), declared once for both commands."""

    workers = typer.Option(None, "--workers", help="Local worker processes, one thread each [default: one per core].")
    scheduler = typer.Option(None, "--scheduler", help="Address of a running Dask scheduler (a cluster).")
    cluster = typer.Option(None, "--cluster", help="Batch system to start workers on: slurm, pbs, sge, lsf "
                                                  "(dask-jobqueue).")
    jobs = typer.Option(1, "--jobs", help="With --cluster: number of batch jobs.")
    cores_per_job = typer.Option(1, "--cores-per-job", help="With --cluster: single-threaded workers per job.")
    walltime = typer.Option("12:00:00", "--walltime", help="With --cluster: wall time of each job.")
    queue = typer.Option(None, "--queue", help="With --cluster: queue or partition.")
    tls = typer.Option(None, "--tls", help=TLS_HELP)
    hours = typer.Option(None, "--hours", help=HOURS_HELP)


@app.command()
def sweep(
    sweep_file: Path = typer.Argument(..., help="Sweep file (TOML): [base], [product], [zip], [[runs]]."),
    out: Path = typer.Option(..., "--out", "-o", help="Study directory (study.toml and runs/)."),
    workers: Optional[int] = Where.workers,
    scheduler: Optional[str] = Where.scheduler,
    cluster: Optional[str] = Where.cluster,
    jobs: int = Where.jobs,
    cores_per_job: int = Where.cores_per_job,
    walltime: str = Where.walltime,
    queue: Optional[str] = Where.queue,
    tls: Optional[str] = Where.tls,
    dry_run: bool = typer.Option(False, "--dry-run", help="Print the runs and their estimated cost; run nothing."),
    checkpoint_every: float = typer.Option(120.0, "--checkpoint-every", help=CHECKPOINT_HELP),
    hours: Optional[float] = Where.hours,
    quiet: bool = typer.Option(False, "--quiet", "-q", help="No progress view."),
):
    """Run every run of a sweep on Dask: finished runs are skipped, partial ones resumed."""
    from .study import sweep as sw

    _run_options(checkpoint_every, None)
    _check_hours(hours)
    if workers is not None and workers < 1:
        _fail(f"--workers must be >= 1 (got {workers})")
    try:
        spec = sw.Sweep.from_file(sweep_file)
        rows = sw.plan(spec, out)
    except ConfigError as e:
        _fail(str(e))
    if dry_run:
        _print_plan(rows, out, workers if not cluster else jobs * cores_per_job, scheduler)
        return
    if cluster and scheduler:
        _fail("give --cluster or --scheduler, not both")
    progress = None
    bar = None
    if not quiet:
        bar = Progress(TextColumn("[bold]sweep"), BarColumn(), TextColumn("{task.completed}/{task.total} runs"),
                       TextColumn("{task.fields[info]}"), TimeElapsedColumn(), console=err_console)

        def progress(info):
            text = (f"running {info['running']}  failed {info['failed']}  stopped {info['stopped']}  "
                    + (f"paused {info['paused']}  " if info["paused"] else "") + f"pending {info['pending']}  "
                    f"{info['core_hours']:.3g} core-h  eta {sw.format_duration(info['eta_seconds'])}")
            if not bar.tasks:
                bar.add_task("sweep", total=info["total"], info=text)
            bar.update(bar.tasks[0].id, completed=info["done"] + info["failed"] + info["stopped"], total=info["total"],
                       info=text)
    kw = dict(workers=workers, scheduler=scheduler, cluster=cluster, jobs=jobs, cores_per_job=cores_per_job,
              walltime=walltime, queue=queue, tls=tls, checkpoint_every=checkpoint_every, hours=hours,
              progress=progress)
    if bar is not None:
        with bar:
            res = _run_sweep(spec, out, **kw)
    else:
        res = _run_sweep(spec, out, **kw)
    err_console.print(f"{len(res.finished)} runs finished, {len(res.skipped)} already done, "
                      f"{len(res.stopped)} stopped by the physics, {len(res.failed) + len(res.invalid)} failed; "
                      f"{sw.format_duration(res.core_seconds)} of core time "
                    f"({res.core_seconds / 3600:.3g} core-hours) in all, "
                      f"{sw.format_duration(res.wall_seconds)} of wall time; index in {out / sw.INDEX_FILE}",
                      highlight=False)
    _print_outcomes(res)
    if res.paused:
        _print_budget(res, len(spec.runs), hours, out)
    if not res.ok:
        raise typer.Exit(1)


def _check_hours(hours: Optional[float]) -> None:
    import math

    if hours is not None and not (math.isfinite(hours) and hours > 0):
        _fail(f"--hours must be a finite number of hours > 0 (got {hours:g})")


def _print_budget(res, n_runs: int, hours: float, out: Path, report: bool = False) -> None:
    """The one line of a sweep that its wall-clock budget ended with runs left."""
    from .study import sweep as sw

    # Paused: a checkpoint to continue from; not started: nothing written yet.
    fresh = sum(sw.run_state(sw.run_dir(out, n)) == "new" for n in res.paused)
    done = len(res.finished) + len(res.skipped) + len(res.stopped)
    line = (f"budget of {hours:g} h reached: {done} of {n_runs} runs done ({len(res.paused) - fresh} paused, "
            f"{fresh} not started); run the same command again to continue")
    if report:
        line += f"; the report is written when every run is done (from the finished runs now: vertexflow report {out})"
    err_console.print(line, highlight=False)


def _security(tls: Optional[str]):
    """``distributed.Security`` of ``--tls CA,CERT,KEY``, or None (a temporary one)."""
    if tls is None:
        return None
    parts = [Path(p).expanduser() for p in tls.split(",")]
    if len(parts) != 3:
        _fail(f"--tls must be three PEM files, CA,CERT,KEY (got {tls!r})")
    missing = [str(p) for p in parts if not p.is_file()]
    if missing:
        _fail(f"--tls: no such file: {', '.join(missing)}")
    from distributed import Security

    ca, cert, key = (str(p) for p in parts)
    return Security(tls_ca_file=ca, tls_client_cert=cert, tls_client_key=key, tls_scheduler_cert=cert,
                    tls_scheduler_key=key, tls_worker_cert=cert, tls_worker_key=key, require_encryption=True)


def _run_sweep(spec, out: Path, *, workers, scheduler, cluster, jobs, cores_per_job, walltime, queue,
               hours, progress, checkpoint_every: float = 120.0, tls: Optional[str] = None):
    """``sweep.run_sweep`` for the commands: on a batch system (``--cluster``) it starts the
    jobs, replaces those the batch system ends and cancels them all at the end; Ctrl-C or
    SIGTERM pauses the running runs and exits 130 or 143 with one line."""
    import shlex

    from .study import sweep as sw

    client = job_cluster = None
    try:
        if cluster:
            from distributed import Client

            extra = {"queue": queue} if queue else {}
            job_cluster = sw.jobqueue_cluster(cluster, jobs=jobs, cores_per_job=cores_per_job, walltime=walltime,
                                              security=_security(tls), **extra)
            client = Client(job_cluster, security=getattr(job_cluster, "security", None))
            err_console.print(f"{jobs} {cluster} jobs of {cores_per_job} workers asked for; runs start as they begin",
                              highlight=False)
        return sw.run_sweep(spec, out, client=client, workers=workers, scheduler=scheduler,
                            checkpoint_every=checkpoint_every, progress=progress, hours=hours,
                            cluster=job_cluster, jobs=jobs)
    except ConfigError as e:
        _fail(str(e))
    except sw.SweepInterrupted as e:
        r = e.result
        done = len(r.finished) + len(r.skipped) + len(r.stopped)
        command = " ".join(shlex.quote(a) for a in ["vertexflow", *sys.argv[1:]])
        err_console.print(f"{e}: {done} of {len(spec.runs)} runs done, {len(r.paused)} paused at their checkpoints"
                          + (", the batch jobs cancelled" if job_cluster is not None else "")
                          + f"; continue with: {command}", highlight=False)
        raise typer.Exit(128 + e.signum)
    except KeyboardInterrupt:  # a second signal: at once, the last checkpoints stay
        err_console.print("stopped at once by a second interrupt; the runs resume from their last checkpoints when "
                          "the same command is run again", highlight=False)
        raise typer.Exit(130)
    finally:
        if client is not None:
            client.close()
        if job_cluster is not None:
            job_cluster.close()  # cancels every job it asked for


@app.command()
def reproduce(
    preset: str = typer.Option("quick", "--preset", help="quick (minutes on a laptop), paper, or paper+."),
    conventions: str = typer.Option("model", "--conventions", help="model (MODEL.md) or authors (their code)."),
    out: Path = typer.Option(..., "--out", "-o", help="Study directory."),
    workers: Optional[int] = Where.workers,
    scheduler: Optional[str] = Where.scheduler,
    cluster: Optional[str] = Where.cluster,
    jobs: int = Where.jobs,
    cores_per_job: int = Where.cores_per_job,
    walltime: str = Where.walltime,
    queue: Optional[str] = Where.queue,
    tls: Optional[str] = Where.tls,
    yes: bool = typer.Option(False, "--yes", "-y", help="Start without asking for confirmation of the cost."),
    dry_run: bool = typer.Option(False, "--dry-run", help="Print the preset's runs and their estimated cost; run "
                                 "nothing and write nothing."),
    hours: Optional[float] = Where.hours,
    quiet: bool = typer.Option(False, "--quiet", "-q", help="No progress view."),
):
    """Run a preset of the study (a sweep) and write its report: figures and the table of exponents.

    It asks before it starts (the answer defaults to no); --yes starts without asking."""
    import os

    from .study import reproduce as st
    from .study import sweep as sw

    _check_hours(hours)
    try:
        spec = st.preset_sweep(preset, conventions)
        if dry_run:
            rows = sw.plan(spec, out)
        n = jobs * cores_per_job if cluster else workers or (1 if scheduler else os.cpu_count() or 1)
        est = st.cost(spec, out, n)
    except ConfigError as e:
        _fail(str(e))
    if dry_run:
        _print_plan(rows, out, workers if not cluster else jobs * cores_per_job, scheduler)
        return
    err_console.print(f"preset {preset} under the {conventions} conventions: {len(spec.runs)} runs, {est['runs']} "
                      f"to do; about {est['core_hours']:.3g} core-hours, {sw.format_duration(est['wall_hours'] * 3600)} "
                      f"of wall time on {n} worker{'s' if n > 1 else ''}"
                      + (" at most (each run ends once it has been steady long enough)" if any(
                          r.config.steady_window or r.config.steady_avalanches for r in spec.runs) else "")
                      + " (calibrated here: "
                      f"{est['s_per_cell_step'] * 1e9:.0f} ns per cell and step)", highlight=False)
    if est["runs"] and not yes and not typer.confirm("start?", default=False, err=True):
        err_console.print("nothing started", highlight=False)
        raise typer.Exit(0)
    if cluster and scheduler:
        _fail("give --cluster or --scheduler, not both")
    if est["runs"]:
        res = _run_sweep(spec, out, workers=workers, scheduler=scheduler, cluster=cluster, jobs=jobs,
                         cores_per_job=cores_per_job, walltime=walltime, queue=queue, hours=hours, tls=tls,
                         progress=None if quiet else _sweep_progress_printer())
        _print_outcomes(res)
        if res.paused:  # the report is made of every run: not yet
            _print_budget(res, len(spec.runs), hours, out, report=True)
            return
    _report(out, quiet)


def _print_outcomes(res) -> None:
    """The runs that did not finish, each with its reason."""
    for name, why in res.stopped.items():
        err_console.print(f"[bold yellow]stopped:[/] {name}: {why}", highlight=False)
    if res.stopped:
        err_console.print(f"{len(res.stopped)} runs were stopped by the physics (kept up to the stop, not run again: "
                          "remove a run's directory to run it anew)", highlight=False)
    for name, why in {**res.invalid, **res.failed}.items():
        err_console.print(f"[bold red]failed:[/] {name}: {why}", highlight=False)


def _sweep_progress_printer():
    from .study import sweep as sw

    state = {"last": 0.0}

    def progress(info):
        import time as _t

        if _t.monotonic() - state["last"] < 30.0 and info["pending"] + info["running"] > 0:
            return
        state["last"] = _t.monotonic()
        err_console.print(f"runs {info['done']}/{info['total']} done, {info['running']} running, {info['failed']} "
                          f"failed, {info['stopped']} stopped"
                          + (f", {info['paused']} paused" if info["paused"] else "")
                          + f"; {info['core_hours']:.3g} core-h; eta {sw.format_duration(info['eta_seconds'])}",
                          highlight=False)

    return progress


def _report(out: Path, quiet: bool, to: Optional[Path] = None) -> None:
    from .study import reproduce as st
    from .study.digest import DigestError

    try:
        summary = st.build_report(out, to=to)
    except (ConfigError, DigestError) as e:
        _fail(str(e))
    dest = to if to is not None else out
    if not quiet:
        import json

        from .analysis._base import quote, unmeasured_reason

        for label, g in summary["groups"].items():
            if g.get("error"):
                err_console.print(f"{label} ({g['runs']} runs): not analysed: {g['error']}", highlight=False)
                continue
            try:  # why a quantity is not measured, as the report says it
                skipped = json.loads((dest / st.REPORT_DIR / st._slug(label) / "exponents.json").read_text())["skipped"]
            except (OSError, ValueError, KeyError):
                skipped = {}
            parts = []
            for k in ("tau", "z_over_df", "d_f", "theta", "beta", "nu"):
                v = g["exponents"].get(k)
                if v and unmeasured_reason(v[0], v[1]) is None:
                    parts.append(quote(k, v[0], v[1]))
                else:
                    parts.append(quote(k, None, None) + (f" ({skipped[k]})" if k in skipped else ""))
            err_console.print(f"{label} ({g['runs']} runs): " + "; ".join(parts), highlight=False)
    err_console.print(f"report in [bold]{dest / 'report.md'}[/] and {dest / 'report.html'}")


@app.command("compare")
def compare_cmd(
    study_a: Path = typer.Argument(..., help="A study directory with a report."),
    study_b: Path = typer.Argument(..., help="Another one (say the same preset under the other conventions)."),
    out: Optional[Path] = typer.Option(None, "--out", "-o", help="Write the comparison (Markdown) here [default: print it]."),
):
    """Set the reports of two studies side by side: every exponent, the difference in errors, and <F>."""
    from .study import reproduce as st

    for d in (study_a, study_b):
        if not d.is_dir():
            _fail(f"{d} does not exist or is not a study directory")
    try:
        text = st.compare_studies(study_a, study_b)
    except ConfigError as e:
        _fail(str(e))
    if out is None:
        typer.echo(text)
    else:
        out.write_text(text)
        err_console.print(f"comparison in [bold]{out}[/]")


@app.command("report")
def report_cmd(
    study_dir: Path = typer.Argument(..., help="Study directory written by 'vertexflow sweep' or 'reproduce', or a "
                                               "directory of its digests (such as studies/paper-authors)."),
    out: Optional[Path] = typer.Option(None, "--out", "-o", help="Write the report here [default: into the study directory]."),
    quiet: bool = typer.Option(False, "--quiet", "-q", help="Print only where the report is written."),
):
    """Write a study's report (report.md, report.html, figures, exponents) from its runs' digests, without simulating."""
    if not study_dir.is_dir():
        _fail(f"{study_dir} does not exist or is not a study directory")
    _report(study_dir, quiet, to=out)


def _print_plan(rows, out: Path, workers, scheduler) -> None:
    import os

    from rich.table import Table

    from .study import sweep as sw

    table = Table(title=f"sweep into {out}")
    # A quasistatic run has a load step delta in place of v, and reaches a displacement D.
    # The run names whole (the other columns give way), so that each can be found again.
    widest = max((len(r["name"]) for r in rows), default=3)
    for col in ("run", "state", "N", "v (delta)", "dt", "v t (D)", "est. core-min"):
        table.add_column(col, justify="left" if col in ("run", "state") else "right",
                         min_width=widest if col == "run" else None, no_wrap=col == "run")
    s = sw.calibrate()
    for r in rows:
        c = r.get("config")
        table.add_row(r["name"], r["state"] if r["state"] != "invalid" else f"invalid: {r['reason']}",
                      *(("", "", "", "") if c is None else
                        (str(c.n_cells), f"delta {c.delta:g}" if c.quasistatic else f"{c.v:g}", f"{c.dt:g}",
                         f"{c.until:g}")),
                      f"{(r['cell_steps'] * s + sw.RUN_OVERHEAD_S) / 60:.2f}" if r["state"] != "invalid" else "")
    Console().print(table)
    n = workers or (None if scheduler else os.cpu_count() or 1)
    est = sw.estimate(rows, n or 1, s)
    where = f"{n} local workers" if n else f"the cluster at {scheduler} (wall time for 1 worker)"
    Console().print(f"{est['runs']} runs to do: {sw.format_duration(est['core_hours'] * 3600)} of core time "
                    f"({est['core_hours']:.3g} core-hours), about {sw.format_duration(est['wall_hours'] * 3600)} "
                    f"of wall time on {where} (calibrated here: "
                    f"{s * 1e9:.0f} ns per cell and step)", highlight=False)


def main() -> None:  # pragma: no cover
    try:
        app()
    except VertexflowError as e:
        err_console.print(f"[bold red]error:[/] {e}")
        sys.exit(1)


from vertexflow.viz.cli import show as _show, movie as _movie, export as _export  # noqa: E402

app.command("show")(_show)
app.command("movie")(_movie)
app.command("export")(_export)

from vertexflow.analysis.cli import analyze as _analyze  # noqa: E402

app.command("analyze")(_analyze)

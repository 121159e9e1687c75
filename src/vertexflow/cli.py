"""Command line: a thin shell over the Python API.

    vertexflow run --cells 200 --seed 1 --v 1e-3 --kappa 0.01 --until 2 --out runs/x
    vertexflow resume runs/x            (or: vertexflow run --resume runs/x)
    vertexflow demo
    vertexflow bench
"""

from __future__ import annotations

import dataclasses
import functools
import inspect
import re
import sys
import typing
from pathlib import Path
from typing import Any, Callable, Optional

import typer
from rich.console import Console
from rich.markup import escape
from rich.progress import BarColumn, Progress, TextColumn, TimeElapsedColumn, TimeRemainingColumn

from .errors import ConfigError, VertexflowError
from .runs.config import SAFE_CELLS, RunConfig, describe_field

# Help texts are plain text, not rich markup: a sweep file's [base] and [[runs]] and every
# "[default: X]" stay as written, and flags show no type.
app = typer.Typer(add_completion=False, no_args_is_help=True, rich_markup_mode=None,
                  help="Vertex-model simulations of epithelial tissues driven by random cell traction.")
err_console = Console(stderr=True, soft_wrap=True)

# --- options declared once ---------------------------------------------------------------------
#
# The run configuration's fields are options of ``run`` whose type, help, allowed range and
# default are read from the field's declaration in ``RunConfig`` (``describe_field``): nothing of
# them is written here but the flag's name and the order of the help. Options that several
# commands take (``Where``) are declared once as an ``OptionGroup``.

#: The ``RunConfig`` fields that ``run`` takes as options, in the order of its help; the option of
#: a field is ``--`` and its name in lower case with "-" for "_", unless ``FLAG_NAMES`` names it.
RUN_FIELDS = ("geometry", "n_cells", "Lambda", "kappa", "v", "dt", "dt_mode", "dt_cap", "implicit_tol", "l_T1", "t1_ratio", "seed",
              "until", "steady_window", "steady_avalanches", "relax", "record_every", "snapshot_every",
              "conventions", "polarity_transport", "initial_points", "lloyd_steps", "initial_file", "initial_format",
              "driver", "delta", "rest_tol", "rest_max_time", "shear_rate", "kappa_gamma", "mu_gamma",
              "shear_drive", "delta_gamma")
FLAG_NAMES = {"n_cells": "--cells", "initial_points": "--points", "initial_file": "--initial"}
#: The fields that are no option, and why (a config file may still set them).
NOT_OPTIONS = {"initial_sha256": "filled in from the file of --initial",
               "allow_large_dt": "for studies of what a too large step does, not for results"}
#: Option types other than the field's: a file is a path.
_OPTION_TYPES = {"initial_file": Path}


def flag(name: str) -> str:
    """The option of the ``RunConfig`` field ``name``: ``--cells`` for ``n_cells``, ``--l-t1`` for ``l_T1``."""
    return FLAG_NAMES.get(name, "--" + name.lower().replace("_", "-"))


#: RunConfig field -> the option of ``run`` that sets it.
FLAGS = {name: flag(name) for name in RUN_FIELDS}


def _names_to_flags(text: str, flags: dict[str, str]) -> str:
    """``text`` with each ````field```` written as its option in ``flags``, else as its name."""
    return re.sub(r"``(\w+)``", lambda m: flags.get(m.group(1), m.group(1)), text)


def config_help(name: str, flags: dict[str, str] = FLAGS) -> str:
    """The help of the option of the ``RunConfig`` field ``name``, ``"DESCRIPTION; RANGE [default:
    DEFAULT]."`` (``describe_field``), the fields it names written as their options in ``flags``."""
    d = describe_field(name)
    text = _names_to_flags(d.description, flags) + (f"; {d.bounds}" if d.bounds else "")
    if d.default is not None:
        text += f" [default: {_names_to_flags(d.default, flags)}]"
    return text + "."


def config_option(name: str, *, flags: dict[str, str] = FLAGS, model_default: bool = False):
    """A ``typer.Option`` for the ``RunConfig`` field ``name`` (``config_help``; a ``Literal``
    field shows its choices as ``<a|b>``). Its value is None when not given, so that a config
    file's value stands, unless ``model_default``: then it is the field's default."""
    d = describe_field(name)
    default = RunConfig.model_fields[name].default if model_default else None
    return typer.Option(default, flag(name), help=config_help(name, flags), show_default=False,
                        metavar=f"<{'|'.join(d.choices)}>" if d.choices else None)


@dataclasses.dataclass(frozen=True)
class OptionGroup:
    """Options declared once for several commands. ``params`` are signature parameters whose
    defaults are ``typer.Option``s; a command parameter whose default is the group stands for
    them all (``_expand_groups``) and receives ``build(**values)``, values by parameter name."""

    params: tuple[inspect.Parameter, ...]
    build: Callable[..., Any]


def _option_param(name: str, annotation, option) -> inspect.Parameter:
    return inspect.Parameter(name, inspect.Parameter.POSITIONAL_OR_KEYWORD, default=option, annotation=annotation)


def _option(default, *decls: str, help: str):
    """A field of an options dataclass: its default, and its flags and help in the metadata."""
    return dataclasses.field(default=default, metadata={"decls": decls, "help": help})


def _option_group(cls) -> OptionGroup:
    """The ``OptionGroup`` of the dataclass ``cls`` (fields made with ``_option``), in field order;
    a command given it receives a ``cls``."""
    hints = typing.get_type_hints(cls)
    return OptionGroup(tuple(_option_param(f.name, hints[f.name], typer.Option(f.default, *f.metadata["decls"],
                                                                             help=f.metadata["help"]))
                             for f in dataclasses.fields(cls)), cls)


#: The options of ``run`` for the configuration's fields; the command receives them as a dict,
#: field -> value (None: not given).
RUN_OPTIONS = OptionGroup(tuple(_option_param(name, Optional[_OPTION_TYPES.get(name, describe_field(name).kind)],
                                              config_option(name)) for name in RUN_FIELDS), dict)


def _expand_groups(func):
    """``func`` with every parameter whose default is an ``OptionGroup`` replaced, in the
    signature typer reads, by the group's options; called, it gathers their values back."""
    hints = typing.get_type_hints(func)
    params, groups = [], {}
    for p in inspect.signature(func).parameters.values():
        if isinstance(p.default, OptionGroup):
            groups[p.name] = p.default
            params.extend(p.default.params)
        else:
            params.append(p.replace(annotation=hints.get(p.name, p.annotation)))

    @functools.wraps(func)
    def command(**values):
        for name, group in groups.items():
            values[name] = group.build(**{q.name: values.pop(q.name) for q in group.params})
        return func(**values)

    command.__signature__ = inspect.Signature(params)
    command.__annotations__ = {p.name: p.annotation for p in params}
    return command


def _command(*args, **kwargs):
    """``app.command``, for a function whose parameters may stand for ``OptionGroup``s."""
    return lambda func: app.command(*args, **kwargs)(_expand_groups(func))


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
    # the message holds the user's own text (a sweep file's "[product]", a path): shown verbatim
    err_console.print(f"[bold red]error:[/] {escape(message)}", highlight=False)
    raise typer.Exit(code)


def _progress_bar(quiet: bool):
    if quiet:
        return None, None
    progress = Progress(
        TextColumn("[bold]{task.fields[phase]:<5}"), BarColumn(), TextColumn("{task.percentage:>5.1f}%"),
        TimeElapsedColumn(), TextColumn("eta"), TimeRemainingColumn(),
        TextColumn("{task.fields[xlabel]} = {task.fields[vt]:.4g}  {task.fields[ylabel]} = {task.fields[F]:.5g}  "
                   "T1s = {task.fields[n_t1]}"),
        console=err_console, transient=False)
    tasks = {}

    def update(phase, done, total, info):
        if phase not in tasks:
            tasks[phase] = progress.add_task(phase, total=total, phase=phase, vt=0.0, F=0.0, n_t1=0, xlabel="v t",
                                              ylabel="F")
        progress.update(tasks[phase], completed=done, total=total, **info)

    return progress, update


def _build_config(config_file: Optional[Path], overrides: dict):
    """The ``RunConfig`` of a config file (if any) with the given fields (field -> value, None:
    not given) over it."""
    from .runs.config import load_config_file, make_config

    values = load_config_file(config_file) if config_file else {}
    values.update({k: v for k, v in overrides.items() if v is not None})
    return make_config(**values)


def _check_out(out: Path, option: str = "--out") -> None:
    """One line and exit 2, before any work, when the folder ``out`` cannot be made: a file on the
    way, or a folder there that cannot be written."""
    import os

    p = Path(out).absolute()
    for parent in (p, *p.parents):
        if parent.exists():
            if not parent.is_dir():
                _fail(f"{option} {out}: {parent} is a file, not a folder")
            if parent != p and not os.access(parent, os.W_OK | os.X_OK):
                _fail(f"{option} {out}: cannot create it in {parent} (no permission to write there)")
            return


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


def _warn_small(cfg, name: str) -> None:
    """One line on stderr when the tissue is smaller than a run can be trusted at (``SAFE_CELLS``);
    not a refusal."""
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


@_command()
def run(
    out: Optional[Path] = typer.Option(None, "--out", "-o", help="Run directory to create."),
    config: Optional[Path] = typer.Option(None, "--config", help="TOML file of parameters; flags override it."),
    fields: dict = RUN_OPTIONS,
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

    if resume is not None:
        given = [FLAGS[k] for k, v_ in fields.items() if v_ is not None]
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
    _check_out(out)
    try:
        cfg = _build_config(config, fields)
    except ConfigError as e:
        _fail(str(e))
    _run_options(checkpoint_every, check_every, threads)
    _warn_small(cfg, FLAGS["n_cells"] if fields["n_cells"] is not None else "n_cells")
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
    from .viz import demo_figure
    from .viz.cli import _use_agg

    _use_agg()
    png = out / "loading.png"
    demo_figure(open_run(out), png)
    err_console.print(f"loading curve in [bold]{png}[/]")


@app.command()
def bench(
    # study.benchmark.DEFAULT_SIZES, written out: importing it here would load the engine for --help
    # (tests/test_cli_options.py holds the two the same)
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
    from .study.benchmark import bench_protocol, check_inputs

    try:
        given = check_inputs(sizes=sizes, threads=threads, steps=steps, repeats=repeats, protocol=protocol,
                             protocol_cells=protocol_cells, protocol_until=protocol_until, renumber=renumber)
    except ConfigError as e:
        _fail(str(e))
    ns, ks, rn = given["sizes"], given["threads"], given["renumber"]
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


@dataclasses.dataclass(frozen=True)
class Where:
    """Where the runs of ``sweep`` and ``reproduce`` go (local workers, a running scheduler, or
    batch jobs) and their wall-clock budget: the options of both commands, declared once."""

    workers: Optional[int] = _option(None, "--workers", help="Local worker processes, one thread each "
                                     "[default: one per core].")
    scheduler: Optional[str] = _option(None, "--scheduler", help="Address of a running Dask scheduler (a cluster).")
    cluster: Optional[str] = _option(None, "--cluster", help="Batch system to start workers on: slurm, pbs, sge, "
                                     "lsf (dask-jobqueue).")
    jobs: int = _option(1, "--jobs", help="With --cluster: number of batch jobs.")
    cores_per_job: int = _option(1, "--cores-per-job", help="With --cluster: single-threaded workers per job.")
    walltime: str = _option("12:00:00", "--walltime", help="With --cluster: wall time of each job.")
    queue: Optional[str] = _option(None, "--queue", help="With --cluster: queue or partition.")
    tls: Optional[str] = _option(None, "--tls", help=TLS_HELP)
    hours: Optional[float] = _option(None, "--hours", help=HOURS_HELP)

    def planned_workers(self) -> Optional[int]:
        """The workers a cost estimate spreads the runs over (``sweep.planned_workers``)."""
        from .study.sweep import planned_workers

        return planned_workers(self.workers, self.scheduler, self.cluster, self.jobs, self.cores_per_job)


#: The options of ``Where``, for a command parameter ``where: Where = WHERE``.
WHERE = _option_group(Where)


@_command()
def sweep(
    sweep_file: Path = typer.Argument(..., help="Sweep file (TOML): [base], [product], [zip], [[runs]]."),
    out: Path = typer.Option(..., "--out", "-o", help="Study directory (study.toml and runs/)."),
    where: Where = WHERE,
    dry_run: bool = typer.Option(False, "--dry-run", help="Print the runs and their estimated cost; run nothing."),
    checkpoint_every: float = typer.Option(120.0, "--checkpoint-every", help=CHECKPOINT_HELP),
    quiet: bool = typer.Option(False, "--quiet", "-q", help="No progress view."),
):
    """Run every run of a sweep on Dask: finished runs are skipped, partial ones resumed."""
    from .study import sweep as sw

    _run_options(checkpoint_every, None)
    _check_hours(where.hours)
    if where.workers is not None and where.workers < 1:
        _fail(f"--workers must be >= 1 (got {where.workers})")
    try:
        spec = sw.Sweep.from_file(sweep_file)
        rows = sw.plan(spec, out)
    except ConfigError as e:
        _fail(str(e))
    if dry_run:
        _print_plan(rows, out, where)
        return
    if where.cluster and where.scheduler:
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
    if bar is not None:
        with bar:
            res = _run_sweep(spec, out, where, progress=progress, checkpoint_every=checkpoint_every)
    else:
        res = _run_sweep(spec, out, where, progress=progress, checkpoint_every=checkpoint_every)
    err_console.print(f"{len(res.finished)} runs finished, {len(res.skipped)} already done, "
                      f"{len(res.stopped)} stopped by the physics, {len(res.failed) + len(res.invalid)} failed; "
                      f"{sw.format_duration(res.core_seconds)} of core time "
                      f"({res.core_hours:.3g} core-hours) in all, "
                      f"{sw.format_duration(res.wall_seconds)} of wall time; index in {out / sw.INDEX_FILE}",
                      highlight=False)
    _print_outcomes(res)
    if res.paused:
        _print_budget(res, len(spec.runs), where.hours, out)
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
    line = (f"budget of {hours:g} h reached: {res.done} of {n_runs} runs done ({len(res.paused) - fresh} paused, "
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


def _run_sweep(spec, out: Path, where: Where, *, progress, checkpoint_every: float = 120.0):
    """``sweep.run_sweep`` for the commands, its runs sent ``where`` says: on a batch system
    (``--cluster``) it starts the jobs, replaces those the batch system ends and cancels them all
    at the end; Ctrl-C or SIGTERM pauses the running runs and exits 130 or 143 with one line."""
    import shlex

    from .study import sweep as sw

    client = job_cluster = None
    w = where
    try:
        if w.cluster:
            from distributed import Client

            extra = {"queue": w.queue} if w.queue else {}
            job_cluster = sw.jobqueue_cluster(w.cluster, jobs=w.jobs, cores_per_job=w.cores_per_job,
                                              walltime=w.walltime, security=_security(w.tls), **extra)
            client = Client(job_cluster, security=getattr(job_cluster, "security", None))
            err_console.print(f"{w.jobs} {w.cluster} jobs of {w.cores_per_job} workers asked for; runs start as they "
                              "begin", highlight=False)
        return sw.run_sweep(spec, out, client=client, workers=w.workers, scheduler=w.scheduler,
                            checkpoint_every=checkpoint_every, progress=progress, hours=w.hours,
                            cluster=job_cluster, jobs=w.jobs)
    except ConfigError as e:
        _fail(str(e))
    except sw.SweepInterrupted as e:
        r = e.result
        command = " ".join(shlex.quote(a) for a in ["vertexflow", *sys.argv[1:]])
        err_console.print(f"{e}: {r.done} of {len(spec.runs)} runs done, {len(r.paused)} paused at their checkpoints"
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


@_command()
def reproduce(
    preset: str = typer.Option("quick", "--preset", help="quick (minutes on a laptop), paper, or paper+."),
    conventions: str = config_option("conventions", flags={}, model_default=True),
    geometry: str = config_option("geometry", flags={}, model_default=True),
    out: Path = typer.Option(..., "--out", "-o", help="Study directory."),
    where: Where = WHERE,
    yes: bool = typer.Option(False, "--yes", "-y", help="Start without asking for confirmation of the cost."),
    dry_run: bool = typer.Option(False, "--dry-run", help="Print the preset's runs and their estimated cost; run "
                                 "nothing and write nothing."),
    quiet: bool = typer.Option(False, "--quiet", "-q", help="No progress view."),
):
    """Run a preset of the study (a sweep) and write its report: figures and the table of exponents.

    It asks before it starts (the answer defaults to no); --yes starts without asking."""
    from .study import reproduce as st
    from .study import sweep as sw

    _check_hours(where.hours)
    try:
        spec = st.preset_sweep(preset, conventions, geometry)
        if dry_run:
            rows = sw.plan(spec, out)
        n = where.planned_workers() or 1
        est = st.cost(spec, out, n)
    except ConfigError as e:
        _fail(str(e))
    if dry_run:
        _print_plan(rows, out, where)
        return
    err_console.print(f"preset {preset} under the {conventions} conventions"
                      + (f" on the {geometry} box" if geometry != "sphere" else "")
                      + f": {len(spec.runs)} runs, {est['runs']} "
                      f"to do; about {est['core_hours']:.3g} core-hours, {sw.format_duration(est['wall_hours'] * 3600)} "
                      f"of wall time on {n} worker{'s' if n > 1 else ''}"
                      + (" at most (each run ends once it has been steady long enough)" if est["upper_bound"] else "")
                      + " (calibrated here: "
                      f"{est['s_per_cell_step'] * 1e9:.0f} ns per cell and step)", highlight=False)
    if est["runs"] and not yes and not typer.confirm("start?", default=False, err=True):
        err_console.print("nothing started", highlight=False)
        raise typer.Exit(0)
    if where.cluster and where.scheduler:
        _fail("give --cluster or --scheduler, not both")
    if est["runs"]:
        res = _run_sweep(spec, out, where, progress=None if quiet else _sweep_progress_printer())
        _print_outcomes(res)
        if res.paused:  # the report is made of every run: not yet
            _print_budget(res, len(spec.runs), where.hours, out, report=True)
            return
    _report(out, quiet)


def _print_outcomes(res) -> None:
    """The runs that did not finish, each with its reason."""
    for name, why in res.stopped.items():
        err_console.print(f"[bold yellow]stopped:[/] {escape(f'{name}: {why}')}", highlight=False)
    if res.stopped:
        err_console.print(f"{len(res.stopped)} runs were stopped by the physics (kept up to the stop, not run again: "
                          "remove a run's directory and its digest to run it anew)", highlight=False)
    for name, why in {**res.invalid, **res.failed}.items():
        err_console.print(f"[bold red]failed:[/] {escape(f'{name}: {why}')}", highlight=False)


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
                err_console.print(escape(f"{label} ({g['runs']} runs): not analysed: {g['error']}"), highlight=False)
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
    studies: list[Path] = typer.Argument(..., help=(
        "Two or more study directories with reports (the same preset under the other conventions, on the flat "
        "box, in uniform shear, ...); the first is the one the others are measured against.")),
    out: Optional[Path] = typer.Option(None, "--out", "-o", help="Write the comparison (Markdown) here [default: print it]."),
    figure: Optional[Path] = typer.Option(None, "--figure", help=(
        "Also write one figure of them side by side here (.png, with a .pdf beside it): P(S) and the flow curves.")),
):
    """Set the reports of studies side by side: one table of every exponent, the differences in errors, and <F>."""
    from .study import reproduce as st

    if len(studies) < 2:
        _fail(f"studies: compare needs two or more study directories (got {len(studies)})")
    for d in studies:
        if not d.is_dir():
            _fail(f"{d} does not exist or is not a study directory")
    try:
        text = st.compare_studies(*studies)
        if figure is not None:
            st.compare_figure(studies, figure)
    except ConfigError as e:
        _fail(str(e))
    if out is None:
        typer.echo(text)
    else:
        out.write_text(text)
        err_console.print(f"comparison in [bold]{out}[/]")
    if figure is not None:
        err_console.print(f"figure in [bold]{figure}[/]")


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


def _print_plan(rows, out: Path, where: Where) -> None:
    """The table of a sweep's planned runs and the line of their cost, on the workers of ``where``."""
    from rich.table import Table

    from .study import sweep as sw

    table = Table(title=f"sweep into {out}")
    # A quasistatic run has a load step delta in place of v, and reaches a displacement D (a
    # shear run: its shear rate or strain step, and a strain).
    # The run names whole (the other columns give way), so that each can be found again.
    widest = max((len(r["name"]) for r in rows), default=3)
    for col in ("run", "state", "N", "v (delta)", "dt", "v t (D)", "est. core-min"):
        table.add_column(col, justify="left" if col in ("run", "state") else "right",
                         min_width=widest if col == "run" else None, no_wrap=col == "run")
    s = sw.calibrate()
    for r in rows:
        c = r.get("config")
        state = (f"invalid: {r['reason']}" if r["state"] == "invalid"
                 else f"{r['state']} (digest)" if "digest" in r else r["state"])
        table.add_row(escape(r["name"]), escape(state),
                      *(("", "", "", "") if c is None else
                        (str(c.n_cells), f"delta {c.load_step:g}" if c.quasistatic else f"{c.drive_rate:g}", f"{c.dt:g}",
                         f"{c.until:g}")),
                      f"{sw.run_core_seconds(r, s) / 60:.2f}" if r["state"] != "invalid" else "")
    Console().print(table)
    n = where.planned_workers()
    est = sw.estimate(rows, n or 1, s)
    on = f"{n} local workers" if n else f"the cluster at {where.scheduler} (wall time for 1 worker)"
    Console().print(f"{est['runs']} runs to do: {sw.format_duration(est['core_hours'] * 3600)} of core time "
                    f"({est['core_hours']:.3g} core-hours), about {sw.format_duration(est['wall_hours'] * 3600)} "
                    f"of wall time on {on} (calibrated here: "
                    f"{s * 1e9:.0f} ns per cell and step)", highlight=False)


def main() -> None:  # pragma: no cover
    try:
        app()
    except VertexflowError as e:
        err_console.print(f"[bold red]error:[/] {escape(str(e))}")
        sys.exit(1)


from vertexflow.viz.cli import show as _show, movie as _movie, export as _export  # noqa: E402

app.command("show")(_show)
app.command("movie")(_movie)
app.command("export")(_export)

from vertexflow.analysis.cli import analyze as _analyze  # noqa: E402

app.command("analyze")(_analyze)

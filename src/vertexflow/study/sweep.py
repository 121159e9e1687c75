"""Sweeps: many independent runs of the reference protocol, executed on Dask.

A sweep file (TOML) names the runs as the product of lists of any run parameters, plus
lists varied together and explicit runs, over a common base::

    name = "tiny"

    [base]                 # every run: any RunConfig field
    kappa = 0.01
    until = 0.5

    [product]              # every combination of these lists
    n_cells = [40, 60]
    v = [0.02, 0.05]
    seed = [1, 2]

    [zip]                  # (optional) lists of one length, varied together; several
    dt = [0.01, 0.02]      # groups as [[zip]] tables, each a factor of the product
    relax = [2.0, 4.0]

    [[runs]]               # (optional) explicit runs, over the base
    n_cells = 100
    v = 0.01

    name_keys = ["n_cells", "v", "seed"]   # (optional, at the top) what run names are made of

``vertexflow sweep sweep.toml --out study/`` writes ``study/study.toml`` (the index: the sweep
as given and every run with its varied parameters) and one normal run directory per run,
``study/runs/<name>``, whose name says its parameters (``N40-v0.02-seed1``). Runs are
independent tasks on a ``dask.distributed`` cluster: a ``LocalCluster`` of single-threaded
worker processes (one per core by default, dashboard on localhost only) or an existing
scheduler (``--scheduler ADDRESS``, e.g. one started by dask-jobqueue on SLURM or PBS; see
docs/sweeps.md). The longest runs go first.

A sweep is idempotent and resumable: a finished run is skipped, a partial one resumes from its
last checkpoint, a run whose directory is gone but whose digest is in ``study/digests/`` (made
from the same configuration: a study's digests kept, its runs lost with a machine) counts as
done (a worker killed mid-run loses at most one checkpoint interval), a run whose
configuration is invalid is reported at once, and a run that fails is retried once (from its
checkpoint) and then reported with its reason; the rest of the sweep goes on. A run that the
physics stops (``UnstableError``: a cell folded, the tissue tore; or a ``TopologyError``) is
*stopped*, not failed: the engine is deterministic, so running it again from its checkpoint
would stop it at the same step. It is reported with its reason and cause, kept with its output
up to the stop, and not run again (remove its directory and its digest to run it anew). Nothing is ever
silently dropped or overwritten: ``study/sweep.log`` (JSON lines) keeps every attempt.

A sweep can be given a wall-clock budget (``hours``): at its deadline every running run
checkpoints between two calls and returns *paused*, runs not yet started return at once, and
the same sweep run again continues them (bit for bit, as from any checkpoint).
"""

from __future__ import annotations

import itertools
import json
import math
import os
import re
import signal
import time
import tomllib
import uuid
from dataclasses import dataclass, field
from functools import cached_property
from datetime import datetime, timezone
from pathlib import Path
from typing import Any, Callable

from .. import __version__
from ..runs.config import RunConfig, make_config
from ..errors import ConfigError, VertexflowError

INDEX_FILE = "study.toml"
LOG_FILE = "sweep.log"
#: A file whose appearance pauses every run of the sweep (an interrupted sweep; see ``run_sweep``).
PAUSE_FILE = "sweep.pause"
#: Seconds an interrupted sweep waits for its running runs to checkpoint before it cancels them.
INTERRUPT_WAIT = 90.0
RUNS_DIR = "runs"
#: Seconds of wall clock between checkpoints of a run inside a sweep.
CHECKPOINT_EVERY = 120.0

#: Short names of parameters in run names (the rest keep their own name).
SHORT = {"n_cells": "N", "shear_rate": "rate", "Lambda": "Lambda", "polarity_transport": "", "conventions": "",
         "initial_points": "", "geometry": "", "initial_file": "", "driver": "", "dt_mode": ""}

_SECTIONS = {"name", "description", "name_keys", "base", "product", "zip", "runs"}


class SweepError(ConfigError):
    """A sweep file or study directory that cannot be used; the message says why."""


class SweepInterrupted(VertexflowError):
    """A sweep stopped by SIGINT or SIGTERM after its running runs checkpointed: ``signum``
    and ``result`` (the ``SweepResult`` so far, the interrupted runs in ``paused``)."""

    def __init__(self, message: str, signum: int, result: "SweepResult"):
        super().__init__(message)
        self.signum = signum
        self.result = result


@dataclass(frozen=True)
class RunSpec:
    """One run of a sweep: its name, the parameters that vary in the sweep, its full values."""

    name: str
    varied: dict
    values: dict

    @cached_property
    def config(self) -> RunConfig:
        # Cached: validating a run from a tissue file reads and hashes the file.
        return make_config(**self.values)


@dataclass
class Sweep:
    """A sweep as read from its file: ``runs`` in the order of the file."""

    name: str
    spec: dict
    runs: list[RunSpec] = field(default_factory=list)

    @classmethod
    def from_file(cls, path: str | Path) -> "Sweep":
        path = Path(path)
        try:
            data = tomllib.loads(path.read_text())
        except FileNotFoundError:
            raise SweepError(f"sweep file {path} does not exist") from None
        except (tomllib.TOMLDecodeError, UnicodeDecodeError) as err:
            raise SweepError(f"sweep file {path} is not valid TOML: {err}") from None
        return cls.from_dict(data, source=str(path))

    @classmethod
    def from_dict(cls, data: dict, source: str = "sweep") -> "Sweep":
        unknown = set(data) - _SECTIONS
        if unknown:
            raise SweepError(f"{source}: unknown section(s) {', '.join(sorted(unknown))}; a sweep has "
                             f"{', '.join(sorted(_SECTIONS))}")
        base, product = data.get("base", {}), data.get("product", {})
        groups = data.get("zip", [])
        groups = [groups] if isinstance(groups, dict) else groups
        explicit = data.get("runs", [])
        if not isinstance(groups, list) or not isinstance(explicit, list):
            raise SweepError(f"{source}: [zip] must be a table or tables ([[zip]]), [[runs]] tables")
        for sec, table in [("base", base), ("product", product)] + [("zip", g) for g in groups]:
            if not isinstance(table, dict):
                raise SweepError(f"{source}: [{sec}] must be a table")
            bad = set(table) - set(RunConfig.model_fields)
            if bad:
                raise SweepError(f"{source}: [{sec}] has unknown parameter(s) {', '.join(sorted(bad))}; allowed: "
                                 f"{', '.join(RunConfig.model_fields)}")
        for sec, table in [("product", product)] + [("zip", g) for g in groups]:
            for k, v in table.items():
                if not isinstance(v, list) or not v:
                    raise SweepError(f"{source}: [{sec}] {k} must be a non-empty list of values (got {v!r})")
        # Each [zip] group is a list of rows (its lists varied together); the runs are the
        # product of the [product] lists and of the groups' rows.
        axes = [[{k: v} for v in vals] for k, vals in product.items()]
        for g in groups:
            lengths = {len(v) for v in g.values()}
            if len(lengths) > 1:
                raise SweepError(f"{source}: the lists of a [zip] group must have one length (got "
                                 f"{', '.join(f'{k}: {len(v)}' for k, v in g.items())})")
            n_zip = next(iter(lengths)) if lengths else 0
            axes.append([{k: v[i] for k, v in g.items()} for i in range(n_zip)])
        combos = []
        if axes:
            for parts in itertools.product(*axes):
                point = {}
                for part in parts:
                    point.update(part)
                combos.append(point)
        for i, r in enumerate(explicit):
            if not isinstance(r, dict):
                raise SweepError(f"{source}: [[runs]] entry {i + 1} must be a table")
            bad = set(r) - set(RunConfig.model_fields)
            if bad:
                raise SweepError(f"{source}: [[runs]] entry {i + 1} has unknown parameter(s) {', '.join(sorted(bad))}")
            combos.append(dict(r))
        if not combos:
            raise SweepError(f"{source}: no runs (give [product], [zip] or [[runs]])")
        # A run's name holds the parameters its own entry sets (the product and zip keys, or
        # an explicit run's keys), so that adding runs to a sweep never renames the others.
        name_keys = data.get("name_keys")
        if name_keys is not None and (not isinstance(name_keys, list) or set(name_keys) - set(RunConfig.model_fields)):
            raise SweepError(f"{source}: name_keys must be a list of run parameters (got {name_keys!r})")
        runs, seen = [], {}
        for c in combos:
            values = {**base, **c}
            name = run_name(c if name_keys is None else {k: values[k] for k in name_keys if k in values})
            if name in seen:
                raise SweepError(f"{source}: two runs have the same parameters ({name})")
            seen[name] = True
            runs.append(RunSpec(name, dict(c), values))
        return cls(str(data.get("name", Path(source).stem)), data, runs)


def _fmt(value: Any) -> str:
    if isinstance(value, float):
        return f"{value:g}"
    if isinstance(value, str) and ("/" in value or os.sep in value):
        return Path(value).stem
    return str(value)


def run_name(varied: dict) -> str:
    """A directory name that says the parameters: ``N40-v0.02-seed1`` (``-`` between them)."""
    parts = []
    for k, v in varied.items():
        key = SHORT.get(k, k)
        parts.append(f"{key}{'_' if key[-1:].isdigit() else ''}{_fmt(v)}")
    name = "-".join(parts) or "run"
    return "".join(ch if ch.isalnum() or ch in "-._+" else "_" for ch in name)


# --- cost -------------------------------------------------------------------------------------

#: Steps times ``dt`` that a quasistatic load step takes to come to rest, for the cost estimate.
#: Measured at N = 100 through yielding (docs/quasistatic.md): 217 at ``delta = 0.04`` and 243
#: at 0.02 (mean relaxation times of about 300 and 400 time units, at adaptive steps of about
#: 1.6 dt). 120 underestimated the cost of those runs twofold.
QS_RELAX_TIME = 250.0
#: A relaxation step costs this many driven steps: the rest check every ``CHECK_EVERY`` steps
#: (largest force, shortest bond, rigid-mode release) and the short calls. Measured 1.26 at
#: N = 100 and 1.22 at 200, side by side with a driven run.
QS_STEP_COST = 1.25


#: Driven steps that one strain step of quasistatic shear costs at N = 200 (its FIRE relaxation
#: and the stress): 9.5 ms per strain step at delta_gamma = 2e-3 through yielding to gamma = 4,
#: against 86 ns per cell and step of the time loop. The FIRE steps grow with the box's side:
#: 87 ms per strain step at N = 800 (1160 steps at 94 ns), so the cost goes as sqrt(N / 200).
AQS_STEP_COST = 550.0

#: Moves per base step of an adaptive run, for the cost estimate: measured at N = 100 to
#: v t = 30, 0.30 at v = 2e-4, 0.40 at 1e-3 and 0.64 at 1e-2 (docs/convergence.md, "Adaptive
#: steps"); the slow runs, which dominate a study's cost, set it.
ADAPTIVE_MOVES_PER_STEP = 0.35


def cell_steps(cfg: RunConfig) -> float:
    """Cells times steps of a run (relaxation and driving): what its cost is proportional to.

    A quasistatic run counts ``QS_RELAX_TIME`` per load step, a typical relaxation, at
    ``QS_STEP_COST`` per step (quasistatic shear ``AQS_STEP_COST`` steps per strain step); an
    adaptive run ``ADAPTIVE_MOVES_PER_STEP`` moves per base step."""
    if cfg.quasistatic and cfg.sheared:
        drive = cfg.load_steps(cfg.until) * AQS_STEP_COST * (cfg.n_cells / 200.0) ** 0.5 * cfg.dt
    elif cfg.quasistatic:
        drive = cfg.load_steps(cfg.until) * QS_RELAX_TIME * QS_STEP_COST
    else:
        drive = cfg.duration
    moves = ADAPTIVE_MOVES_PER_STEP if cfg.dt_mode == "adaptive" else 1.0
    return cfg.n_cells * (cfg.relax + drive) / cfg.dt * moves


_CALIBRATION: dict[str, float] = {}


def calibrate(n_cells: int = 200, steps: int = 3000) -> float:
    """CPU seconds per cell and step of the time loop on this machine, measured once per
    process on a short driven run (JIT warm-up excluded)."""
    if "s_per_cell_step" in _CALIBRATION:
        return _CALIBRATION["s_per_cell_step"]
    from ..engine.mesh import sphere_tissue
    from ..engine.simulation import Simulation

    t = sphere_tissue(n_cells, seed=0)
    sim = Simulation(t, kappa=0.01, v=1e-2, dt=0.01, l_T1=0.002, record_stride=100)
    sim.advance(50)
    t0 = time.process_time()
    sim.advance(steps)
    el = time.process_time() - t0
    _CALIBRATION["s_per_cell_step"] = el / (steps * n_cells)
    return _CALIBRATION["s_per_cell_step"]


# --- the study directory ----------------------------------------------------------------------

#: A run's name is the name of its folder (``runs/<name>``) and of its digest: letters, digits and
#: ``_ . = + , -``, starting with a letter or digit, at most 200 characters, no ``..``. Every name
#: ``run_name`` makes is one; a study file from elsewhere that names a path is refused.
RUN_NAME = re.compile(r"[^\W_][\w.=+,-]{0,199}")


def require_extra(extra: str, modules: tuple[str, ...], what: str) -> None:
    """``SweepError`` in one line, naming ``pip install 'vertexflow[EXTRA]'``, when one of ``modules``
    is missing: before any work, not as a traceback from deep inside the library that needs it."""
    import importlib.util

    missing = [m for m in modules if importlib.util.find_spec(m) is None]
    if missing:
        raise SweepError(f"{what} needs {', '.join(m.replace('_', '-') for m in missing)}, which "
                         f"{'is' if len(missing) == 1 else 'are'} not installed: pip install 'vertexflow[{extra}]'")


def check_run_name(name: Any, where: str = "") -> str:
    """``name`` if it is a run name (``RUN_NAME``), else ``SweepError`` saying why (a study file's run
    names are data, never paths: no separator, no ``..``, not absolute)."""
    if not isinstance(name, str) or not RUN_NAME.fullmatch(name) or ".." in name:
        shown = repr(name) if not isinstance(name, str) or len(name) <= 80 else repr(name[:80] + "...")
        raise SweepError(f"{where + ': ' if where else ''}run name {shown} is not allowed: a run's name is "
                         "the name of its folder, 1 to 200 letters, digits and _ . = + , - (starting with a "
                         "letter or digit, no '..'), never a path")
    return name


def run_dir(out: Path, name: str) -> Path:
    """The folder of run ``name`` in the study ``out`` (``SweepError`` for a name that is not one)."""
    return Path(out) / RUNS_DIR / check_run_name(name)


def run_state(path: Path) -> str:
    """``new`` (nothing there), ``finished``, ``partial`` (resumable: killed, interrupted, or
    paused at a sweep's wall-clock budget), ``stopped`` (stopped by
    the physics, ``UnstableError`` or ``TopologyError``: deterministic, so not run again) or
    ``failed`` (stopped by another error: it will be resumed from its last good checkpoint)."""
    from ..runs.io import CONFIG_FILE, read_status

    if not (path / CONFIG_FILE).is_file():
        return "new"
    st = read_status(path)
    if st.get("finished"):
        return "finished"
    if st.get("state") == "unstable":
        return "stopped"
    if st.get("state") == "failed":
        return "failed"
    return "partial"  # "paused", "interrupted", "running" (killed), ...: resume from the checkpoint


def write_index(sweep: Sweep, out: Path) -> None:
    """``study.toml``: the sweep as given and its runs; an existing index must agree."""
    from ..runs.io import write_toml

    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    index = out / INDEX_FILE
    runs = [{"name": r.name, "varied": r.varied} for r in sweep.runs]
    for r in sweep.runs:
        try:
            want = r.config.resolved().model_dump()
        except ConfigError:
            continue  # reported as invalid by the sweep
        have = _read_run_values(out, r.name)
        if have is not None and _effective(have) != _effective(want):
            raise SweepError(f"run {r.name} in {out} was made with another configuration than this sweep gives "
                             "it; use another --out or remove that run directory")
    if index.is_file():
        try:
            old = tomllib.loads(index.read_text())
        except (tomllib.TOMLDecodeError, UnicodeDecodeError) as err:
            raise SweepError(f"{index} is not valid TOML ({err}); move it away to start a new study there")
        old_runs = {r["name"]: r for r in old.get("runs", [])}
        merged = list(old.get("runs", [])) + [x for x in runs if x["name"] not in old_runs]
        created = old.get("study", {}).get("created")
    else:
        merged, created = runs, None
    write_toml(index, {"study": {"name": sweep.name, "vertexflow": __version__,
                                 "created": created or _now(), "updated": _now()},
                       "sweep": sweep.spec, "runs": merged})


def _effective(values: dict) -> dict:
    """The parameters that change what a run computes: a tissue file makes the point process
    of random tissues irrelevant."""
    if values.get("initial_file") is None:
        return values
    return {k: v for k, v in values.items() if k not in ("initial_points", "lloyd_steps")}


def _read_run_values(out: Path, name: str) -> dict | None:
    from ..runs.config import read_run_config
    from ..runs.io import CONFIG_FILE

    p = run_dir(out, name) / CONFIG_FILE
    if not p.is_file():
        return None
    try:
        return read_run_config(p).resolved().model_dump()
    except ConfigError:
        return {"unreadable": True}


def _now() -> str:
    return datetime.now(timezone.utc).isoformat(timespec="seconds")


def _log(out: Path, **entry) -> None:
    with open(Path(out) / LOG_FILE, "a") as f:
        f.write(json.dumps({"time": _now(), **entry}) + "\n")


# --- one task ---------------------------------------------------------------------------------

def run_task(values: dict, path: str, checkpoint_every: float = CHECKPOINT_EVERY,
             deadline: float | None = None, pause_file: str | None = None) -> dict:
    """Run (or resume) one run of a sweep in ``path``; never raises: returns what happened.

    ``deadline``: seconds since the epoch (``time.time()``, the same on every node) at which
    the run checkpoints and returns 'paused'; a task that starts after it returns 'paused' at
    once without touching ``path`` (the tasks still queued when a sweep's budget ends).
    ``pause_file``: the same once that file exists (an interrupted sweep). A worker that cannot
    see the study directory returns 'unreachable', naming the path and its node.

    Returns a dict: ``state`` ('finished', 'paused', 'stopped', 'failed'), ``reason`` and
    ``cause`` (when not finished), ``cpu_seconds`` (of this attempt), ``wall_seconds`` (of the
    whole run, from its status).
    """
    from ..errors import TopologyError, UnstableError
    from ..runs.io import read_status
    from ..runs.runner import resume_run, run_simulation

    path = Path(path)
    if not path.parent.parent.is_dir():
        import socket

        return {"state": "unreachable", "cpu_seconds": 0.0, "seconds": 0.0, "wall_seconds": 0.0, "pid": os.getpid(),
                "reason": f"the study directory {path.parent.parent} is not visible on node {socket.gethostname()}: "
                          "it must be on a file system that every node of the cluster sees"}
    paused = (deadline is not None and time.time() >= deadline and "the wall-clock budget had ended") or (
        pause_file is not None and os.path.exists(pause_file) and "the sweep was interrupted")
    if paused:
        return {"state": "paused", "reason": f"not started: {paused}", "cpu_seconds": 0.0,
                "seconds": 0.0, "wall_seconds": float(read_status(path).get("wall_seconds", 0.0)),
                "pid": os.getpid()}
    t0, c0 = time.perf_counter(), time.process_time()
    try:
        cfg = make_config(**values)
        state = run_state(path)
        if state == "new":
            run_simulation(cfg, path, checkpoint_every=checkpoint_every, deadline=deadline, pause_file=pause_file)
        elif state != "finished":
            resume_run(path, checkpoint_every=checkpoint_every, deadline=deadline, pause_file=pause_file)
        st = read_status(path)
        if not st.get("finished") and st.get("state") == "paused":  # the runner returned at the deadline
            result = {"state": "paused", "reason": st.get("reason")}
        else:
            result = {"state": "finished"}
    except (UnstableError, TopologyError) as err:
        result = {"state": "stopped", "reason": f"{type(err).__name__}: {err}", "cause": getattr(err, "cause", None)}
    except VertexflowError as err:
        result = {"state": "failed", "reason": f"{type(err).__name__}: {err}"}
    except Exception as err:  # a worker must report, not die: the sweep decides what is next
        result = {"state": "failed", "reason": f"{type(err).__name__}: {err}"}
    if result["state"] in ("finished", "stopped"):
        result["digest"] = _write_digest(path)
    st = read_status(path)
    result.update(cpu_seconds=time.process_time() - c0, seconds=time.perf_counter() - t0,
                  wall_seconds=float(st.get("wall_seconds", 0.0)), pid=os.getpid())
    return result


def _write_digest(path: Path) -> str:
    """Write the digest of the finished or stopped run ``path`` into its study's ``digests/``
    (``study.study_digests`` does what a sweep missed); the digest's path, or why not."""
    from .digest import DIGESTS_DIR, digest_of_run, status_sha256, write_digest

    out, name = path.parent.parent, path.name
    try:
        d = digest_of_run(path, name)
        if d is None:
            return "no digest: the run is not finished"
        d.header["status_sha256"] = status_sha256(path)
        return str(write_digest(d, out / DIGESTS_DIR, replace=True))
    except Exception as err:  # the run is done either way; the report makes the digest again
        return f"no digest: {type(err).__name__}: {err}"


# --- the sweep --------------------------------------------------------------------------------

@dataclass
class SweepResult:
    """What a sweep did: run names by outcome, and the reason of each failure."""

    finished: list[str] = field(default_factory=list)
    skipped: list[str] = field(default_factory=list)
    #: Runs the physics stopped (see the module docstring), with their reasons: an outcome of
    #: the study, not an error of the sweep.
    stopped: dict[str, str] = field(default_factory=dict)
    failed: dict[str, str] = field(default_factory=dict)
    #: Runs the wall-clock budget left (checkpointed mid-way, or not started): the same sweep
    #: run again continues them. Not an error: ``ok`` does not count them.
    paused: list[str] = field(default_factory=list)
    invalid: dict[str, str] = field(default_factory=dict)
    core_seconds: float = 0.0
    wall_seconds: float = 0.0

    @property
    def ok(self) -> bool:
        return not self.failed and not self.invalid

    @property
    def done(self) -> int:
        """Runs that need nothing more: finished now, finished before, or stopped by the physics."""
        return len(self.finished) + len(self.skipped) + len(self.stopped)

    @property
    def core_hours(self) -> float:
        return self.core_seconds / 3600.0


def kept_digest(out: Path, name: str, cfg: RunConfig):
    """The digest of the run ``name`` in ``out/digests`` if it stands for a run of ``cfg``
    (every field both record agrees), else None. A digest is what a study keeps of a run, so
    a run whose directory was lost with a machine but whose digest was kept is done: running
    it again would give the same digest (the engine is deterministic)."""
    from .digest import DIGESTS_DIR, SUFFIX, DigestError, read_digest

    path = Path(out) / DIGESTS_DIR / f"{name}{SUFFIX}"
    if not path.is_file():
        return None
    try:
        d = read_digest(path)
    except DigestError as err:
        _log(out, run=name, event="digest unusable", reason=str(err))
        return None
    want = cfg.resolved().model_dump()
    have = d.config
    differ = sorted(k for k in want.keys() & have.keys() if want[k] != have[k])
    if differ:
        _log(out, run=name, event="digest of another configuration", fields=differ)
        return None
    return d


def plan(sweep: Sweep, out: Path) -> list[dict]:
    """Each run's name, state, validity and estimated cost (cell-steps), in the sweep's order.
    A run with no directory but a kept digest (``kept_digest``) takes the digest's state,
    ``finished`` or ``stopped``, with ``row["digest"]`` set."""
    rows = []
    for r in sweep.runs:
        row = {"name": r.name, "varied": r.varied, "state": run_state(run_dir(out, r.name))}
        try:
            cfg = r.config
            row["cell_steps"] = cell_steps(cfg)
            row["config"] = cfg
        except ConfigError as err:
            row["state"], row["reason"], row["cell_steps"] = "invalid", str(err), 0.0
        else:
            if row["state"] == "new" and (d := kept_digest(out, r.name, cfg)) is not None:
                row["state"], row["digest"] = d.state, d
        rows.append(row)
    return rows


ProgressFn = Callable[[dict], None]


def run_sweep(sweep: Sweep, out: str | Path, *, client=None, workers: int | None = None,
              scheduler: str | None = None, checkpoint_every: float = CHECKPOINT_EVERY,
              progress: ProgressFn | None = None, hours: float | None = None,
              cluster=None, jobs: int | None = None) -> SweepResult:
    """Execute every run of ``sweep`` under ``out`` on Dask; return what happened.

    ``client``: a ``distributed.Client`` to use; else one of ``scheduler`` (an address); else a
    new ``LocalCluster`` of ``workers`` single-threaded processes (default: one per core),
    closed at the end. ``progress(info)`` is called after every event and about once a second
    with ``info``: counts (``done``, ``running``, ``failed``, ``stopped``, ``paused``, ``pending``,
    ``total``), ``core_hours`` so far and ``eta_seconds``. ``hours``: a wall-clock budget from
    now; at its end the runs still going checkpoint and stop, those not started are not started
    (both in ``SweepResult.paused``), and the same call again continues them.

    ``cluster`` (with ``jobs``): the batch-system cluster (``jobqueue_cluster``) behind
    ``client``; a job the batch system ends is replaced (``JobWatch``), up to ``jobs`` at a time,
    and the runs it held resume from their checkpoints on the new workers.

    SIGINT or SIGTERM (in the main thread): every running run checkpoints and pauses (through
    ``out/sweep.pause``, which the runs watch), runs not started are not started, and
    ``SweepInterrupted`` is raised once they have; a second signal stops at once.
    """
    if hours is not None and (isinstance(hours, bool) or not isinstance(hours, (int, float))
                              or not (math.isfinite(hours) and hours > 0)):
        raise SweepError(f"hours: must be a finite number of hours > 0 (got {hours!r})")
    # Epoch seconds, not the monotonic clock: the workers may be on other nodes.
    deadline = None if hours is None else time.time() + hours * 3600.0
    out = Path(out)
    write_index(sweep, out)
    rows = plan(sweep, out)
    res = SweepResult()
    todo = []
    for row in rows:
        if row["state"] == "invalid":
            res.invalid[row["name"]] = row["reason"]
            _log(out, run=row["name"], event="invalid", reason=row["reason"])
        elif row["state"] == "finished":
            res.skipped.append(row["name"])
        elif row["state"] == "stopped":
            res.stopped[row["name"]] = _status_of(out, row).get("reason", "stopped")
        else:
            todo.append(row)
    res.core_seconds = sum(float(_status_of(out, row).get("wall_seconds", 0.0)) for row in rows
                           if row["state"] in ("finished", "stopped"))
    pause = out / PAUSE_FILE
    pause.unlink(missing_ok=True)
    own = client is None
    local = None
    stop: dict = {"signum": None}
    watch = JobWatch(cluster, jobs or 1, out) if cluster is not None else None
    t_start = time.perf_counter()
    with _sweep_signals(stop, pause):
        if own:
            client, local = _client(workers, scheduler)
        try:
            _execute(client, out, todo, res, checkpoint_every, progress, t_start, deadline, pause, stop, watch)
        finally:
            if own:
                client.close()
                if local is not None:
                    local.close()
            pause.unlink(missing_ok=True)
    res.wall_seconds = time.perf_counter() - t_start
    if stop["signum"] is not None:
        name = signal.Signals(stop["signum"]).name
        raise SweepInterrupted(f"interrupted by {name}", stop["signum"], res)
    return res


def _sweep_signals(stop: dict, pause: Path):
    """SIGINT and SIGTERM pause the sweep's runs (the first) or stop at once (a second)."""
    from ..runs._interrupts import on_interrupt

    def first(signum):
        stop["signum"] = signum
        pause.touch()

    return on_interrupt(first)


class JobWatch:
    """Replaces the batch jobs of a sweep that the batch system ends.

    ``cluster``: a dask-jobqueue cluster (its ``worker_spec`` has one entry per job, named as
    the job's workers begin, ``workers`` the job objects with their ``job_id``), ``jobs`` the
    jobs to keep, ``out`` the study (a checkpoint or a finished run there is progress).
    ``check(scheduler_workers)`` (the scheduler's worker table) finds the jobs whose workers
    had joined and are all gone, drops them and asks for as many new ones. If ``max_losses``
    jobs in a row end with no progress in between, it raises ``SweepError`` with what the batch
    system says of the last (``describe(job_id)``; for SLURM its ``sacct``/``scontrol`` state).
    """

    def __init__(self, cluster, jobs: int, out: Path, *, max_losses: int = 3, describe=None, ended=None):
        self.cluster, self.jobs, self.out = cluster, int(jobs), Path(out)
        self.max_losses = int(max_losses)
        self.describe = describe or _describe_job
        # A job can start and end between two checks: the batch system says whether it ended.
        self.ended = ended or _job_ended
        self.seen: set = set()
        self.in_a_row = 0
        self.mark = None
        self.replaced: list[dict] = []

    def check(self, scheduler_workers: dict) -> list[dict]:
        """Replace the lost jobs; return them (``job``, ``job_id``, ``state``)."""
        names = [str(w.get("name", "")) for w in scheduler_workers.values()]
        lost = []
        for job in list(self.cluster.worker_spec):
            j = str(job)
            if any(n == j or n.startswith(j + "-") for n in names):
                self.seen.add(job)
            elif job in self.seen:
                lost.append(job)
            else:
                job_id = getattr(getattr(self.cluster, "workers", {}).get(job), "job_id", None)
                if job_id is not None and self.ended(job_id):
                    lost.append(job)
        events = []
        for job in lost:
            obj = getattr(self.cluster, "workers", {}).get(job)
            job_id = getattr(obj, "job_id", None)
            state = self.describe(job_id) if job_id is not None else "ended"
            self.seen.discard(job)
            # Out of the cluster's books altogether: a job it still holds it would try to retire
            # through the scheduler, which no longer knows its workers, before opening new ones.
            del self.cluster.worker_spec[job]
            getattr(self.cluster, "workers", {}).pop(job, None)
            mark = progress_mark(self.out)
            self.in_a_row = self.in_a_row + 1 if mark == self.mark else 1
            self.mark = mark
            ev = {"job": str(job), "job_id": job_id, "state": state}
            events.append(ev)
            self.replaced.append(ev)
            _log(self.out, event="job lost", **ev)
            if self.in_a_row >= self.max_losses:
                raise SweepError(f"{self.in_a_row} batch jobs in a row ended with no run advancing in between; the "
                                 f"last, job {job_id}, {state}. Check the job's wall time, memory and queue, then run "
                                 "the same command again to continue (the runs resume from their checkpoints)")
        if lost:
            self.cluster.scale(jobs=self.jobs)
        return events


def progress_mark(out: Path) -> tuple:
    """What changes when a run of the study advances: the runs' checkpoint and status files."""
    runs = Path(out) / RUNS_DIR
    stamps = [p.stat().st_mtime_ns for p in runs.glob("*/checkpoint.npz")] if runs.is_dir() else []
    done = sum(1 for p in runs.glob("*/status.toml") if "finished = true" in p.read_text()) if runs.is_dir() else 0
    return (max(stamps, default=0), len(stamps), done)


def _job_ended(job_id) -> bool:
    """Whether SLURM says the job has ended (False where there is no ``squeue`` to ask)."""
    import shutil
    import subprocess

    if shutil.which("squeue") is None:
        return False
    try:
        r = subprocess.run(["squeue", "-h", "-j", str(job_id), "-o", "%T"], capture_output=True, text=True,
                           timeout=10)
    except (OSError, subprocess.SubprocessError):
        return False
    if r.returncode != 0:
        return "invalid job id" in r.stderr.lower()
    state = r.stdout.strip()
    return state == "" or state.split()[0] in ("COMPLETED", "CANCELLED", "FAILED", "TIMEOUT", "NODE_FAIL",
                                               "PREEMPTED", "OUT_OF_MEMORY", "BOOT_FAIL", "DEADLINE")


def _describe_job(job_id) -> str:
    """What the batch system says of an ended job: SLURM's state and reason (``sacct``, then
    ``scontrol``), or 'ended'."""
    import shutil
    import subprocess

    for cmd in (["sacct", "-n", "-P", "-X", "-j", str(job_id), "-o", "State,Reason"],
                ["scontrol", "-o", "show", "job", str(job_id)]):
        if shutil.which(cmd[0]) is None:
            continue
        try:
            txt = subprocess.run(cmd, capture_output=True, text=True, timeout=10).stdout.strip()
        except (OSError, subprocess.SubprocessError):
            continue
        if not txt:
            continue
        if cmd[0] == "sacct":
            state, _, reason = txt.splitlines()[0].partition("|")
            return f"ended {state}" + (f" ({reason})" if reason and reason != "None" else "")
        fields = dict(f.split("=", 1) for f in txt.split() if "=" in f)
        if "JobState" in fields:
            reason = fields.get("Reason", "")
            return f"ended {fields['JobState']}" + (f" ({reason})" if reason and reason != "None" else "")
    return "ended"


def _status_of(out: Path, row: dict) -> dict:
    """The status of a planned run: its directory's, or that its kept digest recorded."""
    from ..runs.io import read_status

    if "digest" in row:
        return dict(row["digest"].header.get("status", {}))
    return read_status(run_dir(out, row["name"]))


def _client(workers: int | None, scheduler: str | None):
    from distributed import Client

    if scheduler:
        try:
            return Client(scheduler, timeout="20s"), None
        except (OSError, TimeoutError) as err:
            raise SweepError(f"no Dask scheduler answers at {scheduler} ({err})") from None
    n = workers or os.cpu_count() or 1
    if n < 1:
        raise SweepError(f"workers: must be >= 1 (got {workers})")
    cluster = local_cluster(n)
    return Client(cluster), cluster


#: Dask settings of the sweep's own workers. The statistical profiler samples every worker's
#: stack every 10 ms for the dashboard's profile page; with a run on every core it took those
#: samples from the runs (8 runs on 2 workers: 22.4 s with it, 19.1 s without).
WORKER_CONFIG = {"distributed.worker.profile.enabled": False}


def local_cluster(n_workers: int, dashboard: bool = True, **kwargs):
    """The sweep's ``LocalCluster``: ``n_workers`` single-threaded worker processes (one per core:
    the runs are compiled loops, threads would not help), on this machine only (dashboard on
    localhost, or none), with ``WORKER_CONFIG``."""
    import dask
    from distributed import LocalCluster

    # The scheduler serves HTTP even without its dashboard pages, on Dask's fixed port 8787 unless
    # told otherwise (and warns when another cluster holds it): always a free port here.
    if not dashboard:
        kwargs["scheduler_kwargs"] = {"dashboard": False, **kwargs.get("scheduler_kwargs", {})}
    with dask.config.set(WORKER_CONFIG):
        return LocalCluster(n_workers=n_workers, threads_per_worker=1, processes=True, host="127.0.0.1",
                            dashboard_address="127.0.0.1:0", silence_logs=kwargs.pop("silence_logs", 40), **kwargs)


def _execute(client, out, todo, res, checkpoint_every, progress, t_start, deadline=None, pause=None, stop=None,
             watch=None) -> None:
    from distributed import as_completed

    total_cost = sum(r["cell_steps"] for r in todo) or 1.0
    done_cost = 0.0
    attempts: dict[str, int] = {}
    new_stops: set[str] = set()
    futures = {}
    tag = uuid.uuid4().hex[:8]  # task keys unique to this call: never a cached result of another

    def submit(row):
        attempts[row["name"]] = attempts.get(row["name"], 0) + 1
        _log(out, run=row["name"], event="submitted", attempt=attempts[row["name"]])
        f = client.submit(run_task, row["config"].model_dump(), str(run_dir(out, row["name"])),
                          checkpoint_every, deadline, None if pause is None else str(pause),
                          key=f"vertexflow_run-{row['name']}-{attempts[row['name']]}-{tag}",
                          priority=int(row["cell_steps"] // 1000), pure=False)
        futures[f] = row
        return f

    # Longest first: Dask runs higher priorities first; submit in that order too.
    ac = as_completed([submit(r) for r in sorted(todo, key=lambda r: -r["cell_steps"])], with_results=False)
    last = 0.0

    def report():
        if progress is None:
            return
        elapsed = time.perf_counter() - t_start
        rate = done_cost / elapsed if elapsed > 0 and done_cost > 0 else None
        pending = len(todo) - len(res.finished) - len(res.failed) - len(new_stops) - len(res.paused)
        n_workers = max(1, len(client.scheduler_info().get("workers", {})))
        progress({"done": len(res.finished) + len(res.skipped), "running": min(pending, n_workers),
                  "failed": len(res.failed) + len(res.invalid), "stopped": len(res.stopped),
                  "paused": len(res.paused),
                  "pending": max(0, pending - n_workers),
                  "total": len(res.skipped) + len(todo) + len(res.invalid) + len(res.stopped) - len(new_stops),
                  "core_hours": res.core_seconds / 3600.0,
                  "eta_seconds": (total_cost - done_cost) / rate if rate else None})

    report()
    stop = stop if stop is not None else {"signum": None}
    stopped_at = None
    last_watch = time.perf_counter()
    unreachable = None
    while not ac.is_empty():
        if stop["signum"] is not None and stopped_at is None:
            stopped_at = time.perf_counter()
        if stopped_at is not None and time.perf_counter() - stopped_at > INTERRUPT_WAIT:
            # Runs that did not come back (no worker, a hung node): their last checkpoint stays.
            for f, row in list(futures.items()):
                f.cancel()
                res.paused.append(row["name"])
                futures.pop(f)
            break
        if watch is not None and stop["signum"] is None and time.perf_counter() - last_watch > 5.0:
            last_watch = time.perf_counter()
            watch.check(client.scheduler_info().get("workers", {}))
        batch = ac.next_batch(block=False) if _wait_ready(ac, 1.0) else []
        for f in batch:
            row = futures.pop(f)
            name = row["name"]
            try:
                r = f.result()
            except Exception as err:  # the task never returned: a worker died too often, ...
                r = {"state": "failed", "reason": f"{type(err).__name__}: {err}", "cpu_seconds": 0.0,
                     "wall_seconds": float(_status_of(out, row).get("wall_seconds", 0.0))}
            _log(out, run=name, event=r["state"], attempt=attempts[name], reason=r.get("reason"),
                 cpu_seconds=round(r.get("cpu_seconds", 0.0), 3))
            if r["state"] == "finished":
                res.finished.append(name)
                res.core_seconds += r.get("wall_seconds", 0.0)
                done_cost += row["cell_steps"]
            elif r["state"] == "stopped":  # deterministic: a retry would stop at the same step
                res.stopped[name] = r.get("reason", "stopped")
                new_stops.add(name)
                res.core_seconds += r.get("wall_seconds", 0.0)
                done_cost += row["cell_steps"]
            elif r["state"] == "paused":  # the budget ended: the next sweep continues it
                res.paused.append(name)
                res.core_seconds += r.get("wall_seconds", 0.0)
            elif r["state"] == "unreachable":  # the same on every task of that node: stop now
                unreachable = r["reason"]
                res.failed[name] = r["reason"]
            elif stop["signum"] is not None:  # interrupted: no retry, its checkpoint stays
                res.paused.append(name)
            elif attempts[name] < 2:
                ac.add(submit(row))  # once more, from the last good checkpoint
            else:
                res.failed[name] = r.get("reason", "unknown")
                res.core_seconds += r.get("wall_seconds", 0.0)
                done_cost += row["cell_steps"]
        if unreachable is not None:
            for f, row in list(futures.items()):
                f.cancel()
                futures.pop(f)
            raise SweepError(unreachable)
        if batch or time.perf_counter() - last > 1.0:
            report()
            last = time.perf_counter()
    report()


#: Batch systems that ``jobqueue_cluster`` knows (dask-jobqueue classes).
JOBQUEUE = {"slurm": "SLURMCluster", "pbs": "PBSCluster", "sge": "SGECluster", "lsf": "LSFCluster"}


def jobqueue_cluster(system: str, *, jobs: int, cores_per_job: int = 1, memory_per_core: str = "2GB",
                     walltime: str = "12:00:00", security=None, shared_dir: str | Path | None = None,
                     dashboard: str | None = None, **kwargs):
    """A dask-jobqueue cluster for a sweep on a batch system, scaled to ``jobs`` jobs.

    Each job runs ``cores_per_job`` single-threaded worker processes (the runs are compiled
    loops that hold the GIL, so threads would not help). A run cut off by the batch system
    (its wall time, ``scancel``, a lost node) resumes from its last checkpoint on another job
    (``run_sweep`` with ``cluster=`` asks for it), so ``walltime`` need only exceed
    ``checkpoint_every`` plus a minute; a run longer than ``walltime`` spans several jobs.

    The scheduler listens on a network interface that other users of the cluster reach, so it
    speaks TLS only: ``security`` a ``distributed.Security`` (your own certificates), default a
    temporary one made for this sweep (its keys written for the workers into ``shared_dir``, a
    directory every node sees, default the current one, readable by you only). The dashboard
    stays on localhost unless ``dashboard`` (an address) is given. ``kwargs`` go to the
    dask-jobqueue class (``queue``, ``account``, ``job_script_prologue=[...]``, ...).

    >>> cluster = jobqueue_cluster("slurm", jobs=64, queue="compute")   # doctest: +SKIP
    >>> run_sweep(Sweep.from_file("paper.toml"), "study", client=Client(cluster, security=cluster.security),
    ...           cluster=cluster, jobs=64)                              # doctest: +SKIP
    """
    require_extra("cluster", ("dask_jobqueue", "cryptography"), "a batch-system cluster (its TLS certificates)")
    import dask
    import dask_jobqueue
    from distributed import Security

    if system not in JOBQUEUE:
        raise SweepError(f"cluster: must be one of {', '.join(JOBQUEUE)} (got {system!r})")
    if jobs < 1 or cores_per_job < 1:
        raise SweepError(f"jobs and cores_per_job must be >= 1 (got {jobs}, {cores_per_job})")
    unit = memory_per_core.rstrip("BbiIKMGTkmgt")
    try:
        memory = f"{float(unit) * cores_per_job:g}{memory_per_core[len(unit):]}"
    except ValueError:
        raise SweepError(f"memory_per_core: give a size such as '2GB' (got {memory_per_core!r})") from None
    security = security if security is not None else Security.temporary()
    shared = Path(shared_dir if shared_dir is not None else os.getcwd()).resolve()
    cls = getattr(dask_jobqueue, JOBQUEUE[system])
    options = {"dashboard_address": dashboard or "127.0.0.1:0", **kwargs.pop("scheduler_options", {})}
    # A run resubmitted after each job the batch system ends must not count as a failing task.
    with dask.config.set({**WORKER_CONFIG, "distributed.scheduler.allowed-failures": JOB_LOSSES_PER_RUN}):
        cluster = cls(cores=cores_per_job, processes=cores_per_job, memory=memory, walltime=walltime,
                      security=security, protocol="tls://", shared_temp_directory=str(shared),
                      scheduler_options=options, **kwargs)
    cluster.scale(jobs=jobs)
    return cluster


#: How many lost workers a run's task survives (Dask's ``allowed-failures``): a run longer than
#: the jobs' wall time spans that many jobs at most.
JOB_LOSSES_PER_RUN = 1000


def _wait_ready(ac, timeout: float) -> bool:
    """Wait up to ``timeout`` s for a future of ``ac`` to complete; True if one has."""
    t0 = time.perf_counter()
    while time.perf_counter() - t0 < timeout:
        if ac.has_ready():
            return True
        time.sleep(0.05)
    return ac.has_ready()


#: Seconds of a run that do not scale with its steps: worker start-up, loading the compiled
#: kernels, building the tissue, writing the store (about 1 s per run here).
RUN_OVERHEAD_S = 1.0


def run_core_seconds(row: dict, s_per_cell_step: float) -> float:
    """Estimated core seconds of one run of ``plan``: its cell-steps at ``s_per_cell_step``
    (CPU seconds per cell and step, ``calibrate``) and ``RUN_OVERHEAD_S``."""
    return row["cell_steps"] * s_per_cell_step + RUN_OVERHEAD_S


def planned_workers(workers: int | None = None, scheduler: str | None = None, cluster: str | None = None,
                    jobs: int = 1, cores_per_job: int = 1) -> int | None:
    """Workers a cost estimate spreads the runs over: with a batch system (``cluster``) those of
    its jobs, ``jobs * cores_per_job``; else ``workers``; else one per core of this machine, or
    None for a running ``scheduler`` (its workers are not known here)."""
    n = jobs * cores_per_job if cluster else workers
    return n or (None if scheduler else os.cpu_count() or 1)


def estimate(rows: list[dict], workers: int, s_per_cell_step: float) -> dict:
    """Core-hours and wall hours of the runs still to do (not finished, valid)."""
    todo = [r for r in rows if r["state"] not in ("finished", "stopped", "invalid")]
    core = sum(run_core_seconds(r, s_per_cell_step) for r in todo)
    longest = max((run_core_seconds(r, s_per_cell_step) for r in todo), default=0.0)
    wall = max(core / max(1, workers), longest)
    return {"runs": len(todo), "core_hours": core / 3600.0, "wall_hours": wall / 3600.0,
            "longest_hours": longest / 3600.0, "s_per_cell_step": s_per_cell_step}


def format_duration(seconds: float | None) -> str:
    if seconds is None or not math.isfinite(seconds):
        return "?"
    if seconds < 9.5:
        return f"{seconds:.1f} s"
    if seconds < 90:
        return f"{seconds:.0f} s"
    if seconds < 5400:
        return f"{seconds / 60:.0f} min"
    return f"{seconds / 3600:.1f} h"

"""The reference protocol: build a tissue, relax it passively, drive it, record everything.

    tissue  = initial_tissue(config)              # Voronoi cells (or a file), random polarities, f = 0
    relax   : `relax` time units, no traction, springs frozen, T1s on  -> group 'relax'
    t = 0   : snapshot 0, first sample
    drive   : until v t = `until`, sample every `record_every`, snapshot every `snapshot_every`
    end     : last snapshot, status.toml

Runs that survive. Every ``checkpoint_every`` seconds of wall clock the runner flushes its
buffered output to the store and then writes a checkpoint (``vertexflow.runs.checkpoint``), so
the two always agree. ``resume_run`` continues from the last checkpoint, first cutting each
store group back to the checkpoint's rows; because ``Simulation.advance`` gives the same
result however the steps are chunked, the resumed run is bit-identical to an uninterrupted
one. SIGINT and SIGTERM write a checkpoint and raise ``RunInterrupted``; a ``deadline`` (a
sweep's wall-clock budget) writes one with the state "paused" and returns. ``UnstableError``
and ``TopologyError`` stop the run, keep the last good checkpoint and record the reason in
status.toml. One process at a time writes a run directory (``io.RunLock``).
"""

from __future__ import annotations

import shutil
from pathlib import Path

import numpy as np

from . import checkpoint as ckpt_mod
from .checkpoint import Checkpoint
from .config import FORMAT_VERSION, RunConfig, default_lloyd_steps, read_run_config
from ..errors import ConfigError, RunStoreError, TopologyError
from ..engine.geometry import geometry_from_config
from .io import CONFIG_FILE, STATUS_FILE, STORE, RunLock, read_status, write_toml
from ..engine.mesh import make_tissue, validate
from ..engine.simulation import Simulation
from .protocol import ProgressFn, _check_options, _checkpoint_words, _Protocol, _StatusRows
from .recorder import Recorder
from .rundir import RunExistsError, describe_run_dir, prepare_run_dir, provenance, resume_command
from .steady import steady_progress
from .validate import _self_intersecting, check_state
from ..schema import SHEAR_LOAD_STEP_VARS, SHEAR_SERIES_VARS

__all__ = ["CHECKPOINT_EVERY", "RELAX_SAMPLES", "ProgressFn", "RunExistsError", "check_state", "describe_run_dir",
           "initial_tissue", "is_finished", "prepare_run_dir", "provenance", "resume_command", "resume_run",
           "run_simulation", "steady_progress"]

#: Samples recorded during the relaxation (its own grid; it is not analysed for avalanches).
RELAX_SAMPLES = 200
#: Default wall-clock seconds between checkpoints.
CHECKPOINT_EVERY = 300.0


def run_simulation(config: RunConfig, out: str | Path, *, force: bool = False,
                   progress: ProgressFn | None = None, checkpoint_every: float = CHECKPOINT_EVERY,
                   check_every: int | None = None, stop_at: float | None = None, threads: int = 1,
                   deadline: float | None = None, pause_file: str | Path | None = None) -> Path:
    """Run the reference protocol for ``config``, writing the run directory ``out``.

    ``progress(phase, steps_done, steps_total, info)`` is called now and then with ``info``
    holding the current ``vt``, ``F`` and ``n_t1``. ``checkpoint_every``: wall-clock seconds
    between checkpoints; ``check_every``: run ``check_state`` every this many steps;
    ``stop_at``: checkpoint and return once the run clock reaches this time (negative: during
    the relaxation; quasistatic runs: once the anchor displacement ``D`` reaches it, after the
    load step that gets there), to be continued by ``resume_run``; ``threads``: threads of one tissue's step
    (``Simulation.threads``: the same result bit for bit); ``deadline``: seconds since the epoch
    (``time.time()``) after which the run checkpoints between two calls with the state "paused"
    and returns, to be continued by ``resume_run``; ``pause_file``: a path whose appearance does
    the same (an interrupted sweep). Returns the run directory.

    Raises ``RunExistsError`` or ``RunLockedError`` before writing anything; ``UnstableError``
    or ``TopologyError`` if the integration breaks (status.toml says why, the last good
    checkpoint stays); ``RunInterrupted`` on SIGINT/SIGTERM after writing a checkpoint.
    """
    cfg = config.resolved()
    _check_options(checkpoint_every, check_every, threads, deadline)
    # Built before the directory: a missing, changed or broken tissue file is refused before
    # anything is written, and the file is read once.
    tissue = initial_tissue(cfg)
    out = Path(out)
    lock = prepare_run_dir(out, force)
    try:
        _start_fresh(cfg, out, progress, checkpoint_every, check_every, stop_at, tissue=tissue, threads=threads,
                     deadline=deadline, pause_file=pause_file)
    finally:
        lock.release()
    return out


def initial_tissue(cfg: RunConfig):
    """The tissue a run of ``cfg`` starts from (before its relaxation).

    Either ``make_tissue`` with the configured point process, or the tissue of
    ``cfg.initial_file``: checked against ``cfg.initial_sha256`` (``ConfigError`` if it is
    missing or has changed), rescaled to the geometry of ``n_cells`` cells of area A0 = 1 when
    its size differs (the authors' files sit on a sphere of radius 100), tractions 0, and
    polarities from the file when it holds them (all unit), else drawn from the seed's
    polarity stream as for a random tissue.
    """
    if cfg.initial_file is None:
        return make_tissue(cfg.geometry, cfg.n_cells, cfg.seed, Lambda=cfg.Lambda, points=cfg.initial_points,
                           lloyd_steps=cfg.lloyd_steps or default_lloyd_steps(cfg.n_cells))
    from ..engine.mesh import STREAM_POLARITY, _tangent_unit, random_streams
    from ..formats.tissue_io import TissueFileError, file_sha256, read_tissue

    path = Path(cfg.initial_file)
    if not path.is_file():
        raise ConfigError(f"initial_file: {path} does not exist or is not a file (the run was configured "
                          "with it)")
    digest = file_sha256(path)
    if cfg.initial_sha256 is not None and digest != cfg.initial_sha256:
        raise ConfigError(f"initial_file: {path} has changed since the run was configured (SHA-256 "
                          f"{digest}, the configuration records {cfg.initial_sha256})")
    try:
        tissue = read_tissue(path, cfg.initial_format)
    except (TissueFileError, TopologyError, ValueError) as err:
        raise ConfigError(f"initial_file: {path} is not a usable tissue: {err}") from None
    geometry = geometry_from_config(cfg.geometry, cfg.n_cells)
    if tissue.n_cells != cfg.n_cells or tissue.geometry.name != cfg.geometry:
        raise ConfigError(f"initial_file: {path} holds {tissue.n_cells} cells ({tissue.geometry.name}), "
                          f"the run asks for {cfg.n_cells} ({cfg.geometry})")
    if tissue.geometry != geometry:
        tissue = _rescaled(tissue, geometry)
    tissue.Lambda = cfg.Lambda
    tissue.traction = np.zeros(tissue.n_cells)
    tissue.meta = {"seed": cfg.seed, "initial_file": str(path)}
    p = tissue.polarity
    if not (np.all(np.isfinite(p)) and np.allclose(np.linalg.norm(p, axis=1), 1.0, atol=1e-9)):
        tissue.polarity = _tangent_unit(geometry, tissue.centres(), random_streams(cfg.seed)[STREAM_POLARITY])
    validate(tissue)
    return tissue


def _rescaled(tissue, geometry):
    """``tissue`` scaled to ``geometry`` (a sphere of another radius, or a box of other sides)."""
    t = tissue.copy()
    try:
        t.vertices = geometry.rescaled(t.vertices, tissue.geometry)
    except ValueError as e:
        raise ConfigError(f"initial_file: {e} (a run's own)") from None
    t.geometry = geometry
    return t


def _start_fresh(cfg, out, progress, checkpoint_every, check_every, stop_at, resumes=0, tissue=None, threads=1,
                 deadline=None, pause_file=None):
    if tissue is None:
        tissue = initial_tissue(cfg)
    write_toml(out / CONFIG_FILE, {"format_version": FORMAT_VERSION, "config": cfg.model_dump(),
                                   "provenance": provenance(cfg)})
    rec = new_recorder(out, cfg)
    relax_steps = cfg.steps(cfg.relax)
    sim = new_simulation(cfg, tissue, record_stride=max(1, relax_steps // RELAX_SAMPLES), threads=threads)
    proto = _Protocol(cfg, out, sim, rec, phase="relax", done=0, relax_t1=0, wall_before=0.0,
                      checkpoint_every=checkpoint_every, check_every=check_every, stop_at=stop_at,
                      progress=progress, resumes=resumes, deadline=deadline, pause_file=pause_file)
    try:
        proto.begin()
    except Exception as err:
        proto._stopped_by_error("failed", err)
        raise
    proto.run()


def new_simulation(cfg: RunConfig, tissue, *, record_stride: int, threads: int = 1) -> Simulation:
    """The simulation of a run of ``cfg`` from ``tissue``: a ``Simulation`` of the traction
    driving, or in the sheared box a ``drivers.shear.DrivenShear`` (also the state of quasistatic
    shear, whose strain steps ``drive.ShearLoading`` makes)."""
    common = dict(dt=cfg.dt, l_T1=cfg.l_T1, t1_ratio=cfg.t1_ratio, record_stride=record_stride,
                  polarity_transport=cfg.polarity_transport, threads=threads)
    if cfg.sheared:
        from ..drivers.shear import DrivenShear

        # Quasistatic shear moves the box itself (ShearLoading): the box's stress is the tissue's.
        return DrivenShear(tissue, shear_rate=cfg.shear_rate, kappa_gamma=cfg.kappa_gamma, mu_gamma=cfg.mu_gamma,
                           drive="rate" if cfg.quasistatic else cfg.shear_drive, **common)
    return Simulation(tissue, kappa=cfg.kappa, v=0.0 if cfg.quasistatic else cfg.v,
                      dt_cap=cfg.dt_cap if cfg.adaptive else None,
                      implicit_tol=cfg.implicit_tol if cfg.implicit else None, **common)


def simulation_from_state(cfg: RunConfig, state: dict, geometry) -> Simulation:
    """The simulation of a run of ``cfg`` continued from a checkpoint's ``state``."""
    if cfg.sheared:
        from ..drivers.shear import DrivenShear

        return DrivenShear.from_state(state, geometry, meta={"seed": cfg.seed})
    return Simulation.from_state(state, geometry, meta={"seed": cfg.seed})


def new_recorder(out: Path, cfg: RunConfig, rows: dict | None = None) -> Recorder:
    """The recorder of a run of ``cfg``: the traction's columns (``schema.SERIES_VARS``,
    ``LOAD_STEP_VARS``) or the sheared box's (``SHEAR_SERIES_VARS``, ``SHEAR_LOAD_STEP_VARS``;
    quasistatic shear's clock counts FIRE steps)."""
    if not cfg.sheared:
        return Recorder(out, cfg.dt, rows=rows)
    return Recorder(out, cfg.dt, rows=rows, columns=SHEAR_SERIES_VARS, load_columns=SHEAR_LOAD_STEP_VARS,
                    time_units="count" if cfg.quasistatic else None)


def is_finished(out: str | Path) -> bool:
    """Whether the run directory ``out`` holds a finished run (status.toml says so)."""
    return bool(read_status(Path(out)).get("finished"))


def resume_run(out: str | Path, *, progress: ProgressFn | None = None,
               checkpoint_every: float = CHECKPOINT_EVERY, check_every: int | None = None,
               stop_at: float | None = None, threads: int = 1, deadline: float | None = None,
               pause_file: str | Path | None = None) -> Path:
    """Continue the run in ``out`` from its last checkpoint, with the configuration it was started with.

    A finished run is left alone. Output a killed process appended after its last checkpoint
    is dropped first; the result is bit-identical to the uninterrupted run. A run directory
    killed before its first checkpoint starts again from its config.toml. Raises
    ``RunStoreError`` (not a run, corrupt checkpoint or store), ``ConfigError`` (a config.toml
    this version cannot use), ``RunLockedError``, and whatever ``run_simulation`` raises. The
    options are ``run_simulation``'s.
    """
    _check_options(checkpoint_every, check_every, threads, deadline)
    out = Path(out)
    if not (out / CONFIG_FILE).is_file():
        raise RunStoreError(f"{out} is not a run directory (no {CONFIG_FILE}); nothing to resume")
    lock = RunLock(out).acquire()
    try:
        if is_finished(out):
            return out
        cfg = read_run_config(out / CONFIG_FILE).resolved()
        ck = ckpt_mod.load(out)
        resumes = int(read_status(out).get("resumes", 0)) + 1
        if ck is None:  # killed before the first checkpoint: nothing of value was written
            for p in (out / STORE, out / STATUS_FILE):
                if p.is_dir():
                    shutil.rmtree(p)
                elif p.exists():
                    p.unlink()
            _start_fresh(cfg, out, progress, checkpoint_every, check_every, stop_at, resumes, threads=threads,
                         deadline=deadline, pause_file=pause_file)
            return out
        _check_checkpoint_config(ck, cfg, out)
        geometry = geometry_from_config(cfg.geometry, cfg.n_cells)
        try:
            sim = simulation_from_state(cfg, ck.state, geometry)
            sim.threads = threads
        except (KeyError, ValueError) as err:
            raise ckpt_mod.CheckpointError(f"checkpoint {ck.path} does not hold a usable state ({err}); "
                                           "the run cannot be resumed (start it again with --force)") from None
        # Status first (its rows then never exceed the store's), then cut the store back.
        proto = _Protocol(cfg, out, sim, _StatusRows(ck.rows), phase=ck.phase, done=ck.done,
                          relax_t1=ck.relax_t1, wall_before=ck.wall_seconds,
                          checkpoint_every=checkpoint_every, check_every=check_every, stop_at=stop_at,
                          progress=progress, resumes=resumes, deadline=deadline, pause_file=pause_file)
        proto.checkpoint_time = ck.time
        if ck.phase == "done":  # killed between its last checkpoint and status.toml
            proto.write_status("finished")
            return out
        proto.write_status("running", f"resumed from the checkpoint at t = {ck.time:.6g}")
        try:
            proto.rec = new_recorder(out, cfg, rows=ck.rows)
            if cfg.quasistatic and ck.phase == "drive":
                # The relaxation clock: the time of the last load step the checkpoint kept.
                proto.drive.clock = proto.checkpoint_time = proto.rec.last_time(out, "load_steps")
        except RunStoreError as err:
            proto.write_status("failed", str(err))
            raise
        proto.run()
    finally:
        lock.release()
    return out


def _check_checkpoint_config(ck: Checkpoint, cfg: RunConfig, out: Path) -> None:
    fields = RunConfig.model_fields
    # A field added since the checkpoint was written took its default there.
    saved = {k: fields[k].default for k in fields} | ck.config
    now = cfg.model_dump()
    diff = sorted(k for k in set(saved) | set(now) if saved.get(k) != now.get(k))
    if diff:
        changes = ", ".join(f"{k}: {saved.get(k)!r} -> {now.get(k)!r}" for k in diff)
        raise RunStoreError(f"{out / CONFIG_FILE} no longer matches the checkpoint ({changes}); a run resumes "
                            "only with the configuration it started with")

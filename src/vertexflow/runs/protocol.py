"""The loop of a run: its phases (relax, drive, done), each advanced by its driver
(``drive.Driver``) from event to event, with the operations and stops of ``operations`` run at
each event (docs/architecture.md, "The protocol of a run").

The state that resumes is (phase, units done in the phase) and the simulation's arrays: every
checkpoint is written between two calls of the driver, and every event sits at a fixed position,
so a resumed run is bit-identical to an uninterrupted one.
"""

from __future__ import annotations

import signal
import time as _time
from collections.abc import Callable
from pathlib import Path

import numpy as np

from .. import __version__
from . import checkpoint as ckpt_mod
from . import operations as ops
from .checkpoint import Checkpoint
from ._interrupts import on_interrupt
from .config import RunConfig
from .drive import Dynamics, Loading, Pace, ShearLoading
from ..engine.dynamics import (C_DEFERRED, C_MOVES, C_REFUSED_MAX_SIDES, C_REFUSED_NEIGHBOURS,
                               C_REFUSED_THREE_SIDED, C_T1)
from ..engine.simulation import Simulation, check_threads
from ..errors import ConfigError, RunInterrupted, TopologyError, UnstableError
from .io import STATUS_FILE, write_toml
from .operations import Position, _PHASES
from .recorder import Recorder
from .rundir import resume_command
from .steady import steady_progress

ProgressFn = Callable[[str, int, int, dict], None]


def _check_options(checkpoint_every: float, check_every: int | None, threads: int = 1,
                   deadline: float | None = None) -> None:
    try:
        check_threads(threads)
    except ValueError as err:
        raise ConfigError(str(err)) from None
    if not (isinstance(checkpoint_every, (int, float)) and np.isfinite(checkpoint_every) and checkpoint_every > 0):
        raise ConfigError(f"checkpoint_every: must be a positive number of seconds (got {checkpoint_every!r})")
    if check_every is not None and (isinstance(check_every, bool) or not isinstance(check_every, (int, np.integer))
                                    or check_every < 1):
        raise ConfigError(f"check_every: must be a whole number of steps >= 1 (got {check_every!r})")
    if deadline is not None and (isinstance(deadline, bool) or not isinstance(deadline, (int, float))
                                 or not np.isfinite(deadline)):
        raise ConfigError(f"deadline: must be a finite time in seconds since the epoch, or None (got {deadline!r})")


class _Protocol:
    """The protocol as a resumable loop over (phase, units done in the phase)."""

    def __init__(self, cfg: RunConfig, out: Path, sim: Simulation, rec: Recorder, *, phase: str, done: int,
                 relax_t1: int, wall_before: float, checkpoint_every: float, check_every: int | None,
                 stop_at: float | None, progress: ProgressFn | None, resumes: int = 0,
                 deadline: float | None = None, pause_file: str | Path | None = None):
        self.cfg, self.out, self.sim, self.rec = cfg, out, sim, rec
        self.phase, self.relax_t1 = phase, relax_t1
        self.wall_before = wall_before
        self.t_wall = _time.monotonic()
        self.checkpoint_every, self.check_every = checkpoint_every, check_every
        self.progress, self.resumes = progress, resumes
        self.relax_steps = cfg.steps(cfg.relax)
        # A quasistatic run counts its driving in load steps of delta (its clock is D).
        self.qs = cfg.quasistatic
        drive_units = cfg.load_steps if self.qs else cfg.steps
        self.drive_steps = cfg.load_steps(cfg.until) if self.qs else cfg.steps(cfg.duration)
        pace = Pace()
        xlabel = "gamma" if self.qs and cfg.sheared else "D" if self.qs else "gamma_drive" if cfg.sheared else "v t"
        self.relaxation = Dynamics(sim, cfg, active=False, total=self.relax_steps,
                                   done=done if phase == "relax" else 0, pace=pace,
                                   xlabel=xlabel)
        drive_done = done if phase == "drive" else 0
        loading = ShearLoading if cfg.sheared else Loading
        self.drive = (loading(sim, cfg, total=self.drive_steps, done=drive_done) if self.qs else
                      Dynamics(sim, cfg, active=True, total=self.drive_steps, done=drive_done, pace=pace,
                               xlabel=xlabel))
        self.snap_stride = drive_units(cfg.snapshot_every) if cfg.snapshot_every else 0
        self.stop_key = None
        if stop_at is not None:
            self.stop_key = (Position(0, max(0, cfg.steps(stop_at + cfg.relax))) if stop_at < 0
                             else Position(1, drive_units(stop_at)))
        # Driving until steady long enough: checked once per loading length (v t = 1).
        self.steady = cfg.steady_window is not None or cfg.steady_avalanches is not None
        self.steady_stride = max(1, cfg.load_steps(1.0) if self.qs else cfg.steps(1.0 / cfg.drive_rate))
        self.steady_info: dict | None = None
        self.last_checkpoint = _time.monotonic()
        self.checkpoint_time: float | None = None
        self._signal: int | None = None
        self.deadline = deadline
        self.pause_file = None if pause_file is None else str(pause_file)
        self.operations, self.stops = self._operations()

    def _operations(self) -> tuple[list[ops.Operation], list[ops.Stop]]:
        """The operations run after each call and the stops checked before each call, in the
        order they run (docs/architecture.md, "The protocol of a run")."""
        after: list[ops.Operation] = [ops.Record()]
        if self.check_every:
            after.append(ops.Validate(self.check_every))
        if self.progress is not None:
            after.append(ops.Progress(self.progress))
        after.append(ops.EndOfPhase(self))
        if self.steady:
            after.append(ops.SteadyStop(self.steady_stride))
        if self.snap_stride:
            after.append(ops.Snapshot(self.snap_stride))
        after += [ops.Checkpointer(self.checkpoint_every, self), ops.Flush()]
        stops: list[ops.Stop] = [ops.Interrupt(self)]
        if self.stop_key is not None:
            stops.append(ops.StopAt(self.stop_key, self))
        if self.deadline is not None:
            stops.append(ops.Deadline(self.deadline))
        if self.pause_file is not None:
            stops.append(ops.PauseFile(self.pause_file))
        return after, stops

    # -- state ---------------------------------------------------------------------------------
    @property
    def driver(self):
        """The driver of the current phase (the driving's once done)."""
        return self.relaxation if self.phase == "relax" else self.drive

    @property
    def done(self) -> int:
        """Units (steps or load steps) done in the current phase (0 once done)."""
        return 0 if self.phase == "done" else self.driver.done

    @property
    def position(self) -> Position:
        return Position(_PHASES.index(self.phase), self.done)

    @property
    def time(self) -> float:
        """Run clock: -relax .. 0 while relaxing, then the driving time (a quasistatic run: the
        relaxation clock of its load steps)."""
        return self.driver.time

    def wall(self) -> float:
        return self.wall_before + _time.monotonic() - self.t_wall

    def write_status(self, state: str, reason: str | None = None, cause: str | None = None) -> None:
        c, sim = self.sim.counters, self.sim
        relaxing = self.phase == "relax"
        status = {
            "finished": state == "finished", "state": state, "reason": reason, "cause": cause,
            "phase": self.phase,
            "steps": int(sim.step), "time": float(self.time),
            "t1_drive": 0 if relaxing else int(c[C_T1]),
            "t1_relax": int(c[C_T1]) if relaxing else int(self.relax_t1),
            "refused_three_sided": int(c[C_REFUSED_THREE_SIDED]), "refused_neighbours": int(c[C_REFUSED_NEIGHBOURS]),
            "refused_max_sides": int(c[C_REFUSED_MAX_SIDES]), "deferred": int(c[C_DEFERRED]),
            "moves": int(c[C_MOVES]),
            "wall_seconds": round(self.wall(), 3), "resumes": self.resumes,
            "checkpoint_time": self.checkpoint_time, "rows": self.rec.rows,
            "steady": self.steady_info,
        }
        be = getattr(sim, "implicit", None)
        if be is not None:  # why implicit steps fell back, since this process started the run
            status["implicit_steps"] = be.summary()
        status.update(self.drive.status_values())
        write_toml(self.out / STATUS_FILE, {"status": status})

    def checkpoint(self, state: str = "running", reason: str | None = None) -> None:
        """Flush the output, then write the checkpoint and the status (in that order)."""
        self.rec.flush(force=True)
        ck = Checkpoint(self.sim.get_state(), self.phase, self.done, self.relax_t1, self.rec.rows,
                        self.cfg.model_dump(), self.wall(), __version__)
        ckpt_mod.save(self.out, ck)
        self.checkpoint_time = self.driver.checkpoint_time(ck)
        self.write_status(state, reason)
        self.last_checkpoint = _time.monotonic()

    # -- phases ----------------------------------------------------------------------------------
    def begin(self) -> None:
        """Start of a fresh run: first relaxation sample (or straight to driving), checkpoint."""
        if self.relax_steps > 0:
            self.sim.record(active=False)
            self.rec.add(self.sim.drain(), "relax", -self.cfg.relax)
        else:
            self._start_drive()
        self.checkpoint()

    def _start_drive(self) -> None:
        sim, cfg = self.sim, self.cfg
        self.relax_t1 = int(sim.counters[C_T1])
        sim.begin_driving(cfg.steps(cfg.record_every))
        self.phase = "drive"
        self.drive.done = 0
        self.rec.snapshot(sim.tissue, 0.0)
        sim.record(active=True)
        self.rec.add(sim.drain(), "drive", 0.0)
        if self.drive_steps == 0:
            self.finish_drive()

    def end_phase(self) -> None:
        """The end of the relaxation (the driving starts) or of the driving (the last snapshot;
        the steady-state record gets its final word)."""
        if self.phase == "relax":
            self._start_drive()
        else:
            if self.steady:
                self.steady_enough(final=True)
            self.finish_drive()

    def steady_enough(self, final: bool = False) -> bool:
        """Whether the run has been steady long enough (config ``steady_window`` and
        ``steady_avalanches``); records where it stands in ``steady_info``."""
        cfg = self.cfg
        vt, F = self.rec.trace_arrays()
        prog = steady_progress(vt, F, cfg.drive_stiffness)
        done = ((cfg.steady_window is None or prog["steady_vt"] >= cfg.steady_window)
                and (cfg.steady_avalanches is None or prog["avalanches"] >= cfg.steady_avalanches))
        ended = "steady" if done else ("until" if final else None)
        self.steady_info = {"onset_vt": prog["onset_vt"] if np.isfinite(prog["onset_vt"]) else -1.0,
                            "steady_vt": prog["steady_vt"], "avalanches": prog["avalanches"],
                            "ended_by": ended}
        return done

    def finish_drive(self) -> None:
        self.rec.snapshot(self.sim.tissue, self.time)
        self.phase = "done"

    def run(self) -> None:
        if self.steady and self.rec.trace is None:
            self.rec.keep_trace(self.out)
        try:
            with self._signals():
                self._loop()
        except (UnstableError, TopologyError) as err:
            self._stopped_by_error("unstable", err)
            raise
        except RunInterrupted:
            raise
        except Exception as err:
            self._stopped_by_error("failed", err)
            raise

    def _stopped_by_error(self, state: str, err: Exception) -> None:
        """Keep the output up to the failure and say why in status.toml; the checkpoint stays."""
        try:
            self.rec.flush(force=True)
        finally:
            when = f" ({_checkpoint_words(self.checkpoint_time, self.cfg.relax)})" if self.checkpoint_time is not None else ""
            self.write_status(state, f"{type(err).__name__}: {err}{when}", getattr(err, "cause", None))

    # -- the loop --------------------------------------------------------------------------------
    def _next_event(self) -> int:
        """The nearest position of the current phase where an operation or a stop fires."""
        pos, to = self.position, self.driver.total
        for op in (*self.operations, *self.stops):
            if self.phase in op.phases:
                n = op.trigger.next(pos)
                if n is not None:
                    to = min(to, n)
        return to

    def _loop(self) -> str:
        """Advance to event after event until a stop ends the run or the driving is done; the
        state it ends with ("stopped", "paused" or "finished")."""
        while self.phase != "done":
            pos = self.position
            for stop in self.stops:
                if stop.trigger(pos):
                    return stop.run(self)
            out = self.driver.advance(self._next_event())
            phase, pos = self.phase, self.position
            for op in self.operations:
                if phase in op.phases and self.phase in op.phases and op.trigger(pos):
                    op.run(self, out)
        self.checkpoint("finished")
        return "finished"

    # -- signals ---------------------------------------------------------------------------------
    def _signals(self):
        return on_interrupt(lambda signum: setattr(self, "_signal", signum))

    def interrupt(self) -> None:
        """Checkpoint "interrupted" and raise ``RunInterrupted`` (a signal arrived)."""
        name = signal.Signals(self._signal).name
        msg = (f"interrupted by {name} at t = {self.time:.6g} ({self.phase}); checkpoint written to "
               f"{self.out / ckpt_mod.CHECKPOINT_FILE}. Resume with: {resume_command(self.out)}")
        self.checkpoint("interrupted", msg)
        raise RunInterrupted(msg, self._signal)


def _checkpoint_words(t: float, relax: float) -> str:
    """Where the last good checkpoint is, in words: the run clock is negative in the passive
    relaxation (it counts up to 0, where the driving starts)."""
    if t >= 0:
        return f"last good checkpoint at t = {t:.6g} into the driving"
    if t <= -relax + 1e-9:
        return "last good checkpoint: the start of the passive relaxation"
    return f"last good checkpoint at t = {t:.6g}, in the passive relaxation ({-t:.6g} time units before the driving)"


class _StatusRows:
    """Stands in for the recorder while status.toml is written before the store is cut back."""

    def __init__(self, rows):
        self.rows = dict(rows)

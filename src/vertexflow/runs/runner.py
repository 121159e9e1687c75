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

import os
import platform
import shutil
import signal
import time as _time
from collections.abc import Callable
from datetime import datetime, timezone
from pathlib import Path

import numpy as np

from .. import __version__
from . import checkpoint as ckpt_mod
from .checkpoint import Checkpoint
from ._interrupts import on_interrupt
from .config import FORMAT_VERSION, RunConfig, default_lloyd_steps, read_run_config
from ..errors import (ConfigError, RunInterrupted, RunStoreError, TopologyError, UnstableError,
                     VertexflowError)
from ..engine.geometry import geometry_from_config
from .io import (CONFIG_FILE, LOCK_FILE, STATUS_FILE, STORE, RunLock, StoreWriter, _read_rows, bond_length_dataset,
                 events_dataset, load_steps_dataset, read_status, series_dataset, snapshot_dataset, write_toml)
from ..engine.mesh import make_tissue, validate
from ..schema import SERIES_VARS
from ..engine.simulation import Simulation, check_threads
from .steady import steady_progress

#: Samples recorded during the relaxation (its own grid; it is not analysed for avalanches).
RELAX_SAMPLES = 200
#: Wall-clock seconds between writes of the buffered output to the store.
FLUSH_SECONDS = 10.0
#: Default wall-clock seconds between checkpoints.
CHECKPOINT_EVERY = 300.0
#: Wall-clock seconds the loop aims at per call of ``Simulation.advance`` (0.25 until 0.11).
CALL_SECONDS = 1.0

_PHASES = ("relax", "drive", "done")
#: The (v t, F) columns of a series row, which the steady-state rule keeps.
_VT_F = slice(SERIES_VARS.index("vt"), SERIES_VARS.index("F") + 1)


class RunExistsError(VertexflowError, FileExistsError):
    """The output directory already holds something and overwriting was not asked for."""


def provenance(config: RunConfig) -> dict:
    import numba
    import scipy

    return {
        "vertexflow": __version__, "seed": config.seed, "python": platform.python_version(),
        "numpy": np.__version__, "scipy": scipy.__version__, "numba": numba.__version__,
        "created": datetime.now(timezone.utc).isoformat(timespec="seconds"),
    }


def resume_command(out: Path) -> str:
    return f"vertexflow resume {out}"


def describe_run_dir(out: Path) -> str:
    """What ``out`` holds, in a few words, for messages ('a finished run', 'a partial run ...')."""
    out = Path(out)
    if not (out / CONFIG_FILE).is_file():
        return "files that are not a run"
    st = read_status(out)
    if st.get("finished"):
        return "a finished run"
    state = st.get("state", "no status")
    when = f" at t = {st['time']:.6g}" if isinstance(st.get("time"), (int, float)) else ""
    return f"a partial run ({state}{when}; continue it with '{resume_command(out)}')"


def prepare_run_dir(out: Path, force: bool) -> RunLock:
    """Create and lock ``out``; refuse (``RunExistsError``) if it is not empty, unless ``force``.

    Returns the held ``RunLock``; a directory another live process writes is refused
    (``RunLockedError``) even with ``force``.
    """
    out = Path(out)
    if out.exists() and not out.is_dir():
        if not force:
            raise RunExistsError(f"{out} already exists and is a file; choose another --out or pass --force "
                                 "to overwrite it")
        out.unlink()
    if out.is_dir() and any(p.name != LOCK_FILE for p in out.iterdir()) and not force:
        raise RunExistsError(f"{out} already exists and is not empty (it holds {describe_run_dir(out)}); "
                             "choose another --out or pass --force to overwrite it")
    out.mkdir(parents=True, exist_ok=True)
    lock = RunLock(out).acquire()
    try:
        contents = [p for p in out.iterdir() if p.name != LOCK_FILE]
        if contents and not force:  # appeared since the check above
            raise RunExistsError(f"{out} already exists and is not empty; choose another --out or pass "
                                 "--force to overwrite it")
        for p in contents:
            shutil.rmtree(p) if p.is_dir() and not p.is_symlink() else p.unlink()
    except BaseException:
        lock.release()
        raise
    return lock


class _Recorder:
    """Buffers the output of the phases and appends it to the store now and then."""

    def __init__(self, out: Path, dt: float, rows: dict[str, int] | None = None):
        self.writer = StoreWriter(out)
        if rows is not None:
            self.writer.restore(rows)
        self.dt = dt
        self.pending: dict[str, list] = {"series": [], "relax": [], "events": [], "bond_lengths": [],
                                         "load_steps": []}
        self.last_flush = _time.monotonic()
        self.trace: list[np.ndarray] | None = None  # (vt, F) rows of the driving, when kept

    def keep_trace(self, out: Path) -> None:
        """Keep the driving's (v t, F) samples in memory, from the store's rows on."""
        self.trace = []
        rows = self.writer.rows.get("series", 0)
        if rows:
            ds = _read_rows(out / STORE, "series", rows)
            if ds is None:
                raise RunStoreError(f"the series of {out / STORE} cannot be read back; the store is corrupt")
            self.trace.append(np.stack([np.asarray(ds["vt"]), np.asarray(ds["F"])], axis=1))

    def trace_arrays(self) -> tuple[np.ndarray, np.ndarray]:
        rows = np.concatenate(self.trace) if self.trace else np.zeros((0, 2))
        self.trace = [rows]
        return rows[:, 0], rows[:, 1]

    @property
    def rows(self) -> dict[str, int]:
        """Rows of each group in the store (pending output not counted)."""
        return dict(self.writer.rows)

    def add(self, chunk, phase: str, time_offset: float) -> None:
        series = chunk.series.copy()
        series[:, 0] += time_offset
        self.pending["relax" if phase == "relax" else "series"].append(series)
        if self.trace is not None and phase != "relax" and len(series):
            self.trace.append(series[:, _VT_F].copy())
        if len(chunk.events):
            self.pending["events"].append(events_dataset(chunk.events, self.dt, time_offset,
                                                         0 if phase == "relax" else 1))
        if len(chunk.bond_lengths):
            self.pending["bond_lengths"].append(bond_length_dataset(chunk.bond_lengths,
                                                                    chunk.bond_length_steps, self.dt))

    def add_load_step(self, step, series_row: np.ndarray) -> None:
        """One quasistatic load step (``quasistatic.LoadStep``): its ``series_row``
        (``schema.SERIES_VARS``, ``time`` the relaxation clock, ``vt`` = D), its row of
        ``load_steps``, its T1s and, after an avalanche, its bond lengths."""
        self.pending["series"].append(series_row[None])
        if self.trace is not None:
            self.trace.append(series_row[None, _VT_F].copy())
        self.pending["load_steps"].append(np.concatenate([[step.clock], step.row()])[None])
        if len(step.events):
            self.pending["events"].append(events_dataset(step.events, self.dt, 0.0, 1, step.event_times))
        if step.bond_lengths is not None:
            self.pending["bond_lengths"].append(bond_length_dataset(step.bond_lengths[None],
                                                                    np.array([step.clock]), 1.0))

    def last_time(self, out: Path, group: str) -> float:
        """The ``time`` of the last row of ``group`` in the store (0 when it has none)."""
        rows = self.writer.rows.get(group, 0)
        if not rows:
            return 0.0
        ds = _read_rows(out / STORE, group, rows)
        if ds is None:
            raise RunStoreError(f"the {group} of {out / STORE} cannot be read back; the store is corrupt")
        return float(np.asarray(ds["time"])[-1])

    def flush(self, force: bool = False) -> None:
        if not force and _time.monotonic() - self.last_flush < FLUSH_SECONDS:
            return
        import xarray as xr

        for group in ("relax", "series"):
            if self.pending[group]:
                self.writer.append(group, series_dataset(np.concatenate(self.pending[group])), "time")
        if self.pending["load_steps"]:
            self.writer.append("load_steps", load_steps_dataset(np.concatenate(self.pending["load_steps"])),
                               "load_step")
        if self.pending["events"]:
            self.writer.append("events", xr.concat(self.pending["events"], dim="event"), "event")
        if self.pending["bond_lengths"]:
            self.writer.append("bond_lengths", xr.concat(self.pending["bond_lengths"], dim="sample"), "sample")
        for v in self.pending.values():
            v.clear()
        self.last_flush = _time.monotonic()

    def snapshot(self, tissue, time: float) -> None:
        self.flush(force=True)
        self.writer.append("snapshots", snapshot_dataset(tissue, time), "snapshot")


ProgressFn = Callable[[str, int, int, dict], None]

def check_state(sim: Simulation) -> None:
    """The full validator (``--check-every``): finite state, vertices on the sphere, topology
    invariants (``mesh.validate``), every cell positively oriented and not self-intersecting.

    Raises ``UnstableError`` (geometry) or ``TopologyError`` (tables) naming the step and the
    vertex, cell or invariant.
    """
    t, step, dt = sim.tissue, sim.step, sim.dt
    where = f"at step {step} (t = {sim.time:.6g})"
    cause = f"the time step dt = {dt:g} is probably too large"
    for name in ("vertices", "polarity", "traction"):
        a = getattr(t, name)
        bad = ~np.isfinite(a.reshape(len(a), -1)).all(axis=1)
        if bad.any():
            what = "vertex" if name == "vertices" else "cell"
            k = int(np.flatnonzero(bad)[0])
            raise UnstableError(f"non-finite {name} of {what} {k} {where}: {cause}", **{what: k}, step=step,
                                time=sim.time)
    dev, m = t.geometry.manifold_error(t.vertices)
    if dev > 1e-9:
        raise UnstableError(f"vertex {m} left the {t.geometry.name} (relative distance {dev:.3g}) {where}",
                            vertex=m, step=step, time=sim.time)
    try:
        validate(t, geometry=False)
    except TopologyError as err:
        raise TopologyError(f"{err} {where}") from None
    sa = t.signed_areas()
    if np.any(sa <= 0):
        c = int(np.argmin(sa))
        raise UnstableError(f"cell {c} inverted (signed area {sa[c]:.3g}) {where}: {cause}, or the cell was "
                            "crushed by strong traction (lower v or kappa)", cell=c, step=step, time=sim.time)
    bad = _self_intersecting(t)
    if len(bad):
        raise UnstableError(f"cell {int(bad[0])} self-intersects {where}: {cause}, or the cell was crushed "
                            "by strong traction (lower v or kappa)", cell=int(bad[0]), step=step, time=sim.time)


def _self_intersecting(t) -> np.ndarray:
    """Cells (sorted) two of whose non-adjacent sides cross, in the tangent plane at the centre."""
    cv, m = t.cell_vertices, t.cell_sides.astype(np.int64)
    N, ms = cv.shape
    ms = int(m.max())
    cv = cv[:, :ms]
    valid = np.arange(ms)[None, :] < m[:, None]
    x = t.vertices[np.where(valid, cv, cv[:, :1])]                      # (N, ms, 3)
    y = t.geometry.displacement(x[:, :1], x)
    mean = (y * valid[..., None]).sum(axis=1) / m[:, None]
    y = y - mean[:, None, :]
    n = t.geometry.normal(x[:, 0] + mean)
    e1 = y[:, 0] - (y[:, 0] * n).sum(axis=1, keepdims=True) * n
    e1 /= np.linalg.norm(e1, axis=1, keepdims=True)
    e2 = np.cross(n, e1)
    p = np.stack([(y * e1[:, None]).sum(axis=2), (y * e2[:, None]).sum(axis=2)], axis=2)  # (N, ms, 2)
    idx = np.arange(N)
    bad = np.zeros(N, dtype=bool)

    def point(k):
        return p[idx, k % m]

    def cross(o, a, b):
        return (a[:, 0] - o[:, 0]) * (b[:, 1] - o[:, 1]) - (a[:, 1] - o[:, 1]) * (b[:, 0] - o[:, 0])

    for a in range(ms):
        for b in range(a + 2, ms):
            use = (b < m) & ~((a == 0) & (b == m - 1))
            if not use.any():
                continue
            p1, p2, q1, q2 = point(a), point(np.full(N, a + 1)), point(np.full(N, b)), point(np.full(N, b) + 1)
            d1, d2 = cross(q1, q2, p1), cross(q1, q2, p2)
            d3, d4 = cross(p1, p2, q1), cross(p1, p2, q2)
            bad |= use & (d1 * d2 < 0) & (d3 * d4 < 0)
    return np.flatnonzero(bad)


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
    """The protocol as a resumable loop over (phase, steps done in the phase)."""

    def __init__(self, cfg: RunConfig, out: Path, sim: Simulation, rec: _Recorder, *, phase: str, done: int,
                 relax_t1: int, wall_before: float, checkpoint_every: float, check_every: int | None,
                 stop_at: float | None, progress: ProgressFn | None, resumes: int = 0,
                 deadline: float | None = None, pause_file: str | Path | None = None):
        self.cfg, self.out, self.sim, self.rec = cfg, out, sim, rec
        self.phase, self.done, self.relax_t1 = phase, done, relax_t1
        self.wall_before = wall_before
        self.t_wall = _time.monotonic()
        self.checkpoint_every, self.check_every = checkpoint_every, check_every
        self.progress, self.resumes = progress, resumes
        self.relax_steps = cfg.steps(cfg.relax)
        # A quasistatic run counts its driving in load steps of delta (its clock is D).
        self.qs = cfg.quasistatic
        self.driver = None
        self._qs_clock = 0.0
        self.n_loaded = done if phase == "drive" else 0
        drive_units = cfg.load_steps if self.qs else cfg.steps
        self.drive_steps = cfg.load_steps(cfg.until) if self.qs else cfg.steps(cfg.duration)
        self.snap_stride = drive_units(cfg.snapshot_every) if cfg.snapshot_every else 0
        self.stop_key = None
        if stop_at is not None:
            self.stop_key = ((0, max(0, cfg.steps(stop_at + cfg.relax))) if stop_at < 0
                             else (1, drive_units(stop_at)))
        # Driving until steady long enough: checked once per loading length (v t = 1), at fixed
        # steps, so that the end does not depend on how the run was cut into calls.
        self.steady = cfg.steady_window is not None or cfg.steady_avalanches is not None
        self.steady_stride = max(1, cfg.load_steps(1.0) if self.qs else cfg.steps(1.0 / cfg.v))
        self.steady_info: dict | None = None
        self.chunk = 200
        self.last_checkpoint = _time.monotonic()
        self.checkpoint_time: float | None = None
        self._signal: int | None = None
        # Epoch seconds (time.time(), not the monotonic clock): a sweep's deadline is set by its
        # driver and read by workers on other nodes.
        self.deadline = deadline
        # A file whose appearance pauses the run the same way: how an interrupted sweep stops
        # runs that execute in worker threads (no signal reaches them) or on other nodes.
        self.pause_file = None if pause_file is None else str(pause_file)

    # -- state ---------------------------------------------------------------------------------
    @property
    def time(self) -> float:
        """Run clock: -relax .. 0 while relaxing, then the driving time."""
        if self.phase == "relax":
            return -self.cfg.relax + self.sim.step * self.cfg.dt
        if self.qs:  # the relaxation clock of the load steps
            return self.driver.clock if self.driver is not None else self._qs_clock
        return self.sim.time

    def wall(self) -> float:
        return self.wall_before + _time.monotonic() - self.t_wall

    def write_status(self, state: str, reason: str | None = None, cause: str | None = None) -> None:
        c, sim = self.sim.counters, self.sim
        relaxing = self.phase == "relax"
        status = {
            "finished": state == "finished", "state": state, "reason": reason, "cause": cause,
            "phase": self.phase,
            "steps": int(sim.step), "time": float(self.time),
            "t1_drive": 0 if relaxing else int(c[0]),
            "t1_relax": int(c[0]) if relaxing else int(self.relax_t1),
            "refused_three_sided": int(c[1]), "refused_neighbours": int(c[2]),
            "refused_max_sides": int(c[3]), "deferred": int(c[4]),
            "moves": int(c[5]),
            "wall_seconds": round(self.wall(), 3), "resumes": self.resumes,
            "checkpoint_time": self.checkpoint_time, "rows": self.rec.rows,
            "steady": self.steady_info,
        }
        if self.qs:
            status["displacement"] = self.n_loaded * self.cfg.delta
            status["load_steps"] = self.n_loaded
        write_toml(self.out / STATUS_FILE, {"status": status})

    def checkpoint(self, state: str = "running", reason: str | None = None) -> None:
        """Flush the output, then write the checkpoint and the status (in that order)."""
        self.rec.flush(force=True)
        ck = Checkpoint(self.sim.get_state(), self.phase, self.done, self.relax_t1, self.rec.rows,
                        self.cfg.model_dump(), self.wall(), __version__)
        ckpt_mod.save(self.out, ck)
        self.checkpoint_time = self.time if self.qs and self.phase != "relax" else ck.time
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
        self.relax_t1 = int(sim.counters[0])
        # Driving starts the clock, the T1 count and the avalanche tracker afresh.
        sim.step = 0
        sim.counters[:] = 0
        sim.tracker[:] = (0.0, 0.0, -1.0)
        sim.record_stride = cfg.steps(cfg.record_every)
        self.phase, self.done = "drive", 0
        self.rec.snapshot(sim.tissue, 0.0)
        sim.record(active=True)
        self.rec.add(sim.drain(), "drive", 0.0)
        if self.drive_steps == 0:
            self._finish_drive()

    def _steady_enough(self, final: bool = False) -> bool:
        """Whether the run has been steady long enough (config ``steady_window`` and
        ``steady_avalanches``); records where it stands in ``steady_info``."""
        cfg = self.cfg
        vt, F = self.rec.trace_arrays()
        prog = steady_progress(vt, F, cfg.kappa)
        done = ((cfg.steady_window is None or prog["steady_vt"] >= cfg.steady_window)
                and (cfg.steady_avalanches is None or prog["avalanches"] >= cfg.steady_avalanches))
        ended = "steady" if done else ("until" if final else None)
        self.steady_info = {"onset_vt": prog["onset_vt"] if np.isfinite(prog["onset_vt"]) else -1.0,
                            "steady_vt": prog["steady_vt"], "avalanches": prog["avalanches"],
                            "ended_by": ended}
        return done

    def _finish_drive(self) -> None:
        self.rec.snapshot(self.sim.tissue, self.time)
        self.phase, self.done = "done", 0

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

    def _loop(self) -> None:
        cfg, sim = self.cfg, self.sim
        while self.phase != "done":
            if self._signal is not None:
                self._interrupt()
            key = (_PHASES.index(self.phase), self.done)
            if self.stop_key is not None and key >= self.stop_key:
                self.checkpoint("stopped", f"stopped at t = {self.time:.6g} as asked; continue with "
                                           f"'{resume_command(self.out)}'")
                return
            # Between calls, where every checkpoint is written: resumes bit for bit.
            if self.deadline is not None and _time.time() >= self.deadline:
                self.checkpoint("paused", f"paused at the wall-clock budget at t = {self.time:.6g}; continue "
                                          "with the same command")
                return
            if self.pause_file is not None and os.path.exists(self.pause_file):
                self.checkpoint("paused", f"paused at t = {self.time:.6g}: the sweep was interrupted; continue "
                                          "with the same command")
                return
            relax = self.phase == "relax"
            total = self.relax_steps if relax else self.drive_steps
            limit = total
            if not relax and self.snap_stride:
                limit = min(limit, (self.done // self.snap_stride + 1) * self.snap_stride)
            if not relax and self.steady:
                limit = min(limit, (self.done // self.steady_stride + 1) * self.steady_stride)
            if self.check_every:
                limit = min(limit, (self.done // self.check_every + 1) * self.check_every)
            if self.stop_key is not None and self.stop_key[0] == key[0]:
                limit = min(limit, self._on_grid(max(self.stop_key[1], self.done + 1)))
            if self.qs and not relax:
                self._load_step()
            else:
                k = self._on_grid(self.done + min(self.chunk, limit - self.done), limit) - self.done
                t0 = _time.perf_counter()
                out = sim.advance(k, active=not relax)
                el = _time.perf_counter() - t0
                self.done += k
                self.rec.add(out, self.phase, -cfg.relax if relax else 0.0)
                if el > 0:
                    # about a second a call: the progress bar and a signal wait at most that
                    # long, and a call's fixed cost (the batch tables and a cell pass, 17 ms at
                    # 51 200 cells) stays near 2 % of it
                    self.chunk = int(np.clip(k * CALL_SECONDS / el, 50, 1_000_000))
            if self.check_every and self.done % self.check_every == 0:
                check_state(sim)
            if self.progress is not None:
                vt = 0.0 if relax else (self.done * cfg.delta if self.qs else sim.fparams[4] * sim.time)
                self.progress(self.phase, self.done, total,
                              {"vt": vt, "F": sim.mean_traction(), "n_t1": int(sim.counters[0]),
                               "xlabel": "D" if self.qs else "v t"})
            if relax and self.done == total:
                self._start_drive()
            elif not relax and self.done == total:
                if self.steady:
                    self._steady_enough(final=True)
                self._finish_drive()
            elif not relax and self.steady and self.done % self.steady_stride == 0 and self._steady_enough():
                self._finish_drive()
            elif not relax and self.snap_stride and self.done % self.snap_stride == 0:
                self.rec.snapshot(sim.tissue, self.time)
            if _time.monotonic() - self.last_checkpoint >= self.checkpoint_every:
                self.checkpoint()
            else:
                self.rec.flush()
        self.checkpoint("finished")

    def _on_grid(self, done: int, limit: int | None = None) -> int:
        """``done`` (steps into the phase) moved up to the next recording step when the steps
        are adaptive, and not past ``limit``. An adaptive step never runs past the end of a call,
        so every call must end where the run would land anyway, on the recording grid, or the
        steps would depend on how the wall clock cut the run into calls (the phase counts from
        the step the recording grid counts from)."""
        if self.sim.adaptive:
            rs = self.sim.record_stride
            done = -(-done // rs) * rs
        return done if limit is None else min(done, limit)

    def _load_step(self) -> None:
        """One quasistatic load step (``quasistatic.QuasistaticDriver.load``) and its output."""
        from ..drivers.quasistatic import QuasistaticDriver

        cfg, sim = self.cfg, self.sim
        if self.driver is None:
            # The relaxation clock goes on from where it stood (``resume_run`` reads it back).
            self.driver = QuasistaticDriver(sim, delta=cfg.delta, tol=cfg.rest_tol, clock=self._qs_clock,
                                            max_relax_time=cfg.rest_max_time)
        # D from the count, not a running sum: a resumed run continues bit for bit.
        self.driver.D = self.done * cfg.delta
        step = self.driver.load()
        self.done += 1
        self.n_loaded = self.done
        W, _, speed = sim.sample()
        row = np.array([step.clock, step.D, step.F_after, W, float(sim.counters[0]), speed])
        self.rec.add_load_step(step, row)

    # -- signals ---------------------------------------------------------------------------------
    def _signals(self):
        return on_interrupt(lambda signum: setattr(self, "_signal", signum))

    def _interrupt(self) -> None:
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
    rec = _Recorder(out, cfg.dt)
    relax_steps = cfg.steps(cfg.relax)
    sim = Simulation(tissue, kappa=cfg.kappa, v=0.0 if cfg.quasistatic else cfg.v, dt=cfg.dt, l_T1=cfg.l_T1,
                     t1_ratio=cfg.t1_ratio, record_stride=max(1, relax_steps // RELAX_SAMPLES),
                     polarity_transport=cfg.polarity_transport, dt_cap=cfg.dt_cap if cfg.adaptive else None,
                     threads=threads)
    proto = _Protocol(cfg, out, sim, rec, phase="relax", done=0, relax_t1=0, wall_before=0.0,
                      checkpoint_every=checkpoint_every, check_every=check_every, stop_at=stop_at,
                      progress=progress, resumes=resumes, deadline=deadline, pause_file=pause_file)
    try:
        proto.begin()
    except Exception as err:
        proto._stopped_by_error("failed", err)
        raise
    proto.run()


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
            sim = Simulation.from_state(ck.state, geometry, meta={"seed": cfg.seed})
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
            proto.rec = _Recorder(out, cfg.dt, rows=ck.rows)
            if proto.qs and ck.phase == "drive":
                # The relaxation clock: the time of the last load step the checkpoint kept.
                proto._qs_clock = proto.checkpoint_time = proto.rec.last_time(out, "load_steps")
        except RunStoreError as err:
            proto.write_status("failed", str(err))
            raise
        proto.run()
    finally:
        lock.release()
    return out


class _StatusRows:
    """Stands in for the recorder while status.toml is written before the store is cut back."""

    def __init__(self, rows):
        self.rows = dict(rows)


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

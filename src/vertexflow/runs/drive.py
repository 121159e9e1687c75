"""The drivers of a run's phases, behind one interface (``Driver``).

A phase is counted in whole units from 0 (``done``) up to ``total``: steps of ``dt`` for the
dynamics (``Dynamics``: the passive relaxation and the driven phase), load steps of ``delta``
for the quasistatic driving (``Loading``, which wraps ``drivers.quasistatic.QuasistaticDriver``).
Athermal quasistatic shear (``ShearLoading``) counts strain steps of ``delta_gamma``.
The protocol asks a driver to ``advance(to)``: it runs at most up to position ``to`` (the next
event, never past it) and returns its output, which ``record`` then hands to the recorder.
"""

from __future__ import annotations

import time as _time
from typing import Protocol

import numpy as np

from .config import RunConfig
from ..engine.dynamics import C_T1
from ..engine.simulation import Simulation

#: Wall-clock seconds a call of ``Simulation.advance`` aims at: long enough that a call's fixed
#: cost (the batch tables built afresh and one cell pass: 17 ms at 51 200 cells) stays under 2 %,
#: short enough that the progress bar and a signal wait at most that long.
CALL_SECONDS = 1.0


class Driver(Protocol):
    """What the protocol needs of the driver of a phase.

    ``units``: what a position counts ("steps" or "load steps"); ``done``: the position, units
    into the phase; ``total``: the position where the phase ends; ``time``: the run clock
    (time units; negative during the relaxation).
    """

    units: str
    done: int
    total: int

    @property
    def time(self) -> float: ...

    def advance(self, to: int):
        """Run from ``done`` towards position ``to`` (> ``done``), never past it; the output."""

    def record(self, rec, out) -> None:
        """Hand the output of one ``advance`` to the recorder (``recorder.Recorder``)."""

    def on_grid(self, done: int, limit: int | None = None) -> int:
        """The first position at or after ``done`` where a call may end, not past ``limit``."""

    def progress_values(self) -> dict:
        """``vt``, ``F``, ``n_t1``, ``xlabel`` and ``ylabel`` (the names of the first two) for the
        progress callback."""

    def status_values(self) -> dict:
        """Fields the driver adds to status.toml."""

    def checkpoint_time(self, ck) -> float:
        """The run clock the protocol records for the checkpoint ``ck`` it just wrote."""


class Pace:
    """The number of steps per call, shared by the phases of one run: about ``CALL_SECONDS`` of
    wall clock a call, so the progress bar and a signal wait at most that long, and a call's
    fixed cost (the batch tables and a cell pass, 17 ms at 51 200 cells) stays near 2 % of it.
    The size of a call changes no result."""

    def __init__(self, steps: int = 200):
        self.steps = steps

    def update(self, k: int, seconds: float) -> None:
        if seconds > 0:
            self.steps = int(np.clip(k * CALL_SECONDS / seconds, 50, 1_000_000))


class Dynamics:
    """The overdamped dynamics of ``Simulation``: the passive relaxation (``active=False``: no
    traction, springs frozen; run clock ``-relax .. 0``) or the driven phase (run clock
    ``Simulation.time``). Positions are steps into the phase; the output of a call is a
    ``simulation.Chunk``."""

    units = "steps"

    def __init__(self, sim: Simulation, cfg: RunConfig, *, active: bool, total: int, done: int, pace: Pace,
                 xlabel: str = "v t"):
        self.sim, self.cfg, self.active = sim, cfg, active
        self.total, self.done, self.pace, self.xlabel = total, done, pace, xlabel
        self.phase = "drive" if active else "relax"
        self.offset = 0.0 if active else -cfg.relax  # run clock of the chunk's time 0

    @property
    def time(self) -> float:
        if not self.active:
            return -self.cfg.relax + self.sim.step * self.cfg.dt
        return self.sim.time

    def on_grid(self, done: int, limit: int | None = None) -> int:
        """``done`` (steps into the phase) moved up to the next recording step when the steps
        are adaptive, and not past ``limit``. An adaptive step never runs past the end of a call,
        so every call must end where the run would land anyway, on the recording grid, or the
        steps would depend on how the wall clock cut the run into calls (the phase counts from
        the step the recording grid counts from)."""
        if self.sim.adaptive:
            rs = self.sim.record_stride
            done = -(-done // rs) * rs
        return done if limit is None else min(done, limit)

    def advance(self, to: int):
        k = self.on_grid(self.done + min(self.pace.steps, to - self.done), to) - self.done
        t0 = _time.perf_counter()
        out = self.sim.advance(k, active=self.active)
        el = _time.perf_counter() - t0
        self.done += k
        self.pace.update(k, el)
        return out

    def record(self, rec, out) -> None:
        rec.add(out, self.phase, self.offset)

    def progress_values(self) -> dict:
        sim = self.sim
        vt, F = sim.loading()
        return {"vt": vt if self.active else 0.0, "F": F, "n_t1": int(sim.counters[C_T1]), "xlabel": self.xlabel,
                "ylabel": "sigma" if self.cfg.sheared else "F"}

    def status_values(self) -> dict:
        return {}

    def checkpoint_time(self, ck) -> float:
        return ck.time


class Loading:
    """The quasistatic driving: one load step of ``delta`` per call (``QuasistaticDriver.load``),
    each relaxed to rest. Positions are load steps; the run clock is the relaxation clock of
    the load steps (time units, all load steps so far), which goes on from ``clock`` (where it
    stood at the start or at the checkpoint). The output of a call is (``LoadStep``, its series
    row)."""

    units = "load steps"
    xlabel = "D"

    def __init__(self, sim: Simulation, cfg: RunConfig, *, total: int, done: int, clock: float = 0.0):
        self.sim, self.cfg, self.total, self.done, self.clock = sim, cfg, total, done, clock
        self.driver = None

    @property
    def time(self) -> float:
        return self.driver.clock if self.driver is not None else self.clock

    def on_grid(self, done: int, limit: int | None = None) -> int:
        return done if limit is None else min(done, limit)

    def advance(self, to: int):
        from ..drivers.quasistatic import QuasistaticDriver

        cfg, sim = self.cfg, self.sim
        if self.driver is None:
            self.driver = QuasistaticDriver(sim, delta=cfg.delta, tol=cfg.rest_tol, clock=self.clock,
                                            max_relax_time=cfg.rest_max_time)
        # D from the count, not a running sum: a resumed run continues bit for bit.
        self.driver.D = self.done * cfg.delta
        step = self.driver.load()
        self.done += 1
        W, _, speed = sim.sample()
        row = np.array([step.clock, step.D, step.F_after, W, float(sim.counters[C_T1]), speed])
        return step, row

    def record(self, rec, out) -> None:
        rec.add_load_step(*out)

    def progress_values(self) -> dict:
        sim = self.sim
        return {"vt": self.done * self.cfg.delta, "F": sim.mean_traction(), "n_t1": int(sim.counters[C_T1]),
                "xlabel": self.xlabel, "ylabel": "F"}

    def status_values(self) -> dict:
        """The anchor displacement ``D`` (sqrt(A0)) and the load steps done."""
        return {"displacement": self.done * self.cfg.delta, "load_steps": self.done}

    def checkpoint_time(self, ck) -> float:
        return self.time


class ShearLoading:
    """Athermal quasistatic shear of the sheared box (``drivers.shear.QuasistaticShear``): one
    strain step of ``delta_gamma`` per call, the affine shear then FIRE to rest with the T1s of
    ``minimise``, on the tissue of the run's ``DrivenShear`` (whose state the checkpoints keep:
    the box strain and the stress at rest). Positions are strain steps. AQS has no clock: the
    run clock counts the relaxations' FIRE steps so far, from ``clock``. The output of a call is
    (``ShearLoadStep``, its series row, ``schema.SHEAR_SERIES_VARS``)."""

    units = "strain steps"
    xlabel = "gamma"

    def __init__(self, sim, cfg: RunConfig, *, total: int, done: int, clock: float = 0.0):
        self.sim, self.cfg, self.total, self.done, self.clock = sim, cfg, total, done, clock
        self.aqs = None

    @property
    def time(self) -> float:
        return self.clock

    def on_grid(self, done: int, limit: int | None = None) -> int:
        return done if limit is None else min(done, limit)

    def advance(self, to: int):
        from ..drivers.shear import QuasistaticShear
        from ..errors import TopologyError

        cfg, sim = self.cfg, self.sim
        if self.aqs is None:
            self.aqs = QuasistaticShear(sim.tissue, delta_gamma=cfg.delta_gamma, l_T1=cfg.l_T1,
                                        t1_ratio=cfg.t1_ratio, kappa_gamma=cfg.kappa_gamma, tol=cfg.rest_tol)
        step = self.aqs.step()
        if step.refused >= 0:
            raise TopologyError(f"quasistatic shear: the relaxation of strain step {self.done + 1} (gamma = "
                                f"{step.gamma:.6g}) reached a short bond {step.refused} whose T1 the rules refuse")
        self.done += 1
        self.clock += step.steps
        sim.adopt(self.aqs.tissue, sigma=step.sigma_after)
        sim.counters[C_T1] += step.n_t1
        W, _, _ = sim.sample(active=False)
        row = np.array([self.clock, step.gamma, step.sigma_after, step.sigma_after, step.gamma, W,
                        float(sim.counters[C_T1])])
        return ShearLoadStep(step, self.clock, self.done, self.aqs.tissue), row

    def record(self, rec, out) -> None:
        rec.add_load_step(*out)

    def progress_values(self) -> dict:
        return {"vt": self.sim.gamma, "F": self.sim.sigma, "n_t1": int(self.sim.counters[C_T1]),
                "xlabel": self.xlabel, "ylabel": "sigma"}

    def status_values(self) -> dict:
        """The box strain and the strain steps done."""
        return {"gamma": self.sim.gamma, "strain_steps": self.done}

    def checkpoint_time(self, ck) -> float:
        return self.time


class ShearLoadStep:
    """One strain step as the recorder takes a load step: its row
    (``schema.SHEAR_LOAD_STEP_VARS``), its T1s as event rows (the step index in the ``step``
    column, all at the run clock of the step's end) and, after an avalanche, the bond lengths
    at rest."""

    def __init__(self, step, clock: float, index: int, tissue):
        self.clock = clock
        self.step = step
        n = len(step.bonds)
        self.events = np.array([(index, b, *cells) for b, cells in zip(step.bonds, step.cells)],
                               np.int64).reshape(n, 6)
        self.event_times = np.full(n, clock)
        self.bond_lengths = tissue.bond_lengths().astype(np.float32) if n else None

    def row(self) -> np.ndarray:
        s = self.step
        return np.array([s.gamma, s.sigma_before, s.sigma_after, s.n_t1, s.steps, s.residual, float(s.converged)])

"""The operations of a run's loop and their triggers (after HOOMD-blue's writers, updaters and
triggers).

The loop (``protocol._Protocol``) advances the phase's driver from event to event. A trigger
says where its operation's next event is (``next``: a position, units into the phase, or None
for a trigger that is not tied to a position) and whether it fires at the position reached
(``__call__``). The loop never lets one call of the driver run past the nearest ``next`` of
the operations of the current phase, so each fires exactly where it would in any other cutting
of the run into calls: the result does not depend on the wall clock.

Two kinds of operation:

* ``Operation``: runs after a call, when its trigger fires and both the phase the call ran in
  and the phase now are among its ``phases`` (an operation that ends a phase thus ends the
  event for the operations of that phase after it);
* ``Stop``: checked before every call (the first included) while the run is not done; when its
  trigger fires it writes a checkpoint and ends the loop with its state ("stopped",
  "paused"), or raises (``RunInterrupted``).

The order in which they run is the order of the lists ``_Protocol._operations`` builds.
"""

from __future__ import annotations

import os
import time as _time
from collections.abc import Callable
from typing import NamedTuple, Protocol

from .validate import check_state

_PHASES = ("relax", "drive", "done")
_RUNNING = ("relax", "drive")


class Position(NamedTuple):
    """Where a run stands: the phase's index in ``_PHASES`` and the units done in the phase;
    ordered as the run goes."""

    phase: int
    done: int


class Trigger(Protocol):
    def next(self, pos: Position) -> int | None:
        """The first position of the phase after ``pos.done`` where it fires (None: none)."""

    def __call__(self, pos: Position) -> bool:
        """Whether it fires at ``pos``."""


class Always:
    """Fires at every event."""

    def next(self, pos: Position) -> None:
        return None

    def __call__(self, pos: Position) -> bool:
        return True


class Periodic:
    """Fires every ``stride`` units of the phase (steps or load steps), at fixed positions."""

    def __init__(self, stride: int):
        self.stride = int(stride)

    def next(self, pos: Position) -> int:
        return (pos.done // self.stride + 1) * self.stride

    def __call__(self, pos: Position) -> bool:
        return pos.done % self.stride == 0


class At:
    """Fires once the run has reached ``target`` (a ``Position``; any later phase too). Its next
    position is ``target`` moved onto ``grid`` (a callable: the first position at or after a
    given one where a call may end; ``Driver.on_grid``), so that a call ends where the run
    would land anyway."""

    def __init__(self, target: Position, grid: Callable[[int], int] | None = None):
        self.target, self.grid = target, grid

    def next(self, pos: Position) -> int | None:
        if pos.phase != self.target.phase:
            return None
        done = max(self.target.done, pos.done + 1)
        return done if self.grid is None else self.grid(done)

    def __call__(self, pos: Position) -> bool:
        return pos >= self.target


class WallClock:
    """Fires once ``seconds`` of wall clock (the monotonic clock) have passed since ``since()``."""

    def __init__(self, seconds: float, since: Callable[[], float]):
        self.seconds, self.since = seconds, since

    def next(self, pos: Position) -> None:
        return None

    def __call__(self, pos: Position) -> bool:
        return _time.monotonic() - self.since() >= self.seconds


class When:
    """Fires whenever ``predicate()`` holds (a deadline, a file, a signal)."""

    def __init__(self, predicate: Callable[[], bool]):
        self.predicate = predicate

    def next(self, pos: Position) -> None:
        return None

    def __call__(self, pos: Position) -> bool:
        return bool(self.predicate())


# -- after a call ------------------------------------------------------------------------------
class Operation:
    """Runs after a call of the driver when ``trigger`` fires (in ``phases``); ``out`` is the
    call's output (``Driver.advance``)."""

    phases: tuple[str, ...] = _RUNNING
    trigger: Trigger = Always()

    def run(self, proto, out) -> None:
        raise NotImplementedError


class Record(Operation):
    """The recorder: buffers each call's output (``Driver.record``)."""

    def run(self, proto, out) -> None:
        proto.driver.record(proto.rec, out)


class Validate(Operation):
    """The full validator (``check_state``) every ``every`` units of either phase."""

    def __init__(self, every: int):
        self.trigger = Periodic(every)

    def run(self, proto, out) -> None:
        check_state(proto.sim)


class Progress(Operation):
    """``fn(phase, done, total, info)``, after every call (``Driver.progress_values``)."""

    def __init__(self, fn):
        self.fn = fn

    def run(self, proto, out) -> None:
        d = proto.driver
        self.fn(proto.phase, d.done, d.total, d.progress_values())


class EndOfPhase(Operation):
    """At the driver's ``total``: the relaxation hands over to the driving, the driving ends
    (``_Protocol.end_phase``)."""

    def __init__(self, proto):
        self.proto = proto

    @property
    def trigger(self) -> At:
        p = self.proto
        return At(Position(_PHASES.index(p.phase), p.driver.total))

    def run(self, proto, out) -> None:
        proto.end_phase()


class SteadyStop(Operation):
    """Ends the driving once steady long enough (``_Protocol.steady_enough``), checked every
    ``stride`` units (a loading length), at fixed positions, so that the end does not depend on
    how the run was cut into calls."""

    phases = ("drive",)

    def __init__(self, stride: int):
        self.trigger = Periodic(stride)

    def run(self, proto, out) -> None:
        if proto.steady_enough():
            proto.finish_drive()


class Snapshot(Operation):
    """A snapshot of the tissue every ``stride`` units of the driving."""

    phases = ("drive",)

    def __init__(self, stride: int):
        self.trigger = Periodic(stride)

    def run(self, proto, out) -> None:
        proto.rec.snapshot(proto.sim.tissue, proto.time)


class Checkpointer(Operation):
    """A checkpoint (output flushed first) once ``seconds`` of wall clock have passed since the
    last checkpoint of any kind."""

    phases = _PHASES

    def __init__(self, seconds: float, proto):
        self.trigger = WallClock(seconds, lambda: proto.last_checkpoint)

    def run(self, proto, out) -> None:
        proto.checkpoint()


class Flush(Operation):
    """The buffered output to the store, at most every ``recorder.FLUSH_SECONDS``."""

    phases = _PHASES

    def run(self, proto, out) -> None:
        proto.rec.flush()


# -- before a call -----------------------------------------------------------------------------
class Stop:
    """Checked before each call; when ``trigger`` fires, ``run`` writes a checkpoint and returns
    the state the loop ends with. Between calls is where every checkpoint is written: a run
    continued from one resumes bit for bit."""

    phases: tuple[str, ...] = _RUNNING
    trigger: Trigger

    def run(self, proto) -> str:
        raise NotImplementedError


class Interrupt(Stop):
    """SIGINT or SIGTERM arrived: checkpoint "interrupted" and raise ``RunInterrupted``."""

    def __init__(self, proto):
        self.trigger = When(lambda: proto._signal is not None)

    def run(self, proto) -> str:
        return proto.interrupt()  # raises


class StopAt(Stop):
    """``stop_at``: the run reached ``target`` (a ``Position``; the call before ends on the
    driver's grid at or after it)."""

    def __init__(self, target: Position, proto):
        self.trigger = At(target, lambda done: proto.driver.on_grid(done))

    def run(self, proto) -> str:
        from .rundir import resume_command

        proto.checkpoint("stopped", f"stopped at t = {proto.time:.6g} as asked; continue with "
                                    f"'{resume_command(proto.out)}'")
        return "stopped"


class Deadline(Stop):
    """A sweep's wall-clock budget: ``deadline`` in seconds since the epoch (``time.time()``,
    not the monotonic clock: it is set by the sweep's driver and read by workers on other
    nodes)."""

    def __init__(self, deadline: float):
        self.trigger = When(lambda: _time.time() >= deadline)

    def run(self, proto) -> str:
        proto.checkpoint("paused", f"paused at the wall-clock budget at t = {proto.time:.6g}; continue "
                                   "with the same command")
        return "paused"


class PauseFile(Stop):
    """A file whose appearance pauses the run: how an interrupted sweep stops runs that execute
    in worker threads (no signal reaches them) or on other nodes."""

    def __init__(self, path: str):
        self.trigger = When(lambda: os.path.exists(path))

    def run(self, proto) -> str:
        proto.checkpoint("paused", f"paused at t = {proto.time:.6g}: the sweep was interrupted; continue "
                                   "with the same command")
        return "paused"

"""Checkpoints: the complete state of a run, written atomically so that a run can resume.

A checkpoint is one ``numpy.savez`` file, ``checkpoint.npz`` in the run directory, holding

* the ``Simulation`` state (``Simulation.get_state``): the tissue arrays (vertices, topology,
  polarity, traction), ``step``, the T1/refusal ``counters``, the avalanche ``tracker`` and
  ``bl_prev``, ``fparams`` and ``record_stride``;
* ``meta``, a JSON string: the protocol's progress (``phase`` 'relax' / 'drive' / 'done',
  ``done`` steps of that phase, ``relax_t1``), the rows of each store group written so far
  (``rows``), the resolved configuration, the package version and the wall time spent.

The series, events, bond lengths and snapshots so far are the first ``rows`` rows of the
store's groups: the runner flushes its buffers to the store just before a checkpoint, and a
resume truncates each group back to those rows. The engine draws random numbers only to build
the initial tissue (from the seed), so no generator state is needed beyond the arrays.

Writing: temporary file, ``fsync``, the current checkpoint renamed to ``checkpoint.prev.npz``,
the new one renamed into place, ``fsync`` of the directory. A kill at any moment leaves at
least one complete checkpoint; ``load`` falls back to the previous one if the newest cannot
be read.
"""

from __future__ import annotations

import json
import os
import zipfile
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from ..errors import RunStoreError

CHECKPOINT_FILE = "checkpoint.npz"
PREVIOUS_FILE = "checkpoint.prev.npz"
#: Layout version of the checkpoint file.
CHECKPOINT_FORMAT = 1


class CheckpointError(RunStoreError):
    """A checkpoint is missing a field, truncated or corrupt."""


@dataclass
class Checkpoint:
    """A run's state at a step boundary.

    ``state``: the ``Simulation.get_state()`` arrays; ``phase``: 'relax', 'drive' or 'done';
    ``done``: steps done in that phase; ``relax_t1``: T1s of the relaxation (0 while relaxing);
    ``rows``: rows of each store group consistent with this state; ``config``: the resolved
    configuration (dict); ``wall_seconds``: wall time spent so far; ``version``: vertexflow.
    """

    state: dict[str, np.ndarray]
    phase: str
    done: int
    relax_t1: int
    rows: dict[str, int]
    config: dict
    wall_seconds: float = 0.0
    version: str = ""
    path: Path | None = field(default=None, compare=False)

    @property
    def time(self) -> float:
        """Time of the state (negative during the relaxation, which ends at 0)."""
        dt = float(self.config["dt"])
        if self.phase == "relax":
            return -float(self.config["relax"]) + self.done * dt
        return int(self.state["step"]) * dt


def _fsync_dir(path: Path) -> None:
    try:
        fd = os.open(path, os.O_RDONLY)
    except OSError:
        return
    try:
        os.fsync(fd)
    except OSError:
        pass
    finally:
        os.close(fd)


def save(run_dir: Path, ckpt: Checkpoint) -> Path:
    """Write ``ckpt`` atomically as ``run_dir/checkpoint.npz`` (the previous one kept as .prev)."""
    run_dir = Path(run_dir)
    meta = {"format": CHECKPOINT_FORMAT, "phase": ckpt.phase, "done": int(ckpt.done),
            "relax_t1": int(ckpt.relax_t1), "rows": {k: int(v) for k, v in ckpt.rows.items()},
            "config": ckpt.config, "wall_seconds": float(ckpt.wall_seconds), "version": ckpt.version}
    arrays = {f"state/{k}": v for k, v in ckpt.state.items()}
    arrays["meta"] = np.array(json.dumps(meta))
    final = run_dir / CHECKPOINT_FILE
    tmp = run_dir / (CHECKPOINT_FILE + ".tmp")
    with open(tmp, "wb") as f:
        np.savez(f, **arrays)
        f.flush()
        os.fsync(f.fileno())
    if final.exists():
        os.replace(final, run_dir / PREVIOUS_FILE)
    os.replace(tmp, final)
    _fsync_dir(run_dir)
    return final


def _read(path: Path) -> Checkpoint:
    try:
        with np.load(path, allow_pickle=False) as z:
            data = {k: z[k] for k in z.files}
    except (OSError, ValueError, EOFError, zipfile.BadZipFile, KeyError) as err:
        raise CheckpointError(f"checkpoint {path} cannot be read ({type(err).__name__}: {err}); "
                              "it is truncated or corrupt") from None
    if "meta" not in data:
        raise CheckpointError(f"checkpoint {path} has no 'meta' record; it is not a vertexflow checkpoint")
    try:
        meta = json.loads(str(data.pop("meta")))
    except json.JSONDecodeError as err:
        raise CheckpointError(f"checkpoint {path}: its 'meta' record is corrupt ({err})") from None
    fmt = meta.get("format")
    if fmt != CHECKPOINT_FORMAT:
        raise CheckpointError(f"checkpoint {path} has format {fmt!r}; this vertexflow reads format "
                              f"{CHECKPOINT_FORMAT}")
    missing = [k for k in ("phase", "done", "relax_t1", "rows", "config") if k not in meta]
    if missing:
        raise CheckpointError(f"checkpoint {path} lacks {', '.join(missing)}")
    if meta["phase"] not in ("relax", "drive", "done"):
        raise CheckpointError(f"checkpoint {path} has an unknown phase {meta['phase']!r}")
    state = {k.removeprefix("state/"): v for k, v in data.items() if k.startswith("state/")}
    return Checkpoint(state, meta["phase"], int(meta["done"]), int(meta["relax_t1"]),
                      {k: int(v) for k, v in meta["rows"].items()}, meta["config"],
                      float(meta.get("wall_seconds", 0.0)), str(meta.get("version", "")), path)


def load(run_dir: Path) -> Checkpoint | None:
    """The newest readable checkpoint of ``run_dir``; ``None`` if there is none at all.

    Falls back to ``checkpoint.prev.npz`` when the newest is missing or unreadable; raises
    ``CheckpointError`` (naming both) when checkpoints exist but none can be read.
    """
    run_dir = Path(run_dir)
    errors = []
    for name in (CHECKPOINT_FILE, PREVIOUS_FILE):
        path = run_dir / name
        if not path.is_file():
            continue
        try:
            return _read(path)
        except CheckpointError as err:
            errors.append(str(err))
    if errors:
        raise CheckpointError("; ".join(errors) + ": the run cannot be resumed (start it again with --force)")
    return None

"""The recorder of a run: buffers the output of each call of the dynamics (or each load step)
and appends it to the store (``io.StoreWriter``) every ``FLUSH_SECONDS`` of wall clock, before
every snapshot and before every checkpoint, so store and checkpoint always agree.
"""

from __future__ import annotations

import time as _time
from pathlib import Path

import numpy as np

from ..errors import RunStoreError
from .io import (STORE, StoreWriter, _read_rows, bond_length_dataset, events_dataset, load_steps_dataset,
                 series_dataset, snapshot_dataset)
from ..schema import LOAD_STEP_VARS, LOADING_COLUMNS, SERIES_VARS

#: Wall-clock seconds between writes of the buffered output to the store.
FLUSH_SECONDS = 10.0
#: The loading columns of a series row (v t and F; in the sheared box gamma_drive and sigma),
#: which the steady-state rule keeps.
_VT_F = LOADING_COLUMNS


class Recorder:
    """Buffers the output of the phases and appends it to the store now and then; ``columns``
    and ``load_columns``: the names of a series row's and a load-step row's columns
    (``schema.SERIES_VARS`` and ``LOAD_STEP_VARS``, or their shear twins); ``time_units``: of the
    series' clock when it is no time."""

    def __init__(self, out: Path, dt: float, rows: dict[str, int] | None = None,
                 columns: tuple[str, ...] = SERIES_VARS, load_columns: tuple[str, ...] = LOAD_STEP_VARS,
                 time_units: str | None = None):
        self.columns, self.load_columns, self.time_units = columns, load_columns, time_units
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
            x, y = self.columns[_VT_F]
            self.trace.append(np.stack([np.asarray(ds[x]), np.asarray(ds[y])], axis=1))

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
                self.writer.append(group, series_dataset(np.concatenate(self.pending[group]), self.columns,
                                                               self.time_units if group == "series" else None),
                                   "time")
        if self.pending["load_steps"]:
            self.writer.append("load_steps", load_steps_dataset(np.concatenate(self.pending["load_steps"]),
                                                                self.load_columns), "load_step")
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

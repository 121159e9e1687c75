"""Run directories: what a run writes and how it is read back.

A run directory holds

* ``config.toml``: ``[config]`` the fully resolved ``RunConfig``; ``[provenance]`` the package
  version, seed, library versions and creation time;
* ``status.toml``: rewritten at every checkpoint and when the run stops: ``finished``,
  ``state`` ('running', 'finished', 'stopped', 'interrupted', 'unstable', 'failed'),
  ``reason`` (why it stopped), phase, step counts, T1 and refusal totals, wall time, the
  checkpoint's time and ``[status.rows]``, the rows of each store group that belong to the run
  (a killed process may have appended more; readers and resume ignore those);
* ``checkpoint.npz`` (and ``checkpoint.prev.npz``): the full state, see ``vertexflow.runs.checkpoint``;
* ``run.lock``: present while a process writes the directory (its PID and host);
* ``run.zarr``: a Zarr store with the xarray groups
  ``series`` (coord ``time``; float64 ``vt``, ``F``, ``W``, ``n_t1``, ``mean_speed``),
  ``relax`` (the same for the passive relaxation, ``time`` from ``-relax`` to 0),
  ``events`` (one row per T1: ``time``, ``step``, ``bond``, ``cell_P``, ``cell_Q``, ``cell_A``,
  ``cell_B``, ``phase`` 0 relax / 1 driving),
  ``bond_lengths`` (float32 ``length`` (sample, bond), coord ``time``: all bond lengths at the
  end of every decrease of F on the recording grid; for a quasistatic run, at rest after every
  avalanche), ``load_steps`` (quasistatic runs only: one row per load step, coord ``time`` the
  relaxation clock at its end; ``D``, ``F_before``, ``F_after``, ``n_t1``, ``relax_time``,
  ``residual``, ``converged``; their ``series`` has one row per load step, ``vt`` = D) and
  ``snapshots`` (full states: ``vertices``, ``cell_vertices``, ``cell_sides``, ``vertex_cells``,
  ``bonds``, ``vertex_bonds``, ``polarity``, ``traction`` along dim ``snapshot``, coord ``time``).
"""

from __future__ import annotations

import errno
import os
import shutil
import socket
import tomllib
import warnings
from datetime import datetime, timezone
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import pandas as pd
import xarray as xr

from ..errors import RunLockedError, RunStoreError
from ..engine.geometry import geometry_from_config
from ..engine.mesh import Tissue
from ..schema import (EVENT_COLS, EVENT_PHASES, EVENT_TABLE_COLS, GROUPS, LOAD_STEP_UNITS, LOAD_STEP_VARS,
                     SERIES_UNITS, SERIES_VARS, SHEAR_LOAD_STEP_UNITS, SHEAR_LOAD_STEP_VARS, SHEAR_SERIES_UNITS,
                     SHEAR_SERIES_VARS, SNAPSHOT_FIELDS, series_vars)

STORE = "run.zarr"
CONFIG_FILE = "config.toml"
STATUS_FILE = "status.toml"
LOCK_FILE = "run.lock"

#: Bytes per chunk aimed at along a group's growing dimension (snapshots: one per chunk).
CHUNK_BYTES = 1 << 19


__all__ = ["Run", "RunStoreError", "StoreWriter", "open_run"]


class StoreWriter:
    """Appends xarray datasets to the groups of a run's Zarr store, counting the rows.

    ``rows[group]`` is the number of rows (along the group's dimension in ``GROUPS``) written.
    """

    def __init__(self, run_dir: Path):
        self.path = Path(run_dir) / STORE
        self.rows: dict[str, int] = {g: 0 for g in GROUPS}

    def append(self, group: str, ds: xr.Dataset, dim: str) -> None:
        """Append ``ds`` along ``dim`` to ``group`` (created on first use)."""
        n = ds.sizes.get(dim, 0)
        if n == 0:
            return
        try:
            with warnings.catch_warnings():
                warnings.simplefilter("ignore")
                if self.rows[group] > 0:
                    ds.to_zarr(self.path, group=group, mode="a", append_dim=dim, consolidated=False)
                else:
                    # Chunks sized once for the whole run (appends inherit them), not by the first write.
                    ds.to_zarr(self.path, group=group, mode="w", consolidated=False,
                               encoding={k: {"chunks": _chunks(ds[k], dim)} for k in ds.variables})
        except Exception as err:  # zarr and the file system raise many types
            raise RunStoreError(f"cannot append to group '{group}' of {self.path} ({type(err).__name__}: "
                                f"{err}); the store is corrupt or the disk is full") from None
        self.rows[group] += n

    def restore(self, rows: dict[str, int]) -> None:
        """Cut every group back to ``rows`` (what a checkpoint saw), for appending after it.

        Rows a killed process appended after its last checkpoint are dropped; a group with 0
        rows is removed. Raises ``RunStoreError`` if a group has fewer rows than asked for or
        cannot be opened.
        """
        import zarr

        for group in GROUPS:
            want = int(rows.get(group, 0))
            gpath = self.path / group
            if want == 0:
                if gpath.exists():
                    shutil.rmtree(gpath)
                self.rows[group] = 0
                continue
            try:
                with warnings.catch_warnings():
                    warnings.simplefilter("ignore")
                    zg = zarr.open_group(str(self.path), mode="r+", path=group)
                    arrays = list(zg.arrays())
                    dim = GROUPS[group]
                    for name, arr in arrays:
                        dims = _dims(arr)
                        if not dims or dims[0] != dim:
                            continue
                        have = arr.shape[0]
                        if have < want:
                            raise RunStoreError(f"group '{group}' of {self.path} holds {have} rows of '{name}' but "
                                                f"the checkpoint counts {want}: the store is truncated")
                        if have > want:
                            arr.resize((want,) + tuple(arr.shape[1:]))
                        _verify(arr)
            except RunStoreError:
                raise
            except Exception as err:  # zarr raises several types for a damaged store
                raise RunStoreError(f"group '{group}' of {self.path} cannot be opened for resuming "
                                    f"({type(err).__name__}: {err}); the store is corrupt") from None
            if not arrays:
                raise RunStoreError(f"group '{group}' of {self.path} is empty but the checkpoint counts {want} "
                                    "rows: the store is truncated")
            self.rows[group] = want


def _verify(arr) -> None:
    """Read ``arr`` chunk row by chunk row, so that a damaged chunk raises here, not later."""
    step = arr.chunks[0] if arr.ndim else 1
    for start in range(0, arr.shape[0] if arr.ndim else 1, max(1, step)):
        arr[start:start + step] if arr.ndim else arr[()]


def _chunks(da: xr.DataArray, dim: str) -> tuple:
    shape = tuple(da.shape)
    if not shape or da.dims[0] != dim:
        return shape
    if dim == "snapshot":
        return (1,) + shape[1:]
    row = max(1, int(np.prod(shape[1:], dtype=np.int64)) * da.dtype.itemsize)
    return (max(1, CHUNK_BYTES // row),) + shape[1:]


def _dims(arr) -> tuple:
    names = getattr(arr.metadata, "dimension_names", None)
    if names:
        return tuple(names)
    return tuple(arr.attrs.get("_ARRAY_DIMENSIONS", ()))


class RunLock:
    """Exclusive right to write a run directory: ``run.lock``, held with ``flock``.

    The file records the PID, host and start time of the writer. The operating system drops
    the ``flock`` when the process dies (``kill -9`` included), so a lock left by a dead
    process is taken over; ``stale`` then describes the dead writer. ``release()`` removes it.
    """

    def __init__(self, run_dir: Path):
        self.path = Path(run_dir) / LOCK_FILE
        self.stale: str | None = None
        self._fd: int | None = None

    def acquire(self) -> "RunLock":
        import fcntl

        for _ in range(20):
            fd = os.open(self.path, os.O_RDWR | os.O_CREAT, 0o644)
            try:
                fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
            except OSError as err:
                os.close(fd)
                if err.errno in (errno.EAGAIN, errno.EACCES, errno.EWOULDBLOCK):
                    raise RunLockedError(f"{self.path.parent} is being written by another process "
                                         f"({_describe_lock(self.path)}); wait for it to finish or stop it") from None
                # No flock on this file system: fall back to the recorded PID.
                return self._acquire_by_pid()
            try:
                same = os.stat(self.path).st_ino == os.fstat(fd).st_ino
            except FileNotFoundError:
                same = False
            if not same:  # the previous holder removed the file between our open and flock
                os.close(fd)
                continue
            self._fd = fd
            previous = os.read(fd, 4096).decode(errors="replace").strip()
            if previous:
                self.stale = f"a stale lock ({_describe_lock(self.path, previous)}) whose process is gone"
            self._write(fd)
            return self
        raise RunLockedError(f"could not lock {self.path}: it keeps changing under us")

    def _acquire_by_pid(self) -> "RunLock":
        try:
            fd = os.open(self.path, os.O_RDWR | os.O_CREAT | os.O_EXCL, 0o644)
        except FileExistsError:
            info = _lock_info(self.path.read_text(errors="replace"))
            if info.get("host") == socket.gethostname() and not _pid_alive(info.get("pid")):
                self.stale = f"a stale lock ({_describe_lock(self.path)}) whose process is gone"
                self.path.unlink(missing_ok=True)
                fd = os.open(self.path, os.O_RDWR | os.O_CREAT | os.O_EXCL, 0o644)
            else:
                raise RunLockedError(f"{self.path.parent} is locked ({_describe_lock(self.path)}); if that "
                                     f"process is gone, delete {self.path}") from None
        self._fd = fd
        self._write(fd)
        return self

    def _write(self, fd: int) -> None:
        text = (f"pid = {os.getpid()}\nhost = \"{socket.gethostname()}\"\n"
                f"started = \"{datetime.now(timezone.utc).isoformat(timespec='seconds')}\"\n")
        os.ftruncate(fd, 0)
        os.lseek(fd, 0, os.SEEK_SET)
        os.write(fd, text.encode())
        os.fsync(fd)

    def release(self) -> None:
        if self._fd is None:
            return
        try:
            self.path.unlink(missing_ok=True)
        finally:
            os.close(self._fd)
            self._fd = None

    def __enter__(self) -> "RunLock":
        return self.acquire()

    def __exit__(self, *exc) -> None:
        self.release()


def _lock_info(text: str) -> dict:
    try:
        return tomllib.loads(text)
    except tomllib.TOMLDecodeError:
        return {}


def _describe_lock(path: Path, text: str | None = None) -> str:
    if text is None:
        try:
            text = path.read_text(errors="replace")
        except OSError:
            text = ""
    info = _lock_info(text)
    if not info:
        return f"lock file {path.name}"
    return f"PID {info.get('pid', '?')} on host {info.get('host', '?')}, since {info.get('started', '?')}"


def _pid_alive(pid) -> bool:
    if not isinstance(pid, int) or pid <= 0:
        return False
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:
        return True
    return True


def read_status(path: Path) -> dict:
    """The ``[status]`` table of ``path/status.toml`` ({} if absent or unreadable)."""
    f = Path(path) / STATUS_FILE
    try:
        return tomllib.loads(f.read_text()).get("status", {})
    except (OSError, tomllib.TOMLDecodeError, UnicodeDecodeError):
        return {}


def series_dataset(rows: np.ndarray, columns: tuple[str, ...] = SERIES_VARS,
                   time_units: str | None = None) -> xr.Dataset:
    """Dataset of series rows (n, len(columns)) ordered as ``columns``: ``schema.SERIES_VARS``
    (traction) or ``schema.SHEAR_SERIES_VARS`` (the sheared box); ``time_units`` for a clock
    that is no time (quasistatic shear counts FIRE steps)."""
    data = {name: ("time", rows[:, k].astype(np.float64)) for k, name in enumerate(columns) if name != "time"}
    ds = xr.Dataset(data, coords={"time": rows[:, 0].astype(np.float64)})
    units = SHEAR_SERIES_UNITS if columns == SHEAR_SERIES_VARS else SERIES_UNITS
    for k in columns:
        ds[k].attrs["units"] = units[k]
    if time_units is not None:
        ds["time"].attrs["units"] = time_units
    return ds


def load_steps_dataset(rows: np.ndarray, columns: tuple[str, ...] = LOAD_STEP_VARS) -> xr.Dataset:
    """Dataset of quasistatic load-step rows (n, 8): the run clock at the end of each step, then
    ``columns`` (``schema.LOAD_STEP_VARS``, or ``SHEAR_LOAD_STEP_VARS`` in the sheared box)."""
    counts = ("n_t1", "relax_steps")
    data = {name: ("load_step", rows[:, k + 1].astype(np.int64 if name in counts else
                                                     bool if name == "converged" else np.float64))
            for k, name in enumerate(columns)}
    ds = xr.Dataset(data, coords={"time": ("load_step", rows[:, 0].astype(np.float64))})
    units = SHEAR_LOAD_STEP_UNITS if columns == SHEAR_LOAD_STEP_VARS else LOAD_STEP_UNITS
    for k, u in units.items():
        ds[k].attrs["units"] = u
    return ds


def events_dataset(events: np.ndarray, dt: float, time_offset: float, phase: int,
                   times: np.ndarray | None = None) -> xr.Dataset:
    """Dataset of T1 event rows (k, 6) ``(step, bond, P, Q, A, B)``; a flip in step s is at (s+1) dt
    (or at ``times`` (k,), when the steps were not all ``dt``)."""
    data = {name: ("event", events[:, k].astype(np.int64)) for k, name in enumerate(EVENT_COLS)}
    data["time"] = ("event", (events[:, 0] + 1) * dt + time_offset if times is None else np.asarray(times, float))
    data["phase"] = ("event", np.full(len(events), phase, dtype=np.int8))
    return xr.Dataset(data)


def bond_length_dataset(lengths: np.ndarray, steps: np.ndarray, dt: float) -> xr.Dataset:
    return xr.Dataset({"length": (("sample", "bond"), lengths.astype(np.float32))},
                      coords={"time": ("sample", steps * dt)})


#: Prefix of the snapshot variables that record the tissue's space (``Space.field_data``: a
#: sheared box's strain changes as the run goes; the configuration alone gives its size).
SPACE_PREFIX = "space_"


def snapshot_dataset(tissue: Tissue, time: float) -> xr.Dataset:
    data = {k: (("snapshot",) + dims, np.asarray(getattr(tissue, k))[None]) for k, dims in SNAPSHOT_FIELDS.items()}
    for k, v in tissue.geometry.field_data().items():
        name = SPACE_PREFIX + k
        data[name] = (("snapshot", name + "_n"), np.asarray(v, np.float64).reshape(1, -1))
    return xr.Dataset(data, coords={"time": ("snapshot", np.array([time]))})


def snapshot_space(snap, space):
    """The space of the snapshot ``snap`` (one snapshot of the group): ``space`` (the space of
    the run's configuration) as the snapshot recorded it, or ``space`` itself for a snapshot of a
    version that recorded none."""
    fields = {str(k)[len(SPACE_PREFIX):]: snap[k].values for k in snap.data_vars if str(k).startswith(SPACE_PREFIX)}
    return space_from_fields(space, fields)


def space_from_fields(space, fields: dict):
    """``space`` as the recorded ``fields`` (``Space.field_data`` by name) give it; ``space``
    itself when there are none."""
    if not fields:
        return space

    def field(name: str, size: int) -> np.ndarray:
        values = np.asarray(fields[name], np.float64).ravel() if name in fields else np.zeros(0)
        if values.size != size:
            raise RunStoreError(f"the snapshot's space field {name!r} holds {values.size} values, not {size}")
        return values

    return type(space).from_field_data(field)


def write_toml(path: Path, data: dict[str, Any]) -> None:
    import tomli_w

    def clean(d):
        return {k: (clean(v) if isinstance(v, dict) else v) for k, v in d.items() if v is not None}

    tmp = Path(str(path) + ".tmp")
    with open(tmp, "w") as f:
        f.write(tomli_w.dumps(clean(data)))
        f.flush()
        os.fsync(f.fileno())
    tmp.replace(path)


@dataclass
class Run:
    """A run read back from its directory (see the module docstring for the layout).

    Attributes: ``path``, ``config`` (dict of the resolved configuration), ``provenance``,
    ``status`` (dict: the whole status.toml, ``status["status"]["state"]`` says whether the run
    is running, finished or why it stopped), ``series`` (xarray.Dataset of the driving phase),
    ``relax`` (the relaxation's series), ``events`` (pandas.DataFrame of T1s),
    ``bond_lengths`` (xarray.DataArray (sample, bond) float32), ``load_steps`` (xarray.Dataset
    of a quasistatic run's load steps, None for a driven run), ``n_snapshots`` and
    ``snapshot_times``. ``state(i)`` returns snapshot i as a ``Tissue``.
    """

    path: Path
    config: dict
    provenance: dict
    status: dict
    series: xr.Dataset
    relax: xr.Dataset
    events: pd.DataFrame
    bond_lengths: xr.DataArray
    _snapshots: xr.Dataset | None = field(repr=False, default=None)
    load_steps: xr.Dataset | None = None

    def __repr__(self) -> str:
        """One line: where the run is, what it is and how far it got, never its data."""
        c = self.config
        drive = (f"delta={c.get('delta', '?'):g}" if self.quasistatic and isinstance(c.get("delta"), (int, float))
                 else f"v={c['v']:g}" if isinstance(c.get("v"), (int, float)) else "v=?")
        st = (self.status or {}).get("status", {})
        state = "finished" if st.get("finished") else str(st.get("state") or "state unknown")
        samples = int(self.series.sizes.get("time", 0)) if self.series is not None else 0
        parts = [f"N={c.get('n_cells', '?')} {c.get('geometry', 'sphere')} {drive}", state,
                 f"{samples} samples", f"{0 if self.events is None else len(self.events)} T1s"]
        if self.load_steps is not None:
            parts.append(f"{int(self.load_steps.sizes.get('load_step', 0))} load steps")
        return f"<Run {self.path}: " + ", ".join(parts) + ">"

    @property
    def quasistatic(self) -> bool:
        """Whether the run was driven quasistatically (``driver = "quasistatic"``)."""
        return self.config.get("driver", "driven") == "quasistatic"

    @property
    def n_snapshots(self) -> int:
        return 0 if self._snapshots is None else int(self._snapshots.sizes["snapshot"])

    @property
    def snapshot_times(self) -> np.ndarray:
        return np.array([]) if self._snapshots is None else self._snapshots["time"].values

    def state(self, i: int) -> Tissue:
        """Snapshot ``i`` (0: start of driving, -1: the last) as a ``Tissue``."""
        n = self.n_snapshots
        if not -n <= i < n:
            raise IndexError(f"snapshot index {i} out of range for {n} snapshots")
        snap = self._snapshots.isel(snapshot=i)
        arrays = {k: np.ascontiguousarray(snap[k].values) for k in SNAPSHOT_FIELDS}
        for k in ("cell_vertices", "cell_sides", "vertex_cells", "bonds", "vertex_bonds"):
            arrays[k] = arrays[k].astype(np.int32)
        geometry = snapshot_space(snap, geometry_from_config(self.config.get("geometry", "sphere"),
                                                             int(self.config["n_cells"])))
        return Tissue(geometry=geometry, Lambda=float(self.config["Lambda"]),
                      meta={"time": float(snap["time"]), "seed": self.config.get("seed")}, **arrays)

    def plot_loading(self, ax=None, **kw):
        """F against v t on a matplotlib axis (see ``vertexflow.viz``)."""
        from ..viz import plot_loading

        return plot_loading(self, ax=ax, **kw)

    def plot_state(self, i: int = -1, ax=None, **kw):
        """Snapshot ``i`` rendered on a matplotlib axis (see ``vertexflow.viz``)."""
        from ..viz import plot_state

        return plot_state(self, i, ax=ax, **kw)


def _read_group(store: Path, group: str, rows: int | None = None):
    """The group as a loaded Dataset (None if absent); ``rows``: rows known to be complete.

    A process killed in the middle of an append can leave the variables of a group with
    different lengths, which xarray refuses to open; the complete ``rows`` rows are then read
    array by array.
    """
    try:
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            # In this thread, never through a distributed client: a run read inside a Dask
            # worker's task (a sweep writing a run's digest) would wait for a worker thread
            # that the task itself holds.
            return xr.open_zarr(store, group=group, consolidated=False).load(scheduler="synchronous")
    except (FileNotFoundError, KeyError):
        return None
    except Exception as err:  # zarr raises several types for a damaged store
        if "not found" in str(err).lower() or "nothing found" in str(err).lower():
            return None
        if rows is not None and "conflicting sizes" in str(err):
            if rows == 0:  # killed while appending the group's first complete row: none of it counts
                return None
            partial = _read_rows(store, group, rows)
            if partial is not None:
                return partial
        raise RunStoreError(f"group '{group}' of {store} cannot be read ({type(err).__name__}: {err}); "
                            "the store is truncated or corrupt") from None


def _read_rows(store: Path, group: str, rows: int):
    """The first ``rows`` rows of every array of ``group``, read with zarr; None if impossible."""
    import zarr

    dim = GROUPS[group]
    try:
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            zg = zarr.open_group(str(store), mode="r", path=group)
            data, coords = {}, {}
            for name, arr in zg.arrays():
                dims = _dims(arr)
                if not dims:
                    return None
                values = arr[:rows] if dims[0] == dim else arr[...]
                if dims[0] == dim and values.shape[0] < rows:
                    return None
                (coords if name in dims or name == "time" else data)[name] = (dims, np.asarray(values))
            return xr.Dataset(data, coords=coords)
    except Exception:  # the caller reports the store as corrupt
        return None


def open_run(path: str | Path) -> Run:
    """Open a run directory written by ``vertexflow run``.

    >>> run = open_run("runs/x")                     # doctest: +SKIP
    >>> run.series["F"].plot()                       # doctest: +SKIP
    """
    path = Path(path)
    cfg_path = path / CONFIG_FILE
    if not cfg_path.is_file():
        raise RunStoreError(f"{path} is not a run directory (no {CONFIG_FILE})")
    try:
        meta = tomllib.loads(cfg_path.read_text())
    except tomllib.TOMLDecodeError as err:
        raise RunStoreError(f"{cfg_path} is not valid TOML: {err}") from None
    if not isinstance(meta.get("config"), dict) or "n_cells" not in meta["config"]:
        raise RunStoreError(f"{cfg_path} has no [config] table with n_cells; it is not a run's config.toml")
    status = {}
    if (path / STATUS_FILE).is_file():
        try:
            status = tomllib.loads((path / STATUS_FILE).read_text())
        except (tomllib.TOMLDecodeError, UnicodeDecodeError):
            status = {}
    rows = status.get("status", {}).get("rows", {})
    store = path / STORE
    groups = {}
    for group, dim in GROUPS.items():
        want = int(rows.get(group, 0)) if isinstance(rows, dict) else 0
        ds = _read_group(store, group, want)
        have = 0 if ds is None else int(ds.sizes.get(dim, 0))
        if have < want:
            raise RunStoreError(f"group '{group}' of {store} holds {have} rows but status.toml records {want}: "
                                "the store is truncated or corrupt")
        if ds is not None and rows and have > want:
            # Rows appended after the last checkpoint by a process that was killed.
            ds = ds.isel({dim: slice(0, want)}) if want else None
        if ds is not None and "time" in ds.variables and not np.all(np.isfinite(ds["time"].values)):
            raise RunStoreError(f"group '{group}' of {store} has missing times (unwritten chunks): the store "
                                "is truncated or corrupt")
        groups[group] = ds
    series, relax, events, bl, snaps = (groups[g] for g in ("series", "relax", "events", "bond_lengths",
                                                            "snapshots"))
    cols = series_vars(meta["config"].get("geometry"))
    if series is None:
        series = series_dataset(np.zeros((0, len(cols))), cols)
    if relax is None:
        relax = series_dataset(np.zeros((0, len(cols))), cols)
    if events is None:
        ev = pd.DataFrame({k: pd.Series(dtype=np.int64) for k in EVENT_COLS})
        ev.insert(0, "time", pd.Series(dtype=np.float64))
        ev["phase"] = pd.Series(dtype=object)
    else:
        ev = events.to_dataframe().reset_index(drop=True)
        ev["phase"] = np.where(ev["phase"].values == 0, *EVENT_PHASES)
        ev = ev[list(EVENT_TABLE_COLS)]
    if bl is None:
        n_bonds = 3 * (int(meta["config"]["n_cells"]) - 2)
        bond_lengths = xr.DataArray(np.zeros((0, n_bonds), np.float32), dims=("sample", "bond"),
                                    coords={"time": ("sample", np.zeros(0))})
    else:
        bond_lengths = bl["length"]
    return Run(path, meta.get("config", {}), meta.get("provenance", {}), status, series, relax, ev,
               bond_lengths, snaps, groups["load_steps"])

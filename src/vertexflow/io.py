"""Run directories: what a run writes and how it is read back.

A run directory holds

* ``config.toml``: ``[config]`` the fully resolved ``RunConfig``; ``[provenance]`` the package
  version, seed, library versions and creation time;
* ``status.toml``: written when the run ends (finished or not), with step counts, T1 and
  refusal totals and wall time;
* ``run.zarr``: a Zarr store with the xarray groups
  ``series`` (coord ``time``; float64 ``vt``, ``F``, ``W``, ``n_t1``, ``mean_speed``),
  ``relax`` (the same for the passive relaxation, ``time`` from ``-relax`` to 0),
  ``events`` (one row per T1: ``time``, ``step``, ``bond``, ``cell_P``, ``cell_Q``, ``cell_A``,
  ``cell_B``, ``phase`` 0 relax / 1 driving),
  ``bond_lengths`` (float32 ``length`` (sample, bond), coord ``time``: all bond lengths at the
  end of every decrease of F on the recording grid) and
  ``snapshots`` (full states: ``vertices``, ``cell_vertices``, ``cell_sides``, ``vertex_cells``,
  ``bonds``, ``vertex_bonds``, ``polarity``, ``traction`` along dim ``snapshot``, coord ``time``).
"""

from __future__ import annotations

import tomllib
import warnings
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import pandas as pd
import xarray as xr

from .errors import VertexflowError
from .geometry import geometry_from_config
from .mesh import Tissue

STORE = "run.zarr"
CONFIG_FILE = "config.toml"
STATUS_FILE = "status.toml"

SNAPSHOT_FIELDS = {
    "vertices": ("vertex", "xyz"),
    "cell_vertices": ("cell", "slot"),
    "cell_sides": ("cell",),
    "vertex_cells": ("vertex", "three"),
    "bonds": ("bond", "end"),
    "vertex_bonds": ("vertex", "three"),
    "polarity": ("cell", "xyz"),
    "traction": ("cell",),
}


class RunStoreError(VertexflowError):
    """A run directory is missing, incomplete or corrupt."""


class StoreWriter:
    """Appends xarray datasets to the groups of a run's Zarr store."""

    def __init__(self, run_dir: Path):
        self.path = Path(run_dir) / STORE
        self._started: set[str] = set()

    def append(self, group: str, ds: xr.Dataset, dim: str) -> None:
        """Append ``ds`` along ``dim`` to ``group`` (created on first use)."""
        if ds.sizes.get(dim, 0) == 0:
            return
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            if group in self._started:
                ds.to_zarr(self.path, group=group, mode="a", append_dim=dim, consolidated=False)
            else:
                ds.to_zarr(self.path, group=group, mode="w", consolidated=False)
                self._started.add(group)


def series_dataset(rows: np.ndarray) -> xr.Dataset:
    """Dataset of series rows (n, 6) ordered as ``dynamics.SERIES_VARS``."""
    from .dynamics import SERIES_VARS

    data = {name: ("time", rows[:, k].astype(np.float64)) for k, name in enumerate(SERIES_VARS) if name != "time"}
    ds = xr.Dataset(data, coords={"time": rows[:, 0].astype(np.float64)})
    units = {"vt": "sqrt(A0)", "F": "K A0^(3/2)", "W": "K A0^2", "n_t1": "count",
             "mean_speed": "K A0^(3/2)/zeta"}
    for k, u in units.items():
        ds[k].attrs["units"] = u
    ds["time"].attrs["units"] = "zeta/(K A0)"
    return ds


def events_dataset(events: np.ndarray, dt: float, time_offset: float, phase: int) -> xr.Dataset:
    """Dataset of T1 event rows (k, 6) ``(step, bond, P, Q, A, B)``; a flip in step s is at (s+1) dt."""
    from .dynamics import EVENT_COLS

    data = {name: ("event", events[:, k].astype(np.int64)) for k, name in enumerate(EVENT_COLS)}
    data["time"] = ("event", (events[:, 0] + 1) * dt + time_offset)
    data["phase"] = ("event", np.full(len(events), phase, dtype=np.int8))
    return xr.Dataset(data)


def bond_length_dataset(lengths: np.ndarray, steps: np.ndarray, dt: float) -> xr.Dataset:
    return xr.Dataset({"length": (("sample", "bond"), lengths.astype(np.float32))},
                      coords={"time": ("sample", steps * dt)})


def snapshot_dataset(tissue: Tissue, time: float) -> xr.Dataset:
    data = {k: (("snapshot",) + dims, np.asarray(getattr(tissue, k))[None]) for k, dims in SNAPSHOT_FIELDS.items()}
    return xr.Dataset(data, coords={"time": ("snapshot", np.array([time]))})


def write_toml(path: Path, data: dict[str, Any]) -> None:
    import tomli_w

    def clean(d):
        return {k: (clean(v) if isinstance(v, dict) else v) for k, v in d.items() if v is not None}

    tmp = Path(str(path) + ".tmp")
    tmp.write_text(tomli_w.dumps(clean(data)))
    tmp.replace(path)


@dataclass
class Run:
    """A run read back from its directory (see the module docstring for the layout).

    Attributes: ``path``, ``config`` (dict of the resolved configuration), ``provenance``,
    ``status`` (dict; empty while running), ``series`` (xarray.Dataset of the driving phase),
    ``relax`` (the relaxation's series), ``events`` (pandas.DataFrame of T1s),
    ``bond_lengths`` (xarray.DataArray (sample, bond) float32), ``n_snapshots`` and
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
        geometry = geometry_from_config(self.config.get("geometry", "sphere"), int(self.config["n_cells"]))
        return Tissue(geometry=geometry, Lambda=float(self.config["Lambda"]),
                      meta={"time": float(snap["time"]), "seed": self.config.get("seed")}, **arrays)

    def plot_loading(self, ax=None, **kw):
        """F against v t on a matplotlib axis (see ``vertexflow.viz``)."""
        from .viz import plot_loading

        return plot_loading(self, ax=ax, **kw)

    def plot_state(self, i: int = -1, ax=None, **kw):
        """Snapshot ``i`` rendered on a matplotlib axis (see ``vertexflow.viz``)."""
        from .viz import plot_state

        return plot_state(self, i, ax=ax, **kw)


def _read_group(store: Path, group: str):
    try:
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            return xr.open_zarr(store, group=group, consolidated=False).load()
    except (FileNotFoundError, KeyError):
        return None
    except Exception as err:  # zarr raises several types for a damaged store
        if "not found" in str(err).lower() or "nothing found" in str(err).lower():
            return None
        raise RunStoreError(f"group '{group}' of {store} cannot be read ({type(err).__name__}: {err}); "
                            "the store is truncated or corrupt") from None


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
    status = {}
    if (path / STATUS_FILE).is_file():
        try:
            status = tomllib.loads((path / STATUS_FILE).read_text())
        except tomllib.TOMLDecodeError:
            status = {}
    store = path / STORE
    series = _read_group(store, "series")
    relax = _read_group(store, "relax")
    events = _read_group(store, "events")
    bl = _read_group(store, "bond_lengths")
    snaps = _read_group(store, "snapshots")
    if series is None:
        series = series_dataset(np.zeros((0, 6)))
    if relax is None:
        relax = series_dataset(np.zeros((0, 6)))
    if events is None:
        ev = pd.DataFrame({k: pd.Series(dtype=np.int64) for k in ("step", "bond", "cell_P", "cell_Q", "cell_A", "cell_B")})
        ev.insert(0, "time", pd.Series(dtype=np.float64))
        ev["phase"] = pd.Series(dtype=object)
    else:
        ev = events.to_dataframe().reset_index(drop=True)
        ev["phase"] = np.where(ev["phase"].values == 0, "relax", "drive")
        ev = ev[["time", "step", "bond", "cell_P", "cell_Q", "cell_A", "cell_B", "phase"]]
    if bl is None:
        n_bonds = 3 * (int(meta["config"]["n_cells"]) - 2)
        bond_lengths = xr.DataArray(np.zeros((0, n_bonds), np.float32), dims=("sample", "bond"),
                                    coords={"time": ("sample", np.zeros(0))})
    else:
        bond_lengths = bl["length"]
    return Run(path, meta.get("config", {}), meta.get("provenance", {}), status, series, relax, ev,
               bond_lengths, snaps)

"""The reference protocol: build a tissue, relax it passively, drive it, record everything.

    tissue  = sphere_tissue(N, seed)              # Voronoi cells, random polarities, f = 0
    relax   : `relax` time units, no traction, springs frozen, T1s on  -> group 'relax'
    t = 0   : snapshot 0, first sample
    drive   : until v t = `until`, sample every `record_every`, snapshot every `snapshot_every`
    end     : last snapshot, status.toml
"""

from __future__ import annotations

import platform
import shutil
import time as _time
from collections.abc import Callable
from datetime import datetime, timezone
from pathlib import Path

import numpy as np

from . import __version__
from .config import RunConfig
from .errors import VertexflowError
from .io import (CONFIG_FILE, STATUS_FILE, StoreWriter, bond_length_dataset, events_dataset,
                 series_dataset, snapshot_dataset, write_toml)
from .mesh import sphere_tissue
from .simulation import Simulation

#: Samples recorded during the relaxation (its own grid; it is not analysed for avalanches).
RELAX_SAMPLES = 200
#: Wall-clock seconds between writes of the buffered output to the store.
FLUSH_SECONDS = 10.0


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


def prepare_run_dir(out: Path, force: bool) -> None:
    """Create ``out``; refuse (``RunExistsError``) if it exists and is not empty, unless ``force``."""
    out = Path(out)
    if out.exists() and (not out.is_dir() or any(out.iterdir())):
        if not force:
            raise RunExistsError(f"{out} already exists and is not empty; choose another --out or pass --force "
                                 "to overwrite it")
        if out.is_dir():
            shutil.rmtree(out)
        else:
            out.unlink()
    out.mkdir(parents=True, exist_ok=True)


class _Recorder:
    """Buffers the output of the phases and appends it to the store now and then."""

    def __init__(self, out: Path, dt: float):
        self.writer = StoreWriter(out)
        self.dt = dt
        self.pending: dict[str, list] = {"series": [], "relax": [], "events": [], "bond_lengths": []}
        self.last_flush = _time.monotonic()

    def add(self, chunk, phase: str, time_offset: float) -> None:
        series = chunk.series.copy()
        series[:, 0] += time_offset
        self.pending["relax" if phase == "relax" else "series"].append(series)
        if len(chunk.events):
            self.pending["events"].append(events_dataset(chunk.events, self.dt, time_offset,
                                                         0 if phase == "relax" else 1))
        if len(chunk.bond_lengths):
            self.pending["bond_lengths"].append(bond_length_dataset(chunk.bond_lengths,
                                                                    chunk.bond_length_steps, self.dt))

    def flush(self, force: bool = False) -> None:
        if not force and _time.monotonic() - self.last_flush < FLUSH_SECONDS:
            return
        import xarray as xr

        for group in ("relax", "series"):
            if self.pending[group]:
                self.writer.append(group, series_dataset(np.concatenate(self.pending[group])), "time")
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


def run_simulation(config: RunConfig, out: str | Path, *, force: bool = False,
                   progress: ProgressFn | None = None) -> Path:
    """Run the reference protocol for ``config``, writing the run directory ``out``.

    ``progress(phase, steps_done, steps_total, info)`` is called now and then with ``info``
    holding the current ``vt``, ``F`` and ``n_t1``. Returns the run directory.
    """
    cfg = config.resolved()
    out = Path(out)
    prepare_run_dir(out, force)
    write_toml(out / CONFIG_FILE, {"config": cfg.model_dump(), "provenance": provenance(cfg)})
    t_wall = _time.monotonic()
    rec = _Recorder(out, cfg.dt)
    tissue = sphere_tissue(cfg.n_cells, cfg.seed, Lambda=cfg.Lambda)
    relax_steps = cfg.steps(cfg.relax)
    sim = Simulation(tissue, kappa=cfg.kappa, v=cfg.v, dt=cfg.dt, l_T1=cfg.l_T1,
                     t1_ratio=cfg.t1_ratio, record_stride=max(1, relax_steps // RELAX_SAMPLES))
    status = {"finished": False, "phase": "relax"}
    try:
        if relax_steps > 0:
            sim.record(active=False)
            _advance(sim, relax_steps, False, rec, "relax", -cfg.relax, progress)
        relax_t1 = int(sim.counters[0])
        # Driving starts the clock, the T1 count and the avalanche tracker afresh.
        sim.step = 0
        sim.counters[:] = 0
        sim.tracker[:] = (0.0, 0.0, -1.0)
        sim.record_stride = cfg.steps(cfg.record_every)
        status["phase"] = "drive"
        rec.snapshot(sim.tissue, 0.0)
        sim.record(active=True)
        drive_steps = cfg.steps(cfg.duration)
        snap_stride = cfg.steps(cfg.snapshot_every) if cfg.snapshot_every else 0
        done = 0
        while done < drive_steps:
            target = drive_steps
            if snap_stride:
                target = min(drive_steps, (done // snap_stride + 1) * snap_stride)
            _advance(sim, target - done, True, rec, "drive", 0.0, progress, done, drive_steps)
            done = target
            if done < drive_steps:
                rec.snapshot(sim.tissue, sim.time)
        rec.snapshot(sim.tissue, sim.time)
        status.update(finished=True, phase="done")
    finally:
        rec.flush(force=True)
        c = sim.counters
        status.update({
            "steps": int(sim.step), "time": float(sim.time),
            "t1_drive": int(c[0]) if status["phase"] != "relax" else 0,
            "t1_relax": int(relax_t1) if status["phase"] != "relax" else int(c[0]),
            "refused_three_sided": int(c[1]), "refused_neighbours": int(c[2]),
            "refused_max_sides": int(c[3]), "deferred": int(c[4]),
            "wall_seconds": round(_time.monotonic() - t_wall, 3),
        })
        write_toml(out / STATUS_FILE, {"status": status})
    return out


def _advance(sim, n_steps, active, rec, phase, time_offset, progress, done0=0, total=None):
    """Advance in chunks of about a quarter second, reporting progress between them."""
    total = n_steps if total is None else total
    chunk = 200
    done = 0
    while done < n_steps:
        k = min(chunk, n_steps - done)
        t0 = _time.perf_counter()
        out = sim.advance(k, active=active)
        el = _time.perf_counter() - t0
        rec.add(out, phase, time_offset)
        rec.flush()
        done += k
        if el > 0:
            chunk = int(np.clip(k * 0.25 / el, 50, 1_000_000))
        if progress is not None:
            t = sim.tissue
            progress(phase, done0 + done, total, {"vt": sim.fparams[4] * sim.time if active else 0.0,
                                                  "F": float(t.traction.mean()), "n_t1": int(sim.counters[0])})

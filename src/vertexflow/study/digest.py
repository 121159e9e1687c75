"""Study digests: everything the report and ``compare`` need of one run, and nothing more.

A finished (or torn) run of a study also writes ``<study>/digests/<run>.digest.npz``: a NumPy
archive of plain numeric arrays (read with ``allow_pickle=False``, so a digest received from
someone else is safe to open) and one JSON header, stored as bytes. It holds

* the header: the format and its version, the run's name, its resolved configuration and
  provenance, its status and stop cause, the censoring of a torn run, the steady-state onset
  and how it was chosen, the T1 count of the steady state, the SHA-256 of the run's outputs
  (``config.toml``, ``status.toml`` and every file of ``run.zarr``) and the SHA-256 of every
  array of the digest (``arrays_sha256``), which ``read_digest`` checks;
* the steady state at full resolution: ``F`` (float64, stored losslessly as byte planes of
  its differences, which compress to about half) on the recording grid (the times are whole
  multiples of ``record_every``, recorded as the first index), or the steady load steps of a
  quasistatic run;
* the bond lengths of the steady state counted per sample on the grid of
  ``analysis.pseudogap.EDGES`` (``BondHistogram``), and their times;
* a coarse loading curve (at most ``COARSE_POINTS`` points of the whole run) for the figures;
* the run's last snapshot and the cells of the T1s since the one before (the tissue figure).

The analysis reads a study only through digests: ``analysis.report.reduce_run_data`` is the
one reduction, and a digest is that reduction written down, so a report made from the digests
gives the report of the runs number for number (``vertexflow report`` makes the digests of a
study's runs that lack one first).
"""

from __future__ import annotations

import hashlib
import json
import os
import zipfile
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from .. import __version__
from ..errors import VertexflowError
from ..schema import DIGEST_LOAD_STEP_VARS

FORMAT = "vertexflow-digest"
FORMAT_VERSION = 1
SUFFIX = ".digest.npz"
DIGESTS_DIR = "digests"
#: Points of the coarse loading curve kept for the figures (every k-th record, and the last).
COARSE_POINTS = 4000
#: Snapshot arrays kept (those ``Run.state`` builds a ``Tissue`` from).
SNAPSHOT_KEYS = ("vertices", "cell_vertices", "cell_sides", "vertex_cells", "bonds", "vertex_bonds",
                 "polarity", "traction")


#: The most a digest may expand to in memory (bytes, all its members together): a digest of the
#: largest shipped run is under 3 MB, so this leaves room for runs a thousand times longer while a
#: crafted archive (a few MB that expand to GB) is refused before anything is decompressed.
#: ``VERTEXFLOW_DIGEST_LIMIT`` (bytes) overrides it.
MAX_DIGEST_BYTES = 2 * 1024 ** 3
_LIMIT_ENV = "VERTEXFLOW_DIGEST_LIMIT"


def digest_limit() -> int:
    """``MAX_DIGEST_BYTES``, or the limit ``VERTEXFLOW_DIGEST_LIMIT`` gives (a positive whole number)."""
    raw = os.environ.get(_LIMIT_ENV)
    if raw is None:
        return MAX_DIGEST_BYTES
    try:
        value = int(raw)
    except ValueError:
        value = 0
    if value <= 0:
        raise DigestError(f"{_LIMIT_ENV} = {raw!r}: give the limit in bytes, a positive whole number")
    return value


class DigestError(VertexflowError):
    """A digest that cannot be used (truncated, altered, of another format); one line says why."""


# --- lossless packing of float64 series -----------------------------------------------------

def pack_f64(a: np.ndarray) -> np.ndarray:
    """``a`` (n,) float64 as uint8 byte planes of the differences of its bit patterns: smooth
    series differ in their low bytes only, so the planes of the high bytes compress to almost
    nothing. Lossless: ``unpack_f64(pack_f64(a)) `` is ``a`` bit for bit."""
    bits = np.ascontiguousarray(a, np.float64).view(np.int64)
    d = np.diff(bits, prepend=np.int64(0))
    return np.ascontiguousarray(d.view(np.uint8).reshape(-1, 8).T).ravel()


def unpack_f64(b: np.ndarray) -> np.ndarray:
    planes = np.asarray(b, np.uint8).reshape(8, -1)
    d = np.ascontiguousarray(planes.T).view(np.int64).ravel()
    return np.cumsum(d, dtype=np.int64).view(np.float64)


# --- the digest -----------------------------------------------------------------------------

@dataclass
class Digest:
    """One run's digest: ``header`` (dict) and ``arrays`` (name -> ndarray)."""

    header: dict
    arrays: dict[str, np.ndarray]

    @property
    def name(self) -> str:
        return str(self.header["name"])

    @property
    def state(self) -> str:
        """``finished`` or ``stopped`` (by the physics; ``cause`` says how)."""
        return str(self.header["status"]["state"])

    @property
    def config(self) -> dict:
        return dict(self.header["config"])

    def run_data(self, label: str | None = None):
        """The reduced ``analysis.report.RunData`` the digest holds."""
        import pandas as pd

        from ..analysis.pseudogap import BondHistogram
        from ..analysis.report import RunData, drive_stiffness

        h, a = self.header, self.arrays
        steady = h["steady"]
        if "time" in a:
            time = unpack_f64(a["time"])
        else:
            k0, rec, n = steady["grid"]
            time = (int(k0) + np.arange(int(n))) * float(rec)
        F = unpack_f64(a["F"])
        vt = unpack_f64(a["vt"]) if "vt" in a else None
        ls = None
        if "ls_D" in a:
            ls = pd.DataFrame({c: np.asarray(a[f"ls_{c}"], np.float64)
                               for c in DIGEST_LOAD_STEP_VARS})
        cfg = self.config
        d = RunData(n_cells=int(cfg["n_cells"]), kappa=drive_stiffness(cfg), v=float(h["v"]), time=time, F=F, vt=vt,
                    bond_hist=BondHistogram(a["bond_counts"]), bond_time=np.asarray(a["bond_time"], np.float64),
                    l_T1=float(cfg["l_T1"]) if "l_T1" in cfg else None, label=label or self.name, config=cfg,
                    load_steps=ls)
        d.reduced = dict(steady)
        d.coarse = (np.asarray(a["coarse_vt"], np.float64), np.asarray(a["coarse_F"], np.float64))
        d.t1_steady = h.get("t1_steady")
        return d

    def tissue(self):
        """The run's last snapshot as a ``Tissue`` (None if it had none)."""
        if "snap_vertices" not in self.arrays:
            return None
        from ..engine.geometry import geometry_from_config
        from ..engine.mesh import Tissue

        cfg = self.config
        arrays = {k: np.ascontiguousarray(self.arrays[f"snap_{k}"]) for k in SNAPSHOT_KEYS}
        for k in ("cell_vertices", "cell_sides", "vertex_cells", "bonds", "vertex_bonds"):
            arrays[k] = arrays[k].astype(np.int32)
        from ..runs.io import space_from_fields

        fields = {k[len("snap_space_"):]: v for k, v in self.arrays.items() if k.startswith("snap_space_")}
        geometry = space_from_fields(geometry_from_config(cfg.get("geometry", "sphere"), int(cfg["n_cells"])), fields)
        return Tissue(geometry=geometry, Lambda=float(cfg["Lambda"]),
                      meta={"time": float(self.header["snapshot"]["time"]), "seed": cfg.get("seed")}, **arrays)

    @property
    def snapshot_highlight(self) -> np.ndarray:
        return np.asarray(self.arrays.get("snap_highlight", np.zeros(0, np.int64)), int)


def arrays_sha256(arrays: dict[str, np.ndarray]) -> str:
    """SHA-256 over every array's name, dtype, shape and bytes, in name order."""
    h = hashlib.sha256()
    for k in sorted(arrays):
        a = np.ascontiguousarray(arrays[k])
        h.update(f"{k}|{a.dtype.str}|{a.shape}|".encode())
        h.update(a.tobytes())
    return h.hexdigest()


def outputs_sha256(path: str | Path) -> str:
    """SHA-256 of a run directory's outputs: config.toml, status.toml and run.zarr's files."""
    from ..runs.io import CONFIG_FILE, STATUS_FILE, STORE

    path = Path(path)
    files = [path / CONFIG_FILE, path / STATUS_FILE]
    store = path / STORE
    if store.is_dir():
        files += sorted(p for p in store.rglob("*") if p.is_file())
    h = hashlib.sha256()
    for p in files:
        if p.is_file():
            h.update(p.relative_to(path).as_posix().encode() + b"\0")
            h.update(p.read_bytes())
    return h.hexdigest()


def status_sha256(path: str | Path) -> str:
    """SHA-256 of a run directory's status.toml: a digest made before the run's status changed
    (resumed, stopped) is stale."""
    from ..runs.io import STATUS_FILE

    p = Path(path) / STATUS_FILE
    return hashlib.sha256(p.read_bytes() if p.is_file() else b"").hexdigest()


def _jsonable(x: Any) -> Any:
    from ..analysis._base import jsonable

    return jsonable(x)


def make_digest(run, *, name: str | None = None, censor_before: float | None = None,
                stop: dict | None = None) -> Digest:
    """The digest of ``run`` (``vertexflow.open_run``): its default reduction
    (``analysis.report.reduce_run_data``). ``censor_before``: a torn run enters up to this
    time (``analysis.report.TEAR_MARGIN`` before its tear); ``stop``: the stop's cause, time and reason.
    Raises ``DigestError`` if the run leaves nothing to analyse."""
    from ..analysis.report import reduce_run_data, run_data_from_run

    name = name or Path(run.path).name
    full = run_data_from_run(run, label=name)
    censor = None
    if censor_before is not None:
        from ..analysis.report import trim_run_data

        full = trim_run_data(full, censor_before)
        if len(full.time) < 10:
            raise DigestError(f"{name}: torn before it had a loading curve to speak of")
        censor = {"before": float(censor_before), "used_vt": float(full.vt[-1])}
    d = reduce_run_data(full)
    arrays: dict[str, np.ndarray] = {}
    steady = dict(d.reduced)
    rec = float(run.config.get("record_every") or 0.0)
    if rec > 0 and len(d.time):
        k0 = int(round(d.time[0] / rec))
        grid = (k0 + np.arange(len(d.time))) * rec
        if np.array_equal(grid, d.time):
            steady["grid"] = [k0, rec, len(d.time)]
    if "grid" not in steady:
        arrays["time"] = pack_f64(d.time)
    arrays["F"] = pack_f64(d.F)
    if not np.array_equal(d.vt, d.v * d.time):
        arrays["vt"] = pack_f64(d.vt)
    if d.load_steps is not None:
        for c in DIGEST_LOAD_STEP_VARS:
            arrays[f"ls_{c}"] = np.asarray(d.load_steps[c], np.float64)
    counts = d.bond_hist.counts
    arrays["bond_counts"] = counts.astype(np.uint16 if counts.size == 0 or counts.max() < 65536 else np.uint32)
    arrays["bond_time"] = np.asarray(d.bond_time, np.float64)
    arrays["coarse_vt"], arrays["coarse_F"] = (np.asarray(x, np.float64) for x in d.coarse)
    snapshot = None
    if getattr(run, "n_snapshots", 0):
        from ..viz.run import t1_cells

        t = run.state(-1)
        for k in SNAPSHOT_KEYS:
            arrays[f"snap_{k}"] = np.ascontiguousarray(getattr(t, k))
        if t.geometry.name == "sheared":  # its strain is no part of the configuration
            for k, v in t.geometry.field_data().items():
                arrays[f"snap_space_{k}"] = np.asarray(v, np.float64)
        times = np.asarray(run.snapshot_times, float)
        arrays["snap_highlight"] = (t1_cells(run, times[-2], times[-1]) if len(times) > 1
                                    else np.zeros(0, int)).astype(np.int64)
        snapshot = {"time": float(times[-1]), "index": int(len(times) - 1)}
    status = dict(getattr(run, "status", {}).get("status", {}))
    keep = ("state", "finished", "cause", "reason", "time", "steps", "moves", "t1_drive", "wall_seconds",
            "resumes", "steady")
    st = {k: status.get(k) for k in keep if k in status}
    st["state"] = "finished" if status.get("finished") else "stopped"
    if stop:
        st.update({k: v for k, v in stop.items() if k in ("cause", "reason", "time")})
    header = {"format": FORMAT, "format_version": FORMAT_VERSION, "name": name, "vertexflow": __version__,
              "config": dict(run.config), "provenance": dict(getattr(run, "provenance", {}) or {}),
              "status": st, "censor": censor, "steady": steady, "v": float(d.v),
              "t1_steady": d.t1_steady, "snapshot": snapshot,
              "outputs_sha256": outputs_sha256(run.path), "status_sha256": status_sha256(run.path)}
    return Digest(_jsonable(header), arrays)


def write_digest(digest: Digest, folder: str | Path, *, replace: bool = False) -> Path:
    """Write ``digest`` to ``folder/<name>.digest.npz`` (temporary file, then rename); returns
    the path. A digest never changes once written: an existing one is left alone unless
    ``replace`` (its run's status has changed since)."""
    folder = Path(folder)
    folder.mkdir(parents=True, exist_ok=True)
    path = folder / f"{digest.name}{SUFFIX}"
    if path.is_file() and not replace:
        return path
    header = dict(digest.header, arrays_sha256=arrays_sha256(digest.arrays))
    payload = dict(digest.arrays, header=np.frombuffer(json.dumps(header, sort_keys=True).encode(), np.uint8))
    tmp = path.with_name(path.name + f".tmp{os.getpid()}")
    with open(tmp, "wb") as f:
        np.savez_compressed(f, **payload)
        f.flush()
        os.fsync(f.fileno())
    os.replace(tmp, path)
    return path


def check_members(path: Path, limit: int | None = None) -> None:
    """Refuse, before anything is decompressed, a digest whose members would take more than
    ``limit`` bytes (default ``digest_limit()``) or are not plain numeric arrays: the archive's
    declared sizes (which bound what ``zipfile`` decompresses) and every member's ``.npy`` header
    (its dtype and shape, which bound what NumPy allocates) are read and checked first."""
    limit = digest_limit() if limit is None else limit
    with zipfile.ZipFile(path) as zf:
        infos = zf.infolist()
        if "header.npy" not in {i.filename for i in infos}:
            raise DigestError(f"{path} is not a vertexflow digest (no header)")
        declared = sum(i.file_size for i in infos)
        if declared > limit:
            raise DigestError(f"{path}: its members expand to {declared} bytes, beyond the limit of {limit} "
                              f"(set {_LIMIT_ENV} to read larger digests)")
        total = 0
        for info in infos:
            name = info.filename
            if not name.endswith(".npy") or "/" in name:
                raise DigestError(f"{path}: member {name!r} is not an array of a digest")
            with zf.open(info) as f:
                try:
                    major, minor = np.lib.format.read_magic(f)
                    if (major, minor) == (1, 0):
                        shape, fortran, dtype = np.lib.format.read_array_header_1_0(f)
                    elif (major, minor) == (2, 0):
                        shape, fortran, dtype = np.lib.format.read_array_header_2_0(f)
                    else:
                        raise ValueError(f"format version {major}.{minor}")
                except ValueError as err:
                    raise DigestError(f"{path}: member {name!r} has no readable array header ({err})") from None
            if dtype.hasobject or dtype.kind not in "biufcSU":
                raise DigestError(f"{path}: member {name!r} holds {dtype} data, not plain numbers or bytes "
                                  "(a digest never holds objects)")
            nbytes = int(np.prod(shape, dtype=np.float64)) * dtype.itemsize
            if nbytes > info.file_size:
                raise DigestError(f"{path}: member {name!r} declares a {'x'.join(map(str, shape))} array of "
                                  f"{dtype} ({nbytes} bytes) in {info.file_size} bytes")
            total += nbytes
        if total > limit:
            raise DigestError(f"{path}: its arrays take {total} bytes, beyond the limit of {limit}")


def read_digest(path: str | Path) -> Digest:
    """Read and check a digest; ``DigestError`` (one line) if it is not a usable one.

    The archive's members are checked before anything is decompressed (``check_members``: sizes
    within ``digest_limit()``, plain numeric arrays only)."""
    path = Path(path)
    try:
        check_members(path)
        with np.load(path, allow_pickle=False) as z:
            arrays = {k: z[k] for k in z.files}
    except FileNotFoundError:
        raise DigestError(f"{path}: no such digest") from None
    except (OSError, ValueError, EOFError, zipfile.BadZipFile, KeyError) as err:
        raise DigestError(f"{path} is not a readable digest (truncated or not a digest: {err or type(err).__name__})") from None
    if "header" not in arrays:
        raise DigestError(f"{path} is not a vertexflow digest (no header)")
    try:
        header = json.loads(arrays.pop("header").tobytes().decode())
    except (UnicodeDecodeError, json.JSONDecodeError) as err:
        raise DigestError(f"{path} has a broken header ({err})") from None
    if not isinstance(header, dict) or header.get("format") != FORMAT:
        raise DigestError(f"{path} is not a vertexflow digest (format {header.get('format') if isinstance(header, dict) else None!r})")
    version = header.get("format_version")
    if not isinstance(version, int) or isinstance(version, bool) or version < 1:
        raise DigestError(f"{path} has a broken header (format_version {version!r} is not a whole number >= 1)")
    if version > FORMAT_VERSION:
        raise DigestError(f"{path} is a digest of format version {version}, newer than this vertexflow reads "
                          f"({FORMAT_VERSION}); upgrade vertexflow")
    want = header.pop("arrays_sha256", None)
    if want != arrays_sha256(arrays):
        raise DigestError(f"{path} has been altered or damaged: its arrays no longer match the SHA-256 it records")
    return Digest(header, arrays)


def digest_paths(folder: str | Path) -> list[Path]:
    return sorted(Path(folder).glob(f"*{SUFFIX}"))


def digest_size(folder: str | Path) -> int:
    """Bytes of every digest in ``folder``."""
    return sum(p.stat().st_size for p in digest_paths(folder))


__all__ = ["Digest", "DigestError", "make_digest", "write_digest", "read_digest", "digest_paths", "pack_f64",
           "unpack_f64", "outputs_sha256", "arrays_sha256", "FORMAT_VERSION", "DIGESTS_DIR", "SUFFIX"]


def digest_of_run(path: Path, name: str | None = None) -> Digest | None:
    """The digest of the run directory ``path`` if it finished or was stopped by the physics,
    else None. A torn run is censored (``analysis.report.censor_time``); a run stopped for
    another cause, or torn too early, gets a digest that only records the stop."""
    import vertexflow as vf

    from ..analysis.report import censor_time
    from ..runs.io import CONFIG_FILE, read_status

    path = Path(path)
    name = name or path.name
    if not (path / CONFIG_FILE).is_file():
        return None
    st = read_status(path)
    if st.get("finished"):
        return make_digest(vf.open_run(path), name=name)
    if st.get("state") != "unstable":
        return None  # not done: partial, failed or running
    run = vf.open_run(path)
    stop = {"cause": st.get("cause") or "unstable", "time": float(st.get("time", 0.0)),
            "reason": str(st.get("reason", ""))}
    if stop["cause"] == "torn":
        try:
            return make_digest(run, name=name, censor_before=censor_time(stop["time"], float(run.config["v"])),
                               stop=stop)
        except DigestError:
            pass
    from .. import __version__

    header = {"format": "vertexflow-digest", "format_version": FORMAT_VERSION, "name": name, "vertexflow": __version__,
              "config": dict(run.config), "status": {"state": "stopped", **stop}, "analysed": False}
    return Digest(_jsonable(header), {})

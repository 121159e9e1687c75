"""The run directory: the provenance a run records, creating and locking its directory, and
describing what an existing one holds (for messages).

One process at a time writes a run directory (``io.RunLock``, held from ``prepare_run_dir``).
"""

from __future__ import annotations

import platform
import shutil
from datetime import datetime, timezone
from pathlib import Path

import numpy as np

from .. import __version__
from .config import RunConfig
from ..errors import VertexflowError
from .io import CONFIG_FILE, LOCK_FILE, RunLock, read_status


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

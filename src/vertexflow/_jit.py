"""One place for the compiler options of every kernel.

``error_model='numpy'`` drops Python's division-by-zero checks from the hot loops. The
fast-math flags allow reassociation and contraction but not 'nnan'/'ninf', so the
engine's NaN and inverted-cell checks keep working. ``cache=True`` keeps compiled kernels on
disk so a second start skips the JIT.

Numba invalidates a cached kernel only when *its own* source file changes, not when a kernel
it calls (in another module) does, so a stale cache could silently run old physics. The
cache therefore lives in a directory named after a hash of all the package's kernel sources
(the modules that define ``@kernel`` functions)
(``~/.cache/vertexflow/numba/<hash>``, or under ``$XDG_CACHE_HOME``); any change to any
of them starts a fresh cache. Setting ``NUMBA_CACHE_DIR`` overrides this.
"""

import hashlib
import os
from pathlib import Path

from numba import njit
from numba.core import config as _numba_config

FASTMATH = {"nsz", "arcp", "contract", "afn", "reassoc"}


def _sources_digest() -> str:
    h = hashlib.sha256()
    here = Path(__file__).parent
    for p in sorted(here.glob("*.py")):
        src = p.read_bytes()
        if b"@kernel" not in src:
            continue  # no compiled code here: editing it must not recompile the kernels
        h.update(p.name.encode())
        h.update(src)
    return h.hexdigest()[:16]


def _choose_cache_dir() -> None:
    if os.environ.get("NUMBA_CACHE_DIR"):
        return
    base = Path(os.environ.get("XDG_CACHE_HOME") or Path.home() / ".cache")
    target = base / "vertexflow" / "numba" / _sources_digest()
    try:
        target.mkdir(parents=True, exist_ok=True)
    except OSError:
        return  # unwritable home: Numba falls back to its own locations
    _numba_config.CACHE_DIR = str(target)


_choose_cache_dir()


def kernel(fn=None, **kw):
    """``numba.njit`` with the package's options; use as ``@kernel`` or ``@kernel(inline=...)``."""
    opts = dict(cache=True, error_model="numpy", fastmath=FASTMATH)
    opts.update(kw)
    if fn is None:
        return njit(**opts)
    return njit(**opts)(fn)

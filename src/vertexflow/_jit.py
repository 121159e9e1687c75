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


def _kernel_sources() -> list[tuple[Path, bytes]]:
    """The package's modules that define kernels, with their sources, in name order: editing
    any other module must not recompile the kernels."""
    here = Path(__file__).resolve().parent
    return [(p, src) for p in sorted(here.glob("*.py")) if b"@kernel" in (src := p.read_bytes())]


def _sources_digest() -> str:
    h = hashlib.sha256()
    for p, src in _kernel_sources():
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
    """``numba.njit`` with the package's options; use as ``@kernel`` or ``@kernel(inline=...)``.

    ``nogil``: a kernel touches no Python object, so it lets go of the GIL. A Dask worker runs a
    run in a thread beside its event loop; a time loop that held the GIL for seconds froze that
    loop, and the scheduler's moves of queued runs between workers waited for it (a worker
    sat idle up to 6 s between runs; docs: benchmarks/README.md).
    """
    opts = dict(cache=True, error_model="numpy", fastmath=FASTMATH, nogil=True)
    opts.update(kw)
    if fn is None:
        return njit(**opts)
    return njit(**opts)(fn)


# --- the same compiled code in every process ---------------------------------------------------
#
# Under the fast-math flags, the machine code of a kernel compiled in the running process is not
# the code the same kernel has when it is loaded from the cache: rounding differs in the last
# bit (measured: positions differ by 1e-16 after 100 steps), and the chaotic dynamics of a
# driven tissue amplifies that into a different trajectory (a run that tore at v t = 37.7 in the
# process that compiled its kernels tore at v t = 35.2 when they came from the cache). So that a
# configuration gives one trajectory wherever it runs, the kernels are compiled once per cache in
# a separate process (``vertexflow._warmup``), and every simulating process loads them from the
# cache. A marker per CPU model says the cache is complete.

WARMING_ENV = "VERTEXFLOW_WARMING"
NO_WARMUP_ENV = "VERTEXFLOW_NO_WARMUP"
_warm_checked = False


def _marker(cache: Path) -> Path:
    """The marker of a complete cache for this CPU model and these kernel source files.

    Numba keeps the cache of each source directory apart and trusts an entry only while its
    source file keeps its modification time and size, so the marker names both: another
    installation of the same sources (a fresh virtual environment) fills its own entries."""
    from llvmlite import binding as llvm

    cpu = llvm.get_host_cpu_name()
    h = hashlib.sha256(llvm.get_host_cpu_features().flatten().encode())
    h.update(str(Path(__file__).resolve().parent).encode())
    for f, _ in _kernel_sources():
        st = f.stat()
        h.update(f"{f.name}:{st.st_mtime_ns}:{st.st_size}".encode())
    return cache / f".complete-{cpu}-{h.hexdigest()[:16]}"


def ensure_compiled() -> None:
    """Make sure the kernels come from the cache in this process (see above): if the cache of
    this CPU is not complete, fill it in a subprocess first (once per cache: a minute). Does
    nothing without a cache directory, in the filling process itself, or when
    ``VERTEXFLOW_NO_WARMUP`` is set; if filling fails, warns and compiles here."""
    global _warm_checked
    if _warm_checked or os.environ.get(WARMING_ENV) or os.environ.get(NO_WARMUP_ENV):
        return
    _warm_checked = True
    if not _numba_config.CACHE_DIR:
        return
    cache = Path(_numba_config.CACHE_DIR)
    try:
        mark = _marker(cache)
        if mark.exists():
            return
        import fcntl
        import subprocess
        import sys
        import warnings

        cache.mkdir(parents=True, exist_ok=True)
        with open(cache / ".warmup.lock", "w") as lock:
            fcntl.flock(lock, fcntl.LOCK_EX)  # a second process waits for the first to fill it
            if mark.exists():
                return
            env = {**os.environ, WARMING_ENV: "1", "NUMBA_CACHE_DIR": str(cache)}
            r = subprocess.run([sys.executable, "-m", "vertexflow._warmup"], env=env, capture_output=True,
                               text=True, timeout=3600)
            if r.returncode != 0:
                warnings.warn("vertexflow could not fill its kernel cache in a separate process, so the kernels "
                              "are compiled here; results may differ in the last bits from runs whose kernels "
                              f"came from the cache:\n{r.stderr[-2000:]}", RuntimeWarning, stacklevel=3)
                return
            mark.write_text("complete\n")
    except OSError:
        return  # an unwritable cache: Numba compiles in every process, consistently

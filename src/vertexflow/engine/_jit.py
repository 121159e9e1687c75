"""One place for the compiler options of every kernel.

``error_model='numpy'`` drops Python's division-by-zero checks from the hot loops. The
fast-math flags allow reassociation and contraction but not 'nnan'/'ninf', so the
engine's NaN and inverted-cell checks keep working. ``cache=True`` keeps compiled kernels on
disk so a second start skips the JIT.

Numba invalidates a cached kernel only when *its own* source file changes, not when a kernel
it calls (in another module) does, so a stale cache could silently run old physics. The
cache therefore lives in a directory named after a hash of all the package's kernel sources
(the modules anywhere in the package that define ``@kernel`` functions)
(``~/.cache/vertexflow/numba/<hash>``, or under ``$XDG_CACHE_HOME``); any change to any
of them starts a fresh cache. Setting ``NUMBA_CACHE_DIR`` overrides this.
"""

import hashlib
import os
import pickle
import threading
from pathlib import Path

from numba import njit
from numba.core import config as _numba_config

FASTMATH = {"nsz", "arcp", "contract", "afn", "reassoc"}


#: The package's root directory (this module lives in its ``engine`` room).
_PACKAGE = Path(__file__).resolve().parent.parent


#: What marks a module whose source is compiled: it defines kernels, or overloads that kernels
#: call (the spaces' dispatching primitives).
_KERNEL_MARKS = (b"@kernel", b"overload(")


def _kernel_sources() -> list[tuple[Path, bytes]]:
    """The package's modules that define kernels or overloads (in every room: the engine and the drivers),
    with their sources, in the order of their paths relative to the package root: editing any
    other module must not recompile the kernels."""
    files = sorted(_PACKAGE.rglob("*.py"), key=lambda p: p.relative_to(_PACKAGE).as_posix())
    return [(p, src) for p in files if any(m in (src := p.read_bytes()) for m in _KERNEL_MARKS)]


def _sources_digest() -> str:
    h = hashlib.sha256()
    for p, src in _kernel_sources():
        h.update(p.relative_to(_PACKAGE).as_posix().encode())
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

    The first call from Python of any kernel in a process runs ``ensure_compiled`` first (below).
    """
    opts = dict(cache=True, error_model="numpy", fastmath=FASTMATH, nogil=True)
    opts.update(kw)
    if fn is None:
        return lambda f: _loads_cache_first(njit(**opts)(f))
    return _loads_cache_first(njit(**opts)(fn))


def _loads_cache_first(dispatcher):
    """Route the dispatcher's compile-on-call (Numba's ``_compile_for_args``, which its compiled
    call path looks up on the instance whenever no loaded overload matches the arguments) through
    ``ensure_compiled``; in the process that fills the cache, note the entry point and its new
    signatures, in the order of first use.

    A call that finds no loaded overload loads the next stage of the cache (see ``STAGES``) and
    tries again, so a process loads only the stages that its calls need, always in stage order."""
    plain = dispatcher._compile_for_args

    def compile_for_args(*args, **kws):
        if not _recording:
            while _stages_loaded < len(STAGES) and not _loaded_for(dispatcher, args):
                ensure_compiled(_stages_loaded + 1)
            return plain(*args, **kws)
        before = set(dispatcher.signatures)
        try:
            return plain(*args, **kws)
        finally:
            for sig in dispatcher.signatures:
                if sig not in before:
                    _entries.append((dispatcher.py_func.__module__, dispatcher.py_func.__qualname__, sig))

    dispatcher._compile_for_args = compile_for_args
    return dispatcher


def _loaded_for(dispatcher, args) -> bool:
    """Whether ``dispatcher`` holds an overload for exactly these arguments' types (as Numba's
    compile-on-call would look it up)."""
    from numba.core.dispatcher import OmittedArg
    from numba.core import types

    key = tuple(types.Omitted(a.value) if isinstance(a, OmittedArg) else dispatcher.typeof_pyval(a) for a in args)
    return key in dispatcher.overloads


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
#
# The order in which a process loads its kernels matters too. A kernel's cached code carries its
# own copies of the kernels it calls, and the process links each call to the first loaded
# definition of that name: a kernel called from Python (a test, an analysis) before the time
# loop lends the loop its copy, with other rounding (measured: a 4000-step run at N = 300 ends
# at other positions when ``kernels.step_batches`` was called first; called after the loop, it
# changes nothing). So the marker also lists the entry points in the order in which the filling
# process first called them (a driven run first), and the first kernel call of every process
# loads them all in that order before it goes on (``_preload``).
#
# The cache is filled in stages (``STAGES``), so that a first command waits only for the kernels
# it needs: the driven run on the sphere (the demo, a plain ``run``, the paper study) is half of
# all the compiling. The stages split the one filling order in two, each with its marker;
# a process loads stage 1 at its first kernel call and stage 2 only when a call finds no loaded
# kernel (a flat box, a quasistatic run, the collapse tension), so every process still loads
# its kernels in the filling order, and the process that fills stage 2 loads stage 1 first.

WARMING_ENV = "VERTEXFLOW_WARMING"
NO_WARMUP_ENV = "VERTEXFLOW_NO_WARMUP"
#: The stages of the cache, in filling order, as (name, what it compiles, seconds on two cores).
STAGES = (("driven", "the kernels of a driven run on the sphere", 60),
          ("rest", "the remaining kernels (flat box, quasistatic driver, collapse tension, uniform shear, "
           "implicit steps)", 60))
#: How many stages this process has loaded (or found it cannot load: it then compiles in place).
_stages_loaded = 0
_warm_lock = threading.RLock()
#: In the filling process: (module, name, signature) of every kernel called from Python, in order.
_recording = bool(os.environ.get(WARMING_ENV))
_entries: list[tuple[str, str, tuple]] = []


def _marker(cache: Path, stage: int = 1) -> Path:
    """The marker of a complete stage (1, 2, ...) of the cache for this CPU model and these
    kernel source files.

    Numba keeps the cache of each source directory apart and trusts an entry only while its
    source file keeps its modification time and size, so the marker names both: another
    installation of the same sources (a fresh virtual environment) fills its own entries. It
    holds the entry points (pickled, see ``_preload``); a marker without them (written by an
    earlier version) counts as missing."""
    from llvmlite import binding as llvm

    cpu = llvm.get_host_cpu_name()
    h = hashlib.sha256(llvm.get_host_cpu_features().flatten().encode())
    h.update(str(_PACKAGE).encode())
    for f, _ in _kernel_sources():
        st = f.stat()
        h.update(f"{f.relative_to(_PACKAGE).as_posix()}:{st.st_mtime_ns}:{st.st_size}".encode())
    return cache / f".entries-{cpu}-{h.hexdigest()[:16]}-{STAGES[stage - 1][0]}.pkl"


def _read_entries(mark: Path) -> list | None:
    try:
        entries = pickle.loads(mark.read_bytes())
    except Exception:  # absent, truncated, or from another version: fill again
        return None
    return entries if isinstance(entries, list) and entries else None


def write_entries(path: Path) -> None:
    """Write the entry points noted in this (the filling) process to ``path``, atomically."""
    tmp = path.with_suffix(".tmp")
    tmp.write_bytes(pickle.dumps(_entries))
    tmp.replace(path)


def _preload(entries: list) -> None:
    """Load the entry points from the cache, in the filling process's order (a signature whose
    cache entry is gone is compiled here, as Numba would on the call)."""
    import importlib

    for module, name, sig in entries:
        try:
            getattr(importlib.import_module(module), name).compile(sig)
        except Exception as e:  # a renamed kernel: its own first call compiles or loads it
            import warnings

            warnings.warn(f"vertexflow could not preload the kernel {module}.{name}: {e}", RuntimeWarning,
                          stacklevel=3)


def ensure_compiled(stage: int = 1) -> None:
    """Make sure the kernels come from the cache in this process, loaded in one order (see above):
    for each stage up to ``stage`` not yet loaded, if the cache of this CPU does not hold it, fill
    it in a subprocess first (once per cache: a minute a stage), then load its entry points.
    Runs at the first call of any kernel from Python, and again when a call needs the next
    stage. Does nothing without a cache directory, in the filling process itself, or when
    ``VERTEXFLOW_NO_WARMUP`` is set; if filling fails, warns and compiles here."""
    global _stages_loaded
    if _stages_loaded >= stage:
        return
    with _warm_lock:
        if os.environ.get(WARMING_ENV) or os.environ.get(NO_WARMUP_ENV) or not _numba_config.CACHE_DIR:
            _stages_loaded = len(STAGES)
            return
        while _stages_loaded < min(stage, len(STAGES)):
            entries = _fill(Path(_numba_config.CACHE_DIR), _stages_loaded + 1)
            if entries is None:  # cannot fill: compile in place from here on
                _stages_loaded = len(STAGES)
                return
            _preload(entries)
            _stages_loaded += 1


def _fill(cache: Path, stage: int = 1) -> list | None:
    """The entry points of a complete stage of the cache, filling it first if needed (None: not
    possible)."""
    try:
        mark = _marker(cache, stage)
        if (entries := _read_entries(mark)) is not None:
            return entries
        import fcntl
        import subprocess
        import sys
        import warnings

        cache.mkdir(parents=True, exist_ok=True)
        with open(cache / ".warmup.lock", "w") as lock:
            try:
                fcntl.flock(lock, fcntl.LOCK_EX | fcntl.LOCK_NB)
            except BlockingIOError:
                # Said, so that a first command does not sit silent while another fills the cache.
                print("vertexflow: waiting for another process to compile the kernels ...", file=sys.stderr,
                      flush=True)
                fcntl.flock(lock, fcntl.LOCK_EX)  # a second process waits for the first to fill it
            if (entries := _read_entries(mark)) is not None:
                return entries
            import time

            _, what, seconds = STAGES[stage - 1]
            print(f"vertexflow: compiling {what} for this CPU, once (about {seconds // 60 or 1} minute"
                  f"{'s' if seconds >= 120 else ''} on two cores; later runs load them in under a second) ...",
                  file=sys.stderr, flush=True)
            t0 = time.perf_counter()
            env = {**os.environ, WARMING_ENV: "1", "NUMBA_CACHE_DIR": str(cache)}
            earlier = [str(_marker(cache, k)) for k in range(1, stage)]
            r = subprocess.run([sys.executable, "-m", "vertexflow._warmup", str(stage), str(mark), *earlier],
                               env=env, capture_output=True, text=True, timeout=3600)
            if r.returncode == 0:
                print(f"vertexflow: compiled in {time.perf_counter() - t0:.0f} s", file=sys.stderr, flush=True)
            if r.returncode != 0 or (entries := _read_entries(mark)) is None:
                warnings.warn("vertexflow could not fill its kernel cache in a separate process, so the kernels "
                              "are compiled here; results may differ in the last bits from runs whose kernels "
                              f"came from the cache:\n{r.stderr[-2000:]}", RuntimeWarning, stacklevel=4)
                return None
            return entries
    except OSError:
        return None  # an unwritable cache: Numba compiles in every process, consistently

"""One place for the compiler options of every kernel.

``error_model='numpy'`` drops Python's division-by-zero checks from the hot loops. The
fast-math flags allow reassociation and contraction but not 'nnan'/'ninf', so the
engine's NaN and inverted-cell checks keep working. ``cache=True`` keeps compiled kernels on
disk so a second start skips the JIT.
"""

from numba import njit

FASTMATH = {"nsz", "arcp", "contract", "afn", "reassoc"}


def kernel(fn=None, **kw):
    """``numba.njit`` with the package's options; use as ``@kernel`` or ``@kernel(inline=...)``."""
    opts = dict(cache=True, error_model="numpy", fastmath=FASTMATH)
    opts.update(kw)
    if fn is None:
        return njit(**opts)
    return njit(**opts)(fn)

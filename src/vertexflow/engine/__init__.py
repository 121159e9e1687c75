"""The engine: the compiled physics and the time loop (spaces, mesh, energy, active forces, T1s,
the integrator, the batched kernels and ``Simulation``).

It imports only ``errors`` and ``schema`` from the rest of the package.
"""

# The spaces first, whichever engine module is asked for: a space's module uses the rotation of
# ``active``, which takes ``disp`` and ``normal`` from the spaces' dispatching primitives (defined
# before any space is registered), so this order is the one in which the two load without a
# circle (asked for first, ``active`` would meet a half-made ``spaces``).
from . import spaces  # noqa: E402,F401

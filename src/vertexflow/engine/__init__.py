"""The engine: the compiled physics and the time loop (spaces, mesh, energy, active forces, T1s,
the integrator, the batched kernels and ``Simulation``).

It imports only ``errors`` and ``schema`` from the rest of the package.
"""

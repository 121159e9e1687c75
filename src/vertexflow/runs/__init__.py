"""A run: its configuration, the protocol that drives and records it, its checkpoints, the
steady-state rule and the run directory with its reader (``open_run``).

It imports the drivers, ``formats``, the engine, ``errors`` and ``schema``.
"""

"""The drivers at v = 0 and the relaxations: the quasistatic protocol, the minimisers (FIRE,
overdamped) and the collapse tension of a bond.

They import the engine, ``formats``, ``errors`` and ``schema`` (the exceptions are listed in
docs/architecture.md).
"""

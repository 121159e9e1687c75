"""File formats of a single tissue: the authors' text format and single-tissue VTK.

It imports the engine, ``errors`` and ``schema``.
"""

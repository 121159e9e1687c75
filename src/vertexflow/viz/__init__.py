"""Pictures of tissues and runs: snapshots, loading curves, movies, ParaView export.

>>> import vertexflow
>>> from vertexflow.viz import plot_tissue
>>> ax = plot_tissue(vertexflow.sphere_tissue(50, seed=1), color_by="sides")   # doctest: +SKIP
>>> ax.figure.savefig("tissue.png")                                           # doctest: +SKIP

Everything here works offscreen (Agg backend). See docs/visualisation.md. The names below are
imported on first use, so that ``import vertexflow.viz.cli`` (done by the command line at
start-up) does not load matplotlib.
"""

from .._lazy import lazy_names

_NAMES = {
    "COLUMN_WIDTH": "_style", "PAGE_WIDTH": "_style", "journal_style": "_style",
    "movie": "movie",
    "QUANTITIES": "quantities", "cell_quantity": "quantities", "local_speed": "quantities",
    "demo_figure": "run", "plot_loading": "run", "plot_state": "run", "show": "run", "snapshot_index": "run",
    "t1_cells": "run",
    "DEFAULT_VIEW": "tissue", "plot_tissue": "tissue", "view_basis": "tissue",
    "export_vtk": "vtk", "read_cells": "vtk", "tissue_mesh": "vtk", "write_tissue": "vtk",
}

__all__ = sorted(_NAMES)


__getattr__, __dir__ = lazy_names(__name__, _NAMES, globals())

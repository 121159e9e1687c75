"""Pictures of tissues and runs: snapshots, loading curves, movies, ParaView export."""

from .quantities import QUANTITIES, cell_quantity, local_speed
from .tissue import DEFAULT_VIEW, plot_tissue, view_basis

__all__ = ["DEFAULT_VIEW", "QUANTITIES", "cell_quantity", "local_speed", "plot_tissue",
           "view_basis"]

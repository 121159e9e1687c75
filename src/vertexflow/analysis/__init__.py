"""Analysis toolkit: the measurements of MODEL.md (items 2 to 8) on plain numpy arrays.

Every analysis is a class configured in ``__init__``; ``run()`` returns ``self``, the numbers
land in ``.results`` (each estimate ``x`` with its uncertainty ``x_err``) and ``plot(ax=None)``
draws on a matplotlib axis. See ``docs/analysis.md``.

This package imports nothing from the simulation engine.
"""

from ._base import Results, to_markdown_table
from .avalanches import Avalanches, QuasistaticAvalanches, compare_velocities, plot_scan, plot_velocity_check
from .durations import DurationScaling
from .finite_size import FiniteSizeScaling
from .flow_curve import FlowCurve
from .powerlaw_fit import PowerLawFit
from .pseudogap import PseudoGap, PseudoGapWindows
from .relations import ScalingRelations

__all__ = [
    "Avalanches",
    "DurationScaling",
    "FiniteSizeScaling",
    "FlowCurve",
    "PowerLawFit",
    "PseudoGap",
    "PseudoGapWindows",
    "QuasistaticAvalanches",
    "Results",
    "ScalingRelations",
    "compare_velocities",
    "plot_scan",
    "plot_velocity_check",
    "to_markdown_table",
]

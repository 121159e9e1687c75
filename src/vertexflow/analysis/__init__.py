"""Analysis toolkit: the measurements of MODEL.md (items 2 to 8) on plain numpy arrays.

Every analysis is a class configured in ``__init__``; ``run()`` returns ``self``, the numbers
land in ``.results`` (each estimate ``x`` with its uncertainty ``x_err``) and ``plot(ax=None)``
draws on a matplotlib axis. See ``docs/analysis.md``.

This package imports nothing from the simulation engine.
"""

from .._lazy import lazy_names
from typing import TYPE_CHECKING

#: Public name -> its module. Imported on first use, so that ``import vertexflow.analysis.cli`` (done
#: by the command line at start-up) loads neither SciPy nor matplotlib.
_NAMES = {
    "Results": "_base", "to_markdown_table": "_base",
    "Avalanches": "avalanches", "QuasistaticAvalanches": "avalanches", "compare_velocities": "avalanches",
    "plot_scan": "avalanches", "plot_velocity_check": "avalanches",
    "DurationScaling": "durations", "FiniteSizeScaling": "finite_size", "FlowCurve": "flow_curve",
    "PowerLawFit": "powerlaw_fit", "PseudoGap": "pseudogap", "PseudoGapWindows": "pseudogap",
    "ScalingRelations": "relations",
}

__all__ = sorted(_NAMES)


if TYPE_CHECKING:  # for type checkers and the API docs; at run time ``__getattr__`` imports them
    from ._base import Results, to_markdown_table
    from .avalanches import Avalanches, QuasistaticAvalanches, compare_velocities, plot_scan, plot_velocity_check
    from .durations import DurationScaling
    from .finite_size import FiniteSizeScaling
    from .flow_curve import FlowCurve
    from .powerlaw_fit import PowerLawFit
    from .pseudogap import PseudoGap, PseudoGapWindows
    from .relations import ScalingRelations


__getattr__, __dir__ = lazy_names(__name__, _NAMES, globals())
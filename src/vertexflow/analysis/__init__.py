"""Analysis toolkit: the measurements of MODEL.md (items 2 to 8) on plain numpy arrays.

Every analysis is a class configured in ``__init__``; ``run()`` returns ``self``, the numbers
land in ``.results`` (each estimate ``x`` with its uncertainty ``x_err``) and ``plot(ax=None)``
draws on a matplotlib axis. See ``docs/analysis.md``.

This package imports nothing from the simulation engine.
"""

from importlib import import_module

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


def __getattr__(name: str):
    if name in _NAMES:
        value = getattr(import_module(f".{_NAMES[name]}", __name__), name)
        globals()[name] = value
        return value
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")


def __dir__():
    return sorted(set(globals()) | set(_NAMES))

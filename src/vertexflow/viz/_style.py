"""Journal figure style shared by every plot of the package.

One column of a two-column journal is about 3.4 in wide; fonts are 8 pt there, lines thin.
``journal_style()`` is a ``matplotlib.rc_context`` with those settings; the plotting functions
enter it themselves, so figures look the same whatever the user's own rc settings.
"""

from __future__ import annotations

import matplotlib as mpl

#: Width of one journal column, inches.
COLUMN_WIDTH = 3.4
#: Width of a full page (two columns), inches.
PAGE_WIDTH = 7.0

RC = {
    "font.family": "sans-serif",
    "font.sans-serif": ["DejaVu Sans", "Arial", "Helvetica"],
    "mathtext.fontset": "dejavusans",
    "font.size": 8.0,
    "axes.labelsize": 8.0,
    "axes.titlesize": 8.0,
    "xtick.labelsize": 7.0,
    "ytick.labelsize": 7.0,
    "legend.fontsize": 7.0,
    "legend.frameon": False,
    "axes.linewidth": 0.6,
    "xtick.major.width": 0.6,
    "ytick.major.width": 0.6,
    "xtick.minor.width": 0.4,
    "ytick.minor.width": 0.4,
    "xtick.major.size": 3.0,
    "ytick.major.size": 3.0,
    "xtick.minor.size": 1.8,
    "ytick.minor.size": 1.8,
    "xtick.direction": "in",
    "ytick.direction": "in",
    "xtick.top": True,
    "ytick.right": True,
    "axes.spines.top": True,
    "axes.spines.right": True,
    "lines.linewidth": 1.0,
    "lines.markersize": 4.0,
    "figure.dpi": 100,
    "savefig.dpi": 300,
    "savefig.bbox": None,
    "image.cmap": "viridis",
    "svg.hashsalt": "vertexflow",
    "path.simplify": False,
}


def journal_style():
    """Context manager applying the package's journal rc settings."""
    return mpl.rc_context(RC)

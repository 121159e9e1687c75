"""Pictures of one tissue: filled cell polygons coloured by a cell quantity.

Sphere: orthographic view from the direction given by ``view = (elev, azim)`` in degrees (the
viewer sits at ``(cos e cos a, cos e sin a, sin e)``, as in matplotlib's 3D axes). Cells whose
centre normal faces away from the viewer are culled; the others are drawn far to near
(painter's order by the depth of their centre). Bonds are the polygon edges.

Periodic box: each cell is unwrapped about its first vertex (minimum image), its periodic images
are drawn as well, and everything is clipped to the box, which is outlined.

The picture is chosen by the type of the tissue's space (``functools.singledispatch``), so a
subclass of a space is drawn as that space is.

Arrows: each visible cell's traction ``f_alpha p_alpha`` as an arrow centred on the cell
centre, length proportional to ``f_alpha`` (a negative traction points against ``p_alpha``).
When every ``f_alpha`` is zero (the start of driving) the arrows show the polarity ``p_alpha``
alone, at a fixed length.
"""

from __future__ import annotations

import functools
from dataclasses import dataclass

import numpy as np
import matplotlib as mpl
import matplotlib.pyplot as plt
from matplotlib.collections import PolyCollection
from matplotlib.colors import BoundaryNorm, ListedColormap, Normalize
from matplotlib.patches import Circle, Rectangle

from ..engine.spaces import PeriodicBox, Sphere
from ._style import COLUMN_WIDTH, journal_style
from .quantities import QUANTITIES, Quantity, cell_quantity
from .vtk import unwrapped_cells

__all__ = ["plot_tissue", "view_basis", "DEFAULT_VIEW"]

#: Default (elevation, azimuth) of the sphere view, degrees.
DEFAULT_VIEW = (20.0, -60.0)

BOND_COLOR = "0.15"
HIGHLIGHT_COLOR = "#e4007c"
NAN_COLOR = "0.85"
#: Colour map of a signed quantity whose values all have one sign.
SEQUENTIAL = "viridis"


def view_basis(view=DEFAULT_VIEW) -> np.ndarray:
    """Orthonormal (3, 3) rows ``(e_right, e_up, d)``; ``d`` points from the sphere to the viewer."""
    elev, azim = np.deg2rad(np.asarray(view, dtype=float))
    d = np.array([np.cos(elev) * np.cos(azim), np.cos(elev) * np.sin(azim), np.sin(elev)])
    right = np.array([-np.sin(azim), np.cos(azim), 0.0])
    up = np.cross(d, right)
    return np.vstack([right, up, d])


def _discrete_cmap(lo: int, hi: int, cmap, centred: bool):
    """ListedColormap with one colour per integer in [lo, hi] and its BoundaryNorm."""
    ks = np.arange(lo, hi + 1)
    base = mpl.colormaps[cmap] if isinstance(cmap, str) else cmap
    if centred:  # hexagons at the neutral middle of a diverging map
        span = max(6 - lo, hi - 6, 1)
        t = 0.5 + 0.42 * (ks - 6) / span
    else:
        t = np.linspace(0.0, 1.0, ks.size) if ks.size > 1 else np.array([0.5])
    colours = ListedColormap(base(t), name=f"{getattr(base, 'name', 'cmap')}_discrete")
    colours = colours.with_extremes(bad=NAN_COLOR)
    return colours, BoundaryNorm(np.arange(lo - 0.5, hi + 1.0), colours.N)


def _colour_scheme(values: np.ndarray, q: Quantity, cmap, vmin, vmax):
    """(cmap, norm, ticks, bar_range) for ``values`` (N,).

    The range is the data's (NaN ignored) unless ``vmin``/``vmax`` are given; ``ticks`` are the
    integers of a discrete quantity (else None); ``bar_range`` is the colour bar's extent.
    """
    finite = values[np.isfinite(values)]
    lo = float(finite.min()) if vmin is None and finite.size else (0.0 if vmin is None else vmin)
    hi = float(finite.max()) if vmax is None and finite.size else (1.0 if vmax is None else vmax)
    if q.kind == "discrete":
        lo, hi = int(np.floor(lo + 0.5)), int(np.floor(hi + 0.5))
        cm, norm = _discrete_cmap(lo, hi, cmap or q.cmap, centred=cmap is None)
        return cm, norm, np.arange(lo, hi + 1), (lo - 0.5, hi + 0.5)
    cm = mpl.colormaps[cmap or q.cmap] if isinstance(cmap or q.cmap, str) else cmap
    cm = cm.with_extremes(bad=NAN_COLOR)
    if hi <= lo:  # constant data: a small symmetric range around it
        pad = 0.5 * abs(lo) if lo != 0 else 0.5
        lo, hi = lo - pad, hi + pad
    if q.kind == "signed" and lo < 0.0 < hi:
        # symmetric and linear, so equal |f| get equally strong colours; the colour bar is
        # then cut to the data's range (see plot_tissue)
        m = max(-lo, hi)
        norm = Normalize(vmin=-m, vmax=m)
    else:
        if q.kind == "signed" and cmap is None:  # one sign only: a sequential map
            cm = mpl.colormaps[SEQUENTIAL].with_extremes(bad=NAN_COLOR)
        norm = Normalize(vmin=lo, vmax=hi)
    return cm, norm, None, (lo, hi)


def _new_axes(figsize, colorbar: bool):
    """A new figure (column width by default) with the tissue axis and a colour-bar axis."""
    w, h = figsize or (COLUMN_WIDTH, 0.8 * COLUMN_WIDTH)
    fig = plt.figure(figsize=(w, h))
    if not colorbar:
        return fig.add_axes([0.01, 0.01, 0.98, 0.98]), None
    ax = fig.add_axes([0.01, 0.01, 0.76, 0.98])
    cax = fig.add_axes([0.79, 0.18, 0.03, 0.64])
    return ax, cax


@dataclass
class _Frame:
    """How a tissue is laid out on the axis: the cells drawn (one per polygon, periodic images
    repeat a cell), their 2D polygons, every cell's 2D centre, the view's basis (None in a flat
    space), the clip path (None where nothing is clipped) and the axis limits."""

    cells: np.ndarray
    polys: list
    centres2d: np.ndarray
    basis: np.ndarray | None
    clip: object | None
    lim: tuple


@functools.singledispatch
def _frame(space, tissue, ax, view) -> _Frame:
    """Lay ``tissue`` out on ``ax`` for its ``space``, with the space's own marks (the sphere's
    disc, the box's outline)."""
    raise TypeError(f"plot_tissue cannot draw a tissue in a {type(space).__name__}: it draws a Sphere and "
                    "a PeriodicBox (and their subclasses)")


@_frame.register(Sphere)
def _(space, tissue, ax, view) -> _Frame:
    # Visible cells far to near, orthographic projection.
    basis = view_basis(view)
    X = np.asarray(tissue.vertices, float)
    centres = tissue.centres()
    normals = space.normal(centres)
    facing = normals @ basis[2]
    visible = np.flatnonzero(facing > 0.0)
    depth = centres[visible] @ basis[2]
    order = visible[np.argsort(depth, kind="stable")]
    P = X @ basis[:2].T
    polys = [P[tissue.cell_vertices[c, : tissue.cell_sides[c]]] for c in order]
    R = space.radius
    ax.add_patch(Circle((0, 0), R, facecolor="white", edgecolor="0.5", lw=0.5, zorder=0))
    lim = (-1.04 * R, 1.04 * R)
    return _Frame(order, polys, centres @ basis[:2].T, basis, None, (lim, lim))


@_frame.register(PeriodicBox)
def _(space, tissue, ax, view) -> _Frame:
    # Cells unwrapped in the box and their periodic images, clipped to the box.
    base, centres = [], np.empty((tissue.n_cells, 2))
    for c, (_, y, wrapped) in enumerate(unwrapped_cells(tissue)):
        base.append(y[:, :2])
        centres[c] = wrapped[:2]
    cells, polys = [], []
    Lx, Ly = space.Lx, space.Ly
    shifts = [(i * Lx + j * space.shear_offset, j * Ly) for j in (-1, 0, 1) for i in (-1, 0, 1)]
    for c in range(tissue.n_cells):
        for sx, sy in shifts:
            poly = base[c] + (sx, sy)
            if poly[:, 0].max() < 0 or poly[:, 0].min() > Lx or poly[:, 1].max() < 0 or poly[:, 1].min() > Ly:
                continue
            cells.append(c)
            polys.append(poly)
    clip = Rectangle((0, 0), Lx, Ly, transform=ax.transData, facecolor="none")
    ax.add_patch(Rectangle((0, 0), Lx, Ly, facecolor="none", edgecolor="k", lw=0.6, zorder=5))
    m = 0.02 * max(Lx, Ly)
    return _Frame(np.asarray(cells, dtype=int), polys, centres, None, clip, ((-m, Lx + m), (-m, Ly + m)))


def plot_tissue(tissue, ax=None, color_by="sides", view=DEFAULT_VIEW, cmap=None, arrows=True,
                highlight_cells=None, *, values=None, label=None, vmin=None, vmax=None,
                colorbar=True, bonds=True, bond_color=BOND_COLOR, bond_width=0.35,
                arrow_scale=None, arrow_color="k", highlight_color=HIGHLIGHT_COLOR,
                highlight_width=1.3, previous=None, dt=None, figsize=None, time=None, cax=None,
                highlight_label=None):
    """Draw ``tissue`` on ``ax`` (a new column-width figure when None) and return the axis.

    Parameters
    ----------
    tissue : ``Tissue`` on a ``Sphere`` or a ``PeriodicBox`` (or a subclass of either).
    color_by : cell quantity: ``"sides"`` (default), ``"area"``, ``"perimeter"``,
        ``"traction"`` (alias ``"f_alpha"``) or ``"speed"`` (needs ``previous`` and ``dt``,
        or ``values``), or an array (N,) of values to colour by (then give ``label``).
    view : (elevation, azimuth) in degrees of the viewing direction (sphere only).
    cmap : colour map name or object; default per quantity (sides: discrete ``RdBu_r`` with
        hexagons neutral; area, speed: sequential; traction: diverging and centred on 0 when
        it takes both signs, else sequential).
    arrows : draw each cell's traction ``f_alpha p_alpha`` as an arrow (module docstring).
    highlight_cells : cell indices to outline (e.g. cells of a recent T1).
    highlight_label : what the outlined cells are (e.g. ``"cells of T1s in the last 10 time
        units"``): a legend entry under the tissue, "(none)" added when no cell is outlined
        ("(none on this side)" when those given are all out of view).
    values : (N,) float values overriding ``color_by``'s own (``color_by`` then names the
        quantity for its label and colour scheme).
    label : colour-bar label (default from the quantity).
    vmin, vmax : colour range; default the data's range over all cells (NaN ignored).
    colorbar : add a labelled colour bar beside ``ax``.
    bonds : draw the bonds (polygon edges).
    arrow_scale : arrow length per unit traction, in length units; default such that the
        largest ``|f_alpha|`` gives an arrow 0.8 typical cell widths long.
    previous, dt : the snapshot before this one and the time between them (for ``"speed"``).
    figsize : size of the new figure (inches) when ``ax`` is None.
    time : if given, written as ``t = ...`` (in time units ``zeta/(K A0)``) in the top-left
        corner (on a white box).
    cax : axis to draw the colour bar in (default: a new one beside ``ax``).

    The colour mappable is the first ``PolyCollection`` of ``ax.collections`` whose array is
    set; its ``.colorbar`` is the colour bar.
    """
    with journal_style():
        if ax is None:
            ax, new_cax = _new_axes(figsize, colorbar)
            cax = cax if cax is not None else new_cax
        if isinstance(color_by, str):
            q = QUANTITIES[_name(color_by)]
            if values is None:
                values, q = cell_quantity(tissue, color_by, previous=previous, dt=dt)
        else:
            values = color_by
            q = Quantity("custom", label or "", "positive", "viridis")
        values = np.asarray(values, dtype=float)
        if values.shape != (tissue.n_cells,):
            raise ValueError(f"values must have shape ({tissue.n_cells},), got {values.shape}")
        cm, norm, ticks, bar_range = _colour_scheme(values, q, cmap, vmin, vmax)
        frame = _frame(tissue.geometry, tissue, ax, view)
        cells, polys, clip = frame.cells, frame.polys, frame.clip
        coll = PolyCollection(polys, array=values[cells], cmap=cm, norm=norm,
                              edgecolors=bond_color if bonds else "face",
                              linewidths=bond_width if bonds else 0.2, zorder=1,
                              joinstyle="round")
        ax.add_collection(coll)
        if clip is not None:
            coll.set_clip_path(clip)

        shown = set(int(c) for c in cells)
        hl, wanted = [], set()
        if highlight_cells is not None:
            wanted = {int(h) for h in np.ravel(highlight_cells)}
            hl = [k for k, c in enumerate(cells) if int(c) in wanted]
            if hl:
                hcoll = PolyCollection([polys[k] for k in hl], facecolors="none",
                                       edgecolors=highlight_color, linewidths=highlight_width,
                                       zorder=3, joinstyle="round")
                ax.add_collection(hcoll)
                if clip is not None:
                    hcoll.set_clip_path(clip)

        if arrows:
            _draw_arrows(ax, tissue, sorted(shown), frame.centres2d, frame.basis, arrow_scale, arrow_color, clip)

        ax.set_xlim(*frame.lim[0])
        ax.set_ylim(*frame.lim[1])
        ax.set_aspect("equal")
        ax.set_axis_off()
        if time is not None:
            ax.text(0.01, 0.99, f"$t = {_fmt(time)}\\ \\zeta/(K A_0)$", transform=ax.transAxes, ha="left",
                    va="top", zorder=10, bbox=dict(facecolor="white", edgecolor="none", alpha=0.85, pad=1.5))
        if highlight_label is not None:
            from matplotlib.patches import Patch

            key = Patch(facecolor="none", edgecolor=highlight_color, linewidth=highlight_width,
                        label=highlight_label + ("" if hl else " (none on this side)" if wanted else " (none)"))
            # Under the tissue, clear of the cells (the axes are off).
            ax.legend(handles=[key], loc="upper center", bbox_to_anchor=(0.5, 0.0), frameon=False,
                      handlelength=1.4, borderaxespad=0.2)
        if colorbar:
            if cax is not None:
                cb = ax.figure.colorbar(coll, cax=cax, ticks=ticks)
            else:
                cb = ax.figure.colorbar(coll, ax=ax, fraction=0.05, pad=0.03, shrink=0.72,
                                        aspect=18, ticks=ticks)
            if ticks is None:
                cb.ax.set_ylim(*bar_range)
            cb.set_label(label or q.label)
            cb.outline.set_linewidth(0.5)
            cb.ax.tick_params(width=0.5, length=2.0, direction="out")
            if ticks is not None:
                cb.ax.minorticks_off()
                cb.set_ticklabels([str(k) for k in ticks])
    return ax


def _name(color_by: str) -> str:
    from .quantities import resolve_name

    return resolve_name(color_by)


def _fmt(x: float) -> str:
    x = float(x)
    if x == 0:
        return "0"
    if 1e-2 <= abs(x) < 1e4:
        return f"{x:.4g}"
    mant, exp = f"{x:.2e}".split("e")
    return f"{float(mant):.3g} \\times 10^{{{int(exp)}}}"


def _draw_arrows(ax, tissue, cells, centres2d, basis, arrow_scale, color, clip):
    """Traction arrows ``f_alpha p_alpha`` of ``cells`` centred on their projected centres."""
    if not cells:
        return
    cells = np.asarray(cells, dtype=int)
    f = np.asarray(tissue.traction, float)
    width = float(np.sqrt(np.mean(tissue.areas()))) if tissue.n_cells else 1.0
    fmax = float(np.max(np.abs(f))) if f.size else 0.0
    if fmax > 0:
        scale = arrow_scale if arrow_scale is not None else 0.8 * width / fmax
        mag = f[cells] * scale
    else:  # no traction yet: polarity only, fixed length
        mag = np.full(cells.size, 0.5 * width)
    p = np.asarray(tissue.polarity, float)[cells]
    if basis is not None:
        vec = p @ basis[:2].T
    else:
        vec = p[:, :2]
    vec = vec * mag[:, None]
    xy = centres2d[cells]
    keep = np.linalg.norm(vec, axis=1) > 1e-3 * width
    if not np.any(keep):
        return
    q = ax.quiver(xy[keep, 0], xy[keep, 1], vec[keep, 0], vec[keep, 1], angles="xy",
                  scale_units="xy", scale=1.0, pivot="middle", color=color, width=0.0045,
                  headwidth=3.6, headlength=3.6, headaxislength=3.2, minlength=0.5,
                  minshaft=1.0, zorder=4, linewidth=0.25, edgecolor="white")
    if clip is not None:
        q.set_clip_path(clip)

"""Pictures of a run: one snapshot, the loading curve, and the figures ``vertexflow show`` and
``vertexflow demo`` save.

A *run* is what ``vertexflow.open_run(path)`` returns: ``.config`` (dict), ``.series``
(xarray.Dataset over ``time`` with ``F``, ``vt``, ...), ``.events`` (pandas DataFrame of T1s
with ``time`` and the four cells ``cell_P, cell_Q, cell_A, cell_B``), ``.n_snapshots``,
``.snapshot_times`` (n,) and ``.state(i)`` (a ``Tissue``). Every function here accepts either
such an object or the path of a run directory.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import matplotlib.pyplot as plt

from ..schema import LOADING_COLUMNS, series_vars
from ._style import COLUMN_WIDTH, PAGE_WIDTH, journal_style
from .quantities import resolve_name
from .tissue import DEFAULT_VIEW, plot_tissue

__all__ = ["as_run", "demo_figure", "plot_loading", "plot_state", "show", "snapshot_index", "t1_cells",
           "T1_CELL_COLUMNS"]

#: The event columns naming the four cells of a T1.
T1_CELL_COLUMNS = ("cell_P", "cell_Q", "cell_A", "cell_B")


def as_run(run):
    """``run`` itself if it is a run object, else ``vertexflow.open_run(run)`` for a path."""
    if hasattr(run, "state") and hasattr(run, "snapshot_times"):
        return run
    try:
        from vertexflow import open_run
    except ImportError as exc:  # pragma: no cover - until the io module lands
        raise RuntimeError("vertexflow.open_run is not available in this version") from exc
    return open_run(Path(run))


def _index(run, i: int) -> int:
    n = int(run.n_snapshots)
    i = int(i)
    if not -n <= i < n:
        raise IndexError(f"snapshot {i} out of range for a run with {n} snapshots")
    return i % n


def snapshot_index(run, at: float | None = None) -> int:
    """Index of the snapshot whose time is nearest ``at`` (the last one when ``at`` is None)."""
    times = np.asarray(run.snapshot_times, float)
    if times.size == 0:
        raise ValueError("the run has no snapshots")
    if at is None:
        return int(times.size - 1)
    return int(np.argmin(np.abs(times - float(at))))


def t1_cells(run, t_start: float, t_end: float) -> np.ndarray:
    """Sorted unique cells (int) of the T1 events with ``t_start < time <= t_end``."""
    ev = getattr(run, "events", None)
    if ev is None or len(ev) == 0:
        return np.zeros(0, dtype=int)
    time = np.asarray(ev["time"], float)
    sel = (time > t_start) & (time <= t_end)
    cols = [c for c in T1_CELL_COLUMNS if c in ev.columns]
    if not np.any(sel) or not cols:
        return np.zeros(0, dtype=int)
    cells = np.concatenate([np.asarray(ev[c])[sel] for c in cols]).astype(int)
    return np.unique(cells[cells >= 0])


def plot_state(run, i: int = -1, ax=None, *, color_by="sides", highlight_t1: bool = True,
               time_label: bool = True, **kw):
    """Draw snapshot ``i`` of ``run`` with ``plot_tissue`` and return the axis.

    ``color_by="speed"`` uses the local speed since snapshot ``i - 1`` (NaN at ``i = 0``;
    see ``vertexflow.viz.quantities``). With ``highlight_t1`` the cells of the T1s made since
    the previous snapshot are outlined (at ``i = 0``: none). Other keywords go to
    ``plot_tissue`` (``view``, ``cmap``, ``arrows``, ``vmin``, ...).
    """
    run = as_run(run)
    i = _index(run, i)
    times = np.asarray(run.snapshot_times, float)
    tissue = run.state(i)
    if isinstance(color_by, str) and resolve_name(color_by) == "speed" and "values" not in kw:
        if i > 0:
            kw.setdefault("previous", run.state(i - 1))
            kw.setdefault("dt", times[i] - times[i - 1])
    if highlight_t1 and "highlight_cells" not in kw:
        kw["highlight_cells"] = t1_cells(run, times[i - 1], times[i]) if i > 0 else None
    sheared = run.config.get("geometry") == "sheared"
    if sheared:
        kw.setdefault("arrows", False)  # no traction acts: the polarities drive nothing
    # Quasistatic shear has no clock (its run clock counts FIRE steps).
    if time_label and not (sheared and run.config.get("driver") == "quasistatic"):
        kw.setdefault("time", times[i])
    return plot_tissue(tissue, ax=ax, color_by=color_by, **kw)


#: The loading curve's axis labels: of the traction, and of the sheared box's spring (driven, AQS).
LOADING_LABELS = {"traction": (r"spring displacement $v t$ ($\sqrt{A_0}$)", r"tissue traction $F$ ($K A_0^{3/2}$)"),
                  "shear": (r"shear spring's strain $\dot\gamma_0 t$", r"shear stress $\sigma$ ($K A_0$)"),
                  "aqs": (r"strain $\gamma$", r"shear stress at rest $\sigma$ ($K A_0$)")}


def loading_columns(config: dict) -> tuple[str, str, str, str]:
    """The loading curve of a run of ``config``: the names of its x and y series
    (``schema.LOADING_COLUMNS`` of its layout: ``vt`` and ``F``, in the sheared box
    ``gamma_drive`` and ``sigma``) and their axis labels."""
    geometry = config.get("geometry")
    kind = ("traction" if geometry != "sheared" else "aqs" if config.get("driver") == "quasistatic"
            else "shear")
    return (*series_vars(geometry)[LOADING_COLUMNS], *LOADING_LABELS[kind])


def plot_loading(run, ax=None, *, at: float | None = None, marker: bool = True, color="k",
                 marker_color="#d62728", label=None, figsize=None):
    """Loading curve: tissue traction ``F`` against spring displacement ``v t`` (in the sheared
    box the stress ``sigma`` against the shear spring's strain); return the axis.

    ``at`` (a time): put a marker on the curve there (the movie moves it frame by frame).
    """
    run = as_run(run)
    s = run.series
    x_name, y_name, x_label, y_label = loading_columns(run.config)
    time = np.asarray(s["time"], float)
    F = np.asarray(s[y_name], float)
    vt = np.asarray(s[x_name], float) if x_name in s else float(run.config.get("v", 1.0)) * time
    with journal_style():
        if ax is None:
            fig = plt.figure(figsize=figsize or (COLUMN_WIDTH, 0.7 * COLUMN_WIDTH))
            ax = fig.add_axes([0.19, 0.18, 0.76, 0.76])
        ax.plot(vt, F, color=color, lw=0.9, label=label)
        ax.set_xlabel(x_label)  # the model's units (MODEL.md)
        ax.set_ylabel(y_label)
        if vt.size:
            span = vt.max() - vt.min() if vt.max() > vt.min() else 1.0
            ax.set_xlim(vt.min(), vt.max() + 0.02 * span)
        ax.ticklabel_format(axis="both", style="sci", scilimits=(-3, 4), useMathText=True)
        ax.minorticks_on()
        if marker and at is not None and time.size:
            x = float(np.interp(at, time, vt))
            y = float(np.interp(at, time, F))
            ax.plot([x], [y], "o", color=marker_color, ms=4.5, mec="white", mew=0.6, zorder=5)
    return ax


def show(run_dir, at: float | None = None, out=None, *, color_by="sides", view=DEFAULT_VIEW,
         cmap=None, arrows: bool | None = None, loading: bool = False, dpi: int = 300, **kw):
    """Figure of the snapshot nearest time ``at`` (the last when None); save it to ``out``.

    ``arrows``: the polarities (default: where a traction acts, not in the sheared box).
    ``loading=True`` adds the loading curve on the right with a marker at the snapshot's time
    (page width). Returns the ``Figure`` (and saves it when ``out`` is given; the format
    follows the extension: ``.png``, ``.pdf``, ``.svg``).
    """
    run = as_run(run_dir)
    if arrows is not None:
        kw["arrows"] = arrows
    i = snapshot_index(run, at)
    t = float(np.asarray(run.snapshot_times, float)[i])
    with journal_style():
        if loading:
            fig = plt.figure(figsize=(PAGE_WIDTH, 0.4 * PAGE_WIDTH))
            ax = fig.add_axes([0.0, 0.02, 0.36, 0.96])
            cax = fig.add_axes([0.365, 0.2, 0.012, 0.6])
            lax = fig.add_axes([0.57, 0.17, 0.41, 0.78])
            plot_state(run, i, ax=ax, color_by=color_by, view=view, cmap=cmap, cax=cax, **kw)
            plot_loading(run, ax=lax, at=t)
        else:
            ax = plot_state(run, i, color_by=color_by, view=view, cmap=cmap, **kw)
            fig = ax.figure
        if out is not None:
            out = Path(out)
            out.parent.mkdir(parents=True, exist_ok=True)
            fig.savefig(out, dpi=dpi, metadata=_metadata(out))
    return fig


def demo_figure(run, png, t1_window: float = 10.0) -> None:
    """Write the picture of ``vertexflow demo`` to ``png``: the last snapshot, with the cells of
    the T1s of the driving's last ``t1_window`` time units (zeta/(K A0)) outlined and named in a
    legend, beside ``F`` and the elastic loading ``kappa v t`` against ``v t``, in the model's
    units (MODEL.md: lengths in ``sqrt(A0)``, forces in ``K A0^(3/2)``). The figure is closed
    once written."""
    run = as_run(run)
    s = run.series
    kappa = run.config["kappa"]
    fig = plt.figure(figsize=(7.0, 3.4))
    ax0 = fig.add_subplot(1, 2, 1)
    ev = run.events
    t_end = float(run.series["time"].values[-1])
    recent = ev[(ev["phase"] == "drive") & (ev["time"] > t_end - t1_window)]
    cells = np.unique(recent[list(T1_CELL_COLUMNS)].values)
    n_t1 = len(recent)
    plot_state(run, -1, ax=ax0, highlight_cells=cells,
               highlight_label=f"cells of the {n_t1} T1{'' if n_t1 == 1 else 's'} in the last "
                               f"{t1_window:g} time units")
    ax = fig.add_subplot(1, 2, 2)
    ax.plot(s["vt"], s["F"], lw=1.0, color="C0", label="F")
    vt_max = float(s["vt"].max())
    ax.plot([0, vt_max], [0, kappa * vt_max], ls="--", lw=0.8, color="0.5", label=r"$\kappa v t$ (elastic loading)")
    ax.set_xlabel(r"spring displacement $v t$ ($\sqrt{A_0}$)")
    ax.set_ylabel(r"traction $F = \langle f_\alpha \rangle$ ($K A_0^{3/2}$)")
    ax.set_ylim(0, 1.15 * float(s["F"].max()))
    ax.legend(frameon=False, loc="lower right")
    ax.set_title(f"N = {run.config['n_cells']}, v = {run.config['v']:g} $K A_0^{{3/2}}/\\zeta$, "
                 rf"$\kappa$ = {kappa:g} $K A_0$", fontsize=9)
    fig.tight_layout()
    fig.savefig(png, dpi=150)
    plt.close(fig)


def _metadata(out: Path) -> dict | None:
    """Metadata that keeps saved files byte-identical between runs (no dates)."""
    ext = out.suffix.lower()
    if ext == ".png":
        return {"Software": None}
    if ext == ".pdf":
        return {"CreationDate": None, "ModDate": None, "Producer": None, "Creator": None}
    if ext == ".svg":
        return {"Date": None}
    return None

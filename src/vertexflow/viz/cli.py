"""Command functions ``show``, ``movie`` and ``export`` (typer), registered on ``vertexflow``.

    vertexflow show RUN_DIR [--at T] [--out tissue.png] [--color-by sides] [--elev 20 --azim -60]
    vertexflow movie RUN_DIR [--out movie.mp4] [--fps 10] [--jobs 0]
    vertexflow export RUN_DIR [--format vtk] [--out DIR]
"""

from __future__ import annotations

from pathlib import Path
from typing import Optional

import typer

#: Same as ``vertexflow.viz.tissue.DEFAULT_VIEW`` (not imported: it would load matplotlib).
DEFAULT_VIEW = (20.0, -60.0)

_COLOR_HELP = "Cell quantity to colour by: sides, area, perimeter, traction (f_alpha), speed."


def _run(run_dir: Path):
    from .run import as_run

    try:
        return as_run(run_dir)
    except Exception as exc:  # a clean message, not a traceback
        from rich.console import Console

        Console(stderr=True).print(f"[bold red]error:[/] {exc}", highlight=False)
        raise typer.Exit(2)


def _use_agg() -> None:
    import matplotlib

    matplotlib.use("Agg")


def show(
    run_dir: Path = typer.Argument(..., help="Run directory."),
    at: Optional[float] = typer.Option(None, "--at", help="Time of the snapshot to show (nearest one) [default: the last]."),
    out: Path = typer.Option(Path("tissue.png"), "--out", "-o", help="Image to write (.png, .pdf, .svg)."),
    color_by: str = typer.Option("sides", "--color-by", "-c", help=_COLOR_HELP),
    elev: float = typer.Option(DEFAULT_VIEW[0], "--elev", help="Elevation of the view direction, degrees."),
    azim: float = typer.Option(DEFAULT_VIEW[1], "--azim", help="Azimuth of the view direction, degrees."),
    cmap: Optional[str] = typer.Option(None, "--cmap", help="Matplotlib colour map [default: one per quantity]."),
    arrows: Optional[bool] = typer.Option(None, "--arrows/--no-arrows", help=(
        "Draw traction arrows f_alpha p_alpha [default: yes, but not in the sheared box, where no traction acts].")),
    loading: bool = typer.Option(False, "--loading/--no-loading", help="Add the loading curve beside the tissue."),
    dpi: int = typer.Option(300, "--dpi", help="Resolution of raster output."),
):
    """Picture of one snapshot (the one nearest --at, or the last)."""
    _use_agg()
    from .run import show as _show_fn

    _show_fn(_run(run_dir), at=at, out=out, color_by=color_by, view=(elev, azim), cmap=cmap,
             arrows=arrows, loading=loading, dpi=dpi)
    typer.echo(f"wrote {out}", err=True)


def movie(
    run_dir: Path = typer.Argument(..., help="Run directory."),
    out: Path = typer.Option(Path("movie.mp4"), "--out", "-o", help="Movie to write (.mp4 or .gif)."),
    fps: float = typer.Option(10.0, "--fps", help="Frames per second."),
    jobs: int = typer.Option(0, "--jobs", "-j", help="Processes rendering frames (0: all cores)."),
    every: int = typer.Option(1, "--every", help="Use every n-th snapshot."),
    color_by: str = typer.Option("sides", "--color-by", "-c", help=_COLOR_HELP),
    elev: float = typer.Option(DEFAULT_VIEW[0], "--elev", help="Elevation of the view direction, degrees."),
    azim: float = typer.Option(DEFAULT_VIEW[1], "--azim", help="Azimuth of the view direction, degrees."),
    cmap: Optional[str] = typer.Option(None, "--cmap", help="Matplotlib colour map [default: one per quantity]."),
    arrows: Optional[bool] = typer.Option(None, "--arrows/--no-arrows", help=(
        "Draw traction arrows [default: yes, but not in the sheared box, where no traction acts].")),
    t1_persist: int = typer.Option(1, "--t1-persist", help="Frames a T1's cells stay outlined."),
    quiet: bool = typer.Option(False, "--quiet", "-q", help="No progress bar."),
):
    """Movie of the tissue through time beside the loading curve (MP4, or GIF)."""
    _use_agg()
    from .movie import movie as _movie_fn

    path = _movie_fn(_run(run_dir), out, fps=fps, jobs=jobs, every=every, color_by=color_by,
                     view=(elev, azim), cmap=cmap, arrows=arrows, t1_persist=t1_persist,
                     progress=not quiet)
    typer.echo(f"wrote {path}", err=True)


def export(
    run_dir: Path = typer.Argument(..., help="Run directory."),
    format: str = typer.Option("vtk", "--format", "-f", help="vtk (XML .vtu + .pvd) or vtk-legacy."),
    out: Optional[Path] = typer.Option(None, "--out", "-o", help="Output directory [default: RUN_DIR/vtk]."),
    every: int = typer.Option(1, "--every", help="Export every n-th snapshot."),
):
    """Snapshots for ParaView: one polygon mesh per snapshot and a .pvd time collection."""
    from .vtk import export_vtk

    run = _run(run_dir)
    try:
        pvd = export_vtk(run, out if out is not None else Path(run_dir) / "vtk", fmt=format,
                         every=every)
    except ValueError as exc:
        typer.echo(f"error: {exc}", err=True)
        raise typer.Exit(2)
    typer.echo(f"wrote {pvd}", err=True)

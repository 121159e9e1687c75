"""``vertexflow analyze``: read run directories, measure the exponents, write figures and tables.

A thin shell: runs are read with ``vertexflow.open_run`` (imported when the command runs, so
that importing :mod:`vertexflow.analysis` never loads the engine) and handed as arrays to
:func:`vertexflow.analysis.report.analyze_runs`.
"""

from __future__ import annotations

from pathlib import Path
from typing import List, Optional

import typer

from .report import AnalysisOptions, analyze_runs, run_data_from_run, summary_markdown

__all__ = ["analyze"]


def _fail(message: str, code: int = 2) -> None:
    from rich.console import Console

    Console(stderr=True, soft_wrap=True).print(f"[bold red]error:[/] {message}", highlight=False)
    raise typer.Exit(code)


def _open_run(path: Path):
    import vertexflow

    return vertexflow.open_run(path)


def analyze(
    run_dirs: List[Path] = typer.Argument(..., help="Run directories written by 'vertexflow run'."),
    out: Path = typer.Option(..., "--out", "-o", help="Folder for figures and tables."),
    steady_from: Optional[float] = typer.Option(
        None, "--steady-from",
        help="Start of the steady state in units of v t (default: 2 <F>_late / kappa)."),
    dt_sample: Optional[float] = typer.Option(
        None, "--dt-sample", help="Sampling interval of F for avalanches (default: from a scan of dt)."),
    xmin: Optional[float] = typer.Option(None, "--xmin", help="Lower cutoff of the size fit (default: KS choice)."),
    xmax: Optional[float] = typer.Option(None, "--xmax", help="Upper cutoff of the size fit (default: none)."),
    lmin: Optional[float] = typer.Option(None, "--lmin", help="Pseudo-gap window start (default: chosen from C(l), above 2 t1_ratio l_T1)."),
    lmax: Optional[float] = typer.Option(None, "--lmax", help="Pseudo-gap window end (default: chosen from C(l); 10 lmin with --lmin)."),
    n_boot: int = typer.Option(200, "--n-boot", help="Bootstrap replicates."),
    seed: int = typer.Option(0, "--seed", help="Seed of the bootstrap."),
    formats: str = typer.Option("png,pdf", "--formats", help="Comma-separated figure formats."),
    quiet: bool = typer.Option(False, "--quiet", "-q", help="Do not print the exponents."),
) -> None:
    """Measure tau, d_f, z/d_f, theta, beta, nu and the scaling relations from runs."""
    import matplotlib

    from ..errors import VertexflowError

    matplotlib.use("Agg")
    if n_boot < 1:
        _fail(f"--n-boot must be >= 1 (got {n_boot})")
    fmts = tuple(f.strip() for f in formats.split(",") if f.strip())
    bad = [f for f in fmts if f not in ("png", "pdf", "svg")]
    if bad or not fmts:
        _fail(f"--formats takes png, pdf and svg (got {formats!r})")
    try:
        runs = [run_data_from_run(_open_run(Path(p)), label=str(p)) for p in run_dirs]
    except VertexflowError as err:  # not a run, or a damaged one: the input is wrong
        _fail(str(err))
    try:
        options = AnalysisOptions(steady_from=steady_from, dt_sample=dt_sample, xmin=xmin, xmax=xmax,
                                  lmin=lmin, lmax=lmax, n_boot=n_boot, seed=seed)
        report = analyze_runs(runs, options)
    except VertexflowError as err:
        _fail(str(err), code=1)
    except ValueError as err:  # options the analysis cannot use on these runs
        _fail(str(err))
    report.write(out, formats=fmts)
    if not quiet:
        typer.echo(summary_markdown(report))
        for section, why in report.skipped.items():
            typer.echo(f"skipped {section}: {why}")
        typer.echo(f"written to {out}")

"""``vertexflow analyze``: read run directories, measure the exponents, write figures and tables.

A thin shell: runs are read with ``vertexflow.open_run`` (imported when the command runs, so
that importing :mod:`vertexflow.analysis` never loads the engine) and handed as arrays to
:func:`vertexflow.analysis.report.analyze_runs`.

Each run enters as ``vertexflow report`` reads it, so that both give one answer: through its
digest (``digest.make_digest``, then ``Digest.run_data``); a run that tore (``status.toml``:
stopped with cause ``torn``) censored ``report.TEAR_MARGIN`` before its tear
(``report.censor_time``); a run stopped for another cause, one torn too early, and one that is
not finished are left out. Each such rule is printed when it applies. With ``--steady-from``
the run enters whole (censored as well) and is reduced by that rule instead of the digest's.
"""

from __future__ import annotations

from pathlib import Path
from typing import List, Optional

import typer


__all__ = ["analyze"]


def _fail(message: str, code: int = 2) -> None:
    from rich.console import Console

    Console(stderr=True, soft_wrap=True).print(f"[bold red]error:[/] {message}", highlight=False)
    raise typer.Exit(code)


def _open_run(path: Path):
    import vertexflow

    return vertexflow.open_run(path)


def _note(message: str) -> None:
    from rich.console import Console

    Console(stderr=True, soft_wrap=True).print(message, highlight=False)


def load_run(run, label: str, steady_from: float | None = None):
    """``(data, note, used_vt)``: the ``RunData`` of ``run`` as the study report reads it, a
    note (or None) when that differs from the run as it is, and for a torn run the ``v t`` it
    enters up to (else None). A run left out gives ``(None, why, None)``. See the module
    docstring."""
    from ..study.digest import DigestError, make_digest
    from .report import run_data_from_run
    from .report import TEAR_MARGIN, censor_time, trim_run_data

    name = Path(label).name
    st = dict((getattr(run, "status", None) or {}).get("status", {}))
    censor, note, stop = None, None, None
    if not st.get("finished"):
        if st.get("state") != "unstable":
            return None, (f"left out: {name} is not finished (state {st.get('state') or 'unknown'}); "
                          "'vertexflow report' leaves such runs out too"), None
        cause = st.get("cause") or "unstable"
        if cause != "torn":
            return None, (f"left out: {name} stopped ({cause}: {st.get('reason', '')}); only torn runs enter, "
                          "up to their tear, as in 'vertexflow report'"), None
        v = float(run.config["v"])
        stop = {"cause": "torn", "time": float(st.get("time", 0.0)), "reason": str(st.get("reason", ""))}
        censor = censor_time(stop["time"], v)
    try:
        if steady_from is None:
            d = make_digest(run, name=name, censor_before=censor, stop=stop)
            data = d.run_data(label=label)
            used = (d.header.get("censor") or {}).get("used_vt")
        else:  # another steady-state rule: the whole run, censored the same way
            data = run_data_from_run(run, label=label)
            if censor is not None:
                data = trim_run_data(data, censor)
                if len(data.time) < 10:
                    raise DigestError(f"{name}: torn before it had a loading curve to speak of")
            used = float(data.vt[-1]) if censor is not None and len(data.vt) else None
    except DigestError as err:
        return None, f"left out: {err}", None
    if censor is not None:
        note = (f"censored: {name} tore at t = {stop['time']:g}; it enters up to t = {censor:g} (v t = {used:.1f}), "
                f"{TEAR_MARGIN:g} time units or one loading length before its tear, as in 'vertexflow report'")
    return data, note, used


def analyze(
    run_dirs: List[Path] = typer.Argument(..., help="Run directories written by 'vertexflow run'."),
    out: Path = typer.Option(..., "--out", "-o", help="Folder for figures and tables."),
    steady_from: Optional[float] = typer.Option(
        None, "--steady-from",
        help="Start of the steady state in units of v t [default: 2 <F>_late / kappa]."),
    dt_sample: Optional[float] = typer.Option(
        None, "--dt-sample", help="Sampling interval of F for avalanches [default: from a scan of dt]."),
    xmin: Optional[float] = typer.Option(None, "--xmin", help="Lower cutoff of the size fit [default: KS choice]."),
    xmax: Optional[float] = typer.Option(None, "--xmax", help="Upper cutoff of the size fit [default: none]."),
    lmin: Optional[float] = typer.Option(None, "--lmin", help="Pseudo-gap window start [default: chosen from C(l), above 2 t1_ratio l_T1]."),
    lmax: Optional[float] = typer.Option(None, "--lmax", help="Pseudo-gap window end [default: chosen from C(l); 10 lmin with --lmin]."),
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
    runs, censored = [], []
    try:
        for p in run_dirs:
            data, note, used = load_run(_open_run(Path(p)), str(p), steady_from)
            if note:
                _note(note)
            if data is not None:
                runs.append(data)
            if data is not None and used is not None:
                censored.append({"run": data.label, "used_vt": used})
    except VertexflowError as err:  # not a run, or a damaged one: the input is wrong
        _fail(str(err))
    if not runs:
        _fail(f"none of the {len(run_dirs)} runs can be analysed (see above)")
    from .report import AnalysisOptions, analyze_runs, choices_text, not_measured_text, summary_markdown

    try:
        options = AnalysisOptions(steady_from=steady_from, dt_sample=dt_sample, xmin=xmin, xmax=xmax,
                                  lmin=lmin, lmax=lmax, n_boot=n_boot, seed=seed)
        report = analyze_runs(runs, options)
        if censored:
            report.choices["censored"] = censored
    except VertexflowError as err:
        _fail(str(err), code=1)
    except ValueError as err:  # options the analysis cannot use on these runs
        _fail(str(err))
    report.write(out, formats=fmts)
    if not quiet:
        typer.echo(summary_markdown(report))
        how = choices_text(report)
        if how:
            typer.echo("How the numbers were chosen: " + " ".join(how).replace("**", ""))
        for line in not_measured_text(report):
            typer.echo(f"not measured: {line}")
        typer.echo(f"written to {out}")

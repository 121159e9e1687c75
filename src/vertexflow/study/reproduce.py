"""The study as a product: presets of sweeps, and the report made from a study's runs.

``vertexflow reproduce --preset quick --conventions model --out study/`` builds the preset's
sweep (``preset_sweep``), prints its cost from a calibration on this machine, asks for
confirmation, runs it (``vertexflow.study.sweep``) and writes the report (``build_report``):
``study/report.md``, ``study/report.html`` (self-contained: the figures are embedded) and
``study/report/`` (every figure as PNG and PDF, the exponents as CSV and JSON, the tables).
``vertexflow report study/`` makes the report again from the runs, without simulating.

The presets (``PRESETS``; their reasons are in docs/study.md):

* ``quick``: N = 100 and 200, four speeds down to 1e-3, 3 seeds each: every figure and every
  row of the table, with wide error bars, in minutes on a laptop.
* ``paper``: the paper's protocol: N = 100, 200 and 400, six speeds log-spaced down to 2e-4,
  seeds enough for the avalanche statistics at the slowest speed.
* ``paper+``: beyond the paper: N up to 800, longer steady windows, more seeds.

The fastest speed depends on the conventions: 1e-2 (the paper's) under the authors', 3e-3 under
MODEL.md's, whose line tension Lambda = 0.1 tears above it (docs/study.md).

Each preset runs under ``--conventions model`` (MODEL.md's text) or ``authors`` (the authors'
code, docs/conventions.md).
"""

from __future__ import annotations

import base64
import html
import json
import platform
import shutil
import time
import tomllib
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from .. import __version__
from ..drivers.collapse import MEASURED
from ..analysis.report import TEAR_MARGIN, censor_time, trim_run_data  # noqa: F401 (the censoring rule)
from .sweep import INDEX_FILE, RUNS_DIR, Sweep, SweepError, check_run_name, run_dir, run_state

REPORT_DIR = "report"



@dataclass(frozen=True)
class Block:
    """A block of a preset's runs: every size x speed x seed of it, with ``extra`` parameters.

    ``speeds``: ``"all"`` (every speed of the preset), ``"slowest"``, ``"faster"`` (all but the
    slowest), ``"near:V"`` (the preset's speed nearest ``V`` in ratio) or ``"none"`` (a
    quasistatic block: ``extra`` names the driver).
    ``seeds``: how many (seeds 1..n) or which.
    """

    sizes: tuple[int, ...]
    speeds: str
    seeds: int | tuple[int, ...]
    extra: dict = field(default_factory=dict)

    @property
    def seed_list(self) -> tuple[int, ...]:
        return tuple(range(1, self.seeds + 1)) if isinstance(self.seeds, int) else tuple(self.seeds)


@dataclass(frozen=True)
class Preset:
    """A preset: sizes, speeds with the ``v t`` each is driven to, seeds, and the rest.

    ``speeds`` is a tuple of ``(v, until)``, or a dict of such tuples by conventions (``model``,
    ``authors``) where the conventions need different speeds. Without ``blocks`` the preset is
    every size x speed x seed (``seeds`` of them); with ``blocks`` it is the union of the blocks
    (``sizes`` and ``seeds`` then only describe it).
    """

    name: str
    sizes: tuple[int, ...]
    speeds: tuple[tuple[float, float], ...] | dict[str, tuple[tuple[float, float], ...]]
    seeds: int
    base: dict
    purpose: str
    blocks: tuple[Block, ...] | None = None

    def speeds_for(self, conventions: str) -> tuple[tuple[float, float], ...]:
        return self.speeds[conventions] if isinstance(self.speeds, dict) else self.speeds


def _speeds(fast: float, slow: float, n: int, until_fast: float, until_slow: float) -> tuple:
    """``n`` speeds log-spaced from ``fast`` to ``slow`` (two digits), each with its ``v t``:
    ``until_slow`` below 1e-3, where avalanches are rarer per unit of ``v t``."""
    return tuple((float(f"{v:.2g}"), until_fast if v > 1.01e-3 else until_slow)
                 for v in np.geomspace(fast, slow, n))


#: The slowest speed records F every 2 time units (1 elsewhere): the springs load the tissue by
#: N v 2 = 0.04-0.32 in units of S per record at N = 100-800, v = 2e-4, far below the sizes the
#: fits use, and the delta_t scan starts there; it halves the samples of the longest runs, which
#: are most of a study's digests.
SLOWEST_RECORDING = {"record_every": 2.0}

#: The quasistatic runs of a preset: load steps of delta = 0.04 (converged for <F> and tau at
#: N = 100, docs/quasistatic.md), driven to D = 60 and ended once steady for D = 30 (the onset,
#: 2 <F>/kappa, lies near D = 24-27 at <F> = 0.12-0.135).
QUASISTATIC = {"driver": "quasistatic", "delta": 0.04, "until": 60.0, "steady_window": 30.0}


def _paper_blocks(slow: dict[int, int], others: tuple[int, ...], other_seeds: int, qs: dict[int, int],
                  pairs: tuple[Block, ...]) -> tuple[Block, ...]:
    """The blocks of a paper-type preset: adaptive steps at the slowest speed for ``slow``
    (size -> seeds), every speed at the sizes ``others`` with ``other_seeds`` seeds (the slowest
    speed's seeds of those sizes are those of ``slow``), the quasistatic limit at ``qs`` (size ->
    seeds), and the fixed-step ``pairs`` that license the adaptive steps."""
    adaptive = {"dt_mode": "adaptive"}
    blocks = [Block((n,), "slowest", k, {**adaptive, **SLOWEST_RECORDING}) for n, k in slow.items()]
    blocks += [Block(others, "faster", other_seeds, adaptive)]
    blocks += [Block((n,), "none", k, QUASISTATIC) for n, k in qs.items()]
    return (*blocks, *pairs)


_FIXED = {"dt_mode": "fixed"}
_FIXED_SLOWEST = {**_FIXED, **SLOWEST_RECORDING}

#: Each run is driven until it has been in steady state for ``steady_window`` loading lengths
#: (the onset: the analysis's 2 <F>_late / kappa on the run so far, about v t = 30-37 for
#: <F> = 0.15-0.18 at kappa = 0.01), with the speed's ``until`` only as a cap: the yield itself
#: comes near v t = 15-20 (Lambda = 0.1) and 22-28 (Lambda = 0.2) at v = 1e-3, and later at
#: faster driving. The windows come from the avalanche counts of the quick preset (docs/study.md):
#: 4-5 avalanches per loading length per run at N = 100-200, v = 1e-3, a third of them above the
#: power-law fit's xmin.
#: The speeds of MODEL.md's conventions stop at 3e-3: a tissue of Lambda = 0.1 tears faster the
#: harder it is driven (all runs at 1e-2 within v t = 40; 4 of 6 at 3e-3 within 60; none of 6 at
#: 2.1e-3), while the authors' (Lambda = 0.2) reach the paper's 1e-2. Runs that tear enter the
#: analysis up to their tear (``TEAR_MARGIN``).
#: dt = 0.02: the convergence study moves the late <F> by 0.05 % and the T1 rate by 5 +- 8 %
#: from dt = 0.0025 to 0.02 (docs/convergence.md). ``paper`` and ``paper+`` take adaptive steps
#: on that floor and license them themselves: a paired subset of their runs (same seeds) is
#: repeated at fixed steps, and the report's time-stepping section compares the two
#: (docs/study.md has the composition and the error budget behind it).
PRESETS: dict[str, Preset] = {
    # N >= 100: small spheres (N = 30-50) crush cells under driving at kappa = 0.01 within a
    # few thousand time units; N = 100 and 200 ran 162 convergence runs without a fold.
    "quick": Preset("quick", (100, 200),
                    {"model": _speeds(3e-3, 1e-3, 4, 80.0, 80.0), "authors": _speeds(1e-2, 1e-3, 4, 80.0, 80.0)}, 3,
                    {"relax": 50.0, "dt": 0.02, "steady_window": 20.0, "snapshot_every_vt": 10.0,
                     "movie_every_vt": 0.5},
                    "every figure and every row of the table on a laptop, with wide error bars"),
    # d_f needs sizes (four, a factor of 8) at the slowest speed, where the avalanches are those
    # of the quasistatic limit; beta and F_c need speeds (six) at two sizes, with the limit
    # itself measured (quasistatic runs); tau, z/d_f and theta come from the slowest, largest
    # group. Seeds go where the error budget needs them: most at the small sizes of the slowest
    # speed (a run of N = 800 holds about as many avalanches as four of N = 200).
    "paper": Preset("paper", (100, 200, 400, 800),
                    {"model": _speeds(3e-3, 2e-4, 6, 100.0, 120.0), "authors": _speeds(1e-2, 2e-4, 6, 100.0, 120.0)},
                    6, {"relax": 100.0, "dt": 0.02, "steady_window": 40.0, "snapshot_every_vt": 10.0,
                        "movie_every_vt": 0.5},
                    "the yielding study on a laptop: d_f from N = 100-800 at v = 2e-4, the flow curve from six "
                    "speeds at N = 100 and 200 with the quasistatic limit, adaptive steps licensed by fixed pairs",
                    blocks=_paper_blocks({100: 6, 200: 4, 400: 3, 800: 2}, (100, 200), 3, {100: 1, 200: 1},
                                         (Block((100,), "slowest", 2, _FIXED_SLOWEST), Block((200,), "slowest", 1, _FIXED_SLOWEST),
                                          Block((200,), "near:1e-3", 3, _FIXED)))),
    "paper+": Preset("paper+", (100, 200, 400, 800, 1600),
                     {"model": _speeds(3e-3, 2e-4, 6, 140.0, 160.0), "authors": _speeds(1e-2, 2e-4, 6, 140.0, 160.0)},
                     16, {"relax": 100.0, "dt": 0.02, "steady_window": 80.0, "snapshot_every_vt": 10.0,
                          "movie_every_vt": 0.5},
                     "the cluster study: N up to 1600, windows twice and seeds three to four times paper's",
                     blocks=_paper_blocks({100: 16, 200: 12, 400: 8, 800: 6, 1600: 4}, (100, 200, 400), 8,
                                          {100: 3, 200: 3, 400: 2},
                                          (Block((100,), "slowest", 6, _FIXED_SLOWEST),
                                           Block((200,), "slowest", 4, _FIXED_SLOWEST),
                                           Block((400,), "slowest", 2, _FIXED_SLOWEST),
                                           Block((100, 200), "near:1e-3", 6, _FIXED)))),
}
CONVENTION_NAMES = ("model", "authors")

#: The quasistatic runs of a shear preset (athermal quasistatic shear): strain steps of 1e-3,
#: about 20 between avalanches at N = 200 (18.5 avalanches per unit strain at delta_gamma =
#: 2e-3), driven to gamma = 30 and ended once steady for 20. The stress peaks near gamma = 1.3
#: and is steady from about 2 (N = 200; docs/shear.md), while the steady-state rule's onset,
#: 2 <sigma> / kappa_gamma, lies near 5.
AQS = {"driver": "quasistatic", "delta_gamma": 1e-3, "until": 30.0, "steady_window": 20.0}
_SHEAR_BASE = {"relax": 100.0, "dt": 0.02, "steady_window": 20.0, "snapshot_every_vt": 2.0, "movie_every_vt": 0.1}

#: The shear rates above the traction's speeds: the steady stress of uniform shear does not rise
#: with the rate up to 1e-2 (its flow curve is flat there: 0.0251 at N = 100 from 3e-3 to 1e-2,
#: 0.0273 at 3e-2, 0.044 at 1e-1), so the flow curve and beta need rates up to 8e-2. At 3e-1 the
#: fixed step dt = 0.02 folds a cell.
FAST_SHEAR_RATES = _speeds(7.8e-2, 5.2e-3, 6, 40.0, 40.0)

#: The uniform-shear twins of the presets (``geometry = "sheared"``): the same sizes, the shear
#: rates of the speeds (the shear spring's stiffness kappa_gamma equals kappa, so that the
#: stress rises at kappa_gamma shear_rate as F at kappa v) and ``FAST_SHEAR_RATES``, every run driven at fixed
#: steps (the driven shear has no adaptive steps) until steady for ``steady_window`` of the
#: spring's strain (the onset 2 <sigma>_late / kappa_gamma near 5-8), and the quasistatic limit
#: as athermal quasistatic shear at every size, since AQS gives every avalanche exactly.
SHEAR_PRESETS: dict[str, Preset] = {
    "quick": Preset("quick", (100, 200), _speeds(4.5e-2, 1e-3, 4, 30.0, 30.0), 3,
                    {**_SHEAR_BASE, "relax": 50.0, "steady_window": 10.0},
                    "uniform shear, every figure on a laptop",
                    blocks=(Block((100, 200), "all", 3), Block((100, 200), "none", 1, {**AQS, "until": 20.0,
                                                                                       "steady_window": 10.0}))),
    "paper": Preset("paper", (100, 200, 400, 800), FAST_SHEAR_RATES + _speeds(3e-3, 2e-4, 6, 40.0, 40.0), 6,
                    _SHEAR_BASE,
                    "uniform shear beside the yielding study: d_f from N = 100-800 at the slowest rate and "
                    "quasistatic, the flow curve from twelve rates at N = 100 and 200",
                    blocks=(*(Block((n,), "slowest", k, SLOWEST_RECORDING) for n, k in
                              {100: 6, 200: 4, 400: 3, 800: 2}.items()),
                            Block((100, 200), "faster", 3),
                            *(Block((n,), "none", k, AQS) for n, k in {100: 2, 200: 2, 400: 1, 800: 1}.items()))),
    "paper+": Preset("paper+", (100, 200, 400, 800, 1600),
                     tuple((v, 60.0) for v, _ in FAST_SHEAR_RATES) + _speeds(3e-3, 2e-4, 6, 60.0, 60.0), 16,
                     {**_SHEAR_BASE, "steady_window": 40.0},
                     "uniform shear beside the cluster study",
                     blocks=(*(Block((n,), "slowest", k, SLOWEST_RECORDING) for n, k in
                               {100: 16, 200: 12, 400: 8, 800: 6, 1600: 4}.items()),
                             Block((100, 200, 400), "faster", 8),
                             *(Block((n,), "none", k, {**AQS, "until": 50.0, "steady_window": 40.0})
                               for n, k in {100: 4, 200: 4, 400: 2, 800: 2, 1600: 1}.items()))),
}
#: The spaces a preset runs on: the random-traction tissue on the sphere and on the flat box,
#: and the uniform shear of the flat box (``SHEAR_PRESETS``).
PRESET_GEOMETRIES = ("sphere", "periodic", "sheared")


def _block_speeds(block: Block, speeds: tuple) -> list:
    slowest = min(speeds)
    if block.speeds == "all":
        return list(speeds)
    if block.speeds == "slowest":
        return [slowest]
    if block.speeds == "faster":
        return [s for s in speeds if s != slowest]
    if block.speeds == "none":
        return [None]
    if block.speeds.startswith("near:"):
        target = float(block.speeds[5:])
        return [min(speeds, key=lambda s: abs(np.log(s[0] / target)))]
    raise ValueError(f"unknown block speeds {block.speeds!r}")


def preset_sweep(preset: str | Preset, conventions: str = "model", geometry: str = "sphere") -> Sweep:
    """The ``Sweep`` of a preset under ``conventions`` (``model`` or ``authors``), on the sphere,
    on the flat bi-periodic box (``geometry = "periodic"``: the same sizes, speeds, seeds and
    blocks, so that the two studies compare geometry only; its name ends in ``-flat``), or its
    uniform-shear twin in the sheared box (``"sheared"``: ``SHEAR_PRESETS``, the speeds shear
    rates, the quasistatic runs athermal quasistatic shear; its name ends in ``-shear``)."""
    from ..engine.spaces import SPACES

    sheared = geometry == "sheared"
    table = SHEAR_PRESETS if sheared else PRESETS
    p = table.get(preset) if isinstance(preset, str) else preset
    if p is None:
        raise SweepError(f"preset: must be one of {', '.join(table)} (got {preset!r})")
    if conventions not in CONVENTION_NAMES:
        raise SweepError(f"conventions: must be one of {', '.join(CONVENTION_NAMES)} (got {conventions!r})")
    if geometry not in PRESET_GEOMETRIES:
        raise SweepError(f"geometry: a preset runs on one of {', '.join(PRESET_GEOMETRIES)} (got {geometry!r})")
    assert geometry in SPACES
    base = {k: v for k, v in p.base.items() if k not in ("snapshot_every_vt", "movie_every_vt")}
    base["conventions"] = conventions
    if geometry != "sphere":
        base["geometry"] = geometry
    rate = "shear_rate" if sheared else "v"
    qs_every = 2.0 if sheared else 10.0  # snapshots of a quasistatic run: every gamma = 2, or D = 10
    runs = []
    speeds = p.speeds_for(conventions)
    slowest = min(v for v, _ in speeds)
    largest = max(p.sizes)
    movie_done = False

    def every_of(v, until, n, seed):
        nonlocal movie_done
        if (v == slowest and n == largest and seed == 1 and "movie_every_vt" in p.base and not movie_done):
            movie_done = True
            return p.base["movie_every_vt"]  # the run of the report's movie
        return p.base.get("snapshot_every_vt", until)

    if p.blocks is None:
        for v, until in speeds:
            for n in p.sizes:
                for seed in range(1, p.seeds + 1):
                    runs.append({"n_cells": n, rate: v, "until": until, "seed": seed,
                                 "snapshot_every": every_of(v, until, n, seed) / v})
        name_keys = ["n_cells", rate, "seed"]
    else:
        for block in p.blocks:
            for sp in _block_speeds(block, speeds):
                for n in block.sizes:
                    for seed in block.seed_list:
                        if sp is None:
                            runs.append({"n_cells": n, "seed": seed, "snapshot_every": qs_every, **block.extra})
                            continue
                        v, until = sp
                        fixed = block.extra.get("dt_mode") == "fixed"
                        every = p.base.get("snapshot_every_vt", until) if fixed else every_of(v, until, n, seed)
                        runs.append({"n_cells": n, rate: v, "until": until, "seed": seed,
                                     "snapshot_every": every / v, **block.extra})
        name_keys = ["n_cells", rate, "seed", "driver", "dt_mode"]
    suffix = {"sphere": "", "periodic": "-flat", "sheared": "-shear"}[geometry]
    spec = {"name": f"{p.name}-{conventions}{suffix}", "description": p.purpose, "name_keys": name_keys,
            "base": base, "runs": runs}
    return Sweep.from_dict(spec, source=f"preset {p.name}")


# --- the report -------------------------------------------------------------------------------

def _index_names(root: Path) -> tuple[dict, list[str]]:
    index = Path(root) / INDEX_FILE
    if not index.is_file():
        raise SweepError(f"{root} is not a study directory (no {INDEX_FILE}); make one with 'vertexflow sweep' "
                         "or 'vertexflow reproduce'")
    try:
        data = tomllib.loads(index.read_text())
        names = [r["name"] for r in data.get("runs", [])]
    except (tomllib.TOMLDecodeError, UnicodeDecodeError, KeyError, TypeError) as err:
        raise SweepError(f"{index} is not a usable study index ({err})") from None
    for name in names:  # before anything is opened or written under any of them
        check_run_name(name, str(index))
    return data, names


def digest_of_run(out: Path, name: str):
    """The digest of the run ``name`` of the study ``out`` (``digest.digest_of_run``)."""
    from .digest import digest_of_run as of_dir

    return of_dir(run_dir(out, name), name)


def study_digests(out: str | Path, *, write: bool = True) -> tuple[dict, list, list[str]]:
    """The index, the digests and the names of the runs without one (not finished) of the
    study or digest directory ``out``. A study with run directories makes the digests its
    finished and stopped runs lack first, in ``out/digests`` (``write``)."""
    from .digest import DIGESTS_DIR, SUFFIX, read_digest, status_sha256, write_digest

    out = Path(out)
    index, names = _index_names(out)
    folder = out / DIGESTS_DIR
    digests, missing = [], []
    for name in names:
        path = folder / f"{name}{SUFFIX}"
        rdir = out / RUNS_DIR / name
        have = read_digest(path) if path.is_file() else None
        if rdir.is_dir() and (have is None or have.header.get("status_sha256") != status_sha256(rdir)):
            # No digest yet, or the run went on or stopped since: a new one from the run.
            d = digest_of_run(out, name)
            if d is not None:
                d.header["status_sha256"] = status_sha256(rdir)
                if write:
                    write_digest(d, folder, replace=have is not None)
                have = d
            elif have is not None:
                have = None  # the run is being run again: its old digest is not its result
        if have is not None:
            digests.append(have)
        else:
            missing.append(name)
    return index, digests, missing


def _analysed(d) -> bool:
    return d.header.get("analysed", True)


def _stopped_rows(digests) -> list[dict]:
    rows = []
    for d in digests:
        if d.state != "stopped":
            continue
        st = d.header["status"]
        v = float(d.config.get("v", float("nan")))
        row = {"name": d.name, "cause": st.get("cause") or "unstable", "vt": v * float(st.get("time", 0.0)),
               "time": float(st.get("time", 0.0)), "reason": str(st.get("reason", ""))}
        if _analysed(d) and d.header.get("censor"):
            row["used_vt"] = float(d.header["censor"]["used_vt"])
        rows.append(row)
    return rows


def group_label(config: dict) -> str:
    """The conventions a run ran under, as a label: the preset name when it is one, with
    whatever differs from it."""
    from ..runs.config import CONVENTIONS

    name = config.get("conventions", "model")
    preset = {"Lambda": 0.1, "polarity_transport": "corotate", **CONVENTIONS.get(name, {})}
    extra = [f"{k}={config.get(k)}" for k in ("Lambda", "polarity_transport") if config.get(k) != preset[k]]
    return name + (" (" + ", ".join(extra) + ")" if extra else "")


def _twin_key(config: dict) -> tuple:
    """What a run computes but for its time stepping: adaptive runs and their fixed twins share it."""
    return tuple(sorted((k, str(v)) for k, v in config.items() if k not in ("dt_mode", "dt_cap")))


def split_pairs(digests: list) -> tuple[list, list[tuple]]:
    """The runs of the main analysis and the (adaptive, fixed) pairs: a fixed-step run with an
    adaptive twin (same configuration but for the step) licenses the adaptive steps and stays
    out of the main analysis; a study of fixed steps only is its own main analysis."""
    adaptive = {_twin_key(d.config): d for d in digests if d.config.get("dt_mode") == "adaptive"}
    main, pairs = [], []
    for d in digests:
        twin = adaptive.get(_twin_key(d.config)) if d.config.get("dt_mode", "fixed") == "fixed" else None
        if twin is not None:
            pairs.append((twin, d))
        else:
            main.append(d)
    return main, pairs


def build_report(out: str | Path, *, n_boot: int = 200, seed: int = 0, quiet: bool = True,
                 to: str | Path | None = None) -> dict:
    """Analyse the study (or digest directory) ``out`` and write its report; return a summary.

    The analysis reads the runs' digests (``study_digests``: made first for the runs of a study
    that lack one), one analysis (``vertexflow.analysis.analyze_runs``) per set of conventions,
    fixed-step twins of adaptive runs apart (``split_pairs``; the time-stepping section).
    Writes into ``to`` (default ``out``): ``report/<label>/`` (figures, exponents.csv/json,
    tables), ``report.md`` and ``report.html``. Raises ``SweepError`` if ``out`` is not a study
    or has no run to report on. The runs that tore and enter up to their tear are marked in the
    figures (``Report.mark_torn``: dashed, a cross where each was cut, counted in the titles).
    """
    import matplotlib

    matplotlib.use("Agg")
    from ..analysis.report import AnalysisOptions, analyze_runs

    out = Path(out)
    dest = Path(to) if to is not None else out
    t0 = time.perf_counter()
    index, digests, missing = study_digests(out)
    stopped = _stopped_rows(digests)
    usable = [d for d in digests if _analysed(d)]
    if not usable:
        raise SweepError(f"{out} has no finished run to report on ({len(missing)} not finished)")
    groups: dict[str, list] = {}
    for d in usable:
        groups.setdefault(group_label(d.config), []).append(d)
    sections = []
    for label, ds in sorted(groups.items()):
        main, pairs = split_pairs(ds)
        # The pseudo-gap window from C(l) itself (PseudoGap.auto_window), not a multiple of l_T1:
        # with the authors' l_T1 = 0.04, [5, 50] l_T1 would be the bulk of the distribution.
        opts = AnalysisOptions(n_boot=n_boot, seed=seed)
        folder = dest / REPORT_DIR / _slug(label)
        data = [d.run_data() for d in main]
        try:
            rep = analyze_runs(data, opts)
        except ValueError as err:
            sections.append({"label": label, "runs": len(main), "error": str(err), "folder": folder})
            continue
        stepping = None
        if pairs:
            from ..analysis.stepping import time_stepping

            stepping = time_stepping(rep, data, pairs, opts)
            rep.tables["time_stepping"] = stepping.table
        snap = _snapshot_figure(main)
        if snap is not None:
            rep.figures["tissue"] = snap
        sheared = any(d.config.get("geometry") == "sheared" for d in main)
        # The collapse tension is a traction measurement (a bond's collapse under frozen tractions).
        collapse = None if sheared else _collapse_survey(out, [d for d in main if d.state == "finished"],
                                                         out / REPORT_DIR / _slug(label), seed=seed)
        if collapse is not None and not collapse.table.empty:
            rep.tables["collapse_tension"] = collapse.table
            if (collapse.table["status"].isin(MEASURED)).any():
                import matplotlib.pyplot as plt

                fig, ax = plt.subplots(figsize=(4.5, 3.5))
                collapse.plot(ax, **_survey_where(collapse, main))
                rep.figures["collapse_tension"] = fig
        if collapse is not None and dest != out:
            _copy_cache(out / REPORT_DIR / _slug(label) / COLLAPSE_CACHE, folder / COLLAPSE_CACHE)
        # The torn runs analysed up to their tear, dashed with a cross in the figures (the
        # figures only: the choices and the numbers stay as they are).
        rep.mark_torn([{"run": n, "used_vt": vt} for n, vt in _censored_in(rep, stopped)])
        written = rep.write(folder)
        sections.append({"label": label, "runs": len(main), "pairs": len(pairs), "report": rep, "folder": folder,
                         "collapse": collapse, "stepping": stepping, "sheared": sheared,
                         "figures": sorted(p for p in written if p.suffix == ".png")})
    movie = _movie(out, dest, usable)
    meta = _study_meta(index, digests)
    meta["movie"] = movie
    meta["report_seconds"] = time.perf_counter() - t0
    meta["stopped"] = stopped  # torn runs that were analysed carry "used_vt"
    md = _markdown(out, dest, sections, missing, meta)
    dest.mkdir(parents=True, exist_ok=True)
    (dest / "report.md").write_text(md)
    (dest / "report.html").write_text(_html(md, dest))
    summary = {"groups": {s["label"]: {"runs": s["runs"], "error": s.get("error"),
                                       "exponents": _exponents(s.get("report")),
                                       "collapse_tension": _collapse_summary(s.get("collapse"))} for s in sections},
               "missing": missing, **{k: v for k, v in meta.items() if k != "report_seconds"}}
    (dest / REPORT_DIR).mkdir(exist_ok=True)
    (dest / REPORT_DIR / "summary.json").write_text(json.dumps(summary, indent=1, default=str))
    return {**summary, "report_seconds": meta["report_seconds"]}


def _copy_cache(src: Path, dst: Path) -> None:
    if src.is_file() and src.resolve() != dst.resolve():
        dst.parent.mkdir(parents=True, exist_ok=True)
        shutil.copyfile(src, dst)


#: The collapse-tension survey of a report: snapshots from the slowest, largest runs of a group
#: (at most this many per run and in all), and the bonds tried on each.
COLLAPSE_PER_RUN = 2
COLLAPSE_SNAPSHOTS = 6
COLLAPSE_BONDS = 20


#: The file the collapse-tension survey of a group is kept in (``report/<label>/``).
COLLAPSE_CACHE = "collapse_tension.json"


def _n_snapshots(d) -> int:
    snap = d.header.get("snapshot")
    return int(snap["index"]) + 1 if snap else 0


def _collapse_survey(out: Path, digests, folder: Path, seed: int = 0):
    """``collapse.survey`` over steady-state snapshots of the runs at the slowest ``v`` and the
    largest ``N`` (the nearest to the quasistatic limit), kept in ``folder`` under the names
    of those runs, their snapshot counts and the package version; ``None`` without runs. The
    survey simulates, so a study of digests only (no run directories) reads what was kept,
    whichever version kept it, and has none if nothing was."""
    import vertexflow as vf

    from ..drivers.collapse import Survey, survey

    if not digests:
        return None
    key = max((-d.config["v"], d.config["n_cells"]) for d in digests)
    chosen = sorted((d for d in digests if (-d.config["v"], d.config["n_cells"]) == key), key=lambda d: d.name)
    source = {"vertexflow": __version__, "seed": seed, "runs": [[d.name, _n_snapshots(d)] for d in chosen],
              "per_run": COLLAPSE_PER_RUN, "snapshots": COLLAPSE_SNAPSHOTS, "bonds": COLLAPSE_BONDS}
    have_runs = all(run_dir(out, d.name).is_dir() for d in chosen)
    cache = folder / COLLAPSE_CACHE
    if cache.is_file():
        try:
            saved = json.loads(cache.read_text())
            same = saved.get("source") == source or (
                not have_runs and {k: v for k, v in saved.get("source", {}).items() if k != "vertexflow"}
                == {k: v for k, v in source.items() if k != "vertexflow"})
            if same:
                import pandas as pd

                return Survey(pd.DataFrame(saved["table"]), saved["slope"], saved["slope_err"],
                              [tuple(x) for x in saved["skipped"]])
        except (ValueError, KeyError, TypeError):
            pass
    if not have_runs:
        return None
    runs = [vf.open_run(run_dir(out, d.name)) for d in chosen]
    res = survey(runs, per_run=COLLAPSE_PER_RUN, max_snapshots=COLLAPSE_SNAPSHOTS, n_bonds=COLLAPSE_BONDS, seed=seed)
    folder.mkdir(parents=True, exist_ok=True)
    cache.write_text(json.dumps({"source": source, "slope": res.slope, "slope_err": res.slope_err,
                                 "skipped": res.skipped, "table": res.table.to_dict(orient="list")}, default=str))
    return res


def _survey_where(res, digests) -> dict:
    """The ``n_cells`` and ``v`` of the runs the collapse survey ``res`` took its snapshots
    from (``_collapse_survey``: the largest N at the slowest v), as ``Survey.plot`` takes
    them; one left out if those runs do not share it (or the survey has no row)."""
    names = set(res.table["run"]) if "run" in res.table else set()
    cfgs = [d.config for d in digests if d.name in names]
    out = {}
    for key, kind in (("n_cells", int), ("v", float)):
        vals = {c.get(key) for c in cfgs}
        if len(vals) == 1 and None not in vals:
            out[key] = kind(vals.pop())
    return out


def _collapse_summary(res) -> dict | None:
    if res is None:
        return None
    t = res.table
    return {"slope": res.slope, "slope_err": res.slope_err, "snapshots": res.n_snapshots, "bonds": len(t),
            "measured": int(t["status"].isin(MEASURED).sum()) if len(t) else 0, "skipped": len(res.skipped)}


def _span(x, fmt: str) -> str:
    lo, hi = format(float(np.min(x)), fmt), format(float(np.max(x)), fmt)
    return lo if lo == hi else f"{lo}-{hi}"


def _slope_unmeasured(res) -> str | None:
    """Why the collapse-tension slope of the survey ``res`` is not a measurement, or None: its
    error comes from resampling whole snapshots, so one snapshot (error 0 or NaN) gives none."""
    from ..analysis._base import unmeasured_reason

    if not np.isfinite(res.slope):
        return "no bond collapsed"
    if res.n_snapshots < 2:
        return (f"its error comes from resampling whole snapshots, and {res.n_snapshots} snapshot gives none "
                "(it needs 2 or more)")
    why = unmeasured_reason(res.slope, res.slope_err)
    return None if why is None else f"{why} (error from resampling {res.n_snapshots} snapshots)"


def _collapse_markdown(res) -> list[str]:
    from ..analysis._base import round_to_error

    if res is None:
        return []
    t = res.table
    lines = ["### Collapse tension", ""]
    if t.empty:
        return lines + ["No snapshot could be brought to rest: " + "; ".join(
            f"{r} #{i}: {why}" for r, i, why in res.skipped[:6]), ""]
    snaps = t.groupby(["run", "snapshot"]).first().reset_index()
    n_ok = int(t["status"].isin(MEASURED).sum())
    pre = int(t["status"].str.startswith("pre-empted").sum())
    lines += [f"{res.n_snapshots} steady-state snapshots of {snaps['run'].nunique()} runs "
              f"({', '.join(sorted(snaps['run'].unique()))}), each brought to rest at v = 0 (after "
              f"{_span(snaps['settle_time'], '.0f')} time units and {_span(snaps['settle_t1'], '.0f')} T1s; "
              f"<F> at rest {_span(snaps['F'], '.3f')}), then {len(t)} bonds tried with their tractions "
              f"frozen: {n_ok} collapsed, {pre} pre-empted by another bond.", ""]
    why = _slope_unmeasured(res)
    if why is None:
        lines += [f"**df ~ l^s with s = {round_to_error(res.slope, res.slope_err)}** (log-log least squares over the "
                  "collapsed bonds; error from resampling whole snapshots).", ""]
    else:
        lines += [f"The slope s of df ~ l^s is not measured: {why}.", ""]
    if res.skipped:
        lines += ["Snapshots left out: " + "; ".join(f"{r} #{i}: {why}" for r, i, why in res.skipped[:6]), ""]
    return lines


def _exponents(rep) -> dict:
    if rep is None:
        return {}
    return {r["name"]: [r["value"], r["err"]] for r in rep.exponents_rows}


def _slug(label: str) -> str:
    return "".join(ch if ch.isalnum() or ch in "-_" else "_" for ch in label).strip("_")


def _snapshot_figure(digests):
    """The last snapshot of the slowest, largest run, with traction arrows (the cells of the T1s
    since the snapshot before outlined, and named in a legend), and its F(v t), in the model's
    units; titled with the run, its N and v (and, for a torn run, how far its curve goes)."""
    import matplotlib.pyplot as plt

    from ..analysis._base import axis_label
    from ..analysis.report import _speed, _suptitle
    from ..viz.tissue import plot_tissue

    cands = [d for d in digests if "snap_vertices" in d.arrays]
    if not cands:
        return None
    best = max(cands, key=lambda d: (-d.config["v"], d.config["n_cells"], d.name))
    v = float(best.config["v"])
    fig = plt.figure(figsize=(8.0, 3.4))
    ax0 = fig.add_subplot(1, 2, 1)
    hl = best.snapshot_highlight
    # digest.make_digest: the cells of the T1 events after the snapshot before the last, up to it.
    plot_tissue(best.tissue(), ax=ax0, color_by="sides", arrows=True, highlight_cells=hl if len(hl) else None,
                time=float(best.header["snapshot"]["time"]),
                highlight_label="cells of the T1s since the snapshot before")
    ax = fig.add_subplot(1, 2, 2)
    ax.plot(best.arrays["coarse_vt"], best.arrays["coarse_F"], lw=0.7)
    ax.set_xlabel(axis_label("v t" + (" (quasistatic: D)" if v == 0 else ""), "length"))
    ax.set_ylabel(axis_label("F", "force"))
    cens = best.header.get("censor") if _analysed(best) else None
    torn = f"; torn, its loading curve up to v t = {float(cens['used_vt']):.1f}" if cens else ""
    _suptitle(fig, f"N = {best.config['n_cells']}, {_speed(v)}: the last snapshot of {best.name} (the largest N at "
                   f"the slowest v) and its loading curve{torn}")
    return fig


#: Frames of the report's movie, at most (snapshots are thinned to fit).
MOVIE_FRAMES = 80


def _movie(out: Path, dest: Path, digests) -> dict | None:
    """The movie of the finished run with the most snapshots (at least 10), as a GIF in
    ``out/report/movie.gif``, made again only when the run is newer (a study of digests only
    keeps the one it has), and copied to ``dest``. Returns its run and path."""
    import vertexflow as vf

    from ..viz import movie

    cands = [d for d in digests if d.state == "finished" and _n_snapshots(d) >= 10]
    if not cands:
        return None
    best = max(cands, key=lambda d: (_n_snapshots(d), d.config["n_cells"], d.name))
    path = out / REPORT_DIR / "movie.gif"
    stamp = out / REPORT_DIR / "movie.source"
    source = f"{best.name} {_n_snapshots(best)}"
    fresh = path.is_file() and stamp.is_file() and stamp.read_text() == source
    if not fresh:
        if not run_dir(out, best.name).is_dir():
            return None
        run = vf.open_run(run_dir(out, best.name))
        path.parent.mkdir(parents=True, exist_ok=True)
        every = max(1, -(-run.n_snapshots // MOVIE_FRAMES))
        written = movie(run, path, fps=8.0, jobs=1, every=every, size=(720, 315), dpi=90, progress=False)
        if Path(written) != path:
            return None
        stamp.write_text(source)
    _copy_cache(path, dest / REPORT_DIR / "movie.gif")
    return {"run": best.name, "path": (REPORT_DIR + "/movie.gif"), "frames": _n_snapshots(best)}


def _study_meta(index: dict, digests) -> dict:
    import numba
    import scipy

    wall = sum(float(d.header["status"].get("wall_seconds") or 0.0) for d in digests)
    return {"vertexflow": __version__, "python": platform.python_version(), "numpy": np.__version__,
            "scipy": scipy.__version__, "numba": numba.__version__,
            "runs": sum(d.state == "finished" for d in digests),
            "core_hours": wall / 3600.0, "cost": study_cost(digests),
            "study": index.get("study", {}), "sweep": index.get("sweep", {})}


def _kind(d) -> str:
    cfg = d.config
    if cfg.get("driver") == "quasistatic":
        return "quasistatic"
    return "adaptive" if cfg.get("dt_mode") == "adaptive" else "fixed"


def study_cost(digests) -> dict:
    """Core-hours the study's runs took (the wall time of each run, which runs on one core),
    by kind: ``adaptive``, ``fixed`` (with the fixed-step twins of adaptive runs also apart as
    ``twins``) and ``quasistatic``; ``all``. The runs' own clocks, so a run slowed by other
    work on its core counts that too."""
    _, pairs = split_pairs(list(digests))
    twins = {f.name for _, f in pairs}
    out = {"all": 0.0, "adaptive": 0.0, "fixed": 0.0, "quasistatic": 0.0, "twins": 0.0}
    for d in digests:
        h = float(d.header["status"].get("wall_seconds") or 0.0) / 3600.0
        out["all"] += h
        out[_kind(d)] += h
        if d.name in twins:
            out["twins"] += h
    return out


def _cost_words(c: dict) -> str:
    parts = [f"{c[k]:.3g} {k}" for k in ("adaptive", "fixed", "quasistatic") if c.get(k)]
    if c.get("twins") and c.get("all"):
        parts.append(f"fixed-step twins {c['twins']:.3g}, {100 * c['twins'] / (c['all'] - c['twins']):.0f} % of the rest")
    return ", ".join(parts)


def _censored_in(rep, stopped: list[dict]) -> list[tuple[str, float]]:
    """The torn runs of ``stopped`` that entered the analysis ``rep``, with the ``v t`` each
    entered up to."""
    names = set(rep.choices.get("steady_state", {}))
    return [(r["name"], r["used_vt"]) for r in stopped if "used_vt" in r and r["name"] in names]


def _markdown(out: Path, dest: Path, sections: list[dict], missing: list[str], meta: dict) -> str:
    from ..analysis.report import choices_text, not_measured_text, summary_markdown

    stopped = meta.get("stopped", [])
    n_censored = sum("used_vt" in r for r in stopped)
    lines = [f"# Study report: {meta['study'].get('name', out.name)}", "",
             f"{meta['runs']} finished runs" + (f" and {n_censored} torn runs up to their tear" if n_censored else "")
             + f", {meta['core_hours']:.3g} core-hours of simulation"
             + (f" ({_cost_words(meta['cost'])})" if meta.get("cost") else "") + "; "
             f"vertexflow {meta['vertexflow']} (Python {meta['python']}, numpy {meta['numpy']}, scipy "
             f"{meta['scipy']}, numba {meta['numba']}).", ""]
    others = [m for m in missing if m not in {r["name"] for r in stopped}]
    if stopped:
        torn = sum(r["cause"] == "torn" for r in stopped)
        lines += [f"**{len(stopped)} runs were stopped by the physics**, {torn} because the tissue tore (see 'The "
                  "tearing limit' in the study docs). A torn run enters the analysis up to "
                  f"{TEAR_MARGIN:g} time units (or one loading length, if longer) before its tear: leaving it out "
                  "would keep only the runs that happened to hold together. Other stops are left out.", "",
                  "| run | cause | v t at the stop | analysed up to v t |", "| --- | --- | ---: | ---: |"]
        lines += [f"| {r['name']} | {r['cause']} | {r['vt']:.1f} | "
                  + (f"{r['used_vt']:.1f} |" if "used_vt" in r else "left out |") for r in stopped] + [""]
    if others:
        lines += [f"**{len(others)} runs are not finished** and are left out: {', '.join(others[:20])}"
                  + (" ..." if len(others) > 20 else ""), ""]
    for s in sections:
        pairs = f", and {s['pairs']} fixed-step twins of adaptive runs" if s.get("pairs") else ""
        lines += [f"## Conventions: {s['label']} ({s['runs']} runs{pairs})", ""]
        if s.get("sheared"):
            lines += ["**Uniform shear** (the sheared box, docs/shear.md): in every table and figure `F` is the shear "
                      "spring's stress `sigma` (K A0), `v` its strain rate, `v t` its strain, `kappa` is `kappa_gamma` "
                      "and `N` the box's area `A / A0`, so that `S = N dF / kappa` is `A d sigma / kappa_gamma`; the "
                      "quasistatic runs are athermal quasistatic shear. The estimators are the traction's.", ""]
        if "error" in s:
            lines += [f"Not analysed: {s['error']}", ""]
            continue
        rep = s["report"]
        lines += ["### Exponents", "", summary_markdown(rep), ""]
        how = choices_text(rep, censored=_censored_in(rep, stopped))
        if how:
            lines += ["**How the numbers were chosen.** " + " ".join(how), ""]
        if rep.skipped:
            lines += ["**Not measured** (no row above; the would-be values, where there are any, only in the "
                      "choices below):", "", *(f"* {t}" for t in not_measured_text(rep)), ""]
        if rep.relations_markdown:
            lines += ["### Scaling relations", "", rep.relations_markdown, ""]
        if s.get("stepping") is not None:
            lines += ["### Time stepping", "", s["stepping"].markdown, ""]
        if s.get("sheared"):
            lines += ["### Collapse tension", "", "Not measured: the collapse tension is that of a bond under "
                      "frozen tractions, and the sheared box carries none.", ""]
        lines += _collapse_markdown(s.get("collapse"))
        lines += ["### Figures", ""]
        for p in s["figures"]:
            rel = p.relative_to(dest)
            lines += [f"![{p.stem}]({rel.as_posix()})", "", f"*{CAPTIONS.get(p.stem) or OPTIONAL_CAPTIONS.get(p.stem, p.stem)}*", ""]
        lines += ["### Choices", "", "```json", json.dumps(rep.choices, indent=1, default=str)[:6000], "```", ""]
    if meta.get("movie"):
        mv = meta["movie"]
        lines += ["## Movie", "", f"![movie]({mv['path']})", "",
                  f"*The run {mv['run']}: the tissue coloured by side number with traction arrows, and its loading "
                  "curve; cells of each T1 outlined.*", ""]
    lines += ["## Configuration", "", "The sweep as run (`study.toml`):", "", "```json",
              json.dumps(meta["sweep"], indent=1, default=str)[:20000], "```", ""]
    return "\n".join(lines)


CAPTIONS = {
    "tissue": "The tissue at the end of the slowest, largest run, and its loading curve F(v t).",
    "loading": "F against v t for every run; dotted: the start of the steady state of each run.",
    "mean_loading": "Ensemble mean <F>(v t) for each v at the largest N; dashed: the yield traction F_c(N) of the "
                    "Herschel-Bulkley fit of the flow curve.",
    "avalanche_scan": "Avalanche statistics against the sampling interval delta_t: too small splits avalanches, "
                      "too large merges them.",
    "size_distribution": "P(S) at the reference (N, v) with the maximum-likelihood power law.",
    "durations": "Duration T against size S, with the fit of T ~ S^(z/d_f).",
    "finite_size": "Cutoff S_c against N (d_f) and the collapse of P(S).",
    "velocity_check": "Avalanche statistics at the speeds of the study.",
    "pseudogap": "C(l) of bond lengths after avalanches, theta and its dependence on the fit window.",
    "collapse_tension": "Collapse tension df against bond length l on steady-state snapshots of the slowest, "
                        "largest runs, brought to rest at v = 0 and then held with their tractions frozen; "
                        "one colour per snapshot, the line the pooled power-law fit.",
    "flow_curve": "Flow curves v against <F> with the Herschel-Bulkley fits per N.",
    "relations": "The scaling relations, both sides with their uncertainties.",
}
#: Captions of the figures that only some studies have (quasistatic runs among them).
OPTIONAL_CAPTIONS = {
    "flow_curve_qs": "The Herschel-Bulkley fit through the quasistatic limit: each size's quasistatic steady "
                     "<F> taken as F_c(N), and v against <F> - F_c of the driven runs.",
}


def _html(markdown: str, out: Path) -> str:
    """A self-contained HTML page of the report: the figures embedded as data URIs."""
    body = []
    in_code = False
    table: list[str] = []

    def flush_table():
        if not table:
            return
        rows = [r.strip().strip("|").split("|") for r in table if not set(r.strip()) <= set("|-: ")]
        body.append("<table>" + "".join(
            "<tr>" + "".join(f"<{'th' if i == 0 else 'td'}>{html.escape(c.strip())}</{'th' if i == 0 else 'td'}>"
                             for c in row) + "</tr>" for i, row in enumerate(rows)) + "</table>")
        table.clear()

    for line in markdown.splitlines():
        if line.startswith("```"):
            flush_table()
            body.append("</pre>" if in_code else "<pre>")
            in_code = not in_code
            continue
        if in_code:
            body.append(html.escape(line))
            continue
        if line.startswith("|"):
            table.append(line)
            continue
        flush_table()
        if line.startswith("!["):
            alt, src = line[2:].split("](", 1)
            src = src.rstrip(")")
            data = base64.b64encode((out / src).read_bytes()).decode()
            kind = "gif" if src.endswith(".gif") else "png"
            body.append(f'<figure><img alt="{html.escape(alt)}" src="data:image/{kind};base64,{data}"/></figure>')
        elif line.startswith("#"):
            level = len(line) - len(line.lstrip("#"))
            body.append(f"<h{level}>{html.escape(line[level:].strip())}</h{level}>")
        elif line.startswith("*") and line.endswith("*") and len(line) > 2:
            body.append(f"<figcaption>{html.escape(line.strip('*'))}</figcaption>")
        elif line.strip():
            body.append(f"<p>{html.escape(line).replace('**', '')}</p>")
    flush_table()
    style = ("body{font-family:sans-serif;max-width:1000px;margin:2em auto;padding:0 1em}"
             "img{max-width:100%}table{border-collapse:collapse}td,th{border:1px solid #ccc;padding:2px 6px;"
             "font-size:90%}pre{background:#f6f6f6;padding:1em;overflow:auto;font-size:80%}")
    return ("<!DOCTYPE html><html><head><meta charset='utf-8'><title>vertexflow study report</title>"
            f"<style>{style}</style></head><body>" + "\n".join(body) + "</body></html>\n")


def fixed_step_estimate(preset: str, conventions: str) -> dict:
    """What ``preset`` would cost at fixed steps (every driven run at ``dt_mode = fixed``, its
    own ``dt``), costing each run at its cap, by the calibration on this machine: the yardstick
    the measured cost of an adaptive study is set against (benchmarks/README.md)."""
    from .sweep import RUN_OVERHEAD_S, calibrate, cell_steps

    sp = preset_sweep(preset, conventions)
    s = calibrate()
    total = 0.0
    for r in sp.runs:
        cfg = r.config
        if cfg.dt_mode == "adaptive":
            cfg = cfg.model_copy(update={"dt_mode": "fixed", "dt_cap": None})
        total += cell_steps(cfg) * s + RUN_OVERHEAD_S
    return {"core_hours": total / 3600.0, "s_per_cell_step": s, "runs": len(sp.runs)}


def cost(sweep: Sweep, out: Path, workers: int) -> dict:
    """Estimated core-hours and wall hours of what is left of ``sweep`` in ``out`` on ``workers``
    workers (``sweep.estimate``); ``upper_bound`` is true when some run ends once it has been
    steady long enough, so that the estimate, every run driven to its ``until``, is the most."""
    from .sweep import calibrate, estimate, plan

    est = estimate(plan(sweep, out), workers, calibrate())
    est["upper_bound"] = any(r.config.steady_window or r.config.steady_avalanches for r in sweep.runs)
    return est


# --- two studies side by side -----------------------------------------------------------------

#: The exponents and values a comparison shows first, in this order (the rest follow).
COMPARE_FIRST = ("tau", "z_over_df", "d_f", "theta", "beta", "nu", "F_c_inf")


def _summary(out: Path) -> dict:
    path = Path(out) / REPORT_DIR / "summary.json"
    if not path.is_file():
        raise SweepError(f"{out} has no report yet ({path} is missing): run 'vertexflow report {out}' first")
    try:
        return json.loads(path.read_text())
    except (json.JSONDecodeError, UnicodeDecodeError) as err:
        raise SweepError(f"{path} is not a usable summary ({err})") from None


def _flow_points(out: Path, label: str):
    import pandas as pd

    path = Path(out) / REPORT_DIR / _slug(label) / "flow_points.csv"
    return pd.read_csv(path) if path.is_file() else None


def _measured(x) -> tuple[float, float] | None:
    """``(value, err)`` of a summary's exponent if it is a measurement
    (``analysis._base.unmeasured_reason``), else None: a summary read back is checked again,
    as it may hold a row whose error exceeds its value, which is no measurement."""
    from ..analysis._base import unmeasured_reason

    if not x or x[0] is None or x[1] is None:
        return None
    return (float(x[0]), float(x[1])) if unmeasured_reason(float(x[0]), float(x[1])) is None else None


def _cell(x) -> str:
    from ..analysis._base import round_to_error

    return round_to_error(*x) if x else "not measured"


def _columns(studies) -> list[tuple[str, str, dict, str]]:
    """(study, label, group of its summary, driving) of every group of every study, in order."""
    out = []
    for x in studies:
        s = _summary(x)
        out += [(Path(x).name, label, g, driving(s)) for label, g in s["groups"].items()]
    return out


#: What drives a study's tissue, by the space of its runs: the traction quantities (``F``) of a
#: study in uniform shear are the shear spring's stress (``sigma``), another quantity.
DRIVINGS = {"sheared": "uniform shear"}
RANDOM_TRACTION = "random traction"
#: A summary row named so is in the units of the drive (``F``, or ``sigma`` in uniform shear):
#: two studies of different drivings are not compared on it.
DRIVE_UNITS_PREFIX = "F_"
OTHER_DRIVING = "another quantity"


def driving(summary: dict) -> str:
    """The driving of the study whose report ``summary`` is (``DRIVINGS``; random traction on the
    sphere and on the flat box), from its sweep's base geometry."""
    base = (summary.get("sweep") or {}).get("base") or {}
    return DRIVINGS.get(str(base.get("geometry", "sphere")), RANDOM_TRACTION)


def _comparable(name: str, da: str, db: str) -> bool:
    """Whether row ``name`` of a study of driving ``da`` may be compared with one of ``db``."""
    return da == db or not name.startswith(DRIVE_UNITS_PREFIX)


#: A difference of two measurements beyond this many combined errors is reported as one.
DIFFERS_BEYOND = 2.0


def side_by_side(studies) -> str:
    """One Markdown table of every quantity of every group of ``studies`` (two or more study
    directories with reports), a column each, rounded to its error, and for each column after
    the first its difference from the first in combined errors (bold beyond
    ``DIFFERS_BEYOND``); what a study does not measure says so."""
    cols = _columns(studies)
    names = [n for n in COMPARE_FIRST if any(n in g.get("exponents", {}) for _, _, g, _ in cols)]
    names += sorted({n for _, _, g, _ in cols for n in g.get("exponents", {})} - set(names))
    mixed = len({d for *_, d in cols}) > 1
    heads = [f"{s} ({label}, {g['runs']} runs{', ' + d if mixed else ''})" for s, label, g, d in cols]
    short = [f"{s} ({label})" for s, label, _, _ in cols]
    lines = ["| quantity | " + " | ".join(heads) + " | "
             + " | ".join(f"{h} from {short[0]}, in errors" for h in short[1:]) + " |",
             "| --- |" + " ---: |" * (2 * len(heads) - 1)]
    for n in names:
        vals = [_measured(g.get("exponents", {}).get(n)) for _, _, g, _ in cols]
        diffs = []
        for v, col in zip(vals[1:], cols[1:]):
            if not _comparable(n, cols[0][3], col[3]):
                diffs.append(OTHER_DRIVING if vals[0] and v else "")
            elif vals[0] and v:
                z = abs(v[0] - vals[0][0]) / float(np.hypot(v[1], vals[0][1]))
                diffs.append(f"**{z:.1f}**" if z > DIFFERS_BEYOND else f"{z:.1f}")
            else:
                diffs.append("")
        lines.append(f"| {n} | " + " | ".join(_cell(v) for v in vals) + " | " + " | ".join(diffs) + " |")
    return "\n".join(lines)


def compare_figure(studies, path: str | Path) -> Path:
    """One figure of ``studies`` side by side, written to ``path`` (a ``.pdf`` beside a ``.png``):
    (a) the avalanche-size distribution P(S) of each study's reference group (its largest N at its
    slowest driving, where ``tau`` is measured), log-binned, with its ``tau``; (b) its flow curve
    at the size of its yield point, ``v`` against ``<F> / F_c - 1`` (``F_c`` its ``F_c(N)``), whose
    slope is ``beta``. Each reads the study's report (``sizes.csv``, ``flow_points.csv``,
    ``summary.json``)."""
    import matplotlib.pyplot as plt
    import pandas as pd

    from ..analysis._base import round_to_error

    path = Path(path)
    fig, (ax, bx) = plt.subplots(1, 2, figsize=(8.0, 3.4))
    for k, x in enumerate(studies):
        for label, g in _summary(x)["groups"].items():
            color = f"C{k}"
            name = f"{Path(x).name} ({label})"
            folder = Path(x) / REPORT_DIR / _slug(label)
            ex = g.get("exponents", {})
            sizes = folder / "sizes.csv"
            if sizes.is_file():
                t = pd.read_csv(sizes)
                S = t["S"].to_numpy()
                S = S[S > 0]
                if len(S) > 1:
                    edges = np.geomspace(S.min(), S.max() * 1.0001, 16)
                    h, _ = np.histogram(S, edges)
                    dens = h / (len(S) * np.diff(edges))
                    mid = np.sqrt(edges[1:] * edges[:-1])
                    tau = _measured(ex.get("tau"))
                    tag = f", tau = {round_to_error(*tau)}" if tau else ", tau not measured"
                    ax.loglog(mid[h > 0], dens[h > 0], "o-", ms=3, lw=0.8, color=color,
                              label=f"{name}: N = {int(t['n_cells'].iloc[0])}{tag}")
            flow = _flow_points(x, label)
            if flow is None:
                continue
            for n in sorted(set(flow["n_cells"])):
                fc = _measured(ex.get(f"F_c(N={n})"))
                rows = flow[(flow["n_cells"] == n) & (flow["v"] > 0)]
                if not fc or len(rows) < 2:
                    continue
                excess = rows["F_mean"].to_numpy() / fc[0] - 1.0
                keep = excess > 0
                beta = _measured(ex.get("beta"))
                tag = f", beta = {round_to_error(*beta)}" if beta else ""
                bx.loglog(excess[keep], rows["v"].to_numpy()[keep], "s-", ms=3, lw=0.8, color=color,
                          label=f"{name}: N = {n}{tag}")
                break
    ax.set_xlabel("avalanche size S (cells)")
    ax.set_ylabel("P(S)")
    ax.set_title("(a) avalanche sizes", fontsize=9)
    bx.set_xlabel(r"$\langle F\rangle / F_c - 1$")
    bx.set_ylabel("driving rate v")
    bx.set_title("(b) flow curves", fontsize=9)
    from matplotlib.ticker import NullFormatter

    bx.xaxis.set_minor_formatter(NullFormatter())  # a short decade: minor labels would overlap
    bx.yaxis.set_minor_formatter(NullFormatter())
    for a in (ax, bx):
        if a.lines:
            a.legend(fontsize=6, frameon=False)
    fig.tight_layout()
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=150)
    fig.savefig(path.with_suffix(".pdf"))
    plt.close(fig)
    return path


def compare_studies(a: str | Path, b: str | Path, *more: str | Path) -> str:
    """Markdown that sets the reports of two or more studies side by side (say the same preset
    under the two conventions, or on the sphere, the flat box and in uniform shear): one table of
    every quantity of every study (``side_by_side``), then each study against the first: every
    exponent of each with its error, the difference and how many combined standard errors it is,
    and the steady ``<F>`` at each (N, v) both studies have. Every number is rounded to its error
    (a difference to the combined error); a quantity a study does not measure says so.

    Reads each study's ``report/summary.json`` and flow points (``vertexflow report`` writes
    them). Raises ``SweepError`` if a study has no report.
    """
    studies = (a, b, *more)
    lines = [f"# {', '.join(Path(x).name for x in studies)} side by side", "",
             f"Differences beyond {DIFFERS_BEYOND:g} combined errors are bold.", "", side_by_side(studies), ""]
    for other in studies[1:]:
        lines += _pair_markdown(a, other)
    return "\n".join(lines)


def _pair_markdown(a: str | Path, b: str | Path) -> list[str]:
    """The sections of ``compare_studies`` of study ``b`` against ``a``."""
    from ..analysis._base import round_to_error, round_value

    sa, sb = _summary(a), _summary(b)
    da, db = driving(sa), driving(sb)
    lines = [f"# {Path(a).name} against {Path(b).name}", ""]
    if da != db:
        lines += [f"{Path(a).name} is driven by {da}, {Path(b).name} by {db}: the rows in the units of "
                  f"the drive (`{DRIVE_UNITS_PREFIX}...`: a traction against a shear stress) are "
                  "other quantities, shown without a difference.", ""]
    for la, ga in sa["groups"].items():
        for lb, gb in sb["groups"].items():
            ea, eb = ga.get("exponents", {}), gb.get("exponents", {})
            names = [n for n in COMPARE_FIRST if n in ea or n in eb]
            names += sorted(n for n in set(ea) | set(eb) if n not in names)
            ha, hb = (la, lb) if la != lb else (f"{Path(a).name} ({la})", f"{Path(b).name} ({lb})")
            lines += [f"## {la} ({ga['runs']} runs) against {lb} ({gb['runs']} runs)", "",
                      f"| quantity | {ha} | {hb} | difference (second - first) | in combined errors |",
                      "| --- | ---: | ---: | ---: | ---: |"]
            for n in names:
                va, vb = _measured(ea.get(n)), _measured(eb.get(n))
                if va and vb and not _comparable(n, da, db):
                    lines.append(f"| {n} | {_cell(va)} | {_cell(vb)} | {OTHER_DRIVING} | |")
                elif va and vb:
                    d = vb[0] - va[0]
                    e = float(np.hypot(va[1], vb[1]))
                    lines.append(f"| {n} | {_cell(va)} | {_cell(vb)} | {round_value(d, e, sign=True)} | "
                                 f"{abs(d) / e:.1f} |")
                else:
                    lines.append(f"| {n} | {_cell(va)} | {_cell(vb)} | | |")
            fa, fb = _flow_points(a, la), _flow_points(b, lb)
            if fa is not None and fb is not None and da == db:
                m = fa.merge(fb, on=["n_cells", "v"], suffixes=("_a", "_b"))
                if len(m):
                    lines += ["", f"Steady `<F>` where both have runs ({ha} / {hb}):", "",
                              "| N | v | " + ha + " | " + hb + " | difference |", "| ---: | ---: | ---: | ---: | ---: |"]
                    for r in m.itertuples():
                        e = float(np.hypot(r.F_err_a, r.F_err_b))
                        lines.append(f"| {r.n_cells} | {r.v:g} | {round_to_error(r.F_mean_a, r.F_err_a)} | "
                                     f"{round_to_error(r.F_mean_b, r.F_err_b)} | "
                                     f"{round_value(r.F_mean_b - r.F_mean_a, e, sign=True)} |")
            lines.append("")
    return lines


# --- the docs' tables, generated from shipped digests -----------------------------------------

#: The quantities of a study's headline table, in this order (then F_c(N) and F_qs(N) by size).
HEADLINE = ("tau", "z_over_df", "d_f", "d_f_collapse", "theta", "beta", "beta_qs", "nu", "F_c_inf")
#: The headline rows shown even where no set of conventions measures them ("not measured").
HEADLINE_ALWAYS = ("tau", "z_over_df", "d_f", "theta", "beta")
#: A generated table in the docs: ``<!-- vertexflow-table: PATH -->`` ... ``<!-- /vertexflow-table -->``,
#: PATH a study or digest directory relative to the repository.
TABLE_OPEN, TABLE_CLOSE = "<!-- vertexflow-table: ", "<!-- /vertexflow-table -->"


def headline_table(summary: dict) -> str:
    """The headline exponents of a report's ``summary`` as Markdown, values rounded to their
    errors (``analysis._base.round_to_error``); one column per set of conventions. A quantity
    that is not a measurement (absent, or an error that is not finite or exceeds the value)
    reads "not measured"; the headline uses the MLE ``tau`` and the moment-ratio ``d_f``
    (docs/analysis.md)."""
    from ..analysis._base import round_to_error

    groups = summary["groups"]
    measured = {g: {q: x for q, x in groups[g]["exponents"].items() if _measured(x)} for g in groups}
    labels = sorted(groups)
    names = [q for q in HEADLINE if q in HEADLINE_ALWAYS or any(q in measured[g] for g in labels)]
    extra = sorted({q for g in labels for q in measured[g] if q.startswith(("F_c(N=", "F_qs(N="))},
                   key=lambda q: (q.split("(")[0], int(q.split("=")[1].rstrip(")"))))
    lines = ["| quantity | " + " | ".join(f"{g} ({groups[g]['runs']} runs)" for g in labels) + " |",
             "| --- |" + " ---: |" * len(labels)]
    for q in names + extra:
        cells = []
        for g in labels:
            x = measured[g].get(q)
            cells.append(round_to_error(x[0], x[1]) if x else "not measured")
        lines.append(f"| `{q}` | " + " | ".join(cells) + " |")
    return "\n".join(lines)


def docs_tables(doc: str | Path, root: str | Path, *, update: bool = False, n_boot: int = 200) -> list[str]:
    """The generated tables of ``doc`` regenerated from the studies they name (paths relative to
    ``root``, the repository): the names of those that differ from the text, which ``update``
    rewrites. The report of each study is made in a temporary directory."""
    import tempfile

    doc = Path(doc)
    text = doc.read_text()
    out, pos, stale = [], 0, []
    while True:
        i = text.find(TABLE_OPEN, pos)
        if i < 0:
            out.append(text[pos:])
            break
        j = text.index("-->", i) + 3
        k = text.index(TABLE_CLOSE, j)
        rel = text[i + len(TABLE_OPEN):j - 3].strip()
        with tempfile.TemporaryDirectory() as tmp:
            summary = build_report(Path(root) / rel, n_boot=n_boot, to=tmp)
        table = "\n" + headline_table(summary) + "\n"
        if text[j:k] != table:
            stale.append(rel)
        out += [text[pos:j], table, TABLE_CLOSE]
        pos = k + len(TABLE_CLOSE)
    if update and stale:
        doc.write_text("".join(out))
    return stale

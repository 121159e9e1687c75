"""The run configuration: one typed, validated record, written with every run.

Every field has a MODEL.md name and a description with its unit; its type, allowed range and
default are read from its declaration by ``describe_field``, which is where the command line
takes its options from. Bad input raises ``ConfigError`` with one line naming the parameter and
its allowed range, before any work starts.

A run's ``config.toml`` carries ``format_version`` (``FORMAT_VERSION``). Version 1, the
layout before the field existed, has the same parameters and loads unchanged; a file from a
newer vertexflow, or with a version this one never wrote, is refused with the reason.
"""

from __future__ import annotations

import tomllib
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Literal, get_args, get_origin

from pydantic import BaseModel, ConfigDict, Field, ValidationError, model_validator

from ..errors import ConfigError, VertexflowError

#: Explicit Euler is limited by the area-elastic modes (stiffness ~K): at Lambda = 0.1 a
#: relaxing N = 200 tissue integrates at dt = 0.16 and inverts cells within a few steps at
#: dt = 0.25, for l_T1 = 0.002 and 0.04 alike (the short-bond transverse modes, stiffness
#: ~Lambda / l, are cut off by the T1s). The bound keeps a margin below that.
DT_STABLE = 0.15
#: The traction springs add a mode of rate ~kappa (f_alpha relaxes through the cell's own
#: motion): an N = 40 tissue at v = 1e-3 runs at dt = 0.05 and blows up at 0.1 for kappa = 100,
#: runs at 0.005 and blows up at 0.01 for kappa = 1000. The bound is dt <= DT_SPRING / kappa.
DT_SPRING = 3.0

#: Adaptive steps (``dt_mode = "adaptive"``) are capped by default at ``DT_ADAPTIVE / (K + Lambda)``,
#: two thirds of the stability bound ``DT_STABLE``: near the cap the stiffest area modes decay
#: without overshoot (they blow up only above 0.2 to 0.25 at Lambda = 0.1, see DT_STABLE).
DT_ADAPTIVE = 0.1
#: Default bound on the local error estimate of an implicit step (``dt_mode = "implicit"``,
#: ``engine.implicit``), sqrt(A0) per vertex: a twentieth of MODEL.md's l_T1, the error a fixed
#: step of dt = 0.02 makes on a vertex moving at 0.05 and turning within one time unit.
IMPLICIT_TOL = 1e-4

#: Version of the layout of a run's config.toml; 1 is the layout without ``format_version``.
FORMAT_VERSION = 3
#: Side of a regular hexagon of area A0 = 1: the typical bond length of a relaxed tissue.
TYPICAL_BOND = (2.0 / (3.0 * 3.0 ** 0.5)) ** 0.5

_INT_FIELDS = ("n_cells", "seed", "lloyd_steps", "steady_avalanches")
#: Fields a configuration records but no user sets: filled in from what the user gave.
_FILLED_IN = ("initial_sha256",)
#: Fields that take true or false.
_BOOL_FIELDS = ("allow_large_dt",)
#: Fields that take a name or a path, not a number.
_TEXT_FIELDS = ("geometry", "shear_drive", "driver", "dt_mode", "polarity_transport", "conventions", "initial_points", "initial_file",
                "initial_format", "initial_sha256")

#: Named sets of conventions. ``model`` is MODEL.md's text (the field defaults); ``authors``
#: is what the authors' published code does, in vertexflow's units (MODEL.md, last section;
#: docs/conventions.md gives the reason for each item). Explicit values override a preset.
CONVENTIONS: dict[str, dict[str, Any]] = {
    "model": {},
    "authors": {"Lambda": 0.2, "polarity_transport": "project", "l_T1": 0.04, "t1_ratio": 1.25,
                "relax": 50.0},
}


#: A collapsing short bond closes at about 2 Lambda per time unit. Once ``Lambda dt > l_T1`` it
#: can step through zero length and stall, flipping sign every step without ever being shorter
#: than l_T1 at the end of a step, so its T1 is missed (40 735 such reversals during one
#: driven N = 100 run at dt = 0.04, l_T1 = 0.002; none at dt <= 0.02; docs/convergence.md).
#: The engine refuses ``dt > l_T1 / Lambda``; ``dt <= l_T1 / (2 Lambda)`` is the safe choice.
DT_T1 = 1.0

#: The driven shear's box strain is stepped explicitly with rate ``mu_gamma (sigma - sigma_xy)``;
#: its mode has the rate ``mu_gamma (G_affine + kappa_gamma)`` and is stable while ``dt`` times it
#: stays below 2. ``G_affine`` is 0.074 for a relaxed tissue at Lambda = 0.1 (docs/shear.md); the
#: bound ``dt mu_gamma (G_AFFINE_BOUND + kappa_gamma) <= 1`` takes three times that and half the
#: limit.
G_AFFINE_BOUND = 0.25
#: Rest of a quasistatic shear step by default (K A0^(3/2)): ``drivers.shear.REST_TOL``.
SHEAR_REST_TOL = 1e-6


def dt_max(Lambda: float, l_T1: float, K: float = 1.0, kappa: float = 0.0) -> float:
    """Largest time step the engine accepts (time units zeta/(K A0)).

    The smallest of the area-elastic stability bound ``DT_STABLE / (K + Lambda)``, the spring
    bound ``DT_SPRING / kappa`` and the T1 bound ``DT_T1 * l_T1 / Lambda`` (see each constant).
    """
    bound = DT_STABLE / (K + Lambda)
    if kappa > 0:
        bound = min(bound, DT_SPRING / kappa)
    if Lambda > 0:
        bound = min(bound, DT_T1 * l_T1 / Lambda)
    return bound


def adaptive_dt_cap(Lambda: float, kappa: float, K: float = 1.0) -> float:
    """Default largest adaptive step: ``min(DT_ADAPTIVE / (K + Lambda), DT_SPRING / kappa)``."""
    return min(DT_ADAPTIVE / (K + Lambda), DT_SPRING / kappa)


def stable_dt(Lambda: float, kappa: float, K: float = 1.0) -> float:
    """The stability bounds alone (no T1 bound): the most any step, adaptive or not, may be."""
    return min(DT_STABLE / (K + Lambda), DT_SPRING / kappa)


#: From this many cells on, random tissues take two Lloyd steps by default, below it one. The
#: chance that a Voronoi tissue holds a triangle small enough to collapse in the passive
#: relaxation under Lambda = 0.2 grows with N: after one step, 0 of 260 tissues at N = 100-200
#: and 0 of 20 at 400 stopped, but 1 of 50 at N = 800 and 1 of 20 at 1600; after two, none of
#: 50 at 400, 800 or 1600 under either conventions (docs/conventions.md). Below the threshold the
#: tissues, and so every run of earlier versions, stay as they were.
LLOYD_TWO_STEPS_FROM = 400


def default_lloyd_steps(n_cells: int) -> int:
    """Lloyd steps of a random initial tissue of ``n_cells`` cells when none are given."""
    return 1 if n_cells < LLOYD_TWO_STEPS_FROM else 2


#: Below this many cells a run is for tests only: at N = 30 and 40, 9 of 12 driven runs crushed a
#: cell within a few thousand time units (docs/study.md, "Sizes start at 100"). Not a refusal.
SAFE_CELLS = 100


def _times(factor: float, expr: str) -> str:
    """``factor expr`` as written in a formula (``expr`` alone for a factor of 1)."""
    return expr if factor == 1 else f"{factor:g} {expr}"


def _preset_words(name: str) -> str:
    """The values a preset of ``CONVENTIONS`` sets, as ``field`` value pairs."""
    return ", ".join(f"``{k}`` {_value_text(v)}" for k, v in CONVENTIONS[name].items())


def _number_text(x: float) -> str:
    """A bound or a default as written in a help text: 0.001, 5000, 2^63."""
    if isinstance(x, int):
        return f"2^{x.bit_length() - 1}" if x >= 2**32 and x & (x - 1) == 0 else str(x)
    return str(int(x)) if x.is_integer() and abs(x) < 1e15 else f"{x:g}"


def _value_text(value: Any) -> str:
    """A field's value as a configuration file writes it: true/false, numbers, names."""
    if isinstance(value, bool):
        return "true" if value else "false"
    if isinstance(value, (int, float)):
        return _number_text(value)
    return str(value)


class RunConfig(BaseModel):
    """Parameters of one run of the reference protocol (units: A0 = K = zeta = 1).

    Attributes mirror MODEL.md: ``n_cells`` (N), ``Lambda``, ``kappa``, ``v``, ``dt``,
    ``l_T1``, ``t1_ratio``; the protocol adds ``seed``, ``relax`` (passive relaxation time run
    first, T1s on, no traction), ``until`` (end of driving in units of spring displacement
    ``v t``), ``record_every`` (time units between samples; default ``min(1, duration/1000)``)
    and ``snapshot_every`` (time units between full-state snapshots; default: only the start
    and the end of driving).

    Driving until steady long enough: with ``steady_window`` (in units of ``v t``) and/or
    ``steady_avalanches``, the driving ends as soon as the run has been in steady state for
    ``steady_window`` and its steady part holds ``steady_avalanches`` avalanches, checked once
    per loading length (``v t`` = 1); ``until`` is then the most it is driven. The onset of the
    steady state is the analysis's rule evaluated on the run so far, ``2 <F>_late / kappa`` with
    ``<F>_late`` the mean F over the later half of the samples (``steady.steady_progress``).

    Conventions: ``polarity_transport`` (``corotate``: polarities turn with the cell, MODEL.md;
    ``project``: only re-projected onto the tangent plane, the authors' code) and
    ``conventions``, the preset (``CONVENTIONS``) whose values fill the fields not given.
    Initial tissue: ``initial_points`` (``voronoi``: Voronoi cells of uniform random centres,
    MODEL.md's text; ``lloyd``, the default: the same after ``lloyd_steps`` Lloyd iterations
    (default: one below ``LLOYD_TWO_STEPS_FROM`` = 400 cells, two from there on),
    see ``mesh.sphere_tissue``; docs/conventions.md has the study behind the default),
    or a tissue file ``initial_file`` (``initial_format`` from its extension when not given;
    ``initial_sha256`` is filled in from the file and checked when the run starts).

    Driver: ``driver`` ``driven`` (default: anchors dragged at speed ``v``) or ``quasistatic``
    (``vertexflow.drivers.quasistatic``: every anchor advanced by ``delta`` per load step, then the
    tissue relaxed at ``v = 0`` until its largest tangential vertex force is below ``rest_tol``,
    default ``kappa delta / 100``; a relaxation that goes ``rest_max_time`` time units, default
    5000, without a new T1 (flip-backs do not count), or 20 times that in all, is recorded as not
    at rest). A quasistatic run is driven to the total anchor displacement
    ``D = until`` and ignores ``v`` and ``record_every`` (one sample per load step);
    ``snapshot_every`` and ``steady_window`` are then displacements ``D``, like ``until``.

    Time step: ``dt_mode`` ``fixed`` (default: every step is ``dt``) or ``adaptive``: each step
    a whole multiple of ``dt`` (the floor), as large as the largest vertex speed and the shortest
    bond allow without a bond stepping over the T1 window, up to ``dt_cap`` (default
    ``adaptive_dt_cap``), and never past a recording time (``dynamics.adaptive_moves``;
    docs/convergence.md has the study behind it); or ``implicit``: the adaptive moves where the
    tissue moves fast, and backward-Euler steps with the energy's Hessian (``engine.implicit``)
    in the quiet phases, as long as the T1 window and their error bound ``implicit_tol``
    (default ``IMPLICIT_TOL``) allow, never past a recording time.

    Sheared box (``geometry`` ``sheared``; ``drivers.shear``, docs/shear.md): the flat box under
    Lees-Edwards conditions, no traction (``kappa`` and ``v`` unused), the box strain pulled
    through a spring of stiffness ``kappa_gamma`` whose far end strains at ``shear_rate``, with
    box mobility ``mu_gamma`` (``shear_drive`` ``spring``), or strained at ``shear_rate``
    (``rate``). The traction's ``v t`` and ``F`` become the spring's strain ``gamma_drive`` and
    stress ``sigma``, ``kappa`` becomes ``kappa_gamma``: ``until``, ``steady_window`` and the
    steady-state rule read them so. The relaxation holds the box at zero strain. Fixed steps.

    ``allow_large_dt`` (default false) lifts the T1 bound ``dt <= DT_T1 l_T1 / Lambda`` (never
    the stability bounds): collapsing bonds may then step over the T1 threshold and stall. It is
    for studies that show what a too large step does (docs/convergence.md), not for results.
    """

    model_config = ConfigDict(extra="forbid", frozen=True, allow_inf_nan=False)

    geometry: Literal["sphere", "periodic", "sheared"] = Field(
        "sphere", description=(
            "Space of the tissue: sphere, periodic (a flat bi-periodic box), or sheared (the flat box under "
            "Lees-Edwards conditions, driven by its strain, not by traction: docs/shear.md)"))
    n_cells: int = Field(200, ge=4, le=1_000_000,
                         description=f"Number of cells N (safe from {SAFE_CELLS}; see docs/study.md)")
    Lambda: float = Field(0.1, ge=0.0, le=10.0, description="Perimeter tension Lambda (K A0^(3/2))")
    kappa: float = Field(0.01, gt=0.0, le=1e3, description="Traction spring stiffness kappa (K A0)")
    v: float = Field(1e-3, gt=0.0, le=10.0, description="Anchor speed v (K A0^(3/2)/zeta)")
    dt: float = Field(0.01, gt=0.0, description=(
        "Time step (zeta/(K A0)); with ``dt_mode`` adaptive the smallest step; at most "
        f"min({DT_STABLE:g} / (1 + Lambda), {DT_SPRING:g} / kappa, {_times(DT_T1, 'l_T1 / Lambda')})"))
    l_T1: float = Field(0.002, gt=0.0, le=0.2, description="T1 threshold bond length l_T1 (sqrt(A0))")
    t1_ratio: float = Field(1.25, gt=1.0, le=10.0, description="Length of the new bond of a T1, in units of l_T1")
    seed: int = Field(0, ge=0, lt=2**63, description="Seed of all random streams")
    until: float = Field(2.0, gt=0.0, description=(
        "End of driving, in units of v t (sqrt(A0)); with ``steady_window`` or ``steady_avalanches``, "
        "the most it is driven; quasistatic runs: the total anchor displacement D; sheared box: the strain "
        "shear_rate t of the shear spring's far end"))
    relax: float = Field(100.0, ge=0.0, description=(
        "Passive relaxation time before driving, T1s on and no traction (zeta/(K A0))"))
    record_every: float | None = Field(None, gt=0.0, description=(
        "Time between samples (zeta/(K A0)), rounded to whole steps; quasistatic runs take one "
        "sample per load step"), json_schema_extra={"unset": "min(1, until / v / 1000)"})
    snapshot_every: float | None = Field(None, gt=0.0, description=(
        "Time between full-state snapshots (zeta/(K A0); quasistatic runs: anchor displacement D)"),
        json_schema_extra={"unset": "start and end of driving only"})
    steady_window: float | None = Field(None, gt=0.0, description=(
        "End the driving once the run has been in steady state this long (v t)"),
        json_schema_extra={"unset": "off"})
    steady_avalanches: int | None = Field(None, ge=1, le=10**9, description=(
        "End the driving once the steady part holds this many avalanches (with ``steady_window``: both)"),
        json_schema_extra={"unset": "off"})
    polarity_transport: Literal["corotate", "project"] = Field("corotate", description=(
        "corotate (polarities turn with the cell, MODEL.md) or project (only re-projected onto the "
        "tangent plane, the authors' code)"))
    conventions: Literal["model", "authors"] = Field("model", description=(
        "Preset of conventions, filling in the parameters not given: model (MODEL.md) or authors "
        f"({_preset_words('authors')})"))
    # Lloyd steps by default: no tiny cell collapses in the relaxation (docs/conventions.md);
    # ``lloyd_steps`` None is the size rule ``default_lloyd_steps``.
    initial_points: Literal["voronoi", "lloyd"] = Field("lloyd", description=(
        "Initial centres: voronoi (uniform random, Poisson) or lloyd (regularised by ``lloyd_steps`` "
        "Lloyd iterations)"))
    lloyd_steps: int | None = Field(None, ge=1, le=100, description="Lloyd iterations of ``initial_points`` lloyd",
                                    json_schema_extra={"unset": f"1 below {LLOYD_TWO_STEPS_FROM} cells, 2 from "
                                                                f"{LLOYD_TWO_STEPS_FROM}"})
    initial_file: str | None = Field(None, description=(
        "Start from this tissue file (.txt: the authors' format, .vtu, .vtk); it sets ``n_cells`` and "
        "``geometry``"), json_schema_extra={"unset": "a random tissue, see ``initial_points``"})
    initial_format: Literal["topospam", "vtu", "vtk"] | None = Field(None, description=(
        "Format of ``initial_file``"), json_schema_extra={"unset": "from the extension"})
    initial_sha256: str | None = Field(None, description=(
        "SHA-256 of ``initial_file``, checked whenever the run reads the file"),
        json_schema_extra={"unset": "filled in from the file"})
    allow_large_dt: bool = Field(False, description=(
        "Lift the T1 bound on dt (never the stability bounds), for studies of what a too large step "
        "does, not for results"))
    driver: Literal["driven", "quasistatic"] = Field("driven", description=(
        "driven (anchors at speed v) or quasistatic (advance every anchor by ``delta``, relax to rest, "
        "repeat to D = ``until``)"))
    delta: float = Field(0.02, gt=0.0, le=1.0, description="Quasistatic anchor advance per load step (sqrt(A0))")
    rest_tol: float | None = Field(None, gt=0.0, description=(
        "Quasistatic rest: largest tangential vertex force (K A0^(3/2)), below kappa delta / 2"),
        json_schema_extra={"unset": f"kappa delta / 100; sheared box {SHEAR_REST_TOL:g}"})
    rest_max_time: float = Field(5000.0, gt=0.0, le=1e7, description=(
        "Quasistatic: longest stretch of a relaxation without a new T1 before the load step is "
        "recorded as not at rest (zeta/(K A0))"))
    dt_mode: Literal["fixed", "adaptive", "implicit"] = Field("fixed", description=(
        "fixed (every step dt), adaptive (whole multiples of dt, as large as the vertex speeds and the "
        "shortest bond allow, up to ``dt_cap``) or implicit (adaptive moves, and backward-Euler steps in the "
        "quiet phases up to the T1 window and ``implicit_tol``)"))
    dt_cap: float | None = Field(None, gt=0.0, description=(
        "Largest adaptive explicit step (zeta/(K A0)), at most the stability bound"),
        json_schema_extra={"unset": f"max(dt, min({DT_ADAPTIVE:g} / (1 + Lambda), {DT_SPRING:g} / kappa))"})
    implicit_tol: float | None = Field(None, gt=0.0, le=0.1, description=(
        "Implicit steps: bound on their local error estimate |D - h u| / 2 per vertex (sqrt(A0))"),
        json_schema_extra={"unset": f"{IMPLICIT_TOL:g} with dt_mode implicit"})
    shear_rate: float = Field(1e-3, gt=0.0, le=1.0, description=(
        "Sheared box: strain rate of the shear spring's far end (K A0/zeta), the analogue of ``v``; "
        "``until`` is then its strain"))
    kappa_gamma: float = Field(0.01, gt=0.0, le=1e3, description=(
        "Sheared box: stiffness of the shear spring (K A0, stress per strain), the analogue of ``kappa``"))
    mu_gamma: float = Field(100.0, gt=0.0, le=1e4, description=(
        "Sheared box: mobility of the box strain (strain rate per stress, K A0/zeta per K A0)"))
    shear_drive: Literal["spring", "rate"] = Field("spring", description=(
        "Sheared box: spring (the strain pulled through the shear spring, stress drops measured) or rate "
        "(the strain rate imposed, the stress recorded)"))
    delta_gamma: float = Field(1e-3, gt=0.0, le=0.1, description=(
        "Sheared box, quasistatic (AQS): the strain of one step, each relaxed to rest"))

    @model_validator(mode="before")
    @classmethod
    def _check_types(cls, data: Any) -> Any:
        # Lax coercion would take True for 1 and "40" for 40; a config file never means that.
        if not isinstance(data, dict):
            return data
        data = {k: (str(v) if isinstance(v, Path) else v) for k, v in data.items()}
        for key in _TEXT_FIELDS:
            value = data.get(key)
            if value is not None and not isinstance(value, (str, Path)):
                raise ValueError(f"{key}: must be a name or a path (got {value!r})")
        for key, value in data.items():
            if key not in cls.model_fields or key in _TEXT_FIELDS or value is None:
                continue
            if key in _BOOL_FIELDS:
                if not isinstance(value, bool):
                    raise ValueError(f"{key}: must be true or false (got {value!r})")
                continue
            if isinstance(value, (bool, str)) or not hasattr(value, "__float__"):
                kind = "an integer" if key in _INT_FIELDS else "a number"
                raise ValueError(f"{key}: must be {kind} (got {value!r})")
            if key in _INT_FIELDS and float(value) != int(value):
                raise ValueError(f"{key}: must be an integer (got {value!r})")
        data = _apply_conventions(data)
        resolved = all(data.get(k) is not None for k in ("initial_format", "initial_sha256", "n_cells", "geometry"))
        if data.get("initial_file") is not None and not resolved:
            # A configuration that records all of these (a run's config.toml) is taken as it
            # is, so that a run resumes from its checkpoint even if the file has moved; the
            # runner checks the file against the hash whenever it reads it.
            data = _resolve_initial_file(data)
        return data

    @model_validator(mode="after")
    def _check_combinations(self) -> "RunConfig":
        if self.geometry in ("periodic", "sheared") and self.n_cells < 16:
            raise ValueError(f"n_cells: a periodic box needs at least 16 cells (got {self.n_cells})")
        if self.sheared:
            self._check_sheared()
        bound = dt_max(self.Lambda, self.l_T1, kappa=self.kappa)
        if self.allow_large_dt:  # only the T1 bound is lifted: stability still holds
            bound = dt_max(0.0, self.l_T1, kappa=self.kappa) if self.Lambda > 0 else bound
            bound = min(bound, DT_STABLE / (1.0 + self.Lambda))
        if self.dt > bound:
            why = ("collapsing bonds would step over the T1 threshold" if self.Lambda > 0
                   and bound == DT_T1 * self.l_T1 / self.Lambda else "stability")
            raise ValueError(f"dt = {self.dt:g} is too large ({why}): with Lambda = {self.Lambda:g}, "
                             f"kappa = {self.kappa:g} and l_T1 = {self.l_T1:g} it must be <= {bound:.4g}")
        if self.t1_ratio * self.l_T1 >= 0.5:
            raise ValueError(f"t1_ratio * l_T1 = {self.t1_ratio * self.l_T1:g} must stay well below the typical "
                             f"bond length (~{TYPICAL_BOND:.2f}): use t1_ratio * l_T1 < 0.5")
        if self.duration < self.dt:
            raise ValueError(f"the driving time until / {self._rate_name} = {self.duration:g} is shorter than one "
                             f"step (dt = {self.dt:g}): raise until or lower {self._rate_name}")
        if self.record_every is not None and self.record_every > self.duration:
            raise ValueError(f"record_every = {self.record_every:g} is longer than the driving time "
                             f"until / {self._rate_name} = {self.duration:g}: no sample would be recorded")
        if self.steady_window is not None and self.steady_window >= self.until:
            raise ValueError(f"steady_window = {self.steady_window:g} must be shorter than until = {self.until:g}, "
                             "the most the run is driven (both in units of v t)")
        if self.driver == "quasistatic" and self.sheared:
            if self.delta_gamma > self.until:
                raise ValueError(f"delta_gamma = {self.delta_gamma:g} is larger than until = {self.until:g}: no "
                                 "strain step would be made (both are strains)")
            if self.snapshot_every is not None and self.snapshot_every < self.delta_gamma:
                raise ValueError(f"snapshot_every = {self.snapshot_every:g} is shorter than one strain step "
                                 f"(delta_gamma = {self.delta_gamma:g}); for a quasistatic shear it is a strain")
        elif self.driver == "quasistatic":
            if self.delta > self.until:
                raise ValueError(f"delta = {self.delta:g} is larger than until = {self.until:g}: no load step "
                                 "would be made (both are anchor displacements)")
            if self.rest_tol is not None and self.rest_tol >= 0.5 * self.kappa * self.delta:
                raise ValueError(f"rest_tol = {self.rest_tol:g} must be below kappa delta / 2 = "
                                 f"{0.5 * self.kappa * self.delta:.3g}, or a load step would count as rest "
                                 "before the tissue has answered it")
            if self.snapshot_every is not None and self.snapshot_every < self.delta:
                raise ValueError(f"snapshot_every = {self.snapshot_every:g} is shorter than one load step "
                                 f"(delta = {self.delta:g}); for a quasistatic run it is a displacement")
        if self.implicit_tol is not None and self.dt_mode != "implicit":
            raise ValueError(f"implicit_tol = {self.implicit_tol:g} bounds the error of implicit steps: it needs "
                             "dt_mode = 'implicit'")
        if self.dt_cap is not None:
            if self.dt_mode == "fixed":
                raise ValueError(f"dt_cap = {self.dt_cap:g} is the largest adaptive step: it needs "
                                 "dt_mode = 'adaptive' or 'implicit'")
            top = stable_dt(self.Lambda, self.kappa)
            if not self.dt <= self.dt_cap <= top:
                raise ValueError(f"dt_cap = {self.dt_cap:g} must be between dt = {self.dt:g} and the "
                                 f"stability bound {top:.4g} (Lambda = {self.Lambda:g}, kappa = {self.kappa:g})")
        if self.dt_mode != "fixed" and self.quasistatic:
            raise ValueError(f"dt_mode = '{self.dt_mode}' is for driven runs: the quasistatic driver adapts the "
                             "steps of its relaxations itself")
        if 0 < self.relax < self.dt:
            raise ValueError(f"relax = {self.relax:g} is shorter than one step (dt = {self.dt:g}): "
                             "use relax = 0 or at least dt")
        if self.initial_file is None and (self.initial_format is not None or self.initial_sha256 is not None):
            raise ValueError("initial_format and initial_sha256 describe an initial_file, and none is given")
        return self

    def _check_sheared(self) -> None:
        if self.dt_mode != "fixed":
            raise ValueError(f"dt_mode = '{self.dt_mode}' is not for the sheared box: the driven shear takes fixed steps")
        bound = 1.0 / (self.mu_gamma * (G_AFFINE_BOUND + self.kappa_gamma))
        if self.dt > bound:
            raise ValueError(f"dt = {self.dt:g} is too large for the box strain (stability): with mu_gamma = "
                             f"{self.mu_gamma:g} and kappa_gamma = {self.kappa_gamma:g} it must be <= {bound:.4g}")

    @property
    def sheared(self) -> bool:
        """Whether the run drives the sheared box's strain (not the cells' tractions)."""
        return self.geometry == "sheared"

    @property
    def _rate_name(self) -> str:
        return "shear_rate" if self.sheared else "v"

    @property
    def drive_rate(self) -> float:
        """The rate of the drive: ``v`` (sqrt(A0) per time), or ``shear_rate`` in the sheared box."""
        return self.shear_rate if self.sheared else self.v

    @property
    def drive_stiffness(self) -> float:
        """The stiffness of the drive's springs: ``kappa``, or ``kappa_gamma`` in the sheared box."""
        return self.kappa_gamma if self.sheared else self.kappa

    @property
    def duration(self) -> float:
        """Driving time ``until / v`` (``until / shear_rate`` in the sheared box; time units)."""
        return self.until / self.drive_rate

    @property
    def quasistatic(self) -> bool:
        return self.driver == "quasistatic"

    def resolved(self) -> "RunConfig":
        """A copy with every default made explicit (record_every rounded to whole steps; for a
        quasistatic run ``rest_tol`` filled in and ``snapshot_every`` rounded to whole load steps)."""
        rec = self.record_every if self.record_every is not None else min(1.0, self.duration / 1000.0)
        rec = max(1, round(rec / self.dt)) * self.dt
        data = self.model_dump()
        data["record_every"] = rec
        if self.snapshot_every is not None:
            unit = self.load_step if self.quasistatic else self.dt
            data["snapshot_every"] = max(1, round(self.snapshot_every / unit)) * unit
        if self.quasistatic and self.rest_tol is None:
            data["rest_tol"] = SHEAR_REST_TOL if self.sheared else self.kappa * self.delta / 100.0
        if self.dt_mode != "fixed" and self.dt_cap is None:
            data["dt_cap"] = max(self.dt, adaptive_dt_cap(self.Lambda, self.kappa))
        if self.dt_mode == "implicit" and self.implicit_tol is None:
            data["implicit_tol"] = IMPLICIT_TOL
        if self.lloyd_steps is None:
            data["lloyd_steps"] = default_lloyd_steps(self.n_cells)
        return RunConfig(**data)

    @property
    def adaptive(self) -> bool:
        """Whether the explicit steps adapt (``dt_mode`` adaptive, or implicit between its implicit steps)."""
        return self.dt_mode != "fixed"

    @property
    def implicit(self) -> bool:
        return self.dt_mode == "implicit"

    @property
    def load_step(self) -> float:
        """The drive of one quasistatic load step: ``delta``, or ``delta_gamma`` in the sheared box."""
        return self.delta_gamma if self.sheared else self.delta

    def load_steps(self, displacement: float) -> int:
        """Number of whole load steps (of ``delta``; ``delta_gamma`` in the sheared box) covering
        an anchor ``displacement`` (a strain)."""
        return int(round(displacement / self.load_step))

    def steps(self, time: float) -> int:
        """Number of whole steps covering ``time``."""
        return int(round(time / self.dt))


@dataclass(frozen=True)
class FieldDoc:
    """What a ``RunConfig`` field takes, in words, read from its declaration alone.

    ``kind`` is the type of one value (``int``, ``float``, ``str`` or ``bool``; the field may also
    be None when ``default`` is the text of what None stands for); ``choices`` the names a
    ``Literal`` field allows; ``bounds`` the range its constraints allow (``"4 <= n_cells <=
    1000000"``), None without constraints; ``default`` the default as text (the value, or the
    ``unset`` text of a field whose default is None; None when it has neither). ``description``
    and ``default`` name other fields as ````field```` (a front end shows its own name for it).
    """

    name: str
    kind: type
    description: str
    choices: tuple[str, ...] | None
    bounds: str | None
    default: str | None


def describe_field(name: str) -> FieldDoc:
    """The ``FieldDoc`` of the ``RunConfig`` field ``name``: its type, description, allowed
    range (from ``ge``/``gt``/``le``/``lt`` and ``Literal`` choices) and default."""
    info = RunConfig.model_fields[name]
    kinds = [a for a in get_args(info.annotation) if a is not type(None)] or [info.annotation]
    if get_origin(info.annotation) is Literal:
        kinds = [info.annotation]
    (kind,) = kinds
    choices = None
    if get_origin(kind) is Literal:
        choices, kind = tuple(get_args(kind)), str
    lower = upper = None
    for m in info.metadata:
        for attr, op in (("ge", "<="), ("gt", "<")):
            if getattr(m, attr, None) is not None:
                lower = f"{_number_text(getattr(m, attr))} {op} "
        for attr, op in (("le", "<="), ("lt", "<")):
            if getattr(m, attr, None) is not None:
                upper = f" {op} {_number_text(getattr(m, attr))}"
    if lower and upper:
        bounds = f"{lower}{name}{upper}"
    elif lower:  # "0 < dt" reads better as "dt > 0"
        value, op = lower.split()
        bounds = f"{name} {'>=' if op == '<=' else '>'} {value}"
    elif upper:
        bounds = f"{name}{upper}"
    else:
        bounds = None
    extra = info.json_schema_extra if isinstance(info.json_schema_extra, dict) else {}
    default = _value_text(info.default) if info.default is not None else extra.get("unset")
    return FieldDoc(name=name, kind=kind, description=info.description or "", choices=choices, bounds=bounds,
                    default=default)


def _apply_conventions(data: dict) -> dict:
    name = data.get("conventions", "model")
    if name not in CONVENTIONS:
        return data  # the field's own check names the allowed values
    return {**CONVENTIONS[name], **{k: v for k, v in data.items() if v is not None}}


def _resolve_initial_file(data: dict) -> dict:
    """Check the initial tissue file and fill in what it determines: its format (from the
    extension), its SHA-256, ``n_cells`` and ``geometry`` (refused when given and different)."""
    from ..formats.tissue_io import TissueFileError, _format_of, file_sha256, read_tissue

    data = dict(data)
    path = Path(data["initial_file"]).expanduser()
    if not path.is_file():
        raise ValueError(f"initial_file: {path} does not exist or is not a file")
    try:
        fmt = _format_of(path, data.get("initial_format"))
    except ValueError as err:
        raise ValueError(f"initial_format: {err}") from None
    try:
        tissue = read_tissue(path, fmt)
    except (TissueFileError, VertexflowError, ValueError) as err:
        raise ValueError(f"initial_file: {path} is not a usable tissue: {err}") from None
    for key, have in (("n_cells", tissue.n_cells), ("geometry", tissue.geometry.name)):
        given = data.get(key)
        if given is not None and given != have:
            raise ValueError(f"{key}: {given!r} was given, but initial_file {path} holds a tissue with "
                             f"{key} = {have!r}")
        data[key] = have
    digest = file_sha256(path)
    if data.get("initial_sha256") not in (None, digest):
        raise ValueError(f"initial_file: {path} has changed since this configuration was written (its "
                         f"SHA-256 is {digest}, the configuration records {data['initial_sha256']})")
    data.update(initial_file=str(path.resolve()), initial_format=fmt, initial_sha256=digest)
    return data


def _explain(err: ValidationError) -> str:
    e = err.errors()[0]
    loc = ".".join(str(x) for x in e.get("loc", ())) or "config"
    msg = e.get("msg", "invalid")
    if e.get("type") == "extra_forbidden":
        import difflib

        # the parameters a user sets (initial_sha256 is filled in from the tissue file)
        public = [k for k in RunConfig.model_fields if k not in _FILLED_IN]
        close = difflib.get_close_matches(loc, public, n=1, cutoff=0.6) or difflib.get_close_matches(
            loc.lower(), [k.lower() for k in public], n=1, cutoff=0.6)
        hint = ""
        if close:
            name = next(k for k in public if k.lower() == close[0].lower())
            hint = f"; did you mean '{name}'?"
        return f"unknown parameter '{loc}'{hint} (the parameters: {', '.join(public)})"
    msg = msg.removeprefix("Value error, ")
    if loc == "config":
        return msg
    return f"{loc}: {msg} (got {e.get('input')!r})"


def make_config(**values: Any) -> RunConfig:
    """Build a ``RunConfig``; raise ``ConfigError`` with a one-line explanation if invalid."""
    try:
        return RunConfig(**values)
    except ValidationError as err:
        raise ConfigError(_explain(err)) from None


def load_config_file(path: Path) -> dict[str, Any]:
    """Read a TOML config (a flat table, or the ``[config]`` table of a run's config.toml).

    An optional top-level ``format_version`` is checked (``check_format_version``) and removed.
    """
    try:
        data = tomllib.loads(Path(path).read_text())
    except FileNotFoundError:
        raise ConfigError(f"config file {path} does not exist") from None
    except (tomllib.TOMLDecodeError, UnicodeDecodeError) as err:
        raise ConfigError(f"config file {path} is not valid TOML: {err}") from None
    run_file = "config" in data and isinstance(data["config"], dict)
    # A run directory's config.toml without format_version was written by format 1.
    version = data.pop("format_version", 1 if run_file else FORMAT_VERSION)
    check_format_version(version, path)
    if run_file:
        data = data["config"]
    return _migrate(dict(data), int(version))


def check_format_version(version: Any, path: Path | str = "config") -> None:
    """Raise ``ConfigError`` unless ``version`` is a config format this vertexflow reads."""
    if isinstance(version, bool) or not isinstance(version, int):
        raise ConfigError(f"{path}: format_version must be an integer, got {version!r}")
    if version > FORMAT_VERSION:
        raise ConfigError(f"{path} has config format_version {version}, written by a newer vertexflow; this "
                          f"version reads formats 1 to {FORMAT_VERSION}: upgrade vertexflow to use it")
    if version < 1:
        raise ConfigError(f"{path} has config format_version {version}, which no vertexflow wrote "
                          f"(known formats: 1 to {FORMAT_VERSION})")


def _migrate(values: dict[str, Any], version: int) -> dict[str, Any]:
    """Bring parameters of config format ``version`` to the current one.

    Format 1 -> 2 added ``format_version`` only: the parameters are unchanged. Format 3 added
    the conventions and the initial tissue; a run of an earlier format co-rotated its
    polarities and started from plain Voronoi cells, whatever today's defaults are.
    """
    if version < 3:
        values.setdefault("polarity_transport", "corotate")
        values.setdefault("conventions", "model")
        values.setdefault("initial_points", "voronoi")
    return values


def read_run_config(path: Path) -> RunConfig:
    """The ``RunConfig`` of a run's config.toml, any supported format; ``ConfigError`` says why not."""
    values = load_config_file(path)
    try:
        return RunConfig(**values)
    except ValidationError as err:
        raise ConfigError(f"{path} cannot be used by this vertexflow: {_explain(err)}") from None

"""Uniform shear of a tissue in the sheared box: the stress, the shear modulus, and athermal
quasistatic shear (AQS).

The comparison case of MODEL.md's measurement 10: the same vertex model, driven not by the
cells' random tractions but by the strain ``gamma`` of its Lees–Edwards box
(``engine.spaces.ShearedBox``; docs/model.md, "The sheared box"). No traction acts
(``f_alpha = 0``); the tissue's only load is the box.

**AQS** (as sheared glasses are studied, and as Nguyen, Huang and Bi shear Voronoi tissues,
arXiv:2409.04383). One strain step:

1. the affine shear ``x -> x + delta_gamma y``, the box's strain raised by ``delta_gamma``
   (``ShearedBox.affine``); ``sigma_before`` is the stress just after it;
2. the network relaxes to the nearest minimum of ``W`` at that strain: FIRE on the manifold
   with T1s through the engine's one T1 code (``minimise``: a bond below ``l_T1`` is flipped to
   ``t1_ratio l_T1`` under the same refusals as the dynamics, and the relaxation goes on from
   there); ``sigma_after`` is the stress at rest.

Every relaxation that makes T1s is one avalanche, exactly. Its size is

    S = A (sigma_before - sigma_after) / kappa_gamma,

the stress drop over the stiffness ``kappa_gamma`` of the driven shear's spring (MODEL.md's
``S = N dF / kappa`` with ``N -> A`` and ``kappa -> kappa_gamma``), so that the sizes of the
quasistatic and the driven shear are on one scale, as those of the quasistatic and the driven
traction are; in AQS ``kappa_gamma`` is only that unit.

**The shear modulus** (``shear_modulus``) at a minimum, measured independently of any loading
curve from the Hessian (Maloney and Lemaitre, Phys. Rev. E 74, 016118, 2006):

    G = (1/A) [ d^2W/dgamma^2 - Xi . H^+ . Xi ],   Xi = d(dW/dX)/dgamma,   H = d^2W/dX dX,

the affine modulus less the relaxation of the non-affine displacements, derivatives in
``gamma`` taken along the affine flow and ``H^+`` the pseudo-inverse without the two
translations. It is the slope ``d sigma / d gamma`` of the quasistatic stress between T1s.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass, field

import numpy as np

from ..engine import dynamics as _dyn
from ..engine.energy import energy_and_gradient
from ..engine.mesh import in_sheared_box
from ..engine.simulation import SERIES_CAPACITY, Chunk, Simulation, concat_chunks
from ..engine.spaces import ShearedBox
from ..schema import SHEAR_SERIES_VARS, SNAPSHOT_FIELDS  # the columns of the driven shear's series
from ._shear_loop import N_SPARAMS, S_IMPOSED, S_KAPPA, S_MU, S_RATE, record_shear, shear_advance  # noqa: F401
from .minimise import CONVERGED, minimise

#: Strain step of the quasistatic shear (dimensionless): small against the strain between
#: avalanches (about 1e-2 at N = 100; docs/shear.md).
DELTA_GAMMA = 1e-3
#: The driven shear's spring stiffness (stress per strain, K A0): the unit of the sizes.
KAPPA_GAMMA = 0.01
#: Largest tangential vertex force at rest in a strain step (K A0^(3/2)).
REST_TOL = 1e-6


def _box(tissue) -> ShearedBox:
    g = tissue.geometry
    if not isinstance(g, ShearedBox):
        raise TypeError(f"uniform shear needs a tissue in the sheared box (geometry 'sheared'), not in the {g.name}; "
                        "make one with sheared_tissue")
    return g


def sheared_tissue(tissue, gamma: float = 0.0):
    """A flat tissue (any box of the flat kind) as a tissue of the sheared box at strain 0, then
    carried affinely to ``gamma``. No traction: ``f_alpha = 0``."""
    t = in_sheared_box(tissue)
    return shear(t, gamma) if gamma else t


def shear(tissue, d_gamma: float):
    """``tissue`` (a new one) carried by the affine shear ``d_gamma``: positions ``x += d_gamma y``,
    the box's strain by ``d_gamma`` (``ShearedBox.affine``)."""
    X, box = _box(tissue).affine(tissue.vertices, float(d_gamma))
    return dataclasses.replace(tissue.copy(), vertices=X, geometry=box)


def stress(tissue) -> float:
    """``sigma_xy = (1/A) dW/dgamma`` of ``tissue`` (K A0: energy per area, force per length)."""
    return _box(tissue).stress(tissue.vertices, tissue.bonds, tissue.Lambda)


@dataclass(frozen=True)
class ShearModulus:
    """``G = G_affine - G_relax`` (K A0, as the stress) at a minimum; ``zero_modes``: the
    eigenvalues of the Hessian set aside (the two translations, and any other below ``rcond``)."""

    G: float
    G_affine: float
    G_relax: float
    zero_modes: int


def _gradient(t, X=None, box=None) -> np.ndarray:
    s = t if X is None else dataclasses.replace(t, vertices=X, geometry=box or t.geometry)
    return energy_and_gradient(s)[1][:, :2].ravel()


def shear_modulus(tissue, h: float = 1e-6, rcond: float = 1e-8) -> ShearModulus:
    """The quasistatic shear modulus of ``tissue`` at rest (see the module docstring), by central
    differences of the analytic gradient (``h``: the step in position and in strain). Costs
    ``4 V + 2`` gradients and the eigendecomposition of a ``2V x 2V`` matrix: meant for the
    tissues of tests and of the elastic-loading check (a few hundred cells)."""
    t = tissue
    box = _box(t)
    X0 = np.ascontiguousarray(t.vertices, dtype=float)
    n = 2 * t.n_vertices
    H = np.empty((n, n))
    for j in range(n):
        Xp, Xm = X0.copy(), X0.copy()
        Xp[j // 2, j % 2] += h
        Xm[j // 2, j % 2] -= h
        H[:, j] = (_gradient(t, Xp) - _gradient(t, Xm)) / (2 * h)
    H = 0.5 * (H + H.T)
    sp, sm = shear(t, h), shear(t, -h)
    xi = (_gradient(sp) - _gradient(sm)) / (2 * h)
    W_gg = (energy_and_gradient(sp)[0] - 2 * energy_and_gradient(t)[0] + energy_and_gradient(sm)[0]) / h ** 2
    w, v = np.linalg.eigh(H)
    keep = w > rcond * np.abs(w).max()
    proj = v[:, keep].T @ xi
    relax = float(np.sum(proj ** 2 / w[keep]))
    A = box.area
    return ShearModulus(float((W_gg - relax) / A), float(W_gg / A), relax / A, int((~keep).sum()))


@dataclass
class ShearStep:
    """What one quasistatic strain step did.

    gamma : the box strain after it. sigma_before, sigma_after : the stress just after the
    affine shear and at rest. n_t1 : T1s of its relaxation (``bonds``: the bonds flipped, in
    order; ``cells``: the cells (P, Q, A, B) of each, as ``topology.t1`` gives them). steps :
    relaxation steps. residual : largest tangential force at the end. converged : rest reached.
    refused : a short bond whose T1 the rules refuse, which ended the relaxation (-1: none).
    """

    gamma: float
    sigma_before: float
    sigma_after: float
    n_t1: int
    steps: int
    residual: float
    converged: bool
    bonds: list[int] = field(default_factory=list, repr=False)
    cells: list[tuple[int, int, int, int]] = field(default_factory=list, repr=False)
    refused: int = -1


class QuasistaticShear:
    """Athermal quasistatic shear of a tissue in the sheared box (module docstring).

    Parameters
    ----------
    tissue : a tissue in the sheared box (``sheared_tissue``); copied.
    delta_gamma : strain per step (dimensionless; negative shears the other way).
    l_T1, t1_ratio : the T1 threshold and new-bond length (in ``l_T1``), as in the dynamics.
    kappa_gamma : the unit of the avalanche sizes (``size``).
    tol : largest tangential vertex force at rest. dt, dt_max, max_steps : FIRE's (``minimise``).
    """

    def __init__(self, tissue, *, delta_gamma: float = DELTA_GAMMA, l_T1: float = 0.002, t1_ratio: float = 1.25,
                 kappa_gamma: float = KAPPA_GAMMA, tol: float = REST_TOL, dt: float = 0.02, dt_max: float = 0.1,
                 max_steps: int = 200_000):
        _box(tissue)
        if not (np.isfinite(delta_gamma) and delta_gamma != 0.0):
            raise ValueError(f"delta_gamma must be a finite non-zero strain, got {delta_gamma!r}")
        if not kappa_gamma > 0:
            raise ValueError(f"kappa_gamma must be > 0, got {kappa_gamma!r}")
        self.tissue = tissue.copy()
        self.delta_gamma = float(delta_gamma)
        self.l_T1, self.t1_ratio, self.kappa_gamma = float(l_T1), float(t1_ratio), float(kappa_gamma)
        self.tol, self.dt, self.dt_max, self.max_steps = float(tol), float(dt), float(dt_max), int(max_steps)

    @property
    def gamma(self) -> float:
        return float(self.tissue.geometry.gamma)

    def relax(self):
        """Bring the tissue to rest at its strain (T1s included); the ``minimise`` result."""
        m = minimise(self.tissue, method="fire", dt=self.dt, dt_max=self.dt_max, tol=self.tol,
                     max_steps=self.max_steps, l_T1=self.l_T1, t1_ratio=self.t1_ratio)
        self.tissue = m.tissue
        return m

    def step(self, delta_gamma: float | None = None) -> ShearStep:
        """One strain step (default ``delta_gamma``), then rest."""
        self.tissue = shear(self.tissue, self.delta_gamma if delta_gamma is None else delta_gamma)
        before = stress(self.tissue)
        m = self.relax()
        return ShearStep(self.gamma, before, stress(self.tissue), len(m.t1), m.steps, m.residual,
                         m.status == CONVERGED, list(m.t1), list(m.cells), m.refused)

    def size(self, s: ShearStep) -> float:
        """The avalanche size ``S = A (sigma_before - sigma_after) / kappa_gamma`` of a step (A0)."""
        return self.tissue.geometry.area * (s.sigma_before - s.sigma_after) / self.kappa_gamma


# --------------------------------------------------------------------------- the driven shear
#
# The box strain is pulled through a spring, as each cell's traction is (MODEL.md): the spring's
# far end moves at the strain rate ``shear_rate``, and its stress ``sigma`` (the analogue of F)
# acts on the box, whose strain follows with mobility ``mu_gamma`` against the tissue's stress;
# the vertices are dragged against the box's affine flow (docs/shear.md, "The driven shear"):
#
#     dX_m/dt      = gammadot y_m e_x - dW/dX_m
#     gammadot     = mu_gamma (sigma - sigma_xy)
#     d sigma / dt = kappa_gamma (shear_rate - gammadot)
#
# ``drive = "rate"`` imposes ``gammadot = shear_rate`` instead and records ``sigma = sigma_xy``.

#: The driven shear's box mobility (strain rate per stress, 1/zeta). The box relaxes a stress
#: difference in ``1 / (mu_gamma (G + kappa_gamma))``: 0.17 time units at G = 0.05, faster
#: than the tissue's own modes (the area modes relax in about 1, the bonds' in ``1/Lambda`` =
#: 10), so that the box is never what an avalanche waits for: at ``mu_gamma = 1`` (17 time
#: units) an avalanche's stress drop (about 4e-4 at N = 64) moved the box at ``1e-3 / time``,
#: below a drive of ``1e-2``, and the spring's stress never fell. Stable while
#: ``dt mu_gamma (G_affine + kappa_gamma) < 2`` (0.16 at dt = 0.02).
MU_GAMMA = 100.0
DRIVES = ("spring", "rate")


class DrivenShear(Simulation):
    """The driven shear of a tissue in the sheared box (the equations above; docs/shear.md).

    Parameters
    ----------
    tissue : a tissue in the sheared box with no traction (``sheared_tissue``); copied.
    shear_rate : the strain rate of the spring's far end (1 / time; the analogue of ``v``).
    kappa_gamma : the spring's stiffness (stress per strain, K A0; the analogue of ``kappa``).
    mu_gamma : the box's mobility (strain rate per stress).
    drive : ``"spring"``, or ``"rate"`` (the box strains at ``shear_rate`` and ``sigma`` is the
        tissue's stress).
    sigma : the spring's stress at the start (0, as every traction starts at 0).
    dt, l_T1, t1_ratio, record_stride, polarity_transport, threads : as ``Simulation`` (fixed
        steps only).

    ``advance`` returns a ``Chunk`` whose series rows are ``schema.SHEAR_SERIES_VARS``;
    ``advance(n, active=False)`` holds the box (strain rate 0, ``sigma`` the tissue's stress): the
    passive relaxation of a run. The state
    (``get_state``) adds ``shear.box`` (gamma, sigma) and ``shear.sparams`` to the
    ``Simulation``'s; ``from_state`` continues it bit for bit.
    """

    def __init__(self, tissue, *, shear_rate: float, kappa_gamma: float = KAPPA_GAMMA, mu_gamma: float = MU_GAMMA,
                 drive: str = "spring", sigma: float = 0.0, dt: float = 0.02, l_T1: float = 0.002,
                 t1_ratio: float = 1.25, record_stride: int = 50, polarity_transport: str = "corotate",
                 threads: int = 1):
        box = _box(tissue)
        if drive not in DRIVES:
            raise ValueError(f"drive must be one of {', '.join(DRIVES)}, got {drive!r}")
        for name, value in (("shear_rate", shear_rate), ("sigma", sigma)):
            if not np.isfinite(value):
                raise ValueError(f"{name} must be finite, got {value!r}")
        for name, value in (("kappa_gamma", kappa_gamma), ("mu_gamma", mu_gamma)):
            if not (np.isfinite(value) and value > 0):
                raise ValueError(f"{name} must be finite and > 0, got {value!r}")
        if np.any(tissue.traction != 0.0):
            raise ValueError("a sheared tissue carries no traction: set its traction to 0 (sheared_tissue does)")
        super().__init__(tissue, kappa=0.0, v=0.0, dt=dt, l_T1=l_T1, t1_ratio=t1_ratio, record_stride=record_stride,
                         polarity_transport=polarity_transport, threads=threads, renumber_every=0)
        self.box = np.array([box.gamma, float(sigma)])
        self.sparams = np.array([float(shear_rate), float(kappa_gamma), float(mu_gamma),
                                 1.0 if drive == "rate" else 0.0])
        self._series = np.zeros((SERIES_CAPACITY, len(SHEAR_SERIES_VARS)))

    @property
    def gamma(self) -> float:
        """The box strain."""
        return float(self.box[0])

    @property
    def sigma(self) -> float:
        """The spring's stress (with ``drive = "rate"``: the tissue's stress at the last step)."""
        return float(self.box[1])

    def sigma_xy(self) -> float:
        """The tissue's shear stress now."""
        return stress(self.tissue)

    def loading(self) -> tuple[float, float]:
        """Where the drive stands: the strain of the spring's far end ``shear_rate t`` and ``sigma``."""
        return float(self.sparams[S_RATE] * self.time), self.sigma

    def begin_driving(self, record_stride: int) -> None:
        """Start the driving as ``Simulation.begin_driving`` does; the spring's stress from 0 (as
        every traction starts at 0), the box at the strain the relaxation held."""
        super().begin_driving(record_stride)
        if self.sparams[S_IMPOSED] < 0.5:
            self.box[1] = 0.0

    def _sp(self, active: bool) -> np.ndarray:
        """The shear parameters of a step: the run's when ``active``, else the box held (an imposed
        strain rate of 0)."""
        if active:
            return self.sparams
        held = self.sparams.copy()
        held[S_RATE], held[S_IMPOSED] = 0.0, 1.0
        return held

    def adopt(self, tissue, sigma: float) -> None:
        """Take ``tissue`` (the same network after T1s and moves: the same numbers of vertices,
        cells and bonds, in a sheared box) as the state, its strain as the box's and ``sigma`` as
        the stress: what a quasistatic strain step leaves."""
        own = self.tissue
        for k in SNAPSHOT_FIELDS:  # the tissue's arrays
            getattr(own, k)[...] = getattr(tissue, k)
        own.geometry = _box(tissue)
        self._inner = None
        self.box[:] = (own.geometry.gamma, float(sigma))

    def _sync_box(self) -> None:
        self._own.geometry = self._own.geometry.at_strain(float(self.box[0]))

    def record(self, active: bool = True) -> None:
        """Append a sample of the current state (a ``SHEAR_SERIES_VARS`` row)."""
        t = self.tissue
        g = t.geometry
        w = self._work
        if self._n_series[0] + 1 > self._series.shape[0] or self._n_bl[0] + 1 > self._bl.shape[0]:
            raise RuntimeError("drain() the buffers before recording")
        record_shear(self.step, t.vertices, t.cell_vertices, t.cell_sides, t.bonds, t.polarity, t.traction, g.kind,
                      g.params, self.fparams, self._sp(active), self.box, stress(t), self.counters, self.tracker,
                      self.bl_prev, self._series, self._n_series, self._bl, self._bl_step, self._n_bl, w[0], w[1],
                      w[2], w[3], w[4], w[6])

    def _advance(self, n_steps: int, active: bool, max_moves: int | None) -> Chunk:
        t, bl_prev = self._working()
        g = t.geometry
        done_total = 0
        chunks = []
        sp = self._sp(active)
        while done_total < n_steps:
            done, status, info = shear_advance(
                t.vertices, t.cell_vertices, t.cell_sides, t.vertex_cells, t.bonds, t.vertex_bonds, t.polarity,
                t.traction, g.kind, float(g.Lx), float(g.Ly), self.box, self.fparams, sp, self.step,
                n_steps - done_total, self.record_stride, self.counters, self.tracker, bl_prev, self._series,
                self._n_series, self._bl, self._bl_step, self._n_bl, self._events, self._n_events, *self._work,
                self._chunks(), self._batch_layout())
            self.step += int(done)
            done_total += int(done)
            self._sync_box()
            if status == _dyn.STATUS_FLUSH:
                chunks.append(self.drain())
                continue
            self._raise_for(status, info, active)
        chunks.append(self.drain())
        return concat_chunks(chunks)

    def _inverted_message(self, cell: int, active: bool) -> tuple[str, str]:
        """A cell that turned over with the box held is the relaxation's (``Simulation``'s
        message); one that turned over while the box was sheared says so, with the strain."""
        if not active:
            return super()._inverted_message(cell, active)
        rate = float(self.sparams[S_RATE])
        return (f"{self._inverted_what(cell)} (t = {self.time:.6g}, box strain gamma = {self.gamma:.4g}) while "
                f"sheared at shear_rate = {rate:g}. If it happens within a few steps of the start, dt = "
                f"{self.dt:g} is too large; otherwise the shear was too fast for the step: lower shear_rate "
                f"or dt (at dt = 0.02 a shear rate of 0.1 runs and 0.3 folds cells)"), "crushed"

    def get_state(self) -> dict[str, np.ndarray]:
        out = super().get_state()
        out["shear.box"] = self.box.copy()
        out["shear.sparams"] = self.sparams.copy()
        return out

    @classmethod
    def from_state(cls, state: dict[str, np.ndarray], geometry, *, meta: dict | None = None) -> "DrivenShear":
        """Rebuild the ``DrivenShear`` whose ``get_state()`` gave ``state``; ``geometry``: its sheared
        box at any strain (the state's own strain is taken)."""
        box = np.asarray(state["shear.box"], dtype=np.float64)
        sp = np.asarray(state["shear.sparams"], dtype=np.float64)
        if box.shape != (2,) or sp.shape != (N_SPARAMS,):
            raise ValueError(f"shear.box and shear.sparams have shapes {box.shape} and {sp.shape}, "
                             f"expected (2,) and ({N_SPARAMS},)")
        base = Simulation.from_state(state, _box_of(geometry).at_strain(float(box[0])), meta=meta)
        sim = cls(base.tissue, shear_rate=float(sp[S_RATE]), kappa_gamma=float(sp[S_KAPPA]), mu_gamma=float(sp[S_MU]),
                  drive="rate" if sp[S_IMPOSED] > 0.5 else "spring", dt=base.dt, record_stride=base.record_stride,
                  polarity_transport=base.polarity_transport)
        sim.fparams[:] = base.fparams
        sim.step = base.step
        for k in ("counters", "tracker", "bl_prev"):
            setattr(sim, k, getattr(base, k).copy())
        sim.box = box.copy()
        sim.sparams = sp.copy()
        return sim


def _box_of(geometry) -> ShearedBox:
    if not isinstance(geometry, ShearedBox):
        raise TypeError(f"a driven shear's state continues in the sheared box, not in the {geometry.name}")
    return geometry

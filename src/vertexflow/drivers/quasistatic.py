"""The quasistatic driver: load a little, relax to rest, repeat.

The limit ``v -> 0`` of the traction driving, taken directly (as athermal quasistatic
protocols do for sheared glasses). One **load step**:

1. every spring anchor advances by ``delta`` along its ``p_alpha``: with nothing moving, each
   ``f_alpha`` gains ``kappa delta`` (the total anchor displacement ``D`` grows by ``delta``);
2. vertices and tractions relax together to rest under the model's own dynamics at ``v = 0``:
   the same overdamped steps, spring law ``df_alpha/dt = -kappa p_alpha . u_alpha``, polarity
   transport and T1 code as a driven run (``Simulation`` with ``v = 0``), until the largest
   tangential vertex force is below ``tol`` with no T1 in the last ``check_every`` steps.

Every relaxation that contains T1s is one avalanche, exactly: no sampling interval to choose.
Its size is ``S = N [F_before - F_after] / kappa`` (MODEL.md's size, with ``F_before`` the
traction just after the load and ``F_after`` at rest), its duration the relaxation time in
the model's time units (to the resolution ``check_every dt``), its T1s counted.

**The rigid mode.** The tractions drive a zero mode of the elasticity: the rigid rotation of
the whole sphere (polarities co-rotating), or the uniform translation of the flat sheet. In the
dynamics only the springs stop it, at a rate of order ``kappa / 4`` (for the flat sheet
``d(sum f p)/dt = -(kappa/4) sum f p`` exactly, an e-folding time of 400 at ``kappa = 0.01``),
far slower than any elastic mode. Rest then means zero net traction torque (force), and the
driver reaches it in one move instead of thousands of time units: the rigid motion that
cancels it. A rotation by ``theta`` about a fixed axis carries every ``c_alpha = Xc_alpha x
p_alpha`` along and changes each traction by exactly ``-kappa theta . c_alpha`` (the spring
law integrated along the rotation), so ``theta = (kappa sum c c^T)^-1 sum f c`` zeroes the
torque; on the flat sheet ``U = (kappa sum p p^T)^-1 sum f p``, ``f_alpha -= kappa p_alpha . U``
(``Xc`` moves by ``U``: the spring identity holds exactly). The elastic energy does not change
under a rigid motion, so this is the exact minimisation of the (flat-sheet) energy
``W + (kappa/2) sum (D_alpha - p_alpha . (Xc_alpha - Xc_alpha(0)))^2`` along the mode. It is
applied after the load and before each rest check; the relaxation time counts only the
dynamics.

**Adaptive steps.** Most of a relaxation is the slow creep of soft modes, at speeds far below
those the step ``dt`` is chosen for. Each stretch of ``check_every`` steps therefore takes

    dt_k = max(dt', min(DT_CAP / (K + Lambda), DT_SPRING / kappa, l_min / (2 Lambda),
                       (l_min - l_T1) / (SAFETY * 2 check_every u)))

with ``u`` the largest vertex speed and ``l_min`` the shortest bond at its start: no bond can
shorten by more than a quarter of its distance to ``l_T1`` within the stretch unless the
speeds grow fourfold, and ``2 Lambda dt_k <= l_min`` is the safe T1 bound with the bond's own
length (``dt' = min(dt, l_T1 / (2 Lambda))``, below).
Near a T1 it falls back to the run's ``dt``, or to the safe T1 bound ``l_T1 / (2 Lambda)``
where that is smaller: at the engine's limit ``dt = l_T1 / Lambda`` a collapsing bond can step
through zero length and stall just above ``l_T1`` for ever at ``v = 0``. The clock adds up
the steps actually taken.

**Back-off.** These bounds do not see every stiff mode (measured: a small centroid triangle in
the area's blend, ``geometry.tilt_weight``, held an N = 100 run for 30 load steps with the
residual at ``2e-3``: stable at ``dt = 0.02``, not at 0.03). An explicit step above a mode's
stability limit makes that mode grow by a factor ``|1 - lambda dt|`` per step, until it
saturates; a relaxation at stable steps with no T1 does not grow. So when the residual grows
over one stretch by more than ``BACKOFF_GROWTH`` with no new T1, the cap of the rest of this
relaxation halves (down to ``dt'``). A relaxation that starts to slide also grows, and for it
smaller steps only cost a little time. An oscillation that has saturated neither grows nor
decays: so the cap also halves after ``BACKOFF_PATIENCE`` stretches in a row with no new T1 and
no new low of the residual (a relaxation at stable steps sets a new low at almost every
stretch).
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from ..engine._jit import kernel
from ..runs.config import DT_SPRING, DT_STABLE
from ..engine.dynamics import C_T1, P_DT, P_LT1
from ..engine.spaces import disp, release_rigid
from .minimise import net_force
from ..schema import LOAD_STEP_VARS  # rows of the ``load_steps`` store group (see ``LoadStep``)
from ..engine.simulation import Simulation
from ..engine.topology import flip_backs

#: Steps of the dynamics between two rest checks.
CHECK_EVERY = 20
#: Largest tangential vertex force at rest (K A0^(3/2)).
REST_TOL = 1e-5
#: Relaxation time without a new T1 (flip-backs do not count) after which a load step is given
#: up as not at rest (time units).
MAX_RELAX_TIME = 5000.0
#: However many T1s it makes, a relaxation is given up after this many ``max_relax_time``.
MAX_AVALANCHE_FACTOR = 20.0
#: A record stride the relaxation never reaches: the driver records per load step itself.
_NO_RECORD = 1 << 62
#: Adaptive steps: the largest is ``DT_CAP / (K + Lambda)``, half the explicit Euler bound of
#: the area modes (``config.DT_STABLE``); ``SAFETY`` is the growth of speeds within one stretch
#: of ``check_every`` steps that the step allows for.
DT_CAP = 0.5 * DT_STABLE
SAFETY = 4.0
#: Growth of the residual over one stretch of ``check_every`` steps, with no new T1, above which
#: the cap of the adaptive steps halves for the rest of the relaxation (module docstring,
#: "Back-off"). Measured from a stalled state, 40 load steps: 1.5 brought 39 of them to rest and
#: left one in a saturated oscillation (the residual flat at 3.5e-3, the steps at 0.028), which
#: ``BACKOFF_PATIENCE`` catches; 1.0 (any growth) brought all 40 too, but also halves the steps
#: of avalanches that merely slide.
BACKOFF_GROWTH = 1.5
#: Stretches in a row with no new T1 and no new low of the residual after which the cap halves
#: too (0: never): a saturated oscillation neither grows nor decays (module docstring,
#: "Back-off"). Measured from the stalled state: 40 of 40 load steps at rest (4 491 time units)
#: against 38 (14 219) on growth alone; 200 load steps with 891 T1s, 200 at rest against 198, in
#: 34 775 time units against 45 771.
BACKOFF_PATIENCE = 10


@kernel
def shortest_bond(X, bonds, kind, params):
    """The shortest bond length (sqrt(A0))."""
    best = np.inf
    for b in range(bonds.shape[0]):
        p = bonds[b, 0]
        q = bonds[b, 1]
        dx, dy, dz = disp(kind, params, X[p, 0], X[p, 1], X[p, 2], X[q, 0], X[q, 1], X[q, 2])
        l2 = dx * dx + dy * dy + dz * dz
        if l2 < best:
            best = l2
    return np.sqrt(best)


@dataclass
class LoadStep:
    """What one load step did.

    D : total anchor displacement after it (sqrt(A0)). F_before, F_after : mean traction just
    after the load and at rest (K A0^(3/2)). n_t1 : T1s in the relaxation. relax_time : time
    the dynamics ran (zeta/(K A0)). steps : its steps. residual : largest tangential force at
    the end. converged : rest reached (see ``QuasistaticDriver``'s ``max_relax_time``). events : (k, 6) int64 T1 rows
    (``schema.EVENT_COLS``), with event_times (k,) their times on the relaxation clock.
    clock : the relaxation clock at its end (time units, all load steps so far).
    bond_lengths : (E,) float32 at rest after an avalanche (``n_t1 > 0``), else None.
    """

    D: float
    F_before: float
    F_after: float
    n_t1: int
    relax_time: float
    steps: int
    residual: float
    converged: bool
    events: np.ndarray = field(repr=False)
    event_times: np.ndarray = field(repr=False)
    clock: float = 0.0
    bond_lengths: np.ndarray | None = field(repr=False, default=None)

    def row(self) -> np.ndarray:
        """The ``LOAD_STEP_VARS`` row, float64."""
        return np.array([self.D, self.F_before, self.F_after, self.n_t1, self.relax_time, self.residual,
                         float(self.converged)])


@kernel
def _release(X, cell_vertices, cell_sides, polarity, traction, kind, params, kappa):
    """``release_rigid_mode`` in place (the space's rigid motion). Returns the motion's size."""
    return release_rigid(kind, params, X, cell_vertices, cell_sides, polarity, traction, kappa)


def release_rigid_mode(tissue, kappa: float) -> float:
    """Move ``tissue`` (in place) by the rigid motion that zeroes the net traction torque
    (sphere) or force (flat sheet), the springs following; returns its size (angle, or length).

    Sphere: ``theta = (kappa sum c c^T)^-1 sum f c`` with ``c_alpha = Xc_alpha x p_alpha``
    (``Xc`` the vertex mean); vertices and polarities turn by ``theta`` (``active.rotate``),
    ``f_alpha -= kappa theta . c_alpha``. Flat: ``U = (kappa sum p p^T)^-1 sum f p`` (in the
    plane), vertices move by ``U``, ``f_alpha -= kappa p_alpha . U``. See the module docstring
    for why this is exact. Compiled: the driver applies it before every rest check.
    """
    t = tissue
    g = t.geometry
    return float(_release(t.vertices, t.cell_vertices, t.cell_sides, t.polarity, t.traction, g.kind, g.params,
                          float(kappa)))


class QuasistaticDriver:
    """Quasistatic loading of a ``Simulation``'s tissue (see the module docstring).

    Parameters
    ----------
    sim : a ``Simulation`` built with ``v = 0`` (its ``kappa``, ``dt``, ``l_T1``, T1 rules and
        polarity transport are the relaxation's); advanced in place.
    delta : anchor advance per load step (sqrt(A0)); ``kappa delta`` per step in ``F``.
    tol : largest tangential vertex force at rest (K A0^(3/2)), zero mode excluded.
    check_every : steps of the dynamics between rest checks (the resolution of the durations).
    max_relax_time : time units without a new T1 (flip-backs do not count) after which a
        relaxation is given up (``converged`` False); an avalanche that goes on making T1s runs on,
        up to ``MAX_AVALANCHE_FACTOR`` times as long.
    adaptive : take adaptive steps (module docstring); False: every step is the simulation's dt.
    back_off : halve the cap of the adaptive steps when the residual grows with no T1 (module
        docstring, "Back-off"); False only to show what it prevents.
    D, clock : total anchor displacement and relaxation clock so far (a resumed run passes its own).
    """

    def __init__(self, sim: Simulation, *, delta: float, tol: float = REST_TOL,
                 check_every: int = CHECK_EVERY, max_relax_time: float = MAX_RELAX_TIME,
                 adaptive: bool = True, back_off: bool = True, D: float = 0.0, clock: float = 0.0):
        from ..engine.dynamics import P_V

        if sim.fparams[P_V] != 0.0:
            raise ValueError(f"the quasistatic driver relaxes at v = 0; the simulation has v = {sim.fparams[P_V]:g}")
        if not (np.isfinite(delta) and delta != 0.0):
            raise ValueError(f"delta must be a finite non-zero displacement, got {delta!r}")
        if not tol > 0:
            raise ValueError(f"tol must be > 0, got {tol!r}")
        if not (isinstance(check_every, (int, np.integer)) and check_every >= 1):
            raise ValueError(f"check_every must be a whole number of steps >= 1, got {check_every!r}")
        if not max_relax_time > 0:
            raise ValueError(f"max_relax_time must be > 0, got {max_relax_time!r}")
        self.sim = sim
        self.delta, self.tol = float(delta), float(tol)
        self.check_every = int(check_every)
        self.max_relax_time = float(max_relax_time)
        self.adaptive = bool(adaptive)
        self.back_off = bool(back_off)
        self.D, self.clock = float(D), float(clock)
        self.dt = sim.dt
        t = sim.tissue
        # The floor of the adaptive steps: the run's dt, within the safe T1 bound. At the
        # engine's limit dt = l_T1 / Lambda a collapsing bond can step through zero length and
        # stall just above l_T1 (measured: u = 0.019 for ever, a bond at 0.0021, dt = 0.02);
        # driving breaks such a stall, relaxation at v = 0 does not.
        self.dt_floor = min(self.dt, 0.5 * float(sim.fparams[P_LT1]) / t.Lambda) if t.Lambda > 0 else self.dt
        self.dt_cap = min(DT_CAP / (t.K + t.Lambda), DT_SPRING / self.kappa)
        sim.record_stride = _NO_RECORD
        n_side = t.cell_vertices.shape[1]
        V = t.n_vertices
        self._buf = (np.zeros((V, 3)), np.zeros((V, 3)), np.zeros((t.n_cells, 3)), np.zeros(t.n_cells),
                     np.zeros((4, n_side, 3)))

    @property
    def kappa(self) -> float:
        from ..engine.dynamics import P_KAPPA

        return float(self.sim.fparams[P_KAPPA])

    def size(self, step: LoadStep) -> float:
        """The avalanche size ``S = N (F_before - F_after) / kappa`` of a load step (area A0)."""
        return self.sim.tissue.n_cells * (step.F_before - step.F_after) / self.kappa

    def residual(self) -> float:
        """Largest tangential vertex force (zero mode excluded) of the current state."""
        t = self.sim.tissue
        g = t.geometry
        _, u2 = net_force(t.vertices, t.cell_vertices, t.cell_sides, t.polarity, t.traction, g.kind, g.params,
                          float(t.K), float(t.A0), float(t.Lambda), t.bonds, -1, 0.0, *self._buf)
        return float(np.sqrt(u2))

    def step_size(self, u: float, cap: float | None = None) -> float:
        """The step for the next ``check_every`` steps, at largest vertex speed ``u``; ``cap``: the
        largest step (default ``dt_cap``; lower after a back-off)."""
        if not self.adaptive:
            return self.dt
        t = self.sim.tissue
        g = t.geometry
        l_min = float(shortest_bond(t.vertices, t.bonds, g.kind, g.params))
        l_T1 = float(self.sim.fparams[P_LT1])
        cap = self.dt_cap if cap is None else cap
        bound = min(cap, 0.5 * l_min / t.Lambda if t.Lambda > 0 else np.inf)
        if u > 0:
            bound = min(bound, (l_min - l_T1) / (SAFETY * 2.0 * self.check_every * u))
        return max(self.dt_floor, bound)

    def relax(self) -> tuple[float, int, bool, float, np.ndarray, np.ndarray]:
        """Relax to rest with the dynamics at ``v = 0``.

        Returns (time taken, steps, converged, residual, events (k, 6), their times (k,)).
        """
        sim = self.sim
        steps = 0
        elapsed = 0.0
        events, times = [], []
        n_t1 = int(sim.counters[C_T1])
        release_rigid_mode(sim.tissue, self.kappa)
        u = self.residual()
        quiet = True
        # An avalanche runs as long as it makes new T1s; a flip-back undoes one, so it is no
        # progress (a four-fold vertex flipping to and fro never rests).
        progress_at = 0.0
        joined: dict = {}
        cap = self.dt_cap
        u_low, stale = u, 0
        try:
            while not (u < self.tol and quiet) and elapsed - progress_at < self.max_relax_time \
                    and elapsed < MAX_AVALANCHE_FACTOR * self.max_relax_time:
                dt = self.step_size(u, cap)
                sim.fparams[P_DT] = dt
                s0 = sim.step
                out = sim.advance(self.check_every, active=True)
                if len(out.events):
                    events.append(out.events)
                    times.append(self.clock + elapsed + (out.events[:, 0] - s0 + 1) * dt)
                    back = flip_backs(out.events, joined)
                    if not back.all():
                        progress_at = elapsed + (int(out.events[~back][-1, 0]) - s0 + 1) * dt
                steps += self.check_every
                elapsed += self.check_every * dt
                quiet = int(sim.counters[C_T1]) == n_t1
                n_t1 = int(sim.counters[C_T1])
                release_rigid_mode(sim.tissue, self.kappa)
                u_before, u = u, self.residual()
                if not quiet or u < u_low:
                    u_low, stale = u, 0
                else:
                    stale += 1
                if self.back_off and quiet and dt > self.dt_floor and (
                        u > BACKOFF_GROWTH * u_before or (BACKOFF_PATIENCE and stale >= BACKOFF_PATIENCE)):
                    cap = max(self.dt_floor, 0.5 * dt)
                    stale = 0
        finally:
            sim.fparams[P_DT] = self.dt
        ev = np.concatenate(events) if events else np.zeros((0, 6), dtype=np.int64)
        tt = np.concatenate(times) if times else np.zeros(0)
        return elapsed, steps, bool(u < self.tol and quiet), u, ev, tt

    def load(self, delta: float | None = None) -> LoadStep:
        """One load step: anchors advanced by ``delta`` (default the driver's), then rest."""
        sim = self.sim
        t = sim.tissue
        d = self.delta if delta is None else float(delta)
        t.traction += self.kappa * d
        self.D += d
        F_before = float(t.traction.mean())
        n0 = int(sim.counters[C_T1])
        elapsed, steps, ok, u, events, times = self.relax()
        self.clock += elapsed
        n_t1 = int(sim.counters[C_T1]) - n0
        bl = t.bond_lengths().astype(np.float32) if n_t1 > 0 else None
        return LoadStep(self.D, F_before, float(t.traction.mean()), n_t1, elapsed, steps, u, ok,
                        events, times, self.clock, bl)

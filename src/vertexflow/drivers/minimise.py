"""Relaxation to mechanical equilibrium with the tractions held fixed: FIRE and plain overdamped steps.

The state relaxed is a network whose traction magnitudes ``f_alpha`` and polarities
``p_alpha`` are frozen (``v = 0``, springs frozen). Its force on vertex ``m`` is

    u_m = P_m [ -dW/dX_m + sum_{alpha around m} f_alpha p_alpha / M_alpha + df e_b (on bond b) ],

``P_m`` the projection on the tangent plane at ``X_m``, ``e_b`` the unit vector along an optional
extra-tension bond (energy ``df l_b``, for the collapse tension). This force is minus the
gradient, on the manifold, of the enthalpy

    H = W - sum_alpha f_alpha p_alpha . Xc_alpha + df l_b,     Xc_alpha = (1/M_alpha) sum_k X_k,

with every ``p_alpha`` a fixed vector of space. H has a zero mode the tractions drive forever:
the rigid rotation of the whole sphere (in the dynamics the polarities co-rotate, so it changes
nothing), or the uniform translation of the flat periodic sheet. It is removed from the force
(the best rigid rotation, or the mean), so that the network comes to rest.

Two relaxations, the same force and the same stopping rule (the largest ``|u_m|`` below ``tol``):

* ``overdamped``: ``X += dt u`` (the model's own dynamics at ``v = 0``, mobility 1);
* ``fire``: the Fast Inertial Relaxation Engine (Bitzek et al., Phys. Rev. Lett. 97, 170201,
  2006), in the form of Guenole et al. (Comput. Mater. Sci. 175, 109584, 2020): unit masses,
  semi-implicit Euler steps, the velocity mixed towards the force while the power ``u . w`` is
  positive, the step grown by ``F_INC`` up to ``dt_max``; on uphill motion the half step is
  undone, the velocity zeroed and the step cut by ``F_DEC`` (not below ``dt_min``). On the
  sphere every move is put back on the sphere and the velocity projected on the new tangent
  plane. Its constants are the published defaults: ``N_DELAY = 5``, ``F_INC = 1.1``,
  ``F_DEC = 0.5``, ``ALPHA_START = 0.1``, ``F_ALPHA = 0.99``.

``Relaxation`` makes no T1 transitions: both stop when a bond falls below ``l_T1`` and say
which. ``minimise`` goes on through them: each bond that falls below ``l_T1`` is flipped by the
T1 code of the dynamics (``topology.t1``, new bond ``t1_ratio l_T1``, the same refusals), and
the relaxation restarts from rest on the new network, until the network is at rest.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from ..engine._jit import kernel
from ..engine.dynamics import velocities
from ..engine.energy import energy_gradient_kernel
from ..engine.spaces import disp, drop_normal, normal, put_back, remove_rigid

CONVERGED = 0
TARGET_COLLAPSED = 1
OTHER_COLLAPSED = 2
NOT_CONVERGED = 3
STATUS = {CONVERGED: "converged", TARGET_COLLAPSED: "target bond collapsed",
          OTHER_COLLAPSED: "another bond collapsed", NOT_CONVERGED: "not converged"}

N_DELAY = 5
F_INC = 1.1
F_DEC = 0.5
ALPHA_START = 0.1
F_ALPHA = 0.99


@kernel
def net_force(X, cell_vertices, cell_sides, polarity, traction, kind, params, K, A0, Lam, bonds, bond, df,
              grad, force, centres, sarea, scratch):
    """The tangential force ``u`` (V, 3) into ``force``, its zero mode removed; returns (W, max |u|^2).

    ``bond < 0``: no extra tension. Units: force K A0^(3/2), energy K A0^2.
    """
    V = X.shape[0]
    W = energy_gradient_kernel(X, cell_vertices, cell_sides, kind, params, K, A0, Lam, grad, centres, sarea, scratch)
    velocities(X, grad, force, cell_vertices, cell_sides, polarity, traction, kind, params, True)
    if bond >= 0 and df != 0.0:
        # The extra bond tension, projected like every other force (the projection is linear).
        i = bonds[bond, 0]
        j = bonds[bond, 1]
        ex, ey, ez = disp(kind, params, X[i, 0], X[i, 1], X[i, 2], X[j, 0], X[j, 1], X[j, 2])
        s_ = df / np.sqrt(ex * ex + ey * ey + ez * ez)
        for m, sg in ((i, s_), (j, -s_)):
            nx, ny, nz = normal(kind, params, X[m, 0], X[m, 1], X[m, 2])
            en = ex * nx + ey * ny + ez * nz
            force[m, 0] += sg * (ex - en * nx)
            force[m, 1] += sg * (ey - en * ny)
            force[m, 2] += sg * (ez - en * nz)
    remove_rigid(kind, params, X, force)
    umax = 0.0
    for m in range(V):
        u2 = force[m, 0] ** 2 + force[m, 1] ** 2 + force[m, 2] ** 2
        if u2 > umax:
            umax = u2
    return W, umax


@kernel
def _shortest_below(X, bonds, kind, params, l_T1):
    """The first bond shorter than ``l_T1``, or -1."""
    lt2 = l_T1 * l_T1
    for b in range(bonds.shape[0]):
        p = bonds[b, 0]
        q = bonds[b, 1]
        dx, dy, dz = disp(kind, params, X[p, 0], X[p, 1], X[p, 2], X[q, 0], X[q, 1], X[q, 2])
        if dx * dx + dy * dy + dz * dz < lt2:
            return b
    return -1


@kernel
def relax_overdamped(X, cell_vertices, cell_sides, bonds, polarity, traction, kind, params, K, A0, Lam,
                     bond, df, dt, tol, max_steps, l_T1, grad, force, centres, sarea, scratch):
    """Overdamped steps ``X += dt u`` in place until max ``|u|`` < ``tol``.

    Returns (steps, status, offending bond or -1, max |u| at the end).
    """
    V = X.shape[0]
    umax = np.inf
    for s in range(max_steps):
        _, u2 = net_force(X, cell_vertices, cell_sides, polarity, traction, kind, params, K, A0, Lam, bonds,
                          bond, df, grad, force, centres, sarea, scratch)
        umax = np.sqrt(u2)
        if not u2 < 1e300:
            return s, NOT_CONVERGED, -1, umax
        if umax < tol:
            return s, CONVERGED, -1, umax
        for m in range(V):
            X[m, 0] += force[m, 0] * dt
            X[m, 1] += force[m, 1] * dt
            X[m, 2] += force[m, 2] * dt
            put_back(kind, params, X, m)
        b = _shortest_below(X, bonds, kind, params, l_T1)
        if b >= 0:
            return s + 1, TARGET_COLLAPSED if b == bond else OTHER_COLLAPSED, b, umax
    return max_steps, NOT_CONVERGED, -1, umax


@kernel
def relax_fire(X, cell_vertices, cell_sides, bonds, polarity, traction, kind, params, K, A0, Lam,
               bond, df, dt0, dt_max, dt_min, tol, max_steps, l_T1, vel, grad, force, centres, sarea, scratch):
    """FIRE in place until max ``|u|`` < ``tol``; ``vel`` (V, 3) is scratch for the velocities.

    Returns (steps, status, offending bond or -1, max |u| at the end).
    """
    V = X.shape[0]
    for m in range(V):
        vel[m, 0] = 0.0
        vel[m, 1] = 0.0
        vel[m, 2] = 0.0
    dt = dt0
    alpha = ALPHA_START
    n_pos = 0
    umax = np.inf
    for s in range(max_steps):
        _, u2 = net_force(X, cell_vertices, cell_sides, polarity, traction, kind, params, K, A0, Lam, bonds,
                          bond, df, grad, force, centres, sarea, scratch)
        umax = np.sqrt(u2)
        if not u2 < 1e300:
            return s, NOT_CONVERGED, -1, umax
        if umax < tol:
            return s, CONVERGED, -1, umax
        power = 0.0
        for m in range(V):
            power += force[m, 0] * vel[m, 0] + force[m, 1] * vel[m, 1] + force[m, 2] * vel[m, 2]
        if power > 0.0:
            n_pos += 1
            if n_pos > N_DELAY:
                dt = min(dt * F_INC, dt_max)
                alpha *= F_ALPHA
        else:
            n_pos = 0
            if s >= N_DELAY:  # no cut while the first steps build up speed
                dt = max(dt * F_DEC, dt_min)
                alpha = ALPHA_START
            for m in range(V):
                X[m, 0] -= 0.5 * dt * vel[m, 0]
                X[m, 1] -= 0.5 * dt * vel[m, 1]
                X[m, 2] -= 0.5 * dt * vel[m, 2]
                put_back(kind, params, X, m)
                vel[m, 0] = 0.0
                vel[m, 1] = 0.0
                vel[m, 2] = 0.0
        vn2 = 0.0
        fn2 = 0.0
        for m in range(V):
            vel[m, 0] += dt * force[m, 0]
            vel[m, 1] += dt * force[m, 1]
            vel[m, 2] += dt * force[m, 2]
            vn2 += vel[m, 0] ** 2 + vel[m, 1] ** 2 + vel[m, 2] ** 2
            fn2 += force[m, 0] ** 2 + force[m, 1] ** 2 + force[m, 2] ** 2
        mix = alpha * np.sqrt(vn2 / fn2) if power > 0.0 and fn2 > 0.0 else 0.0
        keep = 1.0 - alpha if power > 0.0 else 1.0
        for m in range(V):
            vel[m, 0] = keep * vel[m, 0] + mix * force[m, 0]
            vel[m, 1] = keep * vel[m, 1] + mix * force[m, 1]
            vel[m, 2] = keep * vel[m, 2] + mix * force[m, 2]
            X[m, 0] += dt * vel[m, 0]
            X[m, 1] += dt * vel[m, 1]
            X[m, 2] += dt * vel[m, 2]
            put_back(kind, params, X, m)
            drop_normal(kind, params, X, vel, m)
        b = _shortest_below(X, bonds, kind, params, l_T1)
        if b >= 0:
            return s + 1, TARGET_COLLAPSED if b == bond else OTHER_COLLAPSED, b, umax
    return max_steps, NOT_CONVERGED, -1, umax


def residual(tissue, X=None) -> float:
    """The largest tangential force ``max_m |u_m|`` (K A0^(3/2)) on ``tissue`` with its tractions,
    the zero mode removed: 0 at rest."""
    t = tissue
    g = t.geometry
    X = np.ascontiguousarray(t.vertices if X is None else X, dtype=np.float64)
    n_side = t.cell_vertices.shape[1]
    buf = (np.zeros_like(X), np.zeros_like(X), np.zeros((t.n_cells, 3)), np.zeros(t.n_cells), np.zeros((4, n_side, 3)))
    _, u2 = net_force(X, t.cell_vertices, t.cell_sides, t.polarity, t.traction, g.kind, g.params, float(t.K),
                      float(t.A0), float(t.Lambda), t.bonds, -1, 0.0, *buf)
    return float(np.sqrt(u2))


def enthalpy(tissue, X=None, bond: int = -1, df: float = 0.0) -> float:
    """``H = W - sum_alpha f_alpha p_alpha . Xc_alpha + df l_b`` of ``tissue`` (positions ``X``, V x 3).

    The quantity both relaxations lower, in K A0^2. On the flat sheet ``Xc_alpha`` is the mean of
    the cell's vertices unwrapped around its first one, so ``H`` is defined up to a constant per
    cell that does not change while no vertex crosses the box by more than half its size.
    """
    from ..engine.energy import energy

    t = tissue.copy()
    if X is not None:
        t.vertices = np.ascontiguousarray(X, dtype=np.float64)
    g = t.geometry
    W = energy(t)
    H = W
    for c in range(t.n_cells):
        vs = t.cell_vertices[c, :t.cell_sides[c]]
        P = t.vertices[vs]
        if len(g.params) != 1:  # flat sheet: unwrap around the first vertex
            P = P[0] + np.array([g.displacement(P[0], q) for q in P])
        H -= t.traction[c] * float(np.dot(t.polarity[c], P.mean(axis=0)))
    if bond >= 0:
        H += df * float(t.bond_lengths()[bond])
    return float(H)


class Relaxation:
    """Relax a network with frozen tractions to rest (positions only; the tissue is not changed).

    ``method``: 'fire' (default) or 'overdamped'. ``dt``: the overdamped step, and FIRE's first
    step (its largest is ``dt_max``, its smallest ``dt / 50``). Both are bounded by the short
    bonds: a bond of length ``l`` under tension ``T`` turns with stiffness ``T / l``, so
    overdamped steps need ``dt < 2 l / T`` (0.02 keeps bonds down to about 0.005 stable, where
    0.1 lets them oscillate for ever) and FIRE's inertial steps ``dt < 2 sqrt(l / T)``. ``tol``: the
    largest residual tangential force at rest (K A0^(3/2)). ``l_T1``: a bond shorter than this
    stops the relaxation (no T1s are made).
    """

    METHODS = ("fire", "overdamped")

    def __init__(self, tissue, *, method: str = "fire", dt: float = 0.02, dt_max: float = 0.1,
                 tol: float = 1e-5, max_steps: int = 100_000, l_T1: float = 0.002):
        if method not in self.METHODS:
            raise ValueError(f"method must be one of {', '.join(self.METHODS)}, got {method!r}")
        if not 0 < dt <= 0.1:
            raise ValueError(f"dt must be in (0, 0.1], got {dt}")
        if not dt <= dt_max <= 0.5:
            raise ValueError(f"dt_max must be in [dt, 0.5] = [{dt}, 0.5], got {dt_max}")
        self.tissue = tissue
        self.method = method
        self.dt = float(dt)
        self.dt_max = float(dt_max)
        self.tol, self.max_steps, self.l_T1 = float(tol), int(max_steps), float(l_T1)
        n_side = tissue.cell_vertices.shape[1]
        V = tissue.n_vertices
        self._buf = (np.zeros((V, 3)), np.zeros((V, 3)), np.zeros((tissue.n_cells, 3)), np.zeros(tissue.n_cells),
                     np.zeros((4, n_side, 3)))
        self._vel = np.zeros((V, 3))

    def __call__(self, X: np.ndarray, bond: int = -1, df: float = 0.0) -> tuple[int, int, int, float]:
        """Relax positions ``X`` (V, 3, float64, C order) in place, with tension ``df`` on ``bond``.

        Returns (steps, status, offending bond or -1, residual force); ``status`` is one of
        ``CONVERGED``, ``TARGET_COLLAPSED``, ``OTHER_COLLAPSED``, ``NOT_CONVERGED``.
        """
        t = self.tissue
        g = t.geometry
        args = (X, t.cell_vertices, t.cell_sides, t.bonds, t.polarity, t.traction, g.kind, g.params,
                float(t.K), float(t.A0), float(t.Lambda), int(bond), float(df))
        if self.method == "fire":
            s, st, b, u = relax_fire(*args, self.dt, self.dt_max, self.dt / 50, self.tol, self.max_steps,
                                     self.l_T1, self._vel, *self._buf)
        else:
            s, st, b, u = relax_overdamped(*args, self.dt, self.tol, self.max_steps, self.l_T1, *self._buf)
        return int(s), int(st), int(b), float(u)


@dataclass
class Minimum:
    """What ``minimise`` reached.

    tissue : the network at the end (a copy; positions, topology and polarities changed).
    status : ``CONVERGED``, ``NOT_CONVERGED``, or ``REFUSED`` (a collapsing bond whose T1 the
    rules refuse, named in ``refused``). steps : relaxation steps (force evaluations).
    residual : largest tangential force at the end. t1 : the flipped bonds, in order; cells :
    the cells (P, Q, A, B) of each flip (``topology.t1``).
    """

    tissue: object
    status: int
    steps: int
    residual: float
    t1: list[int] = field(default_factory=list)
    refused: int = -1
    cells: list[tuple[int, int, int, int]] = field(default_factory=list)

    @property
    def converged(self) -> bool:
        return self.status == CONVERGED


REFUSED = 4
STATUS[REFUSED] = "a collapsing bond's T1 was refused"


def minimise(tissue, *, method: str = "fire", dt: float = 0.02, dt_max: float = 0.1, tol: float = 1e-5,
             max_steps: int = 100_000, l_T1: float = 0.002, t1_ratio: float = 1.25, max_t1: int = 10_000) -> Minimum:
    """Relax ``tissue`` with frozen tractions to rest, with T1s (the tissue itself is not changed).

    ``method``, ``dt``, ``dt_max``, ``tol``: as ``Relaxation``; ``max_steps`` bounds all
    relaxation steps together and ``max_t1`` the flips. A bond shorter than ``l_T1`` is flipped
    (``topology.t1``, new length ``t1_ratio l_T1``) and the relaxation restarts from rest.
    """
    from ..errors import TopologyError
    from ..engine.topology import t1

    t = tissue.copy()
    relax = Relaxation(t, method=method, dt=dt, dt_max=dt_max, tol=tol, max_steps=max_steps, l_T1=l_T1)
    steps, flipped, cells = 0, [], []
    while True:
        relax.max_steps = max_steps - steps
        s, status, bond, u = relax(t.vertices)
        steps += s
        if status in (CONVERGED, NOT_CONVERGED) or steps >= max_steps:
            return Minimum(t, status if status == CONVERGED else NOT_CONVERGED, steps, u, flipped, cells=cells)
        if len(flipped) >= max_t1:
            return Minimum(t, NOT_CONVERGED, steps, u, flipped, cells=cells)
        try:
            cells.append(t1(t, bond, t1_ratio * l_T1))
        except TopologyError:
            return Minimum(t, REFUSED, steps, u, flipped, refused=bond, cells=cells)
        flipped.append(bond)

"""Bond collapse tension (MODEL.md measurement 6).

On a network whose tractions ``f_alpha`` and polarities are held fixed (``v = 0``, springs
frozen), an extra tension ``df`` on one bond (energy ``df * l_bond``) is raised quasi-statically
until the bond collapses (its length falls below ``l_T1``); ``df`` at collapse is recorded.
Repeated over many bonds this gives ``df`` against the initial bond length ``l``.

Quasi-static means: at each value of ``df`` the network is relaxed to mechanical equilibrium by
overdamped steps (the same forces as the dynamics, plus the extra bond force), with the rigid
rotation of the whole sphere, a zero mode that net traction torque would drive forever,
removed from the velocities. ``df`` grows in steps of ``df_step`` until the bond collapses,
then the collapse point is refined by bisection to ``df_tol`` from the last equilibrium before
it (a value at which no equilibrium is reached within ``max_steps`` counts as beyond collapse:
the relaxation time diverges at the saddle-node where the equilibrium disappears). No T1 is made during the procedure; if another bond collapses first the trial is reported
as pre-empted.

>>> t = sphere_tissue(60, seed=1)                                    # doctest: +SKIP
>>> CollapseTension(t, bonds=[0, 5, 9]).run().results.table          # doctest: +SKIP
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
import pandas as pd

from ._jit import ensure_compiled, kernel
from .active import solve3
from .dynamics import velocities
from .energy import energy_gradient_kernel
from .geometry import disp, normal

RELAX_CONVERGED = 0
RELAX_TARGET_COLLAPSED = 1
RELAX_OTHER_COLLAPSED = 2
RELAX_NOT_CONVERGED = 3


@kernel
def relax_with_bond_tension(X, cell_vertices, cell_sides, bonds, polarity, traction, kind, params,
                            K, A0, Lam, bond, df, dt, tol, max_steps, l_T1,
                            grad, force, centres, sarea, scratch):
    """Overdamped relaxation of ``X`` (V, 3) in place, with tension ``df`` on ``bond``.

    The forces are ``-dW/dX + f^a`` (traction held fixed) plus ``df e_ij`` on the bond's first
    vertex and ``-df e_ij`` on its second, projected on the tangent plane; on the sphere the best
    rigid rotation is removed from the velocities. Stops when the largest remaining speed is
    below ``tol``. Returns (steps, status, offending bond or -1).
    """
    V = X.shape[0]
    E = bonds.shape[0]
    lt2 = l_T1 * l_T1
    for s in range(max_steps):
        energy_gradient_kernel(X, cell_vertices, cell_sides, kind, params, K, A0, Lam, grad,
                               centres, sarea, scratch)
        velocities(X, grad, force, cell_vertices, cell_sides, polarity, traction, kind, params, True)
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
        # The rigid rotation omega = I^-1 sum X x u removed (sphere).
        lx = 0.0
        ly = 0.0
        lz = 0.0
        for m in range(V):
            lx += X[m, 1] * force[m, 2] - X[m, 2] * force[m, 1]
            ly += X[m, 2] * force[m, 0] - X[m, 0] * force[m, 2]
            lz += X[m, 0] * force[m, 1] - X[m, 1] * force[m, 0]
        if len(params) == 1:
            i00 = 0.0
            i01 = 0.0
            i02 = 0.0
            i11 = 0.0
            i12 = 0.0
            i22 = 0.0
            for m in range(V):
                r2 = X[m, 0] ** 2 + X[m, 1] ** 2 + X[m, 2] ** 2
                i00 += r2 - X[m, 0] ** 2
                i11 += r2 - X[m, 1] ** 2
                i22 += r2 - X[m, 2] ** 2
                i01 -= X[m, 0] * X[m, 1]
                i02 -= X[m, 0] * X[m, 2]
                i12 -= X[m, 1] * X[m, 2]
            w0, w1, w2 = solve3(i00, i01, i02, i11, i12, i22, lx, ly, lz)
            for m in range(V):
                force[m, 0] -= w1 * X[m, 2] - w2 * X[m, 1]
                force[m, 1] -= w2 * X[m, 0] - w0 * X[m, 2]
                force[m, 2] -= w0 * X[m, 1] - w1 * X[m, 0]
        umax = 0.0
        for m in range(V):
            u2 = force[m, 0] ** 2 + force[m, 1] ** 2 + force[m, 2] ** 2
            if u2 > umax:
                umax = u2
        if not umax < 1e300:
            return s, RELAX_NOT_CONVERGED, -1
        if umax < tol * tol:
            return s, RELAX_CONVERGED, -1
        for m in range(V):
            X[m, 0] += force[m, 0] * dt
            X[m, 1] += force[m, 1] * dt
            X[m, 2] += force[m, 2] * dt
            if len(params) == 1:
                r = np.sqrt(X[m, 0] ** 2 + X[m, 1] ** 2 + X[m, 2] ** 2)
                X[m, 0] *= params[0] / r
                X[m, 1] *= params[0] / r
                X[m, 2] *= params[0] / r
        for b in range(E):
            p = bonds[b, 0]
            q = bonds[b, 1]
            dx, dy, dz = disp(kind, params, X[p, 0], X[p, 1], X[p, 2], X[q, 0], X[q, 1], X[q, 2])
            if dx * dx + dy * dy + dz * dz < lt2:
                return s + 1, RELAX_TARGET_COLLAPSED if b == bond else RELAX_OTHER_COLLAPSED, b
    return max_steps, RELAX_NOT_CONVERGED, -1


@dataclass
class CollapseResults:
    """``table``: one row per bond: ``bond``, ``length`` (initial, at equilibrium), ``df``
    (collapse tension, NaN if none up to ``df_max``), ``status`` ('collapsed'; 'equilibrium
    lost': no equilibrium within ``max_steps`` beyond ``df`` but the bond not yet below ``l_T1``;
    'pre-empted by bond k'; 'no collapse up to df_max'). ``slope``/``slope_err``: power-law
    exponent of ``df`` against ``length`` (log-log least squares, bootstrap error) over the
    collapsed bonds, when at least 5."""

    table: pd.DataFrame
    slope: float = float("nan")
    slope_err: float = float("nan")
    base_steps: int = 0
    meta: dict = field(default_factory=dict)


class CollapseTension:
    """Collapse tension ``df`` of bonds of a network with frozen tractions (MODEL.md item 6).

    Parameters
    ----------
    tissue : a ``Tissue`` (typically ``open_run(...).state(-1)``, a steady-state network), whose
        ``traction`` and ``polarity`` are held fixed.
    bonds : bond indices to test (default: 20 spread over the range of lengths).
    l_T1 : collapse threshold length.
    df_step, df_max, df_tol : increment, upper limit and bisection precision of ``df``
        (force units K A0^(3/2)).
    dt, tol, max_steps : relaxation step, speed tolerance, step limit per relaxation.
    """

    def __init__(self, tissue, bonds=None, *, l_T1: float = 0.002, df_step: float = 0.01,
                 df_max: float = 1.0, df_tol: float = 1e-4, dt: float = 0.1, tol: float = 1e-5,
                 max_steps: int = 100_000, seed: int = 0):
        ensure_compiled()
        if not 0 < df_tol <= df_step <= df_max:
            raise ValueError(f"need 0 < df_tol <= df_step <= df_max, got {df_tol}, {df_step}, {df_max}")
        if not 0 < dt <= 0.1:
            raise ValueError(f"dt must be in (0, 0.1], got {dt}")
        self.tissue = tissue.copy()
        self.bonds = None if bonds is None else [int(b) for b in bonds]
        self.l_T1, self.df_step, self.df_max, self.df_tol = l_T1, df_step, df_max, df_tol
        self.dt, self.tol, self.max_steps = dt, tol, max_steps
        self.seed = seed
        self.results: CollapseResults | None = None

    def _relax(self, X, bond, df):
        t = self.tissue
        g = t.geometry
        buf = (np.zeros_like(X), np.zeros_like(X), np.zeros((t.n_cells, 3)), np.zeros(t.n_cells),
               np.zeros((4, t.cell_vertices.shape[1], 3)))
        return relax_with_bond_tension(X, t.cell_vertices, t.cell_sides, t.bonds, t.polarity, t.traction,
                                       g.kind, g.params, float(t.K), float(t.A0), float(t.Lambda),
                                       int(bond), float(df), self.dt, self.tol, self.max_steps,
                                       self.l_T1, *buf)

    def _one(self, X0, bond):
        X = X0.copy()
        df = 0.0
        while True:
            if df >= self.df_max:
                return np.nan, "no collapse up to df_max"
            X_good = X.copy()
            trial = min(df + self.df_step, self.df_max)
            _, status, other = self._relax(X, bond, trial)
            if status == RELAX_CONVERGED:
                df = trial
                continue
            if status == RELAX_OTHER_COLLAPSED:
                return np.nan, f"pre-empted by bond {other}"
            seen = status == RELAX_TARGET_COLLAPSED
            lo, hi = df, trial
            break
        while hi - lo > self.df_tol:
            mid = 0.5 * (lo + hi)
            Xm = X_good.copy()
            _, status, other = self._relax(Xm, bond, mid)
            if status == RELAX_CONVERGED:
                lo, X_good = mid, Xm
            elif status == RELAX_OTHER_COLLAPSED:
                return np.nan, f"pre-empted by bond {other}"
            else:
                # Collapsed, or no equilibrium within max_steps: next to the saddle-node the
                # relaxation time diverges, so a marginal equilibrium counts as lost.
                hi = mid
                seen = seen or status == RELAX_TARGET_COLLAPSED
        return 0.5 * (lo + hi), "collapsed" if seen else "equilibrium lost"

    def run(self) -> "CollapseTension":
        X0 = np.ascontiguousarray(self.tissue.vertices, dtype=np.float64).copy()
        steps, status, other = self._relax(X0, 0, 0.0)
        if status != RELAX_CONVERGED:
            raise RuntimeError("the network has no equilibrium with its tractions held fixed "
                               f"(relaxation status {status}); take a network below yield or lower the tractions")
        base = self.tissue.copy()
        base.vertices = X0
        lengths = base.bond_lengths()
        bonds = self.bonds
        if bonds is None:
            order = np.argsort(lengths)
            bonds = [int(order[k]) for k in np.linspace(0, len(order) - 1, 20).astype(int)]
        rows = []
        for b in bonds:
            if not 0 <= b < base.n_bonds:
                raise ValueError(f"bond {b} out of range [0, {base.n_bonds - 1}]")
            df, st = self._one(X0, b)
            rows.append({"bond": b, "length": float(lengths[b]), "df": df, "status": st})
        table = pd.DataFrame(rows)
        res = CollapseResults(table, base_steps=int(steps))
        ok = table[table["status"].isin(["collapsed", "equilibrium lost"])]
        if len(ok) >= 5:
            x, y = np.log(ok["length"].values), np.log(ok["df"].values)
            res.slope = float(np.polyfit(x, y, 1)[0])
            rng = np.random.default_rng(self.seed)
            boots = []
            for _ in range(200):
                k = rng.integers(0, len(x), len(x))
                if np.ptp(x[k]) > 0:
                    boots.append(np.polyfit(x[k], y[k], 1)[0])
            res.slope_err = float(np.std(boots))
        self.results = res
        return self

    def plot(self, ax=None):
        """``df`` against bond length on log-log axes, with the fitted slope."""
        import matplotlib.pyplot as plt

        if self.results is None:
            raise RuntimeError("call run() first")
        if ax is None:
            _, ax = plt.subplots(figsize=(3.4, 2.6))
        t = self.results.table
        ok = t[t["status"].isin(["collapsed", "equilibrium lost"])]
        ax.loglog(ok["length"], ok["df"], "o", ms=3)
        if np.isfinite(self.results.slope):
            x = np.geomspace(ok["length"].min(), ok["length"].max(), 20)
            c = np.exp(np.mean(np.log(ok["df"]) - self.results.slope * np.log(ok["length"])))
            ax.loglog(x, c * x ** self.results.slope, "-", lw=0.8,
                      label=f"slope {self.results.slope:.2f} ± {self.results.slope_err:.2f}")
            ax.legend(frameon=False)
        ax.set_xlabel("bond length $l$")
        ax.set_ylabel(r"collapse tension $\delta f$")
        return ax

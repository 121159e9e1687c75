"""Bond collapse tension (MODEL.md measurement 6).

On a network whose tractions ``f_alpha`` and polarities are held fixed (``v = 0``, springs
frozen), an extra tension ``df`` on one bond (energy ``df * l_bond``) is raised quasi-statically
until the bond collapses (its length falls below ``l_T1``); ``df`` at collapse is recorded.
Repeated over many bonds this gives ``df`` against the initial bond length ``l``.

Quasi-static means: at each value of ``df`` the network is relaxed to mechanical equilibrium
(``vertexflow.drivers.minimise``: FIRE, or plain overdamped steps; the same forces as the dynamics plus
the extra bond force, with the zero mode that net traction would drive for ever removed: the
rigid rotation of the sphere, the translation of the flat sheet). ``df`` grows in steps of
``df_step`` until the bond collapses, then the collapse point is refined by bisection to
``df_tol`` from the last equilibrium before it (a value at which no equilibrium is reached
within ``max_steps`` counts as beyond collapse: the relaxation time diverges at the saddle-node
where the equilibrium disappears). No T1 is made during the procedure; if another bond
collapses first the trial is reported as pre-empted.

A snapshot of a driven run is not at rest with its tractions frozen (some bond is always on its
way to ``l_T1``, some avalanche running), so ``settle`` first lets the run's dynamics go on at
``v = 0`` until the network rests; ``CollapseTension.from_run`` does both, and ``survey`` pools
the steady-state snapshots of several runs.

>>> ct = CollapseTension.from_run(open_run("runs/a"), -1).run()      # doctest: +SKIP
>>> ct.results.table, ct.results.slope                                # doctest: +SKIP
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
import pandas as pd

from ..engine._jit import ensure_compiled
from .minimise import CONVERGED, NOT_CONVERGED, OTHER_COLLAPSED, TARGET_COLLAPSED, Relaxation

# Kept under their old names: the statuses of one relaxation.
RELAX_CONVERGED = CONVERGED
RELAX_TARGET_COLLAPSED = TARGET_COLLAPSED
RELAX_OTHER_COLLAPSED = OTHER_COLLAPSED
RELAX_NOT_CONVERGED = NOT_CONVERGED


#: The outcomes of a trial that measure a collapse tension.
MEASURED = ("collapsed", "equilibrium lost")


def fit_slope(length, df, groups=None, *, n_boot: int = 200, seed: int = 0) -> tuple[float, float]:
    """Exponent ``s`` of ``df ~ l^s``: log-log least squares over the pairs (``length``, ``df``: (n,)),
    with a bootstrap error; resampling whole ``groups`` (n,) (e.g. the snapshot each bond came
    from: bonds of one network are not independent) when given, else the pairs."""
    x, y = np.log(np.asarray(length, float)), np.log(np.asarray(df, float))
    slope = float(np.polyfit(x, y, 1)[0])
    rng = np.random.default_rng(seed)
    keys = np.arange(len(x)) if groups is None else np.asarray(groups)
    labels = np.unique(keys)
    members = [np.flatnonzero(keys == g) for g in labels]
    boots = []
    for _ in range(n_boot):
        k = np.concatenate([members[i] for i in rng.integers(0, len(labels), len(labels))])
        if np.ptp(x[k]) > 0:
            boots.append(np.polyfit(x[k], y[k], 1)[0])
    return slope, float(np.std(boots)) if len(boots) > 1 else float("nan")


class NoRestError(RuntimeError):
    """A network that does not come to rest: it keeps flowing with its springs held."""


def settle(tissue, *, kappa: float, dt: float = 0.02, l_T1: float = 0.002, t1_ratio: float = 1.25,
           polarity_transport: str = "corotate", tol: float = 1e-5, chunk_time: float = 50.0,
           max_time: float = 5000.0):
    """Bring a driven network to rest: the anchors held still (``v = 0``), T1s made as in the dynamics.

    A snapshot of a flowing tissue is not at rest with its tractions frozen: at any instant some
    bond is on its way to ``l_T1`` (the pseudo-gap) and some region may be in an avalanche, and
    frozen tractions at the steady-state ``<F>`` can keep it flowing. So the dynamics of the run
    goes on at ``v = 0`` (``Simulation`` with the run's ``kappa``, ``dt``, ``l_T1``, ``t1_ratio``
    and polarity transport): the springs keep acting (``df_alpha/dt = -kappa p_alpha . u_alpha``),
    the running avalanches finish with their T1s, and the network comes to rest at tractions
    it holds without moving. That rest state is the network ``CollapseTension`` needs: at rest
    the forces with frozen tractions are those with springs, so it is an equilibrium of the
    frozen problem. This is the quasistatic limit of the driven run at its current load.

    Rest: the largest tangential force (``minimise.residual``, zero mode removed) below ``tol``
    with no T1 in the last ``chunk_time`` time units. Returns ``(tissue, info)`` with ``info =
    {"time": settling time, "t1": T1s made, "residual": final largest force, "F_before",
    "F_after": mean traction}``; raises ``NoRestError`` after ``max_time`` time units.
    """
    from .minimise import residual
    from ..engine.simulation import Simulation

    n_chunk = max(1, round(chunk_time / dt))
    sim = Simulation(tissue, kappa=kappa, v=0.0, dt=dt, l_T1=l_T1, t1_ratio=t1_ratio, record_stride=n_chunk,
                     polarity_transport=polarity_transport)
    F0 = float(np.mean(tissue.traction))
    n_t1 = 0
    while sim.time < max_time:
        chunk = sim.advance(n_chunk)
        new = int(chunk.events.shape[0])
        n_t1 += new
        u = residual(sim.tissue)
        if new == 0 and u < tol:
            return sim.tissue.copy(), {"time": sim.time, "t1": n_t1, "residual": u, "F_before": F0,
                                       "F_after": float(np.mean(sim.tissue.traction))}
    raise NoRestError(f"the network is still moving after {max_time:g} time units at v = 0 "
                      f"(largest force {u:.3g} > {tol:g}, {n_t1} T1s)")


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
    tissue : a ``Tissue`` at rest with its tractions, whose ``traction`` and ``polarity`` are
        held fixed: a steady-state snapshot brought to rest by ``settle`` (``from_run`` does both).
    bonds : bond indices to test (default: 20 spread over the range of lengths).
    l_T1 : collapse threshold length.
    df_step, df_max, df_tol : increment, upper limit and bisection precision of ``df``
        (force units K A0^(3/2)).
    method : the relaxation at each ``df``, ``'fire'`` (default) or ``'overdamped'``
        (``vertexflow.drivers.minimise``); both stop at the same residual force and give the same ``df``
        to within ``df_tol`` (tested). With FIRE, a relaxation in which another bond collapses is
        done again by overdamped steps, whose verdict stands: inertia can carry a shallow bond
        over its barrier where the quasi-static path would not.
    dt, tol, max_steps : relaxation step (FIRE's first; its largest is ``dt_max``), largest
        residual force at equilibrium, step limit per relaxation.
    """

    def __init__(self, tissue, bonds=None, *, l_T1: float = 0.002, df_step: float = 0.01,
                 df_max: float = 1.0, df_tol: float = 1e-4, method: str = "fire", dt: float = 0.02,
                 dt_max: float = 0.1, tol: float = 1e-5, max_steps: int = 100_000, seed: int = 0):
        ensure_compiled()
        if not 0 < df_tol <= df_step <= df_max:
            raise ValueError(f"need 0 < df_tol <= df_step <= df_max, got {df_tol}, {df_step}, {df_max}")
        self.tissue = tissue.copy()
        self.bonds = None if bonds is None else [int(b) for b in bonds]
        self.l_T1, self.df_step, self.df_max, self.df_tol = l_T1, df_step, df_max, df_tol
        self.relaxation = Relaxation(self.tissue, method=method, dt=dt, dt_max=dt_max, tol=tol,
                                     max_steps=max_steps, l_T1=l_T1)
        # FIRE's inertia can carry a shallow neighbouring bond below l_T1 where overdamped
        # descent, the quasi-static path, keeps it: such a verdict is checked by overdamped steps.
        self._check = None if method == "overdamped" else Relaxation(
            self.tissue, method="overdamped", dt=dt, dt_max=dt_max, tol=tol, max_steps=max_steps, l_T1=l_T1)
        self.seed = seed
        self.results: CollapseResults | None = None

    @classmethod
    def from_run(cls, run, snapshot: int = -1, *, settle_time: float = 5000.0, **kw) -> "CollapseTension":
        """The collapse tension on snapshot ``snapshot`` of ``run`` (a ``Run``), first brought to
        rest by ``settle`` with the run's own ``kappa``, ``dt``, ``l_T1`` and ``t1_ratio`` (and
        co-rotating polarities, see below); ``kw`` go to ``CollapseTension``.

        ``.settled`` holds what the settling did (time, T1s). Raises ``NoRestError`` when the
        snapshot finds no rest within ``settle_time``.
        """
        cfg = run.config
        # Co-rotating polarities whatever the run's transport: with the authors' re-projection
        # alone the net traction torque turns the sphere under polarities fixed in space, and the
        # network never rests (N = 100, v = 1e-2 snapshots: still 1258-2070 T1s after 10 000
        # time units at v = 0; with co-rotation at rest after 1750-4050).
        net, info = settle(run.state(snapshot), kappa=float(cfg["kappa"]), dt=float(cfg["dt"]),
                           l_T1=float(cfg["l_T1"]), t1_ratio=float(cfg.get("t1_ratio", 1.25)),
                           polarity_transport="corotate", max_time=settle_time)
        kw.setdefault("l_T1", float(cfg["l_T1"]))
        ct = cls(net, **kw)
        ct.settled = info
        return ct

    def _relax(self, X, bond, df):
        """Relax ``X`` in place at tension ``df`` on ``bond``: (steps, status, offending bond or -1)."""
        start = X.copy() if self._check is not None else None
        steps, status, other, _ = self.relaxation(X, bond, df)
        if status == RELAX_OTHER_COLLAPSED and start is not None:
            X[:] = start
            more, status, other, _ = self._check(X, bond, df)
            steps += more
        return steps, status, other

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
        ok = table[table["status"].isin(MEASURED)]
        if len(ok) >= 5:
            res.slope, res.slope_err = fit_slope(ok["length"].values, ok["df"].values, seed=self.seed)
        self.results = res
        return self

    def plot(self, ax=None):
        """``df`` against bond length on log-log axes, with the fitted slope (rounded to its
        error, ``round_to_error``), in the model's units."""
        import matplotlib.pyplot as plt

        from ..analysis._base import axis_label, round_to_error

        if self.results is None:
            raise RuntimeError("call run() first")
        if ax is None:
            _, ax = plt.subplots(figsize=(3.4, 2.6))
        t = self.results.table
        ok = t[t["status"].isin(MEASURED)]
        ax.loglog(ok["length"], ok["df"], "o", ms=3)
        if np.isfinite(self.results.slope):
            x = np.geomspace(ok["length"].min(), ok["length"].max(), 20)
            c = np.exp(np.mean(np.log(ok["df"]) - self.results.slope * np.log(ok["length"])))
            ax.loglog(x, c * x ** self.results.slope, "-", lw=0.8,
                      label=f"slope {round_to_error(self.results.slope, self.results.slope_err)}")
            ax.legend(frameon=False)
        ax.set_xlabel(axis_label("bond length $l$", "length"))
        ax.set_ylabel(axis_label(r"collapse tension $\delta f$", "force"))
        return ax


@dataclass
class Survey:
    """Collapse tensions pooled over steady-state snapshots of several runs (``survey``).

    ``table``: one row per bond tried, the columns of ``CollapseResults.table`` plus ``run``,
    ``snapshot`` (index), ``vt`` (of the snapshot), ``F`` (mean traction at rest), ``settle_time``
    and ``settle_t1`` (what bringing it to rest took). ``slope``/``slope_err``: ``df ~ l^slope``
    over the measured bonds of all snapshots, the error from resampling whole snapshots.
    ``skipped``: (run, snapshot, reason) of the snapshots that gave nothing.
    """

    table: pd.DataFrame
    slope: float = float("nan")
    slope_err: float = float("nan")
    skipped: list = field(default_factory=list)

    @property
    def n_snapshots(self) -> int:
        return 0 if self.table.empty else int(self.table.groupby(["run", "snapshot"]).ngroups)

    def plot(self, ax=None, *, n_cells: int | None = None, v: float | None = None):
        """``df`` against ``l`` on log-log axes, one colour per snapshot, with the pooled fit
        (its slope rounded to its error, as the report quotes it). The title counts the
        snapshots, runs and bonds; ``n_cells`` and ``v``, the size and speed of the runs, go
        first when given."""
        import matplotlib.pyplot as plt

        from ..analysis._base import axis_label, round_to_error

        if ax is None:
            _, ax = plt.subplots(figsize=(4.5, 3.5))
        ok = self.table[self.table["status"].isin(MEASURED)]
        for _, g in ok.groupby(["run", "snapshot"]):
            ax.loglog(g["length"], g["df"], "o", ms=3, alpha=0.7)
        if np.isfinite(self.slope) and len(ok):
            x = np.geomspace(ok["length"].min(), ok["length"].max(), 20)
            c = np.exp(np.mean(np.log(ok["df"]) - self.slope * np.log(ok["length"])))
            ax.loglog(x, c * x ** self.slope, "k-", lw=0.8,
                      label=rf"$\delta f \sim l^{{s}}$, s = {round_to_error(self.slope, self.slope_err)}")
            ax.legend(frameon=False)
        ax.set_xlabel(axis_label("bond length $l$", "length"))
        ax.set_ylabel(axis_label(r"collapse tension $\delta f$", "force"))
        n_runs = 0 if self.table.empty else int(self.table["run"].nunique())
        where = ", ".join(x for x in (f"N = {n_cells}" if n_cells is not None else "",
                                      f"v = {v:g}" if v is not None else "") if x)
        ax.set_title((where + ": " if where else "")
                     + f"{self.n_snapshots} snapshot{'' if self.n_snapshots == 1 else 's'} of {n_runs} "
                     f"run{'' if n_runs == 1 else 's'}, {len(ok)} of {len(self.table)} bonds collapsed", fontsize=7)
        return ax


def survey(runs, *, per_run: int = 2, max_snapshots: int = 6, n_bonds: int = 20, settle_time: float = 5000.0,
           seed: int = 0, **kw) -> Survey:
    """The collapse tension on steady-state snapshots of ``runs`` (``Run`` objects).

    From each run, ``per_run`` snapshots spread over its steady state (after the onset rule of
    the analysis, ``steady_state_start``), at most ``max_snapshots`` in all; each brought to rest
    (``settle``) and ``n_bonds`` bonds spread over its range of lengths tried
    (``CollapseTension``, ``kw`` passed on). A snapshot that finds no rest, or whose network
    gives no equilibrium, is skipped with its reason.
    """
    from ..runs.steady import steady_state_start
    from ..errors import VertexflowError

    tables, skipped, done = [], [], 0
    for run in runs:
        if done >= max_snapshots:
            break
        v, kappa = float(run.config["v"]), float(run.config["kappa"])
        s = run.series
        onset, _ = steady_state_start(s["vt"].values, s["F"].values, kappa)
        steady = [i for i, t in enumerate(run.snapshot_times) if v * t >= onset]
        if not steady:
            skipped.append((run.path.name, None, "no snapshot in the steady state"))
            continue
        pick = sorted({steady[int(k)] for k in np.linspace(len(steady) - 1, 0, min(per_run, len(steady)))})
        for i in pick[:max_snapshots - done]:
            try:
                ct = CollapseTension.from_run(run, i, settle_time=settle_time, seed=seed, **kw)
                if ct.bonds is None:
                    L = ct.tissue.bond_lengths()
                    order = np.argsort(L)
                    ct.bonds = [int(order[k]) for k in np.linspace(0, len(order) - 1, n_bonds).astype(int)]
                ct.run()
            except (NoRestError, RuntimeError, VertexflowError) as err:
                skipped.append((run.path.name, i, str(err).split("\n")[0]))
                continue
            info = ct.settled
            tables.append(ct.results.table.assign(run=run.path.name, snapshot=i, vt=v * float(run.snapshot_times[i]),
                                                  F=info["F_after"], settle_time=info["time"], settle_t1=info["t1"]))
            done += 1
    table = pd.concat(tables, ignore_index=True) if tables else pd.DataFrame(
        columns=["bond", "length", "df", "status", "run", "snapshot", "vt", "F", "settle_time", "settle_t1"])
    res = Survey(table, skipped=skipped)
    ok = table[table["status"].isin(MEASURED)]
    if len(ok) >= 5:
        groups = (ok["run"] + "#" + ok["snapshot"].astype(str)).values
        res.slope, res.slope_err = fit_slope(ok["length"].values, ok["df"].values, groups, seed=seed)
    return res

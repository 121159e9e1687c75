"""Implicit steps for the quiet phases of a driven run: backward Euler with the energy's Hessian.

Between avalanches a driven tissue only tracks its slowly moving minimum: the vertices move at
about ``v``, while the explicit step is held near ``0.1 / (K + Lambda)`` by the stiff area modes,
whose own relaxation is long over. A backward-Euler step is stable for every step on those modes
(they decay in one step instead of ringing), so its length is set by what the physics needs:

* **the T1 window**: no vertex moves farther than ``l_T1 / 2`` in one step, so no bond closes by
  more than ``l_T1`` and a collapsing bond lands in the T1 window, as with the adaptive steps;
* **accuracy**: the local error of backward Euler, estimated as ``|D - h u(t)| / 2`` per vertex
  (``D`` the step's displacement, ``u(t)`` the velocity at its start; the difference of the
  implicit and the explicit step, ``h^2 |du/dt| / 2``), stays below ``tol``;
* the recording grid and the end of the call, as for adaptive steps.

One step of length ``h`` from ``(X, f)`` solves, for the tangent displacement ``D = T xi`` (``T``:
two tangent vectors at each vertex, ``hessian.tangent_bases``),

    xi = h T^T [ sum_alpha f_alpha(t + h) p_alpha / M_alpha - dW/dX ](X'),     X' = put_back(X + T xi),
    f_alpha(t + h) = f_alpha - kappa (p_alpha . dXc_alpha - v h),              dXc_alpha = mean of X' - X,

the overdamped dynamics with the force at the end of the step and the spring law integrated
along the step's chord (exactly the spring update of the explicit cell pass, which then
finishes the step: springs, co-rotation of the polarities, T1s and recording are the explicit
code's, ``move_prescribed``). Newton's method solves it with the Jacobian
``I + h T^T (H + kappa B B^T) T`` at the start of the step (``hessian``), factorised once per step
by SciPy's SuperLU; the residual is exact, so the Jacobian's approximations (the step's
chord of the sphere, the Hessian taken at the start) cost iterations, never accuracy.

A step that does not converge in ``NEWTON_MAX`` iterations, whose factorisation fails, or that
breaks either bound is retried at most half as long (ending before a bond enters the T1 window),
at most ``MAX_TRIES`` times; below ``SWITCH`` times the explicit cap the run takes explicit
adaptive moves instead (avalanches: the speeds are high and an explicit move
is hundreds of times cheaper than a factorisation), and tries an implicit step again at the next
recording time. Every choice depends on the state alone, so a run cut at recording times
continues bit for bit.
"""

from __future__ import annotations

import numpy as np

from ._jit import kernel
from .active import add_traction
from .dynamics import (C_MOVES, P_A0, P_DT, P_K, P_KAPPA, P_LAMBDA, P_LNEW, P_LT1, P_ROT, P_V, STATUS_DONE,
                       STATUS_INVERTED, STATUS_NONFINITE, STATUS_TOPOLOGY, batches_for, cell_pass, move_all_by,
                       record_sample, t1_phase)
from .energy import energy_gradient_kernel
from .kernels import is_finite
from .spaces import disp, put_back

#: Newton iterations allowed per implicit step before it is retried at half its length.
NEWTON_MAX = 8
#: Newton stops once the largest residual of a vertex displacement is below this (sqrt(A0)):
#: far below every length the physics resolves, so that the step is the exact implicit step.
NEWTON_TOL = 1e-10
#: Implicit steps tried (each shorter) from one state before the run takes explicit moves to the
#: next recording time: a flowing tissue that rejects three steps will reject more.
MAX_TRIES = 3
#: A Newton iteration that shrinks the residual by less than this factor refactorises the Jacobian
#: at its iterate (full Newton); faster ones keep the factors (the chord method).
REFACTOR_RATE = 0.1
#: An implicit step shorter than this many explicit caps is not worth its factorisation: the run
#: takes explicit adaptive moves instead.
SWITCH = 4.0
#: Share of the T1 window a step may use: the largest vertex displacement is at most
#: ``T1_SHARE l_T1 / 2`` (the explicit adaptive moves use all of it, with the speed at the start;
#: an implicit step knows its displacement only after it is solved).
T1_SHARE = 0.9


@kernel
def be_residual(X0, xi, T, cell_vertices, cell_sides, polarity, traction0, kind, params, K, A0, Lam,
                kappa, v, h, active, Xw, grad, centres, sarea, scratch, force, traction, R):
    """The backward-Euler residual ``R = xi - h T^T F(X')`` (V, 2) of the tangent step ``xi`` (V, 2).

    ``X' = put_back(X0 + T xi)`` goes to ``Xw`` (V, 3) and the tractions at the end of the step to
    ``traction`` (N,); ``force`` (V, 3) holds the unprojected force at ``X'``. Returns
    ``(max |R|, max |X' - X0|, inverted cell or -1)``.
    """
    V = X0.shape[0]
    for m in range(V):
        for d in range(3):
            Xw[m, d] = X0[m, d] + T[m, 0, d] * xi[m, 0] + T[m, 1, d] * xi[m, 1]
        put_back(kind, params, Xw, m)
    dmax = 0.0
    for m in range(V):
        dx, dy, dz = disp(kind, params, X0[m, 0], X0[m, 1], X0[m, 2], Xw[m, 0], Xw[m, 1], Xw[m, 2])
        d2 = dx * dx + dy * dy + dz * dz
        if d2 > dmax:
            dmax = d2
    energy_gradient_kernel(Xw, cell_vertices, cell_sides, kind, params, K, A0, Lam, grad, centres, sarea,
                           scratch)
    bad = -1
    for c in range(cell_sides.shape[0]):
        if sarea[c] <= 0.0 and bad < 0:
            bad = c
    for m in range(V):
        force[m, 0] = -grad[m, 0]
        force[m, 1] = -grad[m, 1]
        force[m, 2] = -grad[m, 2]
    if active:
        for c in range(cell_sides.shape[0]):
            M = cell_sides[c]
            sx = 0.0
            sy = 0.0
            sz = 0.0
            for k in range(M):
                q = cell_vertices[c, k]
                dx, dy, dz = disp(kind, params, X0[q, 0], X0[q, 1], X0[q, 2], Xw[q, 0], Xw[q, 1], Xw[q, 2])
                sx += dx
                sy += dy
                sz += dz
            traction[c] = traction0[c] - kappa * ((polarity[c, 0] * sx + polarity[c, 1] * sy
                                                    + polarity[c, 2] * sz) / M - v * h)
        add_traction(cell_vertices, cell_sides, polarity, traction, force)
    rmax = 0.0
    for m in range(V):
        for i in range(2):
            r = xi[m, i] - h * (T[m, i, 0] * force[m, 0] + T[m, i, 1] * force[m, 1] + T[m, i, 2] * force[m, 2])
            R[m, i] = r
            if abs(r) > rmax:
                rmax = abs(r)
    return rmax, np.sqrt(dmax), bad


@kernel
def tangent_velocity(X, T, cell_vertices, cell_sides, polarity, traction, kind, params, K, A0, Lam, active,
                     grad, centres, sarea, scratch, force, U):
    """The velocity at ``X`` in tangent coordinates into ``U`` (V, 2): ``T^T (f^a - dW/dX)``;
    returns its largest ``|u|``."""
    energy_gradient_kernel(X, cell_vertices, cell_sides, kind, params, K, A0, Lam, grad, centres, sarea,
                           scratch)
    V = X.shape[0]
    for m in range(V):
        force[m, 0] = -grad[m, 0]
        force[m, 1] = -grad[m, 1]
        force[m, 2] = -grad[m, 2]
    if active:
        add_traction(cell_vertices, cell_sides, polarity, traction, force)
    umax = 0.0
    for m in range(V):
        u2 = 0.0
        for i in range(2):
            u = T[m, i, 0] * force[m, 0] + T[m, i, 1] * force[m, 1] + T[m, i, 2] * force[m, 2]
            U[m, i] = u
            u2 += u * u
        if u2 > umax:
            umax = u2
    return np.sqrt(umax)


@kernel
def max_norm2(a):
    """``max_m |a_m|`` of (V, 2) rows."""
    e = 0.0
    for m in range(a.shape[0]):
        e2 = a[m, 0] * a[m, 0] + a[m, 1] * a[m, 1]
        if e2 > e:
            e = e2
    return np.sqrt(e)


@kernel
def closing_time(X, U, T, bonds, kind, params, l_T1, h_max):
    """The first time, up to ``h_max``, at which a bond longer than ``l_T1`` reaches ``l_T1`` when its
    ends move on at their velocities ``U`` (V, 2, tangent coordinates in ``T``): the step
    within which the next T1 would fall."""
    h = h_max
    for b in range(bonds.shape[0]):
        i = bonds[b, 0]
        j = bonds[b, 1]
        bx, by, bz = disp(kind, params, X[i, 0], X[i, 1], X[i, 2], X[j, 0], X[j, 1], X[j, 2])
        l = np.sqrt(bx * bx + by * by + bz * bz)
        if l <= l_T1:
            continue
        rate = 0.0
        for d in range(3):
            du = (T[j, 0, d] * U[j, 0] + T[j, 1, d] * U[j, 1]) - (T[i, 0, d] * U[i, 0] + T[i, 1, d] * U[i, 1])
            bd = bx if d == 0 else (by if d == 1 else bz)
            rate += bd * du
        rate /= l
        if rate < 0.0:
            tb = (l - l_T1) / (-rate)
            if tb < h:
                h = tb
    return h


@kernel
def window_crossing(X0, X1, bonds, kind, params, l_T1):
    """Where along a step from ``X0`` to ``X1`` (V, 3) a bond first comes within ``l_T1``: the
    smallest fraction ``s`` in (0, 1] at which ``|b0 + s (b1 - b0)| = l_T1`` for a bond that started
    longer than ``l_T1`` (its chord, to the step's accuracy); 2.0 when no bond does."""
    smin = 2.0
    lt2 = l_T1 * l_T1
    for b in range(bonds.shape[0]):
        i = bonds[b, 0]
        j = bonds[b, 1]
        ax, ay, az = disp(kind, params, X0[i, 0], X0[i, 1], X0[i, 2], X0[j, 0], X0[j, 1], X0[j, 2])
        cx, cy, cz = disp(kind, params, X1[i, 0], X1[i, 1], X1[i, 2], X1[j, 0], X1[j, 1], X1[j, 2])
        a2 = ax * ax + ay * ay + az * az
        if a2 <= lt2:
            continue
        dx = cx - ax
        dy = cy - ay
        dz = cz - az
        d2 = dx * dx + dy * dy + dz * dz
        if d2 == 0.0:
            continue
        # |a + s d|^2 = l_T1^2: d2 s^2 + 2 (a.d) s + a2 - lt2 = 0, the smaller root
        ad = ax * dx + ay * dy + az * dz
        disc = ad * ad - d2 * (a2 - lt2)
        if ad >= 0.0 or disc < 0.0:
            continue
        s = (-ad - np.sqrt(disc)) / d2
        if s <= 1.0 and s < smin:
            smin = s
    return smin


@kernel
def move_prescribed(X, cell_vertices, cell_sides, vertex_cells, bonds, vertex_bonds, polarity, traction,
                    kind, params, fparams, active, step0, m_steps, record_stride, counters, tracker,
                    bl_prev, series, n_series, bl_buf, bl_step, n_bl, events, n_events, grad, force,
                    centres, sarea, scratch, X_old, lengths, cand, cand_len, touched, cells4,
                    touched_cells, n_chunks, layout, Xnew):
    """One move of ``m_steps`` base steps from step ``step0`` to the positions ``Xnew`` (V, 3, on the
    manifold), finished as ``dynamics.advance`` finishes each of its moves: the cell pass at the new
    positions updates the springs (``f -= kappa (p . dXc - v h)``) and co-rotates the polarities
    from the move's chord, the T1s are made, the move is counted and a sample recorded when the
    move ends on the recording grid. The arguments are ``advance``'s (the buffers must have room for
    one sample and one move's events). Returns ``(status, info)`` as ``advance`` does."""
    dt = fparams[P_DT]
    K = fparams[P_K]
    A0 = fparams[P_A0]
    Lam = fparams[P_LAMBDA]
    kappa = fparams[P_KAPPA]
    v = fparams[P_V]
    lt1_sq = fparams[P_LT1] ** 2
    lt1_flag = lt1_sq * (1.0 + 1e-9)  # as in dynamics.advance
    l_new = fparams[P_LNEW]
    rot = fparams[P_ROT]
    ms = cell_vertices.shape[1]
    h = m_steps * dt
    (order, batches, gv, ca, cs, fo, vslot, w, lr, gbuf, ebuf, acc, lane_of, batch_of, open_batch,
     lay, bint, bl2, affected) = layout
    n_batches = batches_for(cell_vertices, cell_sides, vertex_cells, order, batches, gv, vslot, lane_of,
                            batch_of, open_batch, lay, n_chunks)
    bad, n_short, l2min = cell_pass(X, order, batches, n_batches, gv, ca, cs, fo, polarity, traction, kind,
                                    params, K, A0, Lam, kappa, v, dt, lt1_flag, active, False, rot, w, lr,
                                    gbuf, ebuf, acc, bint, bl2, ms, n_chunks)
    if bad >= 0:
        return STATUS_INVERTED, bad
    V = X.shape[0]
    ih = 1.0 / h
    for q in range(V):
        dx, dy, dz = disp(kind, params, X[q, 0], X[q, 1], X[q, 2], Xnew[q, 0], Xnew[q, 1], Xnew[q, 2])
        force[q, 0] = dx * ih
        force[q, 1] = dy * ih
        force[q, 2] = dz * ih
    if not is_finite(force.sum()):
        return STATUS_NONFINITE, -1
    move_all_by(X, force, X_old, kind, params, h, n_chunks)
    bad, n_short, l2min = cell_pass(X, order, batches, n_batches, gv, ca, cs, fo, polarity, traction, kind,
                                    params, K, A0, Lam, kappa, v, h, lt1_flag, active, True, rot, w, lr,
                                    gbuf, ebuf, acc, bint, bl2, ms, n_chunks)
    if n_short > 0:
        broken, n_batches, bad, n_short, l2min = t1_phase(
            X, cell_vertices, cell_sides, vertex_cells, bonds, vertex_bonds, polarity, traction, kind,
            params, K, A0, Lam, kappa, v, dt, lt1_sq, lt1_flag, l_new, active, rot, ms, step0 + m_steps - 1,
            counters, events, n_events, cand, cand_len, touched, cells4, touched_cells, layout,
            n_batches, n_chunks, bad, n_short, l2min)
        if broken >= 0:
            return STATUS_TOPOLOGY, broken
    counters[C_MOVES] += 1
    if (step0 + m_steps) % record_stride == 0:
        record_sample(step0 + m_steps, X, cell_vertices, cell_sides, bonds, polarity, traction, kind,
                      params, fparams, active, counters, tracker, bl_prev, series, n_series, bl_buf, bl_step,
                      n_bl, grad, force, centres, sarea, scratch, lengths)
    if bad >= 0:
        return STATUS_INVERTED, bad
    return STATUS_DONE, -1


class BackwardEuler:
    """The solver of one implicit step for a tissue (its topology's sparse pattern cached).

    ``solve(tissue, h, ...)`` returns the new positions (V, 3) or None when the step must be
    shortened, with the reason in ``last_reason``; counters ``n_newton``, ``n_factor``,
    ``n_forces`` (force evaluations) and ``n_rejected`` say what the steps cost.
    """

    def __init__(self, tissue, *, kappa: float, v: float, tol: float, l_T1: float):
        self.kappa = float(kappa)
        self.v = float(v)
        self.tol = float(tol)
        self.l_T1 = float(l_T1)
        self._pattern = None
        V, N = tissue.n_vertices, tissue.n_cells
        ms = tissue.cell_vertices.shape[1]
        self._T = np.zeros((V, 2, 3))
        self._U = np.zeros((V, 2))
        self._xi = np.zeros((V, 2))
        self._R = np.zeros((V, 2))
        self._Xw = np.zeros((V, 3))
        self._work = (np.zeros((V, 3)), np.zeros((N, 3)), np.zeros(N), np.zeros((4, ms, 3)), np.zeros((V, 3)))
        self._traction = np.zeros(N)
        self._blocks = np.zeros((N, 2 * ms, 2 * ms))
        self.n_newton = 0
        self.n_factor = 0
        self.n_forces = 0
        self.n_rejected = 0
        self.n_accepted = 0
        #: Why steps were shortened or left to the explicit moves: reason -> count.
        self.reasons: dict[str, int] = {}
        self.last_reason = ""
        self.last_error = 0.0
        # The factors are kept from step to step (the chord method across steps) while the step
        # length and the topology stay: the Jacobian is a function of its birth state, which a
        # checkpoint keeps, so a resumed run refactorises the same matrix and continues bit for bit.
        self._lu = None
        #: (X, T, polarity, h, kappa) at which the present factors were made, or None.
        self._birth = None
        #: After a rejected step: the share of it to try next (None: half).
        self.shorten = None

    def _pattern_for(self, t):
        from .hessian import Pattern

        p = self._pattern
        if p is None or not p.matches(t.cell_vertices, t.cell_sides):
            p = self._pattern = Pattern(t.cell_vertices, t.cell_sides, t.n_vertices)
            self._lu = self._birth = None
        return p

    def reject(self) -> None:
        """Count the last step as rejected, under its reason's kind."""
        self.n_rejected += 1
        kind = self.last_reason.split(" (")[0]
        for word in ("Newton", "error estimate", "T1 window", "singular", "inverted", "not finite"):
            if word in self.last_reason:
                kind = word
                break
        self.reasons[kind] = self.reasons.get(kind, 0) + 1

    def summary(self) -> str:
        """One line for a run's log: implicit steps taken, their cost, and why others fell back."""
        why = ", ".join(f"{k}: {n}" for k, n in sorted(self.reasons.items(), key=lambda kv: -kv[1]))
        return (f"implicit steps: {self.n_accepted} taken, {self.n_rejected} shortened or fell back to "
                f"explicit moves ({why or 'none'}); {self.n_factor} factorisations, {self.n_newton} Newton "
                f"iterations, {self.n_forces} force evaluations")

    def birth_state(self) -> dict[str, np.ndarray]:
        """The state the present factors were made from, for a checkpoint (empty: none)."""
        if self._birth is None:
            return {}
        X, T, p, h, kappa = self._birth
        return {"implicit.birth_X": X.copy(), "implicit.birth_T": T.copy(), "implicit.birth_p": p.copy(),
                "implicit.birth_hk": np.array([h, kappa])}

    def restore_birth(self, t, state: dict) -> None:
        """Make the factors of a checkpoint's ``birth_state`` again (on the tissue's topology, which
        is the one they were made on: a new topology drops them before a checkpoint can keep them)."""
        if "implicit.birth_X" not in state:
            return
        h, kappa = (float(x) for x in np.asarray(state["implicit.birth_hk"]))
        saved = t.polarity
        try:
            t.polarity = np.ascontiguousarray(state["implicit.birth_p"], dtype=np.float64)
            self._factor(t, np.ascontiguousarray(state["implicit.birth_X"], dtype=np.float64), h, kappa,
                         np.ascontiguousarray(state["implicit.birth_T"], dtype=np.float64))
        finally:
            t.polarity = saved

    def _factor(self, t, X, h: float, kappa: float, T):
        """The SuperLU factors of ``I + h T^T (H(X) + kappa B B^T) T`` (None, with the reason, when
        a cell is inverted at ``X`` or the matrix is singular); kept, with their birth state."""
        from scipy.sparse.linalg import splu

        from .hessian import reduced_blocks, scatter_blocks

        g = t.geometry
        pat = self._pattern_for(t)
        self._lu = self._birth = None
        bad = reduced_blocks(X, t.cell_vertices, t.cell_sides, t.polarity, g.kind, g.params, float(t.K),
                             float(t.A0), float(t.Lambda), kappa, T, self._blocks)
        if bad >= 0:
            self.last_reason = f"cell {bad} is inverted"
            return None
        data = np.empty(pat.nnz)
        scatter_blocks(self._blocks, pat.where, data)
        data *= h
        data[pat.diag] += 1.0
        try:
            lu = splu(pat.matrix(data), permc_spec="MMD_AT_PLUS_A", diag_pivot_thresh=0.0,
                      options={"SymmetricMode": True})
        except RuntimeError as e:  # a singular Jacobian: the step is too long for an unstable mode
            self.last_reason = f"the Jacobian is singular ({e})"
            return None
        self.n_factor += 1
        self._lu = lu
        self._birth = (X.copy(), T.copy(), t.polarity.copy(), h, kappa)
        return lu

    def accurate_step(self, t, active: bool, h_max: float, delta: float) -> float:
        """The longest step, up to ``h_max``, whose error the velocities' rate of change predicts
        within ``tol``: ``h^2 |du/dt| / 2 <= tol``, with ``du/dt`` from one explicit probe step of
        ``delta`` (one force evaluation, after ``velocity``). It sees the stiff modes the filtered
        estimate forgives, so it errs short: a stiff transient is left to the explicit moves,
        and a flowing tissue costs no solve that would be rejected."""
        g = t.geometry
        xi = self._xi
        np.multiply(self._U, delta, out=xi)
        grad, centres, sarea, scratch, force = self._work
        rmax, dmax, bad = be_residual(t.vertices, xi, self._T, t.cell_vertices, t.cell_sides, t.polarity,
                                      t.traction, g.kind, g.params, float(t.K), float(t.A0), float(t.Lambda),
                                      self.kappa if active else 0.0, self.v, delta, active, self._Xw, grad,
                                      centres, sarea, scratch, force, self._traction, self._R)
        self.n_forces += 1
        if bad >= 0 or not np.isfinite(rmax):
            return 0.0
        # u(X + delta u) = (xi - R) / delta, so du/dt = (xi - R - delta u) / delta^2 = -R / delta^2
        acc = max_norm2(self._R) / (delta * delta)
        if acc == 0.0:
            return h_max
        return min(h_max, float(np.sqrt(2.0 * self.tol / acc)))

    def closing_time(self, t, h_max: float) -> float:
        """When the first bond would reach ``l_T1`` at the velocities of ``velocity`` (up to ``h_max``)."""
        g = t.geometry
        return float(closing_time(t.vertices, self._U, self._T, t.bonds, g.kind, g.params, self.l_T1, h_max))

    def velocity(self, t, active: bool) -> float:
        """The largest tangential vertex speed at the tissue's state (tangent bases set afresh)."""
        from .hessian import tangent_bases

        g = t.geometry
        tangent_bases(t.vertices, g.kind, g.params, self._T)
        grad, centres, sarea, scratch, force = self._work
        self.n_forces += 1
        return float(tangent_velocity(t.vertices, self._T, t.cell_vertices, t.cell_sides, t.polarity,
                                      t.traction, g.kind, g.params, float(t.K), float(t.A0), float(t.Lambda),
                                      active, grad, centres, sarea, scratch, force, self._U))

    def solve(self, t, h: float, active: bool):
        """The backward-Euler step of length ``h`` from the tissue's state (after ``velocity``): the
        new positions (V, 3; a work array, valid until the next call), or None with the reason in
        ``last_reason`` and, where it knows, the share of ``h`` to try next in ``shorten``."""
        g = t.geometry
        self.shorten = None
        kappa = self.kappa if active else 0.0
        self._pattern_for(t)  # a new topology drops the factors
        b = self._birth
        if self._lu is not None and b[3] == h and b[4] == kappa:
            lu = self._lu
        else:
            lu = self._factor(t, t.vertices, h, kappa, self._T)
        if lu is None:
            return None
        xi = self._xi
        np.multiply(self._U, h, out=xi)  # the explicit step as the first guess
        grad, centres, sarea, scratch, force = self._work
        r_prev = rmax = np.inf
        for _ in range(NEWTON_MAX):
            rmax, dmax, bad = be_residual(t.vertices, xi, self._T, t.cell_vertices, t.cell_sides, t.polarity,
                                          t.traction, g.kind, g.params, float(t.K), float(t.A0), float(t.Lambda),
                                          kappa, self.v, h, active, self._Xw, grad, centres, sarea, scratch,
                                          force, self._traction, self._R)
            self.n_forces += 1
            if not np.isfinite(rmax):
                self.last_reason = "the residual is not finite"
                return None
            if rmax <= NEWTON_TOL and bad < 0:
                # Shampine's filtered estimate (I + h J)^-1 (xi - h u) / 2: the stiff modes, which
                # the implicit step relaxes correctly in one step, do not count as error
                est = lu.solve((xi - h * self._U).ravel()).reshape(xi.shape)
                err = 0.5 * max_norm2(est)
                self.last_error = err
                if err > self.tol:
                    self.last_reason = f"its error estimate {err:.3g} exceeds the tolerance {self.tol:g}"
                    self.shorten = min(0.9 * np.sqrt(self.tol / err), 0.5)
                    return None
                s = window_crossing(t.vertices, self._Xw, t.bonds, g.kind, g.params, self.l_T1)
                if s <= 1.0:
                    self.last_reason = f"a bond enters the T1 window at {s:.3g} of the step"
                    self.shorten = s
                    return None
                self.n_accepted += 1
                return self._Xw
            if rmax > REFACTOR_RATE * r_prev:
                # the Jacobian of the start has gone stale along the step (short bonds): Newton's
                # own, at the present iterate
                lu = self._factor(t, self._Xw, h, kappa, self._T)
                if lu is None:
                    return None
            r_prev = rmax
            delta = lu.solve(self._R.ravel())
            xi -= delta.reshape(xi.shape)
            self.n_newton += 1
        self.last_reason = f"Newton did not converge in {NEWTON_MAX} iterations (residual {rmax:.3g})"
        return None

"""Overdamped dynamics: the compiled time loop and the state it advances.

One step, from the state at time t (positions X, polarities p, tractions f):

    1. geometry + forces  : Xc, A, L, W and dW/dX of every cell          (energy)
    2. traction           : f_m^a = sum_alpha f_alpha p_alpha / M_alpha    (active)
    3. velocity           : u_m = (I - n n^T)(f_m^a - dW/dX_m) / zeta      (geometry: tangent)
    4. move + project     : X <- put_back(X + u dt); u <- (X(t+dt) - X(t))/dt (chord velocity)
    5. springs            : f_alpha += -kappa (p_alpha . u_alpha - v) dt      (p at t)
    6. polarity           : p <- Rot(Omega dt) p, Omega = I_alpha^-1 Gamma0; tangent at new Xc, |p|=1
                            (polarity_transport 'project': no rotation, only tangent and |p|=1)
    7. T1                 : bonds shorter than l_T1 flipped, shortest first, ties by index,
                            skipping bonds whose cells an earlier flip of the step touched;
                            polarities of the flipped cells re-projected
    8. record             : every ``record_stride`` steps, a sample of the new state

Steps 5-6 use the smooth motion of 4, so a T1's jump never enters ``u``. The loop stays in
compiled code and returns to Python only when asked (n steps done), when an output buffer
needs flushing, or when the integration goes unstable.
"""

from __future__ import annotations

import numpy as np
from ._jit import kernel

from .active import add_traction, reproject_polarity
from .energy import energy_gradient_kernel
from .spaces import disp, normal
from .kernels import (Y_NB, build_batches, build_batches_threads, gather_velocities,
                      gather_velocities_threads, implicit_short_bonds, is_finite, move_by, move_by_threads, move_pass,
                      move_pass_threads, reduce_batches, relayout_flipped,
                      flagged_short_bonds, step_batches, step_pass, step_pass_threads)
from ..schema import EVENT_COLS, N_SERIES, SERIES_VARS  # columns of the series and event buffers
from .topology import T1_BAD_TOPOLOGY, T1_DONE, bond_cells, t1_flip

# Status codes returned by ``advance``.
STATUS_DONE = 0
STATUS_FLUSH = 1
STATUS_NONFINITE = 2
STATUS_INVERTED = 3
STATUS_TOPOLOGY = 4

# Indices into the int64 ``counters`` array.
C_T1 = 0
C_REFUSED_THREE_SIDED = 1
C_REFUSED_NEIGHBOURS = 2
C_REFUSED_MAX_SIDES = 3
C_DEFERRED = 4
#: Moves made (steps taken): with fixed steps the step count; with adaptive steps fewer.
C_MOVES = 5
N_COUNTERS = 6

# Indices into the float64 ``fparams`` array. ``P_DTCAP``: the largest adaptive step (0: fixed
# steps of ``P_DT``; see ``adaptive_moves``).
P_K, P_A0, P_LAMBDA, P_KAPPA, P_V, P_DT, P_LT1, P_LNEW, P_ROT, P_DTCAP = range(10)
N_FPARAMS = 10

#: ``fparams[P_ROT]`` for each polarity transport: the factor of the co-rotation ``Omega dt``.
ROTATION_FACTOR = {"corotate": 1.0, "project": 0.0}


@kernel
def velocities(X, grad, force, cell_vertices, cell_sides, polarity, traction, kind, params, active):
    """Tangential velocities ``(I - n n^T)(f^a - dW/dX)`` into ``force`` (V, 3); return sum |u|^2."""
    V = X.shape[0]
    for m in range(V):
        force[m, 0] = -grad[m, 0]
        force[m, 1] = -grad[m, 1]
        force[m, 2] = -grad[m, 2]
    if active:
        add_traction(cell_vertices, cell_sides, polarity, traction, force)
    s2 = 0.0
    for m in range(V):
        nx, ny, nz = normal(kind, params, X[m, 0], X[m, 1], X[m, 2])
        fn = force[m, 0] * nx + force[m, 1] * ny + force[m, 2] * nz
        force[m, 0] -= fn * nx
        force[m, 1] -= fn * ny
        force[m, 2] -= fn * nz
        s2 += force[m, 0] ** 2 + force[m, 1] ** 2 + force[m, 2] ** 2
    return s2


@kernel
def sample_state(X, cell_vertices, cell_sides, bonds, polarity, traction, kind, params, fparams,
                 active, grad, force, centres, sarea, scratch, lengths):
    """(W, F, mean speed) of the current state; bond lengths into ``lengths`` (E,).

    The speed is the instantaneous tangential velocity of the state, so a sample depends on
    the state alone, not on how it was reached.
    """
    W = energy_gradient_kernel(X, cell_vertices, cell_sides, kind, params, fparams[P_K],
                               fparams[P_A0], fparams[P_LAMBDA], grad, centres, sarea, scratch)
    velocities(X, grad, force, cell_vertices, cell_sides, polarity, traction, kind, params, active)
    sp = 0.0
    for m in range(X.shape[0]):
        sp += np.sqrt(force[m, 0] ** 2 + force[m, 1] ** 2 + force[m, 2] ** 2)
    for b in range(bonds.shape[0]):
        i = bonds[b, 0]
        j = bonds[b, 1]
        dx, dy, dz = disp(kind, params, X[i, 0], X[i, 1], X[i, 2], X[j, 0], X[j, 1], X[j, 2])
        lengths[b] = np.sqrt(dx * dx + dy * dy + dz * dz)
    return W, traction.mean(), sp / X.shape[0]


@kernel
def record_sample(step, X, cell_vertices, cell_sides, bonds, polarity, traction, kind, params,
                  fparams, active, counters, tracker, bl_prev, series, n_series, bl_buf, bl_step,
                  n_bl, grad, force, centres, sarea, scratch, lengths):
    """Append a sample of the state at ``step`` to ``series``; track the ends of decreases of F.

    ``tracker`` (3,) float64 holds (F of the previous sample, 1 if it was a decrease, its step).
    When the previous sample ended a decrease of F, its bond lengths (kept in ``bl_prev``) are
    appended to ``bl_buf`` (rows float32) with its step in ``bl_step``.
    """
    dt = fparams[P_DT]
    W, F, sp = sample_state(X, cell_vertices, cell_sides, bonds, polarity, traction, kind, params,
                            fparams, active, grad, force, centres, sarea, scratch, lengths)
    k = n_series[0]
    series[k, 0] = step * dt
    series[k, 1] = fparams[P_V] * step * dt
    series[k, 2] = F
    series[k, 3] = W
    series[k, 4] = counters[C_T1]
    series[k, 5] = sp
    n_series[0] = k + 1
    if active:
        track_decrease(F, step, tracker, bl_prev, bl_buf, bl_step, n_bl, lengths)


@kernel
def track_decrease(value, step, tracker, bl_prev, bl_buf, bl_step, n_bl, lengths):
    """Follow the decreases of the driving stress ``value`` (F, or the shear's sigma) from sample to
    sample, and keep the bond lengths at the end of each: ``tracker`` (3,) holds (the previous
    sample's value, 1 if it was a decrease, its step); when the previous sample ended a decrease,
    its bond lengths (``bl_prev``) are appended to ``bl_buf`` with its step in ``bl_step``. Then
    this sample's ``lengths`` (E,) become ``bl_prev``."""
    dec = 1.0 if (tracker[2] >= 0 and value < tracker[0]) else 0.0
    if tracker[1] > 0.5 and dec < 0.5:
        r = n_bl[0]
        for b in range(bl_prev.shape[0]):
            bl_buf[r, b] = bl_prev[b]
        bl_step[r] = np.int64(tracker[2])
        n_bl[0] = r + 1
    tracker[0] = value
    tracker[1] = dec
    tracker[2] = step
    for b in range(bl_prev.shape[0]):
        bl_prev[b] = lengths[b]


#: Share of the explicit stability limit ``l / Lambda`` of a bond's turning mode that an
#: adaptive step takes explicitly: bonds whose mode has ``lambda h > 2 STIFF_SHARE`` are turned
#: implicitly (``kernels.implicit_short_bonds``), the others decay by ``|1 - lambda h| <= 0.4``
#: per step.
STIFF_SHARE = 0.7
LAM_H_MAX = 2.0 * STIFF_SHARE


@kernel
def adaptive_moves(u2max, dt, dt_cap, l_T1):
    """How many base steps ``dt`` the next adaptive step spans (at least 1).

    The step ``h = m dt`` is the largest multiple of ``dt`` within two bounds, with ``u`` the
    largest vertex speed of the current state:

    * ``h <= dt_cap``: the area modes (``config.adaptive_dt_cap``);
    * ``2 u h <= l_T1``: an explicit step moves every vertex by exactly ``u_m h``, so no bond
      closes by more than ``l_T1`` in one step and a collapsing bond lands in the T1 window
      instead of stepping through zero length (the argument of the fixed bound, with the
      speed of the step itself in place of ``Lambda``). No vertex moves farther than
      ``l_T1 / 2``, which is what the fixed default allows a vertex moving at ``Lambda``: where
      the tissue moves fast the steps are those of the fixed default, and thin cells are not
      stepped through.

    The stiffest modes, the turning of short bonds (``lambda = 2 Lambda / l``, measured as the
    largest eigenvalue of the Hessian of ``W`` in a flowing tissue: ``(0.975 to 1.07)
    2 Lambda / l_min``), do not bound the step: ``advance`` takes them implicitly where
    ``lambda h > LAM_H_MAX`` (``kernels.implicit_short_bonds``); bounding the step by them
    instead (``STIFF_SHARE max(l_min, l_T1) / Lambda``) would set 70 % of the moves.
    """
    h = dt_cap
    if u2max > 0.0:
        hb = l_T1 / (2.0 * np.sqrt(u2max))
        if hb < h:
            h = hb
    m = np.int64(h / dt * (1.0 + 1e-12))
    return m if m > 1 else np.int64(1)


@kernel
def cell_pass(X, order, batches, n_batches, gv, ca, cs, fo, polarity, traction, kind, params, K, A0,
              Lam, kappa, v, dt, l2_short, active, corotate, rot, w, Lr, G, E, acc, bint, bl2,
              max_sides, n_chunks):
    """``step_pass``, serial, or on threads over ``n_chunks`` ranges of batches when above 1."""
    if n_chunks > 1:
        return step_pass_threads(X, order, batches, n_batches, gv, ca, cs, fo, polarity, traction,
                                 kind, params, K, A0, Lam, kappa, v, dt, l2_short, active, corotate,
                                 rot, max_sides, n_chunks, bint, bl2)
    return step_pass(X, order, batches, n_batches, gv, ca, cs, fo, polarity, traction, kind, params,
                     K, A0, Lam, kappa, v, dt, l2_short, active, corotate, rot, w, Lr, G, E, acc,
                     bint, bl2)


@kernel
def velocities_of(X, fo, vslot, kind, params, force, n_chunks):
    """``kernels.gather_velocities``, on threads when ``n_chunks`` > 1 (the same result)."""
    if n_chunks > 1:
        return gather_velocities_threads(X, fo, vslot, kind, params, force)
    return gather_velocities(X, fo, vslot, kind, params, force)


@kernel
def move_all_by(X, force, X_old, kind, params, h, n_chunks):
    """``kernels.move_by``, on threads when ``n_chunks`` > 1 (the same result)."""
    if n_chunks > 1:
        move_by_threads(X, force, X_old, kind, params, h)
    else:
        move_by(X, force, X_old, kind, params, h)


@kernel
def move_step(X, fo, vslot, X_old, kind, params, dt, n_chunks):
    """``kernels.move_pass``, on threads when ``n_chunks`` > 1 (the same result)."""
    if n_chunks > 1:
        return move_pass_threads(X, fo, vslot, X_old, kind, params, dt)
    return move_pass(X, fo, vslot, X_old, kind, params, dt)


@kernel
def batches_for(cell_vertices, cell_sides, vertex_cells, order, batches, gv, vslot, lane_of,
                batch_of, open_batch, lay, n_chunks):
    """``kernels.build_batches``, on threads when ``n_chunks`` > 1 (the same tables)."""
    if n_chunks > 1:
        return build_batches_threads(cell_vertices, cell_sides, vertex_cells, order, batches, gv,
                                     vslot, lane_of, batch_of, open_batch, lay, n_chunks)
    return build_batches(cell_vertices, cell_sides, vertex_cells, order, batches, gv, vslot,
                         lane_of, batch_of, open_batch, lay)


@kernel
def t1_phase(X, cell_vertices, cell_sides, vertex_cells, bonds, vertex_bonds, polarity, traction, kind,
             params, K, A0, Lam, kappa, v, dt, lt1_sq, lt1_flag, l_new, active, rot, ms, event_step,
             counters, events, n_events, cand, cand_len, touched, cells4, touched_cells, layout,
             n_batches, n_chunks, bad, n_short, l2min):
    """Step 7 of a time loop, after a cell pass that flagged short bonds: flip them (shortest
    first, ties by index, skipping bonds whose cells an earlier flip touched), record each flip
    as an event of ``event_step``, re-project the flipped cells' polarities and redo the forces
    of the next step on the new network (``dt``: the base step of that cell pass).

    Returns ``(broken, n_batches, bad, n_short, l2min)``: ``broken`` the bond whose topology is
    inconsistent (-1: none; the loop stops with ``STATUS_TOPOLOGY``), and the batch count and
    the cell pass's returns after the flips (unchanged when none was made). Shared by the time
    loops (``advance``, the driven shear's).
    """
    (order, batches, gv, ca, cs, fo, vslot, w, lr, gbuf, ebuf, acc, lane_of, batch_of, open_batch,
     lay, bint, bl2, affected) = layout
    n_cand = flagged_short_bonds(X, bonds, vertex_bonds, cell_vertices, cell_sides, order,
                                 batches, n_batches, bint, kind, params, lt1_sq, cand,
                                 cand_len)
    n_touched = 0
    for idx in range(n_cand):
        b = cand[idx]
        if not bond_cells(b, bonds, vertex_cells, cell_vertices, cell_sides, cells4):
            return b, n_batches, bad, n_short, l2min
        skip = False
        for q in range(4):
            if touched[cells4[q]]:
                skip = True
        if skip:
            counters[C_DEFERRED] += 1
            continue
        code = t1_flip(b, X, cell_vertices, cell_sides, vertex_cells, bonds, vertex_bonds,
                       kind, params, l_new, cells4)
        if code == T1_DONE:
            counters[C_T1] += 1
            r = n_events[0]
            events[r, 0] = event_step
            events[r, 1] = b
            for q in range(4):
                events[r, 2 + q] = cells4[q]
                touched[cells4[q]] = True
                touched_cells[n_touched] = cells4[q]
                n_touched += 1
            n_events[0] = r + 1
        elif code == T1_BAD_TOPOLOGY:
            return b, n_batches, bad, n_short, l2min
        else:
            counters[code] += 1
    if n_touched > 0:
        reproject_polarity(X, cell_vertices, cell_sides, kind, params, polarity,
                           touched_cells, n_touched)
        for q in range(n_touched):
            touched[touched_cells[q]] = False
        # New network: redo the forces of the next step, on the batches that the
        # flipped cells left and joined (or on all, after a full rebuild).
        n_aff = relayout_flipped(touched_cells, n_touched, cell_vertices, cell_sides,
                                 vertex_cells, order, batches, gv, vslot, lane_of,
                                 batch_of, open_batch, lay, affected)
        if n_aff < 0:
            n_batches = batches_for(cell_vertices, cell_sides, vertex_cells, order,
                                    batches, gv, vslot, lane_of, batch_of, open_batch,
                                    lay, n_chunks)
            bad, n_short, l2min = cell_pass(X, order, batches, n_batches, gv, ca, cs, fo,
                                            polarity, traction, kind, params, K, A0, Lam,
                                            kappa, v, dt, lt1_flag, active, False, rot, w,
                                            lr, gbuf, ebuf, acc, bint, bl2, ms, n_chunks)
        else:
            n_batches = lay[Y_NB]
            for a in range(n_aff):
                step_batches(X, order, batches, affected[a], affected[a] + 1, gv, ca, cs,
                             fo, polarity, traction, kind, params, K, A0, Lam, kappa, v,
                             dt, lt1_flag, active, False, rot, w, lr, gbuf, ebuf, acc,
                             bint, bl2)
            bad, n_short, l2min = reduce_batches(bint, bl2, n_batches)
    return -1, n_batches, bad, n_short, l2min


@kernel
def advance(X, cell_vertices, cell_sides, vertex_cells, bonds, vertex_bonds, polarity, traction,
            kind, params, fparams, active, step0, n_steps, record_stride,
            counters, tracker, bl_prev,
            series, n_series, bl_buf, bl_step, n_bl, events, n_events,
            grad, force, centres, sarea, scratch, X_old, lengths, cand, cand_len, touched,
            cells4, touched_cells, max_moves, n_chunks, layout):
    """Advance the state by up to ``n_steps`` steps from step ``step0``, in place.

    State (mutated): X (V, 3), the topology tables, polarity (N, 3), traction (N,), counters
    (N_COUNTERS,) int64, tracker (3,) float64, bl_prev (E,) float64.
    Outputs appended: series (cap, N_SERIES) float64 with counter n_series (1,); bl_buf
    (cap, E) float32 with bl_step (cap,) int64 and counter n_bl (1,); events (cap, 6) int64
    with counter n_events (1,). The loop returns before a buffer could overflow.
    Work arrays: the rest; ``layout`` is the tuple of ``kernels.batch_buffers`` (allocated
    once by the caller and kept between calls: the tables are built afresh at every call).

    The step runs the fused kernels of ``kernels`` (the optimised twin of the reference
    kernels). The cell pass at the positions of step t + 1 also finishes step t (springs and
    polarity, steps 5-6), so each iteration is: move (3-4), cell pass (5-6 of this step, then
    1-2 of the next), T1 (7) when the cell pass saw a bond shorter than l_T1, after which the
    forces are redone for the new network, record (8). A call starts with a cell pass at
    step0 (forces only), so the state between calls (and at every return) is complete and a
    run is the same however it is cut into calls. The batch tables of the cell pass are built
    at the start of the call; after a step with T1 flips the flipped cells move to overflow
    batches and the cell pass is redone on the batches they left and joined alone
    (``kernels.relayout_flipped``), until the overflow capacity of ``layout`` is used up
    (``kernels.overflow_share`` by default), when the tables are built afresh. The corner forces of a cell
    do not depend on its batch, and each vertex sums its own in the order of ``vertex_cells``,
    so where the cells sit changes the speed, never the result.

    **Adaptive steps** (``fparams[P_DTCAP] > dt``): each move spans ``m`` base steps ``dt``
    (``adaptive_moves``: from the largest vertex speed and the cap), never past the end of the
    call nor past the next recording step (a multiple of ``record_stride``), so the samples
    land exactly on the recording grid. Bonds too short for that step to turn them stably
    explicitly (``2 Lambda h / l > LAM_H_MAX``; the cell pass's shortest bond says whether
    there is one) turn implicitly (``kernels.implicit_short_bonds``); if that made a vertex
    faster than the T1 window allows, the move is shortened to fit and the velocities taken
    afresh. Steps are still counted in base steps: the time
    is ``step dt`` and a T1 in a move that ends at step ``s + 1`` is an event of step ``s``, as
    with fixed steps. The choice depends on the state alone, so a run gives the same steps
    however it is cut into calls, as long as the cuts are recording steps. ``max_moves`` >= 0
    stops after that many moves (tests step through a run one move at a time); -1: no limit.
    ``n_chunks`` > 1 runs the cell and move passes and the rebuild of the batch tables on
    threads (``kernels.step_pass_threads``, ``kernels.move_pass_threads``,
    ``kernels.build_batches_threads``, and their adaptive twins): the same result bit for bit;
    0 or 1: serial. The search for short bonds (over the batches the cell pass flagged,
    ``kernels.flagged_short_bonds``), the T1 flips and the recording stay serial.

    Returns (steps_done, status, info): status is one of STATUS_*; info names the offending
    cell (inverted) or bond (topology) when there is one.
    """
    dt = fparams[P_DT]
    K = fparams[P_K]
    A0 = fparams[P_A0]
    Lam = fparams[P_LAMBDA]
    kappa = fparams[P_KAPPA]
    v = fparams[P_V]
    lt1_sq = fparams[P_LT1] ** 2
    # The cell pass measures bonds from the centred corners, a rounding away from the bond
    # search's l^2: the margin makes sure it never misses a bond the search would take.
    lt1_flag = lt1_sq * (1.0 + 1e-9)
    l_new = fparams[P_LNEW]
    rot = fparams[P_ROT]
    dt_cap = fparams[P_DTCAP]
    adaptive = dt_cap > dt
    l_T1 = fparams[P_LT1]
    E = bonds.shape[0]
    ms = cell_vertices.shape[1]
    (order, batches, gv, ca, cs, fo, vslot, w, lr, gbuf, ebuf, acc, lane_of, batch_of, open_batch,
     lay, bint, bl2, affected) = layout
    n_batches = batches_for(cell_vertices, cell_sides, vertex_cells, order, batches, gv, vslot,
                            lane_of, batch_of, open_batch, lay, n_chunks)
    bad, n_short, l2min = cell_pass(X, order, batches, n_batches, gv, ca, cs, fo, polarity,
                                    traction, kind, params, K, A0, Lam, kappa, v, dt, lt1_flag,
                                    active, False, rot, w, lr, gbuf, ebuf, acc, bint, bl2, ms,
                                    n_chunks)
    s = 0
    moves = 0
    while s < n_steps:
        if max_moves >= 0 and moves >= max_moves:
            return s, STATUS_DONE, -1
        step = step0 + s
        if (n_series[0] + 1 > series.shape[0] or n_bl[0] + 1 > bl_buf.shape[0]
                or n_events[0] + E > events.shape[0]):
            return s, STATUS_FLUSH, -1
        # 1-2 were done by the last cell pass: fo holds the corner forces at step.
        if bad >= 0:
            return s, STATUS_INVERTED, bad
        # 3-4. velocities and move (X is left unmoved when not finite).
        if adaptive:
            u2max = velocities_of(X, fo, vslot, kind, params, force, n_chunks)
            if not is_finite(u2max):
                return s, STATUS_NONFINITE, -1
            m = adaptive_moves(u2max, dt, dt_cap, l_T1)
            if m > n_steps - s:
                m = n_steps - s
            to_record = record_stride - step % record_stride
            if m > to_record:
                m = to_record
            h = m * dt
            ls = 2.0 * Lam * h / LAM_H_MAX
            if l2min < ls * ls:
                u2c = implicit_short_bonds(X, force, bonds, kind, params, h, Lam, LAM_H_MAX)
                if m > 1 and 4.0 * u2c * h * h > l_T1 * l_T1:
                    # a turned vertex got faster than the T1 window allows: the shorter step
                    # that fits its new speed, from the velocities afresh
                    m2 = adaptive_moves(u2c, dt, dt_cap, l_T1)
                    m = m2 if m2 < m else m - 1
                    h = m * dt
                    velocities_of(X, fo, vslot, kind, params, force, n_chunks)
                    implicit_short_bonds(X, force, bonds, kind, params, h, Lam, LAM_H_MAX)
            move_all_by(X, force, X_old, kind, params, h, n_chunks)
        else:
            m = 1
            h = dt
            s2 = move_step(X, fo, vslot, X_old, kind, params, dt, n_chunks)
            if not is_finite(s2):
                return s, STATUS_NONFINITE, -1
        # 5-6 of this step, then 1-2 of the next.
        bad, n_short, l2min = cell_pass(X, order, batches, n_batches, gv, ca, cs, fo, polarity,
                                        traction, kind, params, K, A0, Lam, kappa, v, h, lt1_flag,
                                        active, True, rot, w, lr, gbuf, ebuf, acc, bint, bl2, ms,
                                        n_chunks)
        # 7. T1 on the new positions.
        if n_short > 0:
            broken, n_batches, bad, n_short, l2min = t1_phase(
                X, cell_vertices, cell_sides, vertex_cells, bonds, vertex_bonds, polarity, traction, kind,
                params, K, A0, Lam, kappa, v, dt, lt1_sq, lt1_flag, l_new, active, rot, ms, step + m - 1,
                counters, events, n_events, cand, cand_len, touched, cells4, touched_cells, layout,
                n_batches, n_chunks, bad, n_short, l2min)
            if broken >= 0:
                return s + m, STATUS_TOPOLOGY, broken
        s += m
        moves += 1
        counters[C_MOVES] += 1

        # 8. record (grad, force and X_old are free here).
        if (step + m) % record_stride == 0:
            record_sample(step + m, X, cell_vertices, cell_sides, bonds, polarity, traction, kind,
                          params, fparams, active, counters, tracker, bl_prev, series, n_series,
                          bl_buf, bl_step, n_bl, grad, force, centres, sarea, scratch, lengths)
    return n_steps, STATUS_DONE, -1

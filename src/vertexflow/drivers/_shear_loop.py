"""The compiled time loop of the driven shear (``drivers.shear``, whose docstring and that of
``DrivenShear`` give the equations), apart from the driver's Python so that editing the
driver does not recompile the kernels."""

from __future__ import annotations

import numpy as np
from numba import prange

from ..engine import dynamics as _dyn
from ..engine._jit import kernel
from ..engine.kernels import batches_shear_sum, is_finite, move_vertex, restore
from ..engine.spaces.sheared import offset_of, shear_stress

#: Indices into the float64 ``sparams`` of the driven shear.
S_RATE, S_KAPPA, S_MU, S_IMPOSED = range(4)
N_SPARAMS = 4

@kernel(inline="always")
def move_and_shear_vertex(m, X, fo, vslot, X_old, kind, prm, dt, dg, Lx):
    """Vertex ``m``'s move (``kernels.move_vertex``), then its affine flow ``x += dg y``; returns
    its ``|u|^2``. The flow moves x only, by less than a box length: wrapping x back is what
    put_back would do for a y inside the box, without its divisions."""
    u2 = move_vertex(m, X, fo, vslot, X_old, kind, prm, dt)
    x = X[m, 0] + dg * X[m, 1]
    if x >= Lx:
        x -= Lx
    elif x < 0.0:
        x += Lx
    X[m, 0] = x
    return u2


@kernel
def move_and_shear(X, fo, vslot, X_old, kind, params, dt, dg, Lx):
    """``kernels.move_pass`` (at the box before the step, ``params``) and the affine flow of the
    step ``dg`` in one pass over the vertices; as ``move_pass``, nothing has moved when the
    returned ``sum |u|^2`` is not finite."""
    prm = params
    s2 = 0.0
    for m in range(X.shape[0]):
        s2 += move_and_shear_vertex(m, X, fo, vslot, X_old, kind, prm, dt, dg, Lx)
    if not is_finite(s2):
        restore(X, X_old)
    return s2


@kernel(parallel=True)
def move_and_shear_threads(X, fo, vslot, X_old, kind, params, dt, dg, Lx):
    """``move_and_shear`` over the vertices in parallel (each vertex's move is its own: the serial
    positions bit for bit)."""
    prm = params
    s2 = 0.0
    for m in prange(X.shape[0]):
        s2 += move_and_shear_vertex(m, X, fo, vslot, X_old, kind, prm, dt, dg, Lx)
    if not is_finite(s2):
        restore(X, X_old)
    return s2


@kernel
def record_shear(step, X, cell_vertices, cell_sides, bonds, polarity, traction, kind, params, fparams,
                  sparams, box, sigma_xy, counters, tracker, bl_prev, series, n_series, bl_buf, bl_step, n_bl,
                  grad, force, centres, sarea, scratch, lengths):
    """Append a ``schema.SHEAR_SERIES_VARS`` row of the state at ``step``; track the decreases of sigma."""
    dt = fparams[_dyn.P_DT]
    W, _, _ = _dyn.sample_state(X, cell_vertices, cell_sides, bonds, polarity, traction, kind, params, fparams,
                                False, grad, force, centres, sarea, scratch, lengths)
    k = n_series[0]
    series[k, 0] = step * dt
    series[k, 1] = sparams[S_RATE] * step * dt
    series[k, 2] = box[1]
    series[k, 3] = sigma_xy
    series[k, 4] = box[0]
    series[k, 5] = W
    series[k, 6] = counters[_dyn.C_T1]
    n_series[0] = k + 1
    _dyn.track_decrease(box[1], step, tracker, bl_prev, bl_buf, bl_step, n_bl, lengths)


@kernel
def shear_advance(X, cell_vertices, cell_sides, vertex_cells, bonds, vertex_bonds, polarity, traction,
                  kind, Lx, Ly, box, fparams, sparams, step0, n_steps, record_stride,
                  counters, tracker, bl_prev, series, n_series, bl_buf, bl_step, n_bl, events, n_events,
                  grad, force, centres, sarea, scratch, X_old, lengths, cand, cand_len, touched,
                  cells4, touched_cells, n_chunks, layout):
    """Advance the driven shear by up to ``n_steps`` fixed steps ``dt`` from ``step0``, in place.

    ``box`` (2,) float64: the box strain ``gamma`` and the spring stress ``sigma``, mutated; the
    kernels get the box ``(Lx, Ly, offset_of(gamma))``. Everything else as ``dynamics.advance``
    (no traction acts: its cell passes run passive), whose steps this loop takes with the box
    step taken with the move: ``sigma_xy`` at the positions the forces were taken at (summed by
    the cell pass that took them, ``kernels.batches_shear_sum``), the box's strain rate from it,
    then, in one pass over the vertices, the move and the affine flow of the step
    ``x += gammadot dt y`` carried into the box at its new strain (``move_and_shear``), then the
    spring stress. Returns (steps_done,
    status, info) as ``dynamics.advance``.
    """
    dt = fparams[_dyn.P_DT]
    K = fparams[_dyn.P_K]
    A0 = fparams[_dyn.P_A0]
    Lam = fparams[_dyn.P_LAMBDA]
    lt1_sq = fparams[_dyn.P_LT1] ** 2
    lt1_flag = lt1_sq * (1.0 + 1e-9)
    l_new = fparams[_dyn.P_LNEW]
    rot = fparams[_dyn.P_ROT]
    rate0 = sparams[S_RATE]
    kg = sparams[S_KAPPA]
    mu = sparams[S_MU]
    imposed = sparams[S_IMPOSED] > 0.5
    E = bonds.shape[0]
    ms = cell_vertices.shape[1]
    params = (Lx, Ly, offset_of(box[0], Lx, Ly))
    stress_unit = 0.5 * Lam / (Lx * Ly)  # each bond is an edge of two cells
    (order, batches, gv, ca, cs, fo, vslot, w, lr, gbuf, ebuf, acc, lane_of, batch_of, open_batch,
     lay, bint, bl2, affected) = layout
    n_batches = _dyn.batches_for(cell_vertices, cell_sides, vertex_cells, order, batches, gv, vslot,
                                 lane_of, batch_of, open_batch, lay, n_chunks)
    bad, n_short, l2min = _dyn.cell_pass(X, order, batches, n_batches, gv, ca, cs, fo, polarity, traction,
                                         kind, params, K, A0, Lam, 0.0, 0.0, dt, lt1_flag, False, False, rot,
                                         w, lr, gbuf, ebuf, acc, bint, bl2, ms, n_chunks)
    s = 0
    while s < n_steps:
        step = step0 + s
        if (n_series[0] + 1 > series.shape[0] or n_bl[0] + 1 > bl_buf.shape[0]
                or n_events[0] + E > events.shape[0]):
            return s, _dyn.STATUS_FLUSH, -1
        if bad >= 0:
            return s, _dyn.STATUS_INVERTED, bad
        # The stress of the positions the forces were taken at: the last cell pass summed it.
        sxy = batches_shear_sum(bint, n_batches) * stress_unit
        if imposed:
            rate = rate0
        else:
            rate = mu * (box[1] - sxy)
        if not is_finite(rate):
            return s, _dyn.STATUS_NONFINITE, -1
        dg = rate * dt
        if n_chunks > 1:
            s2 = move_and_shear_threads(X, fo, vslot, X_old, kind, params, dt, dg, Lx)
        else:
            s2 = move_and_shear(X, fo, vslot, X_old, kind, params, dt, dg, Lx)
        if not is_finite(s2):
            return s, _dyn.STATUS_NONFINITE, -1
        if imposed:
            box[1] = sxy
        else:
            box[1] += kg * (rate0 - rate) * dt
        box[0] += dg
        params = (Lx, Ly, offset_of(box[0], Lx, Ly))
        bad, n_short, l2min = _dyn.cell_pass(X, order, batches, n_batches, gv, ca, cs, fo, polarity, traction,
                                             kind, params, K, A0, Lam, 0.0, 0.0, dt, lt1_flag, False, True, rot,
                                             w, lr, gbuf, ebuf, acc, bint, bl2, ms, n_chunks)
        if n_short > 0:
            broken, n_batches, bad, n_short, l2min = _dyn.t1_phase(
                X, cell_vertices, cell_sides, vertex_cells, bonds, vertex_bonds, polarity, traction, kind,
                params, K, A0, Lam, 0.0, 0.0, dt, lt1_sq, lt1_flag, l_new, False, rot, ms, step,
                counters, events, n_events, cand, cand_len, touched, cells4, touched_cells, layout,
                n_batches, n_chunks, bad, n_short, l2min)
            if broken >= 0:
                return s + 1, _dyn.STATUS_TOPOLOGY, broken
        s += 1
        counters[_dyn.C_MOVES] += 1
        if (step + 1) % record_stride == 0:
            record_shear(step + 1, X, cell_vertices, cell_sides, bonds, polarity, traction, kind, params,
                          fparams, sparams, box, shear_stress(X, bonds, kind, params, Lam), counters, tracker,
                          bl_prev, series, n_series, bl_buf, bl_step, n_bl, grad, force, centres, sarea,
                          scratch, lengths)
    return n_steps, _dyn.STATUS_DONE, -1



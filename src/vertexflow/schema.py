"""The names of what a run records: the columns of the series, events and load steps, and the
groups of the run directory's store.

Plain constants, with no physics and no compiled code, so that storage (``vertexflow.runs.io``),
the engine that fills the buffers (``dynamics``, ``simulation``, ``quasistatic``) and the
readers (``digest``, the analysis) take their names from one place. The engine's buffers are
laid out in these orders: a kernel writes column ``k`` of a series row as ``SERIES_VARS[k]``.

Units are those of MODEL.md: lengths in ``sqrt(A0)``, forces in ``K A0^(3/2)``, energies in
``K A0^2``, velocities in ``K A0^(3/2)/zeta``, time in ``zeta/(K A0)``.
"""

from __future__ import annotations

#: Columns of a series row (float64), in buffer order: ``time`` the time (negative during the
#: passive relaxation, which ends at 0); ``vt`` the anchor displacement v t (for a quasistatic
#: run the total displacement D); ``F`` the mean traction (1/N) sum f_alpha, the analogue of the
#: shear stress; ``W`` the elastic energy; ``n_t1`` the T1s made so far; ``mean_speed`` the mean
#: of the vertices' instantaneous tangential speeds |u_m|.
SERIES_VARS = ("time", "vt", "F", "W", "n_t1", "mean_speed")
#: Width of a series row.
N_SERIES = len(SERIES_VARS)
#: Columns of a series row of the driven shear (float64, in buffer order; ``drivers.shear``):
#: ``time``; ``gamma_drive`` the strain ``shear_rate t`` of the spring's far end (the analogue of
#: v t); ``sigma`` the spring's stress (the analogue of F; with an imposed strain rate the
#: tissue's stress); ``sigma_xy`` the tissue's shear stress (1/A) dW/dgamma; ``gamma`` the box
#: strain; ``W`` the elastic energy; ``n_t1`` the T1s made so far.
SHEAR_SERIES_VARS = ("time", "gamma_drive", "sigma", "sigma_xy", "gamma", "W", "n_t1")


def series_vars(geometry: str | None) -> tuple[str, ...]:
    """The columns of the series of a run in ``geometry``: ``SHEAR_SERIES_VARS`` in the sheared
    box, else ``SERIES_VARS``."""
    return SHEAR_SERIES_VARS if geometry == "sheared" else SERIES_VARS


#: The loading columns of both layouts: the drive's displacement and its stress (``vt`` and ``F``;
#: ``gamma_drive`` and ``sigma``), which the steady-state rule and the analysis read.
LOADING_COLUMNS = slice(1, 3)
#: Units of each series column, written as the ``units`` attribute of the store's variables.
SERIES_UNITS = {"vt": "sqrt(A0)", "F": "K A0^(3/2)", "W": "K A0^2", "n_t1": "count",
                "mean_speed": "K A0^(3/2)/zeta", "time": "zeta/(K A0)"}
#: Units of each column of the driven shear's series.
SHEAR_SERIES_UNITS = {"time": "zeta/(K A0)", "gamma_drive": "1", "sigma": "K A0", "sigma_xy": "K A0", "gamma": "1",
                      "W": "K A0^2", "n_t1": "count"}

#: Columns of a T1 event row (int64), in buffer order: ``step`` the step in which the bond
#: flipped (the flip is at (step + 1) dt with fixed steps); ``bond`` the bond; ``cell_P`` and
#: ``cell_Q`` the two cells that shared the bond before the flip (each loses a side); ``cell_A``
#: and ``cell_B`` the third cells at its two ends, which share it after (each gains a side). See
#: ``topology``.
EVENT_COLS = ("step", "bond", "cell_P", "cell_Q", "cell_A", "cell_B")
#: Columns of the ``events`` table a run reads back (``Run.events``): the event rows with their
#: ``time`` (zeta/(K A0)) in front and their ``phase`` ('relax' or 'drive'; stored as int8 0 / 1).
EVENT_TABLE_COLS = ("time", *EVENT_COLS, "phase")
#: The phases of the ``phase`` column, by their stored code.
EVENT_PHASES = ("relax", "drive")

#: Columns of a quasistatic load-step row (one per load step, after the relaxation clock at its
#: end): ``D`` the total anchor displacement after it (sqrt(A0)); ``F_before`` and ``F_after`` the
#: mean traction just after the load and at rest (K A0^(3/2)); ``n_t1`` the T1s of its relaxation;
#: ``relax_time`` the time the dynamics ran (zeta/(K A0)); ``residual`` the largest tangential
#: vertex force at its end (K A0^(3/2)); ``converged`` whether rest was reached.
LOAD_STEP_VARS = ("D", "F_before", "F_after", "n_t1", "relax_time", "residual", "converged")
#: Units of the load-step columns (``converged`` is a bool and has none).
LOAD_STEP_UNITS = {"D": "sqrt(A0)", "F_before": "K A0^(3/2)", "F_after": "K A0^(3/2)", "n_t1": "count",
                   "relax_time": "zeta/(K A0)", "residual": "K A0^(3/2)", "time": "zeta/(K A0)"}
#: Columns of a strain-step row of athermal quasistatic shear (one per step, after the run clock
#: at its end, the relaxations' FIRE steps so far): ``gamma`` the box strain after it;
#: ``sigma_before`` and ``sigma_after`` the shear stress just after the affine shear and at rest
#: (K A0); ``n_t1`` the T1s of its relaxation; ``relax_steps`` the FIRE steps it took;
#: ``residual`` the largest tangential vertex force at its end; ``converged`` whether rest was
#: reached. The analysis reads them as ``D``, ``F_before``, ``F_after``, ``n_t1`` and
#: ``relax_time`` (``SHEAR_AS_LOAD_STEP``).
SHEAR_LOAD_STEP_VARS = ("gamma", "sigma_before", "sigma_after", "n_t1", "relax_steps", "residual", "converged")
SHEAR_LOAD_STEP_UNITS = {"gamma": "1", "sigma_before": "K A0", "sigma_after": "K A0", "n_t1": "count",
                         "relax_steps": "count", "residual": "K A0^(3/2)", "time": "count"}
SHEAR_AS_LOAD_STEP = dict(zip(SHEAR_LOAD_STEP_VARS, LOAD_STEP_VARS))
#: The load-step columns a run digest keeps.
DIGEST_LOAD_STEP_VARS = LOAD_STEP_VARS[:5]

#: Store groups and the dimension each grows along.
GROUPS = {"relax": "time", "series": "time", "events": "event", "bond_lengths": "sample",
          "snapshots": "snapshot", "load_steps": "load_step"}

#: Variables of the ``snapshots`` group (each with a leading dim ``snapshot``): the tissue's
#: arrays by name, with their dims.
SNAPSHOT_FIELDS = {
    "vertices": ("vertex", "xyz"),
    "cell_vertices": ("cell", "slot"),
    "cell_sides": ("cell",),
    "vertex_cells": ("vertex", "three"),
    "bonds": ("bond", "end"),
    "vertex_bonds": ("vertex", "three"),
    "polarity": ("cell", "xyz"),
    "traction": ("cell",),
}

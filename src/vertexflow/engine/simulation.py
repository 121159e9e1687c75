"""``Simulation``: owns a tissue's state and output buffers and drives the compiled loop."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from . import dynamics as dyn
from . import kernels as kn
from ._jit import ensure_compiled
from ..errors import TopologyError, UnstableError
from .mesh import Numbering, Tissue
from ..schema import EVENT_COLS, N_SERIES

SERIES_CAPACITY = 4096
#: Below this many cells ``threads`` > 1 still runs serially: the threads do not pay (measured
#: in benchmarks/README.md, "One tissue on all cores").
THREADS_MIN_CELLS = 2000
#: Ranges of batches per thread in the threaded cell pass (load balance: batches differ in cost).
CHUNKS_PER_THREAD = 4
BONDLENGTH_CAPACITY = 256
#: Flows scramble the Z-order that tissues are built in, so large tissues are renumbered in
#: memory this often (steps) by default; below ``RENUMBER_MIN_CELLS`` everything stays in cache
#: and the order does not matter (benchmarks/README.md, "Renumbering during runs").
RENUMBER_STEPS = 20_000
RENUMBER_MIN_CELLS = 20_000

#: A cell whose perimeter exceeds this many sqrt(A0) when it folds was drawn out into a tether
#: (a regular hexagon of the target area has 3.72; the most elongated cells of a flowing tissue
#: that holds together reach about 6): its fold means the tissue tore, not that dt is too large.
TEAR_PERIMETER = 8.0

#: The tissue arrays that, with ``STATE_SCALARS`` and the engine arrays, make up a state.
TISSUE_ARRAYS = ("vertices", "cell_vertices", "cell_sides", "vertex_cells", "bonds", "vertex_bonds",
                 "polarity", "traction")
ENGINE_ARRAYS = ("counters", "tracker", "bl_prev", "fparams")
#: ``numbering.<name>``: the order the loop keeps the tissue in, when it is renumbered.
NUMBERING_ARRAYS = ("cells", "vertices", "bonds")


def check_threads(n) -> int:
    """``n`` as a thread count; ``ValueError`` unless it is an integer from 1 to the cores Numba sees."""
    import numba

    top = numba.config.NUMBA_NUM_THREADS
    if isinstance(n, bool) or not isinstance(n, (int, np.integer)) or not 1 <= n <= top:
        raise ValueError(f"threads: must be between 1 and {top} (the cores available), got {n!r}")
    return int(n)


@dataclass
class Chunk:
    """What one call of ``Simulation.advance`` produced (arrays copied out of the buffers).

    series : (n, 6) float64 rows of ``schema.SERIES_VARS``.
    events : (k, 6) int64 rows of ``schema.EVENT_COLS``.
    bond_lengths : (j, E) float32, with ``bond_length_steps`` (j,) int64 the step of each row.
    """

    series: np.ndarray
    events: np.ndarray
    bond_lengths: np.ndarray
    bond_length_steps: np.ndarray


class Simulation:
    """State plus driver of the overdamped random-traction vertex model.

    Parameters
    ----------
    tissue : the initial ``Tissue`` (copied; the simulation owns its own arrays).
    kappa : spring stiffness of each cell's traction.
    v : anchor speed of the traction springs.
    dt : time step.
    l_T1 : bond length below which a T1 is made.
    t1_ratio : length of the new bond after a T1, in units of ``l_T1``.
    record_stride : record a sample every this many steps.
    polarity_transport : ``"corotate"`` (MODEL.md: polarities turn with the cell) or
        ``"project"`` (the authors' code: only re-projected onto the tangent plane).
    dt_cap : None for fixed steps ``dt``; else adaptive steps, multiples of ``dt`` up to
        ``dt_cap`` (``dynamics.adaptive_moves``; the time stays ``step * dt``).
    implicit_tol : None, or implicit steps (``engine.implicit``) wherever they are at least
        ``implicit.SWITCH`` explicit caps long, with this bound on their local error estimate
        (sqrt(A0) per vertex); adaptive explicit moves up to ``dt_cap`` (required) elsewhere.
    renumber_every : renumber the tissue in memory along the Z-order curve of its cell centres
        every this many steps (rounded up to a multiple of ``record_stride``; 0: never; None:
        ``RENUMBER_STEPS`` for tissues of at least ``RENUMBER_MIN_CELLS`` cells, else never).
        The loop runs on the relabelled tissue and gives the same positions, events and
        snapshots bit for bit, in the tissue's own ids (``mesh.Numbering``); only the sums
        ``W`` and ``F`` of the recorded samples differ, in the last bits.
    threads : threads of the cell and move passes, the search for short bonds and the rebuild of
        the batch tables (tissues of at least ``THREADS_MIN_CELLS`` cells; the T1 flips and the
        recording stay serial); the result is the serial one bit for bit, so it is not part of
        the state.

    The state is plain arrays (``tissue``, ``step``, ``counters``, ``tracker``, ``bl_prev``, and
    ``numbering`` once renumbered), so a run is reproducible from them alone.
    """

    def __init__(self, tissue: Tissue, *, kappa: float, v: float, dt: float, l_T1: float,
                 t1_ratio: float = 1.25, record_stride: int = 100, polarity_transport: str = "corotate",
                 dt_cap: float | None = None, threads: int = 1, renumber_every: int | None = None,
                 implicit_tol: float | None = None):
        ensure_compiled()
        if polarity_transport not in dyn.ROTATION_FACTOR:
            raise ValueError(f"polarity_transport must be one of {sorted(dyn.ROTATION_FACTOR)}, "
                             f"got {polarity_transport!r}")
        self._own = tissue.copy()
        t = self._own
        # The loop's copy of the tissue in ``numbering`` (None until renumbered), and whether it
        # is newer than ``_own``: kept between calls, so renumbering costs nothing per call.
        self._inner: tuple[Tissue, np.ndarray] | None = None
        self._inner_live = False
        self.fparams = np.zeros(dyn.N_FPARAMS)
        self.fparams[dyn.P_K] = t.K
        self.fparams[dyn.P_A0] = t.A0
        self.fparams[dyn.P_LAMBDA] = t.Lambda
        self.fparams[dyn.P_KAPPA] = kappa
        self.fparams[dyn.P_V] = v
        self.fparams[dyn.P_DT] = dt
        self.fparams[dyn.P_LT1] = l_T1
        self.fparams[dyn.P_LNEW] = t1_ratio * l_T1
        self.fparams[dyn.P_ROT] = dyn.ROTATION_FACTOR[polarity_transport]
        if dt_cap is not None and not dt_cap >= dt:
            raise ValueError(f"dt_cap must be at least dt = {dt:g}, got {dt_cap!r}")
        self.fparams[dyn.P_DTCAP] = 0.0 if dt_cap is None else dt_cap
        self.record_stride = int(record_stride)
        self.threads = int(threads)
        if renumber_every is None:
            renumber_every = RENUMBER_STEPS if t.n_cells >= RENUMBER_MIN_CELLS else 0
        if isinstance(renumber_every, bool) or not int(renumber_every) == renumber_every or renumber_every < 0:
            raise ValueError(f"renumber_every must be a whole number of steps, 0 or more, got {renumber_every!r}")
        self.renumber_every = int(renumber_every)
        if implicit_tol is not None:
            if dt_cap is None or not dt_cap > dt:
                raise ValueError("implicit_tol: implicit steps need adaptive explicit moves (dt_cap > dt) for the "
                                 "phases where they do not pay")
            if not implicit_tol > 0:
                raise ValueError(f"implicit_tol must be positive, got {implicit_tol!r}")
            if self.renumber_every:
                raise ValueError("implicit_tol: implicit steps do not run on a renumbered tissue (renumber_every = 0)")
        self.implicit_tol = None if implicit_tol is None else float(implicit_tol)
        self._be = None  # the implicit solver (engine.implicit.BackwardEuler), made at its first step
        #: The order the loop keeps the tissue in (``mesh.Numbering``); None: the tissue's own.
        self.numbering: Numbering | None = None
        # Cells that flips may move to overflow batches between two full rebuilds of the batch
        # layout (-1: ``kernels.overflow_share``; 0: every flip rebuilds). It changes the
        # speed, never the result (tests/engine/test_dynamics.py).
        self.overflow_cells = -1
        self._layout = None  # the cell pass's work arrays, kept between calls (``_batch_layout``)
        self._layout_key = None
        self.step = 0
        # Kept for messages only: how big a cell that turns over was when this started.
        self._start = (0, t.vertices.copy(), t.cell_vertices.copy(), t.cell_sides.copy())
        self.counters = np.zeros(dyn.N_COUNTERS, dtype=np.int64)
        self.tracker = np.array([0.0, 0.0, -1.0])
        V, N, E = t.n_vertices, t.n_cells, t.n_bonds
        ms = t.cell_vertices.shape[1]
        self._bl_prev = np.zeros(E)
        self._series = np.zeros((SERIES_CAPACITY, N_SERIES))
        self._n_series = np.zeros(1, dtype=np.int64)
        self._bl = np.zeros((BONDLENGTH_CAPACITY, E), dtype=np.float32)
        self._bl_step = np.zeros(BONDLENGTH_CAPACITY, dtype=np.int64)
        self._n_bl = np.zeros(1, dtype=np.int64)
        self._events = np.zeros((4 * E + 1024, len(EVENT_COLS)), dtype=np.int64)
        self._n_events = np.zeros(1, dtype=np.int64)
        self._work = (np.zeros((V, 3)), np.zeros((V, 3)), np.zeros((N, 3)), np.zeros(N),
                      np.zeros((4, ms, 3)), np.zeros((V, 3)), np.zeros(E),
                      np.zeros(E, dtype=np.int64), np.zeros(E), np.zeros(N, dtype=np.bool_),
                      np.zeros(4, dtype=np.int32), np.zeros(4 * E, dtype=np.int32))

    @property
    def dt(self) -> float:
        return float(self.fparams[dyn.P_DT])

    @property
    def adaptive(self) -> bool:
        """Whether the steps are adaptive (multiples of ``dt`` up to ``fparams[P_DTCAP]``)."""
        return bool(self.fparams[dyn.P_DTCAP] > self.fparams[dyn.P_DT])

    @property
    def polarity_transport(self) -> str:
        return "corotate" if self.fparams[dyn.P_ROT] == 1.0 else "project"

    @property
    def time(self) -> float:
        return self.step * self.dt

    def _geometry(self):
        g = self._own.geometry
        return g.kind, g.params

    def record(self, active: bool = True) -> None:
        """Append a sample of the current state (used at the start of a phase)."""
        t = self.tissue
        kind, params = self._geometry()
        w = self._work
        if self._n_series[0] + 1 > self._series.shape[0] or self._n_bl[0] + 1 > self._bl.shape[0]:
            raise RuntimeError("drain() the buffers before recording")
        dyn.record_sample(self.step, t.vertices, t.cell_vertices, t.cell_sides, t.bonds, t.polarity,
                          t.traction, kind, params, self.fparams, active, self.counters,
                          self.tracker, self.bl_prev, self._series, self._n_series, self._bl,
                          self._bl_step, self._n_bl, w[0], w[1], w[2], w[3], w[4], w[6])

    def sample(self, active: bool = True) -> tuple[float, float, float]:
        """(W, F, mean tangential vertex speed) of the current state, as a recorded sample has them."""
        t = self.tissue
        kind, params = self._geometry()
        w = self._work
        W, F, sp = dyn.sample_state(t.vertices, t.cell_vertices, t.cell_sides, t.bonds, t.polarity, t.traction,
                                    kind, params, self.fparams, active, w[0], w[1], w[2], w[3], w[4], w[6])
        return float(W), float(F), float(sp)

    def advance(self, n_steps: int, active: bool = True, max_moves: int | None = None) -> Chunk:
        """Advance ``n_steps`` steps (traction and springs on when ``active``); return the output.

        With adaptive steps, ``n_steps`` counts base steps ``dt`` and one move may span several;
        ``max_moves`` stops earlier, after that many moves (``self.step`` says where).

        With ``renumber_stride`` > 0 the loop runs on the tissue relabelled in ``numbering``,
        made afresh from the state at every multiple of ``renumber_stride`` steps; outputs and
        ``self.tissue`` keep the tissue's own ids (``mesh.Numbering``).

        Raises ``UnstableError`` (NaN/inf, inverted cell) or ``TopologyError`` with the step
        and the offending cell or bond; the state is left as it was at the start of the bad step.
        """
        stride = self.renumber_stride
        if not stride:
            return self._advance(n_steps, active, max_moves)
        chunks = [self.drain()]  # a sample record() left, in the tissue's own ids
        moves0 = int(self.counters[dyn.C_MOVES])
        end = self.step + int(n_steps)
        while self.step < end:
            if self.step % stride == 0:  # a function of the state: the same on a resumed run
                self.numbering = Numbering.for_tissue(self.tissue)
                self._inner = None
            left = None if max_moves is None else int(max_moves) - int(self.counters[dyn.C_MOVES] - moves0)
            if left is not None and left <= 0:
                break
            chunks.append(self._advance(min(end, (self.step // stride + 1) * stride) - self.step, active, left))
        return concat_chunks(chunks)

    @property
    def renumber_stride(self) -> int:
        """Steps between renumberings: ``renumber_every`` rounded up to a multiple of
        ``record_stride`` (adaptive moves end on recording steps, so a renumbering never cuts
        a move); 0: never."""
        rs = self.record_stride
        return -(-self.renumber_every // rs) * rs if self.renumber_every else 0

    def _advance(self, n_steps: int, active: bool, max_moves: int | None) -> Chunk:
        """``advance`` in the current ``numbering`` (None: the tissue's own)."""
        if self.implicit_tol is not None:
            return self._advance_implicit(n_steps, active, max_moves)
        num = self.numbering
        t, bl_prev = self._working()
        kind, params = self._geometry()
        done_total = 0
        moves0 = int(self.counters[dyn.C_MOVES])
        n_chunks = self._chunks()
        chunks = []
        while done_total < n_steps:
            moves_left = -1 if max_moves is None else int(max_moves) - int(self.counters[dyn.C_MOVES] - moves0)
            rows = (int(self._n_events[0]), int(self._n_bl[0]))
            done, status, info = dyn.advance(
                t.vertices, t.cell_vertices, t.cell_sides, t.vertex_cells, t.bonds, t.vertex_bonds,
                t.polarity, t.traction, kind, params, self.fparams, active, self.step,
                n_steps - done_total, self.record_stride, self.counters, self.tracker, bl_prev,
                self._series, self._n_series, self._bl, self._bl_step, self._n_bl,
                self._events, self._n_events, *self._work, moves_left, n_chunks,
                self._batch_layout())
            self.step += int(done)
            done_total += int(done)
            if num is not None:
                self._inner_live = True
                self._to_own_ids(num, *rows)
            if max_moves is not None and status == dyn.STATUS_DONE:
                break
            if status == dyn.STATUS_FLUSH:
                chunks.append(self.drain())
                continue
            self._raise_for(status, info, active)
        chunks.append(self.drain())
        return concat_chunks(chunks)

    @property
    def implicit(self):
        """The implicit solver (``engine.implicit.BackwardEuler``) with its counters, or None."""
        if self.implicit_tol is None:
            return None
        if self._be is None:
            from .implicit import BackwardEuler

            self._be = BackwardEuler(self._own, kappa=float(self.fparams[dyn.P_KAPPA]),
                                     v=float(self.fparams[dyn.P_V]), tol=self.implicit_tol,
                                     l_T1=float(self.fparams[dyn.P_LT1]))
        return self._be

    def _advance_implicit(self, n_steps: int, active: bool, max_moves: int | None) -> Chunk:
        """``advance`` with implicit steps in the quiet phases (``engine.implicit``): each move ends
        no later than the next recording step; it is implicit when the T1 window at the present
        speeds allows at least ``SWITCH`` explicit caps and the step (halved until it does)
        converges within its bounds, else the run takes adaptive explicit moves to the next
        recording step. Every choice depends on the state alone."""
        from . import implicit as im

        t = self._own
        kind, params = self._geometry()
        be = self.implicit
        be.kappa = float(self.fparams[dyn.P_KAPPA])  # the drive may have changed them since
        be.v = float(self.fparams[dyn.P_V])
        dt = self.dt
        m_switch = im.SWITCH * float(self.fparams[dyn.P_DTCAP]) / dt
        rs = self.record_stride
        E = t.n_bonds
        n_chunks = self._chunks()
        moves0 = int(self.counters[dyn.C_MOVES])
        done_total = 0
        chunks = []
        while done_total < n_steps:
            if max_moves is not None and int(self.counters[dyn.C_MOVES]) - moves0 >= int(max_moves):
                break
            if (self._n_series[0] + 1 > self._series.shape[0] or self._n_bl[0] + 1 > self._bl.shape[0]
                    or self._n_events[0] + E > self._events.shape[0]):
                chunks.append(self.drain())
            left = n_steps - done_total
            m_max = min(left, rs - self.step % rs)
            umax = be.velocity(t, active)
            if not np.isfinite(umax):
                self._raise_for(dyn.STATUS_NONFINITE, -1, active)
            m = m_max
            if m >= m_switch:
                # no longer than the first bond reaching l_T1 at the present speeds needs
                m = min(m, int(np.ceil(be.closing_time(t, m * dt) / dt)))
            if m >= m_switch and be.accurate_step(t, active, m * dt, dt) < m_switch * dt:
                # the velocities change too fast for an implicit step worth its solve: its error
                # would reject it (the step length itself stays, so that the factors are kept)
                m = 0
            Xnew = None
            tries = 0
            while m >= m_switch and tries < im.MAX_TRIES:
                Xnew = be.solve(t, m * dt, active)
                if Xnew is not None:
                    break
                be.reject()
                tries += 1
                # at least halved, or ended before the bond that entered the T1 window does (the
                # explicit moves then take its T1 at its own step)
                m = min(int(m * be.shorten) if be.shorten is not None else m, m // 2)
            if Xnew is not None:
                status, info = im.move_prescribed(
                    t.vertices, t.cell_vertices, t.cell_sides, t.vertex_cells, t.bonds, t.vertex_bonds,
                    t.polarity, t.traction, kind, params, self.fparams, active, self.step, m, rs,
                    self.counters, self.tracker, self._bl_prev, self._series, self._n_series, self._bl,
                    self._bl_step, self._n_bl, self._events, self._n_events, *self._work, n_chunks,
                    self._batch_layout(), Xnew)
                if status in (dyn.STATUS_DONE, dyn.STATUS_INVERTED, dyn.STATUS_TOPOLOGY):
                    self.step += m
                    done_total += m
                self._raise_for(status, info, active)
                continue
            # adaptive explicit moves to the next recording step (or the end of the call)
            k = m_max
            moves_left = -1 if max_moves is None else int(max_moves) - (int(self.counters[dyn.C_MOVES]) - moves0)
            done, status, info = dyn.advance(
                t.vertices, t.cell_vertices, t.cell_sides, t.vertex_cells, t.bonds, t.vertex_bonds,
                t.polarity, t.traction, kind, params, self.fparams, active, self.step, k, rs,
                self.counters, self.tracker, self._bl_prev, self._series, self._n_series, self._bl,
                self._bl_step, self._n_bl, self._events, self._n_events, *self._work, moves_left, n_chunks,
                self._batch_layout())
            self.step += int(done)
            done_total += int(done)
            if status == dyn.STATUS_FLUSH:
                chunks.append(self.drain())
                continue
            self._raise_for(status, info, active)
        chunks.append(self.drain())
        return concat_chunks(chunks)

    def _raise_for(self, status: int, info: int, active: bool) -> None:
        """Raise the error that a time loop's ``status`` (``dynamics.STATUS_*``) and ``info`` (the
        offending cell or bond, in the loop's ``numbering``) stand for; nothing for DONE."""
        num = self.numbering
        if status == dyn.STATUS_NONFINITE:
            raise UnstableError(f"non-finite velocity at step {self.step} (t = {self.time:.6g}): "
                                f"the time step dt = {self.dt:g} is probably too large", "nonfinite",
                                step=self.step, time=self.time)
        if status == dyn.STATUS_INVERTED:
            cell = int(info) if num is None else int(num.cells[info])
            raise UnstableError(*self._inverted_message(cell, active), cell=cell, step=self.step,
                                time=self.time)
        if status == dyn.STATUS_TOPOLOGY:
            bond = int(info) if num is None else int(num.bonds[info])
            raise TopologyError(f"inconsistent topology around bond {bond} at step {self.step}")

    @property
    def tissue(self) -> Tissue:
        """The tissue now, in its own ids (read it afresh after ``advance``: when the tissue is
        renumbered the loop runs on a copy, which this brings back)."""
        self._sync_own()
        return self._own

    @property
    def bl_prev(self) -> np.ndarray:
        """(E,) bond lengths at the last sample, in the tissue's own bond ids."""
        self._sync_own()
        return self._bl_prev

    @bl_prev.setter
    def bl_prev(self, a: np.ndarray) -> None:
        self._sync_own()
        self._inner = None
        self._bl_prev = a

    def begin_driving(self, record_stride: int) -> None:
        """Start the driving: the clock, the counters and the avalanche tracker afresh, a sample
        every ``record_stride`` steps."""
        self.step = 0
        self.counters[:] = 0
        self.tracker[:] = (0.0, 0.0, -1.0)
        self.record_stride = int(record_stride)

    def loading(self) -> tuple[float, float]:
        """Where the drive stands: the anchors' displacement ``v t`` and the mean traction ``F``."""
        return float(self.fparams[dyn.P_V] * self.time), self.mean_traction()

    def mean_traction(self) -> float:
        """``F``, the mean traction now (without bringing a renumbered tissue back)."""
        t = self._inner[0] if self._inner_live else self._own
        return float(t.traction.mean())

    def _sync_own(self) -> None:
        if self._inner_live:
            (t, bl), num = self._inner, self.numbering
            num.to_external(t, self._own)
            self._bl_prev[num.bonds] = bl
            self._inner_live = False
        # Whoever asked may change the tissue: the loop's copy is made afresh from it.
        self._inner = None

    def _batch_layout(self) -> tuple:
        """The work arrays of the cell pass (``kernels.batch_buffers``), allocated once for the
        current ``overflow_cells``: at 51 200 cells they take 26 MB, whose allocation alone cost
        20 to 60 ms a call when every call made its own."""
        t = self._own
        N = t.n_cells
        key = int(self.overflow_cells)
        if self._layout_key != key:
            over = kn.overflow_share(N) if key < 0 else key
            self._layout = kn.batch_buffers(t.n_vertices, N, t.cell_vertices.shape[1], over)
            self._layout_key = key
        return self._layout

    def _working(self) -> tuple[Tissue, np.ndarray]:
        """The tissue and ``bl_prev`` the loop runs on: ours, or the copy in ``numbering``."""
        num = self.numbering
        if num is None:
            return self._own, self._bl_prev
        if self._inner is None:
            self._inner = (num.to_internal(self._own), self._bl_prev[num.bonds])
        return self._inner

    @property
    def threads(self) -> int:
        return self._threads

    @threads.setter
    def threads(self, n: int) -> None:
        self._threads = check_threads(n)

    def _chunks(self) -> int:
        """``n_chunks`` of ``dynamics.advance``: 0 (serial) unless threads pay."""
        if self._threads <= 1 or self._own.n_cells < THREADS_MIN_CELLS:
            return 0
        import numba

        numba.set_num_threads(self._threads)
        return CHUNKS_PER_THREAD * self._threads

    def _inverted_what(self, cell: int) -> str:
        """Which cell turned over, how it started and at which step: the head of every message."""
        t = self.tissue
        step0, X0, cv0, cs0 = self._start
        area0 = t.geometry.cell_area(X0[cv0[cell, :cs0[cell]]])
        return (f"cell {cell} ({int(t.cell_sides[cell])} sides; area {area0:.3g} at t = {step0 * self.dt:.6g}) "
                f"inverted or folded (non-positive signed area) at step {self.step}")

    def _inverted_message(self, cell: int, active: bool) -> tuple[str, str]:
        """Why cell ``cell`` turned over, with the advice that fits the phase; and its cause
        (``"torn"`` or ``"crushed"``, see ``UnstableError``)."""
        t = self.tissue
        m = int(t.cell_sides[cell])
        what = self._inverted_what(cell)
        if not active:
            why = ("a triangle cannot lose a side, so its T1s are refused" if m == 3
                   else "it shrank faster than its bonds could flip")
            return (f"{what}, t = {self.time:.6g} into the passive relaxation, where no traction acts: the cell "
                    f"collapsed under the line tension Lambda = {t.Lambda:g} ({why}). Start from a regularised "
                    "initial tissue (initial_points = 'lloyd', --points lloyd) or use a smaller Lambda; "
                    f"if it happens within a few steps of the start, dt = {self.dt:g} is too large"), "crushed"
        q = float(t.perimeters()[cell]) / np.sqrt(t.A0)
        if q >= TEAR_PERIMETER:
            F = float(t.traction.mean())
            return (f"{what} (t = {self.time:.6g}, v t = {self.fparams[dyn.P_V] * self.time:.4g}): the tissue tore. "
                    f"The cell had been drawn out into a tether (perimeter {q:.3g} sqrt(A0); a regular "
                    f"hexagon of the target area has 3.72) by the traction, F = {F:.3g} against the line tension Lambda = "
                    f"{t.Lambda:g}, until it folded over. The vertex model has no fracture, so it cannot flow "
                    "steadily this far above its cohesion (F near 2 Lambda or more; see 'The tearing limit' in "
                    "the study docs): this is the model, not the time step. Lower v or raise Lambda"), "torn"
        return (f"{what} (t = {self.time:.6g}). If it happens within a few steps of the start, dt = {self.dt:g} "
                "is too large; if it persists at smaller dt, the cell was crushed or folded by strong "
                "traction (the model has no cell extrusion): lower v or kappa"), "crushed"

    def get_state(self) -> dict[str, np.ndarray]:
        """Copies of every array the next steps depend on, by name (see ``from_state``).

        ``tissue.<name>`` for ``TISSUE_ARRAYS``, the engine arrays ``counters``, ``tracker``,
        ``bl_prev``, ``fparams``, and 0-d ``step``, ``record_stride``, ``geometry_params`` and
        ``renumber_every``; with a renumbered tissue also ``numbering.<name>`` for
        ``NUMBERING_ARRAYS`` (the tissue arrays are in its own ids). The output buffers must be empty (``drain()`` first): a state holds no pending output.
        The engine draws no random numbers after the initial tissue, so this is the whole state.
        """
        if self._n_series[0] or self._n_bl[0] or self._n_events[0]:
            raise RuntimeError("drain() the output buffers before taking the state")
        t = self.tissue
        out = {f"tissue.{k}": np.array(getattr(t, k), copy=True) for k in TISSUE_ARRAYS}
        out.update({k: np.array(getattr(self, k), copy=True) for k in ENGINE_ARRAYS})
        out["step"] = np.array(self.step, dtype=np.int64)
        out["record_stride"] = np.array(self.record_stride, dtype=np.int64)
        out["geometry_params"] = np.array(t.geometry.params, dtype=np.float64)
        out["renumber_every"] = np.array(self.renumber_every, dtype=np.int64)
        if self.implicit_tol is not None:
            out["implicit_tol"] = np.array(self.implicit_tol, dtype=np.float64)
            if self._be is not None:
                self._be._pattern_for(t)  # factors of an older topology are not kept
                out.update(self._be.birth_state())
        if self.numbering is not None:
            for k in NUMBERING_ARRAYS:
                out[f"numbering.{k}"] = getattr(self.numbering, k).copy()
        return out

    @classmethod
    def from_state(cls, state: dict[str, np.ndarray], geometry, *, meta: dict | None = None) -> "Simulation":
        """Rebuild the ``Simulation`` whose ``get_state()`` gave ``state``, on ``geometry``.

        Continuing it is bit-identical to continuing the original: ``advance`` depends on the
        state arrays alone (the work buffers are scratch). Raises ``ValueError`` if the arrays do
        not fit together or the geometry differs.
        """
        fp = np.asarray(state["fparams"], dtype=np.float64)
        if fp.shape == (dyn.P_ROT,):  # written before polarity_transport existed: co-rotation
            fp = np.concatenate([fp, [dyn.ROTATION_FACTOR["corotate"]]])
        if fp.shape == (dyn.P_DTCAP,):  # written before adaptive steps existed: fixed steps
            fp = np.concatenate([fp, [0.0]])
        if fp.shape != (dyn.N_FPARAMS,):
            raise ValueError(f"fparams has shape {fp.shape}, expected ({dyn.N_FPARAMS},)")
        if not np.array_equal(np.asarray(state["geometry_params"], dtype=np.float64), geometry.params):
            raise ValueError("the state was taken on a different geometry")
        arrays = {}
        for k in TISSUE_ARRAYS:
            a = np.asarray(state[f"tissue.{k}"])
            want = np.float64 if k in ("vertices", "polarity", "traction") else np.int32
            if a.dtype != want:
                raise ValueError(f"tissue.{k} has dtype {a.dtype}, expected {np.dtype(want)}")
            arrays[k] = np.ascontiguousarray(a)
        tissue = Tissue(geometry=geometry, K=float(fp[dyn.P_K]), A0=float(fp[dyn.P_A0]),
                        Lambda=float(fp[dyn.P_LAMBDA]), meta=dict(meta or {}), **arrays)
        V, N, E = tissue.n_vertices, tissue.n_cells, tissue.n_bonds
        shapes = {"vertices": (V, 3), "vertex_cells": (V, 3), "vertex_bonds": (V, 3), "bonds": (E, 2),
                  "polarity": (N, 3), "traction": (N,), "cell_sides": (N,)}
        for k, shape in shapes.items():
            if arrays[k].shape != shape:
                raise ValueError(f"tissue.{k} has shape {arrays[k].shape}, expected {shape}")
        sim = cls(tissue, kappa=float(fp[dyn.P_KAPPA]), v=float(fp[dyn.P_V]), dt=float(fp[dyn.P_DT]),
                  l_T1=float(fp[dyn.P_LT1]), record_stride=int(state["record_stride"]),
                  polarity_transport="corotate" if fp[dyn.P_ROT] == 1.0 else "project",
                  dt_cap=float(fp[dyn.P_DTCAP]) if fp[dyn.P_DTCAP] > fp[dyn.P_DT] else None,
                  # states written before renumbering existed were never renumbered
                  renumber_every=int(state.get("renumber_every", 0)),
                  implicit_tol=float(state["implicit_tol"]) if "implicit_tol" in state else None)
        if "numbering.cells" in state:
            num = Numbering(*(np.asarray(state[f"numbering.{k}"], dtype=np.int64).copy() for k in NUMBERING_ARRAYS))
            num.check(tissue)
            sim.numbering = num
        sim.fparams[:] = fp
        if sim.implicit_tol is not None:
            sim.implicit.restore_birth(sim._own, state)
        sim.step = int(state["step"])
        sim._start = (sim.step, *sim._start[1:])
        if np.shape(state["counters"]) == (dyn.C_MOVES,):  # before the moves were counted
            state = {**state, "counters": np.concatenate([np.asarray(state["counters"]),
                                                          [np.int64(state["step"])]]).astype(np.int64)}
        for k, shape, dtype in (("counters", (dyn.N_COUNTERS,), np.int64), ("tracker", (3,), np.float64),
                                ("bl_prev", (E,), np.float64)):
            a = np.asarray(state[k])
            if a.shape != shape or a.dtype != dtype:
                raise ValueError(f"{k} has shape {a.shape} and dtype {a.dtype}, expected {shape} {np.dtype(dtype)}")
            setattr(sim, k, np.array(a, copy=True))
        return sim

    def drain(self) -> Chunk:
        """Copy out and clear what the buffers hold."""
        ns, nb, ne = int(self._n_series[0]), int(self._n_bl[0]), int(self._n_events[0])
        out = Chunk(self._series[:ns].copy(), self._events[:ne].copy(), self._bl[:nb].copy(),
                    self._bl_step[:nb].copy())
        self._n_series[0] = 0
        self._n_bl[0] = 0
        self._n_events[0] = 0
        return out

    def _to_own_ids(self, num: Numbering, ne0: int, nb0: int) -> None:
        """Put the events and bond lengths that a loop in ``num`` buffered after rows ``ne0``,
        ``nb0`` into the tissue's own ids."""
        ne, nb = int(self._n_events[0]), int(self._n_bl[0])
        ev = self._events[ne0:ne]
        ev[:, 1] = num.bonds[ev[:, 1]]
        ev[:, 2:6] = num.cells[ev[:, 2:6]]
        bl = self._bl[nb0:nb].copy()
        self._bl[nb0:nb, num.bonds] = bl


def concat_chunks(chunks: list[Chunk]) -> Chunk:
    """The chunks of consecutive calls as one ``Chunk``."""
    if len(chunks) == 1:
        return chunks[0]
    return Chunk(np.concatenate([c.series for c in chunks]), np.concatenate([c.events for c in chunks]),
                 np.concatenate([c.bond_lengths for c in chunks]),
                 np.concatenate([c.bond_length_steps for c in chunks]))

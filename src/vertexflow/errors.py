"""Typed errors raised by the engine, each naming the offending parameter, cell or bond."""


class VertexflowError(Exception):
    """Base class of the package's errors."""


class TopologyError(VertexflowError):
    """The cell network broke an invariant (Euler counts, trivalence, orientation, sides)."""


class UnstableError(VertexflowError):
    """The integration went unstable (NaN or inf, an inverted cell, a vertex off the manifold).

    ``cause`` says what the stop means: ``"torn"`` (a cell drawn out into a tether folded
    over: the tissue tore, a property of the model at that traction), ``"crushed"`` (a cell
    turned over), ``"nonfinite"`` (the integration blew up: the time step), or ``None``.
    A run that stops so is deterministic: resumed from its checkpoint, it stops again.

    What the raising site knew, as data (None where it does not apply or is not known):
    ``cell`` the offending cell, ``vertex`` the offending vertex, ``bond`` the offending bond, ``step`` the step at which it
    was found, ``time`` the time then (zeta/(K A0): the ``Simulation``'s clock, step times dt,
    as the message gives it). Cell and vertex ids are the tissue's own. The attributes survive pickling, so they reach
    the parent of a worker process.
    """

    def __init__(self, message: str, cause: str | None = None, *, cell: int | None = None,
                 vertex: int | None = None, bond: int | None = None, step: int | None = None,
                 time: float | None = None):
        super().__init__(message)
        self.cause = cause
        self.cell = None if cell is None else int(cell)
        self.vertex = None if vertex is None else int(vertex)
        self.bond = None if bond is None else int(bond)
        self.step = None if step is None else int(step)
        self.time = None if time is None else float(time)


class ConfigError(VertexflowError, ValueError):
    """A parameter is outside its allowed range or a configuration key is unknown."""


class RunStoreError(VertexflowError):
    """A run directory is missing, incomplete or corrupt (its store, checkpoint or metadata)."""


class RunLockedError(VertexflowError):
    """Another live process is writing the run directory."""


class RunInterrupted(VertexflowError):
    """A run was stopped by SIGINT or SIGTERM after writing a checkpoint; ``signal`` is its number."""

    def __init__(self, message: str, signal: int):
        super().__init__(message)
        self.signal = signal

    def __reduce__(self):  # pickled across Dask worker processes: the signal is a required argument
        return type(self), (str(self), self.signal)

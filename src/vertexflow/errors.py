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
    """

    def __init__(self, message: str, cause: str | None = None):
        super().__init__(message)
        self.cause = cause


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

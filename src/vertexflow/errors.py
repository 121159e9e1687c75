"""Typed errors raised by the engine, each naming the offending parameter, cell or bond."""


def at_step(step: int | None = None, time: float | None = None) -> str:
    """Where in a run something happened, in words: ``at step S (t = T)``, as much of it as is
    known ('' when neither is)."""
    t = None if time is None else f"t = {time:.6g}"
    if step is None:
        return "" if t is None else f"at {t}"
    return f"at step {step}" + ("" if t is None else f" ({t})")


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
    ``cell`` the offending cell, ``vertex`` the offending vertex, ``bond`` the offending bond,
    ``step`` the step at which it was found, ``time`` the time then (zeta/(K A0): the
    ``Simulation``'s clock, step times dt), ``dt`` the time step. Cell and vertex ids are the
    tissue's own. The attributes survive pickling, so they reach the parent of a worker process.

    The message is built here from those fields, so that every stop reads alike: a raising
    site gives ``what`` happened (``"cell 12 inverted (signed area -0.01)"``) and the fields,
    and the message is ``what``, the place (``at_step``: ``at step S (t = T)``) and, after a
    colon, ``why``: the explanation given, else the cause's own (``EXPLANATIONS``, naming
    ``dt``). A site that composes its message itself passes it whole as ``message``, which is
    then kept as it is. ``what`` and ``why`` stay as attributes (``what`` is then the message).
    """

    #: The explanation of each cause, completed with ``dt`` (the time step is what they blame).
    EXPLANATIONS = {
        "nonfinite": "the time step {dt} is probably too large",
        "crushed": "the time step {dt} is probably too large, or the cell was crushed by strong traction "
                   "(lower v or kappa)",
    }

    def __init__(self, message: str | None = None, cause: str | None = None, *, what: str | None = None,
                 why: str | None = None, cell: int | None = None, vertex: int | None = None,
                 bond: int | None = None, step: int | None = None, time: float | None = None,
                 dt: float | None = None):
        if (message is None) == (what is None):
            raise TypeError("UnstableError takes either a whole message or what happened (what=), not both")
        self.cause = cause
        self.cell = None if cell is None else int(cell)
        self.vertex = None if vertex is None else int(vertex)
        self.bond = None if bond is None else int(bond)
        self.step = None if step is None else int(step)
        self.time = None if time is None else float(time)
        self.dt = None if dt is None else float(dt)
        if message is None:
            self.what, self.why = what, why if why is not None else self._explanation()
            message = " ".join(part for part in (what, at_step(self.step, self.time)) if part)
            if self.why:
                message = f"{message}: {self.why}"
        else:
            self.what, self.why = message, why
        super().__init__(message)

    def _explanation(self) -> str | None:
        text = self.EXPLANATIONS.get(self.cause)
        if text is None:
            return None
        return text.format(dt="dt" if self.dt is None else f"dt = {self.dt:g}")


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

"""Shared helpers for the analysis objects: results containers, bootstrap, binning, plotting.

Nothing here knows about the physics; it is the plumbing every measurement shares.
"""

from __future__ import annotations

import math
from types import SimpleNamespace
from typing import Any, Iterable, Sequence

import numpy as np

__all__ = [
    "Results",
    "AnalysisBase",
    "as_rng",
    "log_bins",
    "get_axis",
    "weighted_linear_fit",
    "to_markdown_table",
    "jsonable",
    "round_to_error",
    "round_value",
    "round_error",
    "unmeasured_reason",
    "sigma_apart",
    "quote",
    "UNITS",
    "axis_label",
]


class Results(SimpleNamespace):
    """Attribute bag holding the numbers of one analysis.

    Every estimate ``x`` comes with its uncertainty ``x_err`` (one standard deviation,
    same units as ``x``). ``to_dict()`` gives a JSON-friendly copy (numpy scalars and
    arrays become Python floats and lists; DataFrames become lists of records).
    """

    def to_dict(self) -> dict[str, Any]:
        return {k: jsonable(v) for k, v in vars(self).items()}

    #: Longest ``repr``; the remaining fields are counted, not shown.
    REPR_WIDTH = 200

    def __repr__(self) -> str:
        """One short line: scalars (with their errors as ``x=1.27±0.03``), other fields by size."""
        d = vars(self)
        parts = []
        for k, v in d.items():
            if k.endswith("_err") and k[:-4] in d:
                continue
            if isinstance(v, (bool, np.bool_)) or v is None:
                parts.append(f"{k}={v}")
            elif isinstance(v, (int, np.integer)):
                parts.append(f"{k}={int(v)}")
            elif isinstance(v, (float, np.floating)):
                err = d.get(k + "_err")
                text = f"{k}={float(v):.4g}"
                if isinstance(err, (int, float, np.integer, np.floating)):
                    text += f"±{float(err):.2g}"
                parts.append(text)
            elif isinstance(v, str):
                parts.append(f"{k}={v!r}" if len(v) <= 24 else f"{k}=<str {len(v)}>")
            elif hasattr(v, "shape") and hasattr(v, "columns"):
                parts.append(f"{k}=<table {v.shape[0]} rows>")
            elif isinstance(v, np.ndarray):
                parts.append(f"{k}=<array {'x'.join(map(str, v.shape))}>")
            elif isinstance(v, (dict, list, tuple)):
                parts.append(f"{k}=<{type(v).__name__} of {len(v)}>")
            else:
                parts.append(f"{k}=<{type(v).__name__}>")
        head = f"<{type(self).__name__}"
        shown = []
        for i, part in enumerate(parts):
            rest = len(parts) - i - 1
            tail = f", ... {rest} more>" if rest else ">"
            if len(head) + sum(len(p) + 2 for p in shown) + len(part) + 2 + len(tail) > self.REPR_WIDTH:
                return head + " " + ", ".join(shown + [f"... {len(parts) - len(shown)} more"]) + ">"
            shown.append(part)
        return head + (" " + ", ".join(shown) if shown else "") + ">"


def jsonable(v: Any) -> Any:
    """Convert numpy / pandas objects (recursively) to plain Python for JSON."""
    if isinstance(v, dict):
        return {str(k): jsonable(x) for k, x in v.items()}
    if isinstance(v, (list, tuple)):
        return [jsonable(x) for x in v]
    if isinstance(v, np.ndarray):
        return [jsonable(x) for x in v.tolist()]
    if isinstance(v, (np.floating, float)):
        f = float(v)
        return None if not math.isfinite(f) else f
    if isinstance(v, (np.integer,)):
        return int(v)
    if isinstance(v, (np.bool_,)):
        return bool(v)
    if hasattr(v, "to_dict") and hasattr(v, "columns"):  # DataFrame
        return [jsonable(r) for r in v.to_dict(orient="records")]
    if isinstance(v, Results):
        return v.to_dict()
    return v


class AnalysisBase:
    """Common shape of every analysis: configure in ``__init__``, ``run()`` returns self,
    numbers land in ``.results``, ``plot(ax=None)`` draws on a matplotlib axis."""

    results: Results

    def __init__(self) -> None:
        self.results = Results()
        self._done = False

    def run(self):  # pragma: no cover - overridden
        raise NotImplementedError

    def _require_run(self) -> None:
        if not self._done:
            self.run()

    def plot(self, ax=None):  # pragma: no cover - overridden
        raise NotImplementedError


def as_rng(seed: int | np.random.Generator | None) -> np.random.Generator:
    """A numpy Generator from a seed, or the Generator itself."""
    if isinstance(seed, np.random.Generator):
        return seed
    return np.random.default_rng(seed)


def log_bins(x: np.ndarray, per_decade: float = 5.0, xmin: float | None = None,
             xmax: float | None = None) -> np.ndarray:
    """Logarithmically spaced bin edges covering ``[xmin, xmax]`` (defaults: range of ``x > 0``).

    Returns an array of edges, shape (n_bins + 1,), with ``per_decade`` bins per factor 10.
    """
    x = np.asarray(x, dtype=float)
    x = x[np.isfinite(x) & (x > 0)]
    lo = float(np.min(x)) if xmin is None else float(xmin)
    hi = float(np.max(x)) if xmax is None else float(xmax)
    if hi <= lo:
        hi = lo * 1.0000001 + 1e-300
    n = max(1, int(math.ceil(per_decade * math.log10(hi / lo))))
    edges = np.geomspace(lo, hi, n + 1)
    edges[-1] = np.nextafter(hi, np.inf)  # include the maximum in the last bin
    return edges


def get_axis(ax=None):
    """Return ``ax``, or a new axis on a new figure when ``ax`` is None."""
    if ax is None:
        import matplotlib.pyplot as plt

        _, ax = plt.subplots(figsize=(4.5, 3.5), constrained_layout=True)
    return ax


#: The model's units of the figures' axes (MODEL.md, "Units and parameters": ``A0 = K = zeta
#: = 1`` in code, so every number is a multiple of these).
UNITS = {"length": r"$\sqrt{A_0}$", "force": r"$K A_0^{3/2}$", "time": r"$\zeta/(K A_0)$",
         "speed": r"$K A_0^{3/2}/\zeta$", "dimensionless": "dimensionless"}


def axis_label(name: str, unit: str) -> str:
    """``"v t ($\\sqrt{A_0}$)"``: an axis label, ``name`` in the model's ``unit`` (a key of
    :data:`UNITS`, or a unit written out, such as ``"cells"``)."""
    return f"{name} ({UNITS.get(unit, unit)})"


def weighted_linear_fit(x: np.ndarray, y: np.ndarray, sigma: np.ndarray | None = None
                        ) -> tuple[np.ndarray, np.ndarray]:
    """Least-squares straight line ``y = a + b x``.

    Parameters: ``x``, ``y`` shape (n,); ``sigma`` shape (n,) standard errors of ``y`` or None
    (unweighted). Returns ``(params, cov)`` with ``params = [a, b]`` and their 2x2 covariance
    (from ``sigma`` taken as absolute errors, or from the residual scatter when unweighted).
    """
    x = np.asarray(x, float)
    y = np.asarray(y, float)
    w = np.ones_like(x) if sigma is None else 1.0 / np.asarray(sigma, float) ** 2
    A = np.stack([np.ones_like(x), x], axis=1)
    AtW = A.T * w
    M = AtW @ A
    params = np.linalg.solve(M, AtW @ y)
    cov = np.linalg.inv(M)
    if sigma is None:
        dof = max(len(x) - 2, 1)
        res = y - A @ params
        cov = cov * float(res @ res) / dof
    return params, cov


def _fmt_cell(v: Any, digits: int) -> str:
    if v is None:
        return ""
    if isinstance(v, (float, np.floating)):
        f = float(v)
        if not math.isfinite(f):
            return "" if math.isnan(f) else str(f)
        return f"{f:.{digits}g}"
    if isinstance(v, (bool, np.bool_)):
        return "yes" if v else "no"
    return str(v).replace("|", "\\|")


def to_markdown_table(rows: Sequence[Sequence[Any]] | Iterable[Sequence[Any]],
                      header: Sequence[str], digits: int = 4,
                      align: Sequence[str] | None = None) -> str:
    """A GitHub-flavoured Markdown table from rows of cells (own formatter, no ``tabulate``).

    Floats are printed with ``digits`` significant digits, NaN and None as empty cells.
    ``align`` is a sequence of ``"l"``/``"r"``/``"c"`` per column (default: right for numbers).
    """
    rows = [[_fmt_cell(c, digits) for c in r] for r in rows]
    header = [str(h) for h in header]
    ncol = len(header)
    widths = [max([len(header[j])] + [len(r[j]) for r in rows] + [3]) for j in range(ncol)]
    if align is None:
        align = ["l"] + ["r"] * (ncol - 1)

    def rule(j: int) -> str:
        w = widths[j]
        a = align[j]
        if a == "r":
            return "-" * (w - 1) + ":"
        if a == "c":
            return ":" + "-" * (w - 2) + ":"
        return "-" * w

    def line(cells: Sequence[str]) -> str:
        out = []
        for j, c in enumerate(cells):
            out.append(c.rjust(widths[j]) if align[j] == "r" else c.ljust(widths[j]))
        return "| " + " | ".join(out) + " |"

    lines = [line(header), "| " + " | ".join(rule(j) for j in range(ncol)) + " |"]
    lines += [line(r) for r in rows]
    return "\n".join(lines) + "\n"


def _error_place(err: float) -> int:
    """The decimal place (a power of ten) of the last digit shown of an error: two significant
    digits when its first digit is 1 or 2, else one."""
    exp = math.floor(math.log10(err))
    lead = int(err / 10.0 ** exp)
    return exp - (2 if lead < 3 else 1) + 1


def _usable(err) -> bool:
    return err is not None and bool(np.isfinite(err)) and err > 0


def round_value(value: float, err: float | None, *, sign: bool = False) -> str:
    """``value`` alone, to the decimal place of ``err`` as :func:`round_to_error` puts it
    (``sign``: always with its sign, for differences); four significant digits without a usable
    error, ``"—"`` without a value."""
    if value is None or not np.isfinite(value):
        return "—"
    plus = "+" if sign else ""
    if not _usable(err):
        return f"{value:{plus}.4g}"
    place = _error_place(err)
    decimals = max(0, -place)
    if decimals:
        return f"{round(value, decimals):{plus}.{decimals}f}"
    return f"{round(value / 10.0 ** place) * 10.0 ** place:{plus}.0f}"


def round_error(err: float) -> str:
    """An error alone, to one or two significant digits as :func:`round_to_error` shows it."""
    if not _usable(err):
        return "—"
    return round_value(err, err)


def round_to_error(value: float, err: float) -> str:
    """``value ± err`` rounded to the error: two significant digits of the error when its
    first digit is 1 or 2, else one, and the value to the same decimal place
    (``0.1234, 0.0123 -> "0.123 ± 0.012"``, ``1.4367, 0.031 -> "1.44 ± 0.03"``,
    ``0.5, 0.96 -> "0.5 ± 1.0"``). Without a usable error, four significant digits of the value
    and no error; without a value, ``"not measured"``."""
    if value is None or not np.isfinite(value):
        return "not measured"
    if not _usable(err):
        return f"{value:.4g}"
    place = _error_place(err)
    e = round(err / 10.0 ** place) * 10.0 ** place  # 0.96 -> 1.0: the place stays, two digits of 1.0
    decimals = max(0, -place)
    v = round(value, decimals) if decimals else round(value / 10.0 ** place) * 10.0 ** place
    if decimals:
        return f"{v:.{decimals}f} ± {e:.{decimals}f}"
    return f"{v:.0f} ± {e:.0f}"


def unmeasured_reason(value: float, err: float) -> str | None:
    """Why ``value ± err`` is not a measurement, or None if it is: no finite value, an error
    that is not finite or not positive (nothing to estimate it from), or an error larger than
    the value's magnitude (the data do not fix even its sign)."""
    if value is None or not np.isfinite(value):
        return "no finite value"
    if err is None or not np.isfinite(err):
        return "its error could not be estimated"
    if err <= 0:
        return "its error is zero: nothing to estimate it from"
    if err > abs(value):
        return "its error exceeds its value"
    return None


#: How figures and text name the quantities of the exponents table.
SYMBOLS = {"z_over_df": "z/d_f", "tau_cutoff_fit": "tau (cutoff fit)", "tau_collapse": "tau (collapse)",
           "d_f_collapse": "d_f (collapse)", "F_c_inf": "F_c(inf)"}


def quote(name: str, value: float | None, err: float | None) -> str:
    """``"z/d_f = 0.63 ± 0.02"``: a quantity as a figure's legend and the text quote it, rounded
    to its error; ``"z/d_f not measured"`` when it is not a measurement (``unmeasured_reason``).
    Figures mark the artist that quotes ``name`` with ``gid="quote:<name>"`` so that the
    ``Report`` can make the figure quote the number of its table."""
    sym = SYMBOLS.get(name, name)
    if value is None or unmeasured_reason(value, err) is not None:
        return f"{sym} not measured"
    return f"{sym} = {round_to_error(value, err)}"


def sigma_apart(a: tuple[float, float], b: tuple[float, float]) -> float:
    """``|a - b|`` in combined standard errors of two ``(value, err)`` pairs (NaN if neither has one)."""
    e = math.hypot(a[1], b[1])
    return abs(a[0] - b[0]) / e if e > 0 and np.isfinite(e) else math.nan

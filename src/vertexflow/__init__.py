"""vertexflow: vertex-model simulations of epithelial tissues driven by random cell traction.

The public names below are imported on first use (``_LAZY``), so that ``import vertexflow`` (and
the command line, which imports it at start-up) loads neither Numba nor SciPy, xarray or
matplotlib until a command needs them.
"""

from ._lazy import lazy_names
from typing import TYPE_CHECKING
from importlib.metadata import PackageNotFoundError, version as _version

try:
    __version__ = _version("vertexflow")
except PackageNotFoundError:  # running from a source tree
    __version__ = "0.0.0+src"

from .errors import ConfigError, TopologyError, UnstableError, VertexflowError  # noqa: F401 (public)

#: Public name -> the module (relative to the package) that defines it.
_LAZY = {
    "PeriodicBox": "engine.spaces", "Sphere": "engine.spaces",
    "Tissue": "engine.mesh", "make_tissue": "engine.mesh", "periodic_tissue": "engine.mesh",
    "sphere_tissue": "engine.mesh", "validate": "engine.mesh",
    "energy": "engine.energy", "energy_gradient": "engine.energy",
    "Run": "runs.io", "open_run": "runs.io",
    "RunConfig": "runs.config", "make_config": "runs.config",
    "run_simulation": "runs.runner",
    "CollapseTension": "drivers.collapse",
    "TissueFileError": "formats.tissue_io", "read_tissue": "formats.tissue_io",
    "tissue_from_arrays": "formats.tissue_io", "write_tissue": "formats.tissue_io",
}

__all__ = sorted(["ConfigError", "TopologyError", "UnstableError", "VertexflowError", "__version__", *_LAZY])


if TYPE_CHECKING:  # for type checkers and the API docs; at run time ``__getattr__`` imports them
    from .drivers.collapse import CollapseTension
    from .engine.energy import energy, energy_gradient
    from .engine.mesh import Tissue, make_tissue, periodic_tissue, sphere_tissue, validate
    from .engine.spaces import PeriodicBox, Sphere
    from .formats.tissue_io import TissueFileError, read_tissue, tissue_from_arrays, write_tissue
    from .runs.config import RunConfig, make_config
    from .runs.io import Run, open_run
    from .runs.runner import run_simulation


__getattr__, __dir__ = lazy_names(__name__, _LAZY, globals())


# The old module paths of the flat layout (vertexflow.geometry, vertexflow.runner, ...) still
# import, with a DeprecationWarning: docs/architecture.md lists them.
from . import _moved  # noqa: E402

_moved.install()

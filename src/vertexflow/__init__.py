"""vertexflow: vertex-model simulations of epithelial tissues driven by random cell traction."""

from importlib.metadata import PackageNotFoundError, version as _version

try:
    __version__ = _version("vertexflow")
except PackageNotFoundError:  # running from a source tree
    __version__ = "0.0.0+src"

from .errors import ConfigError, TopologyError, UnstableError, VertexflowError
from .engine.spaces import PeriodicBox, Sphere
from .engine.mesh import Tissue, make_tissue, periodic_tissue, sphere_tissue, validate

__all__ = [
    "ConfigError", "PeriodicBox", "Sphere", "Tissue", "TopologyError", "UnstableError",
    "VertexflowError", "__version__", "make_tissue", "periodic_tissue", "sphere_tissue", "validate",
]

from .engine.energy import energy, energy_gradient
from .runs.io import Run, open_run
from .runs.config import RunConfig, make_config
from .runs.runner import run_simulation

from .drivers.collapse import CollapseTension
from .formats.tissue_io import TissueFileError, read_tissue, tissue_from_arrays, write_tissue

__all__ += ["TissueFileError", "read_tissue", "tissue_from_arrays", "write_tissue"]
__all__ += ["CollapseTension", "Run", "RunConfig", "energy", "energy_gradient", "make_config", "open_run", "run_simulation"]

# The old module paths of the flat layout (vertexflow.geometry, vertexflow.runner, ...) still
# import, with a DeprecationWarning: docs/architecture.md lists them.
from . import _moved

_moved.install()

"""vertexflow: vertex-model simulations of epithelial tissues driven by random cell traction."""

from importlib.metadata import PackageNotFoundError, version as _version

try:
    __version__ = _version("vertexflow")
except PackageNotFoundError:  # running from a source tree
    __version__ = "0.0.0+src"

from .errors import ConfigError, TopologyError, UnstableError, VertexflowError
from .geometry import PeriodicBox, Sphere
from .mesh import Tissue, sphere_tissue, validate

__all__ = [
    "ConfigError", "PeriodicBox", "Sphere", "Tissue", "TopologyError", "UnstableError",
    "VertexflowError", "__version__", "sphere_tissue", "validate",
]

"""The old module paths of the flat layout (``vertexflow.geometry``, ``vertexflow.runner``, ...)
keep working: importing one warns (``DeprecationWarning``) and gives the module at its new path,
the very same object. Installed on ``sys.meta_path`` by the package's ``__init__``.
"""

from __future__ import annotations

import importlib
import importlib.abc
import importlib.util
import sys
import types
import warnings

#: Old module (under ``vertexflow``) -> its new path. ``vertexflow.study`` is now the package of
#: the study's modules; its old contents are ``vertexflow.study.reproduce`` (and are re-exported
#: by the package), so it has no entry here.
MOVED = {
    **{m: f"engine.{m}" for m in ("_jit", "geometry", "mesh", "energy", "active", "topology", "dynamics",
                                  "kernels", "_lanes", "simulation")},
    **{m: f"drivers.{m}" for m in ("quasistatic", "minimise", "collapse")},
    **{m: f"runs.{m}" for m in ("config", "runner", "checkpoint", "io", "steady", "_interrupts")},
    "tissue_io": "formats.tissue_io",
    **{m: f"study.{m}" for m in ("sweep", "benchmark", "digest")},
}


class _MovedFinder(importlib.abc.MetaPathFinder, importlib.abc.Loader):
    """Finds ``vertexflow.<old>`` for every old name in ``MOVED`` and loads it as the module at
    its new path."""

    def find_spec(self, fullname, path=None, target=None):
        package, _, name = fullname.rpartition(".")
        if package != "vertexflow" or name not in MOVED:
            return None
        return importlib.util.spec_from_loader(fullname, self)

    def create_module(self, spec):
        return None  # a placeholder module; exec_module puts the real one in its place

    def exec_module(self, module):
        old = module.__name__
        new = f"vertexflow.{MOVED[old.rpartition('.')[2]]}"
        warnings.warn(f"{old} moved to {new}; import it from there (the old path will be removed)",
                      DeprecationWarning, stacklevel=2)
        # importlib reads the module back from sys.modules after exec_module, so the import
        # statement gets the real module, whose own __spec__ stays as it is.
        sys.modules[old] = importlib.import_module(new)


class _Package(types.ModuleType):
    """The package's module type. An old module path read as an attribute of the package
    (``vertexflow.mesh.MAX_SIDES``, as the flat layout allowed) imports it through the finder,
    with its warning. And importlib binds a module it loads to the name of its old path on the
    package, which must not hide a public name of the package (``vertexflow.energy`` is the
    function, as it was before the move, not the module ``vertexflow.engine.energy``)."""

    def __getattr__(self, name):
        if name in MOVED:
            return importlib.import_module(f"{self.__name__}.{name}")
        raise AttributeError(f"module {self.__name__!r} has no attribute {name!r}")

    def __setattr__(self, name, value):
        public = self.__dict__.get("_LAZY", {})
        if name in MOVED and isinstance(value, types.ModuleType) and (
                name in public or (name in self.__dict__ and not isinstance(self.__dict__[name], types.ModuleType))):
            return
        super().__setattr__(name, value)


def install() -> None:
    """Put the finder on ``sys.meta_path`` (once)."""
    if not any(isinstance(f, _MovedFinder) for f in sys.meta_path):
        sys.meta_path.append(_MovedFinder())
        sys.modules["vertexflow"].__class__ = _Package

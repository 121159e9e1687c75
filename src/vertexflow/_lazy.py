"""Public names imported on first use (PEP 562), for a package whose ``__init__`` must stay light:
the command line imports the package, ``vertexflow.analysis`` and ``vertexflow.viz`` at start-up."""

from __future__ import annotations

from importlib import import_module


def lazy_names(package: str, names: dict[str, str], namespace: dict):
    """The ``(__getattr__, __dir__)`` of ``package`` for ``names`` (public name -> its module,
    relative to the package): an attribute is imported from its module when first read and kept in
    ``namespace`` (the package's globals)."""

    def __getattr__(name: str):
        if name in names:
            value = getattr(import_module(f".{names[name]}", package), name)
            namespace[name] = value
            return value
        raise AttributeError(f"module {package!r} has no attribute {name!r}")

    def __dir__():
        return sorted(set(namespace) | set(names))

    return __getattr__, __dir__

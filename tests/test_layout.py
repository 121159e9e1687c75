"""The package's rooms and their order (docs/architecture.md): every import points down the
layers, except the few listed below; and the old module paths of the flat layout still work."""

import ast
import importlib
import subprocess
import sys
from pathlib import Path

import pytest

import vertexflow as vf

SRC = Path(vf.__file__).resolve().parent

#: The layers, bottom up: a module may import from its own layer and the layers below it.
LAYERS = (("errors", "schema", "_lazy"), ("engine",), ("formats",), ("drivers",), ("runs", "_warmup"), ("analysis",),
          ("viz",), ("study",), ("cli", "__main__"))
LAYER = {room: i for i, rooms in enumerate(LAYERS) for room in rooms}
#: Modules outside the order: the package's front door (it gathers the public API of every room)
#: and the finder of the old module paths (it names modules only as strings).
UNLAYERED = {"vertexflow", "vertexflow._moved"}

#: The upward imports that remain, as (importing room, imported module). Each is a known debt;
#: any new upward import fails ``test_imports_point_down``.
ALLOWED_UP = {
    # drivers -> runs: the quasistatic driver takes the stability limits of the time step
    # (DT_SPRING, DT_STABLE) from the run's configuration. To be removed by moving the limits
    # of the time step into the engine, beside the integrator they bound.
    ("vertexflow.drivers.quasistatic", "vertexflow.runs.config"),
    # drivers -> runs, analysis: the collapse-tension survey over a study's runs finds each run's
    # steady window and labels its figure. To be removed by moving ``survey`` and its figure up
    # into the study, leaving the measurement of one bond in the drivers.
    ("vertexflow.drivers.collapse", "vertexflow.runs.steady"),
    ("vertexflow.drivers.collapse", "vertexflow.analysis._base"),
    # formats -> viz: the tissue's VTK file is written with the mesh builder of viz.vtk. To be
    # removed by moving the VTK mesh of a tissue into formats (one VTK module, one write_tissue).
    ("vertexflow.formats.tissue_io", "vertexflow.viz.vtk"),
    # runs -> viz: the conveniences Run.plot_loading and Run.plot_state. To be removed by
    # leaving them to viz (``vertexflow.viz.plot_loading(run)``) or attaching them from there.
    ("vertexflow.runs.io", "vertexflow.viz"),
    # analysis -> study: ``vertexflow analyze --digest`` writes a run's digest. To be removed
    # by moving that option's work into the study's command line.
    ("vertexflow.analysis.cli", "vertexflow.study.digest"),
}


def _module_name(path: Path) -> str:
    parts = path.relative_to(SRC).with_suffix("").parts
    return ".".join(("vertexflow",) + (parts[:-1] if parts[-1] == "__init__" else parts))


def _room(module: str) -> str:
    parts = module.split(".")
    return parts[1] if len(parts) > 1 else ""


def _imports(path: Path):
    """The package modules a module imports, at module level and inside functions: yields
    (line, imported module)."""
    name = _module_name(path)
    package = name.split(".") if path.name == "__init__.py" else name.split(".")[:-1]
    for node in ast.walk(ast.parse(path.read_text())):
        if isinstance(node, ast.ImportFrom):
            if node.level:
                base = package[: len(package) - node.level + 1]
                target = ".".join(base + (node.module.split(".") if node.module else []))
            else:
                target = node.module or ""
            if not target.startswith("vertexflow"):
                continue
            for alias in node.names:
                sub = f"{target}.{alias.name}"
                if importlib.util.find_spec(target) and _is_module(sub):
                    yield node.lineno, sub
                elif target == "vertexflow":
                    obj = getattr(vf, alias.name)
                    if alias.name != "__version__":
                        yield node.lineno, obj.__module__
                else:
                    yield node.lineno, target
        elif isinstance(node, ast.Import):
            for alias in node.names:
                if alias.name.startswith("vertexflow."):
                    yield node.lineno, alias.name


def _is_module(name: str) -> bool:
    try:
        return importlib.util.find_spec(name) is not None
    except ModuleNotFoundError:
        return False


def _upward_imports():
    out = {}
    for path in sorted(SRC.rglob("*.py")):
        name = _module_name(path)
        if name in UNLAYERED:
            continue
        here = LAYER[_room(name)]
        for line, target in _imports(path):
            there = LAYER.get(_room(target))
            if target in UNLAYERED or there is None:
                raise AssertionError(f"{name}:{line} imports {target}, which is in no layer")
            if there > here:
                out.setdefault((name, target), line)
    return out


def test_every_module_is_in_a_room():
    rooms = {_room(_module_name(p)) for p in SRC.rglob("*.py")} - {""}
    assert rooms <= set(LAYER) | {"_moved"}, rooms - set(LAYER)


def test_imports_point_down():
    up = _upward_imports()
    new = {f"{a} -> {b} (line {line})" for (a, b), line in up.items() if (a, b) not in ALLOWED_UP}
    assert not new, "imports up the layers (docs/architecture.md): " + "; ".join(sorted(new))


def test_the_allowed_exceptions_still_exist():
    """An exception that is gone is struck from the list, so the list says what is left."""
    gone = ALLOWED_UP - set(_upward_imports())
    assert not gone, gone


@pytest.mark.parametrize("old, new", [("geometry", "engine.geometry"), ("runner", "runs.runner"),
                                      ("sweep", "study.sweep"), ("tissue_io", "formats.tissue_io"),
                                      ("quasistatic", "drivers.quasistatic")])
def test_old_paths_warn_and_give_the_module(old, new):
    sys.modules.pop(f"vertexflow.{old}", None)
    with pytest.warns(DeprecationWarning, match=f"vertexflow.{old} moved to vertexflow.{new}"):
        moved = importlib.import_module(f"vertexflow.{old}")
    real = importlib.import_module(f"vertexflow.{new}")
    assert moved is real
    assert real.__spec__.name == f"vertexflow.{new}"


def test_old_from_imports_work():
    code = ("import warnings; warnings.simplefilter('error', DeprecationWarning)\n"
            "try:\n    from vertexflow.runner import run_simulation\nexcept DeprecationWarning as w:\n"
            "    print('warned:', w)\n"
            "warnings.simplefilter('ignore', DeprecationWarning)\n"
            "from vertexflow.runner import run_simulation\n"
            "from vertexflow.runs.runner import run_simulation as real\n"
            "import vertexflow.geometry, vertexflow.engine.geometry\n"
            "assert run_simulation is real and vertexflow.geometry is vertexflow.engine.geometry\n"
            "from vertexflow.study import docs_tables, PRESETS\n"
            "from vertexflow.study.reproduce import docs_tables as d2\n"
            "assert docs_tables is d2\n"
            "print('ok')")
    res = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=120)
    assert res.returncode == 0, res.stderr
    assert res.stdout.splitlines() == ["warned: vertexflow.runner moved to vertexflow.runs.runner; import it from "
                                       "there (the old path will be removed)", "ok"], res.stdout


def test_every_old_path_has_a_new_home():
    from vertexflow._moved import MOVED

    for old, new in MOVED.items():
        assert not (SRC / f"{old}.py").exists(), old
        assert (SRC / f"{new.replace('.', '/')}.py").exists(), new


def test_the_package_uses_no_old_path():
    code = "import vertexflow, vertexflow.cli, vertexflow.study, vertexflow.analysis, vertexflow.viz, vertexflow._warmup"
    res = subprocess.run([sys.executable, "-W", "error::DeprecationWarning", "-c", code], capture_output=True,
                         text=True, timeout=120)
    assert res.returncode == 0, res.stderr


def test_an_old_path_does_not_hide_a_public_name():
    """``vertexflow.energy`` is the function (as before the move), even after the old module path
    ``vertexflow.energy`` has been imported."""
    code = ("import warnings; warnings.simplefilter('ignore', DeprecationWarning)\n"
            "import vertexflow, vertexflow.energy\n"
            "from vertexflow.energy import energy_and_gradient\n"
            "import vertexflow.engine.energy as real\n"
            "assert vertexflow.energy is real.energy and callable(vertexflow.energy)\n"
            "assert energy_and_gradient is real.energy_and_gradient\n")
    res = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=120)
    assert res.returncode == 0, res.stderr


def test_an_old_path_as_an_attribute_of_the_package():
    code = ("import warnings; warnings.simplefilter('error', DeprecationWarning)\n"
            "import vertexflow as vf\n"
            "try:\n    vf.mesh\nexcept DeprecationWarning as w:\n    print('warned:', w)\n"
            "warnings.simplefilter('ignore', DeprecationWarning)\n"
            "import vertexflow.engine.mesh as real\n"
            "assert vf.mesh is real\n"
            "print('ok')")
    res = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=120)
    assert res.returncode == 0, res.stderr
    assert res.stdout.splitlines() == ["warned: vertexflow.mesh moved to vertexflow.engine.mesh; import it from "
                                       "there (the old path will be removed)", "ok"], res.stdout

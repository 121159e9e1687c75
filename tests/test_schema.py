"""``vertexflow.schema`` names the columns of what a run records; storage takes them from it
and imports no physics."""

import ast
import subprocess
import sys
from pathlib import Path

import vertexflow as vf
from vertexflow.engine import dynamics
from vertexflow.runs import io
from vertexflow.drivers import quasistatic
from vertexflow import schema

SRC = Path(vf.__file__).resolve().parent
#: Modules of the engine: compiled kernels, the integrator, the drivers.
PHYSICS = {"active", "collapse", "dynamics", "energy", "kernels", "minimise", "quasistatic", "simulation",
           "topology", "_jit", "_lanes", "_warmup"}
#: The package's subpackages (``from ..engine import dynamics`` imports ``dynamics``).
ROOMS = {"engine", "drivers", "runs", "formats", "study", "analysis", "viz"}


def _imported(path: Path) -> set[str]:
    """The package modules (their last names: ``vertexflow.runs.io`` is ``io``) a module imports
    anywhere in its body."""
    package = ["vertexflow", *path.resolve().parent.relative_to(SRC).parts]
    out = set()
    for node in ast.walk(ast.parse(path.read_text())):
        if isinstance(node, ast.ImportFrom):
            if node.level:
                base = package[: len(package) - node.level + 1]
                parts = base + (node.module.split(".") if node.module else [])
            elif node.module and node.module.split(".")[0] == "vertexflow":
                parts = node.module.split(".")
            else:
                continue
            if parts == ["vertexflow"] or parts[-1] in ROOMS:
                out.update(a.name for a in node.names)
            else:
                out.add(parts[-1])
        elif isinstance(node, ast.Import):
            out.update(a.name.split(".")[-1] for a in node.names if a.name.startswith("vertexflow."))
    return out


def test_storage_imports_no_physics():
    assert not _imported(SRC / "runs" / "io.py") & PHYSICS, _imported(SRC / "runs" / "io.py") & PHYSICS
    assert "schema" in _imported(SRC / "runs" / "io.py")
    assert _imported(SRC / "schema.py") == set()


def test_the_schema_stands_alone():
    """``schema.py`` runs with the standard library alone: no numpy, no numba, no package."""
    code = ("import runpy, sys; ns = runpy.run_path(sys.argv[1]); "
            "bad = [m for m in sys.modules if m.split('.')[0] in ('numpy', 'numba', 'vertexflow')]; "
            "print(bad, ns['SERIES_VARS'])")
    res = subprocess.run([sys.executable, "-I", "-c", code, str(SRC / "schema.py")], capture_output=True,
                         text=True, check=True)
    assert res.stdout.startswith("[] ('time', 'vt'"), res.stdout + res.stderr


def test_old_names_are_the_schema_names():
    assert dynamics.SERIES_VARS is schema.SERIES_VARS == ("time", "vt", "F", "W", "n_t1", "mean_speed")
    assert dynamics.N_SERIES == schema.N_SERIES == 6
    assert dynamics.EVENT_COLS is schema.EVENT_COLS == ("step", "bond", "cell_P", "cell_Q", "cell_A", "cell_B")
    assert quasistatic.LOAD_STEP_VARS is schema.LOAD_STEP_VARS == (
        "D", "F_before", "F_after", "n_t1", "relax_time", "residual", "converged")
    assert io.GROUPS is schema.GROUPS and io.SNAPSHOT_FIELDS is schema.SNAPSHOT_FIELDS
    # Every column has its units, and the tables read back keep their order.
    assert set(schema.SERIES_UNITS) == set(schema.SERIES_VARS)
    assert set(schema.LOAD_STEP_UNITS) == set(schema.LOAD_STEP_VARS) - {"converged"} | {"time"}
    assert schema.EVENT_TABLE_COLS == ("time", *schema.EVENT_COLS, "phase")
    assert schema.DIGEST_LOAD_STEP_VARS == ("D", "F_before", "F_after", "n_t1", "relax_time")


def test_store_groups_are_laid_out_by_the_schema():
    import numpy as np

    ds = io.series_dataset(np.arange(12.0).reshape(2, 6))
    assert set(ds.variables) == set(schema.SERIES_VARS)
    assert {k: ds[k].attrs["units"] for k in ds.variables} == schema.SERIES_UNITS
    ev = io.events_dataset(np.arange(12).reshape(2, 6), 0.1, 0.0, 1)
    assert set(ev.variables) == {"time", "phase", *schema.EVENT_COLS}
    assert list(ev["bond"].values) == [1, 7]
    ls = io.load_steps_dataset(np.arange(16.0).reshape(2, 8))
    assert set(ls.data_vars) == set(schema.LOAD_STEP_VARS)
    assert ls["n_t1"].dtype == np.int64 and ls["converged"].dtype == bool


def test_the_engine_and_the_run_import_no_analysis():
    # The steady-state rule lives below both (vertexflow.runs.steady): the runner, the simulation and
    # the drivers import nothing from vertexflow.analysis at module level or inside functions.
    import ast
    from pathlib import Path

    import vertexflow

    here = Path(vertexflow.__file__).parent
    for name in ("runs/runner", "runs/protocol", "runs/operations", "runs/drive", "runs/recorder", "runs/validate",
                 "runs/rundir", "engine/simulation", "engine/dynamics", "drivers/quasistatic", "drivers/minimise",
                 "runs/steady", "runs/io", "runs/checkpoint"):
        tree = ast.parse((here / f"{name}.py").read_text())
        for node in ast.walk(tree):
            if isinstance(node, ast.ImportFrom) and node.module:
                mod = "." * node.level + node.module
                assert "analysis" not in mod.split("."), f"{name}.py imports {mod}"

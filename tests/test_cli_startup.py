"""The command line starts without the heavy libraries: ``--version``, ``--help`` and every
``COMMAND --help`` import neither Numba nor SciPy, Dask, Zarr, xarray or matplotlib (checked in
``sys.modules`` of a fresh process, not by time)."""

import json
import subprocess
import sys

import pytest

HEAVY = ("numba", "scipy", "dask", "distributed", "zarr", "xarray", "matplotlib", "pandas")

PROBE = """
import json, sys
from typer.testing import CliRunner
import vertexflow.cli as cli
args = json.loads(sys.argv[1])
res = CliRunner().invoke(cli.app, args) if args else None
print(json.dumps({"loaded": [m for m in %r if m in sys.modules],
                  "code": None if res is None else res.exit_code}))
""" % (HEAVY,)


def loaded_by(args: list[str]) -> dict:
    out = subprocess.run([sys.executable, "-c", PROBE, json.dumps(args)], capture_output=True, text=True,
                         timeout=120)
    assert out.returncode == 0, out.stderr
    return json.loads(out.stdout.strip().splitlines()[-1])


def test_importing_the_cli_loads_nothing_heavy():
    assert loaded_by([])["loaded"] == []


@pytest.mark.parametrize("args", [["--version"], ["--help"], ["run", "--help"], ["sweep", "--help"],
                                  ["reproduce", "--help"], ["report", "--help"], ["analyze", "--help"],
                                  ["show", "--help"], ["bench", "--help"], ["compare", "--help"]])
def test_version_and_help_load_nothing_heavy(args):
    got = loaded_by(args)
    assert got["code"] == 0
    assert got["loaded"] == [], f"{' '.join(args)} loaded {got['loaded']}"


def test_the_package_names_are_there_on_first_use():
    code = ("import sys, vertexflow as vf; assert 'numba' not in sys.modules; "
            "t = vf.sphere_tissue(20, 1); print(type(t).__name__, callable(vf.energy), sorted(vf.__all__) == vf.__all__)")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=120)
    assert out.returncode == 0, out.stderr
    assert out.stdout.split() == ["Tissue", "True", "True"]


@pytest.mark.parametrize("module", ["engine.active", "engine.kernels", "engine.implicit", "drivers.collapse",
                                    "analysis.report", "study.reproduce", "runs.io", "formats.tissue_io",
                                    "viz.tissue"])
def test_every_room_imports_first_in_a_fresh_process(module):
    """With the package's names imported on first use, nothing imports a room's modules in a fixed
    order any more: each must import first, alone, without meeting a half-made module."""
    out = subprocess.run([sys.executable, "-c", f"import vertexflow.{module}"], capture_output=True, text=True,
                         timeout=120)
    assert out.returncode == 0, out.stderr[-2000:]

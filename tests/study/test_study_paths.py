"""A study file is data, never paths: run names that would reach outside the study are refused
before anything is opened or written (``sweep.check_run_name``)."""

import os
import shutil
from pathlib import Path

import pytest
from typer.testing import CliRunner

from vertexflow.cli import app
from vertexflow.study.sweep import SweepError, check_run_name, run_dir, run_name

SHIPPED = Path(__file__).resolve().parents[2] / "studies" / "quick-model"


def listing(root: Path) -> set[str]:
    return {str(p.relative_to(root)) for p in root.rglob("*")}


@pytest.mark.parametrize("bad", ["../../../other/run", "/tmp/abs/run", "runs/../x", "a/b", "..", ".hidden",
                                 "-flag", "", "x" * 201, "a\\b", "a\nb", 7])
def test_names_that_are_paths_are_refused(bad):
    with pytest.raises(SweepError, match="is not allowed"):
        check_run_name(bad)
    with pytest.raises(SweepError):
        run_dir(Path("study"), bad)


def test_every_generated_and_shipped_name_is_a_name():
    assert check_run_name(run_name({"n_cells": 100, "v": 2e-4, "seed": 1})) == "N100-v0.0002-seed1"
    assert check_run_name(run_name({"initial_file": "data/random100v0.txt", "dt_mode": "adaptive"}))
    import tomllib

    for index in Path(SHIPPED).parent.glob("*/study.toml"):
        for r in tomllib.loads(index.read_text()).get("runs", []):
            check_run_name(r["name"])


@pytest.mark.parametrize("bad", ["../../../escaped/run", "ABSOLUTE"])
def test_report_of_a_tampered_study_refuses_and_writes_nothing_outside(tmp_path, bad):
    """``[[runs]] name`` pointing outside the study (relative or absolute): ``report`` exits 2 with one
    line, and the folders around the study and ``--out`` are as they were."""
    top = tmp_path / "top"
    study = top / "a" / "b" / "study"
    shutil.copytree(SHIPPED, study, ignore=shutil.ignore_patterns("report"))
    outside = tmp_path / "elsewhere"
    outside.mkdir()
    name = str(outside / "run") if bad == "ABSOLUTE" else bad
    index = study / "study.toml"
    text = index.read_text()
    first = text.index('name = "N100-v0.003-seed1"')
    index.write_text(text[:first] + f"name = {name!r}".replace("'", '"') + text[first + len('name = "N100-v0.003-seed1"'):])
    before_top, before_out = listing(top), listing(outside)
    res = CliRunner().invoke(app, ["report", str(study), "--out", str(tmp_path / "R")])
    assert res.exit_code == 2, res.output
    assert "is not allowed" in res.output and "Traceback" not in res.output
    assert listing(top) == before_top and listing(outside) == before_out
    assert not (tmp_path / "R").exists() or not any((tmp_path / "R").iterdir())
    assert not any(p.name.endswith(".digest.npz") for p in tmp_path.parent.glob("*.npz"))
    assert os.path.isdir(study)


def test_a_missing_extra_is_named_in_one_line(monkeypatch):
    import importlib.util

    from vertexflow.study.sweep import jobqueue_cluster, require_extra

    real = importlib.util.find_spec
    monkeypatch.setattr(importlib.util, "find_spec", lambda name, *a: None if name == "cryptography" else real(name, *a))
    with pytest.raises(SweepError, match=r"needs cryptography, which is not installed: pip install 'vertexflow\[cluster\]'"):
        jobqueue_cluster("slurm", jobs=1)
    require_extra("cluster", ("os",), "nothing")  # present: no error

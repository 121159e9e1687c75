"""repr() of a run, a tissue and a result is one short line, never whole datasets."""

import re

import numpy as np
import pandas as pd
from typer.testing import CliRunner

import vertexflow as vf
from vertexflow.analysis._base import Results
from vertexflow.cli import app


def _one_short_line(text, most=200):
    assert "\n" not in text and len(text) <= most, text


def test_repr_of_a_run_and_its_tissue(tmp_path):
    out = tmp_path / "x"
    res = CliRunner().invoke(app, ["run", "--out", str(out), "--cells", "40", "--seed", "3", "--v", "0.01",
                                   "--until", "0.05", "--relax", "2", "--dt", "0.02", "-q"])
    assert res.exit_code == 0, res.output
    run = vf.open_run(out)
    text = repr(run)
    _one_short_line(text)
    assert text.startswith(f"<Run {out}: N=40 sphere v=0.01, finished, ") and text.endswith(" T1s>")
    assert f"{run.series.sizes['time']} samples" in text and f"{len(run.events)} T1s" in text
    tissue = run.state(-1)
    text = repr(tissue)
    _one_short_line(text)
    assert text == (f"<Tissue N=40 cells, {tissue.n_vertices} vertices, {tissue.n_bonds} bonds, sphere, "
                    f"Lambda={tissue.Lambda:g}, t={tissue.meta['time']:g}>")


def test_repr_of_a_fresh_tissue_has_no_time():
    t = vf.sphere_tissue(30, seed=0)
    assert repr(t) == "<Tissue N=30 cells, 56 vertices, 84 bonds, sphere, Lambda=0.1>"


def test_repr_of_results_is_a_short_summary():
    r = Results(tau=1.2734, tau_err=0.031, n=40, fit=True, sizes=np.arange(10_000.0),
                table=pd.DataFrame({"a": range(500)}), note="x" * 500, choices={"a": 1, "b": 2}, gap=None)
    text = repr(r)
    _one_short_line(text)
    assert text == ("<Results tau=1.273±0.031, n=40, fit=True, sizes=<array 10000>, table=<table 500 rows>, "
                    "note=<str 500>, choices=<dict of 2>, gap=None>")
    many = Results(**{f"quantity_{i}": float(i) for i in range(60)})
    text = repr(many)
    _one_short_line(text)
    assert re.search(r", \.\.\. \d+ more>$", text)
    assert repr(Results()) == "<Results>"

"""The pipeline on fake runs, and the command-line wrapper with a monkeypatched open_run."""

import json

import numpy as np
import pandas as pd
import pytest
import xarray as xr

from vertexflow.analysis.report import (AnalysisOptions, RunData, analyze_runs, block_mean,
                                        run_data_from_run, steady_state_start)

from tests.analysis.conftest import FAKE


def _rundata(d):
    keys = ("n_cells", "v", "kappa", "time", "F", "vt", "bond_lengths", "bond_time", "l_T1")
    return RunData(**{k: d[k] for k in keys}, label=f"N{d['n_cells']}_v{d['v']}")


def test_steady_state_rule():
    vt = np.linspace(0, 100, 1001)
    F = np.minimum(0.01 * vt, 0.2)  # reaches 0.2 at v t = 20
    start, rule = steady_state_start(vt, F, 0.01)
    assert start == pytest.approx(40.0) and "F" in rule
    assert steady_state_start(vt, F, 0.01, steady_from=55.0) == (55.0, "given")
    start, rule = steady_state_start(vt, F, 0.001)  # would be 400: fall back to the last fifth
    assert start == pytest.approx(80.0) and rule.startswith("fallback")


def test_block_mean():
    errs = []
    for seed in range(30):
        x = np.random.default_rng(seed).standard_normal(20000)
        m, e = block_mean(x)
        errs.append(e)
    assert np.mean(errs) == pytest.approx(1 / np.sqrt(20000), rel=0.15)
    # correlated data: blocks see the correlation that the naive error misses
    y = np.repeat(np.random.default_rng(1).standard_normal(2000), 50)
    assert block_mean(y)[1] > 4 * np.std(y) / np.sqrt(len(y))


def test_pipeline_on_fake_runs(fake_run_arrays):
    runs = [_rundata(d) for d in fake_run_arrays]
    rep = analyze_runs(runs, AnalysisOptions(dt_sample=1.0, n_boot=30, xmin=2.0))
    ex = rep.exponents.set_index("name")
    assert rep.choices["reference_group"] == {"n_cells": 400, "v": 0.001, "n_runs": 1}
    assert rep.choices["dt_sample"] == 1.0 and rep.choices["dt_sample_rule"] == "given"
    # sizes have an exponential cutoff: the pure power law is biased up, the cutoff fit is not
    assert ex.loc["tau", "value"] > FAKE["tau"] + 0.1
    assert abs(ex.loc["tau_cutoff_fit", "value"] - FAKE["tau"]) < 3 * ex.loc["tau_cutoff_fit", "err"]
    assert abs(ex.loc["z_over_df", "value"] - 0.6) < 0.05
    assert abs(ex.loc["d_f", "value"] - FAKE["d_f"]) < 0.3
    assert abs(ex.loc["theta", "value"] - FAKE["theta"]) < 4 * ex.loc["theta", "err"]
    assert abs(ex.loc["beta", "value"] - FAKE["beta"]) < 0.15
    for n in (100, 200, 400):
        assert f"F_c(N={n})" in ex.index
    assert {"nu", "F_c_inf", "tau_collapse", "d_f_collapse"} <= set(ex.index)
    assert np.all(ex.err > 0)
    # only bond-length samples of the steady state enter the pseudo-gap (none of the rise)
    ref = next(d for d in fake_run_arrays if d["n_cells"] == 400 and d["v"] == 0.001)
    vt0 = rep.choices["steady_state"]["N400_v0.001"]["vt_start"]
    expected = int(np.sum(ref["bond_time"] >= vt0 / 0.001 - 1.0))
    assert 10 < expected < 60
    assert rep.objects["pseudogap"].results.n_samples == expected
    assert "velocity_check" in rep.tables and "scaling_relations" in rep.tables
    assert rep.relations_markdown.startswith("| quantity")
    assert not rep.skipped


def _fake_run_object(d, status=None):
    """Duck-typed stand-in for vertexflow.open_run's Run (finished, unless ``status`` says
    otherwise: the ``[status]`` table of its status.toml)."""
    from pathlib import Path

    class FakeRun:
        pass

    run = FakeRun()
    run.path = Path("/nonexistent/fake-run")
    run.status = {"status": status or {"finished": True, "state": "finished"}}
    run.config = dict(n_cells=d["n_cells"], kappa=d["kappa"], v=d["v"], dt=0.01,
                      l_T1=d["l_T1"], Lambda=0.1, seed=0)
    t = d["time"]
    run.series = xr.Dataset({"F": ("time", d["F"]), "vt": ("time", d["vt"]),
                             "W": ("time", np.zeros_like(t)), "n_t1": ("time", np.zeros_like(t)),
                             "mean_speed": ("time", np.zeros_like(t))}, coords={"time": t})
    run.bond_lengths = xr.DataArray(d["bond_lengths"], dims=("sample", "bond"),
                                    coords={"time": ("sample", d["bond_time"])})
    run.events = pd.DataFrame({"time": [], "bond": []})
    return run


def test_run_adapter(fake_run_arrays):
    d = fake_run_arrays[0]
    rd = run_data_from_run(_fake_run_object(d), label="x")
    assert rd.n_cells == 100 and rd.kappa == 0.01 and rd.l_T1 == 0.002
    assert rd.F.dtype == np.float64
    # the bond lengths are counted per sample on the pseudo-gap grid, every one of them
    assert rd.bond_hist.n_samples == d["bond_lengths"].shape[0]
    assert np.array_equal(rd.bond_hist.totals, np.isfinite(d["bond_lengths"]).sum(axis=1))
    np.testing.assert_array_equal(rd.vt, d["vt"])


def test_cli_writes_plots_and_tables(tmp_path, monkeypatch):
    from vertexflow.analysis import cli

    from tests.analysis.conftest import make_fake_run

    objs = {f"run{i}": _fake_run_object(make_fake_run(100, v, seed=i, n_events=300))
            for i, v in enumerate((0.001, 0.004, 0.016))}
    monkeypatch.setattr(cli, "_open_run", lambda p: objs[p.name])
    out = tmp_path / "out"
    cli.analyze([tmp_path / k for k in objs], out, steady_from=None, dt_sample=None, xmin=2.0,
                xmax=None, lmin=None, lmax=None, n_boot=20, seed=0, formats="png,pdf", quiet=True)
    for stem in ("loading", "avalanche_scan", "size_distribution", "durations", "pseudogap",
                 "velocity_check"):
        assert (out / f"{stem}.png").stat().st_size > 0
        assert (out / f"{stem}.pdf").stat().st_size > 0
    payload = json.loads((out / "exponents.json").read_text())
    assert set(payload["exponents"]["tau"]) >= {"value", "err", "method", "notes"}
    assert payload["choices"]["dt_sample_rule"] in ("scan recommended", "fallback: 4 recording intervals")
    # Chosen from C(l): one decade, clear of the T1 pile-up (above 2 t1_ratio l_T1 = 0.005).
    lmin, lmax = payload["choices"]["pseudogap_window"]
    assert lmin >= 0.005 and lmax / lmin == pytest.approx(10.0)
    assert payload["choices"]["pseudogap_window_rule"].startswith("straightest 1 decade")
    assert payload["choices"]["xmin"] == 2.0
    # one size: d_f and the collapse are not measured, and the reason names the sizes there are
    for q in ("d_f", "tau_collapse", "d_f_collapse"):
        assert payload["skipped"][q] == "1 size (N = 100) at v = 0.001; needs 3 or more spanning a factor of 4"
        assert q not in payload["exponents"]
    # three points for one N: nothing left to judge the fit by, and the reason says so
    assert payload["skipped"]["flow_curve"].startswith("needs three or more v at one N and 4 or more points")
    assert payload["skipped"]["flow_curve"].endswith("has 3")
    csv = pd.read_csv(out / "exponents.csv")
    assert list(csv.columns[:3]) == ["name", "value", "err"]
    assert (out / "avalanche_scan.csv").exists()


def test_cli_registered_with_typer(tmp_path, monkeypatch):
    typer_testing = pytest.importorskip("typer.testing")
    import typer

    from vertexflow.analysis import cli

    from tests.analysis.conftest import make_fake_run

    app = typer.Typer()
    app.command("analyze")(cli.analyze)
    app.command("noop")(lambda: None)
    obj = _fake_run_object(make_fake_run(100, 0.004, seed=5, n_events=200))
    monkeypatch.setattr(cli, "_open_run", lambda p: obj)
    res = typer_testing.CliRunner().invoke(
        app, ["analyze", str(tmp_path / "a"), "--out", str(tmp_path / "o"), "--dt-sample", "1.0",
              "--n-boot", "10", "--steady-from", "15", "--formats", "png"])
    assert res.exit_code == 0, res.output
    assert "tau" in res.output
    payload = json.loads((tmp_path / "o" / "exponents.json").read_text())
    assert payload["choices"]["steady_state"][str(tmp_path / "a")]["rule"] == "given"
    assert (tmp_path / "o" / "loading.png").exists() and not (tmp_path / "o" / "loading.pdf").exists()

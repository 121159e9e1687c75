"""Driven shear runs in the run directory: the sheared box's protocol, resumed bit for bit,
read by the analysis with the shear spring standing for the traction springs."""

import numpy as np
import pytest
from typer.testing import CliRunner

import vertexflow as vf
from vertexflow.analysis.report import run_data_from_run
from vertexflow.cli import app
from vertexflow.errors import ConfigError
from vertexflow.runs.runner import resume_run, run_simulation
from vertexflow.schema import SHEAR_SERIES_VARS

from .test_checkpoint import assert_same_run

#: 500 relaxation steps, 1500 driving steps at a strain rate 1e-2 (strain 0.3), snapshots on the way.
SHEAR = dict(geometry="sheared", n_cells=64, seed=3, dt=0.02, relax=10.0, shear_rate=1e-2, until=0.3,
             record_every=0.2, snapshot_every=10.0)


@pytest.fixture(scope="module")
def whole(tmp_path_factory):
    out = tmp_path_factory.mktemp("shear") / "whole"
    run_simulation(vf.make_config(**SHEAR), out)
    return out


def test_a_driven_shear_run_records_the_shear_spring_and_holds_the_box_while_it_relaxes(whole):
    run = vf.open_run(whole)
    assert set(run.series.data_vars) | {"time"} == set(SHEAR_SERIES_VARS)
    relax = run.relax
    # The relaxation holds the box at zero strain; the spring's stress is the tissue's there (at
    # the start of the last step).
    assert np.all(relax["gamma"].values == 0.0) and np.all(relax["gamma_drive"].values == 0.0)
    sxy = relax["sigma_xy"].values
    np.testing.assert_allclose(relax["sigma"].values[1:], sxy[1:], rtol=0, atol=0.05 * np.abs(sxy).max())
    s = run.series
    # The driving starts the spring at zero stress and its far end at the strain rate.
    assert s["sigma"].values[0] == 0.0
    np.testing.assert_allclose(s["gamma_drive"].values, 1e-2 * s["time"].values, rtol=1e-12, atol=1e-15)
    # The spring's law integrated: its stress is kappa_gamma times its stretch, the strain of
    # its far end less the box's, which follows it.
    np.testing.assert_allclose(s["sigma"].values, 0.01 * (s["gamma_drive"].values - s["gamma"].values),
                               rtol=0, atol=1e-15)
    assert s["gamma"].values[-1] > 0.02
    assert run.status["status"]["finished"] and run.config["geometry"] == "sheared"
    assert run.state(-1).geometry.gamma == pytest.approx(s["gamma"].values[-1], rel=1e-12)
    assert s["sigma"].attrs["units"] == "K A0" and s["gamma"].attrs["units"] == "1"


@pytest.mark.parametrize("stop_at", [-4.0, 12.0])  # in the relaxation, in the driving
def test_a_driven_shear_run_resumes_bit_for_bit_through_its_run_directory(whole, tmp_path, stop_at):
    out = tmp_path / "cut"
    run_simulation(vf.make_config(**SHEAR), out, stop_at=stop_at)
    assert not vf.open_run(out).status["status"]["finished"]
    resume_run(out)
    assert_same_run(vf.open_run(whole), vf.open_run(out))
    a, b = vf.open_run(whole).state(-1), vf.open_run(out).state(-1)
    assert a.geometry == b.geometry


def test_the_analysis_reads_the_shear_spring_as_the_drive(whole):
    run = vf.open_run(whole)
    d = run_data_from_run(run)
    assert d.kappa == run.config["kappa_gamma"] and d.v == run.config["shear_rate"]
    np.testing.assert_array_equal(d.F, run.series["sigma"].values)
    np.testing.assert_array_equal(d.vt, run.series["gamma_drive"].values)


def test_the_command_line_runs_the_sheared_box(tmp_path):
    out = tmp_path / "cli"
    res = CliRunner().invoke(app, ["run", "--geometry", "sheared", "--cells", "64", "--seed", "3", "--dt", "0.02",
                                   "--relax", "2", "--shear-rate", "0.01", "--kappa-gamma", "0.02",
                                   "--shear-drive", "rate", "--until", "0.05", "--out", str(out), "-q"])
    assert res.exit_code == 0, res.output
    run = vf.open_run(out)
    assert run.config["kappa_gamma"] == 0.02 and run.config["shear_drive"] == "rate"
    # An imposed strain rate: the box strains with the drive, the stress is the tissue's.
    s = run.series
    np.testing.assert_allclose(s["gamma"].values, s["gamma_drive"].values, rtol=1e-9, atol=1e-15)
    sxy = s["sigma_xy"].values
    np.testing.assert_allclose(s["sigma"].values[1:], sxy[1:], rtol=0, atol=0.05 * np.abs(sxy).max())


@pytest.mark.parametrize("extra, words", [
    (dict(driver="quasistatic", delta_gamma=0.05, until=0.01), "no strain step would be made"),
    (dict(dt_mode="adaptive"), "the driven shear takes fixed steps"),
    (dict(mu_gamma=1e4), "too large for the box strain (stability): with mu_gamma = 10000"),
    (dict(until=1e-5), "until / shear_rate"),
    (dict(shear_drive="push"), "shear_drive"),
])
def test_a_shear_run_it_cannot_make_is_refused_in_one_line(extra, words):
    with pytest.raises(ConfigError, match=words.replace("(", r"\(").replace(")", r"\)")):
        vf.make_config(**{**SHEAR, **extra})


#: Quasistatic shear (AQS): 250 relaxation steps, then 30 strain steps of 1e-3.
AQS = dict(geometry="sheared", driver="quasistatic", n_cells=64, seed=3, dt=0.02, relax=5.0, delta_gamma=1e-3,
           until=0.03, snapshot_every=0.01)


@pytest.fixture(scope="module")
def aqs(tmp_path_factory):
    out = tmp_path_factory.mktemp("aqs") / "whole"
    run_simulation(vf.make_config(**AQS), out)
    return out


def test_a_quasistatic_shear_run_records_each_strain_step_and_its_t1s(aqs):
    run = vf.open_run(aqs)
    ls = run.load_steps
    n = len(ls["gamma"])
    assert n == 30 and run.status["status"]["strain_steps"] == 30
    np.testing.assert_allclose(ls["gamma"].values, 1e-3 * np.arange(1, 31), rtol=1e-9)
    # Every strain step's T1s are its relaxation's: the events of step k are the n_t1 of row k.
    ev = run.events[run.events["phase"] == "drive"]
    counts = np.bincount(ev["step"].to_numpy(), minlength=n + 1)[1:]
    np.testing.assert_array_equal(counts, ls["n_t1"].values)
    assert int(run.series["n_t1"].values[-1]) == int(ls["n_t1"].values.sum())
    # At rest between T1s the stress rises by the step's share of the modulus; the series is
    # the stress at rest, the clock the FIRE steps.
    np.testing.assert_array_equal(run.series["sigma"].values[1:], ls["sigma_after"].values)
    assert np.all(np.diff(run.series["time"].values) > 0) and run.series["time"].attrs["units"] == "count"
    assert np.all(ls["converged"].values) and np.all(ls["residual"].values < 1e-6)
    quiet = ls["n_t1"].values[1:] == 0
    slope = np.diff(ls["sigma_after"].values) / 1e-3
    assert 0.02 < np.median(slope[quiet]) < 0.08  # G of a relaxed tissue at Lambda = 0.1 (docs/shear.md)
    assert run.state(-1).geometry.gamma == pytest.approx(0.03, rel=1e-9)


def test_a_quasistatic_shear_run_resumes_bit_for_bit(aqs, tmp_path):
    out = tmp_path / "cut"
    run_simulation(vf.make_config(**AQS), out, stop_at=0.012)
    assert vf.open_run(out).status["status"]["strain_steps"] == 12
    resume_run(out)
    a, b = vf.open_run(aqs), vf.open_run(out)
    assert_same_run(a, b)
    for k in a.load_steps.data_vars:
        np.testing.assert_array_equal(a.load_steps[k].values, b.load_steps[k].values, err_msg=k)


def test_the_analysis_reads_a_strain_step_as_a_load_step(aqs):
    run = vf.open_run(aqs)
    d = run_data_from_run(run)
    assert d.kappa == run.config["kappa_gamma"] and d.v == 0.0
    np.testing.assert_array_equal(d.load_steps["F_before"].values, run.load_steps["sigma_before"].values)
    np.testing.assert_array_equal(d.load_steps["D"].values, run.load_steps["gamma"].values)


def test_a_shear_runs_digest_and_pictures_keep_its_box_and_name_its_stress(aqs, whole, tmp_path):
    from matplotlib.quiver import Quiver

    from vertexflow.study.digest import make_digest
    from vertexflow.viz import show

    d = make_digest(vf.open_run(aqs))
    assert d.tissue().geometry.gamma == pytest.approx(0.03, rel=1e-9)
    assert d.run_data().kappa == AQS.get("kappa_gamma", 0.01)
    for run, xlabel in ((aqs, r"strain $\gamma$"), (whole, r"shear spring's strain $\dot\gamma_0 t$")):
        fig = show(run, loading=True, out=tmp_path / "s.png")
        assert xlabel in [ax.get_xlabel() for ax in fig.axes]
        assert r"shear stress" in " ".join(ax.get_ylabel() for ax in fig.axes)
        assert not any(isinstance(c, Quiver) for ax in fig.axes for c in ax.collections)  # no traction acts
    fig = show(whole, arrows=True, out=tmp_path / "a.png")  # unless asked for
    assert any(isinstance(c, Quiver) for ax in fig.axes for c in ax.collections)

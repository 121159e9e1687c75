"""Driving until steady long enough (``steady_window``, ``steady_avalanches``)."""

import numpy as np
import pytest

import vertexflow as vf
from vertexflow.runs.runner import resume_run, run_simulation, steady_progress


def test_elastic_loading_is_never_steady():
    vt = np.linspace(0.0, 20.0, 201)
    p = steady_progress(vt, 0.01 * vt, kappa=0.01)
    assert p["onset_vt"] == pytest.approx(1.5 * 20.0, rel=0.02) and p["steady_vt"] == 0.0 and p["avalanches"] == 0


def test_onset_and_avalanches_of_a_known_loading_curve():
    kappa = 0.01
    vt = np.arange(0.0, 60.0, 0.1)
    F = np.minimum(kappa * vt, 0.15)
    drops = np.arange(32.05, 59.0, 2.0)  # one drop of two decreasing samples every 2 v t
    for d in drops:
        i = np.searchsorted(vt, d)
        F[i:i + 2] -= [0.002, 0.004]
        F[i + 2:i + 8] -= np.linspace(0.0035, 0.0005, 6)  # reloads (increasing) afterwards
    p = steady_progress(vt, F, kappa)
    assert p["onset_vt"] == pytest.approx(2 * np.mean(F[len(F) // 2:]) / kappa)
    assert p["steady_vt"] == pytest.approx(vt[-1] - p["onset_vt"])
    assert p["avalanches"] == int(np.sum(drops > p["onset_vt"]))


CFG = dict(n_cells=100, conventions="authors", v=0.005, kappa=0.05, until=40.0, steady_window=4.0, relax=10.0,
           seed=2, dt=0.02)


@pytest.fixture(scope="module")
def steady_run(tmp_path_factory):
    return vf.open_run(run_simulation(vf.make_config(**CFG), tmp_path_factory.mktemp("steady") / "run"))


def test_the_driving_ends_at_the_first_check_that_is_steady_long_enough(steady_run):
    st = steady_run.status["status"]
    info = st["steady"]
    assert st["finished"] and info["ended_by"] == "steady"
    vt, F = np.asarray(steady_run.series["vt"]), np.asarray(steady_run.series["F"])
    assert vt[-1] < CFG["until"] - 10  # well before the cap
    # The recorded decision is the rule on the recorded samples...
    p = steady_progress(vt, F, CFG["kappa"])
    assert p["onset_vt"] == pytest.approx(info["onset_vt"]) and p["steady_vt"] >= CFG["steady_window"]
    assert vt[-1] == pytest.approx(round(vt[-1]))  # checks fall on whole loading lengths
    # ...and one loading length earlier the run was not yet steady long enough.
    earlier = vt <= vt[-1] - 1.0 + 1e-9
    assert steady_progress(vt[earlier], F[earlier], CFG["kappa"])["steady_vt"] < CFG["steady_window"]


def test_a_resumed_steady_run_ends_where_the_uninterrupted_one_does(steady_run, tmp_path):
    out = run_simulation(vf.make_config(**CFG), tmp_path / "run", stop_at=1500.0)
    assert vf.open_run(out).status["status"]["state"] == "stopped"
    resume_run(out)
    again = vf.open_run(out)
    for name in ("vt", "F", "W"):
        np.testing.assert_array_equal(again.series[name].values, steady_run.series[name].values)
    assert again.status["status"]["steady"] == steady_run.status["status"]["steady"]


def test_an_avalanche_count_drives_further_and_a_cap_ends_the_run(tmp_path):
    cfg = vf.make_config(**{**CFG, "steady_window": None, "steady_avalanches": 10 ** 6, "until": 14.0})
    run = vf.open_run(run_simulation(cfg, tmp_path / "run"))
    info = run.status["status"]["steady"]
    assert info["ended_by"] == "until" and info["avalanches"] < 10 ** 6
    assert float(run.series["vt"][-1]) == pytest.approx(14.0)


def test_a_steady_window_must_fit_in_the_driving():
    with pytest.raises(vf.ConfigError, match="steady_window = 50 must be shorter than until = 40"):
        vf.make_config(**{**CFG, "steady_window": 50.0})

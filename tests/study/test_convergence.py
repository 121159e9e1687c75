"""Convergence of the loading curve in dt and l_T1 (see docs/convergence.md).

The study (``experiments/convergence.py``) is a sweep analysed from its run directories. The
fast tests check that its sweep holds every case once with the runner's protocol, that a run
read back gives the study's arrays, and the elastic part of the loading curve. The slow ones
(``pytest -m slow tests/study/test_convergence.py``, about 4 minutes on 2 cores) run a small version
of the study as a sweep and hold it to the tolerance stated in the docs.
"""

from __future__ import annotations

import importlib.util
import sys
from pathlib import Path

import numpy as np
import pytest

ROOT = Path(__file__).resolve().parents[2]


def _load_study():
    name = "vertexflow_convergence_study"
    if name in sys.modules:
        return sys.modules[name]
    spec = importlib.util.spec_from_file_location(name, ROOT / "experiments" / "convergence.py")
    mod = importlib.util.module_from_spec(spec)
    sys.modules[name] = mod
    spec.loader.exec_module(mod)
    return mod


conv = _load_study()


# ----------------------------------------------------------------------------------- fast

def _run(tmp_path, case, relax_only=False):
    """``case`` run by the runner (as the study's sweep runs it) and read back as the study does."""
    import vertexflow as vf

    cfg = vf.make_config(**conv.case_run(case, relax_only))
    return conv.results_from_run(vf.open_run(vf.run_simulation(cfg, tmp_path / conv.job_name(case, "run"))), case)


def test_the_study_is_a_sweep_of_every_case_once(tmp_path):
    from vertexflow.study import sweep as sw

    a = conv.parse(["--out", str(tmp_path), "--seeds", "2", "--seeds-slow", "1", "--relax-seeds", "1",
                    "--seeds-relax-scan", "1", "--seeds-big", "1"])
    plan = conv.build_plan(a)
    s = sw.Sweep.from_dict(conv.sweep_dict(plan), source="test")
    names = {name for jobs in plan.values() for _, mode, name in jobs if mode != "reversals"}
    assert {r.name for r in s.runs} == names and len(s.runs) == len(names)
    cfgs = {r.name: r.config for r in s.runs}
    for case, mode, name in plan["dt"] + plan["lt1"] + plan["relax_study"]:
        c = cfgs[name]
        assert (c.dt, c.l_T1, c.seed, c.n_cells, c.initial_points) == (case.dt, case.l_T1, case.seed, case.n_cells,
                                                                      "voronoi")
        assert c.until == (conv.RELAX_ONLY_UNTIL if mode == "relax" else case.until)
    # The sweep file in the repository is this plan's, written by --write-sweep.
    assert sw.Sweep.from_file(conv.SWEEP_FILE).spec["runs"] == conv.sweep_dict(conv.build_plan(conv.parse([])))["runs"]


def test_a_run_read_back_gives_the_study_its_arrays(tmp_path):
    """The study reads the runner's runs: its rows are the run's series, its counts the run's."""
    import vertexflow as vf

    case = conv.make_case(n_cells=50, seed=3, v=1e-2, dt=0.01, relax=5.0, until=0.5, record_every=0.1)
    res = _run(tmp_path, case)
    run = vf.open_run(tmp_path / conv.job_name(case, "run"))
    assert res["status"] == "ok"
    d = res["drive"]
    np.testing.assert_array_equal(d[:, conv.S_TIME], run.series["time"].values)
    np.testing.assert_array_equal(d[:, conv.S_F], run.series["F"].values)
    np.testing.assert_array_equal(res["relax"][:, conv.S_SPEED], run.relax["mean_speed"].values)
    assert res["relax_t1"] == run.status["status"]["t1_relax"] == len(res["relax_events"])
    assert len(res["drive_events"]) == int(d[-1, conv.S_NT1])


def test_elastic_loading_is_kappa_v_t_for_two_dt(tmp_path):
    """Early loading: every spring stretches at v while the cells barely move, F = kappa v t.

    Measured (N = 100, seed 1, relax 100): F / (kappa v t) = 0.992 at v t = 0.5 falling to
    0.983 at v t = 2 (the tissue's own elastic give along p), the same to 1e-4 for dt = 0.005,
    0.01 and 0.02. A spring law off by a factor, a wrong sign or a dt-dependent rate fails this.
    """
    grid = np.linspace(0.5, 2.0, 16)
    curves = {}
    for dt in (0.01, 0.02):
        case = conv.make_case(n_cells=100, seed=1, v=1e-2, dt=dt, relax=100.0, until=2.0, record_every=0.1)
        res = _run(tmp_path, case)
        assert res["status"] == "ok"
        curves[dt] = conv.on_grid(res["drive"], grid)
        ratio = curves[dt] / (0.01 * grid)
        assert np.all(ratio > 0.97) and np.all(ratio < 1.0), (dt, ratio)
    np.testing.assert_allclose(curves[0.02], curves[0.01], rtol=1e-3)


def test_repeat_flips_and_window_helpers():
    ev = np.array([[10, 5], [11, 5], [12, 5], [500, 5], [11, 7], [13, 8]])
    assert conv.repeat_flips(ev, 0.01, 1.0) == 2          # bond 5 flipped again at steps 11, 12
    assert conv.repeat_flips(ev, 0.01, 0.015) == 2
    assert conv.repeat_flips(ev, 0.01, 0.005) == 0
    grid = np.linspace(0, 10, 101)
    curves = np.vstack([grid, 2 * grid, np.where(grid < 5, grid, np.nan)])
    wm = conv.window_means(curves, grid, 6, 8)
    np.testing.assert_allclose(wm[:2], [7.0, 14.0])
    assert np.isnan(wm[2])
    c = conv.compare(curves[:2] * 1.01, curves[:2], grid, (1, 4), (6, 8))
    assert abs(c["elastic_max_rel"] - 0.01) < 1e-12
    assert abs(c["late_rel"] - 0.01) < 1e-12


# ----------------------------------------------------------------------------------- slow
#
# A small copy of the study (N = 100, v = 0.01, 8 seeds, to v t = 20) held to the tolerance
# of docs/convergence.md. A deviation of an ensemble from its reference (same seeds, so paired)
# passes when it is consistent with the stated systematic tolerance at two standard errors:
# |d| <= tol + 2 se. Tolerances: the ensemble-mean F over the elastic window v t in [0.5, 6]
# within 0.5 %; over the late (yielding) window v t in [14, 20] within 0.5 % for dt halved and
# doubled around 0.01 and within 2 % for l_T1 = 0.001 against 0.04; the late T1 rate within
# 15 % (dt) and 25 % (l_T1: it rises with the threshold, 0.37 to 0.47). The study measured at most 0.16 % (elastic), 0.15 % (late F, dt = 0.005 to 0.02),
# 1.6 % (late F, l_T1 = 0.001 to 0.04), and dt = 0.1 gives +3.8 % in F and -65 % in T1s.

SLOW_SEEDS = tuple(range(1, 9))
ELASTIC = (0.5, 6.0)
LATE = (14.0, 20.0)
TOL_ELASTIC = 0.005
TOL_LATE_DT = 0.005
TOL_LATE_LT1 = 0.02
TOL_T1_RATE = 0.15
TOL_T1_RATE_LT1 = 0.25
SLOW_CASES = {
    "dt0.005": dict(dt=0.005), "dt0.01": dict(dt=0.01), "dt0.02": dict(dt=0.02), "dt0.1": dict(dt=0.1),
    "l0.001": dict(dt=0.01, l_T1=0.001), "l0.04": dict(dt=0.01, l_T1=0.04),
}


@pytest.fixture(scope="module")
def slow_ensembles(tmp_path_factory, client):
    """The small study as a sweep on the test cluster, read back run by run."""
    import vertexflow as vf
    from vertexflow.study import sweep as sw

    cases = {(n, s): conv.make_case(n_cells=100, seed=s, v=1e-2, until=LATE[1], **SLOW_CASES[n])
             for n in SLOW_CASES for s in SLOW_SEEDS}
    spec = {"name": "convergence-small", "name_keys": conv.NAME_KEYS, "runs": [conv.case_run(c) for c in cases.values()]}
    out = tmp_path_factory.mktemp("convergence") / "study"
    res = sw.run_sweep(sw.Sweep.from_dict(spec, source="test"), out, client=client)
    assert not res.failed, res.failed
    return {n: [conv.results_from_run(vf.open_run(sw.run_dir(out, conv.job_name(cases[n, s], "run"))), cases[n, s])
                for s in SLOW_SEEDS] for n in SLOW_CASES}


def _deviation(ens, name, ref):
    grid = np.arange(0.0, LATE[1] + 1e-9, 0.1)
    a = np.array([conv.on_grid(r["drive"], grid) for r in ens[name]])
    b = np.array([conv.on_grid(r["drive"], grid) for r in ens[ref]])
    c = conv.compare(a, b, grid, ELASTIC, LATE)
    c["late_rel_se"] = c["late_se_paired"] / c["late_ref"]
    ra = conv.t1_rates(ens[name], LATE, 100)
    rb = conv.t1_rates(ens[ref], LATE, 100)
    c["t1_rel"] = float(np.nanmean(ra - rb) / np.nanmean(rb))
    c["t1_rel_se"] = float(np.nanstd(ra - rb, ddof=1) / np.sqrt(np.isfinite(ra - rb).sum()) / np.nanmean(rb))
    c["folded"] = sum(r["status"] != "ok" for r in ens[name] + ens[ref])
    return c


def _within(c, tol_late, tol_t1=TOL_T1_RATE):
    return (c["elastic_max_rel"] <= TOL_ELASTIC
            and abs(c["late_rel"]) <= tol_late + 2 * c["late_rel_se"]
            and abs(c["t1_rel"]) <= tol_t1 + 2 * c["t1_rel_se"])


@pytest.mark.slow
@pytest.mark.parametrize("name", ["dt0.005", "dt0.02"])
def test_loading_curve_converged_in_dt(slow_ensembles, name):
    c = _deviation(slow_ensembles, name, "dt0.01")
    assert c["folded"] == 0, c
    assert c["n_paired"] == len(SLOW_SEEDS), c
    assert _within(c, TOL_LATE_DT), c


@pytest.mark.slow
def test_loading_curve_independent_of_l_T1(slow_ensembles):
    c = _deviation(slow_ensembles, "l0.001", "l0.04")
    assert c["folded"] == 0, c
    assert _within(c, TOL_LATE_LT1, TOL_T1_RATE_LT1), c


@pytest.mark.slow
def test_tolerance_rejects_a_too_large_dt(slow_ensembles):
    """The same criterion must see dt = 0.1 (Lambda dt = 5 l_T1: collapsing bonds jump over
    the T1 window and stall), or it would not be a test."""
    c = _deviation(slow_ensembles, "dt0.1", "dt0.01")
    assert not _within(c, TOL_LATE_DT), c
    assert c["late_rel"] > TOL_LATE_DT + 2 * c["late_rel_se"], c
    assert c["t1_rel"] < -(TOL_T1_RATE + 2 * c["t1_rel_se"]), c


@pytest.mark.slow
def test_elastic_part_is_kappa_v_t_for_every_case(slow_ensembles):
    """The comparisons above are relative; this pins the absolute scale (a spring law off by
    a factor would pass them): <F> / (kappa v t) in [0.95, 1] over the elastic window
    (measured 0.964 at v t = 6 to 0.988 at v t = 0.5) for every dt and l_T1 of the ensemble."""
    grid = np.linspace(*ELASTIC, 56)
    for name, runs in slow_ensembles.items():
        m, _, _ = conv.ensemble(np.array([conv.on_grid(r["drive"], grid) for r in runs]))
        ratio = m / (0.01 * grid)
        assert np.all((ratio > 0.95) & (ratio < 1.0)), (name, ratio.min(), ratio.max())

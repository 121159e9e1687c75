"""The time-stepping comparison: ensembles of adaptive runs against their fixed-step twins."""

import math

import numpy as np
import pandas as pd

from vertexflow.analysis.report import RunData, reduce_run_data
from vertexflow.analysis.stepping import _ensembles, _rate, _refit_flow


def _runs(mean, spread, n, rng):
    return [(float(x), 0.1 * spread) for x in rng.normal(mean, spread, n)]


def test_two_ensembles_of_one_distribution_are_not_resolved_and_a_shift_is():
    rng = np.random.default_rng(3)
    same = [_ensembles("<F>", "here", _runs(0.1, 0.01, 6, rng), _runs(0.1, 0.01, 2, rng), math.nan)
            for _ in range(200)]
    z = np.array([abs(r["difference"]) / r["difference_err"] for r in same])
    # the error holds the spread between runs, not their own (tenfold smaller) errors
    assert np.mean(z > 2) < 0.12
    shifted = _ensembles("<F>", "here", _runs(0.1, 0.01, 6, rng), _runs(0.16, 0.01, 2, rng), math.nan)
    assert abs(shifted["difference"] + 0.06) < 3 * shifted["difference_err"]
    assert abs(shifted["difference"]) > 2 * shifted["difference_err"]


def test_the_fixed_twins_error_is_no_less_than_the_adaptive_spread():
    # two twins that happen to agree closely still carry the spread of the runs
    r = _ensembles("<F>", "here", [(0.08, 1e-4), (0.10, 1e-4), (0.12, 1e-4)], [(0.11, 1e-4), (0.1101, 1e-4)], math.nan)
    assert r["fixed_err"] >= 0.02 / math.sqrt(2) - 1e-12
    assert r["study_err"] == r["adaptive_err"]  # without a study error of its own: the adaptive mean's


def test_flip_backs_are_counted_in_the_steady_window_and_left_out_of_the_rate():
    t = np.arange(0, 100.0, 1.0)
    d = RunData(n_cells=10, kappa=0.01, v=0.1, time=t, F=np.full_like(t, 0.1), n_t1=np.linspace(0, 40, len(t)),
                t1_flip_backs=(np.array([5.0, 60.0, 70.0, 80.0]), np.array([True, True, False, True])))
    r = reduce_run_data(d, steady_from=5.0)  # steady from v t = 5: t = 50
    assert r.t1_steady["flip_backs"] == 2  # those at t = 60 and 80, not the one at t = 5
    all_, _ = _rate(r)
    rearranging, _ = _rate(r, rearranging=True)
    assert math.isclose(all_ * r.t1_steady["time"], r.t1_steady["n"])
    assert math.isclose(rearranging * r.t1_steady["time"], r.t1_steady["n"] - 2)
    # a run that does not count them gives no such rate, rather than the raw one
    r.t1_steady.pop("flip_backs")
    assert math.isnan(_rate(r, rearranging=True)[0])


class _Rep:
    """The few parts of a Report the refit reads and writes."""

    def __init__(self, flow, values):
        self.tables = {"flow_points": flow}
        self._values = values

    def get(self, name):
        return self._values.get(name)


def test_a_flow_point_beyond_the_study_takes_the_fixed_value_and_the_flow_curve_is_fitted_again():
    from vertexflow.analysis.flow_curve import FlowCurve
    from vertexflow.analysis.report import AnalysisOptions

    vs = np.array([2e-4, 4.4e-4, 9.6e-4, 2.1e-3, 4.6e-3, 1e-2])
    rows = []
    for n, fc in ((100, 0.10), (200, 0.12)):
        for v in vs:
            rows.append(dict(n_cells=n, v=v, n_runs=3, F_mean=fc + 2.0 * v ** (1 / 1.4), F_err=0.002))
    flow = pd.DataFrame(rows)
    fit = FlowCurve(flow.v, flow.F_mean, flow.F_err, flow.n_cells, d=2, seed=0).run().results
    values = {"beta": (fit.beta, fit.beta_err), **{f"F_c(N={n})": (fit.F_c[n], fit.F_c_err[n]) for n in fit.F_c}}
    rep = _Rep(flow, values)
    # the fixed twins put the slowest point at N = 100 well above the adaptive one
    rows_out, refit = _refit_flow(rep, {(100, 2e-4): (0.16, 0.002, 2)}, [(100, 2e-4)], AnalysisOptions())
    new = rep.tables["flow_points"]
    at = new[(new.n_cells == 100) & (new.v == 2e-4)].iloc[0]
    assert at.F_mean == 0.16 and at.source == "fixed-step twins (2)"
    assert (new[~((new.n_cells == 100) & (new.v == 2e-4))].source == "adaptive runs").all()
    by = {r["quantity"]: r for r in rows_out}
    assert set(by) >= {"beta", "F_c(N=100)", "F_c(N=200)"}
    assert by["F_c(N=100)"]["fixed"] > by["F_c(N=100)"]["adaptive"]  # a higher slow point, a higher yield traction
    assert by["F_c(N=100)"]["verdict"] == "beyond the study"
    assert refit is not None

"""What a sweep will cost, before it runs: core seconds per run, the workers the estimate spreads
them over, and the totals; and what a sweep did, counted."""

import os

import pytest

from vertexflow.study import sweep as sw


def _row(state, cell_steps):
    return {"name": state, "state": state, "cell_steps": cell_steps}


def test_a_run_costs_its_cell_steps_and_the_overhead():
    assert sw.run_core_seconds(_row("new", 2e7), 1e-7) == pytest.approx(2.0 + sw.RUN_OVERHEAD_S)


def test_only_the_runs_to_do_are_estimated():
    rows = [_row("new", 3.6e10), _row("partial", 3.6e10), _row("finished", 1e12), _row("stopped", 1e12),
            _row("invalid", 0.0)]
    est = sw.estimate(rows, 4, 1e-7)
    one = (3600.0 + sw.RUN_OVERHEAD_S) / 3600.0
    assert est["runs"] == 2 and est["core_hours"] == pytest.approx(2 * one)
    assert est["wall_hours"] == pytest.approx(one)  # no run is split: the longest one bounds it
    assert sw.estimate(rows, 1, 1e-7)["wall_hours"] == pytest.approx(2 * one)


@pytest.mark.parametrize("kw, n", [
    ({}, os.cpu_count() or 1),
    ({"workers": 3}, 3),
    ({"workers": 3, "cluster": "slurm", "jobs": 4, "cores_per_job": 2}, 8),
    ({"scheduler": "tcp://host:8786"}, None),
    ({"scheduler": "tcp://host:8786", "workers": 5}, 5),
])
def test_the_workers_of_an_estimate(kw, n):
    assert sw.planned_workers(**kw) == n


def test_the_reproduce_cost_says_when_it_is_an_upper_bound(tmp_path, monkeypatch):
    from vertexflow.study import reproduce as st

    monkeypatch.setitem(sw._CALIBRATION, "s_per_cell_step", 1e-7)
    spec = sw.Sweep.from_dict({"base": {"until": 2.0}, "product": {"seed": [1, 2]}})
    est = st.cost(spec, tmp_path, 2)
    assert est["runs"] == 2 and est["upper_bound"] is False
    assert est["core_hours"] == pytest.approx(2 * sw.run_core_seconds({"cell_steps": sw.cell_steps(spec.runs[0].config)},
                                                                      1e-7) / 3600)
    steady = sw.Sweep.from_dict({"base": {"until": 2.0, "steady_window": 1.0}, "product": {"seed": [1, 2]}})
    assert st.cost(steady, tmp_path, 2)["upper_bound"] is True


def test_a_sweep_result_counts_what_is_done():
    res = sw.SweepResult(finished=["a"], skipped=["b", "c"], stopped={"d": "torn"}, failed={"e": "x"},
                         paused=["f"], core_seconds=7200.0)
    assert res.done == 4 and res.core_hours == 2.0

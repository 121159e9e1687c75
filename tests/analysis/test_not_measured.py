"""Numbers a user can trust: every estimate is a measurement or is shown as not measured, with
its reason (docs/analysis.md, "When a number is not measured"). For each rule, a synthetic case
it must call not measured and one it must measure."""

import json
import math
from pathlib import Path

import numpy as np
import pandas as pd
import pytest

from vertexflow.analysis import ScalingRelations
from vertexflow.analysis._base import round_error, round_to_error, round_value, sigma_apart
from vertexflow.analysis.report import (AnalysisOptions, Report, RunData, _estimator_agreement, analyze_runs,
                                        choices_text, not_measured_text, summary_markdown)

from tests.analysis.conftest import make_fake_run

OPTS = AnalysisOptions(dt_sample=1.0, n_boot=20, xmin=2.0)


def _rundata(d, **kw):
    keys = ("n_cells", "v", "kappa", "time", "F", "vt", "bond_lengths", "bond_time", "l_T1")
    return RunData(**{k: d[k] for k in keys}, label=f"N{d['n_cells']}_v{d['v']}_{kw.pop('tag', '')}", **kw)


def _runs(sizes, v=0.001, n_events=400, **kw):
    return [_rundata(make_fake_run(n, v, seed=k, n_events=n_events, **kw)) for k, n in enumerate(sizes)]


# ---- rounding ----------------------------------------------------------------------------

@pytest.mark.parametrize("value, err, text", [
    (0.1234, 0.0123, "0.123 ± 0.012"),
    (1.4367, 0.031, "1.44 ± 0.03"),
    (0.5, 0.96, "0.5 ± 1.0"),
    (0.15, 0.002, "0.1500 ± 0.0020"),
    (-11.5, 150.0, "-10 ± 150"),
    (2.345, 0.25, "2.35 ± 0.25"),
    (1.2, math.nan, "1.2"),
    (math.nan, 0.1, "not measured"),
])
def test_values_are_rounded_to_their_errors(value, err, text):
    assert round_to_error(value, err) == text


def test_a_table_of_values_and_errors_is_rounded_as_the_rule_says():
    rep = Report()
    for name, v, e in (("a", 0.1234, 0.0123), ("b", 1.4367, 0.031), ("c", 0.16, 0.0042)):
        rep.add(name, v, e, "m")
    md = summary_markdown(rep)
    assert " 0.123 ± 0.012 |" in md and " 1.44 ± 0.03 |" in md and " 0.160 ± 0.004 |" in md
    assert "0.1234" not in md and "0.0123" not in md  # full precision stays in CSV and JSON
    assert rep.exponents.value.tolist() == [0.1234, 1.4367, 0.16]
    # differences to the combined error, lone errors to one or two digits
    assert round_value(0.04, 0.05, sign=True) == "+0.04" and round_value(-0.01, 0.00283, sign=True) == "-0.0100"
    assert round_error(0.0183) == "0.018" and round_error(0.96) == "1.0"


def test_the_time_stepping_table_rounds_to_errors():
    from vertexflow.analysis.stepping import _fmt, _markdown

    assert _fmt(0.1234, 0.0123) == "0.123 ± 0.012" and _fmt(1.2345) == "1.234" and _fmt(math.nan) == "—"
    t = pd.DataFrame([dict(quantity="tau", where="study, 1 of 4 runs substituted", pairs=1, adaptive=1.4367,
                           adaptive_err=0.031, fixed=1.4012, fixed_err=0.029, difference=0.0355, difference_err=math.nan,
                           study_err=0.031, verdict="beyond the study")])
    md = _markdown(t, 1)
    assert "| tau | study, 1 of 4 runs substituted | 1.44 ± 0.03 | 1.401 ± 0.029 | +0.04 | 0.03 | beyond the study |" in md


# ---- rule 2: an error that is not finite or exceeds the value -----------------------------

def test_an_estimate_whose_error_exceeds_its_value_is_not_measured():
    rep = Report()
    assert not rep.add("x", 0.5, 0.96, "fit")
    assert not rep.add("y", 1.2, math.nan, "fit")
    assert not rep.add("w", 1.2, 0.0, "fit")
    assert rep.add("z", 0.5, 0.2, "fit")
    assert [r["name"] for r in rep.exponents_rows] == ["z"]
    assert rep.skipped == {"x": "its error exceeds its value", "y": "its error could not be estimated",
                           "w": "its error is zero: nothing to estimate it from"}
    # the would-be value only in the JSON's choices, never in the table
    assert rep.choices["not_measured"]["x"]["value"] == 0.5 and rep.choices["not_measured"]["x"]["err"] == 0.96
    md = summary_markdown(rep)
    assert "| x " not in md and "0.96" not in md and "| z " in md
    assert rep.get("x") is None and rep.quote("x") == "x not measured" and rep.quote("z") == "z = 0.50 ± 0.20"


def test_every_row_of_a_pipeline_is_a_measurement(fake_run_arrays):
    rep = analyze_runs([_rundata(d) for d in fake_run_arrays], OPTS)
    ex = rep.exponents
    assert len(ex) > 10
    assert np.isfinite(ex.value).all() and np.isfinite(ex.err).all()
    assert ((ex.err > 0) & (ex.err <= ex.value.abs())).all()


# ---- rule 1: d_f and the collapse need three sizes spanning a factor of 4 ----------------

def test_d_f_from_three_sizes_spanning_a_factor_of_4_is_measured():
    rep = analyze_runs(_runs((100, 200, 400)), OPTS)
    ex = rep.exponents.set_index("name")
    assert {"d_f", "tau_collapse", "d_f_collapse"} <= set(ex.index)
    assert rep.choices["finite_size"] == {"v": 0.001, "n_cells": [100, 200, 400],
                                          "rule": "3 sizes spanning a factor of 4 at the slowest speed"}
    assert "d_f" not in rep.skipped
    assert any(ln.get_gid() == "quote:d_f" for ax in rep.figures["finite_size"].axes for ln in ax.lines)


@pytest.mark.parametrize("sizes, why", [
    ((100, 200), "2 sizes (N = 100, 200) at v = 0.001; needs 3 or more spanning a factor of 4"),
    ((100, 200, 300), "3 sizes (N = 100, 200, 300) at v = 0.001; needs 3 or more spanning a factor of 4"),
])
def test_d_f_from_too_few_sizes_is_not_measured(sizes, why):
    rep = analyze_runs(_runs(sizes), OPTS)
    assert not {"d_f", "tau_collapse", "d_f_collapse"} & set(rep.exponents.name)
    assert rep.skipped["d_f"] == rep.skipped["tau_collapse"] == rep.skipped["d_f_collapse"] == why
    assert f"d_f, tau_collapse, d_f_collapse: {why}" in not_measured_text(rep)
    # the moment ratios of the sizes there are are drawn, without a fit and without a d_f
    fig = rep.figures["finite_size"]
    gids = {ln.get_gid() for ax in fig.axes for ln in ax.lines}
    assert "quote:d_f" not in gids and "quote:tau_collapse,d_f_collapse" not in gids
    assert "d_f not measured" in fig.axes[0].get_title()
    # and no relation that needs d_f is evaluated: no beta = -11.5 ± 150
    t = rep.tables["scaling_relations"].set_index("quantity")
    for q in ("z", "tau", "beta", "nu"):
        assert t.loc[q, "status"].startswith("not evaluated: ") and "d_f not measured" in t.loc[q, "status"]
        assert not np.isfinite(t.loc[q, "predicted"])
    assert "nu_beta_fixed" not in set(rep.exponents.name)


def _quasistatic(n_cells, seed, n_steps=1500, kappa=0.01, delta=0.04):
    """A fake quasistatic run: load steps of delta, an elastic rise to F_top, then drops of
    power-law sizes (cutoff 2 N^0.6) at a third of the steps."""
    from vertexflow.analysis.synthetic import sample_power_law

    rng = np.random.default_rng(seed)
    top = 0.1 + 0.05 * n_cells ** (-0.4)
    D = delta * np.arange(1, n_steps + 1)
    S = sample_power_law(1.5, n_steps, 1.0, cutoff=2.0 * n_cells ** 0.6, rng=rng)
    drop = (rng.random(n_steps) < 0.35) & (kappa * D > top)
    F_before = np.minimum(kappa * D, top + 0.002 * rng.random(n_steps))
    F_after = np.where(drop, F_before - S * kappa / n_cells, F_before)
    steps = pd.DataFrame({"D": D, "F_before": F_before, "F_after": F_after, "n_t1": drop.astype(float),
                          "relax_time": np.where(drop, 2 * S ** 0.6, 1.0)})
    return RunData(n_cells=n_cells, kappa=kappa, v=0.0, time=np.cumsum(steps.relax_time.values), F=F_after, vt=D,
                   load_steps=steps, l_T1=0.002, label=f"qs{n_cells}-{seed}")


def test_d_f_comes_from_the_quasistatic_runs_only_when_their_sizes_qualify():
    driven = _runs((100, 200, 400))
    rep = analyze_runs(driven + [_quasistatic(100, 1), _quasistatic(200, 2)], OPTS)
    fss = rep.choices["finite_size"]
    assert fss["v"] == 0.001 and fss["n_cells"] == [100, 200, 400]
    assert fss["rule"] == ("3 sizes spanning a factor of 4 at the slowest driven speed (only 2 sizes (N = 100, 200) "
                           "at v = 0 (quasistatic))")
    assert "d_f" in set(rep.exponents.name)
    rep = analyze_runs(driven + [_quasistatic(n, k) for k, n in enumerate((100, 200, 400))], OPTS)
    assert rep.choices["finite_size"]["v"] == 0.0


# ---- rule 3: the scaling relations -----------------------------------------------------------

def test_a_relation_is_evaluated_only_when_all_its_inputs_are_measured():
    t = ScalingRelations(tau=(1.43, 0.03), theta=(0.26, 0.02), z_over_df=(0.63, 0.02),
                         beta=(0.36, 0.16)).run().results.table.set_index("quantity")
    assert list(t.index) == ["z", "tau", "beta", "nu"]
    assert (t.status == ["not evaluated: d_f not measured"] * 4).all()
    assert t.predicted.isna().all()
    # an input with an error that is not finite is not measured either
    t = ScalingRelations(theta=(0.26, math.nan), d_f=(1.2, 0.05)).run().results.table.set_index("quantity")
    assert t.loc["tau", "status"] == "not evaluated: theta not measured"
    assert t.loc["nu", "status"] == "evaluated" and t.loc["nu", "predicted"] == pytest.approx(1.25)


def test_two_sides_that_disagree_say_so_in_words():
    sr = ScalingRelations(tau=(1.30, 0.005), theta=(0.5, 0.005), d_f=(1.2, 0.005)).run()
    t = sr.results.table.set_index("quantity")
    dev = t.loc["tau", "deviation_sigma"]
    assert dev > 10 and t.loc["tau", "verdict"] == f"violated: {dev:.0f} sigma"
    assert f"violated: {dev:.0f} sigma" in sr.to_markdown()
    ok = ScalingRelations(tau=(1.44, 0.03), theta=(0.5, 0.02), d_f=(1.2, 0.03)).run().results.table
    assert ok.set_index("quantity").loc["tau", "verdict"].startswith("consistent: ")
    assert ok.set_index("quantity").loc["nu", "verdict"] == "no direct measurement"


# ---- rule 4: theta ------------------------------------------------------------------------

def test_theta_with_less_than_a_decade_above_the_t1_floor_is_not_measured():
    # l_T1 = 0.04: the floor 2 t1_ratio l_T1 = 0.1 is less than a decade below the median (~0.6)
    runs = [_rundata({**make_fake_run(n, 0.001, seed=k, n_events=300), "l_T1": 0.04})
            for k, n in enumerate((100, 200, 400))]
    rep = analyze_runs(runs, OPTS)
    assert "less than 1 decade" in rep.choices["pseudogap_window_rule"]
    assert not {"theta", "theta_mle"} & set(rep.exponents.name)
    why = rep.skipped["theta"]
    assert why.startswith("less than 1 decade of C(l) between the T1 floor 2 t1_ratio l_T1 = 0.1 and the median")
    assert rep.skipped["theta_mle"] == why and "theta" in rep.choices["not_measured"]
    t = rep.tables["scaling_relations"].set_index("quantity")
    assert t.loc["tau", "status"] == "not evaluated: theta not measured"


def test_theta_is_measured_with_its_spread_over_windows_in_its_error():
    rep = analyze_runs(_runs((100, 200, 400), n_events=300), OPTS)
    row = rep.exponents.set_index("name").loc["theta"]
    boot = rep.objects["pseudogap"].results.theta_err
    spread = rep.choices["theta_window_spread"]
    assert np.isfinite(spread) and spread > 0
    assert row.err == pytest.approx(math.hypot(boot, spread))
    assert "spread over fit windows, in quadrature" in row.method and f"bootstrap {round_error(boot)}" in row.notes


# ---- rule 6: estimators that disagree ------------------------------------------------------

def test_disagreeing_estimators_are_flagged_in_both_rows_and_the_text():
    rep = Report()
    rep.add("tau", 1.43, 0.03, "MLE")
    rep.add("tau_collapse", 1.74, 0.10, "collapse")
    rep.add("d_f", 1.20, 0.10, "moments")
    rep.add("d_f_collapse", 1.30, 0.10, "collapse")  # 0.7 combined errors: no flag
    _estimator_agreement(rep)
    notes = rep.exponents.set_index("name").notes
    n = sigma_apart((1.43, 0.03), (1.74, 0.10))
    assert notes["tau"] == f"differs from tau_collapse by {n:.1f} combined errors; the headline uses tau"
    assert notes["tau_collapse"] == f"differs from tau by {n:.1f} combined errors; the headline uses tau"
    assert notes["d_f"] == "" and notes["d_f_collapse"] == ""
    (text,) = rep.choices["disagreements"]
    assert text.startswith("tau = 1.43 ± 0.03 and tau (collapse) = 1.74 ± 0.10 differ by 3.0 combined errors: "
                           "the headline is tau, the maximum-likelihood fit")
    assert text in choices_text(rep)


# ---- rule 7: choices in the open, and one number in the figure and the table ----------------

def test_how_the_numbers_were_chosen():
    rep = Report()
    rep.choices.update(dt_sample_rule="fallback: 4 recording intervals", dt_sample=2.0, xmin=0.23, xmin_rule="ks",
                       reference_group={"n_cells": 200, "v": 0.001, "n_runs": 3}, reference_runs=["a", "b", "c"],
                       steady_state={"a": {"rule": "2 <F>_late / kappa"}, "b": {"rule": "fallback: last fifth"}})
    text = " ".join(choices_text(rep, censored=[("b", 31.25)]))
    assert "**The delta_t scan found no delta_t that neither splits nor merges avalanches" in text
    assert "falls back to 4 recording intervals, 2**" in text
    assert "xmin = 0.23 (the Kolmogorov-Smirnov choice)" in text
    assert "The steady state of 1 of 2 runs is their last fifth (b)" in text
    assert "1 run tore and enters up to its tear, censored (b up to v t = 31.2); 1 of them in the reference group" in text
    rep.choices.update(dt_sample_rule="scan recommended", dt_scan={"split_limit": 1.0, "merge_limit": 8.0})
    text = " ".join(choices_text(rep))
    assert "delta_t = 2, the delta_t scan's recommendation (split up to 1, merged from 8)" in text
    assert "falls back" not in text and "tore" not in text


def test_the_figures_quote_the_numbers_of_the_table(tmp_path):
    rep = analyze_runs(_runs((100, 200, 400), n_events=300), OPTS)
    z = next(r for r in rep.exponents_rows if r["name"] == "z_over_df")
    z["value"] += 0.01  # as the time-stepping section's substitution would
    rep.write(tmp_path, formats=("png",))
    quoted = {ln.get_gid(): ln.get_label() for f in rep.figures.values() for ax in f.axes for ln in ax.lines
              if (ln.get_gid() or "").startswith("quote:")}
    assert quoted["quote:z_over_df"] == f"z/d_f = {round_to_error(z['value'], z['err'])}"
    assert quoted["quote:tau"] == rep.quote("tau") and quoted["quote:d_f"] == rep.quote("d_f")
    assert quoted["quote:theta"] == rep.quote("theta")
    md = (tmp_path / "exponents.md").read_text()
    assert round_to_error(z["value"], z["err"]) in md and "How the numbers were chosen: " in md


# ---- rule 9 and the study's report: one answer, through digests ------------------------------

def _fake_study(root: Path, specs, torn: str | None = None):
    """A study directory of fake runs: study.toml, and per run config.toml, status.toml and a
    duck-typed run object (returned by name) for a monkeypatched ``vertexflow.open_run``."""
    from vertexflow.study import sweep as sw
    from vertexflow.runs.io import write_toml

    from tests.analysis.test_report_cli import _fake_run_object

    objs, names = {}, []
    for n, v, seed in specs:
        name = f"N{n}-v{v:g}-seed{seed}"
        d = make_fake_run(n, v, seed=seed, n_events=400)
        status = {"finished": True, "state": "finished", "wall_seconds": 1.0}
        if name == torn:
            status = {"finished": False, "state": "unstable", "cause": "torn", "time": float(d["time"][-1]) + 300.0,
                      "reason": "UnstableError: ... the tissue tore", "wall_seconds": 1.0}
        obj = _fake_run_object(d, status=status)
        obj.config.update(polarity_transport="corotate", conventions="model")
        obj.snapshot_times = np.zeros(0)
        path = sw.run_dir(root, name)
        path.mkdir(parents=True)
        write_toml(path / "config.toml", {"config": obj.config})
        write_toml(path / "status.toml", {"status": status})
        obj.path = path
        objs[name] = obj
        names.append(name)
    write_toml(root / sw.INDEX_FILE, {"study": {"name": "fake"}, "runs": [{"name": x} for x in names]})
    return objs, names


def test_analyze_and_report_agree_on_tau_with_a_torn_run(tmp_path, monkeypatch):
    import vertexflow as vf
    from typer.testing import CliRunner

    from vertexflow.study import reproduce as st
    from vertexflow.study import sweep as sw
    from vertexflow.cli import app

    specs = [(100, 0.001, 1), (100, 0.001, 2), (200, 0.001, 3), (200, 0.001, 4)]
    root = tmp_path / "study"
    objs, names = _fake_study(root, specs, torn="N200-v0.001-seed4")
    monkeypatch.setattr(vf, "open_run", lambda p: objs[Path(p).name])
    res = CliRunner().invoke(app, ["report", str(root)])
    assert res.exit_code == 0, res.output
    summary = json.loads((root / st.REPORT_DIR / "summary.json").read_text())
    (label,) = summary["groups"]
    ex = summary["groups"][label]["exponents"]
    md = (root / "report.md").read_text()
    assert "| N200-v0.001-seed4 | torn |" in md and "1 run tore and enters up to its tear, censored" in md
    # a two-size study: d_f is not measured, and the report and the terminal say why
    why = "2 sizes (N = 100, 200) at v = 0.001; needs 3 or more spanning a factor of 4"
    assert "d_f" not in ex and f"* d_f, tau_collapse, d_f_collapse: {why}" in md
    assert f"d_f not measured ({why})" in res.output
    assert f"tau = {round_to_error(*ex['tau'])}" in res.output and f" {round_to_error(*ex['tau'])} |" in md
    # analyze on the same runs, in the same order: the same tau, the same reasons
    out = tmp_path / "analysis"
    res = CliRunner().invoke(app, ["analyze", *(str(sw.run_dir(root, n)) for n in names), "--out", str(out),
                                   "--formats", "png"])
    assert res.exit_code == 0, res.output
    assert "censored: N200-v0.001-seed4 tore at t = " in res.output
    payload = json.loads((out / "exponents.json").read_text())
    assert [payload["exponents"]["tau"]["value"], payload["exponents"]["tau"]["err"]] == ex["tau"]
    assert {k: [x["value"], x["err"]] for k, x in payload["exponents"].items()} == ex
    assert payload["skipped"]["d_f"] == why
    assert payload["choices"]["censored"][0]["run"].endswith("N200-v0.001-seed4")
    assert f" {round_to_error(*ex['tau'])} |" in res.output  # the terminal rounds to errors too
    # without the censoring (the whole run read as it is) tau differs: the rule matters
    from vertexflow.analysis.report import run_data_from_run

    whole = analyze_runs([run_data_from_run(objs[n], label=n) for n in names], AnalysisOptions(n_boot=200))
    assert whole.get("tau") != tuple(ex["tau"])

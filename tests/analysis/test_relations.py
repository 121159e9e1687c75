"""ScalingRelations: formulas, linear error propagation against Monte Carlo, markdown."""

import numpy as np
import pytest

from vertexflow.analysis import ScalingRelations


def test_relation_values():
    r = ScalingRelations(theta=(0.5, 0.0), d_f=(1.2, 0.0), z=(1.1, 0.0)).run().results.table
    t = r.set_index("quantity")
    assert t.loc["tau", "predicted"] == pytest.approx(2 - (0.5 / 1.5) * 2 / 1.2)
    assert t.loc["beta", "predicted"] == pytest.approx(1 + 1.1 / 0.8)
    assert t.loc["nu", "predicted"] == pytest.approx(1 / 0.8)
    assert "z" not in t.index  # measured directly, nothing to derive


def test_linear_propagation_matches_monte_carlo_for_small_errors():
    sr = ScalingRelations(tau=(1.4, 0.02), theta=(0.5, 0.01), d_f=(1.2, 0.005),
                          z_over_df=(0.6, 0.003), beta=(2.0, 0.1), nu=(1.25, 0.05),
                          n_mc=40000, seed=1).run()
    t = sr.results.table
    assert list(t.quantity) == ["z", "tau", "beta", "nu"]
    np.testing.assert_allclose(t.predicted_err_mc, t.predicted_err_linear, rtol=0.03)
    # analytic check of one gradient: dnu/dd_f = 1/(d - d_f)^2
    nu = t.set_index("quantity").loc["nu"]
    assert nu.predicted_err_linear == pytest.approx(0.005 / 0.8**2, rel=1e-6)


def test_correlated_inputs_from_bootstrap_samples():
    rng = np.random.default_rng(0)
    cov = np.array([[0.03**2, -0.8 * 0.03 * 0.02], [-0.8 * 0.03 * 0.02, 0.02**2]])
    s = rng.multivariate_normal([1.2, 0.6], cov, size=20000)
    d_f, zd = s[:, 0], s[:, 1]
    kw = dict(d_f=(1.2, d_f.std()), z_over_df=(0.6, zd.std()))
    corr = ScalingRelations(**kw, samples={"d_f": d_f, "z_over_df": zd}).run().results.table
    indep = ScalingRelations(**kw).run().results.table
    viacov = ScalingRelations(**kw, cov={("d_f", "z_over_df"): float(np.cov(d_f, zd)[0, 1])}
                              ).run().results.table
    z_c, z_i, z_v = (x.set_index("quantity").loc["z"] for x in (corr, indep, viacov))
    assert z_c.mc_method == "bootstrap samples" and z_i.mc_method == "gaussian"
    # z = (z/d_f) d_f: anticorrelation makes the error much smaller than if independent
    assert z_c.predicted_err_mc < 0.6 * z_i.predicted_err_mc
    assert z_c.predicted_err_linear == pytest.approx(z_c.predicted_err_mc, rel=0.05)
    assert z_v.predicted_err_linear == pytest.approx(z_c.predicted_err_linear, rel=1e-9)
    assert z_v.predicted_err_mc == pytest.approx(z_c.predicted_err_mc, rel=0.05)
    # direct evaluation of the error of the product from the samples
    assert z_c.predicted_err_mc == pytest.approx(np.std(d_f * zd, ddof=1), rel=1e-9)


def test_nonlinear_regime_skew_and_consistency_flag():
    sr = ScalingRelations(d_f=(1.8, 0.05), nu=(4.0, 0.5), n_mc=40000).run()
    nu = sr.results.table.set_index("quantity").loc["nu"]
    assert nu.predicted == pytest.approx(5.0)
    assert nu.mc_hi - nu.mc_median > 1.3 * (nu.mc_median - nu.mc_lo)  # 1/(d - d_f) skewed
    assert nu.predicted_err_mc > nu.predicted_err_linear
    assert nu.deviation_sigma == pytest.approx(1.0 / np.hypot(0.5, 1.25), rel=1e-6)
    assert nu.consistent


def test_markdown_table():
    sr = ScalingRelations(tau=(1.3, 0.02), theta=(0.5, 0.05), d_f=(1.2, 0.05)).run()
    md = sr.to_markdown()
    lines = md.strip().splitlines()
    assert len(lines) == 2 + 4  # header, rule, and every relation: z, tau, beta, nu
    assert lines[0].startswith("| quantity")
    assert set(lines[1].replace("|", "").replace(" ", "")) <= set("-:")
    tau_row = next(l for l in lines if l.startswith("| tau"))
    # rounded to their errors: 1.4444 ± 0.0437 and 1.3 ± 0.02
    assert "1.44 ± 0.04" in tau_row and "1.300 ± 0.020" in tau_row
    assert " 1.44 [1.40, 1.49] |" in tau_row
    # 0.144 apart, 0.048 combined: just beyond 3 sigma, which the row says in words
    assert tau_row.rstrip(" |").endswith("violated: 3.0 sigma")
    z_row = next(l for l in lines if l.startswith("| z "))
    assert "not evaluated: z_over_df not measured" in z_row
    assert all(l.count("|") == lines[0].count("|") for l in lines)
    sr.plot()

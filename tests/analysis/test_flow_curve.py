"""FlowCurve on synthetic Herschel–Bulkley data with known beta and F_c(N)."""

import numpy as np
import pytest

from vertexflow.analysis import FlowCurve
from vertexflow.analysis.synthetic import herschel_bulkley

NS = np.array([100, 200, 400, 800])
V = np.geomspace(1e-4, 1e-1, 8)


def _data(beta=1.6, nu=1.5, A=1.0, err=2e-5, seed=0, Ns=NS, fc_inf=0.1, fc_amp=0.05, scale=1.0):
    rng = np.random.default_rng(seed)
    Fc = fc_inf + fc_amp * Ns ** (-1.0 / (2 * nu))
    vv, nn = np.meshgrid(V, Ns)
    fc = np.meshgrid(V, Fc)[1]
    F = fc + scale * (herschel_bulkley(vv, fc, A, beta) - fc)
    e = np.full(F.size, err)
    return vv.ravel(), F.ravel() + e * rng.standard_normal(F.size), e, nn.ravel(), Fc


def test_beta_and_critical_forces_recovered():
    pulls_b, pulls_nu = [], []
    for seed in range(6):
        v, F, e, n, Fc = _data(seed=seed)
        r = FlowCurve(v, F, e, n).run().results
        pulls_b.append((r.beta - 1.6) / r.beta_err)
        pulls_nu.append((r.nu - 1.5) / r.nu_err)
        fc_pull = np.array([(r.F_c[N] - fc) / r.F_c_err[N] for N, fc in zip(NS, Fc)])
        assert np.all(np.abs(fc_pull) < 4)
        assert abs(r.F_c_inf - 0.1) < 4 * r.F_c_inf_err
        assert r.A == pytest.approx(1.0, abs=4 * r.A_err)
        assert r.dof == len(F) - len(NS) - 2
    assert np.sum(np.abs(pulls_b) < 2) >= 5
    assert np.sum(np.abs(pulls_nu) < 2) >= 5
    assert r.nu_err_mc == pytest.approx(r.nu_err, rel=0.3)


def test_bootstrap_errors_agree_with_covariance():
    v, F, e, n, _ = _data(seed=11)
    cov = FlowCurve(v, F, e, n).run().results
    boot = FlowCurve(v, F, e, n, errors="bootstrap", n_boot=150).run().results
    assert boot.beta == cov.beta
    assert boot.beta_err == pytest.approx(cov.beta_err, rel=0.25)
    assert boot.F_c_err[400] == pytest.approx(cov.F_c_err[400], rel=0.25)


def test_beta_fixed():
    v, F, e, n, Fc = _data(seed=2)
    right = FlowCurve(v, F, e, n, beta=1.6).run().results
    wrong = FlowCurve(v, F, e, n, beta=2.0).run().results
    assert right.beta == 1.6 and right.beta_err == 0.0 and right.beta_fixed
    assert right.dof == len(F) - len(NS) - 1
    assert right.chi2 / right.dof < 2.0
    assert wrong.chi2 > 100 * right.chi2
    for N, fc in zip(NS, Fc):
        assert abs(right.F_c[N] - fc) < 4 * right.F_c_err[N]


def test_tiny_variations_in_float64():
    # F_c ~ 0.1 with differences ~1e-8 and a flow part ~1e-6: centring keeps the digits
    v, F, e, n, Fc = _data(seed=3, err=1e-11, fc_amp=1e-7, scale=1e-6)
    r = FlowCurve(v, F, e, n).run().results
    assert abs(r.beta - 1.6) < 4 * r.beta_err and r.beta_err < 0.01
    for N, fc in zip(NS, Fc):
        assert abs(r.F_c[N] - fc) < 4 * r.F_c_err[N]
        assert r.F_c_err[N] < 1e-10
    assert abs(r.nu - 1.5) < 4 * r.nu_err


def test_two_sizes_no_finite_size_fit_and_plots():
    v, F, e, n, _ = _data(Ns=NS[:2])
    fc = FlowCurve(v, F, e, n).run()
    assert not hasattr(fc.results, "nu")
    assert len(fc.results.F_c) == 2
    assert fc.plot().get_xscale() == "log"
    fc.plot_fss()
    v, F, e, n, _ = _data(Ns=NS[:3])
    three = FlowCurve(v, F, e, n).run()
    assert np.isfinite(three.results.nu)  # three sizes: exactly determined
    three.plot_fss()


def test_a_quasistatic_point_at_v_0_measures_f_c_and_the_approach_gives_beta():
    # One size, three slow speeds and the quasistatic limit, as the N = 200 experiment has
    # (docs/quasistatic.md): <F> = F_c + (v/A)^(1/beta) with beta = 1.2, errors of 1 %.
    beta, A, fc = 1.2, 1.0, 0.12
    v = np.array([0.0, 3e-4, 1e-3, 3e-3])
    pulls, errs = [], []
    for seed in range(40):
        rng = np.random.default_rng(seed)
        F = fc + (v / A) ** (1 / beta)
        e = np.full(4, 0.1 * (1e-3 / A) ** (1 / beta))
        F = F + e * rng.standard_normal(4)
        r = FlowCurve(v, F, e, 200).run().results
        assert r.dof == 1
        pulls.append((r.beta - beta) / r.beta_err)
        # The v = 0 point pins F_c to itself within its error, and the fit cannot do better.
        assert abs(r.F_c[200] - F[0]) < 3 * e[0]
        errs.append(r.F_c_err[200] / e[0])
    pulls = np.abs(pulls)
    assert np.sum(pulls < 2) >= 34, pulls
    assert 0.5 < np.median(errs) <= 1.0 + 1e-9
    # Without the quasistatic point three speeds leave F_c, A and beta no freedom to test.
    no_qs = FlowCurve(v[1:], F[1:], e[1:], 200).run().results
    assert no_qs.dof == 0
    with pytest.raises(ValueError, match="at least one driven speed"):
        FlowCurve([0.0], [0.1], [0.01], 200)
    with pytest.raises(ValueError, match="v must be >= 0"):
        FlowCurve([-1e-3, 1e-3], [0.1, 0.2], [0.01, 0.01], 200)
    ax = FlowCurve(v, F, e, 200).run().plot()
    assert len(ax.lines) >= 1

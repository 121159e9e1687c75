"""Finite-size scaling on sizes with a cutoff S_c ∝ N^(d_f/2) of known d_f."""

import numpy as np
import pytest
from scipy.integrate import quad

from vertexflow.analysis import FiniteSizeScaling
from vertexflow.analysis.synthetic import sample_power_law

NS = (100, 200, 400, 800, 1600)


def _data(tau, d_f, seed, n=10000, c0=2.0):
    return {N: sample_power_law(tau, n, 1.0, cutoff=c0 * N ** (d_f / 2), rng=1000 * seed + N)
            for N in NS}


@pytest.mark.parametrize("tau,d_f", [(1.3, 1.0), (1.5, 1.5), (1.3, 1.4)])
def test_d_f_recovered_within_errors(tau, d_f):
    pulls, ests = [], []
    for seed in range(8):
        r = FiniteSizeScaling(_data(tau, d_f, seed), n_boot=100, seed=seed).run().results
        pulls.append((r.d_f - d_f) / r.d_f_err)
        ests.append(r.d_f)
        assert 0.02 < r.d_f_err < 0.2
    pulls = np.abs(pulls)
    assert np.sum(pulls < 2) >= 5
    assert np.sum(pulls < 3) >= 7
    assert np.mean(ests) == pytest.approx(d_f, abs=0.06)


def test_cutoff_value_and_moment_ratios():
    tau, d_f = 1.4, 1.2
    r = FiniteSizeScaling(_data(tau, d_f, 3, n=20000), n_boot=100).run().results
    # exact moments of p(S) ∝ S^-tau exp(-S/s) on [1, inf); (m + 1 - tau) s when s >> 1
    s = 2.0 * np.asarray(NS) ** (d_f / 2)

    def moment(k, c):
        return quad(lambda x: x ** (k - tau) * np.exp(-x / c), 1.0, np.inf, limit=200)[0]

    for m in (1, 2, 3):
        g = r.ratios[r.ratios.m == m]
        exact = np.array([moment(m + 1, c) / moment(m, c) for c in s])
        pull = (g.ratio.to_numpy() - exact) / g.ratio_err.to_numpy()
        assert np.all(np.abs(pull) < 3.5), (m, pull)
    np.testing.assert_allclose(r.S_c, r.ratios[r.ratios.m == 2].ratio)
    for row in r.d_f_by_moment.itertuples():
        assert abs(row.d_f - d_f) < 3 * row.d_f_err


def test_collapse_quality_and_optimised_collapse():
    tau, d_f = 1.3, 1.0
    fss = FiniteSizeScaling(_data(tau, d_f, 0, n=20000), n_boot=20).run()
    q_true = fss.collapse_quality(tau, d_f)
    assert q_true < 3.0
    assert fss.collapse_quality(tau + 0.15, d_f) > 3 * q_true
    assert fss.collapse_quality(tau, d_f + 0.3) > 3 * q_true
    assert fss.collapse_quality(tau, 40.0) == np.inf  # curves shifted apart: no overlap left
    r = fss.optimise_collapse(tau0=1.5, d_f0=1.3).results
    assert r.collapse_tau == pytest.approx(tau, abs=0.05)
    assert r.collapse_d_f == pytest.approx(d_f, abs=0.05)
    assert r.collapse_err_method == "curvature" and r.collapse_tau_err > 0
    # normalising each P(S) to 1 instead leaves the S_c^(1-tau) correction in: tau biased
    plain = FiniteSizeScaling(fss.sizes, n_boot=0, norm_window=None).run()
    assert plain.optimise_collapse(tau0=1.5, d_f0=1.3).results.collapse_tau > tau + 0.1


def test_collapse_bootstrap_errors_and_plots():
    fss = FiniteSizeScaling(_data(1.5, 1.5, 1, n=5000), n_boot=20).run()
    r = fss.optimise_collapse(n_boot=5, seed=1).results
    assert r.collapse_err_method == "bootstrap"
    assert 0 < r.collapse_tau_err < 0.1 and 0 < r.collapse_d_f_err < 0.3
    ax = fss.plot()
    assert len([ln for ln in ax.lines if ln.get_label().startswith("N=")]) == len(NS)
    # the legend quotes the collapse's estimates rounded to their errors, marked for the report
    (q,) = [ln for ln in ax.lines if (ln.get_gid() or "").startswith("quote:")]
    assert q.get_gid() == "quote:tau_collapse,d_f_collapse" and " ± " in q.get_label()
    assert fss.plot_cutoff().get_yscale() == "log"


def test_needs_two_sizes():
    with pytest.raises(ValueError):
        FiniteSizeScaling({100: np.ones(10)})


def test_a_collapse_whose_curves_never_overlap_is_not_measured():
    # Twenty avalanches per size fill too few bins for any (tau, d_f) to overlap the curves in
    # five points: the optimiser never leaves its start, and that start is no estimate.
    data = {N: sample_power_law(1.4, 20, 1.0, cutoff=2.0 * N ** 0.6, rng=N) for N in (100, 150)}
    fss = FiniteSizeScaling(data, n_boot=10).run()
    assert all(fss.collapse_quality(t, d) == np.inf for t in (1.2, 1.4, 1.6) for d in (0.5, 1.0, 2.0))
    r = fss.optimise_collapse(tau0=1.4, d_f0=1.2).results
    assert np.isnan(r.collapse_tau) and np.isnan(r.collapse_d_f) and np.isnan(r.collapse_tau_err)
    assert r.collapse_err_method.startswith("not measured")

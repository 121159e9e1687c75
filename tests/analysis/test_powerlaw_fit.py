"""PowerLawFit on samples with known exponents."""

import math

import numpy as np
import pytest

from vertexflow.analysis import PowerLawFit
from vertexflow.analysis.synthetic import sample_power_law

TAUS = [1.1, 1.3, 1.5, 1.8, 2.0]


def test_tau_within_error_bar_in_most_seeds():
    within1 = within2 = total = 0
    for tau in TAUS:
        for seed in range(10):
            s = sample_power_law(tau, 2000, xmin=1.0, rng=seed)
            r = PowerLawFit(s, xmin=1.0, n_boot=100, compare=False, seed=seed).run().results
            dev = abs(r.tau - tau) / r.tau_err
            within1 += dev < 1
            within2 += dev < 2
            total += 1
    # Gaussian expectation 68 % and 95 %
    assert within1 / total >= 0.55
    assert within2 / total >= 0.88


def test_error_bar_shrinks_like_inverse_sqrt_n():
    errs = {}
    for n in (500, 2000, 8000):
        e = []
        for seed in range(5):
            s = sample_power_law(1.5, n, xmin=1.0, rng=100 + seed)
            e.append(PowerLawFit(s, xmin=1.0, n_boot=200, compare=False, seed=seed).run().results.tau_err)
        errs[n] = np.mean(e)
    assert errs[500] / errs[2000] == pytest.approx(2.0, rel=0.2)
    assert errs[2000] / errs[8000] == pytest.approx(2.0, rel=0.2)
    # and agrees with the analytic (tau - 1)/sqrt(n)
    assert errs[2000] == pytest.approx(0.5 / math.sqrt(2000), rel=0.15)


@pytest.mark.parametrize("tau", [1.2, 1.5, 1.8])
def test_exponential_cutoff_tau_from_cutoff_fit(tau):
    hits = 0
    for seed in range(4):
        s = sample_power_law(tau, 5000, xmin=1.0, cutoff=300.0, rng=seed)
        r = PowerLawFit(s, xmin=1.0, n_boot=20, seed=seed).run().results
        hits += abs(r.truncated_tau - tau) < 2 * r.truncated_tau_err
        assert r.p_truncated < 1e-3  # cutoff detected
        assert 1.0 / r.truncated_lambda == pytest.approx(300.0, rel=0.35)
        # the pure power law fit over the whole range is biased upward by the cutoff
        assert r.tau > tau
    assert hits >= 3


@pytest.mark.parametrize("tau", [1.1, 1.5, 2.0])
def test_upper_cutoff_is_honoured(tau):
    within = 0
    for seed in range(6):
        s = sample_power_law(tau, 3000, xmin=1.0, xmax=100.0, rng=seed)
        r = PowerLawFit(s, xmin=1.0, xmax=100.0, n_boot=100, compare=False, seed=seed).run().results
        within += abs(r.tau - tau) < 2 * r.tau_err
        assert r.n_tail == 3000
    assert within >= 5
    # ignoring the bound biases tau downward for tau near 1 (fewer big events than expected)
    s = sample_power_law(1.1, 20000, xmin=1.0, xmax=100.0, rng=7)
    free = PowerLawFit(s, xmin=1.0, n_boot=0, compare=False).run().results.tau
    bound = PowerLawFit(s, xmin=1.0, xmax=100.0, n_boot=0, compare=False).run().results.tau
    assert bound == pytest.approx(1.1, abs=0.03)
    assert free > 1.3


def test_xmin_by_ks_finds_start_of_power_law():
    xmins = []
    for seed in range(5):
        rng = np.random.default_rng(seed)
        tail = sample_power_law(1.6, 4000, xmin=10.0, rng=rng)
        body = rng.uniform(1.0, 10.0, 3000)  # not a power law below 10
        r = PowerLawFit(np.concatenate([body, tail]), n_boot=50, compare=False).run().results
        xmins.append(r.xmin)
        assert r.xmin > 9.5  # never reaches into the uniform body
        assert abs(r.tau - 1.6) < 3 * r.tau_err
    # KS is noisy upward (seed 3 picks ~40, as the powerlaw package does), the median is not
    assert 10.0 <= np.median(xmins) < 20.0


def test_xmin_matches_powerlaw_package():
    powerlaw = pytest.importorskip("powerlaw")
    rng = np.random.default_rng(0)
    x = np.concatenate([rng.uniform(1.0, 10.0, 1000), sample_power_law(1.6, 2000, 10.0, rng=rng)])
    # every unique value a candidate; the package's search is limited to [5, 30] for speed
    ours = PowerLawFit(x, n_boot=0, compare=False, max_candidates=5000).run().results.xmin
    theirs = powerlaw.Fit(x, verbose=False, xmin=(5.0, 30.0)).xmin
    assert ours == pytest.approx(theirs, rel=0.05)


def test_comparisons_on_pure_power_law():
    s = sample_power_law(1.5, 4000, xmin=1.0, rng=11)
    r = PowerLawFit(s, xmin=1.0, n_boot=10).run().results
    assert r.llr_exponential > 0 and r.p_exponential < 1e-3
    assert r.llr_truncated <= 0 and r.p_truncated > 0.05
    assert list(r.comparison.alternative) == ["exponential", "truncated_power_law"]


def test_agrees_with_powerlaw_package():
    powerlaw = pytest.importorskip("powerlaw")
    s = sample_power_law(1.7, 3000, xmin=2.0, rng=3)
    ours = PowerLawFit(s, xmin=2.0, n_boot=0, compare=False).run().results.tau
    theirs = powerlaw.Fit(s, xmin=2.0, verbose=False).power_law.alpha
    assert ours == pytest.approx(theirs, rel=1e-10)


def test_plot_returns_axis():
    s = sample_power_law(1.5, 1000, xmin=1.0, cutoff=100.0, rng=1)
    fit = PowerLawFit(s, xmin=1.0, n_boot=10).run()
    ax = fit.plot()
    assert ax.get_xscale() == "log" and len(ax.lines) >= 2

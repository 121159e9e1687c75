"""DurationScaling on T = c S^a with noise."""

import numpy as np
import pytest

from vertexflow.analysis import DurationScaling
from vertexflow.analysis.synthetic import sample_power_law


@pytest.mark.parametrize("a", [0.5, 0.8, 1.2])
def test_exponent_recovered(a):
    pulls = []
    for seed in range(6):
        rng = np.random.default_rng(seed)
        S = sample_power_law(1.4, 5000, 1.0, xmax=1e5, rng=rng)
        T = 3.0 * S**a * rng.lognormal(0.0, 0.4, S.size)
        r = DurationScaling(S, T, n_boot=100, seed=seed).run().results
        pulls.append((r.z_over_df - a) / r.z_over_df_err)
        assert abs(r.z_over_df - a) < 0.05
        assert r.z_over_df_err < 0.03
    assert np.sum(np.abs(pulls) < 2) >= 5
    # mean of a lognormal: c exp(sigma^2/2)
    assert r.prefactor == pytest.approx(3.0 * np.exp(0.08), rel=0.2)


def test_error_shrinks_with_sample_size():
    errs = []
    for n in (1000, 16000):
        rng = np.random.default_rng(2)
        S = 10 ** rng.uniform(0, 4, n)
        T = S**0.7 * rng.lognormal(0, 0.5, n)
        errs.append(DurationScaling(S, T, n_boot=200).run().results.z_over_df_err)
    assert errs[0] / errs[1] == pytest.approx(4.0, rel=0.3)


def test_window_and_quantised_durations():
    rng = np.random.default_rng(4)
    S = sample_power_law(1.3, 20000, 1.0, xmax=1e5, rng=rng)
    dt = 1.0
    T = np.ceil(0.5 * S**0.6 / dt) * dt  # durations come in whole samples
    whole = DurationScaling(S, T, n_boot=50).run().results
    tail = DurationScaling(S, T, smin=100.0, n_boot=50).run().results
    assert abs(tail.z_over_df - 0.6) < 0.02
    assert abs(whole.z_over_df - 0.6) > abs(tail.z_over_df - 0.6)  # small S flattened by dt
    assert tail.bins.s_lo.min() == pytest.approx(100.0)
    ax = DurationScaling(S, T, n_boot=5).run().plot()
    assert ax.get_xscale() == "log"


def test_too_few_points():
    with pytest.raises(ValueError):
        DurationScaling([1, 2, 3], [1, 2, 3]).run()

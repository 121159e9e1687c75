"""Avalanche detection on synthetic sawtooth signals with known drops."""

import numpy as np
import pytest

from vertexflow.analysis import Avalanches, compare_velocities, plot_scan, plot_velocity_check
from vertexflow.analysis.synthetic import sample_power_law, sawtooth

N, KAPPA, R = 100, 0.01, 1e-4  # cells, spring stiffness, loading rate dF/dt
DT_RAW = 0.01


def _signal(pieces, t0=0.0, f0=0.0):
    """Breakpoints from (duration, dF) pieces."""
    tb, fb = [t0], [f0]
    for dur, df in pieces:
        tb.append(tb[-1] + dur)
        fb.append(fb[-1] + df)
    return tb, fb


# two simple drops: 10 -> 11 by 1e-3 and 20 -> 22 by 8e-4, loading at R in between
SIMPLE = [(10, 10 * R), (1, -1e-3), (9, 9 * R), (2, -8e-4), (8, 8 * R)]


@pytest.mark.parametrize("dt", [0.01, 0.1, 0.5, 1.0])
def test_sawtooth_sizes_and_durations_exact(dt):
    t, F = sawtooth(*_signal(SIMPLE), DT_RAW)
    r = Avalanches(t, F, N, KAPPA, dt).run().results
    np.testing.assert_allclose(r.sizes, [N * 1e-3 / KAPPA, N * 8e-4 / KAPPA], rtol=1e-9)
    np.testing.assert_allclose(r.durations, [1.0, 2.0], rtol=1e-9)
    np.testing.assert_allclose(r.starts, [10.0, 20.0], atol=1e-9)
    np.testing.assert_allclose(r.ends, [11.0, 22.0], atol=1e-9)
    assert r.n_avalanches == 2
    assert r.loading_rate == pytest.approx(R, rel=1e-6)


def test_linear_resampling_agrees_on_aligned_grid():
    t, F = sawtooth(*_signal(SIMPLE), DT_RAW)
    a = Avalanches(t, F, N, KAPPA, 0.5, resample="linear").run().results
    np.testing.assert_allclose(a.sizes, [10.0, 8.0], rtol=1e-9)
    # records every 0.07 miss the corners: the two rules then differ, both close to the truth
    t2 = t[::7]
    lin = Avalanches(t2, np.interp(t2, t, F), N, KAPPA, 0.5, resample="linear").run().results
    prev = Avalanches(t2, np.interp(t2, t, F), N, KAPPA, 0.5).run().results
    np.testing.assert_allclose(lin.sizes, [10.0, 8.0], rtol=0.03)
    np.testing.assert_allclose(prev.sizes, [10.0, 8.0], rtol=0.03)
    assert not np.allclose(lin.sizes, prev.sizes, rtol=1e-6)


def test_too_coarse_sampling_merges_two_drops():
    # drops of 8e-4 and 6e-4 separated by half a time unit of loading (rise 5e-5)
    pieces = [(10, 10 * R), (1, -8e-4), (0.5, 0.5 * R), (1, -6e-4), (17.5, 17.5 * R)]
    t, F = sawtooth(*_signal(pieces), DT_RAW)
    fine = Avalanches(t, F, N, KAPPA, 0.1).run().results
    np.testing.assert_allclose(fine.sizes, [8.0, 6.0], rtol=1e-9)
    np.testing.assert_allclose(fine.durations, [1.0, 1.0], rtol=1e-9)
    coarse = Avalanches(t, F, N, KAPPA, 1.0).run().results
    # samples at 10, 11, 12, 13 keep decreasing: one avalanche, observed net drop
    # F(10) - F(13) = 1e-3 - (-3e-4)
    np.testing.assert_allclose(coarse.sizes, [N * 1.3e-3 / KAPPA], rtol=1e-9)
    np.testing.assert_allclose(coarse.durations, [3.0], rtol=1e-9)


def test_too_fine_sampling_splits_a_drop_with_a_plateau():
    # drop 10 -> 11 by 4e-4, plateau 11 -> 11.3, drop 11.3 -> 12.3 by 4e-4
    pieces = [(10, 10 * R), (1, -4e-4), (0.3, 0.0), (1, -4e-4), (17.7, 17.7 * R)]
    t, F = sawtooth(*_signal(pieces), DT_RAW)
    fine = Avalanches(t, F, N, KAPPA, 0.1).run().results
    np.testing.assert_allclose(fine.sizes, [4.0, 4.0], rtol=1e-9)
    np.testing.assert_allclose(fine.starts, [10.0, 11.3], atol=1e-9)
    mid = Avalanches(t, F, N, KAPPA, 0.5).run().results
    # samples 10 .. 12.5 decrease; F(12.5) = 2e-4 + 0.2 * R
    np.testing.assert_allclose(mid.sizes, [N * (1e-3 - 2.2e-4) / KAPPA], rtol=1e-9)
    np.testing.assert_allclose(mid.durations, [2.5], rtol=1e-9)


def test_runs_are_never_joined():
    tb, fb = _signal(SIMPLE)
    t, F = sawtooth(tb, fb, DT_RAW)
    cut = np.searchsorted(t, 10.5)  # split the record in the middle of the first drop
    runs_t, runs_F = [t[:cut], t[cut:]], [F[:cut], F[cut:]]
    keep = Avalanches(runs_t, runs_F, N, KAPPA, 0.1, drop_incomplete=False).run().results
    assert keep.n_avalanches == 3
    # run 0 samples 10.0 .. 10.4, run 1 restarts its grid at 10.5: the step between is lost
    np.testing.assert_allclose(keep.sizes[:2], [N * 4e-4 / KAPPA, N * 5e-4 / KAPPA], rtol=1e-6)
    assert list(keep.run_index) == [0, 1, 1]
    strict = Avalanches(runs_t, runs_F, N, KAPPA, 0.1).run().results
    np.testing.assert_allclose(strict.sizes, [8.0], rtol=1e-9)  # the two halves are incomplete
    assert strict.n_incomplete == 2
    one = Avalanches(t, F, N, KAPPA, 0.1).run().results
    np.testing.assert_allclose(one.sizes, [10.0, 8.0], rtol=1e-9)


def _scan_signal(units=20):
    """Units of 51.2 time units: a simple drop, a drop with a 0.35 plateau, a close pair."""
    unit = [(10, 10 * R), (1, -8e-4), (9, 9 * R),
            (1, -4e-4), (0.35, 0.0), (1, -4e-4), (7.65, 7.65 * R),
            (1, -8e-4), (2, 2 * R), (1, -8e-4), (17.2, 17.2 * R)]
    return sawtooth(*_signal(unit * units), DT_RAW)


def test_scan_marks_split_and_merge_limits():
    t, F = _scan_signal()
    dts = 0.05 * 2.0 ** np.arange(7)  # 0.05 .. 3.2
    av = Avalanches(t, F, N, KAPPA, 0.4)
    tab = av.scan(dts, n_boot=20)
    counts = dict(zip(np.round(tab.dt_sample, 3), tab.n_avalanches))
    # 20 units: 5 avalanches each when the plateau splits, 4 when right, 3 when pairs merge
    assert counts[0.05] == 100 and counts[0.1] == 100
    assert counts[0.4] == 80 and counts[0.8] == 80
    assert counts[1.6] == 60 and counts[3.2] == 60
    flags = tab.set_index(np.round(tab.dt_sample, 3))
    assert flags.loc[0.05, "split"] and flags.loc[0.1, "split"]
    assert flags.loc[0.1, "split_frac"] == pytest.approx(20 / 99)
    assert not flags.loc[0.4, "split"] and not flags.loc[0.8, "split"]
    assert flags.loc[1.6, "merged"] and flags.loc[3.2, "merged"]
    assert flags.loc[1.6, "merge_frac"] == pytest.approx(1 / 3)
    assert list(tab.ok) == [False, False, True, True, True, False, False]
    # dt = 0.2 splits some plateau drops (which ones depends on round-off at the corners)
    # without a flag: a pause one sample long cannot be told from a short quiet interval
    assert 80 < counts[0.2] <= 100 and not flags.loc[0.2, "split"]
    assert tab.attrs["split_limit"] == pytest.approx(0.1)
    assert tab.attrs["merge_limit"] == pytest.approx(1.6)
    assert tab.attrs["recommended_dt"] in (pytest.approx(0.4), pytest.approx(0.8))
    axes = plot_scan(tab)
    assert len(axes) == 4


def _driven_series(v_rel, n_events, seed, tau=1.5, a=0.6, dt_raw=0.25):
    """Avalanches of fixed durations 2 S^a; quiet intervals shrink as 1/v (loading rate ∝ v)."""
    rng = np.random.default_rng(seed)
    S = sample_power_law(tau, n_events, 1.0, xmax=1e4, rng=rng)
    D = 2.0 * S**a
    w = rng.exponential(40.0 / v_rel, n_events)
    r = 1.25e-5 * v_rel
    tb, fb = [0.0], [0.0]
    for s, d, ww in zip(S, D, w):
        tb += [tb[-1] + ww, tb[-1] + ww + d]
        fb += [fb[-1] + r * ww, fb[-1] + r * ww - s * KAPPA / N]
    tb.append(tb[-1] + 50.0 / v_rel)
    fb.append(fb[-1] + r * 50.0 / v_rel)
    t = np.arange(0.0, tb[-1], dt_raw)
    return t, np.interp(t, tb, fb)


def test_velocity_check_flags_merging_at_high_v():
    data = {v: _driven_series(v, 2000, 1) for v in (1, 4, 16, 64)}
    tab = compare_velocities(data, N, KAPPA, 1.0, xmin=2.0, xmax=1e4, duration_smin=10.0,
                             n_boot=50)
    assert list(tab.v) == [64, 16, 4, 1]
    low = tab.iloc[-1]
    assert abs(low.tau - 1.5) < 2 * low.tau_err
    assert low.z_over_df == pytest.approx(0.6, abs=0.03)  # durations biased by O(dt)
    assert low.merge_frac < 0.05
    assert np.all(np.diff(tab.merge_frac.to_numpy()[::-1]) > 0)  # more merging as v grows
    assert tab.set_index("v").loc[4, "consistent"]
    assert not tab.set_index("v").loc[64, "consistent"]
    assert plot_velocity_check(tab).get_xscale() == "log"


def test_plot_and_validation():
    t, F = sawtooth(*_signal(SIMPLE), DT_RAW)
    av = Avalanches(t, F, N, KAPPA, 0.1).run()
    ax = av.plot()
    assert len(ax.lines) == 3
    with pytest.raises(ValueError):
        Avalanches(t[::-1], F, N, KAPPA, 0.1).run()
    with pytest.raises(ValueError):
        Avalanches(t, F, N, KAPPA, 0.0).run()

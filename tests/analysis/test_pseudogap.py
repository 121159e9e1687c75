"""PseudoGap on bond lengths with P(l) ∝ l^theta near 0."""

import numpy as np
import pytest

from vertexflow.analysis import PseudoGap


def _lengths(theta, n_samples, n_bonds, seed, l0=0.1, q=0.2):
    """Per sample: a fraction q of bonds with P(l) ∝ l^theta on [0, l0], the rest uniform in [l0, 1.5]."""
    rng = np.random.default_rng(seed)
    small = rng.random((n_samples, n_bonds)) < q
    gap = l0 * rng.random((n_samples, n_bonds)) ** (1.0 / (1.0 + theta))
    bulk = rng.uniform(l0, 1.5, (n_samples, n_bonds))
    return np.where(small, gap, bulk).astype(np.float32)


@pytest.mark.parametrize("theta", [0.3, 0.6, 1.0])
def test_theta_recovered(theta):
    pulls = []
    for seed in range(5):
        L = _lengths(theta, 200, 300, seed)
        r = PseudoGap(L, 0.005, 0.08, n_boot=100, seed=seed).run().results
        pulls.append((r.theta - theta) / r.theta_err)
        assert r.theta_err < 0.08
        assert abs(r.theta_mle - theta) < 3 * r.theta_mle_err
        assert r.residual < 1e-3
        assert r.n_samples == 200
    assert np.sum(np.abs(pulls) < 2) >= 4


def test_smooth_density_gamma_like():
    # P(l) ∝ l^theta exp(-l/0.4): a pseudo-gap only near zero; narrow low window
    rng = np.random.default_rng(9)
    L = rng.gamma(1.5, 0.4, size=(400, 500))
    r = PseudoGap(L, 0.004, 0.04, n_boot=100).run().results
    assert r.theta == pytest.approx(0.5, abs=0.06)


def test_bootstrap_over_samples_scales():
    errs = []
    for ns in (50, 800):
        r = PseudoGap(_lengths(0.5, ns, 300, 1), 0.005, 0.08, n_boot=200).run().results
        errs.append(r.theta_err)
    assert errs[0] / errs[1] == pytest.approx(4.0, rel=0.3)
    # ragged list of samples and a flat array are accepted too
    L = _lengths(0.5, 100, 300, 2)
    a = PseudoGap(list(L), 0.005, 0.08, n_boot=20).run().results
    b = PseudoGap(L, 0.005, 0.08, n_boot=20).run().results
    assert a.theta == b.theta
    c = PseudoGap(L.ravel(), 0.005, 0.08, n_boot=20).run().results
    assert c.theta == b.theta and c.n_samples == L.size


def test_window_grid():
    L = _lengths(0.6, 200, 300, 3)
    lmins = np.geomspace(0.004, 0.1, 6)
    lmaxs = np.geomspace(0.02, 1.0, 6)
    w = PseudoGap.window_grid(L, lmins, lmaxs, n_boot=30)
    assert w.theta.shape == (6, 6)
    assert np.isnan(w.theta[-1, 0])  # lmin > lmax
    assert len(w.fixed_lower) == 6 and len(w.sliding) == 6
    assert np.allclose(w.sliding.lmax / w.sliding.lmin, 10.0)
    # windows inside the pseudo-gap region (l < 0.1) find theta, wide ones do not
    inside = w.grid[w.grid.lmax <= 0.1]
    assert np.all(np.abs(inside.theta - 0.6) < 4 * inside.theta_err + 0.02)
    wide = w.grid[(w.grid.lmax >= 0.4) & (w.grid.lmin < 0.05)]  # crosses the end at 0.1
    assert len(wide) == 8
    assert np.all(wide.msr > 10 * inside.msr.max())
    assert np.all(np.abs(wide.theta - 0.6) > 0.2)
    ax = w.plot()
    assert ax.get_xscale() == "log"
    w.plot(quantity="msr")
    w.plot_windows()
    PseudoGap(L, 0.005, 0.08, n_boot=10).run().plot()


def test_bad_window():
    with pytest.raises(ValueError):
        PseudoGap(np.ones(10), 0.1, 0.01)


def _with_pile_up(theta, seed, l_T1=0.002, weight=0.0005):
    """``_lengths`` plus the pile-up T1 flips leave at 1.25-2 l_T1 (fresh bonds, not yet grown),
    about as heavy as in driven runs (C(2.5 l_T1) ~ 6e-4 at N = 200, v = 1e-3)."""
    rng = np.random.default_rng(seed + 100)
    L = _lengths(theta, 200, 300, seed)
    pile = rng.random(L.shape) < weight
    return np.where(pile, rng.uniform(1.25 * l_T1, 2.0 * l_T1, L.shape), L).astype(np.float32)


@pytest.mark.parametrize("theta", [0.3, 1.0])
def test_the_automatic_window_is_the_power_law_clear_of_the_pile_up(theta):
    L = _with_pile_up(theta, seed=3)
    floor = 2 * 1.25 * 0.002
    lmin, lmax, note = PseudoGap.auto_window(L, floor)
    assert lmin >= floor and lmax / lmin == pytest.approx(10.0, rel=1e-6)
    assert lmax <= 0.1 * 1.2  # the power law holds below l0 = 0.1, the bulk above
    r = PseudoGap(L, lmin, lmax, n_boot=100, seed=1).run().results
    assert abs(r.theta - theta) < 3 * r.theta_err + 0.02 and abs(r.theta_mle - theta) < 3 * r.theta_mle_err
    assert "straightest 1 decade" in note
    # A window at 5-50 l_T1 of a much larger l_T1 reaches the bulk; the automatic one says
    # that less than a decade fits, and stays below the median.
    lmin, lmax, note = PseudoGap.auto_window(L, 2 * 1.25 * 0.04)
    assert lmax <= np.median(L) * 1.0001 and "less than 1 decade" in note


def test_no_automatic_window_above_the_median():
    L = _lengths(0.5, 50, 300, 1)
    with pytest.raises(ValueError, match="less than half a decade"):
        PseudoGap.auto_window(L, float(np.median(L)) / 2)

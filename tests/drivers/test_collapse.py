import numpy as np
import pytest

import vertexflow as vf
from vertexflow.drivers.collapse import MEASURED, RELAX_CONVERGED, CollapseTension, fit_slope, survey
from vertexflow.engine.simulation import Simulation


@pytest.fixture(scope="module")
def network():
    t = vf.sphere_tissue(40, 2)
    sim = Simulation(t, kappa=0.01, v=0.0, dt=0.02, l_T1=0.002, record_stride=1000)
    sim.advance(10000, active=False)
    net = sim.tissue.copy()
    net.traction[:] = 0.0  # a passive network: the simplest frozen state
    return net


def test_collapse_tension_brackets_the_loss_of_equilibrium(network):
    L = network.bond_lengths()
    bonds = [int(np.argsort(L)[k]) for k in (5, 60)]
    ct = CollapseTension(network, bonds=bonds, df_step=0.02, df_max=0.5, df_tol=1e-3, max_steps=30000).run()
    tab = ct.results.table
    assert list(tab["bond"]) == bonds
    assert tab["df"].notna().all() and (tab["df"] > 0).all(), tab
    # The bond is held below df_c and lost above it.
    for b, df in zip(tab["bond"], tab["df"]):
        X = network.vertices.copy()
        assert ct._relax(X, 0, 0.0)[1] == RELAX_CONVERGED  # the frozen network is in equilibrium
        below = X.copy()
        assert ct._relax(below, int(b), df - 2e-3)[1] == RELAX_CONVERGED
        above = X.copy()
        assert ct._relax(above, int(b), df + 2e-3)[1] != RELAX_CONVERGED
    # A longer bond needs a larger tension to collapse.
    assert tab["df"].iloc[1] > tab["df"].iloc[0]


def test_fire_and_overdamped_steps_give_the_same_collapse_tensions(network):
    L = network.bond_lengths()
    bonds = [int(np.argsort(L)[k]) for k in (5, 15, 25, 45, 70)]
    tabs = {m: CollapseTension(network, bonds=bonds, df_step=0.02, df_max=0.5, df_tol=1e-3, max_steps=30000,
                               method=m).run().results.table for m in ("fire", "overdamped")}
    f, o = tabs["fire"], tabs["overdamped"]
    measured = f["status"].isin(MEASURED) & o["status"].isin(MEASURED)
    # Every bond is measured by both (FIRE's pre-emptions are checked by overdamped steps), to
    # within the bisection's df_tol (the two relaxations stop at the same residual, not the
    # same state).
    assert measured.all(), (f, o)
    assert np.abs(f["df"] - o["df"]).max() <= 1e-3


def test_fit_slope_recovers_a_power_law_and_resamples_groups():
    rng = np.random.default_rng(3)
    length = rng.uniform(0.05, 1.0, 120)
    df = 0.1 * length ** 1.3 * np.exp(0.05 * rng.normal(size=120))
    s, err = fit_slope(length, df)
    assert abs(s - 1.3) < 3 * err and 0 < err < 0.05
    # Whole groups resampled: with few groups the error reflects their number.
    s_g, err_g = fit_slope(length, df, np.repeat(np.arange(4), 30))
    assert s_g == s and err_g > 0


def test_bad_arguments_are_refused(network):
    with pytest.raises(ValueError, match="df_tol"):
        CollapseTension(network, df_step=0.0)
    with pytest.raises(ValueError, match="dt"):
        CollapseTension(network, dt=0.5)
    with pytest.raises(ValueError, match="method"):
        CollapseTension(network, method="newton")


@pytest.fixture(scope="module")
def driven(tmp_path_factory):
    """A run driven into its steady state (the authors' Lambda = 0.2 holds together at v = 1e-2)."""
    cfg = vf.make_config(n_cells=100, v=1e-2, until=40.0, relax=20.0, dt=0.02, seed=2, conventions="authors",
                         snapshot_every=500.0)
    return vf.open_run(vf.run_simulation(cfg, tmp_path_factory.mktemp("driven") / "run", checkpoint_every=1e9))


def test_a_steady_snapshot_is_brought_to_rest_then_its_bonds_collapse(driven):
    from vertexflow.analysis.report import steady_state_start
    from vertexflow.drivers.minimise import residual

    ct = CollapseTension.from_run(driven, -1, df_step=0.02, df_tol=2e-3)
    # At rest: the largest force below the tolerance with the tractions frozen, no T1 pending,
    # a valid tissue; the tractions are those it holds at rest.
    assert residual(ct.tissue) < 1e-5
    vf.validate(ct.tissue)
    assert ct.settled["time"] > 0 and ct.settled["F_after"] > 0
    sv = survey([driven], per_run=2, n_bonds=8, df_step=0.02, df_tol=2e-3)
    assert sv.n_snapshots == 2 and not sv.skipped
    onset, _ = steady_state_start(driven.series["vt"].values, driven.series["F"].values, 0.01)
    assert (sv.table["vt"] >= onset).all()
    ok = sv.table[sv.table["status"].isin(MEASURED)]
    assert len(ok) >= 5 and (ok["df"] > 0).all() and np.isfinite(sv.slope) and sv.slope_err > 0
    # Longer bonds hold more: the collapse tension grows with the length.
    assert sv.slope > 0

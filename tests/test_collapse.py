import numpy as np
import pytest

import vertexflow as vf
from vertexflow.collapse import RELAX_CONVERGED, CollapseTension
from vertexflow.simulation import Simulation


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
    bonds = [int(np.argsort(L)[k]) for k in (10, 60)]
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


def test_bad_arguments_are_refused(network):
    with pytest.raises(ValueError, match="df_tol"):
        CollapseTension(network, df_step=0.0)
    with pytest.raises(ValueError, match="dt"):
        CollapseTension(network, dt=0.5)

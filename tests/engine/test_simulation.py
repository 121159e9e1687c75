"""Renumbering during runs: the loop on a relabelled tissue, invisible in positions and outputs."""

import numpy as np
import pandas as pd
import pytest

import vertexflow as vf
from vertexflow.engine import simulation as simmod
from vertexflow.engine.mesh import Numbering, validate
from vertexflow.runs.runner import resume_run, run_simulation
from vertexflow.engine.simulation import Simulation

TOPOLOGY = ("cell_vertices", "cell_sides", "vertex_cells", "bonds", "vertex_bonds")


def _listed(n, seed, flat=False):
    """A tissue numbered as the Voronoi diagram lists it (far from Z-order), with tractions."""
    if flat:
        t = vf.periodic_tissue(n, seed, points="lloyd", numbering="voronoi")
    else:
        t = vf.sphere_tissue(n, seed, points="lloyd", numbering="voronoi")
    t.traction[:] = np.random.default_rng(seed).normal(0.0, 0.08, n)
    return t


def _sim(t, **kw):
    return Simulation(t, kappa=0.01, v=0.02, dt=0.005, l_T1=0.04, record_stride=50, **kw)


@pytest.mark.parametrize("flat", [False, True])
def test_the_relabelled_tissue_takes_the_same_step_bit_for_bit(flat):
    t = _listed(300, 3, flat)
    num = Numbering.for_tissue(t)
    num.check(t)
    assert not np.array_equal(num.cells, np.arange(t.n_cells))
    r = num.to_internal(t)
    validate(r)
    back = t.copy()
    back.vertices[:] = 0.0
    num.to_external(r, back)
    for k in ("vertices", "polarity", "traction", *TOPOLOGY):
        np.testing.assert_array_equal(getattr(back, k), getattr(t, k), err_msg=k)
    a, b = _sim(t, renumber_every=0), _sim(r, renumber_every=0)
    oa, ob = a.advance(1500), b.advance(1500)
    assert a.counters[0] > 10
    # Positions compared after undoing the permutation: equal, not only to rounding.
    np.testing.assert_array_equal(b.tissue.vertices, a.tissue.vertices[num.vertices])
    np.testing.assert_array_equal(b.tissue.polarity, a.tissue.polarity[num.cells])
    ev = ob.events.copy()
    ev[:, 1] = num.bonds[ev[:, 1]]
    ev[:, 2:] = num.cells[ev[:, 2:]]
    np.testing.assert_array_equal(ev, oa.events)
    # Only sums over all cells in index order (W, F of a sample) may differ, in the last bits.
    np.testing.assert_allclose(ob.series, oa.series, rtol=1e-12, atol=1e-15)


@pytest.mark.parametrize("dt_cap", [None, 0.02])
def test_renumbering_during_a_run_changes_no_position_event_or_bond_length(dt_cap):
    t = _listed(300, 4)
    plain = _sim(t, renumber_every=0, dt_cap=dt_cap)
    renum = _sim(t, renumber_every=240, dt_cap=dt_cap)  # rounded up to 250: a recording step
    assert renum.renumber_stride == 250 and plain.renumber_stride == 0
    op = plain.advance(1800)
    parts = [renum.advance(k) for k in (100, 650, 1050)]  # cut on recording steps
    assert renum.numbering is not None and not np.array_equal(renum.numbering.cells, np.arange(300))
    assert plain.counters[0] > 10 and np.array_equal(plain.counters, renum.counters)
    for k in ("vertices", "polarity", "traction", *TOPOLOGY):
        np.testing.assert_array_equal(getattr(renum.tissue, k), getattr(plain.tissue, k), err_msg=k)
    np.testing.assert_array_equal(renum.bl_prev, plain.bl_prev)
    np.testing.assert_array_equal(np.concatenate([p.events for p in parts]), op.events)
    np.testing.assert_array_equal(np.concatenate([p.bond_lengths for p in parts]), op.bond_lengths)
    np.testing.assert_array_equal(np.concatenate([p.bond_length_steps for p in parts]), op.bond_length_steps)
    np.testing.assert_allclose(np.concatenate([p.series for p in parts]), op.series, rtol=1e-12, atol=1e-15)


def test_a_renumbered_state_resumes_bit_identically():
    t = _listed(300, 5)
    a = _sim(t, renumber_every=250)
    a.advance(600)  # renumbered at 0, 250 and 500: the state is in the middle of a window
    state = a.get_state()
    assert {f"numbering.{k}" for k in simmod.NUMBERING_ARRAYS} <= set(state)
    b = Simulation.from_state(state, a.tissue.geometry)
    oa, ob = a.advance(900), b.advance(900)
    for k in ("vertices", "polarity", *TOPOLOGY):
        np.testing.assert_array_equal(getattr(b.tissue, k), getattr(a.tissue, k), err_msg=k)
    np.testing.assert_array_equal(ob.series, oa.series)
    np.testing.assert_array_equal(ob.events, oa.events)
    bad = dict(state, **{"numbering.cells": np.zeros(300, dtype=np.int64)})
    with pytest.raises(ValueError, match="numbering.cells must be a permutation"):
        Simulation.from_state(bad, a.tissue.geometry)


def test_a_change_to_the_tissue_between_calls_reaches_the_loop():
    t = _listed(200, 6)
    a, b = _sim(t, renumber_every=0), _sim(t, renumber_every=100)
    for sim in (a, b):
        sim.advance(300)
        sim.tissue.traction[:] *= -1.0  # what a driver may do between calls
        sim.advance(300)
    np.testing.assert_array_equal(b.tissue.vertices, a.tissue.vertices)
    assert b.mean_traction() == pytest.approx(a.mean_traction(), rel=1e-12)


def test_renumber_every_is_checked():
    t = _listed(100, 1)
    for bad in (-1, 2.5, True):
        with pytest.raises(ValueError, match="renumber_every"):
            _sim(t, renumber_every=bad)
    assert _sim(t).renumber_every == 0  # small tissues stay in their own order by default


SMALL = dict(n_cells=40, seed=5, dt=0.02, relax=2.0, v=0.1, until=20.0, record_every=0.04,
             snapshot_every=50.0)


def _outputs(run):
    snaps = [run.state(i) for i in range(run.n_snapshots)]
    return run.series, run.events, run.bond_lengths.values, snaps


def test_a_renumbered_run_writes_the_outputs_of_the_plain_one_and_resumes(tmp_path, monkeypatch):
    monkeypatch.setattr(simmod, "RENUMBER_MIN_CELLS", 10**9)
    run_simulation(vf.make_config(**SMALL), tmp_path / "plain")
    monkeypatch.setattr(simmod, "RENUMBER_MIN_CELLS", 0)
    monkeypatch.setattr(simmod, "RENUMBER_STEPS", 400)
    run_simulation(vf.make_config(**SMALL), tmp_path / "renumbered")
    run_simulation(vf.make_config(**SMALL), tmp_path / "resumed", stop_at=110.0)
    resume_run(tmp_path / "resumed")
    plain = _outputs(vf.open_run(tmp_path / "plain"))
    for name in ("renumbered", "resumed"):
        series, events, bl, snaps = _outputs(vf.open_run(tmp_path / name))
        assert len(events) > 20
        pd.testing.assert_frame_equal(events, plain[1])
        np.testing.assert_array_equal(bl, plain[2])
        assert len(snaps) == len(plain[3]) >= 2
        for sa, sb in zip(snaps, plain[3]):
            for k in ("vertices", "polarity", "traction", *TOPOLOGY):
                np.testing.assert_array_equal(getattr(sa, k), getattr(sb, k), err_msg=f"{name} {k}")
        for k in series.data_vars:
            np.testing.assert_allclose(series[k].values, plain[0][k].values, rtol=1e-12, atol=1e-15)
    # The resumed run is the uninterrupted renumbered one, bit for bit.
    a, b = vf.open_run(tmp_path / "renumbered").series, vf.open_run(tmp_path / "resumed").series
    for k in a.data_vars:
        np.testing.assert_array_equal(a[k].values, b[k].values, err_msg=k)

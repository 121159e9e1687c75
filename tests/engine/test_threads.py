"""One tissue on several threads: the threaded cell and move passes give the serial result bit
for bit (fixed and adaptive steps, with T1s), and bad thread counts are refused."""

import numba
import numpy as np
import pytest

import vertexflow as vf
from vertexflow.engine import simulation
from vertexflow.errors import ConfigError
from vertexflow.runs.runner import run_simulation
from vertexflow.engine.simulation import Simulation

needs_two = pytest.mark.skipif(numba.config.NUMBA_NUM_THREADS < 2, reason="one core: no threads to compare")


@pytest.fixture
def small_threshold(monkeypatch):
    # The tests use small tissues: let threads run where they would not pay.
    monkeypatch.setattr(simulation, "THREADS_MIN_CELLS", 0)


@needs_two
@pytest.mark.parametrize("cap", [None, 0.05], ids=["fixed", "adaptive"])
def test_threaded_steps_equal_the_serial_ones_bit_for_bit(small_threshold, cap):
    t = vf.sphere_tissue(300, seed=4, points="lloyd")
    runs = []
    for threads in (1, 2):
        sim = Simulation(t, kappa=0.01, v=0.05, dt=0.005, l_T1=0.04, record_stride=50, threads=threads,
                         dt_cap=cap)
        assert sim._chunks() == (0 if threads == 1 else 2 * simulation.CHUNKS_PER_THREAD)
        out = sim.advance(4000)
        runs.append((sim, out))
    (a, oa), (b, ob) = runs
    assert a.counters[0] > 20  # T1s happened
    for name in ("vertices", "polarity", "traction", "cell_vertices", "bonds"):
        np.testing.assert_array_equal(getattr(a.tissue, name), getattr(b.tissue, name), err_msg=name)
    np.testing.assert_array_equal(oa.series, ob.series)
    np.testing.assert_array_equal(oa.events, ob.events)
    np.testing.assert_array_equal(a.counters, b.counters)


def test_small_tissues_stay_serial():
    sim = Simulation(vf.sphere_tissue(60, seed=1), kappa=0.01, v=1e-3, dt=0.01, l_T1=0.002,
                     threads=min(2, numba.config.NUMBA_NUM_THREADS))
    assert sim._chunks() == 0


def test_bad_thread_counts_are_refused(tmp_path):
    with pytest.raises(ValueError, match="threads"):
        Simulation(vf.sphere_tissue(20, seed=1), kappa=0.01, v=1e-3, dt=0.01, l_T1=0.002, threads=0)
    with pytest.raises(ConfigError, match="threads"):
        run_simulation(vf.make_config(n_cells=20), tmp_path / "r", threads=10_000)
    assert not (tmp_path / "r").exists()


@needs_two
def test_bench_times_serial_and_threaded_rows(small_threshold):
    from vertexflow.study.benchmark import bench, format_table

    rows = bench(sizes=(100,), steps=50, repeats=1, threads=(1, 2))
    assert [(r["n_cells"], r["threads"]) for r in rows] == [(100, 1), (100, 2)]
    assert rows[0]["speedup"] == 1.0 and rows[1]["speedup"] > 0
    assert "speed-up" in format_table(rows)

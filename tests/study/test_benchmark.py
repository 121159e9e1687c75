import numpy as np
import pytest

from vertexflow.study import benchmark as bm
from vertexflow.errors import UnstableError


def test_bench_goes_round_its_cases_and_starts_a_folded_tissue_afresh(monkeypatch):
    # Every repeat is a round over all cases; a tissue that folds while it is timed is replaced
    # by the next seed, whose case is then timed for a full set of rounds of its own.
    real = bm._simulation
    order = []

    def fake(n, seed, threads=1):
        sim = real(n, seed, threads)
        calls = {"n": 0}
        advance = sim.advance

        def timed(steps, *a, **kw):
            calls["n"] += 1
            if steps == 7:
                order.append((n, seed))
            if n == 60 and seed == 1 and calls["n"] == 2:  # its first timed call
                raise UnstableError("a cell folded")
            return advance(steps, *a, **kw)

        sim.advance = timed
        return sim

    monkeypatch.setattr(bm, "_simulation", fake)
    rows = bm.bench(sizes=(40, 60), steps=7, repeats=2)
    assert [(r["n_cells"], r["seed"]) for r in rows] == [(40, 1), (60, 1 + bm.SEED_STRIDE)]
    # round 1: 40, then 60 folds; rounds 2 and 3 (the new 60 needs two timings of its own)
    assert order == [(40, 1), (60, 1), (40, 1), (60, 1 + bm.SEED_STRIDE),
                     (40, 1), (60, 1 + bm.SEED_STRIDE)]
    for r in rows:
        assert np.isfinite(r["us_per_step"]) and r["us_per_step"] > 0
        assert r["ns_per_cell_step"] == r["us_per_step"] * 1e3 / r["n_cells"]


def test_every_size_is_timed_over_the_same_steps_and_counts_its_t1s(monkeypatch):
    # The same stretch of the run for every size (the default: the steps of the largest), so
    # that the sizes compare the same T1 rate per cell; each row says what that rate was.
    seen = []
    real = bm._simulation

    def spy(n, seed, threads=1):
        sim = real(n, seed, threads)
        advance = sim.advance

        def timed(steps, *a, **kw):
            seen.append((n, steps))
            return advance(steps, *a, **kw)

        sim.advance = timed
        return sim

    monkeypatch.setattr(bm, "_simulation", spy)
    rows = bm.bench(sizes=(100, 400), repeats=2)
    timed = {(n, k) for n, k in seen if k not in (1, bm.WARMUP_STEPS)}
    assert timed == {(100, bm._steps_for(400)), (400, bm._steps_for(400))}
    for r in rows:
        assert r["steps"] == bm._steps_for(400)
        assert np.isfinite(r["t1_per_kcell_step"]) and r["t1_per_kcell_step"] >= 0
    # a fresh random Voronoi tissue flips its shortest bonds in its first steps
    assert max(r["t1_per_kcell_step"] for r in rows) > 0


def test_the_inputs_are_parsed_and_checked_before_anything_is_timed(monkeypatch):
    import numba

    from vertexflow.errors import ConfigError

    monkeypatch.setattr(numba.config, "NUMBA_NUM_THREADS", 4)
    ok = dict(sizes="100, 200,", threads="", steps=None, repeats=3, protocol=False, protocol_cells=200,
              protocol_until=2.0, renumber="")
    assert bm.check_inputs(**ok) == {"sizes": [100, 200], "threads": [1, 4], "renumber": []}
    assert bm.check_inputs(**{**ok, "threads": "2,3", "renumber": "100"})["threads"] == [2, 3]
    for bad, words in [({"sizes": "2"}, "--sizes: every number of cells must be at least 4, got '2'"),
                       ({"sizes": "1x"}, "--sizes must be comma-separated integers, got '1x'"),
                       ({"threads": "5"}, "--threads: every count must be between 1 and 4 (the cores available)"),
                       ({"threads": "a"}, "--threads must be comma-separated integers"),
                       ({"protocol": True, "protocol_until": 0.0},
                        "--protocol-cells must be at least 16 and --protocol-until in (0, 100]"),
                       ({"renumber": "50"}, "--renumber: every number of cells must be at least 100"),
                       ({"steps": 0}, "--steps must be from 1 to 1000000, got 0"),
                       ({"repeats": 101}, "--repeats must be from 1 to 100, got 101")]:
        with pytest.raises(ConfigError) as err:
            bm.check_inputs(**{**ok, **bad})
        assert words in str(err.value) and "\n" not in str(err.value)
    assert bm.check_inputs(**{**ok, "protocol_until": 0.0})  # checked only with --protocol

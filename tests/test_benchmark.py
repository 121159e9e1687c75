import numpy as np

from vertexflow import benchmark as bm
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

"""Property tests: forced T1s keep the invariants or are refused with a reason; random configs
run or are rejected cleanly; a long soak run keeps every invariant."""

import tomli_w
import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings, strategies as st
from typer.testing import CliRunner

import vertexflow as vf
from vertexflow.runs.config import dt_max
from vertexflow.errors import UnstableError
from vertexflow.cli import app
from vertexflow.errors import TopologyError
from vertexflow.runs.runner import run_simulation
from vertexflow.engine.topology import REFUSAL_REASONS, t1

FAST = settings(deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture,
                                                      HealthCheck.too_slow])
_TISSUES = {}


def tissue(n, seed):
    if (n, seed) not in _TISSUES:
        _TISSUES[(n, seed)] = vf.sphere_tissue(n, seed)
    return _TISSUES[(n, seed)].copy()


def combinatorial_invariants(t):
    """Every invariant that does not depend on where the vertices are (forced T1s on long
    bonds may legitimately fold neighbours), plus vertices on the sphere and unit, tangent p."""
    vf.validate(t, geometry=False)
    np.testing.assert_allclose(np.linalg.norm(t.vertices, axis=1), t.geometry.radius, rtol=1e-12)
    np.testing.assert_allclose(np.linalg.norm(t.polarity, axis=1), 1.0, rtol=1e-12)
    n = t.geometry.normal(t.centres())
    assert np.abs(np.sum(n * t.polarity, axis=1)).max() < 1e-9


@settings(FAST, max_examples=40)
@given(n=st.integers(6, 60), seed=st.integers(0, 3), picks=st.lists(st.floats(0, 1, exclude_max=True),
                                                                  min_size=1, max_size=40),
       l_new=st.floats(1e-3, 0.2))
def test_random_forced_t1s_keep_every_invariant_or_are_refused(n, seed, picks, l_new):
    t = tissue(n, seed)
    pairs = len(t.neighbour_pairs())
    reasons = {f"refused: {r}" for r in REFUSAL_REASONS.values()}
    for u in picks:
        b = int(u * t.n_bonds)
        before = t.copy()
        try:
            cells = t1(t, b, l_new)
        except TopologyError as err:
            assert any(r in str(err) for r in reasons), str(err)
            assert f"bond {b}" in str(err)
            for k in ("vertices", "cell_vertices", "bonds", "vertex_cells", "vertex_bonds", "polarity"):
                np.testing.assert_array_equal(getattr(t, k), getattr(before, k))  # refused: untouched
            continue
        P, Q, A, B = cells
        assert len({P, Q, A, B}) == 4
        pairs_now = t.neighbour_pairs()
        assert (min(P, Q), max(P, Q)) not in pairs_now and (min(A, B), max(A, B)) in pairs_now
        assert len(pairs_now) == pairs  # E is invariant
        combinatorial_invariants(t)
    if picks:
        with pytest.raises(ValueError, match="bond must be in"):
            t1(t, t.n_bonds, l_new)


_VALID = dict(
    n_cells=st.integers(20, 40), Lambda=st.floats(0.0, 0.5), kappa=st.floats(1e-3, 0.1),
    v=st.floats(1e-3, 3e-2), dt=st.floats(0.005, 0.03), l_T1=st.floats(1e-3, 0.05),
    t1_ratio=st.floats(1.05, 3.0), seed=st.integers(0, 2**31), relax=st.sampled_from([0.0, 0.2, 1.0]),
)


@settings(FAST, max_examples=12)
@given(values=st.fixed_dictionaries(_VALID), steps=st.integers(2, 60))
def test_random_valid_configs_run_a_few_steps(tmp_path_factory, values, steps):
    # dt drawn as a fraction of the largest step the configuration allows.
    values["dt"] = min(values["dt"], dt_max(values["Lambda"], values["l_T1"], kappa=values["kappa"]))
    values["until"] = values["v"] * values["dt"] * steps
    cfg = vf.make_config(**values)
    out = tmp_path_factory.mktemp("fuzz") / "r"
    try:
        run_simulation(cfg, out, check_every=max(1, steps // 2))
    except (vf.UnstableError, TopologyError) as err:
        # Allowed, if explained: the validator is stricter than the engine's own checks (a
        # T1 on a tiny tissue can leave a bow-tie cell of positive area).
        st_ = vf.open_run(out).status["status"]
        assert st_["state"] == "unstable" and "at step" in str(err) and str(err) in st_["reason"]
        return
    run = vf.open_run(out)
    assert run.status["status"]["finished"]
    assert np.all(np.isfinite(run.series["F"].values)) and run.series.sizes["time"] >= 2
    vf.validate(run.state(-1), geometry=False)


def _invalid():
    good = st.fixed_dictionaries({"n_cells": st.just(20), "v": st.just(0.01), "until": st.just(0.01)})
    bad = st.one_of(
        st.tuples(st.sampled_from(["n_cells"]), st.one_of(st.integers(-10, 3), st.just(2_000_000),
                                                          st.floats(4.5, 10.5).filter(lambda x: x != int(x)),
                                                          st.text(max_size=3), st.booleans())),
        st.tuples(st.sampled_from(["kappa", "v"]), st.one_of(st.floats(-1.0, 0.0), st.just(float("nan")),
                                                             st.text(min_size=1, max_size=3))),
        st.tuples(st.just("dt"), st.one_of(st.floats(0.2, 100.0), st.floats(-1.0, 0.0))),
        st.tuples(st.just("l_T1"), st.floats(0.21, 10.0)),
        st.tuples(st.just("t1_ratio"), st.floats(-1.0, 1.0)),
        st.tuples(st.just("seed"), st.integers(min_value=-2**62, max_value=-1)),
        st.tuples(st.text(alphabet="abcdefghijklmnopqrstuvwxyz_", min_size=1, max_size=8)
                  .filter(lambda k: k not in vf.RunConfig.model_fields), st.integers()),
        st.tuples(st.just("geometry"), st.sampled_from(["flat", "torus", "plane"])),
    )
    return st.tuples(good, bad)


@settings(FAST, max_examples=40)
@given(case=_invalid())
def test_random_invalid_configs_exit_2_and_write_nothing(tmp_path_factory, case):
    good, (key, value) = case
    values = dict(good)
    values[key] = value
    d = tmp_path_factory.mktemp("bad")
    (d / "c.toml").write_text(tomli_w.dumps(values))
    out = d / "r"
    res = CliRunner().invoke(app, ["run", "--config", str(d / "c.toml"), "--out", str(out), "-q"])
    assert res.exit_code == 2, (values, res.output)
    lines = [x for x in res.output.strip().splitlines() if x.strip()]
    assert len(lines) == 1 and lines[0].startswith("error:"), res.output
    assert key in res.output or "stability" in res.output
    assert not out.exists()


@pytest.mark.slow
def test_soak_tens_of_thousands_of_t1s_keep_the_invariants(tmp_path):
    """N = 100 driven to t = 3500 (700 000 steps, 10 000 to 14 000 T1s, many of them ping-pong:
    9 734 in 0.7.0, whose rounding differs from 0.6's in the last bits). With 0.10.0 (the C2
    area blend) a 16-sided tether tears at t = 2498, after 5 907 T1s.

    The engine's own checks run every step (NaN, inverted cells, topology); every snapshot
    passes the mesh validator. At this drive a cell is eventually crushed (seeds 0, 1, 2 stop
    with an inverted cell between t = 3100 and 3900), so the run ends at t = 3500; the
    trajectory is chaotic, so a change of the kernels' rounding can move that moment. Not
    asserted: with ``check_every`` such runs stop earlier (seed 1: t = 2400), when a stretched
    cell becomes a bow tie of positive oriented area, which only the self-intersection test sees.
    """
    cfg = vf.make_config(n_cells=100, seed=2, kappa=0.05, v=3e-3, dt=0.005, l_T1=0.04, relax=100.0,
                         until=10.5, record_every=1.0, snapshot_every=500.0, initial_points="voronoi")
    out = tmp_path / "soak"
    # Near tearing (F about 0.2): a fold or tear of the model's own may end it early (0.10.0 with
    # the C2 blend: a 16-sided tether at t = 2498, after 5 907 T1s). The engine must stop with its
    # message, and what came before must hold the invariants.
    try:
        run_simulation(cfg, out, checkpoint_every=30.0)
        torn = False
    except UnstableError as err:
        assert "inverted or folded" in str(err), err
        torn = True
    run = vf.open_run(out)
    st_ = run.status["status"]
    assert (st_["finished"] or torn) and st_["t1_drive"] > 4_000, st_
    for i in range(run.n_snapshots):
        vf.validate(run.state(i))
    W = run.series["W"].values
    assert np.all(np.isfinite(W)) and W.max() < 1.5 * W[0] + 10.0
    F = run.series["F"].values
    assert np.all(np.abs(F) < 10 * cfg.kappa * cfg.until)

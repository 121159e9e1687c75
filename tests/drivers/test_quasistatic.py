"""The quasistatic driver: rigid mode, reversibility, spring identity, elastic loading, avalanche
sizes, run directories and resume."""

import numpy as np
import pytest

import vertexflow as vf
from vertexflow.analysis import QuasistaticAvalanches
from vertexflow.runs.config import make_config
from vertexflow.engine.energy import energy
from vertexflow.errors import UnstableError
from vertexflow.runs.io import open_run
from vertexflow.engine.mesh import validate
from vertexflow.drivers.quasistatic import QuasistaticDriver, release_rigid_mode
from vertexflow.runs.runner import resume_run, run_simulation
from vertexflow.engine.simulation import Simulation

from ..flat import honeycomb

KAPPA = 0.01


@pytest.fixture(scope="module")
def sphere_rest():
    """A relaxed N = 40 sphere tissue."""
    sim = Simulation(vf.sphere_tissue(40, 6), kappa=KAPPA, v=0.0, dt=0.02, l_T1=0.002)
    sim.advance(10000, active=False)
    return sim.tissue.copy()


@pytest.fixture(scope="module")
def flat_rest():
    """A relaxed, jittered 6 x 6 honeycomb on the flat periodic box."""
    sim = Simulation(honeycomb(6, 6, noise=0.05, seed=3), kappa=KAPPA, v=0.0, dt=0.02, l_T1=0.002)
    sim.advance(5000, active=False)
    return sim.tissue.copy()


def _driver(tissue, delta=0.01, tol=None, transport="corotate"):
    sim = Simulation(tissue, kappa=KAPPA, v=0.0, dt=0.02, l_T1=0.002, polarity_transport=transport)
    return QuasistaticDriver(sim, delta=delta, tol=tol if tol is not None else KAPPA * delta / 100)


@pytest.mark.parametrize("geometry", ["sphere", "flat"])
def test_the_rigid_mode_release_zeroes_the_net_traction_torque_and_leaves_the_shape(geometry, sphere_rest, flat_rest):
    t = (sphere_rest if geometry == "sphere" else flat_rest).copy()
    rng = np.random.default_rng(1)
    t.traction = 0.05 + 0.01 * rng.random(t.n_cells)
    W0, L0 = energy(t), t.bond_lengths()
    Xc0, f0 = t.centres(), t.traction.copy()
    size = release_rigid_mode(t, KAPPA)
    assert size > 0
    Xc = t.centres()
    if geometry == "sphere":
        net = (t.traction[:, None] * np.cross(Xc, t.polarity)).sum(axis=0)
        np.testing.assert_allclose(np.linalg.norm(t.polarity, axis=1), 1.0, atol=1e-12)
    else:
        net = (t.traction[:, None] * t.polarity).sum(axis=0)
        # The springs follow the translation: f changes by exactly -kappa p . (Xc - Xc0).
        d = np.array([t.geometry.displacement(a, b) for a, b in zip(Xc0, Xc)])
        np.testing.assert_allclose(t.traction, f0 - KAPPA * np.sum(t.polarity * d, axis=1), atol=1e-14)
    assert np.linalg.norm(net) < 1e-12 * np.abs(t.traction).sum()
    assert energy(t) == pytest.approx(W0, rel=1e-12)
    np.testing.assert_allclose(t.bond_lengths(), L0, rtol=1e-10)


@pytest.mark.parametrize("geometry", ["sphere", "flat"])
def test_a_load_step_without_t1_is_reversible(geometry, sphere_rest, flat_rest):
    t = sphere_rest if geometry == "sphere" else flat_rest
    qs = _driver(t, delta=0.01, tol=1e-9)
    qs.load()  # come to rest under a load first
    X0, f0, p0 = (qs.sim.tissue.vertices.copy(), qs.sim.tissue.traction.copy(), qs.sim.tissue.polarity.copy())
    up = qs.load(0.01)
    X1 = qs.sim.tissue.vertices.copy()
    down = qs.load(-0.01)
    assert up.n_t1 == down.n_t1 == 0 and up.converged and down.converged
    moved = np.abs(qs.sim.tissue.geometry.displacement(X0, X1)).max()
    back = np.abs(qs.sim.tissue.geometry.displacement(X0, qs.sim.tissue.vertices)).max()
    assert moved > 1e-4
    assert back < 1e-3 * moved
    np.testing.assert_allclose(qs.sim.tissue.traction, f0, atol=1e-3 * KAPPA * 0.01)
    np.testing.assert_allclose(qs.sim.tissue.polarity, p0, atol=1e-6)
    assert qs.D == pytest.approx(0.01)


def test_the_spring_identity_holds_after_every_load_step_on_the_flat_sheet(flat_rest):
    # Polarities fixed (re-projected only: on the flat sheet they never change), no T1s: the
    # identity F = kappa D - kappa <p . (Xc - Xc(0))> holds to rounding.
    qs = _driver(flat_rest, delta=0.02, transport="project")
    t = qs.sim.tissue
    Xc0, p = t.centres(), t.polarity.copy()
    for _ in range(5):
        s = qs.load()
        assert s.n_t1 == 0
        d = np.array([t.geometry.displacement(a, b) for a, b in zip(Xc0, t.centres())])
        rhs = KAPPA * s.D - KAPPA * np.mean(np.sum(p * d, axis=1))
        assert s.F_after == pytest.approx(rhs, rel=1e-9, abs=1e-15)
        assert s.F_before - s.F_after > 0  # the tissue gives a little along its tractions


def test_the_spring_identity_holds_on_the_sphere_with_co_rotating_polarities(sphere_rest):
    qs = _driver(sphere_rest, delta=0.02)
    t = qs.sim.tissue
    Xc0, p0 = t.centres(), t.polarity.copy()
    for _ in range(4):
        s = qs.load()
    lag = KAPPA * s.D - s.F_after
    rhs = KAPPA * np.mean(np.sum(0.5 * (p0 + t.polarity) * (t.centres() - Xc0), axis=1))
    assert lag > 0
    assert lag == pytest.approx(rhs, rel=0.02)


def test_without_t1s_slow_driven_loading_converges_to_the_quasistatic_curve(sphere_rest):
    # A stiff spring (kappa = 0.2) makes the slowest mode, the rigid rotation the springs stop
    # at a rate ~ kappa / 4, fast enough for driven runs to reach the limit in seconds.
    kappa, D = 0.2, 0.04
    sim = Simulation(sphere_rest, kappa=kappa, v=0.0, dt=0.02, l_T1=0.002)
    qs = QuasistaticDriver(sim, delta=0.01, tol=1e-6)
    steps = [qs.load() for _ in range(4)]
    assert sum(s.n_t1 for s in steps) == 0
    Fq = np.array([s.F_after for s in steps])
    assert np.all(np.diff(Fq) > 0) and Fq[-1] < kappa * D
    F = {}
    for v in (1e-4, 5e-5):
        out = Simulation(sphere_rest, kappa=kappa, v=v, dt=0.02, l_T1=0.002, record_stride=100).advance(
            int(round(D / v / 0.02)))
        assert out.series[-1, 1] == pytest.approx(D)
        F[v] = out.series[-1, 2]
    # Driven runs lag the quasistatic state by an amount linear in v: it halves with v, and
    # the extrapolation to v = 0 lands on the quasistatic curve.
    lag1, lag2 = F[1e-4] - Fq[-1], F[5e-5] - Fq[-1]
    assert lag2 > 0 and lag2 / lag1 == pytest.approx(0.5, abs=0.08)
    assert 2 * F[5e-5] - F[1e-4] == pytest.approx(Fq[-1], rel=2e-3)


def test_adaptive_steps_reach_the_same_rest_in_fewer_steps(sphere_rest):
    out = {}
    for adaptive in (False, True):
        sim = Simulation(sphere_rest, kappa=KAPPA, v=0.0, dt=0.01, l_T1=0.002)
        qs = QuasistaticDriver(sim, delta=0.02, tol=1e-7, adaptive=adaptive)
        steps = [qs.load() for _ in range(3)]
        out[adaptive] = (np.array([s.F_after for s in steps]), sum(s.steps for s in steps),
                         sim.tissue.vertices.copy(), steps)
    F0, n0, X0, s0 = out[False]
    F1, n1, X1, s1 = out[True]
    np.testing.assert_allclose(F1, F0, rtol=1e-5)
    assert np.abs(X1 - X0).max() < 1e-4
    assert n1 < n0 / 5, (n1, n0)
    # The relaxation times are the model's time either way (to the rest tolerance).
    np.testing.assert_allclose([s.relax_time for s in s1], [s.relax_time for s in s0], rtol=0.02)


def test_adaptive_steps_fall_back_to_the_safe_t1_bound_near_a_collapsing_bond(sphere_rest):
    # At the engine's limit dt = l_T1 / Lambda a collapsing bond can stall just above l_T1 at
    # v = 0; near a bond at the threshold the step is the safe l_T1 / (2 Lambda) instead.
    sim = Simulation(sphere_rest, kappa=KAPPA, v=0.0, dt=0.02, l_T1=0.002)
    qs = QuasistaticDriver(sim, delta=0.01)
    assert qs.dt_floor == pytest.approx(0.01)
    t = sim.tissue
    i, j = t.bonds[0]
    e = t.geometry.displacement(t.vertices[i], t.vertices[j])
    t.vertices[j] = t.geometry.put_back(t.vertices[i] + e * (0.0021 / np.linalg.norm(e)))
    assert qs.step_size(0.02) == pytest.approx(0.01)
    l_min = t.bond_lengths().min()
    assert l_min < 0.0022
    assert qs.step_size(0.0) == pytest.approx(l_min / (2 * t.Lambda))  # l_min / (2 Lambda) caps it
    assert QuasistaticDriver(Simulation(sphere_rest, kappa=KAPPA, v=0.0, dt=0.005, l_T1=0.002),
                             delta=0.01).dt_floor == pytest.approx(0.005)


def test_a_relaxation_is_given_up_only_after_max_relax_time_without_a_new_t1():
    # The give-up clock restarts at every new T1, so an avalanche is not cut while it goes on.
    sim = Simulation(vf.sphere_tissue(30, 4), kappa=0.1, v=0.0, dt=0.02, l_T1=0.002)
    sim.advance(1000, active=False)
    qs = QuasistaticDriver(sim, delta=0.05, tol=5e-5)
    for _ in range(30):
        before = sim.tissue.copy()
        step = qs.load()
        if step.n_t1:
            break
    assert step.n_t1 and step.converged
    first = float(step.event_times[0] - (step.clock - step.relax_time))  # into the relaxation
    m = first + 1.0
    assert step.relax_time > first + m  # the full relaxation outlasts the test's limit
    again = QuasistaticDriver(Simulation(before, kappa=0.1, v=0.0, dt=0.02, l_T1=0.002), delta=0.05, tol=5e-5,
                              max_relax_time=m)
    cut = again.load()
    assert not cut.converged and cut.n_t1 == step.n_t1
    # It ran on past m (a T1 came before m), and stopped within one check after first + m.
    res = again.check_every * again.dt_cap
    assert first + m - 1e-9 <= cut.relax_time <= first + m + res + 1e-9


def test_bad_driver_arguments_are_refused(sphere_rest):
    driven = Simulation(sphere_rest, kappa=KAPPA, v=1e-3, dt=0.02, l_T1=0.002)
    with pytest.raises(ValueError, match="v = 0"):
        QuasistaticDriver(driven, delta=0.01)
    sim = Simulation(sphere_rest, kappa=KAPPA, v=0.0, dt=0.02, l_T1=0.002)
    for kw, word in (({"delta": 0.0}, "delta"), ({"delta": 0.01, "tol": 0.0}, "tol"),
                     ({"delta": 0.01, "check_every": 0}, "check_every")):
        with pytest.raises(ValueError, match=word):
            QuasistaticDriver(sim, **kw)


def test_quasistatic_config_is_checked():
    with pytest.raises(vf.ConfigError, match="rest_tol"):
        make_config(driver="quasistatic", delta=0.02, rest_tol=1e-3)
    with pytest.raises(vf.ConfigError, match="delta"):
        make_config(driver="quasistatic", delta=0.5, until=0.2)
    with pytest.raises(vf.ConfigError, match="driver"):
        make_config(driver="static")
    cfg = make_config(driver="quasistatic", delta=0.02).resolved()
    assert cfg.rest_tol == pytest.approx(0.01 * 0.02 / 100) and cfg.rest_max_time == 5000.0
    with pytest.raises(vf.ConfigError, match="rest_max_time"):
        make_config(driver="quasistatic", rest_max_time=0.0)


# Yields (its first avalanche) at D = 0.95, within about ten seconds.
QS_RUN = dict(driver="quasistatic", n_cells=30, kappa=0.1, Lambda=0.1, delta=0.05, until=1.0, relax=20.0,
              seed=4, snapshot_every=0.05)


@pytest.fixture(scope="module")
def qs_run(tmp_path_factory):
    out = tmp_path_factory.mktemp("qs") / "run"
    run_simulation(make_config(**QS_RUN), out)
    return open_run(out)


def test_a_quasistatic_run_directory_holds_every_load_step_and_its_avalanches(qs_run):
    r = qs_run
    assert r.quasistatic and r.status["status"]["finished"]
    ls = r.load_steps
    n = len(ls["D"])
    assert n == 20
    np.testing.assert_allclose(ls["D"].values, 0.05 * np.arange(1, n + 1), rtol=1e-12)
    assert bool(ls["converged"].values.all())
    # One series row per load step (plus the start), vt = D, F = F_after.
    np.testing.assert_array_equal(r.series["vt"].values[1:], ls["D"].values)
    np.testing.assert_array_equal(r.series["F"].values[1:], ls["F_after"].values)
    n_av = int((ls["n_t1"].values > 0).sum())
    assert n_av >= 1, "the run must yield within its displacement"
    assert r.bond_lengths.shape[0] == n_av
    assert int(ls["n_t1"].values.sum()) == int((r.events.phase == "drive").sum())
    # The relaxation clock: load-step times add up their relaxation times, T1s fall inside them.
    np.testing.assert_allclose(ls["time"].values, np.cumsum(ls["relax_time"].values), rtol=1e-12)
    ev = r.events[r.events.phase == "drive"]
    k = np.searchsorted(ls["time"].values, ev.time.values)
    assert np.all(ls["n_t1"].values[k] > 0)
    # Every snapshot after its load step: the avalanche size from the driver equals the sum of
    # the per-cell traction drops between the stored states before and after its relaxation.
    assert r.n_snapshots == n + 1  # the start, then after every load step (the last one is the end)
    av = QuasistaticAvalanches(ls["D"].values, ls["F_before"].values, ls["F_after"].values, ls["n_t1"].values,
                               ls["relax_time"].values, n_cells=30, kappa=0.1).run().results
    k_av = np.flatnonzero(ls["n_t1"].values > 0)
    drops = []
    for k in k_av:
        before = r.state(k).traction + 0.1 * 0.05  # the state at rest before the load, loaded
        after = r.state(k + 1).traction
        drops.append(np.sum(before - after) / 0.1)
    np.testing.assert_allclose(av.sizes, drops, rtol=1e-9)
    assert av.n_avalanches == n_av and np.all(av.durations > 0) and np.all(av.n_t1 > 0)


def test_a_stopped_quasistatic_run_resumes_bit_identically(qs_run, tmp_path):
    out = tmp_path / "part"
    cfg = make_config(**{**QS_RUN, "snapshot_every": None})
    run_simulation(cfg, out, stop_at=0.5)
    assert open_run(out).status["status"]["state"] == "stopped"
    resume_run(out)
    a, b = open_run(out), qs_run
    for k in ("D", "F_before", "F_after", "n_t1", "relax_time", "residual"):
        np.testing.assert_array_equal(a.load_steps[k].values, b.load_steps[k].values)
    np.testing.assert_array_equal(a.series["F"].values, b.series["F"].values)
    np.testing.assert_array_equal(a.series["time"].values, b.series["time"].values)
    np.testing.assert_array_equal(a.events.to_numpy(), b.events.to_numpy())
    np.testing.assert_array_equal(a.state(-1).vertices, b.state(-1).vertices)


def test_analyze_takes_the_quasistatic_avalanches_without_a_delta_t_scan(qs_run):
    from vertexflow.analysis.report import AnalysisOptions, analyze_runs, run_data_from_run

    rd = run_data_from_run(qs_run)
    assert rd.v == 0.0 and rd.quasistatic
    rep = analyze_runs([rd], AnalysisOptions(n_boot=20, steady_from=0.5))
    assert rep.choices["dt_sample_rule"].startswith("none")
    av = rep.objects["avalanches"][(30, 0.0)]
    assert isinstance(av, QuasistaticAvalanches)
    D = qs_run.load_steps["D"].values
    n = qs_run.load_steps["n_t1"].values
    assert av.results.n_avalanches == int(((n > 0) & (D >= 0.5)).sum()) >= 1
    names = [row["name"] for row in rep.exponents_rows]
    assert "F_qs(N=30)" in names


@pytest.mark.slow
def test_invariants_hold_after_two_thousand_quasistatic_steps_through_yielding(tmp_path):
    # 2000 load steps of delta = 0.005 through the elastic rise, the first avalanches and
    # yielding (measured with 0.9.0: 32 avalanches, 548 460 T1s, nearly all flip-backs; about
    # 50 s). The tissue loads to F = 0.22, near tearing, where any change of the trajectory
    # can end the run in a fold or tear of the model's own (docs/quasistatic.md). The experiment runs
    # of docs/quasistatic.md go to 3000 load steps, and their final states pass the same checks.
    out = tmp_path / "soak"
    cfg = make_config(driver="quasistatic", n_cells=30, kappa=0.05, Lambda=0.1, dt=0.02, delta=0.005, until=10.0,
                      rest_tol=5e-5, relax=20.0, seed=7, snapshot_every=1.0)
    # A fold or tear of the model's own may end it early: the engine must then stop with its
    # message, and everything before it must hold the invariants (0.10.0 with the C2 area blend:
    # a 9-sided tether tears at load step 1686, after 36 avalanches and 2 058 T1s).
    try:
        run_simulation(cfg, out, check_every=100)  # the full validator every 100 load steps
        torn = False
    except UnstableError as err:
        assert "inverted or folded" in str(err), err
        torn = True
    r = open_run(out)
    ls = r.load_steps
    assert len(ls["D"]) == 2000 or (torn and len(ls["D"]) >= 500), len(ls["D"])
    assert int(ls["n_t1"].values.sum()) >= 1000 and int((ls["n_t1"].values > 0).sum()) >= 10
    assert r.n_snapshots >= 3
    for i in range(r.n_snapshots):
        t = r.state(i)
        validate(t)
        assert t.cell_sides.min() >= 3
        assert t.n_vertices - t.n_bonds + t.n_cells == 2
        np.testing.assert_allclose(np.linalg.norm(t.polarity, axis=1), 1.0, atol=1e-9)
        assert np.all(t.signed_areas() > 0)
        assert t.bond_lengths().min() > 0



def test_a_mixed_set_scans_delta_t_on_the_driven_runs_and_keeps_the_quasistatic_avalanches(qs_run):
    from tests.analysis.conftest import make_fake_run
    from vertexflow.analysis.report import AnalysisOptions, RunData, analyze_runs, run_data_from_run

    keys = ("n_cells", "v", "kappa", "time", "F", "vt", "bond_lengths", "bond_time", "l_T1")
    driven = [RunData(**{k: d[k] for k in keys}) for d in (make_fake_run(30, v, seed=3) for v in (0.004, 0.016))]
    rep = analyze_runs([run_data_from_run(qs_run), *driven],
                       AnalysisOptions(n_boot=20, steady_from=0.5, dt_values=[0.5, 1.0, 2.0]))
    # The reference group is the slowest driven one (the quasistatic runs end the flow curve).
    assert (rep.choices["reference_group"]["n_cells"], rep.choices["reference_group"]["v"]) == (30, 0.004)
    assert "avalanche_scan" in rep.tables  # on the slowest driven group
    av = rep.objects["avalanches"]
    assert isinstance(av[(30, 0.0)], QuasistaticAvalanches)
    assert not isinstance(av[(30, 0.004)], QuasistaticAvalanches) and av[(30, 0.004)].results.n_avalanches > 100
    fp = rep.tables["flow_points"]
    assert sorted(fp.v) == [0.0, 0.004, 0.016]
    # The flow curve through the limit: the quasistatic mean is the v = 0 point, so F_c is
    # measured; with two driven speeds the fit has no freedom left and passes through all three.
    got = {r["name"]: r for r in rep.exponents_rows}
    assert "beta_qs" in got and got["beta_qs"]["notes"] == "dof 0"
    f_qs = float(fp.F_mean[fp.v == 0].iloc[0])
    assert rep.get("F_c_qs(N=30)")[0] == pytest.approx(f_qs, abs=1e-9)
    assert "flow_curve_qs" in rep.figures


def _stored_state(name):
    from pathlib import Path

    from vertexflow.engine.geometry import geometry_from_config

    state = dict(np.load(Path(__file__).parents[1] / "data" / name))
    return Simulation.from_state(state, geometry_from_config("sphere", 100))


# Three load steps of N = 100 runs that did not come to rest: in each, a small centroid
# triangle sat at the edge of the area's blend (s = 0.249 against TILT = 0.25), where the
# cubic blend of 0.9 had a jump in the stiffness, and held the relaxation in a step-to-step
# oscillation with no T1 (docs/quasistatic.md). With the C2 blend of 0.10 (geometry.tilt_weight)
# each rests, whatever the back-off rule: the back-off and its patience only shortened some.
#   qs_stall_n100: seed 1, delta = 0.02, D = 36.62 (0.7.0); force near 2e-3 for 1500 time units.
#   qs_saturated_n100: the eighth of 40 load steps from it; flat at 3.5e-3 on growth alone.
#   qs_blend_kink_n100: seed 1, delta = 0.04, D = 48.40 (0.10.0 before the C2 blend): an
#   avalanche of 11 T1s cut at 5061 time units, then ten load steps with no T1 at 1e-2 to 3e-2.

@pytest.mark.parametrize("rule", ["back-off", "growth-only", "none"])
def test_the_stored_stalls_come_to_rest_whatever_the_back_off(monkeypatch, rule):
    from vertexflow.drivers import quasistatic

    if rule == "growth-only":
        monkeypatch.setattr(quasistatic, "BACKOFF_PATIENCE", 0)
    back_off = rule != "none"
    step = QuasistaticDriver(_stored_state("qs_stall_n100.npz"), delta=0.02, tol=2e-6, max_relax_time=1500.0,
                             back_off=back_off).load()
    assert step.n_t1 == 0 and step.converged and step.relax_time < 1000.0, step
    step = QuasistaticDriver(_stored_state("qs_saturated_n100.npz"), delta=0.02, tol=1e-5, max_relax_time=1500.0,
                             back_off=back_off).load()
    assert step.n_t1 == 0 and step.converged and step.relax_time < 1000.0, step


def test_the_avalanche_held_at_the_blends_edge_comes_to_rest():
    drv = QuasistaticDriver(_stored_state("qs_blend_kink_n100.npz"), delta=0.04, tol=4e-6, max_relax_time=2000.0)
    first = drv.load()
    assert first.n_t1 == 11 and first.converged and first.relax_time < 1500.0, first
    second = drv.load()  # with the cubic blend: no T1, not at rest after 5000 time units
    assert second.n_t1 == 0 and second.converged and second.relax_time < 1000.0, second

"""Uniform shear in the sheared box: elastic loading against the modulus of the Hessian, and
athermal quasistatic shear whose avalanches are its relaxations with T1s (docs/shear.md)."""

import numpy as np
import pytest

import vertexflow as vf
from vertexflow.drivers import shear as sh
from vertexflow.engine.mesh import validate


@pytest.fixture(scope="module")
def at_rest():
    """A 64-cell tissue in the sheared box, at rest at zero strain."""
    q = sh.QuasistaticShear(sh.sheared_tissue(vf.periodic_tissue(64, 3, points="lloyd", lloyd_steps=3)))
    assert q.relax().converged
    return q.tissue


def test_elastic_loading_under_shear_is_linear_with_the_modulus_of_the_hessian(at_rest):
    G = sh.shear_modulus(at_rest)
    assert G.zero_modes == 2  # the two translations of the flat box
    assert 0 < G.G < G.G_affine  # the non-affine relaxation softens the affine response
    q = sh.QuasistaticShear(at_rest, delta_gamma=2e-4, tol=1e-8)
    s0 = sh.stress(q.tissue)
    steps = [q.step() for _ in range(6)]
    assert all(s.n_t1 == 0 and s.converged for s in steps)
    gamma = np.array([0.0] + [s.gamma for s in steps])
    sigma = np.array([s0] + [s.sigma_after for s in steps])
    slope, intercept = np.polyfit(gamma, sigma, 1)
    # linear: the points lie on the line to far better than the rise over the window
    assert np.abs(sigma - (slope * gamma + intercept)).max() < 1e-3 * (sigma[-1] - sigma[0])
    # the slope of the quasistatic loading is the modulus of the Hessian (measured: 0.15 %)
    assert slope == pytest.approx(G.G, rel=0.01)
    # and each strain step is first affine (the stress rises by G_affine d_gamma), then relaxes
    for s, prev in zip(steps, sigma[:-1]):
        assert s.sigma_before - prev == pytest.approx(G.G_affine * 2e-4, rel=0.02)


def test_quasistatic_shear_yields_through_avalanches_that_are_its_relaxations_with_t1s(at_rest):
    q = sh.QuasistaticShear(at_rest, delta_gamma=5e-3)
    steps = [q.step() for _ in range(300)]
    assert all(s.converged for s in steps)
    assert all(s.n_t1 == len(s.bonds) for s in steps)
    avalanches = [s for s in steps if s.n_t1]
    assert len(avalanches) >= 5 and sum(s.n_t1 for s in avalanches) >= 30
    # a relaxation without T1s only relaxes the affine step's non-affine part: no drop beyond it
    G = sh.shear_modulus(at_rest)
    elastic = [s for s in steps if not s.n_t1]
    assert all(s.sigma_after - s.sigma_before > -G.G_affine * 5e-3 for s in elastic)
    # the avalanches drop the stress (sizes S = A d_sigma / kappa_gamma, positive), and the
    # stress-strain curve saturates: it stops rising once the tissue flows
    sizes = np.array([q.size(s) for s in avalanches])
    assert (sizes > 0).mean() >= 0.8
    sigma = np.array([s.sigma_after for s in steps])
    assert sigma[:20].max() < sigma[150:].mean() and sigma[150:].max() < 2 * sigma[150:].mean()
    # the network keeps every invariant
    t = q.tissue
    validate(t)
    assert (t.cell_sides >= 3).all() and (t.signed_areas() > 0).all()
    assert t.areas().sum() == pytest.approx(t.geometry.area, rel=1e-10)
    assert q.gamma == pytest.approx(300 * 5e-3)


def test_shearing_needs_the_sheared_box_and_a_strain_step():
    sphere = vf.sphere_tissue(20, 1)
    with pytest.raises(ValueError, match="from an unsheared flat box, not from the sphere"):
        sh.sheared_tissue(sphere)
    with pytest.raises(TypeError, match="needs a tissue in the sheared box"):
        sh.stress(vf.periodic_tissue(16, 1))
    t = sh.sheared_tissue(vf.periodic_tissue(16, 1))
    with pytest.raises(ValueError, match="delta_gamma must be a finite non-zero strain"):
        sh.QuasistaticShear(t, delta_gamma=0.0)
    with pytest.raises(ValueError, match="kappa_gamma must be > 0"):
        sh.QuasistaticShear(t, kappa_gamma=0.0)


# --------------------------------------------------------------------------- the driven shear

def _same(a, b):
    for k in a:
        np.testing.assert_array_equal(np.asarray(a[k]), np.asarray(b[k]), err_msg=k)


def test_a_driven_shear_run_resumes_bit_for_bit(at_rest):
    kw = dict(shear_rate=1e-2, dt=0.02, record_stride=25)
    whole = sh.DrivenShear(at_rest, **kw)
    whole.record()
    c = whole.advance(9000)
    assert whole.counters[0] > 0  # T1s happened: the resume crosses flips
    half = sh.DrivenShear(at_rest, **kw)
    half.record()
    c1 = half.advance(4000)
    state = half.get_state()
    resumed = sh.DrivenShear.from_state(state, sh.ShearedBox(at_rest.geometry.Lx, at_rest.geometry.Ly))
    c2 = resumed.advance(5000)
    _same(whole.get_state(), resumed.get_state())
    np.testing.assert_array_equal(c.series, np.concatenate([c1.series, c2.series]))
    np.testing.assert_array_equal(c.events, np.concatenate([c1.events, c2.events]))
    assert resumed.tissue.geometry == whole.tissue.geometry and whole.tissue.geometry.gamma == whole.gamma


def test_the_driven_shear_loads_the_spring_and_yields_through_stress_drops_with_t1s(at_rest):
    sim = sh.DrivenShear(at_rest, shear_rate=1e-2, dt=0.02, record_stride=10)
    sim.record()
    s = sim.advance(20000).series
    cols = {name: s[:, k] for k, name in enumerate(sh.SHEAR_SERIES_VARS)}
    t = cols["time"]
    assert np.allclose(cols["gamma_drive"], 1e-2 * t, rtol=1e-12)
    # the spring law: sigma = kappa_gamma (gamma_drive - gamma) + its start, at every sample
    np.testing.assert_allclose(cols["sigma"], sim.sparams[sh.S_KAPPA] * (cols["gamma_drive"] - cols["gamma"] + cols["gamma"][0]),
                               atol=1e-9)
    # the box follows the tissue's stress: gammadot = mu_gamma (sigma - sigma_xy), on average
    rate = np.gradient(cols["gamma"], t)
    np.testing.assert_allclose(np.mean(rate[5:-5]), np.mean(sh.MU_GAMMA * (cols["sigma"] - cols["sigma_xy"])[5:-5]),
                               rtol=0.05)
    # yielding: T1s, and the stress drops during them
    n_t1 = cols["n_t1"]
    assert n_t1[-1] >= 8
    drops = np.flatnonzero(np.diff(cols["sigma"]) < 0)
    assert len(drops) and np.diff(n_t1)[drops].sum() > 0
    t_ = sim.tissue
    validate(t_)
    assert (t_.signed_areas() > 0).all() and t_.areas().sum() == pytest.approx(t_.geometry.area, rel=1e-10)


def test_an_imposed_strain_rate_strains_the_box_uniformly_and_records_the_tissues_stress(at_rest):
    sim = sh.DrivenShear(at_rest, shear_rate=2e-3, drive="rate", dt=0.02, record_stride=50)
    s = sim.advance(2000).series
    cols = {name: s[:, k] for k, name in enumerate(sh.SHEAR_SERIES_VARS)}
    np.testing.assert_allclose(cols["gamma"], 2e-3 * cols["time"], rtol=1e-9, atol=1e-12)
    # sigma is the tissue's stress of the step before the sample, sigma_xy the sample's own
    np.testing.assert_allclose(cols["sigma"], cols["sigma_xy"], atol=2e-3 * 0.02 * 0.1)


def test_the_driven_shear_refuses_what_it_cannot_run(at_rest):
    with pytest.raises(ValueError, match="drive must be one of spring, rate"):
        sh.DrivenShear(at_rest, shear_rate=1e-3, drive="stress")
    with pytest.raises(ValueError, match="kappa_gamma must be finite and > 0"):
        sh.DrivenShear(at_rest, shear_rate=1e-3, kappa_gamma=0.0)
    with pytest.raises(ValueError, match="shear_rate must be finite"):
        sh.DrivenShear(at_rest, shear_rate=np.nan)
    with pytest.raises(TypeError, match="needs a tissue in the sheared box"):
        sh.DrivenShear(vf.periodic_tissue(16, 1), shear_rate=1e-3)
    pulled = at_rest.copy()
    pulled.traction[:] = 0.1
    with pytest.raises(ValueError, match="carries no traction"):
        sh.DrivenShear(pulled, shear_rate=1e-3)


def test_the_driven_shears_avalanches_are_found_by_the_traction_analysis(at_rest):
    """One analysis for both drivings: ``Avalanches`` on the spring's stress, with the box area for
    ``N`` and ``kappa_gamma`` for ``kappa``, gives ``S = A d sigma / kappa_gamma``; the large ones
    are where the T1s are."""
    from vertexflow.analysis import Avalanches

    sim = sh.DrivenShear(at_rest, shear_rate=1e-2, dt=0.02, record_stride=10)
    sim.record()
    s = sim.advance(30000).series
    cols = {name: s[:, k] for k, name in enumerate(sh.SHEAR_SERIES_VARS)}
    A = at_rest.geometry.area
    assert A == pytest.approx(64)
    r = Avalanches(cols["time"], cols["sigma"], n_cells=int(round(A)), kappa=sh.KAPPA_GAMMA, dt_sample=0.2).run().results
    assert r.n_avalanches >= 3
    # the samples the analysis took at its grid times: the last recorded at or before each
    k_start = np.searchsorted(cols["time"], r.starts, side="right") - 1
    k_end = np.searchsorted(cols["time"], r.ends, side="right") - 1
    np.testing.assert_allclose(r.sizes, A * (cols["sigma"][k_start] - cols["sigma"][k_end]) / sh.KAPPA_GAMMA,
                               rtol=1e-9)
    big = r.sizes > np.median(r.sizes)
    t1_in = cols["n_t1"][k_end] - cols["n_t1"][np.maximum(k_start - 1, 0)]
    assert (t1_in[big] > 0).mean() >= 0.8


@pytest.mark.slow
def test_quasistatic_shear_converges_in_its_strain_step(at_rest):
    """Halving the strain step finds the same avalanches: AQS follows one path of minima, and a
    step small against the strain between avalanches neither skips nor merges them; the sizes
    differ only by the resolution of the stress before each (docs/shear.md)."""
    found = {}
    for dg in (2e-3, 1e-3):
        q = sh.QuasistaticShear(at_rest, delta_gamma=dg)
        sizes, where = [], []
        for k in range(int(round(1.6 / dg))):
            s = q.step()
            if s.n_t1:
                sizes.append(q.size(s))
                where.append(s.gamma)
        found[dg] = (np.array(sizes), np.array(where), s.sigma_after)
    (s2, g2, end2), (s1, g1, end1) = found[2e-3], found[1e-3]
    assert len(s2) >= 5 and len(s1) == len(s2)
    np.testing.assert_allclose(g1, g2, atol=2e-3)  # each avalanche within one coarse step
    np.testing.assert_allclose(s1, s2, rtol=0.1)
    assert end1 == pytest.approx(end2, rel=1e-4)  # the same minimum at the end, to the rest tolerance


def test_the_cell_pass_sums_the_stress_of_the_bonds_across_t1s(at_rest):
    """The time loop takes ``sigma_xy`` from the cell pass (``kernels.batches_shear_sum``, each
    cell's edges once, in fixed point), not from a second pass over the bonds: with an imposed
    rate the stress a step records is the one its box step used, which must be the bonds' sum
    (``ShearedBox.stress``) at the positions the step started from, T1s and relaid-out batches
    included."""
    sim = sh.DrivenShear(at_rest, shear_rate=2e-2, dt=0.02, record_stride=1, drive="rate")
    sim.record()
    s = sim.advance(12000).series
    cols = {name: s[:, k] for k, name in enumerate(sh.SHEAR_SERIES_VARS)}
    assert cols["n_t1"][-1] >= 3
    np.testing.assert_allclose(cols["sigma"][1:], cols["sigma_xy"][:-1], rtol=0, atol=1e-13)


@pytest.mark.parametrize("where", ["stress", "vertex"])
def test_a_driven_shear_that_goes_non_finite_stops_with_its_last_positions(at_rest, where):
    """A spring stress or a vertex that is not finite stops the driven shear with a message at
    the step it happened, and the move and affine flow of that step never happen: a rate that is
    not finite moves nothing, and a vertex that is not finite leaves its cell with no positive
    area, which the cell pass reports before any move."""
    from vertexflow.errors import UnstableError

    sim = sh.DrivenShear(at_rest, shear_rate=1e-2, dt=0.02, record_stride=10)
    sim.advance(20)
    if where == "stress":
        sim.box[1] = np.nan
    else:
        sim.tissue.vertices[0, 0] = np.nan
    before = sim.tissue.vertices.copy()
    with pytest.raises(UnstableError) as err:
        sim.advance(10)
    assert sim.step == 20 and err.value.step == 20
    if where == "stress":
        assert err.value.cause == "nonfinite"
    else:  # its area is not positive: a cell turned over while the box was sheared, and it says so
        assert err.value.cause == "crushed" and err.value.cell is not None
        assert "while sheared at shear_rate = 0.01" in str(err.value) and "passive" not in str(err.value)
    np.testing.assert_array_equal(sim.tissue.vertices, before)  # (NaN where it was NaN)
    if where == "vertex":  # with the box held, the relaxation's message
        held = sh.DrivenShear(at_rest, shear_rate=1e-2, dt=0.02, record_stride=10)
        held.tissue.vertices[0, 0] = np.nan
        with pytest.raises(UnstableError, match="into the passive relaxation"):
            held.advance(10, active=False)

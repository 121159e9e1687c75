import pytest

from vertexflow.runs.config import RunConfig, dt_max, load_config_file, make_config
from vertexflow.errors import ConfigError


def test_defaults_are_valid_and_resolved():
    cfg = make_config().resolved()
    assert cfg.n_cells == 200 and cfg.Lambda == 0.1 and cfg.kappa == 0.01
    assert cfg.record_every == pytest.approx(1.0)  # min(1, (2 / 1e-3) / 1000)
    assert cfg.duration == pytest.approx(2000.0)


@pytest.mark.parametrize("key,value,words", [
    ("n_cells", -5, "n_cells"), ("n_cells", 3, "n_cells"), ("kappa", 0.0, "kappa"),
    ("kappa", -1.0, "kappa"), ("dt", 0.5, "dt"), ("v", 0.0, "v"), ("l_T1", 0.0, "l_T1"),
    ("t1_ratio", 0.9, "t1_ratio"), ("until", -1.0, "until"), ("seed", -1, "seed"),
])
def test_bad_values_name_the_parameter(key, value, words):
    with pytest.raises(ConfigError) as e:
        make_config(**{key: value})
    msg = str(e.value)
    assert words in msg and "\n" not in msg


def test_dt_bound_is_explained():
    with pytest.raises(ConfigError, match=r"dt = 0.5 is too large \(stability\).*<= "):
        make_config(dt=0.5, l_T1=0.1)
    assert make_config(dt=dt_max(0.1, 0.002)).dt == dt_max(0.1, 0.002)


def test_a_step_beyond_the_t1_bound_needs_asking_for_and_stability_still_holds():
    with pytest.raises(ConfigError, match=r"dt = 0.1 is too large \(collapsing bonds would step over"):
        make_config(dt=0.1)
    assert make_config(dt=0.1, allow_large_dt=True).dt == 0.1
    with pytest.raises(ConfigError, match=r"dt = 0.2 is too large \(stability\)"):
        make_config(dt=0.2, allow_large_dt=True)
    with pytest.raises(ConfigError, match="allow_large_dt: must be true or false"):
        make_config(dt=0.01, allow_large_dt=1)


def test_unknown_key_is_refused_with_the_allowed_ones():
    with pytest.raises(ConfigError, match="unknown parameter 'kapa'.*kappa"):
        make_config(kapa=0.1)


def test_config_file_round_trip(tmp_path):
    p = tmp_path / "c.toml"
    p.write_text("n_cells = 50\nkappa = 0.02\n")
    assert make_config(**load_config_file(p)).kappa == 0.02
    p.write_text("[config]\nn_cells = 60\n")
    # A run's [config] table without format_version is format 1: it co-rotated its polarities
    # and started from plain Voronoi cells, and loads so whatever today's defaults are.
    assert load_config_file(p) == {"n_cells": 60, "polarity_transport": "corotate", "conventions": "model",
                                   "initial_points": "voronoi"}
    p.write_text("n_cells = \n")
    with pytest.raises(ConfigError, match="not valid TOML"):
        load_config_file(p)


def test_config_is_frozen():
    cfg = RunConfig()
    with pytest.raises(Exception):
        cfg.kappa = 1.0


def test_dt_beyond_the_t1_bound_is_refused():
    # Lambda dt > l_T1: a collapsing bond can step over the T1 window.
    with pytest.raises(ConfigError, match=r"T1 threshold.*<= 0.02"):
        make_config(dt=0.03, l_T1=0.002)
    assert make_config(dt=0.03, l_T1=0.04).dt == 0.03


def test_implicit_steps_resolve_their_cap_and_tolerance():
    from vertexflow.runs.config import IMPLICIT_TOL, adaptive_dt_cap

    cfg = make_config(dt_mode="implicit").resolved()
    assert cfg.implicit and cfg.adaptive
    assert cfg.implicit_tol == IMPLICIT_TOL
    assert cfg.dt_cap == max(cfg.dt, adaptive_dt_cap(cfg.Lambda, cfg.kappa))
    assert make_config(dt_mode="implicit", implicit_tol=1e-3).resolved().implicit_tol == 1e-3
    assert make_config(dt_mode="adaptive").resolved().implicit_tol is None


@pytest.mark.parametrize("kw,words", [
    ({"implicit_tol": 1e-4}, "needs dt_mode = 'implicit'"),
    ({"dt_mode": "adaptive", "implicit_tol": 1e-4}, "needs dt_mode = 'implicit'"),
    ({"dt_mode": "implicit", "implicit_tol": -1.0}, "implicit_tol"),
    ({"dt_mode": "implicit", "driver": "quasistatic", "delta": 0.02}, "for driven runs"),
    ({"dt_mode": "implicit", "geometry": "sheared"}, "not for the sheared box"),
])
def test_implicit_steps_refuse_what_they_cannot_do(kw, words):
    with pytest.raises(ValueError, match=words):
        make_config(**kw)


def test_unknown_key_names_the_closest_public_one():
    with pytest.raises(ConfigError) as e:
        make_config(kapa=0.1)
    msg = str(e.value)
    assert "did you mean 'kappa'?" in msg and "initial_sha256" not in msg
    with pytest.raises(ConfigError, match="did you mean 'Lambda'"):
        make_config(lambda_=0.1)
    with pytest.raises(ConfigError) as e:
        make_config(zzzz=1)
    assert "did you mean" not in str(e.value)

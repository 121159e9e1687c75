"""What a ``RunConfig`` field takes, read from its declaration (``describe_field``): the type of
one value, the range its constraints allow, its choices and its default as text."""

import pytest

from vertexflow.runs.config import (CONVENTIONS, DT_ADAPTIVE, DT_SPRING, LLOYD_TWO_STEPS_FROM, SAFE_CELLS, RunConfig,
                                    adaptive_dt_cap, default_lloyd_steps, describe_field, make_config)


@pytest.mark.parametrize("name, kind, bounds, default", [
    ("n_cells", int, "4 <= n_cells <= 1000000", "200"),
    ("Lambda", float, "0 <= Lambda <= 10", "0.1"),
    ("kappa", float, "0 < kappa <= 1000", "0.01"),
    ("v", float, "0 < v <= 10", "0.001"),
    ("dt", float, "dt > 0", "0.01"),
    ("relax", float, "relax >= 0", "100"),
    ("seed", int, "0 <= seed < 2^63", "0"),
    ("rest_max_time", float, "0 < rest_max_time <= 10000000", "5000"),
    ("steady_window", float, "steady_window > 0", "off"),
    ("allow_large_dt", bool, None, "false"),
    ("initial_file", str, None, "a random tissue, see ``initial_points``"),
])
def test_type_range_and_default(name, kind, bounds, default):
    d = describe_field(name)
    assert (d.kind, d.bounds, d.default, d.choices) == (kind, bounds, default, None)


@pytest.mark.parametrize("name, choices, default", [
    ("geometry", ("sphere", "periodic", "sheared"), "sphere"),
    ("dt_mode", ("fixed", "adaptive", "implicit"), "fixed"),
    ("initial_format", ("topospam", "vtu", "vtk"), "from the extension"),
])
def test_the_choices_of_a_literal_field(name, choices, default):
    d = describe_field(name)
    assert (d.kind, d.choices, d.bounds, d.default) == (str, choices, None, default)


def test_every_field_is_described():
    for name in RunConfig.model_fields:
        d = describe_field(name)
        assert d.description and d.default, name


def test_the_words_follow_the_rules_they_describe():
    """The texts are made of the constants the rules use, so that they cannot disagree."""
    assert describe_field("dt_cap").default == f"max(dt, min({DT_ADAPTIVE:g} / (1 + Lambda), {DT_SPRING:g} / kappa))"
    lam, kappa, dt = 0.3, 50.0, 0.001
    assert make_config(Lambda=lam, kappa=kappa, dt=dt, l_T1=0.01, dt_mode="adaptive").resolved().dt_cap == \
        max(dt, adaptive_dt_cap(lam, kappa))
    steps = describe_field("lloyd_steps").default
    assert steps == f"1 below {LLOYD_TWO_STEPS_FROM} cells, 2 from {LLOYD_TWO_STEPS_FROM}"
    assert default_lloyd_steps(LLOYD_TWO_STEPS_FROM - 1) == 1 and default_lloyd_steps(LLOYD_TWO_STEPS_FROM) == 2
    assert f"safe from {SAFE_CELLS}" in describe_field("n_cells").description
    words = describe_field("conventions").description
    assert all(f"``{k}``" in words for k in CONVENTIONS["authors"])

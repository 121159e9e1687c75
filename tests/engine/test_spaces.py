"""The spaces: one object each, its NumPy form and its compiled primitives agreeing, and a registry
that a new space joins with one line."""

from dataclasses import dataclass

import numpy as np
import pytest
from numba import njit

from vertexflow.engine import spaces
from vertexflow.engine.spaces import PeriodicBox, Space, Sphere, flat


@njit
def _compiled_disp(kind, params, a, b):
    out = np.empty_like(a)
    for i in range(a.shape[0]):
        out[i, 0], out[i, 1], out[i, 2] = spaces.disp(kind, params, a[i, 0], a[i, 1], a[i, 2], b[i, 0], b[i, 1],
                                                      b[i, 2])
    return out


@njit
def _compiled_put_back(kind, params, X):
    X = X.copy()
    for m in range(X.shape[0]):
        spaces.put_back(kind, params, X, m)
    return X


SPACES = [Sphere(3.0), PeriodicBox(4.0, 5.0), PeriodicBox(4.0, 5.0, shear_offset=1.3)]


@pytest.mark.parametrize("space", SPACES, ids=lambda s: f"{s.name}{s.params}")
def test_numpy_form_and_compiled_primitives_agree(space, rng):
    pts = rng.uniform(-6, 6, size=(200, 3))
    a, b = space.put_back(pts[:100]), space.put_back(pts[100:])
    np.testing.assert_allclose(_compiled_disp(space.kind, space.params, a, b), space.displacement(a, b),
                               rtol=0, atol=1e-12)
    np.testing.assert_allclose(_compiled_put_back(space.kind, space.params, pts), space.put_back(pts),
                               rtol=0, atol=1e-12)
    assert not space.off_manifold(a).any()


@pytest.mark.parametrize("space", SPACES, ids=lambda s: f"{s.name}{s.params}")
def test_displacement_is_the_shortest_image(space, rng):
    a = space.put_back(rng.uniform(-6, 6, size=(300, 3)))
    b = space.put_back(rng.uniform(-6, 6, size=(300, 3)))
    d = space.displacement(a, b)
    # b's position seen from a: a + d lies on b's image, so putting it back gives b.
    np.testing.assert_allclose(space.put_back(a + d), b, atol=1e-9)
    assert np.all(np.linalg.norm(space.displacement(b, a) + d, axis=1) < 1e-9)  # antisymmetric


def test_euler_counts_follow_the_characteristic():
    assert Sphere(1.0).euler_counts(100) == (196, 294) and Sphere(1.0).total_sides(100) == 588
    assert PeriodicBox(1.0, 1.0).euler_counts(100) == (200, 300) and PeriodicBox(1.0, 1.0).total_sides(100) == 600
    assert Sphere(1.0).mean_sides() == "6 - 12/N" and PeriodicBox(1.0, 1.0).mean_sides() == "6"


def test_the_registry_names_every_space_once():
    assert list(spaces.SPACES) == ["sphere", "periodic", "sheared"]
    assert spaces.space_of_kind(0) is Sphere and spaces.space_of_kind(1) is PeriodicBox
    assert spaces.space_of_kind(2) is spaces.ShearedBox
    assert spaces.space_named("periodic", 64) == PeriodicBox(8.0, 8.0)
    with pytest.raises(ValueError, match="geometry must be one of 'sphere', 'periodic', 'sheared'"):
        spaces.space_named("torus", 10)
    for space in spaces.SPACES.values():
        assert issubclass(space, Space)


def test_a_new_space_is_one_class_and_its_registration(monkeypatch):
    """A box that measures bonds as the flat box does registers with the flat primitives; one that
    lacks a primitive, or takes a name, code or params length of another space, is refused."""
    monkeypatch.setattr(spaces._base, "SPACES", dict(spaces.SPACES))
    monkeypatch.setattr(spaces._base, "_KINDS", dict(spaces._base._KINDS))
    monkeypatch.setattr(spaces._base, "_PRIMITIVES", dict(spaces._base._PRIMITIVES))

    @dataclass(frozen=True)
    class Strip(PeriodicBox):
        name = "strip"
        kind = 7

    spaces.register(Strip, flat)
    assert spaces._base.space_named("strip", 16) == Strip(4.0, 4.0)
    assert spaces.space_of_kind(7) is Strip

    class Lacking:
        disp = flat.disp

    @dataclass(frozen=True)
    class Other(PeriodicBox):
        name = "other"
        kind = 8
        n_params = 3

    with pytest.raises(TypeError, match="lacks the compiled primitives"):
        spaces.register(Other, Lacking)
    with pytest.raises(ValueError, match="taken by another space"):
        spaces.register(Other, spaces.sphere)  # 3 params belong to the flat box's primitives

    @dataclass(frozen=True)
    class Clash(Sphere):
        kind = 9

    with pytest.raises(ValueError, match="'sphere' is taken"):
        spaces.register(Clash, spaces.sphere)


def test_a_space_checks_its_own_parameters():
    with pytest.raises(ValueError, match="radius must be finite and > 0"):
        Sphere(-1.0).check()
    with pytest.raises(ValueError, match="Ly must be finite and > 0"):
        PeriodicBox(1.0, 0.0).check()
    with pytest.raises(ValueError, match="cannot be rescaled"):
        PeriodicBox(2.0, 2.0).rescaled(np.zeros((1, 3)), PeriodicBox(1.0, 1.0, 0.5))


def test_primitives_are_compiled_only():
    with pytest.raises(TypeError, match="compiled-only"):
        spaces.disp(0, (1.0,), 0, 0, 0, 1, 1, 1)

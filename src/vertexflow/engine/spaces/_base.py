"""What every space provides, the registry of spaces, and the compiled primitives that dispatch.

A space is the manifold a tissue lives on, with its metric: where a vertex may be, how a bond
vector is measured, which way is out, which rigid motions leave the tissue's energy unchanged,
what Euler's formula demands of its network. Each space is one module beside this one, holding
its NumPy form (a frozen dataclass, subclass of ``Space``) and its compiled primitives side by
side, and one line registering it (``register``).

The compiled kernels cannot hold Python objects, so a space reaches them as a tuple of floats,
``params``, whose length names the space (each registered space has a length of its own). The
primitives below are what kernels call; at compile time each resolves, from the length of the
tuple, to the primitive of that space's module, so each space gets its own specialisation of
every kernel and no kernel tests which space it has. The integer ``kind`` that kernels also
take is kept for readability and for checks written from Python.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import ClassVar

import numpy as np
from numba.extending import overload

from .._jit import FASTMATH

#: name -> space class, in registration order.
SPACES: dict[str, type["Space"]] = {}
#: len(params) -> the space module's compiled primitives (a namespace of kernels).
_PRIMITIVES: dict[int, object] = {}
_KINDS: dict[int, type["Space"]] = {}


@dataclass(frozen=True)
class Space:
    """A space's NumPy form. Positions are 3-vectors in every space (a flat one keeps ``z = 0``
    and its normal is ``e_z``), so cross products, areas and rotations are one code.

    Subclasses set ``name`` (the configuration's ``geometry``), ``kind`` (an integer code, as
    written in VTK field data), ``chi`` (the Euler characteristic of the closed surface) and
    ``n_params``, and implement the methods below. Arrays are float64 of shape (..., 3).
    """

    name: ClassVar[str]
    kind: ClassVar[int]
    chi: ClassVar[int]
    n_params: ClassVar[int]

    # -- what the kernels get --------------------------------------------------------------
    @property
    def params(self) -> tuple:
        """The floats the compiled primitives read, ``n_params`` of them."""
        raise NotImplementedError

    # -- the metric ------------------------------------------------------------------------
    def displacement(self, a: np.ndarray, b: np.ndarray) -> np.ndarray:
        """Bond vectors ``b - a`` (..., 3) (sqrt(A0)), the minimum image where periodic."""
        raise NotImplementedError

    def normal(self, x: np.ndarray) -> np.ndarray:
        """Outward unit normals (..., 3) at points ``x`` (..., 3)."""
        raise NotImplementedError

    def tangent(self, x: np.ndarray, vec: np.ndarray) -> np.ndarray:
        """Projection ``(I - n n^T) vec`` of vectors ``vec`` (..., 3) at points ``x`` (..., 3)."""
        n = self.normal(x)
        return vec - np.sum(vec * n, axis=-1, keepdims=True) * n

    def put_back(self, x: np.ndarray) -> np.ndarray:
        """Points (..., 3) moved onto the manifold (and into the box), as a new array."""
        raise NotImplementedError

    def cell_area(self, x: np.ndarray):
        """Centroid-triangulation area of polygons ``x`` (..., M, 3), vertices in cyclic order
        (A0): a float for one polygon (M, 3), an array (...) for a stack of them."""
        raise NotImplementedError

    def cell_centres(self, X: np.ndarray, cell_vertices: np.ndarray, cell_sides: np.ndarray) -> np.ndarray:
        """Cell centres ``Xc`` (N, 3): the plain mean of each cell's vertices, taken from its first
        vertex by ``displacement`` (so a cell across a periodic boundary is not torn apart); not
        put back onto the manifold (on the sphere it lies inside, as MODEL.md's ``Xc``)."""
        from ..mesh import _cells_by_sides

        out = np.empty((len(cell_sides), 3))
        for idx, x in _cells_by_sides(X, cell_vertices, cell_sides):
            out[idx] = x[:, 0] + self.displacement(x[:, :1], x).mean(axis=1)
        return out

    # -- what callers would otherwise branch on --------------------------------------------
    def euler_counts(self, n_cells: int) -> tuple[int, int]:
        """``(V, E)`` of a network of ``n_cells`` cells with three bonds at every vertex:
        ``V = 2 (N - chi)``, ``E = 3 (N - chi)``."""
        return 2 * (n_cells - self.chi), 3 * (n_cells - self.chi)

    def total_sides(self, n_cells: int) -> int:
        """The sum of the cells' side numbers Euler's formula demands: ``6 (N - chi)``."""
        return 6 * (n_cells - self.chi)

    def mean_sides(self) -> str:
        """The mean side number, as text: ``6 - 6 chi / N``."""
        return "6" if self.chi == 0 else f"6 - {6 * self.chi}/N"

    def order_coordinates(self, points: np.ndarray) -> np.ndarray:
        """The coordinates (N, d) of points (N, 3) that a space-filling curve orders them by."""
        return points

    def check(self) -> None:
        """Raise ``ValueError`` naming the parameter if this space's own parameters are invalid."""

    def off_manifold(self, X: np.ndarray) -> np.ndarray:
        """Mask (V,) of the points of ``X`` (V, 3) that ``put_back`` would move."""
        raise NotImplementedError

    def manifold_error(self, X: np.ndarray) -> tuple[float, int]:
        """The largest relative distance of a vertex of ``X`` (V, 3) from the manifold, and the
        vertex: the check that the dynamics keeps its vertices where they belong."""
        return 0.0, -1

    def rescaled(self, X: np.ndarray, old: "Space") -> np.ndarray:
        """Vertices ``X`` (V, 3) of a tissue in ``old`` (a space of the same type) scaled into this
        one; raises ``ValueError`` where no such scaling exists."""
        raise NotImplementedError

    def field_data(self) -> dict[str, np.ndarray]:
        """What a VTK file records of this space (besides ``geometry = kind``)."""
        raise NotImplementedError

    @classmethod
    def from_field_data(cls, field) -> "Space":
        """The space recorded by ``field_data``; ``field(name, size)`` reads one entry."""
        raise NotImplementedError

    @classmethod
    def for_cells(cls, n_cells: int, A0: float = 1.0) -> "Space":
        """The space of total area ``n_cells * A0`` (sqrt(A0) units)."""
        raise NotImplementedError


def register(cls: type[Space], primitives) -> type[Space]:
    """Add a space: its NumPy form ``cls`` and the namespace of its compiled primitives (a module
    defining every name of ``PRIMITIVES``)."""
    missing = [p for p in PRIMITIVES if not hasattr(primitives, p)]
    if missing:
        raise TypeError(f"space {cls.name!r} lacks the compiled primitives {', '.join(missing)}")
    for table, key in ((SPACES, cls.name), (_PRIMITIVES, cls.n_params), (_KINDS, cls.kind)):
        if key in table and table[key] is not (primitives if table is _PRIMITIVES else cls):
            raise ValueError(f"space {cls.name!r}: {key!r} is taken by another space")
    SPACES[cls.name] = cls
    _PRIMITIVES[cls.n_params] = primitives
    _KINDS[cls.kind] = cls
    return cls


def space_named(name: str, n_cells: int, A0: float = 1.0) -> Space:
    """The space called ``name`` (the configuration's ``geometry``) sized for ``n_cells`` cells."""
    if name not in SPACES:
        raise ValueError(f"geometry must be one of {', '.join(map(repr, SPACES))}, got {name!r}")
    return SPACES[name].for_cells(n_cells, A0)


def space_of_kind(kind: int) -> type[Space] | None:
    """The space class with the integer code ``kind`` (as VTK field data write it), or None."""
    return _KINDS.get(kind)


# --------------------------------------------------------------------------- compiled primitives
#
# Each function below is a stub that only kernels call: its overload picks, while a kernel is
# typed, the function of the same name from the module of the space whose params tuple has that
# length. The stub's docstring says what every space's version computes.

#: The primitives every space's module defines.
PRIMITIVES = ("disp", "normal", "normal_dir", "tangent_on", "put_back", "normal_turn", "drop_normal",
              "remove_rigid", "release_rigid")

_OPTS = dict(cache=True, error_model="numpy", fastmath=FASTMATH, nogil=True)


def _space_of(params):
    count = getattr(params, "count", None)
    if count not in _PRIMITIVES:
        raise TypeError(f"no space is registered whose params hold {count} floats (got {params})")
    return _PRIMITIVES[count]


def _compiled_only(*args):
    raise TypeError("a space primitive is compiled-only: call it from a kernel")


def disp(kind, params, ax, ay, az, bx, by, bz):
    """The displacement ``b - a`` (the minimum image where periodic), as (dx, dy, dz)."""
    _compiled_only()


def normal(kind, params, x, y, z):
    """The unit normal of the tissue at (x, y, z)."""
    _compiled_only()


def normal_dir(kind, params, x, y, z):
    """A vector along the tissue normal at (x, y, z), not normalised: for signs and projections
    that need no unit vector (``v - (v.d) d / |d|^2``), saving a square root."""
    _compiled_only()


def tangent_on(kind, params, x, y, z, vx, vy, vz):
    """The projection ``(I - n n^T) v`` at a point (x, y, z) that lies on the manifold."""
    _compiled_only()


def put_back(kind, params, X, m):
    """Put vertex ``m`` of ``X`` (V, 3) back on the manifold (and into the box), in place."""
    _compiled_only()


def normal_turn(kind, params, cx, cy, cz, inv_m):
    """How fast the cell normal turns as the centre ``c`` (of a cell of ``M = 1/inv_m`` vertices)
    moves, per vertex: ``|dn/dX_m|``, i.e. ``1 / (M |c|)`` on the sphere, 0 where the normal is
    constant. A cell's area gradient gets ``-dn * normal_turn / 2`` at every vertex, with ``dn``
    the sum over its triangles of ``h'(s) (I - n n^T) c_i / |c_i|``."""
    _compiled_only()


def drop_normal(kind, params, X, vel, m):
    """Remove from ``vel[m]`` its part along the normal at the (moved) vertex ``X[m]``, in place."""
    _compiled_only()


def remove_rigid(kind, params, X, force):
    """Remove from the vertex forces ``force`` (V, 3) the rigid motion of the space that leaves the
    energy unchanged (a rotation of the sphere, a translation of the flat box), in place."""
    _compiled_only()


def release_rigid(kind, params, X, cell_vertices, cell_sides, polarity, traction, kappa):
    """Move the tissue (in place) by the rigid motion that zeroes the net traction torque (sphere)
    or force (flat box), the traction springs following; returns the motion's size."""
    _compiled_only()


def _dispatch(stub):
    """Overload ``stub`` with the primitive of the same name of the space of ``params``."""
    name = stub.__name__

    def typer(kind, params, *args):
        impl = getattr(_space_of(params), name)

        def call(kind, params, *args):
            return impl(kind, params, *args)

        return call

    overload(stub, jit_options=_OPTS)(typer)


for _stub in (disp, normal, normal_dir, tangent_on, put_back):
    _dispatch(_stub)

# The primitives that stand for a block of a caller's code (the turning normal, FIRE's tangent
# velocity, the rigid modes) are inlined into the caller before LLVM sees it (the spaces compile
# them with ``inline="always"``; Numba inlines a call only with its arguments spelled out), so
# the caller compiles to the machine code it had with the block written in it: under the
# fast-math flags a block's arithmetic rounds by how LLVM optimises it in its context.
_INLINE = dict(jit_options=_OPTS, inline="always")


@overload(normal_turn, **_INLINE)
def _normal_turn(kind, params, cx, cy, cz, inv_m):
    impl = _space_of(params).normal_turn
    return lambda kind, params, cx, cy, cz, inv_m: impl(kind, params, cx, cy, cz, inv_m)


@overload(drop_normal, **_INLINE)
def _drop_normal(kind, params, X, vel, m):
    impl = _space_of(params).drop_normal
    return lambda kind, params, X, vel, m: impl(kind, params, X, vel, m)


@overload(remove_rigid, **_INLINE)
def _remove_rigid(kind, params, X, force):
    impl = _space_of(params).remove_rigid
    return lambda kind, params, X, force: impl(kind, params, X, force)


@overload(release_rigid, **_INLINE)
def _release_rigid(kind, params, X, cell_vertices, cell_sides, polarity, traction, kappa):
    impl = _space_of(params).release_rigid
    return (lambda kind, params, X, cell_vertices, cell_sides, polarity, traction, kappa:
            impl(kind, params, X, cell_vertices, cell_sides, polarity, traction, kappa))

"""The cell network: a trivalent polygon mesh stored as fixed-size integer tables.

Topology tables (all int32; counts are invariant under T1, so sizes never change):

* ``cell_vertices`` (N, MAX_SIDES): vertex indices of each cell in counter-clockwise order
  seen from outside (along the tissue normal), padded with -1.
* ``cell_sides`` (N,): number of sides M of each cell.
* ``vertex_cells`` (V, 3): the three cells around each vertex (unordered).
* ``bonds`` (E, 2): the two vertices of each bond.
* ``vertex_bonds`` (V, 3): the three bonds at each vertex (unordered).

On the sphere ``V = 2(N-2)`` and ``E = 3(N-2)``; on the torus ``V = 2N`` and ``E = 3N``.
"""

from __future__ import annotations

from dataclasses import dataclass, field, replace
from functools import cached_property

import numpy as np
from scipy.sparse import coo_matrix
from scipy.sparse.csgraph import connected_components
from scipy.spatial import SphericalVoronoi, Voronoi, cKDTree

from ..errors import TopologyError
from .spaces import PeriodicBox, Space, Sphere

MAX_SIDES = 24

#: Vertices of a periodic Voronoi diagram closer than this times the box side are one vertex.
SAME_VERTEX_RTOL = 1e-9

#: Independent random streams spawned from one seed; the index of each is fixed forever so
#: adding a stream never changes the others.
STREAM_CENTRES, STREAM_POLARITY, STREAM_SPARE1, STREAM_SPARE2 = range(4)


def random_streams(seed: int) -> list[np.random.Generator]:
    """Independent generators for centres, polarities, ... spawned from one ``seed``."""
    children = np.random.SeedSequence(seed).spawn(4)
    return [np.random.default_rng(c) for c in children]


@dataclass
class Tissue:
    """A vertex-model tissue: positions, topology, and the cells' polarity and traction.

    Attributes
    ----------
    vertices : (V, 3) float64, vertex positions (length units sqrt(A0)).
    cell_vertices, cell_sides, vertex_cells, bonds, vertex_bonds : topology tables (see module).
    polarity : (N, 3) float64, unit polarity ``p_alpha`` tangent at each cell centre.
    traction : (N,) float64, signed traction magnitude ``f_alpha`` (force units K A0^(3/2)).
    geometry : the space (``Sphere``, ``PeriodicBox``: ``engine.spaces``).
    K, A0, Lambda : area stiffness, preferred area and perimeter tension of the energy.
    """

    vertices: np.ndarray
    cell_vertices: np.ndarray
    cell_sides: np.ndarray
    vertex_cells: np.ndarray
    bonds: np.ndarray
    vertex_bonds: np.ndarray
    polarity: np.ndarray
    traction: np.ndarray
    geometry: Space
    K: float = 1.0
    A0: float = 1.0
    Lambda: float = 0.1
    meta: dict = field(default_factory=dict)

    def __repr__(self) -> str:
        """One line: sizes, geometry and tension (and the snapshot time when known), never arrays."""
        geometry = getattr(self.geometry, "name", type(self.geometry).__name__)
        time = self.meta.get("time") if isinstance(self.meta, dict) else None
        return (f"<Tissue N={self.n_cells} cells, {self.n_vertices} vertices, {self.n_bonds} bonds, {geometry}, "
                f"Lambda={self.Lambda:g}" + (f", t={time:g}" if isinstance(time, (int, float)) else "") + ">")

    @property
    def n_cells(self) -> int:
        return int(self.cell_sides.shape[0])

    @property
    def n_vertices(self) -> int:
        return int(self.vertices.shape[0])

    @property
    def n_bonds(self) -> int:
        return int(self.bonds.shape[0])

    @property
    def cells(self) -> list[np.ndarray]:
        """List of N int arrays of vertex indices, counter-clockwise seen from outside."""
        return [self.cell_vertices[c, : self.cell_sides[c]].copy() for c in range(self.n_cells)]

    def copy(self) -> "Tissue":
        arrays = {
            k: np.array(getattr(self, k), copy=True)
            for k in ("vertices", "cell_vertices", "cell_sides", "vertex_cells", "bonds",
                      "vertex_bonds", "polarity", "traction")
        }
        return replace(self, meta=dict(self.meta), **arrays)

    def centres(self) -> np.ndarray:
        """Cell centres ``Xc`` (N, 3): the plain vertex mean (minimum image on the torus)."""
        return self.geometry.cell_centres(self.vertices, self.cell_vertices, self.cell_sides)

    def areas(self) -> np.ndarray:
        """Cell areas (N,) by the centroid triangulation of MODEL.md."""
        out = np.empty(self.n_cells)
        for idx, x in _cells_by_sides(self.vertices, self.cell_vertices, self.cell_sides):
            out[idx] = self.geometry.cell_area(x)
        return out

    def perimeters(self) -> np.ndarray:
        """Cell perimeters (N,)."""
        out = np.empty(self.n_cells)
        for idx, x in _cells_by_sides(self.vertices, self.cell_vertices, self.cell_sides):
            d = self.geometry.displacement(x, np.roll(x, -1, axis=1))
            out[idx] = np.linalg.norm(d, axis=2).sum(axis=1)
        return out

    def bond_lengths(self) -> np.ndarray:
        """Bond lengths (E,)."""
        x = self.vertices
        return np.linalg.norm(self.geometry.displacement(x[self.bonds[:, 0]], x[self.bonds[:, 1]]), axis=1)

    def signed_areas(self) -> np.ndarray:
        """Signed centroid-triangulation areas (N,): positive for a counter-clockwise cell."""
        out = np.empty(self.n_cells)
        for idx, x in _cells_by_sides(self.vertices, self.cell_vertices, self.cell_sides):
            y = self.geometry.displacement(x[:, :1], x)
            m = y.mean(axis=1, keepdims=True)
            a = y - m
            n = self.geometry.normal(x[:, :1] + m)
            out[idx] = 0.5 * _dot3(np.cross(a, np.roll(a, -1, axis=1)), n).sum(axis=1)
        return out

    def renumbered(self, cell_order) -> tuple["Tissue", np.ndarray]:
        """The same tissue with its cells numbered in ``cell_order`` and its vertices in the
        order those cells first meet them (bonds too: ``build_topology``).

        Parameters
        ----------
        cell_order : (N,) a permutation: new cell ``k`` is old cell ``cell_order[k]``.

        Returns
        -------
        (tissue, vertex_order): new vertex ``m`` is old vertex ``vertex_order[m]``. Positions,
        polarities, tractions and the shape of every cell are those of the original, exactly;
        only the numbering differs, so a step of one is a step of the other, to rounding.
        """
        cell_order = np.asarray(cell_order, dtype=np.int64)
        if not np.array_equal(np.sort(cell_order), np.arange(self.n_cells)):
            raise ValueError(f"cell_order must be a permutation of the {self.n_cells} cells")
        sides = self.cell_sides[cell_order].astype(np.int64)
        flat = self.cell_vertices[cell_order][np.arange(self.cell_vertices.shape[1]) < sides[:, None]]
        first = _first_occurrences(flat)
        vertex_order = flat[first].astype(np.int64)
        if vertex_order.size != self.n_vertices:
            raise TopologyError(f"{self.n_vertices - vertex_order.size} vertices belong to no cell")
        new_of_old = np.empty(self.n_vertices, dtype=np.int64)
        new_of_old[vertex_order] = np.arange(self.n_vertices)
        cv, cs, vc, bonds, vb = _topology_from_flat(new_of_old[flat], sides, self.n_vertices)
        t = Tissue(self.vertices[vertex_order].copy(), cv, cs, vc, bonds, vb,
                   self.polarity[cell_order].copy(), self.traction[cell_order].copy(), self.geometry,
                   K=self.K, A0=self.A0, Lambda=self.Lambda, meta=dict(self.meta))
        return t, vertex_order

    def neighbour_pairs(self) -> set[tuple[int, int]]:
        """Set of (alpha, beta), alpha < beta, of cells that share a bond."""
        pairs = set()
        for b in range(self.n_bonds):
            i, j = self.bonds[b]
            common = sorted(set(self.vertex_cells[i]) & set(self.vertex_cells[j]))
            pairs.add((int(common[0]), int(common[1])))
        return pairs


@dataclass(frozen=True, eq=False)
class Numbering:
    """The order in which a run keeps a tissue in memory, against the tissue's own ids.

    Internal cell ``k`` is cell ``cells[k]`` of the tissue, internal vertex ``m`` is vertex
    ``vertices[m]`` and internal bond ``e`` bond ``bonds[e]``. ``to_internal`` relabels a tissue
    into that order and ``to_external`` back: a pure relabelling, with every table's columns
    (the order in which a vertex sums its cells' forces, the direction of every bond) kept, so
    the compiled step of the relabelled tissue is the step of the original bit for bit
    (``tests/engine/test_mesh.py``). Only sums over all cells taken in index order (``W`` and ``F``
    of a recorded sample) differ, in the last bits.

    ``for_tissue`` numbers the cells along the Z-order curve of their centres
    (``spatial_order``), the vertices in the order those cells first meet them and the bonds
    by their lower then upper vertex: neighbours in space are mostly neighbours in memory.
    """

    cells: np.ndarray
    vertices: np.ndarray
    bonds: np.ndarray

    @classmethod
    def for_tissue(cls, tissue: "Tissue") -> "Numbering":
        cells = spatial_order(tissue)
        cv = tissue.cell_vertices[cells]
        flat = cv[cv >= 0]
        _, first = np.unique(flat, return_index=True)
        vertices = np.argsort(first, kind="stable")
        new_v = _inverse(vertices)
        b = new_v[tissue.bonds]
        key = np.minimum(b[:, 0], b[:, 1]) * tissue.n_vertices + np.maximum(b[:, 0], b[:, 1])
        return cls(cells.astype(np.int64), vertices.astype(np.int64),
                   np.argsort(key, kind="stable").astype(np.int64))

    def check(self, tissue: "Tissue") -> None:
        """``ValueError`` unless the three orders are permutations of ``tissue``'s cells, vertices, bonds."""
        for name, a, n in (("cells", self.cells, tissue.n_cells), ("vertices", self.vertices, tissue.n_vertices),
                           ("bonds", self.bonds, tissue.n_bonds)):
            if a.shape != (n,) or not np.array_equal(np.sort(a), np.arange(n)):
                raise ValueError(f"numbering.{name} must be a permutation of the tissue's {n} {name}")

    def to_internal(self, tissue: "Tissue") -> "Tissue":
        """A relabelled copy of ``tissue`` (external ids) in this order."""
        new_c, new_v, new_b = self._lookup
        return replace(tissue, vertices=tissue.vertices[self.vertices],
                       cell_vertices=new_v[tissue.cell_vertices[self.cells]],
                       cell_sides=tissue.cell_sides[self.cells],
                       vertex_cells=new_c[tissue.vertex_cells[self.vertices]],
                       bonds=new_v[tissue.bonds[self.bonds]],
                       vertex_bonds=new_b[tissue.vertex_bonds[self.vertices]],
                       polarity=tissue.polarity[self.cells], traction=tissue.traction[self.cells],
                       meta=tissue.meta)

    def to_external(self, internal: "Tissue", into: "Tissue") -> None:
        """Write ``internal`` (this order) into ``into``'s arrays, in place, in external ids."""
        old_c, old_v, old_b = self._lookup_back
        into.cell_vertices[self.cells] = old_v[internal.cell_vertices]
        into.cell_sides[self.cells] = internal.cell_sides
        into.vertices[self.vertices] = internal.vertices
        into.vertex_cells[self.vertices] = old_c[internal.vertex_cells]
        into.vertex_bonds[self.vertices] = old_b[internal.vertex_bonds]
        into.bonds[self.bonds] = old_v[internal.bonds]
        into.polarity[self.cells] = internal.polarity
        into.traction[self.cells] = internal.traction

    @cached_property
    def _lookup(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """int32 tables from external to internal ids, each with -1 (padding) mapped to -1 last."""
        return tuple(np.append(_inverse(a), -1).astype(np.int32) for a in (self.cells, self.vertices, self.bonds))

    @cached_property
    def _lookup_back(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        return tuple(np.append(a, -1).astype(np.int32) for a in (self.cells, self.vertices, self.bonds))

    def cell_ids(self, internal_cells: np.ndarray) -> np.ndarray:
        return self.cells[internal_cells]

    def bond_ids(self, internal_bonds: np.ndarray) -> np.ndarray:
        return self.bonds[internal_bonds]


def _inverse(order: np.ndarray) -> np.ndarray:
    inv = np.empty_like(order)
    inv[order] = np.arange(order.shape[0], dtype=order.dtype)
    return inv


def _spread_bits(x: np.ndarray, d: int) -> np.ndarray:
    """The bits of ``x`` (uint64, below 2^(64 // d)) spread to every ``d``-th bit."""
    out = np.zeros_like(x)
    for b in range(64 // d):
        out |= ((x >> np.uint64(b)) & np.uint64(1)) << np.uint64(d * b)
    return out


def morton_keys(points: np.ndarray) -> np.ndarray:
    """Z-order (Morton) keys (n,) uint64 of ``points`` (n, d), d = 2 or 3: the coordinates
    scaled to the points' bounding cube, 64 // d bits each, interleaved."""
    P = np.asarray(points, dtype=np.float64)
    d = P.shape[1]
    bits = 64 // d
    lo = P.min(axis=0)
    span = float((P.max(axis=0) - lo).max()) or 1.0
    q = np.minimum(((P - lo) / span * 2.0 ** bits).astype(np.uint64), np.uint64(2 ** bits - 1))
    key = np.zeros(len(P), dtype=np.uint64)
    for k in range(d):
        key |= _spread_bits(q[:, k], d) << np.uint64(k)
    return key


def spatial_order(tissue: "Tissue") -> np.ndarray:
    """The cells (N,) in Z-order of their centres (x, y on the flat sheet): numbered so, cells
    that are neighbours in space are mostly neighbours in memory (``Tissue.renumbered``)."""
    c = tissue.geometry.order_coordinates(tissue.centres())
    return np.argsort(morton_keys(c), kind="stable")


def build_topology(cells: list[np.ndarray], n_vertices: int):
    """Topology tables from cell polygons.

    Parameters
    ----------
    cells : list of N int arrays, vertex indices in cyclic order.
    n_vertices : V.

    Returns
    -------
    cell_vertices (N, MAX_SIDES), cell_sides (N,), vertex_cells (V, 3), bonds (E, 2),
    vertex_bonds (V, 3), all int32. Bonds are numbered in the order the cells, each in its
    cyclic order, first meet them; a vertex lists its cells in the order of the cells, and
    its bonds in the order of the bonds.
    """
    sides = np.fromiter((len(c) for c in cells), dtype=np.int64, count=len(cells))
    flat = (np.concatenate([np.asarray(c, dtype=np.int64).ravel() for c in cells]) if len(cells)
            else np.zeros(0, dtype=np.int64))
    return _topology_from_flat(flat, sides, n_vertices)


def _topology_from_flat(flat: np.ndarray, sides: np.ndarray, n_vertices: int):
    """``build_topology`` of the cells whose vertices are ``flat`` (sum(sides),) int, cell after
    cell, cell ``c`` having ``sides[c]`` (N,) of them."""
    n = sides.shape[0]
    if n and sides.min() < 3:
        c = int(np.argmax(sides < 3))
        raise TopologyError(f"cell {c} has {sides[c]} sides; every cell needs at least 3")
    if n and sides.max() > MAX_SIDES:
        c = int(np.argmax(sides > MAX_SIDES))
        raise TopologyError(f"cell {c} has {sides[c]} sides; at most {MAX_SIDES} are supported")
    owner, pos, nxt = _cyclic_next(flat, sides)
    if flat.size and (flat.min() < 0 or flat.max() >= n_vertices):
        k = int(np.argmax((flat < 0) | (flat >= n_vertices)))
        raise TopologyError(f"cell {int(owner[k])} names a vertex outside 0 to {n_vertices - 1} "
                            f"(vertex {int(flat[k])})")
    cell_vertices = np.full((n, MAX_SIDES), -1, dtype=np.int32)
    cell_vertices[owner, pos] = flat
    cell_sides = sides.astype(np.int32)
    # Each vertex's cells in the order the cells meet it.
    at, rank = _ranks(flat)
    v4 = _fourth(flat, at, rank)
    if v4 >= 0:
        raise TopologyError(f"vertex {v4} belongs to more than 3 cells; the network must be trivalent")
    filled = np.bincount(flat, minlength=n_vertices)
    if np.any(filled != 3):
        v = int(np.flatnonzero(filled != 3)[0])
        raise TopologyError(f"vertex {v} belongs to {filled[v]} cells; the network must be trivalent")
    vertex_cells = np.full((n_vertices, 3), -1, dtype=np.int32)
    vertex_cells[flat[at], rank] = owner[at]
    # Bonds numbered by their first meeting, as (smaller, larger) vertex.
    lo, hi = np.minimum(flat, nxt), np.maximum(flat, nxt)
    key = lo * n_vertices + hi
    first = _first_occurrences(key)
    bonds = np.stack([lo[first], hi[first]], axis=1).astype(np.int32).reshape(-1, 2)
    ends = bonds.ravel().astype(np.int64)
    at, rank = _ranks(ends)
    v4 = _fourth(ends, at, rank)
    if v4 >= 0:
        raise TopologyError(f"vertex {v4} has more than 3 bonds")
    vertex_bonds = np.full((n_vertices, 3), -1, dtype=np.int32)
    vertex_bonds[ends[at], rank] = at // 2
    return cell_vertices, cell_sides, vertex_cells, bonds, vertex_bonds


def _cyclic_next(flat: np.ndarray, sides: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """For the vertices ``flat`` of cells of ``sides`` (N,) vertices each, cell after cell:
    each entry's cell (owner), its place in that cell (pos), and the vertex after it in the
    cell's cyclic order (nxt), all (sum(sides),)."""
    owner = np.repeat(np.arange(sides.shape[0]), sides)
    start = np.repeat(np.cumsum(sides) - sides, sides)
    pos = np.arange(flat.size) - start
    nxt = flat[np.where(pos + 1 < sides[owner], np.arange(flat.size) + 1, start)]
    return owner, pos, nxt


def _first_occurrences(values: np.ndarray) -> np.ndarray:
    """Indices (K,) of the first occurrence of each distinct value of ``values`` (n,), in the
    order of those first occurrences."""
    _, first = np.unique(values, return_index=True)
    return np.sort(first)


def _ranks(values: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(at, rank): ``at`` (n,) the indices of ``values`` (n,) int, sorted by value and then by
    index; ``rank[i]`` how many equal values come before ``values[at[i]]``."""
    at = np.argsort(values, kind="stable")
    v = values[at]
    rank = np.arange(v.size) - np.searchsorted(v, v, side="left")
    return at, rank


def _fourth(values: np.ndarray, at: np.ndarray, rank: np.ndarray) -> int:
    """The value whose fourth occurrence comes first in ``values``, or -1 if none occurs four times."""
    over = rank >= 3
    if not over.any():
        return -1
    return int(values[at[over].min()])


def _cells_by_sides(X: np.ndarray, cell_vertices: np.ndarray, cell_sides: np.ndarray):
    """The cells grouped by side number: yields (idx, x) for each side number M present, with
    ``idx`` (n,) the cells of M sides (ascending) and ``x = X[cell_vertices[idx, :M]]``
    (n, M, 3). Per-cell sums over such groups take the order of a loop over each cell alone."""
    sides = np.asarray(cell_sides)
    order = np.argsort(sides, kind="stable")
    bounds = np.flatnonzero(np.diff(sides[order])) + 1
    for idx in np.split(order, bounds):
        if idx.size:
            m = int(sides[idx[0]])
            yield idx, X[cell_vertices[idx, :m]]


def _dot3(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Row-wise dot products of vectors (..., 3), summed as ``a0 b0 + a1 b1 + a2 b2``."""
    return a[..., 0] * b[..., 0] + a[..., 1] * b[..., 1] + a[..., 2] * b[..., 2]


def expected_counts(n_cells: int, geometry) -> tuple[int, int]:
    """(V, E) fixed by Euler's formula: sphere 2(N-2), 3(N-2); torus 2N, 3N (``Space.euler_counts``)."""
    return geometry.euler_counts(n_cells)


def validate(tissue: Tissue, *, geometry: bool = True) -> None:
    """Check every invariant of the network; raise ``TopologyError`` naming the first broken one.

    Euler counts, at least 3 sides per cell, every vertex in exactly 3 cells and 3 bonds,
    tables mutually consistent, each bond shared by exactly two cells traversing it in opposite
    directions, mean number of sides exactly ``6 - 12/N`` (sphere) or 6 (torus), and every
    cell positively oriented (counter-clockwise seen from outside). The combinatorial
    orientation (each bond traversed once each way) is always checked; ``geometry=False``
    skips the signed-area check, for networks whose positions are deliberately arbitrary.
    """
    t = tissue
    n = t.n_cells
    V, E = expected_counts(n, t.geometry)
    if t.n_vertices != V or t.n_bonds != E:
        raise TopologyError(f"counts V={t.n_vertices}, E={t.n_bonds}; Euler requires V={V}, E={E} for N={n}")
    sides = t.cell_sides
    if np.any(sides < 3):
        c = int(np.flatnonzero(sides < 3)[0])
        raise TopologyError(f"cell {c} has {sides[c]} sides; every cell needs at least 3")
    want_total = t.geometry.total_sides(n)
    if int(sides.sum()) != want_total:
        raise TopologyError(f"sum of sides {int(sides.sum())} != {want_total}: mean sides must be exactly "
                            f"{t.geometry.mean_sides()}")
    if not np.all(np.isfinite(t.vertices)):
        raise TopologyError("non-finite vertex positions")
    # Rebuild the tables from the cell lists and compare as sets.
    sides = sides.astype(np.int64)
    inside = np.arange(t.cell_vertices.shape[1])[None, :] < sides[:, None]
    cells = np.where(inside, t.cell_vertices, -1)
    flat = t.cell_vertices[inside].astype(np.int64)
    cv, cs, vc, bonds, vb = _topology_from_flat(flat, sides, V)
    differ = np.any(np.sort(vc, axis=1) != np.sort(t.vertex_cells, axis=1), axis=1)
    if differ.any():
        v = int(np.flatnonzero(differ)[0])
        raise TopologyError(f"vertex_cells of vertex {v} is {sorted(t.vertex_cells[v].tolist())}, "
                            f"cells say {sorted(vc[v].tolist())}")
    want_bonds = np.unique(np.sort(bonds, axis=1), axis=0)
    have_bonds = np.unique(np.sort(t.bonds, axis=1), axis=0)
    if want_bonds.shape != have_bonds.shape or np.any(want_bonds != have_bonds) or len(have_bonds) != E:
        raise TopologyError("bond table disagrees with the cell polygons")
    ends = t.bonds[t.vertex_bonds]                                   # (V, 3, 2)
    here = np.arange(V)[:, None]
    off = ~((ends[..., 0] == here) | (ends[..., 1] == here))
    if off.any():
        v, k = (int(i) for i in np.argwhere(off)[0])
        raise TopologyError(f"vertex_bonds of vertex {v} lists bond {t.vertex_bonds[v, k]}, which does not touch it")
    # Each directed edge appears once: the two cells of a bond traverse it oppositely.
    srt = np.sort(cells, axis=1)
    repeat = np.any((srt[:, 1:] == srt[:, :-1]) & (srt[:, 1:] >= 0), axis=1)
    if repeat.any():
        raise TopologyError(f"cell {int(np.flatnonzero(repeat)[0])} repeats a vertex")
    owner, _, nxt = _cyclic_next(flat, sides)
    at, rank = _ranks(flat * V + nxt)
    if np.any(rank >= 1):
        k = int(at[rank >= 1].min())
        raise TopologyError(f"edge {(int(flat[k]), int(nxt[k]))} traversed twice in the same direction "
                            f"(cell {int(owner[k])}): orientation broken")
    if not geometry:
        return
    sa = t.signed_areas()
    if np.any(sa <= 0):
        c = int(np.argmin(sa))
        raise TopologyError(f"cell {c} is not positively oriented (signed area {sa[c]:.3g})")


def _tangent_unit(geometry, points: np.ndarray, rng: np.random.Generator) -> np.ndarray:
    """Unit vectors uniform in the tangent plane at each of ``points`` (N, 3)."""
    p = geometry.tangent(points, rng.normal(size=points.shape))
    return p / np.linalg.norm(p, axis=1, keepdims=True)


#: Initial point processes of ``sphere_tissue`` and ``periodic_tissue``.
POINT_PROCESSES = ("voronoi", "lloyd")


def _check_numbering(numbering: str) -> None:
    if numbering not in NUMBERINGS:
        raise ValueError(f"numbering must be one of {NUMBERINGS}, got {numbering!r}")


def _check_points(points: str, lloyd_steps: int) -> None:
    if points not in POINT_PROCESSES:
        raise ValueError(f"points must be one of {', '.join(POINT_PROCESSES)}, got {points!r}")
    if isinstance(lloyd_steps, bool) or int(lloyd_steps) != lloyd_steps or not 1 <= lloyd_steps <= 100:
        raise ValueError(f"lloyd_steps must be an integer from 1 to 100, got {lloyd_steps!r}")


def _polygon_centroids(X: np.ndarray, cells: list[np.ndarray], geometry) -> np.ndarray:
    """Area centroids (N, 3) of the polygons ``X[cell]``, by the fan of triangles about the
    vertex mean (minimum image on the torus); on the sphere pushed back onto it."""
    cv, cs = _padded(cells)
    out = np.empty((len(cells), 3))
    for idx, x in _cells_by_sides(X, cv, cs):
        y = x[:, :1] + geometry.displacement(x[:, :1], x)
        m = y.mean(axis=1, keepdims=True)
        a, b = y - m, np.roll(y, -1, axis=1) - m
        w = np.linalg.norm(np.cross(a, b), axis=2)
        out[idx] = m[:, 0] + ((a + b) / 3.0 * w[..., None]).sum(axis=1) / w.sum(axis=1)[:, None]
    return geometry.put_back(out)


def _padded(cells: list[np.ndarray]) -> tuple[np.ndarray, np.ndarray]:
    """The cells of a list (N arrays of vertex indices) as a table (N, max sides) int64 padded
    with -1, and their side numbers (N,)."""
    sides = np.fromiter((len(c) for c in cells), dtype=np.int64, count=len(cells))
    table = np.full((len(cells), max(int(sides.max(initial=0)), 1)), -1, dtype=np.int64)
    table[np.arange(table.shape[1])[None, :] < sides[:, None]] = np.concatenate(cells) if cells else []
    return table, sides


def _sphere_cells(pts: np.ndarray, geometry: Sphere) -> tuple[np.ndarray, list[np.ndarray]]:
    """Vertices (V, 3) and counter-clockwise cells of the spherical Voronoi diagram of ``pts``."""
    sv = SphericalVoronoi(pts, radius=geometry.radius)
    sv.sort_vertices_of_regions()
    X = geometry.put_back(np.asarray(sv.vertices, float))
    cells = [np.asarray(region, dtype=np.int64) for region in sv.regions]
    cv, cs = _padded(cells)
    for idx, x in _cells_by_sides(X, cv, cs):
        a = x - x.mean(axis=1, keepdims=True)
        flip = _dot3(np.cross(a, np.roll(a, -1, axis=1)), x.mean(axis=1, keepdims=True)).sum(axis=1) < 0
        for c in idx[flip]:
            cells[c] = cells[c][::-1]
    return X, cells


def _periodic_cells(pts: np.ndarray, box: PeriodicBox) -> tuple[np.ndarray, list[np.ndarray]]:
    """Vertices (V, 3) and counter-clockwise cells of the periodic Voronoi diagram of ``pts``
    (N, 2): the 3 x 3 tiling, the cells of the central copy, vertices identified modulo the box."""
    n_cells = pts.shape[0]
    L = box.Lx
    shifts = np.array([(i, j) for i in (-1, 0, 1) for j in (-1, 0, 1)], float) * L
    vor = Voronoi(np.concatenate([pts + sh for sh in shifts]))  # shift (0, 0) is block 4
    regions = [np.asarray(vor.regions[vor.point_region[4 * n_cells + c]], dtype=np.int64)
               for c in range(n_cells)]
    table, sides = _padded(regions)
    flat = np.concatenate(regions)
    vertices = np.zeros((vor.vertices.shape[0], 3))
    vertices[:, :2] = vor.vertices
    raw = vertices[flat]
    # The copies of a vertex in the copies of the box are one vertex: points within
    # SAME_VERTEX_RTOL L of each other modulo the box (rounding puts copies ~1e-15 L apart;
    # distinct vertices that close are never met), numbered in the order the cells meet them.
    put = box.put_back(raw)
    xy = put[:, :2].copy()
    xy[xy >= L] -= L
    pairs = cKDTree(xy, boxsize=(L, L)).query_pairs(SAME_VERTEX_RTOL * L, output_type="ndarray")
    graph = coo_matrix((np.ones(len(pairs)), (pairs[:, 0], pairs[:, 1])), shape=(flat.size,) * 2)
    _, label = connected_components(graph, directed=False)
    _, first, inverse = np.unique(label, return_index=True, return_inverse=True)
    number = np.empty(first.size, dtype=np.int64)
    number[np.argsort(first, kind="stable")] = np.arange(first.size)
    ids = number[inverse.ravel()]
    cells = np.split(ids, np.cumsum(sides)[:-1])
    for idx, x in _cells_by_sides(vertices, table, sides):
        a = x - x.mean(axis=1, keepdims=True)
        flip = np.cross(a, np.roll(a, -1, axis=1))[..., 2].sum(axis=1) < 0
        for c in idx[flip]:
            cells[c] = cells[c][::-1]
    return put[np.sort(first)], cells


#: Cell numberings of a built tissue: along the Z-order curve of the centres (the default: large
#: tissues stay in cache), or as the Voronoi diagram lists them (for what needs the diagram's own
#: ids, such as a test pinned to one cell of a seeded tissue).
NUMBERINGS = ("morton", "voronoi")


def _voronoi_tissue(pts, geometry, cells_of, points, lloyd_steps, seed, streams, K, A0, Lambda,
                    numbering):
    """The tissue of the Voronoi cells of ``pts``, after ``lloyd_steps`` Lloyd iterations
    (each generator moved to its cell's centroid) when ``points == 'lloyd'``."""
    X, cells = cells_of(pts)
    if points == "lloyd":
        for _ in range(int(lloyd_steps)):
            c = _polygon_centroids(X, cells, geometry)
            X, cells = cells_of(c if pts.shape[1] == 3 else c[:, :2])
    n_cells = len(cells)
    cv, cs, vc, bonds, vb = build_topology(cells, X.shape[0])
    meta = {"seed": int(seed), "points": points}
    if points == "lloyd":
        meta["lloyd_steps"] = int(lloyd_steps)
    tissue = Tissue(X, cv, cs, vc, bonds, vb, np.zeros((n_cells, 3)), np.zeros(n_cells), geometry,
                    K=K, A0=A0, Lambda=Lambda, meta=meta)
    tissue.polarity = _tangent_unit(geometry, tissue.centres(), streams[STREAM_POLARITY])
    if numbering == "morton":
        # The same cells and polarities, numbered along a space-filling curve: large tissues
        # then stay in cache (benchmarks/README.md).
        tissue = tissue.renumbered(spatial_order(tissue))[0]
    validate(tissue)
    return tissue


def sphere_tissue(n_cells: int, seed: int = 0, *, Lambda: float = 0.1, K: float = 1.0,
                  A0: float = 1.0, points: str = "voronoi", lloyd_steps: int = 1,
                  numbering: str = "morton") -> Tissue:
    """A random spherical tissue: Voronoi cells of ``n_cells`` uniform random centres.

    Centres are uniform on the sphere of radius ``R = sqrt(N A0 / (4 pi))``; the cells are their
    spherical Voronoi diagram; polarities are uniform in the tangent plane at each cell's centre
    (drawn from an independent stream); tractions are 0.

    ``points = "lloyd"`` regularises the cells: ``lloyd_steps`` Lloyd iterations move each
    centre to the area centroid of its cell before the final diagram is taken. One step removes
    the tiny cells of a Poisson-Voronoi tissue (which collapse under line tension) while
    keeping the centres random (docs/conventions.md has the study).

    ``numbering``: ``"morton"`` numbers the cells along the Z-order curve of their centres and
    the vertices in the order those cells first meet them (``spatial_order``), which keeps
    large tissues in cache; ``"voronoi"`` keeps the order in which the Voronoi diagram lists the
    cells, for what needs the diagram's own ids. The cells, positions and polarities are the
    same either way.

    >>> t = sphere_tissue(50, seed=1)
    >>> t.vertices.shape, t.bonds.shape
    ((96, 3), (144, 2))
    """
    if int(n_cells) != n_cells or n_cells < 4:
        raise ValueError(f"n_cells must be an integer >= 4 for a sphere, got {n_cells}")
    _check_points(points, lloyd_steps)
    _check_numbering(numbering)
    n_cells = int(n_cells)
    geometry = Sphere.for_cells(n_cells, A0)
    streams = random_streams(seed)
    pts = streams[STREAM_CENTRES].normal(size=(n_cells, 3))
    pts *= geometry.radius / np.linalg.norm(pts, axis=1, keepdims=True)
    return _voronoi_tissue(pts, geometry, lambda p: _sphere_cells(p, geometry), points, lloyd_steps,
                           seed, streams, K, A0, Lambda, numbering)


def periodic_tissue(n_cells: int, seed: int = 0, *, Lambda: float = 0.1, K: float = 1.0,
                    A0: float = 1.0, points: str = "voronoi", lloyd_steps: int = 1,
                  numbering: str = "morton") -> Tissue:
    """A random flat tissue: periodic Voronoi cells of ``n_cells`` uniform random points.

    The box is the square of area ``n_cells * A0``; the periodic Voronoi diagram is taken from
    the 3 x 3 tiling of the points, keeping the cells of the central copy and identifying
    vertices modulo the box. Polarities are uniform unit vectors in the plane (independent
    stream), tractions 0. Same random streams, ``points`` and ``numbering`` options as
    ``sphere_tissue``.

    >>> t = periodic_tissue(50, seed=1)
    >>> t.vertices.shape, t.bonds.shape
    ((100, 3), (150, 2))
    """
    if int(n_cells) != n_cells or n_cells < 16:
        raise ValueError(f"n_cells must be an integer >= 16 for a periodic box, got {n_cells}")
    _check_points(points, lloyd_steps)
    _check_numbering(numbering)
    n_cells = int(n_cells)
    box = PeriodicBox.for_cells(n_cells, A0)
    streams = random_streams(seed)
    pts = streams[STREAM_CENTRES].uniform(0.0, box.Lx, size=(n_cells, 2))
    return _voronoi_tissue(pts, box, lambda p: _periodic_cells(p, box), points, lloyd_steps,
                           seed, streams, K, A0, Lambda, numbering)


def make_tissue(geometry: str, n_cells: int, seed: int = 0, **kw) -> Tissue:
    """``sphere_tissue`` or ``periodic_tissue`` by the name of the geometry; ``sheared``: the
    periodic tissue of the same seed in the sheared box at strain 0, without traction (the
    driving is the box's), so that a shear run and a flat traction run start alike."""
    if geometry == "sphere":
        return sphere_tissue(n_cells, seed, **kw)
    if geometry == "periodic":
        return periodic_tissue(n_cells, seed, **kw)
    if geometry == "sheared":
        return in_sheared_box(periodic_tissue(n_cells, seed, **kw))
    raise ValueError(f"geometry must be 'sphere', 'periodic' or 'sheared', got {geometry!r}")


def in_sheared_box(tissue: Tissue) -> Tissue:
    """A flat tissue (any box of the flat kind, unsheared) as a tissue of the sheared box at
    strain 0 (a copy), without traction: the sheared box's driving is its strain."""
    from .spaces import ShearedBox

    g = tissue.geometry
    if g.chi != 0 or not hasattr(g, "Lx") or g.shear_offset != 0.0:
        raise ValueError(f"a sheared tissue is made from an unsheared flat box, not from the {g.name}")
    t = replace(tissue.copy(), geometry=ShearedBox(g.Lx, g.Ly))
    t.traction[:] = 0.0
    return t

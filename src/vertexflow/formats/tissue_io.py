"""Tissues to and from files: the authors' TopoSPAM text format and VTK (XML ``.vtu``, legacy ``.vtk``).

``read_tissue(path)`` and ``write_tissue(tissue, path)`` pick the format from ``format`` or the
extension (``TISSUE_FORMATS``); ``tissue_from_arrays`` builds a valid ``Tissue`` from vertex
positions and cell polygons given in any orientation.

Formats
-------
``"topospam"`` (``.txt``)
    The initial-condition files of the authors' C++ code: line 1 the number of cells N, then
    for each cell its vertex count n and n lines ``x y z``, clockwise seen from outside. There
    is no vertex table: a vertex is repeated verbatim in each of its three cells. Spheres only;
    no polarity, traction or energy parameters.
``"vtu"`` / ``"vtk"``
    The polygon meshes of ``vertexflow.viz.vtk`` (one VTK polygon per cell, in cell order, with
    its cell data), written through meshio in binary, plus the field data (float64) that
    rebuilds the tissue exactly: ``geometry`` (0 sphere, 1 periodic), ``radius`` (sphere) or
    ``box`` (``Lx, Ly, shear_offset``, periodic), ``K``, ``A0`` and ``Lambda``; on the periodic
    box also the point data ``vertex_position`` (the position of the tissue vertex of each
    unwrapped point). meshio's writers have no field data, so it is added to the file meshio
    wrote. In legacy files the integer data (``sides``, ``cell_id``, ``vertex_id``) are stored
    as doubles, the one integer encoding that both VTK's legacy reader and meshio read right.

Exactness: positions are never moved by a round trip. Vertices already on the manifold (on the
sphere to a relative 1e-12, or inside the periodic box) are kept bit for bit, since
``put_back`` would change their last bits; only the others are put back.
"""

from __future__ import annotations

import hashlib
from pathlib import Path

import numpy as np

from ..errors import TopologyError, VertexflowError
from ..engine.spaces import SPACES, Space, Sphere, space_of_kind
from ..engine.spaces.sphere import ON_SPHERE_RTOL
from ..engine.mesh import Tissue, build_topology, validate

__all__ = ["TISSUE_FORMATS", "TissueFileError", "file_sha256", "read_tissue", "tissue_from_arrays",
           "write_tissue"]

#: Format names and their file extensions.
TISSUE_FORMATS = {"topospam": ".txt", "vtu": ".vtu", "vtk": ".vtk"}

#: A polarity whose tangent part is smaller than this fraction of it counts as normal.
_NORMAL_POLARITY_RTOL = 1e-10

_DEFAULT_ENERGY = {"K": 1.0, "A0": 1.0, "Lambda": 0.1}


class TissueFileError(VertexflowError, ValueError):
    """A tissue file is malformed: a wrong count, a non-number, a truncated file, missing data."""


def _why(e: BaseException) -> str:
    """The reason of ``e`` for a one-line message: its text, or its kind where it has none
    (meshio raises a bare ``ParseError()`` on an empty or garbled file)."""
    text = str(e).strip()
    return text if text else f"{type(e).__name__} (no detail given)"


def file_sha256(path) -> str:
    """Hex SHA-256 digest of the bytes of the file ``path``."""
    h = hashlib.sha256()
    with open(path, "rb") as f:
        for block in iter(lambda: f.read(1 << 20), b""):
            h.update(block)
    return h.hexdigest()


# --------------------------------------------------------------------------- building tissues


def tissue_from_arrays(vertices, cells, polarity=None, *, geometry=None, traction=None,
                       Lambda: float = 0.1, K: float = 1.0, A0: float = 1.0) -> Tissue:
    """A validated ``Tissue`` from vertex positions and cell polygons.

    Parameters
    ----------
    vertices : (V, 3) float, vertex positions (length units sqrt(A0)).
    cells : sequence of N int arrays, the vertex indices of each cell in cyclic order, either
        orientation. Each cell is turned counter-clockwise seen from outside if it is not (with
        ``a = x - mean(x)``, ``sum_k a_k x a_{k+1} . n > 0``, ``n`` the normal at the cell
        centre; minimum-image displacements on the periodic box) by reversing it
        (``cell[::-1]``), so a reversed cell comes back exactly as it was.
    polarity : (N, 3) float, optional. Projected onto the tangent plane at each cell centre and
        normalised. ``None``: zeros, for the caller to draw.
    geometry : ``Sphere`` or ``PeriodicBox``, optional. Default: the sphere of radius the mean
        ``|vertex|``.
    traction : (N,) float, optional, signed traction magnitudes (force units K A0^(3/2));
        default zeros.
    Lambda, K, A0 : float, perimeter tension, area stiffness and preferred area.

    Returns
    -------
    Tissue
        With ``vertices`` on the geometry: vertices farther than a relative ``ON_SPHERE_RTOL``
        from the sphere (or outside the periodic box) are put back, the others kept bit for
        bit. The tables come from ``mesh.build_topology`` on the oriented cells, in the given
        cell order and vertex numbering.

    Raises
    ------
    ValueError
        An argument of the wrong shape, non-finite, or a cell naming a vertex that does not
        exist; a polarity normal to the tissue.
    TopologyError
        A cell with fewer than 3 sides or a repeated vertex, a degenerate cell, a vertex not in
        exactly 3 cells, Euler counts broken (``mesh.validate``).
    """
    X = _float_array(vertices, "vertices", ("V", 3))
    cell_list = _cell_list(cells, X.shape[0])
    n = len(cell_list)
    P = None if polarity is None else _float_array(polarity, "polarity", (n, 3))
    f = np.zeros(n) if traction is None else _float_array(traction, "traction", (n,))
    params = {name: _finite_float(value, name) for name, value in
              (("Lambda", Lambda), ("K", K), ("A0", A0))}
    if not params["A0"] > 0:
        raise ValueError(f"A0 must be > 0, got {A0!r}")
    if geometry is None:
        geometry = Sphere(float(np.linalg.norm(X, axis=1).mean()))
    if not isinstance(geometry, Space):
        raise TypeError(f"geometry must be a space ({', '.join(c.__name__ for c in SPACES.values())}), "
                        f"got {type(geometry).__name__}")
    geometry.check()
    X = _on_manifold(geometry, X)
    cell_list = [_oriented(geometry, X, cell, c) for c, cell in enumerate(cell_list)]
    cv, cs, vc, bonds, vb = build_topology(cell_list, X.shape[0])
    tissue = Tissue(X, cv, cs, vc, bonds, vb, np.zeros((n, 3)), f, geometry, **params)
    validate(tissue)
    if P is not None:
        p = geometry.tangent(tissue.centres(), P)
        norm = np.linalg.norm(p, axis=1)
        bad = ~(norm > _NORMAL_POLARITY_RTOL * np.linalg.norm(P, axis=1))
        if np.any(bad):
            c = int(np.flatnonzero(bad)[0])
            raise ValueError(f"polarity of cell {c} is zero or normal to the tissue (nothing left in "
                             "the tangent plane at its centre) and cannot be normalised")
        tissue.polarity = p / norm[:, None]
    return tissue


def _float_array(value, name: str, shape: tuple) -> np.ndarray:
    """``value`` as a finite float64 array of ``shape`` (a str entry: any length), or a ValueError."""
    try:
        a = np.array(value, dtype=float)
    except (TypeError, ValueError) as e:
        raise ValueError(f"{name} must be an array of numbers: {_why(e)}") from None
    want = "(" + ", ".join(map(str, shape)) + ("," if len(shape) == 1 else "") + ")"
    if a.ndim != len(shape) or any(isinstance(s, int) and s != k for s, k in zip(shape, a.shape)):
        raise ValueError(f"{name} must have shape {want}, got {a.shape}")
    if not np.all(np.isfinite(a)):
        row = int(np.flatnonzero((~np.isfinite(a.reshape(a.shape[0], -1))).any(axis=1))[0])
        raise ValueError(f"{name} has a non-finite value in row {row}")
    return a


def _finite_float(value, name: str) -> float:
    try:
        x = float(value)
    except (TypeError, ValueError):
        raise ValueError(f"{name} must be a number, got {value!r}") from None
    if not np.isfinite(x):
        raise ValueError(f"{name} must be finite, got {value!r}")
    return x


def _cell_list(cells, n_vertices: int) -> list[np.ndarray]:
    """The cells as int64 arrays, checked: 1-D integers naming existing vertices, >= 3, no repeat."""
    try:
        raw = list(cells)
    except TypeError:
        raise ValueError(f"cells must be a sequence of int arrays, got {type(cells).__name__}") from None
    if not raw:
        raise ValueError("cells is empty")
    out = []
    for c, cell in enumerate(raw):
        a = np.asarray(cell)
        if a.ndim != 1:
            raise ValueError(f"cells[{c}] must be a 1-D array of vertex indices, got shape {a.shape}")
        if a.size and not np.issubdtype(a.dtype, np.integer):
            if not (np.issubdtype(a.dtype, np.floating) and np.all(a == np.round(a))):
                raise ValueError(f"cells[{c}] must hold integer vertex indices, got {a.dtype} values")
        a = a.astype(np.int64)
        if a.size < 3:
            raise TopologyError(f"cell {c} has {a.size} sides; every cell needs at least 3")
        if a.min() < 0 or a.max() >= n_vertices:
            v = int(a[(a < 0) | (a >= n_vertices)][0])
            raise ValueError(f"cells[{c}] names vertex {v}, but vertices has {n_vertices} rows")
        if np.unique(a).size != a.size:
            raise TopologyError(f"cell {c} repeats a vertex: {a.tolist()}")
        out.append(a)
    return out


def _on_manifold(geometry, X: np.ndarray) -> np.ndarray:
    """``X`` with the vertices that are off the manifold put back; the others untouched."""
    off = geometry.off_manifold(X)
    if np.any(off):
        X = X.copy()
        X[off] = geometry.put_back(X[off])
    return X


def _oriented(geometry, X: np.ndarray, cell: np.ndarray, c: int) -> np.ndarray:
    """``cell`` counter-clockwise seen from outside: itself, or ``cell[::-1]``."""
    x = X[cell]
    y = geometry.displacement(x[0], x)
    a = y - y.mean(axis=0)
    n = geometry.normal(x[0] + y.mean(axis=0))
    s = float(np.sum(np.cross(a, np.roll(a, -1, axis=0)) @ n))
    if s > 0:
        return cell
    if s < 0:
        return cell[::-1].copy()
    raise TopologyError(f"cell {c} is degenerate (zero signed area): its orientation is undefined")


def _merge_points(points: np.ndarray, tol: float) -> np.ndarray:
    """Representative of each point (P,): the lowest index of the points within ``tol`` of it
    (transitively), so representatives come in order of first appearance."""
    from scipy.sparse import coo_matrix
    from scipy.sparse.csgraph import connected_components
    from scipy.spatial import cKDTree

    n = points.shape[0]
    pairs = cKDTree(points).query_pairs(tol, output_type="ndarray")
    graph = coo_matrix((np.ones(len(pairs)), (pairs[:, 0], pairs[:, 1])), shape=(n, n))
    _, label = connected_components(graph, directed=False)
    first = np.full(label.max() + 1, n, dtype=np.int64)
    np.minimum.at(first, label, np.arange(n))
    return first[label]


def _merged(points: np.ndarray, cells: list[np.ndarray], rtol: float):
    """Vertices and cells after merging points closer than ``rtol`` times the mean radius and
    dropping unused points; vertex ids in order of first appearance in ``points``."""
    rep = _merge_points(points, rtol * float(np.linalg.norm(points, axis=1).mean()))
    cells = [rep[c] for c in cells]
    used = np.unique(np.concatenate(cells))
    new = np.full(points.shape[0], -1, dtype=np.int64)
    new[used] = np.arange(used.size)
    return points[used], [new[c] for c in cells]


# --------------------------------------------------------------------------- formats


def _format_of(path: Path, format) -> str:
    allowed = ", ".join(f"{k!r} ({v})" for k, v in TISSUE_FORMATS.items())
    if format is not None:
        key = str(format).lower()
        if key not in TISSUE_FORMATS:
            raise ValueError(f"format must be one of {allowed}, got {format!r}")
        return key
    by_suffix = {v: k for k, v in TISSUE_FORMATS.items()}
    key = by_suffix.get(path.suffix.lower())
    if key is None:
        raise ValueError(f"cannot tell the format of {path.name!r} from its extension "
                         f"{path.suffix!r}: give format= one of {allowed}")
    return key


def read_tissue(path, format: str | None = None, *, merge_tol: float = 1e-10,
                K: float | None = None, A0: float | None = None,
                Lambda: float | None = None) -> Tissue:
    """Read a tissue from a TopoSPAM text file or a VTK file.

    Parameters
    ----------
    path : str or Path.
    format : ``"topospam"``, ``"vtu"`` or ``"vtk"``; default from the extension
        (``.txt``, ``.vtu``, ``.vtk``).
    merge_tol : float, points closer than ``merge_tol`` times the radius are one vertex
        (TopoSPAM files, and VTK files not written by ``write_tissue``).
    K, A0, Lambda : float, optional, energy parameters of the tissue. Default: those stored in
        a VTK file written by ``write_tissue``, else 1, 1, 0.1.

    Returns
    -------
    Tissue
        Valid (``mesh.validate``), cells counter-clockwise seen from outside, with ``meta``
        ``{"source": str(path), "format": ..., "sha256": file_sha256(path)}``.

        * TopoSPAM: vertices numbered in order of first appearance in the file, cells in file
          order; put on the sphere of radius ``R = sqrt(N A0 / (4 pi))`` (the files' radius of
          100 carries no meaning) by radial projection, except for points already on it to a
          relative ``ON_SPHERE_RTOL``, which are kept bit for bit (files written by
          ``write_tissue``). Polarity zeros (drawn by the caller), traction zeros.
        * VTK written by ``write_tissue``: the tissue written, exactly (vertices, numbering,
          cells, polarity, traction, geometry, energy parameters).
        * Other VTK polygon meshes (ParaView, ``vertexflow.viz.vtk``): a sphere of radius the
          mean ``|point|``, coincident points merged and unused ones dropped; a periodic mesh of
          ``vertexflow.viz.vtk`` needs the box, which it lacks, and raises. Polarity and
          traction come verbatim from the cell data when present, else zeros.

    Raises
    ------
    TissueFileError
        (a ``ValueError``) malformed file, naming the file and, for TopoSPAM, the line.
    TopologyError
        The network read is not a closed trivalent tissue (e.g. ``merge_tol`` too small or
        too large), naming the file and the cell or vertex.
    """
    path = Path(path)
    fmt = _format_of(path, format)
    energy = {k: v for k, v in (("K", K), ("A0", A0), ("Lambda", Lambda)) if v is not None}
    merge_tol = _finite_float(merge_tol, "merge_tol")
    try:
        if fmt == "topospam":
            tissue = _read_topospam(path, merge_tol, energy)
        else:
            tissue = _read_vtk(path, fmt, merge_tol, energy)
    except TopologyError as e:
        raise TopologyError(f"{path}: {_why(e)}") from e
    tissue.meta = {"source": str(path), "format": fmt, "sha256": file_sha256(path)}
    return tissue


def write_tissue(tissue: Tissue, path, format: str | None = None) -> Path:
    """Write ``tissue`` to ``path`` as a TopoSPAM text file or a binary VTK file; return the path.

    Parameters
    ----------
    tissue : Tissue.
    path : str or Path.
    format : ``"topospam"``, ``"vtu"`` or ``"vtk"``; default from the extension.

    Notes
    -----
    * TopoSPAM (spheres only, else ``ValueError``): the coordinates at the tissue's own radius
      as shortest round-trip decimals (``repr``), each cell clockwise seen from outside
      (``cell[::-1]``), as the authors' code reads it. Polarity, traction and energy
      parameters are not stored. ``read_tissue`` gives back the same cells, vertex positions
      and tables, exactly, with the vertices renumbered in order of first appearance in the
      file: the identity for a tissue that ``read_tissue`` made from a TopoSPAM file, a
      permutation otherwise. Give ``read_tissue`` the tissue's ``A0`` if it is not 1, else
      the tissue comes back rescaled to the radius of ``A0 = 1``.
    * VTK: the ``vertexflow.viz.vtk`` layout plus the field data of the module docstring; read
      back exactly, numbering included.
    """
    path = Path(path)
    fmt = _format_of(path, format)
    if fmt == "topospam":
        _write_topospam(tissue, path)
    else:
        _write_vtk(tissue, path, fmt)
    return path


# --------------------------------------------------------------------------- TopoSPAM text


def _parse_topospam(path: Path) -> tuple[np.ndarray, list[np.ndarray]]:
    """Points (P, 3) in file order and, per cell, the indices of its points."""
    try:
        text = path.read_text()
    except UnicodeDecodeError as e:
        raise TissueFileError(f"{path}: not a text file ({e.reason})") from None
    lines = text.splitlines()
    rows = ((k + 1, line.split()) for k, line in enumerate(lines) if line.strip())

    def take(what: str) -> tuple[int, list[str]]:
        row = next(rows, None)
        if row is None:
            raise TissueFileError(f"{path}:{len(lines) + 1}: file ends where {what} was expected")
        return row

    def integer(what: str) -> tuple[int, int]:
        line, tok = take(what)
        try:
            if len(tok) != 1:
                raise ValueError
            return line, int(tok[0])
        except ValueError:
            raise TissueFileError(f"{path}:{line}: expected {what} (one integer), got "
                                  f"{' '.join(tok)!r}") from None

    line, n_cells = integer("the number of cells")
    if n_cells < 4:
        raise TissueFileError(f"{path}:{line}: a spherical tissue needs at least 4 cells, got {n_cells}")
    points: list[list[float]] = []
    cells = []
    for c in range(n_cells):
        line, m = integer(f"the vertex count of cell {c}")
        if m < 3:
            raise TissueFileError(f"{path}:{line}: cell {c} has {m} vertices; at least 3 are needed")
        for k in range(m):
            line, tok = take(f"vertex {k} of cell {c} ({m} vertices)")
            try:
                if len(tok) != 3:
                    raise ValueError
                xyz = [float(t) for t in tok]
            except ValueError:
                raise TissueFileError(f"{path}:{line}: expected the 3 coordinates 'x y z' of vertex "
                                      f"{k} of cell {c}, got {' '.join(tok)!r}") from None
            if not all(np.isfinite(xyz)):
                raise TissueFileError(f"{path}:{line}: non-finite coordinate in vertex {k} of cell {c}")
            points.append(xyz)
        cells.append(np.arange(len(points) - m, len(points)))
    extra = next(rows, None)
    if extra is not None:
        raise TissueFileError(f"{path}:{extra[0]}: unexpected data after the {n_cells} cells that "
                              "line 1 announces")
    return np.array(points, dtype=float), cells


def _read_topospam(path: Path, merge_tol: float, energy: dict) -> Tissue:
    points, cells = _parse_topospam(path)
    X, cells = _merged(points, cells, merge_tol)
    n = len(cells)
    if X.shape[0] != 2 * n - 4:
        raise TopologyError(f"{X.shape[0]} distinct vertices after merging points closer than "
                            f"merge_tol={merge_tol:g} x radius; a closed trivalent tissue of "
                            f"N={n} cells has 2N-4 = {2 * n - 4}")
    params = {**_DEFAULT_ENERGY, **energy}
    geometry = Sphere.for_cells(n, params["A0"])
    return tissue_from_arrays(X, cells, geometry=geometry, **params)


def _write_topospam(tissue: Tissue, path: Path) -> None:
    if tissue.geometry.name != "sphere":  # the authors' format has no field for a box
        raise ValueError("the topospam format holds spherical tissues only; this tissue is on a "
                         f"{type(tissue.geometry).__name__}: write it as 'vtu' or 'vtk'")
    X = np.asarray(tissue.vertices, dtype=float)
    out = [str(tissue.n_cells)]
    for cell in tissue.cells:
        out.append(str(len(cell)))
        for v in cell[::-1]:  # clockwise seen from outside; reading reverses it back
            out.append(" ".join(repr(float(x)) for x in X[v]))
    path.write_text("\n".join(out) + "\n")


# --------------------------------------------------------------------------- VTK


def _field_data(tissue: Tissue) -> dict[str, np.ndarray]:
    g = tissue.geometry
    fd = {"geometry": np.array([g.kind], dtype=float), **g.field_data()}
    for k in ("K", "A0", "Lambda"):
        fd[k] = np.array([getattr(tissue, k)], dtype=float)
    return fd


def _write_vtk(tissue: Tissue, path: Path, fmt: str) -> None:
    import meshio

    from ..viz.vtk import as_double, tissue_mesh

    mesh = tissue_mesh(tissue)
    if "vertex_id" in mesh.point_data:
        mesh.point_data["vertex_position"] = np.asarray(tissue.vertices, float)[mesh.point_data["vertex_id"]]
    fd = _field_data(tissue)
    if fmt == "vtu":
        mesh.write(path, file_format="vtu", binary=True)
        _add_vtu_field_data(path, fd)
    else:
        # VTK's legacy reader rejects meshio's integer type names (vtktypeint32, ...) and drops
        # all the data; meshio reads VTK's "int" as int64. Integers are stored as doubles.
        as_double(mesh)
        # The bare mesh (points, cells, types) is a prefix of the full file; the field data
        # goes between it and the point/cell data, where VTK and meshio read it as field data.
        meshio.Mesh(mesh.points, mesh.cells).write(path, file_format="vtk", binary=True)
        head = path.read_bytes()
        mesh.write(path, file_format="vtk", binary=True)
        full = path.read_bytes()
        if not full.startswith(head):
            raise RuntimeError(f"meshio wrote {path} in an unexpected layout; cannot add its field data")
        path.write_bytes(head + _legacy_field_block(fd) + full[len(head):])


def _add_vtu_field_data(path: Path, fd: dict[str, np.ndarray]) -> None:
    """Insert a ``<FieldData>`` element (ASCII, round-trip decimals) as the grid's first child."""
    arrays = []
    for name, a in fd.items():
        values = " ".join(repr(x.item()) for x in a)
        arrays.append(f'<DataArray type="Float64" Name="{name}" '
                      f'NumberOfTuples="{a.size}" format="ascii">{values}</DataArray>')
    text = path.read_text()
    tag = "<UnstructuredGrid>"
    at = text.find(tag)
    if at < 0:
        raise RuntimeError(f"meshio wrote {path} without {tag}; cannot add its field data")
    at += len(tag)
    path.write_text(text[:at] + "\n<FieldData>\n" + "\n".join(arrays) + "\n</FieldData>" + text[at:])


def _legacy_field_block(fd: dict[str, np.ndarray]) -> bytes:
    """A binary legacy-VTK ``FIELD`` block (big-endian, as meshio writes its data arrays)."""
    out = [f"FIELD FieldData {len(fd)}\n".encode()]
    for name, a in fd.items():
        out.append(f"{name} 1 {a.size} double\n".encode())
        out.append(a.astype(">f8").tobytes() + b"\n")
    return b"".join(out)


def _read_vtk(path: Path, fmt: str, merge_tol: float, energy: dict) -> Tissue:
    import meshio

    reader = meshio.vtu.read if fmt == "vtu" else meshio.vtk.read  # meshio.read sys.exit()s on failure
    try:
        mesh = reader(str(path))
    except OSError:
        raise
    except Exception as e:  # meshio raises many kinds on a malformed file
        raise TissueFileError(f"{path}: not a readable {fmt} file: {_why(e)}") from None
    polygon_types = ("triangle", "quad", "polygon")
    conn = []
    for block in mesh.cells:
        if block.type not in polygon_types:
            raise TissueFileError(f"{path}: has cells of type {block.type!r}; a tissue is made of "
                                  f"polygons ({', '.join(polygon_types)})")
        conn.extend(np.asarray(row, dtype=np.int64) for row in np.asarray(block.data))
    if not conn:
        raise TissueFileError(f"{path}: has no polygon cells")
    n = len(conn)
    points = np.asarray(mesh.points, dtype=float)
    if points.ndim != 2 or points.shape[1] != 3:
        raise TissueFileError(f"{path}: points must be 3-D, got shape {points.shape}")
    top = max(int(c.max()) for c in conn)
    if top >= points.shape[0] or min(int(c.min()) for c in conn) < 0:
        raise TissueFileError(f"{path}: a cell names a point outside the {points.shape[0]} points")
    fd = {k: np.asarray(v).ravel() for k, v in mesh.field_data.items()}
    pd = mesh.point_data
    cd = {k: np.concatenate([np.asarray(b) for b in v]) for k, v in mesh.cell_data.items()}

    def field(name: str, size: int) -> np.ndarray:
        if name not in fd or fd[name].size != size:
            raise TissueFileError(f"{path}: field data {name!r} of {size} value(s) is missing or "
                                  "has the wrong size")
        return fd[name].astype(float)

    params = dict(_DEFAULT_ENERGY)
    params.update({k: float(field(k, 1)[0]) for k in params if k in fd})
    params.update(energy)
    if "geometry" in fd:
        kind = int(round(field("geometry", 1)[0]))
        space = space_of_kind(kind)
        if space is None:
            known = ", ".join(f"{c.kind} {c.name}" for c in SPACES.values())
            raise TissueFileError(f"{path}: unknown geometry code {kind} ({known})")
        geometry = space.from_field_data(field)
    elif "vertex_id" in pd:
        raise TissueFileError(f"{path}: a periodic tissue (point data 'vertex_id') without the field "
                              "data 'box'; write it with vertexflow.formats.tissue_io.write_tissue")
    else:
        geometry = None

    if geometry is not None and "vertex_id" in pd:  # a periodic tissue's polygons drawn from copies
        vid = np.asarray(pd["vertex_id"]).astype(np.int64).ravel()
        if vid.size != points.shape[0] or vid.min() < 0:
            raise TissueFileError(f"{path}: point data 'vertex_id' must give one vertex id >= 0 per point")
        V = int(vid.max()) + 1
        if np.unique(vid).size != V:
            raise TissueFileError(f"{path}: point data 'vertex_id' skips vertex ids")
        pos = np.asarray(pd["vertex_position"], float) if "vertex_position" in pd else geometry.put_back(points)
        X = np.empty((V, 3))
        X[vid] = pos
        if not np.array_equal(X[vid], pos):
            raise TissueFileError(f"{path}: the copies of one vertex have different positions")
        cells = [vid[c] for c in conn]
    elif geometry is None:  # a plain polygon mesh: merge coincident points, drop unused ones
        X, cells = _merged(points, conn, merge_tol)
        geometry = Sphere(float(np.linalg.norm(X, axis=1).mean()))
    else:
        X, cells = points, conn

    def cell_array(name: str, shape: tuple) -> np.ndarray | None:
        if name not in cd:
            return None
        a = np.asarray(cd[name], dtype=float)
        if a.shape != shape or not np.all(np.isfinite(a)):
            raise TissueFileError(f"{path}: cell data {name!r} must be finite of shape {shape}, got {a.shape}")
        return a

    polarity = cell_array("polarity", (n, 3))
    traction = cell_array("traction", (n,))
    try:
        tissue = tissue_from_arrays(X, cells, geometry=geometry, traction=traction, **params)
    except ValueError as e:
        raise TissueFileError(f"{path}: {_why(e)}") from None
    if polarity is not None:
        tissue.polarity = polarity  # verbatim: the file's state (zeros if never drawn)
    return tissue

"""ParaView export: each snapshot as a polygon mesh plus a ``.pvd`` time collection.

``export_vtk(run, out_dir)`` writes ``out_dir/tissue_0000.vtu, ...`` (VTK XML unstructured
grids of ``VTK_POLYGON`` cells, through meshio) and ``out_dir/tissue.pvd``, a collection that
lists every file with its time: open the ``.pvd`` in ParaView to get the run as a time series.
``fmt="vtk-legacy"`` writes legacy ``.vtk`` files instead (same collection).

One VTK cell per tissue cell, in the tissue's cell order (VTK cell ``k`` is cell ``k``), its
points in the tissue's counter-clockwise vertex order. On the sphere the points are the
tissue's vertices (point ``m`` is vertex ``m``). On the periodic box each cell gets its own
copy of its vertices, unwrapped about its first vertex (minimum image) with the centre put back
in the box, so no polygon is stretched across the box; the point data ``vertex_id`` then gives
the tissue vertex of each point. The points are chosen by the type of the tissue's space
(``functools.singledispatch``), so a subclass of a space is exported as that space is.

Cell data: ``sides`` (int32; float64 in legacy ``.vtk``, whose integer types VTK's reader
does not take from meshio), ``area``, ``perimeter``, ``traction`` (``f_alpha``),
``polarity`` (3 components, ``p_alpha``), ``speed`` (local speed since the previous snapshot
of the run, whatever ``every`` is; NaN at the first; see ``vertexflow.viz.quantities``) and ``cell_id``.
"""

from __future__ import annotations

import functools
from pathlib import Path
from xml.sax.saxutils import quoteattr

import numpy as np

from ..engine.spaces import PeriodicBox, Sphere
from .quantities import local_speed

__all__ = ["tissue_mesh", "write_tissue", "export_vtk", "read_cells", "unwrapped_cells", "CELL_DATA"]

CELL_DATA = ("sides", "area", "perimeter", "traction", "polarity", "speed", "cell_id")

_FORMATS = {"vtk": (".vtu", "vtu"), "vtu": (".vtu", "vtu"), "vtk-legacy": (".vtk", "vtk"),
            "legacy": (".vtk", "vtk")}


def _runs(sides: np.ndarray) -> list[tuple[int, int]]:
    """(start, stop) of the maximal runs of equal values in ``sides`` (N,)."""
    n = sides.size
    if n == 0:
        return []
    cut = np.flatnonzero(np.diff(sides) != 0) + 1
    starts = np.concatenate([[0], cut])
    stops = np.concatenate([cut, [n]])
    return list(zip(starts.tolist(), stops.tolist()))


def tissue_mesh(tissue, *, previous=None, dt: float | None = None):
    """``meshio.Mesh`` of ``tissue``: polygon cells in cell order and the cell data above.

    Cells are grouped into blocks of consecutive cells with the same number of sides (meshio
    needs a fixed size per block), so the concatenated blocks are the cells in order.
    """
    import meshio

    sides = np.asarray(tissue.cell_sides, dtype=np.int64)
    n = sides.size
    points, conn, point_data = _polygons(tissue.geometry, tissue)
    data = {
        "sides": sides.astype(np.int32),
        "area": tissue.areas(),
        "perimeter": tissue.perimeters(),
        "traction": np.asarray(tissue.traction, float),
        "polarity": np.asarray(tissue.polarity, float),
        "speed": local_speed(tissue, previous, dt),
        "cell_id": np.arange(n, dtype=np.int64),
    }
    blocks, cell_data = [], {k: [] for k in data}
    for a, b in _runs(sides):
        blocks.append(("polygon", np.vstack(conn[a:b])))
        for k, v in data.items():
            cell_data[k].append(v[a:b])
    return meshio.Mesh(points, blocks, point_data=point_data, cell_data=cell_data)


def unwrapped_cells(tissue):
    """Each cell of a tissue in a periodic space as ``(vertex ids, positions, centre)``: its
    vertices unwrapped about its first one (minimum image) and shifted so that its centre (the
    mean of those positions) lies in the box, so that no polygon is stretched across the box."""
    g = tissue.geometry
    X = np.asarray(tissue.vertices, float)
    for c in range(tissue.n_cells):
        idx = np.asarray(tissue.cell_vertices[c, : tissue.cell_sides[c]], dtype=np.int64)
        x = X[idx]
        y = x[0] + g.displacement(x[0], x)
        centre = y.mean(axis=0)
        wrapped = g.put_back(centre)
        yield idx, y + (wrapped - centre), wrapped


@functools.singledispatch
def _polygons(space, tissue):
    """``(points, connectivity of each cell, point data)`` of ``tissue`` in its ``space``."""
    raise TypeError(f"no VTK export of a tissue in a {type(space).__name__}: it knows a Sphere and a "
                    "PeriodicBox (and their subclasses)")


@_polygons.register(Sphere)
def _(space, tissue):
    # The tissue's vertices are the points: a closed surface needs no copies.
    sides = tissue.cell_sides
    conn = [np.asarray(tissue.cell_vertices[c, : sides[c]], dtype=np.int64) for c in range(tissue.n_cells)]
    return np.asarray(tissue.vertices, float), conn, {}


@_polygons.register(PeriodicBox)
def _(space, tissue):
    # Every cell has its own copy of its vertices, unwrapped in the box; vertex_id names them.
    pts, conn, vid, k = [], [], [], 0
    for idx, y, _ in unwrapped_cells(tissue):
        pts.append(y)
        conn.append(np.arange(k, k + idx.size))
        vid.append(idx)
        k += idx.size
    points = np.concatenate(pts) if pts else np.zeros((0, 3))
    return points, conn, {"vertex_id": np.concatenate(vid).astype(np.int64) if vid else np.zeros(0, int)}


def write_tissue(tissue, path, *, previous=None, dt=None, binary: bool = True) -> Path:
    """Write one tissue to ``path`` (``.vtu`` or legacy ``.vtk``, by extension)."""
    path = Path(path)
    mesh = tissue_mesh(tissue, previous=previous, dt=dt)
    fmt = "vtu" if path.suffix.lower() == ".vtu" else "vtk"
    if fmt == "vtk":
        # VTK's legacy reader does not know meshio's integer type names (vtktypeint32, ...)
        # and then drops every data array; doubles hold these small integers exactly.
        as_double(mesh)
    mesh.write(path, file_format=fmt, binary=binary)
    return path


def as_double(mesh) -> None:
    """Store every point and cell data array of ``mesh`` as float64, in place (legacy VTK)."""
    for data in (mesh.point_data, mesh.cell_data):
        for k, v in data.items():
            data[k] = [np.asarray(b, float) for b in v] if isinstance(v, list) else np.asarray(v, float)


def read_cells(path) -> tuple[np.ndarray, list[np.ndarray], dict[str, np.ndarray]]:
    """Read a file written here back: points (P, 3), cells (list of int arrays, in order) and
    the cell data concatenated over blocks."""
    import meshio

    mesh = meshio.read(path)
    cells = [row for block in mesh.cells for row in np.asarray(block.data)]
    data = {k: np.concatenate(v) for k, v in mesh.cell_data.items()}
    return np.asarray(mesh.points), cells, data


def export_vtk(run_dir, out_dir=None, *, fmt: str = "vtk", every: int = 1, name: str = "tissue",
               progress: bool = False) -> Path:
    """Export every ``every``-th snapshot of ``run_dir`` and a ``.pvd``; return the ``.pvd`` path.

    ``out_dir`` defaults to ``<run>/vtk``. ``fmt``: ``"vtk"``/``"vtu"`` (XML ``.vtu``, the
    default) or ``"vtk-legacy"`` (legacy ``.vtk``).
    """
    key = str(fmt).lower()
    if key not in _FORMATS:
        raise ValueError(f"format must be one of {sorted(_FORMATS)}, got {fmt!r}")
    suffix, _ = _FORMATS[key]
    from .run import as_run  # matplotlib comes with it: not needed to write one tissue

    run = as_run(run_dir)
    if out_dir is None:
        base = getattr(run, "path", None)
        if base is None:
            raise ValueError("give out_dir: this run has no directory of its own")
        out_dir = Path(base) / "vtk"
    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    times = np.asarray(run.snapshot_times, float)
    idx = list(range(0, int(run.n_snapshots), max(1, int(every))))
    if idx and idx[-1] != run.n_snapshots - 1:
        idx.append(int(run.n_snapshots) - 1)
    width = max(4, len(str(max(idx, default=0))))
    entries, cache = [], {}
    bar = None
    if progress:
        from rich.progress import track

        bar = track(idx, description="export", transient=True)
    for i in (bar if bar is not None else idx):
        tissue = run.state(i)
        prev = (cache.get(i - 1) or run.state(i - 1)) if i > 0 else None
        cache = {i: tissue}
        fname = f"{name}_{i:0{width}d}{suffix}"
        write_tissue(tissue, out_dir / fname, previous=prev,
                     dt=times[i] - times[i - 1] if i > 0 else None)
        entries.append((float(times[i]), fname))
    pvd = out_dir / f"{name}.pvd"
    write_pvd(pvd, entries)
    return pvd


def write_pvd(path, entries) -> Path:
    """ParaView collection ``path`` listing ``entries`` [(time, file name relative to it)]."""
    lines = ['<?xml version="1.0"?>',
             '<VTKFile type="Collection" version="0.1" byte_order="LittleEndian">',
             "  <Collection>"]
    for t, fname in entries:
        lines.append(f'    <DataSet timestep="{t!r}" group="" part="0" file={quoteattr(fname)}/>')
    lines += ["  </Collection>", "</VTKFile>", ""]
    path = Path(path)
    path.write_text("\n".join(lines))
    return path

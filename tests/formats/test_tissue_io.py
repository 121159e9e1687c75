"""Tissue files: the authors' TopoSPAM initial conditions, exact round trips, building from arrays."""

from __future__ import annotations

import collections
import hashlib
from pathlib import Path

import meshio
import numpy as np
import pytest

from vertexflow import PeriodicBox, Sphere, TopologyError, periodic_tissue, sphere_tissue, validate
from vertexflow.formats.tissue_io import (TISSUE_FORMATS, TissueFileError, file_sha256, read_tissue,
                                  tissue_from_arrays, write_tissue)

DATA = Path(__file__).parents[1] / "data" / "topospam"
COPIED = ["random100v0.txt", "random100v1.txt", "random200v0.txt"]
SHARED = Path(__file__).resolve().parents[3] / "shared" / "data" / "topospam-initial"
README_SIDES_N100 = {3: 13, 4: 344, 5: 1205, 6: 1458, 7: 777, 8: 250, 9: 49, 10: 4}
TABLES = ("vertices", "cell_vertices", "cell_sides", "vertex_cells", "bonds", "vertex_bonds")


def file_cells(path: Path) -> list[np.ndarray]:
    """The cells of a TopoSPAM file as (n, 3) point arrays, in file order (independent parser)."""
    tok = path.read_text().split()
    n_cells, k, cells = int(tok[0]), 1, []
    for _ in range(n_cells):
        n = int(tok[k])
        cells.append(np.array(tok[k + 1: k + 1 + 3 * n], float).reshape(n, 3))
        k += 1 + 3 * n
    assert k == len(tok)
    return cells


def assert_same(a, b, *, polarity=True, traction=True):
    """Exactly the same tissue: tables, positions, geometry, energy parameters."""
    for name in TABLES:
        x, y = getattr(a, name), getattr(b, name)
        assert x.shape == y.shape and x.dtype == y.dtype, name
        assert np.array_equal(x, y), name
    if polarity:
        assert np.array_equal(a.polarity, b.polarity)
    if traction:
        assert np.array_equal(a.traction, b.traction)
    assert a.geometry == b.geometry
    assert (a.K, a.A0, a.Lambda) == (b.K, b.A0, b.Lambda)


def relabelled(t, new_of_old: np.ndarray):
    """``t`` with vertex ``v`` renamed ``new_of_old[v]``, tables as build_topology would give."""
    out = t.copy()
    out.vertices[new_of_old] = t.vertices
    cv = t.cell_vertices
    out.cell_vertices = np.where(cv >= 0, new_of_old[np.maximum(cv, 0)], -1).astype(np.int32)
    out.vertex_cells[new_of_old] = t.vertex_cells
    out.bonds = np.sort(new_of_old[t.bonds], axis=1).astype(np.int32)
    out.vertex_bonds[new_of_old] = t.vertex_bonds
    return out


def vertex_map(old, new) -> np.ndarray:
    """The renaming of vertices that takes ``old``'s cell tables to ``new``'s (checked bijective)."""
    assert np.array_equal(old.cell_sides, new.cell_sides)
    m = old.cell_vertices >= 0
    new_of_old = np.full(old.n_vertices, -1)
    new_of_old[old.cell_vertices[m]] = new.cell_vertices[m]
    assert np.array_equal(new_of_old[old.cell_vertices[m]], new.cell_vertices[m])
    assert np.array_equal(np.sort(new_of_old), np.arange(old.n_vertices))
    return new_of_old


@pytest.fixture(scope="module")
def authors_tissue():
    return read_tissue(DATA / "random100v0.txt")


@pytest.fixture(scope="module")
def sphere60():
    t = sphere_tissue(60, seed=3, K=2.5, Lambda=0.17)
    t.traction = np.random.default_rng(7).normal(size=t.n_cells)
    return t


@pytest.fixture(scope="module")
def flat40():
    t = periodic_tissue(40, seed=2, Lambda=0.05)
    t.traction = np.random.default_rng(8).normal(size=t.n_cells)
    return t


# --------------------------------------------------------------------------- authors' files


def check_authors_tissue(t, path: Path):
    cells = file_cells(path)
    n = len(cells)
    assert t.n_cells == n and t.n_vertices == 2 * n - 4 and t.n_bonds == 3 * n - 6
    validate(t)  # includes positive orientation of every cell
    counts = collections.Counter(t.cell_vertices[t.cell_vertices >= 0].tolist())
    assert set(counts.values()) == {3} and len(counts) == t.n_vertices
    R = np.sqrt(n / (4 * np.pi))
    assert t.geometry == Sphere.for_cells(n)
    np.testing.assert_allclose(np.linalg.norm(t.vertices, axis=1), R, rtol=1e-12, atol=0)
    assert np.array_equal(t.cell_sides, [len(c) for c in cells])
    # the same points, rescaled from radius 100, each cell reversed to counter-clockwise
    for c, pts in enumerate(cells):
        got = t.vertices[t.cells[c]] * (100.0 / R)
        np.testing.assert_allclose(got, pts[::-1], atol=1e-5, rtol=0)
    assert not np.any(t.polarity) and not np.any(t.traction)
    return collections.Counter(len(c) for c in cells)


@pytest.mark.parametrize("name", COPIED)
def test_copied_authors_file_reads_to_a_valid_tissue(name):
    path = DATA / name
    t = read_tissue(path)
    sides = check_authors_tissue(t, path)
    assert collections.Counter(t.cell_sides.tolist()) == sides
    assert t.meta == {"source": str(path), "format": "topospam",
                      "sha256": hashlib.sha256(path.read_bytes()).hexdigest()}
    # vertex ids in order of first appearance in the file
    first = np.array([v for cell in t.cells for v in cell[::-1]])
    _, idx = np.unique(first, return_index=True)
    assert np.array_equal(first[np.sort(idx)], np.arange(t.n_vertices))


def test_every_shared_authors_file_reads():
    if not SHARED.is_dir():
        pytest.skip(f"the authors' data folder {SHARED} is absent")
    files = sorted(SHARED.glob("random*v*.txt"))
    assert len(files) == 51
    total = collections.Counter()
    n100 = 0
    for path in files:
        t = read_tissue(path)
        sides = check_authors_tissue(t, path)
        if t.n_cells == 100:
            total += sides
            n100 += 1
    assert n100 == 41
    assert dict(total) == README_SIDES_N100


def test_a0_sets_the_radius_and_the_tissue_parameters():
    t = read_tissue(DATA / "random100v1.txt", A0=2.0, K=3.0, Lambda=0.2)
    assert t.geometry == Sphere.for_cells(100, 2.0)
    assert (t.K, t.A0, t.Lambda) == (3.0, 2.0, 0.2)
    validate(t)


def test_merge_tolerance_too_large_is_a_topology_error():
    with pytest.raises(TopologyError, match=r"random100v0\.txt.*distinct vertices.*merge_tol"):
        read_tissue(DATA / "random100v0.txt", merge_tol=1e-2)


# --------------------------------------------------------------------------- round trips


@pytest.mark.parametrize("fmt", ["vtu", "vtk"])
@pytest.mark.parametrize("which", ["sphere60", "authors_tissue", "flat40"])
def test_vtk_round_trip_is_exact(request, tmp_path, which, fmt):
    t = request.getfixturevalue(which)
    path = write_tissue(t, tmp_path / f"t.{fmt}")
    assert path == tmp_path / f"t.{fmt}"
    back = read_tissue(path)
    assert_same(t, back)
    assert back.meta["format"] == fmt and back.meta["sha256"] == file_sha256(path)


def test_topospam_round_trip_of_an_authors_tissue_is_the_identity(authors_tissue, tmp_path):
    path = write_tissue(authors_tissue, tmp_path / "t.txt")
    back = read_tissue(path)
    assert_same(authors_tissue, back)
    assert read_tissue(write_tissue(back, tmp_path / "again.txt")).meta["sha256"] == file_sha256(path)


def test_topospam_round_trip_is_exact_up_to_first_appearance_numbering(sphere60, tmp_path):
    back = read_tissue(write_tissue(sphere60, tmp_path / "t.txt"), K=2.5, Lambda=0.17)
    new_of_old = vertex_map(sphere60, back)
    assert not np.array_equal(new_of_old, np.arange(sphere60.n_vertices))  # a real renumbering
    assert_same(relabelled(sphere60, new_of_old), back, polarity=False, traction=False)
    assert not np.any(back.polarity) and not np.any(back.traction)  # not in the format


def test_written_topospam_file_has_the_authors_layout(sphere60, tmp_path):
    path = write_tissue(sphere60, tmp_path / "t.txt")
    cells = file_cells(path)
    assert len(cells) == sphere60.n_cells
    for c, pts in enumerate(cells):
        centre = pts.mean(axis=0)
        a = pts - centre
        assert np.sum(np.cross(a, np.roll(a, -1, axis=0)) @ centre) < 0  # clockwise from outside
        assert np.array_equal(pts[::-1], sphere60.vertices[sphere60.cells[c]])


def test_topospam_refuses_a_periodic_tissue(flat40, tmp_path):
    with pytest.raises(ValueError, match="spherical tissues only.*PeriodicBox"):
        write_tissue(flat40, tmp_path / "t.txt")
    assert not (tmp_path / "t.txt").exists()


def test_format_by_name_or_extension(sphere60, tmp_path):
    assert set(TISSUE_FORMATS) == {"topospam", "vtu", "vtk"}
    path = write_tissue(sphere60, tmp_path / "cells.dat", format="topospam")
    assert read_tissue(path, format="TopoSPAM").n_cells == 60
    with pytest.raises(ValueError, match="extension '.dat'.*'topospam'.*'vtu'.*'vtk'"):
        read_tissue(path)
    with pytest.raises(ValueError, match="format must be one of.*'topospam'"):
        write_tissue(sphere60, tmp_path / "t.vtu", format="obj")


def test_file_sha256(tmp_path):
    p = tmp_path / "x.bin"
    p.write_bytes(b"vertexflow\x00" * 1000)
    assert file_sha256(p) == hashlib.sha256(p.read_bytes()).hexdigest()


# --------------------------------------------------------------------------- foreign VTK files


@pytest.mark.parametrize("fmt", ["vtu", "vtk"])
def test_plain_polygon_mesh_without_field_data_reads_as_a_sphere(sphere60, tmp_path, fmt):
    # each cell with its own copies of its points, clockwise, no data: as an exported surface
    pts, blocks = [], []
    for cell in sphere60.cells:
        pts.append(sphere60.vertices[cell[::-1]])
    pts = np.concatenate(pts) * 3.0
    k = 0
    for cell in sphere60.cells:
        blocks.append(("polygon", np.arange(k, k + len(cell))[None, :]))
        k += len(cell)
    path = tmp_path / f"plain.{fmt}"
    meshio.Mesh(pts, blocks).write(path, file_format=fmt)
    t = read_tissue(path)
    validate(t)
    assert t.n_vertices == sphere60.n_vertices
    assert t.geometry.radius == pytest.approx(3.0 * sphere60.geometry.radius, rel=1e-12)
    assert not np.any(t.polarity) and not np.any(t.traction)
    np.testing.assert_allclose(t.areas().sum(), 9.0 * sphere60.areas().sum(), rtol=1e-12)


def test_viz_export_reads_back(sphere60, flat40, tmp_path):
    from vertexflow.viz.vtk import write_tissue as viz_write

    t = read_tissue(viz_write(sphere60, tmp_path / "viz.vtu"))
    validate(t)
    assert np.array_equal(t.vertices, sphere60.vertices)
    assert np.array_equal(t.cell_vertices, sphere60.cell_vertices)
    assert np.array_equal(t.polarity, sphere60.polarity)
    assert np.array_equal(t.traction, sphere60.traction)
    assert (t.K, t.Lambda) == (1.0, 0.1)  # not in that file: the defaults
    with pytest.raises(TissueFileError, match="periodic.*'box'"):
        read_tissue(viz_write(flat40, tmp_path / "flat.vtu"))


def test_unreadable_vtk_is_a_tissue_file_error(tmp_path):
    path = tmp_path / "bad.vtu"
    path.write_text("<VTKFile><nothing/></VTKFile>")
    with pytest.raises(TissueFileError, match="bad.vtu"):
        read_tissue(path)
    points = np.eye(3)
    meshio.Mesh(points, [("line", np.array([[0, 1], [1, 2]]))]).write(tmp_path / "lines.vtu")
    with pytest.raises(TissueFileError, match="'line'"):
        read_tissue(tmp_path / "lines.vtu")


# --------------------------------------------------------------------------- tissue_from_arrays


def test_reversed_cells_come_back_counter_clockwise(sphere60, flat40):
    for t in (sphere60, flat40):
        cells = [c[::-1] if k % 3 else c for k, c in enumerate(t.cells)]
        back = tissue_from_arrays(t.vertices, cells, geometry=t.geometry, traction=t.traction,
                                  K=t.K, A0=t.A0, Lambda=t.Lambda)
        assert_same(t, back, polarity=False)
        assert not np.any(back.polarity)


def test_default_geometry_is_the_mean_radius_sphere(authors_tissue):
    X = authors_tissue.vertices * 7.0
    t = tissue_from_arrays(X, [c[::-1] for c in authors_tissue.cells])
    assert t.geometry.radius == pytest.approx(7.0 * authors_tissue.geometry.radius, rel=1e-12)
    assert np.array_equal(t.cell_vertices, authors_tissue.cell_vertices)
    np.testing.assert_allclose(np.linalg.norm(t.vertices, axis=1), t.geometry.radius, rtol=1e-12)


def test_polarity_is_projected_and_normalised(sphere60):
    t = sphere60
    n = t.geometry.normal(t.centres())
    given = 2.5 * t.polarity + 0.7 * n
    back = tissue_from_arrays(t.vertices, t.cells, given, geometry=t.geometry)
    np.testing.assert_allclose(np.sum(back.polarity * n, axis=1), 0.0, atol=1e-12)
    np.testing.assert_allclose(np.linalg.norm(back.polarity, axis=1), 1.0, rtol=1e-12)
    np.testing.assert_allclose(back.polarity, t.polarity, atol=1e-12)
    given[4] = n[4]
    with pytest.raises(ValueError, match="polarity of cell 4 is zero or normal"):
        tissue_from_arrays(t.vertices, t.cells, given, geometry=t.geometry)
    given[4] = 0.0
    with pytest.raises(ValueError, match="polarity of cell 4 is zero or normal"):
        tissue_from_arrays(t.vertices, t.cells, given, geometry=t.geometry)


def test_bad_arrays_name_the_argument(sphere60):
    t = sphere60
    X, cells = t.vertices, t.cells
    with pytest.raises(ValueError, match=r"vertices must have shape \(V, 3\)"):
        tissue_from_arrays(X[:, :2], cells)
    bad = X.copy()
    bad[5, 1] = np.nan
    with pytest.raises(ValueError, match="vertices has a non-finite value in row 5"):
        tissue_from_arrays(bad, cells)
    with pytest.raises(ValueError, match=r"polarity must have shape \(60, 3\)"):
        tissue_from_arrays(X, cells, np.ones((59, 3)))
    with pytest.raises(ValueError, match=r"traction must have shape \(60,\)"):
        tissue_from_arrays(X, cells, traction=np.ones(61))
    with pytest.raises(ValueError, match="cells\\[2\\] names vertex 999"):
        tissue_from_arrays(X, cells[:2] + [np.array([0, 1, 999])] + cells[3:])
    with pytest.raises(ValueError, match="cells\\[0\\] must hold integer"):
        tissue_from_arrays(X, [c + 0.5 for c in cells])
    with pytest.raises(ValueError, match="A0 must be > 0"):
        tissue_from_arrays(X, cells, A0=0.0)
    with pytest.raises(TypeError, match=r"geometry must be a space \(Sphere, PeriodicBox, ShearedBox\)"):
        tissue_from_arrays(X, cells, geometry="sphere")


def test_bad_networks_are_topology_errors(sphere60):
    t = sphere60
    cells = t.cells
    with pytest.raises(TopologyError, match="cell 0 has 2 sides"):
        tissue_from_arrays(t.vertices, [cells[0][:2]] + cells[1:], geometry=t.geometry)
    with pytest.raises(TopologyError, match="belongs to 2 cells; the network must be trivalent"):
        tissue_from_arrays(t.vertices, cells[1:], geometry=t.geometry)
    with pytest.raises(TopologyError, match="cell 1 repeats a vertex"):
        c1 = cells[1].copy()
        c1[1] = c1[0]
        tissue_from_arrays(t.vertices, [cells[0], c1] + cells[2:], geometry=t.geometry)


def test_periodic_needs_points_in_the_box(flat40):
    box = flat40.geometry
    X = flat40.vertices + np.array([box.Lx, -2 * box.Ly, 0.0])  # images of the vertices
    back = tissue_from_arrays(X, flat40.cells, geometry=box)
    np.testing.assert_allclose(back.vertices, flat40.vertices, atol=1e-12)
    assert isinstance(back.geometry, PeriodicBox)


# --------------------------------------------------------------------------- malformed files


def lines_of(name="random100v0.txt") -> list[str]:
    return (DATA / name).read_text().splitlines()


def write_lines(tmp_path, lines) -> Path:
    path = tmp_path / "bad.txt"
    path.write_text("\n".join(lines) + "\n")
    return path


def test_truncated_file_names_the_line(tmp_path):
    path = write_lines(tmp_path, lines_of()[:40])
    with pytest.raises(TissueFileError, match=r"bad\.txt:41: file ends where vertex"):
        read_tissue(path)
    path.write_text("")
    with pytest.raises(TissueFileError, match=r"bad\.txt:1: file ends where the number of cells"):
        read_tissue(path)


def test_non_numeric_value_names_the_line(tmp_path):
    lines = lines_of()
    lines[4] = "-55.641388 abc 34.205450"
    with pytest.raises(TissueFileError, match=r"bad\.txt:5: expected the 3 coordinates.*'-55.641388 abc"):
        read_tissue(write_lines(tmp_path, lines))
    lines = lines_of()
    lines[0] = "100 cells"
    with pytest.raises(TissueFileError, match=r":1: expected the number of cells \(one integer\)"):
        read_tissue(write_lines(tmp_path, lines))


def test_wrong_counts_name_the_line(tmp_path):
    lines = lines_of()
    lines[1] = "5"  # cell 0 has 6 vertices: its 6th point is read as the next count
    with pytest.raises(TissueFileError, match=r":8: expected the vertex count of cell 1"):
        read_tissue(write_lines(tmp_path, lines))
    lines = lines_of()
    lines[0] = "99"
    last_count_line = len(lines) - len(file_cells(DATA / "random100v0.txt")[-1])
    with pytest.raises(TissueFileError, match=rf":{last_count_line}: unexpected data after the 99 cells"):
        read_tissue(write_lines(tmp_path, lines))
    lines[0] = "101"
    with pytest.raises(TissueFileError, match=rf":{len(lines) + 1}: file ends where the vertex count of cell 100"):
        read_tissue(write_lines(tmp_path, lines))
    lines = lines_of()
    lines[1] = "2"
    with pytest.raises(TissueFileError, match=r":2: cell 0 has 2 vertices"):
        read_tissue(write_lines(tmp_path, lines))
    err = TissueFileError("x")
    assert isinstance(err, ValueError)

"""ParaView export read back with meshio: cells, vertices, cell data, vertex order, times."""

from __future__ import annotations

import xml.etree.ElementTree as ET

import meshio
import numpy as np
import pytest

from vertexflow.viz import export_vtk, read_cells, write_tissue
from vertexflow.viz.vtk import CELL_DATA


@pytest.mark.parametrize("fmt,suffix", [("vtk", ".vtu"), ("vtk-legacy", ".vtk")])
def test_export_reads_back_like_the_snapshots(fake_run, tmp_path, fmt, suffix):
    pvd = export_vtk(fake_run, tmp_path / "out", fmt=fmt)
    root = ET.parse(pvd).getroot()
    assert root.get("type") == "Collection"
    sets = root.find("Collection").findall("DataSet")
    assert [float(d.get("timestep")) for d in sets] == pytest.approx(list(fake_run.snapshot_times))
    for i, d in enumerate(sets):
        path = pvd.parent / d.get("file")
        assert path.suffix == suffix and path.is_file()
        tissue = fake_run.state(i)
        points, cells, data = read_cells(path)
        assert points.shape == tissue.vertices.shape
        assert points == pytest.approx(tissue.vertices)
        assert len(cells) == tissue.n_cells
        for got, want in zip(cells, tissue.cells):  # same cells, same vertex order
            assert np.array_equal(got, want)
        assert set(data) == set(CELL_DATA)
        assert np.array_equal(data["sides"], tissue.cell_sides)
        assert data["area"] == pytest.approx(tissue.areas())
        assert data["traction"] == pytest.approx(tissue.traction)
        assert data["polarity"].shape == (tissue.n_cells, 3)
        assert data["polarity"] == pytest.approx(tissue.polarity)
        assert np.array_equal(data["cell_id"], np.arange(tissue.n_cells))
        if i == 0:
            assert np.all(np.isnan(data["speed"]))
        else:
            prev = fake_run.state(i - 1)
            dt = fake_run.snapshot_times[i] - fake_run.snapshot_times[i - 1]
            v = np.linalg.norm(tissue.centres() - prev.centres(), axis=1) / dt
            assert data["speed"] == pytest.approx(v)


def test_meshio_sees_polygon_cells(fake_run, tmp_path):
    path = write_tissue(fake_run.state(-1), tmp_path / "one.vtu")
    mesh = meshio.read(path)
    assert {b.type for b in mesh.cells} == {"polygon"}
    assert sum(len(b.data) for b in mesh.cells) == fake_run.state(-1).n_cells


def test_every_keeps_the_last_and_bad_format_raises(fake_run, tmp_path):
    pvd = export_vtk(fake_run, tmp_path, every=3)
    files = [d.get("file") for d in ET.parse(pvd).getroot().iter("DataSet")]
    assert files == ["tissue_0000.vtu", "tissue_0003.vtu", "tissue_0004.vtu"]
    with pytest.raises(ValueError, match="format"):
        export_vtk(fake_run, tmp_path, fmt="obj")


def test_periodic_cells_are_unwrapped(flat_tissue, tmp_path):
    path = write_tissue(flat_tissue, tmp_path / "flat.vtu")
    mesh = meshio.read(path)
    points, cells, data = read_cells(path)
    assert len(cells) == flat_tissue.n_cells
    assert points.shape[0] == int(flat_tissue.cell_sides.sum())
    vid = mesh.point_data["vertex_id"]
    for got, want in zip(cells, flat_tissue.cells):
        assert np.array_equal(vid[got], want)  # same vertices in the same order
    # no polygon stretches across the box: each unwrapped cell is about one cell wide
    for c in cells:
        span = np.ptp(points[c, :2], axis=0)
        assert np.all(span < 0.5 * flat_tissue.geometry.Lx)
    areas = np.array([flat_tissue.geometry.cell_area(points[c]) for c in cells])
    assert areas == pytest.approx(flat_tissue.areas())

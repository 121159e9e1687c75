"""Drawing and VTK export go by the type of the tissue's space: a subclass of a space is drawn
and exported as that space is, without an edit here; a space they do not know is refused by name."""

from __future__ import annotations

import dataclasses

import matplotlib.pyplot as plt
import numpy as np
import pytest

from vertexflow.engine.spaces import PeriodicBox
from vertexflow.viz import plot_tissue
from vertexflow.viz.vtk import tissue_mesh


class MyBox(PeriodicBox):
    """A box of a type of its own with the box's fields, as a sheared box will be."""


def _in_my_box(tissue):
    g = tissue.geometry
    return dataclasses.replace(tissue, geometry=MyBox(g.Lx, g.Ly, g.shear_offset))


def test_a_subclass_of_the_box_is_exported_as_the_box(flat_tissue):
    box, mine = tissue_mesh(flat_tissue), tissue_mesh(_in_my_box(flat_tissue))
    np.testing.assert_array_equal(mine.points, box.points)
    assert len(mine.cells) == len(box.cells)
    for a, b in zip(mine.cells, box.cells):
        assert a.type == b.type == "polygon"
        np.testing.assert_array_equal(a.data, b.data)
    np.testing.assert_array_equal(mine.point_data["vertex_id"], box.point_data["vertex_id"])
    for key in box.cell_data:
        for a, b in zip(mine.cell_data[key], box.cell_data[key]):
            np.testing.assert_array_equal(a, b)


def _drawn(tissue):
    fig, ax = plt.subplots()
    plot_tissue(tissue, ax=ax, color_by="area", highlight_cells=[0, 1])
    coll = next(c for c in ax.collections if c.get_array() is not None)
    out = ([p.vertices for p in coll.get_paths()], np.asarray(coll.get_array()),
           [(type(p).__name__, p.get_bbox().bounds) for p in ax.patches], ax.get_xlim(), ax.get_ylim(),
           tuple(coll.get_clip_box().bounds), len(ax.collections))
    plt.close(fig)
    return out


def test_a_subclass_of_the_box_is_drawn_as_the_box(flat_tissue):
    box, mine = _drawn(flat_tissue), _drawn(_in_my_box(flat_tissue))
    assert len(mine[0]) == len(box[0]) >= flat_tissue.n_cells  # every cell and its periodic images
    for a, b in zip(mine[0], box[0]):
        np.testing.assert_array_equal(a, b)
    np.testing.assert_array_equal(mine[1], box[1])
    assert mine[2:] == box[2:]
    assert box[2] == [("Rectangle", (0.0, 0.0, flat_tissue.geometry.Lx, flat_tissue.geometry.Ly))]  # the outline


def test_an_unknown_space_is_refused_by_name(flat_tissue):
    @dataclasses.dataclass(frozen=True)
    class Cylinder:
        radius: float = 1.0
        name = "cylinder"

    tissue = dataclasses.replace(flat_tissue, geometry=Cylinder())
    with pytest.raises(TypeError, match="Cylinder"):
        tissue_mesh(tissue)
    with pytest.raises(TypeError, match="Cylinder"):
        plot_tissue(tissue, color_by="sides", arrows=False)
    plt.close("all")

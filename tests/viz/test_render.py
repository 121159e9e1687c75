"""Pictures of one tissue: pixels, colour bars, culling, determinism."""

from __future__ import annotations

import io

import matplotlib.pyplot as plt
import numpy as np
import pytest
from matplotlib.collections import PolyCollection
from PIL import Image

from vertexflow import sphere_tissue
from vertexflow.viz import plot_state, plot_tissue, view_basis
from vertexflow.viz.cli import DEFAULT_VIEW as CLI_VIEW
from vertexflow.viz.tissue import DEFAULT_VIEW


def png_bytes(fig, dpi=100) -> bytes:
    buf = io.BytesIO()
    fig.savefig(buf, format="png", dpi=dpi, metadata={"Software": None})
    plt.close(fig)
    return buf.getvalue()


def mappable(ax) -> PolyCollection:
    return next(c for c in ax.collections if isinstance(c, PolyCollection) and c.get_array() is not None)


@pytest.fixture(scope="module")
def tissue():
    t = sphere_tissue(80, seed=4)
    t.traction = np.random.default_rng(0).normal(0.01, 0.02, t.n_cells)
    return t


@pytest.mark.parametrize("color_by", ["sides", "area", "traction"])
def test_png_has_requested_size_and_is_not_blank(tissue, color_by):
    fig = plt.figure(figsize=(3.2, 2.4))
    ax = fig.add_subplot(111)
    plot_tissue(tissue, ax=ax, color_by=color_by, highlight_cells=[0, 1, 2])
    data = png_bytes(fig, dpi=100)
    img = np.asarray(Image.open(io.BytesIO(data)).convert("RGB"))
    assert img.shape == (240, 320, 3)
    assert len(np.unique(img.reshape(-1, 3), axis=0)) > 20  # many colours, not one


def test_default_figure_is_column_width(tissue):
    ax = plot_tissue(tissue)
    w, h = ax.figure.get_size_inches()
    assert w == pytest.approx(3.4)
    img = np.asarray(Image.open(io.BytesIO(png_bytes(ax.figure, dpi=100))))
    assert img.shape[1] == 340


def test_sides_colour_bar_has_one_labelled_tick_per_integer(tissue):
    ax = plot_tissue(tissue, color_by="sides")
    cb = mappable(ax).colorbar
    lo, hi = int(tissue.cell_sides.min()), int(tissue.cell_sides.max())
    assert cb.ax.get_ylim() == pytest.approx((lo - 0.5, hi + 0.5))
    assert list(cb.get_ticks()) == list(range(lo, hi + 1))
    assert [t.get_text() for t in cb.ax.get_yticklabels()] == [str(k) for k in range(lo, hi + 1)]
    assert "sides" in cb.ax.get_ylabel()
    plt.close(ax.figure)


@pytest.mark.parametrize("color_by,values", [("area", lambda t: t.areas()),
                                             ("traction", lambda t: t.traction)])
def test_continuous_colour_bar_range_matches_data(tissue, color_by, values):
    ax = plot_tissue(tissue, color_by=color_by)
    v = values(tissue)
    cb = mappable(ax).colorbar
    assert cb.ax.get_ylim() == pytest.approx((v.min(), v.max()))
    assert cb.ax.get_ylabel()
    plt.close(ax.figure)


def test_signed_traction_uses_a_symmetric_linear_norm(tissue):
    ax = plot_tissue(tissue, color_by="traction")
    norm = mappable(ax).norm
    m = np.abs(tissue.traction).max()
    assert (norm.vmin, norm.vmax) == pytest.approx((-m, m))
    plt.close(ax.figure)


def test_one_signed_traction_uses_a_sequential_map(tissue):
    t = tissue.copy()
    t.traction = np.abs(t.traction) + 0.01
    coll = mappable(plot_tissue(t, color_by="traction"))
    assert coll.cmap.name.startswith("viridis")
    assert (coll.norm.vmin, coll.norm.vmax) == pytest.approx((t.traction.min(), t.traction.max()))
    plt.close("all")


def test_given_range_and_values_override(tissue):
    vals = np.linspace(0, 1, tissue.n_cells)
    ax = plot_tissue(tissue, color_by=vals, label="test value", vmin=-1, vmax=2)
    cb = mappable(ax).colorbar
    assert cb.ax.get_ylim() == pytest.approx((-1, 2))
    assert cb.ax.get_ylabel() == "test value"
    plt.close(ax.figure)


def test_back_faces_are_culled_and_drawn_far_to_near(tissue):
    view = (35.0, 110.0)
    ax = plot_tissue(tissue, view=view, arrows=False, colorbar=False)
    coll = mappable(ax)
    d = view_basis(view)[2]
    c = tissue.centres()
    facing = np.flatnonzero((c / np.linalg.norm(c, axis=1, keepdims=True)) @ d > 0)
    assert len(coll.get_paths()) == facing.size
    # the colours follow the painter's order: the drawn values sorted by depth
    order = facing[np.argsort(c[facing] @ d, kind="stable")]
    assert np.array_equal(np.asarray(coll.get_array()), tissue.cell_sides[order].astype(float))
    plt.close(ax.figure)


def test_view_basis_is_orthonormal_and_right_handed():
    B = view_basis((20.0, -60.0))
    assert B @ B.T == pytest.approx(np.eye(3))
    assert np.cross(B[0], B[1]) == pytest.approx(B[2])
    assert view_basis((90.0, 0.0))[2] == pytest.approx([0, 0, 1])
    assert CLI_VIEW == DEFAULT_VIEW


def test_view_changes_the_picture(tissue):
    a = png_bytes(plot_tissue(tissue, view=(20, -60)).figure)
    b = png_bytes(plot_tissue(tissue, view=(-40, 100)).figure)
    assert a != b


def test_rendering_is_deterministic(tissue):
    kw = dict(color_by="traction", view=(10, 30), highlight_cells=[3, 5, 8])
    a = png_bytes(plot_tissue(tissue, **kw).figure)
    b = png_bytes(plot_tissue(tissue.copy(), **kw).figure)
    assert a == b


def test_highlighted_cells_are_outlined(tissue):
    c = tissue.centres()
    d = view_basis(DEFAULT_VIEW)[2]
    front = np.flatnonzero(c @ d > 0)[:3]
    back = np.flatnonzero(c @ d < 0)[:2]
    ax = plot_tissue(tissue, highlight_cells=np.concatenate([front, back]))
    outlines = [k for k in ax.collections if isinstance(k, PolyCollection) and k.get_array() is None
                and len(k.get_paths()) and k.get_facecolor().size == 0]
    assert len(outlines) == 1 and len(outlines[0].get_paths()) == front.size  # back ones culled
    plt.close(ax.figure)


def test_arrows_follow_traction_sign(tissue):
    t = tissue.copy()
    t.traction = np.full(t.n_cells, 0.02)
    q1 = next(c for c in plot_tissue(t, colorbar=False).collections if hasattr(c, "U"))
    t.traction = -t.traction
    q2 = next(c for c in plot_tissue(t, colorbar=False).collections if hasattr(c, "U"))
    assert np.asarray(q2.U) == pytest.approx(-np.asarray(q1.U))
    plt.close("all")


def test_no_traction_draws_polarity_and_no_arrows_option(tissue):
    t = tissue.copy()
    t.traction[:] = 0.0
    ax = plot_tissue(t, colorbar=False)
    assert any(hasattr(c, "U") for c in ax.collections)
    ax = plot_tissue(t, colorbar=False, arrows=False)
    assert not any(hasattr(c, "U") for c in ax.collections)
    plt.close("all")


def test_unknown_quantity_and_bad_values_raise(tissue):
    with pytest.raises(ValueError, match="unknown cell quantity"):
        plot_tissue(tissue, color_by="colour")
    with pytest.raises(ValueError, match="shape"):
        plot_tissue(tissue, color_by=np.zeros(3))
    plt.close("all")


def test_periodic_box_tissue(flat_tissue):
    fig = plt.figure(figsize=(3.0, 2.5))
    ax = fig.add_subplot(111)
    plot_tissue(flat_tissue, ax=ax, color_by="area", highlight_cells=[0, 1])
    coll = mappable(ax)
    assert len(coll.get_paths()) >= flat_tissue.n_cells  # every cell, plus periodic images
    assert coll.colorbar.ax.get_ylim() == pytest.approx((flat_tissue.areas().min(),
                                                         flat_tissue.areas().max()))
    img = np.asarray(Image.open(io.BytesIO(png_bytes(fig))).convert("RGB"))
    assert img.shape == (250, 300, 3) and len(np.unique(img.reshape(-1, 3), axis=0)) > 20


def test_plot_state_speed_and_t1_highlight(fake_run):
    ax = plot_state(fake_run, 0, color_by="speed")
    assert np.all(np.isnan(np.ma.filled(mappable(ax).get_array(), np.nan)))  # no previous one
    plt.close(ax.figure)
    ax = plot_state(fake_run, -1, color_by="speed")
    prev, last = fake_run.state(-2), fake_run.state(-1)
    dt = fake_run.snapshot_times[-1] - fake_run.snapshot_times[-2]
    speed = np.linalg.norm(last.centres() - prev.centres(), axis=1) / dt
    cb = mappable(ax).colorbar
    assert cb.ax.get_ylim() == pytest.approx((speed.min(), speed.max()))
    plt.close(ax.figure)


def test_t1_cells_between_snapshots(fake_run):
    from vertexflow.viz import t1_cells

    ev = fake_run.events
    late = ev[(ev.time > 5.0) & (ev.time <= 7.5)]
    expected = np.unique(late[["cell_P", "cell_Q", "cell_A", "cell_B"]].to_numpy())
    assert np.array_equal(t1_cells(fake_run, 5.0, 7.5), expected)
    assert t1_cells(fake_run, 2.5, 5.0).size == 0
    # plot_state outlines exactly the visible ones among them
    last = np.unique(ev[ev.time > 7.5][["cell_P", "cell_Q", "cell_A", "cell_B"]].to_numpy())
    ax = plot_state(fake_run, -1)
    c = fake_run.state(-1).centres()
    visible = [k for k in last if c[k] @ view_basis(DEFAULT_VIEW)[2] > 0]
    outlines = [k for k in ax.collections if isinstance(k, PolyCollection) and k.get_array() is None]
    assert sum(len(k.get_paths()) for k in outlines) == len(visible)
    plt.close(ax.figure)

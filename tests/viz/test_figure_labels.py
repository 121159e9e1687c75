"""Pictures that explain themselves: the outlined cells are named, the axes say their units."""

from __future__ import annotations

import matplotlib.pyplot as plt
import numpy as np
import pytest
from matplotlib.collections import PolyCollection

from vertexflow.viz import plot_loading, plot_tissue
from vertexflow.viz.tissue import DEFAULT_VIEW, view_basis


def _outlines(ax):
    return [c for c in ax.collections if type(c) is PolyCollection and c.get_array() is None]


def test_the_outlined_cells_are_named_in_a_legend(fake_run):
    t = fake_run.state(-1)
    ax = plot_tissue(t, highlight_cells=np.arange(t.n_cells), highlight_label="cells of T1s")
    (text,) = [x.get_text() for x in ax.get_legend().get_texts()]
    assert text == "cells of T1s" and _outlines(ax)
    plt.close(ax.figure)
    ax = plot_tissue(t, highlight_cells=[], highlight_label="cells of T1s")
    assert [x.get_text() for x in ax.get_legend().get_texts()] == ["cells of T1s (none)"]
    plt.close(ax.figure)
    ax = plot_tissue(t, highlight_cells=[0])  # no label, no legend: as before
    assert ax.get_legend() is None
    plt.close(ax.figure)


def test_the_time_of_a_snapshot_says_its_unit(fake_run):
    ax = plot_tissue(fake_run.state(-1), time=12.5)
    assert any(r"t = 12.5" in x.get_text() and r"\zeta/(K A_0)" in x.get_text() for x in ax.texts)
    plt.close(ax.figure)


def test_the_loading_curve_is_in_model_units(fake_run):
    ax = plot_loading(fake_run)
    assert r"\sqrt{A_0}" in ax.get_xlabel() and r"K A_0^{3/2}" in ax.get_ylabel()
    plt.close(ax.figure)


@pytest.fixture
def demo_figure(fake_run, tmp_path, monkeypatch):
    """The demo's figure of ``fake_run`` (its T1s made while driving), kept open."""
    from vertexflow.viz import demo_figure

    fake_run.events["phase"] = "drive"
    monkeypatch.setattr(plt, "close", lambda fig=None: None)

    def draw(**kw):
        before = set(plt.get_fignums())
        demo_figure(fake_run, tmp_path / "loading.png", **kw)
        (num,) = set(plt.get_fignums()) - before
        return plt.figure(num)

    yield draw
    monkeypatch.undo()
    plt.close("all")


def test_the_demo_figure_names_the_outlined_cells(demo_figure, fake_run):
    fig = demo_figure()
    tissue_ax, loading_ax = fig.axes[0], fig.axes[-1]
    ev = fake_run.events  # T1s at t = 1, 6.2, 6.3 and 9.9: all four within 10 time units of the end
    (text,) = [x.get_text() for x in tissue_ax.get_legend().get_texts()]
    assert text == "cells of the 4 T1s in the last 10 time units"
    fig = demo_figure(t1_window=1.0)
    (text,) = [x.get_text() for x in fig.axes[0].get_legend().get_texts()]
    assert text == "cells of the 1 T1 in the last 1 time units"
    # exactly the visible cells of that T1 are outlined
    last = np.unique(ev[ev.time > 9.0][["cell_P", "cell_Q", "cell_A", "cell_B"]].to_numpy())
    c = fake_run.state(-1).centres()
    visible = [k for k in last if c[k] @ view_basis(DEFAULT_VIEW)[2] > 0]
    assert sum(len(p.get_paths()) for p in _outlines(fig.axes[0])) == len(visible)
    assert r"\sqrt{A_0}" in loading_ax.get_xlabel() and r"K A_0^{3/2}" in loading_ax.get_ylabel()
    assert "N = 60" in loading_ax.get_title() and "v = 0.01" in loading_ax.get_title()


def test_the_demo_figure_is_written_and_closed(fake_run, tmp_path):
    from vertexflow.viz import demo_figure

    fake_run.events["phase"] = "drive"
    before = set(plt.get_fignums())
    demo_figure(fake_run, tmp_path / "loading.png")
    assert (tmp_path / "loading.png").read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    assert set(plt.get_fignums()) == before

"""Pictures that explain themselves: every figure of the report has labelled axes in the model's
units, a title with its N, v and counts, and marks the runs that tore."""

import numpy as np
import pytest

from vertexflow.analysis import report as rp
from vertexflow.analysis._base import UNITS
from vertexflow.analysis.report import AnalysisOptions, RunData, analyze_runs

#: Every figure analyze_runs draws when the runs allow every measurement.
ALL_FIGURES = {"loading", "avalanche_scan", "size_distribution", "durations", "finite_size", "velocity_check",
               "pseudogap", "flow_curve", "mean_loading", "relations"}
TORN = "N400_v0.001"


def _report(arrays):
    """The report of the nine fake runs (three N, three v) of ``fake_run_arrays``."""
    keys = ("n_cells", "v", "kappa", "time", "F", "vt", "bond_lengths", "bond_time", "l_T1")
    runs = [RunData(**{k: d[k] for k in keys}, label=f"N{d['n_cells']}_v{d['v']}") for d in arrays]
    return analyze_runs(runs, AnalysisOptions(n_boot=20, xmin=2.0))


@pytest.fixture(scope="module")
def written(tmp_path_factory, fake_run_arrays):
    """The report of nine fake runs, N400_v0.001 among them torn, written once."""
    rep = _report(fake_run_arrays)
    rep.choices["censored"] = [{"run": TORN, "used_vt": 123.4}]
    rep.write(tmp_path_factory.mktemp("report"), formats=("png",))
    return rep


def _title(fig):
    """The figure's title, its lines joined (it is wrapped to the figure's width)."""
    return " ".join(fig.get_suptitle().split())


def _axes(fig):
    return [ax for ax in fig.axes if ax.get_label() != "<colorbar>"]


def test_every_figure_is_drawn(written):
    rep = written
    assert set(rep.figures) == ALL_FIGURES


def test_every_axis_of_every_figure_is_labelled(written):
    rep = written
    for stem, fig in rep.figures.items():
        for ax in _axes(fig):
            # panels that share their x axis are labelled once, under the lowest
            xlabel = " ".join(a.get_xlabel() for a in ax.get_shared_x_axes().get_siblings(ax))
            assert xlabel.strip() and ax.get_ylabel().strip(), (stem, ax.get_xlabel(), ax.get_ylabel())


@pytest.mark.parametrize("stem, axis, unit", [
    ("loading", "x", "length"), ("loading", "y", "force"),
    ("mean_loading", "x", "length"), ("mean_loading", "y", "force"),
    ("durations", "y", "time"), ("durations", "x", "dimensionless"),
    ("size_distribution", "x", "dimensionless"),
    ("avalanche_scan", "x", "time"),
    ("velocity_check", "x", "speed"), ("velocity_check", "y", "dimensionless"),
    ("flow_curve", "x", "force"), ("flow_curve", "y", "speed"),
    ("pseudogap", "x", "length"),
    ("finite_size", "y", "dimensionless"),
    ("relations", "y", "dimensionless"),
])
def test_axes_say_their_units(written, stem, axis, unit):
    rep = written
    ax = _axes(rep.figures[stem])[-1 if stem == "avalanche_scan" else 0]
    label = ax.get_xlabel() if axis == "x" else ax.get_ylabel()
    assert UNITS[unit] in label, (stem, label)


def test_every_figure_is_titled_with_its_N_v_and_counts(written):
    rep = written
    for stem, fig in rep.figures.items():
        title = _title(fig)
        assert "N = " in title and "v = " in title and " run" in title, (stem, title)
    ref = _title(rep.figures["size_distribution"])
    p = rep.objects["powerlaw"].results
    assert ref.startswith("N = 400, v = 0.001: 1 run") and f"{p.n_tail} of {p.n_total} avalanches" in ref
    ds = rep.objects["durations"].results
    assert f"{ds.n_avalanches} avalanches" in _title(rep.figures["durations"])
    assert _title(rep.figures["loading"]).startswith("N = 100, 200, 400; v = 0.001, 0.004, 0.016: 9 runs")
    for n in (100, 200, 400):  # the avalanches of each size that the moment ratios use
        S = rep.objects["avalanches"][(n, 0.001)].results.sizes
        assert f"{int(np.sum(S >= 2.0))} at N = {n}" in _title(rep.figures["finite_size"])


def test_the_loading_legend_counts_the_runs_of_each_N_and_v(written):
    rep = written
    texts = [t.get_text() for t in rep.figures["loading"].axes[0].get_legend().get_texts()]
    assert "N = 100, v = 0.016 (1 run)" in texts and "start of the steady state" in texts


def test_a_torn_run_is_marked_where_it_is_drawn_and_counted_in_the_captions(written):
    rep = written
    ax = rep.figures["loading"].axes[0]
    lines = {ln.get_gid(): ln for ln in ax.get_lines()}
    assert lines[f"run:{TORN}"].get_linestyle() == "--"
    assert lines["run:N100_v0.001"].get_linestyle() == "-"
    cross = lines[f"torn:{TORN}"]
    end = lines[f"run:{TORN}"].get_xydata()[-1]
    assert cross.get_marker() == "x" and np.allclose(cross.get_xydata()[0], end)
    texts = [t.get_text() for t in ax.get_legend().get_texts()]
    assert "torn: analysed up to the cross (v t = 123.4)" in texts
    # the mean curve it enters, and every figure that draws it, count it
    mean = [t.get_text() for t in rep.figures["mean_loading"].axes[0].get_legend().get_texts()]
    assert "v = 0.001 (1 run; 1 torn, in the mean up to its tear)" in mean
    assert "v = 0.004 (1 run)" in mean
    for stem in ("loading", "size_distribution", "pseudogap", "mean_loading"):
        assert "(1 torn, up to its tear)" in _title(rep.figures[stem]), stem


def test_without_torn_runs_nothing_is_marked(fake_run_arrays):
    rep = _report(fake_run_arrays)
    rep.mark_torn()
    ax = rep.figures["loading"].axes[0]
    assert not any((ln.get_gid() or "").startswith("torn") for ln in ax.get_lines())
    assert all("torn" not in _title(f) for f in rep.figures.values())
    assert {ln.get_linestyle() for ln in ax.get_lines() if (ln.get_gid() or "").startswith("run:")} == {"-"}


def test_marking_twice_marks_once(written):
    rep = written
    rep.mark_torn()
    ax = rep.figures["loading"].axes[0]
    assert sum((ln.get_gid() or "").startswith("torn:") for ln in ax.get_lines()) == 1


def test_runs_phrase():
    assert rp._runs_phrase(1) == "1 run"
    assert rp._runs_phrase(3, 2) == "3 runs (2 torn, up to their tear)"
    assert rp._speeds([0.01, 0.0, 0.001, 0.01]) == "v = 0 (quasistatic), 0.001, 0.01"


def test_every_title_fits_its_figure(written):
    from matplotlib.backends.backend_agg import FigureCanvasAgg

    rep = written
    for stem, fig in rep.figures.items():
        (title,) = [t for t in fig.texts if t.get_text() == fig.get_suptitle()]
        box = title.get_window_extent(FigureCanvasAgg(fig).get_renderer())  # written, so closed
        assert box.x0 >= 0 and box.x1 <= fig.bbox.width, stem

"""Run-level pictures and commands: loading curve, show, and a real short run end to end."""

from __future__ import annotations


import imageio.v2 as iio
import matplotlib.pyplot as plt
import numpy as np
import pytest
from PIL import Image

from vertexflow.viz import plot_loading, show, snapshot_index


def test_plot_loading_draws_F_against_vt_with_marker(fake_run):
    ax = plot_loading(fake_run, at=6.0)
    curve, marker = ax.lines
    assert np.array_equal(curve.get_xdata(), fake_run.series["vt"].values)
    assert np.array_equal(curve.get_ydata(), fake_run.series["F"].values)
    s = fake_run.series
    assert marker.get_xdata()[0] == pytest.approx(np.interp(6.0, s.time, s.vt))
    assert marker.get_ydata()[0] == pytest.approx(np.interp(6.0, s.time, s.F))
    assert "v t" in ax.get_xlabel() and "F" in ax.get_ylabel()
    plt.close(ax.figure)


def test_snapshot_index_nearest_or_last(fake_run):
    assert snapshot_index(fake_run) == fake_run.n_snapshots - 1
    assert snapshot_index(fake_run, 2.4) == 1
    assert snapshot_index(fake_run, -5.0) == 0


@pytest.mark.parametrize("loading", [False, True])
def test_show_writes_a_png(fake_run, tmp_path, loading):
    out = tmp_path / "sub" / "t.png"
    fig = show(fake_run, at=5.1, out=out, loading=loading, dpi=80)
    plt.close(fig)
    img = np.asarray(Image.open(out).convert("RGB"))
    w, h = fig.get_size_inches() * 80
    assert abs(img.shape[0] - h) < 1 and abs(img.shape[1] - w) < 1
    assert len(np.unique(img.reshape(-1, 3), axis=0)) > 20
    again = tmp_path / "again.png"
    plt.close(show(fake_run, at=5.1, out=again, loading=loading, dpi=80))
    assert again.read_bytes() == out.read_bytes()  # deterministic, no date in the file


# --- a real run, if the run machinery is there --------------------------------------------

@pytest.fixture(scope="module")
def real_run(tmp_path_factory):
    vf = pytest.importorskip("vertexflow")
    if not hasattr(vf, "open_run"):
        pytest.skip("vertexflow.open_run not available")
    from vertexflow.runs.config import make_config
    from vertexflow.runs.runner import run_simulation

    out = tmp_path_factory.mktemp("viz") / "run"
    cfg = make_config(n_cells=50, seed=3, v=0.01, until=0.05, relax=2.0, snapshot_every=1.0,
                      record_every=0.1)
    run_simulation(cfg, out)
    return out


def test_commands_on_a_real_run(real_run, tmp_path):
    from typer.testing import CliRunner

    from vertexflow.cli import app
    from vertexflow import open_run

    run = open_run(real_run)
    cli = CliRunner()
    png = tmp_path / "t.png"
    r = cli.invoke(app, ["show", str(real_run), "--out", str(png), "--color-by", "speed",
                         "--elev", "45", "--azim", "10", "--dpi", "60"])
    assert r.exit_code == 0, r.output
    assert png.stat().st_size > 0
    mp4 = tmp_path / "m.mp4"
    r = cli.invoke(app, ["movie", str(real_run), "--out", str(mp4), "--jobs", "1", "--quiet"])
    assert r.exit_code == 0, r.output
    reader = iio.get_reader(mp4)
    assert sum(1 for _ in reader) == run.n_snapshots
    reader.close()
    r = cli.invoke(app, ["export", str(real_run), "--out", str(tmp_path / "vtk")])
    assert r.exit_code == 0, r.output
    assert len(list((tmp_path / "vtk").glob("*.vtu"))) == run.n_snapshots
    # the run object's own methods delegate here
    ax = run.plot_state(-1)
    assert ax.collections
    plt.close("all")


def test_show_reports_a_missing_run_cleanly(tmp_path):
    from typer.testing import CliRunner

    from vertexflow.cli import app

    r = CliRunner().invoke(app, ["show", str(tmp_path / "nothing")])
    assert r.exit_code == 2

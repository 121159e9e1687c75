"""Movies: frame counts read back with imageio, GIF fallback, determinism, T1 flashing."""

from __future__ import annotations

import imageio.v2 as iio
import numpy as np
import pytest

from vertexflow.viz import movie
from vertexflow.viz.movie import frame_plan

SIZE = (320, 144)


def count_frames(path) -> int:
    reader = iio.get_reader(path)
    try:
        return sum(1 for _ in reader)
    finally:
        reader.close()


def test_mp4_has_one_frame_per_snapshot(fake_run, tmp_path):
    out = movie(fake_run, tmp_path / "m.mp4", jobs=1, size=SIZE, dpi=60, progress=False)
    assert out == tmp_path / "m.mp4" and out.stat().st_size > 0
    assert count_frames(out) == fake_run.n_snapshots
    frame = iio.get_reader(out).get_data(0)
    assert frame.shape == (SIZE[1], SIZE[0], 3)


def test_gif_by_extension_and_every(fake_run, tmp_path):
    out = movie(fake_run, tmp_path / "m.gif", every=3, jobs=1, size=SIZE, dpi=60, progress=False)
    assert out.suffix == ".gif"
    assert count_frames(out) == 3  # snapshots 0, 3 and the last


def test_falls_back_to_gif_when_ffmpeg_fails(fake_run, tmp_path, monkeypatch):
    def broken(*args, **kwargs):
        raise RuntimeError("no ffmpeg here")

    monkeypatch.setattr(iio, "get_writer", broken)
    with pytest.warns(RuntimeWarning, match="GIF"):
        out = movie(fake_run, tmp_path / "m.mp4", jobs=1, size=SIZE, dpi=60, progress=False)
    assert out == tmp_path / "m.gif" and not (tmp_path / "m.mp4").exists()
    monkeypatch.undo()
    assert count_frames(out) == fake_run.n_snapshots


def test_parallel_frames_equal_serial_frames(fake_run, tmp_path):
    a = movie(fake_run, tmp_path / "a.gif", jobs=1, size=SIZE, dpi=60, progress=False)
    b = movie(fake_run, tmp_path / "b.gif", jobs=2, size=SIZE, dpi=60, progress=True)
    assert a.read_bytes() == b.read_bytes()


def test_frame_plan_flashes_t1_cells_and_fixes_the_colour_range(fake_run):
    frames, shared = frame_plan(fake_run, color_by="traction")
    ev = fake_run.events
    times = fake_run.snapshot_times
    for k, f in enumerate(frames):
        if k == 0:
            assert f["highlight"].size == 0
            continue
        sel = (ev.time > times[k - 1]) & (ev.time <= times[k])
        want = np.unique(ev[sel][["cell_P", "cell_Q", "cell_A", "cell_B"]].to_numpy())
        assert np.array_equal(f["highlight"], want)
    allf = np.concatenate([fake_run.state(i).traction for i in range(fake_run.n_snapshots)])
    assert (shared["vmin"], shared["vmax"]) == pytest.approx((allf.min(), allf.max()))
    persist, _ = frame_plan(fake_run, t1_persist=2)
    assert set(persist[4]["highlight"]) >= set(frames[3]["highlight"])

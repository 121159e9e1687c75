"""Movie of a run: the tissue through time beside its loading curve.

Frame ``k`` shows snapshot ``i_k`` (every ``every``-th snapshot) next to the loading curve with a
marker at the snapshot's time (colour ``speed``: since the run's previous snapshot, as in
``plot_state``); the cells of the T1s made since the previous frame's snapshot
(``t_{i_{k-1}} < time <= t_{i_k}``) flash, outlined, on that frame. The colour range, and the
arrow scale, are fixed over the whole movie (the range of the data over all frames) so colours
mean the same on every frame.

Frames are rendered in parallel by worker processes (``concurrent.futures``; "fork" start where
the platform has it, else "spawn"; each frame a bare Agg ``Figure``, so the caller's pyplot
backend is never touched) and written in order: MP4 (H.264, through the ffmpeg that the imageio-ffmpeg
wheel ships) for ``.mp4``/``.mov``/``.mkv``/``.avi``, GIF for ``.gif``; when ffmpeg fails
the movie is written as a GIF beside the requested path instead. Rendering is deterministic:
the same run and options give the same frames whatever the number of workers.
"""

from __future__ import annotations

import multiprocessing
import os
import warnings
from concurrent.futures import ProcessPoolExecutor
from pathlib import Path

import numpy as np

from .quantities import cell_quantity, resolve_name
from .run import as_run, loading_columns, t1_cells
from .tissue import DEFAULT_VIEW

__all__ = ["movie", "frame_plan", "render_frame", "FRAME_SIZE"]

#: Default frame size in pixels (width, height); multiples of 16 as H.264 encoders like.
FRAME_SIZE = (1280, 560)
FRAME_DPI = 160
VIDEO_SUFFIXES = {".mp4", ".mov", ".mkv", ".avi", ".m4v"}

_SHARED: dict = {}


def frame_plan(run, *, every: int = 1, color_by="sides", t1_persist: int = 1):
    """What each frame shows: list of dicts and the shared colour/arrow settings.

    Each frame dict has ``index`` (snapshot), ``time``, ``tissue``, ``values`` (N,) of the
    colour quantity and ``highlight`` (cells of the T1s since the previous frame, or of the
    last ``t1_persist`` frames). The shared dict has ``vmin``, ``vmax``, ``arrow_scale``.
    """
    run = as_run(run)
    name = resolve_name(color_by)
    times = np.asarray(run.snapshot_times, float)
    idx = list(range(0, int(run.n_snapshots), max(1, int(every))))
    if idx and idx[-1] != run.n_snapshots - 1:
        idx.append(int(run.n_snapshots) - 1)
    frames, cache, prev_t, recent = [], {}, None, []
    for i in idx:
        tissue = run.state(i)
        if name == "speed" and i > 0:  # always against the run's previous snapshot
            prev = cache.get(i - 1) or run.state(i - 1)
            values, _ = cell_quantity(tissue, name, previous=prev, dt=times[i] - times[i - 1])
        else:
            values, _ = cell_quantity(tissue, name)
        cache = {i: tissue}
        new = t1_cells(run, prev_t, times[i]) if prev_t is not None else np.zeros(0, int)
        recent = (recent + [new])[-max(1, int(t1_persist)):]
        frames.append({"index": i, "time": float(times[i]), "tissue": tissue, "values": values,
                       "highlight": np.unique(np.concatenate(recent)).astype(int)})
        prev_t = times[i]
    allv = np.concatenate([f["values"] for f in frames]) if frames else np.zeros(0)
    allv = allv[np.isfinite(allv)]
    fmax = max((float(np.max(np.abs(f["tissue"].traction))) for f in frames), default=0.0)
    width = float(np.sqrt(np.mean(frames[0]["tissue"].areas()))) if frames else 1.0
    shared = {"vmin": float(allv.min()) if allv.size else None,
              "vmax": float(allv.max()) if allv.size else None,
              "arrow_scale": 0.8 * width / fmax if fmax > 0 else None}
    return frames, shared


def _loading_arrays(run):
    s = run.series
    x_name, y_name = loading_columns(run.config)[:2]
    time = np.asarray(s["time"], float)
    vt = np.asarray(s[x_name], float) if x_name in s else float(run.config.get("v", 1.0)) * time
    return time, vt, np.asarray(s[y_name], float)


class _Curve:
    """The minimum of a run that ``plot_loading`` needs, picklable for the workers."""

    def __init__(self, time, vt, F, config):
        import xarray as xr

        x_name, y_name = loading_columns(config)[:2]
        self.series = xr.Dataset({y_name: ("time", F), x_name: ("time", vt)}, coords={"time": time})
        self.config = config
        self.snapshot_times = np.zeros(0)

    def state(self, i):  # pragma: no cover - never called
        raise NotImplementedError


def _init_worker(shared: dict) -> None:
    import matplotlib

    matplotlib.use("Agg")
    _SHARED.clear()
    _SHARED.update(shared)


def render_frame(frame: dict, shared: dict | None = None) -> np.ndarray:
    """Render one frame to an RGB array (H, W, 3) uint8 (``shared`` as built by ``movie``)."""
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure

    from ._style import journal_style
    from .run import plot_loading
    from .tissue import plot_tissue

    sh = _SHARED if shared is None else shared
    W, H = sh["size"]
    dpi = sh["dpi"]
    with journal_style():
        fig = Figure(figsize=(W / dpi, H / dpi), dpi=dpi)
        FigureCanvasAgg(fig)
        ax = fig.add_axes([0.0, 0.02, 0.40, 0.96])
        cax = fig.add_axes([0.405, 0.2, 0.012, 0.6])
        lax = fig.add_axes([0.59, 0.17, 0.39, 0.76])
        plot_tissue(frame["tissue"], ax=ax, color_by=sh["color_by"], values=frame["values"],
                    view=sh["view"], cmap=sh["cmap"], arrows=sh["arrows"],
                    highlight_cells=frame["highlight"], vmin=sh["vmin"], vmax=sh["vmax"],
                    arrow_scale=sh["arrow_scale"], cax=cax, time=frame["time"], **sh["kw"])
        plot_loading(sh["curve"], ax=lax, at=frame["time"])
        fig.canvas.draw()
        rgb = np.asarray(fig.canvas.buffer_rgba())[..., :3].copy()
    return rgb


def _render_job(frame: dict) -> np.ndarray:
    return render_frame(frame)


def movie(run_dir, out="movie.mp4", *, fps: float = 10.0, jobs: int | None = None, every: int = 1,
          color_by="sides", view=DEFAULT_VIEW, cmap=None, arrows: bool | None = None,
          t1_persist: int = 1, size=FRAME_SIZE, dpi: int = FRAME_DPI, progress: bool = True,
          **kw) -> Path:
    """Write a movie of ``run_dir`` (a run or its directory) to ``out``; return the path written.

    Parameters
    ----------
    fps : frames per second.
    jobs : worker processes rendering frames (default: all cores; 1 renders in this process).
    every : use every ``every``-th snapshot (the last one always).
    color_by, view, cmap, arrows : as in ``plot_tissue`` (``arrows`` None: where a traction acts,
        not in the sheared box).
    t1_persist : frames over which a T1's cells stay outlined (1: only the frame it happens).
    size : frame size in pixels (width, height).
    progress : show a rich progress bar on stderr.
    kw : further ``plot_tissue`` keywords (``bonds``, ``highlight_color``, ...).

    The path returned differs from ``out`` (a ``.gif`` beside it) when ffmpeg failed.
    """
    run = as_run(run_dir)
    out = Path(out)
    out.parent.mkdir(parents=True, exist_ok=True)
    frames, shared = frame_plan(run, every=every, color_by=color_by, t1_persist=t1_persist)
    if not frames:
        raise ValueError("the run has no snapshots to make a movie of")
    time, vt, F = _loading_arrays(run)
    if arrows is None:
        arrows = run.config.get("geometry") != "sheared"
    shared.update(color_by=resolve_name(color_by), view=tuple(view), cmap=cmap, arrows=arrows,
                  size=tuple(int(s) for s in size), dpi=int(dpi), kw=kw,
                  curve=_Curve(time, vt, F, dict(run.config)))
    jobs = (os.cpu_count() or 1) if jobs is None or jobs <= 0 else int(jobs)
    jobs = max(1, min(jobs, len(frames)))

    writer = _Writer(out, fps)
    bar = None
    try:
        if jobs == 1:
            bar = _progress(progress, len(frames), out)
            for frame in frames:
                writer.append(render_frame(frame, shared))
                bar.advance()
        else:
            ctx = multiprocessing.get_context(_start_method())
            with ProcessPoolExecutor(max_workers=jobs, mp_context=ctx, initializer=_init_worker,
                                     initargs=(shared,)) as pool:
                pending, nxt = [], 0
                while nxt < len(frames) or pending:
                    while nxt < len(frames) and len(pending) < 3 * jobs:
                        pending.append(pool.submit(_render_job, frames[nxt]))
                        nxt += 1
                    if bar is None:  # after the workers exist: no thread is forked with them
                        bar = _progress(progress, len(frames), out)
                    writer.append(pending.pop(0).result())
                    bar.advance()
    finally:
        if bar is not None:
            bar.stop()
        path = writer.close()
    return path


def _start_method() -> str:
    """"fork" where there is one (workers start at once and need no importable ``__main__``),
    else "spawn". The pool's workers are all started before the progress bar's thread."""
    methods = multiprocessing.get_all_start_methods()
    return "fork" if "fork" in methods else "spawn"


class _progress:
    """A rich progress bar (or nothing)."""

    def __init__(self, enabled: bool, total: int, out: Path):
        self._p = None
        if enabled:
            from rich.console import Console
            from rich.progress import (BarColumn, MofNCompleteColumn, Progress, TextColumn,
                                       TimeElapsedColumn, TimeRemainingColumn)

            self._p = Progress(TextColumn(f"[bold]frames[/] {out.name}"), BarColumn(),
                               MofNCompleteColumn(), TimeElapsedColumn(), TextColumn("eta"),
                               TimeRemainingColumn(), console=Console(stderr=True))
            self._task = self._p.add_task("frames", total=total)
            self._p.start()

    def advance(self) -> None:
        if self._p is not None:
            self._p.advance(self._task)

    def stop(self) -> None:
        if self._p is not None:
            self._p.stop()


class _Writer:
    """Appends RGB frames to an MP4 (ffmpeg) or a GIF, falling back to GIF if ffmpeg fails."""

    def __init__(self, out: Path, fps: float):
        self.out, self.fps = out, float(fps)
        self.video = out.suffix.lower() in VIDEO_SUFFIXES
        self._w = None
        self._gif_frames: list[np.ndarray] = []
        self.path = out if (self.video or out.suffix.lower() == ".gif") else out.with_suffix(".gif")

    def append(self, rgb: np.ndarray) -> None:
        if self.video:
            try:
                if self._w is None:
                    import imageio.v2 as iio

                    self._w = iio.get_writer(self.out, format="FFMPEG", mode="I", fps=self.fps,
                                             codec="libx264", quality=8, pixelformat="yuv420p",
                                             macro_block_size=16, ffmpeg_log_level="error",
                                             output_params=["-fflags", "+bitexact",
                                                            "-flags:v", "+bitexact"])
                self._w.append_data(rgb)
                self._count = getattr(self, "_count", 0) + 1
                return
            except Exception as exc:  # ffmpeg missing or broken: GIF instead
                if getattr(self, "_count", 0):
                    raise
                warnings.warn(f"ffmpeg could not write {self.out} ({exc}); writing a GIF instead",
                              RuntimeWarning, stacklevel=2)
                self._abandon_video()
        self._gif_frames.append(_quantise(rgb))

    def _abandon_video(self) -> None:
        if self._w is not None:
            try:
                self._w.close()
            except Exception:
                pass
            self._w = None
        if self.out.exists():
            self.out.unlink()
        self.video = False
        self.path = self.out.with_suffix(".gif")

    def close(self) -> Path:
        if self._w is not None:
            self._w.close()
            return self.out
        if self._gif_frames:
            _write_gif(self.path, self._gif_frames, self.fps)
        return self.path


def _quantise(rgb: np.ndarray):
    """RGB frame as a 256-colour PIL image (kept small while frames accumulate)."""
    from PIL import Image

    return Image.fromarray(rgb).quantize(colors=255, method=Image.Quantize.MEDIANCUT,
                                         dither=Image.Dither.NONE)


def _write_gif(path: Path, images, fps: float) -> None:
    duration = int(round(1000.0 / fps))
    images[0].save(path, save_all=True, append_images=images[1:], duration=duration, loop=0,
                   optimize=False, disposal=1)

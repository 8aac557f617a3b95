"""Frames to MP4 (and PNG): the public entry points.

:func:`render_video` renders an output folder into ``video.mp4`` next to its
``summary.json``; :func:`render_side_by_side` puts two runs (kinematic and dynamic) in
one video; :func:`save_frame` writes one PNG (:func:`coopsim.render.frames.iter_frames`
yields the raw frames, what the encoder gets). Frames are sampled at the video's rate
from the recorded trajectory (see :mod:`coopsim.render.data` for the frame times).

Writing: H.264 (libx264), yuv420p, through the ffmpeg binary that imageio-ffmpeg ships,
into a temporary ``.NAME.partial`` in the same folder, renamed to NAME when complete;
an error or an interrupt kills the encoder and removes the temporary file, so a broken
video never appears under the final name. x264 is deterministic for the same frames
and settings, so re-rendering a folder reproduces the video.
"""

from __future__ import annotations

import math
import os
import time
from pathlib import Path

import numpy as np

from coopsim.errors import ConfigError, RenderError
from coopsim.progress import progress_bar
from coopsim.render import data as rdata
from coopsim.render.frames import frames, open_panels, times_of
from coopsim.render.options import Options, options

ENCODER = {"preview": ("ultrafast", 25), "final": ("slow", 18)}  # x264 preset, crf


def check_output_path(path) -> Path:
    """``path`` as a Path whose folder exists (ConfigError otherwise)."""
    out = Path(path)
    if not out.parent.is_dir():
        raise ConfigError(
            "--out", f"the folder {out.parent} does not exist", hint="create it or pick another"
        )
    return out


def partial_path(path: Path) -> Path:
    """The temporary file a video is written to before it is renamed to ``path``."""
    return path.with_name(f".{path.name}.partial")


class Mp4Writer:
    """H.264/yuv420p MP4 into a temporary file, renamed on :meth:`commit`.

    Use as a context manager: leaving it by an exception (KeyboardInterrupt included)
    kills ffmpeg and deletes the temporary file; the final name is never touched.
    """

    def __init__(self, path, width: int, height: int, fps: float, quality: str = "preview"):
        import imageio_ffmpeg

        self.path = check_output_path(path)
        self.tmp = partial_path(self.path)
        self.frames = 0
        self.encode_s = 0.0
        self._done = False
        preset, crf = ENCODER[quality]
        try:
            self._gen = imageio_ffmpeg.write_frames(
                str(self.tmp),
                (width, height),
                fps=fps,
                codec="libx264",
                pix_fmt_in="rgb24",
                pix_fmt_out="yuv420p",
                quality=None,
                macro_block_size=2,
                ffmpeg_log_level="error",
                output_params=["-preset", preset, "-crf", str(crf), "-f", "mp4"],
            )
            self._gen.send(None)
        except (OSError, RuntimeError) as exc:
            raise RenderError(f"could not start ffmpeg for {self.path}: {exc}") from None

    def write(self, frame: np.ndarray) -> None:
        t0 = time.perf_counter()
        try:
            self._gen.send(np.ascontiguousarray(frame))
        except OSError as exc:
            raise RenderError(f"ffmpeg failed while writing {self.path}: {exc}") from None
        self.frames += 1
        self.encode_s += time.perf_counter() - t0

    def commit(self) -> Path:
        t0 = time.perf_counter()
        self._gen.close()  # ffmpeg finishes the file
        self.encode_s += time.perf_counter() - t0
        if not self.tmp.is_file() or self.tmp.stat().st_size == 0:
            raise RenderError(f"ffmpeg wrote no video for {self.path}")
        os.replace(self.tmp, self.path)
        self._done = True
        return self.path

    def abort(self, exc: BaseException | None = None) -> None:
        try:
            self._gen.throw(exc if exc is not None else KeyboardInterrupt())  # kills ffmpeg
        except BaseException:  # the generator re-raises what it was given
            pass
        finally:
            self.tmp.unlink(missing_ok=True)

    def __enter__(self) -> Mp4Writer:
        return self

    def __exit__(self, exc_type, exc, tb) -> None:
        if exc is not None:
            self.abort(exc)
        elif not self._done:
            self.abort()  # left without commit(): not a finished video


def _encode(panels, opts: Options, out_path: Path, progress, timings) -> Path:
    times = times_of(panels, opts)
    width = opts.width * len(panels)
    bar = progress_bar(len(times), unit="frame", desc=out_path.name, show=progress)
    stats = {"render_s": 0.0} if timings is None else timings
    stats.setdefault("render_s", 0.0)
    try:
        with Mp4Writer(out_path, width, opts.height, opts.fps, opts.quality) as writer:
            for frame in frames(panels, times, opts, stats):
                writer.write(frame)
                if bar is not None:
                    bar.update()
            path = writer.commit()
    finally:
        if bar is not None:
            bar.close()
        for p in panels:
            p.close()
    stats["encode_s"] = writer.encode_s
    stats["frames"] = writer.frames
    return path


def render_video(
    out_dir,
    *,
    name: str = "video.mp4",
    gl: str | None = None,
    progress: bool | None = None,
    timings: dict | None = None,
    **view,
) -> Path:
    """Render the finished run in ``out_dir`` into ``out_dir / name``; return its path.

    view      the picture: quality, width, height, fps, camera, overlays, speed, scale
              (:func:`coopsim.render.options.options` documents and checks them)
    name      file name, or a path (relative names are inside ``out_dir``)
    gl        "egl" (default, or $MUJOCO_GL) or "osmesa"
    progress  a tqdm bar: None = only when stderr is a terminal
    timings   if a dict, filled with setup_s, render_s, encode_s (time blocked on the
              encoder, which runs in parallel in its own process) and frames
    """
    t0 = time.perf_counter()
    opts = options(**view)
    target = check_output_path(Path(out_dir) / name)
    panels = open_panels([out_dir], [None], opts, gl)
    if timings is not None:
        timings["setup_s"] = time.perf_counter() - t0
    return _encode(panels, opts, target, progress, timings)


def render_side_by_side(
    dir_a,
    dir_b,
    out_path,
    labels: tuple[str, str] = ("kinematic", "dynamic"),
    *,
    gl: str | None = None,
    progress: bool | None = None,
    timings: dict | None = None,
    **view,
) -> Path:
    """Two runs in one MP4, each ``width`` x ``height``, side by side (2 width wide);
    ``view`` and the other options as for :func:`render_video`.

    Both panels share one camera, fitted to both runs' robots, so positions compare
    directly; a run that ended earlier (diverged) holds its last frame. The labels start
    each panel's text line.
    """
    opts = options(**view)
    target = check_output_path(out_path)
    if len(labels) != 2:
        raise ConfigError("labels", "needs two labels, one per run", value=labels)
    panels = open_panels([dir_a, dir_b], list(labels), opts, gl)
    return _encode(panels, opts, target, progress, timings)


def save_frame(out_dir, t: float, path, *, gl: str | None = None, **view) -> Path:
    """Write the frame at simulated time ``t`` (clipped to the run) as a PNG; return path.
    ``view`` as for :func:`render_video`, quality "final" unless given.

    The follow camera is filtered over the frames before ``t`` at ``fps``, so the still
    matches the video's frame at that time.
    """
    opts = options(**{"quality": "final", **view})
    out = check_output_path(path)
    if isinstance(t, bool) or not isinstance(t, int | float) or not math.isfinite(t) or t < 0:
        raise ConfigError("still", "must be a time >= 0 in seconds", value=t)
    panels = open_panels([out_dir], [None], opts, gl)
    try:
        t = min(float(t), panels[0].run.t_end)
        before = rdata.frame_times(panels[0].run.t_end, opts.fps)
        times = np.append(before[before < t - 1e-12], t)
        frame = next(frames(panels, times, opts, only=[len(times) - 1])).copy()
    finally:
        for p in panels:
            p.close()
    from PIL import Image

    Image.fromarray(frame).save(out, optimize=True)
    return out

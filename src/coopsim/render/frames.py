"""Frames of finished runs: one panel per run (its world, sampler, renderer), one camera.

Modules that import mujoco (scene) are imported only after
:func:`coopsim.render.gl.configure` has chosen the OpenGL backend.
"""

from __future__ import annotations

import dataclasses
import time
from collections.abc import Iterator

import numpy as np

from coopsim.render import data as rdata
from coopsim.render import gl as glmod
from coopsim.render import text as rtext
from coopsim.render.options import Options, options

TRAIL_SEGMENTS = {"preview": 120, "final": 400}  # per robot, at most


class Panel:
    """One run in the picture: its SavedRun (at the shown scale), Sampler and RunScene."""

    def __init__(self, out_dir, opts: Options, backend: str, label: str | None = None):
        from coopsim.render.scene import RunScene

        run = rdata.load_run(out_dir)
        self.run = run if opts.scale is None else dataclasses.replace(run, scale=opts.scale)
        self.label = label
        self.scene = RunScene(
            self.run,
            backend=backend,
            width=opts.width,
            height=opts.height,
            quality=opts.quality,
            overlays=opts.overlays,
        )
        p = self.scene.params
        self.sampler = rdata.Sampler(
            self.run, p.wheel_radius, p.track / 2, TRAIL_SEGMENTS[opts.quality]
        )
        self.text = "text" in opts.overlays
        self.labels = "labels" in opts.overlays

    def close(self) -> None:
        self.scene.close()

    def draw(self, t: float, camera, out: np.ndarray | None = None) -> np.ndarray:
        fs = self.sampler.at(min(t, self.run.t_end))
        img = self.scene.draw(fs, camera, out=out)
        if self.labels:
            colours = self.scene.colors
            tags = fs.robot_tags or ("",) * self.run.m
            for j, (x, y) in enumerate(self.scene.label_pixels(fs)):
                text = f"{j + 1} {tags[j]}" if tags[j] else str(j + 1)  # a fault: say which
                rtext.draw_label(img, text, x, y, colours[j])
        if self.text:
            rtext.draw_line(img, rtext.status_line(self.run, fs, self.label))
        return img


def camera_for(panels: list[Panel], times: np.ndarray, opts: Options):
    """One camera path for all panels, fitted to every panel's robots (same view).

    The follow camera sees the robots at the frame times; the top camera everything
    the runs visit (every recorded pose and the desired trajectory), so a still and
    the video frame at the same time agree.
    """
    from coopsim.render.camera import ROBOT_RADIUS, camera_path

    if opts.camera == "top":
        xy = np.concatenate([p.run.poses[..., :2] * p.run.scale for p in panels], axis=1)
    else:
        xy = np.concatenate(
            [
                p.sampler.poses_at(np.minimum(times, p.run.t_end))[..., :2] * p.run.scale
                for p in panels
            ],
            axis=1,
        )
    extra = [p.run.ref_pose[:, :2] * p.run.scale for p in panels if p.run.ref_pose is not None]
    model = panels[0].scene.model
    path = camera_path(
        opts.camera,
        xy,
        fovy=float(model.vis.global_.fovy),
        aspect=opts.width / opts.height,
        fps=opts.fps,
        footprint=ROBOT_RADIUS,
        extra=np.vstack(extra) if extra else None,
    )
    if opts.camera == "top":  # one view for every frame
        path = dataclasses.replace(
            path,
            lookat=np.repeat(path.lookat[:1], len(times), axis=0),
            distance=np.repeat(path.distance[:1], len(times)),
        )
    return path


def frames(panels: list[Panel], times: np.ndarray, opts: Options, timings=None, only=None):
    """Yield (H, W * len(panels), 3) frames at ``times`` (at indices ``only`` if given).

    The camera is computed over all ``times`` (the follow filter needs the history).
    The same buffer is yielded each time: copy it to keep it.
    """
    from coopsim.render.camera import mjv_camera

    path = camera_for(panels, times, opts)
    w = opts.width
    buf = np.empty((opts.height, w * len(panels), 3), np.uint8)
    views = [buf[:, i * w : (i + 1) * w] for i in range(len(panels))]
    tiles = [np.empty((opts.height, w, 3), np.uint8) for _ in panels]
    for i in range(len(times)) if only is None else only:
        t = times[i]
        t0 = time.perf_counter()
        cam = mjv_camera(path, i)
        for panel, tile, view in zip(panels, tiles, views, strict=True):
            view[:] = panel.draw(float(t), cam, out=tile)
        if timings is not None:
            timings["render_s"] += time.perf_counter() - t0
        yield buf


def open_panels(dirs, labels, opts: Options, gl: str | None) -> list[Panel]:
    backend = glmod.configure(gl)
    panels: list[Panel] = []
    try:
        for d, label in zip(dirs, labels, strict=True):
            panels.append(Panel(d, opts, backend, label))
    except BaseException:
        for p in panels:
            p.close()
        raise
    return panels


def times_of(panels: list[Panel], opts: Options) -> np.ndarray:
    t_end = max(p.run.t_end for p in panels)
    return rdata.frame_times(t_end, opts.fps, opts.speed)


def iter_frames(out_dir, *, gl=None, **view) -> Iterator[np.ndarray]:
    """The frames render_video would encode, as (H, W, 3) uint8 arrays (copies);
    ``view`` as for :func:`coopsim.render.render_video`."""
    opts = options(**view)
    panels = open_panels([out_dir], [None], opts, gl)
    try:
        for frame in frames(panels, times_of(panels, opts), opts):
            yield frame.copy()
    finally:
        for p in panels:
            p.close()

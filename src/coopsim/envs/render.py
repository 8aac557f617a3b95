"""Frames of a live environment (``render_mode="rgb_array"``) through the project's
renderer: the finished-run scene (coopsim.render.scene.RunScene) fed with the record so
far instead of an output folder.

The scene (the MJCF world, offscreen context) is built at the first frame and kept: its
floor covers the robots' initial spread twice over around the start (and the desired
trajectory, for tracking runs), plus the renderer's 1 m margin. Each frame samples the
record up to now (coopsim.render.data.Sampler: trails, ghosts, links, status line) and is
seen by a camera fitted to that frame alone (the video's follow camera smooths over the
whole run, which a live env does not have). MUJOCO_GL must be chosen before mujoco is
imported: the environments call :func:`prepare` in their constructor, before the
simulation is built.
"""

from __future__ import annotations

import dataclasses
from pathlib import Path

import numpy as np

from coopsim.errors import ConfigError


def prepare(scenario, gl: str | None = None) -> str:
    """Check that ``scenario`` can be shown and choose the OpenGL backend (before mujoco is
    imported: coopsim.render.gl.configure); RenderError when none works."""
    if scenario.agents.model == "chained":
        raise ConfigError(
            "render_mode",
            "chained-form agents have no robots to show; render_mode='rgb_array' needs "
            "wheeled robots (agents.model: unicycle)",
            value="rgb_array",
        )
    from coopsim.render import gl as glmod

    return glmod.configure(gl)


class LiveView:
    """Offscreen frames of a live Simulation (module docstring).

    view   coopsim.render options: quality, width, height, camera, overlays, scale
    """

    def __init__(self, sim, backend: str, **view):
        from coopsim.render.options import options

        self.sim, self.backend = sim, backend
        self.opts = options(**view)
        self._scene = None

    def frame(self) -> np.ndarray:
        """(H, W, 3) uint8: the robots now, with the overlays."""
        from coopsim.render import text as rtext
        from coopsim.render.camera import ROBOT_RADIUS, camera_path, mjv_camera
        from coopsim.render.data import Sampler
        from coopsim.render.frames import TRAIL_SEGMENTS

        run = self._run()
        if self._scene is None:
            self._scene = self._open(run)
        scene, opts = self._scene, self.opts
        p = scene.params
        fs = Sampler(run, p.wheel_radius, p.track / 2, TRAIL_SEGMENTS[opts.quality]).at(run.t_end)
        xy = fs.poses[None, :, :2] * run.scale
        extra = None if fs.centre is None else fs.centre[None, :2] * run.scale
        path = camera_path(
            opts.camera,
            xy,
            fovy=float(scene.model.vis.global_.fovy),
            aspect=opts.width / opts.height,
            fps=opts.fps,
            footprint=ROBOT_RADIUS,
            extra=extra,
        )
        img = scene.draw(fs, mjv_camera(path, 0)).copy()
        if "labels" in opts.overlays:
            for j, (x, y) in enumerate(scene.label_pixels(fs)):
                rtext.draw_label(img, str(j + 1), x, y, scene.colors[j])
        if "text" in opts.overlays:
            rtext.draw_line(img, rtext.status_line(run, fs))
        return img

    def close(self) -> None:
        if self._scene is not None:
            self._scene.close()
            self._scene = None

    def _open(self, run):
        from coopsim.render.scene import RunScene

        p0 = run.poses[0]
        spread = np.ptp(p0[:, :2], axis=0) + 1.0
        shift = np.array([spread[0], spread[1], 0.0])
        padded = np.stack([p0, p0 + shift, p0 - shift])  # the floor's extent only
        tab = self.sim.built.reference_table
        ref = None if tab is None else self._reference_poses(tab.t)
        scene_run = dataclasses.replace(run, poses=padded, t=np.arange(3) * run.dt, ref_pose=ref)
        o = self.opts
        return RunScene(
            scene_run,
            backend=self.backend,
            width=o.width,
            height=o.height,
            quality=o.quality,
            overlays=o.overlays,
        )

    def _reference_poses(self, s: np.ndarray) -> np.ndarray | None:
        built = self.sim.built
        if built.reference_table is None or built.reference_table.pose is None:
            return None
        return built.reference_at(np.asarray(s, dtype=float))["pose"]

    def _run(self):
        """The record so far as the renderer's SavedRun (coopsim.render.data.load_run's
        fields, from the live simulation instead of an output folder)."""
        from coopsim.analysis.metrics import formation_error
        from coopsim.render.data import SavedRun, channel_label

        sim = self.sim
        built, scn = sim.built, sim.scenario
        arrays = sim.trajectory()
        poses = arrays["state"]
        ok = np.isfinite(poses).all(axis=(1, 2))
        k = int(np.argmin(ok)) if not ok.all() else len(poses)  # the finite prefix
        poses = poses[: max(k, 1)]
        out = sim.outcome
        return SavedRun(
            out_dir=Path("."),
            name=scn.name,
            mode=sim.mode,
            status="?" if out is None else out.status,
            problem=scn.problem,
            dt=built.dt,
            t=arrays["t"][: len(poses)],
            poses=poses,
            graph=arrays["graph"][: len(poses) - 1].astype(int),
            formation=built.formation,
            ref_pose=self._reference_poses(arrays["s"][: len(poses)]),
            formation_error=formation_error(poses, built.formation),
            delay=float(scn.comms.delay),
            channel=channel_label(scn.comms),
            scale=float(self.opts.scale or scn.physics.scale),
            robot=scn.robot.model_dump(exclude={"drive"}, exclude_none=True),
            edge_sets=[g.edge_arrays()[:2] for g in built.graphs],
            node_offset=built.n_nodes - built.m,
            proximity=built.topology if scn.proximity is not None else None,
            n_graphs=len(built.graphs),
        )

"""One run's MuJoCo world, posed from the trajectory, with the overlays as user geoms.

The world is the one dynamic runs simulate (:func:`coopsim.physics.world.build_world`,
built with ``collide_robots=False``: robots of a kinematic run may overlap at small
scales). For each frame every robot's free joint is set from its pose (x, y times
``scale``, z = wheel radius, yaw theta), its wheels are turned by the angle they would
have rolled, the ghost markers are moved, then ``mj_forward``. Kinematic and dynamic
runs therefore look alike, and any finished run can be re-rendered without simulating.

Overlays (``OVERLAYS``), drawn into ``renderer.scene`` after ``update_scene``:
  trails      each robot's path so far, a line in its own colour (the robot's plates
              are tinted the same colour)
  formation   the ghost markers (the world's ``ghost{j}`` mocap bodies): where each robot
              should be, the offsets minus their mean placed around the current centroid
              (Problem 1, eq. 57) or around the desired centre (tracking, eqs. 60-62)
  trajectory  the desired trajectory of the centre and a marker at the desired centre now
              (tracking runs)
  edges       the communication links active at that instant, arrows from sender to
              receiver, coloured by the active graph (white G1, pink G2, ...); the
              virtual agent's links start at the desired centre in tracking runs and are
              not drawn otherwise (Problem 1's virtual agent has no position)
  text        drawn on the image afterwards (:mod:`coopsim.render.text`)
  labels      each robot's number above it, in its colour, drawn on the image afterwards
              at the pixel :meth:`RunScene.label_pixels` projects it to

Robot j has the colour ``coopsim.constants.robot_colors(m)[j - 1]`` here as in the plots.
"""

from __future__ import annotations

import itertools
import math

import mujoco
import numpy as np

from coopsim.physics import names
from coopsim.physics.robot import RobotParams
from coopsim.physics.world import build_world
from coopsim.render import gl
from coopsim.render.camera import ROBOT_RADIUS
from coopsim.render.data import FrameState, SavedRun, robot_colors
from coopsim.render.options import OVERLAYS

BODY_MATERIAL = "body"  # the robot's plates in models/diffdrive/robot.xml
# the plates' colour is TINT * the robot's colour, nearly matte: seen from above under the
# headlight, brighter or shinier plates saturate to white and the colours are lost
TINT, TINT_SPECULAR = 0.65, 0.05
TRAIL_Z = 0.002  # m above the floor
TRAIL_PX = 2.0  # line width in pixels
FLOOR_MARGIN = 1.0  # m of floor beyond everything the run visits
MAX_FLOOR = 500.0  # m, half extent at most (a diverged run flies off to 1e6 units)
PREVIEW_SLICES, PREVIEW_STACKS = 12, 6  # tessellation of round shapes (MuJoCo: 28, 16)
FINAL_SAMPLES = 4  # multisampling
FINAL_SHADOW_MAP = 2048  # px (MuJoCo's 4096 costs 10 % more in software for no visible gain)
# preview floor: a plain colour with grid lines instead of the checker texture (texture
# sampling is about a third of a software-rendered frame)
PREVIEW_FLOOR = np.array([0.15, 0.25, 0.35, 1.0])
GRID_COLOR = np.array([0.45, 0.55, 0.65, 1.0], dtype=np.float32)
GRID_STEP = 0.25  # m, doubled until at most GRID_LINES lines per direction
GRID_LINES = 60
PATH_SEGMENTS = 400  # the desired trajectory is decimated to this many lines
EDGE_Z = 0.19  # m: arrows fly just above the robots' lidars
LABEL_Z = 0.20  # m: the height over the hull's centre that a robot's label stands on
HULL_X = -0.032  # m: the hull's centre behind the axle midpoint (models/diffdrive/robot.xml)
EDGE_PX = 3.0  # arrow shaft diameter in pixels (converted to metres at the lookat)
# MuJoCo (4.0.1) draws an mjGEOM_ARROW half as long as the size mjv_connector sets
# (tests/test_render.py checks the tip lands on the receiver, so a change shows up).
ARROW_LENGTH_FIX = 2.0
GRAPH_COLORS = np.array(  # G1, G2, ... (a proximity graph uses the first)
    [[1.0, 1.0, 1.0, 0.9], [1.0, 0.25, 0.7, 0.9], [0.5, 1.0, 0.5, 0.9], [0.5, 0.9, 1.0, 0.9]],
    dtype=np.float32,
)
VIRTUAL_COLOR = np.array([1.0, 0.45, 0.0, 0.9], dtype=np.float32)
PATH_COLOR = np.array([1.0, 0.45, 0.0, 1.0], dtype=np.float32)
PATH_Z = 2 * TRAIL_Z  # the desired trajectory lies over the trails
PATH_PX = 3.0
_LINE = int(mujoco.mjtGeom.mjGEOM_LINE)
_ARROW = int(mujoco.mjtGeom.mjGEOM_ARROW)
_SPHERE = int(mujoco.mjtGeom.mjGEOM_SPHERE)
_EYE = np.eye(3).ravel()
_ZERO3 = np.zeros(3)


def floor_half(run: SavedRun, scale: float) -> np.ndarray:
    """Half extents (m) of a floor, centred as build_world centres it, under every pose,
    with a margin of the group's widest span (at least FLOOR_MARGIN): the follow camera
    frames the group, so a group that ends at the floor's edge would show the edge."""
    pts0 = run.poses[0, :, :2] * scale
    centre = (pts0.min(axis=0) + pts0.max(axis=0)) / 2
    xy = run.poses[..., :2] * scale
    margin = max(FLOOR_MARGIN, float((xy.max(axis=1) - xy.min(axis=1)).max()))
    allpts = xy.reshape(-1, 2)
    if run.ref_pose is not None:
        allpts = np.vstack([allpts, run.ref_pose[:, :2] * scale])
    return np.minimum(np.abs(allpts - centre).max(axis=0) + margin, MAX_FLOOR)


class RunScene:
    """A run's world and offscreen renderer; :meth:`draw` renders one FrameState."""

    def __init__(
        self,
        run: SavedRun,
        *,
        backend: str,
        width: int,
        height: int,
        quality: str = "preview",
        overlays=OVERLAYS,
    ):
        self.run = run
        self.overlays = frozenset(overlays)
        self.params = RobotParams.from_mapping(run.robot)
        self.scale = run.scale
        markers = "formation" in self.overlays and run.formation is not None
        self.world = build_world(
            run.poses[0],
            self.params,
            run.scale,
            floor_size=floor_half(run, run.scale),
            markers=markers,
            collide_robots=False,
        )
        model = self.model = self.world.model
        self.handles = self.world.handles
        self.colors = robot_colors(run.m)
        self._tint(model)
        q = model.vis.quality
        self._grid = None
        if quality == "preview":  # coarser round shapes (read when the context is made)
            q.offsamples, q.numslices, q.numstacks = 0, PREVIEW_SLICES, PREVIEW_STACKS
            self._grid = self._plain_floor(model)
        else:
            q.offsamples, q.shadowsize = FINAL_SAMPLES, FINAL_SHADOW_MAP
        self.data = mujoco.MjData(model)
        self._wheel_qpos = np.array(
            [
                [
                    model.joint(names.robot_name(j, w)).qposadr[0]
                    for w in (names.LEFT_WHEEL, names.RIGHT_WHEEL)
                ]
                for j in range(1, run.m + 1)
            ]
        )
        self.renderer = gl.open_renderer(model, width, height, backend)
        flags = self.renderer.scene.flags
        fancy = quality == "final"
        flags[mujoco.mjtRndFlag.mjRND_SHADOW] = fancy
        flags[mujoco.mjtRndFlag.mjRND_REFLECTION] = fancy
        flags[mujoco.mjtRndFlag.mjRND_SKYBOX] = fancy  # the views look down at the floor
        self.width, self.height = width, height
        self._path = self._decimated_path()
        self._rgba = np.column_stack([self.colors, np.ones(run.m)]).astype(np.float32)

    def _tint(self, model) -> None:
        """Give each robot's plates its own colour (robot.xml's plates are grey)."""
        for j in range(1, self.run.m + 1):
            try:
                mat = model.material(names.robot_name(j, BODY_MATERIAL)).id
            except KeyError:
                return
            model.mat_rgba[mat, :3] = TINT * self.colors[j - 1]
            model.mat_specular[mat] = TINT_SPECULAR

    def _plain_floor(self, model) -> list[tuple[np.ndarray, np.ndarray]]:
        """Untexture the floor; return the grid lines (from, to) to draw over it."""
        fid = model.geom(names.FLOOR).id
        model.geom_matid[fid] = -1
        model.geom_rgba[fid] = PREVIEW_FLOOR
        centre, half = model.geom_pos[fid, :2], model.geom_size[fid, :2]
        step = GRID_STEP
        while (2 * half / step).max() > GRID_LINES:
            step *= 2
        lo, hi = centre - half, centre + half
        lines = []
        for axis in (0, 1):
            for v in np.arange(math.ceil(lo[axis] / step), math.floor(hi[axis] / step) + 1) * step:
                a, b = np.array([*lo, 0.0005]), np.array([*hi, 0.0005])
                a[axis] = b[axis] = v
                lines.append((a, b))
        return lines

    def _decimated_path(self) -> np.ndarray | None:
        ref = self.run.ref_pose
        if ref is None or "trajectory" not in self.overlays:
            return None
        idx = np.unique(np.linspace(0, len(ref) - 1, PATH_SEGMENTS + 1).round().astype(int))
        pts = ref[idx, :2] * self.scale
        return np.column_stack([pts, np.full(len(pts), PATH_Z)])

    def close(self) -> None:
        self.renderer.close()

    def project(self, xyz: np.ndarray) -> np.ndarray:
        """Pixels (N, 2) (x right, y down, from the top-left corner) of world points
        (N, 3) in metres, through the camera of the last :meth:`draw` (MuJoCo's GL
        camera: position, forward and up vectors, the frustum at the near plane; the
        horizontal half-extent is the vertical one times the aspect ratio, as mjr_render
        sets it). Points behind the camera are NaN."""
        cam = self.renderer.scene.camera[0]  # mono rendering: both eyes are the same
        pos, fwd, up = (np.asarray(v, dtype=float) for v in (cam.pos, cam.forward, cam.up))
        right = np.cross(fwd, up)
        d = np.atleast_2d(xyz) - pos
        depth = d @ fwd
        with np.errstate(divide="ignore", invalid="ignore"):
            scale = np.where(depth > cam.frustum_near, cam.frustum_near / depth, np.nan)
        half_h = (cam.frustum_top - cam.frustum_bottom) / 2
        mid_h = (cam.frustum_top + cam.frustum_bottom) / 2
        half_w = half_h * self.width / self.height
        xn = (d @ right * scale - cam.frustum_center) / half_w
        yn = (d @ up * scale - mid_h) / half_h
        return np.column_stack([(xn + 1) / 2 * self.width, (1 - yn) / 2 * self.height])

    def label_pixels(self, fs: FrameState) -> np.ndarray:
        """(m, 2) pixels where the robots' labels stand (the bottom centre of each label):
        over each robot's hull, lifted by the robot's radius on screen so that the label
        does not cover it. After :meth:`draw` (its camera)."""
        th = fs.poses[:, 2]
        xy = fs.poses[:, :2] * self.scale + HULL_X * np.column_stack([np.cos(th), np.sin(th)])
        centre = np.column_stack([xy, np.full(len(xy), LABEL_Z)])
        up = np.asarray(self.renderer.scene.camera[0].up, dtype=float)
        c, top = self.project(centre), self.project(centre + ROBOT_RADIUS * up)
        lift = np.hypot(*(top - c).T)
        return c - np.column_stack([np.zeros(len(c)), lift])

    # ------------------------------------------------------------------ per frame
    def pose(self, fs: FrameState) -> None:
        """Place the robots (and ghosts) of ``fs`` and run mj_forward."""
        d, h, s = self.data, self.handles, self.scale
        qa = h.free_qpos
        half = fs.poses[:, 2] / 2
        d.qpos[qa] = fs.poses[:, 0] * s
        d.qpos[qa + 1] = fs.poses[:, 1] * s
        d.qpos[qa + 2] = self.params.wheel_radius
        d.qpos[qa + 3] = np.cos(half)
        d.qpos[qa + 4] = 0.0
        d.qpos[qa + 5] = 0.0
        d.qpos[qa + 6] = np.sin(half)
        d.qpos[self._wheel_qpos] = fs.wheels
        if h.ghost_mocap is not None and fs.ghosts is not None:
            g = fs.ghosts
            d.mocap_pos[h.ghost_mocap, 0] = g[:, 0] * s
            d.mocap_pos[h.ghost_mocap, 1] = g[:, 1] * s
            d.mocap_quat[h.ghost_mocap] = np.column_stack(
                [np.cos(g[:, 2] / 2), np.zeros(len(g)), np.zeros(len(g)), np.sin(g[:, 2] / 2)]
            )
        mujoco.mj_forward(self.model, d)

    def draw(self, fs: FrameState, camera, out: np.ndarray | None = None) -> np.ndarray:
        """Render ``fs`` seen by ``camera`` (an MjvCamera) into an (H, W, 3) uint8 image."""
        self.pose(fs)
        r = self.renderer
        r.update_scene(self.data, camera)
        mpp = 2 * camera.distance * math.tan(math.radians(self.model.vis.global_.fovy) / 2)
        mpp /= self.height  # metres per pixel at the lookat
        if self._grid is not None:
            for a, b in self._grid:
                self._segment(a, b, GRID_COLOR, 1.0)
        if "trails" in self.overlays:
            for j, pts in enumerate(fs.trail):
                xyz = np.column_stack([pts * self.scale, np.full(len(pts), TRAIL_Z)])
                self._lines(xyz, self._rgba[j], TRAIL_PX)
        if "trajectory" in self.overlays and self._path is not None:
            self._lines(self._path, PATH_COLOR, PATH_PX)
            if fs.centre is not None:
                c = np.array([fs.centre[0] * self.scale, fs.centre[1] * self.scale, PATH_Z])
                self._geom(_SPHERE, np.full(3, 5 * mpp), c, PATH_COLOR)
        if "edges" in self.overlays:
            self._edges(fs, 0.5 * EDGE_PX * mpp)  # mjv_connector's width is the radius
        return r.render(out=out)

    # ------------------------------------------------------------------ user geoms
    def _next(self):
        scn = self.renderer.scene
        if scn.ngeom >= scn.maxgeom:
            return None
        g = scn.geoms[scn.ngeom]
        scn.ngeom += 1
        return g

    def _geom(self, kind: int, size, pos, rgba) -> None:
        g = self._next()
        if g is not None:
            mujoco.mjv_initGeom(g, kind, size, pos, _EYE, rgba)
            g.emission = 0.6
            g.castshadow = 0

    def _segment(self, a, b, rgba, px: float) -> None:
        g = self._next()
        if g is not None:
            mujoco.mjv_initGeom(g, _LINE, _ZERO3, _ZERO3, _EYE, rgba)
            mujoco.mjv_connector(g, _LINE, px, a, b)

    def _lines(self, xyz: np.ndarray, rgba: np.ndarray, px: float) -> None:
        for a, b in itertools.pairwise(xyz):
            g = self._next()
            if g is None:
                return
            mujoco.mjv_initGeom(g, _LINE, _ZERO3, _ZERO3, _EYE, rgba)
            mujoco.mjv_connector(g, _LINE, px, a, b)

    def _edges(self, fs: FrameState, width: float) -> None:
        src, dst = fs.edges
        if len(src) == 0:
            return
        off = self.run.node_offset
        xy = fs.poses[:, :2] * self.scale
        if off:
            if fs.centre is None:  # Problem 1's virtual agent has no position: omit
                keep = src != 0
                src, dst = src[keep], dst[keep]
                start = xy[src - off] if len(src) else np.zeros((0, 2))
            else:
                nodes = np.vstack([fs.centre[None, :2] * self.scale, xy])
                start = nodes[src]
            end = xy[dst - off]
        else:
            start, end = xy[src], xy[dst]
        color = GRAPH_COLORS[fs.graph % len(GRAPH_COLORS)] if fs.graph >= 0 else GRAPH_COLORS[0]
        vec = end - start
        length = np.hypot(vec[:, 0], vec[:, 1])
        ok = length > 1e-9
        u = np.zeros_like(vec)
        u[ok] = vec[ok] / length[ok, None]
        side = np.column_stack([u[:, 1], -u[:, 0]]) * (1.5 * width)  # a pair sits side by side
        trim = np.minimum(0.25 * length, 0.5 * ROBOT_RADIUS)
        # the arrows' ends as float64 (k, 3) rows, passed to MuJoCo as they are: a list would
        # be converted inside the call, where a Ctrl-C arriving then comes out as a TypeError
        a = np.full((len(vec), 3), EDGE_Z)
        b = a.copy()
        a[:, :2] = start + u * trim[:, None] + side
        b[:, :2] = end - u * trim[:, None] + side
        virtual = (src == 0) if off else np.zeros(len(src), bool)
        for k in np.flatnonzero(ok):
            g = self._next()
            if g is None:
                return
            rgba = VIRTUAL_COLOR if virtual[k] else color
            mujoco.mjv_initGeom(g, _ARROW, _ZERO3, _ZERO3, _EYE, rgba)
            mujoco.mjv_connector(g, _ARROW, width, a[k], b[k])
            g.size[2] *= ARROW_LENGTH_FIX
            g.emission = 0.2
            g.castshadow = 0  # thin shadows only alias

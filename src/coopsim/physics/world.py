"""Build the MuJoCo world: a floor, m attached robots, visual markers, cameras.

Poses come in scenario units and are converted with ``scale`` (metres per scenario unit,
see :mod:`coopsim.physics.plant` for why a scenario may run at a physical size). Robot j
(1-based) is a copy of ``models/diffdrive/robot.xml`` attached under the namescope
``robot{j}``; its attachment frame carries the free joint and sits exactly at the axle
midpoint, so the free joint's position is the point (x_j, y_j) of eq. (56).
"""

from __future__ import annotations

import itertools
import math
from collections.abc import Sequence
from dataclasses import dataclass

import mujoco
import numpy as np

from coopsim.errors import ConfigError
from coopsim.physics import names
from coopsim.physics.robot import RobotParams, import_mjcf, robot_mjcf

DEFAULT_PHYSICS_STEP = 0.002  # s; the contacts and the wheel servo are stable well above
FLOOR_MARGIN = 1.0  # m of floor beyond the outermost pose / path point
MAX_PATH_SEGMENTS = 400  # the desired-trajectory polyline is decimated to this many
FOOTPRINT = (0.14, 0.178)  # m, length and width of the default robot (for messages)
CLEARANCE = 0.25  # m between axle points: two default robots never touch, any headings


@dataclass(frozen=True)
class World:
    """A compiled world. ``xml`` reproduces ``model`` exactly (``MjModel.from_xml_string``)."""

    model: mujoco.MjModel
    xml: str
    handles: names.RobotHandles
    scale: float
    params: RobotParams
    initial_poses: np.ndarray  # (m, 3), scenario units and rad

    @property
    def m(self) -> int:
        return self.handles.m


def build_world(
    initial_poses,
    params: RobotParams | None = None,
    scale: float = 1.0,
    *,
    floor_size: float | Sequence[float] | None = None,
    markers: bool = True,
    path=None,
    physics_step: float = DEFAULT_PHYSICS_STEP,
    collide_robots: bool = True,
    draw_path: bool = True,
) -> World:
    """Compile a world with one robot per row of ``initial_poses`` (m, 3): x, y, theta.

    scale         metres per scenario unit (positions are multiplied by it).
    floor_size    half extents (sx, sy) in metres of the visible floor (a scalar for a
                  square); default: covers the poses and ``path`` plus a margin. The
                  plane collides everywhere, the size is only what is drawn.
    markers       add one translucent visual-only mocap marker ``ghost{j}`` per robot.
    path          optional (k, 2) polyline of the desired trajectory in scenario units,
                  drawn as thin visual-only capsules.
    physics_step  MuJoCo timestep in s.
    collide_robots  robots collide with each other (the paper's laws do not avoid
                  collisions); False keeps only robot-floor contacts.
    draw_path     False: ``path`` still sizes the floor and the cameras, but no capsules
                  are added. The physics is the same (the capsules never collide), and
                  worlds whose paths differ get models of one layout (same ngeom), which
                  is what :mod:`coopsim.physics.batch` steps together.
    """
    params = RobotParams() if params is None else params
    poses = _check_poses(initial_poses)
    scale = _positive("physics.scale", scale, "metres per scenario unit")
    physics_step = _positive("physics.timestep", physics_step, "seconds")
    xy = poses[:, :2] * scale
    pts = xy if path is None else np.vstack([xy, _check_path(path) * scale])
    lo, hi = pts.min(axis=0), pts.max(axis=0)
    center = (lo + hi) / 2
    half = _floor_half(floor_size, (hi - lo) / 2 + FLOOR_MARGIN)

    mjcf = import_mjcf()
    arena = _arena(mjcf, center, half, physics_step)
    for j, (x, y, th) in enumerate(zip(xy[:, 0], xy[:, 1], poses[:, 2], strict=True), 1):
        # a fresh parse per robot (~35 ms; a deepcopy of a parsed tree costs as much)
        robot = robot_mjcf(params, model=names.robot_prefix(j))
        chassis = robot.find("body", names.CHASSIS)
        chassis.find("joint", names.ROOT_JOINT).remove()
        if not collide_robots:
            # contype 2 / conaffinity 1: touches the floor (1/1), never another robot.
            robot.find("default", names.ROBOT_CLASS).geom.contype = 2
        frame = arena.worldbody.attach(robot)
        frame.pos = [x, y, params.wheel_radius]
        frame.quat = [math.cos(th / 2), 0.0, 0.0, math.sin(th / 2)]
        frame.add("freejoint")
        chassis.pos = [0.0, 0.0, 0.0]  # the frame origin is the axle midpoint
    if markers:
        for j, (x, y, th) in enumerate(zip(xy[:, 0], xy[:, 1], poses[:, 2], strict=True), 1):
            _ghost(arena, j, x, y, th)
    if path is not None and draw_path:
        _polyline(arena, _check_path(path) * scale, width=max(0.002, 0.004 * max(half) / 5))
    xml = arena.to_xml_string()
    model = mujoco.MjModel.from_xml_string(xml, arena.get_assets())
    handles = names.lookup_handles(model, poses.shape[0], ghosts=markers)
    if collide_robots:
        _check_overlap(model, handles, scale)
    poses.setflags(write=False)
    return World(model, xml, handles, scale, params, poses)


def _arena(mjcf, center, half, physics_step):
    arena = mjcf.RootElement(model="coopsim")
    arena.compiler.angle = "radian"
    arena.option.timestep = physics_step
    arena.option.integrator = "implicitfast"
    arena.option.cone = "elliptic"
    extent = float(np.hypot(*half))
    arena.statistic.center = [center[0], center[1], 0.0]
    arena.statistic.extent = 2 * extent
    arena.visual.headlight.diffuse = [0.6, 0.6, 0.6]
    arena.visual.headlight.ambient = [0.3, 0.3, 0.3]
    arena.visual.headlight.specular = [0.0, 0.0, 0.0]
    view = arena.visual.get_children("global")  # "global" is a Python keyword
    view.azimuth, view.elevation = 120, -40
    view.offwidth, view.offheight = 1920, 1080
    arena.asset.add(
        "texture", type="skybox", builtin="gradient", rgb1=[0.3, 0.5, 0.7], rgb2=[0, 0, 0],
        width=512, height=3072,
    )  # fmt: skip
    grid = arena.asset.add(
        "texture", name="grid", type="2d", builtin="checker", mark="edge",
        rgb1=[0.2, 0.3, 0.4], rgb2=[0.1, 0.2, 0.3], markrgb=[0.8, 0.8, 0.8],
        width=300, height=300,
    )  # fmt: skip
    mat = arena.asset.add(
        "material", name="grid", texture=grid, texuniform=True, texrepeat=[4, 4],
        reflectance=0.1,
    )  # fmt: skip
    wb = arena.worldbody
    wb.add("geom", name=names.FLOOR, type="plane", size=[half[0], half[1], 0.05],
           pos=[center[0], center[1], 0.0], material=mat)  # fmt: skip
    wb.add("light", pos=[center[0], center[1], 3.0 + extent], dir=[0, 0, -1],
           directional=True, diffuse=[0.5, 0.5, 0.5])  # fmt: skip
    fovy = 45.0
    height = 1.1 * max(half) / math.tan(math.radians(fovy) / 2)
    wb.add("camera", name=names.TOP_CAMERA, pos=[center[0], center[1], height],
           quat=[1, 0, 0, 0], fovy=fovy)  # fmt: skip
    # Follows the centre of mass of everything that moves (the robots: markers are
    # massless) from behind and above; useful for a group that travels.
    wb.add("camera", name=names.FOLLOW_CAMERA, mode="trackcom", fovy=fovy,
           pos=[center[0], center[1] - 1.2 * extent, 0.9 * extent],
           xyaxes=[1, 0, 0, 0, 0.6, 0.8])  # fmt: skip
    return arena


def _ghost(arena, j, x, y, th):
    body = arena.worldbody.add(
        "body", name=names.ghost_body(j), mocap=True, pos=[x, y, 0.0],
        quat=[math.cos(th / 2), 0.0, 0.0, math.sin(th / 2)],
    )  # fmt: skip
    visual = {"contype": 0, "conaffinity": 0, "group": 1, "mass": 0}
    body.add("geom", type="cylinder", size=[0.09, 0.002], pos=[-0.032, 0, 0.002],
             rgba=[0.2, 0.8, 0.3, 0.35], **visual)  # fmt: skip
    body.add("geom", type="box", size=[0.03, 0.008, 0.003], pos=[0.04, 0, 0.004],
             rgba=[0.2, 0.8, 0.3, 0.6], **visual)  # fmt: skip


def _polyline(arena, pts, width):
    if len(pts) > MAX_PATH_SEGMENTS + 1:
        pts = pts[np.linspace(0, len(pts) - 1, MAX_PATH_SEGMENTS + 1).round().astype(int)]
    z = 0.001
    for k, (a, b) in enumerate(itertools.pairwise(pts)):
        if np.allclose(a, b):
            continue
        arena.worldbody.add(
            "geom", name=names.path_segment(k), type="capsule", size=[width],
            fromto=[a[0], a[1], z, b[0], b[1], z], contype=0, conaffinity=0, group=1,
            rgba=[0.9, 0.6, 0.1, 0.8],
        )  # fmt: skip


def _check_poses(initial_poses) -> np.ndarray:
    poses = np.array(initial_poses, dtype=float)
    if poses.ndim != 2 or poses.shape[1] != 3 or poses.shape[0] < 1:
        raise ConfigError(
            "agents.initial_poses", "expected an (m, 3) array of x, y, theta with m >= 1",
            value=poses.shape, hint="one row per robot",
        )  # fmt: skip
    if not np.isfinite(poses).all():
        raise ConfigError("agents.initial_poses", "must be finite numbers")
    return poses


def _check_path(path) -> np.ndarray:
    pts = np.asarray(path, dtype=float)
    if pts.ndim != 2 or pts.shape[1] < 2 or pts.shape[0] < 2 or not np.isfinite(pts).all():
        raise ConfigError(
            "path", "expected a (k, 2) array of finite points with k >= 2", value=pts.shape
        )
    return pts[:, :2]


def _check_overlap(model: mujoco.MjModel, handles: names.RobotHandles, scale: float) -> None:
    """Refuse initial poses whose robot bodies interpenetrate (found by MuJoCo itself).

    The error names the pair by its rows of ``agents.initial_poses`` (0-based, as the
    scenario's list; robots are numbered from 1) and says how to fix it in CLI terms.
    """
    data = mujoco.MjData(model)
    mujoco.mj_forward(model, data)
    robot_of_body = np.full(model.nbody, -1)
    robot_of_body[handles.free_body] = np.arange(handles.m)
    owner = robot_of_body[model.body_rootid[model.geom_bodyid]]
    pairs = [
        (int(owner[c.geom1]), int(owner[c.geom2]))
        for c in (data.contact[: data.ncon] if data.ncon else ())
    ]
    pairs = sorted({(min(a, b), max(a, b)) for a, b in pairs if a >= 0 and b >= 0 and a != b})
    if not pairs:
        return
    xy = data.xpos[handles.free_body, :2]  # m
    gap = np.linalg.norm(xy[:, None] - xy[None], axis=-1)
    ghosts = "or let robots pass through each other: --set physics.collide_robots=false"
    same = [(i, j) for i, j in pairs if not gap[i, j] > 0]
    if same:
        i, j = same[0]
        raise ConfigError(
            f"agents.initial_poses[{i}] and [{j}]",
            f"robots {i + 1} and {j + 1} start on the same point, so no physics.scale "
            "separates them",
            value=[float(v) for v in xy[j] / scale],
            hint=f"move one of them ({CLEARANCE / scale:g} units apart at "
            f"physics.scale={scale:g} is enough for any headings), {ghosts}",
        )
    i, j = pairs[0]
    closest = gap[np.triu_indices(handles.m, 1)].min()
    enough = scale * CLEARANCE / closest  # every pair CLEARANCE apart or more
    suggestion = f"set physics.scale >= {_round_up(enough)}" if math.isfinite(enough) else ""
    raise ConfigError(
        f"agents.initial_poses[{i}] and [{j}]",
        f"robots {i + 1} and {j + 1} overlap at their initial poses with "
        f"physics.scale={scale:g} (a robot is {FOOTPRINT[0]} m long and "
        f"{FOOTPRINT[1]} m wide)",
        hint=f"spread the poses{' or ' + suggestion if suggestion else ''}, {ghosts}",
    )


def _round_up(x: float) -> str:
    """``x`` rounded up to two significant digits, as text."""
    digits = 1 - math.floor(math.log10(x))
    return f"{math.ceil(x * 10**digits) / 10**digits:g}"


def _floor_half(floor_size, auto) -> np.ndarray:
    if floor_size is None:
        return np.maximum(auto, FLOOR_MARGIN)
    half = np.broadcast_to(np.asarray(floor_size, dtype=float), (2,)).copy()
    if not np.isfinite(half).all() or (half <= 0).any():
        raise ConfigError("physics.floor_size", "must be > 0 metres", value=floor_size)
    return half


def _positive(field: str, value, unit: str) -> float:
    if isinstance(value, bool) or not isinstance(value, int | float) or not value > 0:
        raise ConfigError(field, f"must be a positive number of {unit}", value=value)
    if not math.isfinite(value):
        raise ConfigError(field, f"must be a finite number of {unit}", value=value)
    return float(value)

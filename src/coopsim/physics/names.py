"""Every MJCF name coopsim uses, and the integer handles looked up from them once.

Robots are ``robot1`` .. ``robot{m}`` (1-based, as in the paper and the scenario files);
each robot's elements live under its prefix (``robot3/left_wheel``) because the world
attaches copies of ``models/diffdrive/robot.xml`` with ``dm_control.mjcf``. The hot loop
never looks a name up: :func:`lookup_handles` turns the names into small index arrays
right after compilation.

This module imports numpy only; it takes the compiled ``mujoco.MjModel`` as an argument.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

# Names inside models/diffdrive/robot.xml (the robot's own namescope).
CHASSIS = "chassis"
ROOT_JOINT = "root"  # the chassis free joint in the standalone model
LEFT_WHEEL = "left_wheel"  # body and hinge joint
RIGHT_WHEEL = "right_wheel"
LEFT_MOTOR = "left_motor"
RIGHT_MOTOR = "right_motor"
LEFT_TYRE = "left_tyre"  # the wheels' collision geoms (friction faults)
RIGHT_TYRE = "right_tyre"
AXLE_SITE = "axle"  # midpoint of the wheel axle: the point (x_j, y_j) of eq. (56)
CASTER_REAR = "caster_rear"  # the rear ball caster's geom (the torque drive's drag model)
ROBOT_CLASS = "diffdrive"  # the robot's top default class

# Names the world builder adds.
FLOOR = "floor"
TOP_CAMERA = "top"
FOLLOW_CAMERA = "follow"
PATH_PREFIX = "path"


def robot_prefix(j: int) -> str:
    """Namescope of robot ``j`` (1-based): ``robot3``."""
    if j < 1:
        raise ValueError(f"robots are numbered from 1 (got {j})")
    return f"robot{j}"


def robot_name(j: int, element: str) -> str:
    """Full MuJoCo name of ``element`` in robot ``j``: ``robot_name(3, "chassis")``."""
    return f"{robot_prefix(j)}/{element}"


def frame_body(j: int) -> str:
    """The attachment frame of robot ``j``; it carries the free joint in a world."""
    return f"{robot_prefix(j)}/"


def ghost_body(j: int) -> str:
    """Mocap marker that shows where robot ``j`` should be (visual only)."""
    return f"ghost{j}"


def path_segment(k: int) -> str:
    """The ``k``-th capsule of the desired-trajectory polyline (0-based)."""
    return f"{PATH_PREFIX}{k}"


@dataclass(frozen=True)
class RobotHandles:
    """Integer indices into the compiled model, one entry per robot (shape ``(m,)``).

    ``free_qpos``/``free_qvel`` are the first qpos/qvel addresses of each robot's free
    joint (7 and 6 entries follow: x y z qw qx qy qz and vx vy vz wx wy wz, the linear
    velocity of the axle point in the world frame, the angular one in the chassis frame).
    ``ghost_mocap`` is the mocap index of each ghost marker, or None without markers.
    """

    free_qpos: np.ndarray
    free_qvel: np.ndarray
    left_qvel: np.ndarray
    right_qvel: np.ndarray
    left_act: np.ndarray
    right_act: np.ndarray
    axle_site: np.ndarray
    chassis_body: np.ndarray
    free_body: np.ndarray
    ghost_mocap: np.ndarray | None = None

    @property
    def m(self) -> int:
        return int(self.free_qpos.shape[0])


_MJJNT_FREE = 0  # mujoco.mjtJoint.mjJNT_FREE; names.py stays free of the mujoco import


def _id(model, kind: str, name: str) -> int:
    """Id of the ``kind`` ("body", "joint", ...) called ``name``, via MjModel's accessors."""
    try:
        return int(getattr(model, kind)(name).id)
    except KeyError:
        raise KeyError(f"no {kind} named {name!r} in the compiled model") from None


def lookup_handles(model, m: int, *, ghosts: bool) -> RobotHandles:
    """Look every robot's ids up once, after compilation (``model`` is a mujoco.MjModel)."""
    cols: dict[str, list[int]] = {k: [] for k in RobotHandles.__dataclass_fields__}
    for j in range(1, m + 1):
        fb = _id(model, "body", frame_body(j))
        jnt = int(model.body_jntadr[fb])
        if model.body_jntnum[fb] != 1 or model.jnt_type[jnt] != _MJJNT_FREE:
            raise KeyError(f"body {frame_body(j)!r} does not carry exactly one free joint")
        cols["free_body"].append(fb)
        cols["free_qpos"].append(int(model.jnt_qposadr[jnt]))
        cols["free_qvel"].append(int(model.jnt_dofadr[jnt]))
        for side, wheel in (("left", LEFT_WHEEL), ("right", RIGHT_WHEEL)):
            wj = _id(model, "joint", robot_name(j, wheel))
            cols[f"{side}_qvel"].append(int(model.jnt_dofadr[wj]))
        cols["left_act"].append(_id(model, "actuator", robot_name(j, LEFT_MOTOR)))
        cols["right_act"].append(_id(model, "actuator", robot_name(j, RIGHT_MOTOR)))
        cols["axle_site"].append(_id(model, "site", robot_name(j, AXLE_SITE)))
        cols["chassis_body"].append(_id(model, "body", robot_name(j, CHASSIS)))
        if ghosts:
            gb = _id(model, "body", ghost_body(j))
            cols["ghost_mocap"].append(int(model.body_mocapid[gb]))
    arrays = {}
    for k, v in cols.items():
        if k == "ghost_mocap" and not ghosts:
            continue
        a = np.asarray(v, dtype=np.intp)
        a.setflags(write=False)
        arrays[k] = a
    return RobotHandles(**arrays)

"""The differential-drive robot: its overridable parameters and its MJCF element tree.

``models/diffdrive/robot.xml`` is the single source of the geometry; its numbers and their
sources are in ``models/diffdrive/README.md``. A scenario overrides a few of them through
:class:`RobotParams`; :func:`robot_mjcf` loads the XML with ``dm_control.mjcf`` and edits
the attributes of the element tree (no string munging), so the model the world compiles
is always the XML plus the listed overrides.

Imports: the standard library at module level; dm_control only inside the functions that
build MJCF (so importing this module does not load mujoco).
"""

from __future__ import annotations

import math
import os
from dataclasses import dataclass, fields
from pathlib import Path

from coopsim.errors import ConfigError
from coopsim.physics import names

MODEL_DIR = Path(__file__).resolve().parents[3] / "models" / "diffdrive"
ROBOT_XML = MODEL_DIR / "robot.xml"
SCENE_XML = MODEL_DIR / "scene.xml"

# Nominal values authored in robot.xml (checked against the XML by the tests).
NOMINAL_WHEEL_RADIUS = 0.033  # m
NOMINAL_CHASSIS_MASS = 0.945  # kg
TYRE_WIDTH = 0.018  # m


@dataclass(frozen=True)
class RobotParams:
    """Physical parameters a scenario may override (SI units; defaults = robot.xml).

    wheel_radius       m        wheel radius r (TurtleBot3 Burger: 0.033)
    track              m        distance between the wheel contact points (Burger: 0.160)
    mass               kg       lumped chassis mass, wheels excluded (0.945; 1.002 in all)
    torque_limit       N m      wheel torque limit, the actuator forcerange (XL430: 1.4)
    wheel_speed_limit  rad/s    wheel-rate target limit (0.22 m/s / 0.033 m = 6.667)
    friction           -        wheel-floor sliding friction coefficient (rubber: 1.0)
    wheel_kv           N m s/rad  gain of the wheel-velocity servo, torque = kv (w_ref - w)
                                  (drive ``velocity_servo``)
    wheel_bandwidth    rad/s    bandwidth of the torque drive's wheel-rate feedback in
                                translation, kd = I * bandwidth (drive ``torque``;
                                coopsim.physics.drive)

    Changing ``mass`` scales the chassis inertia with it (same radii of gyration);
    changing ``wheel_radius`` scales the wheel's axial inertia with r**2 and keeps every
    chassis part at its height above the floor.
    """

    wheel_radius: float = NOMINAL_WHEEL_RADIUS
    track: float = 0.160
    mass: float = NOMINAL_CHASSIS_MASS
    torque_limit: float = 1.4
    wheel_speed_limit: float = 0.22 / NOMINAL_WHEEL_RADIUS
    friction: float = 1.0
    wheel_kv: float = 0.06
    wheel_bandwidth: float = 100.0

    def __post_init__(self) -> None:
        problems = []
        for f in fields(self):
            value = getattr(self, f.name)
            if isinstance(value, bool) or not isinstance(value, int | float):
                problems.append(f"robot.{f.name}: must be a number (got {value!r})")
            elif not math.isfinite(value) or value <= 0:
                problems.append(f"robot.{f.name}: must be > 0 (got {value!r})")
        if not problems and self.track <= TYRE_WIDTH:
            problems.append(
                f"robot.track: must exceed the tyre width {TYRE_WIDTH} m so the wheels do "
                f"not overlap (got {self.track!r})"
            )
        if problems:
            field = problems[0].split(":", 1)[0]
            raise ConfigError(
                field,
                "; ".join(p.split(": ", 1)[1] if i == 0 else p for i, p in enumerate(problems)),
                hint="robot parameters are SI units; see models/diffdrive/README.md",
            )

    @classmethod
    def from_mapping(cls, values: dict, *, path: str = "robot") -> RobotParams:
        """Build from a plain mapping; an unknown key is an error, never ignored."""
        known = {f.name for f in fields(cls)}
        unknown = sorted(set(values) - known)
        if unknown:
            raise ConfigError(
                f"{path}.{unknown[0]}",
                "unknown robot parameter",
                hint=f"known parameters: {', '.join(sorted(known))}",
            )
        return cls(**values)


def import_mjcf():
    """Import ``dm_control.mjcf``, with dm_control's own rendering disabled.

    dm_control opens the OpenGL backend of MUJOCO_GL when it is imported (GLFW, i.e.
    X11, when unset; EGL fails there when libEGL has no vendor driver). Building MJCF
    never renders, and the renderer draws with ``mujoco.Renderer``, not dm_control; so
    mujoco is imported first, under MUJOCO_GL as the user left it, then dm_control with
    MUJOCO_GL=disable, then MUJOCO_GL is put back. A machine without a working GL backend
    still builds worlds and runs dynamic scenarios; only rendering needs one
    (:func:`coopsim.render.gl.configure` says which packages).
    """
    import sys

    if "dm_control.mjcf" in sys.modules:
        return sys.modules["dm_control.mjcf"]
    import mujoco  # noqa: F401  (reads MUJOCO_GL as the user left it)

    saved = os.environ.get("MUJOCO_GL")
    os.environ["MUJOCO_GL"] = "disable"
    try:
        from dm_control import mjcf
    finally:
        if saved is None:
            del os.environ["MUJOCO_GL"]
        else:
            os.environ["MUJOCO_GL"] = saved
    return mjcf


def robot_mjcf(params: RobotParams | None = None, *, model: str = "diffdrive"):
    """Load robot.xml as a ``dm_control.mjcf`` RootElement with ``params`` applied.

    ``model`` becomes the namescope when the element is attached (``robot3``).
    """
    params = RobotParams() if params is None else params
    mjcf = import_mjcf()
    root = mjcf.from_path(str(ROBOT_XML))
    root.model = model
    apply_params(root, params)
    return root


def apply_params(root, params: RobotParams) -> None:
    """Write ``params`` into the robot's element tree (in place)."""
    r0 = float(root.find("default", "wheel").geom.size[0])
    r = params.wheel_radius
    dz = r0 - r  # chassis parts keep their height above the floor

    chassis = root.find("body", names.CHASSIS)
    chassis.pos = [0.0, 0.0, r]
    inertial = chassis.inertial
    m0 = float(inertial.mass)
    inertial.pos = _shift_z(inertial.pos, dz)
    inertial.mass = params.mass
    inertial.diaginertia = [float(v) * params.mass / m0 for v in inertial.diaginertia]
    for geom in chassis.geom:
        geom.pos = _shift_z(geom.pos, dz)

    wheel_default = root.find("default", "wheel")
    half_width = float(wheel_default.geom.size[1])
    wheel_default.geom.size = [r, half_width, r]
    wheel_default.geom.friction = [params.friction, *list(wheel_default.geom.friction)[1:]]
    for side, name in ((1.0, names.LEFT_WHEEL), (-1.0, names.RIGHT_WHEEL)):
        body = root.find("body", name)
        body.pos = [0.0, side * params.track / 2.0, 0.0]
        ix, iy, iz = (float(v) for v in body.inertial.diaginertia)
        k = (r / r0) ** 2
        body.inertial.diaginertia = [ix * k, iy * k, iz * k]  # axle axis is y
        for geom in body.geom:
            if geom.type == "cylinder":  # the visual tyre
                geom.size = [r, float(geom.size[1])]
            elif geom.type == "box":  # the visual hub
                geom.size = [float(geom.size[0]) * r / r0, *list(geom.size)[1:]]

    motor = root.find("default", "motor").velocity
    motor.kv = params.wheel_kv
    motor.ctrlrange = [-params.wheel_speed_limit, params.wheel_speed_limit]
    motor.forcerange = [-params.torque_limit, params.torque_limit]


def _shift_z(pos, dz: float) -> list[float]:
    x, y, z = (0.0, 0.0, 0.0) if pos is None else (float(v) for v in pos)
    return [x, y, z + dz]

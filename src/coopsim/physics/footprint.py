"""The robot's plan-view footprint: the circle about a point on its heading axis that covers
it, read from ``models/diffdrive/robot.xml`` without MuJoCo.

The safety filter (:mod:`coopsim.control.safety`) keeps one point per robot, at a signed
distance ``l`` along the heading from the axle midpoint, at least ``D`` from every other
robot's point. Taking that point at the centre of a circle of radius ``rho`` that covers the
robot's outline and ``D = 2 rho + clearance`` makes "points D apart" mean "bodies at least
``clearance`` apart". The point must lie on the heading axis (that is how the filter moves
it), so :func:`robot_footprint` picks the centre on that axis whose covering circle is the
smallest: for the default robot 23 mm behind the axle, radius 0.105 m (D = 0.226 m). It is
not the hull centre (32 mm behind, where the radius would be 0.110 m): the tyres stick out
sideways ahead of it, and moving the centre forward balances them against the hull's rear
corners.

The outline is every geom of the chassis and wheels projected onto the floor: the hull
box, the tyres and the casters, and the visual geoms too. They differ only at the tyres:
the collision tyre is an ellipsoid (one floor contact point), the visual one the real
cylinder, whose corners reach 6 mm further; covering the robot as built keeps both MuJoCo
contacts and the drawn robots apart. The ``RobotParams`` overrides that change the plan
view, ``wheel_radius`` and ``track``, are applied as
:func:`coopsim.physics.robot.apply_params` applies them (tyre radius r, hub scaled by
r / r0, wheel bodies at +-track/2); the others only move parts vertically or change masses
and gains.

Imports: the standard library, numpy and scipy (no mujoco, no dm_control).
"""

from __future__ import annotations

import xml.etree.ElementTree as ET
from dataclasses import dataclass
from pathlib import Path

import numpy as np
from scipy.optimize import minimize_scalar

from coopsim.physics import names
from coopsim.physics.robot import ROBOT_XML, RobotParams

# Gap (m) between two robots' covering circles when their safety points are D apart. It
# absorbs what the continuous-time barrier does not see: the command is held over a
# control step (an error of second order in the step: well under a millimetre at 0.01 s
# and 0.22 m/s), the wheel servos' lag and slip in the dynamic plant (a few millimetres at
# the Burger's accelerations), measurement noise on the poses (physics.pose_noise, set
# per scenario) and MuJoCo's soft contacts (~0.1 mm). 15 mm keeps the paper's formation
# (neighbours 0.29 m apart even at scale 0.025; 1.17 m at the default 0.1) clear of the
# default D = 0.226 m.
SAFETY_CLEARANCE = 0.015

_ORIENTATION = ("quat", "axisangle", "euler", "xyaxes", "zaxis")
_SAMPLES = 1024  # points on a round rim: the radius comes out low by < 5e-6 rho


@dataclass(frozen=True)
class Footprint:
    """The covering circle of one robot's plan view (m).

    ``centre``: its centre's signed distance along the heading from the axle midpoint
    (negative: behind the axle); the filter's projection distance ``l``. ``radius``: the
    smallest radius about that centre that covers every geom.
    """

    centre: float
    radius: float

    def safety_distance(self, clearance: float = SAFETY_CLEARANCE) -> float:
        """Default distance D (m) between two robots' safety points: 2 radius + clearance."""
        return 2.0 * self.radius + clearance


def robot_footprint(params: RobotParams | None = None, *, xml_path: Path = ROBOT_XML) -> Footprint:
    """The smallest covering circle centred on the heading axis, for ``params`` (m)."""
    points = plan_outline(params, xml_path=xml_path)
    lo, hi = float(points[:, 0].min()), float(points[:, 0].max())

    def radius(c: float) -> float:  # convex in c: a max of distances to a moving point
        return float(np.sqrt(((points[:, 0] - c) ** 2 + points[:, 1] ** 2).max()))

    best = minimize_scalar(radius, bounds=(lo, hi), method="bounded", options={"xatol": 1e-9})
    centre = float(best.x)
    return Footprint(centre=centre, radius=radius(centre))


def plan_outline(params: RobotParams | None = None, *, xml_path: Path = ROBOT_XML) -> np.ndarray:
    """Points (k, 2) whose convex hull covers the floor projection of every geom of the
    chassis and its wheels, in the chassis frame (m): x forward from the axle midpoint, y
    to the left. Boxes give their corners, round shapes their rims (sampled)."""
    params = RobotParams() if params is None else params
    root = ET.parse(xml_path).getroot()
    defaults = _defaults(root)
    r0 = float(defaults["wheel"]["geom"]["size"].split()[0])
    chassis = root.find(f".//body[@name='{names.CHASSIS}']")
    if chassis is None:
        raise ValueError(f"{xml_path}: no body named {names.CHASSIS!r}")
    wheels = {names.LEFT_WHEEL: params.track / 2.0, names.RIGHT_WHEEL: -params.track / 2.0}
    outline = []
    for geom, (body_name, (bx, by)), cls in _geoms(chassis, chassis.get("childclass", "main")):
        attrs = {**defaults.get(cls, {}).get("geom", {}), **geom.attrib}
        kind = attrs.get("type", "sphere")
        size = [float(v) for v in attrs.get("size", "0").split()]
        if body_name in wheels:  # as apply_params: wheel radius and track
            by = wheels[body_name]
            r = params.wheel_radius
            if kind == "ellipsoid":
                size = [r, size[1], r]
            elif kind == "cylinder":
                size = [r, *size[1:]]
            elif kind == "box":
                size = [size[0] * r / r0, *size[1:]]
        pos = np.array(([float(v) for v in attrs.get("pos", "0 0 0").split()] + [0.0] * 3)[:3])
        local = _shape_points(kind, size, geom.get("name", "<unnamed>"))
        xyz = local @ _rotation(attrs, geom.get("name", "<unnamed>")).T + pos
        outline.append(xyz[:, :2] + (bx, by))
    if not outline:
        raise ValueError(f"{xml_path}: the chassis has no geom")
    return np.concatenate(outline)


def _defaults(root: ET.Element) -> dict[str, dict[str, dict[str, str]]]:
    """Class name -> element tag -> attributes, each class merged over its parents (MJCF
    class names are unique in a model; the top default is ``main``)."""
    table: dict[str, dict[str, dict[str, str]]] = {"main": {}}

    def walk(node: ET.Element, inherited: dict[str, dict[str, str]]) -> None:
        own = {tag: dict(attrs) for tag, attrs in inherited.items()}
        for child in node:
            if child.tag != "default":
                own[child.tag] = {**own.get(child.tag, {}), **child.attrib}
        table[node.get("class", "main")] = own
        for child in node.findall("default"):
            walk(child, own)

    top = root.find("default")
    if top is not None:
        walk(top, {})
    return table


def _geoms(body: ET.Element, childclass: str, offset=(0.0, 0.0), name=None):
    """(geom, (body name, body xy in the chassis frame), class) for ``body`` and below."""
    for geom in body.findall("geom"):
        yield geom, (name, offset), geom.get("class", childclass)
    for child in body.findall("body"):
        pos = [float(v) for v in child.get("pos", "0 0 0").split()]
        if any(k in child.attrib for k in _ORIENTATION):
            raise ValueError(f"body {child.get('name')!r}: rotated bodies are not supported")
        xy = (offset[0] + pos[0], offset[1] + pos[1])
        cls = child.get("childclass", childclass)
        yield from _geoms(child, cls, xy, child.get("name"))


def _shape_points(kind: str, size: list[float], label: str) -> np.ndarray:
    """Points (k, 3) in the geom's frame whose floor projection's hull covers the shape's."""
    t = np.linspace(0.0, 2.0 * np.pi, _SAMPLES, endpoint=False)
    ring = np.column_stack((np.cos(t), np.sin(t), np.zeros_like(t)))
    if kind == "box":
        return np.array([(a, b, c) for a in (-1, 1) for b in (-1, 1) for c in (-1, 1)]) * size[:3]
    if kind == "sphere":  # its projection is the disk of its equator, however it is turned
        return size[0] * ring
    if kind == "ellipsoid":  # parallels (the equator included) of the surface
        z = np.sin(np.linspace(-np.pi / 2, np.pi / 2, 33))[:, None, None]
        pts = (np.sqrt(1.0 - z**2) * ring[None] + z * np.array([0.0, 0.0, 1.0])).reshape(-1, 3)
        return pts * size[:3]
    if kind in ("cylinder", "capsule"):  # the rims of the two ends (capsule: their spheres)
        h = size[1] if len(size) > 1 else 0.0
        ends = [size[0] * ring + (0.0, 0.0, z) for z in (-h, h)]
        if kind == "capsule":
            ends += [size[0] * ring[:, [0, 2, 1]] + (0.0, 0.0, z) for z in (-h, h)]
            ends += [size[0] * ring[:, [2, 0, 1]] + (0.0, 0.0, z) for z in (-h, h)]
        return np.concatenate(ends)
    raise ValueError(f"geom {label!r}: type {kind!r} has no plan-view outline here")


def _rotation(attrs: dict[str, str], label: str) -> np.ndarray:
    """The geom's orientation (3, 3) from ``quat`` (w x y z) or ``zaxis``; MJCF's other
    orientation attributes are not used by the robot and are refused."""
    other = [k for k in _ORIENTATION if k in attrs and k not in ("quat", "zaxis")]
    if other:
        raise ValueError(f"geom {label!r}: orientation {other[0]!r} is not supported here")
    if "quat" in attrs:
        w, x, y, z = np.array([float(v) for v in attrs["quat"].split()]) / np.linalg.norm(
            [float(v) for v in attrs["quat"].split()]
        )
        return np.array(
            [
                [1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)],
                [2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)],
                [2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)],
            ]
        )
    if "zaxis" in attrs:  # the smallest rotation taking (0, 0, 1) to zaxis, as MuJoCo's
        a = np.array([float(v) for v in attrs["zaxis"].split()])
        a = a / np.linalg.norm(a)
        k = np.cross([0.0, 0.0, 1.0], a)
        s, c = np.linalg.norm(k), a[2]
        if s < 1e-12:
            return np.eye(3) if c > 0 else np.diag([1.0, -1.0, -1.0])
        k = k / s
        K = np.array([[0, -k[2], k[1]], [k[2], 0, -k[0]], [-k[1], k[0], 0]])
        return np.eye(3) + s * K + (1 - c) * (K @ K)
    return np.eye(3)

"""The robot's footprint (coopsim.physics.footprint, parsed from the XML without MuJoCo)
against the compiled MuJoCo model: rays cast at the model's geoms from all around."""

from __future__ import annotations

import subprocess
import sys

import mujoco
import numpy as np
import pytest

from coopsim.physics import names
from coopsim.physics.footprint import SAFETY_CLEARANCE, robot_footprint
from coopsim.physics.robot import RobotParams, robot_mjcf

pytestmark = pytest.mark.physics

PARAMS = [
    RobotParams(),
    RobotParams(wheel_radius=0.05, track=0.30),  # wide: the wheels set the circle
    RobotParams(track=0.12),  # narrow: the wheels tuck inside the hull's width
]


def _compiled(params: RobotParams):
    root = robot_mjcf(params)
    model = mujoco.MjModel.from_xml_string(root.to_xml_string(), root.get_assets())
    data = mujoco.MjData(model)
    mujoco.mj_forward(model, data)  # the robot stands at the origin, heading +x
    return model, data


def _ray_radius(model, data, centre: float) -> float:
    """The farthest any geom reaches from the vertical line through (centre, 0): horizontal
    rays from 1 m away aimed at the line, 1440 directions x 41 heights."""
    axle_z = data.xpos[model.body(names.CHASSIS).id][2]
    heights = np.append(np.linspace(0.001, 0.20, 40), axle_z)  # the tyres' widest: axle
    far, best = 1.0, 0.0
    geomid = np.zeros(1, dtype=np.int32)
    for phi in np.linspace(0.0, 2 * np.pi, 1440, endpoint=False):
        direction = np.array([-np.cos(phi), -np.sin(phi), 0.0])
        for z in heights:
            start = np.array([centre + far * np.cos(phi), far * np.sin(phi), z])
            d = mujoco.mj_ray(model, data, start, direction, None, 1, -1, geomid)
            if d >= 0:
                best = max(best, far - d)
    return best


@pytest.mark.parametrize("params", PARAMS, ids=["default", "wide", "narrow"])
def test_the_circle_covers_the_compiled_model_tightly(params):
    fp = robot_footprint(params)
    model, data = _compiled(params)
    seen = _ray_radius(model, data, fp.centre)
    assert fp.radius >= seen - 1e-7  # covers every geom MuJoCo has
    assert fp.radius <= seen + 5e-4  # and no more (the rays sample the corners coarsely)
    # the centre is the best on the heading axis: a centre 1 cm either way needs more
    for shift in (-0.01, 0.01):
        assert _ray_radius(model, data, fp.centre + shift) > fp.radius + 1e-3


def test_default_robot_numbers():
    fp = robot_footprint()
    # 23 mm behind the axle, not the hull centre (32 mm): the tyres stick out ahead of it
    assert fp.centre == pytest.approx(-0.0233, abs=5e-4)
    assert fp.radius == pytest.approx(0.1053, abs=5e-4)
    # the README's overall width: 178 mm across the tyres' outer faces
    assert 2 * fp.radius > 0.178
    D = fp.safety_distance()
    assert D == pytest.approx(2 * fp.radius + SAFETY_CLEARANCE)
    # the paper's formation at physics.scale 0.025 puts neighbours 11.7 units apart
    assert D < 11.7 * 0.025 * 0.85
    # the narrow robot's circle is about the hull centre, as the hull alone would give
    narrow = robot_footprint(RobotParams(track=0.12))
    assert narrow.centre == pytest.approx(-0.032, abs=1e-6)
    assert narrow.radius == pytest.approx(np.hypot(0.070, 0.070), abs=1e-6)


def test_footprint_does_not_import_mujoco():
    code = (
        "import sys\n"
        "from coopsim.physics.footprint import robot_footprint\n"
        "robot_footprint()\n"
        "print(sorted(m for m in sys.modules if m.split('.')[0] in ('mujoco', 'dm_control')))"
    )
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    assert out.stdout.strip() == "[]"

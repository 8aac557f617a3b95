"""The diffdrive MJCF model and the world builder: compile, step cleanly, parameters."""

from __future__ import annotations

import subprocess
import sys

import mujoco
import numpy as np
import pytest

from coopsim.errors import ConfigError
from coopsim.physics import names
from coopsim.physics.robot import SCENE_XML, RobotParams, robot_mjcf
from coopsim.physics.world import build_world

from conftest import ROOT, assert_cli_error

pytestmark = pytest.mark.physics

PAPER_POSES = np.array(
    [(-10, -5, 0.1), (-5, 6, -0.2), (5, 25, 0.3), (15, 20, -0.5), (25, -10, 0)], dtype=float
)  # Dong & Farrell, Section VI.A


def _assert_no_warnings(data: mujoco.MjData) -> None:
    counts = {w.name: int(data.warning[int(w)].number) for w in _WARNINGS}
    assert not any(counts.values()), f"MuJoCo warnings: {counts}"


_WARNINGS = [
    getattr(mujoco.mjtWarning, n) for n in dir(mujoco.mjtWarning) if n.startswith("mjWARN")
]


def test_scene_compiles_and_rests_on_wheels_and_rear_caster():
    model = mujoco.MjModel.from_xml_path(str(SCENE_XML))
    data = mujoco.MjData(model)
    mujoco.mj_step(model, data, nstep=round(1.0 / model.opt.timestep))
    _assert_no_warnings(data)
    touching = {model.geom(c.geom2).name for c in data.contact[: data.ncon]}
    assert touching == {"left_tyre", "right_tyre", "caster_rear"}
    assert model.body_subtreemass[model.body("chassis").id] == pytest.approx(1.002, abs=1e-9)
    # at rest: axle at wheel height (within the ~0.1 mm contact softness), upright
    assert data.qpos[2] == pytest.approx(0.033, abs=3e-4)
    assert abs(data.qpos[5]) < 0.01  # pitch quaternion component: < ~1 degree
    assert np.abs(data.qvel).max() < 1e-3


def test_default_params_are_the_xml_values():
    model = mujoco.MjModel.from_xml_path(str(SCENE_XML))
    p = RobotParams()
    left = model.body("left_wheel").id
    assert model.geom("left_tyre").size[0] == pytest.approx(p.wheel_radius)
    assert 2 * model.body_pos[left][1] == pytest.approx(p.track)
    assert model.body_mass[model.body("chassis").id] == pytest.approx(p.mass)
    act = model.actuator("left_motor").id
    assert model.actuator_gainprm[act, 0] == pytest.approx(p.wheel_kv)
    assert model.actuator_forcerange[act, 1] == pytest.approx(p.torque_limit)
    assert model.actuator_ctrlrange[act, 1] == pytest.approx(p.wheel_speed_limit, rel=1e-4)
    assert model.geom_friction[model.geom("left_tyre").id, 0] == pytest.approx(p.friction)


def test_overrides_reach_the_compiled_model():
    p = RobotParams(wheel_radius=0.05, track=0.25, mass=2.0, torque_limit=0.5,
                    wheel_speed_limit=3.0, friction=0.7, wheel_kv=0.1)  # fmt: skip
    root = robot_mjcf(p)
    model = mujoco.MjModel.from_xml_string(root.to_xml_string(), root.get_assets())
    assert model.geom("left_tyre").size[0] == pytest.approx(0.05)
    assert model.body_pos[model.body("right_wheel").id][1] == pytest.approx(-0.125)
    assert model.body_mass[model.body("chassis").id] == pytest.approx(2.0)
    assert model.geom_friction[model.geom("right_tyre").id, 0] == pytest.approx(0.7)
    act = model.actuator("right_motor").id
    assert model.actuator_gainprm[act, 0] == pytest.approx(0.1)
    assert model.actuator_biasprm[act, 2] == pytest.approx(-0.1)
    assert model.actuator_forcerange[act].tolist() == pytest.approx([-0.5, 0.5])
    assert model.actuator_ctrlrange[act].tolist() == pytest.approx([-3.0, 3.0])
    # the casters still reach the floor: the robot rests level on the bigger wheels
    world = build_world([(0, 0, 0)], p, markers=False)
    data = mujoco.MjData(world.model)
    mujoco.mj_step(world.model, data, nstep=500)
    _assert_no_warnings(data)
    assert data.qpos[2] == pytest.approx(0.05, abs=3e-4)
    assert abs(data.qpos[5]) < 0.01


def test_five_robot_world_compiles_and_steps_cleanly():
    path = np.c_[np.linspace(-10, 30, 200), 5 * np.sin(np.linspace(0, 6, 200))]
    world = build_world(PAPER_POSES, scale=0.02, path=path)
    model = world.model
    data = mujoco.MjData(model)
    mujoco.mj_forward(model, data)
    h = world.handles
    assert h.m == 5
    for a in (h.free_qpos, h.left_qvel, h.right_act, h.axle_site, h.chassis_body):
        assert a.shape == (5,)
    # robots sit where asked, axle midpoint = pose * scale
    np.testing.assert_allclose(data.site_xpos[h.axle_site][:, :2], PAPER_POSES[:, :2] * 0.02)
    assert model.body(names.robot_name(3, names.CHASSIS)).id == h.chassis_body[2]
    data.ctrl[:] = 3.0
    mujoco.mj_step(model, data, nstep=round(1.0 / model.opt.timestep))
    _assert_no_warnings(data)
    # the xml reproduces the model
    again = mujoco.MjModel.from_xml_string(world.xml)
    for attr in ("nq", "nv", "nu", "ngeom", "nbody"):
        assert getattr(again, attr) == getattr(model, attr)


@pytest.mark.parametrize("wheels", [(6.667, 6.667), (0.5, 0.5), (-6.667, 6.667), (0.5, 6.667)])
def test_steady_driving_is_smooth(wheels):
    """No contact limit cycle: with pyramidal friction cones, or a caster as stiff as the
    tyres, the sliding caster makes the chassis pitch in a ~10 Hz cycle (wheel-rate
    ripple ~0.03 rad/s); the model's settings keep steady driving steady."""
    world = build_world([(0, 0, 0)], markers=False)
    model = world.model
    data = mujoco.MjData(model)
    data.ctrl[:] = wheels
    mujoco.mj_step(model, data, nstep=500)
    rates = []
    for _ in range(500):
        mujoco.mj_step(model, data)
        rates.append(data.qvel[3:8].copy())  # roll, pitch, yaw rates and the two wheels
    rates = np.array(rates)
    assert rates[:, [0, 1]].std(axis=0).max() < 1e-6
    assert rates[:, [3, 4]].std(axis=0).max() < 1e-6
    _assert_no_warnings(data)


def test_markers_and_path_are_visual_only():
    world = build_world(PAPER_POSES, scale=0.02, path=[(0, 0), (1, 1), (2, 0)])
    model = world.model
    ghosts = [model.body(names.ghost_body(j)).id for j in range(1, 6)]
    assert (model.body_mocapid[ghosts] >= 0).all()
    visual = [g for g in range(model.ngeom) if model.geom_bodyid[g] in ghosts]
    visual += [model.geom(names.path_segment(k)).id for k in range(2)]
    assert model.geom_contype[visual].max() == 0 and model.geom_conaffinity[visual].max() == 0
    assert model.body_subtreemass[0] == pytest.approx(5 * 1.002)  # markers are massless


def test_overlapping_robots_are_refused_unless_collisions_are_off():
    poses = [(0, 0, 0), (0.05, 0, 0)]
    with pytest.raises(ConfigError, match=r"robots 1 and 2 overlap") as info:
        build_world(poses)
    assert info.value.field == "agents.initial_poses[0] and [1]"
    assert "physics.scale >= 5" in str(info.value)  # 0.25 m / 0.05 m apart
    assert "--set physics.collide_robots=false" in str(info.value)
    world = build_world(poses, collide_robots=False)
    data = mujoco.MjData(world.model)
    mujoco.mj_step(world.model, data, nstep=500)
    _assert_no_warnings(data)
    # interpenetrating, yet neither pushes the other: only floor contacts exist
    xy = data.qpos[world.handles.free_qpos[:, None] + np.arange(2)]
    np.testing.assert_allclose(xy, [(0, 0), (0.05, 0)], atol=1e-3)


def test_robots_on_the_same_spot_are_one_clear_error():
    """Used to be OverflowError (cannot convert float infinity to integer): no scale
    separates two robots on one point."""
    poses = [(3, 1, 0), (0, 0, 0), (5, 5, 0), (3, 1, 2.0)]
    with pytest.raises(ConfigError) as info:
        build_world(poses, scale=0.5)
    assert info.value.field == "agents.initial_poses[0] and [3]"
    text = str(info.value)
    assert "robots 1 and 4 start on the same point" in text
    assert "(got [3.0, 1.0])" in text  # scenario units
    assert "0.5 units apart" in text and "--set physics.collide_robots=false" in text
    assert "collide_robots=False" not in text
    build_world(poses, scale=0.5, collide_robots=False)  # ghosts may share a point


@pytest.mark.parametrize(
    ("poses", "expected"),
    [
        ("[[0, 0, 0], [5, 25, 0.3], [0, 0, 1], [15, 20, -0.5], [25, -10, 0]]",
         "agents.initial_poses[0] and [2]: robots 1 and 3 start on the same point"),
        ("[[0, 0, 0], [0.2, 0, 0], [5, 25, 0.3], [15, 20, -0.5], [25, -10, 0]]",
         "agents.initial_poses[0] and [1]: robots 1 and 2 overlap"),
    ],
)  # fmt: skip
def test_overlap_errors_through_the_cli(capsys, poses, expected):
    f = str(ROOT / "scenarios" / "paper" / "fig04_fixed_graph.yaml")
    run = ["run", f, "--mode", "dynamic", "--duration", "0.1", "--no-plots"]
    sets = [f"agents.initial_poses={poses}"]
    assert_cli_error(capsys, run, sets, expected)
    assert_cli_error(capsys, run, sets, "--set physics.collide_robots=false")


@pytest.mark.parametrize(
    ("kwargs", "field", "text"),
    [
        ({"wheel_radius": -0.1}, "robot.wheel_radius", "must be > 0 (got -0.1)"),
        ({"track": 0.0}, "robot.track", "must be > 0 (got 0.0)"),
        ({"track": 0.01}, "robot.track", "must exceed the tyre width"),
        ({"torque_limit": float("nan")}, "robot.torque_limit", "must be > 0"),
        ({"mass": "heavy"}, "robot.mass", "must be a number"),
        ({"friction": True}, "robot.friction", "must be a number"),
    ],
)
def test_bad_robot_params_name_the_field(kwargs, field, text):
    with pytest.raises(ConfigError) as info:
        RobotParams(**kwargs)
    assert info.value.field == field
    assert str(info.value).startswith(f"{field}: ")
    assert text in str(info.value)


def test_every_bad_param_is_reported_at_once():
    with pytest.raises(ConfigError) as info:
        RobotParams(wheel_radius=-0.1, track=0)
    assert "robot.wheel_radius: must be > 0 (got -0.1); robot.track: must be > 0" in str(info.value)


def test_unknown_robot_key_is_an_error():
    with pytest.raises(ConfigError, match=r"robot\.wheel_raduis: unknown robot parameter"):
        RobotParams.from_mapping({"wheel_raduis": 0.05})
    assert RobotParams.from_mapping({"track": 0.2}).track == 0.2


def test_bad_world_inputs():
    with pytest.raises(ConfigError, match=r"agents.initial_poses: expected an \(m, 3\)"):
        build_world([(0, 0)])
    with pytest.raises(ConfigError, match=r"physics.scale: must be a positive"):
        build_world([(0, 0, 0)], scale=0)
    with pytest.raises(ConfigError, match=r"physics.timestep: must be a positive"):
        build_world([(0, 0, 0)], physics_step=-1e-3)


def test_name_modules_do_not_load_mujoco():
    code = (
        "import sys, coopsim.physics, coopsim.physics.names, coopsim.physics.robot; "
        "sys.exit('mujoco' in sys.modules or 'dm_control' in sys.modules)"
    )
    assert subprocess.run([sys.executable, "-c", code], check=False).returncode == 0

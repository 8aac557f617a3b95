"""The wheel drives (coopsim.physics.drive): the torque law against the velocity servo.

Tolerances, and why:
* Step responses are sampled at every 2 ms physics step (``DynamicPlant.actuate`` and
  ``mj_step`` one at a time, the same inputs ``step`` gives MuJoCo). The rigid model
  predicts the torque drive's wheel to follow its reference ramp exactly (no overshoot,
  the command reached one control step after it is given). What the model leaves out,
  the tyres' soft contact letting the wheel creep ahead of the chassis while it
  accelerates it, gives 1-6 % overshoot at 2 ms steps (about 2 % at 0.5 ms steps), so
  the bound is 8 % of the step; the servo stays under 4 % (measured <= 3.4 %).
* Steady state: the torque drive compensates the caster's drag, so its wheel rates hold
  the command to ~1e-5 rad/s where the servo's proportional error is F r / (2 kv) ~
  0.01 rad/s; 1e-3 rad/s separates the two by a factor 10 each way. The robot's speed
  is r w up to the tyres' sink (rolling radius 0.2 % short, README) and creep: 0.5 %.
  Turning, the contact patch's scrub adds ~0.2 %: turn rate and radius within 1 %.
"""

from __future__ import annotations

import dataclasses
import math

import mujoco
import numpy as np
import pytest

from coopsim.cli import main
from coopsim.errors import ConfigError, DivergedError
from coopsim.physics.drive import DRIVES
from coopsim.physics.plant import DynamicPlant
from coopsim.physics.robot import RobotParams
from coopsim.physics.world import build_world
from coopsim.runner import run_scenario

from conftest import SCENARIOS, assert_cli_error, scenario

pytestmark = pytest.mark.physics

DT, H = 0.01, 0.002
P = RobotParams()
R, B = P.wheel_radius, P.track
TORQUE = "torque"
SERVO = "velocity_servo"


def _plant(drive, poses=((0.0, 0.0, 0.0),), params=P, **kw) -> DynamicPlant:
    return DynamicPlant(build_world(poses, params), DT, H, drive=drive, **kw)


def _cmd(w_left, w_right):
    """(v1, v2) from wheel rates (scale 1): forward kinematics of the drive."""
    return np.array([[R * (w_left + w_right) / 2, R * (w_right - w_left) / B]])


def _assert_no_warnings(data) -> None:
    assert not data.warning.number.any(), f"MuJoCo warnings: {data.warning.number}"


def _step_response(drive, w0, w1, seconds=0.3):
    """Wheel rates (n, 2) and actuator torques (n, 2) at every physics step after the
    command jumps from wheel rates w0 (held 1 s) to w1, and the torque_saturated flags."""
    plant = _plant(drive)
    for _ in range(round(1.0 / DT)):
        plant.step(_cmd(*w0))
    wheels = [plant.handles.left_qvel[0], plant.handles.right_qvel[0]]
    rates, torques, saturated = [], [], []
    for _ in range(round(seconds / DT)):
        plant.actuate(_cmd(*w1))
        for _ in range(round(DT / H)):
            mujoco.mj_step(plant.model, plant.data)
            rates.append(plant.data.qvel[wheels])
            torques.append(plant.data.actuator_force[:2].copy())
        saturated.append(plant.extras()["torque_saturated"][0])
        _assert_no_warnings(plant.data)
    return np.array(rates), np.array(torques), np.array(saturated)


STEPS = {
    "roll 2 -> 2.2": ((2.0, 2.0), (2.2, 2.2)),
    "spin 2 -> 2.2": ((-2.0, 2.0), (-2.2, 2.2)),
    "start 0 -> 1": ((0.0, 0.0), (1.0, 1.0)),
    "arc change": ((1.0, 3.0), (1.5, 2.5)),
}


@pytest.mark.parametrize("name", list(STEPS))
def test_torque_drive_tracks_a_wheel_rate_step_at_least_as_well_as_the_servo(name):
    w0, w1 = (np.array(w, dtype=float) for w in STEPS[name])
    size = np.abs(w1 - w0).max()
    out = {}
    for drive in DRIVES:
        rates, torques, saturated = _step_response(drive, w0, w1)
        err = np.abs(rates - w1)  # against the command (the kinematic plant's wheel rates)
        t = H * np.arange(1, len(rates) + 1)
        within = err.max(axis=1) <= 0.1 * size
        out[drive] = {
            "t90": t[np.argmax(within)] if within.any() else math.inf,
            "iae": err.sum() * H,  # rad: integrated |w - w_cmd| of both wheels
            "overshoot": (((rates - w0) / (w1 - w0)).max() - 1.0),
            "final": np.abs(rates[-25:].mean(axis=0) - w1).max(),
        }
        assert np.abs(torques).max() < P.torque_limit  # within the torque limit ...
        assert not saturated.any()  # ... and counted as such
    servo, torque = out[SERVO], out[TORQUE]
    assert torque["t90"] <= servo["t90"]
    assert torque["t90"] <= 1.5 * DT  # the ramp reaches the command one step later
    assert torque["iae"] <= servo["iae"]
    assert torque["overshoot"] <= 0.08
    assert servo["overshoot"] <= 0.04
    assert torque["final"] < 1e-3 < servo["final"]  # caster drag compensated


def test_torque_actuators_implement_the_law():
    plant = _plant(TORQUE)
    model, desc = plant.model, plant.describe()
    kd = desc["wheel_kd"]
    inertia = desc["reflected_inertia_kg_m2"]
    assert kd == pytest.approx(inertia * P.wheel_bandwidth)
    assert desc["bandwidth_rad_s"] == pytest.approx(P.wheel_bandwidth)
    assert desc["time_constant_s"] == pytest.approx(1 / P.wheel_bandwidth)
    assert desc["bandwidth_rotation_rad_s"] > desc["bandwidth_rad_s"]  # smaller inertia
    act = plant.handles.left_act[0]
    assert model.actuator_dyntype[act] == mujoco.mjtDyn.mjDYN_INTEGRATOR
    assert model.actuator_actearly[act]
    assert model.actuator_gainprm[act, 0] == 1.0
    assert model.actuator_biasprm[act, :3].tolist() == [0.0, 0.0, -kd]
    assert model.actuator_forcerange[act].tolist() == [-P.torque_limit, P.torque_limit]
    assert not model.actuator_ctrllimited[act]
    # the servo's description reports the same reflected inertia
    servo = _plant(SERVO).describe()
    assert servo["drive"] == SERVO and desc["drive"] == TORQUE
    assert servo["reflected_inertia_kg_m2"] == pytest.approx(inertia)
    # over a step of constant command the actuator force is tau_ff + kd (w_r - w):
    # MuJoCo's force equals the law evaluated on the plant's own numbers
    for _ in range(50):
        plant.step(_cmd(2.0, 3.0))
    plant.actuate(_cmd(2.5, 3.5))
    law = plant._law
    w = plant.data.qvel[[plant.handles.left_qvel[0], plant.handles.right_qvel[0]]].copy()
    mujoco.mj_step(plant.model, plant.data)
    w_r = np.array([2.0, 3.0]) + (np.array([0.5, 0.5]) / DT) * H  # actearly: end of step
    expected = law.feedforward[0] + kd * (w_r - w)
    np.testing.assert_allclose(plant.data.actuator_force[:2], expected, rtol=1e-9, atol=1e-12)


def test_wheel_space_model_against_mujoco():
    """M_w (kinetic energy), m d (centre of mass) and the caster load (contact force),
    each computed here another way than drive.wheel_dynamics does."""
    plant = _plant(TORQUE, poses=((0.0, 0.0, 0.7),))
    model, data, dyn = plant.model, plant.data, plant.wheels
    mujoco.mj_step(model, data, nstep=250)  # settle on the floor, at rest
    # kinetic energy of the rolling motion given by wheel rates w: w^T M_w w / 2
    w = np.array([1.3, -0.4])
    v, om = R * w.sum() / 2, R * (w[1] - w[0]) / B
    qvel = np.zeros(model.nv)
    th = 0.7
    adr = plant.handles.free_qvel[0]
    qvel[adr : adr + 2] = v * math.cos(th), v * math.sin(th)
    qvel[adr + 5] = om
    qvel[plant.handles.left_qvel[0]], qvel[plant.handles.right_qvel[0]] = w
    saved = data.qvel.copy()
    data.qvel[:] = qvel
    model.opt.enableflags |= mujoco.mjtEnableBit.mjENBL_ENERGY
    mujoco.mj_forward(model, data)
    kinetic = data.energy[1]
    assert kinetic == pytest.approx(w @ dyn.inertia[0] @ w / 2, rel=2e-3)  # level +-1 deg
    data.qvel[:] = saved
    # m d: mass times the centre of mass's distance ahead of the axle
    body = plant.handles.free_body[0]
    com = data.subtree_com[body] - data.xpos[body]
    ahead = com @ data.xmat[body].reshape(3, 3)[:, 0]
    assert dyn.mass[0] == pytest.approx(model.body_subtreemass[body])
    assert dyn.first_moment[0] == pytest.approx(dyn.mass[0] * ahead, rel=1e-2)
    # the caster's static load, against MuJoCo's contact normal force at rest
    mujoco.mj_forward(model, data)
    force = np.zeros(6)
    normal = None
    for i in range(data.ncon):
        if "caster_rear" in model.geom(data.contact[i].geom2).name:
            mujoco.mj_contactForce(model, data, i, force)
            normal = force[0]
    assert normal is not None
    mu = model.geom_friction[model.geom("robot1/caster_rear").id, 0]
    assert dyn.caster_drag[0] == pytest.approx(mu * normal, rel=0.03)


@pytest.mark.parametrize("omega", [1.0, 5.0])
def test_straight_line_is_followed(omega):
    plant = _plant(TORQUE)
    poses, rates, slip = [], [], []
    for _ in range(300):
        plant.step(_cmd(omega, omega))
        poses.append(plant.state()[0])
        ex = plant.extras()
        rates.append(ex["wheel_speed"][0])
        slip.append(ex["lateral_slip"][0])
    poses, rates = np.array(poses)[100:], np.array(rates)[100:]  # after 1 s
    speed = np.hypot(*np.diff(poses[:, :2], axis=0).T) / DT
    assert np.abs(rates - omega).max() < 1e-3  # no proportional error
    assert speed.mean() == pytest.approx(R * omega, rel=5e-3)
    assert np.abs(poses[:, 1]).max() < 1e-6 and np.abs(poses[:, 2]).max() < 1e-6
    assert np.abs(slip).max() < 1e-6


def test_hinge_damping_is_read_from_the_model_and_compensated():
    """robot.xml has no hinge damping; a model with some is compensated (without it, the
    feedback alone would leave damping w / kd = 0.002 * 5 / 0.067 = 0.15 rad/s)."""
    world = build_world([(0.0, 0.0, 0.0)])
    assert 'damping="0"' in world.xml
    damped = dataclasses.replace(world, xml=world.xml.replace('damping="0"', 'damping="0.002"'))
    plant = DynamicPlant(damped, DT, H, drive=TORQUE)
    np.testing.assert_array_equal(plant.wheels.damping, [[0.002, 0.002]])
    for _ in range(100):
        plant.step(_cmd(5.0, 5.0))
    assert np.abs(plant.extras()["wheel_speed"] - 5.0).max() < 1e-3


def test_arc_is_followed():
    wl, wr = 2.0, 5.0
    plant = _plant(TORQUE)
    poses, rates = [], []
    for _ in range(1200):
        plant.step(_cmd(wl, wr))
        poses.append(plant.state()[0])
        rates.append(plant.extras()["wheel_speed"][0])
    v_pred, w_pred = R * (wl + wr) / 2, R * (wr - wl) / B
    poses, rates = np.array(poses)[100:], np.array(rates)[100:]
    assert np.abs(rates - [wl, wr]).max() < 1e-3
    turn = np.diff(poses[:, 2]) / DT
    assert turn.mean() == pytest.approx(w_pred, rel=1e-2)
    # the circle through the points (least squares: x^2 + y^2 + D x + E y + F = 0)
    xy = poses[:, :2]
    lhs = np.c_[xy, np.ones(len(xy))]
    d, e, f = np.linalg.lstsq(lhs, -(xy**2).sum(axis=1), rcond=None)[0]
    radius = np.linalg.norm(xy + np.array([d, e]) / 2, axis=1)
    assert math.sqrt(d * d / 4 + e * e / 4 - f) == pytest.approx(radius.mean())
    assert radius.mean() == pytest.approx(v_pred / w_pred, rel=1e-2)
    assert radius.std() < 1e-3 * radius.mean()  # a circle, not a spiral


def test_huge_acceleration_saturates_the_torque_and_is_counted():
    fast = RobotParams(wheel_speed_limit=60.0)
    plant = _plant(TORQUE, params=fast)
    # 0 -> 40 rad/s in one control step asks for I_t * 4000 rad/s^2 = 2.7 N m > 1.4 N m
    sat, torque, rates = [], [], []
    for _ in range(100):
        plant.step(_cmd(40.0, 40.0))
        ex = plant.extras()
        sat.append(ex["torque_saturated"][0])
        torque.append(ex["wheel_torque"][0])
        rates.append(ex["wheel_speed"][0])
    sat, torque = np.array(sat), np.array(torque)
    assert plant.wheels.translation_inertia[0] * 4000 > fast.torque_limit
    assert sat[0].all()  # counted from the demand at the start of the step
    assert np.abs(torque).max() <= fast.torque_limit * (1 + 1e-12)
    assert not sat[-50:].any()  # and it ends: the wheels come to the command
    # to 0.25 %: at 1.3 m/s the casters' contacts leave a +-0.07 rad/s ripple
    assert np.abs(np.array(rates[-10:]) - 40.0).max() < 0.1
    # torque-limited, the robot accelerates at a = (2 tau / r - F_caster) / m_eff, as
    # with the servo (test_physics_plant): the clamp is the actuator's forcerange
    tight = RobotParams(torque_limit=0.02)
    plant = _plant(TORQUE, params=tight)
    speeds = []
    for _ in range(15):
        plant.step(_cmd(6.0, 6.0))
        speeds.append(plant.extras()["wheel_speed"].mean() * R)
        assert plant.extras()["torque_saturated"].all()
    m_eff = 1.002 + 2 * (2.071e-5 + 1e-4) / R**2
    accel = (speeds[14] - speeds[4]) / (10 * DT)
    drag = plant.wheels.caster_drag[0]
    assert accel == pytest.approx((2 * 0.02 / R - drag) / m_eff, rel=0.03)


@pytest.mark.parametrize(("drive", "limit"), [(SERVO, 0.05), (TORQUE, 0.075)])
def test_a_saturation_at_the_start_of_a_step_only_is_counted(drive, limit):
    """0 -> 1 rad/s: the demand at the step's start exceeds the limit (servo: kv * 1 rad/s
    = 0.06 N m; torque drive: the feedforward I_t * 100 rad/s^2 = 0.067 N m plus the
    feedback on the first physics step's reference, 0.08 N m), the force at its end
    does not: sampled at the end only, this step would not count."""
    plant = _plant(drive, params=RobotParams(torque_limit=limit))
    plant.step(_cmd(1.0, 1.0))
    ex = plant.extras()
    assert ex["torque_saturated"].all()
    assert (np.abs(ex["wheel_torque"]) < limit * (1 - 1e-6)).all()  # not at the end
    for _ in range(100):
        plant.step(_cmd(1.0, 1.0))
    assert not plant.extras()["torque_saturated"].any()


def test_same_commands_give_identical_arrays():
    rng = np.random.default_rng(11)
    commands = rng.uniform([-0.1, -2.0], [0.2, 2.0], size=(120, 3, 2))
    poses = [(0, 0, 0), (1, 0, 1), (0, 1, 2)]

    def run():
        plant = _plant(TORQUE, poses=poses, pose_noise_std=(0.001, 0.01),
                       rng=np.random.default_rng(5))  # fmt: skip
        out = []
        for c in commands:
            plant.step(c)
            out.append(np.concatenate([plant.state().ravel(),
                                       *[v.ravel() for v in plant.extras().values()]]))  # fmt: skip
        return np.stack(out), plant.data.qpos.copy(), plant.data.act.copy()

    (a, qa, aa), (b, qb, ab) = run(), run()
    assert np.array_equal(a, b) and np.array_equal(qa, qb) and np.array_equal(aa, ab)


def test_same_seed_same_arrays_through_the_runner():
    scn = scenario(
        "paper/fig05_delay.yaml", duration=1.0, robot__drive="torque",
        physics__pose_noise=0.01, physics__heading_noise=0.001,
    )  # fmt: skip
    a = run_scenario(scn, mode="dynamic").arrays
    b = run_scenario(scn, mode="dynamic").arrays
    assert a.keys() == b.keys()
    for key in a:
        np.testing.assert_array_equal(a[key], b[key], err_msg=key)


def test_extras_have_the_same_keys_for_both_drives():
    keys = {}
    for drive in DRIVES:
        plant = _plant(drive, poses=((0, 0, 0), (1, 0, 0)))
        plant.step(np.zeros((2, 2)))
        ex = plant.extras()
        keys[drive] = set(ex)
        assert ex["torque_saturated"].shape == ex["wheel_torque"].shape == (2, 2)
    assert keys[SERVO] == keys[TORQUE]


def test_nan_command_raises_diverged_with_robot():
    plant = _plant(TORQUE, poses=((0, 0, 0), (1, 0, 0)))
    with pytest.raises(DivergedError) as info:
        plant.step(np.array([[0.1, 0.0], [np.nan, 0.0]]))
    assert "non-finite wheel command" in info.value.cause
    assert info.value.robot == 2


def test_unknown_drive_is_refused():
    with pytest.raises(ConfigError, match=r"robot.drive: must be one of velocity_servo, torque"):
        _plant("current")


def test_kinematic_dynamic_gap_is_no_larger_with_the_torque_drive():
    """fig05_fast_wheels (Theorem 5, delay 0.1 s, 60 rad/s wheels) at 1 cm per unit and
    tyre friction 2 (so the start's wheel-rate jump is not limited by grip alone), time
    governor and safety filter off so that only the drive differs. Measured: position
    deviation RMS 1.5 (servo) vs 0.65 units (torque), formation error 6.48 / 5.76 against
    5.65 kinematic at 20 s."""
    sets = dict(
        duration=20.0, physics__scale=0.01, robot__friction=2.0,
        governor__enabled="false", safety__enabled="false",
    )  # fmt: skip
    kin = run_scenario(scenario("fig05_fast_wheels.yaml", **sets))
    fk = kin.summary["metrics"]["formation_error"]["final"]
    gap, formation = {}, {}
    for drive in DRIVES:
        dyn = run_scenario(
            scenario("fig05_fast_wheels.yaml", robot__drive=drive, **sets), mode="dynamic"
        )
        assert dyn.summary["status"] == "completed"
        assert dyn.summary["plant"]["drive"] == drive
        dev = np.hypot(*(kin.arrays["state"][..., :2] - dyn.arrays["state"][..., :2]).T)
        gap[drive] = np.sqrt((dev**2).mean())
        formation[drive] = abs(dyn.summary["metrics"]["formation_error"]["final"] - fk)
    assert gap[TORQUE] <= gap[SERVO]
    assert formation[TORQUE] <= formation[SERVO]


F04 = str(SCENARIOS / "paper" / "fig04_fixed_graph.yaml")
RUN = ["run", F04, "--mode", "dynamic", "--duration", "0.1", "--no-plots"]


@pytest.mark.parametrize(
    ("sets", "expected"),
    [
        (["robot.torque_limit=null"],
         "robot.torque_limit is null, but the torque drive needs a wheel torque limit"),
        (["robot.torque_limit=0"], "robot.torque_limit: Input should be greater than 0 (got 0)"),
        (["robot.torque_limit=-1.4"], "robot.torque_limit: Input should be greater than 0"),
        (["robot.wheel_kv=0.1"], "robot.wheel_kv is a setting of the velocity_servo drive"),
    ],
)  # fmt: skip
def test_torque_drive_bad_input(capsys, sets, expected):
    assert_cli_error(capsys, RUN, ["robot.drive=torque", *sets], expected)


def test_torque_drive_null_limit_says_the_fix(capsys):
    assert main([*RUN, "--set", "robot.drive=torque", "--set", "robot.torque_limit=null"]) == 2
    err = capsys.readouterr().err
    assert "(got null)" in err and "--set robot.torque_limit=1.4" in err
    assert "Traceback" not in err


def test_servo_bad_input(capsys):
    assert_cli_error(
        capsys,
        RUN,
        ["robot.wheel_bandwidth=50"],
        "robot.wheel_bandwidth is a setting of the torque",
    )
    assert_cli_error(capsys, RUN, ["robot.drive=current"], "robot.drive")

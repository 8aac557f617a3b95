"""Dynamic mode (MuJoCo) on the scenarios: health, the kinematic limit, what real
robots do to the paper's laws, saturation, determinism, bad parameters, compare.

Findings pinned here (numbers in the issue notes and README):
- the paper's laws do not avoid collisions: in the kinematic solution of Fig. 10 two
  robots pass within 0.16 units (4 mm at scale 0.025), so with robot-robot contacts
  the dynamic run crashes (a robot tips over);
- Burger-class wheels (0.22 m/s) saturate: Fig. 4 needs ~1.2 m/s at t = 0 at scale
  0.025, the sigma-process loses the formation and its command runs away; the tracking
  law of Fig. 10 survives the saturation (robots passing through each other) and still
  comes into formation, slowly.
"""

from __future__ import annotations

import json

import numpy as np
import pytest

from coopsim.cli import main
from coopsim.runner import run_scenario

from conftest import SCENARIOS, assert_cli_error, scenario, scenario_files

pytestmark = pytest.mark.physics

ROBOT_FILES = scenario_files("unicycle")
GHOSTS = "physics.collide_robots=false"
# The paper's laws as they are, straight to the wheels: no time governor, no safety filter
# (the dynamic defaults turn both on; these tests pin what the raw laws do on robots), at
# the scale the findings were measured at (0.025 m/unit; the default is now 0.1).
RAW = dict(governor__enabled="false", safety__enabled="false", physics__scale=0.025)


@pytest.mark.parametrize("rel", ROBOT_FILES)
def test_every_robot_scenario_runs_a_second_without_warnings(rel):
    res = run_scenario(scenario(rel, duration=1.0), mode="dynamic")
    assert res.summary["status"] == "completed", res.summary.get("cause")
    assert np.isfinite(res.arrays["extra_wheel_torque"]).all()


def test_kinematic_limit_fast_stiff_wheels_follow_the_kinematic_trajectory():
    """Loose limits, high friction, no robot-robot contacts: the plant's only lag is the
    ~11 ms wheel servo and the 1.4 N m torque limit at the start, so after the first
    second the dynamic robots stay within a few tenths of a unit of the kinematic ones
    (the run spans ~60 units)."""
    sets = dict(
        physics__scale=0.01,
        physics__collide_robots="false",
        robot="{wheel_speed_limit: 60, friction: 2.0}",
    )
    kin = run_scenario(scenario("paper/fig10_virtual_tracking.yaml", **sets))
    dyn = run_scenario(
        scenario("paper/fig10_virtual_tracking.yaml", **{**RAW, **sets}), mode="dynamic"
    )
    assert dyn.summary["status"] == "completed"
    dev = np.hypot(*(kin.arrays["state"][..., :2] - dyn.arrays["state"][..., :2]).T)
    after = kin.arrays["t"] >= 1.0
    assert np.sqrt((dev[:, after] ** 2).mean()) < 0.3
    assert dev[:, -1].max() < 0.3
    fk = kin.summary["metrics"]["formation_error"]["final"]
    fd = dyn.summary["metrics"]["formation_error"]["final"]
    assert fd < 1.3 * fk


def _closest_axles_m(res, scale: float = 0.025) -> float:
    p = res.arrays["state"][..., :2] * scale
    d = np.hypot(*(p[:, :, None] - p[:, None]).transpose(3, 0, 1, 2))
    i, j = np.triu_indices(p.shape[1], 1)
    return float(d[:, i, j].min())


def test_paper_fig10_on_burger_robots_collides_with_contacts_and_converges_without():
    """The raw law drives two robots through each other (0.16 units = 4 mm apart in the
    kinematic solution): with contacts they jam (axles closer than two footprint radii,
    bodies touching) and the formation is lost, or a robot tips (which of the two a
    collision ends in is chaotic: rounding decides it); without contacts it converges."""
    from coopsim.physics.footprint import robot_footprint

    crash = run_scenario(
        scenario("paper/fig10_virtual_tracking.yaml", duration=30.0, **RAW), mode="dynamic"
    )
    touching = 2 * robot_footprint().radius
    if crash.summary["status"] == "diverged":
        assert "tipped" in crash.summary["cause"]
    else:
        assert _closest_axles_m(crash) < touching
        assert crash.summary["metrics"]["formation_error"]["final"] > 5.0  # kinematic: 0.05
    ghost = run_scenario(
        scenario("paper/fig10_virtual_tracking.yaml", physics__collide_robots="false", **RAW),
        mode="dynamic",
    )
    assert ghost.summary["status"] == "completed"
    m = ghost.summary["metrics"]["formation_error"]
    assert m["final"] < 0.05 * m["max"]  # into formation, slower than kinematic (0.05)
    sat = np.mean(ghost.summary["saturation"]["speed_saturated"])
    assert sat > 0.01  # Burger wheels at their 0.22 m/s limit part of the time


def test_paper_fig04_sigma_process_does_not_survive_speed_saturation():
    res = run_scenario(
        scenario("paper/fig04_fixed_graph.yaml", physics__collide_robots="false", **RAW),
        mode="dynamic",
    )
    kin = run_scenario(scenario("paper/fig04_fixed_graph.yaml"))
    fd = res.summary["metrics"]["formation_error"]["final"]
    fk = kin.summary["metrics"]["formation_error"]["final"]
    assert fd > 5 * fk  # the formation is not reached (kinematic: ~1.5, dynamic: ~11)
    assert np.mean(res.summary["saturation"]["speed_saturated"]) > 0.05


def test_tight_torque_limit_shows_saturation():
    res = run_scenario(
        scenario(
            "paper/fig10_virtual_tracking.yaml",
            duration=2.0,
            robot__torque_limit=0.02,
            physics__collide_robots="false",
            **RAW,
        ),
        mode="dynamic",
    )
    frac = np.array(res.summary["saturation"]["torque_saturated"])
    assert frac.shape == (5, 2)
    assert frac.mean() > 0.05  # sampled at the end of each control step
    free = run_scenario(
        scenario(
            "paper/fig10_virtual_tracking.yaml",
            duration=2.0,
            physics__collide_robots="false",
            **RAW,
        ),
        mode="dynamic",
    )
    assert np.mean(free.summary["saturation"]["torque_saturated"]) < 0.01


def test_dynamic_runs_are_deterministic():
    scn = scenario(
        "paper/fig05_delay.yaml",
        duration=2.0,
        physics__pose_noise=0.01,
        physics__heading_noise=0.001,
    )
    a = run_scenario(scn, mode="dynamic").arrays
    b = run_scenario(scn, mode="dynamic").arrays
    assert a.keys() == b.keys()
    for key in a:
        np.testing.assert_array_equal(a[key], b[key], err_msg=key)


@pytest.mark.parametrize(
    ("sets", "expected"),
    [
        (["robot.wheel_radius=-0.1"], "robot.wheel_radius: Input should be greater than 0"),
        (["robot.track=0"], "robot.track: Input should be greater than 0"),
        (["robot.track=0.01"], "robot.track: must exceed the tyre width"),
        (["physics.timestep=0.003"], "does not divide control_step=0.01"),
        (["physics.scale=0.005"], "physics.scale"),
        (["robot.wheel_radus=0.1"], "robot.wheel_radus: Extra inputs are not permitted"),
    ],
)
def test_bad_robot_parameters(capsys, sets, expected):
    f = str(SCENARIOS / "paper" / "fig04_fixed_graph.yaml")
    run = ["run", f, "--mode", "dynamic", "--duration", "0.1", "--no-plots"]
    assert_cli_error(capsys, run, sets, expected)


def test_chained_scenarios_refuse_dynamic_mode(capsys):
    f = str(SCENARIOS / "chained_n4_theorem1.yaml")
    assert main(["run", f, "--mode", "dynamic", "--duration", "0.1"]) == 2
    assert "dynamic mode needs wheeled robots" in capsys.readouterr().err


def test_compare_writes_both_runs_and_the_comparison(tmp_path):
    f = str(SCENARIOS / "paper" / "fig10_virtual_tracking.yaml")
    code = main(["compare", f, "--duration", "3", "--out", str(tmp_path), "--set", GHOSTS])
    assert code == 0
    cmp = json.loads((tmp_path / "comparison.json").read_text())
    for key in ("position_deviation", "final_errors", "saturation", "lateral_slip_m_per_s"):
        assert key in cmp
    assert len(cmp["position_deviation"]["rms"]) == 5
    assert {"kinematic", "dynamic"} <= set(cmp["final_errors"]["formation_error"])
    assert (tmp_path / "comparison.png").is_file()
    assert (tmp_path / "kinematic" / "summary.json").is_file()
    assert (tmp_path / "dynamic" / "trajectory.npz").is_file()


def test_summary_reports_the_wheel_loop_bandwidth():
    res = run_scenario(scenario("paper/fig04_fixed_graph.yaml", duration=0.1), mode="dynamic")
    plant = res.summary["plant"]
    # default Burger: kv = 0.06 N m s/rad on 6.66e-4 kg m^2 (wheel + armature + half the
    # robot's mass reflected through r) -> ~90 rad/s, an 11 ms time constant
    assert plant["bandwidth_rad_s"] == pytest.approx(
        plant["wheel_kv"] / plant["reflected_inertia_kg_m2"]
    )
    assert 80 < plant["bandwidth_rad_s"] < 100
    doubled = run_scenario(
        scenario("paper/fig04_fixed_graph.yaml", duration=0.1, robot__wheel_kv=0.12), mode="dynamic"
    )
    assert doubled.summary["plant"]["bandwidth_rad_s"] == pytest.approx(
        2 * plant["bandwidth_rad_s"]
    )


def test_pose_noise_reaches_the_controller_not_the_record():
    scn = scenario("paper/fig04_fixed_graph.yaml", duration=0.5, physics__pose_noise=0.5)
    res = run_scenario(scn, mode="dynamic")
    poses = np.array(scn.agents.initial_poses)
    np.testing.assert_allclose(res.arrays["state"][0], poses, atol=1e-9)  # the truth
    quiet = run_scenario(scenario("paper/fig04_fixed_graph.yaml", duration=0.5), mode="dynamic")
    assert not np.allclose(res.arrays["cmd"][0], quiet.arrays["cmd"][0])  # noisy measurement


def test_dynamic_batch_gives_each_run_what_it_gives_alone():
    """Three fig05 variants on MuJoCo in one batch (coopsim.physics.batch: one simulation
    per run): poses, robot mass and pose noise differ; each equals its run alone."""
    from coopsim.runner import run_batch

    sets = [
        dict(physics__pose_noise=0.01, seed=1),
        dict(robot__mass=1.2),
        dict(agents__initial_poses="[[-10,-5,0.3],[-5,6,0],[5,25,0.1],[15,20,-0.2],[25,-10,1]]"),
    ]
    scns = [scenario("paper/fig05_delay.yaml", duration=0.5, **s) for s in sets]
    batch = run_batch(scns, "dynamic")
    for scn, res in zip(scns, batch, strict=True):
        alone = run_scenario(scn, mode="dynamic")
        for key in ("state", "q", "cmd", "extra_wheel_torque", "extra_torque_saturated"):
            np.testing.assert_array_equal(res.arrays[key], alone.arrays[key], err_msg=key)

"""Wheel feasibility of the kinematic solution (coopsim.analysis.feasibility), against a hand
computation and the README's Fig. 4 number, and through ``coopsim check``."""

from __future__ import annotations

import json

import numpy as np
import pytest

from coopsim.analysis.feasibility import feasibility, format_feasibility, kinematic_feasibility
from coopsim.build import build
from coopsim.cli import main
from coopsim.errors import ConfigError
from coopsim.physics.robot import RobotParams

from conftest import SCENARIOS, scenario

FIG04 = str(SCENARIOS / "paper" / "fig04_fixed_graph.yaml")
ROBOT = RobotParams(wheel_radius=0.05, track=0.2, wheel_speed_limit=10.0, wheel_kv=0.1)


def _two_robots(**sets):
    base = {
        "agents.initial_poses": "[[0, 0, 0], [1, 1, 0]]",
        "agents.formation": "[[0, 0], [1, 0]]",
        "physics.scale": 0.5,
        "duration": 0.02,
    }
    return build(scenario("paper/fig04_fixed_graph.yaml", **{**base, **sets}))


def _arrays(cmd):
    cmd = np.asarray(cmd, dtype=float)
    return {"t": 0.01 * np.arange(cmd.shape[0] + 1), "cmd": cmd}


# two ticks, two robots: (v1 [units/s], v2 [rad/s])
CMD = [[[1.0, 0.0], [2.0, 0.5]], [[-3.0, 1.0], [0.0, -2.0]]]


def test_numbers_against_a_hand_computation():
    f = feasibility(_two_robots(), _arrays(CMD), ROBOT)
    # w_L,R = (v1 0.5 -+ v2 0.1) / 0.05: tick 0: (10, 10), (19, 21); tick 1: (-32, -28), (4, -4)
    assert f["peak_wheel_rate"] == {
        "rad_per_s": pytest.approx(32.0),
        "t": 0.01,
        "robot": 1,
        "wheel": "left",
        "over_limit": pytest.approx(3.2),
    }
    assert f["peak_v1"] == {"units_per_s": 3.0, "m_per_s": 1.5, "t": 0.01, "robot": 1}
    assert f["peak_v2"] == {"rad_per_s": 2.0, "t": 0.01, "robot": 2}
    assert f["bound"] == pytest.approx(9.0) and not f["fits"]
    assert f["time_scale_needed"] == pytest.approx(32.0 / 9.0)
    # |v1| s + |v2| 0.1 <= 9 x 0.05 per tick: s <= min(0.45, 0.2, 0.35/3) (v1 = 0 is free)
    assert f["scale_max"] == pytest.approx(0.35 / 3) and not f["scale_fits"]
    assert f["turn_limited"] is None
    # steps of the targets, the first from rest: robot 1's left wheel 10 -> -32
    assert f["wheel_rate_step"] == {
        "rad_per_s": pytest.approx(42.0),
        "t": 0.01,
        "robot": 1,
        "wheel": "left",
        "servo_torque_nm": pytest.approx(4.2),
        "torque_limit_nm": ROBOT.torque_limit,
    }


def test_the_scale_and_time_scale_found_are_the_ones_that_fit():
    """Recompute the wheel rates with the robot's own inverse kinematics at the bounds."""
    cmd = np.asarray(CMD)
    f = feasibility(_two_robots(), _arrays(CMD), ROBOT)
    r, b = ROBOT.wheel_radius, ROBOT.track

    def peak(scale, kappa=1.0):
        ik = np.array([[scale / r, -b / (2 * r)], [scale / r, b / (2 * r)]])
        return np.abs(cmd @ ik.T / kappa).max()

    assert peak(f["scale_max"]) == pytest.approx(f["bound"], rel=1e-12)
    assert peak(1.01 * f["scale_max"]) > f["bound"]
    assert peak(0.5, f["time_scale_needed"]) == pytest.approx(f["bound"], rel=1e-12)


def test_a_turn_rate_no_scale_can_fix():
    cmd = [[[1.0, 0.0], [0.0, 5.0]]]  # |v2| b/2 = 0.5 m/s > 9 x 0.05: whatever the scale
    f = feasibility(_two_robots(), _arrays(cmd), ROBOT)
    assert f["scale_max"] is None and not f["scale_fits"]
    assert f["turn_limited"] == {"t": 0.0, "robot": 2, "v2_rad_per_s": 5.0, "wheel_rate": 10.0}
    assert "no physics.scale fits" in format_feasibility({**f, "applicable": True})


def test_bad_arrays_are_config_errors():
    with pytest.raises(ConfigError, match=r"expected the record's commands \(K >= 1, 2, 2\)"):
        feasibility(_two_robots(), _arrays(np.zeros((3, 5, 2))), ROBOT)
    with pytest.raises(ConfigError, match="not finite"):
        feasibility(_two_robots(), _arrays([[[np.nan, 0.0], [0.0, 0.0]]]), ROBOT)


def test_fig04_asks_19_5_m_per_s_at_t0():
    """docs/PHYSICS.md: at its scale 0.4 Fig. 4 asks ~19.5 m/s at t = 0 of wheels limited to
    0.22 m/s (4.88 m/s at 0.1: v1 scales with physics.scale)."""
    f = kinematic_feasibility(build(scenario("paper/fig04_fixed_graph.yaml", duration=20.0)))
    assert f["status"] == "completed"
    assert f["peak_v1"]["t"] == 0.0 and f["peak_v1"]["m_per_s"] == pytest.approx(19.51, abs=0.05)
    at_01 = build(scenario("paper/fig04_fixed_graph.yaml", duration=1.0, physics__scale=0.1))
    assert kinematic_feasibility(at_01)["peak_v1"]["m_per_s"] == pytest.approx(4.88, abs=0.05)
    assert not f["fits"] and f["time_scale_needed"] > 20
    text = format_feasibility(f)
    assert "[FAIL] wheel rates within 0.9 of the limit" in text and "time_scale >= " in text


def test_chained_agents_have_no_wheels():
    f = kinematic_feasibility(build(scenario("chained_n4_theorem1.yaml")))
    assert f == {"applicable": False, "reason": "chained agents have no wheels"}


def test_check_prints_and_returns_feasibility(capsys):
    assert main(["check", FIG04, "--json", "--duration", "5"]) == 0
    rep = json.loads(capsys.readouterr().out)
    assert rep["feasibility"]["peak_v1"]["m_per_s"] == pytest.approx(19.51, abs=0.05)
    assert rep["theorem"] == "Theorem 1"
    assert main(["check", FIG04, "--duration", "5"]) == 0
    out = capsys.readouterr().out
    assert "feasibility at physics.scale = 0.4 m/unit" in out and "peak wheel rate" in out

"""The controller's clock: a constant time scale re-times the same path exactly, the
governor keeps wheel targets within margin and the path within O(dt)."""

from __future__ import annotations

import numpy as np
import pytest

from coopsim.runner import run_scenario
from coopsim.sim.governor import Clock, Governor, wheel_map

from conftest import scenario

IK = wheel_map(scale=0.025, wheel_radius=0.033, track=0.16)
LIMIT = 0.22 / 0.033


def test_wheel_map_is_the_differential_drive_inverse_kinematics():
    # 1 unit/s straight at scale 0.025: 0.025 m/s, both wheels 0.025 / 0.033 rad/s
    np.testing.assert_allclose(IK @ [1.0, 0.0], [0.025 / 0.033] * 2)
    # turning in place at 1 rad/s: the wheels at -+ (b/2) / r
    np.testing.assert_allclose(IK @ [0.0, 1.0], [-0.08 / 0.033, 0.08 / 0.033])


def test_governor_scales_the_fastest_wheel_to_the_margin():
    gov = Governor(ik=IK, limit=LIMIT, margin=0.9, dt=0.01)
    cmd = np.array([[[40.0, 0.0], [10.0, 0.5]]])  # robot 1 asks 1 m/s: 4.5x the limit
    (lam,) = gov.rate(cmd)
    w = (lam * cmd[0]) @ IK.T
    assert np.abs(w).max() == pytest.approx(0.9 * LIMIT, rel=1e-12)
    assert gov.rate(0.01 * cmd)[0] == 1.0  # slow enough: the clock runs at full rate
    st = gov.stats()
    assert st["lambda_min"] == pytest.approx(lam) and st["fraction_slowed"] == 0.5


def test_governor_respects_time_scale_floor_and_acceleration():
    gov = Governor(ik=IK, limit=LIMIT, margin=0.9, dt=0.01, kappa=2.0, min_lambda=0.2)
    assert gov.rate(np.zeros((1, 2, 2)))[0] == 0.5  # 1 / kappa
    assert gov.rate(np.array([[[1e6, 0.0]]]))[0] == 0.2  # never below min_lambda
    acc = Governor(ik=IK, limit=LIMIT, margin=0.9, dt=0.01, accel=10.0)
    acc.rate(np.zeros((1, 1, 2)))
    (lam,) = acc.rate(np.array([[[4.0, 0.0]]]))  # wheels 0 -> 3 rad/s asked, 0.1 allowed
    assert (lam * np.array([4.0, 0.0]) @ IK.T).max() == pytest.approx(10.0 * 0.01)


def test_governor_runs_of_a_batch_are_independent():
    ik = np.stack([IK, 2 * IK])
    gov = Governor(ik=ik, limit=LIMIT, margin=np.array([0.9, 0.5]), dt=0.01)
    cmd = np.array([[[40.0, 0.0]], [[40.0, 0.0]]])
    lam = gov.rate(cmd)
    one = Governor(ik=2 * IK, limit=LIMIT, margin=0.5, dt=0.01).rate(cmd[1:])
    assert lam[1] == one[0] and lam[0] != lam[1]


def test_clock_is_constant():
    c = Clock(4.0)
    assert c.rate(np.ones((1, 3, 2)))[0] == 0.25 and c.fixed_rate[0] == 0.25


@pytest.mark.parametrize(
    "rel", ["paper/fig04_fixed_graph.yaml", "paper/fig10_virtual_tracking.yaml"]
)
def test_constant_time_scale_retimes_the_same_path(rel):
    """kappa = 2.5 at dt = 0.01 s: the controller samples every 0.004 s of its own clock,
    so the ungoverned run at control_step 0.004 is the same path tick by tick."""
    slow = run_scenario(scenario(rel, duration=10.0, physics__time_scale=2.5))
    fast = run_scenario(scenario(rel, duration=10.0, control_step=0.004))
    a, b = slow.arrays, fast.arrays
    assert a["state"].shape == b["state"].shape
    assert np.abs(a["state"] - b["state"]).max() <= 1e-6
    np.testing.assert_allclose(a["s"], b["t"], rtol=0, atol=1e-9)
    assert a["t"][-1] == pytest.approx(25.0)  # 2.5 x the duration in physical time
    assert slow.summary["clock"]["slow_down"] == pytest.approx(2.5)
    np.testing.assert_allclose(a["lam"], 0.4)


def _path_deviation(gov, ref) -> float:
    """max over robots and ticks of |p_gov(s) - p_ref(s)|, the reference interpolated at
    the governed run's controller times."""
    s, p = gov["s"], gov["state"][..., :2]
    out = 0.0
    for j in range(p.shape[1]):
        for c in range(2):
            r = np.interp(s, ref["t"], ref["state"][:, j, c])
            out = max(out, float(np.abs(p[:, j, c] - r).max()))
    return out


def test_variable_governor_keeps_the_path_within_order_dt():
    rel, sets = "paper/fig10_virtual_tracking.yaml", dict(duration=15.0, governor__enabled="true")
    ref = run_scenario(scenario(rel, duration=15.0, control_step=0.0005)).arrays
    d1 = run_scenario(scenario(rel, control_step=0.01, **sets))
    d2 = run_scenario(scenario(rel, control_step=0.005, **sets))
    clock = d1.summary["clock"]
    assert clock["lambda_min"] < 0.5 and clock["fraction_slowed"] > 0.05  # really governed
    e1, e2 = _path_deviation(d1.arrays, ref), _path_deviation(d2.arrays, ref)
    assert e1 < 0.2  # units, on a path ~15 units long
    assert 1.5 < e1 / e2 < 2.7  # first order in dt
    # the wheel targets stayed within the margin of the limit
    w = d1.arrays["cmd"] @ IK.T
    assert np.abs(w).max() <= 0.9 * LIMIT * (1 + 1e-9)
    # the clock lands on the duration: the last tick's lambda is cut to reach it, no more
    for d in (d1, d2):
        s, lam = d.arrays["s"], d.arrays["lam"]
        assert s[-1] == pytest.approx(15.0, abs=1e-12) and s[-2] < 15.0
        assert lam[-1] < lam[-2] and (np.diff(s) > 0).all()


def test_governor_errors_name_the_field(capsys):
    from conftest import SCENARIOS, assert_cli_error

    f = str(SCENARIOS / "chained_n4_theorem1.yaml")
    assert_cli_error(
        capsys, ["run", f, "--duration", "0.1"], ["governor.enabled=true"], "governor.enabled"
    )
    g = str(SCENARIOS / "paper" / "fig04_fixed_graph.yaml")
    for bad, msg in (
        ("governor.margin=1.5", "governor.margin"),
        ("governor.margin=0", "governor.margin"),
        ("physics.time_scale=0.5", "physics.time_scale"),
        ("physics.time_scale=3.333", "physics.time_scale"),
    ):
        assert_cli_error(capsys, ["run", g, "--duration", "0.1"], [bad], msg)


class _Runaway:
    """A law whose command grows a millionfold per controller second: at the governor's
    floor (0.01) its scaled command is a hundredth of it, so only the law's own command
    shows the runaway at s = 1."""

    n_message = 1

    def message(self, t, q):
        return q[:, :1].copy()

    def virtual_message(self, t):
        return None

    def control(self, t, q, r):
        return np.tile([10.0 ** (6.0 * t), 0.0], (q.shape[0], 1))


def test_a_law_running_away_under_the_governor_is_diverged_not_completed():
    from coopsim import Simulation

    sim = Simulation.from_yaml(
        "scenarios/paper/fig04_fixed_graph.yaml",
        sets=["duration=10", "governor.enabled=true"],
        controller=_Runaway(),
    )
    res = sim.run()
    s = res.summary
    assert s["status"] == "diverged"
    assert "the law's command beyond 1e+06 (runaway) before the time governor" in s["cause"]
    assert s["clock"]["controller_time_s"] < 1.0  # (v1, v2) = map of (u1, u2): before s = 1
    assert s["clock"]["lambda_min"] == pytest.approx(0.01)  # at the floor
    # what reached the plant stayed a hundred times below the bound: only the law ran away
    assert np.abs(res.arrays["cmd"]).max() < 1e5

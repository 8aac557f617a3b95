"""The dynamic defaults carry the paper's scenarios (issue: real robots): with the time
governor and the safety filter on (the dynamic defaults) and each scenario's scale (the
default 0.1 m per unit; 0.4 for the Problem 1 runs of Figs. 4 and 5, whose comments say
why), every robot scenario runs on MuJoCo robots without a tip, a MuJoCo warning, two
robots closer than the filter's D, or a wheel at its speed limit on more than 1% of the
ticks; Fig. 10 in full comes into formation next to the kinematic run, and Fig. 5 in full
(the sigma-process with delay, which ran away behind the filter at 0.1 m/unit) completes
near it.

The full-length runs behind the README's table are in experiments/real_robots.py.
"""

from __future__ import annotations

import json

import numpy as np
import pytest

from coopsim.runner import run_compare, run_scenario

from conftest import scenario, scenario_files

pytestmark = pytest.mark.physics

ROBOT_FILES = scenario_files("unicycle")
# The filter keeps D between two safety points at the ticks (a sampled-data barrier);
# between ticks a held command may close a pair a little further. Every dynamic run at the
# defaults measured so far stayed beyond D (closest: +0.13 mm); allow 10 micrometres.
MARGIN_TOL_M = 1e-5
SATURATION_MAX = 0.01


def _assert_physically_fine(summary: dict) -> None:
    assert summary["status"] == "completed", summary.get("cause")
    safety = summary["safety"]
    assert safety["qp_failures"] == 0
    if safety["min_margin_m"] is not None:
        assert safety["min_margin_m"] >= -MARGIN_TOL_M
    sat = np.asarray(summary["saturation"]["speed_saturated"])
    assert sat.max() <= SATURATION_MAX
    assert not [w for w in summary["warnings"] if "saturat" in w or "at its limit" in w]


@pytest.mark.parametrize("rel", ROBOT_FILES)
def test_every_robot_scenario_at_the_dynamic_defaults(rel):
    """Two seconds of controller time (the governor may stretch them several times in
    physical time): the first close passes of Figs. 4 and 10 fall in them (t = 1.9 s)."""
    scn = scenario(rel, duration=2.0)
    res = run_scenario(scn, mode="dynamic")
    s = res.summary
    if not scn.physics.collide_robots:  # the scenario lets robots pass through each other
        assert s.get("safety") is None
        assert s["status"] == "completed", s.get("cause")
        return
    assert s["clock"]["controller_time_s"] == pytest.approx(2.0)
    _assert_physically_fine(s)


@pytest.mark.slow
def test_fig10_in_full_at_the_defaults_comes_into_formation(tmp_path):
    """Measured: kinematic 0.052 / 0.0145 (formation / centroid error at s = 60 s),
    dynamic 0.067 / 0.021 with a 2.7x slow-down, the filter on 7% of the ticks, the closest
    two robots 0.2 mm beyond D."""
    run_compare(scenario("paper/fig10_virtual_tracking.yaml"), tmp_path)
    kin = json.loads((tmp_path / "kinematic" / "summary.json").read_text())
    dyn = json.loads((tmp_path / "dynamic" / "summary.json").read_text())
    assert kin["status"] == "completed"
    _assert_physically_fine(dyn)
    assert dyn["metrics"]["formation_error"]["final"] < 0.1  # from 21.6; kinematic 0.052
    assert dyn["metrics"]["centroid_error"]["final"] < 0.05  # kinematic 0.0145
    assert dyn["clock"]["slow_down"] < 4.0
    assert dyn["safety"]["changed_fraction"] > 0.0  # the filter did act: the paths cross


@pytest.mark.slow
def test_fig05_in_full_at_the_defaults_completes_near_the_kinematic_run(tmp_path):
    """Theorem 5 (delay 0.1 s) for its 80 s of controller time on the robots. Measured:
    kinematic (the paper's law, no filter) 1.35 formation error at the end, dynamic 2.61
    with a 6.4x slow-down, the closest two safety points 25 mm beyond D. Neither run has
    converged at 80 s (Omega = -0.025: a 40 s time constant), so the bound is a ratio: the
    dynamic run within 3x of the kinematic one (at 0.1 m/unit it ran away: 'the law's
    command beyond 1e+06')."""
    run_compare(scenario("paper/fig05_delay.yaml"), tmp_path)
    kin = json.loads((tmp_path / "kinematic" / "summary.json").read_text())
    dyn = json.loads((tmp_path / "dynamic" / "summary.json").read_text())
    assert kin["status"] == "completed"
    _assert_physically_fine(dyn)
    assert dyn["clock"]["controller_time_s"] == pytest.approx(80.0)
    k, d = (s["metrics"]["formation_error"]["final"] for s in (kin, dyn))
    assert d < 3.0 * k, (d, k)

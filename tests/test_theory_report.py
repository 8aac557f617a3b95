"""The theory report's delay bounds and horizons: tau* only where its theorem applies, the
delay margin of any digraph beside it, the numerical horizons, and the contract the rest
of the code reads (``tau_star`` xor ``tau_star_not_applicable``)."""

from __future__ import annotations

import math

import numpy as np
import pytest

from coopsim.build import build
from coopsim.model.margins import continuous_margin
from coopsim.model.theory_math import tau_star
from coopsim.runner import run_scenario
from coopsim.theory import format_margin, format_report, report

from conftest import scenario

RING6 = "{edges: [[1, 2], [2, 3], [3, 4], [4, 5], [5, 6], [6, 1]]}"
SIX = (
    "[[1.0, -2.0, 0.5], [-1.5, 1.0, -0.5], [0.5, 3.0, 1.0], [2.0, 0.0, -1.5], [0.0, 1.0, 1.0], "
    "[-1.0, 0.5, 0.3]]"
)


def ring6(**sets):
    """The issue's case: six chained agents on the directed ring, gamma 0.3, delay 0.1 s."""
    return scenario("theorem5_chained_probe.yaml", graph=RING6, agents__initial_states=SIX, **sets)


def test_the_directed_ring_has_no_tau_star_but_a_delay_margin():
    rep = report(build(ring6()))
    assert "tau_star" not in rep
    assert "Assumption 4 fails" in rep["tau_star_not_applicable"]
    assert "complex eigenvalues 0.5+-0.866i" in rep["tau_star_not_applicable"]
    dm = rep["delay_margin"]
    assert set(dm) >= {"continuous_s", "sampled_s", "dt", "method", "worst_eigenvalue"}
    assert dm["worst_eigenvalue"] == pytest.approx([0.5, math.sqrt(3) / 2])
    assert dm["continuous_s"] == pytest.approx(continuous_margin(0.5 + 0.8660254037844386j, 0.3)[0])
    # eq. (31) at lambda_max = 2 would say 0.607 s, 2.7x the margin
    assert tau_star(0.3, rep["lambda_max"]) / dm["continuous_s"] > 2.5
    assert (dm["sampled_last_stable_s"], dm["sampled_first_unstable_s"]) == (0.22, 0.23)
    text = format_report(rep)
    assert "tau < tau*" not in text and "tau_star: not applicable: Assumption 4 fails" in text
    assert "delay_margin: continuous 0.233172 s, sampled 0.22817 s at dt = 0.01 s" in text
    assert "[ok  ] tau below the delay margin (any digraph, sampled loop): tau = 0.1" in text


def test_summary_json_carries_the_same_theory():
    res = run_scenario(ring6(duration=0.1, checks__enforce="false"))
    th = res.summary["theory"]
    assert "tau_star" not in th and th["tau_star_not_applicable"].startswith("Assumption 4")
    assert th["delay_margin"]["sampled_s"] == pytest.approx(0.22817, abs=1e-5)


def test_where_tau_star_applies_the_margins_sit_beside_it():
    rep = report(build(scenario("paper/fig05_delay.yaml")))
    assert "tau_star_not_applicable" not in rep
    dm = rep["delay_margin"]
    assert dm["continuous_s"] == pytest.approx(rep["tau_star"], rel=1e-12)  # eq. (31) exactly
    assert dm["continuous_s"] - dm["sampled_s"] == pytest.approx(0.005, abs=5e-4)  # hold: dt/2
    p2 = report(build(scenario("paper/fig11_tracking_delay.yaml")))
    assert p2["delay_margin"]["continuous_s"] == pytest.approx(p2["tau_star"], rel=1e-12)
    assert p2["tau_star"] == pytest.approx(math.pi / (2 * p2["lambda_max"]))


def test_a_delay_inside_tau_star_but_beyond_the_sampled_margin_fails_the_check():
    """tau* = 0.3711 s, sampled margin 0.3661 s: 0.37 s diverges in the simulator."""
    rep = report(build(scenario("theorem5_chained_probe.yaml", comms__delay=0.37)))
    items = {a["name"]: a for a in rep["assumptions"]}
    assert items["tau < tau* (eq. 31)"]["holds"] is True
    assert items["tau below the delay margin (any digraph, sampled loop)"]["holds"] is False


@pytest.mark.parametrize(
    ("sets", "tau_reason", "margin_reason"),
    [
        (
            {"rel": "paper/fig08_switching.yaml", "comms__delay": 0.1},
            "switching with delay",
            "switching graphs",
        ),
        (
            {
                "rel": "paper/fig04_fixed_graph.yaml",
                "comms__delay": 0.1,
                "graph": "null",
                "proximity": "{range: 20.0}",
            },
            "proximity graph",
            "a proximity graph",
        ),
        (
            {"rel": "theorem5_chained_probe.yaml", "controller__gamma": 0.5},
            "gamma = 0.5 is not in (0, Re lambda2",
            "unstable without delay",
        ),
        (
            {"rel": "theorem5_chained_probe.yaml", "graph": "{edges: [[1, 2], [3, 4]]}"},
            "no spanning tree",
            "no spanning tree",
        ),
    ],
)
def test_why_a_bound_is_missing(sets, tau_reason, margin_reason):
    rep = report(build(scenario(sets.pop("rel"), checks__enforce="false", **sets)))
    assert "tau_star" not in rep and tau_reason in rep["tau_star_not_applicable"]
    assert "delay_margin" not in rep and margin_reason in rep["delay_margin_not_applicable"]
    text = format_report(rep)
    assert "tau < tau*" not in text and "tau_star: not applicable" in text


def test_problem2_on_a_complex_spectrum():
    rep = report(
        build(scenario("paper/fig11_tracking_delay.yaml", graph="{family: cycle, directed: true}"))
    )
    assert "tau_star" not in rep
    lam = [complex(a, b) for a, b in rep["eigenvalues"][0]]
    expect = min((math.pi / 2 - abs(np.angle(z))) / abs(z) for z in lam if abs(z) > 1e-9)
    assert rep["delay_margin"]["continuous_s"] == pytest.approx(expect, rel=1e-12)


def test_continuous_hold_and_jitter():
    rep = report(build(scenario("theorem5_chained_probe.yaml", control_hold="continuous")))
    assert rep["delay_margin"]["sampled_s"] is None
    assert "no zero-order hold" in rep["delay_margin"]["sampled_not_applicable"]
    rep = report(build(scenario("theorem5_chained_probe.yaml", comms__jitter=0.02)))
    item = next(a for a in rep["assumptions"] if a["name"].startswith("tau below the delay"))
    assert item["holds"] is None and "jitter" in item["detail"]


@pytest.mark.parametrize("bad", [math.nan, -0.2, math.inf, 0.0, None])
def test_bad_numbers_are_never_printed_as_bounds(bad):
    rep = {
        "tau_star": bad,
        "tau_star_not_applicable": "x",
        "delay_margin": {
            "continuous_s": bad,
            "sampled_s": bad,
            "dt": 0.01,
            "worst_eigenvalue": [1, 0],
        },
    }
    lines = format_margin(rep)
    assert lines == ["tau_star: not applicable: x"]
    ok = {"continuous_s": 0.3, "sampled_s": bad, "dt": 0.01, "worst_eigenvalue": [1.0, 0.0]}
    (line,) = format_margin({"delay_margin": ok})
    assert line == "delay_margin: continuous 0.3 s; worst eigenvalue 1+0i"


# --------------------------------------------------------------------- horizons
def test_the_noise_horizon_formula():
    rep = report(build(scenario("paper/fig04_fixed_graph.yaml", physics__pose_noise=0.01)))
    assert rep["sigma_horizon_noise_s"] == pytest.approx(math.log(100) / 0.3)
    assert rep["sigma_horizon_s"] > 100  # rounding: ~105 s for the paper's robots
    assert "sigma_horizon_noise_s" not in report(build(scenario("paper/fig04_fixed_graph.yaml")))
    assert "sigma_horizon_s: 104.8 (float64 rounding)" in format_report(rep)


def _commands(sigma: float, duration: float):
    """v1 (K, m) of fig04 run kinematically with the controller measuring the poses with
    Gaussian position noise sigma (what physics.pose_noise does in dynamic mode); the
    record keeps the truth."""
    from coopsim.simulation import Simulation

    sim = Simulation(scenario("paper/fig04_fixed_graph.yaml", duration=duration), check=False)
    plant, rng = sim.plant, np.random.default_rng(1)
    exact = plant.state

    def measured():
        y = np.array(exact(), dtype=float)  # (m, 3), or (B, m, 3) for a batched plant
        y[..., :2] += sigma * rng.standard_normal(y[..., :2].shape)
        return y

    plant.true_state, plant.state = exact, measured
    a = sim.run().arrays
    cmd = a["cmd"].reshape(-1, sim.built.m, 2)
    return a["t"][: cmd.shape[0]], cmd[..., 0]


def test_pose_noise_takes_over_the_command_at_the_noise_horizon():
    """x3 = q3 e^{gamma t} amplifies position noise sigma: the command's error (noisy run
    minus noise-free run, max over robots) reaches 1 unit/s near ln(1/sigma)/gamma, and
    100x less noise buys ln(100)/gamma = 15.4 s more. Tolerance: the level-1 crossing of a
    noisy maximum comes 10-25 % early (the max over 5 robots of a Gaussian envelope)."""
    t, clean = _commands(0.0, 35.0)
    crossings = {}
    for sigma in (1e-2, 1e-4):
        rep = report(build(scenario("paper/fig04_fixed_graph.yaml", physics__pose_noise=sigma)))
        _, noisy = _commands(sigma, 35.0)
        err = np.abs(noisy - clean).max(axis=1)
        crossings[sigma] = t[np.flatnonzero(err > 1.0)[0]]
        horizon = rep["sigma_horizon_noise_s"]
        assert 0.7 * horizon < crossings[sigma] < 1.05 * horizon, (sigma, crossings[sigma], horizon)
    assert crossings[1e-4] - crossings[1e-2] == pytest.approx(math.log(100) / 0.3, rel=0.1)

"""Bad input: each kind of mistake gives its clear message and exit code 2."""

from __future__ import annotations

import pytest

from coopsim.cli import main

from conftest import SCENARIOS, assert_cli_error

FIG04 = str(SCENARIOS / "paper" / "fig04_fixed_graph.yaml")


@pytest.mark.parametrize(
    ("sets", "expected"),
    [
        (["controler.gamma=0.3"], "controler: Extra inputs are not permitted"),
        (["controller.gama=0.3"], "controller.gama: Extra inputs are not permitted"),
        (["duration=abc"], "duration: Input should be a valid number"),
        (["duration=-1"], "duration: Input should be greater than 0"),
        (["graph={edges: [[1, 7]]}"], "graph.edges[0]: node 7 is not a robot; robots are 1..5"),
        (["graph={edges: [[0, 1]]}"], "node 0 is the virtual agent"),
        (["comms.delay=0.105"], "comms.delay: 0.105 s is not a whole number of control steps"),
        (["graph={edges: [[1, 2], [3, 4]]}"], "spanning tree (Assumption 1)"),
        (["controller.gamma=0.5", "controller.mu=[-0.8]"], "gamma in (0, Re lambda2(L))"),
        (["controller.gamma=0.5"], "Omega Hurwitz"),
        (["agents.formation=[[0, 0]]"], "formation has 1 offsets for 5 robots"),
        (["controller.mu=[-0.3, 0.1]"], "controller.mu: needs n - 2 = 1 values"),
        (["controller.beta=0"], "beta must be nonzero"),
        (["switching={graphs: [{family: path}, {family: cycle}]}"], "give exactly one of graph"),
        (["comms.loss={model: bernoulli, p: 1.5}"], "comms.loss.p: Input should be less than"),
        (["duration=.inf"], "duration: Input should be a finite number"),
        (["comms.delay=.nan"], "comms.delay: Input should be a finite number"),
        (["agents.initial_poses[0]=1"], "list indices are not keys"),
        (["comms.jitter=0.5"], "tau < tau* (eq. 31): tau = 0.5"),
    ],
)
def test_bad_input_exits_2_with_a_clear_message(capsys, sets, expected):
    run = ["run", FIG04, "--no-plots"]
    if not any(s.startswith("duration") for s in sets):
        run += ["--duration", "0.1"]
    assert_cli_error(capsys, run, sets, expected)


def test_failed_assumption_runs_when_the_user_overrides(tmp_path, capsys):
    args = [
        "run",
        FIG04,
        "--no-plots",
        "--duration",
        "1",
        "--out",
        str(tmp_path),
        "--set",
        "graph={edges: [[1, 2], [3, 4]]}",
        "--set",
        "checks.enforce=false",
    ]
    assert main(args) == 0
    assert (tmp_path / "summary.json").is_file()


def test_missing_file_and_bad_yaml(tmp_path, capsys):
    assert main(["check", str(tmp_path / "nope.yaml")]) == 2
    bad = tmp_path / "bad.yaml"
    bad.write_text("name: [unclosed\n")
    assert main(["check", str(bad)]) == 2
    assert "not valid YAML" in capsys.readouterr().err


def test_switching_instants_must_lie_on_the_grid(capsys):
    f = str(SCENARIOS / "paper" / "fig08_switching.yaml")
    assert main(["check", f, "--set", "control_step=0.2", "--duration", "1.0"]) == 2
    assert "control_step (eq. 64 switches every 0.5 s)" in capsys.readouterr().err


def test_check_prints_the_theory_and_json(capsys):
    import json

    assert main(["check", str(SCENARIOS / "paper" / "fig05_delay.yaml"), "--json"]) == 0
    rep = json.loads(capsys.readouterr().out)
    assert rep["theorem"] == "Theorem 5"
    assert 0.37 < rep["tau_star"] < 0.38


def test_exponent_notation_is_a_number(capsys):
    assert main(["check", FIG04, "--set", "comms.delay=1e-1"]) == 0
    assert "Theorem 5" in capsys.readouterr().out


def test_proximity_graph_needs_robots(capsys):
    f = str(SCENARIOS / "chained_n4_theorem1.yaml")
    assert main(["check", f, "--set", "graph=null", "--set", "proximity={range: 5.0}"]) == 2
    assert "proximity graph needs robots" in capsys.readouterr().err


def test_theorem4_fixed_virtual_agent_needs_alpha1_above_gamma(capsys):
    f = str(SCENARIOS / "theorem4_switching_virtual.yaml")
    assert main(["check", f, "--set", "virtual_agent.weight=0.1"]) == 2
    assert "[FAIL] alpha1 = virtual_agent.weight > gamma" in capsys.readouterr().out


@pytest.mark.parametrize(
    ("rel", "sets", "expected"),
    [  # found by the property-based tests: each was a traceback
        ("chained_n5_theorem2.yaml", ["controller.beta=2.5e271"], "controller.beta"),
        ("chained_n5_theorem2.yaml", ["controller.beta=-3.7e-204"], "controller.beta"),
        ("paper/fig11_tracking_delay.yaml", ["controller.alpha=[7.8e269]"], "controller.alpha"),
        ("paper/fig10_virtual_tracking.yaml", ["reference.v1d=1e300"], "reference"),
    ],
)
def test_extreme_numbers_are_clear_errors(capsys, rel, sets, expected):
    assert_cli_error(capsys, ["check", str(SCENARIOS / rel)], sets, expected)


def test_a_tiny_control_step_does_not_hang_the_margin_search(capsys):
    """The sampled-data margin is searched over whole-step delays; at 1e-6 s steps that
    would be 10^5+ polynomials: beyond MAX_SAMPLED_STEPS it is not computed. (0.1 s of
    duration: check's feasibility report runs the kinematic loop over the duration, 10^4
    ticks here; over 1 s, 10^5 ticks took ~25 of the 30 s on a slow machine.)"""
    import time

    from coopsim.cli import main

    t0 = time.perf_counter()
    code = main(
        ["check", str(SCENARIOS / "paper" / "fig05_delay.yaml"), "--set", "control_step=1e-5",
         "--set", "comms.delay=0.1", "--set", "duration=0.1"]
    )  # fmt: skip
    assert code in (0, 2) and time.perf_counter() - t0 < 30
    assert "Traceback" not in capsys.readouterr().err

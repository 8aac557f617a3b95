"""The continuous hold (``control_hold: continuous``, coopsim.sim.continuous): the law
evaluated at each RK4 stage, delayed messages from a dense Hermite history.

The targets (issue): Theorem 1 on unbalanced digraphs to |q2 - c2| / |c2| <= 1e-4 and
|q1 - c1| <= 1e-6 at dt = 0.01; Theorems 2, 5, 8, 12 to their predicted limits within
1e-4; fourth order in dt, measured by halving it. Each limit test runs the zero-order hold
beside it, so it fails if the continuous hold were the zoh. Where a scenario file's own
parameters leave a continuous-time transient above 1e-4 at its end, the override is
named: the probe's path graph converges as e^{-(lambda2 - gamma) t} = e^{-0.08 t};
Figs. 10-11's alpha_3 = 5 gives z3 a ~10 s time constant. The orders are measured on
differences between successive dt (the continuous-time transient cancels); on robots over
10 s, as x_k = q_k e^{(k-2) gamma t} amplifies rounding to ~1e-6 by t = 60 s.
"""

from __future__ import annotations

import re

import numpy as np
import pytest

from coopsim.errors import ConfigError
from coopsim.model.graphs import Digraph
from coopsim.runner import run_batch, run_scenario
from coopsim.sim.comms import FixedTopology
from coopsim.sim.continuous import ContinuousLoop, History, StreamChannel, Streams
from coopsim.simulation import Simulation
from user_laws import DriftConsensus

from conftest import SCENARIOS, assert_cli_error, scenario, scenario_files

# unbalanced digraphs (non-uniform left eigenvector): a directed 5-cycle with two chords
# (Re lambda2 = 1.23), and the bidirectional path plus 1 -> 3, 1 -> 5 (eigenvalues 0, 1, 2,
# 3, 4: distinct and real, Assumption 4; tau* = 0.340 s at gamma = 0.3)
CHORDS = "{edges: [[1,2],[2,3],[3,4],[4,5],[5,1],[1,3],[2,4]]}"
PATH_PLUS = "{edges: [[1,2],[2,1],[2,3],[3,2],[3,4],[4,3],[4,5],[5,4],[1,5],[1,3]]}"
T1 = ("paper/fig04_fixed_graph.yaml", {"graph": CHORDS, "controller__mu": "[-0.8]"})
T5 = ("theorem5_chained_probe.yaml", {"graph": PATH_PLUS})  # delay 0.1 s
T12 = ("paper/fig11_tracking_delay.yaml", {"controller__alpha": "[20.0]"})


def run(rel, hold="continuous", **sets):
    res = run_scenario(scenario(rel, control_hold=hold, **sets))
    assert res.summary["status"] == "completed", res.summary.get("cause")
    return res


def test_theorem1_unbalanced_digraph_meets_both_limits():
    rel, sets = T1
    res = run(rel, duration=60.0, **sets)
    assert res.theory["theorem"] == "Theorem 1"
    w = res.built.graphs[0].left_eigenvector()
    assert not np.allclose(w, w.mean())  # unbalanced
    q, c = res.arrays["q"][-1], np.array(res.theory["c_predicted"])
    assert np.abs(q[:, 0] - c[0]).max() <= 1e-6
    assert np.abs(q[:, 1] - c[1]).max() / abs(c[1]) <= 1e-4
    assert np.abs(q[:, 2]).max() <= 1e-6
    assert res.summary["metrics"]["limit_error"]["time_to_tolerance"] is not None
    zoh = run(rel, "zoh", duration=60.0, **sets)
    q = zoh.arrays["q"][-1]
    assert np.abs(q[:, 1] - c[1]).max() / abs(c[1]) > 1e-2  # the issue: 4% under the zoh
    assert zoh.summary["metrics"]["limit_error"]["time_to_tolerance"] is None


@pytest.mark.parametrize(
    ("theorem", "rel", "sets"),
    [
        ("Theorem 2", "theorem2_virtual_agent.yaml", {}),
        ("Theorem 3", "paper/fig08_switching.yaml", {"controller__mu": "[-0.8]"}),
        ("Theorem 5", T5[0], T5[1]),
        ("Theorem 8", "paper/fig10_virtual_tracking.yaml", {"controller__alpha": "[20.0]"}),
        ("Theorem 12", T12[0], T12[1]),
    ],
)
def test_theorems_meet_their_predicted_limits(theorem, rel, sets):
    sets = {"duration": 40.0 if theorem in ("Theorem 8", "Theorem 12") else 60.0, **sets}
    errs = {}
    for hold in ("continuous", "zoh"):
        res = run(rel, hold, **sets)
        assert res.theory["theorem"] == theorem
        q, c = res.arrays["q"][-1], res.theory.get("c_predicted")
        target = np.array(c) if c is not None else res.built.reference_table.qd[-1]
        errs[hold] = np.abs(q - target).max()
    assert errs["continuous"] <= 1e-4
    if theorem != "Theorem 2":  # the zoh's O(dt) error (Theorem 2's limit is 0: it vanishes)
        assert errs["zoh"] > 10 * errs["continuous"]


@pytest.mark.parametrize(
    ("rel", "sets", "dts"),
    [
        (*T1, (0.04, 0.02, 0.01)),  # robots (RK4 on (56)), no delay
        (*T5, (0.02, 0.01, 0.005)),  # chained, delay 0.1 s: 5, 10, 20 steps
        (*T12, (0.02, 0.01, 0.005)),  # tracking, robots, delay
    ],
)
def test_fourth_order_in_dt(rel, sets, dts):
    """Halving dt divides the error by 16: differences of the final state between
    successive dt, so the continuous-time transient cancels."""
    q = [run(rel, control_step=dt, duration=10.0, **sets).arrays["q"][-1] for dt in dts]
    d1, d2 = np.abs(q[0] - q[1]).max(), np.abs(q[1] - q[2]).max()
    assert 12 < d1 / d2 < 20, (d1, d2)


def test_delays_need_not_be_whole_steps():
    """A delay of 12.34 steps runs to the limit, a per-link one of 15.5 steps and one under
    a step converge as dt is halved; the zoh refuses them. With a delay inside a step, the
    kink at t = tau (the constant history meets the moving one) is stepped exactly; the
    later ones (2 tau, ...) are not, so the order drops to between 2 and 4."""
    rel, sets = T5
    with pytest.raises(ConfigError, match=r"comms\.delay"):
        run(rel, "zoh", comms__delay=0.1234, **sets)
    res = run(rel, comms__delay=0.1234, **sets)
    c = np.array(res.theory["c_predicted"])
    assert np.abs(res.arrays["q"][-1] - c).max() <= 1e-4
    for comms in (
        "{delay: 0.1, link_delays: [{from: 1, to: 2, delay: 0.155}]}",
        "{delay: 0.0007}",  # under a step: read from the newest cubic, extrapolated
    ):
        q = [
            run(rel, control_step=dt, duration=4.0, comms=comms, checks__enforce=False, **sets)
            for dt in (0.02, 0.01, 0.005)
        ]
        q = [r.arrays["q"][-1] for r in q]
        d1, d2 = np.abs(q[0] - q[1]).max(), np.abs(q[1] - q[2]).max()
        assert d1 / d2 > 3 and d2 < 1e-6, (comms, d1, d2)


# --- the history and the streams on tiny inputs -----------------------------------------


def test_hermite_history_is_fourth_order_and_matches_the_ticks():
    errs = []
    for h in (0.1, 0.05):
        ticks = np.arange(0, 41) * h
        hist = History(np.sin(np.zeros((1, 1, 1))), h, size=64)
        for k, t in enumerate(ticks):
            hist.put(k, np.full((1, 1, 1), np.sin(t)))
            hist.put_slope(k, np.full((1, 1, 1), np.cos(t)))
        s = np.linspace(0.3, 1.7, 57)[None, :]
        got = hist.at(s, np.zeros(57, dtype=np.int64))[0, :, 0]
        errs.append(np.abs(got - np.sin(s[0])).max())
        on = hist.at(ticks[None, 3:9], np.zeros(6, dtype=np.int64))[0, :, 0]
        np.testing.assert_allclose(on, np.sin(ticks[3:9]), rtol=0, atol=2e-16)
        assert hist.at(np.array([[-0.3]]), np.zeros(1, dtype=np.int64))[0, 0, 0] == 0.0  # y(0)
    assert 13 < errs[0] / errs[1] < 19


class Draws:
    """A stand-in generator: ``random(n)`` returns the next row of ``rows``."""

    def __init__(self, rows):
        self.rows = list(rows)

    def random(self, n):
        return np.full(n, self.rows.pop(0))


def stream(channel, draws, ticks, *, dt=0.01):
    """Agent 1 hears agent 0; y_j(t) = (j + 1) t, so r_1(t) = y_1(s) - y_0(s) = s, the
    send time used. Returns the Streams after ticks 0..``ticks`` - 1: it answers for times
    in the last step, [(ticks - 1) dt, ticks dt]."""
    net = Streams(
        [FixedTopology(Digraph.from_edges(2, [(0, 1)]))],
        n_nodes=2,
        m=2,
        channels=[channel],
        rngs=[Draws(draws)],
        dt=dt,
    )
    for k in range(ticks):
        t = k * dt
        net.begin(k, np.array([[[t], [2 * t]]]), None)
        net.slope(k, np.array([[[1.0], [2.0]]]), None)
    return net


def r_at(net, t):
    return net.relative(np.array([t]), None, None, None)[0][0, 1, 0]


def test_a_lost_packet_holds_the_last_value_until_a_newer_slice_arrives():
    # delay 2 steps; packet 3 (the signal over [0.03, 0.04]) is lost
    ch = StreamChannel(delay=0.02, loss="bernoulli", p=0.5)
    draws = [0.9, 0.9, 0.9, 0.1] + [0.9] * 4
    assert r_at(stream(ch, draws, 5), 0.045) == pytest.approx(0.025)  # y(t - 0.02)
    net = stream(ch, draws, 6)
    assert r_at(net, 0.05) == pytest.approx(0.03)  # slice 2 played to its end ...
    assert r_at(net, 0.059) == pytest.approx(0.03)  # ... and held while slice 3 is missing
    assert r_at(stream(ch, draws, 7), 0.0605) == pytest.approx(0.0405)  # slice 4, at 0.06


def test_a_long_outage_holds_the_value_beyond_the_history_ring():
    ch = StreamChannel(delay=0.02, loss="bernoulli", p=0.5)
    net = stream(ch, [0.9] * 3 + [0.1] * 40 + [0.9] * 5, 45)
    assert net.history.stale(np.array([[0.03]])).all()  # the ring moved on
    assert r_at(net, 0.445) == pytest.approx(0.03)
    _, age = net.relative(np.array([0.44]), None, None, None, tick=True)
    assert age[0, 1] == 41  # (0.44 - 0.03) / dt, in steps


def test_jitter_delays_slices_and_the_newest_wins():
    # delay 0.02 + 0.03 U: slice 3 is slow (0.05: arrives at 0.08), slice 4 fast (0.02)
    ch = StreamChannel(delay=0.02, jitter=0.03)
    draws = [0.0, 0.0, 0.0, 1.0] + [0.0] * 5
    assert r_at(stream(ch, draws, 6), 0.055) == pytest.approx(0.03)  # 3 not here: hold
    assert r_at(stream(ch, draws, 7), 0.065) == pytest.approx(0.045)  # 4 skips ahead
    assert r_at(stream(ch, draws, 9), 0.085) == pytest.approx(0.065)  # late 3: ignored


def test_the_paper_channel_is_y_of_t_minus_tau():
    for ticks in (1, 2, 4, 8):
        net = stream(StreamChannel(delay=0.0237), [], ticks)
        for t in np.linspace(ticks - 1, ticks, 5) * 0.01:
            assert r_at(net, t) == pytest.approx(max(t - 0.0237, 0.0), abs=1e-15)


# --- the run as a whole ------------------------------------------------------------------


def test_same_seed_same_arrays_and_the_seed_matters():
    scn = scenario("lossy_network.yaml", control_hold="continuous", duration=5.0)
    a, b = run_scenario(scn).arrays, run_scenario(scn).arrays
    for key in a:
        np.testing.assert_array_equal(a[key], b[key], err_msg=key)
    other = run_scenario(
        scenario("lossy_network.yaml", control_hold="continuous", duration=5.0, seed=8)
    )
    assert not np.array_equal(other.arrays["q"], a["q"])
    assert (a["age"] > 10).any()  # loss made some messages older than the 10-step delay


def test_a_batch_gives_each_run_what_it_gives_alone():
    from coopsim.config import load_scenario

    f = SCENARIOS / "paper" / "fig05_delay.yaml"
    sets = [
        ["comms.delay=0.05"],
        ["comms.delay=0.1234", "controller.gamma=0.25"],
        ["comms.link_delays=[{from: 1, to: 2, delay: 0.155}]"],
        ["comms.loss={model: bernoulli, p: 0.2}", "seed=3"],
        ["comms.jitter=0.03", "seed=4"],
        ["output.divergence_bound=20"],  # diverges early: frozen while the others go on
    ]
    base = ["duration=2", "checks.enforce=false", "control_hold=continuous"]
    scns = [load_scenario(f, [*base, *s]) for s in sets]
    batch = run_batch(scns)
    assert batch[-1].summary["status"] == "diverged"
    for scn, res in zip(scns, batch, strict=True):
        alone = run_scenario(scn)
        assert res.summary["t_end"] == alone.summary["t_end"]
        for key in ("t", "s", "state", "q", "u", "cmd", "age", "graph"):
            np.testing.assert_array_equal(res.arrays[key], alone.arrays[key], err_msg=key)


def test_the_simulation_api_and_a_users_command():
    sim = Simulation(scenario(*T12[:1], control_hold="continuous", duration=0.5))
    assert isinstance(sim._loop, ContinuousLoop)
    sim.step()
    assert sim.messages.shape == (5, 2)
    box = sim.inbox
    assert box["sender"].shape == (box["src"].size, 2) and (box["age"] == 10).all()
    x0 = sim.state
    sim.step(np.tile([1.0, 0.5], (5, 1)))  # (v1, v2) held for one step
    v = 1.0
    th = x0[:, 2] + 0.5 * 0.01
    assert np.allclose(sim.state[:, 2], th, atol=1e-15)
    chord = 2 * v / 0.5 * np.sin(0.5 * 0.01 / 2)  # the exact arc, to RK4's accuracy
    assert np.allclose(sim.state[:, 0], x0[:, 0] + chord * np.cos(x0[:, 2] + 0.0025), atol=1e-12)
    res = sim.run()
    assert res.summary["status"] == "completed" and res.arrays["t"][-1] == pytest.approx(0.5)


def test_a_users_controller_with_delay():
    """On the balanced path, 1^T L = 0: the mean of q1 drifts at exactly 0.5 per second
    whatever the delayed r, while the agents agree."""
    scn = scenario("theorem5_chained_probe.yaml", control_hold="continuous", duration=30.0)
    res = Simulation(scn, controller=DriftConsensus()).run()
    q, q0 = res.arrays["q"][-1], res.arrays["q"][0]
    assert res.summary["status"] == "completed"
    assert np.ptp(q[:, 0]) < 1e-4 and np.ptp(q[:, 1]) < 1e-4
    assert abs(q[:, 0].mean() - (q0[:, 0].mean() + 15.0)) < 1e-12


def test_zoh_stays_the_default_and_keeps_its_loop():
    from coopsim.sim.loop import Loop

    sim = Simulation(scenario("paper/fig05_delay.yaml", duration=0.1))
    assert type(sim._loop) is Loop
    assert sim.built.scenario.control_hold == "zoh"


@pytest.mark.parametrize("rel", scenario_files())
def test_every_scenario_runs_briefly_in_continuous_hold(rel):
    scn = scenario(rel, control_hold="continuous", duration=0.3, checks__enforce=False)
    if scn.faults:  # timed faults act at control ticks: the sampled loop only
        with pytest.raises(ConfigError, match="faults run with control_hold: zoh"):
            run_scenario(scn)
        return
    res = run_scenario(scn)
    assert res.summary["status"] in ("completed", "diverged")
    assert len(res.arrays["t"]) >= 2


# --- bad input -----------------------------------------------------------------------------


def test_dynamic_mode_is_refused_naming_the_key(capsys):
    f = str(SCENARIOS / "paper" / "fig04_fixed_graph.yaml")
    args = ["run", f, "--mode", "dynamic", "--no-plots", "--duration", "0.1"]
    assert_cli_error(capsys, args, ["control_hold=continuous"], "control_hold")


@pytest.mark.parametrize(
    ("sets", "key"),
    [
        ({"governor__enabled": True}, "governor.enabled"),
        ({"safety__enabled": True}, "safety.enabled"),
        ({"physics__time_scale": 2.0}, "physics.time_scale"),
    ],
)
def test_what_acts_on_a_held_command_is_refused(sets, key):
    scn = scenario(
        "paper/fig10_virtual_tracking.yaml", control_hold="continuous", duration=1.0, **sets
    )
    with pytest.raises(ConfigError, match=re.escape(key)) as err:
        Simulation(scn)
    assert "control_hold: continuous" in str(err.value)

"""Timed faults (``faults:``, docs/FAULTS.md): the key's validation and compilation, the
per-interval spanning-tree verdicts of ``check``, and short real runs in both modes.

The runs use one small Theorem 1 scenario (:data:`BASE`): five robots on the
bidirectional path 1 - 2 - 3 - 4 - 5 with weights 5 (Re lambda2 = 5 x 0.382 = 1.91 >
gamma = 1), Omega = gamma + beta mu = -2. Without faults its disagreement falls from 25.5
to 0.0275 in 6 s (a rate of ~1.05 /s); a kinematic run of 6 s takes ~0.05 s of wall time.
"""

from __future__ import annotations

import copy
import json

import numpy as np
import pytest

from coopsim.build import build
from coopsim.cli import main
from coopsim.config import parse_scenario
from coopsim.errors import ConfigError
from coopsim.faults import plan_of, plot_events, remaining_graph
from coopsim.runner import run_batch, run_scenario

BASE = {
    "name": "faults_test",
    "problem": "stationary",
    "duration": 6.0,
    "control_step": 0.01,
    "agents": {
        "model": "unicycle",
        "initial_poses": [
            [-10, -5, 0.1],
            [-5, 6, -0.2],
            [5, 25, 0.3],
            [15, 20, -0.5],
            [25, -10, 0],
        ],
        "formation": [[-6.7, 7.4], [-9.1, -4.1], [1.0, -9.9], [9.8, -2.1], [5.0, 8.7]],
    },
    "graph": {"family": "path", "weights": 5.0},
    "controller": {"gamma": 1.0, "beta": 1.0, "mu": [-3.0]},
}
VIRTUAL = {"virtual_agent": {"to": "all", "weight": 5.0, "law": "fixed"}}
# The raw law on the robots, physical time = controller time (no governor, no filter), at
# the scale the dynamic tests were written for (0.025 m/unit; the default is 0.1).
RAW = {"governor": {"enabled": False}, "safety": {"enabled": False}, "physics": {"scale": 0.025}}


def scn(faults=(), **top):
    d = copy.deepcopy(BASE)
    d.update(copy.deepcopy(top))
    if faults:
        d["faults"] = list(faults)
    return parse_scenario(d, source="test_faults")


def disagreement(q: np.ndarray, robots=None) -> np.ndarray:
    """max |q_j - mean q| over the robots (0-based) ``robots`` (all: None), per row."""
    q = q if robots is None else q[..., robots, :]
    return np.abs(q - q.mean(axis=-2, keepdims=True)).max(axis=(-1, -2))


def at(arrays: dict, t: float) -> int:
    return int(np.searchsorted(arrays["t"], t - 1e-9))


# --- validation and compilation --------------------------------------------------------


@pytest.mark.parametrize(
    ("faults", "field", "expected"),
    [
        ([{"kind": "stop", "at": 1, "until": 0.5, "robots": [1]}], "faults[0].until",
         "must be after at = 1 s"),
        ([{"kind": "stop", "at": 1, "until": 1, "robots": [1]}], "faults[0].until",
         "must be after at = 1 s"),
        ([{"kind": "stop", "at": 1, "robots": [7]}], "faults[0].robots[0]",
         "robot 7 is not a robot; robots are 1..5"),
        ([{"kind": "stop", "at": 1, "robots": [0]}], "faults[0].robots[0]",
         "0 is the virtual agent"),
        ([{"kind": "stop", "at": 1, "robots": [2, 2]}], "faults[0].robots", "lists a robot twice"),
        ([{"kind": "stop", "at": 1}], "faults[0].robots", "stop needs the robots"),
        ([{"kind": "link_down", "at": 1, "links": [[1, 3]]}], "faults[0].links[0]",
         "[1, 3] is not a link of the graph"),
        ([{"kind": "link_down", "at": 1, "links": [[0, 1]]}], "faults[0].links[0]",
         "node 0 is not a node; nodes are 1..5"),
        ([{"kind": "link_down", "at": 1, "robots": [1]}], "faults[0].links",
         "link_down needs links"),
        ([{"kind": "rejoin", "at": 1, "robots": [2]}], "faults[0].robots[0]",
         "rejoin ends an earlier leave that has no until, and there is none"),
        ([{"kind": "leave", "at": 1, "until": 2, "robots": [2]},
          {"kind": "rejoin", "at": 3, "robots": [2]}], "faults[1].robots[0]", "there is none"),
        ([{"kind": "link_up", "at": 1, "links": [[1, 2]]}], "faults[0].links[0]",
         "link [1, 2] is up at 1 s"),
        ([{"kind": "leave", "at": 1, "robots": [2]}, {"kind": "leave", "at": 2, "robots": [2]}],
         "faults[1].robots[0]", "robot 2 is already out of the network (faults[0]"),
        ([{"kind": "link_down", "at": 1, "links": [[1, 2]]},
          {"kind": "link_up", "at": 1, "links": [[1, 2]]}], "faults[1].at", "before it starts"),
        ([{"kind": "rejoin", "at": 1, "until": 2, "robots": [2]}], "faults[0].until",
         "rejoin is an instant"),
        ([{"kind": "wheel_stuck", "at": 1, "robots": [2]}], "faults[0].wheel",
         "wheel_stuck needs the wheel: left or right"),
        ([{"kind": "stop", "at": 1, "robots": [2], "wheel": "left"}], "faults[0].wheel",
         "stop is not a wheel fault"),
        ([{"kind": "stop", "at": 1, "robots": [2], "value": 1}], "faults[0].value",
         "stop takes no value"),
        ([{"kind": "loss_burst", "at": 1, "value": 1.5}], "faults[0].value", "in (0, 1]"),
        ([{"kind": "torque_limit", "at": 1, "robots": [1], "value": 0}], "faults[0].value",
         "must be positive"),
        ([{"kind": "pose_bias", "at": 1, "robots": [1], "value": 0.3}], "faults[0].value",
         "the position bias [bx, by]"),
        ([{"kind": "stop", "at": 1.005, "robots": [2]}], "faults[0].at",
         "not a whole number of control steps"),
        ([{"kind": "delay_spike", "at": 1, "value": 0.015}], "faults[0].value",
         "not a whole number of control steps"),
        ([{"kind": "explode", "at": 1, "robots": [2]}], "faults[0].kind", "Input should be"),
        ([{"kind": "stop", "at": 1, "robots": [2], "colour": "red"}], "faults[0].colour",
         "Extra inputs are not permitted"),
    ],
)  # fmt: skip
def test_bad_faults_name_the_field(faults, field, expected):
    with pytest.raises(ConfigError) as exc:
        build(scn(faults))
    assert exc.value.field == field
    assert expected in str(exc.value)


def test_kinematic_mode_refuses_robot_physics_faults(capsys, tmp_path):
    path = tmp_path / "f.yaml"
    faults = [
        {"kind": "stop", "at": 1, "robots": [1]},
        {"kind": "leave", "at": 1, "robots": [2]},
        {"kind": "wheel_stuck", "at": 1, "robots": [3], "wheel": "left"},
    ]
    path.write_text(json.dumps({**BASE, "faults": faults}))
    assert main(["run", str(path), "--no-plots", "--out", str(tmp_path / "o")]) == 2
    err = capsys.readouterr().err
    assert "faults[2].kind: wheel_stuck" in err and "dynamic mode only" in err, err
    assert "run with --mode dynamic" in err and "Traceback" not in err
    for kind, extra in [("torque_limit", {"value": 0.5}), ("friction", {"value": 0.1}),
                        ("wheel_zero_torque", {"wheel": "right"})]:  # fmt: skip
        with pytest.raises(ConfigError, match=f"faults\\[0\\].kind.*{kind}"):
            run_scenario(scn([{"kind": kind, "at": 1, "robots": [1], **extra}]))


def test_chained_agents_refuse_sensor_faults():
    chained = {
        "agents": {"model": "chained", "n": 3, "initial_states": [[1, 2, 3], [0, 1, -1]]},
        "graph": {"family": "path"},
        "controller": {"gamma": 0.3, "beta": 1.0, "mu": [-0.8]},
    }
    faults = [{"kind": "pose_bias", "at": 1, "robots": [1], "value": [0.1, 0.0]}]
    with pytest.raises(ConfigError, match=r"faults\[0\].kind.*chained-form agents have no pose"):
        run_scenario(scn(faults, **chained, duration=1.0))


def test_leave_until_and_leave_then_rejoin_compile_alike():
    a = build(scn([{"kind": "leave", "at": 0.5, "until": 1.5, "robots": [5]}])).faults
    b = build(
        scn(
            [
                {"kind": "rejoin", "at": 1.5, "robots": [5]},
                {"kind": "leave", "at": 0.5, "robots": [5]},
            ]
        )
    ).faults
    (ea,) = a.events
    eb = next(e for e in b.events if e.kind == "leave")
    assert (ea.start, ea.end, ea.robots) == (eb.start, eb.end, eb.robots) == (50, 150, (4,))
    assert eb.index == 1  # the place in the file, for messages and labels
    assert a.intervals(600) == b.intervals(600) == [(0, 50), (50, 150), (150, 600)]
    assert [e.active(k) for k in (49, 50, 149, 150) for e in [ea]] == [False, True, True, False]


def test_links_are_compiled_to_network_nodes():
    down = {"kind": "link_down", "at": 1, "until": 2, "links": [[0, 2], [1, 2]]}
    (e,) = build(scn([down], **VIRTUAL)).faults.events
    assert e.links == ((0, 2), (1, 2))  # node 0 the virtual agent, robot j node j
    assert e.label() == "links 0->2, 1->2 down"
    assert e.summary(0.01)["links"] == [[0, 2], [1, 2]]
    assert build(scn()).faults is None
    del down["until"]  # open-ended: one event per link, so that a link_up can end each
    split = build(scn([down], **VIRTUAL)).faults.events
    assert [x.links for x in split] == [((0, 2),), ((1, 2),)]


# --- theory per interval ---------------------------------------------------------------


def test_remaining_graph_keeps_or_loses_the_spanning_tree():
    built = build(scn(**VIRTUAL))
    (g,) = built.graphs
    up = np.ones(6, dtype=bool)
    assert remaining_graph(g, up, set())["spanning_tree"]
    middle = up.copy()
    middle[3] = False  # robot 3 out: robot 4 and 5 still hear the virtual agent
    assert remaining_graph(g, middle, set())["spanning_tree"]
    cut = {(0, j) for j in range(1, 6)}
    out = remaining_graph(g, up, cut)
    assert not out["spanning_tree"]
    assert out["leaders"] == [["the virtual agent 0"], [f"robot {j}" for j in range(1, 6)]]
    built = build(scn())
    out = remaining_graph(built.graphs[0], middle[1:], set())  # no virtual agent: 5 nodes
    assert out["leaders"] == [["robot 1", "robot 2"], ["robot 4", "robot 5"]]
    assert out["balanced"]


def test_check_prints_a_verdict_per_interval(capsys, tmp_path):
    path = tmp_path / "f.yaml"
    faults = [
        {"kind": "leave", "at": 1, "until": 2, "robots": [5]},
        {"kind": "leave", "at": 3, "robots": [3]},
        {"kind": "stop", "at": 4, "until": 5, "robots": [1]},
    ]
    path.write_text(json.dumps({**BASE, "faults": faults}))
    assert main(["check", str(path)]) == 0
    out = capsys.readouterr().out
    lines = [ln for ln in out.splitlines() if ln.startswith("  [") and " t = " in ln]
    assert len(lines) == 6, out
    assert lines[0].startswith("  [ok  ] t = 0..1 s (no fault): spanning tree")
    assert lines[1].startswith("  [ok  ] t = 1..2 s (faults[0]: robot 5 leaves the network)")
    assert lines[3].startswith("  [FAIL] t = 3..4 s (faults[1]: robot 3 leaves the network)")
    assert "independent leaders: robot 1, robot 2 | robot 4, robot 5" in lines[3]
    assert lines[4].startswith("  [FAIL] t = 4..5 s")  # the split dominates the stop
    assert "c_predicted" in out  # the fault-free limit is withdrawn, with a note


# --- (a) a fault that keeps a spanning tree converges; (b) one that splits does not -----


def test_leaf_leaves_and_rejoins_and_the_group_still_converges():
    """Robot 5 (a leaf of the path) is out over [0.5, 1.5) s: the rest keeps a spanning
    tree, and after the rejoin the full graph's rate holds again: from t = 4 to 6 s the
    fault-free run decays at 1.03 /s (a factor 7.8), the faulted one at 0.94 /s (6.6;
    the modes' mix differs, the slowest mode is the same), asserted within 15 %. It ends
    below 2 % of its disagreement at the rejoin and below 0.1 (0.0885 measured)."""
    clean = run_scenario(scn()).arrays
    res = run_scenario(scn([{"kind": "leave", "at": 0.5, "until": 1.5, "robots": [5]}]))
    assert [it["agreement_predicted"] for it in res.theory["fault_intervals"]] == [True] * 3
    a = res.arrays
    d, d0 = disagreement(a["q"]), disagreement(clean["q"])
    assert d[-1] < 0.1 and d[-1] < 0.02 * d[at(a, 1.5)]
    rate, rate0 = np.log(d[at(a, 4.0)] / d[-1]) / 2, np.log(d0[at(clean, 4.0)] / d0[-1]) / 2
    assert rate == pytest.approx(rate0, rel=0.15)
    # while out, robot 5 hears nothing and is not counted: the metric is over robots 1-4
    w = a["working"]
    assert not w[at(a, 1.0), 4] and w[at(a, 1.0), :4].all() and w[at(a, 2.0)].all()
    k = at(a, 1.0)
    assert res.series["disagreement"][k] == pytest.approx(disagreement(a["q"][k], [0, 1, 2, 3]))
    rejoin = run_scenario(
        scn(
            [
                {"kind": "leave", "at": 0.5, "robots": [5]},
                {"kind": "rejoin", "at": 1.5, "robots": [5]},
            ]
        )
    ).arrays
    np.testing.assert_array_equal(rejoin["q"], a["q"])  # the same fault, written two ways


def test_a_redundant_link_down_keeps_agreement():
    """The cycle 1-2-3-4-5-1 without its links 1<->2 is the path 2-3-4-5-1: still a
    spanning tree, and the disagreement ends at 0.0007 (fault-free cycle: below 1e-4)."""
    res = run_scenario(
        scn([{"kind": "link_down", "at": 0.5, "links": [[1, 2], [2, 1]]}],
            graph={"family": "cycle", "weights": 5.0})
    )  # fmt: skip
    assert res.theory["fault_intervals"][1]["agreement_predicted"] is True
    assert disagreement(res.arrays["q"][-1]) < 0.005  # from 25.5: a factor 5000


def test_middle_robot_leaving_splits_the_path_as_check_predicts():
    """Robot 3 leaves the path at 0.5 s for good: {1, 2} and {4, 5} are two groups
    (``check``: no spanning tree). Each agrees within itself (3e-4, 7e-4 at 6 s) while
    their means stay 2.3 apart, over 1000 times the within-group disagreement."""
    res = run_scenario(scn([{"kind": "leave", "at": 0.5, "robots": [3]}]))
    last = res.theory["fault_intervals"][-1]
    assert last["agreement_predicted"] is False
    assert last["graphs"][0]["leaders"] == [["robot 1", "robot 2"], ["robot 4", "robot 5"]]
    q = res.arrays["q"][-1]
    left, right = disagreement(q, [0, 1]), disagreement(q, [3, 4])
    gap = np.abs(q[[0, 1]].mean(axis=0) - q[[3, 4]].mean(axis=0)).max()
    assert max(left, right) < 2e-3 and gap > 1.0 and gap > 1000 * max(left, right)
    q0 = res.arrays["q"][at(res.arrays, 0.5)]
    assert disagreement(q0, [0, 1]) > 1.0 and disagreement(q0, [3, 4]) > 1.0  # they did fall


def test_virtual_agent_cut_off_the_robots_agree_elsewhere():
    """Theorem 2: every robot hears the virtual agent (the limit is q = 0). With all its
    links down from 0.5 s the robots still agree (the path keeps them together) but at
    ~1.6, not at 0: the root is cut off, as ``check`` says (fault-free: |q| = 0.024)."""
    cut = [{"kind": "link_down", "at": 0.5, "links": [[0, j] for j in range(1, 6)]}]
    clean = run_scenario(scn(**VIRTUAL)).arrays["q"][-1]
    res = run_scenario(scn(cut, **VIRTUAL))
    it = res.theory["fault_intervals"][1]
    assert it["agreement_predicted"] is False and "the virtual agent 0 |" in it["verdict"]
    q = res.arrays["q"][-1]
    assert disagreement(q) < 0.05
    assert np.abs(clean).max() < 0.05 and np.abs(q).max() > 1.0


# --- comms faults ----------------------------------------------------------------------


def test_delay_spike_and_loss_burst_age_the_messages():
    spike = run_scenario(
        scn([{"kind": "delay_spike", "at": 1, "until": 2, "value": 0.05}], duration=3.0)
    ).arrays
    age = spike["age"]
    assert (age[: at(spike, 1.0)] == 0).all()  # no delay outside the spike
    assert (age[at(spike, 1.06) : at(spike, 2.0)] == 5).all()  # sent in the spike: 5 ticks
    assert (age[at(spike, 2.06) :] == 0).all()
    burst = run_scenario(
        scn([{"kind": "loss_burst", "at": 1, "until": 2, "value": 0.7, "robots": [1]}],
            duration=3.0, seed=3)
    ).arrays  # fmt: skip
    old = burst["age"][at(burst, 1.0) : at(burst, 2.0)]
    assert (old[:, [0, 1]] > 0).any() and (old[:, [3, 4]] == 0).all()  # links of robot 1 only


# --- (d) sensor faults; (g) determinism --------------------------------------------------


@pytest.mark.parametrize("mode", ["kinematic", pytest.param("dynamic", marks=pytest.mark.physics)])
def test_sensor_bias_reaches_the_controller_not_the_record(mode):
    faults = [{"kind": "pose_bias", "at": 0, "robots": [2], "value": [3.0, -2.0]},
              {"kind": "heading_bias", "at": 0, "robots": [4], "value": 0.2}]  # fmt: skip
    clean = run_scenario(scn(duration=0.3, **RAW), mode=mode).arrays
    res = run_scenario(scn(faults, duration=0.3, **RAW), mode=mode).arrays
    np.testing.assert_allclose(res["state"][0], BASE["agents"]["initial_poses"], atol=1e-9)
    assert not np.allclose(res["cmd"][0], clean["cmd"][0])  # the law saw the biased poses


def test_noise_faults_are_deterministic_per_seed():
    faults = [{"kind": "pose_noise", "at": 0.5, "until": 1.5, "robots": [1, 3], "value": 0.5},
              {"kind": "heading_noise", "at": 1, "robots": [2], "value": 0.1},
              {"kind": "loss_burst", "at": 1, "until": 1.5, "value": 0.5}]  # fmt: skip
    a = run_scenario(scn(faults, duration=2.0, seed=5)).arrays
    b = run_scenario(scn(faults, duration=2.0, seed=5)).arrays
    c = run_scenario(scn(faults, duration=2.0, seed=6)).arrays
    clean = run_scenario(scn(duration=2.0, seed=5)).arrays
    for key in ("state", "q", "cmd", "age"):
        np.testing.assert_array_equal(a[key], b[key], err_msg=key)
    assert not np.array_equal(a["state"], c["state"])
    k = at(a, 0.5)
    # before the faults: the same run (to rounding: a loss burst puts the run on the comms
    # layer's link path for the whole run, which sums the messages in another order)
    np.testing.assert_allclose(a["state"][: k + 1], clean["state"][: k + 1], rtol=1e-12)
    assert not np.array_equal(a["cmd"][k], clean["cmd"][k])


def test_batched_runs_with_faults_equal_each_run_alone():
    variants = [
        scn([{"kind": "pose_noise", "at": 0.5, "robots": [1], "value": 0.3},
             {"kind": "leave", "at": 0.5, "until": 1.0, "robots": [3]}], duration=2.0, seed=1),
        scn(duration=2.0),
        scn([{"kind": "loss_burst", "at": 0.3, "until": 1.0, "value": 0.5},
             {"kind": "delay_spike", "at": 1.0, "until": 1.5, "value": 0.03},
             {"kind": "stop", "at": 0.2, "robots": [2]}], duration=2.0, seed=2),
    ]  # fmt: skip
    for res, s in zip(run_batch(variants), variants, strict=True):
        alone = run_scenario(s).arrays
        assert set(res.arrays) == set(alone)
        for key in alone:
            np.testing.assert_array_equal(res.arrays[key], alone[key], err_msg=key)


# --- (e) metrics over the working robots -------------------------------------------------


def test_a_stopped_robot_does_not_count_in_the_metrics():
    res = run_scenario(
        scn([{"kind": "stop", "at": 0.5, "until": 1.5, "robots": [3]}], duration=2.0)
    )
    a = res.arrays
    k0, k1 = at(a, 0.5), at(a, 1.5)
    assert (a["cmd"][k0:k1, 2] == 0).all() and (
        a["state"][k0 + 1 : k1 + 1, 2] == a["state"][k0, 2]
    ).all()
    assert (~a["working"][k0:k1, 2]).all() and a["working"][:k0].all() and a["working"][k1:].all()
    k = (k0 + k1) // 2
    four = [0, 1, 3, 4]
    assert res.series["disagreement"][k] == pytest.approx(disagreement(a["q"][k], four))
    assert res.series["disagreement"][k] != pytest.approx(disagreement(a["q"][k]))
    xy = a["state"][k, four, :2]
    off = np.array(BASE["agents"]["formation"])[four]
    dev = (xy - xy.mean(axis=0)) - (off - off.mean(axis=0))
    expect = np.sqrt((dev**2).sum(axis=1).mean())
    assert res.series["formation_error"][k] == pytest.approx(expect)
    assert res.summary["working_at_end"] == [1, 2, 3, 4, 5]
    assert res.summary["faults"][0]["label"] == "robot 3 stops"


def test_metrics_series_with_no_robot_working_is_nan():
    from coopsim.analysis.metrics import series

    q = np.arange(12.0).reshape(2, 2, 3)
    w = np.array([[True, False], [False, False]])
    out = series({"q": q}, working=w)["disagreement"]
    assert out[0] == 0.0 and np.isnan(out[1])


# --- (f) the plots and the video data mark the faults -------------------------------------


def test_plot_events_and_video_frames_mark_the_faults(tmp_path):
    from coopsim.render.data import Sampler, load_run
    from coopsim.render.text import status_line

    faults = [{"kind": "leave", "at": 0.5, "until": 1.0, "robots": [3]},
              {"kind": "stop", "at": 0.7, "robots": [5]}]  # fmt: skip
    s = scn(faults, duration=1.5)
    res = run_scenario(s, out_dir=tmp_path, plots_on=True)
    events = plot_events(res.built.faults, 1.5)
    assert [e[1:] for e in events] == [
        ("faults[0]: robot 3 leaves the network", (2,)),
        ("end of faults[0]", (2,)),
        ("faults[1]: robot 5 stops", (4,)),
    ]
    assert [e[0] for e in events] == pytest.approx([0.5, 1.0, 0.7], abs=1e-12)
    assert (tmp_path / "errors.png").is_file() and (tmp_path / "paths.png").is_file()
    saved = json.loads((tmp_path / "summary.json").read_text())
    assert [f["kind"] for f in saved["faults"]] == ["leave", "stop"]
    run = load_run(tmp_path)
    sampler = Sampler(run, 0.033, 0.08)
    before, during, after = sampler.at(0.3), sampler.at(0.8), sampler.at(1.2)
    assert before.faults == () and before.robot_tags == ("",) * 5
    assert during.faults == ("robot 3 leaves the network", "robot 5 stops")
    assert during.robot_tags == ("", "", "offline", "", "stopped")
    assert after.robot_tags == ("", "", "", "", "stopped")
    nodes = set(during.edges[0]) | set(during.edges[1])
    assert 2 not in nodes and len(during.edges[0]) == len(before.edges[0]) - 4
    assert "FAULT: robot 3 leaves the network; robot 5 stops" in status_line(run, during)


def test_plots_draw_a_line_per_fault_time(monkeypatch, tmp_path):
    from coopsim.analysis import plots

    lines = []
    import matplotlib.axes

    real = matplotlib.axes.Axes.axvline

    def spy(self, x=0, *args, **kw):
        lines.append((x, kw.get("label")))
        return real(self, x, *args, **kw)

    monkeypatch.setattr(matplotlib.axes.Axes, "axvline", spy)
    t = np.linspace(0, 2, 21)
    faults = [(0.5, "faults[0]: robot 3 stops", (2,)), (1.0, "end of faults[0]", (2,))]
    plots.plot_errors(tmp_path / "e.png", t, {"disagreement": np.exp(-t)}, "x", faults=faults)
    assert lines == [
        (0.5, "t = 0.5 s: faults[0]: robot 3 stops"),
        (1.0, "t = 1 s: end of faults[0]"),
    ]


# --- (c) each robot fault changes the MuJoCo run -----------------------------------------


def _dynamic(faults, duration=1.0):
    res = run_scenario(scn(faults, duration=duration, **RAW), mode="dynamic")
    assert res.summary["status"] == "completed", res.summary.get("cause")  # no MuJoCo warning
    return res.arrays


@pytest.fixture(scope="module")
def dynamic_clean():
    return _dynamic([])


@pytest.mark.physics
def test_dynamic_stop_and_wheel_faults(dynamic_clean):
    """Over [0.2, 0.6) s: robot 1 stopped (its servo brakes the wheels to rest within
    ~0.2 s, the chassis coasting on the tyres' grip), robot 2's left wheel stuck (< 0.2
    rad/s: its hinge jammed, the tyre skids), robot 3's right wheel at zero torque; robot
    4's torque limit 0.05 N m from the start (it accelerates from rest: the servo asks
    0.16 N m at the end of the first step without). All back to the model's after 0.6 s."""
    a = _dynamic(
        [{"kind": "stop", "at": 0.2, "until": 0.6, "robots": [1]},
         {"kind": "wheel_stuck", "at": 0.2, "until": 0.6, "robots": [2], "wheel": "left"},
         {"kind": "wheel_zero_torque", "at": 0.2, "until": 0.6, "robots": [3], "wheel": "right"},
         {"kind": "torque_limit", "at": 0, "until": 0.6, "robots": [4], "value": 0.05}]
    )  # fmt: skip
    c = dynamic_clean
    t = a["t"][:-1]
    during, settled = (t >= 0.2) & (t < 0.6), (t >= 0.45) & (t < 0.6)
    speed, torque = a["extra_wheel_speed"], a["extra_wheel_torque"]
    assert (a["cmd"][during, 0] == 0).all() and np.abs(speed[settled, 0]).max() < 0.05
    assert np.abs(c["extra_wheel_speed"][settled, 0]).min() > 1.0  # it would be moving
    assert np.abs(speed[during, 1, 0]).max() < 0.3  # stuck (it turns ~2 rad/s without)
    assert np.abs(c["extra_wheel_speed"][during, 1, 0]).min() > 1.0
    assert (torque[during, 2, 1] == 0).all() and (
        np.abs(c["extra_wheel_torque"][during, 2, 1]) > 0
    ).any()
    limited = t < 0.6
    assert np.abs(torque[limited, 3]).max() <= 0.05 + 1e-12
    assert np.abs(c["extra_wheel_torque"][limited, 3]).max() > 0.1  # at the steps' ends
    k = at(a, 0.2)
    assert np.hypot(*(a["state"][k, 3, :2] - a["state"][0, 3, :2])) < 0.9 * np.hypot(
        *(c["state"][k, 3, :2] - c["state"][0, 3, :2])
    )  # slower off the mark: 1.37 units in 0.2 s against 1.65
    late = t >= 0.7  # the model's own values are back
    assert np.abs(speed[late, 1, 0]).min() > 1.0 and np.abs(torque[late, 2, 1]).max() > 0
    assert not a["working"][at(a, 0.4), :3].any() and a["working"][at(a, 0.4), 3]


@pytest.mark.physics
def test_dynamic_slippery_patch(dynamic_clean):
    """Friction 0.02 under robot 3 from the start: it can accelerate at ~0.2 m/s^2 at
    most, so in 0.5 s it covers 0.5 units instead of 4.3 (the wheels spin)."""
    a = _dynamic([{"kind": "friction", "at": 0, "until": 0.5, "robots": [3], "value": 0.02}])
    k = at(a, 0.5)
    dist = np.hypot(*(a["state"][k, 2, :2] - a["state"][0, 2, :2]))
    dist0 = np.hypot(*(dynamic_clean["state"][k, 2, :2] - dynamic_clean["state"][0, 2, :2]))
    assert dist0 > 3.0 and dist < 0.25 * dist0
    np.testing.assert_array_equal(a["state"][:, 0], dynamic_clean["state"][:, 0])  # others: as is


@pytest.mark.physics
def test_dynamic_batch_with_robot_faults_equals_each_run_alone():
    variants = [
        scn([{"kind": "wheel_stuck", "at": 0.2, "until": 0.4, "robots": [2], "wheel": "right"},
             {"kind": "pose_noise", "at": 0.1, "robots": [1], "value": 0.2}],
            duration=0.6, seed=4, **RAW),
        scn(duration=0.6, **RAW),
        scn([{"kind": "friction", "at": 0, "robots": [1, 2, 3, 4, 5], "value": 0.1},
             {"kind": "leave", "at": 0.3, "robots": [4]}], duration=0.6, **RAW),
    ]  # fmt: skip
    for res, s in zip(run_batch(variants, "dynamic"), variants, strict=True):
        alone = run_scenario(s, mode="dynamic").arrays
        for key in alone:
            np.testing.assert_array_equal(res.arrays[key], alone[key], err_msg=key)


def test_plan_of_is_none_without_faults():
    built = build(scn())
    assert plan_of(built.scenario, built.topology) is None

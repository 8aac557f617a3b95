"""The public Python API: coopsim.Simulation drives the same loop as the CLI."""

from __future__ import annotations

import json

import numpy as np
import pytest

import coopsim
from coopsim import Simulation
from coopsim.errors import ConfigError
from user_laws import DriftConsensus

from conftest import SCENARIOS

FIG04 = SCENARIOS / "paper" / "fig04_fixed_graph.yaml"
CHAINED = SCENARIOS / "chained_n4_theorem1.yaml"


def test_run_matches_the_runner_bit_for_bit():
    from coopsim.config import load_scenario
    from coopsim.runner import run_scenario

    a = Simulation.from_yaml(FIG04, sets=["duration=5"]).run()
    b = run_scenario(load_scenario(FIG04, ["duration=5"]))
    for key in ("state", "q", "u", "cmd", "s"):
        np.testing.assert_array_equal(a.arrays[key], b.arrays[key], err_msg=key)
    assert a.summary["metrics"] == b.summary["metrics"]


def test_step_by_step_equals_run_and_exposes_the_loop():
    sim = Simulation.from_yaml(FIG04, sets=["duration=1"])
    assert sim.time == 0.0 and sim.messages is None
    sim.step()
    assert sim.time == pytest.approx(0.01) and sim.controller_time == pytest.approx(0.01)
    assert sim.messages.shape == (5, 2)  # (sum b (q1_j - q1_l), sum b (x2_j - x2_l))
    assert sim.state.shape == (5, 3) and sim.chained.shape == (5, 3)
    while not sim.done:
        sim.step()
    stepped = sim.result()
    whole = Simulation.from_yaml(FIG04, sets=["duration=1"]).run()
    np.testing.assert_array_equal(stepped.arrays["state"], whole.arrays["state"])
    assert stepped.summary["status"] == "completed"
    with pytest.raises(ConfigError, match="reset"):
        sim.step()
    sim.reset()
    assert sim.time == 0.0 and not sim.done


def test_reset_with_a_seed_reproduces_and_changes_the_random_streams():
    sets = ["duration=2", "comms.loss={model: bernoulli, p: 0.3}"]
    sim = Simulation.from_yaml(SCENARIOS / "paper" / "fig05_delay.yaml", sets=sets)
    a = sim.run().arrays["state"]
    sim.reset()
    b = sim.run().arrays["state"]
    sim.reset(seed=7)
    c = sim.run().arrays["state"]
    np.testing.assert_array_equal(a, b)
    assert np.abs(a - c).max() > 0


def test_step_with_a_command_drives_the_plant():
    sim = Simulation.from_yaml(FIG04, sets=["duration=1"])
    x0 = sim.state
    sim.step(np.tile([2.0, 0.0], (5, 1)))  # 2 units/s straight ahead for 0.01 s
    moved = sim.state[:, :2] - x0[:, :2]
    np.testing.assert_allclose(np.hypot(*moved.T), 0.02, rtol=1e-12)
    with pytest.raises(ConfigError, match=r"command.*\(5, 2\)"):
        sim.step(np.zeros((4, 2)))


def test_save_writes_the_cli_outputs(tmp_path):
    sim = Simulation.from_yaml(FIG04, sets=["duration=1"])
    sim.run()
    sim.save(tmp_path, plots=False)
    summary = json.loads((tmp_path / "summary.json").read_text())
    assert summary["status"] == "completed" and summary["theory"]["theorem"] == "Theorem 1"
    assert (tmp_path / "trajectory.npz").is_file()


class Consensus(DriftConsensus):
    """Plain consensus on (q1, q2), no drift: a user's law, not one of the paper's."""

    def control(self, t, q, r):
        return -r


def test_user_controller_runs_and_claims_no_theorem():
    res = Simulation.from_yaml(CHAINED, sets=["duration=30"], controller=Consensus()).run()
    q = res.arrays["q"][-1]
    assert np.ptp(q[:, 0]) < 1e-3 and np.ptp(q[:, 1]) < 1e-3
    assert res.summary["theory"]["theorem"] is None
    assert res.summary["controller"].endswith("Consensus")


class WrongShape(Consensus):
    def control(self, t, q, r):
        return np.zeros((q.shape[0], 3))


class NotFinite(Consensus):
    def message(self, t, q):
        return np.full((q.shape[0], 2), np.nan)


class Missing:
    n_message = 2

    def message(self, t, q):
        return q[:, :2]


@pytest.mark.parametrize(
    ("controller", "expected"),
    [
        (
            WrongShape(),
            r"controller\.control: returned an array of shape \(4, 3\); expected \(4, 2\)",
        ),
        (NotFinite(), r"controller\.message: returned non-finite values"),
        (Missing(), r"controller\.virtual_message: is missing"),
    ],
)
def test_user_controller_is_checked_before_the_run(controller, expected):
    with pytest.raises(ConfigError, match=expected):
        Simulation.from_yaml(CHAINED, controller=controller)


def test_dynamic_mode_exposes_mujoco():
    sim = Simulation.from_yaml(FIG04, mode="dynamic", sets=["duration=0.05"])
    import mujoco

    assert isinstance(sim.model, mujoco.MjModel) and isinstance(sim.data, mujoco.MjData)
    sim.step()
    assert sim.data.time == pytest.approx(0.01)
    kin = Simulation.from_yaml(FIG04, sets=["duration=0.05"])
    assert kin.model is None and kin.data is None


def test_package_exports_resolve_lazily():
    assert coopsim.Simulation is Simulation
    with pytest.raises(AttributeError):
        coopsim.nothing_here  # noqa: B018


def test_inbox_holds_each_links_delayed_message():
    sim = Simulation.from_yaml(SCENARIOS / "paper" / "fig05_delay.yaml", sets=["duration=1"])
    assert sim.inbox is None
    for _ in range(20):
        sim.step()
    box = sim.inbox
    assert (box["age"] == 10).all()  # comms.delay 0.1 s = 10 ticks
    # r_j = sum over j's in-links of w (own - sender): what the controller got
    r = np.zeros((5, 2))
    np.add.at(r, box["dst"], box["weight"][:, None] * (box["own"] - box["sender"]))
    np.testing.assert_allclose(r, sim.messages, rtol=0, atol=1e-12)


def test_a_batch_gives_each_run_what_it_gives_alone():
    """Variants of fig05 in one batch (delays, gains, loss with its own seed, poses):
    each run's arrays are those of the same run alone, bit for bit."""
    from coopsim.config import load_scenario
    from coopsim.runner import run_batch, run_scenario

    f = SCENARIOS / "paper" / "fig05_delay.yaml"
    sets = [
        ["comms.delay=0.05"],
        ["comms.delay=0.2", "controller.gamma=0.25"],
        ["comms.loss={model: bernoulli, p: 0.2}", "seed=3"],
        ["comms.jitter=0.03", "seed=4"],
        ["agents.initial_poses=[[0,0,0],[5,0,1],[0,5,2],[-5,0,3],[0,-5,-1]]"],
        ["output.divergence_bound=20"],  # diverges early: frozen while the others go on
    ]
    scns = [load_scenario(f, ["duration=3", "checks.enforce=false", *s]) for s in sets]
    batch = run_batch(scns)
    assert batch[-1].summary["status"] == "diverged"
    for scn, res in zip(scns, batch, strict=True):
        alone = run_scenario(scn)
        assert res.summary["status"] == alone.summary["status"]
        assert res.summary["t_end"] == alone.summary["t_end"]
        for key in ("t", "s", "state", "q", "u", "cmd", "age", "graph"):
            np.testing.assert_array_equal(res.arrays[key], alone.arrays[key], err_msg=key)


def test_runs_of_other_durations_in_one_batch_each_end_at_their_own():
    """A batch of fig05 runs of 1, 3 and 2 s: each ends at its own duration with its
    arrays as alone, and the loop asks which runs are due only from the shortest run's
    last tick on (before, ``steps.min(initial=0)`` made that tick 0: every tick asked)."""
    from coopsim import Simulation
    from coopsim.config import load_scenario
    from coopsim.runner import run_batch, run_scenario

    f = SCENARIOS / "paper" / "fig05_delay.yaml"
    scns = [load_scenario(f, [f"duration={d}", "checks.enforce=false"]) for d in (1, 3, 2)]
    batch = run_batch(scns)
    for scn, res in zip(scns, batch, strict=True):
        alone = run_scenario(scn)
        assert res.summary["t_end"] == alone.summary["t_end"] == scn.duration
        for key in ("t", "s", "state", "q", "u", "cmd"):
            np.testing.assert_array_equal(res.arrays[key], alone.arrays[key], err_msg=key)
    assert Simulation(scns[0], check=False)._loop._first_due == 100


def test_a_batch_splits_what_cannot_share_a_loop():
    from coopsim.batch import groups
    from coopsim.build import build
    from coopsim.config import load_scenario

    f = SCENARIOS / "paper" / "fig05_delay.yaml"
    scns = [
        load_scenario(f, ["duration=1"]),
        load_scenario(f, ["duration=1", "controller.gamma=0.2"]),
        load_scenario(f, ["duration=1", "control_step=0.005"]),  # another grid
        load_scenario(f, ["duration=1", "graph={family: cycle}"]),  # other links
    ]
    assert groups([build(s) for s in scns], "kinematic") == [[0, 1], [2], [3]]
    assert groups([build(s) for s in scns[:2]], "kinematic", size=1) == [[0], [1]]
    with pytest.raises(ConfigError, match="--batch"):
        groups([build(scns[0])], "kinematic", size=0)


def test_batch_metrics_equal_each_runs_own():
    """The metric series computed for a batch at once equal each run's own, to rounding."""
    from coopsim.config import load_scenario
    from coopsim.runner import run_batch, run_scenario

    for rel, sets in (
        ("paper/fig05_delay.yaml", [["comms.delay=0.05"], ["comms.delay=0.2"]]),
        ("paper/fig10_virtual_tracking.yaml", [["controller.alpha=[4]"], ["controller.alpha=[6]"]]),
        (
            "paper/fig10_virtual_tracking.yaml",
            [["governor.enabled=true"], ["physics.time_scale=2"]],
        ),
    ):
        scns = [load_scenario(SCENARIOS / rel, ["duration=2", *s]) for s in sets]
        for scn, res in zip(scns, run_batch(scns), strict=True):
            alone = run_scenario(scn)
            assert res.series.keys() == alone.series.keys()
            for name, x in res.series.items():
                np.testing.assert_allclose(x, alone.series[name], rtol=1e-12, atol=1e-12)


@pytest.mark.parametrize("early", [True, False])
def test_batch_metric_summaries_are_each_runs_own(early):
    """metrics.summarize_batch (final, max, settling time of B runs at once) against
    metrics.summarize run by run, on series with NaN, inf, signed zeros, runs settled from
    the start, never settled, ending early (rows past a run's end are garbage) or all
    complete (no mask), and one tolerance per run: the same summaries (repr: NaN and -0.0
    count)."""
    from coopsim.analysis.metrics import summarize, summarize_batch

    rng = np.random.default_rng(11)
    rows, B = 40, 9
    t = 0.01 * np.arange(rows)
    x = np.abs(rng.normal(0.0, 1.0, (rows, B))) * np.exp(-0.2 * np.arange(rows))[:, None]
    x[:, 1] = 0.0  # settled from the start, a zero maximum
    x[:, 2] = -0.0
    x[5, 3] = np.nan
    x[:, 4] = np.nan  # all NaN
    x[7, 5] = np.inf  # an infinite maximum; the run settles after it
    x[:, 6] = 10.0  # never settles
    ends = np.array([39, 39, 20, 39, 39, 39, 39, 3, 0]) if early else np.full(B, rows - 1)
    x[ends[7] + 1 :, 7] = -1e300  # garbage past the end
    tols = [0.05, 0.05, 0.05, 0.1, 0.05, 0.01, 1.0, 0.5, 0.05]
    named = {"a": x, "b": x[::-1].copy()}
    batch = summarize_batch(t, named, ends, tols)
    for b in range(B):
        e = ends[b]
        alone = summarize(t[: e + 1], {k: v[: e + 1, b] for k, v in named.items()}, tols[b])
        assert repr(batch[b]) == repr(alone), b


def test_a_user_controller_by_import_path_in_run_sweep_and_delay_margin(tmp_path, capsys):
    """--controller MODULE:CLASS (the scenario key controller.custom) runs the user's law
    in every command; no theorem is claimed and the summary names the controller."""
    from coopsim.cli import main
    from coopsim.sweep import LocalBackend, load_sweep, run_sweep
    from coopsim.sweep.margin import Criterion, find_margin
    from coopsim.sweep.task import Job

    probe = str(SCENARIOS / "theorem5_chained_probe.yaml")
    assert main(["run", probe, "--controller", "user_laws:Consensus", "--duration", "20",
                 "--out", str(tmp_path / "run"), "--no-plots"]) == 0  # fmt: skip
    summary = json.loads((tmp_path / "run" / "summary.json").read_text())
    assert summary["controller"] == "user_laws:Consensus"
    assert summary["theory"]["theorem"] is None
    q = np.load(tmp_path / "run" / "trajectory.npz")["q"][-1]
    assert np.ptp(q[:, 0]) < 0.05  # consensus on q1 under the user's law
    sweep = load_sweep(probe, ["controller.custom=user_laws:NoArgs"], 2.0, "kinematic",
                       ["comms.delay=0:0.2:0.1"], [], None, 0)  # fmt: skip
    rows = run_sweep(sweep, tmp_path / "sweep", LocalBackend(1), echo=None).rows
    assert [r["status"] for r in rows] == ["completed"] * 3
    assert all(r["theorem"] == "" for r in rows)
    from coopsim.config import read_yaml

    base = ("checks.enforce=false", "controller.custom=user_laws:Consensus", "duration=20")
    job = Job(read_yaml(probe), probe, "kinematic", base)
    with LocalBackend(1) as backend:
        r = find_margin(job, backend, lo=0.0, hi=1.0, echo=None, crit=Criterion(tol=1e-3))
    assert r["boundary"] is not None and r["tau_star"] is None
    assert main(["run", probe, "--controller", "no_such_module:X"]) == 2
    assert "controller.custom: cannot import module 'no_such_module'" in capsys.readouterr().err

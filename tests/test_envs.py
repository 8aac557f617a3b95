"""The RL environments (coopsim.envs): the real checkers, spaces from the robot limits,
observations against the comms layer, the baseline against the loop and the theory,
rewards against the metrics, episode ends, bad input, determinism, rendering."""

from __future__ import annotations

import subprocess
import sys
import textwrap

import gymnasium as gym
import numpy as np
import pytest
from gymnasium.utils.env_checker import check_env
from pettingzoo.test import parallel_api_test, parallel_seed_test

from coopsim import Simulation
from coopsim.analysis import metrics
from coopsim.build import robot_params
from coopsim.config import parse_scenario, scenario_dict
from coopsim.envs import BaselinePolicy, CoopEnv, CoopParallelEnv, env_spec
from coopsim.errors import ConfigError

from conftest import ROOT, SCENARIOS, scenario, scenario_files

FIG04 = "paper/fig04_fixed_graph.yaml"
FIG10 = "paper/fig10_virtual_tracking.yaml"
CHAINED = "chained_n4_theorem1.yaml"
FAST = {"robot__wheel_speed_limit": 2000.0}  # the box never clips the laws' commands


def rollout(env, actions):
    """(observations, rewards, infos) of ``env`` stepped with ``actions`` from a reset."""
    obs, _ = env.reset(seed=5)
    out = [obs]
    rewards, infos = [], []
    for a in actions:
        obs, r, _, _, info = env.step(a)
        out.append(obs)
        rewards.append(r)
        infos.append(info)
    return np.stack(out), np.array(rewards), infos


def pattern(env, steps: int, seed: int = 0) -> np.ndarray:
    """(steps, m, 2) random actions inside the action box (or N(0, 1) when unbounded)."""
    rng = np.random.default_rng(seed)
    box = env.action_space
    if np.isfinite(box.high).all():
        return rng.uniform(box.low, box.high, size=(steps, *box.shape)) * 0.5
    return rng.normal(size=(steps, *box.shape))


# --- the checkers ------------------------------------------------------------------------


@pytest.mark.parametrize(
    ("rel", "mode"),
    [(FIG04, "kinematic"), (FIG10, "kinematic"), (CHAINED, "kinematic"), (FIG04, "dynamic")],
)
def test_gymnasium_check_env(rel, mode):
    env = CoopEnv(scenario(rel, duration=0.5), mode=mode)
    check_env(env, skip_render_check=True)


def test_pettingzoo_parallel_api_test():
    parallel_api_test(CoopParallelEnv(scenario(FIG10, duration=0.5)), num_cycles=60)
    parallel_api_test(CoopParallelEnv(scenario(CHAINED, duration=0.3)), num_cycles=40)


def test_pettingzoo_seed_test_on_a_lossy_jittery_channel():
    parallel_seed_test(lambda: CoopParallelEnv(scenario("lossy_network.yaml", duration=0.5)))


def test_gymnasium_vector_env_steps_and_autoresets():
    def make():
        return CoopEnv(scenario(FIG04, duration=0.05))

    envs = gym.vector.SyncVectorEnv([make, make])
    obs, _ = envs.reset(seed=[1, 2])
    assert obs.shape == (2, 5, envs.single_observation_space.shape[1])
    ends = 0
    for _ in range(8):  # 5 ticks per episode: one autoreset on the way
        obs, reward, terminated, truncated, _ = envs.step(envs.action_space.sample())
        assert obs in envs.observation_space and reward.shape == (2,)
        ends += int(truncated.sum())
        assert not terminated.any()
    assert ends == 2
    envs.close()


# --- spaces ------------------------------------------------------------------------------


def test_action_box_is_what_the_wheels_do_at_the_scale():
    scn = scenario(FIG04, physics__scale=0.04, robot__wheel_speed_limit=10.0)
    p = robot_params(scn)
    env = CoopEnv(scn)
    v1, v2 = p.wheel_radius * 10.0 / 0.04, 2 * p.wheel_radius * 10.0 / p.track
    np.testing.assert_allclose(env.action_space.high, np.tile([v1, v2], (5, 1)), rtol=1e-15)
    np.testing.assert_array_equal(env.action_space.low, -env.action_space.high)
    penv = CoopParallelEnv(scn)
    np.testing.assert_array_equal(penv.action_space("robot_3").high, [v1, v2])
    chained = CoopEnv(scenario(CHAINED))
    assert np.isinf(chained.action_space.high).all() and chained.action_space.shape == (4, 2)


def test_an_action_outside_the_box_is_clipped_to_it():
    env = CoopEnv(scenario(FIG04, duration=1))
    env.reset(seed=0)
    env.step(np.tile([1e3, -1e3], (5, 1)))
    np.testing.assert_array_equal(env.sim.last_command, env.action_space.low * [-1, 1])
    env.step(np.tile([1e308, 1e308], (5, 1)))  # finite, though their sum is not
    np.testing.assert_array_equal(env.sim.last_command, env.action_space.high)


def test_layout_and_the_slots_senders_on_a_path():
    env = CoopEnv(scenario(FIG04))
    lay = env.layout
    assert list(lay.fields) == ["pose", "offset", "chained", "time", "slots"]
    assert lay.slots == 2 and lay.n_message == 2 and lay.dim == 3 + 2 + 3 + 1 + 2 * 7
    senders = env.core.observer.senders  # robot 1 hears 2; robot 3 hears 2 and 4 (-1 pad)
    assert sorted(senders[0]) == [-1, 2] and sorted(senders[2]) == [2, 4]
    track = CoopEnv(scenario(FIG10))
    assert "desired" in track.layout.fields
    assert 0 in track.core.observer.senders  # the virtual agent sends to every robot


# --- observations ------------------------------------------------------------------------


def test_reset_observation_holds_the_t0_messages_and_the_measurement():
    scn = scenario(FIG04)
    env = CoopEnv(scn)
    obs, _ = env.reset(seed=0)
    f = env.layout.fields
    poses = np.array(scn.agents.initial_poses)
    np.testing.assert_array_equal(obs[:, f["pose"]], poses)
    np.testing.assert_array_equal(obs[:, f["offset"]], np.array(scn.agents.formation))
    q = env.sim.chained
    np.testing.assert_array_equal(obs[:, f["chained"]], q)
    # the sigma-process broadcasts (q1, x2) with x2 = q2 - mu3 q3 e^{gamma t}: at t = 0
    msg = np.column_stack([q[:, 0], q[:, 1] + 0.325 * q[:, 2]])
    for j in range(5):
        for i, sender in enumerate(env.core.observer.senders[j]):
            part = env.layout.slot(i)
            if sender < 0:
                assert not obs[j, lay_slice(part)].any()  # padding: all zeros
                continue
            np.testing.assert_allclose(obs[j, part["message"]], msg[sender - 1], rtol=1e-14)
            np.testing.assert_allclose(obs[j, part["own"]], msg[j], rtol=1e-14)
            assert obs[j, part["age"]] == 0 and obs[j, part["mask"]] == 1


def lay_slice(part: dict) -> slice:
    return slice(part["message"].start, part["mask"].stop)


def test_slots_carry_the_delivered_messages_their_ages_and_the_relative_information():
    env = CoopEnv(scenario("paper/fig05_delay.yaml", duration=1))
    env.reset(seed=0)
    for a in pattern(env, 20):
        obs, *_ = env.step(a)
    # r_j from the observation is what the comms delivered to the law at the last tick
    np.testing.assert_allclose(
        env.core.observer.relative(obs), env.sim.messages, rtol=0, atol=1e-12
    )
    ages = np.concatenate([obs[j, env.layout.slot(i)["age"]] for j in range(5) for i in range(2)])
    masks = np.concatenate([obs[j, env.layout.slot(i)["mask"]] for j in range(5) for i in range(2)])
    # delay 0.1 s = 10 ticks at the last exchange, one tick more by now
    np.testing.assert_allclose(ages[masks == 1], 0.11, rtol=1e-12)


def test_masks_follow_the_switching_graph_and_masked_slots_are_empty():
    env = CoopEnv(scenario("paper/fig08_switching.yaml", duration=5))
    env.reset(seed=0)
    seen = set()
    for a in pattern(env, 300):
        obs, *_ = env.step(a)
        box = env.sim.inbox
        on = box["weight"] > 0
        for j in range(5):
            for i in range(env.layout.slots):
                part = env.layout.slot(i)
                link = np.flatnonzero(
                    (box["dst"] == j) & (box["src"] == env.core.observer.senders[j, i] - 1)
                )
                assert obs[j, part["mask"]][0] == float(on[link[0]])
                if not on[link[0]]:
                    assert not obs[j, lay_slice(part)].any()
        seen.add(tuple(on))
    assert len(seen) == 2  # both graphs were active


@pytest.mark.parametrize("rel", [FIG04, "paper/fig05_delay.yaml", "theorem6_virtual_delay.yaml"])
def test_held_messages_are_the_inbox_on_the_papers_channel(rel):
    """On one delay over a fixed graph the observation reads the messages every link holds
    from one tick of the history (Simulation.held_messages): the inbox, link by link."""
    env = CoopEnv(scenario(rel, duration=0.3))
    env.reset(seed=0)
    for a in pattern(env, 25):
        obs, *_ = env.step(a)
        msg, age = env.sim.held_messages()
        box = env.sim.inbox
        np.testing.assert_array_equal(msg[box["src"]], box["sender"])
        np.testing.assert_array_equal(msg[box["dst"]], box["own"])
        np.testing.assert_array_equal(box["age"], age)
        inbox = env.core.observer.observe(
            pose=env.core._measured,
            chained=env.sim.chained,
            time=env.sim.controller_time,
            desired=None,
            inbox=box,
            age_offset=1,
        )
        np.testing.assert_array_equal(obs, inbox)


@pytest.mark.parametrize(
    "rel", ["lossy_network.yaml", "paper/fig08_switching.yaml", "faults_link_and_robot.yaml"]
)
def test_no_held_messages_where_links_hold_different_ticks(rel):
    sim = Simulation(scenario(rel, duration=0.1))
    sim.step()
    assert sim.held_messages() is None


def test_the_observations_chained_transform_is_the_models_bit_for_bit():
    from coopsim.envs.observations import Transform58
    from coopsim.model.chained import poses_to_chained

    rng = np.random.default_rng(4)
    for scale in (1e-3, 1.0, 1e4):
        pose = rng.normal(scale=scale, size=(7, 3))
        offsets = rng.normal(scale=scale, size=(7, 2))
        rows = np.empty((3, 7))
        Transform58(offsets)(rows, pose[:, :2].T, pose[:, 2])
        np.testing.assert_array_equal(rows.T, poses_to_chained(pose, offsets))


def test_a_link_down_by_a_fault_leaves_an_empty_masked_slot():
    """On a fixed graph a fault changes the weights too: robot 5 leaves the network at
    15 s (faults_link_and_robot.yaml), and its slots, and its neighbours' slots for it,
    read mask 0 and nothing else."""
    env = CoopEnv(scenario("faults_link_and_robot.yaml", duration=15.5))
    env.reset(seed=0)
    lay, senders = env.layout, env.core.observer.senders
    down = 0
    done = False
    while not done:
        obs, _, terminated, truncated, _ = env.step(np.zeros((5, 2)))
        done = terminated or truncated
        for i in range(lay.slots):
            part = lay.slot(i)
            off = (obs[:, part["mask"]][:, 0] == 0) & (senders[:, i] >= 0)
            assert not obs[off][:, lay_slice(part)].any()
            down += off.sum()
    assert down > 0


def test_centralised_rows_are_the_parallel_agents_observations():
    scn = scenario("lossy_network.yaml", duration=1)
    env, penv = CoopEnv(scn), CoopParallelEnv(scn)
    acts = pattern(env, 30)
    obs, _ = env.reset(seed=3)
    pobs, _ = penv.reset(seed=3)
    for a in acts:
        for j, agent in enumerate(penv.possible_agents):
            np.testing.assert_array_equal(obs[j], pobs[agent])
        obs, r, *_ = env.step(a)
        pobs, pr, *_ = penv.step({ag: a[j] for j, ag in enumerate(penv.possible_agents)})
        assert set(pr.values()) == {r}


def test_tracking_observation_and_state_carry_the_reference():
    env = CoopEnv(scenario(FIG10, duration=1))
    env.reset(seed=0)
    for a in pattern(env, 37):
        obs, *_ = env.step(a)
    s = env.sim.controller_time
    qd = env.sim.built.reference_at(np.array([s]))["qd"][0]
    np.testing.assert_allclose(obs[0, env.layout.fields["desired"]], qd, rtol=1e-12)
    state = env.state()
    assert state.shape == env.state_space.shape
    np.testing.assert_array_equal(state[:15], env.sim.state.ravel())
    np.testing.assert_allclose(state[-3:], qd, rtol=1e-12)


# --- the baseline ------------------------------------------------------------------------


@pytest.mark.parametrize("rel", [FIG04, FIG10, "paper/fig08_switching.yaml", CHAINED])
def test_baseline_policy_of_the_observation_is_the_laws_command(rel):
    env = CoopEnv(scenario(rel, duration=1))
    policy = BaselinePolicy(env)
    obs, _ = env.reset(seed=0)
    for _ in range(50):
        action = env.baseline_action()
        np.testing.assert_allclose(policy(obs), action, rtol=1e-13, atol=1e-13)
        obs, *_ = env.step(action)


def test_baseline_is_decentralised():
    env = CoopEnv(scenario(FIG04))
    policy = BaselinePolicy(env)
    obs, _ = env.reset(seed=0)
    for a in pattern(env, 10):
        obs, *_ = env.step(a)
    alone = policy.act(obs[2:3])  # robot 3 from its own row only
    np.testing.assert_array_equal(alone, policy(obs)[2:3])
    penv = CoopParallelEnv(scenario(FIG04))
    pobs, _ = penv.reset(seed=0)
    acts = BaselinePolicy(penv)(pobs)
    for agent, a in penv.baseline_actions().items():
        np.testing.assert_allclose(acts[agent], a, rtol=1e-13, atol=1e-13)


@pytest.mark.parametrize("rel", ["paper/fig05_delay.yaml", FIG10])
def test_baseline_episode_is_the_scenario_with_one_more_step_of_delay(rel):
    """The observation is one exchange old: on a fixed graph with an ideal channel, the
    baseline's episode is the loop with comms.delay + control_step (the box wide open)."""
    env = CoopEnv(scenario(rel, duration=3, **FAST))
    env.reset(seed=0)
    done = False
    while not done:
        *_, terminated, truncated, _ = env.step(env.baseline_action())
        done = terminated or truncated
    delay = env.sim.scenario.comms.delay + 0.01
    ref = Simulation(scenario(rel, duration=3, comms__delay=delay, **FAST), check=False).run()
    got = env.sim.result().arrays["state"]
    assert got.shape == ref.arrays["state"].shape
    np.testing.assert_allclose(got, ref.arrays["state"], rtol=0, atol=1e-9)


@pytest.mark.parametrize(
    ("rel", "mode", "sets"),
    [
        ("lossy_network.yaml", "kinematic", {"duration": 0.5}),
        ("faults_link_and_robot.yaml", "kinematic", {"duration": 16}),  # sensor noise, leave
        (FIG04, "dynamic", {"duration": 0.2, "physics__pose_noise": 0.2}),
    ],
)
def test_measuring_the_next_tick_early_changes_nothing(rel, mode, sets):
    """Simulation.measure takes the next tick's measurement once, early (the env observes
    through it): a run that asks for it every tick is the run that does not, with the same
    random draws and the faults applied at the same ticks, and each tick acts on it."""
    scn = scenario(rel, **sets)
    asked, plain = Simulation(scn, mode=mode), Simulation(scn, mode=mode)
    while not plain.done:
        y, q = asked.measure()
        again = asked.measure()
        assert again[0].base is y.base and again[1].base is q.base  # once per tick
        asked.step()
        plain.step()
        np.testing.assert_array_equal(asked._loop.sensed.y[0], y)  # what the tick used
        np.testing.assert_array_equal(asked._loop.sensed.q[0], q)
    assert asked.measure() is None  # the run is over
    np.testing.assert_array_equal(asked.result().arrays["state"], plain.result().arrays["state"])
    np.testing.assert_array_equal(asked.result().arrays["u"], plain.result().arrays["u"])
    assert Simulation(scenario(FIG04, control_hold="continuous")).measure() is None


def test_law_command_advances_nothing():
    """Simulation.law_command draws no random number and moves no clock: a run that asks
    for it every tick is the run that does not, on a lossy, jittery channel."""
    scn = scenario("lossy_network.yaml", duration=0.5)
    asked, plain = Simulation(scn), Simulation(scn)
    while not plain.done:
        asked.law_command()
        asked.law_command(asked.state)
        asked.step()
        plain.step()
    np.testing.assert_array_equal(asked.result().arrays["state"], plain.result().arrays["state"])
    with pytest.raises(ConfigError, match=r"state: has shape \(4, 3\); expected \(5, 3\)"):
        asked.law_command(np.zeros((4, 3)))


def test_baseline_needs_a_reset():
    with pytest.raises(ConfigError, match=r"call reset\(\) first"):
        CoopEnv(scenario(FIG04)).baseline_action()


# --- rewards -----------------------------------------------------------------------------


def test_reward_terms_are_the_projects_metrics_and_sum_as_documented():
    scn = scenario(FIG10, duration=1)
    weights = {"formation": 0.5, "tracking": 2.0, "effort": 0.1, "collision": 3.0}
    env = CoopEnv(scn, reward=weights)
    env.reset(seed=0)
    bound = env.action_space.high[0]
    for a in pattern(env, 40):
        _, reward, _, _, info = env.step(a)
        c = info["costs"]
        state = env.sim.state
        s = env.sim.controller_time
        pose_d = env.sim.built.reference_at(np.array([s]))["pose"][0]
        formation = metrics.formation_error(state, env.sim.built.formation)
        assert c["formation"] == pytest.approx(formation, rel=1e-12)
        assert c["tracking"] == pytest.approx(metrics.centroid_error(state, pose_d), rel=1e-12)
        assert c["effort"] == pytest.approx(np.mean(np.sum((a / bound) ** 2, axis=1)))
        want = -0.01 * sum(weights[k] * c[k] for k in weights)
        assert reward == pytest.approx(want, rel=1e-12)
        assert set(c) == set(weights)  # no safety filter here; termination is no rate


def test_collision_cost_is_the_footprints_overlap():
    from coopsim.physics.footprint import robot_footprint

    foot = robot_footprint(robot_params(scenario(FIG04)))
    scale = 0.025
    gap = 6.0  # units between axles: 0.15 m, less than two footprint radii (0.21 m)
    data = scenario_dict(scenario(FIG04))
    data["agents"] = {
        "model": "unicycle",
        "initial_poses": [[0.0, 0.0, 0.0], [gap, 0.0, np.pi], [40.0, 40.0, 0.0]],
        "formation": [[0.0, 0.0], [gap, 0.0], [40.0, 40.0]],
    }
    data.update(name="overlap", duration=0.05)
    data["physics"] = {**data.get("physics", {}), "scale": scale}
    data["checks"] = {"enforce": False}
    env = CoopEnv(parse_scenario(data))
    env.reset(seed=0)
    _, _, _, _, info = env.step(np.zeros((3, 2)))
    # both circles sit foot.centre along their headings, which face each other
    d = gap * scale - 2 * foot.centre  # foot.centre < 0: behind the axle
    want = 1.0 - d / (2 * foot.radius)
    assert info["costs"]["collision"] == pytest.approx(want, rel=1e-9)
    assert 0 < want < 1


def test_collision_cost_as_robots_meet_and_part_is_the_pairwise_overlap():
    """The cost skips the pairwise test while no robot can have closed the gap since the
    last one: every step still equals the overlap of every pair, before, during and after
    two robots drive through each other."""
    from coopsim.physics.footprint import robot_footprint

    scale = 0.025
    foot = robot_footprint(robot_params(scenario(FIG04)))
    centre, reach = foot.centre / scale, 2 * foot.radius / scale
    data = scenario_dict(scenario(FIG04))
    data["agents"] = {
        "model": "unicycle",
        "initial_poses": [[0.0, 0.0, 0.0], [40.0, 0.5, np.pi], [20.0, 30.0, 0.0]],
        "formation": [[0.0, 0.0], [40.0, 0.5], [20.0, 30.0]],
    }
    data.update(name="meet", duration=8.0)
    data["physics"] = {**data.get("physics", {}), "scale": scale}
    data["checks"] = {"enforce": False}
    env = CoopEnv(parse_scenario(data), reward={"collision": 1.0})
    env.reset(seed=0)
    drive = np.zeros((3, 2))
    drive[:2, 0] = env.action_space.high[0, 0]  # head on, full speed
    seen = []
    done = False
    while not done:
        _, _, terminated, truncated, info = env.step(drive)
        done = terminated or truncated
        p = env.sim.state
        xy = p[:, :2] + centre * np.column_stack([np.cos(p[:, 2]), np.sin(p[:, 2])])
        d = np.linalg.norm(xy[:, None] - xy[None], axis=2)[np.triu_indices(3, 1)]
        want = np.clip(1.0 - d / reach, 0.0, None).sum()
        assert info["costs"]["collision"] == pytest.approx(want, rel=1e-12, abs=1e-15)
        seen.append(want > 0)
    assert not seen[0] and any(seen) and not seen[-1]  # apart, through each other, apart


def test_safety_cost_measures_the_filters_intervention():
    # filter on by default; at 0.025 m/unit (8.8 units/s of wheel) the robots meet in 1 s
    env = CoopEnv(scenario(FIG04, duration=2, physics__scale=0.025), mode="dynamic")
    env.reset(seed=0)
    robots = env.sim.state
    seen = 0.0
    for _ in range(100):  # drive every robot at the centroid: the filter must step in
        centre = robots[:, :2].mean(axis=0)
        heading = np.arctan2(*(centre - robots[:, :2]).T[::-1])
        turn = np.clip(2.0 * np.angle(np.exp(1j * (heading - robots[:, 2]))), -2.7, 2.7)
        a = np.column_stack([np.full(5, 8.0), turn])
        _, _, term, _, info = env.step(a)
        applied = env.sim.last_command
        d = (applied - a) / env.action_space.high
        assert info["costs"]["safety"] == pytest.approx(np.hypot(*d.T).mean(), abs=1e-12)
        seen = max(seen, info["costs"]["safety"])
        robots = env.sim.state
        assert not term
    assert seen > 0.05


def test_divergence_terminates_with_the_remaining_time_as_penalty():
    env = CoopEnv(scenario(FIG04, duration=5, output__divergence_bound=30.0, **FAST))
    env.reset(seed=0)
    a = np.tile([60.0, 0.0], (5, 1))  # robot 3 starts at y = 25 heading up: out of bounds
    for _ in range(200):
        obs, reward, terminated, truncated, info = env.step(a)
        if terminated:
            break
    assert terminated and not truncated and info["status"] == "diverged"
    assert obs in env.observation_space
    assert "beyond 30" in info["cause"]
    s = info["controller_time"]
    rates = sum(env.core.weights[k] * c for k, c in info["costs"].items())
    assert reward == pytest.approx(-0.01 * rates - 100.0 * (5 - s), rel=1e-12)
    with pytest.raises(ConfigError, match=r"episode is over \(diverged at t = .*beyond 30"):
        env.step(a)


def test_a_tipped_robot_terminates_the_episode():
    env = CoopEnv(scenario(FIG04, duration=1), mode="dynamic")
    env.reset(seed=0)
    env.step(np.zeros((5, 2)))
    qa = env.sim.plant.handles.free_qpos[1]  # robot 2 on its side
    env.sim.data.qpos[qa + 3 : qa + 7] = [np.cos(np.pi / 4), np.sin(np.pi / 4), 0.0, 0.0]
    for _ in range(20):
        obs, _, terminated, truncated, info = env.step(np.zeros((5, 2)))
        if terminated:
            break
    assert terminated and not truncated and "tipped" in info["cause"] and info["robot"] == 2
    assert obs in env.observation_space


def test_truncation_at_the_duration():
    env = CoopEnv(scenario(CHAINED, duration=0.2))
    env.reset(seed=0)
    ends = [env.step(np.zeros((4, 2)))[2:4] for _ in range(20)]
    assert ends[:-1] == [(False, False)] * 19 and ends[-1] == (False, True)
    with pytest.raises(ConfigError, match=r"episode is over \(completed"):
        env.step(np.zeros((4, 2)))


@pytest.mark.parametrize(
    ("rel", "mode", "weights", "expected"),
    [
        (FIG04, "kinematic", {"tracking": 1.0}, r"env\.reward\.tracking: .*stationary"),
        (CHAINED, "kinematic", {"collision": 1.0}, r"env\.reward\.collision: .*no bodies"),
        (FIG04, "kinematic", {"safety": 2.0}, r"env\.reward\.safety: .*filter is off in kinematic"),
    ],
)
def test_a_weight_on_a_term_that_does_not_apply_is_an_error(rel, mode, weights, expected):
    with pytest.raises(ConfigError, match=expected):
        CoopEnv(scenario(rel), mode=mode, reward=weights)
    CoopEnv(scenario(rel), mode=mode, reward=dict.fromkeys(weights, 0.0))  # 0 is fine


def test_env_settings_from_a_file_a_dict_and_their_errors(tmp_path):
    path = tmp_path / "env.yaml"
    path.write_text("env:\n  reward:\n    formation: 2.0\n    effort: 0.0\n")
    env = CoopEnv(scenario(FIG04), env_config=path)
    assert env.core.weights["formation"] == 2.0 and env.core.weights["effort"] == 0.0
    assert env.core.weights["collision"] == 10.0  # the default where not given
    assert env_spec({"reward": {"formation": 2.0, "effort": 0.0}}) == env.core.spec
    bad = tmp_path / "bad.yaml"
    bad.write_text("env:\n  reward:\n    formaton: 1.0\n")
    with pytest.raises(ConfigError, match=r"env\.reward\.formaton: .*takes formation, tracking"):
        env_spec(bad)
    with pytest.raises(ConfigError, match=r"env\.reward\.effort: .*greater than or equal to 0"):
        env_spec(None, reward={"effort": -1.0})
    with pytest.raises(ConfigError, match="either as reward= or in env_config"):
        CoopEnv(scenario(FIG04), reward={"formation": 1.0}, env_config=path)
    (tmp_path / "flat.yaml").write_text("reward: {formation: 1.0}\n")
    with pytest.raises(ConfigError, match="one top-level key, env:"):
        env_spec(tmp_path / "flat.yaml")


# --- bad input ---------------------------------------------------------------------------


def test_the_collision_skip_test_is_conservative():
    """kernels.rates' ``apart`` (the collision term's shortcut) is true only while no
    footprint centre can have moved half the last clearance: any one component moved
    clear / (2 reach_of_move) or more, a NaN or an inf anywhere, or no clearance known, and
    the pairs are tested."""
    from coopsim.envs import kernels

    m, reach_of_move, clear = 4, 2.5, 1.0  # apart while every |change| < 0.2
    seen, zeros, ones = np.zeros((m, 3)), np.zeros((m, 2)), np.ones((m, 2))

    def apart(state, clear=clear):
        return kernels.rates(state, zeros, zeros, ones, seen, clear, reach_of_move)[2]

    assert apart(seen.copy())
    assert not apart(seen.copy(), clear=0.0)
    assert not apart(seen.copy(), clear=-np.inf)
    for j in range(m):
        for k in range(3):
            for change, want in [(0.199, True), (-0.199, True), (0.2, False), (-0.3, False)]:
                state = seen.copy()
                state[j, k] = change
                assert apart(state) is want, (j, k, change)
            for bad in (np.nan, np.inf, -np.inf):
                state = seen.copy()
                state[j, k] = bad
                assert not apart(state), (j, k, bad)


def test_bad_actions_are_clear_errors():
    env = CoopEnv(scenario(FIG04))
    with pytest.raises(ConfigError, match=r"call reset\(\) before the first step"):
        env.step(np.zeros((5, 2)))
    env.reset(seed=0)
    with pytest.raises(ConfigError, match=r"action: has shape \(4, 2\); expected \(5, 2\): one"):
        env.step(np.zeros((4, 2)))
    with pytest.raises(ConfigError, match=r"has shape \(10,\); expected \(5, 2\)"):
        env.step(np.zeros(10))
    bad = np.zeros((5, 2))
    bad[1, 1] = np.nan
    with pytest.raises(ConfigError, match=r"robot_2's command \[0\.0, nan\] is not finite"):
        env.step(bad)
    with pytest.raises(ConfigError, match="expected an array of numbers of shape"):
        env.step([["fast", "left"]] * 5)
    assert env.sim.time == 0.0  # nothing was stepped
    with pytest.raises(ConfigError, match=r"seed: must be an integer >= 0 \(got -1\)"):
        env.core.reset(-1)


def test_bad_parallel_actions_and_agents_are_clear_errors():
    env = CoopParallelEnv(scenario(FIG04, duration=0.02))
    with pytest.raises(ConfigError, match="before the first step"):
        env.step({})
    env.reset(seed=0)
    ok = {a: np.zeros(2) for a in env.agents}
    agents = r"'robot_9' is not an agent of this env; its agents are robot_1 \.\. robot_5"
    with pytest.raises(ConfigError, match=agents):
        env.step({**ok, "robot_9": np.zeros(2)})
    with pytest.raises(ConfigError, match=r"no action for robot_3"):
        env.step({a: v for a, v in ok.items() if a != "robot_3"})
    with pytest.raises(ConfigError, match=r"actions\['robot_1'\]: has shape \(3,\); expected"):
        env.step({**ok, "robot_1": np.zeros(3)})
    with pytest.raises(ConfigError, match=r"robot_4's command .* is not finite"):
        env.step({**ok, "robot_4": np.array([np.inf, 0.0])})
    with pytest.raises(ConfigError, match="is not an agent"):
        env.observation_space("drone_1")
    env.step(ok)
    *_, truncations, _ = env.step(ok)
    assert all(truncations.values()) and env.agents == []
    with pytest.raises(ConfigError, match="episode is over"):
        env.step(ok)


def test_bad_constructor_arguments_are_clear_errors():
    with pytest.raises(ConfigError, match="render_mode: must be None or one of rgb_array"):
        CoopEnv(scenario(FIG04), render_mode="human")
    with pytest.raises(ConfigError, match="chained-form agents have no robots to show"):
        CoopEnv(scenario(CHAINED), render_mode="rgb_array")
    with pytest.raises(ConfigError, match="render_options: apply only with render_mode"):
        CoopParallelEnv(scenario(FIG04), render_options={"width": 64})
    with pytest.raises(ConfigError, match=r"expected a coopsim\.config\.Scenario or a YAML"):
        CoopEnv(42)
    with pytest.raises(ConfigError, match="mode: must be one of"):
        CoopEnv(scenario(FIG04), mode="quantum")


# --- determinism -------------------------------------------------------------------------


@pytest.mark.parametrize(
    ("rel", "mode", "sets"),
    [
        ("lossy_network.yaml", "kinematic", {"duration": 1}),
        (FIG04, "dynamic", {"duration": 0.3, "physics__pose_noise": 0.2}),
    ],
)
def test_same_seed_same_episode_bit_for_bit(rel, mode, sets):
    env = CoopEnv(scenario(rel, **sets), mode=mode)
    acts = pattern(env, 25)
    a = rollout(env, acts)
    b = rollout(CoopEnv(scenario(rel, **sets), mode=mode), acts)
    np.testing.assert_array_equal(a[0], b[0])
    np.testing.assert_array_equal(a[1], b[1])
    env.reset(seed=6)
    other = [env.step(x)[0] for x in acts]
    assert np.abs(np.stack(other) - a[0][1:]).max() > 0  # another seed, another episode


def test_env_steps_are_the_simulations_steps_bit_for_bit():
    scn = scenario("lossy_network.yaml", duration=1)
    env = CoopEnv(scn)
    acts = pattern(env, 60)
    rollout(env, acts)  # reset(seed=5)
    sim = Simulation(scn)
    sim.reset(5)
    for a in acts:
        sim.step(a)
    np.testing.assert_array_equal(env.sim.trajectory()["state"], sim.trajectory()["state"])


def test_unseeded_resets_draw_fresh_seeds_reproducibly():
    env = CoopEnv(scenario("lossy_network.yaml", duration=1))
    acts = pattern(env, 30)

    def episode(seed=None):
        obs, _ = env.reset(seed=seed)
        return np.stack([obs] + [env.step(a)[0] for a in acts])

    first = episode(seed=11)
    second, third = episode(), episode()
    assert np.abs(second - third).max() > 0
    np.testing.assert_array_equal(episode(seed=11), first)
    np.testing.assert_array_equal(episode(), second)  # the same stream after the same seed


# --- every scenario ----------------------------------------------------------------------


@pytest.mark.parametrize("rel", scenario_files())
def test_every_scenario_runs_as_an_env_with_its_baseline(rel):
    env = CoopParallelEnv(scenario(rel, duration=0.05))
    obs, _ = env.reset(seed=0)
    policy = BaselinePolicy(env)
    while env.agents:
        obs, rewards, *_ = env.step(policy(obs))
        assert all(np.isfinite(r) for r in rewards.values())
        assert all(o in env.observation_space(a) for a, o in obs.items())


def test_importing_the_package_imports_neither_gymnasium_nor_pettingzoo():
    code = (
        "import sys, coopsim.envs\n"
        "print([m for m in ('gymnasium', 'pettingzoo', 'mujoco') if m in sys.modules])"
    )
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    assert out.stdout.strip() == "[]", out.stdout


# --- rendering ---------------------------------------------------------------------------

RENDER = """
import sys
import numpy as np
from coopsim.envs import CoopEnv
mode = sys.argv[1]
env = CoopEnv("scenarios/paper/fig10_virtual_tracking.yaml", mode=mode, sets=["duration=1"],
              render_mode="rgb_array", render_options={"width": 160, "height": 120})
env.reset(seed=0)
first = env.render()
for _ in range(30):
    env.step(env.baseline_action())
later = env.render()
from coopsim.render import gl
moved = int(np.abs(later.astype(int) - first).sum() > 0)
if mode == "kinematic":  # Gymnasium's checker with its render check
    from gymnasium.utils.env_checker import check_env
    check_env(env)
print(first.shape, first.dtype, moved, gl.loaded_backend())
env.close()
"""


@pytest.mark.render
@pytest.mark.parametrize("mode", ["kinematic", "dynamic"])
def test_rgb_array_frames_of_a_live_env(mode):
    """In a fresh process without MUJOCO_GL: the env chooses the backend before the
    simulation imports mujoco, even in dynamic mode."""
    env = {k: v for k, v in __import__("os").environ.items() if k != "MUJOCO_GL"}
    res = subprocess.run(
        [sys.executable, "-c", textwrap.dedent(RENDER), mode],
        capture_output=True,
        text=True,
        cwd=ROOT,
        env=env,
        timeout=240,
    )
    assert res.returncode == 0, res.stderr
    assert res.stdout.split() == ["(120,", "160,", "3)", "uint8", "1", "egl"], res.stdout


def test_the_scenarios_env_key_sets_the_reward_weights():
    from coopsim.envs.core import EnvCore

    f = SCENARIOS / "paper" / "fig04_fixed_graph.yaml"
    core = EnvCore(f, sets=["duration=1", "env.reward={formation: 2.5, effort: 0}"])
    assert core.spec.reward.formation == 2.5 and core.spec.reward.effort == 0
    with pytest.raises(ConfigError, match=r"env\.reward\.formaton"):
        EnvCore(f, sets=["env.reward={formaton: 1}"])


# --- the step against the straightforward computation -----------------------------------


def reference_rows(core, measured, chained, s, qd, box, age_offset):
    """(m, dim) observation rows built agent by agent, slot by slot, as the docstring of
    coopsim.envs.observations describes them: no buffers, no gather, the inbox per link."""
    lay, dt, m = core.layout, core.dt, core.m
    f, offset = lay.fields, core.built.n_nodes - m  # agent j is node j + offset
    rows = np.zeros((m, lay.dim))
    for j in range(m):
        if core.robots:
            rows[j, f["pose"]] = measured[j]
            rows[j, f["offset"]] = core.built.formation[j]
        rows[j, f["chained"]] = chained[j]
        rows[j, f["time"]] = s
        if qd is not None:
            rows[j, f["desired"]] = qd
        for i, sender in enumerate(core.observer.senders[j]):
            if sender < 0:
                continue  # padding: all zeros
            (link,) = np.flatnonzero(
                (box["dst"] == j + offset) & (box["src"] == sender - 1 + offset)
            )
            if box["weight"][link] <= 0:
                continue  # a link outside the active graph: all zeros
            part = lay.slot(i)
            rows[j, part["message"]] = box["sender"][link]
            rows[j, part["own"]] = box["own"][link]
            rows[j, part["weight"]] = box["weight"][link]
            rows[j, part["age"]] = (box["age"][link] + age_offset) * dt
            rows[j, part["mask"]] = 1.0
    return rows


def reference_costs(core, state, action, applied, desired):
    """{term: cost rate} of coopsim.envs.rewards' docstring, each term in plain numpy:
    every pair for the collision term, the formation's deviations from their mean."""
    from coopsim.physics.footprint import robot_footprint

    w, m = core.weights, core.m
    inv = np.where(np.isfinite(core.bound), 1.0 / core.bound, 1.0)
    costs = {}
    if w["formation"] > 0:
        if core.robots:
            f = np.asarray(core.built.formation, dtype=float)
            z = state[:, :2] - (f - f.mean(axis=0))
            z = (z - np.add.reduce(z, axis=0) / m).ravel()
            costs["formation"] = float(np.sqrt(float(z @ z) / m))
        else:
            costs["formation"] = float(metrics.disagreement(state))
    if w["tracking"] > 0:
        err = metrics.centroid_error if core.robots else metrics.tracking_error
        costs["tracking"] = float(err(state, desired))
    if w["effort"] > 0:
        a = (action * inv).ravel()
        costs["effort"] = float(a @ a) / m
    if w["collision"] > 0:
        scn = core.scenario
        foot = robot_footprint(robot_params(scn))
        centre, reach = foot.centre / scn.physics.scale, 2.0 * foot.radius / scn.physics.scale
        x = state[:, 0] + centre * np.cos(state[:, 2])
        y = state[:, 1] + centre * np.sin(state[:, 2])
        d2 = (x[:, None] - x) ** 2 + (y[:, None] - y) ** 2
        np.fill_diagonal(d2, np.inf)
        near = d2 < reach * reach
        costs["collision"] = (
            0.5 * float((1.0 - np.sqrt(d2[near]) / reach).sum()) if near.any() else 0.0
        )
    if w["safety"] > 0:
        d = (applied - action) * inv
        costs["safety"] = float(np.hypot(d[:, 0], d[:, 1]).mean())
    return costs


# relative difference allowed between two orders of summing a cost's N >= 0 terms: each sum
# is within (N - 1) eps of the exact one, so they differ by < 2 N eps: 1.8e-14 for the
# N = 80 terms (2 per robot) of the largest case, 40 robots
SUM_ROUNDING = 2e-14


def meeting_robots():
    """Two robots driving through each other (0.025 m/unit), a third apart."""
    data = scenario_dict(scenario(FIG04))
    data["agents"] = {
        "model": "unicycle",
        "initial_poses": [[0.0, 0.0, 0.0], [12.0, 0.5, np.pi], [20.0, 30.0, 0.0]],
        "formation": [[0.0, 0.0], [12.0, 0.5], [20.0, 30.0]],
    }
    data.update(name="meet", duration=1.0)
    data["physics"] = {**data.get("physics", {}), "scale": 0.025}
    data["checks"] = {"enforce": False}
    return parse_scenario(data)


def grid_robots(m: int = 40):
    """m robots on a grid 10 units apart (fig04's law on a path graph), a little off their
    formation: sums over 2m > 32 terms, where BLAS's dot sums in blocks."""
    data = scenario_dict(scenario(FIG04))
    k = np.arange(m)
    xy = np.column_stack([(k % 10) * 10.0, (k // 10) * 10.0])
    data["agents"] = {
        "model": "unicycle",
        "initial_poses": [[x + 0.3 * (i % 4), y, 0.1 * (i % 3)] for i, (x, y) in enumerate(xy)],
        "formation": xy.tolist(),
    }
    data.update(name="grid", duration=0.4)
    data["checks"] = {"enforce": False}
    return parse_scenario(data)


@pytest.mark.parametrize(
    ("rel", "mode", "sets"),
    [
        (FIG04, "kinematic", {"duration": 0.4}),  # one tick's messages held on every link
        ("paper/fig05_delay.yaml", "kinematic", {"duration": 0.4}),
        ("lossy_network.yaml", "kinematic", {"duration": 0.4}),  # links hold different ticks
        ("paper/fig08_switching.yaml", "kinematic", {"duration": 0.4}),
        (FIG10, "kinematic", {"duration": 0.4}),  # a reference and a virtual agent
        (CHAINED, "kinematic", {"duration": 0.4}),
        ("faults_link_and_robot.yaml", "kinematic", {"duration": 0.4}),
        (FIG04, "kinematic", {"duration": 0.4, "control_hold": "continuous"}),
        ("meet", "kinematic", {}),  # footprints overlap on the way
        ("grid", "kinematic", {}),  # 40 robots
        (FIG04, "dynamic", {"duration": 0.1, "physics__pose_noise": 0.2}),
        (FIG04, "dynamic", {"duration": 0.2, "physics__scale": 0.025}),  # the safety filter acts
    ],
)
def test_step_is_the_straightforward_computation(rel, mode, sets):
    """Every observation row, cost and reward of an episode equals the same thing built
    the long way from the simulation's public state (the true state, Simulation.inbox,
    poses_to_chained, the measurement noise's own stream), whatever the step's shortcuts
    (the held messages, the next tick's measurement, buffers, compiled kernels, the
    collision test skipped while robots are apart): the rows to the last bit (copies),
    the costs to the rounding of their sums (SUM_ROUNDING: coopsim.envs.kernels sums in
    index order, numpy's dot in BLAS's blocks; on the few robots of most cases the same
    bits)."""
    from coopsim.envs.core import NOISE_STREAM
    from coopsim.model.chained import poses_to_chained

    made = {"meet": meeting_robots, "grid": grid_robots}
    env = CoopEnv(made[rel]() if rel in made else scenario(rel, **sets), mode=mode)
    core, sim = env.core, env.sim
    phys = core.scenario.physics
    noisy = mode == "dynamic" and phys.pose_noise > 0
    noise = np.random.default_rng(np.random.SeedSequence(5, spawn_key=(NOISE_STREAM,)))
    sd = np.array([phys.pose_noise, phys.pose_noise, phys.heading_noise])

    def expected(box, age_offset, s):
        truth = sim.state
        measured = truth + noise.normal(0.0, sd, size=truth.shape) if noisy else truth
        chained = poses_to_chained(measured, core.built.offsets) if core.robots else measured
        qd = core._reference(s)[0] if core.tracking else None
        return truth, reference_rows(core, measured, chained, s, qd, box, age_offset)

    obs, _ = env.reset(seed=5)
    np.testing.assert_array_equal(obs, expected(sim.initial_inbox(), 0, 0.0)[1])
    drive = pattern(env, 60, seed=1) * 2  # some beyond the box: clipped
    if rel == "meet":
        drive[:, :2] = [env.action_space.high[0, 0], 0.0]  # head on, full speed
    if mode == "dynamic" and phys.scale == 0.025:
        drive *= 4  # mostly at the box's edges: the filter steps in
    seen = set()
    for a in drive:
        obs, reward, terminated, truncated, info = env.step(a)
        s = sim.controller_time
        truth, rows = expected(sim.inbox, 1, s)
        np.testing.assert_array_equal(obs, rows)
        clipped = np.clip(a, -core.bound, core.bound)
        pose_d = core._reference(s)[1] if core.tracking and core.robots else None
        desired = pose_d if core.robots else core._reference(s)[0] if core.tracking else None
        costs = reference_costs(core, truth, clipped, sim.last_command, desired)
        assert list(info["costs"]) == list(costs)
        for t, c in costs.items():  # to rounding: sums in index order, BLAS's in blocks
            assert info["costs"][t] == pytest.approx(c, rel=SUM_ROUNDING, abs=0.0), t
        want = -core.dt * sum(core.weights[t] * c for t, c in costs.items())
        assert reward == pytest.approx(want, rel=SUM_ROUNDING, abs=0.0)
        seen |= {t for t, c in costs.items() if c > 0}
        if terminated or truncated:
            break
    if rel == "meet":
        assert "collision" in seen
    if phys.scale == 0.025 and mode == "dynamic":
        assert "safety" in seen

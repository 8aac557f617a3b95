"""The batched dynamic plant against B runs of DynamicPlant: bit-identical worlds, isolated
divergences, frozen runs, and the errors of runs that cannot share a batch.

Every world is driven in closed loop by the same small state-feedback law, written in
elementwise arithmetic so that it gives the same bits on (m, 3) and (B, m, 3) arrays: any
difference in a world's physics or pose noise feeds back into its commands and shows.
"""

from __future__ import annotations

import numpy as np
import pytest

from coopsim.build import build
from coopsim.errors import ConfigError, DivergedError
from coopsim.physics.batch import BatchDynamicPlant
from coopsim.physics.from_scenario import dynamic_plant, scenario_world
from coopsim.physics.plant import DynamicPlant

from conftest import scenario

pytestmark = pytest.mark.physics

FIG05 = "paper/fig05_delay.yaml"
POSES = "[[-12, -5, 0.3], [-5, 8, -0.2], [5, 25, 0.3], [15, 20, -0.5], [25, -10, 1.0]]"
# Three variants of fig05: the paper's run; heavier robots with pose noise; other poses,
# less grip, a tighter torque limit and another physics.scale.
VARIANTS = [
    {},
    {"robot__mass": 1.3, "physics__pose_noise": 0.05, "physics__heading_noise": 0.01},
    {"agents__initial_poses": POSES, "robot__friction": 0.7, "robot__torque_limit": 0.5,
     "physics__scale": 0.03},
]  # fmt: skip
TICKS = 100


def _builts(variants=VARIANTS, rel=FIG05):
    # at the scale these worlds were written for (the default is 0.1 m/unit)
    return [build(scenario(rel, **{"physics__scale": 0.025, **sets})) for sets in variants]


def _rngs(n: int) -> list[np.random.Generator]:
    return [np.random.default_rng(100 + b) for b in range(n)]


def _law(y: np.ndarray) -> np.ndarray:
    """(v1, v2) from poses (..., m, 3): drive towards x = 7, turn with y and the heading."""
    v1 = np.clip(2.0 - 0.3 * y[..., 0], -8.0, 8.0)
    v2 = np.clip(0.02 * y[..., 1] - 0.5 * y[..., 2], -2.0, 2.0)
    return np.stack([v1, v2], axis=-1)


def _single(built, rng, drive=None, ticks=TICKS, kick=None):
    """A run on its own DynamicPlant: measured and true poses, extras, the error if any.
    ``kick`` (tick, robot, command) replaces one robot's command at one tick."""
    if drive is None:
        plant = dynamic_plant(built, rng)
    else:
        phys = built.scenario.physics
        noise = (phys.pose_noise, phys.heading_noise)
        plant = DynamicPlant(scenario_world(built), built.dt, phys.timestep,
                             pose_noise_std=noise, rng=rng, drive=drive)  # fmt: skip
    seen, truth, extras, error = [], [], [], None
    for k in range(ticks):
        y = plant.state()
        cmd = _law(y)
        if kick is not None and k == kick[0]:
            cmd[kick[1]] = kick[2]
        seen.append(y)
        try:
            plant.step(cmd)
        except DivergedError as exc:
            error = exc
            break
        truth.append(plant.true_state())
        extras.append(plant.extras())
    return np.array(seen), np.array(truth), extras, error, plant


def _batch(plant: BatchDynamicPlant, ticks=TICKS, kick=None, active=None):
    """The same closed loop on the batch; a world that diverged is frozen (inactive)."""
    live = np.ones(plant.B, dtype=bool)
    seen, truth, extras, diverged = [], [], [], []
    for k in range(ticks):
        y = plant.state()
        cmd = _law(y)
        if kick is not None and k == kick[0]:
            cmd[kick[1], kick[2]] = kick[3]
        step_active = live if active is None else live & active(k)
        seen.append(y)
        bad = plant.step(cmd, step_active)
        diverged.append(bad)
        live &= ~bad
        truth.append(plant.true_state())
        extras.append(plant.extras())
    return np.array(seen), np.array(truth), extras, np.array(diverged)


def _assert_world_matches(b, batch_run, single_run):
    """World b of the batch is its single run, bit for bit, up to the single run's end."""
    seen, truth, extras, _ = batch_run
    s_seen, s_truth, s_extras, _, _ = single_run
    n = len(s_truth)
    np.testing.assert_array_equal(seen[: len(s_seen), b], s_seen)
    np.testing.assert_array_equal(truth[:n, b], s_truth)
    for k in range(n):
        for key, value in s_extras[k].items():
            np.testing.assert_array_equal(extras[k][key][b], value, err_msg=f"{key} at {k}")


@pytest.mark.parametrize("drive", ["velocity_servo", "torque"])
def test_one_world_is_its_dynamic_plant_bit_for_bit(drive):
    built = _builts([VARIANTS[1]])[0]  # with pose noise
    plant = BatchDynamicPlant([built], _rngs(1), drive=drive)
    run = _batch(plant)
    _assert_world_matches(0, run, _single(built, _rngs(1)[0], drive))
    assert plant.describe() == [_single(built, _rngs(1)[0], drive, ticks=0)[4].describe()]
    assert not plant.failures


def test_three_worlds_with_different_poses_parameters_and_drives_are_their_runs():
    builts = _builts()
    drives = ["velocity_servo", "torque", "velocity_servo"]  # two groups, one batch
    plant = BatchDynamicPlant(builts, _rngs(3), drive=drives)
    run = _batch(plant)
    assert not run[3].any() and not plant.failures
    for b in range(3):
        single = _single(builts[b], _rngs(3)[b], drives[b])
        _assert_world_matches(b, run, single)
        assert plant.describe(b) == single[4].describe()
    # the worlds really differ: other poses, other physics
    assert not np.allclose(run[1][-1, 0], run[1][-1, 2])


def test_engines_and_thread_counts_give_the_same_bits():
    builts = _builts()
    runs = [
        _batch(BatchDynamicPlant(builts, _rngs(3), **kw), ticks=40)
        for kw in ({"threads": 1}, {"threads": 2}, {"engine": "serial"})
    ]
    for other in runs[1:]:
        np.testing.assert_array_equal(runs[0][0], other[0])
        np.testing.assert_array_equal(runs[0][1], other[1])


def test_a_tipped_robot_ends_its_world_only():
    # strong motors and a full reverse command on robot 3 of world 1 at tick 20: it tips
    strong = {"robot__torque_limit": 30, "robot__wheel_speed_limit": 400, "robot__wheel_kv": 2}
    variants = [VARIANTS[0], {**VARIANTS[1], **strong}, VARIANTS[2]]
    builts = _builts(variants)
    plant = BatchDynamicPlant(builts, _rngs(3))
    run = _batch(plant, kick=(20, 1, 2, [-300.0, 0.0]))
    single = _single(builts[1], _rngs(3)[1], kick=(20, 2, [-300.0, 0.0]))
    error = single[3]
    assert error is not None and "tipped over" in error.cause
    k_end = len(single[1])  # ticks the single run completed before the failing one
    diverged = run[3]
    assert diverged[:, 1].sum() == 1 and diverged[k_end, 1]
    assert not diverged[:, [0, 2]].any()
    assert plant.failures == {1: (error.cause, error.robot)}
    assert error.robot == 3
    assert plant.time[1] == pytest.approx(error.time)
    # the world keeps the pose it had when it failed (DynamicPlant's), then stays frozen
    np.testing.assert_array_equal(run[1][k_end, 1], single[4].true_state())
    assert (run[1][k_end:, 1] == run[1][k_end, 1]).all()
    for b in (0, 2):  # the other worlds go on, unchanged
        _assert_world_matches(b, run, _single(builts[b], _rngs(3)[b]))


def test_a_mujoco_warning_is_attributed_and_isolated():
    builts = _builts()
    plant = BatchDynamicPlant(builts, _rngs(3))
    first = _batch(plant, ticks=30)
    before = plant.true_state()
    m = plant.model(2)
    dof = int(m.jnt_dofadr[m.joint("robot4/left_wheel").id])
    plant.qvel(2)[dof] = np.nan  # MuJoCo flags BADQVEL and resets that world's state
    bad = plant.step(_law(plant.state()), np.ones(3, dtype=bool))
    assert bad.tolist() == [False, False, True]
    cause, robot = plant.failures[2]
    assert "mjWARN_BADQVEL" in cause and robot == 4
    np.testing.assert_array_equal(plant.true_state()[2], before[2])  # the last good pose
    assert plant.time.tolist() == pytest.approx([0.31, 0.31, 0.31])
    after = plant.true_state()
    rest = _batch(plant, ticks=20)  # world 2 is frozen from now on
    assert not rest[3].any()
    assert (rest[1][:, 2] == before[2]).all()
    for b in (0, 1):  # worlds 0 and 1 are still their own runs, bit for bit
        truth = np.concatenate([first[1][:, b], after[None, b], rest[1][:, b]])
        np.testing.assert_array_equal(truth, _single(builts[b], _rngs(3)[b], ticks=51)[1])


@pytest.mark.parametrize(
    ("drive", "cause"),
    [("velocity_servo", "mjWARN_BADCTRL"), ("torque", "non-finite wheel command")],
)
def test_a_nan_command_ends_its_world_only(drive, cause):
    builts = _builts()
    plant = BatchDynamicPlant(builts, _rngs(3), drive=drive)
    run = _batch(plant, ticks=30, kick=(10, 1, 1, [np.nan, 0.0]))
    single = _single(builts[1], _rngs(3)[1], drive, kick=(10, 1, [np.nan, 0.0]))
    assert cause in single[3].cause and single[3].robot == 2
    assert plant.failures == {1: (single[3].cause, 2)}
    assert run[3][:, 1].tolist() == [k == 10 for k in range(30)]
    np.testing.assert_array_equal(run[1][10:, 1], np.broadcast_to(run[1][9, 1], (20, 5, 3)))
    for b in (0, 2):
        _assert_world_matches(b, run, _single(builts[b], _rngs(3)[b], drive, ticks=30))


def test_inactive_worlds_are_not_advanced():
    builts = _builts()
    plant = BatchDynamicPlant(builts, _rngs(3))

    def active(k):  # world 0 pauses for ticks 10..19
        return np.array([not 10 <= k < 20, True, True])

    run = _batch(plant, ticks=40, active=active)
    truth, extras = run[1], run[2]
    assert (truth[10:20, 0] == truth[9, 0]).all()
    for key in extras[9]:
        assert (extras[15][key][0] == extras[9][key][0]).all()
    assert plant.time.tolist() == pytest.approx([0.30, 0.40, 0.40])
    assert not plant.failures
    # world 0 (no pose noise) is its run with the paused ticks left out
    kept = [k for k in range(40) if not 10 <= k < 20]
    np.testing.assert_array_equal(truth[kept, 0], _single(builts[0], None, ticks=30)[1])


def test_paths_are_not_drawn_and_the_physics_is_the_same():
    # fig10 tracks a reference: its path is drawn as capsules, as many as the duration
    # gives; the batch leaves them out so that runs of other durations share a layout
    builts = _builts([{"duration": 2}, {"duration": 3}], rel="paper/fig10_virtual_tracking.yaml")
    assert dynamic_plant(builts[0], None).model.ngeom != dynamic_plant(builts[1], None).model.ngeom
    plant = BatchDynamicPlant(builts, _rngs(2))
    run = _batch(plant, ticks=60)
    for b in range(2):
        _assert_world_matches(b, run, _single(builts[b], _rngs(2)[b], ticks=60))


def test_different_physics_steps_share_a_batch():
    builts = _builts([{}, {"physics__timestep": 0.001}])
    plant = BatchDynamicPlant(builts, _rngs(2))
    assert [d["substeps"] for d in plant.describe()] == [5, 10]
    run = _batch(plant, ticks=30)
    for b in range(2):
        _assert_world_matches(b, run, _single(builts[b], _rngs(2)[b], ticks=30))


def test_shapes():
    plant = BatchDynamicPlant(_builts(), _rngs(3))
    assert plant.state().shape == plant.true_state().shape == (3, 5, 3)
    plant.step(np.zeros((3, 5, 2)), np.ones(3, dtype=bool))
    ex = plant.extras()
    for key in ("wheel_torque", "wheel_speed", "torque_saturated", "speed_saturated"):
        assert ex[key].shape == (3, 5, 2)
    assert ex["torque_saturated"].dtype == ex["speed_saturated"].dtype == bool
    assert ex["lateral_slip"].shape == (3, 5)


def test_bad_input():
    builts = _builts([{}, {}])
    with pytest.raises(ValueError, match=r"shape \(2, 5, 2\)"):
        BatchDynamicPlant(builts, _rngs(2)).step(np.zeros((2, 4, 2)), np.ones(2, dtype=bool))
    with pytest.raises(ValueError, match=r"\(2,\) bool"):
        BatchDynamicPlant(builts, _rngs(2)).step(np.zeros((2, 5, 2)), np.ones(2))
    with pytest.raises(ConfigError, match="one Generator per run"):
        BatchDynamicPlant(builts, _rngs(1))
    with pytest.raises(ConfigError, match=r"robot\.drive"):
        BatchDynamicPlant(builts, _rngs(2), drive="tank")
    with pytest.raises(ConfigError, match="one drive per run"):
        BatchDynamicPlant(builts, _rngs(2), drive=["torque"])
    with pytest.raises(ConfigError, match="engine"):
        BatchDynamicPlant(builts, _rngs(2), engine="gpu")
    with pytest.raises(ConfigError, match="threads"):
        BatchDynamicPlant(builts, _rngs(2), threads=0)
    with pytest.raises(ConfigError, match=r"agents\.initial_poses") as info:
        four = "[[-10, -5, 0.1], [-5, 6, -0.2], [5, 25, 0.3], [15, 20, -0.5]]"
        BatchDynamicPlant(_builts([{}, {"agents__initial_poses": four,
                                        "agents__formation": "[[0,1],[1,0],[0,-1],[-1,0]]"}]),
                          _rngs(2))  # fmt: skip
    assert "run 1 has 4 robots" in str(info.value)
    with pytest.raises(ConfigError, match="control_step"):
        BatchDynamicPlant(_builts([{}, {"control_step": 0.02, "comms__delay": 0.1}]), _rngs(2))
    with pytest.raises(ConfigError, match=r"agents\.model"):
        BatchDynamicPlant([build(scenario("chained_n4_theorem1.yaml"))], _rngs(1))

"""The collision-avoidance safety filter, driven by a tiny kinematic loop of exact unicycle
arcs written here (not the project's loop): distances between safety points, wheel
limits, the fast path, the fallback on infeasible QPs, and bad arguments."""

from __future__ import annotations

import json

import numpy as np
import pytest
from scipy.optimize import minimize

from coopsim.control import safety
from coopsim.control.safety import SafetyFilter
from coopsim.errors import ConfigError
from coopsim.model.chained import unicycle_arc_step
from coopsim.physics.footprint import robot_footprint
from coopsim.physics.robot import RobotParams

SCALE = 0.025  # m per scenario unit (the tests were written at 0.025; the default is 0.1)
DT = 0.01  # s, the default control step
ROBOT = RobotParams()
FOOT = robot_footprint(ROBOT)
D = FOOT.safety_distance() / SCALE  # units
L = FOOT.centre / SCALE  # units
R_W, B_W, W_MAX = ROBOT.wheel_radius, ROBOT.track / 2.0, ROBOT.wheel_speed_limit
V_MAX = W_MAX * R_W / SCALE  # units/s, both wheels at the limit


def make(m: int, **kw) -> SafetyFilter:
    args = dict(
        distance=FOOT.safety_distance(),
        projection=FOOT.centre,
        gain=2.0,
        wheel_radius=R_W,
        half_track=B_W,
        scale=SCALE,
        wheel_speed_limit=W_MAX,
    )
    args.update(kw)
    return SafetyFilter(m, **args)


def wheel_rates(cmd: np.ndarray) -> np.ndarray:
    """(m, 2) left and right wheel rates (rad/s) of (v1 units/s, v2 rad/s)."""
    v = cmd[:, 0] * SCALE
    return np.column_stack((v - cmd[:, 1] * B_W, v + cmd[:, 1] * B_W)) / R_W


def go_to_goal(poses: np.ndarray, goals: np.ndarray) -> np.ndarray:
    """Drive at full speed towards each goal, turning towards it; scaled so the faster
    wheel is exactly at its limit (the law itself respects the limits)."""
    d = goals - poses[:, :2]
    err = np.angle(np.exp(1j * (np.arctan2(d[:, 1], d[:, 0]) - poses[:, 2])))
    dist = np.hypot(d[:, 0], d[:, 1])
    cmd = np.column_stack((np.minimum(dist, V_MAX) * np.cos(err).clip(0.0), 3.0 * err))
    over = np.abs(wheel_rates(cmd)).max(axis=1) / W_MAX
    return cmd / np.maximum(over, 1.0)[:, None]


def safety_points(poses: np.ndarray) -> np.ndarray:
    return poses[:, :2] + L * np.column_stack((np.cos(poses[:, 2]), np.sin(poses[:, 2])))


def min_pair_distance(poses: np.ndarray) -> float:
    p = safety_points(poses)
    d = np.hypot(*(p[:, None, :] - p[None, :, :]).transpose(2, 0, 1))
    return float(d[np.triu_indices(len(p), 1)].min())


def drive(filt, poses, goals, ticks):
    """Run the loop; return the final poses, the smallest safety-point distance over the
    run and the last filtered command. Checks that the filter's own statistic is the
    smallest distance at the ticks it saw."""
    closest = min_pair_distance(poses)
    seen = np.inf
    out = None
    for _ in range(ticks):
        cmd = go_to_goal(poses, goals)
        seen = min(seen, min_pair_distance(poses))
        out = filt.filter(poses, cmd)
        assert np.isfinite(out).all()
        assert (np.abs(wheel_rates(out)) <= W_MAX * (1 + 1e-6)).all()
        poses = unicycle_arc_step(poses, out, DT)
        assert np.isfinite(poses).all()
        closest = min(closest, min_pair_distance(poses))
    assert filt.stats()["min_distance_m"] == pytest.approx(seen * SCALE, rel=1e-12)
    return poses, closest, out


def circle(m: int, radius: float) -> tuple[np.ndarray, np.ndarray]:
    ang = 2 * np.pi * np.arange(m) / m
    xy = radius * np.column_stack((np.cos(ang), np.sin(ang)))
    return np.column_stack((xy, ang + np.pi)), -xy


# --- safety in closed loop ---------------------------------------------------------------


def test_the_default_distance_fits_the_paper_formation():
    # neighbours of the paper's formation are ~11.7 units apart at scale 0.025
    assert 8.0 < D < 11.7 * 0.9


@pytest.mark.parametrize("offset", [0.0, 1.5])
def test_head_on_at_full_speed_never_closer_than_D(offset):
    filt = make(2)
    poses = np.array([[-25.0, offset / 2, 0.0], [25.0, -offset / 2, np.pi]])
    goals = np.array([[25.0, offset / 2], [-25.0, -offset / 2]])
    unfiltered = poses.copy()
    for _ in range(300):  # without the filter they collide: the test can fail
        unfiltered = unicycle_arc_step(unfiltered, go_to_goal(unfiltered, goals), DT)
        assert min_pair_distance(unfiltered) > 0.0
        if min_pair_distance(unfiltered) < D / 2:
            break
    else:
        pytest.fail("the unfiltered law should bring them within D/2")

    final, closest, out = drive(filt, poses, goals, 1500)
    assert closest >= D * (1 - 1e-9)
    passed = final[0, 0] > final[1, 0]
    stopped = np.abs(out).max() < 1e-3
    assert passed or stopped, (final, out)
    s = filt.stats()
    assert s["qp_failures"] == 0 and s["fallbacks"] == 0
    assert 0.0 < s["changed_fraction"] < 1.0 and s["max_change"] > 0.0
    assert s["min_margin_m"] >= -1e-9 * s["distance_m"]
    assert s["distance_m"] == pytest.approx(D * SCALE)


@pytest.mark.parametrize("class_k", ["linear", "cubic"])
def test_five_robots_swapping_through_the_centre_never_closer_than_D(class_k):
    filt = make(5, class_k=class_k)
    poses, goals = circle(5, 30.0)
    final, closest, _ = drive(filt, poses, goals, 1500)
    assert closest >= D * (1 - 1e-9)
    s = filt.stats()
    assert s["changed_ticks"] > 0 and s["qp_solves"] > 0 and s["qp_failures"] == 0
    # they got going: every robot left its start by more than D
    assert (np.hypot(*(final[:, :2] - poses[:, :2]).T) > D).all()


def test_arena_walls_keep_the_safety_points_inside():
    arena = [-40.0, 40.0, -30.0, 30.0]
    filt = make(3, arena=arena)
    poses = np.array([[0.0, 0.0, 0.0], [0.0, 10.0, np.pi / 2], [-10.0, -10.0, -2.5]])
    goals = np.array([[200.0, 0.0], [0.0, 200.0], [-200.0, -200.0]])  # beyond the walls
    p_max = np.array([-np.inf, -np.inf])
    p_min = np.array([np.inf, np.inf])
    for _ in range(1000):
        out = filt.filter(poses, go_to_goal(poses, goals))
        poses = unicycle_arc_step(poses, out, DT)
        p = safety_points(poses)
        p_max, p_min = np.maximum(p_max, p.max(axis=0)), np.minimum(p_min, p.min(axis=0))
    half = D / 2
    assert p_max[0] <= arena[1] - half + 1e-9 and p_max[1] <= arena[3] - half + 1e-9
    assert p_min[0] >= arena[0] + half - 1e-9 and p_min[1] >= arena[2] + half - 1e-9
    assert p_max[0] > arena[1] - half - 1.0  # it did drive up to the wall
    assert filt.stats()["qp_failures"] == 0


def test_many_robots_use_the_tree_path_with_the_same_result(monkeypatch):
    rng = np.random.default_rng(3)
    m = 40
    k = np.arange(m)
    xy = 1.3 * D * np.column_stack((k % 7, k // 7))
    th = rng.uniform(-np.pi, np.pi, m)
    poses = np.column_stack((xy, th))
    goals = xy + 1e3 * np.column_stack((np.cos(th), np.sin(th)))
    tree = make(m)
    monkeypatch.setattr(safety, "DENSE_PAIRS_UP_TO", 100)
    dense = make(m)
    assert tree._dense is None and dense._dense is not None
    closest = min_pair_distance(poses)
    for _ in range(60):
        cmd = go_to_goal(poses, goals)
        a, b = tree.filter(poses, cmd), dense.filter(poses, cmd)
        np.testing.assert_allclose(a, b, atol=1e-9)
        rate, h = all_pair_rates(poses, a)
        assert (rate >= -2.0 * h - 1e-6 * (1 + np.abs(rate))).all()  # every barrier row
        poses = unicycle_arc_step(poses, a, DT)
        closest = min(closest, min_pair_distance(poses))
    assert closest >= D * (1 - 1e-9)
    assert tree.stats()["qp_solves"] > 0


def test_the_verlet_list_holds_every_pair_within_the_neighbourhood():
    """The tree path keeps its candidate pairs until a point has moved a quarter radius:
    over a random walk with steps of up to a fifth of the radius (rebuilds and reuses both
    happen), every pair within the neighbourhood is a candidate, sorted and unique."""
    rng = np.random.default_rng(7)
    m = 60
    filt = make(m)
    assert filt._dense is None
    nb = filt.neighbourhood
    p = rng.uniform(0.0, 6.0 * nb, m) + 1j * rng.uniform(0.0, 6.0 * nb, m)
    builds = 0
    for _ in range(200):
        before = filt._verlet
        # headings 0: the safety points are p where (x, y) = p - l
        poses = np.column_stack([p.real - filt.projection, p.imag, np.zeros(m)])
        filt._evaluate(poses, np.zeros((m, 2)))
        i, j = filt._verlet[:2]
        builds += filt._verlet is not before
        d = np.abs(p[:, None] - p[None, :])
        want = {(a, b) for a, b in zip(*np.nonzero(np.triu(d <= nb, 1)), strict=True)}
        have = list(zip(i.tolist(), j.tolist(), strict=True))
        assert want <= set(have) and have == sorted(set(have))
        step = rng.uniform(0.0, 0.2 * nb, m)
        p = p + step * np.exp(1j * rng.uniform(-np.pi, np.pi, m))
    assert 10 < builds < 200


# --- the QP itself -----------------------------------------------------------------------


def test_the_filtered_command_is_the_constrained_optimum():
    """An independent solve over (v1, v2) with the constraints written from scratch."""
    filt = make(3)
    poses = np.array([[0.0, 0.0, 0.3], [D * 1.2, 0.5, np.pi - 0.2], [2.0, -D * 1.1, 1.4]])
    cmd = np.array([[V_MAX * 0.9, 0.4], [V_MAX * 0.8, -0.6], [V_MAX * 0.7, 0.1]])
    out = filt.filter(poses, cmd)
    assert filt.stats()["qp_solves"] == 1

    th = poses[:, 2]
    p = safety_points(poses)

    def u_of(v):  # the safety points' velocity
        v = v.reshape(-1, 2)
        return np.column_stack(
            (
                v[:, 0] * np.cos(th) - L * v[:, 1] * np.sin(th),
                v[:, 0] * np.sin(th) + L * v[:, 1] * np.cos(th),
            )
        )

    u_law = u_of(cmd.ravel())
    pairs = [(0, 1), (0, 2), (1, 2)]

    def pair_rows(v):
        u = u_of(v)
        out = []
        for i, j in pairs:
            dp = p[i] - p[j]
            out.append(2 * dp @ (u[i] - u[j]) + 2.0 * (dp @ dp - D * D))
        return np.array(out)

    def wheel_rows(v):
        w = wheel_rates(v.reshape(-1, 2)).ravel()
        return np.concatenate((W_MAX - w, W_MAX + w))

    def cost(v):
        return ((u_of(v) - u_law) ** 2).sum()

    assert pair_rows(cmd.ravel()).min() < 0  # the law violates a pair constraint
    v = out.ravel()
    assert pair_rows(v).min() >= -1e-9 and wheel_rows(v).min() >= -1e-9  # feasible
    res = minimize(
        cost,
        cmd.ravel(),
        constraints=[{"type": "ineq", "fun": pair_rows}, {"type": "ineq", "fun": wheel_rows}],
        method="SLSQP",
        options={"ftol": 1e-12, "maxiter": 500},
    )
    # SLSQP may stop at the optimum with "positive directional derivative": check its
    # point, not its flag
    assert pair_rows(res.x).min() >= -1e-7 and wheel_rows(res.x).min() >= -1e-7
    assert cost(v) <= res.fun + 1e-7
    np.testing.assert_allclose(out, res.x.reshape(-1, 2), atol=1e-4)


def test_wheel_limits_are_respected_by_the_filtered_command():
    rng = np.random.default_rng(11)
    filt = make(6)
    for _ in range(50):
        poses = np.column_stack(
            (rng.uniform(-15, 15, 6), rng.uniform(-15, 15, 6), rng.uniform(-4, 4, 6))
        )
        cmd = np.column_stack((rng.uniform(-2, 2, 6) * V_MAX, rng.uniform(-8, 8, 6)))
        out = filt.filter(poses, cmd)
        ok = filt.stats()
        if ok["qp_failures"]:  # random overlaps may be infeasible: those robots stop
            continue
        assert (np.abs(wheel_rates(out)) <= W_MAX * (1 + 1e-6)).all()
    assert filt.stats()["qp_solves"] >= 40


def test_a_command_that_satisfies_everything_is_returned_unchanged():
    filt = make(4, arena=[-100, 100, -100, 100])
    poses = np.array([[0, 0, 0.0], [40, 0, 1.0], [0, 40, 2.0], [40, 40, -1.0]])
    cmd = np.array([[V_MAX * 0.5, 0.3], [-V_MAX * 0.5, -0.2], [0.1, 0.0], [0.0, 1.0]])
    cmd_before = cmd.copy()
    out = filt.filter(poses, cmd)
    assert out is not cmd and out.tobytes() == cmd.tobytes()
    assert cmd.tobytes() == cmd_before.tobytes()  # the input is not touched
    s = filt.stats()
    assert s["ticks"] == 1 and s["changed_ticks"] == 0 and s["qp_solves"] == 0
    assert s["changed_fraction"] == 0.0 and s["max_change"] == 0.0
    # a law at the wheel limit up to rounding is not filtered either
    at_limit = go_to_goal(poses, poses[:, :2] + 1e3) * (1 + 1e-12)
    assert filt.filter(poses, at_limit).tobytes() == at_limit.tobytes()
    assert filt.stats()["qp_solves"] == 0


def jam(m: int, spacing: float) -> tuple[np.ndarray, np.ndarray]:
    """m robots on a grid 8 wide, ``spacing`` apart, random headings, each sent to the
    mirror robot's place: a jam in which most robots bind."""
    k = np.arange(m)
    xy = spacing * np.column_stack((k % 8, k // 8))
    th = np.random.default_rng(5).uniform(-np.pi, np.pi, m)
    return np.column_stack((xy, th)), xy[::-1] + 0.5 * D


def test_batches_of_components_reach_the_one_qp_optimum(monkeypatch):
    # a 40-robot jam solved as one QP (the default up to ONE_QP_UP_TO robots) and in
    # batches of about 4 robots (the path above ONE_QP_UP_TO): the same commands, each
    # within every barrier row
    m = 40
    poses, goals = jam(m, 1.2 * D)
    one, batched = make(m), make(m)
    batched_solves = 0
    for _ in range(40):
        cmd = go_to_goal(poses, goals)
        a = one.filter(poses, cmd)
        before = batched.stats()["qp_solves"]
        with monkeypatch.context() as mp:
            mp.setattr(safety, "ONE_QP_UP_TO", 4)
            mp.setattr(safety, "QP_BATCH_ROBOTS", 4)
            b = batched.filter(poses, cmd)
        batched_solves += batched.stats()["qp_solves"] - before
        np.testing.assert_allclose(a, b, atol=1e-9)
        rate, h = all_pair_rates(poses, a)
        assert (rate >= -2.0 * h - 1e-6 * (1 + np.abs(rate))).all()
        poses = unicycle_arc_step(poses, a, DT)
    assert batched_solves > 2 * one.stats()["qp_solves"] > 0  # the batches were used


def test_warm_rows_reach_the_cold_optimum_in_fewer_qps():
    # the first round starts from the rows binding at the last tick (warm rows): in a
    # 20-robot jam, the same commands as a filter that starts each tick from the violated
    # rows alone (up to the solver's tolerance: the wheel rows are met to ~1e-9), in about
    # half the QPs (one round a tick instead of two)
    m = 20
    poses, goals = jam(m, 1.1 * D)
    warm, cold = make(m), make(m)
    for _ in range(60):
        cmd = go_to_goal(poses, goals)
        a = warm.filter(poses, cmd)
        cold._warm = None
        b = cold.filter(poses, cmd)
        np.testing.assert_allclose(a, b, atol=1e-7)
        rate, h = all_pair_rates(poses, a)
        assert (rate >= -2.0 * h - 1e-6 * (1 + np.abs(rate))).all()
        poses = unicycle_arc_step(poses, a, DT)
    assert warm.stats()["changed_ticks"] == 60
    assert warm.stats()["qp_solves"] < 0.7 * cold.stats()["qp_solves"]


def test_each_qp_carries_its_rows_sizes(monkeypatch):
    # the solution check's tolerance scales with each row's size, which the QP carries
    # from its build: between the dense A's row sum of |entries| and sqrt 2 times it, in a
    # jam and with stopped robots (whose end of a row has no entry)
    built = []
    build = SafetyFilter._build

    def spy(self, *args):
        qp = build(self, *args)
        built.append(qp)
        return qp

    monkeypatch.setattr(SafetyFilter, "_build", spy)
    m = 20
    poses, goals = jam(m, 1.1 * D)
    filt = make(m)
    for _ in range(5):
        cmd = go_to_goal(poses, goals)
        poses = unicycle_arc_step(poses, filt.filter(poses, cmd), DT)
    overlap = np.array([[0.0, 0.0, 0.0], [0.3, 0.0, 0.5], [-1.2 * D, 0.0, 0.0]])
    make(3).filter(overlap, np.full((3, 2), [V_MAX * 0.5, 0.0]))  # a stopped pair
    assert any(qp.pairs > 0 and qp.A.shape[1] < 6 for qp in built[-2:])  # robot 2 alone
    for qp in built:
        l1 = np.abs(qp.A).sum(axis=1)
        assert (l1 <= qp.row_size * (1 + 1e-12)).all()
        assert (qp.row_size <= np.sqrt(2.0) * l1 * (1 + 1e-12)).all()


def test_a_far_component_keeps_its_command_while_another_binds():
    filt = make(4)
    poses = np.array([[0, 0, 0.0], [1.05 * D, 0, np.pi], [200, 0, 0.0], [200, 40, 0.0]])
    cmd = np.array([[V_MAX * 0.9, 0.0], [V_MAX * 0.9, 0.0], [V_MAX * 0.9, 0.1], [3.0, -0.2]])
    out = filt.filter(poses, cmd)
    assert filt.stats()["changed_ticks"] == 1
    assert not np.array_equal(out[:2], cmd[:2])
    assert out[2:].tobytes() == cmd[2:].tobytes()


# --- infeasible QPs -------------------------------------------------------------------------


def pair_rate(poses: np.ndarray, cmd: np.ndarray, i: int, j: int) -> tuple[float, float]:
    """(dh/dt, h) of the pair (i, j) of safety points under ``cmd``."""
    th = poses[:, 2]
    p = safety_points(poses)
    u = np.column_stack(
        (
            cmd[:, 0] * np.cos(th) - L * cmd[:, 1] * np.sin(th),
            cmd[:, 0] * np.sin(th) + L * cmd[:, 1] * np.cos(th),
        )
    )
    dp = p[i] - p[j]
    return float(2 * dp @ (u[i] - u[j])), float(dp @ dp - D * D)


def all_pair_rates(poses: np.ndarray, cmd: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(dh/dt, h) of every pair of safety points under ``cmd``."""
    th = poses[:, 2]
    p = safety_points(poses)
    u = np.column_stack(
        (
            cmd[:, 0] * np.cos(th) - L * cmd[:, 1] * np.sin(th),
            cmd[:, 0] * np.sin(th) + L * cmd[:, 1] * np.cos(th),
        )
    )
    i, j = np.triu_indices(len(poses), 1)
    dp = p[i] - p[j]
    return 2 * (dp * (u[i] - u[j])).sum(axis=1), (dp * dp).sum(axis=1) - D * D


def test_overlapping_robots_are_stopped_and_counted_not_a_crash():
    filt = make(5)
    poses = np.array(
        [
            [0.0, 0.0, 0.0],
            [0.3, 0.0, 0.5],  # overlapping robot 0: no command separates them fast enough
            [-1.2 * D, 0.0, 0.0],  # following robot 0 at its speed: fine while 0 drives
            [300.0, 0.0, 0.0],  # far away: binding alone (approaching robot 4)
            [300.0 + 1.05 * D, 0.0, np.pi],
        ]
    )
    cmd = np.full((5, 2), [V_MAX * 0.5, 0.0])
    rate, h = pair_rate(poses, cmd, 2, 0)
    assert rate >= -2.0 * h  # the law keeps robot 2's rows: it starts outside the QP
    out = filt.filter(poses, cmd)
    np.testing.assert_array_equal(out[:2], 0.0)  # the infeasible pair stops
    assert out[2, 0] < cmd[2, 0]  # robot 2 brakes for the stopped pair ...
    for k in (0, 1):  # ... as much as the barrier asks: dh/dt >= -k h
        rate, h = pair_rate(poses, out, 2, k)
        assert rate >= -2.0 * h - 1e-6
    assert not np.array_equal(out[3:], cmd[3:])  # the other component is filtered
    assert np.abs(out[3:]).max() > 0.0
    s = filt.stats()
    assert s["qp_failures"] >= 1 and s["fallbacks"] == 1 and s["stopped_robot_ticks"] == 2
    assert s["qp_rounds_max"] >= 2  # robot 2's rows were added once the pair stopped
    assert s["min_margin_m"] < 0  # the overlap is reported
    json.dumps(s)  # plain numbers


def test_a_robot_far_outside_the_arena_is_stopped():
    filt = make(2, arena=[-50, 50, -50, 50])
    poses = np.array([[120.0, 0.0, 0.0], [0.0, 0.0, 0.0]])  # robot 0 far beyond x_max
    cmd = np.array([[V_MAX * 0.5, 0.0], [1.0, 0.0]])
    out = filt.filter(poses, cmd)
    np.testing.assert_array_equal(out[0], 0.0)
    assert out[1].tobytes() == cmd[1].tobytes()  # another component, satisfied
    s = filt.stats()
    assert s["qp_failures"] == 1 and s["fallbacks"] == 1 and s["stopped_robot_ticks"] == 1


# --- bad arguments ---------------------------------------------------------------------------


@pytest.mark.parametrize(
    ("kwargs", "field"),
    [
        ({"distance": -0.2}, "safety.distance"),
        ({"distance": float("nan")}, "safety.distance"),
        ({"gain": 0.0}, "safety.gain"),
        ({"gain": "fast"}, "safety.gain"),
        ({"neighbourhood": 0.1}, "safety.neighbourhood"),  # below the distance
        ({"arena": [0, 100, 0]}, "safety.arena"),
        ({"arena": [100, 0, 0, 100]}, "safety.arena"),
        ({"arena": [0, 5, 0, 100]}, "safety.arena"),  # narrower than D: no robot fits
        ({"projection": 0.0}, "safety.projection"),
        ({"class_k": "quadratic"}, "safety.class_k"),
        ({"scale": 0.0}, "physics.scale"),
        ({"wheel_radius": -1.0}, "robot.wheel_radius"),
        ({"wheel_speed_limit": float("inf")}, "robot.wheel_speed_limit"),
    ],
)
def test_bad_arguments_name_the_field(kwargs, field):
    with pytest.raises(ConfigError) as err:
        make(3, **kwargs)
    assert err.value.field == field
    assert str(err.value).startswith(field)


def test_bad_robot_count_and_shapes():
    with pytest.raises(ConfigError, match=r"^agents\.m"):
        make(0)
    filt = make(3)
    with pytest.raises(ValueError, match=r"expected poses \(3, 3\)"):
        filt.filter(np.zeros((2, 3)), np.zeros((3, 2)))

"""Chained form (1), unicycle (56), transforms (58)/(62), input maps and RK4."""

from __future__ import annotations

import numpy as np
import pytest

from coopsim.errors import ConfigError
from coopsim.model.chained import (
    centroid_offsets,
    chained_inputs,
    chained_rhs,
    chained_to_poses,
    poses_to_chained,
    rk4_step,
    robot_inputs,
    unicycle_rhs,
)


@pytest.fixture
def sample():
    rng = np.random.default_rng(20240607)
    m = 6
    pose = np.column_stack([rng.uniform(-10, 10, (m, 2)), rng.uniform(-7, 7, m)])
    offsets = rng.uniform(-5, 5, (m, 2))
    v = np.column_stack([rng.uniform(-2, 2, m), rng.uniform(-1, 1, m)])
    return pose, offsets, v


def test_chained_rhs_by_hand():
    q = np.array([[1.0, 2.0, 3.0, 4.0], [0.5, -1.0, 0.0, 2.0]])
    u = np.array([[2.0, -1.0], [-3.0, 4.0]])
    expected = np.array([[2.0, -1.0, 4.0, 6.0], [-3.0, 4.0, 3.0, 0.0]])
    np.testing.assert_array_equal(chained_rhs(q, u), expected)
    # single agent (no leading axis) works the same way
    np.testing.assert_array_equal(chained_rhs(q[0], u[0]), expected[0])


def test_unicycle_rhs_by_hand():
    pose = np.array([[0.0, 0.0, 0.0], [1.0, 2.0, np.pi / 2]])
    v = np.array([[2.0, 0.5], [3.0, -1.0]])
    np.testing.assert_allclose(
        unicycle_rhs(pose, v), [[2.0, 0.0, 0.5], [0.0, 3.0, -1.0]], atol=1e-15
    )


def _jacobian_58(pose, offsets):
    """Hand-written d(q1, q2, q3)/d(x, y, θ) of (58), one (3, 3) block per agent."""
    dx, dy = pose[:, 0] - offsets[:, 0], pose[:, 1] - offsets[:, 1]
    c, s = np.cos(pose[:, 2]), np.sin(pose[:, 2])
    zero = np.zeros_like(c)
    return np.stack(
        [
            np.stack([zero, zero, -np.ones_like(c)], -1),
            np.stack([c, s, -dx * s + dy * c], -1),
            np.stack([-s, c, -dx * c - dy * s], -1),
        ],
        axis=1,
    )


def test_transform_58_maps_the_unicycle_to_chained_form_chain_rule(sample):
    pose, offsets, v = sample
    q = poses_to_chained(pose, offsets)
    qdot = np.einsum("mij,mj->mi", _jacobian_58(pose, offsets), unicycle_rhs(pose, v))
    np.testing.assert_allclose(qdot, chained_rhs(q, chained_inputs(v, q)), atol=1e-12)


def test_transform_58_maps_the_unicycle_to_chained_form_finite_difference(sample):
    pose, offsets, v = sample
    h = 1e-4  # central difference of a fine RK4 solution: error O(h²) ~ 1e-8
    ahead = rk4_step(unicycle_rhs, pose, v, h, substeps=4)
    behind = rk4_step(unicycle_rhs, pose, v, -h, substeps=4)
    qdot = (poses_to_chained(ahead, offsets) - poses_to_chained(behind, offsets)) / (2 * h)
    q = poses_to_chained(pose, offsets)
    np.testing.assert_allclose(qdot, chained_rhs(q, chained_inputs(v, q)), atol=1e-7)


def test_unicycle_and_chained_trajectories_agree(sample):
    pose, offsets, v = sample
    q = poses_to_chained(pose, offsets)
    p = pose.copy()

    def chained_under_v(q, v):
        return chained_rhs(q, chained_inputs(v, q))

    for _ in range(200):
        p = rk4_step(unicycle_rhs, p, v, 0.01)
        q = rk4_step(chained_under_v, q, v, 0.01)
    np.testing.assert_allclose(poses_to_chained(p, offsets), q, atol=1e-9)


def test_round_trips_are_identity(sample):
    pose, offsets, _ = sample
    q = poses_to_chained(pose, offsets)
    back = chained_to_poses(q, offsets)
    np.testing.assert_allclose(back[:, :2], pose[:, :2], atol=1e-12)
    wrapped = np.angle(np.exp(1j * (back[:, 2] - pose[:, 2])))
    np.testing.assert_allclose(wrapped, 0.0, atol=1e-12)
    np.testing.assert_array_equal(q[:, 0], -pose[:, 2])  # heading is kept unwrapped
    np.testing.assert_allclose(poses_to_chained(back, offsets), q, atol=1e-12)


def test_input_maps_invert_each_other(sample):
    pose, offsets, v = sample
    q = poses_to_chained(pose, offsets)
    u = chained_inputs(v, q)
    np.testing.assert_allclose(u[:, 0], -v[:, 1])
    np.testing.assert_allclose(u[:, 1], v[:, 0] + q[:, 2] * v[:, 1])
    np.testing.assert_allclose(robot_inputs(u, q), v, atol=1e-13)
    np.testing.assert_allclose(chained_inputs(robot_inputs(u, q), q), u, atol=1e-13)


def test_centroid_offsets_give_transform_62(sample):
    pose, offsets, _ = sample
    rel = centroid_offsets(offsets)
    np.testing.assert_allclose(rel.mean(axis=0), 0.0, atol=1e-14)
    # (62) written out: x_j - p_jx + mean(p_x), likewise for y.
    big_x = pose[:, 0] - offsets[:, 0] + offsets[:, 0].mean()
    big_y = pose[:, 1] - offsets[:, 1] + offsets[:, 1].mean()
    c, s = np.cos(pose[:, 2]), np.sin(pose[:, 2])
    q62 = np.column_stack([-pose[:, 2], big_x * c + big_y * s, -big_x * s + big_y * c])
    np.testing.assert_allclose(poses_to_chained(pose, rel), q62, atol=1e-12)


def _arc(pose, v, t):
    """Exact unicycle motion under constant (v1, v2), v2 != 0: a circular arc."""
    th = pose[:, 2] + v[:, 1] * t
    r = v[:, 0] / v[:, 1]
    x = pose[:, 0] + r * (np.sin(th) - np.sin(pose[:, 2]))
    y = pose[:, 1] - r * (np.cos(th) - np.cos(pose[:, 2]))
    return np.column_stack([x, y, th])


def test_rk4_is_fourth_order_on_the_unicycle_arc(sample):
    pose, _, v = sample
    v = v.copy()
    v[:, 1] = np.where(np.abs(v[:, 1]) < 0.2, 0.5, v[:, 1])
    t_end = 2.0
    exact = _arc(pose, v, t_end)
    errors = []
    for steps in (10, 20, 40):
        p = pose.copy()
        for _ in range(steps):
            p = rk4_step(unicycle_rhs, p, v, t_end / steps)
        errors.append(np.max(np.abs(p - exact)))
    ratios = np.array(errors[:-1]) / np.array(errors[1:])
    assert np.all((ratios > 13.0) & (ratios < 19.0)), ratios


def test_rk4_substeps_equal_repeated_steps(sample):
    pose, _, v = sample
    once = rk4_step(unicycle_rhs, pose, v, 0.3, substeps=3)
    by_hand = pose
    for _ in range(3):
        by_hand = rk4_step(unicycle_rhs, by_hand, v, 0.1)
    np.testing.assert_allclose(once, by_hand, atol=1e-14)
    assert once is not pose and not np.shares_memory(once, pose)


def test_rk4_is_exact_for_the_chained_form_with_constant_inputs():
    # Constant u: q is polynomial in t of degree n-1 = 3 < 5, so RK4 is exact.
    q0 = np.array([[0.3, -1.0, 2.0, 0.5]])
    u = np.array([[0.7, -0.2]])
    t = 1.3
    q1 = q0[0, 0] + u[0, 0] * t
    q2 = q0[0, 1] + u[0, 1] * t
    q3 = q0[0, 2] + u[0, 0] * (q0[0, 1] * t + u[0, 1] * t**2 / 2)
    q4 = q0[0, 3] + u[0, 0] * (q0[0, 2] * t + u[0, 0] * (q0[0, 1] * t**2 / 2 + u[0, 1] * t**3 / 6))
    np.testing.assert_allclose(rk4_step(chained_rhs, q0, u, t), [[q1, q2, q3, q4]], atol=1e-13)


@pytest.mark.parametrize(
    ("call", "field"),
    [
        (lambda: chained_rhs(np.zeros((3, 4)), np.zeros((2, 2))), "u"),
        (lambda: chained_rhs(np.zeros((3, 4)), np.zeros((3, 3))), "u"),
        (lambda: unicycle_rhs(np.zeros((3, 4)), np.zeros((3, 2))), "v"),
        (lambda: poses_to_chained(np.zeros((3, 3)), np.zeros((2, 2))), "offsets"),
        (lambda: chained_to_poses(np.zeros((3, 4)), np.zeros((3, 2))), "offsets"),
        (lambda: robot_inputs(np.zeros((3, 2)), np.zeros((3, 4))), "u"),
        (lambda: centroid_offsets(np.zeros((3, 3))), "offsets"),
        (lambda: rk4_step(chained_rhs, np.zeros((1, 3)), np.zeros((1, 2)), 0.1, 0), "substeps"),
        (lambda: rk4_step(chained_rhs, np.zeros((1, 3)), np.zeros((1, 2)), np.nan), "h"),
    ],
)
def test_bad_shapes_raise_config_errors(call, field):
    with pytest.raises(ConfigError) as err:
        call()
    assert err.value.field == field


def test_unicycle_arc_step_is_the_exact_zoh_solution():
    from coopsim.model.chained import unicycle_arc_step

    rng = np.random.default_rng(5)
    pose = rng.normal(size=(6, 3))
    v = rng.normal(size=(6, 2)) * 3
    v[0, 1] = 0.0  # straight line
    fine = rk4_step(unicycle_rhs, pose, v, 0.1, substeps=200)
    np.testing.assert_allclose(unicycle_arc_step(pose, v, 0.1), fine, atol=1e-12)


def test_the_arc_step_and_transform_58_are_their_plain_formulas_bit_for_bit():
    """The in-place forms of the batch's hot path against the formulas as written."""
    from coopsim.model.chained import unicycle_arc_step

    rng = np.random.default_rng(11)
    pose = rng.normal(size=(64, 5, 3)) * 10.0 ** rng.integers(-4, 4, size=(64, 1, 1))
    v = rng.normal(size=(64, 5, 2)) * 10.0 ** rng.integers(-6, 3, size=(64, 1, 1))
    off = rng.normal(size=(64, 5, 2))
    v[0, :, 1] = 0.0  # straight lines
    v[1, :2, 1] = -0.0
    pose[2, 0] = [np.inf, -0.0, np.nan]
    for h in (0.01, 0.5):
        th = pose[..., 2]
        half = (0.5 * h) * v[..., 1]
        sinc = np.divide(np.sin(half), half, out=np.ones_like(half), where=half != 0.0)
        chord = (h * v[..., 0]) * sinc
        mid = th + half
        x, y = pose[..., 0] + chord * np.cos(mid), pose[..., 1] + chord * np.sin(mid)
        want = np.stack([x, y, th + 2.0 * half], axis=-1)
        with np.errstate(all="ignore"):
            assert unicycle_arc_step(pose, v, h).tobytes() == want.tobytes()
    dx, dy, th = pose[..., 0] - off[..., 0], pose[..., 1] - off[..., 1], pose[..., 2]
    c, s = np.cos(th), np.sin(th)
    want = np.stack([-th, dx * c + dy * s, dy * c - dx * s], axis=-1)
    with np.errstate(all="ignore"):
        assert poses_to_chained(pose, off).tobytes() == want.tobytes()

"""Chained form (1), the unicycle (56), the transforms (58)/(62) between them, and RK4.

All functions are vectorised over leading axes: a state of m agents is an (m, n)
array, an input (m, 2). Units: positions in scenario units (metres only through
``physics.scale`` in dynamic mode), angles in rad, v1 in units/s, v2 in rad/s.

Transform (58) (derived here, not copied from the scan). With X = x - px, Y = y - py,

    q1 = -θ,   q2 = X cos θ + Y sin θ,   q3 = -X sin θ + Y cos θ.

Along (56): q1' = -v2; q2' = v1 (cos² + sin²) + θ'(-X sin θ + Y cos θ) = v1 + q3 v2;
q3' = v1 (-cos θ sin θ + sin θ cos θ) - θ'(X cos θ + Y sin θ) = -v2 q2. With
u1 = -v2 and u2 = v1 + q3 v2 that is q1' = u1, q2' = u2, q3' = q2 u1: system (1), n = 3.

The heading is not wrapped: q1 = -θ exactly, so q1 stays continuous and consensus on
q1 is consensus on the unwrapped heading. Keep θ unwrapped in the plant too.
"""

from __future__ import annotations

from collections.abc import Callable

import numpy as np

from coopsim.errors import ConfigError

__all__ = [
    "centroid_offsets",
    "chained_inputs",
    "chained_rhs",
    "chained_to_poses",
    "poses_to_chained",
    "rk4_step",
    "robot_inputs",
    "unicycle_rhs",
]


def _check_pair(a: np.ndarray, b: np.ndarray, a_name: str, b_name: str, a_n, b_n) -> None:
    ok_a = a.ndim >= 1 and (a_n is None or a.shape[-1] == a_n)
    if not ok_a or b.ndim < 1 or b.shape[-1] != b_n or a.shape[:-1] != b.shape[:-1]:
        want_a = f"(m, {a_n})" if a_n is not None else "(m, n)"
        raise ConfigError(
            b_name,
            f"expected {a_name} {want_a} and {b_name} (m, {b_n}) with the same m",
            value=(a.shape, b.shape),
        )


def chained_rhs(q: np.ndarray, u: np.ndarray) -> np.ndarray:
    """Chained form (1): q1' = u1, q2' = u2, qi' = q_{i-1} u1 for i = 3..n.

    q (m, n) with n >= 2, u (m, 2) -> qdot (m, n).
    """
    q = np.asarray(q, dtype=float)
    u = np.asarray(u, dtype=float)
    _check_pair(q, u, "q", "u", None, 2)
    if q.shape[-1] < 2:
        raise ConfigError("q", "the chained state needs n >= 2 entries", value=q.shape)
    qdot = np.empty_like(q)
    qdot[..., 0] = u[..., 0]
    qdot[..., 1] = u[..., 1]
    qdot[..., 2:] = q[..., 1:-1] * u[..., :1]
    return qdot


def unicycle_rhs(pose: np.ndarray, v: np.ndarray) -> np.ndarray:
    """Unicycle (56): x' = v1 cos θ, y' = v1 sin θ, θ' = v2. pose (m, 3), v (m, 2)."""
    pose = np.asarray(pose, dtype=float)
    v = np.asarray(v, dtype=float)
    _check_pair(pose, v, "pose", "v", 3, 2)
    th = pose[..., 2]
    return np.stack([v[..., 0] * np.cos(th), v[..., 0] * np.sin(th), v[..., 1]], axis=-1)


def centroid_offsets(p: np.ndarray) -> np.ndarray:
    """Formation offsets relative to their centroid: p - mean(p) over agents.

    Transform (62) is (58) with offsets p_j - (1/m) sum_i p_i, so
    ``poses_to_chained(pose, centroid_offsets(p))`` is (62).
    """
    p = np.asarray(p, dtype=float)
    if p.ndim != 2 or p.shape[1] != 2:
        raise ConfigError("offsets", "expected formation offsets (m, 2)", value=p.shape)
    return p - p.mean(axis=0)


def poses_to_chained(pose: np.ndarray, offsets: np.ndarray) -> np.ndarray:
    """Transform (58): poses (m, 3) and formation offsets (m, 2) -> chained q (m, 3).

    q1 = -θ, q2 = X cos θ + Y sin θ, q3 = -X sin θ + Y cos θ with X = x - px,
    Y = y - py. For (62) pass ``centroid_offsets(p)``.
    """
    pose = np.asarray(pose, dtype=float)
    offsets = np.asarray(offsets, dtype=float)
    _check_pair(pose, offsets, "pose", "offsets", 3, 2)
    shape, pose, offsets = pose.shape, _rows(pose), _rows(offsets)
    dx = pose[:, 0] - offsets[:, 0]
    dy = pose[:, 1] - offsets[:, 1]
    c, s = np.cos(pose[:, 2]), np.sin(pose[:, 2])
    q = np.empty(pose.shape)
    np.negative(pose[:, 2], out=q[:, 0])
    # each product into a buffer of its own, each sum straight into q (the batch's hot
    # path: no temporary copied into q's columns)
    xc, ys = dx * c, dy * s
    np.add(xc, ys, out=q[:, 1])
    np.multiply(dy, c, out=xc)
    np.multiply(dx, s, out=ys)
    np.subtract(xc, ys, out=q[:, 2])
    return q if len(shape) == 2 else q.reshape(shape)


def _rows(a: np.ndarray) -> np.ndarray:
    """``a`` (..., k) as rows (N, k): a view where ``a`` is contiguous. The hot paths
    work on these: numpy runs an operation on a 1-D column such as ``a[:, 0]`` in its
    plain strided loop, where a column ``a[..., 0]`` of two or more axes (a batch's
    (B, m)) goes through its general iterator, a few thousand instructions more per
    operation (this transform for a batch of one: ~89,000 instructions a call before,
    ~76,000 after, by valgrind). Elementwise, so the same numbers."""
    return a if a.ndim == 2 else a.reshape(-1, a.shape[-1])


def chained_to_poses(q: np.ndarray, offsets: np.ndarray) -> np.ndarray:
    """Inverse of (58): θ = -q1, x = px + q2 cos θ - q3 sin θ, y = py + q2 sin θ + q3 cos θ."""
    q = np.asarray(q, dtype=float)
    offsets = np.asarray(offsets, dtype=float)
    _check_pair(q, offsets, "q", "offsets", 3, 2)
    th = -q[..., 0]
    c, s = np.cos(th), np.sin(th)
    x = offsets[..., 0] + q[..., 1] * c - q[..., 2] * s
    y = offsets[..., 1] + q[..., 1] * s + q[..., 2] * c
    return np.stack([x, y, th], axis=-1)


def chained_inputs(v: np.ndarray, q: np.ndarray) -> np.ndarray:
    """Input map of (58): (u1, u2) = (-v2, v1 + q3 v2). v (m, 2), q (m, 3) -> u (m, 2)."""
    v = np.asarray(v, dtype=float)
    q = np.asarray(q, dtype=float)
    _check_pair(q, v, "q", "v", 3, 2)
    return np.stack([-v[..., 1], v[..., 0] + q[..., 2] * v[..., 1]], axis=-1)


def robot_inputs(u: np.ndarray, q: np.ndarray) -> np.ndarray:
    """Inverse input map: v2 = -u1, v1 = u2 + q3 u1. u (m, 2), q (m, 3) -> v (m, 2)."""
    u = np.asarray(u, dtype=float)
    q = np.asarray(q, dtype=float)
    _check_pair(q, u, "q", "u", 3, 2)
    shape, q, u = u.shape, _rows(q), _rows(u)
    v = np.empty(u.shape)
    np.multiply(q[:, 2], u[:, 0], out=v[:, 0])
    v[:, 0] += u[:, 1]
    np.negative(u[:, 0], out=v[:, 1])
    return v if len(shape) == 2 else v.reshape(shape)


def rk4_step(
    rhs: Callable[[np.ndarray, np.ndarray], np.ndarray],
    x: np.ndarray,
    u: np.ndarray,
    h: float,
    substeps: int = 1,
) -> np.ndarray:
    """Advance x' = rhs(x, u) by h with classical RK4, u held constant (zero-order hold).

    The step is split into ``substeps`` equal RK4 steps. Returns a new array; x is
    not modified. A negative h integrates backwards.
    """
    if isinstance(substeps, bool) or not isinstance(substeps, int | np.integer) or substeps < 1:
        raise ConfigError("substeps", "must be an integer >= 1", value=substeps)
    if not np.isfinite(h):
        raise ConfigError("h", "the step must be finite", value=h)
    x = np.array(x, dtype=float)
    k = h / substeps
    for _ in range(substeps):
        k1 = rhs(x, u)
        k2 = rhs(x + 0.5 * k * k1, u)
        k3 = rhs(x + 0.5 * k * k2, u)
        k4 = rhs(x + k * k3, u)
        x = x + (k / 6.0) * (k1 + 2.0 * k2 + 2.0 * k3 + k4)
    return x


def unicycle_arc_step(pose: np.ndarray, v: np.ndarray, h: float) -> np.ndarray:
    """Exact solution of (56) over h with v = (v1, v2) held: the robot drives an arc.

    theta' = theta + v2 h; the chord has length v1 h sinc(v2 h / 2) along the mean
    heading theta + v2 h / 2 (the straight line when v2 = 0). The kinematic plant's
    zero-order-hold step, exact where RK4 would be fourth order.
    """
    pose, v = np.asarray(pose, dtype=float), np.asarray(v, dtype=float)
    shape = pose.shape
    if v.shape[:-1] != shape[:-1]:
        v = np.broadcast_to(v, (*shape[:-1], 2))
    pose, v = _rows(pose), _rows(v)
    th = pose[:, 2]
    half = (0.5 * h) * v[:, 1]
    sinc = np.divide(np.sin(half), half, out=np.ones_like(half), where=half != 0.0)
    chord = np.multiply(h, v[:, 0])
    chord *= sinc
    mid = th + half
    out = np.empty(pose.shape)
    # in place and straight into out's columns (the batch's hot path): the same operations
    step = np.cos(mid)
    step *= chord
    np.add(pose[:, 0], step, out=out[:, 0])
    np.sin(mid, out=step)
    step *= chord
    np.add(pose[:, 1], step, out=out[:, 1])
    np.multiply(2.0, half, out=step)
    np.add(th, step, out=out[:, 2])
    return out if len(shape) == 2 else out.reshape(shape)

"""Metrics: pure functions of a recorded trajectory that return named time series.

Each series is sampled at the record's ticks; :func:`summarize` turns it into the final
value, the maximum and the settling time to a tolerance (the first time after which
the series stays below it). Units are scenario units for positions, radians for
angles, chained-state units for q.

- ``formation_error`` (57)/(60): RMS over robots of |(r_j - r_mean) - (p_j - p_mean)|.
  The transforms (58)/(62) fix the formation's orientation to the offsets as given
  (psi = 0 in (57)), so no rotation is fitted.
- ``heading_spread``: max_j theta_j - min_j theta_j.
- ``disagreement`` (4): max_j ||q_j - mean_l q_l||_inf.
- ``limit_error``: max_j ||q_j - c||_inf against the theorem's predicted limit c.
- ``centroid_error`` (61): |r_mean - (x^d, y^d)|.
- ``heading_error``: max_j |theta_j - theta^d|.
- ``tracking_error`` (5): max_j ||q_j - q^d||_inf.
"""

from __future__ import annotations

import numpy as np


def formation_error(poses: np.ndarray, offsets: np.ndarray) -> np.ndarray:
    r = poses[..., :2]
    dev = (r - r.mean(axis=-2, keepdims=True)) - (offsets - offsets.mean(axis=-2, keepdims=True))
    return np.sqrt((dev**2).sum(axis=-1).mean(axis=-1))


def heading_spread(poses: np.ndarray) -> np.ndarray:
    th = poses[..., 2]
    return th.max(axis=-1) - th.min(axis=-1)


def disagreement(q: np.ndarray) -> np.ndarray:
    return np.abs(q - q.mean(axis=-2, keepdims=True)).max(axis=(-1, -2))


def limit_error(q: np.ndarray, c: np.ndarray) -> np.ndarray:
    return np.abs(q - c).max(axis=(-1, -2))


def centroid_error(poses: np.ndarray, desired_pose: np.ndarray) -> np.ndarray:
    d = poses[..., :2].mean(axis=-2) - desired_pose[..., :2]
    return np.hypot(d[..., 0], d[..., 1])


def heading_error(poses: np.ndarray, desired_pose: np.ndarray) -> np.ndarray:
    return np.abs(poses[..., 2] - desired_pose[..., None, 2]).max(axis=-1)


def tracking_error(q: np.ndarray, qd: np.ndarray) -> np.ndarray:
    return np.abs(q - qd[..., None, :]).max(axis=(-1, -2))


def series(arrays: dict, *, offsets=None, c=None, qd=None, desired_pose=None) -> dict:
    """All the metrics that apply to this record, as {name: (K+1,) array}; every input may
    carry extra leading axes (a batch: state (K+1, B, m, 3), offsets (B, m, 2), c (B, 1, n),
    qd (K+1, B, n)), and the series then have them too."""
    q = arrays["q"]
    out = {"disagreement": disagreement(q)}
    if offsets is not None:
        poses = arrays["state"]
        out["formation_error"] = formation_error(poses, offsets)
        out["heading_spread"] = heading_spread(poses)
        if desired_pose is not None:
            out["centroid_error"] = centroid_error(poses, desired_pose)
            out["heading_error"] = heading_error(poses, desired_pose)
    if c is not None:
        out["limit_error"] = limit_error(q, np.asarray(c))
    if qd is not None:
        out["tracking_error"] = tracking_error(q, qd)
    return out


def settling_time(t: np.ndarray, x: np.ndarray, tol: float) -> float | None:
    """First time after which ``x`` stays below ``tol``; None if it never settles."""
    above = np.flatnonzero(~(x < tol))
    if above.size == 0:
        return float(t[0])
    if above[-1] == len(x) - 1:
        return None
    return float(t[above[-1] + 1])


def summarize(t: np.ndarray, named: dict, tol: float) -> dict:
    """{name: {final, max, tolerance, time_to_tolerance}} with plain floats."""
    out = {}
    for name, x in named.items():
        out[name] = {
            "final": float(x[-1]),
            "max": float(np.nanmax(x)),
            "tolerance": tol,
            "time_to_tolerance": settling_time(t, x, tol),
        }
    return out

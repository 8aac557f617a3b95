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

With faults (docs/FAULTS.md) every metric runs over the robots still working at each
tick (``working`` (..., m) bool: not stopped, in the network, both wheels sound): means,
maxima and the RMS over them only; NaN at a tick where none works.

Without faults the metrics run on :func:`_cols`, the robot and component axes moved to
the front: numpy is slow over tiny trailing axes (m = 5, c = 3) and a batch's record is
(K+1, B, m, c), so each operation there runs long rows instead. Every sum keeps numpy's
order of the plain formulas (bit for bit), and a run's series are those of its rows alone.
"""

from __future__ import annotations

import warnings

import numpy as np


def _mean(x: np.ndarray, w: np.ndarray | None) -> np.ndarray:
    """Mean over the robot axis (-2) of x (..., m, c), over the working robots w (..., m)."""
    if w is None:
        return x.mean(axis=-2, keepdims=True)
    wf = w[..., None].astype(float)
    with np.errstate(invalid="ignore", divide="ignore"):
        return (x * wf).sum(axis=-2, keepdims=True) / wf.sum(axis=-2, keepdims=True)


def _max(x: np.ndarray, w: np.ndarray | None, axis) -> np.ndarray:
    """Max of x >= 0 (..., m[, c]) over ``axis``, over the working robots only (NaN where
    none works)."""
    if w is None:
        return x.max(axis=axis)
    wx = w if x.ndim == w.ndim else w[..., None]
    out = np.where(wx, x, 0.0).max(axis=axis)
    return np.where(w.any(axis=-1), out, np.nan)


def _cols(x: np.ndarray) -> np.ndarray:
    """x (..., m, c) as a contiguous copy (m, c, ...) (callers write into it); a small
    array such as the offsets or the limit c goes through :func:`_front` instead."""
    return np.moveaxis(x, (-2, -1), (0, 1)).copy()


def _mean0(xt: np.ndarray) -> np.ndarray:
    """The mean over the robot axis of xt (m, c, ...), robot by robot in order."""
    return xt.sum(axis=0) / xt.shape[0]


def formation_error(poses: np.ndarray, offsets: np.ndarray, working=None) -> np.ndarray:
    r = poses[..., :2]
    if working is None:
        return _formation_error(r, _centred(offsets))
    offsets = np.broadcast_to(offsets, r.shape)
    dev = (r - _mean(r, working)) - (offsets - _mean(offsets, working))
    sq = (dev**2).sum(axis=-1)
    with np.errstate(invalid="ignore", divide="ignore"):
        return np.sqrt(np.where(working, sq, 0.0).sum(axis=-1) / working.sum(axis=-1))


def _centred(offsets) -> np.ndarray:
    offsets = np.asarray(offsets)
    return offsets - offsets.mean(axis=-2, keepdims=True)


def _front(x, ndim: int) -> np.ndarray:
    """x (..., m, c) (or (c,)) as a contiguous (m, c, 1, ..., ...) that broadcasts against
    :func:`_cols` of an array of ``ndim`` dimensions: made once for a whole record, and a
    contiguous operand (the runs' axis last) where the broadcast view strode over m c."""
    x = np.atleast_2d(x)
    xt = np.ascontiguousarray(np.moveaxis(x, (-2, -1), (0, 1)))
    return xt.reshape(xt.shape[:2] + (1,) * (ndim - x.ndim) + xt.shape[2:])


def _formation_error(r: np.ndarray, centred: np.ndarray) -> np.ndarray:
    """formation_error without faults, of positions r (..., m, 2), the offsets centred
    (:func:`_centred`)."""
    return _formation_error_t(_cols(r), _front(centred, r.ndim))


def _formation_error_t(rt: np.ndarray, centred_t: np.ndarray) -> np.ndarray:
    """:func:`_formation_error` of rt = _cols(r) (m, 2, ...), which it overwrites, and the
    centred offsets as :func:`_front` gives them."""
    dev = np.subtract(rt, _mean0(rt), out=rt)
    dev -= centred_t
    with np.errstate(over="ignore"):  # a run gone beyond ~1e154 units: inf, not a warning
        np.square(dev, out=dev)
        sq = np.add(dev[:, 0], dev[:, 1], out=dev[:, 0])  # (m, ...)
        if sq.shape[0] < 8:  # numpy's mean over a contiguous axis of < 8 adds in order:
            return np.sqrt(_mean0(sq))  # robot by robot, as _mean0 (no transposed copy)
        return np.sqrt(np.moveaxis(sq, 0, -1).copy().mean(axis=-1))  # pairwise beyond


def heading_spread(poses: np.ndarray, working=None) -> np.ndarray:
    th = poses[..., 2]
    if working is None:
        tht = _cols(poses[..., 2:])[:, 0]  # (m, ...)
        return tht.max(axis=0) - tht.min(axis=0)
    out = np.where(working, th, -np.inf).max(axis=-1) - np.where(working, th, np.inf).min(-1)
    return np.where(working.any(axis=-1), out, np.nan)


def disagreement(q: np.ndarray, working=None) -> np.ndarray:
    if working is None:
        return _disagreement(_cols(q))
    return _max(np.abs(q - _mean(q, working)), working, (-1, -2))


def _disagreement(qt: np.ndarray) -> np.ndarray:
    """disagreement without faults, of qt = _cols(q) (left as it is)."""
    dev = qt - _mean0(qt)
    return np.abs(dev, out=dev).max(axis=(0, 1))


def limit_error(q: np.ndarray, c: np.ndarray, working=None) -> np.ndarray:
    if working is None:
        return _limit_error(_cols(q), _front(np.asarray(c), q.ndim))
    return _max(np.abs(q - c), working, (-1, -2))


def _limit_error(qt: np.ndarray, c_t: np.ndarray) -> np.ndarray:
    """limit_error without faults, of qt = _cols(q), which it overwrites, and the limit c
    as :func:`_front` gives it."""
    dev = np.subtract(qt, c_t, out=qt)
    return np.abs(dev, out=dev).max(axis=(0, 1))


def centroid_error(poses: np.ndarray, desired_pose: np.ndarray, working=None) -> np.ndarray:
    d = _mean(poses[..., :2], working)[..., 0, :] - desired_pose[..., :2]
    return np.hypot(d[..., 0], d[..., 1])


def heading_error(poses: np.ndarray, desired_pose: np.ndarray, working=None) -> np.ndarray:
    return _max(np.abs(poses[..., 2] - desired_pose[..., None, 2]), working, -1)


def tracking_error(q: np.ndarray, qd: np.ndarray, working=None) -> np.ndarray:
    return _max(np.abs(q - qd[..., None, :]), working, (-1, -2))


_BLOCK = 1 << 16  # numbers of q per block of ticks in series (512 KiB)


def series(arrays: dict, *, offsets=None, c=None, qd=None, desired_pose=None, working=None) -> dict:
    """All the metrics that apply to this record, as {name: (K+1,) array}; every input may
    carry extra leading axes (a batch: state (K+1, B, m, 3), offsets (B, m, 2), c (B, 1, n),
    qd (K+1, B, n), working (K+1, B, m)), and the series then have them too. ``working``
    (K+1, m) bool (faults) restricts every metric to the robots working at each tick.

    A long record goes through in blocks of ticks (every metric is a function of each tick
    alone): a block's temporaries stay in the cache, where a whole batch's would be fresh
    memory (page faults) on each operation."""
    q = arrays["q"]
    c = None if c is None else np.asarray(c)
    fast = working is None  # the transposed path: the offsets and c made for it once
    centred = _front(_centred(offsets), q.ndim) if fast and offsets is not None else None
    c_t = _front(c, q.ndim) if fast and c is not None else None
    step = max(1, _BLOCK // max(q[0].size, 1))
    if q.shape[0] <= step:
        return _series(arrays, offsets, centred, c, c_t, qd, desired_pose, working)
    blocks = [
        _series(
            {k: arrays[k][i : i + step] for k in ("q", "state") if k in arrays},
            offsets,
            centred,
            c,
            c_t,
            None if qd is None else qd[i : i + step],
            None if desired_pose is None else desired_pose[i : i + step],
            None if working is None else working[i : i + step],
        )
        for i in range(0, q.shape[0], step)
    ]
    return {k: np.concatenate([b[k] for b in blocks]) for k in blocks[0]}


def _series(arrays, offsets, centred, c, c_t, qd, desired_pose, w) -> dict:
    """:func:`series` of one block of ticks; without faults ``centred`` the offsets centred
    and ``c_t`` the limit, as :func:`_front` gives them."""
    q = arrays["q"]
    qt = _cols(q) if w is None else None  # shared by disagreement and limit_error
    out = {"disagreement": disagreement(q, w) if qt is None else _disagreement(qt)}
    if offsets is not None:
        poses = arrays["state"]
        if centred is None:
            out["formation_error"] = formation_error(poses, offsets, w)
            out["heading_spread"] = heading_spread(poses, w)
        else:  # one transposed copy of the poses for both
            st = _cols(poses)  # (m, 3, ...)
            spread = st[:, 2].max(axis=0) - st[:, 2].min(axis=0)
            out["formation_error"] = _formation_error_t(st[:, :2], centred)
            out["heading_spread"] = spread
        if desired_pose is not None:
            out["centroid_error"] = centroid_error(poses, desired_pose, w)
            out["heading_error"] = heading_error(poses, desired_pose, w)
    if c is not None:
        out["limit_error"] = limit_error(q, c, w) if qt is None else _limit_error(qt, c_t)
    if qd is not None:
        out["tracking_error"] = tracking_error(q, qd, w)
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


def summarize_batch(t: np.ndarray, named: dict, ends: np.ndarray, tols: list) -> list[dict]:
    """:func:`summarize` of B runs at once: ``named`` {name: (rows, B) series} on the ticks
    ``t`` (rows,), run b's rows 0..ends[b] (what lies past them is ignored), ``tols`` (B,)
    each run's tolerance. One dict per run, equal to ``summarize(t[:e + 1], {name:
    x[:e + 1, b]}, tols[b])`` with e = ends[b]: the same values, a few passes over the
    batch instead of a few small ones per run and metric."""
    ends = np.asarray(ends)
    B, rows = len(ends), t.shape[0]
    cols = np.arange(B)
    # (rows, B): the rows past each run's end, None where every run has every row (no
    # mask to apply: a batch whose runs all completed)
    past = np.arange(rows)[:, None] > ends if (ends < rows - 1).any() else None
    tol = np.asarray(tols, dtype=float)
    per_name = {}
    for name, x in named.items():
        final = x[ends, cols].tolist()
        with np.errstate(invalid="ignore"), warnings.catch_warnings():
            warnings.simplefilter("ignore", RuntimeWarning)  # an all-NaN run: redone below
            peak = np.nanmax(x if past is None else np.where(past, np.nan, x), axis=0)
        # a maximum is exact in any order, but the sign of a zero one and which NaN comes
        # back may not be: those runs (rare) take the one-run path
        again = np.flatnonzero(~(peak != 0.0))
        peak = peak.tolist()
        for b in again.tolist():
            peak[b] = float(np.nanmax(x[: ends[b] + 1, b]))
        above = ~(x < tol)
        if past is not None:
            above &= ~past
        last = rows - 1 - np.argmax(above[::-1], axis=0)  # the last row above tol
        settle = t[np.minimum(last + 1, rows - 1)].tolist()
        never = (last == ends).tolist()
        settled = (~above.any(axis=0)).tolist()
        per_name[name] = final, peak, settle, never, settled
    out = []
    for b in range(B):
        one = {}
        for name, (final, peak, settle, never, settled) in per_name.items():
            one[name] = {
                "final": final[b],
                "max": peak[b],
                "tolerance": tols[b],
                "time_to_tolerance": float(t[0]) if settled[b] else None if never[b] else settle[b],
            }
        out.append(one)
    return out

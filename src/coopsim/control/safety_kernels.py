"""The safety filter's per-tick arithmetic, compiled (numba): the constraints at the law's
command, the QP's rows, the solution check and the map back to (v1, v2).

Each kernel does in one call what :class:`~coopsim.control.safety.SafetyFilter` did in
20-40 numpy calls on arrays of a few hundred elements, where each call's fixed cost (~1-5
us here, more after MuJoCo's step has evicted the caches) outweighed its arithmetic: at 50
robots in a jam the filter spent most of its time in call overhead. The formulas are the
filter's (its module docstring); complex numbers as there: p = x + i y + l e^{i th},
u = e^{i th} (v1 + i l v2). Loops run over robots and pairs inside compiled code only.

Compiled on first use and cached on disk (``cache=True``: next to this file, or numba's
user cache where that is not writable); no compiler is needed at install.
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit

SQRT2 = math.sqrt(2.0)
FAST, SLOW, STALE = 0, 1, 2  # evaluate's status


@njit(cache=True)
def rim_peak(v1, v2, wheels):
    """The faster wheel's rim speed max(|r w_L|, |r w_R|) of (v1, v2): (v1, v2) @ wheels
    (columns left, right)."""
    left = abs(v1 * wheels[0, 0] + v2 * wheels[1, 0])
    right = abs(v1 * wheels[0, 1] + v2 * wheels[1, 1])
    return max(left, right)


@njit(cache=True)
def evaluate(poses, cmd, i, j, since, par, wheels, points, bad, ends, kdp, kvalues, kviolated):
    """Every pair and wheel constraint at the law's command ``cmd`` (m, 2) for ``poses``
    (m, 3) and candidate pairs ``i``, ``j`` (P,), found at the safety points ``since``
    (m,) (a Verlet list: they hold every pair now within the neighbourhood while no point
    has moved more than ``reach`` since; ``since`` empty: every pair, nothing to check).
    ``par``: (reach, l, D^2, gain, cubic (0 or 1), near2 (the squared neighbourhood),
    wheel_check, keep_k).

    Writes into the given arrays (made once: a returned array costs a Python object a
    call) and returns (status, min_d2, kept):
    points  (3, m) complex: the safety points p, e^{i th} and the law's u
    bad     (m,) bool: the robot's wheel rows are violated (a wheel's rim speed
            |cmd @ wheels| above wheel_check)
    ends, kdp, kvalues (2, P) int, (P,) complex, (2, P) float; kviolated (P,) bool: in
            their first ``kept`` columns the pairs that get a row (within near2 and alpha
            < keep_k |p_i - p_j|: not implied by the wheel rows), in order: their ends,
            p_i - p_j, (distance, alpha) and whether the law violates the row
    status  STALE: a point has moved beyond ``reach``, or is not finite (only points is
            written: find the
            pairs again at p and call again); FAST: no constraint is violated (no wheel
            row, no pair within near2 with 2 (p_i - p_j).(u_i - u_j) + alpha(h) < 0, where
            h = |p_i - p_j|^2 - D^2 and alpha = gain h, or gain h^3 / D^4 where cubic);
            else SLOW
    min_d2  the smallest |p_i - p_j|^2 over the candidates (inf: none)
    """
    reach, l, d2_safe, gain, cubic, near2, wheel_check, keep_k = par
    m = poses.shape[0]
    p, e, u = points[0], points[1], points[2]
    fast = True
    stale = False
    for k in range(m):
        c = math.cos(poses[k, 2])
        s = math.sin(poses[k, 2])
        e[k] = complex(c, s)
        p[k] = complex(poses[k, 0] + l * c, poses[k, 1] + l * s)
        u[k] = e[k] * complex(cmd[k, 0], l * cmd[k, 1])
        bad[k] = rim_peak(cmd[k, 0], cmd[k, 1], wheels) > wheel_check
        if bad[k]:
            fast = False
        if since.size:
            stale |= not abs(p[k] - since[k]) <= reach  # NaN counts as moved
    if stale:
        return STALE, np.inf, 0
    c3 = gain / (d2_safe * d2_safe)
    min_d2 = np.inf
    kept = 0
    for q in range(i.size):
        a, b = i[q], j[q]
        dp = p[a] - p[b]
        d2 = dp.real * dp.real + dp.imag * dp.imag
        min_d2 = min(min_d2, d2)
        if d2 > near2:
            continue
        h = d2 - d2_safe
        alpha = c3 * h * h * h if cubic else gain * h
        du = u[a] - u[b]
        slack = 2.0 * (dp.real * du.real + dp.imag * du.imag) + alpha
        violated = slack < 0.0
        if violated:
            fast = False
        dist = math.sqrt(d2)
        if alpha < keep_k * dist:
            ends[0, kept], ends[1, kept], kdp[kept] = a, b, dp
            kvalues[0, kept], kvalues[1, kept], kviolated[kept] = dist, alpha, violated
            kept += 1
    return FAST if fast else SLOW, min_d2, kept


@njit(cache=True)
def build(members, rows, stopped, i, j, dp, dist, alpha, e, u, coef, wheel_size, wheel_lim,
          lo, hi, walls, inf):  # fmt: skip
    """The QP over the robots in ``members`` with the pair rows in ``rows`` that touch them
    (the other end a member or a ``stopped`` robot, fixed at u = 0), as SafetyFilter._build
    documents: returns (robots, target, A, stacked_lower, stacked_upper, row_size, pairs).

    A (pairs + 2 na, 2 na): a pair row holds 2 dp at its first robot's columns and -2 dp at
    its second's (as complex entries: columns 2k, 2k + 1 of robot k); robot k's wheel rows
    (pairs + 2k: left, + 1: right) hold e_k coef. The bounds as DAQP takes them: the box on
    x (``lo``, ``hi`` (m, 2) where ``walls``, else -+inf), then -alpha <= pair row <= inf,
    then -+wheel_lim. row_size: each row's size for the solution check, sqrt 2 times the
    sum of the moduli of its complex entries (2 |dp| per free end; the wheel rows'
    ``wheel_size``)."""
    m = members.size
    local = np.full(m, -1, dtype=np.int64)
    na = 0
    for k in range(m):
        if members[k]:
            local[k] = na
            na += 1
    robots = np.empty(na, dtype=np.int64)
    for k in range(m):
        if members[k]:
            robots[local[k]] = k
    npairs = 0
    for q in range(i.size):
        if rows[q] and (members[i[q]] or members[j[q]]):
            npairs += 1
    n = 2 * na
    A = np.zeros((npairs + n, n))
    lower = np.empty(n + npairs + n)
    upper = np.empty(n + npairs + n)
    row_size = np.empty(npairs + n)
    r = 0
    for q in range(i.size):
        if not (rows[q] and (members[i[q]] or members[j[q]])):
            continue
        d = 2.0 * dp[q]
        ends = 0
        a, b = local[i[q]], local[j[q]]
        if a >= 0:
            A[r, 2 * a], A[r, 2 * a + 1] = d.real, d.imag
            ends += 1
        if b >= 0:
            A[r, 2 * b], A[r, 2 * b + 1] = -d.real, -d.imag
            ends += 1
        row_size[r] = dist[q] * (2.0 * SQRT2 * ends)
        lower[n + r] = -alpha[q]
        upper[n + r] = inf
        r += 1
    target = np.empty(n)
    for k in range(na):
        rk = robots[k]
        for side in range(2):
            z = e[rk] * coef[side]
            row = npairs + 2 * k + side
            A[row, 2 * k], A[row, 2 * k + 1] = z.real, z.imag
            row_size[row] = wheel_size
            lower[n + row] = -wheel_lim
            upper[n + row] = wheel_lim
            lower[2 * k + side] = lo[rk, side] if walls else -inf
            upper[2 * k + side] = hi[rk, side] if walls else inf
        target[2 * k], target[2 * k + 1] = u[rk].real, u[rk].imag
    return robots, target, A, lower, upper, row_size, npairs


@njit(cache=True)
def violation(A, x, lower, upper, row_size, walls, tol):
    """How far ``x`` is outside lower[n:] <= A x <= upper[n:] (and, where ``walls``, the
    box lower[:n] <= x <= upper[:n]) beyond a relative tolerance: ``tol`` (1 + size (1 +
    max |x|)) per row, ``tol`` (1 + |x|) per bound; 0 inside."""
    n = x.size
    big = 0.0
    for k in range(n):
        big = max(big, abs(x[k]))
    over = 0.0
    for r in range(A.shape[0]):
        ax = 0.0
        for c in range(n):
            ax += A[r, c] * x[c]
        limit = tol * (1.0 + row_size[r] * (1.0 + big))
        over = max(over, lower[n + r] - ax - limit, ax - upper[n + r] - limit)
    if walls:
        for k in range(n):
            limit = tol * (1.0 + abs(x[k]))
            over = max(over, lower[k] - x[k] - limit, x[k] - upper[k] - limit)
    return over


@njit(cache=True)
def pair_slack(u, i, j, dp, alpha):
    """(P,) 2 (p_i - p_j).(u_i - u_j) + alpha: each pair row's slack at ``u`` (>= 0 holds)."""
    out = np.empty(i.size)
    for q in range(i.size):
        du = u[i[q]] - u[j[q]]
        out[q] = 2.0 * (dp[q].real * du.real + dp[q].imag * du.imag) + alpha[q]
    return out


@njit(cache=True)
def to_commands(out, e, u, solved, l, wheels, inside):
    """Write (v1, v2) = (Re, Im / l) of e^{-i th} u into ``out`` (m, 2) for the ``solved``
    robots, scaled back inside the wheel limit where the solver's ~1e-9 tolerance put the
    rim speed |(v1, v2) @ wheels| beyond ``inside``."""
    for k in range(out.shape[0]):
        if not solved[k]:
            continue
        w = e[k].conjugate() * u[k]
        v1, v2 = w.real, w.imag / l
        peak = rim_peak(v1, v2, wheels)
        if peak > inside:
            f = inside / peak
            v1, v2 = v1 * f, v2 * f
        out[k, 0], out[k, 1] = v1, v2

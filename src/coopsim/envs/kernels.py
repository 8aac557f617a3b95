"""The environments' per-step arithmetic, compiled (numba): the action-box test, the
observation rows of the held-messages path, and the reward's formation, effort and
collision-skip terms.

An env step adds the observation and the reward to the loop's tick. In numpy they were
~25 calls on arrays of a few dozen elements, whose fixed cost (~0.5-2 us each) was the
whole of their time: ~20 us a step, as much as a third of the kinematic loop's tick. Each
kernel does its part in one call. The formulas are those of observations.py and
rewards.py; the observation is copies only (the same bits as the numpy gather), and the
costs sum in index order where numpy's dot summed in BLAS's blocks (the same to ~1e-16
of the sum).

Compiled on first use and cached on disk (``cache=True``, as coopsim.control.
safety_kernels: next to this file, or numba's user cache; ``NUMBA_CACHE_DIR`` chooses).
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit

# at: positions in the observer's flat vector (Observer._at)
POSE, CHAINED, HELD, TIME, AGE = range(5)


@njit(cache=True)
def inside(a, high):
    """Whether every |a| <= high, elementwise (NaN and inf are not): (m, 2) arrays."""
    for i in range(a.shape[0]):
        for j in range(a.shape[1]):
            if not abs(a[i, j]) <= high[i, j]:
                return False
    return True


@njit(cache=True)
def observe_held(flat, index, pose, chained_rows, held, at, s, age):
    """(m, dim) rows ``flat[index]`` after writing into ``flat`` the agents' own parts and
    the held messages (Observer.observe_held): ``pose`` (m, 3) (robots; (0, 3) for
    chained agents) by rows at at[POSE], ``chained_rows`` (n, m) at at[CHAINED], ``held``
    (n_nodes, c) at at[HELD], the clock s at at[TIME] and the messages' age (s) at
    at[AGE]."""
    m = pose.shape[0]
    p0 = at[POSE]
    for i in range(pose.shape[1]):
        for j in range(m):
            flat[p0 + i * m + j] = pose[j, i]
    c0, mc = at[CHAINED], chained_rows.shape[1]
    for i in range(chained_rows.shape[0]):
        for j in range(mc):
            flat[c0 + i * mc + j] = chained_rows[i, j]
    h0, c = at[HELD], held.shape[1]
    for r in range(held.shape[0]):
        for k in range(c):
            flat[h0 + r * c + k] = held[r, k]
    flat[at[TIME]] = s
    flat[at[AGE]] = age
    out = np.empty(index.shape)
    for r in range(index.shape[0]):
        for k in range(index.shape[1]):
            out[r, k] = flat[index[r, k]]
    return out


@njit(cache=True)
def rates(state, action, offsets, inv, seen, clear, reach_of_move):
    """(formation, effort, apart) of one step (rewards.Reward):

    formation  the RMS over robots of z - mean(z), z = state[:, :2] - offsets
    effort     the mean over agents of ||action_j * inv_j||^2
    apart      no pair can overlap: ``clear`` > 0 (the closest pair's clearance at the
               poses ``seen``) and 2 (reach_of_move) max |state - seen| < clear (NaN: not
               apart; the pairwise test decides)
    """
    m = state.shape[0]
    mx = my = 0.0
    for j in range(m):
        mx += state[j, 0] - offsets[j, 0]
        my += state[j, 1] - offsets[j, 1]
    mx /= m
    my /= m
    ss = 0.0
    for j in range(m):
        zx = (state[j, 0] - offsets[j, 0]) - mx
        zy = (state[j, 1] - offsets[j, 1]) - my
        ss += zx * zx
        ss += zy * zy
    formation = math.sqrt(ss / m)
    ee = 0.0
    for j in range(m):
        for k in range(2):
            e = action[j, k] * inv[j, k]
            ee += e * e
    effort = ee / m
    apart = False
    if clear > 0.0:
        most = 0.0
        finite = True
        for j in range(m):
            for k in range(3):
                d = abs(state[j, k] - seen[j, k])
                if d > most:
                    most = d
                elif not d <= most:  # NaN
                    finite = False
        apart = finite and 2.0 * (reach_of_move * most) < clear
    return formation, effort, apart

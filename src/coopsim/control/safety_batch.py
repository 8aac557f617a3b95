"""The safety filters of B runs, their fast path taken for all B runs in one pass.

    batch = batch_of(filters)                # one SafetyFilter per run, one m <= 32
    out = batch.filter(poses, cmd, active)   # (B, m, 3), (B, m, 2), (B,) bool -> (B, m, 2)

Each tick a :class:`~coopsim.control.safety.SafetyFilter` first evaluates its constraints
at the law's command and, when all hold, returns the command unchanged (its fast path);
most runs take it on most ticks. Called once per run, that is a Python loop over the
batch of ~20 us a run. Here the same evaluation runs on (B, P) arrays over the m(m-1)/2
pairs, with each run's own D, l, gain, class K, neighbourhood and wheel limits, and only
the runs where a constraint fails, or nearly fails, call their own filter, which
evaluates again and solves its QP exactly as it does alone.

Bit for bit: a run this pass lets through gets ``cmd`` unchanged, which is what its filter
returns when every constraint holds. The pass cannot reproduce the filter's roundings
exactly (numpy's complex products and small matrix products may round differently for a
(B, m) array than for an (m,) one), so it lets a run through only with a margin, a pair's
slack above 1e-9 of the magnitude of its terms and a wheel rate 1e-12 inside the limit,
far beyond any rounding difference; a run on the edge goes to its own filter, which
decides. The smallest pair distance is computed exactly as the filter computes it (the
safety points are products with real numbers only, exact in any order). Runs with walls
(``safety.arena``) always take their own filter.

Statistics: the ticks, smallest distance and time of the runs let through are kept here
per run and added into each filter's :meth:`~SafetyFilter.stats` (the time of a pass is
shared evenly among its active runs).
"""

from __future__ import annotations

import time

import numpy as np

from coopsim.control.safety import DENSE_PAIRS_UP_TO, SafetyFilter

SLACK_MARGIN = 1e-9  # relative: a pair this close to its bound is left to its filter
WHEEL_MARGIN = 1e-12  # relative, inside the filter's own wheel check


def batch_of(filters: list) -> SafetyBatch | None:
    """A SafetyBatch of ``filters`` where they qualify (SafetyFilters of one m <= 32), else
    None (the caller loops over them)."""
    if not all(isinstance(f, SafetyFilter) for f in filters):
        return None
    if len({f.m for f in filters}) != 1 or filters[0].m > DENSE_PAIRS_UP_TO:
        return None
    return SafetyBatch(filters)


class SafetyBatch:
    """The fast path of ``filters`` (one per run, the same ``m`` <= DENSE_PAIRS_UP_TO)."""

    def __init__(self, filters: list[SafetyFilter]):
        m = {f.m for f in filters}
        if len(m) != 1 or m.pop() > DENSE_PAIRS_UP_TO:
            raise ValueError(
                f"SafetyBatch: the runs need one number of robots <= {DENSE_PAIRS_UP_TO}"
            )
        self.filters = filters
        self.B, self.m = len(filters), filters[0].m
        self._i, self._j = np.triu_indices(self.m, 1)

        def col(values) -> np.ndarray:
            return np.array(values, dtype=float)[:, None]

        self._l = col([f.projection for f in filters])
        self._d2 = col([f.distance**2 for f in filters])
        self._near = col([f.neighbourhood**2 for f in filters])
        gain = col([f.gain for f in filters])
        cubic = np.array([f.cubic for f in filters])[:, None]
        # alpha(h) = c h (linear) or c h^3 (cubic, c = k / D^4): the filter's own products
        self._linear = np.where(cubic, 0.0, gain)
        self._cubic = np.where(cubic, gain / (self._d2 * self._d2), 0.0)
        self._any_cubic = bool(cubic.any())
        self._scale = col([f.scale for f in filters])
        self._half = col([f.half_track for f in filters])
        self._wheel = col([f.wheel_check for f in filters]) * (1.0 - WHEEL_MARGIN)
        self._own = np.array([f.arena is not None for f in filters])  # always their filter
        self.ticks = np.zeros(self.B, dtype=np.int64)  # ticks let through here
        self.min_h = np.full(self.B, np.inf)  # smallest squared pair distance seen, units^2
        self.time = np.zeros(self.B)  # s
        for b, f in enumerate(filters):
            f.shared = (self, b)

    def filter(self, poses: np.ndarray, cmd: np.ndarray, active: np.ndarray) -> np.ndarray:
        """Safe commands (B, m, 2) for the ``active`` runs (the others' rows as given)."""
        t0 = time.perf_counter()
        through = self._through(poses, cmd, active) & active & ~self._own
        self.ticks += through
        out = cmd.copy()
        to_filter = active & ~through  # their own filter decides
        n = int(np.count_nonzero(active))
        if n:
            self.time[active] += (time.perf_counter() - t0) / n
        for b in to_filter.nonzero()[0]:
            out[b] = self.filters[b].filter(poses[b], cmd[b])
        return out

    def _through(self, poses: np.ndarray, cmd: np.ndarray, active: np.ndarray) -> np.ndarray:
        """(B,) bool: every constraint of the run holds with the margin at ``cmd``."""
        i, j = self._i, self._j
        e = np.exp(1j * poses[:, :, 2])
        p = self._l * e  # as SafetyFilter._evaluate: l e + (x + i y)
        p.real += poses[:, :, 0]
        p.imag += poses[:, :, 1]
        v1, v2 = cmd[:, :, 0], cmd[:, :, 1]
        w = np.empty(v1.shape, dtype=complex)  # v1 + i l v2
        w.real, w.imag = v1, self._l * v2
        u = e * w
        dp = p[:, i] - p[:, j]
        d2 = dp.real * dp.real + dp.imag * dp.imag  # exactly the filter's
        if i.size:
            d2_min = d2.min(axis=1)
            np.minimum(self.min_h, np.where(active, d2_min, np.inf), out=self.min_h)
        h = d2 - self._d2
        alpha = self._linear * h
        if self._any_cubic:
            alpha += self._cubic * h * h * h
        du = u[:, i] - u[:, j]
        a, b = dp.real * du.real, dp.imag * du.imag
        slack = 2.0 * (a + b) + alpha
        size = 2.0 * (np.abs(a) + np.abs(b)) + np.abs(alpha)
        tight = (slack <= SLACK_MARGIN * size) & (d2 <= self._near * (1.0 + 1e-12))
        left = np.abs(self._scale * v1 - self._half * v2)
        right = np.abs(self._scale * v1 + self._half * v2)
        over = np.maximum(left, right) >= self._wheel
        return ~(tight.any(axis=1) | over.any(axis=1))

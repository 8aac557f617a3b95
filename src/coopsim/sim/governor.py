"""The time governor: the controller's own clock, slowed to what the wheels can do.

The closed loops are autonomous up to their explicit clock (eta = beta e^{-gamma t}, the
reference w1(t), the virtual agent): give the controller a clock s with ds/dt = lambda(t)
in (0, 1] and scale its commands by lambda. Then dq/ds = u(s, q): the robots follow
exactly the kinematic solution's paths, re-timed (physical time t, controller time s).

Each tick the governor picks

    lambda = min(1 / kappa, margin * w_max / max_j |w_j|)      (then >= min_lambda)

where w_j are the wheel-rate targets of the law's command (v1, v2) at lambda = 1,
w_L,R = (v1 scale -/+ v2 b / 2) / r (linear in the command, so lambda scales them), and
kappa = ``physics.time_scale``. With ``accel`` (rad/s^2) it also keeps each wheel-rate
target's change since the last tick within accel * dt where the law allows it (a slower
clock cannot undo a change of direction the law asks for; the bound is then exceeded and
counted in ``stats()['accel_limited']``).

Comms stay in physical time: a message delayed by tau seconds is s(t) - s(t - tau) <= tau
old in controller time, so the delay conditions of Theorems 5, 6, 11, 12 checked on the
physical tau stay sufficient (conservative) under the governor.
"""

from __future__ import annotations

import numpy as np


class Clock:
    """The controller's clock of B runs: lambda = 1 / kappa every tick (``physics.time_scale``,
    a float or (B,))."""

    def __init__(self, kappa=1.0):
        self.kappa = np.atleast_1d(np.asarray(kappa, dtype=float))
        self.B = self.kappa.size
        self._rate = 1.0 / self.kappa
        self._ticks = np.zeros(self.B, dtype=np.int64)
        self._slowed = np.zeros(self.B, dtype=np.int64)
        self._min = self._rate.copy()
        self._sum = np.zeros(self.B)

    @property
    def max_rate(self) -> float:
        """An upper bound on lambda over every run and tick."""
        return float(self._rate.max())

    @property
    def fixed_rate(self) -> np.ndarray | None:
        """lambda (B,) if it is the same every tick (then the loop keeps s on the grid
        k lambda dt exactly), else None."""
        return self._rate

    def rate(self, cmd: np.ndarray, active: np.ndarray | None = None) -> np.ndarray:
        """lambda (B,) for this tick, given the law's commands (B, m, 2) at lambda = 1;
        only the ``active`` runs (B,) bool are counted in the statistics."""
        return self._count(self._rate.copy(), active)

    def _count(self, lam: np.ndarray, active: np.ndarray | None) -> np.ndarray:
        if active is None or np.count_nonzero(active) == active.size:  # the same sums, fewer ops
            self._ticks += 1
            self._sum += lam
            self._slowed += lam < 1.0
            np.minimum(self._min, lam, out=self._min)
            return lam
        on = active
        self._ticks += on
        self._sum += np.where(on, lam, 0.0)
        self._slowed += on & (lam < 1.0)
        self._min = np.where(on, np.minimum(self._min, lam), self._min)
        return lam

    def stats(self, b: int = 0) -> dict:
        """Run b's lambda minimum and mean over its ticks, and the fraction of ticks slowed."""
        n = max(int(self._ticks[b]), 1)
        ran = self._ticks[b] > 0
        return {
            "time_scale": float(self.kappa[b]),
            "lambda_min": float(self._min[b]) if ran else None,
            "lambda_mean": float(self._sum[b] / n) if ran else None,
            "fraction_slowed": float(self._slowed[b] / n),
        }


class Governor(Clock):
    """lambda chosen each tick from the wheel-rate targets (module docstring), B runs.

    ik     (2, 2) or (B, 2, 2): wheel-rate targets (w_L, w_R) = ik @ (v1, v2), rad/s per
           (scenario unit/s, rad/s): ik = [[scale/r, -b/(2r)], [scale/r, b/(2r)]]
    limit  the wheel speed limit, rad/s; margin, kappa, accel (rad/s^2, None: none),
           min_lambda: floats or (B,)
    dt     the control step, s (for the acceleration bound)
    """

    def __init__(
        self,
        *,
        ik: np.ndarray,
        limit,
        margin,
        dt: float,
        kappa=1.0,
        accel=None,
        min_lambda=0.01,
    ):
        ik = np.asarray(ik, dtype=float)
        nb = ik.shape[0] if ik.ndim == 3 else np.size(kappa)
        super().__init__(np.broadcast_to(np.asarray(kappa, dtype=float), (nb,)))
        self._ikt = np.broadcast_to(ik, (self.B, 2, 2)).transpose(0, 2, 1).copy()
        cap = np.asarray(margin, dtype=float) * np.asarray(limit, dtype=float)
        self._cap = np.broadcast_to(cap, (self.B,)).copy()
        acc = np.array(
            [
                np.inf if a is None else float(a)
                for a in np.broadcast_to(np.asarray(accel, dtype=object), (self.B,))
            ]
        )
        self._step = acc * dt  # inf: no bound
        self._accel_on = bool(np.isfinite(self._step).any())
        self._floor = np.broadcast_to(np.asarray(min_lambda, dtype=float), (self.B,)).copy()
        self._prev: np.ndarray | None = None  # the wheel targets applied last tick
        self._accel_limited = np.zeros(self.B, dtype=np.int64)

    @property
    def fixed_rate(self) -> None:
        return None

    @property
    def max_rate(self) -> float:
        """An upper bound on lambda: 1 / kappa, or the floor where that is higher."""
        return max(float(self._rate.max()), float(self._floor.max()))

    def rate(self, cmd: np.ndarray, active: np.ndarray | None = None) -> np.ndarray:
        w = cmd @ self._ikt  # (B, m, 2) wheel-rate targets
        peak = np.abs(w).max(axis=(1, 2))
        # (the floor on peak changes no chosen value: where peak is that small the rate
        # wins; it keeps the unchosen branch from dividing by zero)
        lam = np.where(
            peak * self._rate <= self._cap, self._rate, self._cap / np.maximum(peak, 1e-300)
        )
        if self._accel_on and self._prev is not None:
            lam = self._accel(w, lam)
        lam = np.maximum(lam, self._floor)
        if self._accel_on:  # the targets applied, for the next tick's bound
            self._prev = lam[:, None, None] * w
        return self._count(lam, active)

    def _accel(self, w: np.ndarray, lam: np.ndarray) -> np.ndarray:
        """The largest lambda <= lam with |lambda w - w_prev| <= accel dt where possible."""
        prev, step = self._prev, self._step[:, None, None]
        moving = np.abs(w) > 1e-12
        safe = np.where(moving, w, 1.0)
        lo = np.where(moving, (prev - step) / safe, -np.inf)
        hi = np.where(moving, (prev + step) / safe, np.inf)
        lo, hi = np.minimum(lo, hi), np.maximum(lo, hi)
        top = np.minimum(lam, hi.min(axis=(1, 2)))
        ok = (top >= lo.max(axis=(1, 2))) & (top > 0.0) & np.isfinite(self._step)
        limited = np.isfinite(self._step) & moving.any(axis=(1, 2)) & ~ok
        self._accel_limited += limited  # the law asks more than accel allows
        return np.where(ok, top, lam)

    def stats(self, b: int = 0) -> dict:
        out = super().stats(b)
        out["accel_limited"] = int(self._accel_limited[b])
        return out


def wheel_map(*, scale: float, wheel_radius: float, track: float) -> np.ndarray:
    """(2, 2) map from (v1 [units/s], v2 [rad/s]) to (w_L, w_R) [rad/s] (eq. 56 with
    v1 in metres = scale v1)."""
    r, half = wheel_radius, track / 2.0
    return np.array([[scale / r, -half / r], [scale / r, half / r]])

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
    """The controller's clock: lambda = 1 / kappa for every tick (``physics.time_scale``)."""

    def __init__(self, kappa: float = 1.0):
        self.kappa = float(kappa)
        self._rate = 1.0 / self.kappa
        self._ticks = 0
        self._slowed = 0
        self._min = self._rate
        self._sum = 0.0

    @property
    def fixed_rate(self) -> float | None:
        """lambda if it is the same every tick (then the loop keeps s on the grid
        k lambda dt exactly), else None."""
        return self._rate

    def rate(self, cmd: np.ndarray) -> float:
        """lambda for this tick, given the law's command (m, 2) at lambda = 1."""
        return self._count(self._rate)

    def _count(self, lam: float) -> float:
        self._ticks += 1
        self._sum += lam
        self._slowed += lam < 1.0
        self._min = min(self._min, lam)
        return lam

    def stats(self) -> dict:
        """lambda's minimum and mean over the ticks, and the fraction of ticks slowed."""
        n = max(self._ticks, 1)
        return {
            "time_scale": self.kappa,
            "lambda_min": self._min if self._ticks else None,
            "lambda_mean": self._sum / n if self._ticks else None,
            "fraction_slowed": self._slowed / n,
        }


class Governor(Clock):
    """lambda chosen each tick from the wheel-rate targets (module docstring).

    ik     (2, 2): wheel-rate targets (w_L, w_R) = ik @ (v1, v2), rad/s per
           (scenario unit/s, rad/s): ik = [[scale/r, -b/(2r)], [scale/r, b/(2r)]]
    limit  the wheel speed limit, rad/s
    dt     the control step, s (for the acceleration bound)
    """

    def __init__(
        self,
        *,
        ik: np.ndarray,
        limit: float,
        margin: float,
        dt: float,
        kappa: float = 1.0,
        accel: float | None = None,
        min_lambda: float = 0.01,
    ):
        super().__init__(kappa)
        self._ikt = np.asarray(ik, dtype=float).T.copy()
        self._cap = margin * limit
        self._step = None if accel is None else accel * dt
        self._floor = float(min_lambda)
        self._prev: np.ndarray | None = None  # the wheel targets applied last tick
        self._accel_limited = 0

    @property
    def fixed_rate(self) -> None:
        return None

    def rate(self, cmd: np.ndarray) -> float:
        w = cmd @ self._ikt  # (m, 2) wheel-rate targets at lambda = 1
        peak = float(np.abs(w).max())
        lam = self._rate if peak * self._rate <= self._cap else self._cap / peak
        if self._step is not None:
            lam = self._accel(w, lam)
        lam = max(lam, self._floor)
        self._prev = lam * w
        return self._count(lam)

    def _accel(self, w: np.ndarray, lam: float) -> float:
        """The largest lambda <= lam with |lambda w - w_prev| <= accel dt where possible."""
        if self._prev is None:
            return lam
        prev, step = self._prev, self._step
        moving = np.abs(w) > 1e-12
        if not moving.any():
            return lam
        wm, pm = w[moving], prev[moving]
        lo = (pm - step) / wm
        hi = (pm + step) / wm
        lo, hi = np.minimum(lo, hi), np.maximum(lo, hi)
        top = min(lam, float(hi.min()))
        if top < float(lo.max()) or top <= 0.0:  # the law asks more than accel allows
            self._accel_limited += 1
            return lam
        return top

    def stats(self) -> dict:
        out = super().stats()
        out["accel_limited"] = self._accel_limited
        return out


def wheel_map(*, scale: float, wheel_radius: float, track: float) -> np.ndarray:
    """(2, 2) map from (v1 [units/s], v2 [rad/s]) to (w_L, w_R) [rad/s] (eq. 56 with
    v1 in metres = scale v1)."""
    r, half = wheel_radius, track / 2.0
    return np.array([[scale / r, -half / r], [scale / r, half / r]])

"""Problem 2: the tracking controllers of Theorems 7-12 on the backstepping variables (42).

    u1_j = -sum_l b_jl (z1_j - z1_l) + w1                                         # (48), (54)
    u2_j = -sum_l b_jl (z2_j - z2_l) + w2 + A_j + (u1_j - w1) B_j                  # (49), (55)

with A, B the compensation of (43) (see :mod:`coopsim.control.backstepping`): A_j = sum_l
dphi_2/dw1^[l] w1^[l+1] + sum_{l>=3} dphi_2/dz_l F_l and B_j = sum_{l>=3} dphi_2/dz_l e_l;
u1_j - w1 = -sum_l b_jl (z1_j - z1_l) is the first relative sum itself.

Each agent broadcasts y_j = (z1_j, z2_j). The relative sums r_j = sum_l b_jl (y_j - y_l) come
from the comms layer over the (augmented) graph, delayed there when tau > 0 (Theorems 11, 12:
only the relative information is delayed; A, B and w use current values, as in (55)).

With ``virtual=True`` the virtual agent 0 of (52)-(53) broadcasts (z10, z20) = (0, 0) for all
t (z10(0) = z20(0) = 0, u10 = u20 = 0): Theorems 8, 10, 12, where q_j -> q^d. Without it,
Theorems 7, 9, 11: the agents agree (4) and q_1j - q_1^d tends to a constant.

The reference is tabulated on the controller's grid beforehand; at a grid time t0 + k dt the
controller indexes it, between grid times (a time-governed run, whose clock advances by
lambda dt per tick) it interpolates linearly (ReferenceTable.at).
"""

from __future__ import annotations

import numpy as np

from coopsim.control.backstepping import Backstepping
from coopsim.errors import ConfigError
from coopsim.model.reference import ReferenceTable


class TrackingController:
    """Controllers (48)-(49) [(54)-(55) with delayed r], optionally with virtual agent (52)-(53).

    ``reference_table`` holds qd (K, n), w (K, n-1) = w1..w1^[n-2], w2 (K,) at t = t0 + k dt.
    ``alpha`` = [alpha_3..alpha_n] > 0 (or one number).
    """

    n_message = 2

    def __init__(
        self,
        n: int,
        alpha,
        reference_table: ReferenceTable,
        virtual: bool,
        *,
        dt: float,
        t0: float = 0.0,
    ):
        self.bs = Backstepping(n, alpha)
        self.n = self.bs.n
        if not (np.isfinite(dt) and dt > 0):
            raise ConfigError("control_step", "the control step must be positive", value=dt)
        self.dt, self.t0 = float(dt), float(t0)
        self.virtual = bool(virtual)
        tab = reference_table
        k = tab.t.shape[0]
        if tab.qd.shape != (k, self.n) or tab.w.shape != (k, self.n - 1) or tab.w2.shape != (k,):
            raise ValueError(
                f"reference table shapes qd {tab.qd.shape}, w {tab.w.shape}, w2 {tab.w2.shape} "
                f"do not fit n = {self.n} and {k} ticks: expected ({k}, {self.n}), "
                f"({k}, {self.n - 1}), ({k},)"
            )
        grid = self.t0 + self.dt * np.arange(k)
        if not np.allclose(tab.t, grid, rtol=0.0, atol=1e-9 * max(1.0, abs(grid[-1]))):
            raise ValueError(
                f"the reference table is not on the control grid t0 + k dt (t0 = {self.t0}, "
                f"dt = {self.dt}); tabulate it on that grid"
            )
        self._table = tab
        self._qd, self._w, self._w2 = tab.qd, tab.w, tab.w2
        self._zero = np.zeros(2)

    def reference(self, t: float) -> tuple[np.ndarray, np.ndarray, float]:
        """(q^d (n,), w (n-1,), w2) at controller time t: indexed at a grid time,
        interpolated between; an error outside the table."""
        x = (t - self.t0) / self.dt
        k = round(x)
        if not -1e-6 <= x <= self._qd.shape[0] - 1 + 1e-6:
            end = self.t0 + self.dt * (self._qd.shape[0] - 1)
            raise ValueError(f"t = {t!r} is outside the reference table [{self.t0}, {end}]")
        if abs(x - k) <= 1e-6:
            return self._qd[k], self._w[k], self._w2[k]
        at = self._table.at(np.array([t]))
        return at.qd[0], at.w[0], at.w2[0]

    def transformed(self, t: float, q: np.ndarray) -> np.ndarray:
        """z (m, n) of eq. (42) at controller time t (for recording)."""
        qd, w, _ = self.reference(t)
        return self.bs.z(q, qd, w)

    def message(self, t: float, q: np.ndarray) -> np.ndarray:
        """(z1_j, z2_j) of each agent, (m, 2): what the relative sums in (48)-(49) are made of."""
        return self.transformed(t, q)[:, :2]

    def virtual_message(self, t: float) -> np.ndarray | None:
        """Virtual agent 0, eqs. (52)-(53): (z10, z20) = (0, 0); None without one."""
        return self._zero.copy() if self.virtual else None

    def control(self, t: float, q: np.ndarray, r: np.ndarray) -> np.ndarray:
        """u = (u1, u2) (m, 2) by (48)-(49), or (54)-(55) when r is delayed."""
        qd, w, w2 = self.reference(t)
        _, a, b = self.bs.terms(q, qd, w)
        u = np.empty((q.shape[0], 2))
        u[:, 0] = w[0] - r[:, 0]  # (48)
        u[:, 1] = w2 - r[:, 1] + a - r[:, 0] * b  # (49): u1 - w1 = -r[:, 0]
        return u

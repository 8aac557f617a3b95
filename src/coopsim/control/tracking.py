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
    """Controllers (48)-(49) [(54)-(55) with delayed r], optionally with virtual agent (52)-(53),
    vectorised over agents and over a batch of B runs.

    ``reference_table`` holds qd (K, n), w (K, n-1) = w1..w1^[n-2], w2 (K,) at t = t0 + k dt;
    a batch gives one table per run (a list; same K). ``alpha`` = [alpha_3..alpha_n] > 0 (or
    one number), (B, n-2) per run. ``dt`` may differ per run (B,). The methods take the
    controller's clock t (B,) or a float and states q (B, m, n); a single run's q (m, n) with
    a float t works too and returns (m, ...) arrays.
    """

    n_message = 2
    batched = True

    def __init__(
        self,
        n: int,
        alpha,
        reference_table: ReferenceTable | list[ReferenceTable],
        virtual: bool,
        *,
        dt,
        t0: float = 0.0,
    ):
        tables = reference_table if isinstance(reference_table, list) else [reference_table]
        self.B = len(tables)
        alpha = np.asarray(alpha, dtype=float)
        rows = alpha.reshape(-1, alpha.shape[-1]) if alpha.ndim == 2 else alpha[None]
        self.bs = Backstepping(n, rows[0])
        self.n = self.bs.n
        self.alpha = np.broadcast_to(
            np.stack([Backstepping(n, a).alpha for a in rows]), (self.B, self.n - 2)
        ).copy()
        dts = np.broadcast_to(np.asarray(dt, dtype=float), (self.B,)).copy()
        if not (np.isfinite(dts).all() and (dts > 0).all()):
            raise ConfigError("control_step", "the control step must be positive", value=dt)
        self.dt, self.t0 = (float(dts[0]) if self.B == 1 else dts), float(t0)
        self._dt = dts
        self.virtual = bool(virtual)
        for tab, h in zip(tables, dts, strict=True):
            k = tab.t.shape[0]
            if (
                tab.qd.shape != (k, self.n)
                or tab.w.shape != (k, self.n - 1)
                or tab.w2.shape != (k,)
            ):
                raise ValueError(
                    f"reference table shapes qd {tab.qd.shape}, w {tab.w.shape}, w2 "
                    f"{tab.w2.shape} do not fit n = {self.n} and {k} ticks: expected ({k}, "
                    f"{self.n}), ({k}, {self.n - 1}), ({k},)"
                )
            grid = self.t0 + h * np.arange(k)
            if not np.allclose(tab.t, grid, rtol=0.0, atol=1e-9 * max(1.0, abs(grid[-1]))):
                raise ValueError(
                    f"the reference table is not on the control grid t0 + k dt (t0 = {self.t0}, "
                    f"dt = {h}); tabulate it on that grid"
                )
        if len({tab.t.shape[0] for tab in tables}) != 1:
            raise ValueError("the runs of a batch need reference tables of one length")
        self._shared = all(tab is tables[0] for tab in tables)
        if self._shared:  # (K, ...) indexed by each run's tick
            self._qd, self._w, self._w2 = tables[0].qd, tables[0].w, tables[0].w2
        else:  # (B, K, ...)
            self._qd = np.stack([tab.qd for tab in tables])
            self._w = np.stack([tab.w for tab in tables])
            self._w2 = np.stack([tab.w2 for tab in tables])
        self._rows = np.arange(self.B)
        self._last_k = self._qd.shape[-2] - 1
        self._zero = np.zeros((self.B, 2))
        self._key: tuple | None = None  # (t, q) of the terms kept
        self._kept: tuple | None = None

    def reference(self, t) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """(q^d (B, n), w (B, n-1), w2 (B,)) at controller times t (B,): indexed at a grid
        time, linear between grid times (a time-governed clock); an error outside the table.
        For a float t and one run: (n,), (n-1,) and a float."""
        single = np.ndim(t) == 0 and self.B == 1
        tt = np.broadcast_to(np.asarray(t, dtype=float), (self.B,))
        x = (tt - self.t0) / self._dt
        if not ((x >= -1e-6) & (x <= self._last_k + 1e-6)).all():
            end = self.t0 + self._dt * self._last_k
            raise ValueError(f"t = {t!r} is outside the reference table [{self.t0}, {end}]")
        k = np.rint(x).astype(np.int64)
        on = np.abs(x - k) <= 1e-6
        qd, w, w2 = self._take(k)
        if not on.all():  # between grid points: linear
            i = np.minimum(np.floor(x).astype(np.int64), self._last_k - 1)
            lo, hi = self._take(i), self._take(i + 1)
            a = np.where(on, 0.0, x - i)
            blend = [
                v0 + (v1 - v0) * (a[:, None] if v0.ndim == 2 else a)
                for v0, v1 in zip(lo, hi, strict=True)
            ]
            qd, w, w2 = (
                np.where((on[:, None] if v.ndim == 2 else on), v, b)
                for v, b in zip((qd, w, w2), blend, strict=True)
            )
        if single:
            return qd[0], w[0], float(w2[0])
        return qd, w, w2

    def _take(self, k: np.ndarray):
        if self._shared:
            return self._qd[k], self._w[k], self._w2[k]
        return self._qd[self._rows, k], self._w[self._rows, k], self._w2[self._rows, k]

    def transformed(self, t, q: np.ndarray) -> np.ndarray:
        """z (B, m, n) of eq. (42) at controller time t (for recording); (m, n) for one run."""
        single = np.asarray(q).ndim == 2
        qb = np.asarray(q, dtype=float)[None] if single else np.asarray(q, dtype=float)
        z = self._terms(t, qb)[0]
        return z[0] if single else z

    def _terms(self, t, qb: np.ndarray):
        """(z, A, B, w, w2) at t for q (B, m, n); kept for the same (t, q) objects, so the
        loop's message() and control() of one tick compute them once."""
        key = self._key
        if key is not None and key[0] is t and key[1] is qb:
            return self._kept
        qd, w, w2 = self._batched_reference(t)
        z, a, b = self.bs.terms_batch(qb, qd, w, self.alpha)
        self._key, self._kept = (t, qb), (z, a, b, w, w2)
        return self._kept

    def _batched_reference(self, t):
        qd, w, w2 = self.reference(np.broadcast_to(np.asarray(t, dtype=float), (self.B,)))
        return qd, w, w2

    def message(self, t, q: np.ndarray) -> np.ndarray:
        """(z1_j, z2_j) of each agent, (B, m, 2) or (m, 2): what the relative sums in
        (48)-(49) are made of."""
        return self.transformed(t, q)[..., :2]

    def virtual_message(self, t):
        """Virtual agent 0, eqs. (52)-(53): (z10, z20) = (0, 0); None without one."""
        if not self.virtual:
            return None
        return self._zero[0].copy() if np.ndim(t) == 0 and self.B == 1 else self._zero.copy()

    def control(self, t, q: np.ndarray, r: np.ndarray) -> np.ndarray:
        """u = (u1, u2) (B, m, 2) by (48)-(49), or (54)-(55) when r is delayed."""
        single = np.asarray(q).ndim == 2
        qb = np.asarray(q, dtype=float)[None] if single else np.asarray(q, dtype=float)
        rb = r[None] if single else r
        _, a, b, w, w2 = self._terms(t, qb)
        u = np.empty((*qb.shape[:2], 2))
        u[..., 0] = w[:, :1] - rb[..., 0]  # (48)
        u[..., 1] = w2[:, None] - rb[..., 1] + a - rb[..., 0] * b  # (49): u1 - w1 = -r[..., 0]
        return u[0] if single else u

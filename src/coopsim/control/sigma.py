"""Problem 1: the sigma-process cooperative controllers of Theorems 1-6.

u1 (eqs. 6-7, delayed 29):  u1_j = -sum_l b_jl (q1_j - q1_l) + eta_j,  eta_j = beta e^{-gamma t}
u2 (eq. 14, delayed 30):    u2_j = -sum_l b_jl (x2_j - x2_l) + sum_k (k-2) gamma mu_k x_kj
                                   + mu_3 (x2_j + sum_k mu_k x_kj) beta u1_j / eta_j
                                   + sum_{k>=4} mu_k x_{k-1,j} beta u1_j / eta_j
with the sigma-process (11): x_kj = beta^{k-2} q_kj / eta_j^{k-2} (k = 3..n),
x2_j = q2_j - sum_k mu_k x_kj.

The relative sums arrive from the comms layer as r = [sum b (q1_j - q1_l), sum b (x2_j -
x2_l)] (delayed there when tau > 0); the compensation terms use current values, as
Remark 13 prescribes. eta_j obeys the linear ODE (7), whose exact solution
beta e^{-gamma t} is used (Remark 7), so every agent's eta is the same function of t.

Sampled data: u1 is held over each control step ``hold`` (docs/ARCHITECTURE.md). The
feedforward eta in u1 is an open-loop signal, so it is applied as its average over the
hold interval, eta(t) (1 - e^{-gamma h}) / (gamma h): then sum_k h eta_k equals
beta/gamma exactly and q1 reaches the continuous-time limit c1 of eq. (9) (with
eta(t_k) itself the limit would be off by about beta h / 2). hold = 0 gives eta(t).

Virtual agent 0 (broadcasts (q10, x20)):
- ``fixed`` (eqs. 19-20, Theorems 2 and 6): q10 = -(beta/gamma) e^{-gamma t}, x20 = 0;
- ``decaying`` (eq. 25, Theorem 4): q10 = q10(0) e^{-alpha10 t}, x20 = x20(0) e^{-alpha20 t}.
"""

from __future__ import annotations

import numpy as np

from coopsim.control.base import VirtualLaw


class SigmaProcessController:
    """Theorems 1-6, vectorised over agents. ``mu`` = [mu_3, ..., mu_n]."""

    n_message = 2

    def __init__(
        self,
        n: int,
        gamma: float,
        beta: float,
        mu,
        virtual: VirtualLaw | None = None,
        hold: float = 0.0,
    ):
        self.n = n
        gh = gamma * hold
        self._avg = 1.0 if gh == 0 else -np.expm1(-gh) / gh  # mean of e^{-gamma s} over a step
        self.gamma = float(gamma)
        self.beta = float(beta)
        self.mu = np.asarray(mu, dtype=float).reshape(n - 2)
        self.virtual = virtual
        self._k = np.arange(3, n + 1)  # state index k of x_k, k = 3..n
        self._gain = (self._k - 2) * self.gamma * self.mu  # (k-2) gamma mu_k
        self._cache = (None, None, None, None)  # sigma of the last message() call

    def eta(self, t: float) -> float:
        return self.beta * np.exp(-self.gamma * t)

    def sigma(self, t: float, q: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Eq. (11): x2 (m,) and x_3..x_n (m, n-2)."""
        scale = np.exp(self.gamma * t) ** (self._k - 2)  # (beta / eta)^{k-2}
        x = q[:, 2:] * scale
        x2 = q[:, 1] - x @ self.mu
        return x2, x

    def message(self, t: float, q: np.ndarray) -> np.ndarray:
        x2, x = self.sigma(t, q)
        self._cache = (t, q, x2, x)
        y = np.empty((q.shape[0], 2))
        y[:, 0] = q[:, 0]
        y[:, 1] = x2
        return y

    def virtual_message(self, t: float) -> np.ndarray | None:
        v = self.virtual
        if v is None:
            return None
        if v.kind == "fixed":
            return np.array([-self.beta / self.gamma * np.exp(-self.gamma * t), 0.0])
        return np.array([v.q10_0 * np.exp(-v.alpha10 * t), v.x20_0 * np.exp(-v.alpha20 * t)])

    def control(self, t: float, q: np.ndarray, r: np.ndarray) -> np.ndarray:
        eta = self.eta(t)
        ct, cq, x2, x = self._cache
        if ct != t or cq is not q:
            x2, x = self.sigma(t, q)
        u1 = -r[:, 0] + eta * self._avg
        ratio = self.beta * u1 / eta  # beta u1 / eta
        mux = x @ self.mu
        comp = x @ self._gain + self.mu[0] * (x2 + mux) * ratio
        if self.n > 3:
            comp = comp + (x[:, :-1] @ self.mu[1:]) * ratio  # sum_{k>=4} mu_k x_{k-1}
        u = np.empty((q.shape[0], 2))
        u[:, 0] = u1
        u[:, 1] = comp - r[:, 1]
        return u

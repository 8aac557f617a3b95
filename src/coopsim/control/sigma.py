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
    """Theorems 1-6, vectorised over agents and over a batch of B runs.

    Per-run parameters have a leading B axis (a scalar or one row is one run): gamma,
    beta (B,), ``mu`` = [mu_3, ..., mu_n] (B, n-2), ``hold`` (B,) s, ``virtual`` one
    VirtualLaw per run (all None or none None). The methods take the controller's clock
    t (B,) or a float, and states q (B, m, n); a single run's q (m, n) with a float t
    works too (a batch of one) and returns (m, ...) arrays.
    """

    n_message = 2
    batched = True

    def __init__(
        self,
        n: int,
        gamma,
        beta,
        mu,
        virtual: VirtualLaw | list[VirtualLaw | None] | None = None,
        hold=0.0,
    ):
        self.n = n
        self.gamma = np.atleast_1d(np.asarray(gamma, dtype=float))
        self.B = self.gamma.size
        self.beta = np.broadcast_to(np.asarray(beta, dtype=float), (self.B,)).copy()
        self.mu = np.broadcast_to(
            np.asarray(mu, dtype=float).reshape(-1, n - 2), (self.B, n - 2)
        ).copy()
        gh = self.gamma * np.broadcast_to(np.asarray(hold, dtype=float), (self.B,))
        with np.errstate(invalid="ignore", divide="ignore"):
            avg = -np.expm1(-gh) / gh  # mean of e^{-gamma s} over a step
        self._avg = np.where(gh == 0, 1.0, avg)
        laws = virtual if isinstance(virtual, list) else [virtual] * self.B
        self.virtual = laws[0] if self.B == 1 else laws
        self._virtual = _virtual_arrays(laws, self.gamma, self.beta)
        self._k = np.arange(3, n + 1)  # state index k of x_k, k = 3..n
        self._gain = (self._k - 2) * self.gamma[:, None] * self.mu  # (B, n-2)
        self._cache = (None, None, None, None)  # sigma of the last message() call
        self._wide_of: dict[int, tuple] = {}  # m -> _wide(m)

    def eta(self, t) -> np.ndarray:
        """eta = beta e^{-gamma t} (B,) (eq. 7, solved exactly: Remark 7)."""
        return self.beta * np.exp(-self.gamma * t)

    def sigma(self, t, q: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Eq. (11): x2 (B, m) and x_3..x_n (B, m, n-2), for q (B, m, n)."""
        if self.n == 3:  # one sigma state: elementwise (the common case, and the fast one)
            x = q[..., 2:] * np.exp(self.gamma * t)[:, None, None]
            return q[..., 1] - x[..., 0] * self._wide(q.shape[1])[1], x
        scale = np.exp(self.gamma * t)[:, None] ** (self._k - 2)  # (beta / eta)^{k-2}
        x = q[..., 2:] * scale[:, None, :]
        x2 = q[..., 1] - _dot(x, self.mu)
        return x2, x

    def message(self, t, q: np.ndarray) -> np.ndarray:
        """(q1, x2) of each agent: (B, m, 2), or (m, 2) for a single run's q (m, n)."""
        q, t, single = _batch(q, t)
        x2, x = self.sigma(t, q)
        self._cache = (t, q, x2, x)
        y = np.empty((*q.shape[:2], 2))
        y[..., 0] = q[..., 0]
        y[..., 1] = x2
        return y[0] if single else y

    def virtual_message(self, t):
        """The virtual agent's (q10, x20): (B, 2), (2,) for a single run, or None."""
        if self._virtual is None:
            return None
        a, ra, c, rc = self._virtual
        tt = np.broadcast_to(np.asarray(t, dtype=float), (self.B,))
        out = np.empty((self.B, 2))
        out[:, 0] = a * np.exp(-ra * tt)
        out[:, 1] = c * np.exp(-rc * tt)
        return out[0] if np.ndim(t) == 0 and self.B == 1 else out

    def control(self, t, q: np.ndarray, r: np.ndarray) -> np.ndarray:
        """u = (u1, u2) (B, m, 2) by (6)-(7), (14) (or (29)-(30) with delayed r)."""
        q, t, single = _batch(q, t)
        r = r[None] if single else r
        eta = self.eta(t)
        ct, cq, x2, x = self._cache
        if cq is not q or ct is None or (ct is not t and not np.array_equal(ct, t)):
            x2, x = self.sigma(t, q)
        # the operations of the formulas in their order, in place where a temporary would
        # be (the batch's hot path)
        u1 = np.negative(r[..., 0])
        u1 += (eta * self._avg)[:, None]
        beta, mu3, gain = self._wide(q.shape[1])
        ratio = np.multiply(beta, u1)
        ratio /= eta[:, None]  # beta u1 / eta
        if self.n == 3:
            x3 = x[..., 0]
            mux, gx = x3 * mu3, x3 * gain
        else:
            mux, gx = _dot(x, self.mu), _dot(x, self._gain)
        comp = np.add(x2, mux, out=mux)
        comp *= mu3
        comp *= ratio
        comp = np.add(gx, comp, out=comp)
        if self.n > 3:  # sum_{k>=4} mu_k x_{k-1}
            comp += _dot(x[..., :-1], self.mu[:, 1:]) * ratio
        u = np.empty((*q.shape[:2], 2))
        u[..., 0] = u1
        np.subtract(comp, r[..., 1], out=u[..., 1])
        return u[0] if single else u

    def _wide(self, m: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """beta, mu_3 and gamma mu_3 as (B, m) arrays (made once per m): numpy runs an
        operation with a (B, 1) operand as B loops of m, about twice as slow at m = 5."""
        got = self._wide_of.get(m)
        if got is None:
            got = self._wide_of[m] = tuple(
                np.repeat(a, m, axis=1)
                for a in (self.beta[:, None], self.mu[:, :1], self._gain[:, :1])
            )
        return got


def _dot(x: np.ndarray, v: np.ndarray) -> np.ndarray:
    """sum_k x[b, m, k] v[b, k]: (B, m), a stacked matmul (each run's product as alone)."""
    return (x @ v[:, :, None])[..., 0]


def _batch(q: np.ndarray, t) -> tuple[np.ndarray, np.ndarray, bool]:
    """(q (B, m, n), t (B,), single): a single run's (m, n) and float t become a batch of one."""
    if type(q) is np.ndarray and q.ndim == 3 and type(t) is np.ndarray and t.shape == q.shape[:1]:
        return q, t, False  # the loop's own arrays: nothing to convert
    q = np.asarray(q, dtype=float)
    single = q.ndim == 2
    if single:
        q = q[None]
    return q, np.broadcast_to(np.asarray(t, dtype=float), (q.shape[0],)), single


def _virtual_arrays(laws, gamma, beta):
    """The virtual agent of each run as q10 = a e^{-ra t}, x20 = c e^{-rc t}: eqs. (19)-(20)
    (a = -beta/gamma, ra = gamma, c = 0) or eq. (25) (q10(0), alpha10, x20(0), alpha20)."""
    if all(v is None for v in laws):
        return None
    if any(v is None for v in laws):
        raise ValueError("either every run of a batch has a virtual agent or none has")
    a, ra, c, rc = (np.empty(len(laws)) for _ in range(4))
    for b, v in enumerate(laws):
        if v.kind == "fixed":
            a[b], ra[b], c[b], rc[b] = -beta[b] / gamma[b], gamma[b], 0.0, 0.0
        else:
            a[b], ra[b], c[b], rc[b] = v.q10_0, v.alpha10, v.x20_0, v.alpha20
    return a, ra, c, rc

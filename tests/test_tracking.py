"""Tracking controllers (48)-(49), virtual agent (52)-(53), delayed (54)-(55), closed loop."""

from __future__ import annotations

import numpy as np
import pytest

from coopsim.control.tracking import TrackingController
from coopsim.errors import ConfigError
from coopsim.model.reference import ChainedReference, assumption6

W1, W2 = "1 + 0.5*sin(t)", "0.3*cos(0.7*t)"  # w1 never vanishes: Assumption 6 holds


def _laplacian(m: int, virtual: bool) -> np.ndarray:
    """Augmented Laplacian (node 0 = virtual agent, row 0 zero): complete graph among the
    agents (b = 1) and, with the virtual agent, an edge from it to everyone (b_j0 = 1)."""
    b = np.ones((m + 1, m + 1)) - np.eye(m + 1)
    b[0, :] = 0.0
    if not virtual:
        b[:, 0] = 0.0
    return np.diag(b.sum(axis=1)) - b


def _rhs(q: np.ndarray, u: np.ndarray) -> np.ndarray:
    """System (1) (inline; independent of coopsim.model.chained)."""
    out = np.empty_like(q)
    out[:, :2] = u
    out[:, 2:] = q[:, 1:-1] * u[:, :1]
    return out


def _closed_loop(n, dt, duration, *, virtual=True, delay_steps=0, seed=0, m=3):
    """ZOH at dt with one RK4 step per tick (exact here: with u held, (1) is polynomial in t
    of degree n - 2 <= 4). r = L Y over the augmented graph, Y delayed by delay_steps ticks
    (constant history before t = 0). Returns t, q (K+1, m, n), the table, the controller."""
    rng = np.random.default_rng(seed)
    steps = round(duration / dt)
    t = dt * np.arange(steps + 1)
    tab = ChainedReference(n, W1, W2, rng.uniform(-1, 1, n)).tabulate(t)
    ctl = TrackingController(n, np.linspace(1.0, 1.5, n - 2), tab, virtual, dt=dt)
    lap = _laplacian(m, virtual)
    q = tab.qd[0] + rng.uniform(-1, 1, (m, n))
    qs, sent = [q], []
    for k in range(steps):
        tk = t[k]
        v = ctl.virtual_message(tk)
        sent.append(np.vstack([v if v is not None else np.zeros(2), ctl.message(tk, q)]))
        r = (lap @ sent[max(0, k - delay_steps)])[1:]
        u = ctl.control(tk, q, r)
        k1 = _rhs(q, u)
        k2 = _rhs(q + dt / 2 * k1, u)
        k3 = _rhs(q + dt / 2 * k2, u)
        k4 = _rhs(q + dt * k3, u)
        q = q + dt / 6 * (k1 + 2 * k2 + 2 * k3 + k4)
        qs.append(q)
    return t, np.array(qs), tab, ctl


def _tail_error(t, qs, tab, last=5.0):
    tail = t >= t[-1] - last
    return np.abs(qs[tail] - tab.qd[tail][:, None, :]).max()


@pytest.mark.parametrize(("n", "bound"), [(3, 3e-3), (4, 8e-2)])  # measured 1.8e-3, 4.5e-2
def test_virtual_agent_tracking_converges_at_first_order_in_dt(n, bound):
    """Theorem 8: q_j -> q^d. Sampled at dt with ZOH, the limit is an O(dt) residual (the held
    u differs from the continuous law by O(dt |du/dt|) and the loop is exponentially stable),
    so the test checks the residual is small and halves with dt (continuous limit 0)."""
    assert assumption6(lambda s: 1 + 0.5 * np.sin(s), n, 30.0).holds
    t, qs, tab, _ = _closed_loop(n, 0.01, 30.0)
    start = np.abs(qs[0] - tab.qd[0]).max()
    err = _tail_error(t, qs, tab)
    t2, qs2, tab2, _ = _closed_loop(n, 0.005, 30.0)
    err2 = _tail_error(t2, qs2, tab2)
    assert start > 0.3
    assert err < bound, err
    assert 1.7 < err / err2 < 2.3, (err, err2)


def test_without_virtual_agent_agents_agree_and_q1_offset_is_predicted():
    """Theorem 7: (4) holds and q_1j - q_1^d -> c1. With a balanced graph the mean of z1 is
    kept by -L z1, except that ZOH integrates w1 by the left Riemann sum while q^d uses the
    exact integral; so c1 = mean z1(0) - (int_0^T w1 - dt sum_k w1(t_k))."""
    t, qs, tab, _ = _closed_loop(3, 0.01, 25.0, virtual=False)
    dt = t[1] - t[0]
    z1_0 = qs[0, :, 0] - tab.qd[0, 0]
    riemann = tab.qd[-1, 0] - tab.qd[0, 0] - dt * tab.w[:-1, 0].sum()
    c1 = z1_0.mean() - riemann
    np.testing.assert_allclose(qs[-1, :, 0] - tab.qd[-1, 0], c1, atol=1e-8)
    disagreement = np.abs(qs[-1] - qs[-1].mean(axis=0)).max()
    assert disagreement < 1e-6, disagreement
    assert np.abs(qs[0] - qs[0].mean(axis=0)).max() > 0.3


def test_delay_bound_of_theorems_11_12():
    """tau* = pi / (2 lambda_m(L)). Below it the delayed loop (54)-(55) tracks; above it the
    z1 consensus (linear, exact under ZOH) oscillates with growing amplitude."""
    dt = 0.01
    lam_max = np.linalg.eigvals(_laplacian(3, True)).real.max()
    tau_star = np.pi / (2 * lam_max)  # 0.39 s here
    below = round(0.8 * tau_star / dt)
    t, qs, tab, _ = _closed_loop(3, dt, 30.0, delay_steps=below)
    assert _tail_error(t, qs, tab) < 5e-3
    above = round(1.25 * tau_star / dt)
    t, qs, tab, _ = _closed_loop(3, dt, 12.0, delay_steps=above)
    z1 = qs[:, :, 0] - tab.qd[:, None, 0]
    early, late = np.abs(z1[t < 2]).max(), np.abs(z1[t > 10]).max()
    assert late > 3 * early, (early, late)


def test_messages_and_virtual_agent():
    t = 0.01 * np.arange(11)
    tab = ChainedReference(3, W1, W2, [0.1, 0.2, 0.3]).tabulate(t)
    ctl = TrackingController(3, [2.0], tab, True, dt=0.01)
    q = np.array([[0.5, 0.2, 0.1], [0.1, -0.3, 0.4]])
    msg = ctl.message(0.05, q)
    k = 5
    z3 = q[:, 2] - tab.qd[k, 2]
    np.testing.assert_allclose(msg[:, 0], q[:, 0] - tab.qd[k, 0])
    np.testing.assert_allclose(msg[:, 1], q[:, 1] - tab.qd[k, 1] + 2.0 * tab.w[k, 0] * z3)
    assert ctl.virtual_message(0.0).tolist() == [0.0, 0.0]
    no_virtual = TrackingController(3, [2.0], tab, False, dt=0.01)
    assert no_virtual.virtual_message(0.0) is None and ctl.n_message == 2
    # zero relative information on q = q^d: u = (w1, w2) (the compensation vanishes at z = 0)
    u = ctl.control(0.05, np.tile(tab.qd[k], (2, 1)), np.zeros((2, 2)))
    np.testing.assert_allclose(u, np.tile([tab.w[k, 0], tab.w2[k]], (2, 1)), atol=1e-15)


def test_off_grid_times_interpolate_and_out_of_table_times_are_errors():
    t = 0.01 * np.arange(11)
    tab = ChainedReference(3, W1, W2, [0, 0, 0]).tabulate(t)
    ctl = TrackingController(3, 1.0, tab, True, dt=0.01)
    q = np.zeros((2, 3))
    qd, w, w2 = ctl.reference(0.07000000000001)  # rounding noise: the grid point itself
    assert (qd == tab.qd[7]).all() and (w == tab.w[7]).all() and w2 == tab.w2[7]
    # a time-governed clock lands between grid points: linear in between
    qd, w, w2 = ctl.reference(0.015)
    np.testing.assert_allclose(qd, 0.5 * (tab.qd[1] + tab.qd[2]), rtol=0, atol=1e-15)
    np.testing.assert_allclose(w2, 0.5 * (tab.w2[1] + tab.w2[2]), rtol=0, atol=1e-15)
    ctl.message(0.015, q)
    with pytest.raises(ValueError, match="outside the reference table"):
        ctl.control(0.2, q, np.zeros((2, 2)))
    with pytest.raises(ValueError, match="not on the control grid"):
        TrackingController(3, 1.0, tab, True, dt=0.02)
    with pytest.raises(ValueError, match="do not fit n = 4"):
        TrackingController(4, 1.0, tab, True, dt=0.01)
    with pytest.raises(ConfigError, match="control_step"):
        TrackingController(3, 1.0, tab, True, dt=0.0)

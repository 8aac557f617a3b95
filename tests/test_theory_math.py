"""Ω, μ, the limit of Theorem 1 and the delay bound τ* against independent computations."""

from __future__ import annotations

import numpy as np
import pytest
from scipy.integrate import solve_ivp
from scipy.special import lambertw

from coopsim.errors import AssumptionError, ConfigError
from coopsim.model.chained import chained_rhs
from coopsim.model.graphs import Digraph
from coopsim.model.theory_math import (
    mu_from_eigenvalues,
    omega_matrix,
    predicted_limit_theorem1,
    predicted_x_limits,
    quasi_polynomial_rightmost_root,
    tau_star,
    tau_star_linear,
)


# --------------------------------------------------------------------- helpers: (11) and (14)
def _sigma_map(t, q, gamma, beta, mu):
    """σ-process (11) with η = β e^{-γt}: returns (x2, [x3..xn]) for q (..., n)."""
    k = np.arange(3, q.shape[-1] + 1)
    x = q[..., 2:] * np.exp((k - 2) * gamma * t)  # β^{k-2} q_k / η^{k-2}
    return q[..., 1] - x @ mu, x


def _u2_law_14(x2, x, bu, consensus_x2, gamma, mu):
    """u2 of (14); bu = β u1 / η, consensus_x2 = Σ_l b_jl (x2_j - x2_l)."""
    k = np.arange(3, x.shape[-1] + 3)
    return (
        -consensus_x2
        + gamma * (x * (k - 2)) @ mu
        + mu[0] * (x2 + x @ mu) * bu
        + (x[..., :-1] @ mu[1:]) * bu
    )


# --------------------------------------------------------------------- Ω
def test_omega_matrix_matches_the_printed_matrix():
    g, b = 0.4, -1.5
    mu = np.array([1.0, 2.0, 3.0, 4.0])  # n = 6
    expected = np.array(
        [
            [g + b * 1.0, b * 2.0, b * 3.0, b * 4.0],
            [b, 2 * g, 0.0, 0.0],
            [0.0, b, 3 * g, 0.0],
            [0.0, 0.0, b, 4 * g],
        ]
    )
    np.testing.assert_allclose(omega_matrix(g, b, mu), expected)
    np.testing.assert_allclose(omega_matrix(g, b, [2.0]), [[g + 2.0 * b]])


@pytest.mark.parametrize("n", [3, 4, 6])
def test_omega_is_the_linear_part_of_12_along_1(n):
    """Differentiate (11) along (1) with u1 = η (no consensus term) and u2 from (14).

    The x dynamics must then be x2' = 0 and x̄' = Ω x̄ + β e1 x2; the matrix is
    recovered by least squares from random states, independently of omega_matrix.
    """
    rng = np.random.default_rng(n)
    gamma, beta = 0.35, 1.7
    mu = rng.uniform(-2, 2, n - 2)
    samples = 3 * n
    t = rng.uniform(0.0, 2.0, samples)
    q = rng.uniform(-1, 1, (samples, n))
    eta = beta * np.exp(-gamma * t)
    x2, x = _sigma_map(t[:, None], q, gamma, beta, mu)
    u = np.column_stack([eta, _u2_law_14(x2, x, beta, 0.0, gamma, mu)])
    qdot = chained_rhs(q, u)
    h = 1e-5  # central difference of (t, q) -> X along the flow
    fwd = _sigma_map(t[:, None] + h, q + h * qdot, gamma, beta, mu)
    bwd = _sigma_map(t[:, None] - h, q - h * qdot, gamma, beta, mu)
    big_x = np.column_stack([x2, x])
    big_xdot = (np.column_stack(fwd) - np.column_stack(bwd)) / (2 * h)
    a_hat = np.linalg.lstsq(big_x, big_xdot, rcond=None)[0].T
    expected = np.zeros((n - 1, n - 1))
    expected[1:, 1:] = omega_matrix(gamma, beta, mu)
    expected[1, 0] = beta
    np.testing.assert_allclose(a_hat, expected, atol=1e-6)


# --------------------------------------------------------------------- Remark 5
@pytest.mark.parametrize(
    ("n", "eigs"),
    [
        (3, [-1.0]),
        (4, [-1.0, -2.0]),
        (4, [-1.0 + 0.5j, -1.0 - 0.5j]),
        (5, [-0.5, -2.0 + 1.0j, -2.0 - 1.0j]),
        (6, [-0.5, -1.0, -1.5, -2.0]),
    ],
)
@pytest.mark.parametrize(("gamma", "beta"), [(0.3, 1.0), (0.2, -2.5)])
def test_mu_from_eigenvalues_places_the_spectrum_of_omega(n, eigs, gamma, beta):
    mu = mu_from_eigenvalues(gamma, beta, eigs, n)
    assert mu.shape == (n - 2,) and mu.dtype == float
    got = np.sort_complex(np.linalg.eigvals(omega_matrix(gamma, beta, mu)))
    np.testing.assert_allclose(got, np.sort_complex(np.asarray(eigs, dtype=complex)), atol=1e-8)


def test_mu_for_n3_in_closed_form():
    # Ω = [γ + β μ3] so μ3 = (λ - γ)/β.
    assert mu_from_eigenvalues(0.3, 2.0, [-1.0], 3)[0] == pytest.approx((-1.0 - 0.3) / 2.0)


@pytest.mark.parametrize(
    ("args", "field", "text"),
    [
        ((0.3, 0.0, [-1.0, -2.0], 4), "control.beta", "nonzero"),
        ((0.0, 1.0, [-1.0, -2.0], 4), "control.gamma", "nonzero"),
        ((0.3, 1.0, [-1.0 + 1j, -2.0], 4), "control.omega_eigenvalues", "conjugate pairs"),
        ((0.3, 1.0, [-1.0], 4), "control.omega_eigenvalues", "expected 2 finite eigenvalues"),
        ((0.3, 1.0, [], 2), "n", ">= 3"),
    ],
)
def test_mu_from_eigenvalues_rejects_bad_input(args, field, text):
    with pytest.raises(ConfigError) as err:
        mu_from_eigenvalues(*args)
    assert err.value.field == field and text in str(err.value)


# --------------------------------------------------------------------- Theorem 1 limit
def _closed_loop(graph, q0, gamma, beta, mu, t_end):
    """Integrate (1) in q coordinates under (6)-(7) and (14); returns q(t_end)."""
    lap = graph.laplacian()
    m, n = q0.shape

    def rhs(t, flat):
        q = flat.reshape(m, n)
        eta = beta * np.exp(-gamma * t)
        u1 = -lap @ q[:, 0] + eta  # (6)
        x2, x = _sigma_map(t, q, gamma, beta, mu)
        u2 = _u2_law_14(x2, x, beta * u1 / eta, lap @ x2, gamma, mu)
        return chained_rhs(q, np.column_stack([u1, u2])).ravel()

    sol = solve_ivp(rhs, (0.0, t_end), q0.ravel(), method="DOP853", rtol=1e-12, atol=1e-30)
    assert sol.success
    return sol.y[:, -1].reshape(m, n)


def test_theorem1_limit_matches_simulation():
    # Unbalanced digraph with w = [1/3, 2/3, 0] and eigenvalues 0, 1, 3.
    graph = Digraph.from_edges(3, [(1, 0), (0, 1), (1, 2)], weights=[2.0, 1.0, 1.0])
    w = graph.left_eigenvector()
    gamma, beta, n = 0.3, 0.8, 4
    assert gamma < graph.lambda2()
    mu = mu_from_eigenvalues(gamma, beta, [-1.0, -1.5], n)
    q0 = np.array([[0.4, 1.0, -0.5, 0.3], [-0.6, -2.0, 0.8, 0.1], [1.1, 0.5, 0.2, -0.4]])
    t_end = 40.0
    q_end = _closed_loop(graph, q0, gamma, beta, mu, t_end)

    c = predicted_limit_theorem1(q0, w, gamma, beta, mu)
    d2, d = predicted_x_limits(q0, w, gamma, beta, mu)
    assert c.shape == (n,) and np.all(c[2:] == 0.0)
    assert abs(d2) > 0.1 and np.all(np.abs(d) > 1e-3)  # a non-trivial case
    # q1 = ξ - (β/γ) e^{-γt} 1 with ξ -> c1 1 at rate Re λ2 (proof of Lemma 2).
    np.testing.assert_allclose(q_end[:, 0] + beta / gamma * np.exp(-gamma * t_end), c[0], atol=1e-8)
    np.testing.assert_allclose(q_end[:, 1], c[1], atol=1e-9)
    x2_end, x_end = _sigma_map(t_end, q_end, gamma, beta, mu)
    np.testing.assert_allclose(x2_end, d2, atol=1e-9)
    np.testing.assert_allclose(x_end, np.tile(d, (3, 1)), atol=1e-9)
    np.testing.assert_allclose(q_end[:, 2:], 0.0, atol=1e-5)  # q_k = e^{-(k-2)γt} x_k
    # (18) written out as printed.
    om_inv_e1 = np.linalg.solve(omega_matrix(gamma, beta, mu), [1.0, 0.0])
    c2_18 = (w @ (q0[:, 1] - q0[:, 2:] @ mu)) * (1.0 - beta * mu @ om_inv_e1)
    assert c[1] == pytest.approx(c2_18, rel=1e-12)
    assert c[0] == pytest.approx(w @ q0[:, 0] + beta / gamma)


def test_limits_reject_non_hurwitz_omega_and_bad_shapes():
    q0 = np.zeros((2, 4))
    w = np.array([0.5, 0.5])
    with pytest.raises(AssumptionError, match="not Hurwitz"):
        predicted_limit_theorem1(q0, w, 0.3, 1.0, [0.0, 0.0])  # Ω eigenvalues 0.3, 0.6
    with pytest.raises(ConfigError) as err:
        predicted_x_limits(np.zeros((2, 3)), w, 0.3, 1.0, [-1.0, 0.0])
    assert err.value.field == "q0"
    with pytest.raises(ConfigError) as err:
        predicted_x_limits(q0, [0.5, 0.6], 0.3, 1.0, mu_from_eigenvalues(0.3, 1.0, [-1, -2], 4))
    assert err.value.field == "w"


# --------------------------------------------------------------------- τ*
PAIRS = [(0.3, 3.618), (0.3, 4.0), (0.1, 1.0), (0.5, 0.6), (1.0, 10.0)]


@pytest.mark.parametrize(("gamma", "lam"), PAIRS)
def test_tau_star_solves_31(gamma, lam):
    tau = tau_star(gamma, lam)
    a = lam * np.exp(tau * gamma)
    assert tau == pytest.approx(np.arccos(gamma / a) / np.sqrt(a * a - gamma * gamma), rel=1e-12)
    assert 0.0 < tau < np.pi / (2.0 * lam)


@pytest.mark.parametrize(("gamma", "lam"), PAIRS)
def test_tau_star_is_where_the_rightmost_root_crosses_the_axis(gamma, lam):
    tau = tau_star(gamma, lam)
    assert quasi_polynomial_rightmost_root(gamma, lam, 0.99 * tau).real < 0.0
    assert quasi_polynomial_rightmost_root(gamma, lam, 1.01 * tau).real > 0.0
    assert abs(quasi_polynomial_rightmost_root(gamma, lam, tau).real) < 1e-8
    # the crossing is the minimal one: stable on a grid of smaller delays
    for t in np.linspace(0.0, 0.98 * tau, 25):
        assert quasi_polynomial_rightmost_root(gamma, lam, t).real < 0.0


@pytest.mark.parametrize("tau", [0.05, 0.25, 1.0])  # -λτ above and below -1/e
def test_rightmost_root_is_a_root_and_is_rightmost(tau):
    gamma, lam = 0.3, 4.0
    s = quasi_polynomial_rightmost_root(gamma, lam, tau)
    assert abs(s - gamma + lam * np.exp(-tau * (s - gamma))) < 1e-12
    # W_{-1} is the conjugate of W_0 when -λτ < -1/e (same real part); others lie left.
    others = [gamma + lambertw(-lam * tau, k) / tau for k in (-3, -2, -1, 1, 2, 3)]
    assert all(o.real <= s.real + 1e-12 for o in others)
    assert all(o.real < s.real - 1e-3 for o in others[:2] + others[3:])
    assert quasi_polynomial_rightmost_root(gamma, lam, 0.0) == pytest.approx(gamma - lam)


def test_tau_star_decreases_with_lambda_and_gamma():
    lams = np.linspace(1.05, 8.0, 12)
    taus = [tau_star(1.0, lam) for lam in lams]
    assert np.all(np.diff(taus) < 0)  # so τ_m = min_l τ_l in the proof of Theorem 5
    assert tau_star(0.5, 4.0) < tau_star(0.1, 4.0)  # Remark 14


def test_tau_star_tends_to_the_linear_bound_as_gamma_vanishes():
    for lam in (0.5, 2.0, 5.0):
        assert tau_star(1e-9, lam) == pytest.approx(tau_star_linear(lam), rel=1e-7)
        assert tau_star_linear(lam) == np.pi / (2.0 * lam)
        root = quasi_polynomial_rightmost_root(0.0, lam, tau_star_linear(lam))
        assert abs(root.real) < 1e-8


def test_delay_equation_simulation_changes_behaviour_at_tau_star():
    """z = e^{γt} y with y' = -λ y(t-τ): bounded below τ*, growing above (eq. (33))."""
    gamma, lam = 0.3, 4.0
    tau_c = tau_star(gamma, lam)
    peaks = []
    for factor in (0.9, 1.1):
        tau = factor * tau_c
        steps_per_tau = 400
        h = tau / steps_per_tau
        n_steps = int(40.0 / h)
        y = np.ones(n_steps + steps_per_tau + 1)  # constant history 1 on [-τ, 0]
        for i in range(steps_per_tau, steps_per_tau + n_steps):
            y[i + 1] = y[i] - h * lam * y[i - steps_per_tau]  # explicit Euler
        t = h * (np.arange(y.size) - steps_per_tau)
        z = np.abs(np.exp(gamma * t) * y)
        peaks.append((z[t < 5.0].max(), z[t > 35.0].max()))
    (early_lo, late_lo), (early_hi, late_hi) = peaks
    assert late_lo < 0.05 * early_lo
    assert late_hi > 20.0 * early_hi


@pytest.mark.parametrize(
    ("args", "text"),
    [
        ((0.0, 2.0), "0 < γ < λ"),
        ((2.0, 2.0), "0 < γ < λ"),
        ((-0.1, 2.0), "0 < γ < λ"),
        ((np.nan, 2.0), "finite"),
    ],
)
def test_tau_star_rejects_bad_rates(args, text):
    with pytest.raises(ConfigError, match=text):
        tau_star(*args)


def test_tau_star_linear_and_root_reject_bad_input():
    with pytest.raises(ConfigError, match="> 0"):
        tau_star_linear(0.0)
    with pytest.raises(ConfigError, match=">= 0"):
        quasi_polynomial_rightmost_root(0.3, 4.0, -0.1)

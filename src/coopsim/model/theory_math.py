"""Numbers the theorems of Section III predict: Ω, the limit c, and the delay bound τ*.

Derivation of Ω (checked numerically in tests/test_theory_math.py). With
η = β e^{-γt}, (11) reads x_i = e^{(i-2)γt} q_i for i = 3..n, so along (1)

    x_i' = (i-2)γ x_i + x_{i-1} β u1/η            (i >= 4)
    x_3' = γ x_3 + (x_2 + Σ_k μ_k x_k) β u1/η      (q_2 = x_2 + Σ_k μ_k x_k)

With u1 from (6), β u1/η = β - (β/η) Σ_l b_jl (q_1j - q_1l). Dropping the consensus
terms, x̄ = [x_3..x_n] obeys x̄' = Ω x̄ + β e1 x_2 with the Ω printed in Section III:
row 0 = [γ + βμ3, βμ4, ..., βμn], diagonal γ+βμ3, 2γ, ..., (n-2)γ, subdiagonal β. The
printed matrix and (12) agree with this derivation.

Characteristic polynomial (cofactor expansion along row 0; the rest of λI - Ω is
lower bidiagonal):

    det(λI - Ω) = Π_{k=1}^{n-2} (λ - kγ) - Σ_{j=0}^{n-3} β^{j+1} μ_{j+3} Π_{k=j+2}^{n-2} (λ - kγ)

It is affine in μ and triangular (μ_{j+3} multiplies a monic polynomial of degree
n-3-j times β^{j+1}), so any eigenvalues are assignable whenever β != 0 (Remark 5);
γ != 0 is not needed for assignability, only for the controller itself.
"""

from __future__ import annotations

import functools

import numpy as np
from scipy.optimize import brentq
from scipy.special import lambertw

from coopsim.errors import AssumptionError, ConfigError

__all__ = [
    "mu_from_eigenvalues",
    "omega_matrix",
    "predicted_limit_theorem1",
    "predicted_x_limits",
    "quasi_polynomial_rightmost_root",
    "tau_star",
    "tau_star_linear",
]


def _finite(name: str, value: float) -> float:
    value = float(value)
    if not np.isfinite(value):
        raise ConfigError(name, "must be a finite number", value=value)
    return value


def _nonzero(name: str, value: float) -> float:
    value = _finite(name, value)
    if value == 0.0:
        raise ConfigError(name, "must be nonzero", value=value)
    return value


def _mu_vector(mu) -> np.ndarray:
    mu = np.asarray(mu, dtype=float)
    if mu.ndim != 1 or mu.size < 1 or not np.all(np.isfinite(mu)):
        raise ConfigError(
            "control.mu", "expected finite [μ3, ..., μn] with n >= 3", value=mu.tolist()
        )
    return mu


def omega_matrix(gamma: float, beta: float, mu) -> np.ndarray:
    """The (n-2)x(n-2) matrix Ω of Section III (after (11)); mu = [μ3, ..., μn].

    Row 0 = [γ + βμ3, βμ4, ..., βμn]; diagonal γ + βμ3, 2γ, ..., (n-2)γ; subdiagonal β.
    """
    gamma, beta, mu = _finite("control.gamma", gamma), _finite("control.beta", beta), _mu_vector(mu)
    k = mu.size
    om = np.diag(gamma * np.arange(1, k + 1, dtype=float)) + np.diag(np.full(k - 1, beta), -1)
    om[0, :] += beta * mu
    return om


def _char_poly_parts(gamma: float, beta: float, k: int) -> tuple[np.ndarray, np.ndarray]:
    """det(λI - Ω) = base - M @ mu as coefficient vectors of λ^{k-1}..λ^0 (k = n-2)."""
    base = np.atleast_1d(np.poly(gamma * np.arange(1, k + 1.0)))[1:]
    m = np.zeros((k, k))
    for j in range(k):
        pj = beta ** (j + 1) * np.atleast_1d(np.poly(gamma * np.arange(j + 2, k + 1.0)))
        m[k - len(pj) :, j] = pj
    return base, m


def mu_from_eigenvalues(gamma: float, beta: float, eigenvalues, n: int) -> np.ndarray:
    """Remark 5: μ = [μ3..μn] with det(λI - Ω) ≡ Π (λ - λ_i), i = 1..n-2.

    The identity is linear (triangular) in μ; see the module docstring. Complex
    eigenvalues must come in conjugate pairs. Whether they lie in C⁻ is the caller's
    check (Lemma 4 needs Ω Hurwitz).
    """
    gamma = _nonzero("control.gamma", gamma)
    beta = _nonzero("control.beta", beta)
    if isinstance(n, bool) or not isinstance(n, int | np.integer) or n < 3:
        raise ConfigError("n", "the chained-form order must be an integer >= 3", value=n)
    lam = np.atleast_1d(np.asarray(eigenvalues, dtype=complex))
    if lam.shape != (n - 2,) or not np.all(np.isfinite(lam)):
        raise ConfigError(
            "control.omega_eigenvalues",
            f"expected {n - 2} finite eigenvalues for n = {n}",
            value=lam.tolist(),
        )
    target = np.poly(lam)
    if np.max(np.abs(target.imag)) > 1e-9 * max(1.0, float(np.max(np.abs(target)))):
        raise ConfigError(
            "control.omega_eigenvalues",
            "complex eigenvalues must come in conjugate pairs (Ω is real)",
            value=lam.tolist(),
        )
    with np.errstate(all="raise"):
        try:
            base, m = _char_poly_parts(gamma, beta, n - 2)
            mu = np.linalg.solve(m, base - target.real[1:])
        except (FloatingPointError, OverflowError, np.linalg.LinAlgError):
            mu = None
    if mu is None or not np.isfinite(mu).all():
        raise ConfigError(
            "controller.beta",
            f"mu cannot be placed from these eigenvalues with beta = {beta:g}, gamma = "
            f"{gamma:g}: the linear system of Remark 5 (powers of beta up to beta^{n - 2}) "
            "overflows or is singular in float64",
            hint="use a beta of moderate size (the paper takes beta = 1)",
        )
    return mu


def _x_limits(q0, w, gamma, beta, mu):
    q0 = np.asarray(q0, dtype=float)
    w = np.asarray(w, dtype=float)
    mu = _mu_vector(mu)
    if q0.ndim != 2 or q0.shape[1] != mu.size + 2:
        raise ConfigError(
            "q0", f"expected initial chained states (m, {mu.size + 2})", value=q0.shape
        )
    if w.shape != (q0.shape[0],) or abs(w.sum() - 1.0) > 1e-9:
        raise ConfigError("w", f"expected ({q0.shape[0]},) weights with wᵀ1 = 1", value=w)
    om = omega_matrix(_nonzero("control.gamma", gamma), _nonzero("control.beta", beta), mu)
    eig = np.linalg.eigvals(om)
    if np.any(eig.real >= 0):
        raise AssumptionError(
            "control.mu",
            "Ω is not Hurwitz, so x_3..x_n have no limit (Lemma 4)",
            value=eig.tolist(),
            hint="choose μ with mu_from_eigenvalues and eigenvalues in C⁻",
        )
    # x_k(0) = β^{k-2} q_k(0) / η(0)^{k-2} = q_k(0) because η(0) = β, eq. (11).
    x2_0 = q0[:, 1] - q0[:, 2:] @ mu
    d2 = float(w @ x2_0)
    d = -beta * d2 * np.linalg.solve(om, np.eye(mu.size)[:, 0])
    return d2, d, mu


def predicted_x_limits(q0, w, gamma: float, beta: float, mu) -> tuple[float, np.ndarray]:
    """Lemma 4, eq. (15): (d2, [d3..dn]) with d2 = wᵀ x2(0), d_k = -β d2 [Ω⁻¹ e1]_k.

    q0 (m, n) initial chained states, w the left eigenvector of L (wᵀL = 0, wᵀ1 = 1).
    Raises AssumptionError if Ω is not Hurwitz.
    """
    d2, d, _ = _x_limits(q0, w, gamma, beta, mu)
    return d2, d


def predicted_limit_theorem1(q0, w, gamma: float, beta: float, mu) -> np.ndarray:
    """Theorem 1: the common limit c = [c1, c2, 0, ..., 0] of every agent's q.

    c1 = wᵀ(q1(0) + 1 β/γ) (eq. (9)). From Lemma 4 and (11), q2 = x2 + Σ μ_k x_k ->
    d2 + Σ μ_k d_k = d2 (1 - Σ_k β μ_k [Ω⁻¹ e1]_k), and d2 = wᵀ(q2(0) - Σ μ_k q_k(0));
    this is the printed (18), which agrees with the derivation. q_k = e^{-(k-2)γt} x_k
    -> 0 for k >= 3.
    """
    d2, d, mu = _x_limits(q0, w, gamma, beta, mu)
    q0 = np.asarray(q0, dtype=float)
    c = np.zeros(q0.shape[1])
    c[0] = float(np.asarray(w, dtype=float) @ q0[:, 0]) + beta / gamma
    c[1] = d2 + float(mu @ d)
    return c


def _check_rates(gamma: float, lam: float) -> tuple[float, float]:
    gamma, lam = _finite("control.gamma", gamma), _finite("lambda", lam)
    if not 0.0 < gamma < lam:
        raise ConfigError(
            "control.gamma",
            f"τ* of eq. (31) needs 0 < γ < λ; got γ = {gamma:g}, λ = {lam:g}",
            hint="Theorem 5 takes γ in (0, λ2(L)) so γ < λ_max; for γ = 0 use tau_star_linear",
        )
    return gamma, lam


def _crossing_residual(tau, gamma: float, lam: float):
    a = lam * np.exp(tau * gamma)
    c = gamma / a  # sqrt(a^2 - gamma^2) as a sqrt(1 - c^2): a^2 overflows for lambda ~ 1e300
    return tau * a * np.sqrt(1.0 - c * c) - np.arccos(c)


@functools.lru_cache(maxsize=4096)
def tau_star(gamma: float, lam: float) -> float:
    """Minimal positive solution τ* of eq. (31) (and (35) per eigenvalue), in seconds.

    τ* is the smallest delay at which p(s) = s - γ + λ e^{-τ(s-γ)} of (34) has a root
    s = iω. With s = iω: λe^{τγ} cos ωτ = γ and λe^{τγ} sin ωτ = ω > 0, so
    ω = sqrt(λ²e^{2τγ} - γ²) and ωτ = arccos(γ / (λe^{τγ})) (the k = 0 crossing; later
    ones have ωτ larger by 2πk). τ* is the first root of
    g(τ) = τ sqrt(λ²e^{2τγ} - γ²) - arccos(γ / (λe^{τγ})). g(0) < 0, and
    g(π/(2λ)) > 0 (Jordan's inequality), so τ* < π/(2λ) as the proof of Theorem 5 says.
    g' has the sign of λ²e^{2τγ}(1 + τγ) - 2γ², so the root is unique; a grid scan
    guards the bracket anyway before brentq. Requires 0 < γ < λ. It is the delay bound
    only under Assumption 4 (real eigenvalues); for any digraph see
    :mod:`coopsim.model.margins`, which reduces to this for real λ.
    """
    gamma, lam = _check_rates(gamma, lam)
    hi = np.pi / (2.0 * lam)
    while _crossing_residual(hi, gamma, lam) <= 0.0:  # rounding only; never loops twice
        hi *= 2.0
    grid = np.linspace(0.0, hi, 257)
    vals = _crossing_residual(grid, gamma, lam)
    i = int(np.flatnonzero(vals > 0.0)[0])
    root = brentq(
        _crossing_residual,
        grid[i - 1],
        grid[i],
        args=(gamma, lam),
        xtol=1e-15,
        rtol=4 * np.finfo(float).eps,
    )
    return float(root)


def tau_star_linear(lam_max: float) -> float:
    """π / (2 λ_max): the delay bound for x2 in Theorem 5's proof and τ* of Theorem 11."""
    lam_max = _finite("lambda_max", lam_max)
    if lam_max <= 0.0:
        raise ConfigError("lambda_max", "the largest eigenvalue of L must be > 0", value=lam_max)
    return float(np.pi / (2.0 * lam_max))


def quasi_polynomial_rightmost_root(gamma: float, lam: float, tau: float) -> complex:
    """Rightmost root of p(s) = s - γ + λ e^{-τ(s-γ)} (eq. (34)), independent of (31).

    With σ = s - γ, p = σ + λ e^{-τσ}, so τσ e^{τσ} = -λτ and τσ = W_k(-λτ). For this
    real scalar equation the principal branch W_0 gives the rightmost root
    (Shinozaki & Mori 2006), so s = γ + W_0(-λτ)/τ; for τ = 0, s = γ - λ.
    Complex λ (digraphs outside Assumption 4): :func:`coopsim.model.margins.rightmost_root`,
    which scans the branches, and :func:`coopsim.model.margins.continuous_margin`, the
    first crossing that generalises τ* of (31).
    """
    gamma, lam, tau = _finite("gamma", gamma), _finite("lambda", lam), _finite("tau", tau)
    if tau < 0.0:
        raise ConfigError("tau", "the delay must be >= 0", value=tau)
    if tau == 0.0:
        return complex(gamma - lam)
    return complex(gamma + lambertw(-lam * tau, 0) / tau)

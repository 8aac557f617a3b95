"""The backstepping transformation (36)-(42) and its special form (43)."""

from __future__ import annotations

import numpy as np
import pytest
import sympy as sp

from coopsim.control.backstepping import Backstepping, symbolic
from coopsim.errors import ConfigError


def _chained_rhs(q: np.ndarray, u1: np.ndarray, u2: np.ndarray) -> np.ndarray:
    """System (1) for m agents (written inline: independent of coopsim.model.chained)."""
    out = np.empty_like(q)
    out[:, 0] = u1
    out[:, 1] = u2
    out[:, 2:] = q[:, 1:-1] * u1[:, None]
    return out


class _Signal:
    """w(t) = a + b sin(c t) and its exact derivatives."""

    def __init__(self, a: float, b: float, c: float):
        self.a, self.b, self.c = a, b, c

    def derivs(self, t: float, k: int) -> np.ndarray:
        out = [self.b * self.c**j * np.sin(self.c * t + j * np.pi / 2) for j in range(k + 1)]
        out[0] += self.a
        return np.array(out)


def _path(q0, qd0, u1, u2, w1: _Signal, w2: _Signal, t0: float, offsets, sub: int = 8):
    """q(t0 + s) and q^d(t0 + s) for each offset s, by RK4 of (1) and (3) from t0."""
    m, n = q0.shape

    def rhs(t, y):
        q, qd = y[: m * n].reshape(m, n), y[m * n :]
        a, b = w1.derivs(t, 0)[0], w2.derivs(t, 0)[0]
        dqd = np.concatenate([[a, b], qd[1:-1] * a])  # system (3)
        return np.concatenate([_chained_rhs(q, u1, u2).ravel(), dqd])

    out = {}
    for s in offsets:
        y, t = np.concatenate([q0.ravel(), qd0]), t0
        h = s / sub
        for _ in range(sub if s else 0):
            k1 = rhs(t, y)
            k2 = rhs(t + h / 2, y + h / 2 * k1)
            k3 = rhs(t + h / 2, y + h / 2 * k2)
            k4 = rhs(t + h, y + h * k3)
            y, t = y + h / 6 * (k1 + 2 * k2 + 2 * k3 + k4), t + h
        out[s] = (y[: m * n].reshape(m, n), y[m * n :])
    return out


def test_n3_phi2_and_e3_are_the_printed_ones():
    s = symbolic(3)
    z3, w1, a3 = s.z[2], s.w[0], s.alpha[0]
    assert sp.expand(s.phi[2] - (-a3 * w1 * z3)) == 0  # (37) with n = 3
    assert s.phi[3] == 0 and s.phi[1] == 0  # (36), (41)
    assert s.e[3] == s.q[1]  # e_3 = q_2


def test_n4_phi2_matches_a_hand_derivation():
    # phi_3 = -a4 w^3 z4; phi_2 = -a3 w^3 z3 - z4 + (1/w)(dphi_3/dw w' + dphi_3/dz4 F_4),
    # F_4 = w (z3 - a4 w^3 z4)  =>  the polynomial below.
    s = symbolic(4)
    _, _, z3, z4 = s.z
    w, w_dot = s.w[0], s.w[1]
    a3, a4 = s.alpha
    hand = -a3 * w**3 * z3 - z4 - 3 * a4 * w * w_dot * z4 - a4 * w**3 * (z3 - a4 * w**3 * z4)
    assert sp.expand(s.phi[2] - hand) == 0
    assert sp.expand(s.e[3] - (s.q[1] + a4 * w**3 * s.q[2])) == 0


@pytest.mark.parametrize("n", [3, 4, 5, 6])
def test_every_phi_is_a_polynomial(n):
    s = symbolic(n)
    for i in range(2, n):
        phi = s.phi[i]
        assert sp.denom(sp.together(phi)) == 1, (i, phi)
        assert phi.is_polynomial(*s.z, *s.w, *s.alpha)
    used = set().union(*(s.phi[i].free_symbols for i in range(2, n)))
    assert set(s.w[: n - 2]) & used == set(s.w[: n - 2])  # phi_2 needs w1^[0..n-3] ...
    assert s.w[n - 2] not in used  # ... and not w1^[n-2]
    assert s.w[n - 2] in s.comp_free.free_symbols  # which u2 needs (A)


@pytest.mark.parametrize("n", [3, 4, 5])
def test_special_form_43_matches_the_derivative_of_z_along_the_flow(n):
    """z(t) from the definitions along a true path of (1) and (3), differentiated numerically,
    equals the right side of (43).

    The 5-point central difference has truncation error h^4/30 |z^(5)| and round-off about
    1.5 eps |z| / h. With h = 1e-3 and rates of order 1-10 here, both are below 1e-9 of the
    scale of z and z'; RK4 with step h/8 adds O((h/8)^5) per step. The tolerance 1e-8 of the
    scale leaves room for that and is far below the O(1) mismatch of a wrong formula (checked
    by the negative controls at the end).
    """
    rng = np.random.default_rng(100 + n)
    m = 4
    bs = Backstepping(n, rng.uniform(0.5, 1.5, n - 2))
    w1 = _Signal(0.8, 0.3, 1.3)
    w2 = _Signal(0.2, 0.5, 0.7)
    q0 = rng.uniform(-1, 1, (m, n))
    qd0 = rng.uniform(-1, 1, n)
    u1 = rng.uniform(-1, 1, m)
    u2 = rng.uniform(-1, 1, m)
    t0, h = 0.4, 1e-3
    path = _path(q0, qd0, u1, u2, w1, w2, t0, [-2 * h, -h, 0.0, h, 2 * h])

    def z_at(s):
        q, qd = path[s]
        return bs.z(q, qd, w1.derivs(t0 + s, n - 2))

    fd = (-z_at(2 * h) + 8 * z_at(h) - 8 * z_at(-h) + z_at(-2 * h)) / (12 * h)
    w = w1.derivs(t0, n - 2)
    z = bs.z(q0, qd0, w)
    e = bs.e(q0, z, w)
    rhs = bs.z_dot_special_form(z, e, w, u1, u2, w2.derivs(t0, 0)[0])
    scale = 1.0 + np.abs(rhs).max() + np.abs(z).max()
    err = np.abs(fd - rhs).max()
    assert err < 1e-8 * scale, (err, scale)

    # negative controls: the check sees a missing (u1 - w1) e term and a wrong alpha
    e_wrong = np.zeros_like(e)
    rhs_no_e = bs.z_dot_special_form(z, e_wrong, w, u1, u2, w2.derivs(t0, 0)[0])
    assert np.abs(fd - rhs_no_e).max() > 1e-3 * scale
    other = Backstepping(n, bs.alpha * 1.1)
    rhs_alpha = other.z_dot_special_form(other.z(q0, qd0, w), e, w, u1, u2, w2.derivs(t0, 0)[0])
    assert np.abs(fd - rhs_alpha).max() > 1e-4 * scale


@pytest.mark.parametrize("n", [3, 5])
def test_terms_agrees_with_the_separate_maps(n):
    rng = np.random.default_rng(7)
    bs = Backstepping(n, rng.uniform(0.5, 2, n - 2))
    q, qd, w = rng.normal(size=(5, n)), rng.normal(size=n), rng.normal(size=n - 1)
    du = rng.normal(size=5)
    z, a, b = bs.terms(q, qd, w)
    e = bs.e(q, z, w)
    np.testing.assert_allclose(z, bs.z(q, qd, w), rtol=1e-13, atol=1e-13)
    np.testing.assert_allclose(a + du * b, bs.u2_compensation(z, e, w, du), rtol=1e-12)
    np.testing.assert_allclose(z[:, 0], q[:, 0] - qd[0])  # phi_1 = 0
    np.testing.assert_allclose(z[:, -1], q[:, -1] - qd[-1])  # phi_n = 0
    # one agent at a time gives the same rows (vectorised over agents)
    np.testing.assert_allclose(bs.z(q[2:3], qd, w), z[2:3], rtol=1e-13, atol=1e-13)


@pytest.mark.parametrize(
    ("n", "alpha"),
    [(3, [-1.0]), (3, [0.0]), (4, [1.0]), (4, [1.0, float("nan")]), (3, "fast"), (3, [1, 2])],
)
def test_bad_alpha_is_a_config_error(n, alpha):
    with pytest.raises(ConfigError, match=r"controller\.alpha"):
        Backstepping(n, alpha)


@pytest.mark.parametrize("n", [2, 0, 3.0, True])
def test_bad_n_is_a_config_error(n):
    with pytest.raises(ConfigError, match=">= 3"):
        Backstepping(n, 1.0)


def test_scalar_alpha_is_broadcast():
    assert Backstepping(5, 0.7).alpha.tolist() == [0.7, 0.7, 0.7]

"""Delay margins on any digraph (coopsim.model.margins) against independent computations:
eq. (31) for real eigenvalues, the Lambert W rightmost root with its branches scanned, a
spectral (Chebyshev collocation) discretisation of the delay equation, and the roots of
the sampled loop's characteristic polynomial from the companion matrix."""

from __future__ import annotations

import math

import numpy as np
import pytest
from scipy.special import lambertw

from coopsim.errors import ConfigError
from coopsim.model.graphs import Digraph
from coopsim.model.margins import (
    consensus_eigenvalues,
    continuous_margin,
    delay_margin,
    rightmost_root,
    roots_inside,
    sampled_margin_steps,
    sampled_spectral_radius,
)
from coopsim.model.theory_math import tau_star

RING6 = consensus_eigenvalues(Digraph.cycle(6, True).laplacian())
COMPLEX = [
    0.5 + 0.8660254j,  # directed 6-ring, the worst mode
    0.5 - 0.8660254j,
    1.0 + 1.0j,  # directed 4-ring
    0.69098301 + 0.95105652j,  # directed 5-ring
    2.0 - 0.3j,
    0.4 + 3.0j,  # nearly imaginary: a small margin
]


def _chebyshev_rightmost(lam: complex, tau: float, shift: float, n: int = 48) -> complex:
    """Rightmost eigenvalue of the infinitesimal generator of y' = -lambda y(t - tau),
    collocated on n + 1 Chebyshev points of [-tau, 0] (Breda, Maset, Vermiglio), moved by
    the shift: an approximation of p(s) = s - g + lambda e^{-tau (s - g)}'s rightmost root
    independent of Lambert W."""
    x = np.cos(np.pi * np.arange(n + 1) / n)  # 1 .. -1
    c = np.r_[2.0, np.ones(n - 1), 2.0] * (-1.0) ** np.arange(n + 1)
    dx = x[:, None] - x[None, :]
    d = np.outer(c, 1 / c) / (dx + np.eye(n + 1))
    d -= np.diag(d.sum(axis=1))
    a = (2.0 / tau) * d.astype(complex)  # d/dtheta on theta = tau (x - 1) / 2
    a[0, :] = 0.0
    a[0, -1] = -lam  # at theta = 0: y'(0) = -lambda y(-tau)
    ev = np.linalg.eigvals(a)
    ev = ev[np.abs(ev) < 0.5 * n / tau]  # the well-resolved part of the spectrum
    return complex(ev[np.argmax(ev.real)] + shift)


# --------------------------------------------------------------------- continuous time
@pytest.mark.parametrize(("gamma", "lam"), [(0.3, 3.618), (0.3, 4.0), (0.1, 1.0), (0.5, 0.6)])
def test_real_eigenvalues_give_tau_star_of_31(gamma, lam):
    tau, omega = continuous_margin(lam, gamma)
    assert tau == pytest.approx(tau_star(gamma, lam), rel=1e-12)
    a = lam * math.exp(gamma * tau)
    assert abs(omega) == pytest.approx(math.sqrt(a * a - gamma * gamma), rel=1e-12)


@pytest.mark.parametrize("lam", [2.0, *COMPLEX])
def test_without_shift_the_margin_is_closed_form(lam):
    tau, omega = continuous_margin(lam, 0.0)
    assert tau == pytest.approx((math.pi / 2 - abs(np.angle(lam))) / abs(lam), rel=1e-14)
    assert abs(omega) == pytest.approx(abs(lam))
    # the root i omega solves the mode's equation
    assert abs(1j * omega + lam * np.exp(-1j * omega * tau)) < 1e-12


@pytest.mark.parametrize("gamma", [0.0, 0.3])
@pytest.mark.parametrize("lam", COMPLEX)
def test_the_margin_is_where_the_rightmost_root_crosses(lam, gamma):
    if lam.real <= gamma:
        pytest.skip("unstable without delay")
    tau, omega = continuous_margin(lam, gamma)
    assert (
        rightmost_root(lam, 0.999 * tau, gamma).real
        < 0
        < rightmost_root(lam, 1.001 * tau, gamma).real
    )
    s = rightmost_root(lam, tau, gamma)
    assert abs(s.real) < 1e-9 and s.imag == pytest.approx(omega, rel=1e-9)
    for t in np.linspace(0.0, 0.99 * tau, 20):  # first crossing: stable all the way up
        assert rightmost_root(lam, t, gamma).real < 0


def test_the_branch_scan_holds_the_rightmost_root():
    """Over a grid of complex eigenvalues and delays, no branch beyond the scanned -K..K
    (K = 6) is further right, and the root found solves the mode's equation."""
    rng = np.random.default_rng(4)
    for _ in range(200):
        lam = complex(rng.uniform(0.05, 4.0), rng.uniform(-4.0, 4.0))
        tau = rng.uniform(0.01, 2.0)
        s = rightmost_root(lam, tau)
        wide = max((lambertw(-lam * tau, k) / tau for k in range(-40, 41)), key=lambda z: z.real)
        assert s.real >= wide.real - 1e-12
        assert abs(s + lam * np.exp(-tau * s)) < 1e-9 * max(1.0, abs(lam))


@pytest.mark.parametrize("gamma", [0.0, 0.3])
@pytest.mark.parametrize("lam", [3.618, *COMPLEX[:4]])
def test_rightmost_root_against_a_spectral_method(lam, gamma):
    tau = 0.9 * continuous_margin(lam, gamma)[0]
    lw = rightmost_root(lam, tau, gamma)
    sp = _chebyshev_rightmost(lam, tau, gamma)
    # a real lambda's roots come in conjugate pairs, equally rightmost: either one
    gap = abs(lw - sp) if isinstance(lam, complex) else min(abs(lw - sp), abs(lw - sp.conjugate()))
    assert gap < 1e-6 * max(1.0, abs(lw)), (lw, sp)


# --------------------------------------------------------------------- sampled data
CASES = [(z, g, dt) for z in (3.618, *COMPLEX[:5]) for g in (0.0, 0.3) for dt in (0.01, 0.02)]


@pytest.mark.parametrize(("lam", "gamma", "dt"), CASES)
def test_sampled_margin_against_the_companion_roots(lam, gamma, dt):
    if lam.real <= gamma if isinstance(lam, complex) else lam <= gamma:
        pytest.skip("unstable without delay")
    c, rho = lam * dt, math.exp(-gamma * dt)
    tau_c = continuous_margin(lam, gamma)[0]
    steps = sampled_margin_steps(c, rho, 2 * math.ceil(tau_c / dt) + 8)
    n, delta = int(steps), steps - int(steps)
    first = math.ceil(steps)
    # whole steps (the simulator): stable below, unstable from ``first``
    for k in range(0, first):
        assert sampled_spectral_radius(c, k) < rho
    assert sampled_spectral_radius(c, first) > rho
    # inside the step: the fractional-delay loop (c) touches |z| = rho at N + delta
    assert sampled_spectral_radius(c, n, delta) == pytest.approx(rho, abs=1e-9)
    # the zero-order hold acts as about half a step of delay
    assert abs(tau_c - steps * dt - dt / 2) < 0.1 * dt


@pytest.mark.parametrize(("lam", "gamma"), [(3.618, 0.3), (0.5 + 0.8660254j, 0.3), (1 + 1j, 0.0)])
def test_the_window_scan_equals_the_full_scan(lam, gamma):
    dt = 0.004
    c, rho = lam * dt, math.exp(-gamma * dt)
    expect = continuous_margin(lam, gamma)[0] / dt - 0.5
    assert expect > 16  # the window is used
    cap = 2 * math.ceil(expect) + 8
    assert sampled_margin_steps(c, rho, cap, expect=expect) == sampled_margin_steps(c, rho, cap)
    n = math.floor(expect) - 3
    assert roots_inside(c, rho, n) == n + 1  # stable there: every root inside
    assert roots_inside(c, rho, n + 8) < n + 9  # one step beyond: a root outside


def test_the_time_scale_stretches_the_margin():
    a = delay_margin(RING6, shift=0.3, dt=0.02, time_scale=2.0)
    b = delay_margin(RING6, shift=0.3, dt=0.01)
    assert a.continuous == pytest.approx(2 * b.continuous, rel=1e-12)
    assert a.sampled == pytest.approx(2 * b.sampled, rel=1e-12)  # same c, rho and steps


def test_the_loop_margin_is_the_worst_mode():
    dm = delay_margin(RING6, shift=0.3, dt=0.01)
    assert dm.eigenvalue.real == pytest.approx(0.5) and abs(dm.eigenvalue.imag) == pytest.approx(
        math.sqrt(3) / 2
    )
    assert dm.continuous == pytest.approx(min(continuous_margin(z, 0.3)[0] for z in RING6))
    assert dm.first_unstable_steps == 23 and 0.22 < dm.sampled < 0.23
    # the real eigenvalue 2 gives eq. (31)'s 0.607 s: what tau* quotes for this graph
    assert tau_star(0.3, 2.0) == pytest.approx(0.6071, abs=1e-4)


# --------------------------------------------------------------------- bad input
@pytest.mark.parametrize(
    ("call", "field", "text"),
    [
        (lambda: continuous_margin(0.2 + 1j, 0.3), "lambda", "unstable without delay"),
        (lambda: continuous_margin(complex("nan"), 0.3), "lambda", "finite"),
        (lambda: continuous_margin(1.0, -0.1), "gamma", ">= 0"),
        (lambda: rightmost_root(1.0, -0.1), "tau", ">= 0"),
        (lambda: delay_margin(RING6, shift=0.3, dt=0.0), "control_step", "> 0"),
        (lambda: delay_margin(RING6, shift=0.3, dt=0.01, time_scale=0.5), "physics.time_scale", ""),
        (lambda: delay_margin([], shift=0.3, dt=0.01), "graph", "no nonzero"),
        (
            lambda: consensus_eigenvalues(Digraph.from_edges(3, [(0, 1)]).laplacian()),
            "graph",
            "no spanning tree",
        ),
        (lambda: sampled_margin_steps(0.1, 1.5, 10), "rho", "0 < rho <= 1"),
    ],
)
def test_bad_input_is_a_config_error(call, field, text):
    with pytest.raises(ConfigError) as err:
        call()
    assert err.value.field == field and text in str(err.value)


def test_a_sampled_loop_unstable_without_delay_has_margin_zero():
    assert sampled_margin_steps(2.5, 1.0, 10) == 0.0  # |1 - c| >= 1: dt too coarse


def test_sampled_margin_on_random_modes():
    """Random complex eigenvalues, shifts and steps: the whole-step delay predicted first
    unstable is, and the one before it is not (companion-matrix roots)."""
    rng = np.random.default_rng(7)
    for _ in range(40):
        gamma = rng.choice([0.0, 0.3])
        lam = complex(rng.uniform(gamma + 0.05, 5.0), rng.uniform(-3.0, 3.0))
        dt = rng.choice([0.005, 0.01, 0.02, 0.05])
        c, rho = lam * dt, math.exp(-gamma * dt)
        if abs(1 - c) >= rho:
            continue
        expect = continuous_margin(lam, gamma)[0] / dt - 0.5
        steps = sampled_margin_steps(c, rho, 2 * math.ceil(expect) + 16, expect=expect)
        first = math.ceil(steps)
        assert sampled_spectral_radius(c, first) > rho, (lam, gamma, dt)
        if first > 0:
            assert sampled_spectral_radius(c, first - 1) < rho, (lam, gamma, dt)

"""Delay margins of the delayed consensus loops on any digraph, per Laplacian eigenvalue
(complex ones included), in continuous time and for the sampled-data loop the simulator
runs. numpy/scipy only.

**The decoupled modes.** With one delay tau on every link the relative terms of (29)-(30)
and (54)-(55) give, per Laplacian eigenvalue lambda != 0 of the (augmented) graph
(Jordan blocks do not move the roots),

    y' = -lambda y(t - tau)                                              (a)

for y a mode of q1 and x2 (Problem 1) or of z1 and z2 (Problem 2). Problem 2 needs every
root of (a) in Re < 0. Problem 1 needs more: Lemma 4 asks e^{gamma t} L q1 -> 0, so the q1
modes must decay faster than e^{-gamma t}: z = e^{gamma t} y, whose quasi-polynomial is
(34), p(s) = s - gamma + lambda e^{-tau (s - gamma)}, must be stable. That is the root
condition on (a) shifted to Re < -gamma, stricter than the x2 one (roots of (a) move
continuously in tau from the left, so they meet Re = -gamma before Re = 0).

**Continuous margin** (shift g = gamma for Problem 1, 0 for Problem 2). A root of (a) on
Re = -g: s = -g + i omega, lambda e^{g tau} e^{-i omega tau} = g - i omega. Write
lambda = |lambda| e^{i phi}, |phi| < pi/2. The modulus gives omega = +-W with
W(tau) = sqrt(|lambda|^2 e^{2 g tau} - g^2); the phase, for omega = +W and -W,

    W tau = arccos(g / (|lambda| e^{g tau})) + phi + 2 pi k,     omega = +W
    W tau = arccos(g / (|lambda| e^{g tau})) - phi + 2 pi k,     omega = -W.

The first crossing is k = 0 on the branch with -|phi|: omega = -sign(Im lambda) W, at the
root tau_l of G(tau) = W tau - arccos(g / (|lambda| e^{g tau})) + |phi|. G(0) < 0 exactly
when Re lambda > g (stable without delay) and G' has the sign of
|lambda|^2 e^{2 g tau} (1 + g tau) - 2 g^2, increasing in tau, so the root is unique. For
real lambda this is eq. (31)/(35); for g = 0 it is tau_l = (pi/2 - |phi|)/|lambda|, which
is pi/(2 lambda) for real lambda (Theorem 11). The loop's margin is min_l tau_l. Before
any crossing every root is left of Re = -g (at tau = 0 there is one, -lambda; the others
come in from Re = -inf), so the first crossing is a loss of stability, whatever its
direction afterwards. :func:`rightmost_root` checks it independently: tau s e^{tau s} =
-lambda tau gives s = W_k(-lambda tau)/tau, and for a complex argument the rightmost root
is not always on the principal branch, so the branches -K..K are scanned.

**Sampled-data margin.** The simulator samples at dt, holds the command over the step
(zero-order hold) and delays messages by whole ticks N (sim/comms.py: r = L y(k - N)).
q1 obeys q1' = u1 exactly inside a step (chained plant: RK4 is exact for it; robots:
q1 = -theta and the exact arc turns theta by v2 dt = -u1 dt), and the eta feedforward is
applied as its exact average over the step (control/sigma.py), so the q1 modes are exactly

    y(k+1) = y(k) - c y(k - N),   c = lambda dt,     z^{N+1} - z^N + c = 0    (b)

with the stability region |z| < rho = e^{-g dt} (the shift above, sampled). The z1 modes of
Problem 2 obey (b) exactly as well (z1 = q1 - q1^d and the reference's part is common to
every agent); z2 and x2 obey it up to O(dt^2) per step (their compensation terms are held
over the step). To say where, inside a step, the boundary falls, (b) is embedded in the
family of a continuous delay tau = (N + delta) dt, 0 <= delta < 1, acting on the held
signal (the modified z-transform of the same hold):

    y(k+1) = y(k) - c ((1 - delta) y(k - N) + delta y(k - N - 1))
    P(z) = z^{N+1} (z - 1) + c ((1 - delta) z + delta)                          (c)

which is (b) at delta = 0 and moves continuously in tau. Its first crossing of |z| = rho,
tau_s, is the sampled margin: the simulator, whose delays are whole steps, is stable at
N dt < tau_s and unstable from N dt >= tau_s. On z = rho e^{i theta}, P = 0 solves for
delta = z^{N+1}/c - z/(1 - z), which must be real in [0, 1): for each interval N the
crossings are the zeros of Im(delta(theta)) (found on a grid fine enough for both terms,
refined by brentq) with Re(delta) in [0, 1); the first N that has one, and its smallest
delta, give tau_s = (N + delta) dt. The hold acts as about dt/2 of extra delay, so
tau_s ~ tau_c - dt/2.

**Time scale.** With ``physics.time_scale`` kappa the controller's clock runs at 1/kappa:
a tick is dt/kappa of controller time and a physical delay tau is tau/kappa of it, so the
margins in physical seconds are kappa tau_c and (N + delta) dt with c = lambda dt/kappa,
rho = e^{-g dt/kappa}.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from functools import lru_cache

import numpy as np
from scipy.optimize import brentq
from scipy.special import lambertw

from coopsim.errors import ConfigError

__all__ = [
    "DelayMargin",
    "consensus_eigenvalues",
    "continuous_margin",
    "delay_margin",
    "rightmost_root",
    "roots_inside",
    "sampled_margin_steps",
    "sampled_spectral_radius",
]

BRANCHES = 6  # Lambert W branches -K..K scanned for the rightmost root


def _finite(field: str, value, *, complex_ok: bool = False):
    v = complex(value) if complex_ok else float(value)
    if not (np.isfinite(v.real) and np.isfinite(v.imag) if complex_ok else np.isfinite(v)):
        raise ConfigError(field, "must be a finite number", value=value)
    return v


def _rates(lam, gamma) -> tuple[complex, float]:
    lam = _finite("lambda", lam, complex_ok=True)
    gamma = _finite("gamma", gamma)
    if gamma < 0:
        raise ConfigError("gamma", "the shift of the stability region must be >= 0", value=gamma)
    if lam.real <= gamma:
        raise ConfigError(
            "lambda",
            f"the mode is unstable without delay: Re lambda = {lam.real:.6g} <= shift {gamma:.6g}",
            value=[lam.real, lam.imag],
            hint="Problem 1 needs gamma < Re lambda2(L); Problem 2 a spanning tree",
        )
    return lam, gamma


# --------------------------------------------------------------------- continuous time


def _crossing_residual(tau, r: float, phi: float, g: float):
    a = r * np.exp(g * tau)
    c = g / a  # sqrt(a^2 - g^2) as a sqrt(1 - c^2): a^2 overflows for |lambda| ~ 1e300
    return tau * a * np.sqrt(1.0 - c * c) - np.arccos(c) + phi


def continuous_margin(lam, gamma: float = 0.0) -> tuple[float, float]:
    """(tau_l, omega): the first delay (s) at which a root of y' = -lambda y(t - tau) reaches
    Re s = -gamma, and the crossing frequency (rad/s, signed: s = -gamma + i omega).

    lambda complex with Re lambda > gamma >= 0 (else ConfigError: unstable at tau = 0).
    Module docstring: G(tau) = W tau - arccos(gamma / (|lambda| e^{gamma tau})) + |phi|.
    """
    lam, g = _rates(lam, gamma)
    r, phi = abs(lam), abs(math.atan2(lam.imag, lam.real))
    sign = -1.0 if lam.imag > 0 else 1.0
    if g == 0.0:
        return (math.pi / 2 - phi) / r, sign * r
    hi = math.pi / (2.0 * r)
    while _crossing_residual(hi, r, phi, g) <= 0.0:  # G -> inf: a few doublings at most
        hi *= 2.0
    grid = np.linspace(0.0, hi, 257)
    i = int(np.flatnonzero(_crossing_residual(grid, r, phi, g) > 0.0)[0])
    tau = brentq(
        _crossing_residual,
        grid[i - 1],
        grid[i],
        args=(r, phi, g),
        xtol=1e-15,
        rtol=4 * np.finfo(float).eps,
    )
    a = r * math.exp(g * tau)
    return float(tau), sign * a * math.sqrt(1.0 - (g / a) ** 2)


def rightmost_root(lam, tau: float, gamma: float = 0.0, branches: int = BRANCHES) -> complex:
    """Rightmost root of p(s) = s - gamma + lambda e^{-tau (s - gamma)} (eq. 34 for complex
    lambda): s = gamma + W_k(-lambda tau)/tau over the branches k = -K..K; s = gamma - lambda
    at tau = 0. Re s < 0 is the stability of the mode (module docstring)."""
    lam = _finite("lambda", lam, complex_ok=True)
    gamma, tau = _finite("gamma", gamma), _finite("tau", tau)
    if tau < 0:
        raise ConfigError("tau", "the delay must be >= 0", value=tau)
    if tau == 0.0:
        return complex(gamma - lam)
    roots = [gamma + complex(lambertw(-lam * tau, k)) / tau for k in range(-branches, branches + 1)]
    return max(roots, key=lambda s: s.real)


# --------------------------------------------------------------------- sampled data


def sampled_spectral_radius(c, steps: int, delta: float = 0.0) -> float:
    """max |z| over the roots of (c): z^{N+1}(z - 1) + c((1 - delta) z + delta), N = steps.

    The direct check of :func:`sampled_margin_steps` (companion-matrix eigenvalues;
    O(N^3), for tests and small N)."""
    c = complex(c)
    p = np.zeros(steps + 3, dtype=complex)
    p[0], p[1] = 1.0, -1.0
    p[-2] += c * (1.0 - delta)
    p[-1] += c * delta
    return float(np.abs(np.roots(p)).max())


def _theta_grid(n: int, rho: float, f_mag: float) -> np.ndarray:
    """theta in (0, pi] where a crossing can be: |delta| < 1 needs |z/(1 - z)| <= |F| + 1,
    which leaves out an arc round 0 when |F| is small. Uniform at 1/16 of the period
    2 pi/(N+1) of F = z^{N+1}/c, plus geometric from the arc's end (relative steps of 2 %):
    z/(1 - z) turns on the scale max(theta, 1 - rho) there."""
    cmax = (1.0 + rho * rho - (rho / (f_mag + 1.0)) ** 2) / (2.0 * rho)
    t0 = math.acos(cmax) if cmax < 1.0 else 0.0
    lo = max(t0, 1e-9)
    step = min(2 * math.pi / (16 * (n + 2)), 0.01)
    uni = np.linspace(lo, math.pi, max(16, math.ceil((math.pi - lo) / step)) + 1)
    geo = np.geomspace(lo, math.pi, max(64, math.ceil(math.log(math.pi / lo) / 0.02)))
    return np.unique(np.concatenate([uni, geo]))


def _crossings(n: int, c: complex, rho: float) -> float | None:
    """Smallest delta in [0, 1) at which (c) with N = n has a root on |z| = rho, or None."""
    cc = complex(c)
    f_mag = rho ** (n + 1) / abs(cc)
    half = _theta_grid(n, rho, f_mag)
    best = None
    for th in (half, -half[::-1]):
        z = rho * np.exp(1j * th)
        d = z ** (n + 1) / cc - z / (1.0 - z)
        im, re = d.imag, d.real
        k = np.flatnonzero(np.sign(im[:-1]) * np.sign(im[1:]) <= 0)
        for i in k:
            w = abs(im[i]) / max(abs(im[i]) + abs(im[i + 1]), 1e-300)
            guess = re[i] + w * (re[i + 1] - re[i])
            if not -0.5 <= guess <= 1.5:  # Re(delta) far outside [0, 1): no crossing here
                continue
            a, b = th[i], th[i + 1]

            def f(t):
                zz = rho * np.exp(1j * t)
                return (zz ** (n + 1) / cc - zz / (1.0 - zz)).imag

            t = a if f(a) == 0.0 else (b if f(b) == 0.0 else brentq(f, a, b, xtol=1e-14))
            zz = rho * np.exp(1j * t)
            dl = zz ** (n + 1) / cc - zz / (1.0 - zz)
            delta = float(dl.real)
            if not -1e-12 <= delta < 1.0:
                continue
            delta = max(delta, 0.0)
            res = zz ** (n + 1) * (zz - 1.0) + cc * ((1.0 - delta) * zz + delta)
            if abs(res) > 1e-8 * (abs(zz) ** (n + 2) + abs(cc) + 1.0):  # a pole, not a root
                continue
            best = delta if best is None else min(best, delta)
    return best


def roots_inside(c, rho: float, steps: int) -> int:
    """How many roots of (b), z^N (z - 1) + c with N = steps, lie in |z| < rho: the winding
    number of that polynomial round the circle (argument principle), sampled finely enough
    that the phase moves by less than pi/3 between samples (else a ValueError)."""
    c, n = complex(c), int(steps)
    step = min(2 * math.pi / (16 * (n + 2)), 0.01)
    uni = np.linspace(0.0, math.pi, math.ceil(math.pi / step) + 1)
    lo = max(abs(c) / 64, 1e-9)
    half = np.unique(np.concatenate([uni, np.geomspace(lo, math.pi, 1024)]))
    for _ in range(5):
        th = np.concatenate([-half[:0:-1], half])  # -pi..pi
        z = rho * np.exp(1j * th)
        q = z**n * (z - 1.0) + c
        d = np.angle(q[1:] / q[:-1])
        if np.abs(d).max() < math.pi / 3:
            return round(float(d.sum() + np.angle(q[0] / q[-1])) / (2 * math.pi))
        half = np.unique(np.concatenate([half, 0.5 * (half[1:] + half[:-1])]))
    raise ValueError(f"the winding number of (b) at N = {n} did not resolve")


def sampled_margin_steps(c, rho: float, max_steps: int, *, expect: float | None = None):
    """N + delta: the first delay, in control steps, at which (c) has a root on |z| = rho
    (the sampled loop y(k+1) = y(k) - c y(k - N), stability region |z| < rho); 0.0 if it
    is unstable without delay (|1 - c| >= rho); None if no crossing up to ``max_steps``.

    The intervals N are scanned from 0, or, given ``expect`` (the crossing expected, in
    steps) beyond 16, from a few steps below it once :func:`roots_inside` shows the loop
    stable there: crossings of these loops are destabilising (for the continuous equation
    ds/dtau = -s^2 / (1 + tau s) has Re > 0 on the axis), so no root left and came back
    before; tests/test_margins.py checks the window against the full scan."""
    c = _finite("c", c, complex_ok=True)
    rho = _finite("rho", rho)
    if not 0.0 < rho <= 1.0 or c == 0:
        raise ConfigError("rho", "expected 0 < rho <= 1 and c != 0", value=[rho, c])
    if abs(1.0 - c) >= rho:
        return 0.0
    start = 0
    if expect is not None and expect > 16:
        start = min(int(max_steps), max(0, math.floor(0.95 * expect) - 4))
        if roots_inside(c, rho, start) != start + 1:
            start = 0
    for n in range(start, int(max_steps) + 1):
        delta = _crossings(n, c, rho)
        if delta is not None:
            return n + delta
    return None


# --------------------------------------------------------------------- the loop


def consensus_eigenvalues(laplacian, tol: float = 1e-9) -> np.ndarray:
    """The eigenvalues of L (complex) but its one zero: the modes a delay can destabilise.

    Raises ConfigError when 0 is repeated (no spanning tree: no consensus at any delay)."""
    lap = np.asarray(laplacian, dtype=float)
    if lap.ndim != 2 or lap.shape[0] != lap.shape[1] or not np.all(np.isfinite(lap)):
        raise ConfigError("graph", "expected a finite square Laplacian", value=np.shape(lap))
    lam = np.linalg.eigvals(lap).astype(complex)
    rest = np.delete(lam, np.argmin(np.abs(lam)))
    scale = tol * max(1.0, float(np.abs(lam).max()))
    if rest.size and np.min(np.abs(rest)) <= scale:
        raise ConfigError(
            "graph",
            "0 is a repeated eigenvalue of L: the graph has no spanning tree",
            hint="add edges so one agent reaches every other (Assumption 1)",
        )
    return rest


@dataclass(frozen=True)
class DelayMargin:
    """The delay margin of a loop, in physical seconds (module docstring).

    continuous  min over modes of the continuous-time first crossing, kappa tau_l
    sampled     the sampled-data loop's first crossing (N + delta) dt, or None
    first_unstable_steps  the smallest whole-step delay N at which the sampled loop is
                unstable (ceil of sampled/dt), or None
    eigenvalue  the mode that sets ``continuous``; ``sampled_eigenvalue`` sets ``sampled``
    omega       the crossing frequency of ``eigenvalue`` in controller time, rad/s
    """

    continuous: float
    sampled: float | None
    first_unstable_steps: int | None
    dt: float
    shift: float
    time_scale: float
    eigenvalue: complex
    omega: float
    sampled_eigenvalue: complex | None


def delay_margin(
    eigenvalues, *, shift: float, dt: float, time_scale: float = 1.0, sampled: bool = True
) -> DelayMargin:
    """The loop's margin over the modes ``eigenvalues`` (L's nonzero eigenvalues, see
    :func:`consensus_eigenvalues`): shift = gamma for Problem 1's q1 modes, 0 for Problem 2.

    Raises ConfigError for a mode unstable without delay (Re lambda <= shift), bad dt or
    time_scale. ``sampled=False`` skips the sampled-data margin (None)."""
    dt, kappa = _finite("control_step", dt), _finite("physics.time_scale", time_scale)
    if dt <= 0:
        raise ConfigError("control_step", "must be > 0", value=dt)
    if kappa < 1:
        raise ConfigError("physics.time_scale", "must be >= 1", value=kappa)
    lam = np.atleast_1d(np.asarray(eigenvalues, dtype=complex))
    if lam.size == 0:
        raise ConfigError("graph", "no nonzero Laplacian eigenvalue: one agent has no delay margin")
    # conjugate pairs have the same margins (conjugate equations): keep Im >= 0
    modes = sorted({(float(z.real), abs(float(z.imag))) for z in lam})
    return _delay_margin(tuple(modes), float(shift), dt, kappa, bool(sampled))


MAX_SAMPLED_STEPS = 20_000  # the sampled margin is searched over whole-step delays up to this


@lru_cache(maxsize=256)
def _delay_margin(modes, shift, dt, kappa, sampled) -> DelayMargin:
    cont = []
    for re, im in modes:
        tau, omega = continuous_margin(complex(re, im), shift)
        cont.append((tau, omega, complex(re, im)))
    cont.sort(key=lambda x: x[0])
    tau_c, omega, worst = cont[0]
    best = best_lam = None
    if sampled:
        h = dt / kappa
        rho = math.exp(-shift * h)
        cap = math.ceil(2.0 * kappa * tau_c / dt) + 8
        if cap > MAX_SAMPLED_STEPS:  # a control step far below the margin: the ZOH's
            cont = []  # shift (dt/2) is negligible there, and the search would not end
        for tau_l, _, lam in cont:  # ascending continuous margin; stop past the best so far
            limit = cap if best is None else math.floor(best)
            if kappa * tau_l / dt > 2 * limit + 8:
                continue  # an O(dt) shift cannot bring this mode below the best
            expect = kappa * continuous_margin(lam, shift)[0] / dt - 0.5
            steps = sampled_margin_steps(lam * h, rho, limit, expect=expect)
            if steps is not None and (best is None or steps < best):
                best, best_lam = steps, lam
    return DelayMargin(
        continuous=kappa * tau_c,
        sampled=None if best is None else best * dt,
        first_unstable_steps=None if best is None else math.ceil(best - 1e-12),
        dt=dt,
        shift=shift,
        time_scale=kappa,
        eigenvalue=worst,
        omega=omega,
        sampled_eigenvalue=best_lam,
    )

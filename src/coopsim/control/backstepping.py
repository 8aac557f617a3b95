"""The backstepping transformation (36)-(42) of Section IV-A, for chained form (1) of any n >= 3.

The recursion, with d_i = q_i - q_i^d, p = 2n - 5, z_{n+1} := 0 and
F_l := w1 (z_{l-1} - alpha_l w1^p z_l - z_{l+1})  (the drift of z_l in (43), l = 3..n):

    phi_n = 0,  phi_1 = 0,  e_n = q_{n-1}                                         # (36), (41)
    for i = n-1 down to 2:                                                        # (37)-(40)
        phi_i = -alpha_{i+1} w1^p z_{i+1} - z_{i+2}
                + (1/w1) [ sum_l dphi_{i+1}/dw1^[l] w1^[l+1] + sum_{l>=i+2} dphi_{i+1}/dz_l F_l ]
        e_{i+1} = q_i - sum_{l>=i+2} dphi_{i+1}/dz_l e_l
    z_i = d_i - phi_i                                                             # (42)

Then z obeys the special form (43):

    z1' = u1 - w1
    z2' = u2 - w2 - A - (u1 - w1) B,
          A = sum_{l=0}^{n-3} dphi_2/dw1^[l] w1^[l+1] + sum_{l=3}^n dphi_2/dz_l F_l,
          B = sum_{l=3}^n dphi_2/dz_l e_l
    z_i' = F_i + (u1 - w1) e_i                 (i = 3..n)

so that A + (u1 - w1) B is the compensation in (49)/(55). The exponent p = 2n - 5 makes every
division by w1 exact: each phi_i is a polynomial in (z, w1, w1', ...), checked when it is built.
phi_2 needs w1^[0..n-3]; A (hence u2) needs one more, w1^[0..n-2].

The printed step 5) writes z_i' = ... - phi'_{i-1} for i = n-4..3; from z_i = d_i - phi_i it is
phi'_i (steps 2)-4) print it correctly).

The recursion is run once per n with sympy (cached per n). By Lemma 5 every map is linear in
the states with coefficients that are polynomials in (w1^[.], alpha): z = Mz (q - q^d),
e = Me q, A = a . z, B = b . e. The coefficients are lambdified (numpy, cse) into one function
of the scalars (w, alpha); the per-call path is that call plus a few (m, n) matrix products.
"""

from __future__ import annotations

import functools
from dataclasses import dataclass
from typing import TYPE_CHECKING

import numpy as np

from coopsim.errors import ConfigError

if TYPE_CHECKING:
    import sympy as sp


@dataclass(frozen=True)
class BacksteppingSymbols:
    """The symbolic transformation for one n. Indices follow the paper (1-based).

    ``phi[i]`` is phi_i(z_{i+1..n}, w1^[.]) for i = 1..n; ``e[i]`` is e_i(q, w1^[.]) for
    i = 3..n; ``flow[l]`` is F_l; ``comp_free`` and ``comp_gain`` are A and B above, B written
    with the e symbols ``es`` (e_3..e_n).
    """

    n: int
    q: tuple[sp.Symbol, ...]  # q_1..q_n
    d: tuple[sp.Symbol, ...]  # d_i = q_i - q_i^d
    z: tuple[sp.Symbol, ...]  # z_1..z_n
    es: tuple[sp.Symbol, ...]  # e_3..e_n
    w: tuple[sp.Symbol, ...]  # w1^[0..n-2]
    alpha: tuple[sp.Symbol, ...]  # alpha_3..alpha_n
    phi: dict[int, sp.Expr]
    e: dict[int, sp.Expr]
    flow: dict[int, sp.Expr]
    comp_free: sp.Expr
    comp_gain: sp.Expr


@functools.cache
def symbolic(n: int) -> BacksteppingSymbols:
    """Run the recursion (36)-(42) symbolically for chained order ``n`` (cached)."""
    import sympy as sp  # here, not at import: ~0.25 s that Problem 1 runs never need

    n = _check_n(n)
    q = sp.symbols(f"q1:{n + 1}", real=True)
    d = sp.symbols(f"d1:{n + 1}", real=True)
    z = sp.symbols(f"z1:{n + 1}", real=True)
    es = sp.symbols(f"e3:{n + 1}", real=True)
    w = sp.symbols(f"w1_0:{n - 1}", real=True)  # w1_k = k-th derivative of w1
    alpha = sp.symbols(f"alpha3:{n + 1}", positive=True)
    p = 2 * n - 5

    def zs(i: int):
        return z[i - 1] if i <= n else sp.Integer(0)

    def al(i: int):
        return alpha[i - 3]

    flow = {l: w[0] * (zs(l - 1) - al(l) * w[0] ** p * zs(l) - zs(l + 1)) for l in range(3, n + 1)}

    def rate(phi_next: sp.Expr, first: int) -> sp.Expr:
        """d/dt of phi_next(z_{first..n}, w) along (43) without the (u1 - w1) part."""
        dw = sum(sp.diff(phi_next, w[l]) * w[l + 1] for l in range(n - 2))
        dz = sum(sp.diff(phi_next, zs(l)) * flow[l] for l in range(first, n + 1))
        return dw + dz

    phi: dict[int, sp.Expr] = {n: sp.Integer(0), 1: sp.Integer(0)}
    for i in range(n - 1, 1, -1):
        step = sp.cancel(rate(phi[i + 1], i + 2) / w[0])
        expr = sp.expand(-al(i + 1) * w[0] ** p * zs(i + 1) - zs(i + 2) + step)
        if not expr.is_polynomial(*z, *w) or sp.denom(sp.together(expr)) != 1:
            raise RuntimeError(f"phi_{i} for n={n} is not a polynomial: {expr}")  # a bug, not input
        phi[i] = expr

    e: dict[int, sp.Expr] = {n: q[n - 2]}
    for i in range(n - 1, 2, -1):
        e[i] = q[i - 2] - sum(sp.diff(phi[i], zs(l)) * e[l] for l in range(i + 1, n + 1))

    comp_free = sp.expand(rate(phi[2], 3))
    comp_gain = sum(sp.diff(phi[2], zs(l)) * es[l - 3] for l in range(3, n + 1))
    return BacksteppingSymbols(
        n, q, d, z, es, w, alpha, phi, e, flow, comp_free, sp.expand(comp_gain)
    )


@functools.cache
def _linear_maps(n: int):
    """Lambdify the coefficient maps of the (linear) transformation, as functions of (w, alpha).

    By Lemma 5, phi = Lambda z with Lambda strictly upper triangular and depending on w1^[.]
    only, so (checked here):
        z = Mz d,  Mz = (I + Lambda)^{-1}   (d = q - q^d)           # (42)
        e = Me q                           (rows 3..n; rows 1, 2 zero)   # (36)-(40)
        A = a . z,  B = b . e              (b_l = Lambda_{2l})            # (43), (49)
    Returns f(*w, *alpha) -> (Mz, Me, a, b) as numpy arrays.
    """
    import sympy as sp

    s = symbolic(n)
    lam = sp.zeros(n, n)
    for i in range(1, n + 1):
        for l in range(i + 1, n + 1):
            lam[i - 1, l - 1] = sp.diff(s.phi[i], s.z[l - 1])
        rest = sp.expand(s.phi[i] - sum(lam[i - 1, k] * s.z[k] for k in range(n)))
        if rest != 0 or any(c.has(*s.z) for c in lam.row(i - 1)):
            raise RuntimeError(f"phi_{i} for n={n} is not linear in z")  # a bug, not input
    z_d: dict[sp.Symbol, sp.Expr] = {}
    for i in range(n, 0, -1):
        z_d[s.z[i - 1]] = s.d[i - 1] - s.phi[i].xreplace(z_d)
    mz = sp.Matrix(n, n, lambda i, k: sp.expand(sp.diff(z_d[s.z[i]], s.d[k])))
    me = sp.zeros(n, n)
    for i in range(3, n + 1):
        if s.e[i].has(*s.z):
            raise RuntimeError(f"e_{i} for n={n} depends on z")  # a bug, not input
        for k in range(n):
            me[i - 1, k] = sp.expand(sp.diff(s.e[i], s.q[k]))
    a = sp.Matrix([sp.diff(s.comp_free, zk) for zk in s.z])
    if sp.expand(s.comp_free - sum(a[k] * s.z[k] for k in range(n))) != 0:
        raise RuntimeError(f"A for n={n} is not linear in z")  # a bug, not input
    b = sp.Matrix([0, 0, *[lam[1, l - 1] for l in range(3, n + 1)]])
    cb = me.T * b  # B = e . b = q . (Me^T b)
    single = sp.lambdify([*s.w, *s.alpha], [mz, me, a.T, b.T], modules="numpy", cse=True)
    flat = [*mz, *me, *a, *b, *cb]
    batched = sp.lambdify([*s.w, *s.alpha], flat, modules="numpy", cse=True)
    return single, batched


class Backstepping:
    """The transformation (36)-(42) for m agents at once.

    ``alpha`` = [alpha_3, ..., alpha_n] (> 0), or one number for all. Arrays: q (m, n) chained
    states (1); qd (n,) desired state (3); w (n-1,) = [w1, w1', ..., w1^[n-2]] at the same time.
    Every map is linear in the states (Lemma 5), with coefficients compiled from the symbolic
    recursion; the last coefficients are kept, so calls at one tick share them.
    """

    def __init__(self, n: int, alpha, *, field: str = "controller.alpha"):
        self.n = _check_n(n)
        self.alpha = _check_alpha(alpha, self.n, field)
        self._alpha_args = tuple(float(a) for a in self.alpha)
        self._maps_fn, self._flat_fn = _linear_maps(self.n)
        self._key: tuple | None = None
        self._maps: tuple | None = None
        self._bkey: bytes | None = None
        self._bmaps: tuple | None = None

    @property
    def symbols(self) -> BacksteppingSymbols:
        return symbolic(self.n)

    def maps(self, w: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """(Mz, Me, a, b) at w = [w1, ..., w1^[n-2]]: z = d Mz^T, e = q Me^T, A = z a, B = e b."""
        key = tuple(np.asarray(w, dtype=float).tolist())
        if key != self._key:
            if len(key) != self.n - 1:
                raise ValueError(f"w must hold w1 and its first {self.n - 2} derivatives")
            mz, me, a, b = self._maps_fn(*key, *self._alpha_args)
            self._maps = (mz, me, a.ravel(), b.ravel(), me.T @ b.ravel())
            self._key = key
        return self._maps[:4]

    def maps_batch(self, w: np.ndarray, alpha: np.ndarray | None = None):
        """(Mz (B, n, n), a (B, n), cb (B, n)) for B runs at w (B, n-1) with gains alpha
        (B, n-2) (default: this object's); cb = Me^T b, so B = q . cb. Rows that agree
        with each other are computed once."""
        w = np.asarray(w, dtype=float)
        nb = w.shape[0]
        alpha = np.broadcast_to(self.alpha if alpha is None else alpha, (nb, self.n - 2))
        key = w.tobytes() + alpha.tobytes()
        if key == self._bkey:
            return self._bmaps
        if (w == w[0]).all() and (alpha == alpha[0]).all():  # one run's maps, broadcast
            vals = self._flat_fn(*w[0].tolist(), *alpha[0].tolist())
            flat = np.array([float(v) for v in vals])[None]
            flat = np.broadcast_to(flat, (nb, flat.shape[1]))
        else:
            vals = self._flat_fn(*w.T, *alpha.T)
            flat = np.stack(np.broadcast_arrays(*vals, np.empty(nb))[:-1], axis=-1)
        n = self.n
        mz = flat[:, : n * n].reshape(nb, n, n)
        a = flat[:, 2 * n * n : 2 * n * n + n]
        cb = flat[:, 2 * n * n + 2 * n :]
        self._bkey, self._bmaps = key, (mz, a, cb)
        return self._bmaps

    def terms_batch(self, q: np.ndarray, qd: np.ndarray, w: np.ndarray, alpha=None):
        """z (B, m, n), A (B, m) and B (B, m) for B runs: q (B, m, n), qd (B, n), w (B, n-1)."""
        mz, a, cb = self.maps_batch(w, alpha)
        z = (q - qd[:, None, :]) @ mz.transpose(0, 2, 1)  # stacked: each run as alone
        return z, (z @ a[:, :, None])[..., 0], (q @ cb[:, :, None])[..., 0]

    def z(self, q: np.ndarray, qd: np.ndarray, w: np.ndarray) -> np.ndarray:
        """Eq. (42): z_ij = q_ij - q_i^d - phi_ij (m, n); phi_i depends on z_{i+1..n}."""
        mz = self.maps(w)[0]
        return (np.asarray(q, dtype=float) - qd) @ mz.T

    def e(self, q: np.ndarray, z: np.ndarray, w: np.ndarray) -> np.ndarray:
        """Eqs. (36)-(40): e_ij for i = 3..n in columns 2..n-1; columns 0, 1 (unused) are 0.

        e_i = q_{i-1} - sum_{l>i} dphi_i/dz_l e_l; the partials depend on w only, so ``z``
        is not needed (kept in the signature for the paper's form).
        """
        me = self.maps(w)[1]
        return np.asarray(q, dtype=float) @ me.T

    def u2_compensation(
        self, z: np.ndarray, e: np.ndarray, w: np.ndarray, u1_minus_w1: np.ndarray
    ) -> np.ndarray:
        """The terms of (49)/(55) beyond -sum b (z2j - z2l) + w2: A + (u1 - w1) B, (m,).

        A = sum_l dphi_2/dw1^[l] w1^[l+1] + sum_{l>=3} dphi_2/dz_l F_l,
        B = sum_{l>=3} dphi_2/dz_l e_l.
        """
        _, _, a, b = self.maps(w)
        return z @ a + u1_minus_w1 * (e @ b)

    def terms(
        self, q: np.ndarray, qd: np.ndarray, w: np.ndarray
    ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """z (m, n), A (m,) and B (m,) at once (the controller's hot path)."""
        self.maps(w)
        mz, _, a, _, cb = self._maps
        q = np.asarray(q, dtype=float)
        z = (q - qd) @ mz.T
        return z, z @ a, q @ cb

    def z_dot_special_form(
        self,
        z: np.ndarray,
        e: np.ndarray,
        w: np.ndarray,
        u1: np.ndarray,
        u2: np.ndarray,
        w2: float,
    ) -> np.ndarray:
        """The right side of (43), (m, n): what z' is when the agents obey (1) and q^d obeys (3)."""
        w1 = float(w[0])
        du = u1 - w1
        out = np.empty_like(z)
        out[:, 0] = du
        out[:, 1] = u2 - w2 - self.u2_compensation(z, e, w, du)
        above = np.zeros_like(z[:, 2:])
        above[:, :-1] = z[:, 3:]  # z_{i+1}, with z_{n+1} = 0
        out[:, 2:] = (
            -self.alpha * w1 ** (2 * self.n - 4) * z[:, 2:]
            + w1 * (z[:, 1:-1] - above)
            + du[:, None] * e[:, 2:]
        )
        return out


def _check_n(n) -> int:
    if isinstance(n, bool) or not isinstance(n, int | np.integer) or n < 3:
        raise ConfigError(
            "agents.n",
            "the chained order must be an integer >= 3 (the backstepping of Section IV)",
            value=n,
            hint="n = 3 for unicycles (58)",
        )
    return int(n)


ALPHA_MAX = 1e12  # beyond this the maps' polynomials (powers of alpha) overflow float64


def _check_alpha(alpha, n: int, field: str) -> np.ndarray:
    try:
        arr = np.asarray(alpha, dtype=float)
    except (TypeError, ValueError):
        raise ConfigError(field, "must be a number or a list of numbers", value=alpha) from None
    if arr.ndim == 0:  # one number for every alpha_i; a list must have n - 2 entries
        arr = np.full(n - 2, float(arr))
    if arr.shape == (n - 2,) and np.isfinite(arr).all() and (arr > ALPHA_MAX).any():
        raise ConfigError(
            field,
            f"gains above {ALPHA_MAX:g} overflow the backstepping maps (polynomials in alpha "
            f"of degree up to {n - 2})",
            value=arr.tolist(),
            hint="the paper's gains are of order 1; Fig. 10 uses alpha_3 = 5",
        )
    if arr.shape != (n - 2,) or not np.isfinite(arr).all() or (arr <= 0).any():
        raise ConfigError(
            field,
            f"needs {n - 2} finite positive gains [alpha_3..alpha_{n}] (eqs. 37-40)",
            value=arr.tolist(),
            hint="for example alpha: [1.0] for n = 3",
        )
    return arr

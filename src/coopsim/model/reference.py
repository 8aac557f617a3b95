"""Desired trajectories for Problem 2: expressions in t, the generators (3) and (59), checks.

A scenario writes w1(t), w2(t) (chained form, eq. 3) or v1d(t), v2d(t) (unicycle, eq. 59) as
text such as ``"sqrt(2)/2"`` or ``"0.2*sin(t)"``. The text is parsed with :mod:`ast` against a
whitelist and turned into a sympy expression node by node (never ``eval``, ``sympify`` or
``parse_expr`` on the raw string); derivatives are symbolic. The references are tabulated on
the controller grid before the loop (``tabulate``), integrating (3) or (59) with DOP853 on the
exact inputs.
"""

from __future__ import annotations

import ast
import math
import warnings
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np
import sympy as sp
from scipy.integrate import solve_ivp

from coopsim.errors import AssumptionError, ConfigError

T = sp.Symbol("t", real=True)

# Smooth functions only: the controller needs w1 and n - 2 of its derivatives (eq. 49).
FUNCTIONS: dict[str, Callable] = {
    "sin": sp.sin,
    "cos": sp.cos,
    "tan": sp.tan,
    "exp": sp.exp,
    "log": sp.log,
    "sqrt": sp.sqrt,
    "sinh": sp.sinh,
    "cosh": sp.cosh,
    "tanh": sp.tanh,
    "atan": sp.atan,
    "arctan": sp.atan,
}
CONSTANTS = {"pi": sp.pi, "e": sp.E}
_BINARY = {ast.Add: "+", ast.Sub: "-", ast.Mult: "*", ast.Div: "/", ast.Pow: "**"}
_MAX_CHARS = 1000
_MAX_DEPTH = 200
_ALLOWED = (
    "numbers, the variable t, constants pi and e, + - * / ** and unary -, "
    f"and the functions {', '.join(FUNCTIONS)} of one argument"
)


class Expr:
    """A function of time t from a scenario, with symbolic derivatives.

    ``sympy`` is the expression; ``derivatives(k)`` the numpy functions of orders 0..k,
    vectorised over t (a scalar t gives a float).
    """

    def __init__(self, expr: sp.Expr, text: str, field: str):
        self.sympy = expr
        self.text = text
        self.field = field
        self._fns: list[Callable] = []

    def __repr__(self) -> str:
        return f"Expr({self.text!r}, field={self.field!r})"

    def __call__(self, t):
        return self.derivatives(0)[0](t)

    def derivatives(self, k: int) -> list[Callable]:
        """Orders 0..k, by symbolic differentiation (never numerical)."""
        while len(self._fns) <= k:
            expr = sp.diff(self.sympy, T, len(self._fns))
            self._fns.append(_vectorised(sp.lambdify(T, expr, modules="numpy")))
        return self._fns[: k + 1]


def _vectorised(fn: Callable) -> Callable:
    def call(t):
        arr = np.asarray(t, dtype=float)
        out = np.asarray(fn(arr), dtype=float)
        if out.shape != arr.shape:  # a constant
            out = np.full(arr.shape, float(out))
        return float(out) if out.ndim == 0 else out

    return call


def parse_expression(source, field: str) -> Expr:
    """Parse a scenario expression in t (str, or a plain number) into an :class:`Expr`."""
    if isinstance(source, bool) or not isinstance(source, str | int | float):
        raise ConfigError(field, "expected an expression in t (text) or a number", value=source)
    if not isinstance(source, str):
        if not math.isfinite(source):
            raise ConfigError(field, "the number is not finite", value=source)
        return Expr(
            sp.Float(source) if isinstance(source, float) else sp.Integer(source),
            repr(source),
            field,
        )
    text = source.strip()
    if not text or len(text) > _MAX_CHARS:
        raise ConfigError(
            field, f"expected an expression of 1..{_MAX_CHARS} characters", value=source[:80]
        )
    try:
        tree = ast.parse(text, mode="eval")
    except SyntaxError as exc:
        raise ConfigError(
            field,
            f"syntax error at column {exc.offset}: {exc.msg}",
            value=text,
            hint=f"allowed: {_ALLOWED}",
        ) from None
    expr = _Builder(text, field).build(tree.body)
    if expr.has(sp.zoo, sp.nan, sp.oo, -sp.oo):
        raise ConfigError(
            field, "the expression is infinite or undefined (a division by zero?)", value=text
        )
    if expr.has(sp.I):
        raise ConfigError(
            field,
            "the expression is complex-valued",
            value=text,
            hint="keep sqrt and log arguments positive",
        )
    return Expr(expr, text, field)


class _Builder:
    """AST -> sympy, node by node, over the whitelist."""

    def __init__(self, text: str, field: str):
        self.text, self.field = text, field
        self.depth = 0

    def fail(self, node: ast.AST, what: str, hint: str = "") -> ConfigError:
        token = ast.get_source_segment(self.text, node) or type(node).__name__
        return ConfigError(
            self.field, f"{what}: {token!r} in {self.text!r}", hint=hint or f"allowed: {_ALLOWED}"
        )

    def build(self, node: ast.AST) -> sp.Expr:
        self.depth += 1
        try:
            if self.depth > _MAX_DEPTH:
                raise self.fail(node, f"nested more than {_MAX_DEPTH} levels deep")
            return self.node(node)
        finally:
            self.depth -= 1

    def node(self, node: ast.AST) -> sp.Expr:
        if isinstance(node, ast.Constant):
            v = node.value
            if isinstance(v, bool) or not isinstance(v, int | float):
                raise self.fail(node, "only real numbers are allowed as constants")
            if isinstance(v, int) and abs(v) < 10**15:
                return sp.Integer(v)
            try:
                value = float(v)
            except OverflowError:
                value = math.inf
            if not math.isfinite(value):
                raise self.fail(node, "the number is not finite")
            return sp.Float(value)
        if isinstance(node, ast.Name):
            if node.id == "t":
                return T
            if node.id in CONSTANTS:
                return CONSTANTS[node.id]
            raise self.fail(node, "unknown name", "the only variable is t; constants: pi, e")
        if isinstance(node, ast.UnaryOp) and isinstance(node.op, ast.USub | ast.UAdd):
            arg = self.build(node.operand)
            return -arg if isinstance(node.op, ast.USub) else arg
        if isinstance(node, ast.BinOp):
            if isinstance(node.op, ast.BitXor):
                raise self.fail(node, "'^' is not a power", "write powers as **")
            if type(node.op) not in _BINARY:
                raise self.fail(node, "operator not allowed")
            a, b = self.build(node.left), self.build(node.right)
            return self.binary(node, node.op, a, b)
        if isinstance(node, ast.Call):
            name = node.func.id if isinstance(node.func, ast.Name) else None
            if name not in FUNCTIONS:
                raise self.fail(
                    node.func, "unknown function", f"allowed functions: {', '.join(FUNCTIONS)}"
                )
            if node.keywords or len(node.args) != 1 or isinstance(node.args[0], ast.Starred):
                raise self.fail(node, f"{name} takes exactly one positional argument")
            return FUNCTIONS[name](self.build(node.args[0]))
        raise self.fail(node, f"construct not allowed ({type(node).__name__})")

    def binary(self, node, op, a: sp.Expr, b: sp.Expr) -> sp.Expr:
        if isinstance(op, ast.Add):
            return a + b
        if isinstance(op, ast.Sub):
            return a - b
        if isinstance(op, ast.Mult):
            return a * b
        if isinstance(op, ast.Div):
            if b == 0:
                raise self.fail(node, "division by zero")
            return a / b
        if not (a.has(T) or b.has(T)):  # fold in floating point: 9**9**9 must not hang
            try:
                value = float(sp.N(a)) ** float(sp.N(b))
            except (OverflowError, ZeroDivisionError):
                raise self.fail(node, "the power overflows or divides by zero") from None
            if isinstance(value, complex) or not math.isfinite(value):
                raise self.fail(node, "the power is not a finite real number")
            return sp.Float(value)
        return a**b


def as_expr(value, field: str) -> Expr:
    return value if isinstance(value, Expr) else parse_expression(value, field)


@dataclass(frozen=True)
class ReferenceTable:
    """A reference on the controller grid: t (K,), qd (K, n), w (K, n-1) = w1, ..., w1^[n-2],
    w2 (K,), and for (59) the desired pose (K, 3) = (x^d, y^d, theta^d)."""

    t: np.ndarray
    qd: np.ndarray
    w: np.ndarray
    w2: np.ndarray
    pose: np.ndarray | None = None

    def at(self, s) -> ReferenceTable:
        """The reference at controller times ``s`` (1-D, inside the grid): exact at grid
        points, linear between them (error below h^2/8 times the second derivative, h the
        grid step: ~1e-6 for the paper's references at h = 0.01 s). A time-governed run
        (docs/PHYSICS.md) samples the reference at its own clock's times."""
        s = np.asarray(s, dtype=float)
        t = self.t
        i = np.clip(np.searchsorted(t, s, side="right") - 1, 0, max(len(t) - 2, 0))
        if len(t) == 1:
            i = np.zeros_like(i)
            a = np.zeros_like(s)
        else:
            a = np.clip((s - t[i]) / (t[i + 1] - t[i]), 0.0, 1.0)
        near = a > 0.5
        on_grid = np.isclose(s, t[i + near], rtol=0.0, atol=1e-9 * max(1.0, abs(t[-1])))
        j = np.minimum(i + 1, len(t) - 1)

        def lerp(x):
            if x is None:
                return None
            shape = (-1,) + (1,) * (x.ndim - 1)
            out = x[i] + (x[j] - x[i]) * a.reshape(shape)
            exact = x[i + near]  # a grid point: no rounding from the blend
            return np.where(on_grid.reshape(shape), exact, out)

        return ReferenceTable(s, lerp(self.qd), lerp(self.w), lerp(self.w2), lerp(self.pose))


def _grid(t_grid) -> np.ndarray:
    t = np.asarray(t_grid, dtype=float)
    if t.ndim != 1 or t.size == 0 or not np.isfinite(t).all() or (np.diff(t) <= 0).any():
        raise ValueError("t_grid must be a non-empty, finite, strictly increasing 1-D array")
    return t


def _integrate(rhs, y0: np.ndarray, t: np.ndarray, field: str) -> np.ndarray:
    """(K, len(y0)) on the grid: DOP853, rtol 1e-10, atol 1e-12, t_eval = grid."""
    if t.size == 1:
        return y0[None, :].copy()

    def checked(s, y):
        with np.errstate(all="ignore"):
            out = rhs(s, y)
        if not np.isfinite(out).all():
            raise ConfigError(field, f"the reference is not finite at t = {s:.6g} s")
        return out

    with np.errstate(all="ignore"), warnings.catch_warnings():
        warnings.simplefilter("ignore", RuntimeWarning)  # reported below as one error
        sol = solve_ivp(
            checked, (t[0], t[-1]), y0, method="DOP853", t_eval=t, rtol=1e-10, atol=1e-12
        )
    if sol.status != 0 or not np.isfinite(sol.y).all():
        reached = sol.t[-1] if len(sol.t) else t[0]
        raise ConfigError(
            field,
            f"integrating the reference failed after t = {reached:.6g} s: {sol.message}",
            hint="check that the inputs stay finite and moderate over the horizon",
        )
    return sol.y.T


def _finite(name: str, values: np.ndarray, t: np.ndarray) -> np.ndarray:
    bad = ~np.isfinite(values)
    if bad.any():
        k = int(np.argmax(bad.reshape(bad.shape[0], -1).any(axis=1)))
        raise ConfigError(name, f"not finite at t = {t[k]:.6g} s")
    return values


def _vector(value, size: int, field: str) -> np.ndarray:
    try:
        arr = np.asarray(value, dtype=float)
    except (TypeError, ValueError):
        raise ConfigError(field, f"expected {size} numbers", value=value) from None
    if arr.shape != (size,) or not np.isfinite(arr).all():
        raise ConfigError(field, f"expected {size} finite numbers", value=value)
    return arr


class ChainedReference:
    """q^d generated by (3) from w1(t), w2(t); ``qd0`` is q^d at the first grid time."""

    def __init__(self, n: int, w1, w2, qd0):
        if isinstance(n, bool) or not isinstance(n, int) or n < 3:
            raise ConfigError("agents.n", "the chained order must be an integer >= 3", value=n)
        self.n = n
        self.w1 = as_expr(w1, "reference.w1")
        self.w2 = as_expr(w2, "reference.w2")
        self.qd0 = _vector(qd0, n, "reference.qd0")

    def tabulate(self, t_grid) -> ReferenceTable:
        t = _grid(t_grid)
        fw = self.w1.derivatives(self.n - 2)
        w1, w2 = fw[0], self.w2.derivatives(0)[0]

        def rhs(s, y):  # eq. (3)
            a = w1(s)
            return np.concatenate([[a, w2(s)], y[1:-1] * a])

        qd = _integrate(rhs, self.qd0, t, "reference")
        w = _finite("reference.w1", np.column_stack([f(t) for f in fw]), t)
        return ReferenceTable(t, qd, w, _finite("reference.w2", w2(t), t))


class UnicycleReference:
    """(x^d, y^d, theta^d) generated by (59) from v1d(t), v2d(t), in chained form by (63).

    (63), derived from (58)-(59):
        q1d = -theta^d,  q2d = x^d cos theta^d + y^d sin theta^d,
        q3d = -x^d sin theta^d + y^d cos theta^d,  w1 = -v2d,  w2 = v1d + q3d v2d,
    since q2d' = v1d cos^2 + v1d sin^2 + theta^d' (-x^d sin + y^d cos) = v1d + v2d q3d, matching
    u2 = v1 + q3 v2 in (58). The printed (63) reads w2 = q3d v2d - v1d: the sign of v1d is a typo.

    ``offsets`` (m, 2) are the formation vectors (p_jx, p_jy); by (62) robot j's own desired
    position is (x^d, y^d) + p_j - mean(p) (``robot_positions``).
    """

    n = 3

    def __init__(self, v1d, v2d, pose0, offsets=None):
        self.v1d = as_expr(v1d, "reference.v1d")
        self.v2d = as_expr(v2d, "reference.v2d")
        self.pose0 = _vector(pose0, 3, "reference.pose0")
        self.w1 = Expr(-self.v2d.sympy, f"-({self.v2d.text})", "reference.v2d")  # (63)
        self.offsets = None
        if offsets is not None:
            arr = np.asarray(offsets, dtype=float)
            if arr.ndim != 2 or arr.shape[1] != 2 or not np.isfinite(arr).all():
                raise ConfigError(
                    "agents.formation", "expected one [px, py] per robot", value=offsets
                )
            self.offsets = arr

    def tabulate(self, t_grid) -> ReferenceTable:
        t = _grid(t_grid)
        v1, v2 = self.v1d.derivatives(0)[0], self.v2d.derivatives(1)

        def rhs(s, y):  # eq. (59)
            a = v1(s)
            return np.array([a * np.cos(y[2]), a * np.sin(y[2]), v2[0](s)])

        pose = _integrate(rhs, self.pose0, t, "reference")
        x, y, th = pose.T
        c, s = np.cos(th), np.sin(th)
        q3 = -x * s + y * c
        qd = np.column_stack([-th, x * c + y * s, q3])  # (63)
        v2t = _finite("reference.v2d", v2[0](t), t)
        w = -np.column_stack([v2t, _finite("reference.v2d", v2[1](t), t)])  # w1, w1' = -v2d, -v2d'
        w2 = _finite("reference.v1d", v1(t), t) + q3 * v2t  # (63), sign of v1d corrected
        return ReferenceTable(t, qd, w, w2, pose)

    def robot_positions(self, table: ReferenceTable) -> np.ndarray:
        """(K, m, 2): where each robot should be, (x^d, y^d) + p_j - mean(p), by (62)."""
        if self.offsets is None:
            raise ValueError("no formation offsets were given")
        shift = self.offsets - self.offsets.mean(axis=0)
        return table.pose[:, None, :2] + shift[None]


@dataclass(frozen=True)
class Assumption5:
    """Assumption 5 on a finite horizon: max_t |q_i^d| for i = 2..n-1 (reported)."""

    max_abs: np.ndarray  # (n-2,), coordinates 2..n-1
    bound: float


def assumption5(qd: np.ndarray) -> Assumption5:
    qd = np.asarray(qd, dtype=float)
    max_abs = np.abs(qd[:, 1:-1]).max(axis=0)
    return Assumption5(max_abs, float(max_abs.max()))


@dataclass(frozen=True)
class Assumption6:
    """Assumption 6: delta = min over window starts t of int_t^{t+T} w1^{2n-4} ds."""

    T: float
    delta: float
    t_worst: float  # start of the window that attains delta
    threshold: float
    holds: bool

    def require(self, field: str = "reference.w1") -> Assumption6:
        """Raise :class:`AssumptionError` if the excitation condition fails."""
        if not self.holds:
            raise AssumptionError(
                field,
                f"Assumption 6 fails: int w1^(2n-4) over [{self.t_worst:.4g}, "
                f"{self.t_worst + self.T:.4g}] s is {self.delta:.3g} <= {self.threshold:.3g}; "
                "tracking (Theorems 7-12) needs w1 to keep exciting the chain",
                hint="use a w1 that does not vanish for long (e.g. 1 + 0.5*sin(t)), a longer "
                "reference.window, or set checks.enforce: false",
            )
        return self


def assumption6(
    w1_fn, n: int, horizon, T: float = 2 * np.pi, *, threshold: float = 1e-9, per_window: int = 400
) -> Assumption6:
    """The smallest int_t^{t+T} w1^{2n-4}(s) ds over window starts t in ``horizon``.

    ``horizon`` is (t0, t1) or t1 (then t0 = 0); windows extend to t1 + T. Trapezoid rule on a
    grid of ``per_window`` points per T (w1 is smooth, so the error is O((T/per_window)^2)).
    ``holds`` is delta > threshold; T = 2 pi by default, the period of the paper's inputs.
    """
    t0, t1 = (0.0, float(horizon)) if np.ndim(horizon) == 0 else map(float, horizon)
    if not (np.isfinite(T) and T > 0) or not t1 >= t0:
        raise ConfigError("reference.window", "need T > 0 and a horizon t1 >= t0", value=T)
    ds = T / per_window
    steps = int(np.ceil((t1 - t0) / ds))
    s = t0 + ds * np.arange(steps + per_window + 1)
    f = np.asarray(w1_fn(s), dtype=float) ** (2 * n - 4)
    if not np.isfinite(f).all():
        raise ConfigError("reference.w1", "w1 is not finite on the horizon")
    pieces = 0.5 * ds * (f[1:] + f[:-1])  # trapezoids; summed per window (no cancellation)
    windows = np.convolve(pieces, np.ones(per_window), mode="valid")
    k = int(np.argmin(windows))
    delta = float(windows[k])
    return Assumption6(float(T), delta, float(s[k]), threshold, delta > threshold)

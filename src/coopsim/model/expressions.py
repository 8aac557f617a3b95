"""Scenario expressions in t: parsed from text against a whitelist into sympy, with
symbolic derivatives (coopsim.model.reference's inputs w1, w2, v1d, v2d).

The text is parsed with :mod:`ast` and turned into a sympy expression node by node (never
``eval``, ``sympify`` or ``parse_expr`` on the raw string); derivatives are symbolic. A
module of its own because sympy takes ~0.25 s to import: runs without a reference
(Problem 1) never load it.
"""

from __future__ import annotations

import ast
import math
from collections.abc import Callable

import numpy as np
import sympy as sp

from coopsim.errors import ConfigError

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

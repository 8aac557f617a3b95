"""Reference trajectories: safe expressions, (3), (59) with (63), assumption checks."""

from __future__ import annotations

import numpy as np
import pytest
import sympy as sp

from coopsim.errors import AssumptionError, ConfigError
from coopsim.model.reference import (
    ChainedReference,
    T,
    UnicycleReference,
    assumption5,
    assumption6,
    parse_expression,
)


def test_expressions_parse_to_the_right_functions():
    assert parse_expression("sqrt(2)/2", "reference.v1d").sympy == sp.sqrt(2) / 2
    e = parse_expression("0.2*sin(t) + pi*e - t**2/3 + atan(t) + -cosh(+t)", "reference.w2")
    t = np.linspace(-2, 2, 7)
    expect = 0.2 * np.sin(t) + np.pi * np.e - t**2 / 3 + np.arctan(t) - np.cosh(t)
    np.testing.assert_allclose(e(t), expect, rtol=1e-14)
    assert isinstance(e(0.5), float)
    assert parse_expression(0.5, "reference.w1")(np.zeros(3)).tolist() == [0.5, 0.5, 0.5]
    assert parse_expression(2, "reference.w1").sympy == 2


def test_derivatives_are_symbolic_and_vectorised():
    d = parse_expression("1 + 0.5*sin(t)", "reference.w1").derivatives(3)
    t = np.linspace(0, 10, 11)
    np.testing.assert_allclose(d[0](t), 1 + 0.5 * np.sin(t), rtol=1e-15)
    np.testing.assert_allclose(d[1](t), 0.5 * np.cos(t), atol=1e-15)
    np.testing.assert_allclose(d[2](t), -0.5 * np.sin(t), atol=1e-15)
    np.testing.assert_allclose(d[3](t), -0.5 * np.cos(t), atol=1e-15)
    const = parse_expression("sqrt(2)/2", "reference.v1d").derivatives(2)
    assert const[1](t).shape == t.shape and not const[1](t).any()
    e = parse_expression("exp(-t**2)", "reference.w1")
    assert sp.simplify(sp.diff(e.sympy, T, 2) - (4 * T**2 - 2) * sp.exp(-(T**2))) == 0


@pytest.mark.parametrize(
    ("text", "token"),
    [
        ("foo(t)", "foo"),
        ("x + 1", "x"),
        ("sin(t", "syntax error"),
        ("t.real", "Attribute"),
        ("t ^ 2", "**"),
        ("[1, 2]", "List"),
        ("sin(t, 2)", "one positional argument"),
        ("sin(x=t)", "one positional argument"),
        ("__import__('os').system('ls')", "unknown function"),
        ("abs(t)", "abs"),
        ("1/0", "division by zero"),
        ("1/(t - t)", "division by zero"),
        ("log(0)", "infinite"),
        ("sqrt(-1)", "complex"),
        ("9**9**9", "overflows"),
        ("sqrt(2)**1000000000", "overflows"),
        ("9" * 400, "not finite"),
        ("(-8)**(1/3)", "not a finite real"),
        ("True", "real numbers"),
        ("'t'", "real numbers"),
        ("2j", "real numbers"),
        ("t < 1", "Compare"),
        ("lambda: 0", "Lambda"),
        ("", "characters"),
        ("-" * 400 + "t", "levels deep"),
    ],
)
def test_bad_expressions_name_the_field_and_the_token(text, token):
    with pytest.raises(ConfigError) as info:
        parse_expression(text, "reference.w1")
    msg = str(info.value)
    assert msg.startswith("reference.w1: ")
    assert token in msg


def test_unknown_function_lists_the_allowed_ones():
    with pytest.raises(ConfigError, match="allowed functions: sin, cos"):
        parse_expression("sinc(t)", "reference.w2")


@pytest.mark.parametrize("value", [None, [1.0], True, float("nan")])
def test_non_expressions_are_rejected(value):
    with pytest.raises(ConfigError, match=r"reference\.w1"):
        parse_expression(value, "reference.w1")


def test_chained_reference_integrates_3_exactly():
    # w1 = 1, w2 = cos t: q1 = a + t, q2 = b + sin t, q3 = c + b t + 1 - cos t,
    # q4 = d + c t + b t^2/2 + t - sin t.
    qd0 = [0.1, 0.2, 0.3, -0.4]
    t = np.arange(0, 20.0 + 1e-9, 0.01)
    tab = ChainedReference(4, "1", "cos(t)", qd0).tabulate(t)
    a, b, c, d = qd0
    expect = np.column_stack(
        [a + t, b + np.sin(t), c + b * t + 1 - np.cos(t), d + c * t + b * t**2 / 2 + t - np.sin(t)]
    )
    np.testing.assert_allclose(tab.qd, expect, rtol=0, atol=1e-8)
    assert tab.w.shape == (t.size, 3) and tab.w2.shape == (t.size,)
    np.testing.assert_array_equal(tab.w, np.tile([1.0, 0.0, 0.0], (t.size, 1)))
    np.testing.assert_allclose(tab.w2, np.cos(t), rtol=1e-15)
    assert tab.pose is None


def test_chained_reference_w_holds_w1_and_its_derivatives():
    t = np.linspace(0, 3, 31)
    tab = ChainedReference(5, "1 + 0.5*sin(2*t)", "0", [0, 0, 0, 0, 0]).tabulate(t)
    np.testing.assert_allclose(tab.w[:, 3], -4.0 * np.cos(2 * t), atol=1e-14)  # w1'''


def test_unicycle_reference_circle_and_the_sign_of_v1d_in_63():
    # v1d = 1, v2d = 0.5 constant: a circle of radius 2 about (0, 2) from the origin, heading 0.
    t = np.arange(0, 10.0 + 1e-9, 0.001)
    ref = UnicycleReference("1", "0.5", [0.0, 0.0, 0.0])
    tab = ref.tabulate(t)
    th = 0.5 * t
    np.testing.assert_allclose(tab.pose[:, 0], 2 * np.sin(th), atol=1e-8)
    np.testing.assert_allclose(tab.pose[:, 1], 2 - 2 * np.cos(th), atol=1e-8)
    np.testing.assert_allclose(tab.pose[:, 2], th, atol=1e-8)
    # q^d of (63) obeys (3): q1' = w1, q2' = w2, q3' = q2 w1 (central differences, O(h^2)).
    qd, h = tab.qd, t[1] - t[0]
    dq = (qd[2:] - qd[:-2]) / (2 * h)
    mid = slice(1, -1)
    np.testing.assert_allclose(dq[:, 0], tab.w[mid, 0], atol=1e-6)
    np.testing.assert_allclose(dq[:, 1], tab.w2[mid], atol=1e-6)
    np.testing.assert_allclose(dq[:, 2], qd[mid, 1] * tab.w[mid, 0], atol=1e-6)
    printed = qd[mid, 2] * 0.5 - 1.0  # w2 as printed in (63): q3d v2d - v1d
    assert np.abs(dq[:, 1] - printed).max() > 1.0


def test_unicycle_reference_paper_example_and_robot_positions():
    offsets = [[-6.7, 7.4], [-9.1, -4.1], [1.0, -9.9], [9.8, -2.1], [5.0, 8.7]]  # Section VI
    ref = UnicycleReference("sqrt(2)/2", "0.2*sin(t)", [0.0, 0.0, 0.0], offsets)
    t = np.arange(0, 30.0 + 1e-9, 0.01)
    tab = ref.tabulate(t)
    np.testing.assert_allclose(tab.pose[:, 2], 0.2 * (1 - np.cos(t)), atol=1e-9)
    np.testing.assert_allclose(tab.w[:, 0], -0.2 * np.sin(t), atol=1e-15)  # w1 = -v2d
    np.testing.assert_allclose(tab.w[:, 1], -0.2 * np.cos(t), atol=1e-15)
    pos = ref.robot_positions(tab)
    assert pos.shape == (t.size, 5, 2)
    np.testing.assert_allclose(pos.mean(axis=1), tab.pose[:, :2], atol=1e-12)  # centroid, (61)


def test_bad_reference_inputs_are_config_errors():
    with pytest.raises(ConfigError, match=r"reference\.qd0"):
        ChainedReference(3, "1", "0", [0, 0])
    with pytest.raises(ConfigError, match=r"reference\.pose0"):
        UnicycleReference("1", "0", [0, 0])
    with pytest.raises(ConfigError, match=r"agents\.formation"):
        UnicycleReference("1", "0", [0, 0, 0], [[1, 2, 3]])
    with pytest.raises(ConfigError, match=r"reference\.w2"):
        ChainedReference(3, "1", "cos(", [0, 0, 0])
    with pytest.raises(ConfigError, match=r"failed after t = 0\.9 s"):  # blows up at t = 1
        ChainedReference(3, "1/(1 - t)", "0", [0, 0, 0]).tabulate(np.linspace(0, 2, 21))


def test_assumption5_reports_the_bound():
    qd = np.array([[9.0, 1.0, -3.0, 7.0], [9.0, -2.0, 0.5, 7.0]])
    a5 = assumption5(qd)
    assert a5.max_abs.tolist() == [2.0, 3.0] and a5.bound == 3.0


def test_assumption6_value_matches_the_closed_form():
    # w1 = 1 + 0.5 sin t, n = 3: int over any window of length 2 pi of w1^2 is 2 pi (1 + 1/8).
    w1 = parse_expression("1 + 0.5*sin(t)", "reference.w1")
    a6 = assumption6(w1, 3, (0.0, 40.0))
    assert a6.holds and a6.T == pytest.approx(2 * np.pi)
    assert a6.delta == pytest.approx(2.25 * np.pi, rel=1e-6)
    # n = 4: int (1 + s/2)^4 over a period = 2 pi (1 + 6/8 + 3/128)
    assert assumption6(w1, 4, 40.0).delta == pytest.approx(2 * np.pi * (1 + 0.75 + 3 / 128), 1e-6)
    # Remark 22: w1 = eps omega cos(omega t) has zeros but satisfies Assumption 6.
    eps = assumption6(parse_expression("0.1*2*cos(2*t)", "reference.w1"), 3, 40.0, T=np.pi)
    assert eps.holds and eps.delta == pytest.approx(0.04 * np.pi / 2, rel=1e-5)


@pytest.mark.parametrize(("text", "t_worst_min"), [("0", 0.0), ("exp(-t)", 40.0)])
def test_assumption6_failure_is_an_error_naming_the_window(text, t_worst_min):
    a6 = assumption6(parse_expression(text, "reference.w1"), 3, 60.0, T=10.0)
    assert not a6.holds and a6.delta < 1e-9 and a6.t_worst >= t_worst_min
    with pytest.raises(AssumptionError, match=r"reference\.w1: Assumption 6 fails.*over \["):
        a6.require()
    assert assumption6(np.cos, 3, 60.0).require().holds  # a plain callable works too

"""Expressions in experiment files: parsed, checked, never executed as arbitrary Python."""

from __future__ import annotations

import math

import pytest
from hypothesis import given
from hypothesis import strategies as st

from twiplab.errors import ConfigError, ExpressionError
from twiplab.expr import parse_expression


def test_paper_bounds_evaluate_as_written():
    beta = parse_expression("abs(x4)/40 + 7/200*sin(x4)**2")
    gamma = parse_expression("217.6284*(11/200*abs(x2) + 6/125*sin(x2)**2) + 5.0")
    assert beta(0, 0, 0, 0, 2.0) == pytest.approx(2.0 / 40 + 7 / 200 * math.sin(2.0) ** 2)
    assert gamma(0, 0, -1.5, 0, 0) == pytest.approx(
        217.6284 * (11 / 200 * 1.5 + 6 / 125 * math.sin(1.5) ** 2) + 5
    )


def test_aliases_and_time():
    e = parse_expression("pitch + 2*wheel_rate + t")
    assert e(1.0, 0, 3.0, 5.0, 0) == pytest.approx(5.0 + 6.0 + 1.0)
    assert e.names == {"x3", "x2", "t"}


@given(st.floats(-10, 10), st.floats(-10, 10))
def test_matches_python_math(a, b):
    e = parse_expression("sin(x1)*cos(x2) - tanh(x1 - x2) + abs(x1)**0.5")
    expected = math.sin(a) * math.cos(b) - math.tanh(a - b) + abs(a) ** 0.5
    assert e(0.0, a, b, 0.0, 0.0) == pytest.approx(expected)


@pytest.mark.parametrize(
    "text, reason",
    [
        ("__import__('os').system('true')", "unknown function"),
        ("x1.__class__", "Attribute"),
        ("(lambda: 1)()", "Lambda"),
        ("[1][0]", "Subscript"),
        ("open('f')", "unknown function"),
        ("x5 + 1", "unknown variable 'x5'"),
        ("sin", "without calling"),
        ("x1 +", "does not parse"),
        ("'text'", "not a number"),
        ("sin(x=1)", "keyword"),
    ],
)
def test_refused_with_key_and_reason(text, reason):
    with pytest.raises(ConfigError) as err:
        parse_expression(text, "exp.yaml", "controller.beta")
    msg = str(err.value)
    assert msg.startswith("exp.yaml: controller.beta: ")
    assert reason in msg


@pytest.mark.parametrize(
    "text, reason",
    [
        ("9**9**9", "constant exponent"),
        ("10**10**10", "constant exponent"),
        ("x1**x2", "constant exponent"),
        ("x1**100", "too large"),
        ("-" * 10_000 + "1", "longer than 2000"),
        ("-" * 1990 + "1", "nested deeper than 64"),
        ("+".join(["x2"] * 600), "nested deeper than 64"),
        (" if x1 > 0 else ".join("1" * 100), "nested deeper than 64"),
        ("(" * 900 + "1" + ")" * 900, "nested"),
        ("1e999", "out of range"),
        ("atan2(x1)", "takes 2 arguments"),
        ("min(x1)", "takes 2 to 16 arguments"),
    ],
)
def test_hostile_expressions_are_refused_fast_in_one_line(text, reason):
    with pytest.raises(ConfigError) as err:
        parse_expression(text, "exp.yaml", "controller.beta")
    msg = str(err.value)
    assert reason in msg and "\n" not in msg and len(msg) < 300, msg


def test_an_unknown_name_is_not_echoed_in_full():
    with pytest.raises(ConfigError) as err:
        parse_expression("q" * 1500, "exp.yaml", "disturbance.tau_B")
    assert "unknown variable" in str(err.value) and len(str(err.value)) < 300


def test_numbers_are_floats_so_integer_arithmetic_cannot_blow_up():
    e = parse_expression("(9**9)**9 + 7/2 + 7 % 4")
    assert e(0, 0, 0, 0, 0) == pytest.approx(float(9**9) ** 9 + 3.5 + 3.0)
    assert isinstance(e(0, 0, 0, 0, 0), float)


def test_nan_or_overflow_at_run_time_raises_expression_error_with_key_and_time():
    e = parse_expression("log(x2) + exp(x3)", "exp.yaml", "disturbance.tau_W")
    assert e(0.0, 0.0, 1.0, 0.0, 0.0) == pytest.approx(1.0)
    for args, what in (((2.5, 0.0, -1.0, 0.0, 0.0), "failed"), ((2.5, 0.0, 1.0, 1e4, 0.0), "failed")):
        with pytest.raises(ExpressionError) as err:
            e(*args)
        assert err.value.key == "disturbance.tau_W" and err.value.t == 2.5 and what in str(err.value)
    inf = parse_expression("x1*1e300", "exp.yaml", "controller.gamma")
    with pytest.raises(ExpressionError, match=r"controller\.gamma: .* gave inf at t = 0 s"):
        inf(0.0, 1e10, 0.0, 0.0, 0.0)

"""Expressions in experiment files: parsed, checked, never executed as arbitrary Python."""

from __future__ import annotations

import math

import pytest
from hypothesis import given
from hypothesis import strategies as st

from twiplab.errors import ConfigError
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

"""Safe arithmetic expressions of time and state, as written in experiment files.

The uncertainty bounds β(t, x), γ(t, x) (paper eq. 9, 34) and the disturbances τ_B(t, x), τ_W(t, x) are
written as strings such as ``abs(x4)/40 + 7/200*sin(x4)**2``. They are parsed with :mod:`ast` and checked
against a whitelist *before* anything is compiled: only number literals, the variables below, the
operators ``+ - * / ** %``, unary ``+ -``, the ternary ``a if c else b`` with comparisons, and calls of
the functions below are accepted. No attribute access, subscripts, names outside the whitelist or
keyword arguments can get through, so a file cannot run arbitrary Python. The checked tree is then
compiled to a plain function of floats (fast enough to run inside the RK4 integrator at 1 kHz).

Variables: ``t`` (s); ``x1 x2 x3 x4`` (paper state: Ψ_W rad, Ψ̇_W rad/s, θ_p rad, θ̇_p rad/s) with the
aliases ``wheel_angle wheel_rate pitch pitch_rate``; constants ``pi`` and ``e``.
"""

from __future__ import annotations

import ast
import functools
import math
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

from twiplab.errors import ConfigError


def _sign(v: float) -> float:
    return (v > 0) - (v < 0)


def _sat(v: float) -> float:
    return max(-1.0, min(1.0, v))


FUNCTIONS: dict[str, Callable[..., float]] = {
    "sin": math.sin,
    "cos": math.cos,
    "tan": math.tan,
    "asin": math.asin,
    "acos": math.acos,
    "atan": math.atan,
    "atan2": math.atan2,
    "sinh": math.sinh,
    "cosh": math.cosh,
    "tanh": math.tanh,
    "exp": math.exp,
    "log": math.log,
    "sqrt": math.sqrt,
    "abs": abs,
    "sign": _sign,
    "sat": _sat,
    "min": min,
    "max": max,
    "hypot": math.hypot,
}
CONSTANTS = {"pi": math.pi, "e": math.e}
STATE_ALIASES = {"wheel_angle": "x1", "wheel_rate": "x2", "pitch": "x3", "pitch_rate": "x4"}
VARIABLES = ("t", "x1", "x2", "x3", "x4")

_BINOPS = (ast.Add, ast.Sub, ast.Mult, ast.Div, ast.Pow, ast.Mod)
_UNARY = (ast.UAdd, ast.USub)
_COMPARE = (ast.Lt, ast.LtE, ast.Gt, ast.GtE)


@dataclass(frozen=True)
class Expression:
    """A checked expression: ``fn(t, x1, x2, x3, x4) -> float``."""

    text: str
    fn: Callable[[float, float, float, float, float], float]
    names: frozenset[str]

    def __call__(self, t: float, x1: float, x2: float, x3: float, x4: float) -> float:
        return self.fn(t, x1, x2, x3, x4)


class _Check(ast.NodeVisitor):
    def __init__(self) -> None:
        self.names: set[str] = set()

    def generic_visit(self, node: ast.AST) -> None:
        raise ValueError(f"{type(node).__name__} is not allowed")

    def visit_Expression(self, node: ast.Expression) -> None:
        self.visit(node.body)

    def visit_Constant(self, node: ast.Constant) -> None:
        if isinstance(node.value, bool) or not isinstance(node.value, int | float):
            raise ValueError(f"literal {node.value!r} is not a number")

    def visit_Name(self, node: ast.Name) -> None:
        name = node.id
        if name in VARIABLES or name in CONSTANTS:
            self.names.add(name)
        elif name in STATE_ALIASES:
            self.names.add(STATE_ALIASES[name])
        elif name in FUNCTIONS:
            raise ValueError(f"function {name!r} used without calling it")
        else:
            allowed = ", ".join((*VARIABLES, *STATE_ALIASES))
            raise ValueError(f"unknown variable {name!r} (allowed: {allowed})")

    def visit_BinOp(self, node: ast.BinOp) -> None:
        if not isinstance(node.op, _BINOPS):
            raise ValueError(f"operator {type(node.op).__name__} is not allowed")
        self.visit(node.left)
        self.visit(node.right)

    def visit_UnaryOp(self, node: ast.UnaryOp) -> None:
        if not isinstance(node.op, _UNARY):
            raise ValueError(f"operator {type(node.op).__name__} is not allowed")
        self.visit(node.operand)

    def visit_Compare(self, node: ast.Compare) -> None:
        if not all(isinstance(op, _COMPARE) for op in node.ops):
            raise ValueError("only < <= > >= comparisons are allowed")
        self.visit(node.left)
        for c in node.comparators:
            self.visit(c)

    def visit_IfExp(self, node: ast.IfExp) -> None:
        self.visit(node.test)
        self.visit(node.body)
        self.visit(node.orelse)

    def visit_Call(self, node: ast.Call) -> None:
        if not isinstance(node.func, ast.Name) or node.func.id not in FUNCTIONS:
            what = node.func.id if isinstance(node.func, ast.Name) else type(node.func).__name__
            raise ValueError(f"unknown function {what!r} (allowed: {', '.join(sorted(FUNCTIONS))})")
        if node.keywords:
            raise ValueError(f"{node.func.id}() takes no keyword arguments")
        if not node.args:
            raise ValueError(f"{node.func.id}() needs an argument")
        for a in node.args:
            if isinstance(a, ast.Starred):
                raise ValueError("starred arguments are not allowed")
            self.visit(a)


class _Rename(ast.NodeTransformer):
    def visit_Name(self, node: ast.Name) -> ast.AST:
        if node.id in STATE_ALIASES:
            return ast.copy_location(ast.Name(id=STATE_ALIASES[node.id], ctx=ast.Load()), node)
        return node


def parse_expression(text: str | float | int, source: str = "<expression>", key: str = "") -> Expression:
    """Check and compile an expression; a bad one raises :class:`ConfigError` naming ``key``."""
    if isinstance(text, bool) or not isinstance(text, str | int | float):
        raise ConfigError(
            source, key, f"expected an expression string or a number, got {type(text).__name__}"
        )
    text = str(text).strip()
    if not text:
        raise ConfigError(source, key, "empty expression")
    try:
        tree = ast.parse(text, mode="eval")
    except SyntaxError as exc:
        raise ConfigError(source, key, f"expression {text!r} does not parse: {exc.msg}") from None
    checker = _Check()
    try:
        checker.visit(tree)
    except ValueError as exc:
        raise ConfigError(source, key, f"expression {text!r}: {exc}") from None
    tree = ast.fix_missing_locations(_Rename().visit(tree))
    lam = ast.Expression(
        body=ast.Lambda(
            args=ast.arguments(
                posonlyargs=[],
                args=[ast.arg(arg=n) for n in VARIABLES],
                kwonlyargs=[],
                kw_defaults=[],
                defaults=[],
            ),
            body=tree.body,
        )
    )
    ast.fix_missing_locations(lam)
    namespace = {"__builtins__": {}, **FUNCTIONS, **CONSTANTS}
    fn = eval(compile(lam, f"<{key or 'expression'}>", "eval"), namespace)  # checked tree only
    expr = Expression(text=text, fn=fn, names=frozenset(checker.names))
    try:
        value = expr(0.0, 0.0, 0.0, 0.0, 0.0)
        float(value)
    except (ArithmeticError, ValueError, TypeError) as exc:
        # Evaluation at the origin may legitimately fail (e.g. log(x2)); probe a generic point too.
        try:
            float(expr(0.1, 0.1, 0.1, 0.1, 0.1))
        except (ArithmeticError, ValueError, TypeError):
            raise ConfigError(source, key, f"expression {text!r} cannot be evaluated: {exc}") from None
    return expr


def _reduce(op: Any) -> Callable[..., Any]:
    return lambda *args: functools.reduce(op, args)


def _array_namespace() -> dict[str, Any]:
    import numpy as np

    return {
        "__builtins__": {},
        "sin": np.sin, "cos": np.cos, "tan": np.tan, "asin": np.arcsin, "acos": np.arccos,
        "atan": np.arctan, "atan2": np.arctan2, "sinh": np.sinh, "cosh": np.cosh, "tanh": np.tanh,
        "exp": np.exp, "log": np.log, "sqrt": np.sqrt, "abs": np.abs, "sign": np.sign,
        "sat": lambda v: np.clip(v, -1.0, 1.0), "min": _reduce(np.minimum), "max": _reduce(np.maximum),
        "hypot": np.hypot, "_where": np.where, "_and": _reduce(np.logical_and), **CONSTANTS,
    }  # fmt: skip


class _ToArrays(ast.NodeTransformer):
    """``a if c else b`` → ``where(c, a, b)``; ``a < b < c`` → ``and(a < b, b < c)``: element-wise."""

    def visit_IfExp(self, node: ast.IfExp) -> ast.AST:
        self.generic_visit(node)
        args = [node.test, node.body, node.orelse]
        return ast.copy_location(ast.Call(ast.Name("_where", ast.Load()), args, []), node)

    def visit_Compare(self, node: ast.Compare) -> ast.AST:
        self.generic_visit(node)
        if len(node.ops) == 1:
            return node
        operands = [node.left, *node.comparators]
        pairs: list[ast.expr] = [
            ast.Compare(operands[i], [op], [operands[i + 1]]) for i, op in enumerate(node.ops)
        ]
        return ast.copy_location(ast.Call(ast.Name("_and", ast.Load()), pairs, []), node)


@functools.lru_cache(maxsize=256)
def _compile_array(text: str) -> Callable[..., Any]:
    tree = ast.parse(text, mode="eval")
    _Check().visit(tree)  # the same whitelist as parse_expression
    body = _ToArrays().visit(_Rename().visit(tree)).body
    args = ast.arguments(posonlyargs=[], args=[ast.arg(arg=n) for n in VARIABLES], kwonlyargs=[],
                         kw_defaults=[], defaults=[])  # fmt: skip
    lam = ast.fix_missing_locations(ast.Expression(body=ast.Lambda(args=args, body=body)))
    return eval(compile(lam, "<array expression>", "eval"), _array_namespace())  # type: ignore[no-any-return]


def array_function(expr: Expression) -> Callable[..., Any]:
    """``expr`` element-wise on numpy arrays (many runs at once): ``fn(t, x1, x2, x3, x4)``, arguments
    broadcasting; the same checked expression as :attr:`Expression.fn`, with numpy's functions."""
    return _compile_array(expr.text)


def constant(value: float) -> Expression:
    """An expression that is always ``value``."""
    v = float(value)
    return Expression(text=repr(v), fn=lambda t, x1, x2, x3, x4: v, names=frozenset())

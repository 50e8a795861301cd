"""Safe arithmetic expressions of time and state, as written in experiment files.

The uncertainty bounds β(t, x), γ(t, x) (paper eq. 9, 34) and the disturbances τ_B(t, x), τ_W(t, x) are
written as strings such as ``abs(x4)/40 + 7/200*sin(x4)**2``. They are parsed with :mod:`ast` and checked
against a whitelist *before* anything is compiled: only number literals, the variables below, the
operators ``+ - * / ** %``, unary ``+ -``, the ternary ``a if c else b`` with comparisons, and calls of
the functions below are accepted. No attribute access, subscripts, names outside the whitelist or
keyword arguments can get through, so a file cannot run arbitrary Python. The checked tree is then
compiled to a plain function of floats (fast enough to run inside the RK4 integrator at 1 kHz).

Hostile text is refused fast and in one line: at most 2,000 characters, 64 levels of nesting and 1,000
nodes; ``**`` only with a constant exponent of magnitude ≤ 64 (``9**9**9`` is refused, not computed); every
number is computed as a float (no unbounded integers); echoed text is cut to ~80 characters. At run time an
expression that gives NaN, ±inf or a math error raises :class:`~twiplab.errors.ExpressionError` naming its
key and the time.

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

from twiplab.errors import ConfigError, ExpressionError


def _sign(v: float) -> float:
    return (v > 0) - (v < 0)


def _sat(v: float) -> float:
    return max(-1.0, min(1.0, v))


# arity of each function: (fewest, most) arguments
_ARITY = {"atan2": (2, 2), "hypot": (1, 8), "min": (2, 16), "max": (2, 16)}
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

MAX_CHARS = 2000
MAX_DEPTH = 64
MAX_NODES = 1000
MAX_EXPONENT = 64.0
NUMBER_LIMIT = 1e300

_BINOPS = (ast.Add, ast.Sub, ast.Mult, ast.Div, ast.Pow, ast.Mod)
_UNARY = (ast.UAdd, ast.USub)
_COMPARE = (ast.Lt, ast.LtE, ast.Gt, ast.GtE)


def _short(text: str, limit: int = 80) -> str:
    """``text`` quoted and cut to ``limit`` characters (an error line never echoes a huge input)."""
    text = text if len(text) <= 4 * limit else text[: 4 * limit]
    q = repr(text)
    return q if len(q) <= limit else q[: limit - 2] + "…'"


@dataclass(frozen=True)
class Expression:
    """A checked expression: ``fn(t, x1, x2, x3, x4) -> float``; ``fn`` raises :class:`ExpressionError`
    (naming ``key`` and t) where the value is NaN, ±inf or a math error."""

    text: str
    fn: Callable[[float, float, float, float, float], float]
    names: frozenset[str]
    key: str = ""

    def __call__(self, t: float, x1: float, x2: float, x3: float, x4: float) -> float:
        return self.fn(t, x1, x2, x3, x4)

    def __reduce__(self) -> tuple[object, tuple[str, str, str]]:
        # pickled as its text (the compiled function is rebuilt), e.g. for worker processes
        return (parse_expression, (self.text, "<expression>", self.key))


class _Check(ast.NodeVisitor):
    def __init__(self) -> None:
        self.names: set[str] = set()

    def generic_visit(self, node: ast.AST) -> None:
        raise ValueError(f"{type(node).__name__} is not allowed")

    def visit_Expression(self, node: ast.Expression) -> None:
        self.visit(node.body)

    def visit_Constant(self, node: ast.Constant) -> None:
        if isinstance(node.value, bool) or not isinstance(node.value, int | float):
            raise ValueError(f"literal {_short(repr(node.value), 40)} is not a number")
        if not abs(node.value) <= NUMBER_LIMIT:  # also NaN
            raise ValueError(f"number {_short(repr(node.value), 40)} is out of range")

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
            raise ValueError(f"unknown variable {_short(name, 40)} (allowed: {allowed})")

    def visit_BinOp(self, node: ast.BinOp) -> None:
        if not isinstance(node.op, _BINOPS):
            raise ValueError(f"operator {type(node.op).__name__} is not allowed")
        if isinstance(node.op, ast.Pow):
            exponent = _constant_value(node.right)
            if exponent is None:
                raise ValueError("** needs a constant exponent (e.g. x4**2)")
            if abs(exponent) > MAX_EXPONENT:
                raise ValueError(f"** exponent {exponent:g} is too large (at most {MAX_EXPONENT:g})")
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
            raise ValueError(f"unknown function {_short(what, 40)} (allowed: {', '.join(sorted(FUNCTIONS))})")
        name = node.func.id
        if node.keywords:
            raise ValueError(f"{name}() takes no keyword arguments")
        lo, hi = _ARITY.get(name, (1, 1))
        if not lo <= len(node.args) <= hi:
            want = str(lo) if lo == hi else f"{lo} to {hi}"
            raise ValueError(f"{name}() takes {want} argument{'s' if hi > 1 else ''}, got {len(node.args)}")
        for a in node.args:
            if isinstance(a, ast.Starred):
                raise ValueError("starred arguments are not allowed")
            self.visit(a)


def _constant_value(node: ast.AST) -> float | None:
    """The value of a number literal, optionally signed (None: not a constant)."""
    sign = 1.0
    while isinstance(node, ast.UnaryOp) and isinstance(node.op, _UNARY):
        if isinstance(node.op, ast.USub):
            sign = -sign
        node = node.operand
    if (
        isinstance(node, ast.Constant)
        and isinstance(node.value, int | float)
        and not isinstance(node.value, bool)
    ):
        return sign * float(node.value)
    return None


def _measure(tree: ast.AST) -> tuple[int, int]:
    """(depth, nodes) of a tree, without recursion."""
    deepest, count = 0, 0
    stack = [(tree, 1)]
    while stack:
        node, depth = stack.pop()
        count += 1
        deepest = max(deepest, depth)
        if count > MAX_NODES or deepest > MAX_DEPTH:
            break
        stack.extend((child, depth + 1) for child in ast.iter_child_nodes(node))
    return deepest, count


class _Rewrite(ast.NodeTransformer):
    """State aliases to x1..x4; every number to a float (arithmetic stays in floats: bounded and fast)."""

    def visit_Name(self, node: ast.Name) -> ast.AST:
        if node.id in STATE_ALIASES:
            return ast.copy_location(ast.Name(id=STATE_ALIASES[node.id], ctx=ast.Load()), node)
        return node

    def visit_Constant(self, node: ast.Constant) -> ast.AST:
        return ast.copy_location(ast.Constant(value=float(node.value)), node)  # type: ignore[arg-type]


def _guarded(
    raw: Callable[[float, float, float, float, float], float], key: str, text: str
) -> Callable[[float, float, float, float, float], float]:
    shown = _short(text, 60)

    def fn(t: float, x1: float, x2: float, x3: float, x4: float) -> float:
        try:
            value = raw(t, x1, x2, x3, x4)
        except (ArithmeticError, ValueError) as exc:
            raise ExpressionError(key, t, f"{shown} failed ({exc})") from None
        if value - value != 0.0:  # NaN or ±inf
            raise ExpressionError(key, t, f"{shown} gave {value}")
        return value

    return fn


def parse_expression(text: str | float | int, source: str = "<expression>", key: str = "") -> Expression:
    """Check and compile an expression; a bad one raises :class:`ConfigError` naming ``key``."""
    if isinstance(text, bool) or not isinstance(text, str | int | float):
        raise ConfigError(
            source, key, f"expected an expression string or a number, got {type(text).__name__}"
        )
    if not isinstance(text, str) and not abs(text) <= NUMBER_LIMIT:
        raise ConfigError(source, key, f"expected a finite number, got {text!r}")
    text = str(text).strip()
    if not text:
        raise ConfigError(source, key, "empty expression")
    if len(text) > MAX_CHARS:
        raise ConfigError(source, key, f"expression longer than {MAX_CHARS} characters")
    try:
        tree = ast.parse(text, mode="eval")
    except SyntaxError as exc:
        raise ConfigError(source, key, f"expression {_short(text)} does not parse: {exc.msg}") from None
    except (RecursionError, MemoryError, ValueError, OverflowError):
        raise ConfigError(source, key, f"expression {_short(text)} is nested too deeply") from None
    depth, nodes = _measure(tree)
    if depth > MAX_DEPTH:
        raise ConfigError(source, key, f"expression {_short(text)} is nested deeper than {MAX_DEPTH} levels")
    if nodes > MAX_NODES:
        raise ConfigError(source, key, f"expression {_short(text)} has more than {MAX_NODES} parts")
    checker = _Check()
    try:
        checker.visit(tree)
    except ValueError as exc:
        raise ConfigError(source, key, f"expression {_short(text)}: {exc}") from None
    tree = ast.fix_missing_locations(_Rewrite().visit(tree))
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
    try:
        raw = eval(compile(lam, f"<{key or 'expression'}>", "eval"), namespace)  # checked tree only
    except (RecursionError, MemoryError, ValueError):
        raise ConfigError(source, key, f"expression {_short(text)} is too complex") from None
    expr = Expression(text=text, fn=_guarded(raw, key, text), names=frozenset(checker.names), key=key)
    try:
        float(expr(0.0, 0.0, 0.0, 0.0, 0.0))
    except (ExpressionError, TypeError) as exc:
        # Evaluation at the origin may legitimately fail (e.g. log(x2)); probe a generic point too.
        try:
            float(expr(0.1, 0.1, 0.1, 0.1, 0.1))
        except (ExpressionError, TypeError):
            why = exc.problem if isinstance(exc, ExpressionError) else str(exc)
            raise ConfigError(source, key, f"expression cannot be evaluated: {why}") from None
    return expr


# -- the same expressions on numpy arrays (the batch simulator: many runs at once) ------------------------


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
        "hypot": _reduce(np.hypot), "_where": np.where, "_and": _reduce(np.logical_and), **CONSTANTS,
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
def _compile_array(text: str, key: str) -> Callable[..., Any]:
    import numpy as np

    tree = ast.parse(text, mode="eval")
    _Check().visit(tree)  # the text passed parse_expression: the same whitelist, checked again
    body = _ToArrays().visit(_Rewrite().visit(tree)).body
    args = ast.arguments(posonlyargs=[], args=[ast.arg(arg=n) for n in VARIABLES], kwonlyargs=[],
                         kw_defaults=[], defaults=[])  # fmt: skip
    lam = ast.fix_missing_locations(ast.Expression(body=ast.Lambda(args=args, body=body)))
    raw = eval(compile(lam, f"<{key or 'expression'} on arrays>", "eval"), _array_namespace())
    shown = _short(text, 60)

    def fn(t: Any, x1: Any, x2: Any, x3: Any, x4: Any) -> Any:
        with np.errstate(all="ignore"):
            value = raw(t, x1, x2, x3, x4)
        if not np.isfinite(value).all():  # as the float path: NaN or ±inf is an error, never a value
            bad = ~np.isfinite(np.broadcast_to(value, np.shape(x3) or (1,)))
            first = np.flatnonzero(bad)[0]
            when = float(np.broadcast_to(t, np.shape(x3) or (1,))[first])
            problem = f"{shown} gave {np.ravel(value)[first % np.size(value)]}"
            raise ExpressionError(key, when, problem, runs=bad)
        return value

    return fn


def array_function(expr: Expression) -> Callable[..., Any]:
    """``expr`` element-wise on numpy arrays (many runs at once): ``fn(t, x1, x2, x3, x4)``, arguments
    broadcasting; the same checked expression as :attr:`Expression.fn`, with numpy's functions (which may
    differ from :mod:`math`'s in the last bit), raising :class:`ExpressionError` where a value is not
    finite, as the float path does."""
    return _compile_array(expr.text, expr.key)

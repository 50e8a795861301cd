"""The experiment's expressions (β, γ of eq. 34) compiled from their checked AST to single-precision C."""

from __future__ import annotations

import ast
import math

import numpy as np

from twiplab.expr import CONSTANTS, STATE_ALIASES

# expression function -> (C function, number of arguments; None = 2 or more, folded pairwise)
_C_FUNCTIONS: dict[str, tuple[str, int | None]] = {
    "sin": ("sinf", 1),
    "cos": ("cosf", 1),
    "tan": ("tanf", 1),
    "asin": ("asinf", 1),
    "acos": ("acosf", 1),
    "atan": ("atanf", 1),
    "atan2": ("atan2f", 2),
    "sinh": ("sinhf", 1),
    "cosh": ("coshf", 1),
    "tanh": ("tanhf", 1),
    "exp": ("expf", 1),
    "log": ("logf", 1),
    "sqrt": ("sqrtf", 1),
    "abs": ("fabsf", 1),
    "sign": ("twip_signf", 1),
    "sat": ("twip_satf", 1),
    "min": ("fminf", None),
    "max": ("fmaxf", None),
    "hypot": ("hypotf", 2),
}
_BINARY = {ast.Add: "+", ast.Sub: "-", ast.Mult: "*", ast.Div: "/"}
_COMPARE = {ast.Lt: "<", ast.LtE: "<=", ast.Gt: ">", ast.GtE: ">="}
_FLOAT32_MAX = float(np.finfo(np.float32).max)
_FLOAT32_TINY = float(np.finfo(np.float32).tiny)


class NotExpressible(ValueError):
    """The expression uses something single-precision C cannot express (the message says what)."""


def float_literal(value: float) -> str:
    """A C float literal that rounds to the same float32 as ``value`` (refuses what float32 cannot hold)."""
    v = float(value)
    if not math.isfinite(v) or abs(v) > _FLOAT32_MAX:
        raise NotExpressible(f"the number {value!r} does not fit single precision (max {_FLOAT32_MAX:.4g})")
    if v != 0.0 and abs(v) < _FLOAT32_TINY:
        raise NotExpressible(f"the number {value!r} underflows single precision (|x| >= {_FLOAT32_TINY:.4g})")
    text = repr(v)
    if "e" not in text and "." not in text:
        text += ".0"
    return text + "f"


class _ToC:
    def __init__(self) -> None:
        self.uses_helpers = False

    def emit(self, node: ast.AST) -> str:
        if isinstance(node, ast.Expression):
            return self.emit(node.body)
        if isinstance(node, ast.Constant):
            if isinstance(node.value, bool) or not isinstance(node.value, int | float):
                raise NotExpressible(f"literal {node.value!r} is not a number")
            return float_literal(node.value)
        if isinstance(node, ast.Name):
            name = STATE_ALIASES.get(node.id, node.id)
            if name in CONSTANTS:
                return float_literal(CONSTANTS[name])
            if name in ("t", "x1", "x2", "x3", "x4"):
                return name
            raise NotExpressible(f"unknown variable {node.id!r}")
        if isinstance(node, ast.UnaryOp):
            operand = self.emit(node.operand)
            if isinstance(node.op, ast.USub):
                return f"(-{operand})"
            if isinstance(node.op, ast.UAdd):
                return operand
            raise NotExpressible(f"operator {type(node.op).__name__}")
        if isinstance(node, ast.BinOp):
            left, right = self.emit(node.left), self.emit(node.right)
            op = type(node.op)
            if op in _BINARY:
                return f"({left} {_BINARY[op]} {right})"
            if op is ast.Pow:
                exponent = node.right
                if isinstance(exponent, ast.Constant) and exponent.value in (2, 2.0):
                    self.uses_helpers = True
                    return f"twip_sqf({left})"
                return f"powf({left}, {right})"
            if op is ast.Mod:  # Python's floored modulo, not C's fmodf
                self.uses_helpers = True
                return f"twip_floor_modf({left}, {right})"
            raise NotExpressible(f"operator {op.__name__}")
        if isinstance(node, ast.Compare):
            parts = []
            left = self.emit(node.left)
            for cmp, comparator in zip(node.ops, node.comparators, strict=True):
                symbol = _COMPARE.get(type(cmp))
                if symbol is None:
                    raise NotExpressible(f"comparison {type(cmp).__name__}")
                right = self.emit(comparator)
                parts.append(f"({left} {symbol} {right})")
                left = right
            return "((float)(" + " && ".join(parts) + "))"
        if isinstance(node, ast.IfExp):
            return f"(({self.emit(node.test)}) != 0.0f ? {self.emit(node.body)} : {self.emit(node.orelse)})"
        if isinstance(node, ast.Call):
            if not isinstance(node.func, ast.Name) or node.func.id not in _C_FUNCTIONS:
                raise NotExpressible("a call of something other than the expression functions")
            c_name, arity = _C_FUNCTIONS[node.func.id]
            args = [self.emit(a) for a in node.args]
            if c_name.startswith("twip_"):
                self.uses_helpers = True
            if arity is None:
                if len(args) < 2:
                    raise NotExpressible(f"{node.func.id}() of {len(args)} argument(s): C needs at least 2")
                out = args[0]
                for a in args[1:]:
                    out = f"{c_name}({out}, {a})"
                return out
            if len(args) != arity:
                raise NotExpressible(f"{node.func.id}() takes {arity} argument(s), got {len(args)}")
            return f"{c_name}({', '.join(args)})"
        raise NotExpressible(f"{type(node).__name__} has no C form")


def expression_to_c(text: str) -> str:
    """The C (float) expression for a checked expression's text, in the variables t, x1..x4."""
    return _ToC().emit(ast.parse(text.strip(), mode="eval"))

"""Expressions of a model file, parsed into sympy without running any code.

`parse_expression` walks the tree built by ``ast.parse(mode="eval")`` — a parse that
never executes anything — accepting only numbers, known names, ``+ - * / **``, unary
signs and calls to a fixed table of functions (`FUNCTIONS`), and builds sympy objects
directly. ``sympify`` and ``parse_expr`` are never used: they call ``eval``.
"""

from __future__ import annotations

import ast
import math
from collections.abc import Mapping
from typing import Any

import sympy as sp

from cosim.errors import ModelFileError

__all__ = ["parse_expression", "FUNCTIONS", "CONSTANTS", "MAX_LENGTH", "MAX_DEPTH"]


#: The only functions an expression may call (sympy's of the same name), with their
#: accepted numbers of arguments.
_CALLABLE = "sin cos tan exp log sqrt tanh atan2 Abs sign Min Max".split()


_ARITIES = {"atan2": (2, 2), "Min": (2, 8), "Max": (2, 8)}  # the others take one


FUNCTIONS: dict[str, tuple[Any, int, int]] = {
    name: (getattr(sp, name), *_ARITIES.get(name, (1, 1))) for name in _CALLABLE
}


CONSTANTS = {"pi": sp.pi}


#: Longest expression accepted [characters]; deepest tree and bracket nesting accepted.
MAX_LENGTH = 2000


MAX_DEPTH = 48


#: Largest exponent applied to a number: keeps ``9**9**9`` from computing for hours.
MAX_NUMERIC_EXPONENT = 1024


_BINOPS = {ast.Add: "+", ast.Sub: "-", ast.Mult: "*", ast.Div: "/", ast.Pow: "**"}


_ACCEPTED = "numbers, names, + - * / **, unary - and calls to " + ", ".join(FUNCTIONS)


def _token(text: str, node: ast.AST) -> str:
    seg = ast.get_source_segment(text, node) or type(node).__name__
    return seg if len(seg) <= 60 else seg[:57] + "..."


def parse_expression(text: object, names: Mapping[str, sp.Basic], *, where: str) -> sp.Expr:
    """Parse an arithmetic expression into sympy without evaluating any Python.

    Parameters
    ----------
    text : str or number
        The expression, e.g. ``"(k*(u1 - q) - b*q_dot + tau_damper)/m"``; an int or
        float is taken as a number.
    names : mapping
        Name -> sympy object each accepted name stands for; any other name is refused.
    where : str
        ``"<file>: <field>"``, the start of every error message.

    Raises
    ------
    ModelFileError
        One line naming ``where`` and the offending token: attributes, subscripts,
        lambdas, comprehensions, strings, dunder or unknown names, unknown functions,
        keyword arguments, over-long input or too deep nesting.
    """
    if isinstance(text, bool):
        raise ModelFileError(f"{where}: {text!r} is a boolean, not an expression")
    if isinstance(text, int | float):
        if not math.isfinite(text):
            raise ModelFileError(f"{where}: {text!r} is not a finite number")
        return sp.Integer(text) if isinstance(text, int) else sp.Float(text)
    if not isinstance(text, str):
        raise ModelFileError(f"{where}: expected a number or an expression string, not {text!r}")
    if len(text) > MAX_LENGTH:
        raise ModelFileError(
            f"{where}: expression of {len(text)} characters is too long (accepted: at most "
            f"{MAX_LENGTH})"
        )
    # Brackets leave no node in the tree: count their nesting before the parser sees them.
    depth = deepest = 0
    for ch in text:
        if ch in "([{":
            depth += 1
            deepest = max(deepest, depth)
        elif ch in ")]}":
            depth -= 1
    if deepest > MAX_DEPTH:
        raise ModelFileError(
            f"{where}: brackets nested {deepest} deep (accepted: at most {MAX_DEPTH})"
        )
    try:
        tree = ast.parse(text.strip(), mode="eval")
    except (SyntaxError, ValueError, MemoryError, RecursionError) as exc:
        msg = getattr(exc, "msg", None) or type(exc).__name__
        raise ModelFileError(f"{where}: {text!r} is not an expression ({msg})") from None
    return _Builder(text.strip(), names, where).build(tree.body, 0)


class _Builder:
    """Turns a whitelisted expression tree into sympy, refusing everything else."""

    def __init__(self, text: str, names: Mapping[str, sp.Basic], where: str) -> None:
        self.text = text
        self.names = names
        self.where = where

    def fail(self, what: str, node: ast.AST, hint: str = "") -> ModelFileError:
        tail = hint or f"accepted: {_ACCEPTED}"
        return ModelFileError(f"{self.where}: {what} {_token(self.text, node)!r} ({tail})")

    def build(self, node: ast.AST, depth: int) -> sp.Expr:
        if depth > MAX_DEPTH:
            raise self.fail("expression nested too deep at", node, f"at most {MAX_DEPTH} levels")
        if isinstance(node, ast.Constant):
            v = node.value
            if isinstance(v, str | bytes):
                raise self.fail("string", node, "a model file's expressions hold no text")
            if isinstance(v, bool) or not isinstance(v, int | float):
                raise self.fail("constant", node, "accepted: int or float numbers")
            if isinstance(v, float) and not math.isfinite(v):
                raise self.fail("non-finite number", node)
            return sp.Integer(v) if isinstance(v, int) else sp.Float(v)
        if isinstance(node, ast.Name):
            return self.name(node)
        if isinstance(node, ast.UnaryOp) and isinstance(node.op, ast.USub | ast.UAdd):
            arg = self.build(node.operand, depth + 1)
            return -arg if isinstance(node.op, ast.USub) else arg
        if isinstance(node, ast.BinOp) and type(node.op) in _BINOPS:
            a = self.build(node.left, depth + 1)
            b = self.build(node.right, depth + 1)
            op = type(node.op)
            if op is ast.Add:
                return a + b
            if op is ast.Sub:
                return a - b
            if op is ast.Mult:
                return a * b
            if op is ast.Div:
                if b == 0:
                    raise self.fail("division by zero in", node, "divide by a non-zero value")
                return a / b
            if a.is_Number and b.is_Number and abs(b) > MAX_NUMERIC_EXPONENT:
                raise self.fail(
                    "numeric power", node, f"exponents of numbers at most {MAX_NUMERIC_EXPONENT}"
                )
            return a**b
        if isinstance(node, ast.Call):
            return self.call(node, depth)
        kinds = {
            ast.Attribute: "attribute access",
            ast.Subscript: "subscript",
            ast.Lambda: "lambda",
            ast.ListComp: "comprehension",
            ast.SetComp: "comprehension",
            ast.DictComp: "comprehension",
            ast.GeneratorExp: "comprehension",
            ast.JoinedStr: "string",
            ast.Compare: "comparison",
            ast.BoolOp: "boolean operator",
            ast.IfExp: "conditional",
            ast.NamedExpr: "assignment",
        }
        what = next((w for k, w in kinds.items() if isinstance(node, k)), None)
        if what is None:
            op = getattr(node, "op", None)
            what = f"operator {type(op).__name__}" if op is not None else type(node).__name__
        raise self.fail(f"{what}", node)

    def name(self, node: ast.Name) -> sp.Expr:
        n = node.id
        if n.startswith("__") or n.endswith("__"):
            raise self.fail("dunder name", node, "names may not start or end with '__'")
        if n in self.names:
            return self.names[n]  # type: ignore[return-value]
        if n in CONSTANTS:
            return CONSTANTS[n]
        if n in FUNCTIONS:
            raise self.fail("function used without a call:", node, f"write {n}(...)")
        known = ", ".join(sorted(self.names)) or "none"
        raise self.fail("unknown name", node, f"accepted names: {known}, pi")

    def call(self, node: ast.Call, depth: int) -> sp.Expr:
        f = node.func
        if not isinstance(f, ast.Name) or f.id not in FUNCTIONS:
            if isinstance(f, ast.Name) and (f.id.startswith("__") or f.id.endswith("__")):
                raise self.fail("call of dunder name", f, f"accepted functions: {_fnames()}")
            raise self.fail("call of", f, f"accepted functions: {_fnames()}")
        if node.keywords:
            raise self.fail("keyword argument in", node, "arguments are positional")
        if any(isinstance(a, ast.Starred) for a in node.args):
            raise self.fail("starred argument in", node, "arguments are positional")
        fn, lo, hi = FUNCTIONS[f.id]
        if not lo <= len(node.args) <= hi:
            want = f"{lo}" if lo == hi else f"{lo} to {hi}"
            raise self.fail(f"{f.id} with {len(node.args)} arguments:", node, f"takes {want}")
        return fn(*(self.build(a, depth + 1) for a in node.args))


def _fnames() -> str:
    return ", ".join(FUNCTIONS)

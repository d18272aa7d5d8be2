"""Safe arithmetic expressions over the agent's state, parsed into CasADi.

The unmodelled dynamics Δ_i(χ_i) of eq. (1) are data in a scenario file, written
as strings such as ``"0.2*u**2 + 0.3*v"``. They are parsed with :mod:`ast` and
translated node by node; nothing is evaluated as Python.
"""

from __future__ import annotations

import ast
import math
from typing import Callable, Mapping

import casadi as ca

from .tomlio import did_you_mean

__all__ = [
    "STATE_SYMBOLS",
    "FUNCTIONS",
    "MAX_LENGTH",
    "ExpressionError",
    "parse_expression",
    "check_expression",
    "evaluate_expression",
]

#: Names an expression may use: body velocities and global pose of the agent.
STATE_SYMBOLS: tuple[str, ...] = ("u", "v", "r", "x", "y", "psi")

#: Functions an expression may call.
FUNCTIONS: Mapping[str, Callable] = {
    "sin": ca.sin,
    "cos": ca.cos,
    "tan": ca.tan,
    "exp": ca.exp,
    "log": ca.log,
    "sqrt": ca.sqrt,
    "abs": ca.fabs,
    "tanh": ca.tanh,
    "atan": ca.atan,
    "atan2": ca.atan2,
    "sign": ca.sign,
}

#: Number of arguments of each function (all take one except ``atan2``).
_ARITY = {name: (2 if name == "atan2" else 1) for name in FUNCTIONS}

_CONSTANTS = {"pi": math.pi, "e": math.e}

#: Longest expression string accepted (Δ terms are short formulas, not programs).
MAX_LENGTH = 1000

_BINOPS = {
    ast.Add: lambda a, b: a + b,
    ast.Sub: lambda a, b: a - b,
    ast.Mult: lambda a, b: a * b,
    ast.Div: lambda a, b: a / b,
    ast.Pow: lambda a, b: a**b,
}


class ExpressionError(ValueError):
    """Raised by :func:`parse_expression`; the scenario loader adds the field path."""


def _show(text: str, n: int = 60) -> str:
    """``repr`` of ``text``, shortened for messages."""
    return repr(text) if len(text) <= n else repr(text[:n]) + f"... ({len(text)} characters)"


def _translate(node: ast.AST, env: Mapping[str, ca.SX]):
    # numbers become casadi.DM, so that constant arithmetic (1/0, 2**1e10, (-8)**(1/3))
    # gives inf/nan like the symbolic case instead of raising Python exceptions
    if isinstance(node, ast.Expression):
        return _translate(node.body, env)
    if isinstance(node, ast.Constant) and isinstance(node.value, (int, float)) and not isinstance(
        node.value, bool
    ):
        try:
            return ca.DM(float(node.value))
        except OverflowError:
            raise ExpressionError(f"number {str(node.value)[:20]}... is too large") from None
    if isinstance(node, ast.Name):
        if node.id in env:
            return env[node.id]
        if node.id in _CONSTANTS:
            return ca.DM(_CONSTANTS[node.id])
        allowed = (*STATE_SYMBOLS, *_CONSTANTS)
        raise ExpressionError(
            f"unknown symbol {node.id!r}; allowed: {', '.join(allowed)}{did_you_mean(node.id, allowed)}"
        )
    if isinstance(node, ast.BinOp) and type(node.op) in _BINOPS:
        return _BINOPS[type(node.op)](_translate(node.left, env), _translate(node.right, env))
    if isinstance(node, ast.UnaryOp) and isinstance(node.op, (ast.USub, ast.UAdd)):
        val = _translate(node.operand, env)
        return -val if isinstance(node.op, ast.USub) else val
    if isinstance(node, ast.Call):
        if not isinstance(node.func, ast.Name) or node.func.id not in FUNCTIONS:
            name = node.func.id if isinstance(node.func, ast.Name) else ast.unparse(node.func)
            raise ExpressionError(
                f"unknown function {name!r}; allowed: {', '.join(sorted(FUNCTIONS))}"
                f"{did_you_mean(name, FUNCTIONS)}"
            )
        fname = node.func.id
        if node.keywords:
            raise ExpressionError(f"keyword arguments are not allowed (in {fname}())")
        if len(node.args) != _ARITY[fname]:
            n = _ARITY[fname]
            raise ExpressionError(
                f"{fname}() takes {n} argument{'s' if n > 1 else ''}, got {len(node.args)}"
            )
        args = [_translate(a, env) for a in node.args]
        try:
            return FUNCTIONS[fname](*args)
        except (TypeError, NotImplementedError, RuntimeError) as exc:
            first = str(exc).strip().splitlines()[0] if str(exc).strip() else type(exc).__name__
            raise ExpressionError(f"bad call to {fname}(): {first}") from None
    raise ExpressionError(f"unsupported syntax {ast.unparse(node)[:60]!r}")


def parse_expression(text: str, env: Mapping[str, ca.SX]) -> ca.SX:
    """Translate an arithmetic expression string into a CasADi SX expression.

    Parameters
    ----------
    text : str
        Expression over the names in ``env`` (and ``pi``, ``e``), using ``+ - * / **``
        and the functions in :data:`FUNCTIONS`.
    env : mapping of str to casadi.SX
        The symbols the expression may reference.

    Returns
    -------
    casadi.SX
        Scalar expression.

    Raises
    ------
    ExpressionError
        If the string does not parse, or uses an unknown symbol, function or syntax.
    """
    if isinstance(text, bool) or not isinstance(text, str):
        kind = {bool: "boolean", list: "array", dict: "table"}.get(type(text), type(text).__name__)
        raise ExpressionError(f"must be an expression string, got {kind}")
    if len(text) > MAX_LENGTH:
        raise ExpressionError(f"is too long ({len(text)} characters; at most {MAX_LENGTH})")
    try:
        tree = ast.parse(text.strip() or "0", mode="eval")
    except SyntaxError as exc:
        raise ExpressionError(f"does not parse: {exc.msg} in {_show(text)}") from None
    except (ValueError, MemoryError, RecursionError):
        raise ExpressionError(f"does not parse (too deeply nested or malformed): {_show(text)}") from None
    try:
        return ca.SX(_translate(tree, env))
    except RecursionError:
        raise ExpressionError(f"is too deeply nested: {_show(text)}") from None


def check_expression(text: str) -> None:
    """Raise :class:`ExpressionError` if ``text`` is not a valid Δ expression."""
    env = {name: ca.SX.sym(name) for name in STATE_SYMBOLS}
    parse_expression(text, env)


def evaluate_expression(text: str, values: Mapping[str, float]) -> float:
    """Value of a Δ expression at a state, e.g. ``{"u": 0, "v": 0, ...}`` (may be inf/nan).

    Raises
    ------
    ExpressionError
        As :func:`parse_expression`.
    """
    syms = {name: ca.SX.sym(name) for name in STATE_SYMBOLS}
    expr = parse_expression(text, syms)
    f = ca.Function("delta", [ca.vertcat(*syms.values())], [expr])
    return float(f([float(values.get(name, 0.0)) for name in STATE_SYMBOLS]))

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

__all__ = ["STATE_SYMBOLS", "FUNCTIONS", "parse_expression", "check_expression"]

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

_CONSTANTS = {"pi": math.pi, "e": math.e}

_BINOPS = {
    ast.Add: lambda a, b: a + b,
    ast.Sub: lambda a, b: a - b,
    ast.Mult: lambda a, b: a * b,
    ast.Div: lambda a, b: a / b,
    ast.Pow: lambda a, b: a**b,
}


class ExpressionError(ValueError):
    """Raised by :func:`parse_expression`; the scenario loader adds the field path."""


def _translate(node: ast.AST, env: Mapping[str, ca.SX]):
    if isinstance(node, ast.Expression):
        return _translate(node.body, env)
    if isinstance(node, ast.Constant) and isinstance(node.value, (int, float)) and not isinstance(
        node.value, bool
    ):
        return float(node.value)
    if isinstance(node, ast.Name):
        if node.id in env:
            return env[node.id]
        if node.id in _CONSTANTS:
            return _CONSTANTS[node.id]
        raise ExpressionError(
            f"unknown symbol {node.id!r}; allowed: {', '.join(STATE_SYMBOLS)}, pi, e"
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
            )
        if node.keywords:
            raise ExpressionError("keyword arguments are not allowed")
        args = [_translate(a, env) for a in node.args]
        try:
            return FUNCTIONS[node.func.id](*args)
        except (TypeError, NotImplementedError, RuntimeError) as exc:
            raise ExpressionError(f"bad call to {node.func.id}(): {exc}") from None
    raise ExpressionError(f"unsupported syntax {ast.unparse(node)!r}")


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
    if not isinstance(text, str):
        raise ExpressionError(f"must be a string, got {type(text).__name__}")
    try:
        tree = ast.parse(text.strip() or "0", mode="eval")
    except SyntaxError as exc:
        raise ExpressionError(f"does not parse: {exc.msg} in {text!r}") from None
    return ca.SX(_translate(tree, env))


def check_expression(text: str) -> None:
    """Raise :class:`ExpressionError` if ``text`` is not a valid Δ expression."""
    env = {name: ca.SX.sym(name) for name in STATE_SYMBOLS}
    parse_expression(text, env)


__all__.append("ExpressionError")

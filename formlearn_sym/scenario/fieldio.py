"""Reading and writing a scenario dataclass's fields by their declarations (:mod:`.schema`).

- :func:`read_fields` reads a TOML table into the dataclass's values (unknown keys refused),
  each value checked and converted by its kind (:func:`read_value`);
- :func:`check_instance` checks an instance built in Python the same way (a frozen section's
  ``__post_init__``);
- :func:`write_fields` writes an object back as a TOML-shaped dict.
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import MISSING
from typing import Any, Callable, Mapping

from ..errors import ScenarioError
from .expr import ExpressionError, check_expression
from .schema import FieldSpec, Rule, default_of, plain, specs
from .tomlio import (check_keys, join_path, read_bool, read_integer, read_matrix, read_number,
                     read_string, read_vector, type_name)

__all__ = ["read_value", "check_instance", "need_table", "read_fields", "need", "write_fields"]

# ----------------------------------------------------------------------------- reading


def _each(rule: Rule | None, values: tuple, path: str) -> tuple:
    if rule is not None:
        for k, v in enumerate(values):
            rule.check(v, f"{path}[{k}]")
    return values


def _read_integers(val: Any, path: str, s: FieldSpec) -> tuple[int, ...]:
    if not isinstance(val, list) or len(val) != s.n or not all(
        isinstance(n, int) and not isinstance(n, bool) for n in val
    ):
        raise ScenarioError(path, f"must be an array of {s.n} integers")
    return _each(s.rule, tuple(int(n) for n in val), path)


def _read_limits(val: Any, path: str, s: FieldSpec) -> tuple[float, ...]:
    """Each entry > 0, ``inf`` allowed (``nan`` and ``-inf`` refused)."""
    if not isinstance(val, (list, tuple)):
        raise ScenarioError(path, f"must be an array of {s.n} numbers, got {type_name(val)}")
    if len(val) != s.n:
        raise ScenarioError(path, f"must have length {s.n}, got {len(val)}")
    out = []
    for k, v in enumerate(val):
        if isinstance(v, bool) or not isinstance(v, (int, float)):
            raise ScenarioError(f"{path}[{k}]", f"must be a number, got {type_name(v)}")
        try:
            x = float(v)
        except OverflowError:
            x = math.inf  # an integer beyond the float range is no limit either
        if not x > 0:  # also refuses nan
            raise ScenarioError(f"{path}[{k}]", f"must be positive or inf (no limit), got {x}")
        out.append(x)
    return tuple(out)


def _read_gain_matrix(val: Any, path: str, s: FieldSpec) -> tuple:
    """Scalar k → k·I, list of n → diag, n×n → as given."""
    n = s.n
    if isinstance(val, (int, float)) and not isinstance(val, bool):
        k = read_number(val, path)
        return tuple(tuple(k if r == c else 0.0 for c in range(n)) for r in range(n))
    if isinstance(val, (list, tuple)) and len(val) == n and all(
        isinstance(v, (int, float)) and not isinstance(v, bool) for v in val
    ):
        d = read_vector(val, path, n)
        return tuple(tuple(d[r] if r == c else 0.0 for c in range(n)) for r in range(n))
    return read_matrix(val, path, n)


def _read_expressions(val: Any, path: str, s: FieldSpec) -> tuple[str, ...]:
    if not isinstance(val, list) or len(val) != s.n:
        raise ScenarioError(path, f"must be an array of {s.n} expression strings")
    out = []
    for c, text in enumerate(val):
        if isinstance(text, (int, float)) and not isinstance(text, bool):
            text = repr(read_number(text, f"{path}[{c}]"))
        try:
            check_expression(text)
        except ExpressionError as exc:
            raise ScenarioError(f"{path}[{c}]", str(exc)) from None
        out.append(text)
    return tuple(out)


def _read_numbers(val: Any, path: str, s: FieldSpec) -> tuple[float, ...]:
    if not isinstance(val, (list, tuple)):
        raise ScenarioError(path, f"must be an array of numbers, got {type_name(val)}")
    return _each(s.rule, tuple(read_number(v, f"{path}[{k}]") for k, v in enumerate(val)), path)


def _read_vectors(val: Any, path: str, s: FieldSpec) -> tuple[tuple[float, ...], ...]:
    if not isinstance(val, (list, tuple)):
        raise ScenarioError(path, f"must be an array of arrays of {s.n} numbers, got {type_name(val)}")
    return tuple(_each(s.rule, read_vector(v, f"{path}[{k}]", s.n), f"{path}[{k}]")
                 for k, v in enumerate(val))


def _read_number_or_list(val: Any, path: str, s: FieldSpec) -> float | tuple[float, ...]:
    if isinstance(val, (list, tuple)):
        if not val:
            raise ScenarioError(path, "must be a number or a non-empty array of numbers")
        return _each(s.rule, tuple(read_number(v, f"{path}[{k}]") for k, v in enumerate(val)), path)
    return _read_number(val, path, s)


def _read_integer_list(val: Any, path: str, s: FieldSpec) -> tuple[int, ...]:
    if not isinstance(val, (list, tuple)):
        raise ScenarioError(path, f"must be an array of integers, got {type_name(val)}")
    return tuple(read_integer(v, f"{path}[{k}]", minimum=s.minimum) for k, v in enumerate(val))


def _read_edge_list(val: Any, path: str, s: FieldSpec) -> tuple[tuple[int, int], ...]:
    if not isinstance(val, (list, tuple)):
        raise ScenarioError(path, f"must be an array of [from, to], got {type_name(val)}")
    out = []
    for k, e in enumerate(val):
        if not isinstance(e, (list, tuple)) or len(e) != 2:
            raise ScenarioError(f"{path}[{k}]", "must be [from, to] (two node ids)")
        out.append((read_integer(e[0], f"{path}[{k}][0]", minimum=0),
                    read_integer(e[1], f"{path}[{k}][1]", minimum=1)))
        if out[-1] in out[:-1]:
            raise ScenarioError(f"{path}[{k}]", f"duplicate edge {out[-1][0]}->{out[-1][1]}")
    return tuple(out)


def _read_tables(val: Any, path: str, s: FieldSpec) -> tuple:
    if not isinstance(val, (list, tuple)):
        raise ScenarioError(path, f"must be an array of tables ([[{path}]]), got {type_name(val)}")
    return tuple(s.section(**read_fields(s.section, v, f"{path}[{k}]")) for k, v in enumerate(val))


def _read_number(val: Any, path: str, s: FieldSpec) -> float:
    x = read_number(val, path)
    if s.rule is not None:
        s.rule.check(x, path)
    return x


def _read_string(val: Any, path: str, s: FieldSpec) -> str:
    text = read_string(val, path, choices=s.choices or None)
    if s.rule is not None:
        s.rule.check(text, path)
    return text


_READERS: dict[str, Callable[[Any, str, FieldSpec], Any]] = {
    "number": _read_number,
    "integer": lambda v, p, s: read_integer(v, p, minimum=s.minimum, maximum=s.maximum),
    "boolean": lambda v, p, s: read_bool(v, p),
    "string": _read_string,
    "vector": lambda v, p, s: _each(s.rule, read_vector(v, p, s.n), p),
    "limits": _read_limits,
    "integers": _read_integers,
    "matrix": lambda v, p, s: read_matrix(v, p, s.n),
    "gain_matrix": _read_gain_matrix,
    "expressions": _read_expressions,
    "numbers": _read_numbers,
    "vectors": _read_vectors,
    "table": lambda v, p, s: s.section(**read_fields(s.section, v, p)),
    "tables": _read_tables,
    "number_or_list": _read_number_or_list,
    "integer_list": _read_integer_list,
    "edge_list": _read_edge_list,
}


def read_value(spec: FieldSpec, value: Any, path: str) -> Any:
    """One value checked and converted as ``spec`` says."""
    return _READERS[spec.kind](value, path, spec)


def check_instance(obj: Any, path: str) -> None:
    """Check (and canonicalise) an instance built in Python by its own declarations.

    Each field's value is read back from its plain form exactly as the loader reads TOML
    (so the same rules and messages apply) and stored converted (tuples of floats). For a
    frozen section's ``__post_init__``; ``None`` of an optional field is left as it is.
    """
    for f, s, key in specs(obj):
        value = getattr(obj, f.name)
        if s.kind in ("custom", "table") or (s.optional and value is None):
            continue
        object.__setattr__(obj, f.name, read_value(s, plain(value), join_path(path, key)))


def need_table(value: Any, path: str) -> dict:
    """``value`` if it is a table, else the error every table gives."""
    if not isinstance(value, dict):
        raise ScenarioError(path or "<root>", f"must be a table, got {type_name(value)}")
    return value


def read_fields(cls: type, table: Any, path: str, defaults: Any = None,
                readers: Mapping[str, Callable[[dict], Any]] | None = None,
                extra_keys: tuple[str, ...] = (), order: list | None = None,
                fallback: Mapping[str, Any] | None = None) -> dict:
    """The values of the dataclass ``cls`` read from a TOML table, by its declarations.

    Parameters
    ----------
    cls : type
        A scenario dataclass whose fields carry a :class:`FieldSpec`.
    table : object
        The TOML table (anything else is refused).
    path : str
        Its TOML path (``""`` for the document).
    defaults : object, optional
        An instance whose values stand in for absent keys (used as they are); otherwise
        the dataclass defaults are used, read as if they had been written in the TOML.
    readers : mapping, optional
        ``name -> reader(values_so_far)`` for the ``custom`` fields.
    extra_keys : tuple of str
        Keys the caller reads itself (allowed here).
    order : list, optional
        The ``(field, spec, key)`` triples in reading order (default: declaration order).
    fallback : mapping, optional
        ``name -> value`` standing for absent keys before the declared default (an
        agent's ``id`` defaults to its position).

    Returns
    -------
    dict
        Field name → value, ready for ``cls(**values)``.
    """
    table = need_table(table, path)
    vals: dict[str, Any] = {}
    triples = order if order is not None else specs(cls)
    for f, s, key in triples:
        fpath = join_path(path, key)
        if s.kind == "custom":
            vals[f.name] = readers[f.name](vals)
        elif key in table:
            vals[f.name] = read_value(s, table[key], fpath)
        elif defaults is not None:
            vals[f.name] = getattr(defaults, f.name)
        elif s.optional:
            vals[f.name] = None
        else:
            default = (fallback or {}).get(f.name, default_of(f))
            if default is MISSING:
                raise ScenarioError(fpath, "required field is missing")
            vals[f.name] = read_value(s, {} if s.kind == "table" else plain(default), fpath)
    check_keys(table, [key for _, _, key in triples] + list(extra_keys), path)
    return vals


# ----------------------------------------------------------------------------- writing


def need(obj: Any, cls: type, path: str) -> Any:
    """``obj`` if it is a ``cls``, else a ScenarioError naming the TOML path."""
    if not isinstance(obj, cls):
        raise ScenarioError(path, f"must be a {cls.__name__}, got {type(obj).__name__}")
    return obj


def _is_default(value: Any, f: dataclasses.Field) -> bool:
    """``value`` equals the field's default (a numpy array, or a table holding one, is
    compared without raising: it is written and then checked like any other value)."""
    try:
        return bool(value == default_of(f))
    except (ValueError, TypeError):
        return False


def write_fields(obj: Any, path: str = "",
                 writers: Mapping[str, Callable[[Any], Any]] | None = None) -> dict:
    """``obj`` as the TOML-shaped dict the loader reads (plain Python values, lists).

    ``writers`` maps the names of ``custom`` fields to their writers ``writer(value)``.
    ``None`` values of optional fields are left out, and so are values equal to their
    default of fields declared with ``omit_default``.
    """
    out: dict[str, Any] = {}
    for f, s, key in specs(obj):
        value = getattr(obj, f.name)
        if s.omit_default and _is_default(value, f):
            continue
        if s.kind == "custom":
            out[key] = writers[f.name](value)
        elif s.kind == "table":
            out[key] = write_fields(need(value, s.section, join_path(path, key)), join_path(path, key))
        elif s.kind == "tables":
            if not isinstance(value, (list, tuple)):  # a Python object built by hand
                raise ScenarioError(join_path(path, key), f"must be a list of "
                                    f"{s.section.__name__}, got {type(value).__name__}")
            out[key] = [write_fields(need(v, s.section, f"{join_path(path, key)}[{k}]"),
                                     f"{join_path(path, key)}[{k}]") for k, v in enumerate(value)]
        elif not (s.optional and value is None):
            out[key] = plain(value)
    return out

"""The declaration of a scenario field, and everything derived from it.

Each field of the scenario dataclasses is declared once, with one of the helpers below
(:func:`number`, :func:`integer`, :func:`vector`, :func:`limits`, ...). The helper returns a
``dataclasses.field`` whose metadata holds a :class:`FieldSpec`: the TOML key, the kind
(type and shape), the unit, the default, the per-field rule and a one-line doc. From it:

- :func:`read_fields` reads a TOML table into the dataclass's values (unknown keys refused);
- :func:`write_fields` writes an object back as a TOML-shaped dict;
- :func:`field_rows` gives the rows of the table of fields in ``docs/scenario.md``.

A field is declared like this (in a dataclass of :mod:`formlearn_sym.scenario.model`)::

    @dataclass(frozen=True)
    class Phases:
        learning_s: float = number(1000.0, unit="s", rule=POSITIVE,
                                   doc="Length of the learning phase (16)(17).")

Rules that involve several fields live in :mod:`formlearn_sym.scenario.rules`.
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import MISSING, dataclass
from typing import Any, Callable, Mapping

import numpy as np

from ..errors import ScenarioError
from ..expr import ExpressionError, check_expression
from ..tomlio import (check_keys, join_path, read_bool, read_integer, read_matrix, read_number,
                      read_string, read_vector, type_name)

__all__ = [
    "Rule",
    "POSITIVE",
    "FieldSpec",
    "number",
    "integer",
    "boolean",
    "string",
    "vector",
    "limits",
    "integers",
    "matrix",
    "gain_matrix",
    "expressions",
    "numbers",
    "vectors",
    "table",
    "tables",
    "number_or_list",
    "integer_list",
    "edge_list",
    "custom",
    "UNSET",
    "spec_of",
    "specs",
    "default_of",
    "plain",
    "need",
    "need_table",
    "read_fields",
    "read_value",
    "check_instance",
    "write_fields",
    "field_rows",
]


class _Unset:
    """Marks "no TOML default" (``dataclasses.MISSING`` cannot be a dataclass default)."""

    def __repr__(self) -> str:
        return "UNSET"


UNSET = _Unset()


@dataclass(frozen=True)
class Rule:
    """A per-field rule: a test on one value (each element of a vector) and its message.

    Attributes
    ----------
    text : str
        The rule as shown in ``docs/scenario.md`` (``"> 0"``).
    holds : callable
        ``holds(value) -> bool``.
    message : callable
        ``message(value) -> str``, the rule broken, in words.
    """

    text: str
    holds: Callable[[Any], bool]
    message: Callable[[Any], str]

    def check(self, value: Any, path: str) -> None:
        """Raise ``ScenarioError(path, message)`` unless the rule holds."""
        if not self.holds(value):
            raise ScenarioError(path, self.message(value))


POSITIVE = Rule("> 0", lambda x: x > 0, lambda x: f"must be positive, got {x}")


@dataclass(frozen=True)
class FieldSpec:
    """Everything the loader, the writer and the docs know about one field.

    Attributes
    ----------
    kind : str
        How the value is read and written: ``number``, ``integer``, ``boolean``,
        ``string``, ``vector``, ``integers``, ``matrix``, ``gain_matrix``,
        ``expressions``, ``table`` (a nested dataclass) or a kind the loader reads itself
        (``custom``).
    doc : str
        One line: what the field means.
    unit : str
        Physical unit (``""`` when dimensionless).
    toml : str
        TOML key (default: the attribute name).
    n : int
        Length of a vector, size of a square matrix.
    rule : Rule or None
        Checked on the value (on each element of a vector) when it is read.
    minimum, maximum : int or None
        Bounds of an integer.
    choices : tuple of str
        Allowed strings.
    optional : bool
        ``None`` means "not given": absent from the TOML and from the written dict.
    omit_default : bool
        Leave the field out of the written dict (and so out of
        :meth:`~formlearn_sym.scenario.Scenario.structure_hash`) while it equals its
        default: a field added later keeps the hashes of existing scenarios, and the
        files generated from them, unchanged.
    section : type or None
        The dataclass of a ``table`` field.
    toml_default : object
        Value an absent TOML key stands for when the dataclass field has no default
        (``name = "custom"``).
    default_text : str
        Default as shown in the docs when it is not a plain value.
    type_text : str
        Type as shown in the docs, for ``custom`` kinds.
    rule_text : str
        Rule as shown in the docs when it is not a :class:`Rule` (custom kinds).
    """

    kind: str
    doc: str
    unit: str = ""
    toml: str = ""
    n: int = 0
    rule: Rule | None = None
    minimum: int | None = None
    maximum: int | None = None
    choices: tuple[str, ...] = ()
    optional: bool = False
    omit_default: bool = False
    section: type | None = None
    toml_default: Any = UNSET
    default_text: str = ""
    type_text: str = ""
    rule_text: str = ""


def _field(spec: FieldSpec, default: Any = MISSING, factory: Any = MISSING) -> Any:
    return dataclasses.field(default=default, default_factory=factory, metadata={"schema": spec})


def number(default: Any = MISSING, *, doc: str, unit: str = "", rule: Rule | None = None,
           optional: bool = False, toml: str = "", **options: Any) -> Any:
    """A finite real number (``optional``: may be ``None``, meaning not given).

    Every helper takes the other :class:`FieldSpec` attributes as keywords
    (``omit_default=True``, ``default_text=...``).
    """
    return _field(FieldSpec("number", doc, unit, toml, rule=rule, optional=optional, **options), default)


def integer(default: Any = MISSING, *, doc: str, unit: str = "", minimum: int | None = None,
            maximum: int | None = None, toml: str = "", **options: Any) -> Any:
    """An integer (a float such as ``8.9`` or ``8.0`` is refused) within the bounds."""
    return _field(FieldSpec("integer", doc, unit, toml, minimum=minimum, maximum=maximum, **options), default)


def boolean(default: Any = MISSING, *, doc: str, toml: str = "", **options: Any) -> Any:
    """``true`` or ``false``."""
    return _field(FieldSpec("boolean", doc, "", toml, **options), default)


def string(default: Any = MISSING, *, doc: str, choices: tuple[str, ...] = (),
           rule: Rule | None = None, toml: str = "", **options: Any) -> Any:
    """A string, optionally one of ``choices``."""
    return _field(FieldSpec("string", doc, "", toml, rule=rule, choices=tuple(choices), **options), default)


def vector(n: int, default: Any = MISSING, *, doc: str, unit: str = "", rule: Rule | None = None,
           toml: str = "", **options: Any) -> Any:
    """An array of ``n`` finite numbers; ``rule`` applies to each element."""
    return _field(FieldSpec("vector", doc, unit, toml, n=n, rule=rule, **options), default)


def limits(n: int, default: Any = MISSING, *, doc: str, unit: str = "", toml: str = "",
           **options: Any) -> Any:
    """An array of ``n`` limits: each a positive number or ``inf`` (no limit on that entry)."""
    return _field(FieldSpec("limits", doc, unit, toml, n=n, **options), default)


def integers(n: int, default: Any = MISSING, *, doc: str, rule: Rule | None = None, toml: str = "",
             **options: Any) -> Any:
    """An array of ``n`` integers; ``rule`` applies to each element."""
    return _field(FieldSpec("integers", doc, "", toml, n=n, rule=rule, **options), default)


def matrix(n: int, default: Any = MISSING, *, doc: str, unit: str = "", toml: str = "", **options: Any) -> Any:
    """An ``n`` × ``n`` array of arrays of finite numbers."""
    return _field(FieldSpec("matrix", doc, unit, toml, n=n, **options), default)


def gain_matrix(default: Any = MISSING, *, doc: str, unit: str = "", toml: str = "", **options: Any) -> Any:
    """A 3×3 matrix, also written as a scalar k (k·I) or 3 numbers (a diagonal)."""
    return _field(FieldSpec("gain_matrix", doc, unit, toml, n=3, **options), default)


def expressions(n: int, default: Any = MISSING, *, doc: str, unit: str = "", toml: str = "",
                **options: Any) -> Any:
    """An array of ``n`` expression strings (:mod:`formlearn_sym.expr`); numbers allowed."""
    return _field(FieldSpec("expressions", doc, unit, toml, n=n, **options), default)


def numbers(default: Any = (), *, doc: str, unit: str = "", rule: Rule | None = None,
            toml: str = "", **options: Any) -> Any:
    """An array of any length of finite numbers; ``rule`` applies to each element."""
    return _field(FieldSpec("numbers", doc, unit, toml, rule=rule, **options), default)


def vectors(n: int, default: Any = (), *, doc: str, unit: str = "", rule: Rule | None = None,
            toml: str = "", **options: Any) -> Any:
    """An array of any length of ``n``-vectors of finite numbers; ``rule`` applies to each entry."""
    return _field(FieldSpec("vectors", doc, unit, toml, n=n, rule=rule, **options), default)


def table(section: type, *, doc: str, required: bool = False, toml: str = "", **options: Any) -> Any:
    """A nested table read into the dataclass ``section`` (default: ``section()``).

    A section added after the presets' hashes were pinned should pass
    ``omit_default=True`` (see :class:`FieldSpec`).
    """
    spec = FieldSpec("table", doc, "", toml, section=section, **options)
    return _field(spec) if required else _field(spec, factory=section)


def tables(section: type, *, doc: str, toml: str = "", **options: Any) -> Any:
    """An array of tables (``[[a.b]]``), each read into the dataclass ``section``; default ``()``."""
    spec = FieldSpec("tables", doc, "", toml, section=section, **options)
    return _field(spec, default=())


def number_or_list(default: Any = MISSING, *, doc: str, unit: str = "", rule: Rule | None = None,
                   toml: str = "", **options: Any) -> Any:
    """One finite number, or an array of them (any length: one per agent, say); ``rule``
    applies to each. Read as a float or a tuple of floats."""
    return _field(FieldSpec("number_or_list", doc, unit, toml, rule=rule, **options), default)


def integer_list(default: Any = (), *, doc: str, minimum: int | None = None, toml: str = "",
                 **options: Any) -> Any:
    """An array of integers of any length (each ``>= minimum``)."""
    return _field(FieldSpec("integer_list", doc, "", toml, minimum=minimum, **options), default)


def edge_list(default: Any = (), *, doc: str, toml: str = "", **options: Any) -> Any:
    """An array of digraph edges ``[from, to]`` (node ids; which nodes exist is a rule
    across fields)."""
    return _field(FieldSpec("edge_list", doc, "", toml, **options), default)


def custom(default: Any = MISSING, *, doc: str, type_text: str, toml: str = "", factory: Any = MISSING,
           **options: Any) -> Any:
    """A field the loader reads itself (agents, edges, hydrodynamics): only documented here."""
    return _field(FieldSpec("custom", doc, options.pop("unit", ""), toml, type_text=type_text, **options),
                  default, factory)


# ----------------------------------------------------------------------------- introspection


def spec_of(f: dataclasses.Field) -> FieldSpec:
    """The :class:`FieldSpec` of a dataclass field (a field without one is a bug)."""
    return f.metadata["schema"]


def specs(cls_or_obj: Any) -> list[tuple[dataclasses.Field, FieldSpec, str]]:
    """``(field, spec, toml key)`` of every field of a scenario dataclass, in order."""
    return [(f, spec_of(f), spec_of(f).toml or f.name) for f in dataclasses.fields(cls_or_obj)]


def default_of(f: dataclasses.Field) -> Any:
    """The default of an absent TOML key (the dataclass default), or ``MISSING``."""
    if spec_of(f).toml_default is not UNSET:
        return spec_of(f).toml_default
    if f.default is not MISSING:
        return f.default
    if f.default_factory is not MISSING:
        return f.default_factory()
    return MISSING


def plain(v: Any) -> Any:
    """numpy arrays/scalars and tuples as the TOML-shaped Python values the loader reads."""
    if isinstance(v, np.ndarray):
        return plain(v.tolist())
    if isinstance(v, np.generic):
        return v.item()
    if isinstance(v, (list, tuple)):
        return [plain(x) for x in v]
    return v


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


# ----------------------------------------------------------------------------- docs


def _type_text(s: FieldSpec) -> str:
    kinds = {
        "number": "float", "integer": "integer", "boolean": "boolean", "string": "string",
        "vector": f"{s.n} floats", "limits": f"{s.n} floats (inf allowed)", "integers": f"{s.n} integers", "matrix": f"{s.n}×{s.n} floats",
        "gain_matrix": f"{s.n}×{s.n} floats, {s.n} floats (diagonal) or a float (× I)",
        "expressions": f"{s.n} expressions", "table": "table", "tables": "array of tables",
        "numbers": "array of floats", "vectors": f"array of {s.n}-float arrays",
        "number_or_list": "float or array of floats", "integer_list": "array of integers",
        "edge_list": "array of [int, int]",
    }
    return s.type_text or kinds[s.kind]


def _rule_text(s: FieldSpec) -> str:
    parts = []
    if s.kind in ("number", "vector", "matrix", "gain_matrix", "numbers", "vectors", "number_or_list"):
        parts.append("finite")
    if s.kind == "limits":
        parts.append("each > 0 or inf (no limit)")
    if s.rule is not None:
        parts.append(("each " if s.kind in ("vector", "integers", "numbers", "vectors",
                                            "number_or_list") else "") + s.rule.text)
    if s.minimum is not None:
        parts.append(("each " if s.kind == "integer_list" else "") + f">= {s.minimum}")
    if s.maximum is not None:
        parts.append(f"<= {s.maximum}")
    if s.choices:
        parts.append("one of " + ", ".join(f'"{c}"' for c in s.choices))
    if s.rule_text:
        parts.append(s.rule_text)
    return "; ".join(parts)


def _default_text(f: dataclasses.Field, s: FieldSpec) -> str:
    if s.default_text:
        return s.default_text
    d = default_of(f)
    if s.kind == "table":
        return "" if d is MISSING else "see below"
    if s.kind == "tables":
        return "none (see below)"
    if d is MISSING:
        return "required"
    if d is None:
        return "not given"
    if isinstance(d, bool):
        return "true" if d else "false"
    if isinstance(d, str):
        return f'"{d}"'
    if isinstance(d, tuple):
        return str(plain(d)).replace("'", '"')
    return repr(d)


def field_rows(cls: type, prefix: str, order: list | None = None) -> list[tuple[str, str, str, str, str, str]]:
    """``(TOML path, type, unit, default, rule, meaning)`` for every field of ``cls``
    (``order``: the ``(field, spec, key)`` triples to list, default all in declaration order)."""
    rows = []
    for f, s, key in order if order is not None else specs(cls):
        rows.append((join_path(prefix, key), _type_text(s), s.unit, _default_text(f, s),
                     _rule_text(s), s.doc))
    return rows

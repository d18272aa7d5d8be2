"""The declaration of a scenario field, and everything derived from it.

Each field of the scenario dataclasses is declared once, with one of the helpers below
(:func:`number`, :func:`integer`, :func:`vector`, :func:`limits`, ...). The helper returns a
``dataclasses.field`` whose metadata holds a :class:`FieldSpec`: the TOML key, the kind
(type and shape), the unit, the default, the per-field rule and a one-line doc. From it:

- :func:`~.fieldio.read_fields` reads a TOML table into the dataclass's values (unknown keys
  refused) and :func:`~.fieldio.write_fields` writes an object back as a TOML-shaped dict
  (:mod:`.fieldio`);
- :func:`field_rows` gives the rows of the table of fields in ``docs/scenario.md``.

A field is declared like this (in a dataclass of :mod:`formlearn_sym.scenario.sections`)::

    @dataclass(frozen=True)
    class Phases:
        learning_s: float = number(1000.0, unit="s", rule=POSITIVE,
                                   doc="Length of the learning phase (16)(17).")

Rules that involve several fields live in :mod:`formlearn_sym.scenario.rules`.
"""

from __future__ import annotations

import dataclasses
from dataclasses import MISSING, dataclass
from typing import Any, Callable

import numpy as np

from ..errors import ScenarioError
from .tomlio import join_path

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
    """An array of ``n`` expression strings (:mod:`formlearn_sym.scenario.expr`); numbers allowed."""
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

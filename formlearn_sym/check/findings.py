"""The pieces every part of the check report shares: findings, conditions, serialisation.

A leaf of :mod:`formlearn_sym.check`: the report dataclasses (:mod:`~formlearn_sym.check.report`),
the comms part (:mod:`~formlearn_sym.check.comms`) and the text
(:mod:`~formlearn_sym.check.text`) build on it, and it imports none of them.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass
from typing import Any, ClassVar

import numpy as np

__all__ = ["to_data", "Finding"]

_OMIT_NONE = {"omit_none": True}


def to_data(obj: Any) -> Any:
    """JSON-ready data of a report (or of any value inside one).

    Dataclasses become dicts: ``ok`` first when the class has an ``ok`` property, then the
    fields in order (a field with metadata ``omit_none`` is left out while it is ``None``),
    then the attributes named in the class's ``_json_extra``. Complex numbers become
    ``[re, im]``, NumPy arrays lists, NumPy scalars Python numbers, tuples lists.
    """
    if dataclasses.is_dataclass(obj) and not isinstance(obj, type):
        out: dict[str, Any] = {}
        if isinstance(getattr(type(obj), "ok", None), property):
            out["ok"] = bool(obj.ok)
        for f in dataclasses.fields(obj):
            value = getattr(obj, f.name)
            if value is None and f.metadata.get("omit_none"):
                continue
            out[f.name] = to_data(value)
        for name in getattr(type(obj), "_json_extra", ()):
            out[name] = to_data(getattr(obj, name))
        return out
    if isinstance(obj, np.ndarray):
        return [to_data(x) for x in obj.tolist()]
    if isinstance(obj, np.generic):
        return to_data(obj.item())
    if isinstance(obj, complex):
        return [float(obj.real), float(obj.imag)]
    if isinstance(obj, dict):
        return {str(k): to_data(v) for k, v in obj.items()}
    if isinstance(obj, (list, tuple)):
        return [to_data(x) for x in obj]
    return obj


class _Serialisable:
    """``to_dict`` through :func:`to_data`."""

    def to_dict(self) -> dict:
        """JSON-ready dict (see :func:`to_data`)."""
        return to_data(self)


class _Conditions(_Serialisable):
    """A report part with conditions: ``ok`` iff nothing in ``failures``."""

    failures: tuple  # a dataclass field of each report
    _json_extra: ClassVar[tuple[str, ...]] = ("kind",)
    #: ``sufficient``, ``necessary`` or ``local`` (see the module docstring).
    kind: ClassVar[str] = "sufficient"

    @property
    def ok(self) -> bool:
        """No failed condition."""
        return not self.failures


@dataclass(frozen=True)
class Finding(_Serialisable):
    """One failed condition or warning.

    Attributes
    ----------
    condition : str
        Dotted name of the condition, e.g. ``"assumption2.spanning_tree"``.
    message : str
        What is wrong, with the numbers, in words.
    """

    condition: str
    message: str

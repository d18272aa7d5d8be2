"""Dotted paths into a resolved scenario dict: ``gains.Gamma``, ``agents.*.hydro.m``.

A path names fields of the layout that :func:`~formlearn_sym.scenario.scenario_to_dict`
gives (the one ``scenario.json`` shows); ``*`` stands for every element of an array and
an integer for one element.
"""

from __future__ import annotations

import copy
from typing import Any

from ..errors import ScenarioError
from ..scenario.tomlio import did_you_mean

__all__ = ["resolve_path", "set_path"]


def _indices(data: list, head: str, where: str, full: str) -> list[int]:
    if head == "*":
        return list(range(len(data)))
    try:
        i = int(head)
    except ValueError:
        raise ScenarioError(where, f"{full!r}: {head!r} must be an index or '*' (an array)") from None
    if not -len(data) <= i < len(data):
        raise ScenarioError(where, f"{full!r}: index {head} out of range (length {len(data)})")
    return [i]


def resolve_path(data: Any, path: str, where: str) -> list[tuple[Any, str | int]]:
    """The (container, key) pairs that ``path`` names in ``data``.

    A section that the scenario dict leaves out while it holds its defaults (``[current]``,
    ``[comms.loss]`` ...) is added to ``data`` as an empty table when the path goes into it.

    Parameters
    ----------
    data : dict or list
        A resolved scenario dict (or a part of it).
    path : str
        Dotted path; ``*`` fans out over every element of an array.
    where : str
        Spec path for messages (``grid[0].path``).

    Raises
    ------
    ScenarioError
        At ``where``, naming the path and the part that does not exist (with a
        did-you-mean hint).
    """
    pairs: list[tuple[Any, str | int]] = []
    _resolve(data, path.split("."), where, path, pairs, ())
    return pairs


def _section(trail: tuple[str, ...]):
    """The scenario dataclass of the table at ``trail`` (from the root), or None."""
    from ..scenario import Scenario
    from ..scenario.schema import specs

    cls = Scenario
    for part in trail:
        spec = next((s for _, s, key in specs(cls) if key == part and s.kind == "table"), None)
        if spec is None:
            return None
        cls = spec.section
    return cls


def _declared(trail: tuple[str, ...], head: str, rest: list[str]) -> bool:
    """True when ``head`` is a field of the table at ``trail`` that the scenario dict may
    leave out while it holds its default (a section declared ``omit_default`` such as
    ``[current]`` or ``[comms.loss]``, or a field inside one): the path may set it."""
    from ..scenario.schema import specs

    if rest:
        return _section((*trail, head)) is not None
    cls = _section(trail)
    return cls is not None and any(key == head for _, _, key in specs(cls))


def _resolve(data: Any, parts: list[str], where: str, full: str, out: list,
             trail: tuple[str, ...] | None) -> None:
    head, rest = parts[0], parts[1:]
    if isinstance(data, list):
        for i in _indices(data, head, where, full):
            if rest:
                _resolve(data[i], rest, where, full, out, None)
            else:
                out.append((data, i))
        return
    if isinstance(data, dict):
        here = None if trail is None else (*trail, head)
        if head not in data and trail is not None and _declared(trail, head, rest):
            if rest:
                data[head] = {}  # an omitted section: the path starts it from its defaults
            else:
                out.append((data, head))
                return
        # phases.period_s may be absent from the dict and still set (the loader reads it)
        if head not in data and not (not rest and head == "period_s"):
            raise ScenarioError(where, f"{full!r}: no field {head!r} here{did_you_mean(head, data)}")
        if rest:
            _resolve(data[head], rest, where, full, out, here)
        else:
            out.append((data, head))
        return
    raise ScenarioError(where, f"{full!r}: {head!r} goes below a value that is not a table or array")


def set_path(data: dict, path: str, value: Any, where: str = "") -> None:
    """Set ``path`` (dotted; ``*`` = every list element) in a scenario dict in place."""
    for node, key in resolve_path(data, path, where or path):
        node[key] = copy.deepcopy(value)

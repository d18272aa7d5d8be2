"""Reading and writing scenarios: TOML files, presets, TOML-shaped dicts.

Everything here is driven by the field declarations of :mod:`.model`; only what a
declaration cannot say is written out: the ``[vehicle]`` base that agents scale, the
agents' ids and order, and the digraph's edges (which name agents).
"""

from __future__ import annotations

import copy
from importlib import resources
from pathlib import Path
from typing import Any, Mapping

from ..errors import ScenarioError
from ..tomlio import check_keys, did_you_mean, load_toml_file, read_number, type_name
from . import rules
from .model import Agent, Hydrodynamics, Scenario
from .schema import need, need_table, plain, read_fields, specs, write_fields

__all__ = [
    "PRESETS",
    "TOML_ONLY_KEYS",
    "load_preset",
    "load_scenario",
    "scenario_from_dict",
    "scenario_to_dict",
    "validate",
]

PRESETS: tuple[str, ...] = ("scaled", "paper", "scaled_original", "scaled_reuse")

#: Keys of a scenario file that are not fields of :class:`Scenario`:
#: ``(TOML path, type, default, rule, meaning)`` (rendered in docs/scenario.md).
TOML_ONLY_KEYS: tuple[tuple[str, str, str, str, str], ...] = (
    ("preset", "string", "none", "one of " + ", ".join(f'"{p}"' for p in PRESETS),
     "Start from this preset: tables given replace or extend its tables, [[agents]] replaces "
     "its list (files only)."),
    ("vehicle", "table (the keys of agents[].hydro)", "none", "m and I_z required",
     "Base hydrodynamics; every agent's absent hydro coefficient is taken from it."),
    ("agents[].scale", "float", "1.0", "finite; > 0; needs [vehicle]",
     "Multiplies every [vehicle] coefficient except x_g (the presets' agent variation)."),
)


def _root_order(cls: type = Scenario) -> list:
    """The scenario's fields, plain values first: a TOML document must give its keys
    before its tables (``name``, ``description``, then ``[[agents]]``, ``[graph]``...)."""
    return sorted(specs(cls), key=lambda t: t[1].kind in ("table", "custom"))


# ----------------------------------------------------------------------------- reading


def _read_agent(table: Any, k: int, base: Hydrodynamics | None) -> Agent:
    path = f"agents[{k}]"
    table = need_table(table, path)

    def hydro(_vals: dict) -> Hydrodynamics:
        scale = read_number(table.get("scale", 1.0), f"{path}.scale", positive=True)
        if base is None and "scale" in table:
            raise ScenarioError(f"{path}.scale", "scales the [vehicle] table, which is missing")
        hyd = need_table(table.get("hydro", {}), f"{path}.hydro")
        if base is None and not hyd:
            raise ScenarioError(f"{path}.hydro", "required when there is no [vehicle] table")
        defaults = base.scaled(scale) if base is not None else None
        return Hydrodynamics(**read_fields(Hydrodynamics, hyd, f"{path}.hydro", defaults=defaults))

    return Agent(**read_fields(Agent, table, path, readers={"hydro": hydro}, extra_keys=("scale",),
                               fallback={"id": k + 1}))


def _read_agents(root: dict) -> tuple[Agent, ...]:
    base = None
    if "vehicle" in root:
        base = Hydrodynamics(**read_fields(Hydrodynamics, root["vehicle"], "vehicle"))
    if "agents" not in root:
        raise ScenarioError("agents", "required field is missing")
    raw = root["agents"]
    if not isinstance(raw, list) or not raw:
        raise ScenarioError("agents", "must be a non-empty array of tables ([[agents]])")
    agents = [_read_agent(a, k, base) for k, a in enumerate(raw)]
    ids = [a.id for a in agents]
    if len(set(ids)) != len(ids):
        dup = sorted({i for i in ids if ids.count(i) > 1})
        raise ScenarioError("agents", f"duplicate agent ids {dup}")
    if sorted(ids) != list(range(1, len(ids) + 1)):
        raise ScenarioError("agents", f"ids must be 1..{len(ids)} (got {sorted(ids)})")
    return tuple(sorted(agents, key=lambda a: a.id))


def _read_edge(e: Any, p: str, n_agents: int, edges: list) -> tuple[int, int, float]:
    if not isinstance(e, list) or len(e) not in (2, 3):
        raise ScenarioError(p, "must be [from, to] or [from, to, weight]")
    j, i = e[0], e[1]
    for v, what in ((j, "from"), (i, "to")):
        if isinstance(v, bool) or not isinstance(v, int):
            raise ScenarioError(p, f"'{what}' must be an integer node id, got {type_name(v)}")
    w = read_number(e[2], f"{p}[2]") if len(e) == 3 else 1.0
    if not w > 0:
        raise ScenarioError(f"{p}[2]", f"edge weight must be positive, got {w}")
    if i == j:
        raise ScenarioError(p, f"self-loop on node {i} is not allowed (a_ii = 0)")
    if not (0 <= j <= n_agents) or not (1 <= i <= n_agents):
        raise ScenarioError(
            p, f"edge {j}->{i} names a node that does not exist (leader 0, agents 1..{n_agents}; "
            "no edge may point to the leader)"
        )
    if any(x[0] == j and x[1] == i for x in edges):
        raise ScenarioError(p, f"duplicate edge {j}->{i}")
    return int(j), int(i), w


def _read_edges(root: dict, n_agents: int) -> tuple[tuple[int, int, float], ...]:
    if "graph" not in root:
        raise ScenarioError("graph", "required field is missing")
    graph = need_table(root["graph"], "graph")
    if "edges" not in graph:
        raise ScenarioError("graph.edges", "required field is missing")
    raw = graph["edges"]
    if not isinstance(raw, list):
        raise ScenarioError("graph.edges", "must be an array of [from, to] or [from, to, weight]")
    edges: list = []
    for k, e in enumerate(raw):
        edges.append(_read_edge(e, f"graph.edges[{k}]", n_agents, edges))
    check_keys(graph, ["edges"], "graph")
    return tuple(edges)


def _build(data: Any) -> Scenario:
    """Per-field checks (keys, types, shapes, finiteness, graph entries); no cross-field rules."""
    if not isinstance(data, Mapping):
        raise ScenarioError("<root>", f"must be a table, got {type_name(data)}")
    root = copy.deepcopy(dict(data))
    readers = {"agents": lambda vals: _read_agents(root),
               "edges": lambda vals: _read_edges(root, len(vals["agents"]))}
    return Scenario(**read_fields(Scenario, root, "", readers=readers, extra_keys=("vehicle",),
                                  order=_root_order()))


def scenario_from_dict(data: Mapping[str, Any], source: str = "<dict>") -> Scenario:
    """Build and validate a :class:`Scenario` from a TOML-shaped mapping.

    Parameters
    ----------
    data : mapping
        The parsed TOML document (see ``formlearn_sym/presets/scaled.toml``).
    source : str
        Where it came from, for messages.

    Returns
    -------
    Scenario

    Raises
    ------
    ScenarioError
        Naming the TOML path and the rule of the first problem found.
    """
    sc = _build(data)
    rules.check_rules(sc)
    return sc


# ----------------------------------------------------------------------------- writing


def _write_agents(agents: Any) -> list:
    if not isinstance(agents, (list, tuple)):
        raise ScenarioError("agents", f"must be a tuple of Agent, got {type_name(agents)}")
    out = []
    for k, a in enumerate(agents):
        path = f"agents[{k}]"
        hydro = lambda h, p=f"{path}.hydro": write_fields(need(h, Hydrodynamics, p), p)  # noqa: E731
        out.append(write_fields(need(a, Agent, path), path, writers={"hydro": hydro}))
    return out


def scenario_to_dict(sc: Scenario) -> dict:
    """The scenario as a TOML-shaped dict (fully resolved: no [vehicle] base, no scales).

    Plain Python values (numpy arrays and scalars converted), lists for arrays; the keys
    in the order a TOML file gives them. A field of the wrong type raises
    :class:`~formlearn_sym.errors.ScenarioError` naming its TOML path.
    """
    writers = {"agents": _write_agents, "edges": lambda e: {"edges": plain(e)}}
    d = write_fields(sc, "", writers=writers)
    return {key: d[key] for _, _, key in _root_order(type(sc)) if key in d}


#: The dict :func:`validate` checks is the one :func:`scenario_to_dict` writes.
_as_toml_dict = scenario_to_dict


def validate(sc: Scenario) -> None:
    """Check a scenario built in Python exactly as :func:`scenario_from_dict` checks TOML.

    Every field is checked for type, shape and finiteness (errors name the TOML path the
    field would have, e.g. ``agents[1].offset``), then the rules that span fields.
    ``Scenario(...)`` itself does not validate (the check module builds deliberately
    broken scenarios); :func:`load_scenario`, :func:`load_preset`, :meth:`Scenario.replace`
    and :meth:`Scenario.with_updates` do.

    Raises
    ------
    ScenarioError
        On the first broken rule. Also warns (:class:`ScenarioWarning`) when the lattice
        box does not contain the leader's velocity orbit.
    """
    need(sc, Scenario, "<root>")
    built = _build(scenario_to_dict(sc))
    rules.agents_are_in_id_order(sc)
    rules.check_rules(built)


# ----------------------------------------------------------------------------- files, presets


def _require_preset(name: Any) -> str:
    if name not in PRESETS:
        raise ScenarioError("preset", f"unknown preset {name!r} (known: {', '.join(PRESETS)})"
                                      f"{did_you_mean(name, PRESETS)}")
    return name


def _merge(base: dict, over: Mapping) -> dict:
    out = dict(base)
    for k, v in over.items():
        if isinstance(v, Mapping) and isinstance(out.get(k), dict):
            out[k] = _merge(out[k], v)
        else:
            out[k] = v
    return out


def _preset_dict(name: str) -> dict:
    import tomllib

    text = resources.files("formlearn_sym").joinpath("presets", f"{name}.toml").read_text("utf-8")
    return tomllib.loads(text)


def load_scenario(path: str | Path) -> Scenario:
    """Read and validate a scenario TOML file.

    The file must be a regular file of at most :data:`formlearn_sym.tomlio.MAX_TOML_BYTES`
    (a folder, a device such as ``/dev/zero`` or a FIFO is refused without reading it).

    Raises
    ------
    ScenarioError
        If the file is missing, not a regular file, too large, not valid TOML, or breaks
        a rule (the message names the TOML path).
    """
    data = load_toml_file(path, "scenario file")
    if "preset" in data:
        base = _preset_dict(_require_preset(data.pop("preset")))
        data = _merge(base, data)
    return scenario_from_dict(data, source=str(Path(path)))


def load_preset(name: str = "scaled") -> Scenario:
    """Load a shipped preset (``"scaled"``, the default, ``"paper"``, ``"scaled_original"`` or
    ``"scaled_reuse"``)."""
    return scenario_from_dict(_preset_dict(_require_preset(name)), source=f"preset {name}")

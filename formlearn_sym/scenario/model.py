"""The Scenario, the whole study, and its TOML-shaped dict form: read, written, validated.

:class:`Scenario` gathers the tables of :mod:`.sections`, :mod:`.sea` and :mod:`.comms_model`.
Reading and writing are driven by the field declarations (:mod:`.fieldio`); only what a
declaration cannot say is written out here: the ``[vehicle]`` base that agents scale, the
agents' ids and order, and the digraph's edges (which name agents). ``Scenario(...)``
itself does not validate (the check module builds deliberately broken scenarios);
:func:`validate` does, and so do :meth:`Scenario.replace` and :meth:`Scenario.with_updates`.
"""

from __future__ import annotations

import copy
import dataclasses
import hashlib
import json
from dataclasses import dataclass
from typing import Any, Mapping

import numpy as np

from ..errors import ScenarioError
from . import rules
from .comms_model import CommsSettings
from .fieldio import need, need_table, read_fields, write_fields
from .schema import Rule, custom, plain, specs, string, table
from .sea import Current, NavigationNoise, WaveFilter, Waves
from .sections import (ActuatorSettings, Agent, Envelope, Gains, Hydrodynamics, Lattice, Leader,
                       Phases, SolverSettings)
from .tomlio import check_keys, read_number, type_name

__all__ = ["Scenario", "scenario_from_dict", "scenario_to_dict", "validate"]

_NAME_FORBIDDEN = set('/\\:*?"<>|')


def _bad_name_chars(name: str) -> list[str]:
    return sorted({c for c in name if c in _NAME_FORBIDDEN or not c.isprintable()})


def _name_message(name: str) -> str:
    bad = _bad_name_chars(name)
    what = f" (contains {', '.join(map(repr, bad))})" if bad else ""
    return f"must be a non-empty name usable as a folder name (it names runs/<name>){what}, got {name!r}"


#: ``name`` names the output folder runs/<name>.
FOLDER_NAME = Rule("a folder name (not empty, no / \\ : * ? \" < > | or control characters)",
                   lambda s: bool(s.strip()) and s.strip(".") != "" and not _bad_name_chars(s),
                   _name_message)


@dataclass(frozen=True)
class Scenario:
    """A complete study: agents, digraph, leader, gains, lattice, phases, solver.

    Attributes
    ----------
    name : str
        Short name, used for output folders.
    agents : tuple of Agent
        Agents 1..N in id order.
    edges : tuple of (int, int, float)
        Digraph edges ``(j, i, a_ij)``: agent i hears node j with weight a_ij > 0;
        node 0 is the leader.
    leader, gains, lattice, phases, solver, envelope, actuators, current, waves, navigation,
    wave_filter, comms
        See the respective classes (current, waves, navigation, wave_filter:
        :mod:`formlearn_sym.scenario.sea`;
        comms: :mod:`formlearn_sym.scenario.comms_model`).
    description : str
        Free text.
    """

    name: str = string(doc="Short name; names the output folder runs/<name>.", rule=FOLDER_NAME,
                       toml_default="custom")
    agents: tuple[Agent, ...] = custom(doc="The AUVs, one [[agents]] table each.",
                                       type_text="array of tables", rule_text="not empty; ids 1..N")
    edges: tuple[tuple[int, int, float], ...] = custom(
        toml="graph", doc="Digraph edges [from, to] or [from, to, weight]: agent `to` hears node `from`.",
        type_text="array of [int, int] or [int, int, float]",
        rule_text="nodes 0..N (0 the leader, never a `to`), no self-loops or duplicates, "
                  "weight > 0; a spanning tree rooted at 0 (Assumption 2)")
    leader: Leader = table(Leader, required=True, doc="The virtual leader χ̇0 = A0 χ0 of eq. (2).")
    gains: Gains = table(Gains, doc="Observer (3)(4), controller (10)(16) and adaptation (17) gains.")
    lattice: Lattice = table(Lattice, toml="rbf", doc="Gaussian RBF lattice over Z = ν (eq. 15).")
    phases: Phases = table(Phases, doc="Learning (16)(17), averaging (24) and experience (27) phases.")
    solver: SolverSettings = table(SolverSettings, doc="CVODES settings.")
    envelope: Envelope = table(Envelope, doc="A run stops cleanly when a state leaves this envelope.")
    actuators: ActuatorSettings = table(ActuatorSettings, omit_default=True,
                                        doc="Thrust limits (beyond the paper; default: none).")
    current: Current = table(Current, omit_default=True,
                             doc="Ocean current (beyond the paper; default: still water).")
    waves: Waves = table(Waves, omit_default=True,
                         doc="Wave force on the plant (beyond the paper; default: none).")
    navigation: NavigationNoise = table(NavigationNoise, omit_default=True,
                                        doc="Noise on the controller's measurements (beyond the "
                                            "paper; default: none).")
    wave_filter: WaveFilter = table(WaveFilter, omit_default=True,
                                    doc="Wave filtering for (16)/(17) (beyond the paper; default: off).")
    comms: CommsSettings = table(CommsSettings, omit_default=True,
                                 doc="Acoustic links between the agents (beyond the paper; default: "
                                     "ideal and continuous, docs/comms.md).")
    description: str = string("", doc="Free text.")

    @property
    def n_agents(self) -> int:
        """Number of AUVs N."""
        return len(self.agents)

    def thrust_limits(self) -> np.ndarray:
        """τ_max per agent and axis (N, 3) in N, N, N·m: the agent's own ``tau_max`` if
        given, else ``actuators.tau_max``; ``inf`` where unlimited."""
        return np.array([a.tau_max if a.tau_max is not None else self.actuators.tau_max
                         for a in self.agents], float).reshape(self.n_agents, 3)

    @property
    def rate_limited(self) -> bool:
        """True when the thrusters have a finite slew-rate limit (actuator states)."""
        return bool(np.isfinite(self.actuators.rate_max).any())

    @property
    def time_varying(self) -> bool:
        """True when the closed loop depends on time: a current or waves (docs/at_sea.md)."""
        return self.current.enabled or self.waves.enabled

    @property
    def wave_filtered(self) -> bool:
        """True when ``[wave_filter]`` is on (extra filter states per agent)."""
        return bool(self.wave_filter.enabled)

    @property
    def thrust_limited(self) -> bool:
        """True when some agent has a finite thrust limit on some axis."""
        return bool(np.isfinite(self.thrust_limits()).any())

    def replace(self, **changes: Any) -> "Scenario":
        """A copy with top-level fields replaced, re-validated."""
        new = dataclasses.replace(self, **changes)
        validate(new)
        return new

    def with_updates(self, updates: Mapping[str, Any]) -> "Scenario":
        """A copy with dotted TOML paths set, e.g. ``{"gains.Gamma": 50}``; re-validated."""
        data = scenario_to_dict(self)
        for key, value in updates.items():
            node = data
            parts = str(key).split(".")
            try:
                for p in parts[:-1]:
                    node = node[int(p)] if isinstance(node, list) else node.setdefault(p, {})
                last = parts[-1]
                if isinstance(node, list):
                    node[int(last)] = value
                elif isinstance(node, dict):
                    node[last] = value
                else:
                    raise TypeError
            except (ValueError, IndexError, TypeError, AttributeError):
                raise ScenarioError(str(key), "no such field to update") from None
        return scenario_from_dict(data, source=f"{self.name} with updates")

    def structure_hash(self) -> str:
        """SHA-256 of the whole scenario as canonical JSON (16 hex digits)."""
        blob = json.dumps(scenario_to_dict(self), sort_keys=True).encode()
        return hashlib.sha256(blob).hexdigest()[:16]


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

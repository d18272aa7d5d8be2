"""Every rejected input, one test each (issue 6); the same cases make docs/errors.md.

The cases are data (``TOML_CASES``, ``FILE_CASES``, ``PYTHON_CASES``, ``KNOWLEDGE_CASES``,
``WARNING_CASES``) so that ``scripts/make_error_table.py`` renders the table of
``docs/errors.md`` from them; ``test_error_table_is_current`` fails when the table and
the cases drift apart.

Each TOML case edits the shipped ``scaled`` preset (as parsed TOML) at one or more TOML
paths and asserts the :class:`~formlearn_sym.errors.ScenarioError` names the expected
path and contains a fragment of the rule.
"""

from __future__ import annotations

import copy
import dataclasses
import importlib.util
import math
import os
import re
import subprocess
import sys
import warnings
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Callable

import numpy as np
import pytest

from timing import HANG_S, cpu_clock, deadline

from formlearn_sym import cli
from formlearn_sym.errors import KnowledgeError, ScenarioError
from formlearn_sym.learning.phases import Knowledge
from formlearn_sym.scenario import (
    Gains,
    Lattice,
    Scenario,
    ScenarioWarning,
    _preset_dict,
    load_preset,
    load_scenario,
    scenario_from_dict,
    scenario_to_dict,
    validate,
)

ROOT = Path(__file__).resolve().parents[1]

#: Marks a TOML path to remove.
DELETE = object()


# ----------------------------------------------------------------------------- helpers

_TOKEN = re.compile(r"([^.\[\]]+)|\[(\d+)\]")


def split_path(path: str) -> list:
    """``"agents[1].offset"`` -> ``["agents", 1, "offset"]``."""
    out = []
    for name, index in _TOKEN.findall(path):
        out.append(int(index) if index else name)
    return out


def apply_edits(data: dict, edits: dict) -> dict:
    """A deep copy of ``data`` with each TOML path set to its value (or removed)."""
    data = copy.deepcopy(data)
    for path, value in edits.items():
        keys = split_path(path)
        node = data
        for k in keys[:-1]:
            node = node[k]
        if value is DELETE:
            del node[keys[-1]]
        else:
            node[keys[-1]] = copy.deepcopy(value)
    return data


def base_dict() -> dict:
    """The ``scaled`` preset as parsed TOML (with its [vehicle] table and agent scales)."""
    return _preset_dict("scaled")


def toml_value(v: Any) -> str:
    """A value as it would be written in TOML (for the docs table)."""
    if v is DELETE:
        return "(removed)"
    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, float):
        if math.isnan(v):
            return "nan"
        if math.isinf(v):
            return "inf" if v > 0 else "-inf"
        return repr(v)
    if isinstance(v, int):
        return str(v) if abs(v) < 10**20 else f"10**{len(str(abs(v))) - 1} (Python only)"
    if isinstance(v, str):
        return '"' + v.replace("\\", "\\\\").replace('"', '\\"') + '"'
    if isinstance(v, (list, tuple)):
        return "[" + ", ".join(toml_value(x) for x in v) + "]"
    if isinstance(v, dict):
        return "{" + ", ".join(f"{k} = {toml_value(x)}" for k, x in v.items()) + "}"
    return repr(v)


@dataclass(frozen=True)
class Case:
    """One rejected input.

    Attributes
    ----------
    id : str
        Test id.
    what : str
        The input, in words (first column of the docs table).
    path : str
        Expected ``ScenarioError.path`` (``""`` for file-level errors).
    rule : str
        A fragment the message must contain.
    edits : dict
        TOML path -> new value (``DELETE`` removes), applied to the ``scaled`` preset.
    text : str
        For file cases: the scenario file content (``None``: no file; ``"<dir>"``: a folder;
        bytes allowed).
    make : callable
        For Python/knowledge cases: builds the input (see the tests).
    """

    id: str
    what: str
    path: str
    rule: str
    edits: dict = field(default_factory=dict)
    text: Any = None
    make: Callable | None = None
    show: str = ""


T = Case  # short alias for the table below

TOML_CASES: list[Case] = [
    # unknown keys (with a suggestion)
    T("unknown-top-level", "unknown top-level table", "gain", "unknown key; did you mean 'gains'?",
      {"gain": {"Gamma": 10.0}}),
    T("unknown-nested", "unknown key in a table", "gains.Gama", "unknown key; did you mean 'Gamma'?",
      {"gains.Gama": 10.0}),
    T("unknown-agent-key", "unknown key in an agent", "agents[0].ofset",
      "unknown key; did you mean 'offset'?", {"agents[0].ofset": [0.0, 0.0, 0.0]}),
    T("unknown-vehicle-key", "unknown hydrodynamic coefficient", "vehicle.X_uuu",
      "unknown key; did you mean 'X_uu'?", {"vehicle.X_uuu": -1.0}),
    T("unknown-solver-key", "unknown solver option", "solver.max_steps",
      "unknown key; did you mean 'max_num_steps'?", {"solver.max_steps": 1000}),
    # missing required fields
    T("missing-agents", "no agents", "agents", "required field is missing", {"agents": DELETE}),
    T("missing-graph", "no [graph] table", "graph", "required field is missing", {"graph": DELETE}),
    T("missing-edges", "no graph.edges", "graph.edges", "required field is missing",
      {"graph.edges": DELETE}),
    T("missing-leader", "no [leader] table", "leader", "required field is missing", {"leader": DELETE}),
    T("missing-A0", "no leader.A0", "leader.A0", "required field is missing", {"leader.A0": DELETE}),
    T("missing-chi0", "no leader.chi0", "leader.chi0", "required field is missing",
      {"leader.chi0": DELETE}),
    T("missing-mass", "no vehicle mass", "vehicle.m", "required field is missing", {"vehicle.m": DELETE}),
    T("missing-vehicle-scale", "agent scale without a [vehicle] table", "agents[0].scale",
      "scales the [vehicle] table, which is missing", {"vehicle": DELETE}),
    T("missing-hydro", "no [vehicle] and no agent hydro", "agents[0].hydro",
      "required when there is no [vehicle] table",
      {"vehicle": DELETE, "agents": [{"id": 1, "eta0": [2.0, 18.0, 0.0]}]}),
    # wrong types
    T("type-number", "a string where a number is expected", "gains.Gamma", "must be a number, got string",
      {"gains.Gamma": "ten"}),
    T("type-bool-number", "a boolean where a number is expected", "phases.learning_s",
      "must be a number, got boolean", {"phases.learning_s": True}),
    T("type-integer", "a float agent id", "agents[0].id", "must be an integer, got float",
      {"agents[0].id": 1.5}),
    T("type-boolean", "a number where true/false is expected", "solver.compile",
      "must be true or false, got integer", {"solver.compile": 1}),
    T("type-string", "a number where a string is expected", "name", "must be a string, got integer",
      {"name": 7}),
    T("type-choice", "an unknown integrator method", "solver.method",
      "must be one of 'bdf', 'adams', 'lowrank', 'auto', got 'rk4'", {"solver.method": "rk4"}),
    T("type-table", "a number where a table is expected", "leader", "must be a table, got integer",
      {"leader": 5}),
    T("type-agents", "agents not an array of tables", "agents",
      "must be a non-empty array of tables ([[agents]])", {"agents": {"id": 1}}),
    T("type-agents-empty", "an empty agents array", "agents", "must be a non-empty array of tables",
      {"agents": []}),
    T("type-agent-entry", "an agent that is not a table", "agents[2]", "must be a table, got integer",
      {"agents[2]": 3}),
    T("type-vector", "a number where a 3-vector is expected", "agents[1].eta0",
      "must be an array of 3 numbers, got float", {"agents[1].eta0": 4.0}),
    T("type-edges", "graph.edges not an array", "graph.edges", "must be an array of [from, to]",
      {"graph.edges": "0->1"}),
    T("type-edge-node", "a non-integer node in an edge", "graph.edges[0]",
      "'from' must be an integer node id, got string", {"graph.edges[0]": ["0", 1]}),
    T("type-huge-int", "an integer too large for a float (Python dicts only)", "gains.Gamma",
      "must be finite, got an integer too large for a float", {"gains.Gamma": 10**400}),
    T("type-max-steps", "solver.max_num_steps beyond a C int", "solver.max_num_steps",
      "must be <= 2147483647", {"solver.max_num_steps": 2**40}),
    # wrong shapes
    T("shape-offset", "an offset of length 2", "agents[1].offset", "must have length 3, got 2",
      {"agents[1].offset": [3.0, -3.0]}),
    T("shape-eta0", "an initial pose of length 4", "agents[0].eta0", "must have length 3, got 4",
      {"agents[0].eta0": [2.0, 18.0, 0.0, 0.0]}),
    T("shape-A0-rows", "A0 with 5 rows", "leader.A0", "must be a 6x6 array of arrays",
      {"leader.A0": [[0.0] * 6] * 5}),
    T("shape-A0-row", "A0 with a row of length 5", "leader.A0[2]", "must have length 6, got 5",
      {"leader.A0[2]": [0.0] * 5}),
    T("shape-chi0", "chi0 of length 5", "leader.chi0", "must have length 6, got 5",
      {"leader.chi0": [0.0, 20.0, 0.0, 2.0, 0.0]}),
    T("shape-K1", "K1 of shape 2x2", "gains.K1", "must be a 3x3 array of arrays",
      {"gains.K1": [[1.0, 0.0], [0.0, 1.0]]}),
    T("shape-nodes", "rbf.nodes of length 2", "rbf.nodes", "must be an array of 3 integers",
      {"rbf.nodes": [8, 8]}),
    T("shape-delta", "two Δ expressions instead of three", "agents[1].delta",
      "must be an array of 3 expression strings", {"agents[1].delta": ["0", "0"]}),
    T("shape-edge", "an edge with four entries", "graph.edges[1]", "must be [from, to] or [from, to, weight]",
      {"graph.edges[1]": [1, 2, 1.0, 0.0]}),
    # NaN / inf anywhere (TOML has nan and inf literals)
    T("nan-eta0", "NaN in an initial pose", "agents[2].eta0[1]", "must be finite, got nan",
      {"agents[2].eta0[1]": float("nan")}),
    T("inf-chi0", "inf in chi0", "leader.chi0[1]", "must be finite, got inf",
      {"leader.chi0[1]": float("inf")}),
    T("nan-A0", "NaN in A0", "leader.A0[3][0]", "must be finite, got nan",
      {"leader.A0[3][0]": float("nan")}),
    T("nan-K2", "NaN gain K2", "gains.K2", "must be finite, got nan", {"gains.K2": float("nan")}),
    T("inf-mass", "infinite mass", "vehicle.m", "must be finite, got inf", {"vehicle.m": float("inf")}),
    T("nan-width", "NaN lattice width", "rbf.widths[0]", "must be finite, got nan",
      {"rbf.widths[0]": float("nan")}),
    T("inf-phase", "infinite learning phase", "phases.learning_s", "must be finite, got inf",
      {"phases.learning_s": float("inf")}),
    T("inf-envelope", "infinite envelope", "envelope.max_abs", "must be finite, got inf",
      {"envelope.max_abs": float("inf")}),
    # graph
    T("edge-negative", "a negative edge weight", "graph.edges[0][2]", "edge weight must be positive, got -1.0",
      {"graph.edges[0]": [0, 1, -1.0]}),
    T("edge-zero", "a zero edge weight", "graph.edges[2][2]", "edge weight must be positive, got 0.0",
      {"graph.edges[2]": [1, 3, 0.0]}),
    T("edge-nan", "a NaN edge weight", "graph.edges[0][2]", "must be finite, got nan",
      {"graph.edges[0]": [0, 1, float("nan")]}),
    T("edge-self-loop", "a self-loop", "graph.edges[1]", "self-loop on node 2 is not allowed",
      {"graph.edges[1]": [2, 2]}),
    T("edge-missing-agent", "an edge to an agent that does not exist", "graph.edges[5]",
      "edge 2->7 names a node that does not exist", {"graph.edges[5]": [2, 7]}),
    T("edge-into-leader", "an edge into the leader", "graph.edges[1]",
      "edge 1->0 names a node that does not exist", {"graph.edges[1]": [1, 0]}),
    T("edge-duplicate", "the same edge twice", "graph.edges[1]", "duplicate edge 0->1",
      {"graph.edges[1]": [0, 1]}),
    T("no-spanning-tree", "no spanning tree rooted at the leader", "graph.edges",
      "agents [4, 5] cannot be reached from node 0",
      {"graph.edges": [[0, 1], [1, 2], [1, 3], [5, 4], [4, 5]]}),
    T("no-leader-edge", "nobody hears the leader", "graph.edges",
      "agents [1, 2, 3, 4, 5] cannot be reached from node 0",
      {"graph.edges": [[1, 2], [1, 3], [3, 4], [4, 5], [2, 5]]}),
    # agents
    T("duplicate-ids", "duplicate agent ids", "agents", "duplicate agent ids [1]", {"agents[1].id": 1}),
    T("ids-gap", "agent ids not 1..N", "agents", "ids must be 1..5 (got [1, 2, 3, 4, 7])",
      {"agents[4].id": 7}),
    T("scale-zero", "a zero agent scale", "agents[0].scale", "must be positive, got 0.0",
      {"agents[0].scale": 0.0}),
    T("name-path", "a name that is not a folder name", "name",
      "must be a non-empty name usable as a folder name", {"name": "../../etc"}),
    # mass matrix and gains
    T("mass-not-spd", "a mass matrix that is not positive definite (m23 too large)", "agents[0].hydro",
      "mass matrix M (m - X_udot, m - Y_vdot, m*x_g - Y_rdot, I_z - N_rdot) must be symmetric positive "
      "definite", {"vehicle.Y_rdot": -20.0}),
    T("mass-negative", "a negative mass", "agents[0].hydro", "must be symmetric positive definite",
      {"vehicle.m": -5.0}),
    T("K1-not-pd", "K1 with a negative diagonal entry", "gains.K1",
      "must be symmetric positive definite; eigenvalues", {"gains.K1": [1.0, -1.0, 1.0]}),
    T("K1-not-symmetric", "K1 not symmetric", "gains.K1", "must be symmetric positive definite",
      {"gains.K1": [[1.0, 2.0, 0.0], [0.0, 1.0, 0.0], [0.0, 0.0, 1.0]]}),
    T("K2-zero", "K2 = 0", "gains.K2", "must be symmetric positive definite", {"gains.K2": 0.0}),
    T("Gamma-negative", "a negative adaptation gain Γ", "gains.Gamma", "must be positive, got -1.0",
      {"gains.Gamma": -1.0}),
    T("sigma-zero", "σ = 0", "gains.sigma", "must be positive, got 0.0", {"gains.sigma": 0.0}),
    T("beta-zero", "an observer gain of zero", "gains.beta1", "must be positive, got 0.0",
      {"gains.beta1": 0.0}),
    # lattice
    T("lattice-one-node", "a lattice with 1 node on an axis", "rbf.nodes[0]",
      "must be >= 2 nodes per axis, got 1", {"rbf.nodes": [1, 8, 8]}),
    T("lattice-width-zero", "a zero RBF width", "rbf.widths[1]", "must be positive, got 0.0",
      {"rbf.widths": [1.8, 0.0, 0.06]}),
    T("lattice-width-negative", "a negative RBF width", "rbf.widths[2]", "must be positive, got -0.06",
      {"rbf.widths": [1.8, 1.8, -0.06]}),
    T("lattice-empty-box", "a box with upper <= lower", "rbf.upper[0]", "must exceed rbf.lower[0] (-3.0)",
      {"rbf.upper[0]": -3.0}),
    T("lattice-too-large", "a lattice too large to simulate", "rbf.nodes",
      "lattice of 1000000 neurons is too large", {"rbf.nodes": [100, 100, 100]}),
    T("lattice-too-large-agents", "a lattice small for one agent but too large for all five", "rbf.nodes",
      "lattice of 27000 neurons is too large for 5 agents (135000 neurons in all, at most 100000",
      {"rbf.nodes": [30, 30, 30]}),
    T("lattice-nodes-float", "a non-integer node count (not truncated)", "rbf.nodes",
      "must be an array of 3 integers", {"rbf.nodes": [8.9, 8, 8]}),
    T("max-steps-float", "a non-integer step limit (not truncated)", "solver.max_num_steps",
      "must be an integer, got float", {"solver.max_num_steps": 8.9}),
    # Δ expressions
    T("delta-syntax", "a Δ expression that does not parse", "agents[1].delta[0]",
      "does not parse: invalid syntax in '0.2*u**2 +'", {"agents[1].delta[0]": "0.2*u**2 +"}),
    T("delta-unknown-symbol", "a Δ expression with an unknown symbol", "agents[1].delta[2]",
      "unknown symbol 'w'; allowed: u, v, r, x, y, psi, pi, e", {"agents[1].delta[2]": "0.33*w"}),
    T("delta-unknown-function", "a Δ expression with an unknown function", "agents[2].delta[0]",
      "unknown function 'cosh'", {"agents[2].delta[0]": "-0.58 + cosh(v)"}),
    T("delta-code", "Python code in a Δ expression", "agents[0].delta[0]",
      "unknown function '__import__'", {"agents[0].delta[0]": "__import__('os')"}),
    T("delta-attribute", "attribute access in a Δ expression", "agents[0].delta[1]",
      "unsupported syntax 'u.real'", {"agents[0].delta[1]": "u.real"}),
    T("delta-arity", "a function with the wrong number of arguments", "agents[4].delta[0]",
      "sin() takes 1 argument, got 2", {"agents[4].delta[0]": "sin(v, u)"}),
    T("delta-type", "a boolean as a Δ expression", "agents[0].delta[2]",
      "must be an expression string, got boolean", {"agents[0].delta[2]": True}),
    T("delta-long", "a Δ expression of 2000 characters", "agents[0].delta[0]",
      "is too long (2000 characters; at most 1000)", {"agents[0].delta[0]": "u+" * 999 + "u0"}),
    T("delta-not-finite", "a Δ expression that is infinite at the initial state", "agents[0].delta[0]",
      "'1/u' is inf at the agent's initial state", {"agents[0].delta[0]": "1/u"}),
    # leader, phases, solver, envelope
    T("leader-no-period", "a leader without an oscillatory mode and no period_s", "leader.period_s",
      "A0 has no oscillatory mode; give period_s", {"leader.A0": [[0.0] * 6] * 6}),
    T("leader-period-negative", "a negative leader period", "leader.period_s", "must be positive, got -1.0",
      {"leader.period_s": -1.0}),
    T("phase-zero", "a zero learning phase", "phases.learning_s", "must be positive, got 0.0",
      {"phases.learning_s": 0.0}),
    T("phase-negative", "a negative experience phase", "phases.experience_s", "must be positive, got -1.0",
      {"phases.experience_s": -1.0}),
    T("window-zero", "an empty averaging window", "phases.window_periods", "must be positive, got 0.0",
      {"phases.window_periods": 0.0}),
    T("window-outside", "an averaging window longer than the learning phase", "phases.window_periods",
      "averaging window (20.0 periods = 1256.64 s) must lie inside the learning phase (1000 s)",
      {"phases.window_periods": 20.0}),
    T("metric-negative", "a negative metric window", "phases.metric_periods", "must be positive, got -2.0",
      {"phases.metric_periods": -2.0}),
    T("rtol-zero", "rtol = 0", "solver.rtol", "must be positive, got 0.0", {"solver.rtol": 0.0}),
    T("chunk-short", "a chunk shorter than the output step", "solver.chunk_s",
      "must be >= solver.output_dt (0.1), got 0.05", {"solver.chunk_s": 0.05}),
    T("max-steps-zero", "max_num_steps = 0", "solver.max_num_steps", "must be >= 1, got 0",
      {"solver.max_num_steps": 0}),
    T("min-step-large", "min_step not below the output step", "solver.min_step",
      "must be smaller than solver.output_dt (0.1), got 1.0", {"solver.min_step": 1.0}),
    T("envelope-zero", "a zero divergence envelope", "envelope.nu_factor", "must be positive, got 0.0",
      {"envelope.nu_factor": 0.0}),
    # thrust limits
    T("tau-max-zero", "a zero thrust limit", "actuators.tau_max[1]",
      "must be positive or inf (no limit), got 0.0", {"actuators": {"tau_max": [100.0, 0.0, 20.0]}}),
    T("tau-max-negative-inf", "a thrust limit of -inf", "actuators.tau_max[2]",
      "must be positive or inf (no limit), got -inf",
      {"actuators": {"tau_max": [100.0, 100.0, float("-inf")]}}),
    T("tau-max-nan", "a thrust limit that is nan", "actuators.tau_max[0]",
      "must be positive or inf (no limit), got nan",
      {"actuators": {"tau_max": [float("nan"), 100.0, 20.0]}}),
    T("tau-max-length", "two thrust limits instead of three", "actuators.tau_max",
      "must have length 3, got 2", {"actuators": {"tau_max": [100.0, 100.0]}}),
    T("tau-max-string", "a thrust limit written as a string", "actuators.tau_max[0]",
      "must be a number, got string", {"actuators": {"tau_max": ["100", 100.0, 20.0]}}),
    T("agent-tau-max-negative", "a negative per-agent thrust limit", "agents[2].tau_max[0]",
      "must be positive or inf (no limit), got -5.0", {"agents[2].tau_max": [-5.0, 100.0, 20.0]}),
    T("smooth-without-limits", "smooth saturation without a finite limit", "actuators.smooth",
      "needs a finite actuators.tau_max or agents[].tau_max", {"actuators": {"smooth": True}}),
    T("smooth-not-bool", "actuators.smooth not a boolean", "actuators.smooth",
      "must be true or false, got integer", {"actuators": {"smooth": 1}}),
    T("unknown-actuators-key", "unknown key in [actuators]", "actuators.rate",
      "unknown key; did you mean 'rate_max'?", {"actuators": {"rate": [1.0, 1.0, 1.0]}}),
    T("rate-max-zero", "a zero slew-rate limit", "actuators.rate_max[0]",
      "must be positive or inf (no limit), got 0.0", {"actuators": {"rate_max": [0.0, 10.0, 10.0]}}),
    T("time-constant-zero", "a zero actuator time constant", "actuators.time_constant_s",
      "must be positive, got 0.0", {"actuators": {"time_constant_s": 0.0}}),
    T("anti-windup-without-limits", "anti-windup without any limit", "actuators.anti_windup",
      "needs a finite actuators.tau_max", {"actuators": {"anti_windup": True}}),
    # at sea: current, waves, navigation noise (docs/at_sea.md)
    T("current-velocity-length", "a current with three components", "current.velocity",
      "must have length 2, got 3", {"current": {"velocity": [0.1, 0.0, 0.0]}}),
    T("current-gm-sigma-negative", "a negative Gauss-Markov sigma", "current.gm_sigma[0]",
      "must be >= 0, got -0.1", {"current": {"gm_sigma": [-0.1, 0.0]}}),
    T("current-sin-period-missing", "a current sinusoid without its period", "current.sin_period_s",
      "needs one period per sin_amplitude (1), got 0", {"current": {"sin_amplitude": [[0.1, 0.0]]}}),
    T("waves-frequency-missing", "a wave amplitude without its frequency", "waves.frequency",
      "needs one frequency per amplitude (1), got 0", {"waves": {"amplitude": [[1.0, 1.0, 0.1]]}}),
    T("waves-spectrum-unknown", "an unknown wave spectrum", "waves.spectrum",
      "must be one of", {"waves": {"spectrum": "bretschneider", "Hs": 1.0, "Tp": 8.0}}),
    T("waves-spectrum-no-Hs", "a spectrum without Hs", "waves.Hs", "must be > 0 with a spectrum",
      {"waves": {"spectrum": "jonswap", "Tp": 8.0, "gain": [1.0, 1.0, 0.1]}}),
    T("navigation-sigma-negative", "a negative navigation sigma", "navigation.sigma_nu[2]",
      "must be >= 0, got -0.01", {"navigation": {"sigma_nu": [0.0, 0.0, -0.01]}}),
    T("navigation-bandwidth-nyquist", "noise bandwidth above Nyquist", "navigation.bandwidth_hz",
      "must be below rate_hz / 2", {"navigation": {"sigma_eta": [0.01, 0.01, 0.0], "bandwidth_hz": 6.0}}),
    T("navigation-linear", "linearly interpolated navigation noise in a run", "navigation.interpolation",
      'only "hold" is wired', {"navigation": {"sigma_eta": [0.01, 0.01, 0.0], "interpolation": "linear"}}),
    T("navigation-rate-output-step", "a navigation rate that does not fit the output step",
      "navigation.rate_hz", "must be whole multiples of one another",
      {"navigation": {"sigma_eta": [0.01, 0.01, 0.0], "rate_hz": 3.0}}),
    # numbers that scale the work or memory of a run (issue 24)
    T("navigation-rate-huge", "a navigation rate of 100 kHz", "navigation.rate_hz",
      "must be at most 1000 Hz, got 100000",
      {"navigation": {"sigma_eta": [0.01, 0.01, 0.0], "rate_hz": 1e5}}),
    T("waves-n-components-huge", "a spectrum sampled into 10^9 sinusoids", "waves.n_components",
      "must be <= 10000, got 1000000000",
      {"waves": {"spectrum": "jonswap", "Hs": 1.0, "Tp": 8.0, "gain": [1.0, 1.0, 0.1],
                 "n_components": 10**9}}),
    T("waves-Hs-overflow", "a significant wave height of 1e308 m", "waves.Hs",
      "the spectrum's elevation amplitudes overflow",
      {"waves": {"spectrum": "jonswap", "Hs": 1e308, "Tp": 8.0, "gain": [1.0, 1.0, 0.1]}}),
    T("waves-gain-overflow", "a wave force gain that overflows", "waves.gain",
      "gain x elevation overflows",
      {"waves": {"spectrum": "pierson-moskowitz", "Hs": 1e150, "Tp": 8.0, "gain": [1e300, 1.0, 0.1]}}),
    T("current-samples-many", "a current sampled every millisecond", "current.gm_sample_s",
      "2e+06 samples, at most 100000",
      {"current": {"gm_sigma": [0.1, 0.1], "gm_sample_s": 1e-3}}),
    T("comms-period-tiny", "a broadcast period of 1 ns", "comms.periods",
      "must be 0 (continuous) or at least 0.001 s, got 1e-09: 1e+09 broadcasts",
      {"comms": {"periods": 1e-9}}),
    T("comms-period-tiny-per-agent", "one agent's broadcast period of 1 µs", "comms.periods[3]",
      "must be 0 (continuous) or at least 0.001 s, got 1e-06",
      {"comms": {"periods": [1.0, 1.0, 1.0, 1e-6, 1.0]}}),
    T("comms-leader-period-tiny", "a leader period of 1 ns", "comms.leader_period",
      "must be 0 (continuous) or at least 0.001 s", {"comms": {"periods": 1.0, "leader_period": 1e-9}}),
    T("comms-tdma-slot-tiny", "a TDMA slot of 1 ns", "comms.tdma.slot",
      "must be 0 (no TDMA) or at least 0.001 s", {"comms": {"tdma": {"slot": 1e-9}}}),
    T("comms-outage-tiny", "link outages of 1 ns on average", "comms.outages.mean_up",
      "must be 0 (no random outages) or at least 0.001 s",
      {"comms": {"periods": 1.0, "outages": {"mean_up": 1e-9, "mean_down": 1e-9}}}),
    T("comms-tick-tiny", "a delivery tick of 1e-320 s", "comms.tick",
      "must be 0 (exact) or at least 1e-06 s", {"comms": {"periods": 1.0, "tick": 1e-320}}),
    T("comms-cycle-tiny", "a topology cycle of 1 ns", "comms.topology_cycle",
      "must be 0 (the last mode holds) or at least 0.001 s",
      {"comms": {"periods": 1.0, "topology_cycle": 1e-9,
                 "topology": [{"start": 0.0, "edges": [[0, 1], [1, 2], [1, 3], [3, 4], [2, 5]]}]}}),
    T("comms-topology-never-connected", "a topology schedule never jointly connected",
      "comms.topology", "never jointly connected, Assumption 2): agents [1, 2, 3, 4, 5] cannot be "
      "reached from node 0", {"comms": {"topology": [{"start": 0.0, "edges": [[1, 2], [1, 3]]}]}}),
    # wave filtering (docs/at_sea.md, "Wave filtering")
    T("wave-filter-no-frequency", "a wave filter without [waves] or frequencies", "wave_filter.frequency",
      "needs frequencies (rad/s) when [waves] gives none", {"wave_filter": {"enabled": True}}),
    T("wave-filter-frequency-zero", "a zero filter frequency", "wave_filter.frequency[1]",
      "must be positive, got 0.0", {"wave_filter": {"enabled": True, "frequency": [0.3, 0.0]}}),
    T("wave-filter-frequency-repeated", "a filter frequency given twice", "wave_filter.frequency",
      "must be distinct", {"wave_filter": {"enabled": True, "frequency": [0.3, 0.7, 0.3]}}),
    T("wave-filter-variant-unknown", "an unknown filter variant", "wave_filter.variant",
      "must be one of", {"wave_filter": {"enabled": True, "variant": "kalman", "frequency": [0.3]}}),
    T("wave-filter-depth", "a notch as deep as it is wide", "wave_filter.depth",
      "must be below wave_filter.damping (0.1), got 0.1", {"wave_filter": {"depth": 0.1}}),
    T("wave-filter-gain-zero", "a zero resonator gain", "wave_filter.gain", "must be positive, got 0.0",
      {"wave_filter": {"enabled": True, "gain": 0.0, "frequency": [0.3]}}),
    T("wave-filter-leakage-negative", "a negative resonator leakage", "wave_filter.leakage",
      "must be >= 0, got -0.1", {"wave_filter": {"leakage": -0.1}}),
]


FILE_CASES: list[Case] = [
    Case("file-missing", "a scenario file that does not exist", "",
         "cannot read scenario file 'scenario.toml': No such file or directory", text=None),
    Case("file-directory", "a folder instead of a file", "",
         "cannot read scenario file 'scenario.toml': Is a directory", text="<dir>"),
    Case("file-syntax", "invalid TOML syntax", "", "scenario.toml: not valid TOML: Invalid value (at line 1, column 8)",
         text="name = \n"),
    Case("file-duplicate-key", "a key given twice (invalid TOML)", "", "not valid TOML: Cannot overwrite a value",
         text='preset = "scaled"\n[gains]\nGamma = 1.0\nGamma = 2.0\n'),
    Case("file-not-utf8", "a file that is not UTF-8 text", "", "not valid TOML: not UTF-8 text (byte 0)",
         text=b"\xff\xfe name = 1\n"),
    Case("file-unknown-preset", "an unknown preset", "preset",
         "unknown preset 'scalde' (known: scaled, paper, scaled_original, scaled_reuse); did you mean 'scaled'?", text='preset = "scalde"\n'),
    Case("file-nan-literal", "TOML's nan literal in a gain", "gains.K1", "must be finite, got nan",
         text='preset = "scaled"\n[gains]\nK1 = nan\n'),
    Case("file-inf-literal", "TOML's inf literal in an offset", "agents[1].offset[0]", "must be finite, got inf",
         text='preset = "paper"\n[[agents]]\nid = 1\n[[agents]]\nid = 2\noffset = [inf, 0.0, 0.0]\n'),
    Case("file-dev-zero", "a link to /dev/zero (endless bytes)", "",
         "cannot read scenario file 'scenario.toml': not a regular file (a character device)", text="<devzero>"),
    Case("file-fifo", "a FIFO (opening it would wait for a writer forever)", "",
         "cannot read scenario file 'scenario.toml': not a regular file (a FIFO)", text="<fifo>"),
    Case("file-too-large", "a valid scenario padded past the 1 MiB cap", "",
         "cannot read scenario file 'scenario.toml': 1048596 bytes is larger than the limit of 1048576 bytes",
         text="<big>"),
]

#: Marker texts of FILE_CASES that stand for special files (see run_file_case).
SPECIAL_FILES = {"<dir>": "(a folder)", "<devzero>": "(a symbolic link to /dev/zero)",
                 "<fifo>": "(a FIFO)", "<big>": "(`preset = \"scaled\"` and a 1 MiB comment)"}


def _replace_agent(sc: Scenario, k: int, **changes) -> Scenario:
    agents = list(sc.agents)
    agents[k] = dataclasses.replace(agents[k], **changes)
    return dataclasses.replace(sc, agents=tuple(agents))


PYTHON_CASES: list[Case] = [
    Case("py-offset-shape", "Agent.offset of length 2", "agents[1].offset", "must have length 3, got 2",
         make=lambda sc: _replace_agent(sc, 1, offset=(3.0, -3.0)),
         show="dataclasses.replace(agent 2, offset=(3.0, -3.0))"),
    Case("py-eta0-nan", "numpy NaN in Agent.eta0", "agents[0].eta0[2]", "must be finite, got nan",
         make=lambda sc: _replace_agent(sc, 0, eta0=np.array([2.0, 18.0, np.nan])),
         show="eta0=np.array([2.0, 18.0, np.nan])"),
    Case("py-hydro-type", "Agent.hydro not a Hydrodynamics", "agents[0].hydro",
         "must be a Hydrodynamics, got dict", make=lambda sc: _replace_agent(sc, 0, hydro={"m": 1.0}),
         show='hydro={"m": 1.0}'),
    Case("py-delta-type", "Agent.delta a string instead of 3 strings", "agents[3].delta",
         "must be an array of 3 expression strings", make=lambda sc: _replace_agent(sc, 3, delta="0"),
         show='delta="0"'),
    Case("py-self-loop", "a self-loop in Scenario.edges", "graph.edges[6]", "self-loop on node 3",
         make=lambda sc: dataclasses.replace(sc, edges=sc.edges + ((3, 3, 1.0),)),
         show="edges=sc.edges + ((3, 3, 1.0),)"),
    Case("py-order", "agents not in id order", "agents[0].id", "agents must be in id order 1..5",
         make=lambda sc: dataclasses.replace(sc, agents=sc.agents[::-1]), show="agents=sc.agents[::-1]"),
    Case("py-gamma-replace", "Scenario.replace with a negative Γ", "gains.Gamma", "must be positive, got -1.0",
         make=lambda sc: sc.replace(gains=Gains(Gamma=-1.0, K1=sc.gains.K1)),
         show="sc.replace(gains=Gains(Gamma=-1.0))"),
    Case("py-lattice-type", "Scenario.lattice not a Lattice", "rbf", "must be a Lattice, got tuple",
         make=lambda sc: dataclasses.replace(sc, lattice=(8, 8, 8)), show="lattice=(8, 8, 8)"),
    Case("py-with-updates", "with_updates on a field that does not exist", "gains.Gama",
         "unknown key; did you mean 'Gamma'?", make=lambda sc: sc.with_updates({"gains.Gama": 1.0}),
         show='sc.with_updates({"gains.Gama": 1.0})'),
    Case("py-with-updates-path", "with_updates through a number", "gains.Gamma.x", "no such field to update",
         make=lambda sc: sc.with_updates({"gains.Gamma.x": 1.0}), show='sc.with_updates({"gains.Gamma.x": 1.0})'),
    Case("py-complex-gain", "a complex gain", "gains.Gamma", "must be a number, got complex",
         make=lambda sc: dataclasses.replace(sc, gains=dataclasses.replace(sc.gains, Gamma=10 + 0j)),
         show="gains=dataclasses.replace(sc.gains, Gamma=10 + 0j)"),
    Case("py-complex-array", "a complex numpy array as an initial pose", "agents[0].eta0[0]",
         "must be a number, got complex",
         make=lambda sc: _replace_agent(sc, 0, eta0=np.array([2.0, 18.0, 0.0], complex)),
         show="eta0=np.array([2.0, 18.0, 0.0], complex)"),
    Case("py-nodes-float", "a non-integer lattice size (not truncated)", "rbf.nodes",
         "must be an array of 3 integers",
         make=lambda sc: dataclasses.replace(sc, lattice=dataclasses.replace(sc.lattice, nodes=(8.9, 8, 8))),
         show="lattice=dataclasses.replace(sc.lattice, nodes=(8.9, 8, 8))"),
]


def _knowledge(lattice: Lattice, n_agents: int = 5) -> Knowledge:
    return Knowledge(np.zeros((n_agents, lattice.size, 3)), lattice, (0.0, 1.0), "test", "")


def _altered_knowledge(path: Path, **members) -> None:
    """The scaled preset's knowledge file (format 2) with ``members`` replaced."""
    import io
    import zipfile

    from formlearn_sym.learning.phases import plant_hash

    sc = load_preset("scaled")
    Knowledge(np.zeros((sc.n_agents, sc.lattice.size, 3)), sc.lattice, (0.0, 1.0), sc.name,
              sc.structure_hash(), plant_hash(sc)).save(path)
    with zipfile.ZipFile(path) as z:
        data = {i.filename: z.read(i) for i in z.infolist()}
    for key, value in members.items():
        buf = io.BytesIO()
        np.lib.format.write_array(buf, np.asarray(value), allow_pickle=False)
        data[f"{key}.npy"] = buf.getvalue()
    with zipfile.ZipFile(path, "w") as z:
        for name, blob in sorted(data.items()):
            z.writestr(name, blob)


def _write_knowledge(path: Path, kind: str) -> None:
    scaled_lat = load_preset("scaled").lattice
    if kind == "nodes":
        _knowledge(dataclasses.replace(scaled_lat, nodes=(6, 6, 6))).save(path)
    elif kind == "box":
        _knowledge(Lattice()).save(path)  # the paper's [-100, 100]^3
    elif kind == "agents":
        _knowledge(scaled_lat, n_agents=4).save(path)
    elif kind == "fields":
        np.savez(path, W_bar=np.zeros((5, 512, 3)))
    elif kind == "truncated":
        _knowledge(scaled_lat).save(path)
        data = path.read_bytes()
        path.write_bytes(data[: len(data) // 2])
    elif kind == "empty":
        path.write_bytes(b"")
    elif kind in ("format-99", "format-2-blank"):
        _altered_knowledge(path, **({"format": 99} if kind == "format-99" else {"plant_hash": ""}))
    elif kind == "missing":
        pass
    else:  # pragma: no cover
        raise ValueError(kind)


KNOWLEDGE_CASES: list[Case] = [
    Case("weights-nodes", "a weights file learned on another lattice (nodes)", "",
         "lattice nodes [6.0, 6.0, 6.0] does not match the scenario's rbf.nodes [8.0, 8.0, 8.0]",
         text="nodes"),
    Case("weights-box", "a weights file learned on another lattice box", "",
         "lattice lower [-100.0, -100.0, -100.0] does not match the scenario's rbf.lower [-3.0, -3.0, -0.1]",
         text="box"),
    Case("weights-agents", "a weights file for another number of agents", "",
         "has weights for 4 agents, the scenario has 5", text="agents"),
    Case("weights-fields", "an npz that is not a knowledge file", "",
         "not a knowledge file (missing lattice_lower, lattice_upper, lattice_nodes, lattice_widths)",
         text="fields"),
    Case("weights-missing", "a weights file that does not exist", "", "cannot read knowledge file",
         text="missing"),
    Case("weights-truncated", "a truncated weights file", "", "cannot read knowledge file", text="truncated"),
    Case("weights-empty", "an empty weights file", "", "cannot read knowledge file", text="empty"),
    Case("weights-format-99", "a weights file of an unknown format", "",
         "knowledge format 99 is not one this version reads (1, 2)", text="format-99"),
    Case("weights-format-2-blank", "a format-2 weights file whose plant hash was blanked", "",
         "knowledge format 2 needs its plant_hash (16 hex digits), got ''", text="format-2-blank"),
]

# Runs refused before anything is built or written (formlearn_sym.solver.event_estimate, .resources): the
# scenario is valid, the phase it asks for is not. ``make`` gives the phases' durations
# (None: the scenario's phases.learning_s / experience_s), ``show`` the command line.
LIMIT_CASES: list[Case] = [
    Case("limit-hold-edges", "navigation noise at 1 kHz over 3000 s", "navigation.rate_hz",
         "1000 Hz gives ~3e+06 hold edges of the navigation noise in the 3000 s learning phase",
         {"navigation": {"sigma_eta": [0.01, 0.01, 0.0], "rate_hz": 1000.0}},
         make=lambda: (3000.0, 2.0), show="--duration 3000"),
    Case("limit-broadcasts", "broadcasts every millisecond over the 1000 s phase", "comms.periods",
         "0.001 s gives ~5e+06 broadcasts in the 1000 s learning phase",
         {"comms": {"periods": 0.001}}, make=lambda: (None, None), show=""),
    Case("limit-outages", "link outages of 1 ms on average over the 1000 s phase",
         "comms.outages.mean_up", "link outage transitions in the 1000 s learning phase",
         {"comms": {"periods": 1.0, "outages": {"mean_up": 0.001, "mean_down": 0.001}}},
         make=lambda: (None, None), show=""),
    # CVODES keeps one integrator per relative grid (the low-rank loop, auto's choice, needs none)
    Case("limit-jitter-without-tick", "random jitter without comms.tick over 50 s, CVODES BDF",
         "comms.tick", "gives every delivery segment its own output grid",
         {"comms": {"periods": 0.1, "jitter": 0.05}, "solver.method": "bdf"},
         make=lambda: (50.0, 2.0), show="--duration 50"),
    Case("limit-memory-samples", "10^10 output samples", "duration",
         "the largest part is the stored signals", {}, make=lambda: (1e9, 2.0),
         show="--duration 1e9"),
    Case("limit-memory-chunk", "output_dt = 1e-6 s", "solver.output_dt",
         "the largest part is one chunk's output buffers",
         {"solver.output_dt": 1e-6, "solver.min_step": 1e-12}, make=lambda: (100.0, 2.0),
         show="--duration 100"),
]

#: Values of $FORMLEARN_MAX_MEMORY_GB that are refused (docs/errors.md lists their messages).
MEMORY_LIMIT_VALUES = ("nan", "-1", "0", "inf", "8GB")

WARNING_CASES: list[Case] = [
    Case("warn-box", "a lattice box that does not contain the leader's velocity orbit (warning)", "",
         "rbf lattice box [-1.0, -1.0, -0.01]..[1.0, 1.0, 0.01] does not contain the leader's velocity "
         "orbit [-2.0, -2.0, -0.05]..[2.0, 2.0, 0.05]",
         {"rbf.lower": [-1.0, -1.0, -0.01], "rbf.upper": [1.0, 1.0, 0.01]}),
]


# ----------------------------------------------------------------------------- runners
# (also used by scripts/make_error_table.py to produce the exact messages)


def run_toml_case(case: Case) -> ScenarioError:
    """The error of a TOML case (fails if there is none)."""
    data = apply_edits(base_dict(), case.edits)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", ScenarioWarning)
        try:
            scenario_from_dict(data)
        except ScenarioError as exc:
            return exc
    raise AssertionError(f"{case.id}: accepted")


def run_file_case(case: Case, folder: Path) -> ScenarioError:
    """The error of loading ``folder/scenario.toml`` made from ``case.text`` (cwd = folder)."""
    import os

    p = folder / "scenario.toml"
    if case.text == "<dir>":
        p.mkdir()
    elif case.text == "<devzero>":
        if not os.path.exists("/dev/zero"):
            pytest.skip("no /dev/zero")
        p.symlink_to("/dev/zero")
    elif case.text == "<fifo>":
        if not hasattr(os, "mkfifo"):
            pytest.skip("no FIFOs here")
        os.mkfifo(p)
    elif case.text == "<big>":
        p.write_text('preset = "scaled"\n#' + "x" * (1 << 20) + "\n", encoding="utf-8")
    elif isinstance(case.text, bytes):
        p.write_bytes(case.text)
    elif case.text is not None:
        p.write_text(case.text, encoding="utf-8")
    old = os.getcwd()
    os.chdir(folder)
    try:
        with warnings.catch_warnings(), deadline(20):  # a loader that opens a FIFO blocks for ever
            warnings.simplefilter("ignore", ScenarioWarning)
            load_scenario("scenario.toml")
    except ScenarioError as exc:
        return exc
    finally:
        os.chdir(old)
    raise AssertionError(f"{case.id}: accepted")


def run_python_case(case: Case) -> ScenarioError:
    """The error of validating the Python-built scenario of ``case``."""
    sc = load_preset("scaled")
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", ScenarioWarning)
        try:
            validate(case.make(sc))
        except ScenarioError as exc:
            return exc
    raise AssertionError(f"{case.id}: accepted")


def run_knowledge_case(case: Case, folder: Path) -> KnowledgeError:
    """The error of ``Knowledge.load("weights.npz", scaled)`` (cwd = folder)."""
    import os

    _write_knowledge(folder / "weights.npz", case.text)
    old = os.getcwd()
    os.chdir(folder)
    try:
        Knowledge.load("weights.npz", load_preset("scaled"))
    except KnowledgeError as exc:
        return exc
    finally:
        os.chdir(old)
    raise AssertionError(f"{case.id}: accepted")


def run_limit_case(case: Case) -> ScenarioError:
    """The refusal of the run of ``case`` (its phases checked as ``formlearn run`` checks them)."""
    from formlearn_sym.run.pipeline import _check_memory

    data = apply_edits(base_dict(), case.edits)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", ScenarioWarning)
        sc = scenario_from_dict(data)
    learn_s, exp_s = case.make()
    try:
        _check_memory(sc, learn_s, exp_s, ("learn", "reuse", "baseline"))
    except ScenarioError as exc:
        return exc
    raise AssertionError(f"{case.id}: accepted")


def run_memory_limit_value(value: str) -> ScenarioError:
    """The refusal of ``$FORMLEARN_MAX_MEMORY_GB = value``."""
    from formlearn_sym.solver.resources import memory_limit_gb

    old = os.environ.get("FORMLEARN_MAX_MEMORY_GB")
    os.environ["FORMLEARN_MAX_MEMORY_GB"] = value
    try:
        memory_limit_gb()
    except ScenarioError as exc:
        return exc
    finally:
        if old is None:
            del os.environ["FORMLEARN_MAX_MEMORY_GB"]
        else:
            os.environ["FORMLEARN_MAX_MEMORY_GB"] = old
    raise AssertionError(f"FORMLEARN_MAX_MEMORY_GB={value!r}: accepted")


def run_warning_case(case: Case) -> str:
    """The warning message of a warning case."""
    data = apply_edits(base_dict(), case.edits)
    with warnings.catch_warnings(record=True) as rec:
        warnings.simplefilter("always", ScenarioWarning)
        scenario_from_dict(data)
    msgs = [str(w.message) for w in rec if issubclass(w.category, ScenarioWarning)]
    assert len(msgs) == 1, msgs
    return msgs[0]


def _check(exc: ScenarioError, case: Case) -> None:
    assert exc.path == case.path, f"path {exc.path!r} != {case.path!r} ({exc})"
    assert case.rule in exc.rule, f"{case.rule!r} not in {exc.rule!r}"
    msg = str(exc)
    assert "\n" not in msg
    assert msg == (f"{case.path}: {exc.rule}" if case.path else exc.rule)


# ----------------------------------------------------------------------------- tests


def test_presets_are_valid():
    with warnings.catch_warnings():
        warnings.simplefilter("error", ScenarioWarning)
        for name in ("scaled", "paper"):
            sc = load_preset(name)
            validate(sc)
            assert scenario_from_dict(scenario_to_dict(sc)) == sc


def test_case_ids_unique():
    ids = [c.id for c in TOML_CASES + FILE_CASES + PYTHON_CASES + KNOWLEDGE_CASES + LIMIT_CASES
           + WARNING_CASES]
    assert len(ids) == len(set(ids))


@pytest.mark.parametrize("case", TOML_CASES, ids=lambda c: c.id)
def test_toml_case(case):
    _check(run_toml_case(case), case)


@pytest.mark.parametrize("case", FILE_CASES, ids=lambda c: c.id)
def test_file_case(case, tmp_path):
    _check(run_file_case(case, tmp_path), case)


@pytest.mark.parametrize("case", PYTHON_CASES, ids=lambda c: c.id)
def test_python_case(case):
    _check(run_python_case(case), case)


@pytest.mark.parametrize("case", KNOWLEDGE_CASES, ids=lambda c: c.id)
def test_knowledge_case(case, tmp_path):
    exc = run_knowledge_case(case, tmp_path)
    assert case.rule in str(exc)
    assert str(exc).startswith("weights.npz: ")
    assert "\n" not in str(exc)


@pytest.mark.parametrize("case", LIMIT_CASES, ids=lambda c: c.id)
def test_limit_case(case, monkeypatch):
    monkeypatch.delenv("FORMLEARN_MAX_MEMORY_GB", raising=False)
    clock = cpu_clock()
    _check(run_limit_case(case), case)
    assert clock.elapsed() < 5.0  # counted, not generated


@pytest.mark.parametrize("value", MEMORY_LIMIT_VALUES)
def test_memory_limit_value(value):
    exc = run_memory_limit_value(value)
    assert exc.path == "$FORMLEARN_MAX_MEMORY_GB" and "must be a finite number of GB > 0" in exc.rule


@pytest.mark.parametrize("case", WARNING_CASES, ids=lambda c: c.id)
def test_warning_case(case):
    assert case.rule in run_warning_case(case)


def test_python_scenario_accepts_numpy_values():
    sc = load_preset("scaled")
    A0 = np.asarray(sc.leader.A0)
    sc2 = dataclasses.replace(sc, leader=dataclasses.replace(sc.leader, A0=A0),
                              agents=tuple(dataclasses.replace(a, eta0=np.asarray(a.eta0),
                                                               nu0=np.zeros(3)) for a in sc.agents))
    validate(sc2)


def test_scenario_constructor_does_not_validate():
    """The check module builds broken scenarios on purpose: only validate() rejects them."""
    sc = load_preset("scaled")
    bad = dataclasses.replace(sc, gains=Gains(Gamma=-1.0))
    with pytest.raises(ScenarioError, match="gains.Gamma"):
        validate(bad)


def test_scenario_error_is_a_value_error():
    exc = run_toml_case(TOML_CASES[0])
    assert isinstance(exc, ValueError)


def test_error_table_is_current():
    """docs/errors.md is generated from these cases (python scripts/make_error_table.py)."""
    spec = importlib.util.spec_from_file_location("make_error_table", ROOT / "scripts" / "make_error_table.py")
    mod = importlib.util.module_from_spec(spec)
    sys.modules[spec.name] = mod
    spec.loader.exec_module(mod)
    assert (ROOT / "docs" / "errors.md").read_text(encoding="utf-8") == mod.render(), \
        "docs/errors.md is stale: run python scripts/make_error_table.py"


# ----------------------------------------------------------------------------- the CLI


def _cli(argv, capsys):
    rc = cli.main(argv)
    out = capsys.readouterr()
    return rc, out.out, out.err


CLI_INPUT_CASES = [
    ("missing-file", ["run", "--scenario", "{tmp}/missing.toml"], None,
     "formlearn run: error: invalid scenario: cannot read scenario file"),
    ("syntax", ["run", "--scenario", "{tmp}/s.toml"], "name = \n", "not valid TOML"),
    ("not-utf8", ["run", "--scenario", "{tmp}/s.toml"], b"\xff\xfe", "not UTF-8"),
    ("field", ["run", "--scenario", "{tmp}/s.toml"], 'preset = "scaled"\n[gains]\nGamma = -1.0\n',
     "formlearn run: error: invalid scenario: gains.Gamma: must be positive, got -1.0"),
    ("unknown-preset", ["run", "--preset", "nope"], None, "preset: unknown preset 'nope'"),
    ("duration-inf", ["run", "--duration", "inf", "--out", "{tmp}/o"], None, "--duration"),
    ("duration-nan", ["run", "--duration", "nan", "--out", "{tmp}/o"], None, "--duration"),
    ("out-not-dir", ["run", "--duration", "130", "--out", "{tmp}/afile/o", "--no-figures"], None, "{tmp}/afile"),
]


@pytest.mark.parametrize("name,argv,content,expect", CLI_INPUT_CASES, ids=[c[0] for c in CLI_INPUT_CASES])
def test_cli_bad_input_exits_2_with_one_line(name, argv, content, expect, tmp_path, capsys):
    (tmp_path / "afile").write_text("not a folder")
    if content is not None:
        p = tmp_path / "s.toml"
        p.write_bytes(content if isinstance(content, bytes) else content.encode())
    argv = [a.replace("{tmp}", str(tmp_path)) for a in argv]
    rc, _, err = _cli(argv, capsys)
    assert rc == 2, err
    lines = [ln for ln in err.splitlines() if ln.strip()]
    assert len(lines) == 1, err
    assert lines[0].startswith("formlearn run: error: ")
    assert expect.replace("{tmp}", str(tmp_path)) in lines[0]


def test_cli_experience_duration_checked_before_learning(tmp_path, capsys):
    rc, _, err = _cli(["run", "--duration", "130", "--experience-duration", "-1", "--out",
                       str(tmp_path / "o"), "--no-figures"], capsys)
    assert rc == 2 and "--experience-duration" in err and "Traceback" not in err


def test_cli_warning_is_one_line(tmp_path, capsys):
    p = tmp_path / "s.toml"
    p.write_text('preset = "scaled"\n[rbf]\nlower = [-1.0, -1.0, -0.01]\nupper = [1.0, 1.0, 0.01]\n')
    # --duration 1 is then rejected (shorter than the averaging window): nothing runs
    rc, _, err = _cli(["run", "--scenario", str(p), "--duration", "1"], capsys)
    assert rc == 2
    lines = [ln for ln in err.splitlines() if ln.strip()]
    assert all(ln.startswith(("formlearn run: warning: ", "formlearn run: error: "))
               for ln in lines), err
    assert any("does not contain the leader's velocity orbit" in ln for ln in lines)


def test_cli_weights_mismatch_exits_2(tmp_path, capsys):
    """Any command that reads a weights file refuses a mismatched one with exit 2."""
    parser = cli.build_parser()
    sub = next(a for a in parser._actions if a.__class__.__name__ == "_SubParsersAction")
    found = None
    for cmd, p in sub.choices.items():
        for a in p._actions:
            if any(o in ("--weights", "--knowledge") for o in a.option_strings):
                found = (cmd, next(o for o in a.option_strings if o.startswith("--")))
    if found is None:
        pytest.skip("no command takes a weights file yet")
    w = tmp_path / "weights.npz"
    _write_knowledge(w, "nodes")
    rc, _, err = _cli([found[0], found[1], str(w), "--out", str(tmp_path / "o")], capsys)
    assert rc == 2, err
    lines = [ln for ln in err.splitlines() if ln.strip()]
    assert len(lines) == 1 and "Traceback" not in err and "weights.npz" in lines[0], err


@pytest.mark.parametrize("kind", ["dev-zero", "fifo"])
def test_cli_subprocess_refuses_special_files_quickly(kind, tmp_path):
    """``--scenario /dev/zero`` or a FIFO: exit 2 and one line at once (a timeout guards a hang)."""
    if kind == "dev-zero":
        if not os.path.exists("/dev/zero"):
            pytest.skip("no /dev/zero")
        path, expect = "/dev/zero", "not a regular file (a character device)"
    else:
        if not hasattr(os, "mkfifo"):
            pytest.skip("no FIFOs here")
        path, expect = str(tmp_path / "s.toml"), "not a regular file (a FIFO)"
        os.mkfifo(path)
    r = subprocess.run([sys.executable, "-m", "formlearn_sym.cli", "run", "--scenario", path],
                       capture_output=True, text=True, timeout=HANG_S, cwd=ROOT)
    assert r.returncode == 2, r.stderr
    lines = r.stderr.strip().splitlines()
    assert len(lines) == 1 and "Traceback" not in r.stderr, r.stderr
    assert lines[0] == (f"formlearn run: error: invalid scenario: cannot read scenario file "
                        f"{path!r}: {expect}")


@pytest.mark.parametrize("content", [None, "name = \n"], ids=["missing", "syntax"])
def test_cli_subprocess_no_traceback(content, tmp_path):
    p = tmp_path / "s.toml"
    if content is not None:
        p.write_text(content)
    r = subprocess.run([sys.executable, "-m", "formlearn_sym.cli", "run", "--scenario", str(p)],
                       capture_output=True, text=True, timeout=HANG_S)
    assert r.returncode == 2
    assert "Traceback" not in r.stderr
    assert len(r.stderr.strip().splitlines()) == 1, r.stderr

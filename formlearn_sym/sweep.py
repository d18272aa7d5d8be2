"""Sweeps: many formlearn runs over grids, seeded samples and digraphs, on Dask.

A sweep spec (TOML) names a base scenario and the axes to vary:

* ``[[grid]]`` — values of any scenario field given by its dotted TOML path
  (``gains.Gamma``, ``rbf.nodes``, ``agents.*.hydro.m``; ``*`` means every element);
* ``[[graphs]]`` — alternative digraphs (``name``, ``edges``);
* ``[random]`` — seeded samples: initial positions moved within a radius, every
  hydrodynamic coefficient scaled by 1 ± p %.

The points are the Cartesian product of the axes. Each point is a full scenario,
validated here (a rejected one is recorded with status ``"invalid"``) and shipped to a
worker as a plain dict (:func:`~formlearn_sym.scenario.scenario_to_dict`); the worker
rebuilds the scenario and its CasADi functions and runs :func:`run_point` — the same
function the serial mode calls, so results do not depend on where a point ran.

A point's key is a hash of its full scenario and of the run options that change
results (:func:`point_key`); its files go to ``DIR/points/<key>/`` (the pipeline's
``summary.json``, ``results.npz``, ``weights.npz``, … and the sweep's ``point.json``).
A point whose ``point.json`` holds a final status (:data:`COMPLETE`) is not run again,
so re-running a spec resumes it. The table ``DIR/sweep.csv`` has one row per point:
the varied values, the status and every figure of ``summary.json``; ``DIR/plots/``
has each figure of merit against each varied axis. See ``docs/sweep.md``.
"""

from __future__ import annotations

import argparse
import copy
import csv
import dataclasses
import difflib
import hashlib
import io
import itertools
import json
import math
import os
import re
import socket
import sys
import time
import tomllib
import traceback
import uuid
import warnings
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Callable, Mapping, Sequence

import numpy as np

from .errors import DivergenceError, ScenarioError
from .io import atomic_write_json, atomic_write_text
from .scenario import (PRESETS, Hydrodynamics, load_preset, load_scenario, scenario_from_dict,
                       scenario_to_dict)

__all__ = [
    "COMPLETE",
    "STEPS",
    "Axis",
    "RandomSpec",
    "RunOptions",
    "SweepSpec",
    "SweepPoint",
    "SweepResult",
    "load_sweep_spec",
    "sweep_spec_from_dict",
    "expand_points",
    "point_key",
    "set_path",
    "run_point",
    "run_sweep",
    "read_table",
    "is_timing_column",
    "plot_sweep",
    "FIGURES_OF_MERIT",
    "add_sweep_arguments",
    "sweep_command",
]

#: What one point runs: learning only; learning and experience (27) with W̄; or also the
#: W̄ = 0 baseline (``"all"``, what ``formlearn run`` does).
STEPS: tuple[str, ...] = ("learn", "learn+reuse", "all")

#: Final statuses: a point with one of these in its ``point.json`` is not run again.
#: ``"error"`` (an unexpected exception) and ``"killed"`` (its worker died
#: ``distributed.scheduler.allowed-failures`` times) are retried by the next invocation.
COMPLETE: tuple[str, ...] = ("ok", "diverged", "failed", "invalid")

_HYDRO_FIELDS = tuple(f.name for f in dataclasses.fields(Hydrodynamics))
_SPEC_KEYS = ("name", "description", "base", "grid", "graphs", "random", "run")


# ----------------------------------------------------------------------------- the spec

@dataclass(frozen=True)
class Axis:
    """One grid axis: every path in ``paths`` is set to each value in turn.

    Attributes
    ----------
    name : str
        Column name in the table (default: the path).
    paths : tuple of str
        Dotted TOML paths into the resolved scenario (``*`` = every list element).
    values : tuple
        The values, as TOML gives them (numbers, arrays, strings).
    """

    name: str
    paths: tuple[str, ...]
    values: tuple[Any, ...]


@dataclass(frozen=True)
class RandomSpec:
    """Seeded Monte Carlo perturbations, one draw per seed.

    Attributes
    ----------
    seeds : tuple of int
        One point per seed (per combination of the other axes).
    position_radius : float
        Each agent's initial (x, y) is moved to a uniform point of the disc of this
        radius (m) around its base value.
    heading : float
        Each agent's initial ψ is moved by U(−heading, +heading) (rad).
    hydro_percent : float
        Each coefficient in ``hydro_fields`` of each agent is multiplied by
        1 + U(−p, +p)/100 (zero coefficients stay zero).
    hydro_fields : tuple of str
        Default: every field of :class:`~formlearn_sym.scenario.Hydrodynamics`.
    """

    seeds: tuple[int, ...]
    position_radius: float = 0.0
    heading: float = 0.0
    hydro_percent: float = 0.0
    hydro_fields: tuple[str, ...] = _HYDRO_FIELDS


@dataclass(frozen=True)
class RunOptions:
    """What each point runs.

    Attributes
    ----------
    steps : {"learn", "learn+reuse", "all"}
        ``"all"`` (default) is ``formlearn run``: learn, reuse W̄, baseline W̄ = 0.
    duration, experience_duration : float or None
        Phase lengths; ``None`` uses the point's ``phases.learning_s`` /
        ``phases.experience_s`` (which may themselves be grid axes).
    figures : bool
        Write each point's ``figures/*.png`` (default off; not part of the key).
    """

    steps: str = "all"
    duration: float | None = None
    experience_duration: float | None = None
    figures: bool = False

    def key_dict(self) -> dict:
        """The options that change a point's results (they enter :func:`point_key`)."""
        return {"steps": self.steps, "duration": self.duration,
                "experience_duration": self.experience_duration}


@dataclass(frozen=True)
class SweepSpec:
    """A validated sweep spec (see :func:`sweep_spec_from_dict` for the TOML layout).

    Attributes
    ----------
    name, description : str
    base : dict
        The base scenario, resolved (``scenario_to_dict``), with ``[base.set]`` applied.
    base_source : str
        Preset name or scenario file it came from.
    grid : tuple of Axis
    graphs : tuple of (str, list of edges)
    random : RandomSpec or None
    run : RunOptions
    """

    name: str
    base: dict
    base_source: str
    grid: tuple[Axis, ...] = ()
    graphs: tuple[tuple[str, tuple], ...] = ()
    random: RandomSpec | None = None
    run: RunOptions = field(default_factory=RunOptions)
    description: str = ""

    @property
    def axes(self) -> list[str]:
        """Names of the varied axes, in table order (grid axes, ``graph``, ``seed``)."""
        names = [a.name for a in self.grid]
        if self.graphs:
            names.append("graph")
        if self.random is not None:
            names.append("seed")
        return names

    @property
    def n_points(self) -> int:
        """Number of points (product of the axis lengths)."""
        n = math.prod(len(a.values) for a in self.grid)
        return n * max(1, len(self.graphs)) * (len(self.random.seeds) if self.random else 1)


def _err(path: str, rule: str) -> ScenarioError:  # spec errors reuse ScenarioError(path, rule)
    return ScenarioError(path, rule)


def _check_keys(table: Mapping, allowed: Sequence[str], where: str) -> None:
    for key in table:
        if key not in allowed:
            near = difflib.get_close_matches(key, allowed, n=1)
            hint = f"; did you mean {near[0]!r}?" if near else ""
            raise _err(f"{where}.{key}" if where else key, f"unknown key{hint}")


def _split(path: str) -> list[str]:
    return [p for p in path.split(".")]


def _resolve(data: Any, parts: list[str], where: str, full: str) -> list[tuple[Any, str | int]]:
    """(container, key) pairs that ``parts`` names in ``data``; ``*`` fans out over lists."""
    head, rest = parts[0], parts[1:]
    if isinstance(data, list):
        if head == "*":
            idx = list(range(len(data)))
        else:
            try:
                idx = [int(head)]
            except ValueError:
                raise _err(where, f"{full!r}: {head!r} must be an index or '*' (an array)") from None
            if not -len(data) <= idx[0] < len(data):
                raise _err(where, f"{full!r}: index {head} out of range (length {len(data)})")
        if not rest:
            return [(data, i) for i in idx]
        out = []
        for i in idx:
            out += _resolve(data[i], rest, where, full)
        return out
    if isinstance(data, dict):
        if head not in data and not (not rest and head == "period_s"):
            near = difflib.get_close_matches(head, list(data), n=1)
            hint = f"; did you mean {near[0]!r}?" if near else ""
            raise _err(where, f"{full!r}: no field {head!r} here{hint}")
        if not rest:
            return [(data, head)]
        return _resolve(data[head], rest, where, full)
    raise _err(where, f"{full!r}: {head!r} goes below a value that is not a table or array")


def set_path(data: dict, path: str, value: Any, where: str = "") -> None:
    """Set ``path`` (dotted; ``*`` = every list element) in a scenario dict in place."""
    for node, key in _resolve(data, _split(path), where or path, path):
        node[key] = copy.deepcopy(value)


def _values(table: Mapping, where: str) -> tuple:
    given = [k for k in ("values", "linspace", "geomspace") if k in table]
    if len(given) != 1:
        raise _err(where, "give exactly one of values = [...], linspace = [start, stop, n], "
                          "geomspace = [start, stop, n]")
    kind = given[0]
    raw = table[kind]
    if kind == "values":
        if not isinstance(raw, list) or not raw:
            raise _err(f"{where}.values", "must be a non-empty array")
        return tuple(raw)
    if (not isinstance(raw, list) or len(raw) != 3 or isinstance(raw[2], bool)
            or not isinstance(raw[2], int) or raw[2] < 1
            or not all(isinstance(v, (int, float)) and not isinstance(v, bool) for v in raw[:2])):
        raise _err(f"{where}.{kind}", "must be [start, stop, n] with n a positive integer")
    if kind == "geomspace" and not (raw[0] > 0 and raw[1] > 0):
        raise _err(f"{where}.geomspace", "start and stop must be positive")
    fn = np.linspace if kind == "linspace" else np.geomspace
    return tuple(float(v) for v in fn(float(raw[0]), float(raw[1]), int(raw[2])))


def _number(table: Mapping, key: str, where: str, default: float) -> float:
    v = table.get(key, default)
    if isinstance(v, bool) or not isinstance(v, (int, float)) or not math.isfinite(v) or v < 0:
        raise _err(f"{where}.{key}", f"must be a non-negative number, got {v!r}")
    return float(v)


def sweep_spec_from_dict(data: Mapping[str, Any], root: str | Path = ".",
                         default_name: str = "sweep") -> SweepSpec:
    """Build and validate a :class:`SweepSpec` from a TOML-shaped mapping.

    Layout::

        name = "gamma"                       # optional (default: the file name)
        [base]
        preset = "scaled"                    # or scenario = "file.toml" (relative to the spec)
        [base.set]                           # fixed changes to the base, dotted paths
        "phases.window_periods" = 0.5
        [run]
        steps = "all"                        # "learn" | "learn+reuse" | "all"
        duration = 40.0                      # optional, else phases.learning_s
        experience_duration = 20.0           # optional, else phases.experience_s
        figures = false
        [[grid]]
        path = "gains.Gamma"                 # or a list of paths set together
        values = [5.0, 10.0]                 # or linspace / geomspace = [start, stop, n]
        name = "Gamma"                       # optional column name
        [[graphs]]
        name = "chain"
        edges = [[0, 1], [1, 2], [2, 3], [3, 4], [4, 5]]
        [random]
        seeds = [0, 1]                       # or samples = n (seeds 0..n-1)
        position_radius = 1.0
        heading = 0.0
        hydro_percent = 5.0

    Parameters
    ----------
    data : mapping
        The parsed spec.
    root : path
        Folder that relative scenario paths are read from.
    default_name : str
        Name when the spec gives none.

    Raises
    ------
    ScenarioError
        Naming the spec path (``grid[1].path``, ``random.seeds``, ...) and the rule.
    """
    _check_keys(data, _SPEC_KEYS, "")
    name = data.get("name", default_name)
    if not isinstance(name, str) or not name:
        raise _err("name", "must be a non-empty string")
    description = str(data.get("description", ""))

    b = data.get("base")
    if not isinstance(b, Mapping):
        raise _err("base", "required table: [base] with preset = \"...\" or scenario = \"file.toml\"")
    _check_keys(b, ("preset", "scenario", "set"), "base")
    if ("preset" in b) == ("scenario" in b):
        raise _err("base", "give exactly one of preset = \"...\" or scenario = \"file.toml\"")
    if "preset" in b:
        if b["preset"] not in PRESETS:
            raise _err("base.preset", f"unknown preset {b['preset']!r} (known: {', '.join(PRESETS)})")
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            base_sc = load_preset(b["preset"])
        source = f"preset {b['preset']}"
    else:
        p = Path(b["scenario"])
        p = p if p.is_absolute() else Path(root) / p
        try:
            with warnings.catch_warnings():
                warnings.simplefilter("ignore")
                base_sc = load_scenario(p)
        except ScenarioError as exc:
            raise _err("base.scenario", f"{p}: {exc}") from None
        source = str(p)
    base = scenario_to_dict(base_sc)
    sets = b.get("set", {})
    if not isinstance(sets, Mapping):
        raise _err("base.set", "must be a table of \"dotted.path\" = value")
    for path, value in sets.items():
        set_path(base, path, value, where=f"base.set.{path}")
    if sets:
        try:
            with warnings.catch_warnings():
                warnings.simplefilter("ignore")
                base = scenario_to_dict(scenario_from_dict(base, source="sweep base"))
        except ScenarioError as exc:
            raise _err("base.set", f"the base scenario with these changes is invalid: {exc}") from None

    r = data.get("run", {})
    if not isinstance(r, Mapping):
        raise _err("run", "must be a table")
    _check_keys(r, ("steps", "duration", "experience_duration", "figures"), "run")
    steps = r.get("steps", "all")
    if steps not in STEPS:
        raise _err("run.steps", f"must be one of {', '.join(map(repr, STEPS))}, got {steps!r}")
    durs = {}
    for key in ("duration", "experience_duration"):
        v = r.get(key)
        if v is not None and (isinstance(v, bool) or not isinstance(v, (int, float)) or not v > 0):
            raise _err(f"run.{key}", f"must be a positive number of seconds, got {v!r}")
        durs[key] = float(v) if v is not None else None
    figures = r.get("figures", False)
    if not isinstance(figures, bool):
        raise _err("run.figures", "must be true or false")
    run = RunOptions(steps, durs["duration"], durs["experience_duration"], figures)

    grid_raw = data.get("grid", [])
    if not isinstance(grid_raw, list):
        raise _err("grid", "must be an array of tables ([[grid]])")
    grid = []
    for k, g in enumerate(grid_raw):
        where = f"grid[{k}]"
        if not isinstance(g, Mapping):
            raise _err(where, "must be a table")
        _check_keys(g, ("path", "name", "values", "linspace", "geomspace"), where)
        paths = g.get("path")
        paths = [paths] if isinstance(paths, str) else paths
        if not isinstance(paths, list) or not paths or not all(isinstance(p, str) for p in paths):
            raise _err(f"{where}.path", "must be a dotted path string or an array of them")
        for p in paths:
            _resolve(base, _split(p), f"{where}.path", p)
        values = _values(g, where)
        axis_name = g.get("name", paths[0] if len(paths) == 1 else "+".join(paths))
        grid.append(Axis(str(axis_name), tuple(paths), values))

    graphs_raw = data.get("graphs", [])
    if not isinstance(graphs_raw, list):
        raise _err("graphs", "must be an array of tables ([[graphs]])")
    graphs = []
    for k, g in enumerate(graphs_raw):
        where = f"graphs[{k}]"
        if not isinstance(g, Mapping) or not isinstance(g.get("edges"), list):
            raise _err(where, "must be a table with edges = [[from, to], ...] (and a name)")
        _check_keys(g, ("name", "edges"), where)
        graphs.append((str(g.get("name", f"graph{k}")), tuple(map(tuple, g["edges"]))))
    gnames = [n for n, _ in graphs]
    if len(set(gnames)) != len(gnames):
        raise _err("graphs", f"names must differ, got {gnames}")

    rnd = None
    if "random" in data:
        rr = data["random"]
        if not isinstance(rr, Mapping):
            raise _err("random", "must be a table")
        _check_keys(rr, ("seeds", "samples", "position_radius", "heading", "hydro_percent",
                         "hydro_fields"), "random")
        if ("seeds" in rr) == ("samples" in rr):
            raise _err("random", "give exactly one of seeds = [...] or samples = n")
        if "samples" in rr:
            n = rr["samples"]
            if isinstance(n, bool) or not isinstance(n, int) or n < 1:
                raise _err("random.samples", f"must be a positive integer, got {n!r}")
            seeds = tuple(range(n))
        else:
            seeds = rr["seeds"]
            if (not isinstance(seeds, list) or not seeds
                    or not all(isinstance(s, int) and not isinstance(s, bool) and s >= 0 for s in seeds)):
                raise _err("random.seeds", "must be a non-empty array of non-negative integers")
            if len(set(seeds)) != len(seeds):
                raise _err("random.seeds", "seeds must differ")
            seeds = tuple(seeds)
        fields = rr.get("hydro_fields", list(_HYDRO_FIELDS))
        if not isinstance(fields, list) or not all(isinstance(f, str) for f in fields):
            raise _err("random.hydro_fields", "must be an array of coefficient names")
        for f in fields:
            if f not in _HYDRO_FIELDS:
                near = difflib.get_close_matches(f, _HYDRO_FIELDS, n=1)
                hint = f"; did you mean {near[0]!r}?" if near else ""
                raise _err("random.hydro_fields", f"unknown coefficient {f!r}{hint}")
        rnd = RandomSpec(seeds,
                         position_radius=_number(rr, "position_radius", "random", 0.0),
                         heading=_number(rr, "heading", "random", 0.0),
                         hydro_percent=_number(rr, "hydro_percent", "random", 0.0),
                         hydro_fields=tuple(fields))
    names = [a.name for a in grid] + (["graph"] if graphs else []) + (["seed"] if rnd else [])
    if len(set(names)) != len(names):
        raise _err("grid", f"axis names must differ, got {names} (give name = ...)")
    return SweepSpec(name, base, source, tuple(grid), tuple(graphs), rnd, run, description)


def load_sweep_spec(path: str | Path) -> SweepSpec:
    """Read and validate a sweep spec TOML file (see :func:`sweep_spec_from_dict`).

    Raises
    ------
    ScenarioError
        If the file is unreadable, not TOML, or breaks a rule (the message names the
        spec path).
    """
    p = Path(path)
    try:
        text = p.read_text(encoding="utf-8")
    except OSError as exc:
        raise _err("", f"cannot read sweep spec {str(p)!r}: {exc.strerror}") from None
    try:
        data = tomllib.loads(text)
    except tomllib.TOMLDecodeError as exc:
        raise _err("", f"{p}: not valid TOML: {exc}") from None
    return sweep_spec_from_dict(data, root=p.parent, default_name=p.stem)


# ----------------------------------------------------------------------------- the points

@dataclass
class SweepPoint:
    """One point of a sweep.

    Attributes
    ----------
    index : int
        Position in the product of the axes.
    values : dict
        Axis name → value.
    key : str
        :func:`point_key` (16 hex digits).
    scenario : dict or None
        The resolved scenario dict; ``None`` if the loader rejected it.
    error : str or None
        The loader's message for an invalid point.
    warnings : list of str
        Scenario warnings raised while validating it.
    """

    index: int
    values: dict
    key: str
    scenario: dict | None
    error: str | None = None
    warnings: list[str] = field(default_factory=list)


def point_key(scenario: Mapping, run: RunOptions) -> str:
    """SHA-256 (16 hex digits) of the full scenario dict and the result-changing run options."""
    blob = json.dumps({"scenario": scenario, "run": run.key_dict()}, sort_keys=True).encode()
    return hashlib.sha256(blob).hexdigest()[:16]


def _perturb(data: dict, rnd: RandomSpec, seed: int) -> None:
    """Apply seed ``seed``'s draw in place; positions and hydrodynamics use separate streams."""
    pos = np.random.default_rng([seed, 0])
    hyd = np.random.default_rng([seed, 1])
    for a in data["agents"]:
        rad = rnd.position_radius * math.sqrt(pos.random())
        ang = 2.0 * math.pi * pos.random()
        dpsi = rnd.heading * (2.0 * pos.random() - 1.0)
        x, y, psi = a["eta0"]
        a["eta0"] = [x + rad * math.cos(ang), y + rad * math.sin(ang), psi + dpsi]
        u = hyd.uniform(-1.0, 1.0, len(_HYDRO_FIELDS))
        for f, uk in zip(_HYDRO_FIELDS, u):
            if f in rnd.hydro_fields:
                a["hydro"][f] = a["hydro"][f] * (1.0 + rnd.hydro_percent / 100.0 * float(uk))


def expand_points(spec: SweepSpec) -> list[SweepPoint]:
    """Every point of ``spec``, validated, in axis-product order (last axis fastest)."""
    axes: list[list[tuple[Any, Callable[[dict], None]]]] = []
    for ax in spec.grid:
        axes.append([(v, (lambda d, ax=ax, v=v: [set_path(d, p, v, ax.name) for p in ax.paths]))
                     for v in ax.values])
    if spec.graphs:
        axes.append([(name, (lambda d, e=edges: d["graph"].__setitem__("edges", [list(x) for x in e])))
                     for name, edges in spec.graphs])
    if spec.random is not None:
        axes.append([(s, (lambda d, s=s: _perturb(d, spec.random, s))) for s in spec.random.seeds])
    names = spec.axes
    points = []
    for index, combo in enumerate(itertools.product(*axes)):
        data = copy.deepcopy(spec.base)
        values = {}
        error = None
        try:
            for nm, (v, apply) in zip(names, combo):
                values[nm] = v
                apply(data)
        except ScenarioError as exc:
            error = str(exc)
        with warnings.catch_warnings(record=True) as caught:
            warnings.simplefilter("always")
            sc_dict = None
            if error is None:
                try:
                    sc = scenario_from_dict(data, source=f"sweep point {index}")
                    sc_dict = scenario_to_dict(sc)
                    t = spec.run.duration
                    window = sc.phases.window_periods * sc.leader.period
                    if t is not None and t < window - 1e-9:
                        error = (f"run.duration {t:g} s is shorter than the averaging window "
                                 f"(phases.window_periods = {sc.phases.window_periods:g} periods "
                                 f"= {window:.6g} s)")
                        sc_dict = None
                except ScenarioError as exc:
                    error = str(exc)
        msgs = [str(w.message) for w in caught if "casadi" not in str(w.filename)]
        key = point_key(sc_dict if sc_dict is not None else {"invalid": data}, spec.run)
        points.append(SweepPoint(index, values, key, sc_dict, error, msgs))
    return points


# ----------------------------------------------------------------------------- one point

def _learn_only(sc, out: Path, duration: float | None) -> dict:
    """Learning (16)(17) and (24) only: ``summary.json``, ``results.npz``, ``weights.npz``."""
    import casadi as ca

    from .io import atomic_savez
    from .learning import learn
    from .metrics import approximation_rel_rms, weight_drift
    from .pipeline import phase_summary

    periods = sc.phases.metric_periods
    t_learn = float(duration if duration is not None else sc.phases.learning_s)
    summary: dict[str, Any] = {
        "scenario": sc.name, "scenario_hash": sc.structure_hash(), "casadi_version": ca.__version__,
        "n_agents": sc.n_agents, "n_neurons": sc.lattice.size, "leader_period_s": sc.leader.period,
        "learning_s": t_learn, "status": "running",
    }
    atomic_write_text(out / "scenario.json", json.dumps(scenario_to_dict(sc), indent=2))
    t0 = time.perf_counter()
    run = learn(sc, t_learn, progress=False)
    lres = run.result
    summary["learning"] = phase_summary(lres, periods)
    summary["learning"]["wall_s"] = time.perf_counter() - t0
    if run.knowledge is not None:
        run.knowledge.save(out / "weights.npz")
        summary["learning"]["weight_drift"] = weight_drift(lres).tolist()
        summary["learning"]["approx_rel_rms"] = approximation_rel_rms(
            lres, run.knowledge.W_bar, sc.lattice, periods).tolist()
        summary["learning"]["window"] = list(run.knowledge.window)
        summary["learning"]["W_bar_norm"] = np.linalg.norm(run.knowledge.W_bar, axis=1).tolist()
    summary["status"] = lres.status
    if lres.diagnosis is not None:
        summary["diagnosis"] = lres.diagnosis
    summary["wall_s"] = {"learning": summary["learning"]["wall_s"]}
    arrays = {f"learning/{k}": v for k, v in lres.arrays().items()}
    arrays["learning/status"] = np.array(lres.status)
    atomic_savez(out / "results.npz", arrays)
    atomic_write_json(out / "summary.json", summary)
    return summary


def run_point(payload: Mapping[str, Any]) -> dict:
    """Run one point; what a Dask worker (or the serial mode) executes.

    Parameters
    ----------
    payload : mapping
        ``key``, ``scenario`` (a plain scenario dict), ``run`` (the
        :class:`RunOptions` fields) and ``out_dir`` (the point's folder).

    Returns
    -------
    dict
        The point record: ``key``, ``status``, ``message``, ``diagnosis``, ``summary``
        (the point's ``summary.json`` as written), ``wall_s``, ``worker``. Never raises
        for a failing point: divergence gives its status, anything else ``"error"``.
    """
    os.environ.setdefault("MPLBACKEND", "Agg")
    warnings.filterwarnings("ignore", category=FutureWarning, module="casadi")
    t0, c0 = time.perf_counter(), time.process_time()
    rec: dict[str, Any] = {"key": payload["key"], "status": "error", "message": "",
                           "diagnosis": None, "summary": {},
                           "worker": f"{socket.gethostname()}:{os.getpid()}"}
    out = Path(payload["out_dir"])
    run = RunOptions(**payload["run"])
    try:
        out.mkdir(parents=True, exist_ok=True)
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            sc = scenario_from_dict(payload["scenario"], source=f"sweep point {payload['key']}")
        if run.steps == "learn":
            summary = _learn_only(sc, out, run.duration)
            if summary["status"] != "ok":
                rec["message"] = f"the learning phase {summary['status']}"
        else:
            from .pipeline import run_pipeline

            run_pipeline(sc, out, duration=run.duration, experience_duration=run.experience_duration,
                         progress=False, figures=run.figures, baseline=run.steps == "all",
                         log=lambda *a, **k: None)
        rec["status"] = "ok"
    except DivergenceError as exc:
        rec["status"] = "diverged"
        rec["message"] = str(exc)
        rec["diagnosis"] = exc.diagnosis
    except ScenarioError as exc:
        rec["status"] = "invalid"
        rec["message"] = str(exc)
    except Exception as exc:  # noqa: BLE001 - recorded, the sweep goes on
        rec["status"] = "error"
        rec["message"] = f"{type(exc).__name__}: {exc}"
        rec["diagnosis"] = {"traceback": traceback.format_exc(limit=8)}
    sfile = out / "summary.json"
    if sfile.exists():
        rec["summary"] = json.loads(sfile.read_text(encoding="utf-8"))
        st = rec["summary"].get("status")
        if rec["status"] in ("ok", "diverged") and st in ("ok", "diverged", "failed"):
            rec["status"] = st
        if rec["diagnosis"] is None and rec["summary"].get("diagnosis"):
            rec["diagnosis"] = rec["summary"]["diagnosis"]
    rec["wall_s"] = time.perf_counter() - t0
    rec["cpu_s"] = time.process_time() - c0
    return rec


# ----------------------------------------------------------------------------- the sweep

@dataclass
class SweepResult:
    """What :func:`run_sweep` did.

    Attributes
    ----------
    rows : list of dict
        One per point, the same as the table (typed values).
    table : Path
        ``DIR/sweep.csv``.
    out_dir : Path
    n_points, n_run, n_skipped : int
        Points in the spec, points run now, points already complete.
    counts : dict
        Status → number of points.
    wall_s : float
        Wall time of the run (without the final plots).
    plots : list of Path
    """

    rows: list[dict]
    table: Path
    out_dir: Path
    n_points: int
    n_run: int
    n_skipped: int
    counts: dict
    wall_s: float
    plots: list[Path] = field(default_factory=list)


def _read_record(path: Path) -> dict | None:
    try:
        return json.loads(path.read_text(encoding="utf-8"))
    except (OSError, ValueError):
        return None


def _flatten(prefix: str, obj: Any, out: dict) -> None:
    if isinstance(obj, dict):
        for k, v in obj.items():
            if k == "diagnosis":
                continue
            _flatten(f"{prefix}.{k}" if prefix else str(k), v, out)
    elif isinstance(obj, list):
        flat = list(_iter_flat(obj))
        for k, v in enumerate(obj):
            _flatten(f"{prefix}.{k}", v, out)
        nums = [float(v) for v in flat if isinstance(v, (int, float)) and not isinstance(v, bool)]
        if len(obj) > 1 and nums and len(nums) == len(flat):
            out[f"{prefix}.max"] = max(nums)
            out[f"{prefix}.mean"] = float(np.mean(nums))
    else:
        out[prefix] = obj


def _iter_flat(obj):
    for v in obj:
        if isinstance(v, list):
            yield from _iter_flat(v)
        else:
            yield v


def _natural(s: str):
    return [int(t) if t.isdigit() else t for t in re.split(r"(\d+)", s)]


def is_timing_column(name: str) -> bool:
    """True for columns that measure time or cache state (they differ between runs)."""
    last = name.split(".")
    return (name in ("worker", "point_wall_s", "point_cpu_s") or "wall_s" in last
            or any(p in ("create_s", "rhs_wall_s", "compile_s", "compile_cached") for p in last))


def _row(point: SweepPoint, rec: dict) -> dict:
    row: dict[str, Any] = {"index": point.index, "key": point.key}
    row.update(point.values)
    row["status"] = rec.get("status", "")
    row["message"] = rec.get("message", "")
    diag = rec.get("diagnosis")
    row["diagnosis"] = json.dumps(diag, sort_keys=True, default=str) if diag else ""
    row["point_wall_s"] = rec.get("wall_s")
    row["point_cpu_s"] = rec.get("cpu_s")
    row["worker"] = rec.get("worker", "")
    flat: dict[str, Any] = {}
    _flatten("", rec.get("summary") or {}, flat)
    flat.pop("status", None)
    for k in sorted(flat, key=_natural):
        row[k] = flat[k]
    return row


def _cell(v: Any) -> str:
    if v is None:
        return ""
    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, float):
        return repr(v)
    if isinstance(v, (list, dict)):
        return json.dumps(v)
    return str(v)


def _write_table(path: Path, rows: list[dict], axes: Sequence[str]) -> None:
    cols: list[str] = []
    seen: set[str] = set()
    head = ["index", "key", *axes, "status", "message", "diagnosis", "point_wall_s", "point_cpu_s",
            "worker"]
    for c in head:
        cols.append(c)
        seen.add(c)
    rest = sorted({k for r in rows for k in r if k not in seen}, key=_natural)
    buf = io.StringIO()
    w = csv.writer(buf, lineterminator="\n")
    w.writerow(cols + rest)
    for r in rows:
        w.writerow([_cell(r.get(c)) for c in cols + rest])
    atomic_write_text(path, buf.getvalue())


def read_table(path: str | Path) -> list[dict]:
    """Read a ``sweep.csv`` back: numbers as float/int (exactly as written), blanks as None."""
    def parse(s: str):
        if s == "":
            return None
        if s in ("true", "false"):
            return s == "true"
        if s[0] in "[{":
            try:
                return json.loads(s)
            except ValueError:
                return s
        try:
            return int(s)
        except ValueError:
            pass
        try:
            return float(s)
        except ValueError:
            return s
    with open(path, newline="", encoding="utf-8") as fh:
        return [{k: parse(v) for k, v in r.items()} for r in csv.DictReader(fh)]


def _killed_record(key: str, exc: BaseException) -> dict:
    status = "killed" if type(exc).__name__ == "KilledWorker" else "error"
    return {"key": key, "status": status, "message": f"{type(exc).__name__}: {exc}",
            "diagnosis": None, "summary": {}, "wall_s": None, "cpu_s": None, "worker": ""}


def _run_serial(payloads, on_result):
    for p in payloads:
        on_result(run_point(p))


def _run_dask(payloads, on_result, scheduler, workers, client, log):
    from distributed import Client, LocalCluster, as_completed

    own: list = []
    try:
        if client is None:
            if scheduler:
                client = Client(scheduler)
                own.append(client)
                log(f"[sweep] connected to {scheduler} "
                    f"({len(client.scheduler_info().get('workers', {}))} workers)")
            else:
                n = workers or os.cpu_count() or 1
                cluster = LocalCluster(n_workers=n, threads_per_worker=1, processes=True,
                                       dashboard_address=None)
                client = Client(cluster)
                own += [client, cluster]
                log(f"[sweep] LocalCluster: {n} worker processes, 1 thread each")
        futures = {}
        for p in payloads:
            fut = client.submit(run_point, p, key=f"formlearn-point-{p['key']}-{uuid.uuid4().hex[:8]}",
                                pure=False)
            futures[fut] = p["key"]
        try:
            for fut in as_completed(list(futures)):
                try:
                    rec = fut.result()
                except Exception as exc:  # noqa: BLE001 - KilledWorker, lost scheduler, ...
                    rec = _killed_record(futures[fut], exc)
                on_result(rec)
        except BaseException:
            for fut in futures:
                fut.cancel()
            raise
    finally:
        for obj in own:
            try:
                obj.close()
            except Exception:  # noqa: BLE001
                pass


def run_sweep(spec: SweepSpec | str | Path, out_dir: str | Path | None = None, *,
              scheduler: str | None = None, workers: int | None = None, client=None,
              serial: bool = False, force: bool = False, progress: bool = True,
              plots: bool = True, log: Callable[..., None] = print) -> SweepResult:
    """Run every point of a sweep not already complete; write the table and plots.

    Parameters
    ----------
    spec : SweepSpec or path
        The spec or its TOML file.
    out_dir : path, optional
        Default ``runs/sweeps/<spec name>``.
    scheduler : str, optional
        Address of a running Dask scheduler (``tcp://host:8786``); workers there need
        formlearn_sym installed and ``out_dir`` on a filesystem they share with this
        machine for the per-point files (the table is built from what they return).
    workers : int, optional
        Worker processes of the LocalCluster started when there is no ``scheduler``
        (default: the number of cores).
    client : distributed.Client, optional
        Use this client instead (``scheduler`` and ``workers`` are then ignored).
    serial : bool
        Run the points one after another in this process, without Dask.
    force : bool
        Run complete points again.
    progress : bool
        A progress bar over points.
    plots : bool
        Write ``plots/*.png``.
    log : callable

    Returns
    -------
    SweepResult
    """
    if not isinstance(spec, SweepSpec):
        spec = load_sweep_spec(spec)
    out = Path(out_dir) if out_dir is not None else Path("runs") / "sweeps" / spec.name
    (out / "points").mkdir(parents=True, exist_ok=True)
    t0 = time.perf_counter()
    points = expand_points(spec)
    atomic_write_json(out / "sweep.json", {
        "name": spec.name, "description": spec.description, "base_source": spec.base_source,
        "axes": spec.axes, "n_points": len(points), "run": dataclasses.asdict(spec.run),
        "points": [{"index": p.index, "key": p.key, "values": p.values} for p in points],
    })
    records: dict[str, dict] = {}
    todo: dict[str, SweepPoint] = {}
    for p in points:
        pdir = out / "points" / p.key
        rec = None if force else _read_record(pdir / "point.json")
        if rec is not None and rec.get("status") in COMPLETE:
            records[p.key] = rec
        elif p.scenario is None:
            rec = {"key": p.key, "status": "invalid", "message": p.error, "diagnosis": None,
                   "summary": {}, "wall_s": 0.0, "worker": ""}
            atomic_write_json(pdir / "point.json", rec)
            records[p.key] = rec
        elif p.key not in todo:
            todo[p.key] = p
    n_skipped = len({p.key for p in points}) - len(todo)
    log(f"[sweep] {spec.name}: {len(points)} points, {len(todo)} to run, "
        f"{n_skipped} already complete or invalid; output in {out}/")

    payloads = [{"key": k, "scenario": p.scenario, "run": dataclasses.asdict(spec.run),
                 "out_dir": str((out / "points" / k).resolve())} for k, p in todo.items()]
    bar = None
    if progress and payloads:
        from tqdm.auto import tqdm

        bar = tqdm(total=len(payloads), unit="point", desc=f"sweep {spec.name}")

    def on_result(rec: dict) -> None:
        p = todo[rec["key"]]
        rec["values"] = p.values
        rec["warnings"] = p.warnings
        atomic_write_json(out / "points" / p.key / "point.json", rec)
        records[p.key] = rec
        if bar is not None:
            bar.update(1)
            bar.set_postfix_str(f"last: {rec['status']}")
        elif rec["status"] != "ok":
            log(f"[sweep] point {p.index} {p.values}: {rec['status']}: {rec.get('message', '')}")

    rows: list[dict] = []
    try:
        if payloads:
            if serial:
                _run_serial(payloads, on_result)
            else:
                _run_dask(payloads, on_result, scheduler, workers, client, log)
    finally:
        if bar is not None:
            bar.close()
        empty = {"status": "pending", "message": "", "summary": {}}
        rows = [_row(p, records.get(p.key, empty)) for p in points]
        _write_table(out / "sweep.csv", rows, spec.axes)
    wall = time.perf_counter() - t0
    counts: dict[str, int] = {}
    for r in rows:
        counts[r["status"]] = counts.get(r["status"], 0) + 1
    files: list[Path] = []
    if plots and spec.axes and rows:
        files = plot_sweep(rows, spec.axes, out / "plots")
    log(f"[sweep] {spec.name}: " + ", ".join(f"{v} {k}" for k, v in sorted(counts.items()))
        + f"; {len(payloads)} run in {wall:.1f} s; table {out / 'sweep.csv'}")
    return SweepResult(rows, out / "sweep.csv", out, len(points), len(payloads), n_skipped,
                       counts, wall, files)


# ----------------------------------------------------------------------------- plots

#: Figures of merit plotted against each axis (table columns: max over agents and axes).
FIGURES_OF_MERIT: tuple[tuple[str, str], ...] = (
    ("learning.tracking_rms.max", "learning tracking RMS (m), worst agent"),
    ("experience.tracking_rms.max", "experience (27) tracking RMS (m), worst agent"),
    ("experience_zero.tracking_rms.max", "baseline W̄ = 0 tracking RMS (m), worst agent"),
    ("experience.ratio_to_learning.max", "experience / learning RMS, worst agent"),
    ("learning.approx_rel_rms.max", "W̄ᵀS vs F relative RMS, worst"),
    ("learning.weight_drift.max", "weight drift per period, worst agent"),
)


def _safe(name: str) -> str:
    return re.sub(r"[^A-Za-z0-9_.+-]+", "_", name).strip("_") or "axis"


def plot_sweep(rows: Sequence[Mapping], axes: Sequence[str], folder: str | Path) -> list[Path]:
    """One PNG per varied axis: each figure of merit against it (points with status ok).

    Numeric axes are plotted on their values (log scale when they span more than a
    decade and are positive), others as categories; the line joins the mean over the
    other axes.
    """
    import matplotlib

    if "matplotlib.pyplot" not in sys.modules:
        matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from .io import atomic_write_bytes

    folder = Path(folder)
    foms = [(c, t) for c, t in FIGURES_OF_MERIT if any(isinstance(r.get(c), float) for r in rows)]
    if not foms:
        return []
    files = []
    for ax_name in axes:
        vals = [r.get(ax_name) for r in rows]
        numeric = all(isinstance(v, (int, float)) and not isinstance(v, bool) for v in vals)
        if numeric:
            xs_all = [float(v) for v in vals]
            cats = None
        else:
            labels = []
            for v in vals:
                lab = json.dumps(v) if isinstance(v, (list, dict)) else str(v)
                if lab not in labels:
                    labels.append(lab)
            cats = labels
            xs_all = [float(labels.index(json.dumps(v) if isinstance(v, (list, dict)) else str(v)))
                      for v in vals]
        ncol = 2 if len(foms) > 1 else 1
        nrow = math.ceil(len(foms) / ncol)
        fig, axs = plt.subplots(nrow, ncol, figsize=(5.0 * ncol, 3.2 * nrow), squeeze=False)
        for k, (col, title) in enumerate(foms):
            a = axs[k // ncol][k % ncol]
            pts = [(x, r.get(col)) for x, r in zip(xs_all, rows)
                   if r.get("status") == "ok" and isinstance(r.get(col), float)]
            if pts:
                x, y = np.array(pts).T
                a.plot(x, y, "o", alpha=0.6, ms=4)
                ux = np.unique(x)
                a.plot(ux, [y[x == u].mean() for u in ux], "-", lw=1.2)
            bad = sum(1 for r in rows if r.get("status") != "ok")
            a.set_title(title + (f"  ({bad} not ok)" if bad else ""), fontsize=9)
            a.set_xlabel(ax_name)
            if cats is not None:
                a.set_xticks(range(len(cats)))
                a.set_xticklabels(cats, rotation=20, fontsize=8)
            elif min(xs_all) > 0 and max(xs_all) / min(xs_all) > 10:
                a.set_xscale("log")
            a.grid(alpha=0.3)
        for k in range(len(foms), nrow * ncol):
            axs[k // ncol][k % ncol].axis("off")
        fig.tight_layout()
        buf = io.BytesIO()
        fig.savefig(buf, format="png", dpi=110)
        plt.close(fig)
        files.append(atomic_write_bytes(folder / f"{_safe(ax_name)}.png", buf.getvalue()))
    return files


# ----------------------------------------------------------------------------- command line

def add_sweep_arguments(p: argparse.ArgumentParser) -> None:
    """Arguments of ``formlearn sweep``."""
    p.add_argument("spec", type=Path, metavar="SPEC", help="sweep spec TOML (see docs/sweep.md)")
    p.add_argument("--out", type=Path, default=None,
                   help="output folder (default runs/sweeps/<spec name>)")
    p.add_argument("--scheduler", default=None, metavar="ADDRESS",
                   help="address of a running Dask scheduler, e.g. tcp://host:8786 "
                        "(default: start a LocalCluster on this machine)")
    p.add_argument("--workers", type=int, default=None, metavar="N",
                   help="worker processes of the LocalCluster (default: number of cores)")
    p.add_argument("--serial", action="store_true",
                   help="run the points one by one in this process, without Dask")
    p.add_argument("--force", action="store_true", help="run points that are already complete again")
    p.add_argument("--dry-run", action="store_true", help="list the points and exit")
    p.add_argument("--no-plots", action="store_true", help="skip plots/*.png")
    p.add_argument("--no-progress", action="store_true", help="no progress bar")


def sweep_command(args: argparse.Namespace) -> int:
    """``formlearn sweep``: 0 every point has a final status (ok, diverged, failed or
    invalid); 1 some points ended ``error``/``killed`` (run again to retry them); 2 bad
    spec or arguments; 130 interrupted (complete points are kept)."""
    try:
        spec = load_sweep_spec(args.spec)
    except ScenarioError as exc:
        print(f"formlearn: invalid sweep spec {args.spec}: {exc}", file=sys.stderr)
        return 2
    if args.workers is not None and args.workers < 1:
        print("formlearn: --workers must be >= 1", file=sys.stderr)
        return 2
    if args.scheduler and args.serial:
        print("formlearn: --scheduler and --serial exclude each other", file=sys.stderr)
        return 2
    if args.dry_run:
        points = expand_points(spec)
        print(f"{spec.name}: {len(points)} points over {', '.join(spec.axes) or '(no axes)'}")
        for p in points:
            tag = "invalid: " + (p.error or "") if p.scenario is None else p.key
            print(f"  {p.index:4d} {json.dumps(p.values)}  {tag}")
        return 0
    if not args.serial:
        try:
            import distributed  # noqa: F401
        except ImportError:
            print("formlearn: formlearn sweep needs Dask: pip install 'formlearn_sym[sweep]' "
                  "(or use --serial)", file=sys.stderr)
            return 2
    try:
        res = run_sweep(spec, args.out, scheduler=args.scheduler, workers=args.workers,
                        serial=args.serial, force=args.force,
                        progress=not args.no_progress and sys.stderr.isatty(),
                        plots=not args.no_plots)
    except KeyboardInterrupt:
        print("formlearn: sweep interrupted; complete points are kept, run the same command "
              "to resume", file=sys.stderr)
        return 130
    except OSError as exc:
        print(f"formlearn: sweep failed: {exc}", file=sys.stderr)
        return 2
    bad = {k: v for k, v in res.counts.items() if k not in COMPLETE}
    return 1 if bad else 0

"""The sweep spec: its TOML layout, its validation and the limit on its size.

Every rule is checked here, before a point is built; a broken one raises
``ScenarioError(path, rule)`` naming the spec path (``grid[1].linspace``,
``graphs[0].edges[1]``, ``run.duration``). The number of points is counted from the axis
lengths alone, so a spec asking for more than :data:`DEFAULT_MAX_POINTS` (or the
``max_points`` given) is refused before any of them is made.
"""

from __future__ import annotations

import dataclasses
import math
import warnings
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Mapping

import numpy as np

from ..errors import ScenarioError
from ..scenario import (PRESETS, Hydrodynamics, load_preset, load_scenario, scenario_from_dict,
                        scenario_to_dict)
from ..scenario.tomlio import (check_keys, did_you_mean, load_toml_file, read_bool, read_integer, read_number,
                      read_string)
from .paths import resolve_path, set_path
from .table import RECORD_COLUMNS, SUMMARY_TABLES, is_reserved_column

__all__ = ["STEPS", "PIPELINE_STEPS", "DEFAULT_MAX_POINTS", "HYDRO_FIELDS", "Axis", "RandomSpec",
           "RunOptions", "SweepSpec", "sweep_spec_from_dict", "load_sweep_spec"]

#: What one point runs: learning only; learning and experience (27) with W̄; or also the
#: W̄ = 0 baseline (``"all"``, what ``formlearn run`` does).
STEPS: tuple[str, ...] = ("learn", "learn+reuse", "all")

#: The ``steps`` of :func:`~formlearn_sym.run.pipeline.run_pipeline` each of :data:`STEPS` runs.
PIPELINE_STEPS: dict[str, tuple[str, ...]] = {
    "learn": ("learn",), "learn+reuse": ("learn", "reuse"), "all": ("learn", "reuse", "baseline"),
}

#: Largest number of points a spec may have unless a larger ``max_points``
#: (``formlearn sweep --max-points N``) is given: 10 000 points are about 20 CPU-hours of
#: the shipped presets, and a minute just to validate them.
DEFAULT_MAX_POINTS = 10_000

#: Coefficients of :class:`~formlearn_sym.scenario.Hydrodynamics`, the default of
#: ``random.hydro_fields``.
HYDRO_FIELDS: tuple[str, ...] = tuple(f.name for f in dataclasses.fields(Hydrodynamics))

_SPEC_KEYS = ("name", "description", "base", "grid", "graphs", "random", "run")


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
    hydro_fields: tuple[str, ...] = HYDRO_FIELDS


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
    def axis_lengths(self) -> list[int]:
        """Number of values of each axis, in the order of :attr:`axes`."""
        n = [len(a.values) for a in self.grid]
        if self.graphs:
            n.append(len(self.graphs))
        if self.random is not None:
            n.append(len(self.random.seeds))
        return n

    @property
    def n_points(self) -> int:
        """Number of points (product of the axis lengths)."""
        return math.prod(self.axis_lengths)


def _too_many(path: str, n: int, max_points: int, how: str) -> ScenarioError:
    return ScenarioError(path, f"{how} gives {n:,} points, more than the limit of {max_points:,} "
                               f"points per sweep (give --max-points {n} to run it anyway)")


# ----------------------------------------------------------------------------- [base]

def _quiet(fn, *args, **kwargs):
    """Call ``fn`` with scenario warnings silenced (the points' warnings are kept instead)."""
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        return fn(*args, **kwargs)


def _read_base(data: Mapping, root: Path) -> tuple[dict, str]:
    b = data.get("base")
    if not isinstance(b, Mapping):
        raise ScenarioError("base", "required table: [base] with preset = \"...\" or "
                                    "scenario = \"file.toml\"")
    check_keys(b, ("preset", "scenario", "set"), "base")
    if ("preset" in b) == ("scenario" in b):
        raise ScenarioError("base", "give exactly one of preset = \"...\" or scenario = \"file.toml\"")
    if "preset" in b:
        if b["preset"] not in PRESETS:
            raise ScenarioError("base.preset", f"unknown preset {b['preset']!r} (known: "
                                               f"{', '.join(PRESETS)}){did_you_mean(b['preset'], PRESETS)}")
        base_sc = _quiet(load_preset, b["preset"])
        source = f"preset {b['preset']}"
    else:
        p = Path(read_string(b["scenario"], "base.scenario"))
        p = p if p.is_absolute() else root / p
        try:
            base_sc = _quiet(load_scenario, p)
        except ScenarioError as exc:
            raise ScenarioError("base.scenario", f"{p}: {exc}") from None
        source = str(p)
    base = scenario_to_dict(base_sc)
    sets = b.get("set", {})
    if not isinstance(sets, Mapping):
        raise ScenarioError("base.set", "must be a table of \"dotted.path\" = value")
    for path, value in sets.items():
        set_path(base, path, value, where=f"base.set.{path}")
    if sets:
        try:
            base = scenario_to_dict(_quiet(scenario_from_dict, base, source="sweep base"))
        except ScenarioError as exc:
            raise ScenarioError("base.set", f"the base scenario with these changes is invalid: "
                                            f"{exc}") from None
    return base, source


# ----------------------------------------------------------------------------- [run]

def _read_run(data: Mapping) -> RunOptions:
    r = data.get("run", {})
    if not isinstance(r, Mapping):
        raise ScenarioError("run", "must be a table")
    check_keys(r, ("steps", "duration", "experience_duration", "figures"), "run")
    steps = r.get("steps", "all")
    if steps not in STEPS:
        raise ScenarioError("run.steps", f"must be one of {', '.join(map(repr, STEPS))}, got {steps!r}")
    durs = {key: (read_number(r[key], f"run.{key}", positive=True) if r.get(key) is not None else None)
            for key in ("duration", "experience_duration")}
    figures = read_bool(r.get("figures", False), "run.figures")
    return RunOptions(steps, durs["duration"], durs["experience_duration"], figures)


# ----------------------------------------------------------------------------- [[grid]]

def _values(table: Mapping, where: str, max_points: int) -> tuple:
    given = [k for k in ("values", "linspace", "geomspace") if k in table]
    if len(given) != 1:
        raise ScenarioError(where, "give exactly one of values = [...], linspace = [start, stop, n], "
                                   "geomspace = [start, stop, n]")
    kind = given[0]
    raw = table[kind]
    if kind == "values":
        if not isinstance(raw, list) or not raw:
            raise ScenarioError(f"{where}.values", "must be a non-empty array")
        return tuple(raw)
    path = f"{where}.{kind}"
    if not isinstance(raw, list) or len(raw) != 3:
        raise ScenarioError(path, "must be [start, stop, n] with n a positive integer")
    start, stop = (read_number(v, f"{path}[{k}]") for k, v in enumerate(raw[:2]))
    n = read_integer(raw[2], f"{path}[2]", minimum=1)
    if n > max_points:  # before numpy allocates n values
        raise _too_many(f"{path}[2]", n, max_points, f"n = {n}")
    if kind == "geomspace" and not (start > 0 and stop > 0):
        raise ScenarioError(path, "start and stop must be positive")
    fn = np.linspace if kind == "linspace" else np.geomspace
    return tuple(float(v) for v in fn(start, stop, n))


def _read_axis(g: Any, where: str, base: dict, max_points: int) -> Axis:
    if not isinstance(g, Mapping):
        raise ScenarioError(where, "must be a table")
    check_keys(g, ("path", "name", "values", "linspace", "geomspace"), where)
    paths = g.get("path")
    paths = [paths] if isinstance(paths, str) else paths
    if not isinstance(paths, list) or not paths or not all(isinstance(p, str) for p in paths):
        raise ScenarioError(f"{where}.path", "must be a dotted path string or an array of them")
    for p in paths:
        resolve_path(base, p, f"{where}.path")
    values = _values(g, where, max_points)
    name = g.get("name", paths[0] if len(paths) == 1 else "+".join(paths))
    return Axis(read_string(name, f"{where}.name"), tuple(paths), values)


def _read_grid(data: Mapping, base: dict, max_points: int) -> list[Axis]:
    grid_raw = data.get("grid", [])
    if not isinstance(grid_raw, list):
        raise ScenarioError("grid", "must be an array of tables ([[grid]])")
    return [_read_axis(g, f"grid[{k}]", base, max_points) for k, g in enumerate(grid_raw)]


# ----------------------------------------------------------------------------- [[graphs]]

def _read_edges(raw: Any, where: str) -> tuple:
    """The shape of ``edges``; the values are the scenario loader's to check, per point."""
    rule = "must be an array of [from, to] or [from, to, weight]"
    if not isinstance(raw, list) or not raw:
        raise ScenarioError(where, rule)
    for k, e in enumerate(raw):
        if not isinstance(e, list) or len(e) not in (2, 3):
            raise ScenarioError(f"{where}[{k}]", f"{rule}, got {e!r}")
    return tuple(tuple(e) for e in raw)


def _read_graphs(data: Mapping) -> list[tuple[str, tuple]]:
    graphs_raw = data.get("graphs", [])
    if not isinstance(graphs_raw, list):
        raise ScenarioError("graphs", "must be an array of tables ([[graphs]])")
    graphs = []
    for k, g in enumerate(graphs_raw):
        where = f"graphs[{k}]"
        if not isinstance(g, Mapping) or "edges" not in g:
            raise ScenarioError(where, "must be a table with edges = [[from, to], ...] (and a name)")
        check_keys(g, ("name", "edges"), where)
        name = read_string(g.get("name", f"graph{k}"), f"{where}.name")
        graphs.append((name, _read_edges(g["edges"], f"{where}.edges")))
    names = [n for n, _ in graphs]
    if len(set(names)) != len(names):
        raise ScenarioError("graphs", f"names must differ, got {names}")
    return graphs


# ----------------------------------------------------------------------------- [random]

def _read_seeds(rr: Mapping, max_points: int) -> tuple[int, ...]:
    if ("seeds" in rr) == ("samples" in rr):
        raise ScenarioError("random", "give exactly one of seeds = [...] or samples = n")
    if "samples" in rr:
        n = read_integer(rr["samples"], "random.samples", minimum=1)
        if n > max_points:
            raise _too_many("random.samples", n, max_points, f"samples = {n}")
        return tuple(range(n))
    seeds = rr["seeds"]
    if (not isinstance(seeds, list) or not seeds
            or not all(isinstance(s, int) and not isinstance(s, bool) and s >= 0 for s in seeds)):
        raise ScenarioError("random.seeds", "must be a non-empty array of non-negative integers")
    if len(set(seeds)) != len(seeds):
        raise ScenarioError("random.seeds", "seeds must differ")
    return tuple(seeds)


def _read_random(data: Mapping, max_points: int) -> RandomSpec | None:
    if "random" not in data:
        return None
    rr = data["random"]
    if not isinstance(rr, Mapping):
        raise ScenarioError("random", "must be a table")
    check_keys(rr, ("seeds", "samples", "position_radius", "heading", "hydro_percent",
                    "hydro_fields"), "random")
    seeds = _read_seeds(rr, max_points)
    fields = rr.get("hydro_fields", list(HYDRO_FIELDS))
    if not isinstance(fields, list) or not all(isinstance(f, str) for f in fields):
        raise ScenarioError("random.hydro_fields", "must be an array of coefficient names")
    for f in fields:
        if f not in HYDRO_FIELDS:
            raise ScenarioError("random.hydro_fields",
                                f"unknown coefficient {f!r}{did_you_mean(f, HYDRO_FIELDS)}")
    nums = {k: read_number(rr.get(k, 0.0), f"random.{k}", nonneg=True)
            for k in ("position_radius", "heading", "hydro_percent")}
    return RandomSpec(seeds, hydro_fields=tuple(fields), **nums)


# ----------------------------------------------------------------------------- the whole spec

def _check_axes(spec: SweepSpec, max_points: int) -> None:
    names = spec.axes
    if len(set(names)) != len(names):
        raise ScenarioError("grid", f"axis names must differ, got {names} (give name = ...)")
    for k, ax in enumerate(spec.grid):
        if is_reserved_column(ax.name):
            raise ScenarioError(f"grid[{k}].name" if ax.name != ax.paths[0] else f"grid[{k}].path",
                                f"{ax.name!r} is also a column of sweep.csv (one of "
                                f"{', '.join(RECORD_COLUMNS)}, or {', '.join(SUMMARY_TABLES)} and "
                                f"their sub-fields); give the axis another name = ...")
    n = spec.n_points
    if n > max_points:
        how = " × ".join(f"{length} {name}" for name, length in zip(names, spec.axis_lengths))
        raise _too_many("", n, max_points, f"the product of the axes ({how})")


def sweep_spec_from_dict(data: Mapping[str, Any], root: str | Path = ".",
                         default_name: str = "sweep", max_points: int = DEFAULT_MAX_POINTS) -> SweepSpec:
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
    max_points : int
        Refuse a spec with more points (default :data:`DEFAULT_MAX_POINTS`); counted from
        the axis lengths before any point is built.

    Raises
    ------
    ScenarioError
        Naming the spec path (``grid[1].path``, ``random.seeds``, ...) and the rule.
    """
    check_keys(data, _SPEC_KEYS, "")
    name = data.get("name", default_name)
    if not isinstance(name, str) or not name:
        raise ScenarioError("name", "must be a non-empty string")
    description = str(data.get("description", ""))
    base, source = _read_base(data, Path(root))
    run = _read_run(data)
    grid = _read_grid(data, base, max_points)
    graphs = _read_graphs(data)
    rnd = _read_random(data, max_points)
    spec = SweepSpec(name, base, source, tuple(grid), tuple(graphs), rnd, run, description)
    _check_axes(spec, max_points)
    return spec


def load_sweep_spec(path: str | Path, max_points: int = DEFAULT_MAX_POINTS) -> SweepSpec:
    """Read and validate a sweep spec TOML file (see :func:`sweep_spec_from_dict`).

    Raises
    ------
    ScenarioError
        If the file is unreadable, not a regular file, not TOML, or breaks a rule (the
        message names the spec path).
    """
    p = Path(path)
    data = load_toml_file(p, what="sweep spec")
    return sweep_spec_from_dict(data, root=p.parent, default_name=p.stem, max_points=max_points)

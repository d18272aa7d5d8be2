"""The points of a sweep: the product of its axes, each a validated scenario with a key.

A point is the base scenario with one value of every axis applied (grid values set at
their paths, a digraph's edges, a seed's perturbation), validated by the scenario loader
(a rejected one keeps the loader's message and is recorded ``invalid``). Its key is a hash
of the full scenario and of the run options that change results, so two combinations
giving the same scenario share one key, and a spec that adds an axis value keeps the keys
of the points it had.
"""

from __future__ import annotations

import copy
import hashlib
import itertools
import json
import math
import warnings
from dataclasses import dataclass, field
from typing import Any, Callable, Iterator, Mapping

import numpy as np

from ..errors import ScenarioError
from ..scenario import scenario_from_dict, scenario_to_dict
from .paths import set_path
from .spec import HYDRO_FIELDS, RandomSpec, RunOptions, SweepSpec

__all__ = ["SweepPoint", "point_key", "perturb", "iter_points", "expand_points"]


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


def perturb(data: dict, rnd: RandomSpec, seed: int) -> None:
    """Apply seed ``seed``'s draw to a scenario dict in place.

    Positions and hydrodynamics draw from separate streams (``default_rng([seed, 0])``
    and ``default_rng([seed, 1])``), and every coefficient is drawn whether it is
    perturbed or not, so switching one part on does not change the other's draw.
    """
    pos = np.random.default_rng([seed, 0])
    hyd = np.random.default_rng([seed, 1])
    for a in data["agents"]:
        rad = rnd.position_radius * math.sqrt(pos.random())
        ang = 2.0 * math.pi * pos.random()
        dpsi = rnd.heading * (2.0 * pos.random() - 1.0)
        x, y, psi = a["eta0"]
        a["eta0"] = [x + rad * math.cos(ang), y + rad * math.sin(ang), psi + dpsi]
        u = hyd.uniform(-1.0, 1.0, len(HYDRO_FIELDS))
        for f, uk in zip(HYDRO_FIELDS, u):
            if f in rnd.hydro_fields:
                a["hydro"][f] = a["hydro"][f] * (1.0 + rnd.hydro_percent / 100.0 * float(uk))


_Setter = Callable[[dict], None]


def _axis_setters(spec: SweepSpec) -> list[list[tuple[Any, _Setter]]]:
    """Per axis, (value, function applying it to a scenario dict), in table order."""
    axes: list[list[tuple[Any, _Setter]]] = []
    for ax in spec.grid:
        axes.append([(v, (lambda d, ax=ax, v=v: [set_path(d, p, v, ax.name) for p in ax.paths]))
                     for v in ax.values])
    if spec.graphs:
        axes.append([(name, (lambda d, e=edges: d["graph"].__setitem__("edges", [list(x) for x in e])))
                     for name, edges in spec.graphs])
    if spec.random is not None:
        rnd = spec.random
        axes.append([(s, (lambda d, s=s: perturb(d, rnd, s))) for s in rnd.seeds])
    return axes


def _validate(data: dict, index: int, run: RunOptions) -> tuple[dict | None, str | None]:
    """(resolved scenario dict, None) or (None, the loader's message)."""
    try:
        sc = scenario_from_dict(data, source=f"sweep point {index}")
    except ScenarioError as exc:
        return None, str(exc)
    t = run.duration
    window = sc.phases.window_periods * sc.leader.period
    if t is not None and t < window - 1e-9:
        return None, (f"run.duration {t:g} s is shorter than the averaging window "
                      f"(phases.window_periods = {sc.phases.window_periods:g} periods "
                      f"= {window:.6g} s)")
    return scenario_to_dict(sc), None


def _make_point(spec: SweepSpec, index: int, combo, names: list[str]) -> SweepPoint:
    data = copy.deepcopy(spec.base)
    values: dict[str, Any] = {}
    error = None
    try:
        for nm, (v, apply) in zip(names, combo):
            values[nm] = v
            apply(data)
    except ScenarioError as exc:
        error = str(exc)
    sc_dict = None
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        if error is None:
            sc_dict, error = _validate(data, index, spec.run)
    msgs = [str(w.message) for w in caught if "casadi" not in str(w.filename)]
    key = point_key(sc_dict if sc_dict is not None else {"invalid": data}, spec.run)
    return SweepPoint(index, values, key, sc_dict, error, msgs)


def iter_points(spec: SweepSpec) -> Iterator[SweepPoint]:
    """The points of ``spec`` one at a time, validated, in axis-product order (last axis fastest)."""
    names = spec.axes
    for index, combo in enumerate(itertools.product(*_axis_setters(spec))):
        yield _make_point(spec, index, combo, names)


def expand_points(spec: SweepSpec) -> list[SweepPoint]:
    """Every point of ``spec`` (see :func:`iter_points`) as a list."""
    return list(iter_points(spec))

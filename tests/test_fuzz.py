"""Fuzzing the scenario loader (issue 6): it accepts a scenario or raises ScenarioError.

Valid scenario dicts (the shipped presets, as parsed TOML) are mutated by hypothesis —
wrong types, shapes and values, missing and extra keys, nan/inf, huge and negative
numbers, Δ strings of random characters — and loaded. Any exception other than
:class:`~formlearn_sym.errors.ScenarioError` is a bug. An accepted scenario must also
survive ``scenario_to_dict`` → ``scenario_from_dict`` and ``validate`` (the TOML and the
Python paths agree). The same is done for Python-built scenarios (``validate``) and for
random file contents (``load_scenario``).
"""

from __future__ import annotations

import copy
import dataclasses
import os
import tempfile
import warnings

import numpy as np
from hypothesis import HealthCheck, example, given, settings
from hypothesis import strategies as st

from formlearn_sym.errors import ScenarioError
from formlearn_sym.scenario import (
    Scenario,
    ScenarioWarning,
    _preset_dict,
    load_preset,
    load_scenario,
    scenario_from_dict,
    scenario_to_dict,
    validate,
)

BASES = {name: _preset_dict(name) for name in ("scaled", "paper")}
FUZZ = settings(max_examples=300, deadline=None, suppress_health_check=[HealthCheck.too_slow],
                database=None)
SMALL = settings(max_examples=80, deadline=None, suppress_health_check=[HealthCheck.too_slow],
                 database=None)


def _paths(node, prefix=()):
    """Every path (tuple of keys/indices) into a TOML-shaped value, tables and arrays included."""
    out = [prefix] if prefix else []
    if isinstance(node, dict):
        for k, v in node.items():
            out += _paths(v, prefix + (k,))
    elif isinstance(node, list):
        for i, v in enumerate(node):
            out += _paths(v, prefix + (i,))
    return out


PATHS = {name: _paths(d) for name, d in BASES.items()}
def _get(node, path):
    for k in path:
        node = node[k]
    return node


#: Tables one may add keys to.
TABLES = {name: [()] + [p for p in PATHS[name] if isinstance(_get(d, p), dict)] for name, d in BASES.items()}

EXPR_CHARS = "uvrxyspi0123456789.+-*/()e, _^%&|<>=!'\"[]{}:;#@\\\n\t\x00é∆"
KEY_NAMES = st.one_of(st.sampled_from(["Gamma", "gama", "m", "id", "edges", "A0", "nodes", "lower", "x",
                                       "preset", "delta", "scale", "", "agents", "period_s"]),
                      st.text(max_size=8))

numbers = st.one_of(
    st.integers(min_value=-(2**63), max_value=2**63 - 1),
    st.integers(),  # unbounded: Python dicts may hold what TOML cannot
    st.floats(allow_nan=True, allow_infinity=True),
    st.sampled_from([0, 1, -1, 0.0, -0.0, 1e-300, 1e300, -1e300, 1e308, 2**31, 2**64, 10**400,
                     float("nan"), float("inf"), -float("inf")]),
)
scalars = st.one_of(numbers, st.booleans(), st.text(max_size=12), st.text(alphabet=EXPR_CHARS, max_size=30),
                    st.none())
values = st.recursive(
    scalars,
    lambda inner: st.one_of(st.lists(inner, max_size=7), st.dictionaries(KEY_NAMES, inner, max_size=4)),
    max_leaves=12,
)
expressions = st.one_of(
    st.text(alphabet=EXPR_CHARS, max_size=40),
    st.text(max_size=20),
    st.builds(lambda a, op, b: f"{a}{op}{b}", st.sampled_from(["u", "v", "r", "psi", "1", "1e308", "0", "-8"]),
              st.sampled_from(["+", "-", "*", "/", "**", "%", "//", " "]),
              st.sampled_from(["u", "0", "1e400", "(1/3)", "10**10", "sin(u)", "atan2(u)", "cos(u, v)"])),
)


@st.composite
def mutation(draw, name):
    """One (kind, path, value) edit of the base dict ``name``."""
    kind = draw(st.sampled_from(["replace", "replace", "delete", "add", "delta", "shape", "number"]))
    if kind == "add":
        return kind, draw(st.sampled_from(TABLES[name])), (draw(KEY_NAMES), draw(values))
    if kind == "delta":
        k = draw(st.integers(0, len(BASES[name]["agents"]) - 1))
        c = draw(st.integers(0, 2))
        return kind, ("agents", k, "delta", c), draw(expressions)
    path = draw(st.sampled_from(PATHS[name]))
    if kind == "number":
        return "replace", path, draw(numbers)
    if kind == "shape":
        return kind, path, draw(st.integers(0, 8))
    return kind, path, draw(values)


def _apply(data, kind, path, value):
    try:
        parent = _get(data, path[:-1]) if path else None
    except (KeyError, IndexError, TypeError):
        return  # an earlier mutation removed or retyped the parent
    if kind == "add":
        try:
            node = _get(data, path)
        except (KeyError, IndexError, TypeError):
            return
        if isinstance(node, dict):
            node[value[0]] = value[1]
        return
    key = path[-1]
    try:
        current = parent[key]
    except (KeyError, IndexError, TypeError):
        return
    if kind == "delete":
        del parent[key]
    elif kind == "shape":
        if isinstance(current, list):
            n = value
            parent[key] = (current * (n // max(1, len(current)) + 1))[:n] if current else [0.0] * n
        else:
            parent[key] = [current] * value
    else:
        parent[key] = value


def _load_quietly(data):
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        try:
            return scenario_from_dict(data)
        except ScenarioError as exc:
            assert isinstance(exc.path, str) and isinstance(exc.rule, str) and exc.rule
            assert "\n" not in str(exc), str(exc)
            return None


@FUZZ
@given(data=st.data())
def test_mutated_toml_dict_is_accepted_or_scenario_error(data):
    name = data.draw(st.sampled_from(sorted(BASES)))
    doc = copy.deepcopy(BASES[name])
    for kind, path, value in data.draw(st.lists(mutation(name), min_size=1, max_size=3)):
        _apply(doc, kind, path, value)
    sc = _load_quietly(doc)
    if sc is not None:
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            assert scenario_from_dict(scenario_to_dict(sc)) == sc
            validate(sc)


# ----------------------------------------------------------------------------- Python objects

SCALED = load_preset("scaled")


def _python_targets(sc: Scenario):
    out = []
    for f in dataclasses.fields(sc):
        out.append((f.name, None))
        sub = getattr(sc, f.name)
        if dataclasses.is_dataclass(sub):
            out += [(f.name, g.name) for g in dataclasses.fields(sub)]
    for g in dataclasses.fields(sc.agents[0]):
        out.append(("agents[]", g.name))
    for g in dataclasses.fields(sc.agents[0].hydro):
        out.append(("hydro[]", g.name))
    return out


TARGETS = _python_targets(SCALED)
py_values = st.one_of(values, st.builds(np.array, st.lists(st.floats(), max_size=7)),
                      st.builds(np.float64, st.floats()), st.builds(np.int64, st.integers(-5, 10)),
                      st.tuples(st.floats(), st.floats(), st.floats()))


@SMALL
@given(target=st.sampled_from(TARGETS), value=py_values, k=st.integers(0, 4))
# found by this test: an array-of-tables field given a scalar was a TypeError in the writer
@example(target=("comms", "overrides"), value=np.float64(2.0), k=0)
@example(target=("comms", "topology"), value=None, k=0)
def test_python_scenario_is_accepted_or_scenario_error(target, value, k):
    top, sub = target
    sc = SCALED
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        try:
            # sections that check themselves on construction ([current], [actuators] ...)
            # raise the same ScenarioError already here
            if top == "agents[]":
                agents = list(sc.agents)
                agents[k] = dataclasses.replace(agents[k], **{sub: value})
                bad = dataclasses.replace(sc, agents=tuple(agents))
            elif top == "hydro[]":
                agents = list(sc.agents)
                agents[k] = dataclasses.replace(agents[k], hydro=dataclasses.replace(agents[k].hydro, **{sub: value}))
                bad = dataclasses.replace(sc, agents=tuple(agents))
            elif sub is None:
                bad = dataclasses.replace(sc, **{top: value})
            else:
                bad = dataclasses.replace(sc, **{top: dataclasses.replace(getattr(sc, top), **{sub: value})})
            validate(bad)
        except ScenarioError as exc:
            assert "\n" not in str(exc)


# ----------------------------------------------------------------------------- files

PRESET_TEXT = (__import__("importlib.resources", fromlist=["files"]).files("formlearn_sym")
               / "presets" / "scaled.toml").read_text("utf-8")


@SMALL
@given(cut=st.integers(0, len(PRESET_TEXT)), junk=st.text(max_size=20), raw=st.binary(max_size=40),
       use_raw=st.booleans())
def test_random_file_is_accepted_or_scenario_error(cut, junk, raw, use_raw):
    content = raw if use_raw else (PRESET_TEXT[:cut] + junk + PRESET_TEXT[cut:]).encode("utf-8")
    fd, path = tempfile.mkstemp(suffix=".toml")
    try:
        with os.fdopen(fd, "wb") as fh:
            fh.write(content)
        with warnings.catch_warnings():
            warnings.simplefilter("ignore", ScenarioWarning)
            try:
                load_scenario(path)
            except ScenarioError as exc:
                assert "\n" not in str(exc)
    finally:
        os.unlink(path)

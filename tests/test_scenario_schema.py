"""The scenario schema: declarations drive reading, writing and docs; serialisations pinned."""

from __future__ import annotations

import dataclasses
import importlib.util
import json
import sys
import warnings
from dataclasses import dataclass
from pathlib import Path

import pytest

from formlearn_sym.errors import ScenarioError
from formlearn_sym.scenario import (PRESETS, SOLVER_METHODS, Scenario, load_preset, load_scenario,
                                    scenario_from_dict, scenario_to_dict)
from formlearn_sym.scenario import model
from formlearn_sym.scenario.fieldio import read_fields, write_fields
from formlearn_sym.scenario.schema import POSITIVE, field_rows, integer, number, spec_of, table, vector

ROOT = Path(__file__).resolve().parents[1]

#: structure_hash() of the shipped scenarios, recorded on the code before the schema
#: refactor (scenario.py of commit 948c0ec). The hash is SHA-256 of the canonical JSON of
#: scenario_to_dict, so these pin every field's value and TOML name; they change only
#: when a preset or the serialisation changes on purpose.
HASHES = {
    "scaled": "e1cf6bc283963564",  # a58a5bb221b85989 before solver.method = "auto"
    "paper": "6b5abbca389f68e1",
    "scaled_original": "07f4073134e15da2",  # was 7310104debe3496c (bdf)
    "scaled_reuse": "43c6ecad8b4a5b6a",  # was ee3a5ee950c10566 (bdf)
    "custom_scenario.toml": "8adfba06334727aa",  # was cbcf1ab1a3e9301c (extends scaled: auto)
}


def _load(name: str) -> Scenario:
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        if name.endswith(".toml"):
            return load_scenario(ROOT / "examples" / name)
        return load_preset(name)


@pytest.mark.parametrize("name", sorted(HASHES))
def test_structure_hash_pinned(name):
    assert _load(name).structure_hash() == HASHES[name]


@pytest.mark.parametrize("name", sorted(HASHES))
def test_dict_keys_in_toml_order(name):
    """Plain values before tables at the top (as a TOML file must); tables in field order."""
    d = scenario_to_dict(_load(name))
    assert list(d) == ["name", "description", "agents", "graph", "leader", "gains", "rbf", "phases",
                       "solver", "envelope"]
    assert list(d["agents"][0]) == ["id", "hydro", "delta", "eta0", "nu0", "offset"]
    assert list(d["agents"][0]["hydro"]) == [f.name for f in dataclasses.fields(model.Hydrodynamics)]
    assert list(d["rbf"]) == ["lower", "upper", "nodes", "widths"]
    json.dumps(d)  # plain Python values only
    assert scenario_from_dict(d) == _load(name)


def test_presets_listed():
    assert set(PRESETS) == {k for k in HASHES if not k.endswith(".toml")}


def test_every_field_is_declared():
    """Each field of every scenario dataclass carries a schema with a one-line doc."""
    classes = [model.Scenario, model.Agent, model.Hydrodynamics, model.Leader, model.Gains,
               model.Lattice, model.Phases, model.SolverSettings, model.Envelope]
    for cls in classes:
        for f in dataclasses.fields(cls):
            s = spec_of(f)
            assert s.doc and "\n" not in s.doc, f"{cls.__name__}.{f.name}"


def test_solver_methods_one_constant():
    d = scenario_to_dict(load_preset("scaled"))
    d["solver"]["method"] = "rk4"
    with pytest.raises(ScenarioError) as info:
        scenario_from_dict(d)
    assert info.value.rule == f"must be one of {', '.join(map(repr, SOLVER_METHODS))}, got 'rk4'"
    for method in SOLVER_METHODS:
        d["solver"]["method"] = method
        assert scenario_from_dict(d).solver.method == method


# ----------------------------------------------------------------------------- a new field


@dataclass(frozen=True)
class _Thruster:
    """What a feature adds: a table whose fields are declared once."""

    max_force: float = number(50.0, unit="N", rule=POSITIVE, doc="Largest thrust.")
    count: int = integer(2, minimum=1, doc="Thrusters per agent.")
    position: tuple = vector(3, (0.0, 0.0, 0.0), unit="m", doc="Where it acts.")


def test_a_declared_table_reads_writes_and_documents():
    t = _Thruster(**read_fields(_Thruster, {"max_force": 10, "count": 3}, "actuators"))
    assert t == _Thruster(10.0, 3, (0.0, 0.0, 0.0))
    assert write_fields(t) == {"max_force": 10.0, "count": 3, "position": [0.0, 0.0, 0.0]}
    for table, path, rule in [
        ({"max_force": 0}, "actuators.max_force", "must be positive, got 0.0"),
        ({"count": 8.9}, "actuators.count", "must be an integer, got float"),
        ({"count": 0}, "actuators.count", "must be >= 1, got 0"),
        ({"position": [0, 1j, 0]}, "actuators.position[1]", "must be a number, got complex"),
        ({"max_forse": 1.0}, "actuators.max_forse", "unknown key; did you mean 'max_force'?"),
    ]:
        with pytest.raises(ScenarioError) as info:
            read_fields(_Thruster, table, "actuators")
        assert (info.value.path, info.value.rule) == (path, rule)
    assert field_rows(_Thruster, "actuators")[0] == ("actuators.max_force", "float", "N", "50.0",
                                                     "finite; > 0", "Largest thrust.")


@dataclass(frozen=True)
class _Extended(Scenario):
    """A scenario with a section added later, declared with omit_default."""

    # (named thrusters: the real [actuators] section exists since the thrust limits)
    thrusters: _Thruster = table(_Thruster, doc="Thrusters.", omit_default=True)


def _extended(**changes) -> _Extended:
    sc = load_preset("scaled")
    return _Extended(**{f.name: getattr(sc, f.name) for f in dataclasses.fields(sc)}, **changes)


def test_a_section_added_with_omit_default_keeps_the_hashes():
    assert _extended().structure_hash() == HASHES["scaled"]
    assert "thrusters" not in scenario_to_dict(_extended())
    changed = _extended(thrusters=_Thruster(max_force=20.0))
    d = scenario_to_dict(changed)
    assert list(d)[-1] == "thrusters" and d["thrusters"]["max_force"] == 20.0
    assert changed.structure_hash() != HASHES["scaled"]


# ----------------------------------------------------------------------------- docs


def test_scenario_doc_is_current():
    """docs/scenario.md is generated from the declarations (python scripts/make_scenario_doc.py)."""
    spec = importlib.util.spec_from_file_location("make_scenario_doc", ROOT / "scripts" / "make_scenario_doc.py")
    mod = importlib.util.module_from_spec(spec)
    sys.modules[spec.name] = mod
    spec.loader.exec_module(mod)
    assert (ROOT / "docs" / "scenario.md").read_text(encoding="utf-8") == mod.render(), \
        "docs/scenario.md is stale: run python scripts/make_scenario_doc.py"


def test_scenario_doc_lists_every_field():
    text = (ROOT / "docs" / "scenario.md").read_text(encoding="utf-8")
    for prefix, cls in [("gains", model.Gains), ("rbf", model.Lattice), ("phases", model.Phases),
                        ("solver", model.SolverSettings), ("envelope", model.Envelope),
                        ("leader", model.Leader), ("agents[].hydro", model.Hydrodynamics)]:
        for f in dataclasses.fields(cls):
            assert f"`{prefix}.{f.name}`" in text

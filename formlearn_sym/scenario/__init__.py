"""Scenario: everything that defines one simulation study, as frozen dataclasses.

A scenario is data, never code. It is read from TOML (:func:`load_scenario`,
:func:`load_preset`) and validated once, at load time; every error names the TOML
path of the field and the rule it breaks (:class:`~formlearn_sym.errors.ScenarioError`).

The two shipped presets (``scaled``, the default, and ``paper``) reconstruct the
paper's Table I and Fig. 3, which did not survive in our copy of the paper; see
``docs/presets.md``. The fields, their units, defaults and rules are listed in
``docs/scenario.md`` (generated from the declarations).

Layout of the package:

- :mod:`.schema`: how a field is declared (:func:`~.schema.number`, :func:`~.schema.vector`,
  ...) and the reader, writer and docs rows derived from the declarations;
- :mod:`.model`: the dataclasses, each field declared once;
- :mod:`.rules`: the rules that span fields, one function each;
- :mod:`.load`: files, presets, dicts and :func:`validate`.
"""

from __future__ import annotations

from .load import (PRESETS, TOML_ONLY_KEYS, _as_toml_dict, _build, _merge, _preset_dict,
                   _require_preset, load_preset, load_scenario, scenario_from_dict, scenario_to_dict,
                   validate)
from .model import (RHS_KINDS, SOLVER_METHODS, ActuatorSettings, Agent, Envelope, Gains, Hydrodynamics, Lattice, Leader, Phases,
                    Scenario, SolverSettings)
from .rules import MAX_NEURONS, ScenarioWarning, _eigs, _is_spd, _leader_velocity_range, check_rules
from .schema import plain as _plain

__all__ = [
    "Hydrodynamics",
    "Agent",
    "Leader",
    "Gains",
    "Lattice",
    "Phases",
    "SolverSettings",
    "Envelope",
    "ActuatorSettings",
    "Scenario",
    "PRESETS",
    "SOLVER_METHODS",
    "RHS_KINDS",
    "load_preset",
    "load_scenario",
    "scenario_from_dict",
    "scenario_to_dict",
    "validate",
    "ScenarioWarning",
    "MAX_NEURONS",
]


def _check_rules(sc: Scenario) -> None:
    """The rules that span fields (old private name of :func:`.rules.check_rules`)."""
    check_rules(sc)

"""Scenario: everything that defines one simulation study, as frozen dataclasses.

Holds the scenario's dataclasses, their TOML form, the cross-field rules and the presets; may
import comms and upper (a link model and a digraph are checked at load) and the base modules.

A scenario is data, never code. It is read from TOML (:func:`load_scenario`,
:func:`load_preset`) and validated once, at load time; every error names the TOML
path of the field and the rule it breaks (:class:`~formlearn_sym.errors.ScenarioError`).

The two shipped presets (``scaled``, the default, and ``paper``) reconstruct the
paper's Table I and Fig. 3, which did not survive in our copy of the paper; see
``docs/presets.md``. The fields, their units, defaults and rules are listed in
``docs/scenario.md`` (generated from the declarations).

Layout of the package, from the bottom up:

- :mod:`.tomlio`, :mod:`.expr`: TOML values and the Δ expressions, read and checked;
- :mod:`.schema`: how a field is declared (:func:`~.schema.number`, :func:`~.schema.vector`,
  ...) and the docs rows derived from the declarations; :mod:`.fieldio`: a dataclass's
  fields read from and written to TOML tables by those declarations;
- :mod:`.sections`, :mod:`.sea`, :mod:`.comms_model`: the tables, each field declared once;
- :mod:`.rules`: the rules that span fields, one function each;
- :mod:`.model`: the :class:`Scenario` and its TOML-shaped dict form (read, written,
  :func:`validate`);
- :mod:`.load`: files and presets; :mod:`.select`: the ``--preset | --scenario`` arguments.
"""

from __future__ import annotations

from .load import PRESETS, _preset_dict, load_preset, load_scenario
from .model import Scenario, scenario_from_dict, scenario_to_dict, validate
from .rules import MAX_NEURONS, ScenarioWarning
from .sections import (RHS_KINDS, SOLVER_METHODS, ActuatorSettings, Agent, Envelope, Gains,
                       Hydrodynamics, Lattice, Leader, Phases, SolverSettings)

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

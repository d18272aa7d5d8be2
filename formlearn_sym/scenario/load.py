"""Scenario files and the shipped presets.

A file may start from a preset (``preset = "scaled"``): its tables replace or extend the
preset's; the merged document is read and validated by :func:`~.model.scenario_from_dict`.
"""

from __future__ import annotations

from importlib import resources
from pathlib import Path
from typing import Any, Mapping

from ..errors import ScenarioError
from .model import Scenario, scenario_from_dict
from .schema import specs
from .tomlio import check_keys, did_you_mean, load_toml_file

__all__ = [
    "PRESETS",
    "TOML_ONLY_KEYS",
    "load_preset",
    "load_scenario",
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

    The file must be a regular file of at most :data:`formlearn_sym.scenario.tomlio.MAX_TOML_BYTES`
    (a folder, a device such as ``/dev/zero`` or a FIFO is refused without reading it).

    Raises
    ------
    ScenarioError
        If the file is missing, not a regular file, too large, not valid TOML, or breaks
        a rule (the message names the TOML path).
    """
    data = load_toml_file(path, "scenario file")
    # the file's own keys first: merged with a preset, a misspelt table ([grpah]) would let
    # the preset's table stand in for it, and the error name what that implies, not the typo
    check_keys(data, [key for _, _, key in specs(Scenario)] + [row[0] for row in TOML_ONLY_KEYS], "")
    if "preset" in data:
        base = _preset_dict(_require_preset(data.pop("preset")))
        data = _merge(base, data)
    return scenario_from_dict(data, source=str(Path(path)))


def load_preset(name: str = "scaled") -> Scenario:
    """Load a shipped preset (``"scaled"``, the default, ``"paper"``, ``"scaled_original"`` or
    ``"scaled_reuse"``)."""
    return scenario_from_dict(_preset_dict(_require_preset(name)), source=f"preset {name}")

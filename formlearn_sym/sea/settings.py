"""Settings of the at-sea options: the scenario's own sections, every option off by default.

Each option is declared once, as a section of the scenario schema: ``[actuators]``
(:class:`~formlearn_sym.scenario.ActuatorSettings`, with the per-agent
``[[agents]] tau_max``) in :mod:`formlearn_sym.scenario.sections`, ``[current]``,
``[waves]``, ``[navigation]`` and ``[wave_filter]`` in :mod:`formlearn_sym.scenario.sea`. This module
re-exports them under the names the building blocks use and derives :data:`TOML_FIELDS`
from the same declarations; a broken rule raises
:class:`~formlearn_sym.errors.ScenarioError` naming the TOML path.
"""

from __future__ import annotations

from dataclasses import dataclass, field, fields

from ..scenario.sections import ActuatorSettings as Actuators
from ..scenario.sections import Agent
from ..scenario.schema import field_rows, specs
from ..scenario.sea import INTERPOLATIONS, SPECTRA, Current, NavigationNoise, WaveFilter, Waves

__all__ = ["Actuators", "Current", "Waves", "NavigationNoise", "WaveFilter", "SeaSettings",
           "TOML_FIELDS", "SPECTRA", "INTERPOLATIONS"]


@dataclass(frozen=True)
class SeaSettings:
    """All at-sea options of a scenario; the default (everything off) is the paper's setting."""

    actuators: Actuators = field(default_factory=Actuators)
    current: Current = field(default_factory=Current)
    waves: Waves = field(default_factory=Waves)
    navigation: NavigationNoise = field(default_factory=NavigationNoise)
    wave_filter: WaveFilter = field(default_factory=WaveFilter)

    @property
    def enabled(self) -> bool:
        """True when any option changes the closed loop."""
        return any(getattr(self, f.name).enabled for f in fields(self))


def _rows(cls, only: tuple[str, ...] = ()) -> list[tuple[str, str, str, str, str]]:
    order = [t for t in specs(cls) if not only or t[0].name in only]
    return [row[:5] for row in field_rows(cls, "", order)]


#: TOML section -> [(field, type, unit, default, rule)], rendered from the scenario
#: schema's declarations (the table of docs/at_sea.md).
TOML_FIELDS: dict[str, list[tuple[str, str, str, str, str]]] = {
    "actuators": _rows(Actuators),
    "agents": _rows(Agent, ("tau_max",)),
    "current": _rows(Current),
    "waves": _rows(Waves),
    "navigation": _rows(NavigationNoise),
    "wave_filter": _rows(WaveFilter),
}

"""Settings of the at-sea options: one frozen dataclass per option, every option off by default.

Each class checks its own rules when it is built and raises
:class:`~formlearn_sym.errors.ScenarioError` naming the TOML path (``actuators.tau_max``,
…), so a scenario loader only has to read the fields and construct the class.
:data:`TOML_FIELDS` lists, per TOML section, every field with its type, unit, default
and rule (the table of ``docs/at_sea.md``).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field, fields
from typing import Optional

import numpy as np

from ..errors import ScenarioError
from ..scenario.schema import field_rows
from ..scenario.sea import INTERPOLATIONS, SPECTRA, Current, NavigationNoise, Waves

__all__ = ["Actuators", "Current", "Waves", "NavigationNoise", "SeaSettings", "TOML_FIELDS",
           "SPECTRA", "INTERPOLATIONS"]

Vec2 = tuple[float, float]
Vec3 = tuple[float, float, float]



def _vec(path: str, v, n: int, positive: bool = False, nonneg: bool = False,
         allow_inf: bool = False) -> tuple:
    try:
        a = tuple(float(x) for x in v)
    except (TypeError, ValueError):
        raise ScenarioError(path, f"must be a list of {n} numbers") from None
    if len(a) != n:
        raise ScenarioError(path, f"must be a list of {n} numbers, got {len(a)}")
    for x in a:
        if math.isnan(x) or (math.isinf(x) and not (allow_inf and x > 0)):
            raise ScenarioError(path, "entries must be finite" + (" (or +inf)" if allow_inf else ""))
        if positive and not x > 0:
            raise ScenarioError(path, "entries must be > 0")
        if nonneg and x < 0:
            raise ScenarioError(path, "entries must be >= 0")
    return a


def _num(path: str, x, positive: bool = False, nonneg: bool = False) -> float:
    try:
        v = float(x)
    except (TypeError, ValueError):
        raise ScenarioError(path, "must be a number") from None
    if not math.isfinite(v):
        raise ScenarioError(path, "must be finite")
    if positive and not v > 0:
        raise ScenarioError(path, "must be > 0")
    if nonneg and v < 0:
        raise ScenarioError(path, "must be >= 0")
    return v


def _seed(path: str, s) -> int:
    if isinstance(s, bool) or not isinstance(s, (int, np.integer)) or s < 0:
        raise ScenarioError(path, "must be a non-negative integer")
    return int(s)


def _set(obj, name, value):
    object.__setattr__(obj, name, value)


@dataclass(frozen=True)
class Actuators:
    """Thrust limits and actuator dynamics (:mod:`formlearn_sym.sea.actuators`).

    Attributes
    ----------
    tau_max : (3,) float or None
        Limits |τ_k| ≤ τ_max,k of every agent: surge force X (N), sway force Y (N), yaw
        moment N (N·m); ``inf`` on an axis means no limit there. None (default): no
        limits.
    tau_max_by_agent : tuple of (agent id, (3,) float)
        Per-agent limits that replace ``tau_max`` for that agent.
    smooth : bool
        Use τ_max tanh(τ/τ_max) instead of the clamp (default False).
    rate_max : (3,) float or None
        Slew-rate limits ρ_max (N/s, N/s, N·m/s); given, each agent gets 3 actuator
        states τ_act. None (default): force delivered instantly.
    time_constant_s : float
        Actuator lag T_a (s) of the rate-limited model; default 0.1.
    anti_windup : bool
        Train (17) on z2 − ξ2 of the auxiliary system (6 states per agent) instead of z2
        (default False).
    """

    tau_max: Optional[Vec3] = None
    tau_max_by_agent: tuple[tuple[int, Vec3], ...] = ()
    smooth: bool = False
    rate_max: Optional[Vec3] = None
    time_constant_s: float = 0.1
    anti_windup: bool = False

    def __post_init__(self):
        if self.tau_max is not None:
            _set(self, "tau_max", _vec("actuators.tau_max", self.tau_max, 3, positive=True,
                                       allow_inf=True))
        by = []
        for k, item in enumerate(self.tau_max_by_agent):
            try:
                aid, lim = item
            except (TypeError, ValueError):
                raise ScenarioError(f"agents[{k}].tau_max", "must be (agent id, 3 limits)") from None
            by.append((int(aid), _vec(f"agents[{k}].tau_max", lim, 3, positive=True,
                                       allow_inf=True)))
        _set(self, "tau_max_by_agent", tuple(by))
        if self.rate_max is not None:
            _set(self, "rate_max", _vec("actuators.rate_max", self.rate_max, 3, positive=True,
                                        allow_inf=True))
        _set(self, "time_constant_s", _num("actuators.time_constant_s", self.time_constant_s,
                                           positive=True))
        limited = self.tau_max is not None or bool(self.tau_max_by_agent)
        if self.smooth and not limited:
            raise ScenarioError("actuators.smooth", "needs actuators.tau_max (nothing to smooth)")
        if self.anti_windup and not (limited or self.rate_max is not None):
            raise ScenarioError("actuators.anti_windup",
                                "needs actuators.tau_max or actuators.rate_max (no saturation)")

    @property
    def enabled(self) -> bool:
        """True when any limit or actuator state is configured."""
        return self.tau_max is not None or bool(self.tau_max_by_agent) or self.rate_max is not None

    def limits(self, agent_id: int) -> np.ndarray:
        """τ_max of one agent (3,), ``inf`` where unlimited."""
        for aid, lim in self.tau_max_by_agent:
            if aid == agent_id:
                return np.array(lim)
        return np.full(3, np.inf) if self.tau_max is None else np.array(self.tau_max)

    def rate_limits(self) -> np.ndarray:
        """ρ_max (3,), ``inf`` where unlimited."""
        return np.full(3, np.inf) if self.rate_max is None else np.array(self.rate_max)


@dataclass(frozen=True)
class SeaSettings:
    """All at-sea options of a scenario; the default (everything off) is the paper's setting."""

    actuators: Actuators = field(default_factory=Actuators)
    current: Current = field(default_factory=Current)
    waves: Waves = field(default_factory=Waves)
    navigation: NavigationNoise = field(default_factory=NavigationNoise)

    @property
    def enabled(self) -> bool:
        """True when any option changes the closed loop."""
        return any(getattr(self, f.name).enabled for f in fields(self))


#: TOML section -> [(field, type, unit, default, rule)] (the table of docs/at_sea.md).
TOML_FIELDS: dict[str, list[tuple[str, str, str, str, str]]] = {
    "actuators": [
        ("tau_max", "3 floats", "N, N, N·m", "absent (no limit)", "> 0; inf = no limit on that axis"),
        ("smooth", "bool", "", "false", "needs tau_max"),
        ("rate_max", "3 floats", "N/s, N/s, N·m/s", "absent (no actuator states)", "> 0; inf allowed"),
        ("time_constant_s", "float", "s", "0.1", "> 0; used only with rate_max"),
        ("anti_windup", "bool", "", "false", "needs tau_max or rate_max"),
    ],
    "agents": [
        ("tau_max", "3 floats", "N, N, N·m", "actuators.tau_max", "> 0; inf allowed; this agent only"),
    ],
    # the three environment sections are declared once, in formlearn_sym/scenario/sea.py
    **{sec: [row[:5] for row in field_rows(cls, "")]
       for sec, cls in (("current", Current), ("waves", Waves), ("navigation", NavigationNoise))},
}

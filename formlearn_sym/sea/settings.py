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

__all__ = ["Actuators", "Current", "Waves", "NavigationNoise", "SeaSettings", "TOML_FIELDS",
           "SPECTRA", "INTERPOLATIONS"]

Vec2 = tuple[float, float]
Vec3 = tuple[float, float, float]

#: Wave spectra of :class:`Waves`.
SPECTRA = ("pierson-moskowitz", "jonswap")
#: How the controller's noisy measurement is reconstructed between samples.
INTERPOLATIONS = ("hold", "linear")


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
class Current:
    """Earth-frame ocean current v_c(t) (:mod:`formlearn_sym.sea.current`).

    v_c(t) = velocity + Gauss–Markov part + Σ_j a_j sin(2π t / T_j + φ_j), in the earth
    frame (x, y), irrotational (no water yaw rate).

    Attributes
    ----------
    velocity : (2,) float
        Constant part (m/s); default (0, 0).
    gm_sigma : (2,) float
        Stationary standard deviation of the first-order Gauss–Markov part per axis
        (m/s); default (0, 0): none.
    gm_correlation_s : float
        Its correlation time T_c (s); default 600.
    gm_sample_s : float or None
        Spacing of its samples (s); the cubic spline through them is what the plant sees.
        None (default): T_c / 20.
    sin_amplitude : tuple of (2,) float
        Amplitude of each sinusoid per axis (m/s); default none.
    sin_period_s : tuple of float
        Period T_j of each sinusoid (s), one per amplitude.
    seed : int
        Seed of the Gauss–Markov samples and of the sinusoids' phases; default 0.
    """

    velocity: Vec2 = (0.0, 0.0)
    gm_sigma: Vec2 = (0.0, 0.0)
    gm_correlation_s: float = 600.0
    gm_sample_s: Optional[float] = None
    sin_amplitude: tuple[Vec2, ...] = ()
    sin_period_s: tuple[float, ...] = ()
    seed: int = 0

    def __post_init__(self):
        _set(self, "velocity", _vec("current.velocity", self.velocity, 2))
        _set(self, "gm_sigma", _vec("current.gm_sigma", self.gm_sigma, 2, nonneg=True))
        _set(self, "gm_correlation_s", _num("current.gm_correlation_s", self.gm_correlation_s,
                                            positive=True))
        if self.gm_sample_s is not None:
            _set(self, "gm_sample_s", _num("current.gm_sample_s", self.gm_sample_s, positive=True))
        amps = tuple(_vec(f"current.sin_amplitude[{k}]", a, 2)
                     for k, a in enumerate(self.sin_amplitude))
        _set(self, "sin_amplitude", amps)
        per = tuple(_num(f"current.sin_period_s[{k}]", p, positive=True)
                    for k, p in enumerate(self.sin_period_s))
        _set(self, "sin_period_s", per)
        if len(amps) != len(per):
            raise ScenarioError("current.sin_period_s",
                                f"needs one period per amplitude ({len(amps)}), got {len(per)}")
        _set(self, "seed", _seed("current.seed", self.seed))

    @property
    def sample_s(self) -> float:
        """Spacing of the Gauss–Markov samples (s)."""
        return self.gm_sample_s if self.gm_sample_s is not None else self.gm_correlation_s / 20

    @property
    def varying(self) -> bool:
        """True when v_c changes in time (Gauss–Markov part or sinusoids)."""
        return any(s > 0 for s in self.gm_sigma) or any(any(a) for a in self.sin_amplitude)

    @property
    def enabled(self) -> bool:
        """True when v_c is not identically zero."""
        return any(self.velocity) or self.varying


@dataclass(frozen=True)
class Waves:
    """Wave force τ_w(t) per axis, a sum of sinusoids (:mod:`formlearn_sym.sea.waves`).

    Either give the sinusoids (``amplitude``, ``frequency``; phases seeded) or a
    ``spectrum`` sampled into ``n_components`` of them, with the force per axis
    ``gain`` × wave elevation (a simple linear force model, not a seakeeping RAO).

    Attributes
    ----------
    amplitude : tuple of (3,) float
        Force amplitude of each component per axis (N, N, N·m).
    frequency : tuple of float
        Angular frequency of each component (rad/s), one per amplitude.
    spectrum : {"pierson-moskowitz", "jonswap"} or None
        Sample this wave-elevation spectrum instead; default None.
    Hs : float
        Significant wave height H_s (m) of the spectrum.
    Tp : float
        Peak period T_p (s) of the spectrum.
    gamma : float
        JONSWAP peak enhancement γ ≥ 1; default 3.3.
    gain : (3,) float
        Force per metre of elevation per axis (N/m, N/m, N·m/m).
    n_components : int
        Number of sinusoids the spectrum is sampled into; default 64.
    omega_range : (2,) float
        Sampled band as multiples of the peak frequency ω_p = 2π/T_p; default (0.5, 5).
    seed : int
        Seed of the phases; default 0.
    """

    amplitude: tuple[Vec3, ...] = ()
    frequency: tuple[float, ...] = ()
    spectrum: Optional[str] = None
    Hs: float = 0.0
    Tp: float = 0.0
    gamma: float = 3.3
    gain: Vec3 = (0.0, 0.0, 0.0)
    n_components: int = 64
    omega_range: Vec2 = (0.5, 5.0)
    seed: int = 0

    def __post_init__(self):
        amps = tuple(_vec(f"waves.amplitude[{k}]", a, 3, nonneg=True)
                     for k, a in enumerate(self.amplitude))
        _set(self, "amplitude", amps)
        fr = tuple(_num(f"waves.frequency[{k}]", w, positive=True)
                   for k, w in enumerate(self.frequency))
        _set(self, "frequency", fr)
        if len(amps) != len(fr):
            raise ScenarioError("waves.frequency",
                                f"needs one frequency per amplitude ({len(amps)}), got {len(fr)}")
        if self.spectrum is not None:
            if self.spectrum not in SPECTRA:
                raise ScenarioError("waves.spectrum", f"must be one of {', '.join(SPECTRA)}")
            if amps:
                raise ScenarioError("waves.spectrum", "give either a spectrum or amplitudes, not both")
            _set(self, "Hs", _num("waves.Hs", self.Hs, positive=True))
            _set(self, "Tp", _num("waves.Tp", self.Tp, positive=True))
        _set(self, "gamma", _num("waves.gamma", self.gamma, positive=True))
        if self.gamma < 1:
            raise ScenarioError("waves.gamma", "must be >= 1")
        _set(self, "gain", _vec("waves.gain", self.gain, 3))
        n = self.n_components
        if isinstance(n, bool) or not isinstance(n, (int, np.integer)) or n < 1:
            raise ScenarioError("waves.n_components", "must be a positive integer")
        lo, hi = _vec("waves.omega_range", self.omega_range, 2, positive=True)
        if not lo < hi:
            raise ScenarioError("waves.omega_range", "must be increasing")
        _set(self, "omega_range", (lo, hi))
        _set(self, "seed", _seed("waves.seed", self.seed))

    @property
    def enabled(self) -> bool:
        """True when τ_w is not identically zero."""
        if self.spectrum is not None:
            return any(self.gain)
        return any(any(a) for a in self.amplitude)


@dataclass(frozen=True)
class NavigationNoise:
    """Noise on what the controller measures of η and ν (:mod:`formlearn_sym.sea.navigation`).

    The plant integrates the true state; the controller (and only the controller) reads
    η + n_η, ν + n_ν. Each channel is sampled at ``rate_hz`` from a seeded stream (white,
    or first-order low-pass with ``bandwidth_hz``), plus a constant bias.

    Attributes
    ----------
    rate_hz : float
        Navigation update rate f_s (Hz); default 10.
    sigma_eta : (3,) float
        Standard deviation on x, y (m) and ψ (rad); default 0.
    sigma_nu : (3,) float
        Standard deviation on u, v (m/s) and r (rad/s); default 0.
    bias_eta : (3,) float
        Constant bias on x, y (m), ψ (rad); default 0.
    bias_nu : (3,) float
        Constant bias on u, v (m/s), r (rad/s); default 0.
    bandwidth_hz : float or None
        Corner frequency f_c of the first-order low-pass noise (Hz, < rate_hz / 2); None
        (default): white samples.
    interpolation : {"hold", "linear"}
        Between samples: hold the last one (a real navigation filter's output) or
        interpolate linearly (a continuous signal); default ``hold``.
    seed : int
        Default 0.
    """

    rate_hz: float = 10.0
    sigma_eta: Vec3 = (0.0, 0.0, 0.0)
    sigma_nu: Vec3 = (0.0, 0.0, 0.0)
    bias_eta: Vec3 = (0.0, 0.0, 0.0)
    bias_nu: Vec3 = (0.0, 0.0, 0.0)
    bandwidth_hz: Optional[float] = None
    interpolation: str = "hold"
    seed: int = 0

    def __post_init__(self):
        _set(self, "rate_hz", _num("navigation.rate_hz", self.rate_hz, positive=True))
        for name in ("sigma_eta", "sigma_nu"):
            _set(self, name, _vec(f"navigation.{name}", getattr(self, name), 3, nonneg=True))
        for name in ("bias_eta", "bias_nu"):
            _set(self, name, _vec(f"navigation.{name}", getattr(self, name), 3))
        if self.bandwidth_hz is not None:
            bw = _num("navigation.bandwidth_hz", self.bandwidth_hz, positive=True)
            if not bw < self.rate_hz / 2:
                raise ScenarioError("navigation.bandwidth_hz", "must be below rate_hz / 2 (Nyquist)")
            _set(self, "bandwidth_hz", bw)
        if self.interpolation not in INTERPOLATIONS:
            raise ScenarioError("navigation.interpolation",
                                f"must be one of {', '.join(INTERPOLATIONS)}")
        _set(self, "seed", _seed("navigation.seed", self.seed))

    @property
    def sigma(self) -> np.ndarray:
        """σ of the 6 channels [x, y, ψ, u, v, r]."""
        return np.array(self.sigma_eta + self.sigma_nu)

    @property
    def bias(self) -> np.ndarray:
        """Bias of the 6 channels [x, y, ψ, u, v, r]."""
        return np.array(self.bias_eta + self.bias_nu)

    @property
    def enabled(self) -> bool:
        """True when any channel carries noise or bias."""
        return bool(np.any(self.sigma) or np.any(self.bias))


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
    "current": [
        ("velocity", "2 floats", "m/s (earth x, y)", "[0, 0]", "finite"),
        ("gm_sigma", "2 floats", "m/s", "[0, 0]", ">= 0"),
        ("gm_correlation_s", "float", "s", "600", "> 0"),
        ("gm_sample_s", "float", "s", "gm_correlation_s / 20", "> 0"),
        ("sin_amplitude", "list of 2 floats", "m/s", "[]", "finite"),
        ("sin_period_s", "list of floats", "s", "[]", "> 0; one per sin_amplitude"),
        ("seed", "int", "", "0", ">= 0"),
    ],
    "waves": [
        ("amplitude", "list of 3 floats", "N, N, N·m", "[]", ">= 0; not with spectrum"),
        ("frequency", "list of floats", "rad/s", "[]", "> 0; one per amplitude"),
        ("spectrum", "string", "", "absent", "pierson-moskowitz or jonswap"),
        ("Hs", "float", "m", "—", "> 0; required with spectrum"),
        ("Tp", "float", "s", "—", "> 0; required with spectrum"),
        ("gamma", "float", "", "3.3", ">= 1 (jonswap)"),
        ("gain", "3 floats", "N/m, N/m, N·m/m", "[0, 0, 0]", "finite"),
        ("n_components", "int", "", "64", ">= 1"),
        ("omega_range", "2 floats", "× ω_p", "[0.5, 5]", "> 0, increasing"),
        ("seed", "int", "", "0", ">= 0"),
    ],
    "navigation": [
        ("rate_hz", "float", "Hz", "10", "> 0"),
        ("sigma_eta", "3 floats", "m, m, rad", "[0, 0, 0]", ">= 0"),
        ("sigma_nu", "3 floats", "m/s, m/s, rad/s", "[0, 0, 0]", ">= 0"),
        ("bias_eta", "3 floats", "m, m, rad", "[0, 0, 0]", "finite"),
        ("bias_nu", "3 floats", "m/s, m/s, rad/s", "[0, 0, 0]", "finite"),
        ("bandwidth_hz", "float", "Hz", "absent (white)", "> 0 and < rate_hz / 2"),
        ("interpolation", "string", "", "hold", "hold or linear"),
        ("seed", "int", "", "0", ">= 0"),
    ],
}

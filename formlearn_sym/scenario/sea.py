"""The at-sea scenario sections ``[current]``, ``[waves]``, ``[navigation]`` and ``[wave_filter]``
(docs/at_sea.md).

Each section is declared once here with the schema helpers: the loader reads it, the
writer writes it (``omit_default=True`` on the :class:`~formlearn_sym.scenario.Scenario`
field, so a scenario without the section keeps its hash), ``docs/scenario.md`` lists it,
and :mod:`formlearn_sym.sea` uses the same classes as its settings. An instance built in
Python is checked by the same declarations in ``__post_init__``
(:func:`~formlearn_sym.scenario.fieldio.check_instance`), then by the rules that span its
fields, each raising :class:`~formlearn_sym.errors.ScenarioError` with the TOML path.
Every section's default is "off": the paper's still water and perfect measurements.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ..errors import ScenarioError
from .fieldio import check_instance
from .schema import POSITIVE, Rule, boolean, integer, number, numbers, string, vector, vectors

__all__ = ["Current", "Waves", "NavigationNoise", "WaveFilter", "SPECTRA", "INTERPOLATIONS",
           "WAVE_FILTER_VARIANTS", "NONNEGATIVE", "MAX_COMPONENTS", "MAX_NAVIGATION_RATE_HZ"]

#: Wave spectra of :class:`Waves`.
SPECTRA = ("pierson-moskowitz", "jonswap")
#: How the controller's noisy measurement is reconstructed between samples.
INTERPOLATIONS = ("hold", "linear")

NONNEGATIVE = Rule(">= 0", lambda x: x >= 0, lambda x: f"must be >= 0, got {x}")
#: What ``[wave_filter]`` filters (docs/at_sea.md, "Wave filtering"): a harmonic estimate
#: of τ_w fed to (16)/(27), notches on the measured η, ν the controller reads, or a notch on
#: the training error of (17) only.
WAVE_FILTER_VARIANTS = ("harmonic", "measurement", "training")

#: Most sinusoids of the waves (``n_components``, or given amplitudes) and of the current:
#: each costs 0.1 µs in every right-hand-side evaluation (measured: 1 ms at 10,000, about
#: the rest of the ``scaled`` right-hand side), and 10,000 bins of a spectrum make the sum
#: periodic only after 2π/Δω, far beyond any run; a billion exhausts memory building it.
MAX_COMPONENTS = 10_000
#: Fastest navigation update rate: the integration stops at every sample (hold edge), about
#: 1.5-3 ms each on ``scaled``; navigation filters output 1-200 Hz, an IMU 1 kHz.
MAX_NAVIGATION_RATE_HZ = 1000.0
_RATE = Rule(f"> 0, <= {MAX_NAVIGATION_RATE_HZ:g}", lambda x: 0 < x <= MAX_NAVIGATION_RATE_HZ,
             lambda x: (f"must be positive, got {x}" if not x > 0 else
                        f"must be at most {MAX_NAVIGATION_RATE_HZ:g} Hz, got {x:g}: {x:.3g} hold "
                        f"edges (integrator restarts) per second of the run; navigation filters "
                        f"output 1-200 Hz"))


def _at_most(path: str, items, what: str) -> None:
    if len(items) > MAX_COMPONENTS:
        raise ScenarioError(path, f"at most {MAX_COMPONENTS} {what} (each is evaluated in every "
                                  f"right-hand side), got {len(items)}")


@dataclass(frozen=True)
class Current:
    """Earth-frame ocean current v_c(t) (:mod:`formlearn_sym.sea.current`).

    v_c(t) = velocity + Gauss–Markov part + Σ_j a_j sin(2π t / T_j + φ_j), in the earth
    frame (x, y), irrotational (no water yaw rate). Damping, Coriolis and Δ act on the
    velocity through the water ν_r = ν − Jᵀ(ψ)[v_c; 0], the kinematics on ν.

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

    velocity: tuple = vector(2, (0.0, 0.0), unit="m/s", doc="Constant earth-frame current (x, y).")
    gm_sigma: tuple = vector(2, (0.0, 0.0), unit="m/s", rule=NONNEGATIVE,
                             doc="Stationary σ of the first-order Gauss–Markov part per axis.")
    gm_correlation_s: float = number(600.0, unit="s", rule=POSITIVE,
                                     doc="Correlation time T_c of the Gauss–Markov part.")
    gm_sample_s: float | None = number(None, unit="s", rule=POSITIVE, optional=True,
                                       default_text="gm_correlation_s / 20",
                                       doc="Spacing of the Gauss–Markov samples (cubic spline between).")
    sin_amplitude: tuple = vectors(2, (), unit="m/s", doc="Amplitude (x, y) of each sinusoid.")
    sin_period_s: tuple = numbers((), unit="s", rule=POSITIVE,
                                  doc="Period of each sinusoid, one per sin_amplitude.")
    seed: int = integer(0, minimum=0, doc="Seed of the Gauss–Markov samples and the sinusoids' phases.")

    def __post_init__(self):
        check_instance(self, "current")
        _at_most("current.sin_amplitude", self.sin_amplitude, "sinusoids")
        if len(self.sin_amplitude) != len(self.sin_period_s):
            raise ScenarioError("current.sin_period_s",
                                f"needs one period per sin_amplitude ({len(self.sin_amplitude)}), "
                                f"got {len(self.sin_period_s)}")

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
    Hs, Tp : float
        Significant wave height H_s (m) and peak period T_p (s) of the spectrum.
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

    amplitude: tuple = vectors(3, (), unit="N, N, N m", rule=NONNEGATIVE,
                               doc="Force amplitude (X, Y, N) of each wave component.")
    frequency: tuple = numbers((), unit="rad/s", rule=POSITIVE,
                               doc="Angular frequency of each component, one per amplitude.")
    spectrum: str | None = string(None, choices=SPECTRA, optional=True,
                                  doc="Sample this elevation spectrum instead of giving amplitudes.")
    Hs: float = number(0.0, unit="m", rule=NONNEGATIVE,
                       doc="Significant wave height of the spectrum; > 0 with spectrum.")
    Tp: float = number(0.0, unit="s", rule=NONNEGATIVE,
                       doc="Peak period of the spectrum; > 0 with spectrum.")
    gamma: float = number(3.3, rule=Rule(">= 1", lambda x: x >= 1, lambda x: f"must be >= 1, got {x}"),
                          doc="JONSWAP peak enhancement.")
    gain: tuple = vector(3, (0.0, 0.0, 0.0), unit="N/m, N/m, N m/m",
                         doc="Force per metre of wave elevation (X, Y, N), spectrum only.")
    n_components: int = integer(64, minimum=1, maximum=MAX_COMPONENTS,
                                doc="Sinusoids the spectrum is sampled into.")
    omega_range: tuple = vector(2, (0.5, 5.0), unit="× ω_p", rule=POSITIVE,
                                doc="Sampled band as multiples of ω_p = 2π/Tp; increasing.")
    seed: int = integer(0, minimum=0, doc="Seed of the phases.")

    def __post_init__(self):
        check_instance(self, "waves")
        _at_most("waves.amplitude", self.amplitude, "wave components")
        if len(self.amplitude) != len(self.frequency):
            raise ScenarioError("waves.frequency", f"needs one frequency per amplitude "
                                f"({len(self.amplitude)}), got {len(self.frequency)}")
        if self.spectrum is not None:
            if self.amplitude:
                raise ScenarioError("waves.spectrum", "give either a spectrum or amplitudes, not both")
            for name in ("Hs", "Tp"):
                if not getattr(self, name) > 0:
                    raise ScenarioError(f"waves.{name}", "must be > 0 with a spectrum")
        if not self.omega_range[0] < self.omega_range[1]:
            raise ScenarioError("waves.omega_range", "must be increasing")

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
    or first-order low-pass with ``bandwidth_hz``), plus a constant bias, and held between
    samples (or interpolated linearly).

    Attributes
    ----------
    rate_hz : float
        Navigation update rate f_s (Hz); default 10.
    sigma_eta, sigma_nu : (3,) float
        Standard deviation on x, y (m), ψ (rad) and on u, v (m/s), r (rad/s); default 0.
    bias_eta, bias_nu : (3,) float
        Constant biases in the same units; default 0.
    bandwidth_hz : float or None
        Corner frequency f_c of the first-order low-pass noise (Hz, < rate_hz / 2); None
        (default): white samples.
    interpolation : {"hold", "linear"}
        Between samples: hold the last one (default) or interpolate linearly.
    seed : int
        Default 0.
    """

    rate_hz: float = number(10.0, unit="Hz", rule=_RATE, doc="Navigation update rate f_s.")
    sigma_eta: tuple = vector(3, (0.0, 0.0, 0.0), unit="m, m, rad", rule=NONNEGATIVE,
                              doc="Noise σ on the measured x, y, ψ.")
    sigma_nu: tuple = vector(3, (0.0, 0.0, 0.0), unit="m/s, m/s, rad/s", rule=NONNEGATIVE,
                             doc="Noise σ on the measured u, v, r.")
    bias_eta: tuple = vector(3, (0.0, 0.0, 0.0), unit="m, m, rad", doc="Constant bias on x, y, ψ.")
    bias_nu: tuple = vector(3, (0.0, 0.0, 0.0), unit="m/s, m/s, rad/s", doc="Constant bias on u, v, r.")
    bandwidth_hz: float | None = number(None, unit="Hz", rule=POSITIVE, optional=True,
                                        default_text="not given (white)",
                                        doc="Corner of first-order low-pass noise; < rate_hz / 2.")
    interpolation: str = string("hold", choices=INTERPOLATIONS,
                                doc="Between samples: hold (a navigation filter's output) or linear.")
    seed: int = integer(0, minimum=0, doc="Seed of the noise (agent i: stream [seed, i]).")

    def __post_init__(self):
        check_instance(self, "navigation")
        if self.bandwidth_hz is not None and not self.bandwidth_hz < self.rate_hz / 2:
            raise ScenarioError("navigation.bandwidth_hz", "must be below rate_hz / 2 (Nyquist), "
                                f"got {self.bandwidth_hz} with rate_hz = {self.rate_hz}")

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
class WaveFilter:
    """Wave filtering, so that W̄ learns F and not the waves (:mod:`formlearn_sym.sea.wave_filter`).

    One of three variants at the filter frequencies ω_j (``frequency``, or those of
    ``[waves]``), each a set of extra states per agent (docs/at_sea.md, "Wave filtering"):

    ``harmonic``
        A resonator per frequency driven by the training error z2 of (17),
        q̇_j = −λ q_j − ω_j p_j + z2, ṗ_j = ω_j q_j − λ p_j, whose output
        τ̂_w = g K2 Σ_j q_j is subtracted from the command (16) and (27): the harmonic
        disturbance estimate (6 states per frequency).
    ``measurement``
        Notches (s² + 2ζ_z ω_j s + ω_j²)/(s² + 2ζ ω_j s + ω_j²) on the deviation of the
        measured η, ν from the reference; (16) and z2 of (17) read the filtered values
        (12 states per frequency).
    ``training``
        The same notches on the training error z2 of (17) only; (16) unchanged (6 states
        per frequency).

    Attributes
    ----------
    enabled : bool
        Default false: the paper's controller.
    variant : str
        One of :data:`WAVE_FILTER_VARIANTS`; default ``harmonic``.
    frequency : tuple of float
        ω_j (rad/s); default empty: the frequencies of ``[waves]`` (its sinusoids, or the
        peak 2π/T_p of its spectrum).
    damping : float
        ζ of the notches' poles (their width); default 0.1.
    depth : float
        ζ_z of the notches' zeros, 0 ≤ ζ_z < ζ; default 0 (the gain at ω_j is ζ_z/ζ).
    gain : float
        g of the resonators (1/s): each adapts at about g/2 1/s; default 0.3.
    leakage : float
        λ of the resonators (1/s), their σ-modification; default 0.
    """

    enabled: bool = boolean(False, doc="Filter the waves out of what (16)/(17) see (the variant below).")
    variant: str = string("harmonic", choices=WAVE_FILTER_VARIANTS,
                          doc="harmonic: resonators estimate τ_w for (16)/(27); measurement: notches "
                              "on the measured η, ν; training: a notch on z2 of (17) only.")
    frequency: tuple = numbers((), unit="rad/s", rule=POSITIVE,
                               doc="Filter frequencies ω_j; empty: those of [waves] (the peak "
                                   "2π/Tp of a spectrum).")
    damping: float = number(0.1, rule=POSITIVE, doc="ζ of the notches' poles (their relative width).")
    depth: float = number(0.0, rule=NONNEGATIVE,
                          doc="ζ_z of the notches' zeros (gain ζ_z/ζ at ω_j); below damping.")
    gain: float = number(0.3, unit="1/s", rule=POSITIVE,
                         doc="Resonator gain g: τ̂_w = g K2 Σ q_j, each adapts at about g/2 (harmonic).")
    leakage: float = number(0.0, unit="1/s", rule=NONNEGATIVE,
                            doc="Resonator leakage λ, the σ-modification of its states (harmonic).")

    def __post_init__(self):
        check_instance(self, "wave_filter")
        if not self.depth < self.damping:
            raise ScenarioError("wave_filter.depth", f"must be below wave_filter.damping "
                                f"({self.damping}), got {self.depth}")
        if len(set(self.frequency)) != len(self.frequency):
            raise ScenarioError("wave_filter.frequency", f"must be distinct, got {list(self.frequency)}")

    def frequencies(self, waves: Waves) -> tuple[float, ...]:
        """The filter frequencies ω_j (rad/s): ``frequency`` if given, else the distinct
        frequencies of ``waves``' sinusoids with a non-zero amplitude (in increasing order),
        or the peak 2π/T_p of its spectrum; empty when neither gives any."""
        if self.frequency:
            return tuple(float(w) for w in self.frequency)
        if not waves.enabled:
            return ()
        if waves.spectrum is not None:
            return (2.0 * np.pi / waves.Tp,)
        return tuple(sorted({float(w) for w, a in zip(waves.frequency, waves.amplitude) if any(a)}))

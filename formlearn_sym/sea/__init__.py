"""At sea, beyond the paper: thrust limits, ocean current, waves, navigation noise, wave filtering.

Holds the at-sea blocks and signal generators with their settings; may import scenario, lower
and the base modules.

Self-contained building blocks (named CasADi Functions and seeded signal generators) with
their settings; every option is off by default. ``docs/at_sea.md`` gives the physics and
how the blocks enter the network, the firmware step and the SIL.
"""

from .actuators import (
    SMOOTH_MAX_ERROR,
    actuator_function,
    actuator_rate,
    anti_windup_function,
    anti_windup_rates,
    saturate,
    saturation_fraction,
    saturation_function,
    smooth_saturate,
)
from .current import (
    CurrentSignal,
    current_body,
    current_body_rate,
    current_signal,
    plant_with_current_function,
    relative_velocity,
)
from .edges import EdgeMeasurement, EdgeRow, measure_edges, measure_edges_agent
from .gauss_markov import ar1_coefficient, gauss_markov_sequence, stream
from .leader_orbit import leader_orbit
from .navigation import CHANNELS, NoiseTable, hold_index, noise_table, sampled_signal_function
from .settings import (
    INTERPOLATIONS,
    SPECTRA,
    TOML_FIELDS,
    Actuators,
    Current,
    NavigationNoise,
    SeaSettings,
    WaveFilter,
    Waves,
)
from .wave_filter import (
    filter_frequencies,
    filter_numbers,
    filter_state_count,
    harmonic_output_function,
    harmonic_rate_function,
    notch_function,
    notch_output_function,
    notch_rate_function,
    notch_response,
    reference_frame_function,
)
from .waves import (
    WaveTrain,
    jonswap,
    pierson_moskowitz,
    pierson_moskowitz_variance,
    wave_force,
    wave_force_function,
    wave_force_quadrature,
    wave_quadratures,
    wave_train,
)
from .windup import WindupResult, windup_run

__all__ = [
    "SMOOTH_MAX_ERROR", "actuator_function", "actuator_rate", "anti_windup_function",
    "anti_windup_rates", "saturate", "saturation_fraction", "saturation_function",
    "smooth_saturate",
    "CurrentSignal", "current_body", "current_body_rate", "current_signal",
    "plant_with_current_function", "relative_velocity",
    "ar1_coefficient", "gauss_markov_sequence", "stream",
    "CHANNELS", "NoiseTable", "hold_index", "noise_table", "sampled_signal_function",
    "INTERPOLATIONS", "SPECTRA", "TOML_FIELDS", "Actuators", "Current", "NavigationNoise",
    "SeaSettings", "Waves", "WaveFilter",
    "filter_frequencies", "filter_numbers", "filter_state_count", "harmonic_output_function",
    "harmonic_rate_function", "notch_function", "notch_output_function", "notch_rate_function",
    "notch_response", "reference_frame_function",
    "EdgeMeasurement", "EdgeRow", "measure_edges", "measure_edges_agent", "leader_orbit",
    "WindupResult", "windup_run",
    "WaveTrain", "jonswap", "pierson_moskowitz", "pierson_moskowitz_variance", "wave_force",
    "wave_force_function", "wave_force_quadrature", "wave_quadratures", "wave_train",
]

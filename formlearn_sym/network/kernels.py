"""The per-agent SX kernels the network is composed of: structure compiled, numbers as inputs.

Every kernel is a small named ``casadi.Function``; the network graph maps them over the
agents and feeds them the numbers of p (:mod:`formlearn_sym.network.params`), so their C
is the same for every value of a gain, a coefficient or a sea parameter.
"""

from __future__ import annotations

import casadi as ca

from ..lower.controller import controller_core_function
from ..lower.plant import plant_function, unknown_dynamics_function
from ..lower.rbf import nn_output, rbf_function
from ..scenario import Scenario
from ..sea.current import current_function, plant_with_current_function
from ..sea.waves import wave_force_function
from ..upper.observer import observer_function
__all__ = ["HYDRO_FIELDS", "kernel_functions", "nn_output_function", "wave_components", "filter_components",
           "current_horizon"]

#: The damping coefficients of D(ν) carried in p, per agent, in this order.
HYDRO_FIELDS = ("X_u", "X_uu", "Y_v", "Y_vv", "Y_rv", "Y_r", "Y_vr", "Y_rr", "N_v", "N_vv",
                "N_rv", "N_r", "N_vr", "N_rr")


def nn_output_function(n_neurons: int) -> ca.Function:
    """``nn_output(W[N_n×3], S[N_n]) -> (WS[3])``: ŴᵀS (MX, so C code is a loop)."""
    W = ca.MX.sym("W", n_neurons, 3)
    S = ca.MX.sym("S", n_neurons)
    return ca.Function("nn_output", [W, S], [nn_output(W, S)], ["W", "S"], ["WS"])


def wave_components(sc: Scenario) -> int:
    """K, the number of wave sinusoids (structure)."""
    w = sc.waves
    return w.n_components if w.spectrum is not None else len(w.amplitude)


def filter_components(sc: Scenario) -> int:
    """K_f, the number of wave-filter frequencies (structure; 0 when the filter is off)."""
    return len(sc.wave_filter.frequencies(sc.waves)) if sc.wave_filtered else 0


def current_horizon(scenario: Scenario) -> float:
    """Span (s) the Gauss–Markov current is drawn over: twice the longer phase (beyond it
    the spline holds its last value; the sinusoids and the constant part have no end)."""
    return 2.0 * max(scenario.phases.learning_s, scenario.phases.experience_s)


def kernel_functions(scenario: Scenario, alpha_dot: str = "formula") -> dict[str, ca.Function]:
    """The per-agent SX kernels of the network, by name.

    ``observer`` (3)(4) with β1, β2 as inputs, ``rbf`` S(ν) (15), ``controller_core``
    (9)(10)(13)(16), ``plant_<id>`` (1) and ``F_<id>`` (14) with the damping coefficients,
    M and M⁻¹ as inputs (Δ_i compiled in: it is the plant's structure); with ``[current]``
    also ``plant_current_<id>`` and ``current(t, c[, gm]) -> (v_c, v_c_dot)``, with
    ``[waves]`` ``wave_force(t, a_cos, omega, a_sin) -> (tau_w)``, with ``[wave_filter]``
    the kernels of its variant (:mod:`formlearn_sym.sea.wave_filter`). These are what
    :mod:`formlearn_sym.solver.compile` turns into C; everything between them (sums over
    neighbours, ŴᵀS, the adaptation law 17) stays as MX matrix operations.
    """
    out = {
        "observer": observer_function(None, None),
        "rbf": rbf_function(scenario.lattice),
        "controller_core": controller_core_function(alpha_dot=alpha_dot),
    }
    for a in scenario.agents:
        out[f"plant_{a.id}"] = plant_function(a, parametric=HYDRO_FIELDS)
        out[f"F_{a.id}"] = unknown_dynamics_function(a, parametric=HYDRO_FIELDS)
        if scenario.current.enabled:
            out[f"plant_current_{a.id}"] = plant_with_current_function(a, parametric=HYDRO_FIELDS)
    if scenario.current.enabled:
        c = scenario.current
        out["current"] = current_function(len(c.sin_amplitude), any(s > 0 for s in c.gm_sigma))
    if scenario.waves.enabled:
        out["wave_force"] = wave_force_function(wave_components(scenario))
    if scenario.wave_filtered:
        out.update(_filter_kernels(scenario))
    return out


def _filter_kernels(scenario: Scenario) -> dict[str, ca.Function]:
    """The per-agent kernels of the ``[wave_filter]`` variant."""
    from ..sea import wave_filter as wf

    K, variant = filter_components(scenario), scenario.wave_filter.variant
    if variant == "harmonic":
        return {"wave_harmonic_rate": wf.harmonic_rate_function(K),
                "wave_harmonic_out": wf.harmonic_output_function(K)}
    if variant == "training":
        return {"wave_notch": wf.notch_function(K, 3)}
    return {"wave_notch_out": wf.notch_output_function(K, 6),
            "wave_notch_rate": wf.notch_rate_function(K, 6),
            "wave_reference": wf.reference_frame_function()}

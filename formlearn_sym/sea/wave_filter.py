"""Wave filtering: keep the waves out of what law (17) learns (``[wave_filter]``, docs/at_sea.md).

Three variants, each a small SX kernel per agent whose numbers (the frequencies ω_j, the
notch damping ζ and depth ζ_z, the resonator gain g and leakage λ) are inputs, so one
compiled library serves every sea state:

``harmonic`` (:func:`harmonic_rate_function`, :func:`harmonic_output_function`)
    Per frequency a resonator driven by the training error z2 of (17),

        q̇_j = −λ q_j − ω_j p_j + z2,     ṗ_j = ω_j q_j − λ p_j,     τ̂_w = g K2 Σ_j q_j,

    and the controller (16)/(27) commands τ − τ̂_w. With λ = 0 this is the adaptive
    harmonic estimate τ̂_w = Σ_j (θ_c,j cos ω_j t + θ_s,j sin ω_j t), θ̇ = gK2(cos, sin)(ω_j t) z2
    (the gradient law of (17) on a harmonic regressor) written in rotating coordinates:
    no clock is needed, the phases are the states. z2 → resonator → −g K2 q is passive
    (storage ½ g Σ (qᵀK2q + pᵀK2p), K2 symmetric positive definite), so the closed loop
    keeps the paper's Lyapunov bound. Scaled by K2, each resonator adapts at about g/2 1/s
    on every axis (z2 ≈ (τ_w − τ̂_w)/K2 below the loop's bandwidth).
``measurement``, ``training`` (:func:`notch_output_function`, :func:`notch_rate_function`,
:func:`notch_function`)
    A cascade of notches, one per frequency, on each channel,

        N_j(s) = (s² + 2ζ_z ω_j s + ω_j²) / (s² + 2ζ ω_j s + ω_j²) = 1 − 2(ζ − ζ_z) ω_j s / (s² + 2ζ ω_j s + ω_j²),

    gain ζ_z/ζ at ω_j and 1 at 0 and ∞. Each section is two states (x1, x2) per channel.
    The ``training`` notch is driven by its input v (ẋ1 = x2, ẋ2 = −ω²x1 − 2ζωx2 + v,
    y = v − 2(ζ − ζ_z)ω x2). The ``measurement`` notch filters the deviation of η, ν from
    the reference and is driven by its derivative (ẋ2 = … + v̇, y = v − 2(ζ − ζ_z)ω x1):
    from zero states it passes the initial deviation unchanged, and its output needs no
    derivative (the plant's ν̇ comes after the command), so it is split into an output
    and a rate kernel.
"""

from __future__ import annotations

from dataclasses import dataclass

import casadi as ca
import numpy as np

from ..errors import ScenarioError
from ..lower.plant import rotation, rotation_derivative
from ..scenario.sea import WAVE_FILTER_VARIANTS, WaveFilter, Waves

__all__ = ["VARIANTS", "STATES_PER_FREQUENCY", "filter_frequencies", "filter_state_count",
           "filter_numbers", "harmonic_rate_function", "harmonic_output_function",
           "harmonic_step_function", "notch_function", "notch_output_function",
           "notch_rate_function", "reference_frame_function", "notch_response", "StepFilter",
           "step_filter"]

VARIANTS = WAVE_FILTER_VARIANTS
#: Extra states per agent and filter frequency: q_j, p_j (3 each); x1, x2 on η and ν
#: (6 channels); x1, x2 on z2 (3 channels).
STATES_PER_FREQUENCY = {"harmonic": 6, "measurement": 12, "training": 6}


def filter_frequencies(wave_filter: WaveFilter, waves: Waves) -> np.ndarray:
    """ω_j (rad/s) of the filter (:meth:`~formlearn_sym.scenario.sea.WaveFilter.frequencies`)."""
    return np.array(wave_filter.frequencies(waves), float)


def filter_state_count(wave_filter: WaveFilter, waves: Waves) -> int:
    """Extra states per agent of the filter (0 when it is off)."""
    if not wave_filter.enabled:
        return 0
    return STATES_PER_FREQUENCY[wave_filter.variant] * len(wave_filter.frequencies(waves))


def filter_numbers(wave_filter: WaveFilter, waves: Waves) -> np.ndarray:
    """The ``wave_filter`` block of p: [ω_1 … ω_K, ζ, ζ_z, g, λ]."""
    return np.concatenate([filter_frequencies(wave_filter, waves),
                           [wave_filter.damping, wave_filter.depth, wave_filter.gain,
                            wave_filter.leakage]])


def _numbers(K: int):
    omega = ca.SX.sym("omega", K)
    zeta, zeta_z = ca.SX.sym("damping"), ca.SX.sym("depth")
    return omega, zeta, zeta_z


def harmonic_rate_function(K: int) -> ca.Function:
    """``wave_harmonic_rate(z2[3], q[6K], omega[K], leakage) -> (q_dot[6K])``: the
    resonators, ``q`` per frequency [q_j; p_j] (q̇_j = −λq_j − ω_j p_j + z2, ṗ_j = ω_j q_j − λp_j)."""
    z2, q = ca.SX.sym("z2", 3), ca.SX.sym("q", 6 * K)
    omega, lam = ca.SX.sym("omega", K), ca.SX.sym("leakage")
    rates = []
    for j in range(K):
        qj, pj = q[6 * j: 6 * j + 3], q[6 * j + 3: 6 * j + 6]
        rates += [-lam * qj - omega[j] * pj + z2, omega[j] * qj - lam * pj]
    return ca.Function("wave_harmonic_rate", [z2, q, omega, lam], [ca.vertcat(*rates)],
                       ["z2", "q", "omega", "leakage"], ["q_dot"])


def harmonic_output_function(K: int) -> ca.Function:
    """``wave_harmonic_out(q[6K], K2[3×3], gain) -> (tau_hat[3])``: the estimate of the wave
    force τ̂_w = g K2 Σ_j q_j (N, N, N·m) that the controller subtracts (a function of the
    states only: the command needs it before z2 exists)."""
    q, K2, g = ca.SX.sym("q", 6 * K), ca.SX.sym("K2", 3, 3), ca.SX.sym("gain")
    total = ca.SX.zeros(3)
    for j in range(K):
        total = total + q[6 * j: 6 * j + 3]
    return ca.Function("wave_harmonic_out", [q, K2, g], [g * ca.mtimes(K2, total)],
                       ["q", "K2", "gain"], ["tau_hat"])


def harmonic_step_function(K: int) -> ca.Function:
    """``wave_harmonic_step(q[6K], z2[3], omega[K], leakage, h) -> (q_next[6K])``: the
    resonators over one sample period with z2 held, exactly (a firmware step's update).

    With c = q + ip, ċ = (iω − λ)c + z2, so c(t + h) = E c + (E − 1)/(iω − λ) z2 with
    E = e^{(iω−λ)h}: a rotation by ωh and a decay e^{−λh}, stable for every h.
    """
    q, z2 = ca.SX.sym("q", 6 * K), ca.SX.sym("z2", 3)
    omega, lam, h = ca.SX.sym("omega", K), ca.SX.sym("leakage"), ca.SX.sym("h")
    out = []
    for j in range(K):
        qj, pj, w = q[6 * j: 6 * j + 3], q[6 * j + 3: 6 * j + 6], omega[j]
        d = ca.exp(-lam * h)
        er, ei = d * ca.cos(w * h), d * ca.sin(w * h)  # E
        den = lam * lam + w * w
        gr, gi = (-lam * (er - 1) + w * ei) / den, (-w * (er - 1) - lam * ei) / den  # (E − 1)/(iω − λ)
        out += [er * qj - ei * pj + gr * z2, ei * qj + er * pj + gi * z2]
    return ca.Function("wave_harmonic_step", [q, z2, omega, lam, h], [ca.vertcat(*out)],
                       ["q", "z2", "omega", "leakage", "h"], ["q_next"])


def _cascade(drive, x, omega, zeta, zeta_z, n: int, K: int):
    """The K notch sections in series, each ẋ1 = x2, ẋ2 = −ω²x1 − 2ζωx2 + v with v what the
    section before passes on (the first gets ``drive``: the input, or its derivative);
    returns (what the last section passes on, ẋ of every section)."""
    v, rates = drive, []
    for j in range(K):
        x1, x2 = x[2 * n * j: 2 * n * j + n], x[2 * n * j + n: 2 * n * (j + 1)]
        w = omega[j]
        rates += [x2, -w * w * x1 - 2 * zeta * w * x2 + v]
        v = v - 2 * (zeta - zeta_z) * w * x2
    return v, ca.vertcat(*rates)


def notch_function(K: int, n: int) -> ca.Function:
    """``wave_notch(u[n], x[2nK], omega[K], damping, depth) -> (y[n], x_dot[2nK])``: the
    notch cascade driven by its input (the ``training`` variant); ``x`` per section [x1; x2]."""
    u, x = ca.SX.sym("u", n), ca.SX.sym("x", 2 * n * K)
    omega, zeta, zeta_z = _numbers(K)
    v, rates = _cascade(u, x, omega, zeta, zeta_z, n, K)
    return ca.Function("wave_notch", [u, x, omega, zeta, zeta_z], [v, rates],
                       ["u", "x", "omega", "damping", "depth"], ["y", "x_dot"])


def notch_output_function(K: int, n: int) -> ca.Function:
    """``wave_notch_out(u[n], x[2nK], omega[K], damping, depth) -> (y[n])``: the output of
    the derivative-driven cascade (the ``measurement`` variant)."""
    u, x = ca.SX.sym("u", n), ca.SX.sym("x", 2 * n * K)
    omega, zeta, zeta_z = _numbers(K)
    y = u
    for j in range(K):
        y = y - 2 * (zeta - zeta_z) * omega[j] * x[2 * n * j: 2 * n * j + n]
    return ca.Function("wave_notch_out", [u, x, omega, zeta, zeta_z], [y],
                       ["u", "x", "omega", "damping", "depth"], ["y"])


def notch_rate_function(K: int, n: int) -> ca.Function:
    """``wave_notch_rate(u_dot[n], x[2nK], omega[K], damping, depth) -> (x_dot[2nK])``: the
    states of the derivative-driven cascade, ẋ1 = x2, ẋ2 = −ω²x1 − 2ζωx2 + v̇ with v̇ the
    derivative of the section's input."""
    ud, x = ca.SX.sym("u_dot", n), ca.SX.sym("x", 2 * n * K)
    omega, zeta, zeta_z = _numbers(K)
    _, rates = _cascade(ud, x, omega, zeta, zeta_z, n, K)
    return ca.Function("wave_notch_rate", [ud, x, omega, zeta, zeta_z], [rates],
                       ["u_dot", "x", "omega", "damping", "depth"], ["x_dot"])


def reference_frame_function() -> ca.Function:
    """``wave_reference(eta_ref, eta_ref_dot, eta_ref_ddot, offset) -> (eta_d, eta_d_dot, nu_d,
    nu_d_dot)``: what the ``measurement`` notch filters the measurement against.

    η_d = η̂_0 + d (eq. 9) and ν_d = Jᵀ(ψ_d) η̂̇_0, the body velocity of the reference,
    with ν̇_d = ψ̇_d (dJ/dψ)ᵀ(ψ_d) η̂̇_0 + Jᵀ(ψ_d) η̂̈_0: the filter sees only the deviation,
    so the orbit itself (0.1 rad/s on ``scaled``, close to the waves) is not distorted.
    """
    r, rd, rdd, d = (ca.SX.sym(n, 3) for n in ("eta_ref", "eta_ref_dot", "eta_ref_ddot", "offset"))
    eta_d = r + d
    psi = eta_d[2]
    nu_d = ca.mtimes(rotation(psi).T, rd)
    nu_d_dot = rd[2] * ca.mtimes(rotation_derivative(psi).T, rd) + ca.mtimes(rotation(psi).T, rdd)
    return ca.Function("wave_reference", [r, rd, rdd, d], [eta_d, rd, nu_d, nu_d_dot],
                       ["eta_ref", "eta_ref_dot", "eta_ref_ddot", "offset"],
                       ["eta_d", "eta_d_dot", "nu_d", "nu_d_dot"])


def notch_response(omega: np.ndarray, damping: float, depth: float, w) -> np.ndarray:
    """The cascade's frequency response Π_j N_j(iw) at the frequencies ``w`` (rad/s)."""
    s = 1j * np.asarray(w, float)
    out = np.ones_like(s)
    for wj in np.asarray(omega, float):
        out = out * (s * s + 2 * depth * wj * s + wj * wj) / (s * s + 2 * damping * wj * s + wj * wj)
    return out


@dataclass(frozen=True)
class StepFilter:
    """The harmonic filter of one agent's sampled controller (a firmware step), numbers
    compiled in.

    Attributes
    ----------
    q : MX (6K)
        The resonators' state at t_k, the step's input ``wave_filter``.
    tau_hat : MX (3)
        τ̂_w = g K2 Σ_j q_j at t_k, what the command subtracts (N, N, N·m).
    """

    q: ca.MX
    tau_hat: ca.MX
    omega: tuple
    leakage: float

    def next(self, z2, h):
        """The state at t_k + h with the training error ``z2`` held (exact)."""
        return harmonic_step_function(len(self.omega))(self.q, z2, ca.DM(self.omega), self.leakage, h)


def step_filter(scenario) -> StepFilter | None:
    """The ``[wave_filter]`` of a sampled controller step (None when it is off).

    Raises
    ------
    ScenarioError
        For the ``measurement`` and ``training`` variants: a step carries the harmonic one
        only (the measurement notch needs the plant's ν̇, which a controller does not have).
    """
    wf = scenario.wave_filter
    if not scenario.wave_filtered:
        return None
    if wf.variant != "harmonic":
        raise ScenarioError("wave_filter.variant", f"the firmware step carries the harmonic variant "
                            f"only, got {wf.variant!r} (a simulation-only variant)")
    omega = tuple(float(w) for w in wf.frequencies(scenario.waves))
    q = ca.MX.sym("wave_filter", 6 * len(omega))
    tau_hat = harmonic_output_function(len(omega))(q, ca.DM(np.asarray(scenario.gains.K2, float)), wf.gain)
    return StepFilter(q, tau_hat, omega, float(wf.leakage))

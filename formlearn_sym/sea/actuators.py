"""Thrust limits: saturation, rate-limited actuators and anti-windup of the adaptation law (17).

Saturation
----------
Each axis k of the generalized force τ = [X (N), Y (N), N (N·m)] is limited,
|τ_k| ≤ τ_max,k. The **hard** saturation is a clamp,

    sat(τ)_k = min(max(τ_k, −τ_max,k), τ_max,k),

built from ``fmin``/``fmax`` so it generates to C as two comparisons (no branches in the
expression graph; its derivative is 1 inside the limits and 0 outside). The **smooth**
option is

    sat_s(τ)_k = τ_max,k tanh(τ_k / τ_max,k),

with slope 1 at τ = 0, so small commands pass unchanged to first order
(sat_s(τ) = τ − τ³/(3 τ_max²) + …). Its largest deviation from the clamp is at
|τ| = τ_max: τ_max (1 − tanh 1) = 0.2384 τ_max; it never reaches the limit, so every
command loses a little thrust (Δτ ≠ 0 always).

Rate limit
----------
A thruster cannot change its force instantly. The optional actuator model adds **3 states
per agent**, the delivered force τ_act, a first-order lag of time constant T_a (s) whose
rate is clamped to ±ρ_max (N/s, N/s, N·m/s):

    τ̇_act = clamp((sat(τ_cmd) − τ_act) / T_a, −ρ_max, ρ_max),       τ = τ_act.

The command is saturated first, so τ_act, started inside the limits (e.g. at 0), stays
inside them (it moves towards a point of the box). The lag is stiff when T_a is small
(eigenvalue −1/T_a): the BDF path needs its diagonal in the Newton Jacobian.

What saturation does to the adaptation law (17)
----------------------------------------------
With the delivered force τ = τ_cmd + Δτ (Δτ = τ − τ_cmd, the saturation error) the
closed loop of the paper becomes

    ż1 = −K1 z1 + J(ψ) z2,
    M ż2 = −Jᵀ(ψ) z1 − K2 z2 + W̃ᵀS(ν) − ε + Δτ,         W̃ = Ŵ − W*.

Law (17) uses z2 as its training error. While the thrusters saturate, z2 grows because
force is missing, not because Ŵ is wrong, and (17) pushes Ŵᵀ S towards asking for even
more force: the weights wind up and learn "F + Δτ" instead of F. Three standard answers:

* **none** (the paper's law unchanged): acceptable only if saturation is brief; W̄ of
  (24) then contains the saturation episodes.
* **stop adaptation while saturated** (σ-modification only, or Ŵ̇ = 0): a switch in the
  right-hand side (a discontinuity CVODES must locate) and no Lyapunov argument covers
  the switching; not built.
* **auxiliary anti-windup system** (built here, ``anti_windup = true``): the filtered
  effect of Δτ on the errors is computed by a copy of the error dynamics driven by Δτ
  alone (6 states per agent, ξ1, ξ2 ∈ R³, ξ(0) = 0),

      ξ̇1 = −K1 ξ1 + J(ψ) ξ2,
      M ξ̇2 = −Jᵀ(ψ) ξ1 − K2 ξ2 + Δτ,

  and (17) is trained on the compensated error z̄2 = z2 − ξ2 instead of z2. With
  z̄1 = z1 − ξ1 the saturation error cancels exactly:

      ż̄1 = −K1 z̄1 + J z̄2,      M ż̄2 = −Jᵀ z̄1 − K2 z̄2 + W̃ᵀS − ε,

  which is the paper's unsaturated error system, so its Lyapunov function
  V = ½|z̄1|² + ½ z̄2ᵀ M z̄2 + ½ Σ_k W̃_kᵀ Γ⁻¹ W̃_k gives the same V̇ bound and z̄, Ŵ stay
  ultimately bounded whatever Δτ does (given the bound on ε along the flown trajectory,
  which bounded thrust and the plant's damping keep finite). (Using ξ2 alone, without ξ1, leaves the cross term
  z̄1ᵀ J ξ2 in V̇: both states are needed.) The controller (16) itself is unchanged.

What the paper's guarantees no longer cover under saturation: Theorem 2's convergence of
z1, z2 to a small neighbourhood needs the commanded τ to be delivered; with Δτ ≠ 0 the
true errors are z = z̄ + ξ, and ξ, the response of an exponentially stable linear system
to Δτ, vanishes only once saturation stops. Nothing guarantees that it stops: a
reference that needs more thrust than τ_max can be tracked by no controller, and a large
initial error can drive ν out of the lattice, where the approximation bound ε of (15)
fails. The persistent-excitation argument behind deterministic learning (convergence of
Ŵ to W* along the orbit, and so (24) and (27)) holds only after the orbit is tracked
again; W̄ is then valid on the orbit actually flown. Boundedness of Ŵ with the
anti-windup system survives (it needs only V̇ above); with the plain law it does not.
"""

from __future__ import annotations

from typing import Sequence

import casadi as ca
import numpy as np

from ..lower.plant import rotation

__all__ = [
    "SMOOTH_MAX_ERROR",
    "saturate",
    "smooth_saturate",
    "saturation_function",
    "actuator_rate",
    "actuator_function",
    "anti_windup_rates",
    "anti_windup_function",
    "saturation_fraction",
]

#: Largest |sat_s(τ) − sat(τ)| over τ, as a fraction of τ_max: 1 − tanh 1 (at |τ| = τ_max).
SMOOTH_MAX_ERROR = 1.0 - float(np.tanh(1.0))


def saturate(tau, tau_max):
    """Hard saturation sat(τ) = min(max(τ, −τ_max), τ_max), elementwise.

    Parameters
    ----------
    tau : casadi SX/MX/DM (3)
        Commanded generalized force [X (N), Y (N), N (N·m)].
    tau_max : casadi SX/MX/DM (3)
        Per-axis limits (same units), > 0; ``inf`` means no limit on that axis.
    """
    return ca.fmin(ca.fmax(tau, -tau_max), tau_max)


def smooth_saturate(tau, tau_max):
    """Smooth saturation τ_max tanh(τ/τ_max), elementwise; slope 1 at 0.

    An infinite τ_max passes τ unchanged (``if_else`` picks τ, so the ``inf·0`` of the
    unused branch never reaches the result, in CasADi or in the generated C).
    """
    finite = tau_max < ca.inf
    return ca.if_else(finite, tau_max * ca.tanh(tau / tau_max), tau)


def saturation_function(smooth: bool = False, name: str = "saturation") -> ca.Function:
    """The thrust limit as a Function (limits as an input, so one kernel serves any τ_max).

    Parameters
    ----------
    smooth : bool
        False: hard clamp (:func:`saturate`); True: :func:`smooth_saturate`.
    name : str
        Function name (and its C name).

    Returns
    -------
    casadi.Function
        ``saturation(tau_cmd[3], tau_max[3]) -> (tau[3], delta_tau[3])``: the delivered
        force and the saturation error Δτ = τ − τ_cmd (N, N, N·m), the input of the
        anti-windup system.
    """
    tau_cmd = ca.SX.sym("tau_cmd", 3)
    tau_max = ca.SX.sym("tau_max", 3)
    tau = (smooth_saturate if smooth else saturate)(tau_cmd, tau_max)
    return ca.Function(name, [tau_cmd, tau_max], [tau, tau - tau_cmd],
                       ["tau_cmd", "tau_max"], ["tau", "delta_tau"])


def actuator_rate(tau_cmd, tau_act, tau_max, rate_max, time_constant, smooth: bool = False):
    """τ̇_act = clamp((sat(τ_cmd) − τ_act)/T_a, −ρ_max, ρ_max) (module docstring).

    Parameters
    ----------
    tau_cmd, tau_act : (3)
        Commanded and delivered force (N, N, N·m).
    tau_max : (3)
        Magnitude limits (``inf``: none).
    rate_max : (3)
        Rate limits ρ_max (N/s, N/s, N·m/s; ``inf``: none).
    time_constant : scalar
        T_a (s), > 0.
    smooth : bool
        Saturate the command smoothly (:func:`smooth_saturate`) instead of clamping it.
    """
    target = (smooth_saturate if smooth else saturate)(tau_cmd, tau_max)
    return saturate((target - tau_act) / time_constant, rate_max)


def actuator_function(smooth: bool = False, name: str = "actuator") -> ca.Function:
    """The rate-limited actuator lag (3 states per agent) as a Function.

    Parameters
    ----------
    smooth : bool
        How the command is saturated before the lag (clamp or tanh).
    name : str
        Function name.

    Returns
    -------
    casadi.Function
        ``actuator(tau_cmd[3], tau_act[3], tau_max[3], rate_max[3], T_a) ->
        (tau_act_dot[3], delta_tau[3])`` with Δτ = τ_act − τ_cmd (what the thrusters
        fail to deliver, including the lag).
    """
    tau_cmd = ca.SX.sym("tau_cmd", 3)
    tau_act = ca.SX.sym("tau_act", 3)
    tau_max = ca.SX.sym("tau_max", 3)
    rate_max = ca.SX.sym("rate_max", 3)
    T_a = ca.SX.sym("T_a")
    rate = actuator_rate(tau_cmd, tau_act, tau_max, rate_max, T_a, smooth)
    return ca.Function(name, [tau_cmd, tau_act, tau_max, rate_max, T_a], [rate, tau_act - tau_cmd],
                       ["tau_cmd", "tau_act", "tau_max", "rate_max", "T_a"],
                       ["tau_act_dot", "delta_tau"])


def anti_windup_rates(psi, xi1, xi2, delta_tau, M, K1, K2):
    """The auxiliary system's rates (module docstring): (ξ̇1, ξ̇2).

    ξ̇1 = −K1 ξ1 + J(ψ) ξ2 and ξ̇2 = M⁻¹(−Jᵀ(ψ) ξ1 − K2 ξ2 + Δτ). A symbolic M is solved,
    not inverted (``solve``), so it can be an input; a numeric one is inverted once.
    """
    J = rotation(psi)
    xi1_dot = -ca.mtimes(K1, xi1) + ca.mtimes(J, xi2)
    rhs = -ca.mtimes(J.T, xi1) - ca.mtimes(K2, xi2) + delta_tau
    if isinstance(M, (ca.DM, np.ndarray)):  # a known M (the firmware): its inverse, no solver
        # node (an MX linear solve cannot be expanded to the firmware's scalar code)
        return xi1_dot, ca.mtimes(ca.DM(np.linalg.inv(np.asarray(M, float))), rhs)
    return xi1_dot, ca.solve(M, rhs)


def anti_windup_function(name: str = "anti_windup") -> ca.Function:
    """The anti-windup auxiliary system (6 states per agent) as a Function.

    Returns
    -------
    casadi.Function
        ``anti_windup(psi, xi1[3], xi2[3], delta_tau[3], z2[3], M[3×3], K1[3×3], K2[3×3])
        -> (xi1_dot[3], xi2_dot[3], z2_bar[3])``. ξ1 has the unit of z1 (m, m, rad), ξ2
        that of z2 (m/s, m/s, rad/s); ``z2_bar`` = z2 − ξ2 is the training error to feed
        to (17) in place of z2.
    """
    psi = ca.SX.sym("psi")
    xi1, xi2 = ca.SX.sym("xi1", 3), ca.SX.sym("xi2", 3)
    dtau, z2 = ca.SX.sym("delta_tau", 3), ca.SX.sym("z2", 3)
    M, K1, K2 = ca.SX.sym("M", 3, 3), ca.SX.sym("K1", 3, 3), ca.SX.sym("K2", 3, 3)
    xi1_dot, xi2_dot = anti_windup_rates(psi, xi1, xi2, dtau, M, K1, K2)
    return ca.Function(name, [psi, xi1, xi2, dtau, z2, M, K1, K2], [xi1_dot, xi2_dot, z2 - xi2],
                       ["psi", "xi1", "xi2", "delta_tau", "z2", "M", "K1", "K2"],
                       ["xi1_dot", "xi2_dot", "z2_bar"])


def saturation_fraction(tau: np.ndarray, tau_max: np.ndarray | Sequence[float],
                        tol: float = 1e-9) -> np.ndarray:
    """Fraction of the samples in which each agent's axis sits at its limit.

    On a uniform output grid (the simulation's) this is the fraction of time saturated.

    Parameters
    ----------
    tau : (n_samples, N, 3) array
        Delivered force per sample, agent and axis (the layout of
        ``SimulationResult.tau``).
    tau_max : (3,) or (N, 3) array
        Limits; ``inf`` (no limit) gives fraction 0.
    tol : float
        A sample counts as saturated when |τ| ≥ τ_max − tol (same unit as τ; the clamp
        returns τ_max exactly, so 1e-9 only absorbs round-off).

    Returns
    -------
    (N, 3) array
        Values in [0, 1]; all zero for an empty record.
    """
    t = np.abs(np.asarray(tau, float))
    if t.ndim != 3 or t.shape[2] != 3:
        raise ValueError(f"tau must be (n_samples, N, 3), got shape {t.shape}")
    lim = np.broadcast_to(np.asarray(tau_max, float), t.shape[1:])
    if t.shape[0] == 0:
        return np.zeros(t.shape[1:])
    return np.mean(t >= lim[None] - tol, axis=0)

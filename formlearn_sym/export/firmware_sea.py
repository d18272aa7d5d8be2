"""The firmware step's parts beyond the paper: thrust limits, anti-windup, the wave filter.

:func:`~formlearn_sym.export.firmware.firmware_step_function` composes them around the
paper's (16)/(27) and (17): the command as the thrusters deliver it
(:func:`saturated_command`), the anti-windup auxiliary system as a state of the step
(:func:`anti_windup_step`) and the harmonic wave filter's resonators
(:func:`formlearn_sym.sea.wave_filter.step_filter`). Each is absent (no node, the
generated C unchanged) when its option is off.
"""

from __future__ import annotations

import casadi as ca
import numpy as np

from ..scenario import Scenario
from ..sea.actuators import anti_windup_rates, saturation_function

__all__ = ["saturated_command", "anti_windup_inputs", "anti_windup_step", "rk4"]


def saturated_command(scenario: Scenario, agent_id: int, tau):
    """τ as the thrusters deliver it: sat(τ) with the agent's limits compiled in.

    The same Function as the network's clamp
    (:func:`formlearn_sym.sea.actuators.saturation_function`), so the generated C holds
    ``fmin``/``fmax`` (``tanh`` with ``actuators.smooth``). Without finite limits ``tau``
    is returned as it is: no node, the generated code unchanged. The adaptation update
    keeps the controller's z2 (no anti-windup).
    """
    if not scenario.thrust_limited:
        return tau
    k = [a.id for a in scenario.agents].index(agent_id)
    sat = saturation_function(scenario.actuators.smooth)
    return sat(tau, ca.DM(scenario.thrust_limits()[k]))[0]


def anti_windup_inputs(scenario: Scenario, mode: str):
    """The learning step's extra inputs with ``actuators.anti_windup``: ([("xi", ξ)] and,
    with rate limits, ("tau_applied", τ), ξ), or ([], None) without."""
    if mode != "learning" or not scenario.actuators.anti_windup:
        return [], None
    xi = ca.MX.sym("xi", 6)
    extra = [("xi", xi)]
    if scenario.rate_limited:  # the lagged thrusters' output is measured, not modelled
        extra.append(("tau_applied", ca.MX.sym("tau_applied", 3)))
    return extra, xi


def anti_windup_step(M, K1, K2, psi, xi, delta_tau, h):
    """The anti-windup auxiliary system over one period: RK4 with ψ and Δτ held.

    Parameters
    ----------
    M, K1, K2 : (3, 3) array_like
        The agent's mass matrix and the gains (compiled in as constants).
    psi : MX
        Measured heading at t_k (rad).
    xi : MX (6)
        [ξ1; ξ2] at t_k (m, m, rad; m/s, m/s, rad/s).
    delta_tau : MX (3)
        τ_delivered − τ_cmd at t_k (N, N, N·m), held over the period.
    h : MX
        Sample period (s).

    Returns
    -------
    MX (6)
        [ξ1; ξ2] at t_k + h. The system is linear with the error loops' rates (down to
        about −114 1/s on ``scaled``): RK4 is stable for h·|λ| < 2.78, h < 24 ms there.
    """
    M, K1, K2 = (ca.DM(np.asarray(m, float)) for m in (M, K1, K2))

    def rate(x):
        x1, x2 = anti_windup_rates(psi, x[0:3], x[3:6], delta_tau, M, K1, K2)
        return ca.vertcat(x1, x2)

    return rk4(rate, xi, h)


def rk4(rate, x, h):
    """One classical RK4 step of x' = rate(x) (autonomous over the step) from x with step h."""
    k1 = rate(x)
    k2 = rate(x + h / 2 * k1)
    k3 = rate(x + h / 2 * k2)
    k4 = rate(x + h * k3)
    return x + h / 6 * (k1 + 2 * k2 + 2 * k3 + k4)

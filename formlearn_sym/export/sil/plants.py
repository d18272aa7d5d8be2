"""The SIL's world: each agent's plant over one sample period, and the navigation output.

Each plant is its own CVODES integrator over [t_k, t_k + h) with τ_k held: plant (1) of the
paper, in the scenario's current and waves when they are on (the same seeded realisations
as the network, at t_abs = t_k + t), with the thrusters' rate-limited lag as three more
states when ``actuators.rate_max`` is set. The firmware reads the navigation output, the
true state plus the network's own noise realisation held at ``navigation.rate_hz``; the
plants stay true.
"""

from __future__ import annotations

from typing import Callable

import casadi as ca
import numpy as np

from ...lower.plant import plant_function
from ...network.kernels import current_horizon
from ...scenario import Scenario
from ...sea.actuators import actuator_function
from ...sea.current import current_signal, plant_with_current_function
from ...sea.navigation import noise_table
from ...sea.waves import wave_train

__all__ = ["plant_integrator", "plant_params", "navigation_noise"]


def plant_integrator(agent, h: float, rtol: float, atol: float,
                     scenario: Scenario | None = None) -> ca.Function:
    """CVODES over one period h of ``agent``'s plant, τ held.

    Parameters
    ----------
    agent : Agent
        The scenario's agent (its M, damping and Δ).
    h : float
        Sample period.
    rtol, atol : float
        CVODES tolerances.
    scenario : Scenario, optional
        With a current, waves or rate-limited thrusters, the plant at sea
        (p = [τ, t_k], see :func:`plant_params`); otherwise, or without it, plant (1)
        with p = τ.

    Returns
    -------
    casadi.Function
        ``plant_sil_<id>(x0, p) -> xf`` with x = [η, ν] (and τ_act with rate limits).
    """
    if scenario is not None and (scenario.time_varying or scenario.rate_limited):
        return _sea_plant_integrator(scenario, agent, h, rtol, atol)
    f = plant_function(agent)
    x = ca.SX.sym("x", 6)
    tau = ca.SX.sym("tau", 3)
    ed, nd = f(x[0:3], x[3:6], tau)
    return ca.integrator(f"plant_sil_{agent.id}", "cvodes",
                         {"x": x, "p": tau, "ode": ca.vertcat(ed, nd)}, 0.0, h,
                         {"reltol": rtol, "abstol": atol})


def _sea_plant_integrator(scenario: Scenario, agent, h: float, rtol: float, atol: float) -> ca.Function:
    """The plant in the scenario's current and waves over one period, τ held:
    ``p = [τ (3); t_k]``, the same seeded realisations as the network
    (:func:`~formlearn_sym.network.kernels.kernel_functions`), at t_abs = t_k + t. With
    rate-limited thrusters (``actuators.rate_max``) the state is [η, ν, τ_act] and τ is
    the command driving the actuator lag (:func:`~formlearn_sym.sea.actuators.actuator_function`),
    as in the network."""
    lag = scenario.rate_limited
    x = ca.MX.sym("x", 9 if lag else 6)
    p = ca.MX.sym("p", 4)
    t = ca.MX.sym("t")
    t_abs = p[3] + t
    tau = p[0:3]
    act_dot = []
    if lag:
        k = [a.id for a in scenario.agents].index(agent.id)
        rate, _ = actuator_function(scenario.actuators.smooth)(
            tau, x[6:9], ca.DM(scenario.thrust_limits()[k]),
            ca.DM(np.asarray(scenario.actuators.rate_max, float)), scenario.actuators.time_constant_s)
        act_dot, tau = [rate], x[6:9]
    if scenario.waves.enabled:
        tau = tau + wave_train(scenario.waves).function()(t_abs)
    if scenario.current.enabled:
        v_c, v_c_dot = current_signal(scenario.current, current_horizon(scenario)).function()(t_abs)
        ed, nd, _, _ = plant_with_current_function(agent)(x[0:3], x[3:6], tau, v_c, v_c_dot)
    else:
        ed, nd = plant_function(agent)(x[0:3], x[3:6], tau)
    return ca.integrator(f"plant_sil_{agent.id}", "cvodes",
                         {"x": x, "p": p, "t": t, "ode": ca.vertcat(ed, nd, *act_dot)}, 0.0, h,
                         {"reltol": rtol, "abstol": atol})


def plant_params(scenario: Scenario, tau: np.ndarray, t: float) -> np.ndarray:
    """The plant integrator's p over [t, t + h): τ, and t itself in a current or waves
    (or with the actuator lag, whose integrator is the sea's)."""
    return np.r_[tau, t] if (scenario.time_varying or scenario.rate_limited) else tau


def navigation_noise(scenario: Scenario, duration: float) -> Callable[[float], dict] | None:
    """The measurement noise of the run (the network's realisation) or None: a function
    ``n(t) -> {agent id: (6,)}`` held at ``navigation.rate_hz``."""
    if not scenario.navigation.enabled:
        return None
    ids = [a.id for a in scenario.agents]
    # prefix-consistent streams: the same samples as the network's table (Network.noise_at)
    tab = noise_table(scenario.navigation, ids, max(2.0 * duration, 100.0))
    return lambda t: dict(zip(ids, tab.at(t)[0]))

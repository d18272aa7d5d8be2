"""The CasADi pieces of the low-rank integrator: everything but the weights.

The explicit loop (``lowrank.c`` of this package) never forms Ŵ̇ or ŴᵀS from the
weight matrix of a stage; it needs from the physics only

``lr_axes(xr) -> (E)``
    the per-axis Gaussian factors e_k(ν_k) of every agent (the separable form of eq. 15),
    one column of n_1 + n_2 + n_3 values per agent;
``lr_rest(xr, WS) -> (xr_dot, z2)``
    the derivative of the non-weight states (observers (3)(4), controllers (16), plants
    (1), leader) given each agent's network output ŴᵀS (3×N), and z2 (10) for the
    adaptation law (17).

``xr`` is the state after the weights (``x[n_weights:]``, 246 values on ``scaled``). Both
are composed from the same per-agent kernels and graph helpers as the network's
right-hand side (:func:`~formlearn_sym.network.lower_graph` with its ŴᵀS node replaced by
an input), so they stay the physics of the project, generated to C by CasADi.
"""

from __future__ import annotations

import casadi as ca
import numpy as np

from ..lower.rbf import rbf_axis_factors
from ..network import AGENT_BLOCK, Network, lower_graph, observer_graph

__all__ = ["axes_function", "rest_function", "lowrank_kernels"]


def axes_function(network: Network, name: str = "lr_axes") -> ca.Function:
    """``lr_axes(xr) -> (E)``: Gaussian axis factors of every agent, (n1+n2+n3)×N."""
    sc = network.scenario
    N = sc.n_agents
    Z = ca.SX.sym("Z", 3)
    axis = ca.Function("rbf_axes", [Z], [ca.vertcat(*rbf_axis_factors(sc.lattice, Z))],
                       ["Z"], ["E"])
    xr = ca.MX.sym("xr", network.layout.size - network.layout.n_weights)
    nu = ca.reshape(xr[: N * AGENT_BLOCK], AGENT_BLOCK, N)[3:6, :]
    return ca.Function(name, [xr], [axis.map(N)(nu)], ["xr"], ["E"])


def rest_function(network: Network, name: str = "lr_rest") -> ca.Function:
    """``lr_rest(xr, WS) -> (xr_dot, z2)``: the non-weight derivative given ŴᵀS.

    In oracle mode the true F replaces ŴᵀS inside, and ``WS`` is unused.
    """
    sc, lay = network.scenario, network.layout
    N, nn = sc.n_agents, sc.lattice.size
    xr = ca.MX.sym("xr", lay.size - lay.n_weights)
    WS = ca.MX.sym("WS", 3, N)
    agents = ca.reshape(xr[: N * AGENT_BLOCK], AGENT_BLOCK, N)
    eta, nu, chi_hat, A_vec = agents[0:3, :], agents[3:6, :], agents[6:12, :], agents[12:48, :]
    chi0 = xr[N * AGENT_BLOCK:]
    kern = network.kernels
    chi_hat_dot, A_hat_dot, chi_hat_ddot = observer_graph(sc, kern, chi_hat, A_vec, chi0)
    W = None if network.mode == "oracle" else ca.MX.sym("W", nn, 3 * N)
    low = lower_graph(sc, kern, eta, nu, W, chi_hat[0:3, :], chi_hat_dot[0:3, :],
                      chi_hat_ddot[0:3, :])
    agent_dot = ca.vertcat(low["eta_dot"], low["nu_dot"], chi_hat_dot,
                           ca.reshape(A_hat_dot, 36, N))
    outs = [ca.vertcat(ca.vec(agent_dot), ca.mtimes(ca.DM(np.asarray(sc.leader.A0, float)), chi0)),
            low["z2"]]
    if W is not None:
        # the network output enters the controller only through this node: make it an input
        outs = ca.graph_substitute(outs, [low["WS"]], [WS])
    return ca.Function(name, [xr, WS], outs, ["xr", "WS"], ["xr_dot", "z2"])


def lowrank_kernels(network: Network) -> list[ca.Function]:
    """[``lr_axes``, ``lr_rest``] of ``network`` (what the library is generated from)."""
    return [axes_function(network), rest_function(network)]

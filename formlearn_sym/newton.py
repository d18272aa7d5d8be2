"""The Newton-matrix Jacobian of the network for CVODES BDF.

A BDF step solves (I − hγ J) δ = r. The exact J of the learning network is expensive
(every weight couples to its agent's ν̇: 1,126 colours of AD sweeps per set-up,
docs/speed.md) but most of it does not matter for the Newton iteration. This module
builds the part that does, from the same kernels and graph helpers as the right-hand
side:

* the **observer block** ∂(χ̂̇, Â̇, χ̇0)/∂(χ̂, Â, χ0) of all agents, exact (the upper
  layer is autonomous);
* the **lower-layer block** of each agent, ∂(η̇_i, ν̇_i)/∂(η_i, ν_i), exact, including
  Ŵ_iᵀ ∂S/∂ν (the stiff part: K2 = 50 against the yaw inertia, and the network's
  gradient);
* the **observer → lower coupling** ∂(η̇_i, ν̇_i)/∂(observer states), by the chain rule
  through the references (η̂_0^i, its first and second derivatives) that the controller
  reads: it is large (the controller differentiates the observer output, times K2) and
  the Newton iteration does not converge without it (measured: 14.6 k convergence
  failures per 100 s);
* the **weights** only through their diagonal −Γσ.

Dropped, and why it is safe: ∂ν̇_i/∂Ŵ_i = M⁻¹S and ∂Ŵ̇_i/∂(η_i, ν_i, observer). Their
loop gain in a Newton step is about h²Γ‖S‖²/m ≪ 1; with them dropped CVODES reports no
Newton convergence failure (docs/speed.md). J is only the Newton matrix: the error test
and the solution use the exact right-hand side, so the approximation changes the cost of
a step, never its accuracy.

With weights first, the matrix is block diagonal after the weights, so its sparse LU is
cheap (3,078 nonzeros besides the 7,680 of the weights' diagonal on `scaled`).
"""

from __future__ import annotations

import casadi as ca
import numpy as np

from .network import AGENT_BLOCK, Network, lower_graph, observer_graph

__all__ = ["newton_jacobian", "newton_jacobian_function", "newton_sparsity",
           "external_jacobian_function", "rhs_with_newton_jacobian"]


def _index_sets(network: Network) -> tuple[list[int], list[int]]:
    """(lower, observer) state indices in x: per agent [η, ν] and [χ̂, vec Â], then χ0."""
    lay = network.layout
    lower, obs = [], []
    for i in range(1, network.scenario.n_agents + 1):
        a = lay.agent(i).start
        lower += list(range(a, a + 6))
        obs += list(range(a + 6, a + AGENT_BLOCK))
    obs += list(range(lay.leader.start, lay.leader.stop))
    return lower, obs


def _selector(n: int, idx: list[int]) -> ca.DM:
    """n×len(idx) 0/1 matrix with column k picking state idx[k]."""
    return ca.DM(ca.Sparsity.triplet(n, len(idx), idx, list(range(len(idx)))), 1.0)


def _observer_jacobian(network: Network) -> ca.Function:
    """``observer_jac(obs) -> (J_oo, J_ro, refs)`` on the stacked observer states; cached.

    ``obs`` = [χ̂_i, vec Â_i for every agent, χ0]; J_oo = ∂(obs)˙/∂obs; ``refs`` = per agent
    [η̂_0^i, η̂̇_0^i, η̂̈_0^i] (9 each) and J_ro = ∂refs/∂obs. The upper layer is small and
    polynomial, so it is expanded to SX.
    """
    if "_observer_jac" in network.__dict__:
        return network.__dict__["_observer_jac"]
    sc = network.scenario
    N = sc.n_agents
    O = ca.MX.sym("obs", 42, N)
    c0 = ca.MX.sym("chi0", 6)
    chi_dot, A_dot, chi_ddot = observer_graph(sc, network.kernels, O[0:6, :], O[6:42, :], c0)
    o_vec = ca.vertcat(ca.vec(O), c0)
    o_dot = ca.vertcat(ca.vec(ca.vertcat(chi_dot, ca.reshape(A_dot, 36, N))),
                       ca.mtimes(ca.DM(np.asarray(sc.leader.A0, float)), c0))
    refs = ca.vec(ca.vertcat(O[0:3, :], chi_dot[0:3, :], chi_ddot[0:3, :]))
    f = ca.Function("observer_jac", [o_vec],
                    [ca.jacobian(o_dot, o_vec), ca.jacobian(refs, o_vec), refs],
                    ["obs"], ["J_oo", "J_ro", "refs"]).expand()
    network.__dict__["_observer_jac"] = f
    return f


def newton_jacobian(network: Network, x, p):
    """The Newton-matrix Jacobian of the module docstring at state ``x``, params ``p`` (MX).

    Parameters
    ----------
    network : Network
        From :func:`~formlearn_sym.network.build_network`.
    x, p : MX
        State (n) and parameters (n_params) of ``network.rhs``.

    Returns
    -------
    MX (n×n), sparse, with the pattern :func:`newton_sparsity`
    """
    sc, lay = network.scenario, network.layout
    N, nn = sc.n_agents, sc.lattice.size
    nw = lay.n_weights
    lower_idx, obs_idx = _index_sets(network)

    J_oo, J_ro, refs_now = _observer_jacobian(network)(x[obs_idx])

    # lower layer with the references as free symbols; its Jacobian is block diagonal
    # over agents (6×6 and 6×9 blocks), so AD needs 15 sweeps whatever N is
    L = ca.MX.sym("lower", 6, N)
    R = ca.MX.sym("refs", 9, N)
    if network.mode == "learning":
        W = ca.reshape(x[:nw], nn, 3 * N)
    elif network.mode == "experience":
        W = ca.reshape(p, nn, 3 * N)
    else:
        W = None
    Wsym = None if W is None else ca.MX.sym("W", W.sparsity())
    low = lower_graph(sc, network.kernels, L[0:3, :], L[3:6, :], Wsym,
                      R[0:3, :], R[3:6, :], R[6:9, :])
    l_dot = ca.vec(ca.vertcat(low["eta_dot"], low["nu_dot"]))
    ins = [ca.vec(L), ca.vec(R)] + ([] if Wsym is None else [Wsym])
    low_jac = ca.Function("lower_jac", ins,
                          [ca.jacobian(l_dot, ins[0]), ca.jacobian(l_dot, ins[1])],
                          ["lower", "refs"] + ([] if Wsym is None else ["W"]),
                          ["J_ll", "J_lr"])
    J_ll, J_lr = low_jac(x[lower_idx], refs_now, *([] if W is None else [W]))

    # the non-weight states are contiguous at the end of x: assemble their block with
    # small selectors, then put the weights' diagonal in front
    m = lay.size - nw
    P_l = _selector(m, [k - nw for k in lower_idx])
    P_o = _selector(m, [k - nw for k in obs_idx])
    J_rest = (ca.mtimes([P_l, J_ll, P_l.T]) + ca.mtimes([P_l, ca.mtimes(J_lr, J_ro), P_o.T])
              + ca.mtimes([P_o, J_oo, P_o.T]))
    J_rest = ca.project(J_rest, _rest_sparsity(network))
    if not nw:
        return J_rest
    g = sc.gains
    return ca.diagcat(ca.MX(ca.DM(ca.Sparsity.diag(nw), -g.Gamma * g.sigma)), J_rest)


def newton_sparsity(network: Network) -> ca.Sparsity:
    """Structural pattern of :func:`newton_jacobian` (it includes the full diagonal)."""
    nw = network.layout.n_weights
    rest = _rest_sparsity(network)
    return ca.diagcat(ca.Sparsity.diag(nw), rest) if nw else rest


def _rest_sparsity(network: Network) -> ca.Sparsity:
    """Pattern of the non-weight block (x[n_weights:]), with its full diagonal; cached."""
    if "_newton_sparsity" in network.__dict__:
        return network.__dict__["_newton_sparsity"]
    lay = network.layout
    N, nw = network.scenario.n_agents, lay.n_weights
    m = lay.size - nw
    lower_idx, obs_idx = _index_sets(network)
    lower_idx = [k - nw for k in lower_idx]
    obs_idx = [k - nw for k in obs_idx]
    obs_jac = _observer_jacobian(network)
    rows, cols = list(range(m)), list(range(m))
    r, c = obs_jac.sparsity_out("J_oo").get_triplet()
    rows += [obs_idx[k] for k in r]
    cols += [obs_idx[k] for k in c]
    r, c = obs_jac.sparsity_out("J_ro").get_triplet()
    for i in range(N):
        li = lower_idx[6 * i: 6 * i + 6]
        # each agent's lower rows see all of its own lower states ...
        rows += [a for a in li for _ in li]
        cols += [b for _ in li for b in li]
        # ... and every observer state its references depend on
        deps = sorted({obs_idx[cc] for rr, cc in zip(r, c) if 9 * i <= rr < 9 * i + 9})
        rows += [a for a in li for _ in deps]
        cols += [b for _ in li for b in deps]
    sp = ca.Sparsity.triplet(m, m, rows, cols)
    network.__dict__["_newton_sparsity"] = sp
    return sp


def newton_jacobian_function(network: Network, name: str = "newton_jacobian") -> ca.Function:
    """``newton_jacobian(x, p) -> (J)`` as a named casadi.Function (see :func:`newton_jacobian`)."""
    x = ca.MX.sym("x", network.layout.size)
    p = ca.MX.sym("p", network.n_params)
    return ca.Function(name, [x, p], [newton_jacobian(network, x, p)], ["x", "p"], ["J"])


def external_jacobian_function(network: Network) -> ca.Function:
    """:func:`newton_jacobian` in CasADi's Jacobian convention for ``network_rhs(x, p)``.

    ``jac_network_rhs(x, p, out_x_dot) -> (jac_x_dot_x, jac_x_dot_p)``: the symbol a
    ``casadi.external`` library exports, and the ``custom_jacobian`` of
    :func:`rhs_with_newton_jacobian`. ∂/∂p is returned empty (CVODES does not use it).
    """
    n, npar = network.layout.size, network.n_params
    x = ca.MX.sym("x", n)
    p = ca.MX.sym("p", npar)
    return ca.Function("jac_network_rhs", [x, p, ca.MX.sym("out_x_dot", n)],
                       [newton_jacobian(network, x, p), ca.MX(n, npar)],
                       ["x", "p", "out_x_dot"], ["jac_x_dot_x", "jac_x_dot_p"])


def rhs_with_newton_jacobian(network: Network) -> ca.Function:
    """``network.rhs`` whose Jacobian (for CasADi and CVODES) is :func:`newton_jacobian`.

    For the virtual-machine path. Without it CasADi would build the exact Jacobian
    (1,126 colours of AD sweeps; seconds at integrator creation, and a set-up every few
    BDF steps). Cached on the network.
    """
    if "_rhs_newton" in network.__dict__:
        return network.__dict__["_rhs_newton"]
    x = ca.MX.sym("x", network.layout.size)
    p = ca.MX.sym("p", network.n_params)
    f = ca.Function("network_rhs", [x, p], [network.rhs(x, p)], ["x", "p"], ["x_dot"],
                    {"custom_jacobian": external_jacobian_function(network), "jac_penalty": 0})
    network.__dict__["_rhs_newton"] = f
    return f

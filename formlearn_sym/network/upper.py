"""The upper layer of all agents as one block: the DA observers (3)(4) and the leader (2).

The network's right-hand side calls :func:`upper_function`'s Function; the Newton
Jacobian of :mod:`formlearn_sym.solver.newton` differentiates the same Function. Messages
are formed from estimates only (Remark 5). The observer's χ̂̇ does not depend on the
neighbours' derivative block, so a first pass forms the messages and a second pass, with
them summed, gives χ̂̈ (no algebraic loop).
"""

from __future__ import annotations

import casadi as ca

from ..scenario import Scenario
from ..upper.graph import Digraph
from ..upper.observer import leader_message
from .layout import ParamLayout
from .links import LinkStructure
from .params import mat, number_dm

__all__ = ["observer_graph", "sampled_observer_graph", "upper_function"]


def _gains(num: dict, N: int) -> tuple:
    """β1, β2 as rows for the mapped observer kernel."""
    return ca.repmat(num["beta"][0], 1, N), ca.repmat(num["beta"][1], 1, N)


def observer_graph(scenario: Scenario, kern: dict[str, ca.Function], chi_hat, A_vec, chi0,
                   num: dict | None = None):
    """The upper layer (3)(4) of all agents with ideal links, as an MX graph.

    Parameters
    ----------
    scenario : Scenario
    kern : dict
        Kernels of :func:`~formlearn_sym.network.kernels.kernel_functions`.
    chi_hat : MX (6×N)
        χ̂_0^i, one column per agent.
    A_vec : MX (36×N)
        vec Â_0^i (column-major), one column per agent.
    chi0 : MX (6)
        The leader's state.
    num : dict, optional
        The number blocks of p (``beta``, ``A0``; :mod:`~formlearn_sym.network.params`);
        default: the scenario's own numbers as constants.

    Returns
    -------
    chi_hat_dot (6×N), A_hat_dot (6×6N, [Â̇_1 | … | Â̇_N]), chi_hat_ddot (6×N), msgs (48×N)
    """
    N = scenario.n_agents
    num = number_dm(scenario) if num is None else num
    graph = Digraph(N, scenario.edges)
    A_hat = ca.reshape(A_vec, 6, 6 * N)  # [Â_1 | … | Â_N]
    obs = kern["observer"].map(N)
    b1, b2 = _gains(num, N)
    adj = ca.sparsify(ca.DM(graph.adjacency[1:, :]))
    deg = ca.DM(graph.adjacency[1:, :].sum(axis=1)).T  # 1×N
    m0 = leader_message(mat(num["A0"], 6), chi0)
    base_msgs = ca.vertcat(chi_hat, A_vec, ca.MX.zeros(6, N))
    nbr_partial = ca.mtimes(ca.horzcat(m0, base_msgs), adj.T)
    chi_hat_dot, A_hat_dot, _, msgs = obs(chi_hat, A_hat, nbr_partial, deg, b1, b2)
    nbr_full = ca.mtimes(ca.horzcat(m0, msgs), adj.T)
    _, _, chi_hat_ddot, _ = obs(chi_hat, A_hat, nbr_full, deg, b1, b2)
    return chi_hat_dot, A_hat_dot, chi_hat_ddot, msgs


def sampled_observer_graph(scenario: Scenario, kern: dict[str, ca.Function], chi_hat, A_vec, chi0,
                           num: dict, links, weights, sampled, held):
    """The upper layer (3)(4) with sampled links and switching weights.

    As :func:`observer_graph`, but receiver i sums Σ_j a_ij(t) m̃_ij over ``links``: m̃_ij is
    the **held** message (a parameter, the last one received) for a sampled link and the live
    message of j for a continuous one (the leader by default); a_ij(t) are inputs, so a
    switching topology is a change of parameters. Between deliveries ∂χ̂̇_i/∂χ̂_j = 0 for a
    sampled link j → i: its neighbour is a constant.

    Parameters
    ----------
    scenario, kern, chi_hat, A_vec, chi0, num
        As in :func:`observer_graph`.
    links : sequence of (j, i)
        Every link that can exist (``[graph]``), in a fixed order.
    weights : MX (len(links))
        a_ij(t) of each link (0 while it is down).
    sampled : sequence of int
        Indices into ``links`` of the sampled links, in the column order of ``held``.
    held : MX (48×len(sampled))
        The held message of each sampled link.

    Returns
    -------
    chi_hat_dot (6×N), A_hat_dot (6×6N), chi_hat_ddot (6×N), msgs (48×N: each agent's
    broadcast [χ̂, vec Â, χ̂̇], what a send puts on the wire)
    """
    N = scenario.n_agents
    A_hat = ca.reshape(A_vec, 6, 6 * N)
    obs = kern["observer"].map(N)
    b1, b2 = _gains(num, N)
    m0 = leader_message(mat(num["A0"], 6), chi0)
    col = {e: k for k, e in enumerate(sampled)}

    def sums(msgs):
        cols = []
        for i in range(1, N + 1):
            terms = [weights[e] * (held[:, col[e]] if e in col else (m0 if j == 0 else msgs[:, j - 1]))
                     for e, (j, r) in enumerate(links) if r == i]
            cols.append(sum(terms[1:], terms[0]) if terms else ca.MX.zeros(48, 1))
        return ca.horzcat(*cols)

    deg = ca.horzcat(*[sum((weights[e] for e, (_, r) in enumerate(links) if r == i), ca.MX(0))
                       for i in range(1, N + 1)])
    base_msgs = ca.vertcat(chi_hat, A_vec, ca.MX.zeros(6, N))
    chi_hat_dot, A_hat_dot, _, msgs = obs(chi_hat, A_hat, sums(base_msgs), deg, b1, b2)
    _, _, chi_hat_ddot, _ = obs(chi_hat, A_hat, sums(msgs), deg, b1, b2)
    return chi_hat_dot, A_hat_dot, chi_hat_ddot, msgs


def _propagated(held, y, n_links: int):
    """The held messages with their χ̂, χ̂̇ blocks replaced by the hold states y, and ẏ."""
    Y = ca.reshape(y, 12, n_links)
    H = ca.vertcat(Y[0:6, :], held[6:42, :], Y[6:12, :])
    parts = []
    for k in range(n_links):
        A = ca.reshape(H[6:42, k], 6, 6)
        parts += [ca.mtimes(A, Y[0:6, k]), ca.mtimes(A, Y[6:12, k])]
    return H, ca.vertcat(*parts)


def upper_function(scenario: Scenario, kern: dict[str, ca.Function], params: ParamLayout,
                   links: LinkStructure | None = None) -> ca.Function:
    """The upper layer (3)(4) and the leader (2) as one Function, the block the network calls.

    ``network_upper(obs[42×N], chi0[6], hold[n_hold], pn) -> (obs_dot[42×N], chi0_dot[6],
    refs[9×N], msgs[48×N], hold_dot[n_hold])``: ``obs`` holds per agent [χ̂_0^i, vec Â_0^i];
    ``refs`` per agent the references the controller reads, [η̂_0^i, η̂̇_0^i, η̂̈_0^i];
    ``msgs`` every agent's broadcast; ``pn`` is p without W̄ (its number and held blocks,
    ``params.rest``). ``hold`` (the propagating hold's states) is empty unless ``links``
    say so.
    """
    N = scenario.n_agents
    rest = params.rest
    O = ca.MX.sym("obs", 42, N)
    c0 = ca.MX.sym("chi0", 6)
    n_hold = links.n_hold if links is not None else 0
    y = ca.MX.sym("hold", n_hold)
    pn = ca.MX.sym("pn", rest.size)
    num = rest.split(pn)
    y_dot = ca.MX(0, 1)
    if links is None:
        chi_dot, A_dot, chi_ddot, msgs = observer_graph(scenario, kern, O[0:6, :], O[6:42, :], c0, num)
    else:
        L = len(links.sampled)
        H = ca.reshape(num["held"], 48, L) if L else ca.MX(48, 0)
        if n_hold:
            H, y_dot = _propagated(H, y, L)
        chi_dot, A_dot, chi_ddot, msgs = sampled_observer_graph(
            scenario, kern, O[0:6, :], O[6:42, :], c0, num, links.links, num["a"], links.sampled, H)
    obs_dot = ca.vertcat(chi_dot, ca.reshape(A_dot, 36, N))
    refs = ca.vertcat(O[0:3, :], chi_dot[0:3, :], chi_ddot[0:3, :])
    chi0_dot = ca.mtimes(mat(num["A0"], 6), c0)
    return ca.Function("network_upper", [O, c0, y, pn], [obs_dot, chi0_dot, refs, msgs, y_dot],
                       ["obs", "chi0", "hold", "pn"],
                       ["obs_dot", "chi0_dot", "refs", "msgs", "hold_dot"])

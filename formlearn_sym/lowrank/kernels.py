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

``xr`` is the state after the weights (``x[n_weights:]``, 246 values on ``scaled``).
``lr_rest`` is composed from the same per-agent kernels and graph helpers as the network's
right-hand side (:func:`~formlearn_sym.network.lower_graph` with its ŴᵀS node replaced by
an input), so it stays the physics of the project, generated to C by CasADi. ``lr_axes``
computes the network's Gaussian factors (:func:`~formlearn_sym.lower.rbf.rbf_axis_factors`)
with two exponentials per axis instead of one per node, by a recurrence on the uniform
lattice (:func:`_axis_recurrence`; round-off ≤ ~100 ulp of the largest factor, measured
≤ 17), and takes the direct formula wherever the recurrence could underflow.
"""

from __future__ import annotations

import casadi as ca
import numpy as np

from ..lower.rbf import rbf_axis_factors
from ..network import AGENT_BLOCK, Network, lower_graph, observer_graph

__all__ = ["axes_function", "rest_function", "lowrank_kernels"]


#: the recurrence runs only where every |d_k| = |Z − c_k|/γ of the axis is at most this:
#: exp(−25²) ≈ 1e-272 and every intermediate stays a normal number (no underflow to 0
#: of a factor whose neighbours are not negligible, no overflow of a ratio)
RECURRENCE_MAX_D = 25.0
#: ... and only on axes whose spacing is at most this many widths (beyond it neighbouring
#: Gaussians do not overlap, and the ratios would leave the safe range)
RECURRENCE_MAX_SPACING = 5.0


def _axis_recurrence(c: np.ndarray, width: float, z):
    """exp(−((z − c_k)/γ)²) for the uniform nodes c_k by recurrence from the middle node.

    With d_k = (z − c_k)/γ and δ = Δ/γ (Δ the spacing), g_{k+1}/g_k = exp(2δd_k − δ²)
    =: r_k, r_{k+1} = r_k q and g_{k−1}/g_k = exp(−2δd_k − δ²) =: s_k, s_{k−1} = s_k q,
    q = exp(−2δ²), s_m = q / r_m: two exponentials (g_m, r_m) per axis instead of one per
    node. Returns (factors, ok): ``ok`` is true where every |d_k| ≤ RECURRENCE_MAX_D, the
    range where the recurrence is safe (the caller takes the direct formula elsewhere).

    Round-off: relative to the direct formula the factors differ by the rounding of the
    exponentials' arguments carried along j = |k − m| steps, ≲ (d_m² + j(2δ|d_m| + δ²) +
    j²/2 + 2j) ulp: ≤ ~60 ulp (1.3e-14) on the lattice of the shipped presets (δ ≤ 1, 8
    nodes), a few ulp near the node closest to z, where the factor is largest.
    """
    n = len(c)
    spacing = (c[-1] - c[0]) / (n - 1)
    delta = spacing / width
    m = (n - 1) // 2
    dm = (z - c[m]) / width
    g = [None] * n
    g[m] = ca.exp(-dm * dm)
    q = float(np.exp(-2.0 * delta * delta))
    r = ca.exp(2.0 * delta * dm - delta * delta)
    s = q / r
    for k in range(m, n - 1):  # upwards
        g[k + 1] = g[k] * r
        r = r * q
    for k in range(m, 0, -1):  # downwards
        g[k - 1] = g[k] * s
        s = s * q
    ok = ca.fabs(dm) <= RECURRENCE_MAX_D - max(m, n - 1 - m) * delta
    return ca.vertcat(*g), ok


def _uses_recurrence(lattice) -> list[bool]:
    """Per axis: uniform nodes (np.linspace), ≥ 3 of them, spacing ≤ RECURRENCE_MAX_SPACING
    widths, and the range check leaves room."""
    out = []
    for c, w in zip(lattice.axes(), lattice.widths):
        n = len(c)
        delta = (c[-1] - c[0]) / (n - 1) / w if n > 1 else np.inf
        out.append(n >= 3 and delta <= RECURRENCE_MAX_SPACING
                   and max((n - 1) // 2, n - 1 - (n - 1) // 2) * delta < RECURRENCE_MAX_D)
    return out


def axes_function(network: Network, name: str = "lr_axes",
                  recurrence: bool = True) -> ca.Function:
    """``lr_axes(xr) -> (E)``: Gaussian axis factors of every agent, (n1+n2+n3)×N.

    With ``recurrence`` (default) the factors of an axis come from two exponentials by the
    recurrence of :func:`_axis_recurrence` instead of one exponential per node; wherever an
    agent's ν is too far from the lattice for it to be safe (any |d_k| > RECURRENCE_MAX_D on
    a recurrence axis) the whole evaluation takes the direct formula of
    :func:`~formlearn_sym.lower.rbf.rbf_axis_factors` instead (a CasADi ``Switch``: only the
    branch taken is evaluated). Without ``recurrence``: the direct formula, as the
    network's right-hand side evaluates it.
    """
    sc = network.scenario
    lat = sc.lattice
    N = sc.n_agents
    xr = ca.SX.sym("xr", network.layout.size - network.layout.n_weights)
    nu = ca.reshape(xr[: N * AGENT_BLOCK], AGENT_BLOCK, N)[3:6, :]
    direct = ca.horzcat(*[ca.vertcat(*rbf_axis_factors(lat, nu[:, a])) for a in range(N)])
    f_direct = ca.Function(name + "_direct", [xr], [direct], ["xr"], ["E"])
    use = _uses_recurrence(lat)
    if not recurrence or not any(use):
        return ca.Function(name, [xr], [direct], ["xr"], ["E"])
    cols, oks = [], []
    axes = lat.axes()
    for a in range(N):
        parts = []
        for k in range(3):
            if use[k]:
                e, ok = _axis_recurrence(axes[k], lat.widths[k], nu[k, a])
                parts.append(e)
                oks.append(ok)
            else:
                d = (nu[k, a] - ca.DM(axes[k])) / lat.widths[k]
                parts.append(ca.exp(-d * d))
        cols.append(ca.vertcat(*parts))
    f_rec = ca.Function(name + "_rec", [xr], [ca.horzcat(*cols)], ["xr"], ["E"])
    ok_all = oks[0]
    for ok in oks[1:]:
        ok_all = ca.logic_and(ok_all, ok)
    f_ok = ca.Function(name + "_ok", [xr], [ok_all], ["xr"], ["ok"])
    switch = ca.Function.if_else(name + "_switch", f_rec, f_direct, {})
    X = ca.MX.sym("xr", xr.numel())
    return ca.Function(name, [X], [switch(f_ok(X), X)], ["xr"], ["E"])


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
    """[``lr_axes``, ``lr_rest``] of ``network`` (what the library is generated from).

    ``lr_rest`` is expanded to SX: its MX graph calls the mapped per-agent kernels with a
    copy of every argument and result in and out of work memory; the flat SX code of the
    same operations needs a third of the instructions per evaluation (the same arithmetic:
    equal to the MX graph to the last bit on CasADi's virtual machine). ``lr_axes`` stays
    MX: a ``Switch`` between its two SX branches (recurrence or direct formula), so that
    only the branch taken is evaluated.
    """
    return [axes_function(network), rest_function(network).expand()]

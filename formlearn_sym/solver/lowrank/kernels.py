"""The CasADi pieces of the low-rank integrator: everything but the weights.

The explicit loop (``lowrank.c`` of this package) never forms Ŵ̇ or ŴᵀS from the
weight matrix of a stage; it needs from the physics only

``lr_axes(xr, pn) -> (E)``
    the per-axis Gaussian factors e_k(ν_k) of every agent (the separable form of eq. 15) at
    the measured ν (with ``[navigation]``, ν + n_ν), one column of n_1 + n_2 + n_3 values per
    agent;
``lr_rest(xr, WS, t, pn) -> (xr_dot, z2)``
    the derivative of the non-weight states (observers (3)(4), controllers (16), plants
    (1), the actuator and anti-windup states, leader, the propagating hold) given each
    agent's network output ŴᵀS (3×N) at the time t from the segment's start, and the z2
    that trains the adaptation law (17) (z2 − ξ2 with anti-windup).

``xr`` is the state after the weights (``x[n_weights:]``, 246 values on ``scaled``).
``lr_rest`` is composed from the same per-agent kernels and graph helpers as the network's
right-hand side (:func:`~formlearn_sym.network.lower.lower_graph` with its ŴᵀS node replaced by
an input), so it stays the physics of the project, generated to C by CasADi. ``lr_axes``
computes the network's Gaussian factors (:func:`~formlearn_sym.lower.rbf.rbf_axis_factors`)
with two exponentials per axis instead of one per node, by a recurrence on the uniform
lattice (:func:`_axis_recurrence`; round-off ≤ ~100 ulp of the largest factor, measured
≤ 17), and takes the direct formula wherever the recurrence could underflow.
"""

from __future__ import annotations

import casadi as ca
import numpy as np

from ...lower.rbf import rbf_axis_factors
from ...network.assembly import Network
from ...network.layout import AGENT_BLOCK
from ...network.lower import lower_function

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
    """``lr_axes(xr, pn) -> (E)``: Gaussian axis factors of every agent, (n1+n2+n3)×N.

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
    rest = network.param_layout.rest
    pn = ca.SX.sym("pn", rest.size)
    nu = ca.reshape(xr[: N * AGENT_BLOCK], AGENT_BLOCK, N)[3:6, :]
    if rest.has("nav"):  # the regressor reads the measured velocity
        nu = nu + ca.reshape(pn[rest.slice("nav")], 6, N)[3:6, :]
    ins, names = [xr, pn], ["xr", "pn"]
    direct = ca.horzcat(*[ca.vertcat(*rbf_axis_factors(lat, nu[:, a])) for a in range(N)])
    f_direct = ca.Function(name + "_direct", ins, [direct], names, ["E"])
    use = _uses_recurrence(lat)
    if not recurrence or not any(use):
        return ca.Function(name, ins, [direct], names, ["E"])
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
    f_rec = ca.Function(name + "_rec", ins, [ca.horzcat(*cols)], names, ["E"])
    ok_all = oks[0]
    for ok in oks[1:]:
        ok_all = ca.logic_and(ok_all, ok)
    f_ok = ca.Function(name + "_ok", ins, [ok_all], names, ["ok"])
    switch = ca.Function.if_else(name + "_switch", f_rec, f_direct, {})
    X, P = ca.MX.sym("xr", xr.numel()), ca.MX.sym("pn", pn.numel())
    return ca.Function(name, [X, P], [switch(f_ok(X, P), X, P)], names, ["E"])


def rest_function(network: Network, name: str = "lr_rest") -> ca.Function:
    """``lr_rest(xr, WS, t, pn) -> (xr_dot, z2)``: the non-weight derivative given ŴᵀS.

    The network's own upper and lower blocks with ŴᵀS an input of the lower one; in oracle
    mode the true F replaces ŴᵀS inside, and ``WS`` is unused.
    """
    sc, lay, pl = network.scenario, network.layout, network.param_layout
    N, nw = sc.n_agents, lay.n_weights
    xr = ca.MX.sym("xr", lay.size - nw)
    WS = ca.MX.sym("WS", 3, N)
    t = ca.MX.sym("t")
    pn = ca.MX.sym("pn", pl.rest.size)
    agents = ca.reshape(xr[: N * AGENT_BLOCK], AGENT_BLOCK, N)
    extra = ca.reshape(xr[lay.agents_stop - nw: lay.leader.start - nw], lay.n_extra, N)
    obs_dot, chi0_dot, refs, _, hold_dot = network.upper.call(
        [agents[6:AGENT_BLOCK, :], xr[lay.leader.start - nw: lay.leader.stop - nw],
         xr[lay.hold.start - nw: lay.hold.stop - nw], pn], True, False)
    oracle = network.mode == "oracle"
    lower = lower_function(sc, network.kernels, pl, None, given_ws=not oracle)
    lower_in = agents[0:6, :] if not lay.n_extra else ca.vertcat(agents[0:6, :], extra)
    t_abs = [pn[pl.rest.slice("t0")] + t] if network.time_input else []
    l_dot, _, _, _, _, _, _, z2_train = lower.call(
        [lower_in, refs, *([] if oracle else [WS]), *t_abs, pn], True, False)
    parts = [ca.vec(ca.vertcat(l_dot[0:6, :], obs_dot))]
    if lay.n_extra:
        parts.append(ca.vec(l_dot[6:, :]))
    parts += [chi0_dot, hold_dot]
    return ca.Function(name, [xr, WS, t, pn], [ca.vertcat(*parts), z2_train],
                       ["xr", "WS", "t", "pn"], ["xr_dot", "z2"])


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

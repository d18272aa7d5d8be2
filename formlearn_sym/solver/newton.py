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

Nothing here rebuilds the network's graph: the blocks are the network's own
``upper`` and ``lower`` Functions (:func:`formlearn_sym.network.assembly.upper_function`,
:func:`~formlearn_sym.network.assembly.lower_function`), differentiated. A
:class:`NewtonJacobian` keeps what it derives (the observer Jacobian, the sparsity); the
module functions build a fresh one, :mod:`formlearn_sym.solver.backend` keeps one per network.
"""

from __future__ import annotations

from functools import cached_property

import casadi as ca

from ..network.layout import AGENT_BLOCK
from ..network.assembly import Network

__all__ = ["NewtonJacobian", "newton_jacobian", "newton_jacobian_function", "newton_sparsity",
           "external_jacobian_function", "rhs_with_newton_jacobian"]


def _index_sets(network: Network) -> tuple[list[int], list[int]]:
    """(lower, observer) state indices in x: per agent [η, ν, extra] and [χ̂, vec Â], then χ0
    and the propagating hold's states."""
    lay = network.layout
    lower, obs = [], []
    for i in range(1, network.scenario.n_agents + 1):
        a = lay.agent(i).start
        e = lay.extra(i)
        lower += list(range(a, a + 6)) + list(range(e.start, e.stop))  # [η, ν, extra states]
        obs += list(range(a + 6, a + AGENT_BLOCK))
    obs += list(range(lay.leader.start, lay.leader.stop)) + list(range(lay.hold.start, lay.hold.stop))
    return lower, obs


def _selector(n: int, idx: list[int]) -> ca.DM:
    """n×len(idx) 0/1 matrix with column k picking state idx[k]."""
    return ca.DM(ca.Sparsity.triplet(n, len(idx), idx, list(range(len(idx)))), 1.0)


class NewtonJacobian:
    """The Newton-matrix Jacobian of one network, with the pieces it derives kept.

    Parameters
    ----------
    network : Network
        From :func:`~formlearn_sym.network.assembly.build_network`. Only its scenario, layout,
        mode and block Functions are kept, not the network itself.
    """

    def __init__(self, network: Network):
        self.scenario = network.scenario
        self.layout = network.layout
        self.mode = network.mode
        self.n_params = network.n_params
        self.upper = network.upper
        self.lower = network.lower
        self.param_layout = network.param_layout
        self.time_input = bool(network.time_input)
        self.lower_idx, self.obs_idx = _index_sets(network)

    @cached_property
    def observer(self) -> ca.Function:
        """``observer_jac(obs, pn) -> (J_oo, J_ro, refs)`` on the stacked observer states.

        ``obs`` = [χ̂_i, vec Â_i for every agent, χ0, the propagating hold's states];
        J_oo = ∂(obs)˙/∂obs; ``refs`` = per agent [η̂_0^i, η̂̇_0^i, η̂̈_0^i] (9 each) and
        J_ro = ∂refs/∂obs; ``pn`` is p without W̄. Held messages are parameters, so the
        cross-agent blocks of a sampled link vanish (AD of the graph gives this, nothing is
        dropped by hand). The upper layer is small and polynomial, so it is expanded to SX.
        """
        N = self.scenario.n_agents
        O = ca.MX.sym("obs", 42, N)
        c0 = ca.MX.sym("chi0", 6)
        y = ca.MX.sym("hold", self.layout.n_hold)
        pn = ca.MX.sym("pn", self.param_layout.rest.size)
        obs_dot, chi0_dot, refs, _, y_dot = self.upper.call([O, c0, y, pn], True, False)  # inlined
        o_vec = ca.vertcat(ca.vec(O), c0, y)
        o_dot = ca.vertcat(ca.vec(obs_dot), chi0_dot, y_dot)
        refs = ca.vec(refs)
        return ca.Function("observer_jac", [o_vec, pn],
                           [ca.jacobian(o_dot, o_vec), ca.jacobian(refs, o_vec), refs],
                           ["obs", "pn"], ["J_oo", "J_ro", "refs"]).expand()

    @cached_property
    def lower_jac(self) -> ca.Function:
        """``lower_jac(lower, refs[, W][, t], pn) -> (J_ll, J_lr)``: the lower block, per
        agent (6+e)×(6+e) and (6+e)×9.

        Block diagonal over agents, so AD needs 15 sweeps whatever N is. The time t and
        the parameters (numbers, held noise) are inputs, not states: the block is exact at
        any (t, p).
        """
        names = [self.lower.name_in(i) for i in range(self.lower.n_in())]
        L = ca.MX.sym("lower", self.lower.sparsity_in(0).numel())
        R = ca.MX.sym("refs", self.lower.sparsity_in(1).numel())
        rest = [ca.MX.sym(names[i], self.lower.sparsity_in(i)) for i in range(2, len(names))]
        # inlined, so the generated C holds no extra copy of the lower layer
        l_dot = ca.vec(self.lower.call([ca.reshape(L, self.lower.size_in(0)),
                                        ca.reshape(R, self.lower.size_in(1)), *rest], True, False)[0])
        return ca.Function("lower_jac", [L, R, *rest],
                           [ca.jacobian(l_dot, L), ca.jacobian(l_dot, R)], names,
                           ["J_ll", "J_lr"])

    def __call__(self, x, p, t=None):
        """The Newton-matrix Jacobian at state ``x``, params ``p`` and the integrator's time
        ``t`` (only for a time-dependent network) (MX, n×n, pattern :attr:`sparsity`)."""
        sc, lay, pl = self.scenario, self.layout, self.param_layout
        N, nn = sc.n_agents, sc.lattice.size
        nw = lay.n_weights
        pn = p[pl.n_weights:]
        J_oo, J_ro, refs_now = self.observer(x[self.obs_idx], pn)
        if self.mode == "learning":
            args = [ca.reshape(x[:nw], nn, 3 * N)]
        elif self.mode == "experience":
            args = [ca.reshape(p[pl.slice("W")], nn, 3 * N)]
        else:
            args = []
        if self.time_input:
            args.append(p[pl.slice("t0")] + t)
        J_ll, J_lr = self.lower_jac(x[self.lower_idx], refs_now, *args, pn)
        return self._assemble(J_ll, J_lr, J_oo, J_ro, p)

    def _assemble(self, J_ll, J_lr, J_oo, J_ro, p):
        """The whole matrix from the lower block, its coupling to the observer through the
        references (chain rule) and the observer block, with the weights' diagonal."""
        nw = self.layout.n_weights
        # the non-weight states are contiguous at the end of x: assemble their block with
        # small selectors, then put the weights' diagonal in front
        m = self.layout.size - nw
        P_l = _selector(m, [k - nw for k in self.lower_idx])
        P_o = _selector(m, [k - nw for k in self.obs_idx])
        J_rest = (ca.mtimes([P_l, J_ll, P_l.T]) + ca.mtimes([P_l, ca.mtimes(J_lr, J_ro), P_o.T])
                  + ca.mtimes([P_o, J_oo, P_o.T]))
        J_rest = ca.project(J_rest, self.rest_sparsity)
        if not nw:
            return J_rest
        adapt = p[self.param_layout.slice("adapt")]
        return ca.diagcat(-adapt[0] * adapt[1] * ca.MX(ca.DM(ca.Sparsity.diag(nw), 1.0)), J_rest)

    @cached_property
    def rest_sparsity(self) -> ca.Sparsity:
        """Pattern of the non-weight block (x[n_weights:]), with its full diagonal."""
        lay = self.layout
        N, nw = self.scenario.n_agents, lay.n_weights
        m = lay.size - nw
        lower_idx = [k - nw for k in self.lower_idx]
        obs_idx = [k - nw for k in self.obs_idx]
        rows, cols = list(range(m)), list(range(m))
        r, c = self.observer.sparsity_out("J_oo").get_triplet()
        rows += [obs_idx[k] for k in r]
        cols += [obs_idx[k] for k in c]
        r, c = self.observer.sparsity_out("J_ro").get_triplet()
        w = 6 + lay.n_extra
        for i in range(N):
            li = lower_idx[w * i: w * i + w]
            # each agent's lower rows see all of its own lower states ...
            rows += [a for a in li for _ in li]
            cols += [b for _ in li for b in li]
            # ... and every observer state its references depend on
            deps = sorted({obs_idx[cc] for rr, cc in zip(r, c) if 9 * i <= rr < 9 * i + 9})
            rows += [a for a in li for _ in deps]
            cols += [b for _ in li for b in deps]
        return ca.Sparsity.triplet(m, m, rows, cols)

    @property
    def sparsity(self) -> ca.Sparsity:
        """Structural pattern of the whole matrix (it includes the full diagonal)."""
        nw = self.layout.n_weights
        return ca.diagcat(ca.Sparsity.diag(nw), self.rest_sparsity) if nw else self.rest_sparsity

    def _inputs(self) -> tuple[list, list[str]]:
        """The symbols and names of ``network_rhs``'s inputs: (x, p) or (x, p, t)."""
        x = ca.MX.sym("x", self.layout.size)
        p = ca.MX.sym("p", self.n_params)
        if self.time_input:
            return [x, p, ca.MX.sym("t")], ["x", "p", "t"]
        return [x, p], ["x", "p"]

    def function(self, name: str = "newton_jacobian") -> ca.Function:
        """``newton_jacobian(x, p[, t]) -> (J)`` as a named casadi.Function."""
        ins, names = self._inputs()
        return ca.Function(name, ins, [self(*ins)], names, ["J"])

    def external(self) -> ca.Function:
        """The matrix in CasADi's Jacobian convention for ``network_rhs(x, p)``.

        ``jac_network_rhs(x, p, out_x_dot) -> (jac_x_dot_x, jac_x_dot_p)``: the symbol a
        ``casadi.external`` library exports, and the ``custom_jacobian`` of the VM
        right-hand side. ∂/∂p (and ∂/∂t of a time-dependent network,
        ``jac_network_rhs(x, p, t, out_x_dot)``) is returned empty (CVODES does not use it).
        """
        n = self.layout.size
        ins, names = self._inputs()
        return ca.Function("jac_network_rhs", ins + [ca.MX.sym("out_x_dot", n)],
                           [self(*ins)] + [ca.MX(n, v.numel()) for v in ins[1:]],
                           names + ["out_x_dot"],
                           ["jac_x_dot_x"] + [f"jac_x_dot_{k}" for k in names[1:]])

    def rhs_with_jacobian(self, rhs: ca.Function) -> ca.Function:
        """``rhs`` (the network's) whose Jacobian for CasADi and CVODES is this matrix.

        For the virtual-machine path. Without it CasADi would build the exact Jacobian
        (1,126 colours of AD sweeps; seconds at integrator creation, and a set-up every
        few BDF steps).
        """
        ins, names = self._inputs()
        return ca.Function("network_rhs", ins, [rhs(*ins)], names, ["x_dot"],
                           {"custom_jacobian": self.external(), "jac_penalty": 0})


def newton_jacobian(network: Network, x, p):
    """The Newton-matrix Jacobian of the module docstring at state ``x``, params ``p`` (MX).

    Parameters
    ----------
    network : Network
        From :func:`~formlearn_sym.network.assembly.build_network`.
    x, p : MX
        State (n) and parameters (n_params) of ``network.rhs``.

    Returns
    -------
    MX (n×n), sparse, with the pattern :func:`newton_sparsity`
    """
    return NewtonJacobian(network)(x, p)


def newton_sparsity(network: Network) -> ca.Sparsity:
    """Structural pattern of :func:`newton_jacobian` (it includes the full diagonal)."""
    return NewtonJacobian(network).sparsity


def newton_jacobian_function(network: Network, name: str = "newton_jacobian") -> ca.Function:
    """``newton_jacobian(x, p) -> (J)`` as a named casadi.Function (see :func:`newton_jacobian`)."""
    return NewtonJacobian(network).function(name)


def external_jacobian_function(network: Network) -> ca.Function:
    """:func:`newton_jacobian` in CasADi's Jacobian convention (:meth:`NewtonJacobian.external`)."""
    return NewtonJacobian(network).external()


def rhs_with_newton_jacobian(network: Network) -> ca.Function:
    """``network.rhs`` whose Jacobian (for CasADi and CVODES) is :func:`newton_jacobian`.

    A fresh Function each call; :func:`formlearn_sym.solver.backend.rhs_backend` keeps one per
    network.
    """
    return NewtonJacobian(network).rhs_with_jacobian(network.rhs)

"""Assembly of the whole closed-loop network from the per-agent blocks.

The right-hand side calls two block Functions, the upper layer
(:func:`~formlearn_sym.network.upper.upper_function`) and the lower layer
(:func:`~formlearn_sym.network.lower.lower_function`), built once here and differentiated
by the Newton Jacobian; with learning, law (17) for every agent on top. State layout:
:mod:`~formlearn_sym.network.layout`; parameters: :mod:`~formlearn_sym.network.params`.

Blocks are composed, not expanded: one generic controller kernel and one observer kernel
mapped over the agents (``Function.map``), one small plant Function per agent (their Δ
differ), so the generated C stays small and compiles in seconds. Every option of the
scenario (thrust and rate limits, anti-windup, current, waves, navigation noise, sampled
links) is one switch in this one graph: there is one network, whatever is on.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import casadi as ca
import numpy as np

from ..lower.adaptation import adaptation_function
from ..scenario import Scenario
from ..upper.graph import Digraph
from ..upper.observer import leader_message_np
from .inputs import HeldInputs
from .kernels import kernel_functions
from .layout import AGENT_BLOCK, MODES, ParamLayout, StateLayout, pack_weights
from .links import LinkStructure, link_structure
from .lower import extra_fields, lower_function
from .params import number_values, param_layout
from .upper import upper_function

__all__ = ["Network", "build_network", "converge_estimates", "boot_messages"]


@dataclass(eq=False)
class Network:
    """The assembled closed loop of one mode, as CasADi Functions.

    Attributes
    ----------
    scenario : Scenario
    mode : str
        One of :data:`~formlearn_sym.network.layout.MODES`.
    layout : StateLayout
    param_layout : ParamLayout
        The named blocks of p (W̄, the scenario's numbers, the held inputs).
    rhs : casadi.Function
        ``network_rhs(x, p[, t]) -> (x_dot)``: the ODE right-hand side.
    outputs : casadi.Function
        ``network_outputs(x, p[, t]) -> (tau, z1, z2, WS, F, eta_ref)``, each 3×N (one
        column per agent); ``tau`` is the force the plant receives (saturated under thrust
        limits).
    messages : casadi.Function
        ``network_messages(x, p) -> (msgs)``: every agent's broadcast (48×N), what a send
        puts on the wire.
    kernels : dict
        The per-agent kernels the graph is composed of
        (:func:`~formlearn_sym.network.kernels.kernel_functions`).
    upper, lower : casadi.Function
        The two blocks ``rhs`` is composed of; :mod:`formlearn_sym.solver.newton`
        differentiates them.
    links : LinkStructure or None
        The sampled links (None: ideal links, the paper's continuous observer).
    time_input : bool
        True when the right-hand side depends on time (``[current]``, ``[waves]``): then
        ``rhs`` and ``outputs`` take a third input ``t``, the integrator's own time from
        the segment start, and the graph uses t_abs = t0 + t with t0 in p. False (the
        default): every signature is ``(x, p)``.
    inputs : HeldInputs
        The values of the state-independent held inputs over time.

    A Network is the model only: it holds no solver state. Right-hand-side backends,
    Jacobians and integrators built for it live in :mod:`formlearn_sym.solver`.
    """

    scenario: Scenario
    mode: str
    layout: StateLayout
    param_layout: ParamLayout
    rhs: ca.Function
    outputs: ca.Function
    messages: ca.Function
    kernels: dict = field(default_factory=dict, repr=False)
    upper: ca.Function | None = field(default=None, repr=False)
    lower: ca.Function | None = field(default=None, repr=False)
    links: LinkStructure | None = None
    time_input: bool = False
    inputs: HeldInputs | None = field(default=None, repr=False)

    # ------------------------------------------------------------------ p

    @property
    def n_params(self) -> int:
        """len(p)."""
        return self.param_layout.size

    @property
    def p_blocks(self) -> tuple:
        """The named blocks of p in order, (name, length)."""
        return self.param_layout.blocks

    def p_slice(self, name: str) -> slice:
        """Where the block ``name`` sits in p."""
        return self.param_layout.slice(name)

    def has_block(self, name: str) -> bool:
        """True when p holds the block ``name``."""
        return self.param_layout.has(name)

    @property
    def p_per_sample(self) -> bool:
        """True when p changes during a run (held inputs): outputs take one p per sample."""
        return bool(self.param_layout.held_names)

    def numbers(self) -> np.ndarray:
        """The number blocks of p (:func:`~formlearn_sym.network.params.number_values`)."""
        vals = number_values(self.scenario)
        return np.concatenate([vals[name] for name, _ in self.param_layout.blocks if name in vals])

    def params(self, weights: np.ndarray | None = None, x0: np.ndarray | None = None) -> np.ndarray:
        """p at t = 0: W̄ packed (experience mode), the numbers, the held inputs at 0 (the
        held messages those of ``x0``, default :meth:`initial_state`: the boot exchange)."""
        if self.mode == "experience" and weights is None:
            raise ValueError("experience mode needs weights (N, N_n, 3)")
        pl = self.param_layout
        p = np.zeros(pl.size)
        if self.mode == "experience":
            p[pl.slice("W")] = pack_weights(weights)
        vals = number_values(self.scenario)
        for name, _ in pl.blocks:
            if name in vals:
                p[pl.slice(name)] = vals[name]
        p = self.inputs.set(p, 0.0)
        if pl.has("held"):
            boot = boot_messages(self, self.initial_state() if x0 is None else x0)
            p[pl.slice("held")] = np.concatenate([boot[:, self.links.links[e][0]]
                                                  for e in self.links.sampled])
        return p

    def params_at(self, p: np.ndarray, t) -> np.ndarray:
        """p with its state-independent held blocks set for absolute time(s) ``t``: a
        scalar gives (n_params,), an array (n_params, len(t)), one column per time."""
        if np.ndim(t) == 0:
            return self.inputs.set(p, float(t))
        return np.stack([self.inputs.set(p, float(s)) for s in np.asarray(t, float)], axis=1)

    def noise_at(self, t) -> np.ndarray:
        """The navigation noise held at absolute times ``t`` (:meth:`HeldInputs.noise_at`)."""
        return self.inputs.noise_at(t)

    # ------------------------------------------------------------------ x

    def initial_state(self, weights: np.ndarray | None = None) -> np.ndarray:
        """x(0): agents' η(0), ν(0), observers (``leader.estimates0``: zero by default),
        leader χ0(0), weights (default zero); the propagating hold starts from the boot
        messages."""
        sc, lay = self.scenario, self.layout
        x = np.zeros(lay.size)
        for a in sc.agents:
            x[lay.field(a.id, "eta")] = a.eta0
            x[lay.field(a.id, "nu")] = a.nu0
        x[lay.leader] = sc.leader.chi0
        if sc.leader.estimates0 == "converged":
            converge_estimates(self, x)
        if weights is not None and lay.with_weights:
            x[: lay.n_weights] = pack_weights(weights)
        if lay.n_hold:
            boot = boot_messages(self, x)
            x[lay.hold] = np.concatenate([np.r_[boot[0:6, j], boot[42:48, j]]
                                          for j in (self.links.links[e][0] for e in self.links.sampled)])
        return x


def boot_messages(network: Network, x0: np.ndarray) -> np.ndarray:
    """Every node's message at t = 0 with the continuous observer (the boot exchange):
    48×(N+1), column j for node j (0: the leader's [χ0, vec A0, A0 χ0])."""
    sc, lay = network.scenario, network.layout
    N = sc.n_agents
    ag = x0[lay.n_weights: lay.agents_stop].reshape(N, AGENT_BLOCK).T
    obs = ag[6:AGENT_BLOCK, :]
    kept = network.__dict__.setdefault("_boot", {})
    if "upper" not in kept:  # the ideal-link upper layer needs only β and A0 of p
        pl = ParamLayout((("beta", 2), ("A0", 36)))
        vals = number_values(sc)
        kept["upper"] = upper_function(sc, network.kernels, pl, None)
        kept["pn"] = np.concatenate([vals["beta"], vals["A0"]])
    obs_dot = np.asarray(kept["upper"](obs=obs, chi0=x0[lay.leader], hold=np.zeros(0),
                                       pn=kept["pn"])["obs_dot"])
    msgs = np.vstack([obs[0:6], obs[6:42], obs_dot[0:6]])
    m0 = leader_message_np(np.asarray(sc.leader.A0, float), x0[lay.leader])
    return np.hstack([m0[:, None], msgs])


def build_network(scenario: Scenario, mode: str = "learning", alpha_dot: str = "formula",
                  kernels: dict[str, ca.Function] | None = None) -> Network:
    """Compose the per-agent blocks into the network ODE of ``mode``.

    Parameters
    ----------
    scenario : Scenario
    mode : {"learning", "experience", "oracle"}
        ``learning``: (3)(4)(16)(17) with weights as states. ``experience``: (3)(4)(27)
        with W̄ as parameter. ``oracle``: (16) with the true F_i in place of ŴᵀS (a
        diagnostic: it isolates the backstepping from the learning).
    alpha_dot : {"formula", "ad"}
        How the controller computes α̇ (eq. 13 or AD); identical to round-off.
    kernels : dict, optional
        The kernels of :func:`~formlearn_sym.network.kernels.kernel_functions`; default:
        built here, run in CasADi's virtual machine.

    Returns
    -------
    Network
    """
    if mode not in MODES:
        raise ValueError(f"mode must be one of {MODES}, got {mode!r}")
    sc = scenario
    N, nn = sc.n_agents, sc.lattice.size
    kern = kernels if kernels is not None else kernel_functions(sc, alpha_dot)
    Digraph(N, sc.edges)  # validates the edges before anything is built
    links = link_structure(sc)
    lay = StateLayout(N, nn, with_weights=(mode == "learning"), extra_fields=extra_fields(sc),
                      n_hold=links.n_hold if links is not None else 0)
    pl = param_layout(sc, mode, links)
    x, p = ca.MX.sym("x", lay.size), ca.MX.sym("p", pl.size)
    t = ca.MX.sym("t") if sc.time_varying else None
    nw_p = pl.n_weights
    pn = p[nw_p:]
    num = pl.rest.split(pn)

    agent_states = ca.reshape(x[lay.n_weights: lay.agents_stop], AGENT_BLOCK, N)
    extra_states = ca.reshape(x[lay.agents_stop: lay.leader.start], lay.n_extra, N)
    upper = upper_function(sc, kern, pl, links)
    # inlined: the rhs graph is the blocks' own graph (no call nodes, so the generated C
    # stays as small as when the graph was written out here)
    obs_dot, chi0_dot, refs, msgs, hold_dot = upper.call(
        [agent_states[6:AGENT_BLOCK, :], x[lay.leader], x[lay.hold], pn], True, False)

    W = {"learning": lambda: ca.reshape(x[: lay.n_weights], nn, 3 * N),
         "experience": lambda: ca.reshape(p[:nw_p], nn, 3 * N), "oracle": lambda: None}[mode]()
    lower = lower_function(sc, kern, pl, None if W is None else W.sparsity())
    lower_in = agent_states[0:6, :] if not lay.n_extra else ca.vertcat(agent_states[0:6, :], extra_states)
    t_abs = [num["t0"] + t] if t is not None else []
    low = lower.call([lower_in, refs, *([] if W is None else [W]), *t_abs, pn], True, False)
    l_dot, S, tau, z1, z2, WS, Fs, z2_train = low

    parts = []
    if mode == "learning":
        # eq. (17) for all agents at once: Ŵ̇_i = −Γ (S_i z2_iᵀ + σ Ŵ_i)
        adapt = adaptation_function(nn).map(N)
        parts.append(ca.vec(adapt(S, z2_train, W, ca.repmat(num["adapt"][0], 1, N),
                                  ca.repmat(num["adapt"][1], 1, N))))
    parts.append(ca.vec(ca.vertcat(l_dot[0:6, :], obs_dot)))
    if lay.n_extra:
        parts.append(ca.vec(l_dot[6:, :]))
    parts += [chi0_dot, hold_dot]

    ins, names = ([x, p, t], ["x", "p", "t"]) if t is not None else ([x, p], ["x", "p"])
    rhs = ca.Function("network_rhs", ins, [ca.vertcat(*parts)], names, ["x_dot"])
    outputs = ca.Function("network_outputs", ins, [tau, z1, z2, WS, Fs, refs[0:3, :]],
                          names, ["tau", "z1", "z2", "WS", "F", "eta_ref"])
    messages = ca.Function("network_messages", [x, p], [msgs], ["x", "p"], ["msgs"])
    return Network(sc, mode, lay, pl, rhs, outputs, messages, kern, upper, lower, links,
                   t is not None, HeldInputs(sc, pl, links))


def converge_estimates(network: "Network", x: np.ndarray | None = None) -> np.ndarray:
    """Set every agent's observer estimates to the leader's: χ̂_i = χ0(0), Â_i = vec A0.

    What ``leader.estimates0 = "converged"`` does to :meth:`Network.initial_state`: the state
    Theorem 1's observer (3)(4) converges to, from t = 0 (the mission plan loaded on every
    vehicle). Sampled ``[comms]`` links need it: from zero estimates the first delivery is a
    jump of the held estimate by |χ0(0)| (docs/comms.md).

    Parameters
    ----------
    network : Network
    x : (n,) array, optional
        State to modify in place (default: a copy of ``network.initial_state()``).

    Returns
    -------
    numpy.ndarray
        ``x`` with the estimate blocks set (Â column-major, as the layout stores it).
    """
    sc, lay = network.scenario, network.layout
    if x is None:
        x = network.initial_state()
    for i in range(1, sc.n_agents + 1):
        x[lay.field(i, "chi_hat")] = sc.leader.chi0
        x[lay.field(i, "A_hat")] = np.asarray(sc.leader.A0, float).ravel(order="F")
    return x

"""Assembly of the whole closed-loop network from the per-agent blocks.

State layout (documented, stable; :class:`StateLayout` gives the slices):

    x = [ vec Ŵ_1 … vec Ŵ_N  |  agent_1 … agent_N  |  extra_1 … extra_N  |  χ0 ]
          N·N_n·3 weights       48 each              0 by default           6

    agent_i = [ η_i (3), ν_i (3), χ̂_0^i (6), vec Â_0^i (36, column-major) ]

``extra_i`` holds the actuator states τ_act (3, with ``actuators.rate_max``) and the
anti-windup states ξ1, ξ2 (6, with ``actuators.anti_windup``) of agent i; it is empty
unless those options are on, so the default layout is the paper's.

The weights come **first** on purpose: CasADi's ``csparse`` factorizes in the given
order, and the Newton matrix of a BDF step is an arrowhead (weights couple only to
their own agent's ν). Weights first, the LU has 78 k nonzeros; weights last, 59 M.
The default solver (``solver.method = "bdf"``) factorizes the Newton matrix of
:mod:`formlearn_sym.newton` in this order; Adams with functional iteration needs no
Newton matrix at all.

The experience network (27) has no weight states; W̄ is its parameter ``p``.

Blocks are composed, not expanded: one generic controller kernel and one observer
kernel mapped over the agents (``Function.map``), one small plant Function per agent
(their Δ differ), so the generated C stays small and compiles in seconds. The right-hand
side calls two block Functions, the upper layer (:func:`upper_function`) and the lower
layer (:func:`lower_function`), built once here and differentiated by the Newton
Jacobian.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import casadi as ca
import numpy as np

from .lower.adaptation import adaptation_function
from .lower.controller import controller_core_function
from .lower.plant import plant_function, unknown_dynamics_function
from .lower.rbf import nn_output, rbf_function
from .scenario import Scenario
from .sea.actuators import actuator_function, anti_windup_function, saturation_function
from .sea.current import current_signal, plant_with_current_function
from .sea.navigation import hold_index, noise_table
from .sea.waves import wave_train
from .upper.graph import Digraph
from .upper.observer import leader_message, observer_function

__all__ = ["AGENT_BLOCK", "AGENT_FIELDS", "StateLayout", "Network", "build_network", "MODES",
           "kernel_functions", "nn_output_function"]

#: Per-agent physical/observer states, in order, with their sizes.
AGENT_FIELDS = (("eta", 3), ("nu", 3), ("chi_hat", 6), ("A_hat", 36))
AGENT_BLOCK = sum(n for _, n in AGENT_FIELDS)
#: Network modes: adaptive learning (16)(17), constant weights (27), or the true F (oracle).
MODES = ("learning", "experience", "oracle")

_COMPONENT_NAMES = {
    "eta": ("x", "y", "psi"),
    "nu": ("u", "v", "r"),
    "chi_hat": ("x0", "y0", "psi0", "u0", "v0", "r0"),
}


@dataclass(frozen=True)
class StateLayout:
    """Where each quantity sits in the network state vector.

    Attributes
    ----------
    n_agents : int
    n_neurons : int
    with_weights : bool
        True for the learning network (weights are states), False otherwise.
    """

    n_agents: int
    n_neurons: int
    with_weights: bool = True
    extra_fields: tuple = ()

    @property
    def n_extra(self) -> int:
        """Extra lower-layer states per agent (``extra_fields``: τ_act, ξ1, ξ2; 0 by default)."""
        return sum(n for _, n in self.extra_fields)

    @property
    def agents_stop(self) -> int:
        """End of the agents' 48-state blocks (the extra blocks, then χ0, follow)."""
        return self.n_weights + self.n_agents * AGENT_BLOCK

    def extra(self, i: int, name: str | None = None) -> slice:
        """The extra states of agent i (1-based), or only the field ``name`` of them."""
        s = self.agents_stop + (i - 1) * self.n_extra
        if name is None:
            return slice(s, s + self.n_extra)
        for fname, n in self.extra_fields:
            if fname == name:
                return slice(s, s + n)
            s += n
        raise KeyError(name)

    @property
    def n_weights(self) -> int:
        """Weight states (0 without weights)."""
        return self.n_agents * self.n_neurons * 3 if self.with_weights else 0

    @property
    def size(self) -> int:
        """Total number of states."""
        return self.n_weights + self.n_agents * (AGENT_BLOCK + self.n_extra) + 6

    def weights(self, i: int) -> slice:
        """vec Ŵ_i (column-major N_n×3) of agent i (1-based)."""
        if not self.with_weights:
            raise ValueError("this network has no weight states")
        n = self.n_neurons * 3
        return slice((i - 1) * n, i * n)

    def agent(self, i: int) -> slice:
        """The 48 agent states of agent i (1-based)."""
        s = self.n_weights + (i - 1) * AGENT_BLOCK
        return slice(s, s + AGENT_BLOCK)

    def field(self, i: int, name: str) -> slice:
        """``eta``, ``nu``, ``chi_hat`` or ``A_hat`` of agent i."""
        off = self.agent(i).start
        for fname, n in AGENT_FIELDS:
            if fname == name:
                return slice(off, off + n)
            off += n
        raise KeyError(name)

    @property
    def leader(self) -> slice:
        """χ0."""
        return slice(self.size - 6, self.size)

    def describe(self, k: int) -> tuple[int | None, str]:
        """(agent id or None for the leader, readable state name) of state index k."""
        if k >= self.leader.start:
            return None, f"leader chi0[{k - self.leader.start}]"
        if k >= self.agents_stop:
            i, r = divmod(k - self.agents_stop, self.n_extra)
            for fname, n in self.extra_fields:
                if r < n:
                    return i + 1, f"{fname}[{r}]"
                r -= n
        if k < self.n_weights:
            nn3 = self.n_neurons * 3
            i, r = divmod(k, nn3)
            col, j = divmod(r, self.n_neurons)
            return i + 1, f"W[{j},{col}] (neuron {j}, output {col + 1})"
        i, r = divmod(k - self.n_weights, AGENT_BLOCK)
        off = 0
        for fname, n in AGENT_FIELDS:
            if r < off + n:
                c = r - off
                comp = _COMPONENT_NAMES.get(fname)
                label = f"{fname}[{c}]" + (f" ({comp[c]})" if comp else "")
                return i + 1, label
            off += n
        raise IndexError(k)


@dataclass
class Network:
    """The assembled closed loop of one mode, as CasADi Functions.

    Attributes
    ----------
    scenario : Scenario
    mode : str
        One of :data:`MODES`.
    layout : StateLayout
    rhs : casadi.Function
        ``network_rhs(x, p) -> (x_dot)``: the ODE right-hand side.
    outputs : casadi.Function
        ``network_outputs(x, p) -> (tau, z1, z2, WS, F, eta_ref)``, each 3×N (one column per
        agent); ``tau`` is the force the plant receives (saturated under thrust limits).
    n_params : int
        Length of p: the sum of ``p_blocks`` (N·N_n·3 in experience mode, else 0, when no
        at-sea option is on).
    kernels : dict
        The per-agent kernels the graph is composed of (:func:`kernel_functions`).
    upper, lower : casadi.Function
        The two blocks ``rhs`` is composed of (:func:`upper_function`,
        :func:`lower_function`); :mod:`formlearn_sym.newton` differentiates them.
    p_blocks : tuple of (str, int)
        The named blocks of p in order: ``W`` (experience mode: W̄), ``t0`` (the chunk's
        start time, with a current or waves), ``nav`` (the held navigation noise, 6×N
        column-major, with ``[navigation]``). Empty by default.
    time_input : bool
        True when the right-hand side depends on time (``[current]``, ``[waves]``): then
        ``rhs`` and ``outputs`` take a third input ``t``, the integrator's own time from
        the chunk start, and the graph uses t_abs = t0 + t. False (the default): every
        signature is ``(x, p)``.

    A Network is the model only: it holds no solver state. Right-hand-side backends,
    Jacobians and integrators built for it live in :mod:`formlearn_sym.backend`.
    """

    scenario: Scenario
    mode: str
    layout: StateLayout
    rhs: ca.Function
    outputs: ca.Function
    n_params: int
    kernels: dict = field(default_factory=dict, repr=False)
    upper: ca.Function | None = field(default=None, repr=False)
    lower: ca.Function | None = field(default=None, repr=False)
    p_blocks: tuple = ()
    time_input: bool = False
    _noise: object = field(default=None, repr=False, compare=False)

    def initial_state(self, weights: np.ndarray | None = None) -> np.ndarray:
        """x(0): agents' η(0), ν(0), observers (``leader.estimates0``: zero by default),
        leader χ0(0), weights (default zero)."""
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
        return x

    def params(self, weights: np.ndarray | None = None) -> np.ndarray:
        """p: W̄ of all agents packed (experience mode); the time and noise blocks at t = 0."""
        if self.mode == "experience" and weights is None:
            raise ValueError("experience mode needs weights (N, N_n, 3)")
        p = np.zeros(self.n_params)
        if self.mode == "experience":
            p[self.p_slice("W")] = pack_weights(weights)
        return self.params_at(p, 0.0) if self.n_params else p

    def p_slice(self, name: str) -> slice:
        """Where the block ``name`` of :attr:`p_blocks` sits in p."""
        off = 0
        for bname, n in self.p_blocks:
            if bname == name:
                return slice(off, off + n)
            off += n
        raise KeyError(name)

    @property
    def p_per_sample(self) -> bool:
        """True when p changes with time (t0, held noise): the output map takes one p per sample."""
        return self.has_block("t0") or self.has_block("nav")

    def has_block(self, name: str) -> bool:
        """True when p holds the block ``name``."""
        return any(b == name for b, _ in self.p_blocks)

    @property
    def hold_period(self) -> float | None:
        """1/f_s of the held navigation noise (an integration must stop at its edges), or None."""
        return 1.0 / self.scenario.navigation.rate_hz if self.has_block("nav") else None

    def noise_at(self, t) -> np.ndarray:
        """The navigation noise held at absolute times ``t``: (len(t), 6·N), column-major
        per time (agent i's six channels [x, y, ψ, u, v, r] at 6(i−1)..6i−1)."""
        tt = np.atleast_1d(np.asarray(t, float))
        nav = self.scenario.navigation
        need = float(tt.max()) if tt.size else 0.0
        tab = self._noise
        if tab is None or tab.time[-1] < need:
            # the streams are prefix-consistent: a longer table repeats the shorter one
            horizon = max(2.0 * need, 100.0)
            tab = self._noise = noise_table(nav, [a.id for a in self.scenario.agents], horizon)
        k = np.clip(hold_index(tt, nav.rate_hz), 0, tab.time.size - 1)
        return tab.values[k].reshape(tt.size, -1)

    def params_at(self, p: np.ndarray, t) -> np.ndarray:
        """p with its time and noise blocks set for absolute time(s) ``t``.

        A scalar ``t`` gives (n_params,): t0 = t and the noise held at t (a chunk or
        hold interval starting at t); an array gives (n_params, len(t)), one column per
        time (the output map at recorded samples, evaluated with local time 0).
        """
        scalar = np.ndim(t) == 0
        tt = np.atleast_1d(np.asarray(t, float))
        P = np.tile(np.asarray(p, float).reshape(-1, 1), (1, tt.size))
        if self.has_block("t0"):
            P[self.p_slice("t0"), :] = tt[None, :]
        if self.has_block("nav"):
            P[self.p_slice("nav"), :] = self.noise_at(tt).T
        return P[:, 0] if scalar else P


def pack_weights(weights: np.ndarray) -> np.ndarray:
    """(N, N_n, 3) weights to the state/parameter layout (column-major per agent)."""
    w = np.asarray(weights, float)
    return np.concatenate([w[i].ravel(order="F") for i in range(w.shape[0])])


def unpack_weights(vec: np.ndarray, n_agents: int, n_neurons: int) -> np.ndarray:
    """Inverse of :func:`pack_weights`; works on (n,) or (n, samples) arrays."""
    v = np.asarray(vec)
    if v.ndim == 1:
        return v.reshape(n_agents, 3, n_neurons).transpose(0, 2, 1)
    return v.reshape(n_agents, 3, n_neurons, v.shape[1]).transpose(0, 2, 1, 3)


__all__ += ["pack_weights", "unpack_weights"]


def _repeat(mats: list[np.ndarray]) -> ca.DM:
    return ca.DM(np.hstack([np.asarray(m, float) for m in mats]))


def nn_output_function(n_neurons: int) -> ca.Function:
    """``nn_output(W[N_n×3], S[N_n]) -> (WS[3])``: ŴᵀS (MX, so C code is a loop)."""
    W = ca.MX.sym("W", n_neurons, 3)
    S = ca.MX.sym("S", n_neurons)
    return ca.Function("nn_output", [W, S], [nn_output(W, S)], ["W", "S"], ["WS"])


def observer_graph(scenario: Scenario, kern: dict[str, ca.Function], chi_hat, A_vec, chi0):
    """The upper layer (3)(4) of all agents as an MX graph.

    Parameters
    ----------
    scenario : Scenario
    kern : dict
        Kernels of :func:`kernel_functions`.
    chi_hat : MX (6×N)
        χ̂_0^i, one column per agent.
    A_vec : MX (36×N)
        vec Â_0^i (column-major), one column per agent.
    chi0 : MX (6)
        The leader's state.

    Returns
    -------
    chi_hat_dot (6×N), A_hat_dot (6×6N, [Â̇_1 | … | Â̇_N]), chi_hat_ddot (6×N)
    """
    N = scenario.n_agents
    graph = Digraph(N, scenario.edges)
    A0 = np.asarray(scenario.leader.A0, float)
    A_hat = ca.reshape(A_vec, 6, 6 * N)  # [Â_1 | … | Â_N]
    # messages are formed from estimates only (Remark 5). The observer's chi_hat_dot does
    # not depend on the neighbours' derivative block, so a first pass forms the messages
    # and a second pass, with them summed, gives chi_hat_ddot.
    obs = kern["observer"].map(N)
    adj = ca.sparsify(ca.DM(graph.adjacency[1:, :]))
    deg = ca.DM(graph.adjacency[1:, :].sum(axis=1)).T  # 1×N
    m0 = leader_message(A0, chi0)
    base_msgs = ca.vertcat(chi_hat, A_vec, ca.MX.zeros(6, N))
    nbr_partial = ca.mtimes(ca.horzcat(m0, base_msgs), adj.T)
    chi_hat_dot, A_hat_dot, _, msgs = obs(chi_hat, A_hat, nbr_partial, deg)
    nbr_full = ca.mtimes(ca.horzcat(m0, msgs), adj.T)
    _, _, chi_hat_ddot, _ = obs(chi_hat, A_hat, nbr_full, deg)
    return chi_hat_dot, A_hat_dot, chi_hat_ddot


def sampled_observer_graph(scenario: Scenario, kern: dict[str, ca.Function], chi_hat, A_vec, chi0,
                           links: list[tuple[int, int]], weights, sampled: list[int], held):
    """The upper layer (3)(4) of all agents with sampled links and switching weights (issue 16).

    As :func:`observer_graph`, but receiver i sums Σ_j a_ij(t) m̃_ij over ``links``: m̃_ij is
    the **held** message (a parameter, the last one received) for a sampled link and the live
    message of j for a continuous one (the leader by default); a_ij(t) are inputs, so a
    switching topology is a change of parameters. Between deliveries ∂χ̂̇_i/∂χ̂_j = 0 for a
    sampled link j → i: its neighbour is a constant.

    Parameters
    ----------
    scenario : Scenario
    kern : dict
        Kernels of :func:`kernel_functions`.
    chi_hat, A_vec, chi0 : MX
        As in :func:`observer_graph`.
    links : list of (j, i)
        Every link that can exist (``[graph]``), in a fixed order.
    weights : MX (len(links))
        a_ij(t) of each link (0 while it is down in a switching topology).
    sampled : list of int
        Indices into ``links`` of the sampled links, in the column order of ``held``.
    held : MX (48×len(sampled))
        The held message of each sampled link.

    Returns
    -------
    chi_hat_dot (6×N), A_hat_dot (6×6N), chi_hat_ddot (6×N), msgs (48×N: each agent's
    broadcast [χ̂, vec Â, χ̂̇], what a send puts on the wire)
    """
    N = scenario.n_agents
    A0 = np.asarray(scenario.leader.A0, float)
    A_hat = ca.reshape(A_vec, 6, 6 * N)
    obs = kern["observer"].map(N)
    m0 = leader_message(A0, chi0)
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
    chi_hat_dot, A_hat_dot, _, msgs = obs(chi_hat, A_hat, sums(base_msgs), deg)
    _, _, chi_hat_ddot, _ = obs(chi_hat, A_hat, sums(msgs), deg)
    return chi_hat_dot, A_hat_dot, chi_hat_ddot, msgs


def sampled_upper_function(scenario: Scenario, kern: dict[str, ca.Function],
                           links: list[tuple[int, int]], sampled: list[int]) -> ca.Function:
    """:func:`upper_function` with sampled links (:func:`sampled_observer_graph`).

    ``network_upper_sampled(obs[42×N], chi0[6], a[E], held[48×L]) -> (obs_dot, chi0_dot,
    refs, msgs)``: ``a`` the link weights, ``held`` the held messages, ``msgs`` (48×N) the
    agents' broadcasts.
    """
    N = scenario.n_agents
    O = ca.MX.sym("obs", 42, N)
    c0 = ca.MX.sym("chi0", 6)
    a = ca.MX.sym("a", len(links))
    H = ca.MX.sym("held", 48, len(sampled))
    chi_dot, A_dot, chi_ddot, msgs = sampled_observer_graph(scenario, kern, O[0:6, :], O[6:42, :],
                                                            c0, links, a, sampled, H)
    obs_dot = ca.vertcat(chi_dot, ca.reshape(A_dot, 36, N))
    refs = ca.vertcat(O[0:3, :], chi_dot[0:3, :], chi_ddot[0:3, :])
    chi0_dot = ca.mtimes(ca.DM(np.asarray(scenario.leader.A0, float)), c0)
    return ca.Function("network_upper_sampled", [O, c0, a, H], [obs_dot, chi0_dot, refs, msgs],
                       ["obs", "chi0", "a", "held"], ["obs_dot", "chi0_dot", "refs", "msgs"])


__all__ += ["sampled_observer_graph", "sampled_upper_function"]


def lower_graph(scenario: Scenario, kern: dict[str, ca.Function], eta, nu, W, ref, ref_dot,
                ref_ddot, t=None, noise=None, tau_act=None, xi=None) -> dict:
    """The lower layer (15)(16) and plants (1) of all agents as an MX graph.

    Parameters
    ----------
    scenario : Scenario
    kern : dict
        Kernels of :func:`kernel_functions`.
    eta, nu : MX (3×N)
    W : MX (N_n×3N) or None
        [Ŵ_1 | … | Ŵ_N]; None puts the true F_i in place of ŴᵀS (oracle mode).
    ref, ref_dot, ref_ddot : MX (3×N)
        η̂_0^i and its first two derivatives from the observer.
    t : MX (1) or None
        Absolute time t_abs (s) for the current and the waves (``[current]``,
        ``[waves]``); None evaluates them at t = 0 (the checks' frozen-time view).
    noise : MX (6×N) or None
        Navigation noise per agent, [n_η; n_ν] (``[navigation]``): the controller (16),
        the regressor S and so z2 of law (17) read η + n_η and ν + n_ν; the plant and F
        read the true state.
    tau_act : MX (3×N) or None
        Delivered force of the rate-limited thrusters (``actuators.rate_max``): the plant
        receives it, and ``act_dot`` is its rate (:func:`~formlearn_sym.sea.actuators.
        actuator_rate`). None: the plant receives sat(τ_cmd) at once.
    xi : MX (6×N) or None
        [ξ1; ξ2] of the anti-windup system (``actuators.anti_windup``); ``xi_dot`` its
        rates and ``z2_train`` = z2 − ξ2 the training error of (17). None: z2 trains.

    Returns
    -------
    dict
        ``eta_dot``, ``nu_dot``, ``S``, ``tau`` (what the plant receives: sat(τ_cmd) with
        the scenario's thrust limits, else τ_cmd; the wave force is not included),
        ``tau_cmd`` (the controller's (16)), ``z1``, ``z2`` (the controller's, from the
        measurement), ``WS``, ``F`` (F_i(η, ν) of (14); in a current F_eff =
        F(η, ν_r) − M ν̇_c, what the loop faces) (MX, one column per agent).
    """
    sc = scenario
    N, nn = sc.n_agents, sc.lattice.size
    g = sc.gains
    eta_m, nu_m = (eta, nu) if noise is None else (eta + noise[0:3, :], nu + noise[3:6, :])
    env = _environment(sc, kern, t)
    S = kern["rbf"].map(N)(nu_m)
    if env["v_c"] is None:
        Fs = ca.horzcat(*[kern[f"F_{a.id}"](eta[:, k], nu[:, k]) for k, a in enumerate(sc.agents)])
    else:  # F_eff of the plant in the current, formed without τ (no algebraic loop)
        Fs = ca.horzcat(*[kern[f"plant_current_{a.id}"](eta[:, k], nu[:, k], ca.MX.zeros(3),
                                                        env["v_c"], env["v_c_dot"])[3]
                          for k, a in enumerate(sc.agents)])
    WS = Fs if W is None else nn_output_function(nn).map(N)(W, S)
    offsets = ca.DM(np.array([a.offset for a in sc.agents], float).T)
    Ms = _repeat([a.hydro.mass_matrix() for a in sc.agents])
    K1s = _repeat([g.K1] * N)
    K2s = _repeat([g.K2] * N)
    tau_cmd, z1, z2, _, _ = kern["controller_core"].map(N)(
        eta_m, nu_m, ref, ref_dot, ref_ddot, offsets, WS, Ms, K1s, K2s)
    # the plant receives sat(τ); law (17) keeps training on z2 (no anti-windup). Without
    # finite limits no node is added: the graph is exactly the paper's.
    tau = _saturated(sc, tau_cmd) if sc.thrust_limited else tau_cmd
    extra = {}
    if tau_act is not None:  # the thrusters deliver their state; the command drives its rate
        act = actuator_function(sc.actuators.smooth).map(N)
        extra["act_dot"], _ = act(tau_cmd, tau_act, ca.DM(sc.thrust_limits().T),
                                  ca.DM(np.tile(np.asarray(sc.actuators.rate_max, float)[:, None], (1, N))),
                                  sc.actuators.time_constant_s)
        tau = tau_act
    extra["z2_train"] = z2
    if xi is not None:  # Δτ = delivered − commanded; ψ and z2 are the controller's (measured)
        aw = anti_windup_function().map(N)
        xi1_dot, xi2_dot, extra["z2_train"] = aw(eta_m[2, :], xi[0:3, :], xi[3:6, :], tau - tau_cmd,
                                                 z2, Ms, K1s, K2s)
        extra["xi_dot"] = ca.vertcat(xi1_dot, xi2_dot)
    eta_dots, nu_dots = [], []
    for k, a in enumerate(sc.agents):
        tau_k = tau[:, k] if env["tau_w"] is None else tau[:, k] + env["tau_w"]
        if env["v_c"] is None:
            ed, nd = kern[f"plant_{a.id}"](eta[:, k], nu[:, k], tau_k)
        else:
            ed, nd, _, _ = kern[f"plant_current_{a.id}"](eta[:, k], nu[:, k], tau_k,
                                                         env["v_c"], env["v_c_dot"])
        eta_dots.append(ed)
        nu_dots.append(nd)
    return {"eta_dot": ca.horzcat(*eta_dots), "nu_dot": ca.horzcat(*nu_dots), "S": S,
            "tau": tau, "tau_cmd": tau_cmd, "z1": z1, "z2": z2, "WS": WS, "F": Fs, **extra}


def _environment(scenario: Scenario, kern: dict[str, ca.Function], t) -> dict:
    """The sea at absolute time ``t`` (None: t = 0): ``v_c``, ``v_c_dot`` (earth frame, m/s,
    m/s², or None without a current) and ``tau_w`` (3, N, N, N·m, or None without waves)."""
    t = ca.MX(0.0) if t is None else t
    out = {"v_c": None, "v_c_dot": None, "tau_w": None}
    if scenario.current.enabled:
        out["v_c"], out["v_c_dot"] = kern["current"](t)
    if scenario.waves.enabled:
        out["tau_w"] = kern["wave_force"](t)
    return out


def current_horizon(scenario: Scenario) -> float:
    """Span (s) the Gauss–Markov current is drawn over: twice the longer phase (beyond it
    the spline holds its last value; the sinusoids and the constant part have no end)."""
    return 2.0 * max(scenario.phases.learning_s, scenario.phases.experience_s)


def _saturated(scenario: Scenario, tau_cmd):
    """sat(τ_cmd) per agent (3×N) with each agent's τ_max compiled in (``fmin``/``fmax``,
    or ``tanh`` with ``actuators.smooth``; :func:`formlearn_sym.sea.actuators.saturation_function`)."""
    sat = saturation_function(scenario.actuators.smooth).map(scenario.n_agents)
    return sat(tau_cmd, ca.DM(scenario.thrust_limits().T))[0]


def upper_function(scenario: Scenario, kern: dict[str, ca.Function]) -> ca.Function:
    """The upper layer (3)(4) and the leader as one Function, the block the network calls.

    ``network_upper(obs[42×N], chi0[6]) -> (obs_dot[42×N], chi0_dot[6], refs[9×N])``:
    ``obs`` holds per agent [χ̂_0^i, vec Â_0^i]; ``refs`` per agent the references the
    controller reads, [η̂_0^i, η̂̇_0^i, η̂̈_0^i]. :mod:`formlearn_sym.newton` differentiates
    this same Function for the observer block of the Newton matrix.
    """
    N = scenario.n_agents
    O = ca.MX.sym("obs", 42, N)
    c0 = ca.MX.sym("chi0", 6)
    chi_dot, A_dot, chi_ddot = observer_graph(scenario, kern, O[0:6, :], O[6:42, :], c0)
    obs_dot = ca.vertcat(chi_dot, ca.reshape(A_dot, 36, N))
    refs = ca.vertcat(O[0:3, :], chi_dot[0:3, :], chi_ddot[0:3, :])
    chi0_dot = ca.mtimes(ca.DM(np.asarray(scenario.leader.A0, float)), c0)
    return ca.Function("network_upper", [O, c0], [obs_dot, chi0_dot, refs],
                       ["obs", "chi0"], ["obs_dot", "chi0_dot", "refs"])


def lower_function(scenario: Scenario, kern: dict[str, ca.Function],
                   weights: ca.Sparsity | None) -> ca.Function:
    """The lower layer (15)(16) and the plants (1) as one Function, the block the network calls.

    ``network_lower(lower[6×N], refs[9×N], W[N_n×3N][, t][, noise[6×N]]) -> (lower_dot, S,
    tau, z1, z2, WS, F)``; ``lower`` holds per agent [η_i, ν_i], ``refs`` the output of
    :func:`upper_function`. ``weights`` None (oracle mode) drops the input ``W``; ``t``
    (absolute time) is there only with a current or waves, ``noise`` only with
    ``[navigation]`` (:func:`lower_graph`).
    """
    N = scenario.n_agents
    fields_ = extra_fields(scenario)
    n_ex = sum(n for _, n in fields_)
    L = ca.MX.sym("lower", 6 + n_ex, N)
    R = ca.MX.sym("refs", 9, N)
    W = None if weights is None else ca.MX.sym("W", weights)
    ins, names = [L, R], ["lower", "refs"]
    off, ex = 6, {}
    for fname, n in fields_:
        ex[fname] = L[off: off + n, :]
        off += n
    if W is not None:
        ins, names = ins + [W], names + ["W"]
    t = noise = None
    if scenario.time_varying:
        t = ca.MX.sym("t")
        ins, names = ins + [t], names + ["t"]
    if scenario.navigation.enabled:
        noise = ca.MX.sym("noise", 6, N)
        ins, names = ins + [noise], names + ["noise"]
    xi = ca.vertcat(ex["xi1"], ex["xi2"]) if "xi1" in ex else None
    low = lower_graph(scenario, kern, L[0:3, :], L[3:6, :], W, R[0:3, :], R[3:6, :], R[6:9, :],
                      t, noise, ex.get("tau_act"), xi)
    outs = ["S", "tau", "z1", "z2", "WS", "F", "z2_train"]
    rates = [low["eta_dot"], low["nu_dot"]] + ([low["act_dot"]] if "tau_act" in ex else []) \
        + ([low["xi_dot"]] if xi is not None else [])
    return ca.Function("network_lower", ins, [ca.vertcat(*rates)] + [low[k] for k in outs],
                       names, ["lower_dot"] + outs)


def extra_fields(scenario: Scenario) -> tuple[tuple[str, int], ...]:
    """The extra lower-layer states per agent the scenario's options add, in order:
    ``tau_act`` (3, ``actuators.rate_max``), ``xi1``, ``xi2`` (3 each,
    ``actuators.anti_windup``); empty by default."""
    out = (("tau_act", 3),) if scenario.rate_limited else ()
    if scenario.actuators.anti_windup:
        out += (("xi1", 3), ("xi2", 3))
    return out


__all__ += ["observer_graph", "lower_graph", "upper_function", "lower_function", "extra_fields",
            "current_horizon"]


def kernel_functions(scenario: Scenario, alpha_dot: str = "formula") -> dict[str, ca.Function]:
    """The per-agent SX kernels the network is composed of, by name.

    ``observer`` (3)(4), ``rbf`` S(ν) (15), ``controller_core`` (9)(10)(13)(16),
    ``plant_<id>`` (1) and ``F_<id>`` (14); with ``[current]`` also ``plant_current_<id>``
    and ``current(t) -> (v_c, v_c_dot)``, with ``[waves]`` ``wave_force(t) -> (tau_w)``. These are what :mod:`formlearn_sym.compile`
    turns into C; everything between them (sums over neighbours, ŴᵀS, the adaptation
    law 17) stays as MX matrix operations.
    """
    g = scenario.gains
    out = {
        "observer": observer_function(g.beta1, g.beta2),
        "rbf": rbf_function(scenario.lattice),
        "controller_core": controller_core_function(alpha_dot=alpha_dot),
    }
    for a in scenario.agents:
        out[f"plant_{a.id}"] = plant_function(a)
        out[f"F_{a.id}"] = unknown_dynamics_function(a)
        if scenario.current.enabled:
            out[f"plant_current_{a.id}"] = plant_with_current_function(a)
    # the sea's realisations (seeded) are baked in: one per scenario
    if scenario.current.enabled:
        out["current"] = current_signal(scenario.current, current_horizon(scenario)).function()
    if scenario.waves.enabled:
        out["wave_force"] = wave_train(scenario.waves).function()
    return out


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
        The kernels of :func:`kernel_functions`, possibly compiled
        (:func:`formlearn_sym.compile.compile_functions`); default: built here, run in
        CasADi's virtual machine.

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
    lay = StateLayout(N, nn, with_weights=(mode == "learning"), extra_fields=extra_fields(sc))
    g = sc.gains

    x = ca.MX.sym("x", lay.size)
    blocks = (([("W", N * nn * 3)] if mode == "experience" else [])
              + ([("t0", 1)] if sc.time_varying else [])
              + ([("nav", 6 * N)] if sc.navigation.enabled else []))
    n_params = sum(n for _, n in blocks)
    p = ca.MX.sym("p", n_params)
    block = _blocks_of(p, blocks)
    t = ca.MX.sym("t") if sc.time_varying else None
    extra = ([block["t0"] + t] if t is not None else []) + \
        ([ca.reshape(block["nav"], 6, N)] if "nav" in block else [])

    agent_states = ca.reshape(x[lay.n_weights: lay.agents_stop], AGENT_BLOCK, N)
    extra_states = ca.reshape(x[lay.agents_stop: lay.leader.start], lay.n_extra, N)
    chi0 = x[lay.leader]
    upper = upper_function(sc, kern)
    # inlined: the rhs graph is the blocks' own graph (no call nodes, so the generated C
    # stays as small as when the graph was written out here)
    obs_dot, chi0_dot, refs = upper.call([agent_states[6:AGENT_BLOCK, :], chi0], True, False)

    if mode == "learning":
        W = ca.reshape(x[: lay.n_weights], nn, 3 * N)
    elif mode == "experience":
        W = ca.reshape(block["W"], nn, 3 * N)
    else:
        W = None
    lower = lower_function(sc, kern, None if W is None else W.sparsity())
    lower_in = agent_states[0:6, :] if not lay.n_extra else ca.vertcat(agent_states[0:6, :], extra_states)
    low = lower.call([lower_in, refs, *([] if W is None else [W]), *extra], True, False)
    l_dot, S, tau, z1, z2, WS, Fs, z2_train = low
    ref = refs[0:3, :]

    parts = []
    if mode == "learning":
        # eq. (17) for all agents at once: Ŵ̇_i = −Γ (S_i z2_iᵀ + σ Ŵ_i)
        adapt = adaptation_function(nn).map(N)
        W_dot = adapt(S, z2_train, W, ca.DM([g.Gamma] * N).T, ca.DM([g.sigma] * N).T)
        parts.append(ca.vec(W_dot))
    parts.append(ca.vec(ca.vertcat(l_dot[0:6, :], obs_dot)))
    if lay.n_extra:
        parts.append(ca.vec(l_dot[6:, :]))
    parts.append(chi0_dot)
    xdot = ca.vertcat(*parts)

    ins, names = ([x, p, t], ["x", "p", "t"]) if t is not None else ([x, p], ["x", "p"])
    rhs = ca.Function("network_rhs", ins, [xdot], names, ["x_dot"])
    outputs = ca.Function(
        "network_outputs", ins, [tau, z1, z2, WS, Fs, ref],
        names, ["tau", "z1", "z2", "WS", "F", "eta_ref"],
    )
    return Network(sc, mode, lay, rhs, outputs, n_params, kern, upper, lower, tuple(blocks),
                   t is not None)


def _blocks_of(p, blocks) -> dict:
    """The named blocks of the parameter vector ``p`` (MX), by :attr:`Network.p_blocks`."""
    out, off = {}, 0
    for name, n in blocks:
        out[name] = p[off: off + n]
        off += n
    return out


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


__all__ += ["converge_estimates"]

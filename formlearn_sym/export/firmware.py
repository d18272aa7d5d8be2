"""What one AUV's onboard computer runs: the per-agent firmware step as a CasADi Function.

The continuous closed loop of :mod:`formlearn_sym.network.assembly` is cut at the agent boundary
and discretized on purpose with the sample period ``h`` (an input, so one build serves
any rate). One call at t_k maps

    (h, neighbour messages m_j(t_k), a_ij, η(t_k), ν(t_k), χ̂(t_k), Â(t_k), Ŵ(t_k))
        ↦ (τ_k, χ̂(t_k+1), Â(t_k+1), Ŵ(t_k+1), m_i(t_k+1), z1_k)

Discretization (:data:`DISCRETIZATION` is the same text, copied into the C header):

* **Controller (16)/(27)**: evaluated at t_k from the measured η, ν and the observer
  state; τ_k is held over [t_k, t_k+h) (zero-order hold, the actuator's behaviour).
  With thrust limits (``[actuators] tau_max``) the step returns sat(τ_k), clamped in C
  (:func:`saturated_command`); (17) still trains on z2.
  χ̂̇ and χ̂̈ come from the observer right-hand side at t_k with the neighbours'
  messages, exactly as in the continuous loop.
* **Observer (3)(4)**: classical RK4 over [t_k, t_k+h] on (χ̂, Â) with the neighbours'
  information extrapolated from their messages: χ̂_j(t_k+s) = χ̂_j + s χ̂̇_j (first-order
  hold, using the broadcast derivative), Â_j held (zero-order hold; Â_j is not
  differentiated on the wire). RK4 is stable here with margin (h·β1·deg ≈ 0.1 at 10 ms).
  Eq. (4) is linear in Â with Â_j held, so Â's RK4 stages are evaluated in closed form
  (:func:`_observer_rk4`). One SX kernel shared by the agents, :func:`observer_step_function`.
* **Adaptation (17)**: exact for the held regressor: with S = S(ν_k) and z2 = z2_k held,
  Ŵ(t_k+h) = φ Ŵ − ((1 − φ)/σ) S z2ᵀ, φ = exp(−Γσh) (``expm1`` keeps 1 − φ accurate).
  ŴᵀS and Ŵ(t_k+h) come from one pass over Ŵ, axis by axis from the lattice's
  Gaussian factors (:mod:`~formlearn_sym.export.nnkernel`; S(ν) is never formed); z2
  does not depend on ŴᵀS, so the learning step evaluates (16) without its network term
  and adds ŴᵀS last.
* **Anti-windup** (``[actuators] anti_windup``, learning step only): the auxiliary system
  ξ̇1 = −K1 ξ1 + J(ψ) ξ2, ξ̇2 = M⁻¹(−Jᵀ(ψ) ξ1 − K2 ξ2 + Δτ) of
  :func:`~formlearn_sym.sea.actuators.anti_windup_rates` is a state of the step (input
  ``xi``, output ``xi_next``, after the other outputs), integrated by RK4 over [t_k, t_k+h]
  with ψ_k and Δτ_k = τ_delivered − τ_cmd held, and (17) trains on z2 − ξ2. τ_delivered is
  sat(τ_cmd) from the step's own clamp, or, with rate-limited thrusters
  (``actuators.rate_max``), the thrust the actuators report (input ``tau_applied``).
* **Message**: the step returns the message for t_k+1 (its own χ̂, Â at t_k+1 and χ̂̇
  evaluated there with the extrapolated neighbour information), so in a synchronous
  network every agent uses, at t_k, messages that describe t_k: no one-sample delay and
  no algebraic loop between agents. :func:`message_function` forms the first message
  (boot) from the neighbours' first 42 entries, on which χ̂̇ alone depends.

Messages arrive in a fixed number of slots (the graph's largest in-degree); slot s
carries a message and a weight a_ij, weight 0 meaning an unused slot (its message must
be finite, e.g. zeros: 0·x contributes exactly 0). One signature serves every agent.
Agent-specific data (M_i, d_i; K1, K2, Γ, σ, β1, β2 of the scenario; W̄_i for (27)) is
compiled in as constants.
"""

from __future__ import annotations

from dataclasses import dataclass

import casadi as ca
import numpy as np

from ..lower.adaptation import adaptation_function
from ..lower.controller import controller_core_function
from ..lower.plant import plant_function
from ..lower.rbf import rbf_function
from ..scenario import Agent, Scenario
from ..sea.wave_filter import step_filter
from ..upper.graph import Digraph
from ..upper.observer import MESSAGE_SIZE, leader_message, message_layout, observer_function
from .firmware_sea import anti_windup_inputs, anti_windup_step, rk4, saturated_command
from .nnkernel import nn_factors_function, nn_learning_function, nn_output_function

__all__ = [
    "DISCRETIZATION",
    "STEP_MODES",
    "Kernels",
    "make_kernels",
    "observer_step_function",
    "n_slots",
    "slot_table",
    "controller_block_function",
    "experience_controller_function",
    "firmware_step_function",
    "saturated_command",
    "anti_windup_step",
    "message_function",
    "leader_step_function",
    "leader_message_function",
    "block_functions",
    "firmware_functions",
]

#: Firmware variants: adaptive learning (16)(17) or experience with W̄ compiled in (27).
STEP_MODES = ("learning", "experience")

DISCRETIZATION = """\
Discretization of the firmware step (sample period h is an input):
  controller (16)/(27): evaluated at t_k from measured eta, nu and the observer state;
    tau_k is held over [t_k, t_k+h) (zero-order hold).
  observer (3)(4): classical RK4 over [t_k, t_k+h] on (chi_hat, A_hat); neighbour
    chi_hat_j extrapolated with the broadcast derivative (first-order hold),
    neighbour A_hat_j held (zero-order hold); (4) is then linear in A_hat, whose
    stages are evaluated in closed form.
  adaptation (17): exact for the held regressor S(nu_k) and z2_k:
    W(t_k+h) = phi W - ((1 - phi)/sigma) S z2^T,  phi = exp(-Gamma sigma h).
  network: W^T S(nu) and W(t_k+h) in one pass over W, from the lattice's Gaussian
    factors (S(nu) is never formed; hand-written C, see the manifest's "kernels").
  message: the step returns this agent's message for t_{k+1} (chi_hat, vec A_hat
    column-major, chi_hat_dot at t_{k+1}); at t_k every agent uses messages that
    describe t_k. The first message comes from the *_message function.
  slots: messages arrive in a fixed number of slots, each with weight a_ij
    (0 = unused slot; its message must be finite, e.g. zeros).
  buffers: outputs must not alias inputs (use two state buffers and swap).
"""


@dataclass(frozen=True)
class Kernels:
    """The shared SX kernels the MX firmware graphs call (generated once in C).

    Attributes
    ----------
    observer : casadi.Function
        Eqs. (3)(4), :func:`~formlearn_sym.upper.observer.observer_function`.
    rbf : casadi.Function
        S(ν) of eq. (15), :func:`~formlearn_sym.lower.rbf.rbf_function`.
    controller_core : casadi.Function
        Eqs. (9)(10)(13)(16) with ŴᵀS as input,
        :func:`~formlearn_sym.lower.controller.controller_core_function`.
    observer_step : casadi.Function
        The observer over one period with the slot sum, :func:`observer_step_function`.
    nn_factors, nn_output, nn_learning : casadi.Function
        The lattice's Gaussian factors of ν, ŴᵀS(ν) from them, and ŴᵀS(ν) with law (17)
        over a period (:mod:`~formlearn_sym.export.nnkernel`; their C is hand-written).
    slots : int
        The number of message slots ``observer_step`` takes.
    """

    observer: ca.Function
    rbf: ca.Function
    controller_core: ca.Function
    observer_step: ca.Function
    nn_factors: ca.Function
    nn_output: ca.Function
    nn_learning: ca.Function
    slots: int


def make_kernels(scenario: Scenario, prefix: str = "fl") -> Kernels:
    """Build the shared kernels of ``scenario`` with C names ``<prefix>_observer`` etc."""
    g = scenario.gains
    observer = observer_function(g.beta1, g.beta2, name=f"{prefix}_observer")
    K = n_slots(scenario)
    return Kernels(
        observer=observer,
        rbf=rbf_function(scenario.lattice, name=f"{prefix}_rbf"),
        controller_core=controller_core_function(name=f"{prefix}_controller_core"),
        observer_step=observer_step_function(observer, g.beta2, K, name=f"{prefix}_observer_step"),
        nn_factors=nn_factors_function(scenario.lattice, name=f"{prefix}_nn_factors"),
        nn_output=nn_output_function(scenario.lattice, name=f"{prefix}_nn_output"),
        nn_learning=nn_learning_function(scenario.lattice, name=f"{prefix}_nn_learning"),
        slots=K,
    )


def observer_step_function(observer: ca.Function, beta2: float, slots: int,
                           name: str = "observer_step") -> ca.Function:
    """The observer part of the firmware step, one flat kernel shared by the agents.

    From the slots it forms Σ_j a_ij m_j and the in-degree, evaluates (3)(4) at t_k (the
    controller's η̂̇_0 and η̂̈_0), integrates them over [t_k, t_k + h] by RK4 with the
    neighbours extrapolated (:func:`_observer_rk4`) and forms the message for t_k+1.
    Built as an MX graph around ``observer`` (gain β2 of eq. (4) given again for the
    closed-form Â stages) and expanded to SX: one function of scalar code instead of a
    loop per vector operation.

    Returns
    -------
    casadi.Function
        ``(h, nbr_msgs[48×K], nbr_weights[K], chi_hat[6], A_hat[6×6]) -> (eta_ref_dot[3],
        eta_ref_ddot[3], chi_hat_next[6], A_hat_next[6×6], msg[48])``: the first three
        entries of χ̂̇ and χ̂̈ at t_k, then the state and the message at t_k + h.
    """
    h = ca.MX.sym("h")
    msgs, weights = _slot_inputs(slots)
    chi, A = ca.MX.sym("chi_hat", 6), ca.MX.sym("A_hat", 6, 6)
    lay = message_layout()
    nbr = ca.mtimes(msgs, weights)  # Σ_j a_ij m_j
    deg = ca.sum1(weights)
    nbr_chi, nbr_rest, nbr_chi_dot = nbr[lay["chi_hat"]], nbr[6:MESSAGE_SIZE], nbr[lay["chi_hat_dot"]]

    def nbr_at(s):
        # neighbours' information at t_k + s: chi_hat_j first-order hold, the rest held
        return nbr if s is None else ca.vertcat(nbr_chi + s * nbr_chi_dot, nbr_rest)

    k1c, k1A, chi_ddot, _ = observer(chi, A, nbr_at(None), deg)
    chi_next, A_next, msg_next = _observer_rk4(observer, beta2, chi, A, k1c, k1A, nbr_at,
                                               deg, h)
    return ca.Function(name, [h, msgs, weights, chi, A],
                       [k1c[0:3], chi_ddot[0:3], chi_next, A_next, msg_next],
                       ["h", "nbr_msgs", "nbr_weights", "chi_hat", "A_hat"],
                       ["eta_ref_dot", "eta_ref_ddot", "chi_hat_next", "A_hat_next",
                        "msg"]).expand()


def n_slots(scenario: Scenario) -> int:
    """Number of message slots of the firmware: the digraph's largest in-degree."""
    return Digraph(scenario.n_agents, scenario.edges).max_in_neighbours


def slot_table(scenario: Scenario, agent_id: int) -> tuple[list[int], list[float]]:
    """The node each of agent ``agent_id``'s :func:`n_slots` message slots hears (0 the
    leader, -1 unused) and its weight a_ij (0 unused): the one order the header, the SIL,
    the FMI units and the fleet share."""
    g = Digraph(scenario.n_agents, scenario.edges)
    nb, K = g.neighbours(agent_id), g.max_in_neighbours
    return [j for j, _ in nb] + [-1] * (K - len(nb)), [w for _, w in nb] + [0.0] * (K - len(nb))


def _agent(scenario: Scenario, agent_id: int) -> Agent:
    for a in scenario.agents:
        if a.id == agent_id:
            return a
    raise KeyError(f"no agent with id {agent_id} (ids: {[a.id for a in scenario.agents]})")


def _nn_output(W, S):
    """ŴᵀS as S ᵀ W (one 512-vector transpose instead of a 512×3 one)."""
    return ca.mtimes(S.T, W).T


def controller_block_function(scenario: Scenario, kernels: Kernels,
                              name: str = "fl_controller") -> ca.Function:
    """The DDL controller (16), generic over agents, composed as the network composes it.

    Same inputs and outputs as :func:`~formlearn_sym.lower.controller.controller_function`
    (``eta, nu, eta_ref, eta_ref_dot, eta_ref_ddot, offset, W, M, K1, K2`` →
    ``tau, z1, z2, alpha, alpha_dot, WS, S``), but built from MX around the SX kernels,
    so the C code is a loop over the neurons instead of 3·N_n unrolled products.
    """
    nn = scenario.lattice.size
    sym = {
        "eta": ca.MX.sym("eta", 3), "nu": ca.MX.sym("nu", 3),
        "eta_ref": ca.MX.sym("eta_ref", 3), "eta_ref_dot": ca.MX.sym("eta_ref_dot", 3),
        "eta_ref_ddot": ca.MX.sym("eta_ref_ddot", 3), "offset": ca.MX.sym("offset", 3),
        "W": ca.MX.sym("W", nn, 3), "M": ca.MX.sym("M", 3, 3),
        "K1": ca.MX.sym("K1", 3, 3), "K2": ca.MX.sym("K2", 3, 3),
    }
    S = kernels.rbf(sym["nu"])
    WS = _nn_output(sym["W"], S)
    tau, z1, z2, alpha, adot = kernels.controller_core(
        sym["eta"], sym["nu"], sym["eta_ref"], sym["eta_ref_dot"], sym["eta_ref_ddot"],
        sym["offset"], WS, sym["M"], sym["K1"], sym["K2"])
    names = list(sym)
    return ca.Function(name, [sym[k] for k in names], [tau, z1, z2, alpha, adot, WS, S],
                       names, ["tau", "z1", "z2", "alpha", "alpha_dot", "WS", "S"])


def experience_controller_function(scenario: Scenario, agent_id: int, W_bar: np.ndarray,
                                   kernels: Kernels, name: str | None = None) -> ca.Function:
    """The constant-weight controller (27) of one agent, W̄_i compiled in as static data.

    Parameters
    ----------
    scenario : Scenario
    agent_id : int
    W_bar : (N_n, 3) array
        The agent's learned weights W̄_i (eq. 24).
    kernels : Kernels
    name : str, optional
        Default ``fl_controller_exp_<id>``.

    Returns
    -------
    casadi.Function
        ``(eta, nu, eta_ref, eta_ref_dot, eta_ref_ddot) -> (tau, z1, z2, alpha, alpha_dot, WS)``
        with the agent's M_i, d_i and the scenario's K1, K2 baked in.
    """
    a = _agent(scenario, agent_id)
    g = scenario.gains
    Wb = np.asarray(W_bar, float)
    if Wb.shape != (scenario.lattice.size, 3):
        raise ValueError(f"W_bar of agent {agent_id}: shape {Wb.shape}, "
                         f"expected ({scenario.lattice.size}, 3)")
    ins = {k: ca.MX.sym(k, 3) for k in ("eta", "nu", "eta_ref", "eta_ref_dot", "eta_ref_ddot")}
    S = kernels.rbf(ins["nu"])
    WS = ca.mtimes(ca.DM(Wb.T), S)
    tau, z1, z2, alpha, adot = kernels.controller_core(
        ins["eta"], ins["nu"], ins["eta_ref"], ins["eta_ref_dot"], ins["eta_ref_ddot"],
        ca.DM(a.offset), WS, ca.DM(a.hydro.mass_matrix()), ca.DM(g.K1), ca.DM(g.K2))
    return ca.Function(name or f"fl_controller_exp_{agent_id}", list(ins.values()),
                       [tau, z1, z2, alpha, adot, WS], list(ins),
                       ["tau", "z1", "z2", "alpha", "alpha_dot", "WS"])


def _slot_inputs(K: int):
    msgs = ca.MX.sym("nbr_msgs", MESSAGE_SIZE, K)
    weights = ca.MX.sym("nbr_weights", K)
    return msgs, weights


def firmware_step_function(scenario: Scenario, agent_id: int, mode: str = "learning",
                           W_bar: np.ndarray | None = None, kernels: Kernels | None = None,
                           name: str | None = None, slots: int | None = None) -> ca.Function:
    """One firmware step of agent ``agent_id`` (see the module docstring for the scheme).

    Parameters
    ----------
    scenario : Scenario
    agent_id : int
        Agent whose M_i and d_i are compiled in.
    mode : {"learning", "experience"}
        ``learning``: (3)(4)(16)(17), Ŵ is state. ``experience``: (3)(4)(27), W̄_i
        compiled in as static data, no weight state.
    W_bar : (N_n, 3) array
        The agent's W̄_i; required for ``experience``.
    kernels : Kernels, optional
        Shared kernels (pass the same object for all agents so C has one copy).
    name : str, optional
        Default ``fl_step_<mode>_<id>``.
    slots : int, optional
        Number of message slots; default :func:`n_slots`.

    Returns
    -------
    casadi.Function
        Inputs ``h`` (1), ``nbr_msgs`` (48×K, one message per column), ``nbr_weights``
        (K), ``eta`` (3), ``nu`` (3), ``chi_hat`` (6), ``A_hat`` (6×6), and ``W``
        (N_n×3, learning only). Outputs ``tau`` (3), ``chi_hat_next`` (6),
        ``A_hat_next`` (6×6), ``W_next`` (N_n×3, learning only), ``msg`` (48, for
        t_k+1) and ``z1`` (3, tracking error at t_k, telemetry). With
        ``actuators.anti_windup`` the learning step also takes ``xi`` (6) and, with
        ``actuators.rate_max``, ``tau_applied`` (3, the thrust delivered at t_k), and
        returns ``xi_next`` (6), after the others. With ``[wave_filter]`` (harmonic
        variant) both steps then take ``wave_filter`` (6 per frequency, zero at start) and
        return ``wave_filter_next``, last (:func:`formlearn_sym.sea.wave_filter.step_filter`).
    """
    if mode not in STEP_MODES:
        raise ValueError(f"mode must be one of {STEP_MODES}, got {mode!r}")
    if mode == "experience" and W_bar is None:
        raise ValueError("the experience step needs W_bar")
    kern = kernels or make_kernels(scenario)
    a = _agent(scenario, agent_id)
    g = scenario.gains
    nn = scenario.lattice.size
    K = slots or n_slots(scenario)
    if mode == "experience":
        W_bar = np.asarray(W_bar, float)
        if W_bar.shape != (nn, 3):
            raise ValueError(f"W_bar of agent {agent_id}: shape {W_bar.shape}, expected ({nn}, 3)")
    obs_step = kern.observer_step if K == kern.slots else observer_step_function(
        kern.observer, g.beta2, K, name=f"{kern.observer_step.name()}_{K}")

    h = ca.MX.sym("h")
    msgs, weights = _slot_inputs(K)
    eta, nu = ca.MX.sym("eta", 3), ca.MX.sym("nu", 3)
    chi, A = ca.MX.sym("chi_hat", 6), ca.MX.sym("A_hat", 6, 6)
    W = ca.MX.sym("W", nn, 3) if mode == "learning" else None

    # the observer over the period; the controller at t_k with its quantities at t_k
    ref_dot, ref_ddot, chi_next, A_next, msg_next = obs_step(h, msgs, weights, chi, A)

    E = kern.nn_factors(nu)

    tau, z1, W_next, extra_in, extra_out = _control_step(scenario, a, kern, mode, h, eta, nu,
                                                         chi[0:3], ref_dot, ref_ddot, E, W, W_bar)

    ins = [("h", h), ("nbr_msgs", msgs), ("nbr_weights", weights), ("eta", eta), ("nu", nu),
           ("chi_hat", chi), ("A_hat", A)] + ([("W", W)] if mode == "learning" else [])
    outs = [("tau", tau), ("chi_hat_next", chi_next), ("A_hat_next", A_next)] \
        + ([("W_next", W_next)] if mode == "learning" else []) + [("msg", msg_next), ("z1", z1)]
    # appended last, so the positions of the paper's inputs and outputs do not move
    ins, outs = ins + extra_in, outs + extra_out
    return ca.Function(name or f"fl_step_{mode}_{agent_id}", [v for _, v in ins],
                       [v for _, v in outs], [n for n, _ in ins], [n for n, _ in outs])


def _control_step(scenario: Scenario, a: Agent, kern: Kernels, mode: str, h, eta, nu, eta_ref,
                  ref_dot, ref_ddot, E, W, W_bar):
    """(16) or (27) at t_k and, learning, law (17) over the period; with the options the
    thrust limits, the anti-windup state and the harmonic wave filter (τ − τ̂_w).

    Returns (τ, z1, Ŵ(t_k+h) or None, extra inputs, extra outputs)."""
    g = scenario.gains
    wfilt = step_filter(scenario)  # [wave_filter]: τ − τ̂_w, the resonators a state (None: off)

    def core(WS):
        WS = WS if wfilt is None else WS - wfilt.tau_hat
        return kern.controller_core(eta, nu, eta_ref, ref_dot, ref_ddot, ca.DM(a.offset), WS,
                                    ca.DM(a.hydro.mass_matrix()), ca.DM(g.K1), ca.DM(g.K2))

    W_next = None
    if mode == "experience":
        tau_cmd, z1, z2, _, _ = core(kern.nn_output(E, ca.DM(W_bar)))
    else:  # z2 does not depend on ŴᵀS: (16) without it, then one pass over Ŵ
        tau_0, z1, z2, _, _ = core(ca.DM.zeros(3))
    extra_in, xi = anti_windup_inputs(scenario, mode)
    extra_out = []
    if xi is not None:
        z2 = z2 - xi[3:6]
    if mode == "learning":
        WS, W_next = kern.nn_learning(E, W, W, *_adaptation_coefficients(z2, g.Gamma, g.sigma, h))
        tau_cmd = tau_0 + WS
    tau = saturated_command(scenario, a.id, tau_cmd)
    if xi is not None:
        delivered = extra_in[1][1] if scenario.rate_limited else tau
        extra_out.append(("xi_next", anti_windup_step(a.hydro.mass_matrix(), g.K1, g.K2, eta[2],
                                                      xi, delivered - tau_cmd, h)))
    if wfilt is not None:  # input wave_filter, output wave_filter_next, after the others
        extra_in.append(("wave_filter", wfilt.q))
        extra_out.append(("wave_filter_next", wfilt.next(z2, h)))
    return tau, z1, W_next, extra_in, extra_out


def _observer_rk4(observer: ca.Function, beta2: float, chi, A, k1c, k1A, nbr_at, deg, h):
    """Observer (3)(4) over one period: RK4 with the neighbours' information extrapolated
    from their messages (first stage given); returns χ̂, Â and the message at t_k + h.

    Eq. (4) is linear in Â with the neighbours' Â_j held, Â̇ = D − β2·deg·(Â − Â(t_k)),
    D = Â̇(t_k), so RK4's stages are Â + α_s D in closed form: α = h/2, (h/2)(1 − c/2),
    h(1 − c/2 + c²/4) and, for Â(t_k + h), h(1 − c/2 + c²/6 − c³/24) with c = β2·deg·h
    (the same numbers as four evaluations of (4), up to round-off, for a third of the
    operations)."""
    half = h / 2
    c = beta2 * deg * h
    A2 = A + half * k1A
    A3 = A + (half * (1 - c / 2)) * k1A
    A4 = A + (h * (1 - c / 2 + c * c / 4)) * k1A
    k2c = observer(chi + half * k1c, A2, nbr_at(half), deg)[0]
    k3c = observer(chi + half * k2c, A3, nbr_at(half), deg)[0]
    k4c = observer(chi + h * k3c, A4, nbr_at(h), deg)[0]
    chi_next = chi + (h / 6) * (k1c + 2 * k2c + 2 * k3c + k4c)
    A_next = A + (h * (1 - c / 2 + c * c / 6 - c * c * c / 24)) * k1A
    _, _, _, msg_next = observer(chi_next, A_next, nbr_at(h), deg)
    return chi_next, A_next, msg_next


def _adaptation_coefficients(z2, Gamma: float, sigma: float, h):
    """(g, φ) of eq. (17) over one period, exact for the held S(ν_k), z2_k:
    Ŵ⁺ = φŴ + S gᵀ with φ = exp(−Γσh), g = −((1 − φ)/σ) z2 (``expm1``: 1 − φ accurate)."""
    gs = Gamma * sigma
    phi = ca.exp(-gs * h)
    one_minus_phi_over_sigma = -ca.expm1(-gs * h) / sigma
    return -one_minus_phi_over_sigma * z2, phi


def message_function(scenario: Scenario, kernels: Kernels | None = None,
                     name: str = "fl_message", slots: int | None = None) -> ca.Function:
    """An agent's current message from its state and its neighbours' messages (boot).

    χ̂̇ depends only on the neighbours' first 42 message entries (χ̂_j, Â_j), so at
    start-up every agent may broadcast ``[χ̂, vec Â, 0]`` once, then the output of this
    function: exact after one exchange, on any digraph.

    Returns
    -------
    casadi.Function
        ``(nbr_msgs[48×K], nbr_weights[K], chi_hat[6], A_hat[6×6]) -> (msg[48])``.
    """
    kern = kernels or make_kernels(scenario)
    K = slots or n_slots(scenario)
    msgs, weights = _slot_inputs(K)
    chi, A = ca.MX.sym("chi_hat", 6), ca.MX.sym("A_hat", 6, 6)
    _, _, _, msg = kern.observer(chi, A, ca.mtimes(msgs, weights), ca.sum1(weights))
    return ca.Function(name, [msgs, weights, chi, A], [msg],
                       ["nbr_msgs", "nbr_weights", "chi_hat", "A_hat"], ["msg"])


def leader_message_function(scenario: Scenario, name: str = "fl_leader_message") -> ca.Function:
    """``(chi0[6]) -> (msg[48])``: the virtual leader's broadcast m_0 = [χ0, vec A0, A0 χ0]."""
    chi0 = ca.SX.sym("chi0", 6)
    return ca.Function(name, [chi0], [leader_message(np.asarray(scenario.leader.A0), chi0)],
                       ["chi0"], ["msg"])


def leader_step_function(scenario: Scenario, name: str = "fl_leader_step") -> ca.Function:
    """The virtual leader (2) as firmware: RK4 on χ̇0 = A0 χ0 and the message for t_k+1.

    For a neutrally stable A0 with frequency ω the RK4 amplitude error per step is
    O((ωh)⁶) (1e-18 at ω = 0.1 rad/s, h = 10 ms).

    Returns
    -------
    casadi.Function
        ``(h, chi0[6]) -> (chi0_next[6], msg[48])``.
    """
    A0 = ca.DM(np.asarray(scenario.leader.A0, float))
    h = ca.SX.sym("h")
    x = ca.SX.sym("chi0", 6)
    xn = rk4(lambda v: ca.mtimes(A0, v), x, h)
    return ca.Function(name, [h, x], [xn, leader_message(np.asarray(scenario.leader.A0), xn)],
                       ["h", "chi0"], ["chi0_next", "msg"])


def block_functions(scenario: Scenario, W_bar: np.ndarray | None,
                    kernels: Kernels | None = None) -> list[ca.Function]:
    """The building blocks: observer (3)(4), controller (16), adaptation (17),
    constant-weight controller (27) per agent (if ``W_bar`` is given), plant (1) per agent.

    Parameters
    ----------
    W_bar : (N, N_n, 3) array or None
    """
    kern = kernels or make_kernels(scenario)
    out = [kern.observer, controller_block_function(scenario, kern),
           adaptation_function(scenario.lattice.size, name="fl_adaptation")]
    if W_bar is not None:
        out += [experience_controller_function(scenario, a.id, W_bar[k], kern)
                for k, a in enumerate(scenario.agents)]
    out += [plant_function(a, name=f"fl_plant_{a.id}") for a in scenario.agents]
    return out


def firmware_functions(scenario: Scenario, W_bar: np.ndarray | None, prefix: str = "fl",
                       kernels: Kernels | None = None) -> list[ca.Function]:
    """All firmware Functions with C names ``<prefix>_...``.

    ``<prefix>_step_learning_<id>`` for every agent, ``<prefix>_step_experience_<id>`` if
    ``W_bar`` (N, N_n, 3) is given, ``<prefix>_message`` (boot message),
    ``<prefix>_leader_step`` and ``<prefix>_leader_message`` (the virtual leader).
    """
    kern = kernels or make_kernels(scenario, prefix)
    out = [firmware_step_function(scenario, a.id, "learning", kernels=kern,
                                  name=f"{prefix}_step_learning_{a.id}")
           for a in scenario.agents]
    if W_bar is not None:
        out += [firmware_step_function(scenario, a.id, "experience", W_bar=W_bar[k], kernels=kern,
                                       name=f"{prefix}_step_experience_{a.id}")
                for k, a in enumerate(scenario.agents)]
    out += [message_function(scenario, kern, name=f"{prefix}_message"),
            leader_step_function(scenario, name=f"{prefix}_leader_step"),
            leader_message_function(scenario, name=f"{prefix}_leader_message")]
    return out

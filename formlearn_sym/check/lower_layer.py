"""The lower layer beyond the paper's theorems: local stability and the thrust to hold the orbit.

Theorems 1–2 are sufficient conditions about the observers and the tracking errors; they say
nothing about how violent the learning transient is. This module looks at the lower layer of
each agent — plant (1) with controller (16) — from the same CasADi graphs the network is
built from (:func:`formlearn_sym.network.upper.observer_graph`, :func:`~formlearn_sym.network.lower.lower_graph`):

* **Local stability** (a LOCAL condition): the eigenvalues of the (η, ν) Jacobian of the
  closed loop with Ŵ = 0 at the initial state (the observers as a run starts them,
  ``leader.estimates0``: at zero, or converged to the leader) and along
  the reference orbit (z = 0, observers converged, sampled over one leader period). A positive
  real part λ means small deviations grow like e^{λt} there.

  It counts as a **failure** when λ outruns the adaptation law (17). Along the reference with
  Ŵ = 0 the weights' component along the regressor, y_k = S̄ᵀŴ_k, obeys ẏ_k = −Γ|S̄|² z2,k,
  and it enters the plant as M⁻¹y: an integral loop around z2 with natural frequency
  ω_learn = sqrt(Γ|S̄|²/λ_max(M)). A feedback loop cannot hold a mode that grows faster than
  its own bandwidth, so the rule is λ / ω_learn > 1 (growth rate × learning time
  1/ω_learn). On ``paper`` the reference grows at up to hundreds of 1/s against ω_learn ≈ 2 1/s;
  on ``scaled`` at 0.2 1/s against ω_learn ≈ 1.3 1/s, and its learning run converges.

* **Thrust** (a NECESSARY condition): τ_ref = M ν̇_ref + F(η_ref, ν_ref), the generalized force
  that keeps an agent exactly on its reference, per agent and axis (N, N, N·m); with thrust
  limits ``tau_max`` the margin tau_max − max|τ_ref| must be ≥ 0, or no controller can hold
  the orbit.
"""

from __future__ import annotations

import math

import casadi as ca
import numpy as np

from ..errors import ScenarioError
from ..linalg import expm
from ..lower.controller import virtual_control
from ..network.kernels import kernel_functions
from ..network.lower import lower_graph
from ..network.params import number_dm, param_layout
from ..network.upper import observer_graph
from ..scenario import Scenario
from ..sea.waves import wave_train
from .inputs import heading_findings, leader_matrix, leader_state, scenario_graph
from .report import AgentLowerLayer, AgentThrust, Finding, LowerLayerReport, ThrustReport
from .text import fmt_c, fmt_rate, fmt_reals

__all__ = ["DEFAULT_ORBIT_SAMPLES", "DEFAULT_THRUST_SAMPLES", "LEARNING_MARGIN", "THRUST_AXES",
           "observer_reference_function", "reference_state_function", "lower_layer_function",
           "reference_orbit", "check_lower_layer", "reference_thrust", "sea_thrust_function",
           "initial_estimates_text",
           "SEA_SAMPLES_PER_PERIOD"]

#: Samples of the reference orbit (one leader period) for the eigenvalues.
DEFAULT_ORBIT_SAMPLES = 16
#: Samples of the reference orbit for max |τ_ref| and its RMS (uniform samples of a smooth
#: periodic signal: the RMS converges spectrally, the max is within 1 − cos(π/128) ≈ 3e-4).
DEFAULT_THRUST_SAMPLES = 128
#: Names of the axes of τ in the thrust findings.
THRUST_AXES = ("X (surge force)", "Y (sway force)", "N (yaw moment)")
#: Failure when growth rate × learning time 1/ω_learn exceeds this.
LEARNING_MARGIN = 1.0

_STATE_NAMES = ("x", "y", "psi", "u", "v", "r")


def initial_estimates_text(sc: Scenario) -> str:
    """How the observers start, as the check's text names it."""
    if sc.leader.estimates0 == "converged":
        return 'observers converged: leader.estimates0 = "converged"'
    return 'observers at zero: leader.estimates0 = "zero"'


def _kernels(sc: Scenario, kernels: dict | None) -> dict:
    return kernels if kernels is not None else kernel_functions(sc)


def observer_reference_function(scenario: Scenario, kernels: dict | None = None) -> ca.Function:
    """The references η̂_0^i, η̂̇_0^i, η̂̈_0^i the observers (3)(4) hand to the controllers.

    Returns
    -------
    casadi.Function
        Inputs ``chi_hat`` (6×N), ``A_hat`` (36×N, vec Â_i), ``chi0`` (6); outputs
        ``eta_ref``, ``eta_ref_dot``, ``eta_ref_ddot`` (3×N).
    """
    N = scenario.n_agents
    scenario_graph(scenario)
    ch, Av, c0 = ca.MX.sym("chi_hat", 6, N), ca.MX.sym("A_hat", 36, N), ca.MX.sym("chi0", 6)
    cd, _, cdd, _ = observer_graph(scenario, _kernels(scenario, kernels), ch, Av, c0)
    return ca.Function("observer_reference", [ch, Av, c0], [ch[0:3, :], cd[0:3, :], cdd[0:3, :]],
                       ["chi_hat", "A_hat", "chi0"], ["eta_ref", "eta_ref_dot", "eta_ref_ddot"])


def reference_state_function(scenario: Scenario, kernels: dict | None = None) -> ca.Function:
    """Every agent exactly on its reference, the observers converged (χ̂_i = χ0, Â_i = A0).

    η_i = η̂_0 + d_i (z1 = 0, eq. 9) and ν_i = α_i = Jᵀ(ψ_i) η̂̇_0 (z2 = 0, eq. 10).

    Returns
    -------
    casadi.Function
        Input ``chi0`` (6); outputs ``eta``, ``nu``, ``eta_ref``, ``eta_ref_dot``,
        ``eta_ref_ddot`` (3×N).
    """
    sc = scenario
    N = sc.n_agents
    A0 = leader_matrix(sc)
    obs = observer_reference_function(sc, kernels)
    c0 = ca.MX.sym("chi0", 6)
    ref, rd, rdd = obs(ca.repmat(c0, 1, N), ca.repmat(ca.DM(A0.ravel(order="F")), 1, N), c0)
    eta = ref + ca.DM(np.array([a.offset for a in sc.agents], float).T)
    K1 = ca.DM(np.asarray(sc.gains.K1, float))
    nu = ca.horzcat(*[virtual_control(eta[2, k], ca.MX.zeros(3), rd[:, k], K1) for k in range(N)])
    return ca.Function("reference_state", [c0], [eta, nu, ref, rd, rdd],
                       ["chi0"], ["eta", "nu", "eta_ref", "eta_ref_dot", "eta_ref_ddot"])


def lower_layer_function(scenario: Scenario, kernels: dict | None = None,
                         jacobian: bool = True) -> ca.Function:
    """The lower layer of all agents, plant (1) + controller (16) with Ŵ = 0, and its Jacobian.

    Returns
    -------
    casadi.Function
        Inputs ``eta``, ``nu``, ``eta_ref``, ``eta_ref_dot``, ``eta_ref_ddot`` (3×N). Outputs
        ``eta_dot``, ``nu_dot`` (the plant receives sat(τ) under the scenario's thrust
        limits), ``tau`` the command (16) with Ŵ = 0 (before saturation), ``F`` (14) (3×N), ``S2`` = |S(ν_i)|²
        (1×N) and ``J`` (6N×6N), the Jacobian of (η̇, ν̇) in the states ordered agent by agent
        [η_1; ν_1; η_2; …] (block diagonal: agents couple only through the observers);
        without ``J`` when ``jacobian`` is false.
    """
    sc = scenario
    N, nn = sc.n_agents, sc.lattice.size
    kern = _kernels(sc, kernels)
    eta, nu = ca.MX.sym("eta", 3, N), ca.MX.sym("nu", 3, N)
    ref, rd, rdd = (ca.MX.sym(n, 3, N) for n in ("eta_ref", "eta_ref_dot", "eta_ref_ddot"))
    low = lower_graph(sc, kern, eta, nu, ca.MX.zeros(nn, 3 * N), ref, rd, rdd)
    # the command (16), not the saturated force: the thrust check compares it with τ_max
    outs = [low["eta_dot"], low["nu_dot"], low["tau_cmd"], low["F"], ca.sum1(low["S"] ** 2)]
    names = ["eta_dot", "nu_dot", "tau", "F", "S2", "J"]
    if jacobian:
        xdot = ca.vertcat(ca.vec(low["eta_dot"]), ca.vec(low["nu_dot"]))  # [vec η̇; vec ν̇]
        J = ca.horzcat(ca.jacobian(xdot, eta), ca.jacobian(xdot, nu))
        order = [s for k in range(N) for s in (*range(3 * k, 3 * k + 3),
                                               *range(3 * N + 3 * k, 3 * N + 3 * k + 3))]
        outs.append(J[order, order])
    return ca.Function("lower_layer", [eta, nu, ref, rd, rdd], outs,
                       ["eta", "nu", "eta_ref", "eta_ref_dot", "eta_ref_ddot"], names[:len(outs)])


def leader_step(A0: np.ndarray, dt: float) -> np.ndarray:
    """exp(A0 dt): the leader's (2) transition matrix over one sample spacing."""
    return expm(A0 * dt)


def reference_orbit(scenario: Scenario, samples: int) -> tuple[np.ndarray, np.ndarray, float]:
    """Times t_k = kT/samples over one leader period and χ0(t_k) = exp(A0 t_k) χ0(0).

    Returns
    -------
    (times (n,), chi0 (n, 6), period T); a leader without a period gives the single sample t = 0
    and T = nan.
    """
    A0, chi0 = leader_matrix(scenario), leader_state(scenario)
    try:
        T = float(scenario.leader.period)
    except ScenarioError:
        T = math.nan
    t = np.arange(samples) * (T / samples) if math.isfinite(T) else np.zeros(1)
    return t, _leader_states(A0, chi0, t), T


def _leader_states(A0: np.ndarray, chi0: np.ndarray, t: np.ndarray) -> np.ndarray:
    """χ0 at the uniform times ``t`` (t[0] = 0): one exp(A0 Δt), applied n times, the exact
    stepping of eq. (2) with round-off ~n·ε."""
    with np.errstate(all="ignore"):
        step = leader_step(A0, t[1] - t[0]) if t.size > 1 else np.eye(6)
        chi = np.empty((t.size, 6))
        chi[0] = chi0
        for k in range(1, t.size):
            chi[k] = step @ chi[k - 1]
    return chi


def _evaluate(sc: Scenario, kern: dict, t: np.ndarray, chi0: np.ndarray) -> dict:
    """The lower layer at the initial state (column 0) and at the reference samples."""
    N = sc.n_agents
    ref_state = reference_state_function(sc, kern).map(t.size)
    eta, nu, ref, rd, rdd = (np.asarray(v) for v in ref_state(chi0.T))
    obs = observer_reference_function(sc, kern)
    c0 = leader_state(sc)
    if sc.leader.estimates0 == "converged":  # the run starts from them (Network.initial_state)
        chi_hat0 = np.repeat(c0[:, None], N, axis=1)
        A_hat0 = np.repeat(leader_matrix(sc).ravel(order="F")[:, None], N, axis=1)
    else:
        chi_hat0, A_hat0 = np.zeros((6, N)), np.zeros((36, N))
    r0, rd0, rdd0 = (np.asarray(v) for v in obs(chi_hat0, A_hat0, c0))
    eta0 = np.array([a.eta0 for a in sc.agents], float).T
    nu0 = np.array([a.nu0 for a in sc.agents], float).T
    cat = lambda a, b: np.hstack([a, b])  # noqa: E731  initial state first, then the orbit
    f = lower_layer_function(sc, kern).map(t.size + 1)
    out = f(eta=cat(eta0, eta), nu=cat(nu0, nu), eta_ref=cat(r0, ref), eta_ref_dot=cat(rd0, rd),
            eta_ref_ddot=cat(rdd0, rdd))
    out = {k: np.asarray(v) for k, v in out.items()}
    out["S2"] = out["S2"].reshape(t.size + 1, N).T  # agents × points
    return out


def _slowest(J: np.ndarray) -> tuple[float, complex, str]:
    """(max Re λ, λ, dominant states of its eigenvector) of a 6×6 (η, ν) Jacobian."""
    if not np.all(np.isfinite(J)):
        return math.inf, complex(math.inf), "not finite"
    ev, vec = np.linalg.eig(J)
    i = int(np.argmax(ev.real))
    w = np.abs(vec[:, i])
    names = [n for n, wk in zip(_STATE_NAMES, w) if wk >= 0.3 * w.max()]
    return float(ev[i].real), complex(ev[i]), ", ".join(names)


def _agent_report(a, k: int, J: np.ndarray, S2: np.ndarray, t: np.ndarray, Gamma: float,
                  lam_M: float) -> AgentLowerLayer:
    n = J.shape[1] // J.shape[0]  # points: initial state + orbit samples
    N6 = J.shape[0]
    blocks = [J[6 * k:6 * k + 6, N6 * p + 6 * k:N6 * p + 6 * k + 6] for p in range(n)]
    pts = [_slowest(B) for B in blocks]
    with np.errstate(all="ignore"):
        omega = np.sqrt(max(Gamma, 0.0) * np.nan_to_num(S2[k], nan=0.0) / lam_M)
    ratio = [max(p[0], 0.0) / w if w > 0 else (math.inf if p[0] > 0 else 0.0)
             for p, w in zip(pts, omega)]
    j = 1 + int(np.argmax([p[0] for p in pts[1:]]))
    return AgentLowerLayer(
        id=a.id, initial_max_real=pts[0][0], initial_slowest=pts[0][1],
        reference_max_real=pts[j][0], reference_slowest=pts[j][1], reference_time=float(t[j - 1]),
        reference_start_max_real=pts[1][0], reference_mode=pts[j][2],
        learning_rate=float(np.min(omega[1:])), growth_ratio=float(max(ratio)))


def _stability_findings(sc: Scenario, agents: list[AgentLowerLayer], Gamma: float) -> list[Finding]:
    """One finding naming the worst agent and every agent beyond :data:`LEARNING_MARGIN`."""
    bad = [a for a in agents if not a.growth_ratio <= LEARNING_MARGIN]
    if not bad:
        return []
    a = max(bad, key=lambda b: b.growth_ratio)
    on_ref = a.reference_max_real >= a.initial_max_real
    lam, ev = ((a.reference_max_real, a.reference_slowest) if on_ref
               else (a.initial_max_real, a.initial_slowest))
    where = (f"on the reference orbit (z = 0, observers converged) at t = {a.reference_time:.4g} s"
             f" (mode in {a.reference_mode})" if on_ref
             else f"at the initial state ({initial_estimates_text(sc)})")
    return [Finding(
        "lower_layer.local_stability",
        f"agents {[b.id for b in bad]}: the lower layer (plant (1) + controller (16), W^ = 0) "
        f"grows faster than the adaptation law (17) can respond. Worst, agent {a.id} {where}: "
        f"eigenvalue {fmt_c(ev)}, growth {fmt_rate(lam)}, against a learning rate of "
        f"{a.learning_rate:.3g} 1/s (sqrt(Gamma |S|^2 / lambda_max(M)), Gamma = {Gamma:g}): "
        f"growth x learning time = {a.growth_ratio:.3g} > {LEARNING_MARGIN:g}. The learning "
        "transient cannot hold the orbit; this is a LOCAL (linearised) condition")]


def check_lower_layer(scenario: Scenario, samples: int = DEFAULT_ORBIT_SAMPLES,
                      kernels: dict | None = None) -> LowerLayerReport:
    """Eigenvalues of each agent's lower-layer (η, ν) Jacobian, Ŵ = 0 (a LOCAL condition).

    Parameters
    ----------
    scenario : Scenario
    samples : int
        Reference samples over one leader period.
    kernels : dict, optional
        The kernels of :func:`formlearn_sym.network.assembly.kernel_functions` (built when omitted).

    Returns
    -------
    LowerLayerReport
        Failure per agent where growth rate / ω_learn exceeds :data:`LEARNING_MARGIN`.
    """
    sc = scenario
    kern = _kernels(sc, kernels)
    t, chi0, T = reference_orbit(sc, samples)
    warns = list(heading_findings(sc))  # a heading in degrees is an initial yaw error of turns
    if not math.isfinite(T):
        warns.append(Finding("lower_layer.period", "the leader has no period (leader.period_s "
                             "unset, no oscillatory mode of A0): only t = 0 of the reference"))
    out = _evaluate(sc, kern, t, chi0)
    Gamma = float(sc.gains.Gamma)
    agents = [_agent_report(a, k, out["J"], out["S2"], t, Gamma,
                            float(np.linalg.eigvalsh(a.hydro.mass_matrix()).max()))
              for k, a in enumerate(sc.agents)]
    return LowerLayerReport(period=T, samples=int(t.size), agents=tuple(agents),
                            failures=tuple(_stability_findings(sc, agents, Gamma)),
                            initial_estimates=sc.leader.estimates0,
                            warnings=tuple(warns))


def reference_thrust(scenario: Scenario, tau_max=None, samples: int = DEFAULT_THRUST_SAMPLES,
                     kernels: dict | None = None) -> ThrustReport:
    """The thrust each agent needs to hold the reference orbit (a NECESSARY condition).

    τ_ref = M ν̇_ref + F(η_ref, ν_ref) is what (16) commands on the orbit with the true F in
    place of ŴᵀS (z = 0 there, so τ = M α̇ + F and α̇ = ν̇_ref), per agent and axis.

    Parameters
    ----------
    scenario : Scenario
    tau_max : array_like, optional
        Thrust limits |τ_k| ≤ tau_max (N, N, N·m): shape (3,) for every agent or (N, 3)
        (``formlearn check`` passes the scenario's :meth:`~formlearn_sym.scenario.Scenario.thrust_limits`).
        With them each axis gets a margin tau_max − max|τ_ref| and a failure when negative.
        ``ValueError`` for another shape or a limit that is not positive.
    samples : int
        Samples over one leader period (max and RMS).
    kernels : dict, optional

    Returns
    -------
    ThrustReport
    """
    sc = scenario
    N = sc.n_agents
    kern = _kernels(sc, kernels)
    t, chi0, T = reference_orbit(sc, samples)
    warns = []
    if sc.time_varying:  # the need depends on where the sea is when the agent is where
        t, chi0 = _sea_samples(sc, T, samples)
        warns.append(Finding(
            "thrust.sea", f"the need includes the scenario's current and waves (one seeded "
            f"realisation), evaluated along the orbit over the learning phase, 0-{t[-1]:g} s, "
            f"at {t.size} samples"))
    eta, nu, ref, rd, rdd = (np.asarray(v) for v in
                             reference_state_function(sc, kern).map(t.size)(chi0.T))
    if sc.time_varying:
        f = sea_thrust_function(sc, kern)
        gm = [_gm_pieces(sc, t)] if f.n_in() > 6 else []
        out = f.map(t.size)(eta, nu, ref, rd, rdd, t[None, :], *gm)
        tau = np.asarray(out).reshape(3, t.size, N)
    else:
        out = lower_layer_function(sc, kern, jacobian=False).map(t.size)(eta, nu, ref, rd, rdd)
        tau = (np.asarray(out[2]) + np.asarray(out[3])).reshape(3, t.size, N)  # 3 × samples × N
    limits = None
    if tau_max is not None:
        try:
            limits = np.broadcast_to(np.asarray(tau_max, float), (N, 3))
        except ValueError:
            raise ValueError(f"tau_max must have shape (3,) or ({N}, 3), got "
                             f"{np.shape(tau_max)}") from None
        if not np.all(limits > 0):
            raise ValueError("tau_max must be positive (N, N, N m; inf for no limit)")
    agents, fails = [], []
    for k, a in enumerate(sc.agents):
        tk = tau[:, :, k]
        with np.errstate(over="ignore", invalid="ignore"):  # a huge orbit: inf, then a verdict
            mx = tuple(float(v) for v in np.abs(tk).max(axis=1))
            rms = tuple(float(v) for v in np.sqrt(np.mean(tk ** 2, axis=1)))
        lim = margin = None
        if limits is not None:
            lim = tuple(float(v) for v in limits[k])
            margin = tuple(lv - m for lv, m in zip(lim, mx))
            # an unlimited axis has margin inf; a need that is not finite fails
            if min(margin) < 0 or not all(math.isfinite(m) for m in mx):
                short = [name for name, m, need in zip(THRUST_AXES, margin, mx)
                         if m < 0 or not math.isfinite(need)]
                fails.append(Finding(
                    f"thrust.agent[{a.id}]",
                    f"agent {a.id}, axis {', '.join(short)}: needs max |tau| = {fmt_reals(mx)} "
                    f"(N, N, N m) to hold the "
                    f"reference orbit, beyond tau_max = {fmt_reals(lim)} (margin "
                    f"{fmt_reals(margin)}): no controller holds this orbit (NECESSARY condition)"))
        agents.append(AgentThrust(id=a.id, max_abs=mx, rms=rms, tau_max=lim, margin=margin))
    return ThrustReport(period=T, samples=int(t.size), agents=tuple(agents), failures=tuple(fails),
                        warnings=tuple(warns))


#: Samples per period of the fastest sea component (waves, current sinusoids) in the thrust
#: check at sea: the max of a sinusoid sampled 16 times per period is within 1 − cos(π/16) ≈ 2 %.
SEA_SAMPLES_PER_PERIOD = 16
#: Most samples of the thrust check at sea: beyond, the first part of the learning phase that
#: holds this many is sampled (its span is in the ``thrust.sea`` note). The default sea needs
#: about 10,000 (1000 s at a tenth of a second); a component of period 1e-300 s would ask
#: for 10^304. Measured: about 10 s for 50,000 samples of 5 agents.
MAX_SEA_SAMPLES = 50_000


def _sea_samples(scenario: Scenario, T: float, samples: int) -> tuple[np.ndarray, np.ndarray]:
    """Times over the learning phase and χ0 there: spacing T/samples, or finer for the sea."""
    sc = scenario
    horizon = float(sc.phases.learning_s)
    dt = T / samples if math.isfinite(T) else horizon / samples
    periods = list(sc.current.sin_period_s) if sc.current.enabled else []
    if sc.waves.enabled:
        w = wave_train(sc.waves).omega
        periods += [2 * math.pi / float(x) for x in w if x > 0]
    periods = [P for P in periods if math.isfinite(P) and P > 0]
    if periods:
        dt = min(dt, min(periods) / SEA_SAMPLES_PER_PERIOD)
    n = horizon / dt if dt > 0 else math.inf
    if not n < MAX_SEA_SAMPLES:  # the first part of the phase (the note gives its span)
        horizon, n = (MAX_SEA_SAMPLES - 1) * dt, MAX_SEA_SAMPLES - 1
    t = np.linspace(0.0, horizon, int(math.ceil(n)) + 1)
    return t, _leader_states(leader_matrix(sc), leader_state(sc), t)


def sea_thrust_function(scenario: Scenario, kernels: dict | None = None) -> ca.Function:
    """The thrust each agent needs on its reference at time t in the scenario's sea.

    M ν̇ = τ + τ_w − F_eff(η, ν − Jᵀv_c) in a current v_c(t) and waves τ_w(t)
    (docs/at_sea.md), so on the reference (z = 0, Ŵ = 0, where (16) commands M α̇ = M ν̇_ref)
    τ_need = M ν̇_ref + F_eff − τ_w.

    Returns
    -------
    casadi.Function
        Inputs ``eta``, ``nu``, ``eta_ref``, ``eta_ref_dot``, ``eta_ref_ddot`` (3×N), ``t``
        (absolute time, s) and, with a Gauss–Markov current, ``gm`` (its piece at t,
        :func:`_gm_pieces`); output ``tau_need`` (3×N; N, N, N·m).
    """
    sc = scenario
    N, nn = sc.n_agents, sc.lattice.size
    kern = _kernels(sc, kernels)
    eta, nu = ca.MX.sym("eta", 3, N), ca.MX.sym("nu", 3, N)
    ref, rd, rdd = (ca.MX.sym(n, 3, N) for n in ("eta_ref", "eta_ref_dot", "eta_ref_ddot"))
    t = ca.MX.sym("t")
    num = number_dm(sc)
    ins, names = [eta, nu, ref, rd, rdd, t], ["eta", "nu", "eta_ref", "eta_ref_dot", "eta_ref_ddot", "t"]
    if param_layout(sc, "learning").has("gm"):
        num["gm"] = ca.MX.sym("gm", 9)
        ins, names = ins + [num["gm"]], names + ["gm"]
    low = lower_graph(sc, kern, eta, nu, ca.MX.zeros(nn, 3 * N), ref, rd, rdd, num, t=t)
    need = low["tau_cmd"] + low["F"]  # F is F_eff in the current at t
    if sc.waves.enabled:
        need = need - ca.repmat(wave_train(sc.waves).function()(t), 1, N)
    return ca.Function("sea_thrust", ins, [need], names, ["tau_need"])


def _gm_pieces(sc: Scenario, t: np.ndarray) -> np.ndarray:
    """The Gauss–Markov current's ``gm`` block at each time of ``t`` (9 × len(t))."""
    from ..network.inputs import HeldInputs

    held = HeldInputs(sc, param_layout(sc, "learning"), None)
    return np.stack([held.gm_at(float(s)) for s in t], axis=1)

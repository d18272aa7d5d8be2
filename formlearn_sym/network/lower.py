"""The lower layer of all agents as one block: RBF network (15), controller (16)/(27), plants (1).

With the at-sea options the block also carries the sea (a current v_c(t), waves τ_w(t)),
what the navigation system measures (η + n_η, ν + n_ν), the thrusters (saturation, rate
limits) and the anti-windup system; each adds nodes only when it is on, so the default
graph is exactly the paper's. Every number it uses comes from p
(:mod:`formlearn_sym.network.params`).
"""

from __future__ import annotations

import casadi as ca

from ..scenario import Scenario
from ..sea.actuators import actuator_function, anti_windup_function, saturation_function
from .kernels import HYDRO_FIELDS, filter_components, nn_output_function, wave_components
from .layout import ParamLayout
from .params import mat, number_dm

__all__ = ["lower_graph", "lower_function", "extra_fields", "environment"]

_NH = len(HYDRO_FIELDS)


def extra_fields(scenario: Scenario) -> tuple[tuple[str, int], ...]:
    """The extra lower-layer states per agent the scenario's options add, in order:
    ``tau_act`` (3, ``actuators.rate_max``), ``xi1``, ``xi2`` (3 each,
    ``actuators.anti_windup``), ``wave_filter`` (6, 12 or 6 per filter frequency for the
    variants harmonic, measurement, training; ``[wave_filter]``); empty by default."""
    out = (("tau_act", 3),) if scenario.rate_limited else ()
    if scenario.actuators.anti_windup:
        out += (("xi1", 3), ("xi2", 3))
    if scenario.wave_filtered:
        from ..sea.wave_filter import filter_state_count

        out += (("wave_filter", filter_state_count(scenario.wave_filter, scenario.waves)),)
    return out


def environment(scenario: Scenario, kern: dict[str, ca.Function], t, num: dict) -> dict:
    """The sea at absolute time ``t`` (None: t = 0): ``v_c``, ``v_c_dot`` (earth frame, m/s,
    m/s², or None without a current) and ``tau_w`` (3, N, N, N·m, or None without waves)."""
    t = ca.MX(0.0) if t is None else t
    out = {"v_c": None, "v_c_dot": None, "tau_w": None}
    if scenario.current.enabled:
        gm = [num["gm"]] if "gm" in num else []
        out["v_c"], out["v_c_dot"] = kern["current"](t, num["current"], *gm)
    if scenario.waves.enabled:
        K = wave_components(scenario)
        w = num["waves"]
        out["tau_w"] = kern["wave_force"](t, ca.reshape(w[0:3 * K], 3, K), w[3 * K: 4 * K],
                                          ca.reshape(w[4 * K: 7 * K], 3, K))
    return out


def _agent_numbers(num: dict, k: int) -> tuple:
    """(hydro, M, Minv) of the agent in column k."""
    return (num["hydro"][_NH * k: _NH * (k + 1)], mat(num["M"][9 * k: 9 * k + 9]),
            mat(num["Minv"][9 * k: 9 * k + 9]))


def _unknown(scenario, kern, env, num, eta, nu):
    """F_i(η, ν) of (14) per agent; in a current F_eff = F(η, ν_r) − M ν̇_c (no τ: no loop)."""
    cols = []
    for k, a in enumerate(scenario.agents):
        hyd, M, Minv = _agent_numbers(num, k)
        if env["v_c"] is None:
            cols.append(kern[f"F_{a.id}"](eta[:, k], nu[:, k], hyd, M))
        else:
            cols.append(kern[f"plant_current_{a.id}"](eta[:, k], nu[:, k], ca.MX.zeros(3), env["v_c"],
                                                      env["v_c_dot"], hyd, M, Minv)[3])
    return ca.horzcat(*cols)


def _plants(scenario, kern, env, num, eta, nu, tau):
    """(η̇, ν̇) of every plant (1) receiving ``tau`` (plus the waves)."""
    eta_dots, nu_dots = [], []
    for k, a in enumerate(scenario.agents):
        hyd, M, Minv = _agent_numbers(num, k)
        tau_k = tau[:, k] if env["tau_w"] is None else tau[:, k] + env["tau_w"]
        if env["v_c"] is None:
            ed, nd = kern[f"plant_{a.id}"](eta[:, k], nu[:, k], tau_k, hyd, M, Minv)
        else:
            ed, nd, _, _ = kern[f"plant_current_{a.id}"](eta[:, k], nu[:, k], tau_k, env["v_c"],
                                                         env["v_c_dot"], hyd, M, Minv)
        eta_dots.append(ed)
        nu_dots.append(nd)
    return ca.horzcat(*eta_dots), ca.horzcat(*nu_dots)


def _actuators(scenario, num, tau_cmd, tau_act, N):
    """What the plant receives and the actuator states' rates: sat(τ_cmd), or the lagged,
    rate-limited τ_act (``act_dot``)."""
    extra = {}
    tau_max = ca.reshape(num["tau_max"], 3, N) if "tau_max" in num else None
    # without finite limits no node is added: the graph is exactly the paper's
    tau = saturation_function(scenario.actuators.smooth).map(N)(tau_cmd, tau_max)[0] \
        if tau_max is not None else tau_cmd
    if tau_act is not None:  # the thrusters deliver their state; the command drives its rate
        act = actuator_function(scenario.actuators.smooth).map(N)
        lim = tau_max if tau_max is not None else ca.DM.inf(3, N)
        rate = num["rate"]
        extra["act_dot"], _ = act(tau_cmd, tau_act, lim, ca.reshape(rate[0:3 * N], 3, N), rate[3 * N])
        tau = tau_act
    return tau, extra


def _filter_numbers(sc: Scenario, num: dict) -> tuple:
    """(ω (K_f), ζ, ζ_z, g, λ) of the ``wave_filter`` block of p."""
    K = filter_components(sc)
    b = num["wave_filter"]
    return b[0:K], b[K], b[K + 1], b[K + 2], b[K + 3]


def _filtered_inputs(sc, kern, num, wf, eta_m, nu_m, WS, refs, offsets, K2s) -> tuple:
    """What the controller reads with the filter: (η, ν, ŴᵀS, extra, the reference's
    rates). ``measurement``: η_d + N(s)(η_m − η_d) and ν_d + N(s)(ν_m − ν_d) (the regressor
    S keeps the measured ν: the low-rank loop forms S from the state); ``harmonic``:
    ŴᵀS − τ̂_w with τ̂_w = g K2 Σ q_j, so (16)/(27) command τ − τ̂_w; ``training``:
    unchanged (its notch acts on z2 of (17), :func:`_filter_rates`). ``wf`` None: the
    filter at rest (the checks' view)."""
    N = sc.n_agents
    if wf is None:
        wf = ca.MX.zeros(dict(extra_fields(sc))["wave_filter"], N)
    omega, zeta, zeta_z, gain, _ = _filter_numbers(sc, num)
    variant = sc.wave_filter.variant
    if variant == "harmonic":
        tau_hat = kern["wave_harmonic_out"].map(N)(wf, K2s, gain)
        return eta_m, nu_m, WS - tau_hat, {"tau_hat": tau_hat, "wf": wf}, None
    if variant == "training":
        return eta_m, nu_m, WS, {"wf": wf}, None
    eta_d, eta_d_dot, nu_d, nu_d_dot = kern["wave_reference"].map(N)(*refs, offsets)
    y = kern["wave_notch_out"].map(N)(ca.vertcat(eta_m - eta_d, nu_m - nu_d), wf,
                                      ca.repmat(omega, 1, N), zeta, zeta_z)
    return (eta_d + y[0:3, :], nu_d + y[3:6, :], WS, {"wf": wf},
            ca.vertcat(eta_d_dot, nu_d_dot))


def _filter_rates(sc, kern, num, wf, extra: dict, dev_rate) -> None:
    """The filter states' rates into ``extra["wf_dot"]`` (the ``training`` notch also
    replaces ``extra["z2_train"]``); ``dev_rate`` the deviation's rate of the
    ``measurement`` notch: the true η̇, ν̇ less the reference's."""
    N = sc.n_agents
    omega, zeta, zeta_z, _, lam = _filter_numbers(sc, num)
    om = ca.repmat(omega, 1, N)
    variant = sc.wave_filter.variant
    if variant == "harmonic":
        extra["wf_dot"] = kern["wave_harmonic_rate"].map(N)(extra["z2_train"], wf, om, lam)
    elif variant == "training":
        extra["z2_train"], extra["wf_dot"] = kern["wave_notch"].map(N)(extra["z2_train"], wf, om,
                                                                       zeta, zeta_z)
    else:
        extra["wf_dot"] = kern["wave_notch_rate"].map(N)(dev_rate, wf, om, zeta, zeta_z)


def lower_graph(scenario: Scenario, kern: dict[str, ca.Function], eta, nu, W, ref, ref_dot,
                ref_ddot, num: dict | None = None, t=None, noise=None, tau_act=None, xi=None,
                WS=None, wf=None) -> dict:
    """The lower layer (15)(16) and plants (1) of all agents as an MX graph.

    Parameters
    ----------
    scenario : Scenario
    kern : dict
        Kernels of :func:`~formlearn_sym.network.kernels.kernel_functions`.
    eta, nu : MX (3×N)
    W : MX (N_n×3N) or None
        [Ŵ_1 | … | Ŵ_N]; None with ``WS`` None puts the true F_i in place of ŴᵀS (oracle).
    ref, ref_dot, ref_ddot : MX (3×N)
        η̂_0^i and its first two derivatives from the observer.
    num : dict, optional
        The blocks of p (:mod:`~formlearn_sym.network.params`); default: the scenario's own
        numbers as constants (a Gauss–Markov current then needs its ``gm`` block given).
    t : MX (1) or None
        Absolute time (s) for the current and the waves; None evaluates them at t = 0.
    noise : MX (6×N) or None
        Navigation noise per agent, [n_η; n_ν]: the controller (16), the regressor S and so
        z2 of law (17) read η + n_η and ν + n_ν; the plant and F read the true state.
    tau_act : MX (3×N) or None
        Delivered force of the rate-limited thrusters (``actuators.rate_max``).
    xi : MX (6×N) or None
        [ξ1; ξ2] of the anti-windup system (``actuators.anti_windup``).
    WS : MX (3×N) or None
        The network output, given (the low-rank integrator forms it from its own stages);
        then ``W`` is not read.
    wf : MX (n_f×N) or None
        The wave filter's states (``[wave_filter]``; None: at rest), see
        :func:`_filtered_inputs` and :func:`_filter_rates`.

    Returns
    -------
    dict
        ``eta_dot``, ``nu_dot``, ``S``, ``tau`` (what the plant receives; the wave force is
        not included), ``tau_cmd`` (the controller's (16)), ``z1``, ``z2`` (from the
        measurement), ``WS``, ``F`` (F_i(η, ν) of (14); in a current F_eff), ``z2_train``
        (what trains (17): z2, or z2 − ξ2 with anti-windup, notched with the ``training``
        filter), and with the options ``act_dot``, ``xi_dot``, ``wf_dot`` (MX, one column
        per agent); with the ``harmonic`` filter also ``tau_hat``, its wave-force estimate.
    """
    sc = scenario
    N, nn = sc.n_agents, sc.lattice.size
    num = number_dm(sc) if num is None else num
    eta_m, nu_m = (eta, nu) if noise is None else (eta + noise[0:3, :], nu + noise[3:6, :])
    variant = sc.wave_filter.variant if sc.wave_filtered else None
    env = environment(sc, kern, t, num)
    S = kern["rbf"].map(N)(nu_m)
    Fs = _unknown(sc, kern, env, num, eta, nu)
    if WS is None:
        WS = Fs if W is None else nn_output_function(nn).map(N)(W, S)
    offsets = ca.reshape(num["offset"], 3, N)
    Ms = ca.horzcat(*[mat(num["M"][9 * k: 9 * k + 9]) for k in range(N)])
    K1s, K2s = ca.repmat(mat(num["K1"]), 1, N), ca.repmat(mat(num["K2"]), 1, N)
    eta_c, nu_c, WS_c, extra, ref_rates = (eta_m, nu_m, WS, {}, None) if variant is None else \
        _filtered_inputs(sc, kern, num, wf, eta_m, nu_m, WS, (ref, ref_dot, ref_ddot), offsets, K2s)
    tau_cmd, z1, z2, _, _ = kern["controller_core"].map(N)(
        eta_c, nu_c, ref, ref_dot, ref_ddot, offsets, WS_c, Ms, K1s, K2s)
    # the plant receives sat(τ); law (17) keeps training on z2 unless anti-windup is on
    tau, act = _actuators(sc, num, tau_cmd, tau_act, N)
    extra.update(act)
    extra["z2_train"] = z2
    if xi is not None:  # Δτ = delivered − commanded; ψ and z2 are the controller's (measured)
        aw = anti_windup_function().map(N)
        xi1_dot, xi2_dot, extra["z2_train"] = aw(eta_c[2, :], xi[0:3, :], xi[3:6, :], tau - tau_cmd,
                                                 z2, Ms, K1s, K2s)
        extra["xi_dot"] = ca.vertcat(xi1_dot, xi2_dot)
    eta_dot, nu_dot = _plants(sc, kern, env, num, eta, nu, tau)
    if variant is not None:
        _filter_rates(sc, kern, num, extra.pop("wf"), extra, ca.vertcat(eta_dot, nu_dot) - ref_rates
                      if variant == "measurement" else None)
    return {"eta_dot": eta_dot, "nu_dot": nu_dot, "S": S, "tau": tau, "tau_cmd": tau_cmd,
            "z1": z1, "z2": z2, "WS": WS, "F": Fs, **extra}


def lower_function(scenario: Scenario, kern: dict[str, ca.Function], params: ParamLayout,
                   weights: ca.Sparsity | None, given_ws: bool = False) -> ca.Function:
    """The lower layer (15)(16) and the plants (1) as one Function, the block the network calls.

    ``network_lower(lower[(6+e)×N], refs[9×N], W[N_n×3N], t, pn) -> (lower_dot, S, tau, z1,
    z2, WS, F, z2_train)``; ``lower`` holds per agent [η_i, ν_i, extra states], ``refs`` the
    output of :func:`~formlearn_sym.network.upper.upper_function`, ``pn`` p without W̄.
    ``weights`` None (oracle mode) drops the input ``W``; ``t`` (absolute time) is there
    only with a current or waves. ``given_ws``: ŴᵀS (3×N) is an input ``WS_in`` in place of
    ``W`` (the low-rank integrator's rest kernel).
    """
    N = scenario.n_agents
    rest = params.rest
    fields_ = extra_fields(scenario)
    n_ex = sum(n for _, n in fields_)
    L = ca.MX.sym("lower", 6 + n_ex, N)
    R = ca.MX.sym("refs", 9, N)
    ins, names = [L, R], ["lower", "refs"]
    ex, off = {}, 6
    for fname, n in fields_:
        ex[fname] = L[off: off + n, :]
        off += n
    W = WS = None
    if given_ws:
        WS = ca.MX.sym("WS_in", 3, N)
        ins, names = ins + [WS], names + ["WS_in"]
    elif weights is not None:
        W = ca.MX.sym("W", weights)
        ins, names = ins + [W], names + ["W"]
    t = None
    if scenario.time_varying:
        t = ca.MX.sym("t")
        ins, names = ins + [t], names + ["t"]
    pn = ca.MX.sym("pn", rest.size)
    ins, names = ins + [pn], names + ["pn"]
    num = rest.split(pn)
    noise = ca.reshape(num["nav"], 6, N) if "nav" in num else None
    xi = ca.vertcat(ex["xi1"], ex["xi2"]) if "xi1" in ex else None
    low = lower_graph(scenario, kern, L[0:3, :], L[3:6, :], W, R[0:3, :], R[3:6, :], R[6:9, :],
                      num, t, noise, ex.get("tau_act"), xi, WS, ex.get("wave_filter"))
    outs = ["S", "tau", "z1", "z2", "WS", "F", "z2_train"]
    rates = [low["eta_dot"], low["nu_dot"]] + ([low["act_dot"]] if "tau_act" in ex else []) \
        + ([low["xi_dot"]] if xi is not None else []) \
        + ([low["wf_dot"]] if "wave_filter" in ex else [])
    return ca.Function("network_lower", ins, [ca.vertcat(*rates)] + [low[k] for k in outs],
                       names, ["lower_dot"] + outs)

"""Software-in-the-loop: the generated firmware steps drive the CasADi/CVODES plants.

Each agent is a :class:`FirmwareAgent`: its own compiled step (called through ctypes
with caller-provided work arrays, exactly as on the vehicle), its own internal state
(χ̂, Â, Ŵ) and its own plant, integrated by its own CVODES integrator over each
sample period with τ held. The only thing that passes between agents is the 48-number
message each step returns, through a synchronous bus (:func:`run_sil`): at t_k every
agent reads the messages describing t_k, steps, and publishes its message for t_k+1.
The virtual leader's message is exact, m_0(t_k) = [χ0, vec A0, A0 χ0] with
χ0(t_k) = exp(A0 t_k) χ0(0).

:func:`continuous_reference` integrates the continuous closed loop of
:func:`~formlearn_sym.network.build_network` on the same grid, so the two can be
compared (the firmware is a sampled-data implementation: the difference is O(h)).
"""

from __future__ import annotations

import ctypes
import math
from dataclasses import dataclass, field
from pathlib import Path

import casadi as ca
import numpy as np

from ..linalg import expm
from ..lower.plant import plant_function
from ..network import build_network, current_horizon
from ..sea.actuators import actuator_function
from ..sea.current import current_signal, plant_with_current_function
from ..sea.navigation import noise_table
from ..sea.waves import wave_train
from ..scenario import Scenario
from ..upper.graph import Digraph
from ..upper.observer import MESSAGE_SIZE, leader_message_np
from .firmware import n_slots

__all__ = ["CFunction", "FirmwareLibrary", "FirmwareAgent", "SilResult", "run_sil",
           "continuous_reference", "leader_message_np", "on_orbit_initial",
           "network_initial_state"]

_casadi_int = ctypes.c_longlong


class CFunction:
    """A CasADi-generated C function called through ctypes, with its own work arrays.

    Parameters
    ----------
    lib : ctypes.CDLL
        Library holding the generated code (host build, ``casadi_int = long long``).
    name : str
        C name of the function.
    real : {numpy.float64, numpy.float32}
        ``casadi_real`` of the build.

    Notes
    -----
    Inputs are copied into preallocated buffers and outputs returned as fresh arrays
    (column-major, shaped like the CasADi outputs); work arrays (``iw``, ``w``) are
    allocated once here, by the caller, as the firmware does statically.
    """

    def __init__(self, lib: ctypes.CDLL, name: str, real=np.float64):
        self.name = name
        self.real = np.dtype(real)
        ct = ctypes.c_double if self.real == np.float64 else ctypes.c_float
        self._ptr = ctypes.POINTER(ct)
        f = getattr(lib, name)
        f.restype = ctypes.c_int
        f.argtypes = [ctypes.POINTER(self._ptr), ctypes.POINTER(self._ptr),
                      ctypes.POINTER(_casadi_int), self._ptr, ctypes.c_int]
        self._f = f
        for suffix, res in (("_n_in", _casadi_int), ("_n_out", _casadi_int)):
            getattr(lib, name + suffix).restype = res
        sp_in = getattr(lib, name + "_sparsity_in")
        sp_out = getattr(lib, name + "_sparsity_out")
        for sp in (sp_in, sp_out):
            sp.restype = ctypes.POINTER(_casadi_int)
            sp.argtypes = [_casadi_int]
        self.n_in = int(getattr(lib, name + "_n_in")())
        self.n_out = int(getattr(lib, name + "_n_out")())
        self.shape_in = [self._shape(sp_in(k)) for k in range(self.n_in)]
        self.shape_out = [self._shape(sp_out(k)) for k in range(self.n_out)]
        sizes = [_casadi_int() for _ in range(4)]
        work = getattr(lib, name + "_work")
        work.argtypes = [ctypes.POINTER(_casadi_int)] * 4
        work(*[ctypes.byref(s) for s in sizes])
        self.sz_arg, self.sz_res, self.sz_iw, self.sz_w = (int(s.value) for s in sizes)
        self._in = [np.zeros(r * c, self.real) for r, c in self.shape_in]
        self._out = [np.zeros(r * c, self.real) for r, c in self.shape_out]
        self._iw = np.zeros(max(1, self.sz_iw), np.int64)
        self._w = np.zeros(max(1, self.sz_w), self.real)
        self._arg = (self._ptr * max(1, self.sz_arg))()
        self._res = (self._ptr * max(1, self.sz_res))()
        for k, b in enumerate(self._in):
            self._arg[k] = b.ctypes.data_as(self._ptr)
        for k, b in enumerate(self._out):
            self._res[k] = b.ctypes.data_as(self._ptr)
        self._iw_p = self._iw.ctypes.data_as(ctypes.POINTER(_casadi_int))
        self._w_p = self._w.ctypes.data_as(self._ptr)

    @staticmethod
    def _shape(sp) -> tuple[int, int]:
        nrow, ncol, dense = int(sp[0]), int(sp[1]), int(sp[2])
        if dense != 1:
            raise ValueError("CFunction supports dense inputs and outputs only")
        return nrow, ncol

    def __call__(self, *inputs) -> tuple[np.ndarray, ...]:
        """Evaluate; inputs in the Function's order (arrays, column-major layout)."""
        if len(inputs) != self.n_in:
            raise TypeError(f"{self.name} takes {self.n_in} inputs, got {len(inputs)}")
        for buf, x in zip(self._in, inputs):
            buf[:] = np.asarray(x).ravel(order="F")
        if self._f(self._arg, self._res, self._iw_p, self._w_p, 0) != 0:
            raise RuntimeError(f"{self.name} returned an error")
        return tuple(b.reshape(shape, order="F").copy() for b, shape in
                     zip(self._out, self.shape_out))


class FirmwareLibrary:
    """A host build of ``fl_firmware.c`` (or the ``fl32_`` single-precision unit).

    Parameters
    ----------
    path : str or Path
        Shared library (:func:`formlearn_sym.export.build.build_shared`).
    precision : {"double", "single"}
        Which unit it holds: C names ``fl_*`` (double) or ``fl32_*`` (float).
    """

    def __init__(self, path: str | Path, precision: str = "double"):
        if precision not in ("double", "single"):
            raise ValueError(f"precision must be 'double' or 'single', got {precision!r}")
        self.path = Path(path)
        self.precision = precision
        self.prefix = "fl" if precision == "double" else "fl32"
        self.real = np.float64 if precision == "double" else np.float32
        self._lib = ctypes.CDLL(str(self.path))

    def function(self, name: str) -> CFunction:
        """The C function ``<prefix>_<name>`` (e.g. ``step_learning_3``, ``message``)."""
        return CFunction(self._lib, f"{self.prefix}_{name}", self.real)


@dataclass
class FirmwareAgent:
    """One AUV in the SIL loop: firmware, internal state, slot table.

    Attributes
    ----------
    agent_id : int
    step : CFunction
        The agent's ``step_<mode>_<id>``.
    slot_nodes : list of int
        Node heard in each slot (0 = leader, -1 = unused).
    slot_weights : numpy.ndarray
        a_ij per slot (0 for unused slots).
    learning : bool
        Whether the step carries the weights Ŵ as state.
    chi_hat, A_hat, W : numpy.ndarray
        Internal state, in the firmware's precision.
    xi : numpy.ndarray or None
        [ξ1; ξ2] of the anti-windup system (``actuators.anti_windup``, learning only).
    thrust_feedback : bool
        Whether the step reads the delivered thrust (``tau_applied``: anti-windup with
        rate-limited thrusters).
    """

    agent_id: int
    step: CFunction
    slot_nodes: list[int]
    slot_weights: np.ndarray
    learning: bool
    chi_hat: np.ndarray
    A_hat: np.ndarray
    W: np.ndarray | None = None
    xi: np.ndarray | None = None
    thrust_feedback: bool = False

    def slots(self, bus: dict[int, np.ndarray]) -> np.ndarray:
        """The 48×K slot matrix from the bus (unused slots: zeros)."""
        m = np.zeros((MESSAGE_SIZE, len(self.slot_nodes)))
        for s, j in enumerate(self.slot_nodes):
            if j >= 0:
                m[:, s] = bus[j]
        return m

    def __call__(self, h: float, bus: dict[int, np.ndarray], eta: np.ndarray, nu: np.ndarray,
                 tau_applied: np.ndarray | None = None):
        """One firmware step; updates the internal state, returns (τ, message for t_k+1, z1).

        ``tau_applied`` is the thrust the actuators deliver at t_k; only a step with
        ``thrust_feedback`` reads it."""
        args = [h, self.slots(bus), self.slot_weights, eta, nu, self.chi_hat, self.A_hat]
        if self.learning:
            args.append(self.W)
        if self.xi is not None:
            args.append(self.xi)
            if self.thrust_feedback:
                args.append(tau_applied)
        res = list(self.step(*args))
        if self.xi is not None:
            self.xi = res.pop()
        if self.learning:
            tau, chi, A, W, msg, z1 = res
            self.W = W
        else:
            tau, chi, A, msg, z1 = res
        self.chi_hat, self.A_hat = chi, A
        return tau.ravel().astype(float), msg.ravel().astype(float), z1.ravel().astype(float)


@dataclass
class SilResult:
    """Samples of a SIL run at the sample instants t_k = k h.

    Attributes
    ----------
    time : (n,) array
    eta, nu, tau, z1 : (n, N, 3) arrays
        Measured pose and velocity at t_k, the τ_k applied over [t_k, t_k+h), z1_k. With
        rate-limited thrusters (``actuators.rate_max``) τ_k is the firmware's command; the
        thrusters deliver their lagged state.
    messages : (n, N, 48) array
        What each agent broadcast at t_k (for t_k+1); the only inter-agent data.
    h : float
    precision : str
    mode : str
    """

    time: np.ndarray
    eta: np.ndarray
    nu: np.ndarray
    tau: np.ndarray
    z1: np.ndarray
    messages: np.ndarray
    h: float
    precision: str
    mode: str
    info: dict = field(default_factory=dict)


def _plant_integrator(agent, h: float, rtol: float, atol: float,
                      scenario: Scenario | None = None) -> ca.Function:
    if scenario is not None and (scenario.time_varying or scenario.rate_limited):
        return _sea_plant_integrator(scenario, agent, h, rtol, atol)
    f = plant_function(agent)
    x = ca.SX.sym("x", 6)
    tau = ca.SX.sym("tau", 3)
    ed, nd = f(x[0:3], x[3:6], tau)
    return ca.integrator(f"plant_sil_{agent.id}", "cvodes",
                         {"x": x, "p": tau, "ode": ca.vertcat(ed, nd)}, 0.0, h,
                         {"reltol": rtol, "abstol": atol})


def _sea_plant_integrator(scenario: Scenario, agent, h: float, rtol: float, atol: float) -> ca.Function:
    """The plant in the scenario's current and waves over one period, τ held:
    ``p = [τ (3); t_k]``, the same seeded realisations as the network
    (:func:`~formlearn_sym.network.kernel_functions`), at t_abs = t_k + t. With
    rate-limited thrusters (``actuators.rate_max``) the state is [η, ν, τ_act] and τ is
    the command driving the actuator lag (:func:`~formlearn_sym.sea.actuators.actuator_function`),
    as in the network."""
    lag = scenario.rate_limited
    x = ca.MX.sym("x", 9 if lag else 6)
    p = ca.MX.sym("p", 4)
    t = ca.MX.sym("t")
    t_abs = p[3] + t
    tau = p[0:3]
    act_dot = []
    if lag:
        k = [a.id for a in scenario.agents].index(agent.id)
        rate, _ = actuator_function(scenario.actuators.smooth)(
            tau, x[6:9], ca.DM(scenario.thrust_limits()[k]),
            ca.DM(np.asarray(scenario.actuators.rate_max, float)), scenario.actuators.time_constant_s)
        act_dot, tau = [rate], x[6:9]
    if scenario.waves.enabled:
        tau = tau + wave_train(scenario.waves).function()(t_abs)
    if scenario.current.enabled:
        v_c, v_c_dot = current_signal(scenario.current, current_horizon(scenario)).function()(t_abs)
        ed, nd, _, _ = plant_with_current_function(agent)(x[0:3], x[3:6], tau, v_c, v_c_dot)
    else:
        ed, nd = plant_function(agent)(x[0:3], x[3:6], tau)
    return ca.integrator(f"plant_sil_{agent.id}", "cvodes",
                         {"x": x, "p": p, "t": t, "ode": ca.vertcat(ed, nd, *act_dot)}, 0.0, h,
                         {"reltol": rtol, "abstol": atol})


def _plant_params(scenario: Scenario, tau: np.ndarray, t: float) -> np.ndarray:
    """The plant integrator's p over [t, t + h): τ, and t itself in a current or waves
    (or with the actuator lag, whose integrator is the sea's)."""
    return np.r_[tau, t] if (scenario.time_varying or scenario.rate_limited) else tau


def _navigation(scenario: Scenario, duration: float):
    """The measurement noise of the run (the network's realisation) or None: a function
    ``n(t) -> {agent id: (6,)}`` held at ``navigation.rate_hz``."""
    if not scenario.navigation.enabled:
        return None
    ids = [a.id for a in scenario.agents]
    # prefix-consistent streams: the same samples as the network's table (Network.noise_at)
    tab = noise_table(scenario.navigation, ids, max(2.0 * duration, 100.0))
    return lambda t: dict(zip(ids, tab.at(t)[0]))


def on_orbit_initial(scenario: Scenario, W: np.ndarray | None = None) -> dict[int, dict]:
    """A state on the converged formation at t = 0, for transient-free comparisons.

    Every agent sits at its desired pose η0(0) + d_i with the body velocity
    ν = J(ψ)ᵀ η̇0(0) (so z1 = 0 and, with exact estimates, z2 = 0), every observer holds
    the exact leader state and matrix (χ̂ = χ0(0), Â = A0), and the weights are ``W``
    (N, N_n, 3; default zero). From there the continuous loop is smooth, so the SIL
    difference is the discretization alone (from the scenario's own initial state the
    first second is a violent transient: observers start at zero, |z1| ≈ 18 m, yaw rates
    reach tens of rad/s, which no 100 Hz loop follows).

    Returns
    -------
    dict
        ``{agent_id: {"eta", "nu", "chi_hat", "A_hat", "W"}}`` (W only if given).
    """
    chi0 = np.asarray(scenario.leader.chi0, float)
    A0 = np.asarray(scenario.leader.A0, float)
    out = {}
    for k, a in enumerate(scenario.agents):
        eta = chi0[0:3] + np.asarray(a.offset, float)
        c, s_ = np.cos(eta[2]), np.sin(eta[2])
        J = np.array([[c, -s_, 0.0], [s_, c, 0.0], [0.0, 0.0, 1.0]])
        st = {"eta": eta, "nu": J.T @ chi0[3:6], "chi_hat": chi0.copy(), "A_hat": A0.copy()}
        if W is not None:
            st["W"] = np.asarray(W[k], float).copy()
        out[a.id] = st
    return out


def network_initial_state(scenario: Scenario, mode: str,
                          initial: dict[int, dict] | None = None) -> np.ndarray:
    """x(0) of :func:`~formlearn_sym.network.build_network` with per-agent overrides
    (the ``initial`` layout of :func:`run_sil`)."""
    net = build_network(scenario, mode)
    lay = net.layout
    x = net.initial_state()
    for aid, st in (initial or {}).items():
        for key in ("eta", "nu", "chi_hat"):
            if key in st:
                x[lay.field(aid, key)] = np.asarray(st[key], float)
        if "A_hat" in st:
            x[lay.field(aid, "A_hat")] = np.asarray(st["A_hat"], float).ravel(order="F")
        if "W" in st and lay.with_weights:
            x[lay.weights(aid)] = np.asarray(st["W"], float).ravel(order="F")
    return x


def run_sil(scenario: Scenario, library: FirmwareLibrary, h: float, duration: float,
            mode: str = "learning", initial: dict[int, dict] | None = None,
            plant_rtol: float = 1e-10, plant_atol: float = 1e-12) -> SilResult:
    """Closed loop of the generated firmware steps and the CasADi/CVODES plants.

    Parameters
    ----------
    scenario : Scenario
    library : FirmwareLibrary
        Compiled firmware (its precision is the run's).
    h : float
        Sample period.
    duration : float
        Simulated time; ``round(duration / h)`` steps.
    mode : {"learning", "experience"}
        Which firmware step runs (experience needs a library generated with weights).
    initial : dict, optional
        Per-agent overrides of the initial state, ``{agent_id: {"eta", "nu", "chi_hat",
        "A_hat", "W"}}`` (any subset; e.g. :func:`on_orbit_initial`, or one perturbed pose
        to show that only the agents downstream in the digraph notice).
    plant_rtol, plant_atol : float
        CVODES tolerances of the plants (tight: the plant is the reference world).

    Returns
    -------
    SilResult
    """
    if mode not in ("learning", "experience"):
        raise ValueError(f"mode must be 'learning' or 'experience', got {mode!r}")
    agents, plants, x, bus = _boot(scenario, library, mode, initial, h, plant_rtol, plant_atol)
    return _fleet_loop(scenario, library, mode, h, duration, agents, plants, x, bus)


def _boot(scenario: Scenario, library: FirmwareLibrary, mode: str, initial, h: float,
          rtol: float, atol: float):
    """:func:`_fleet` and the bus after boot (:func:`_boot_bus`): what every SIL starts from."""
    agents, plants, x = _fleet(scenario, library, mode, initial, h, rtol, atol)
    leader = leader_message_np(np.asarray(scenario.leader.A0, float),
                               np.asarray(scenario.leader.chi0, float))
    return agents, plants, x, _boot_bus(agents, library.function("message"), leader)


def _fleet_loop(scenario: Scenario, library: FirmwareLibrary, mode: str, h: float,
                duration: float, agents: list[FirmwareAgent], plants: list,
                x: dict[int, np.ndarray], bus: dict[int, np.ndarray], views=None,
                publish=None, info: dict | None = None) -> SilResult:
    """The SIL's sample loop: every agent steps on the messages of t_k, the plants advance
    over [t_k, t_k+h) with τ_k held, the leader by exp(A0 h).

    ``views(k, bus)``, called once per step, returns ``view(agent) -> messages`` (the
    link model's receivers' buffers, :func:`run_sil_comms`); default: every agent reads
    the bus. ``publish(k, agent_id, msg)`` sees every message the step returns.
    """
    N = scenario.n_agents
    A0 = np.asarray(scenario.leader.A0, float)
    Phi = expm(A0 * h)
    chi0 = np.asarray(scenario.leader.chi0, float)
    steps = int(round(duration / h))
    out = {k: np.zeros((steps + 1, N, 3)) for k in ("eta", "nu", "tau", "z1")}
    msgs = np.zeros((steps + 1, N, MESSAGE_SIZE))
    noise = _navigation(scenario, duration)
    for k in range(steps + 1):
        new_bus = {}
        n_k = noise(k * h) if noise is not None else None
        view = views(k, bus) if views is not None else None
        for n, ag in enumerate(agents):
            xi = x[ag.agent_id]
            # the firmware reads the navigation output (held noise); the plant stays true
            meas = xi[0:6] if n_k is None else xi[0:6] + n_k[ag.agent_id]
            tau, msg, z1 = ag(h, bus if view is None else view(ag), meas[0:3], meas[3:6],
                              xi[6:9] if ag.thrust_feedback else None)
            out["eta"][k, n], out["nu"][k, n] = xi[0:3], xi[3:6]
            out["tau"][k, n], out["z1"][k, n] = tau, z1
            msgs[k, n] = msg
            new_bus[ag.agent_id] = msg
            if publish is not None:
                publish(k, ag.agent_id, msg)
        if k == steps:
            break
        for n, ag in enumerate(agents):
            res = plants[n](x0=x[ag.agent_id], p=_plant_params(scenario, out["tau"][k, n], k * h))
            x[ag.agent_id] = np.asarray(res["xf"]).ravel()
        chi0 = Phi @ chi0
        new_bus[0] = leader_message_np(A0, chi0)
        bus = new_bus
    t = h * np.arange(steps + 1)
    return SilResult(t, out["eta"], out["nu"], out["tau"], out["z1"], msgs, h,
                     library.precision, mode, {} if info is None else info)


def _fleet(scenario: Scenario, library: FirmwareLibrary, mode: str, initial, h: float,
           rtol: float, atol: float) -> tuple[list[FirmwareAgent], list, dict[int, np.ndarray]]:
    """Every agent's firmware (slots, weights, initial internal state), plant integrator and (η, ν)."""
    K = n_slots(scenario)
    graph = Digraph(scenario.n_agents, scenario.edges)
    real, nn = library.real, scenario.lattice.size
    agents: list[FirmwareAgent] = []
    plants = []
    x = {}
    # leader.estimates0 = "converged": the firmware boots with χ̂ = χ0(0), Â = A0 (as x(0))
    conv = scenario.leader.estimates0 == "converged"
    chi_hat0 = np.asarray(scenario.leader.chi0, float) if conv else np.zeros(6)
    A_hat0 = np.asarray(scenario.leader.A0, float) if conv else np.zeros((6, 6))
    for a in scenario.agents:
        nb = graph.neighbours(a.id)
        nodes = [j for j, _ in nb] + [-1] * (K - len(nb))
        weights = np.array([w for _, w in nb] + [0.0] * (K - len(nb)))
        st = (initial or {}).get(a.id, {})
        windup = mode == "learning" and scenario.actuators.anti_windup
        agents.append(FirmwareAgent(
            a.id, library.function(f"step_{mode}_{a.id}"), nodes, weights, mode == "learning",
            np.asarray(st.get("chi_hat", chi_hat0), real),
            np.asarray(st.get("A_hat", A_hat0), real),
            np.asarray(st.get("W", np.zeros((nn, 3))), real) if mode == "learning" else None,
            np.zeros(6, real) if windup else None, windup and scenario.rate_limited))
        plants.append(_plant_integrator(a, h, rtol, atol, scenario))
        # the actuators start at rest (τ_act = 0), as the network's extra states
        x[a.id] = np.concatenate([np.asarray(st.get("eta", a.eta0), float),
                                  np.asarray(st.get("nu", a.nu0), float)]
                                 + ([np.zeros(3)] if scenario.rate_limited else []))
    return agents, plants, x


def _boot_bus(agents: list[FirmwareAgent], boot, leader_msg: np.ndarray) -> dict[int, np.ndarray]:
    """The bus after boot: one exchange of [χ̂, vec Â, 0], then every agent's exact message."""
    pre = {0: leader_msg}
    for ag in agents:
        pre[ag.agent_id] = np.concatenate([ag.chi_hat, ag.A_hat.ravel(order="F"), np.zeros(6)])
    bus = {0: pre[0]}
    for ag in agents:
        bus[ag.agent_id] = boot(ag.slots(pre), ag.slot_weights, ag.chi_hat, ag.A_hat)[0].ravel()
    return bus


def continuous_reference(scenario: Scenario, times: np.ndarray, mode: str = "learning",
                         W_bar: np.ndarray | None = None, initial: dict[int, dict] | None = None,
                         rtol: float = 1e-10, atol: float = 1e-10) -> dict[str, np.ndarray]:
    """The continuous closed loop (network ODE) sampled at ``times``, for comparison.

    Parameters
    ----------
    scenario : Scenario
    times : (n,) array
        Increasing sample times starting at 0.
    mode : {"learning", "experience"}
    W_bar : (N, N_n, 3) array, optional
        Required for ``experience``.
    initial : dict, optional
        Per-agent initial-state overrides, as for :func:`run_sil`.
    rtol, atol : float
        CVODES tolerances (Adams, functional iteration: no Jacobian).

    Returns
    -------
    dict
        ``time`` (n,), ``eta`` and ``nu`` (n, N, 3).
    """
    net = build_network(scenario, mode)
    lay = net.layout
    x0 = network_initial_state(scenario, mode, initial)
    p = net.params(W_bar)
    t = np.asarray(times, float)
    xs = ca.MX.sym("x", lay.size)
    ps = ca.MX.sym("p", net.n_params)
    opts = {"reltol": rtol, "abstol": atol, "linear_multistep_method": "adams",
            "nonlinear_solver_iteration": "functional", "max_num_steps": 10 ** 6}
    if net.time_input or net.hold_period is not None:
        X = _reference_at_sea(net, x0, p, t, opts)
    else:
        integ = ca.integrator("reference", "cvodes",
                              {"x": xs, "p": ps, "ode": net.rhs(xs, ps)}, 0.0, list(t[1:]), opts)
        X = np.hstack([x0[:, None], np.asarray(integ(x0=x0, p=p)["xf"])])
    N = scenario.n_agents
    eta = np.stack([X[lay.field(a.id, "eta")].T for a in scenario.agents], axis=1)
    nu = np.stack([X[lay.field(a.id, "nu")].T for a in scenario.agents], axis=1)
    assert eta.shape == (t.size, N, 3)
    return {"time": t, "eta": eta, "nu": nu}


def _reference_at_sea(net, x0: np.ndarray, p: np.ndarray, t: np.ndarray, opts: dict) -> np.ndarray:
    """The network sampled at ``t``, integrated interval by interval with p set for each
    (t0 and the held noise, :meth:`~formlearn_sym.network.Network.params_at`): the hold
    edges must be among the sample times (as the SIL's are, ``rate_hz`` = 1/(m h))."""
    hp = net.hold_period
    if hp is not None:
        edges = hp * np.arange(1, int(np.ceil(t[-1] / hp - 1e-9)))
        if edges.size and not np.all(np.min(np.abs(edges[:, None] - t[None, :]), axis=1) < 1e-9):
            raise ValueError("continuous_reference: every hold edge k/rate_hz must be a sample time")
    xs = ca.MX.sym("x", net.layout.size)
    ps = ca.MX.sym("p", net.n_params)
    dae = {"x": xs, "p": ps}
    if net.time_input:
        dae["t"] = ts = ca.MX.sym("t")
        dae["ode"] = net.rhs(xs, ps, ts)
    else:
        dae["ode"] = net.rhs(xs, ps)
    integs: dict[float, ca.Function] = {}
    X = [x0]
    for a, b in zip(t[:-1], t[1:]):
        key = round(b - a, 12)
        if key not in integs:
            integs[key] = ca.integrator("reference", "cvodes", dae, 0.0, b - a, opts)
        X.append(np.asarray(integs[key](x0=X[-1], p=net.params_at(p, a))["xf"]).ravel())
    return np.stack(X, axis=1)


# ----------------------------------------------------------------------------- comms (issue 16)


def run_sil_comms(scenario: Scenario, library: FirmwareLibrary, h: float, duration: float,
                  mode: str = "learning", initial: dict[int, dict] | None = None,
                  plant_rtol: float = 1e-10, plant_atol: float = 1e-12,
                  wire_library=None, stepped_hold: bool = True) -> SilResult:
    """:func:`run_sil` with the messages routed through the scenario's ``[comms]`` link model.

    The synchronous bus is replaced by the events of
    :class:`~formlearn_sym.comms.schedule.EventSchedule` (same link model, topology, outages,
    duration and seed as the hybrid CVODES run of :mod:`formlearn_sym.hybrid`, hence the same
    events). At a send time t_s agent j's packet is the message its step formed for t_s (the
    step at t_s − h), encoded to bytes in ``comms.format`` (:func:`~formlearn_sym.comms.
    quantize.encode`) and decoded by the receivers; at every step t_k the packets delivered at
    or before t_k enter the receivers' buffers (:class:`~formlearn_sym.comms.schedule.
    ReceiverBuffers`), and slot j of agent i holds ``buffers.value(i, j, t_k, hold)``. A
    delivery is seen at the first step at or after it (at most h late), so the SIL and the
    hybrid run agree to O(h), as :func:`run_sil` and the continuous run do. A switching
    topology sets each slot's weight to a_ij while its link is up, 0 otherwise. Links from a
    continuous sender (the leader by default) use the bus as in :func:`run_sil`.

    The propagating hold is evaluated by :class:`~formlearn_sym.comms.schedule.SteppedHold`
    (one exp(Â h) per distinct Â, then a 6×6 product per message and step; the same values
    to rounding); ``stepped_hold=False`` computes exp(Â·age) directly for every slot and step.

    With ``wire_library`` (a :class:`~formlearn_sym.export.wire.WireLibrary` built from the
    scenario's ``fl_wire.c``) the packets are packed and unpacked by the generated C instead
    of :func:`~formlearn_sym.comms.quantize.encode` / ``decode`` (the same bytes, tested), so
    the firmware's wire format is in the loop.

    Returns
    -------
    SilResult
        ``info`` holds ``packet_bytes`` (the size of one packet in the format),
        ``bytes_sent``, ``packets_sent``, ``deliveries``, ``format``, ``wire``
        (``"python"`` or ``"c"``) and ``hold_exponentials`` (matrix exponentials the
        propagating hold evaluated with the stepped hold, else None).
    """
    from ..comms.quantize import decode, encode, message_bytes
    from ..comms.schedule import DELIVERED, EventSchedule, ReceiverBuffers, SteppedHold
    from ..comms.setup import comms_setup

    if mode not in ("learning", "experience"):
        raise ValueError(f"mode must be 'learning' or 'experience', got {mode!r}")
    setup = comms_setup(scenario)
    if setup.link_model.leader_period > 0:
        from ..errors import ScenarioError

        raise ScenarioError("comms.leader_period", "the fleet SIL routes the agents' messages only; "
                                                   "a sampled leader (> 0) is simulated by the "
                                                   "hybrid run, not by run_sil_comms yet")
    N = scenario.n_agents
    agents, plants, x, bus = _boot(scenario, library, mode, initial, h, plant_rtol, plant_atol)
    qs = setup.quant
    lm = setup.link_model
    senders = {j for j in lm.senders(N) if j > 0}
    seq = {j: 0 for j in senders}

    def wire(j: int, msg: np.ndarray, stamp: float) -> np.ndarray:
        if wire_library is None:
            data = encode(msg, j, seq[j], stamp, qs)
        else:
            data = wire_library.pack(qs.format, msg, j, seq[j], stamp)[0]
        seq[j] += 1
        info["bytes_sent"] += len(data)
        info["packets_sent"] += 1
        if wire_library is None:
            return decode(data, qs).message
        rc, pkt = wire_library.unpack(data)
        if rc != 0:
            raise RuntimeError(f"fl_msg_unpack refused the packet of agent {j} (code {rc})")
        return np.array(pkt.msg)

    info = {"packet_bytes": message_bytes(qs.format), "bytes_sent": 0, "packets_sent": 0,
            "deliveries": 0, "format": qs.format,
            "wire": "python" if wire_library is None else "c"}
    boot_w = {j: wire(j, bus[j], 0.0) for j in senders}
    buffers = ReceiverBuffers(boot_w)
    stepped = SteppedHold(buffers, h) if setup.hold == "propagate" and stepped_hold else None
    ev = EventSchedule(lm, setup.topology, duration, setup.outages).all()
    dl = ev.outcome == DELIVERED
    d_time, d_send = ev.deliver[dl], ev.send[dl]
    if setup.tick > 0:
        d_time = np.ceil(d_time / setup.tick - 1e-9) * setup.tick
    d_sender, d_recv = ev.sender[dl], ev.receiver[dl]
    order = np.lexsort((d_recv, d_sender, d_send, d_time))
    d_time, d_send, d_sender, d_recv = d_time[order], d_send[order], d_sender[order], d_recv[order]
    # the send at t_s carries the message of the step at t_k whose t_k + h is the first
    # sample instant >= t_s (a send at t = 0: the boot message)
    sent: dict[tuple[int, float], np.ndarray] = {}
    sends_at: dict[int, list[tuple[int, float]]] = {}
    for j in senders:
        for ts in lm.broadcast_times(j, N, 0.0, duration):
            ks = int(math.ceil(ts / h - 1e-9)) - 1
            if ks < 0:
                sent[(j, float(ts))] = boot_w[j]
            else:
                sends_at.setdefault(ks, []).append((j, float(ts)))
    w_graph = {(j, i): w for j, i, w in setup.graph.edges}

    kd = 0

    def views(k: int, bus: dict[int, np.ndarray]):
        nonlocal kd
        tk = k * h
        while kd < d_time.size and d_time[kd] <= tk + 1e-9:
            j, i, ts = int(d_sender[kd]), int(d_recv[kd]), float(d_send[kd])
            if (j, ts) in sent:
                buffers.offer(i, j, ts, sent[(j, ts)])
                info["deliveries"] += 1
            kd += 1
        up = {(j, i) for j, i, _ in setup.topology.graph_at(tk + 1e-9).edges}

        def view(ag: FirmwareAgent) -> dict[int, np.ndarray]:
            seen = dict(bus)
            for j in ag.slot_nodes:
                if j in senders:
                    seen[j] = (buffers.value(ag.agent_id, j, tk, setup.hold) if stepped is None
                               else stepped.value(ag.agent_id, j, tk))
            ag.slot_weights = np.array([w_graph.get((j, ag.agent_id), 0.0)
                                        if (j, ag.agent_id) in up else 0.0 for j in ag.slot_nodes])
            return seen
        return view

    def publish(k: int, agent_id: int, msg: np.ndarray) -> None:
        for j, ts in sends_at.get(k, ()):  # this step's message describes t_k + h
            if j == agent_id:
                sent[(j, ts)] = wire(j, msg, ts)

    res = _fleet_loop(scenario, library, mode, h, duration, agents, plants, x, bus, views,
                      publish, info)
    info["hold_exponentials"] = None if stepped is None else stepped.exponentials
    return res


__all__ += ["run_sil_comms"]

"""Hybrid simulation: the network with sampled, delayed, lossy, quantised observer messages.

With a non-ideal ``[comms]`` section (:func:`formlearn_sym.comms.setup.comms_active`),
:func:`formlearn_sym.simulate.simulate` hands the run to :func:`simulate_hybrid`:

* **Model.** The observer of agent i sums, over its incoming links of ``[graph]``,
  a_ij(t) m̃_ij (:func:`formlearn_sym.network.sampled_observer_graph`): m̃_ij is the last
  message received from j (a parameter) on a sampled link, the live message on a
  continuous one (the leader by default); a_ij(t) are parameters too (switching
  topologies). The lower layer runs continuously. p = [p of the network | a (E) | held
  messages (48 per sampled link)]. With ``hold = "propagate"`` the χ̂ and χ̂̇ blocks of each
  held message are 12 extra states y with ẏ = Â_msg y (exp(Â_msg·age) applied
  continuously), appended after the network's states.
* **Events.** The seeded event list of :class:`~formlearn_sym.comms.schedule.EventSchedule`.
  Between two consecutive delivery times (or topology switches) the integrator is called
  once; its grid holds the regular output times (what the recorder and the metrics
  see), the send times in the segment (a send reads the sender's state and the message it
  forms, :func:`formlearn_sym.network.sampled_upper_function`'s ``msgs``, quantised by
  :func:`~formlearn_sym.comms.quantize.quantize`) and the segment's end. At a delivery the
  receivers' buffers (:class:`~formlearn_sym.comms.schedule.ReceiverBuffers`) take the
  packet, the parameters change and CVODES starts again from the (continuous) state:
  simultaneous deliveries are one restart. Sends at an instant read the state before the
  deliveries at that instant.
* **Integrators.** A CasADi integrator has its output grid fixed at construction. The
  segments' grids *relative to their start* repeat whenever the schedule is periodic
  (equal periods, fixed delays, TDMA), so the integrators are kept in a bounded LRU cache
  keyed by the relative grid (:data:`MAX_SEGMENT_INTEGRATORS`); with random jitter the
  grids differ and ``comms.tick`` (delivery times rounded up to a multiple of it) bounds
  how many there are.
* **Newton Jacobian** (:class:`HybridNewtonJacobian`): the one of
  :mod:`formlearn_sym.newton` for the hybrid right-hand side. Because the held messages
  are parameters, ∂χ̂̇_i/∂(χ̂_j, Â_j) = 0 for a sampled link j → i: the observer block loses
  those cross-agent blocks (AD of the hybrid graph gives this, nothing is dropped by hand),
  and with the propagating hold it gains the y blocks. In oracle mode the matrix is the
  exact Jacobian of the hybrid system (tested against CasADi AD).

``solver.method = "lowrank"`` is refused for a non-ideal ``[comms]`` (a scenario rule).
"""

from __future__ import annotations

import dataclasses

import math
import time
import weakref
from collections import OrderedDict
from dataclasses import dataclass, field
from functools import cached_property

import casadi as ca
import numpy as np

from .backend import BufferedCall, RhsBackend
from .comms.quantize import quantize
from .comms.schedule import DELIVERED, EventSchedule, ReceiverBuffers
from .comms.setup import CommsSetup, comms_setup
from .envelope import EnvelopeCheck
from .integrators import CvodesIntegrator
from .interrupts import StopSignals
from .network import AGENT_BLOCK, Network, StateLayout, sampled_upper_function, upper_function
from .newton import NewtonJacobian, _index_sets
from .recorder import Recorder
from .resources import ChunkPlan, check_resources, estimate_resources
from .upper.observer import leader_message_np

__all__ = ["HybridLayout", "HybridNetwork", "HybridNewtonJacobian", "build_hybrid_network",
           "simulate_hybrid", "MAX_SEGMENT_INTEGRATORS"]

#: Segment integrators kept per hybrid network (LRU; one per distinct relative grid).
MAX_SEGMENT_INTEGRATORS = 64
_TOL = 1e-9  # two grid times closer than this are one point (s)


@dataclass(frozen=True)
class HybridLayout(StateLayout):
    """:class:`~formlearn_sym.network.StateLayout` with ``n_hold`` states after the leader
    (the propagating hold's y, 12 per sampled link)."""

    n_hold: int = 0

    @property
    def base_size(self) -> int:
        """States of the network itself."""
        return StateLayout.size.fget(self)

    @property
    def size(self) -> int:
        return self.base_size + self.n_hold

    @property
    def leader(self) -> slice:
        return slice(self.base_size - 6, self.base_size)


@dataclass(eq=False)
class HybridNetwork:
    """The network of one mode with sampled links (see the module docstring).

    Attributes
    ----------
    base : Network
        The continuous network it is built from.
    setup : CommsSetup
    links : list of (j, i)
        The links of ``[graph]`` in order; ``a`` in p follows it.
    sampled : list of int
        Indices into ``links`` of the sampled links (sender's period > 0), in the order of
        the held messages in p.
    layout : HybridLayout
    n_params : int
        len(p) = base.n_params + len(links) + 48·len(sampled).
    rhs, outputs, messages : casadi.Function
        ``hybrid_rhs(x, p) -> x_dot``, ``hybrid_outputs(x, p) -> (tau, z1, z2, WS, F,
        eta_ref)`` and ``hybrid_messages(x, p) -> msgs`` (48×N).
    """

    base: Network
    setup: CommsSetup
    links: list
    sampled: list
    layout: HybridLayout
    n_params: int
    rhs: ca.Function
    outputs: ca.Function
    messages: ca.Function
    lower: ca.Function
    upper_sampled: ca.Function = field(repr=False)

    @property
    def scenario(self):
        return self.base.scenario

    @property
    def mode(self) -> str:
        return self.base.mode

    @property
    def hold(self) -> str:
        return self.setup.hold

    @property
    def n_comms_params(self) -> int:
        return len(self.links) + 48 * len(self.sampled)

    def upper_aug(self, O, c0, y, pc):
        """(obs_dot, chi0_dot, refs, msgs, y_dot) of the sampled upper layer; ``pc`` = [a | held]."""
        E, L = len(self.links), len(self.sampled)
        a = pc[:E]
        H = ca.reshape(pc[E:], 48, L) if L else ca.MX(48, 0)
        y_dot = ca.MX(0, 1)
        if self.hold == "propagate" and L:
            Y = ca.reshape(y, 12, L)
            H = ca.vertcat(Y[0:6, :], H[6:42, :], Y[6:12, :])
            parts = []
            for k in range(L):
                A = ca.reshape(H[6:42, k], 6, 6)
                parts += [ca.mtimes(A, Y[0:6, k]), ca.mtimes(A, Y[6:12, k])]
            y_dot = ca.vertcat(*parts)
        obs_dot, chi0_dot, refs, msgs = self.upper_sampled.call([O, c0, a, H], True, False)
        return obs_dot, chi0_dot, refs, msgs, y_dot

    def weights_at(self, t: float) -> np.ndarray:
        """a_ij(t) of every link: its [graph] weight while its mode has it, else 0."""
        g = self.setup.topology.graph_at(t)
        up = {(j, i) for j, i, _ in g.edges}
        w = {(j, i): a for j, i, a in self.setup.graph.edges}
        return np.array([w[e] if e in up else 0.0 for e in self.links])


def build_hybrid_network(network: Network, setup: CommsSetup | None = None) -> HybridNetwork:
    """The hybrid network of ``network`` (same mode, kernels and lower layer).

    The assembly is that of :func:`formlearn_sym.network.build_network` with the upper
    layer replaced by :func:`~formlearn_sym.network.sampled_upper_function`.
    """
    sc = network.scenario
    setup = setup or comms_setup(sc)
    N, nn = sc.n_agents, sc.lattice.size
    g = sc.gains
    links = [(j, i) for j, i, _ in sc.edges]
    senders = set(setup.link_model.senders(N))
    sampled = [e for e, (j, _) in enumerate(links) if j in senders]
    L = len(sampled)
    base_lay = network.layout
    lay = HybridLayout(N, nn, base_lay.with_weights, n_hold=12 * L if setup.hold == "propagate" else 0)
    n_params = network.n_params + len(links) + 48 * L
    upper_s = sampled_upper_function(sc, network.kernels, links, sampled)
    hn = HybridNetwork(network, setup, links, sampled, lay, n_params, None, None, None,
                       network.lower, upper_s)

    x = ca.MX.sym("x", lay.size)
    p = ca.MX.sym("p", n_params)
    nb = base_lay.size
    agent_states = ca.reshape(x[lay.n_weights: lay.leader.start], AGENT_BLOCK, N)
    chi0 = x[lay.leader]
    obs_dot, chi0_dot, refs, msgs, y_dot = hn.upper_aug(agent_states[6:AGENT_BLOCK, :], chi0,
                                                        x[nb:], p[network.n_params:])
    if network.mode == "learning":
        W = ca.reshape(x[: lay.n_weights], nn, 3 * N)
    elif network.mode == "experience":
        W = ca.reshape(p[: network.n_params], nn, 3 * N)
    else:
        W = None
    low = network.lower.call([agent_states[0:6, :], refs, *([] if W is None else [W])], True, False)
    l_dot, S, tau, z1, z2, WS, Fs, z2_train = low
    parts = []
    if network.mode == "learning":
        from .lower.adaptation import adaptation_function

        adapt = adaptation_function(nn).map(N)
        parts.append(ca.vec(adapt(S, z2_train, W, ca.DM([g.Gamma] * N).T, ca.DM([g.sigma] * N).T)))
    parts += [ca.vec(ca.vertcat(l_dot, obs_dot)), chi0_dot, y_dot]
    hn.rhs = ca.Function("hybrid_rhs", [x, p], [ca.vertcat(*parts)], ["x", "p"], ["x_dot"])
    hn.outputs = ca.Function("hybrid_outputs", [x, p], [tau, z1, z2, WS, Fs, refs[0:3, :]],
                             ["x", "p"], ["tau", "z1", "z2", "WS", "F", "eta_ref"])
    hn.messages = ca.Function("hybrid_messages", [x, p], [msgs], ["x", "p"], ["msgs"])
    return hn


class HybridNewtonJacobian(NewtonJacobian):
    """The Newton-matrix Jacobian of :mod:`formlearn_sym.newton` for a :class:`HybridNetwork`.

    Same blocks and the same (weight) approximation; the observer block is the AD
    Jacobian of the sampled upper layer with the held messages as parameters (their
    cross-agent blocks vanish), plus the propagating hold's y states.
    """

    def __init__(self, hnet: HybridNetwork):
        self.scenario = hnet.scenario
        self.layout = hnet.layout
        self.mode = hnet.mode
        self.n_params = hnet.n_params
        self.n_base_params = hnet.base.n_params
        self.upper = None
        self.lower = hnet.lower
        # the sea's time input and held noise are refused with a non-ideal [comms]
        # (scenario rule comms_without_sea_options): only the base W block can be in p
        self.p_blocks = tuple(hnet.base.p_blocks)
        self.time_input = False
        self._upper_aug = hnet.upper_aug
        self._n_comms = hnet.n_comms_params
        lower, obs = _index_sets(hnet.base)
        self.lower_idx = lower
        self.obs_idx = obs + list(range(hnet.layout.base_size, hnet.layout.size))

    @cached_property
    def observer(self) -> ca.Function:
        """``observer_jac(obs, pc) -> (J_oo, J_ro, refs)``; obs = [χ̂_i, vec Â_i, χ0, y]."""
        N = self.scenario.n_agents
        O = ca.MX.sym("obs", 42, N)
        c0 = ca.MX.sym("chi0", 6)
        y = ca.MX.sym("y", self.layout.n_hold)
        pc = ca.MX.sym("pc", self._n_comms)
        obs_dot, chi0_dot, refs, _, y_dot = self._upper_aug(O, c0, y, pc)
        o_vec = ca.vertcat(ca.vec(O), c0, y)
        o_dot = ca.vertcat(ca.vec(obs_dot), chi0_dot, y_dot)
        refs = ca.vec(refs)
        return ca.Function("observer_jac", [o_vec, pc],
                           [ca.jacobian(o_dot, o_vec), ca.jacobian(refs, o_vec), refs],
                           ["obs", "pc"], ["J_oo", "J_ro", "refs"]).expand()

    def __call__(self, x, p):
        sc, lay = self.scenario, self.layout
        N, nn = sc.n_agents, sc.lattice.size
        nw = lay.n_weights
        J_oo, J_ro, refs_now = self.observer(x[self.obs_idx], p[self.n_base_params:])
        if self.mode == "learning":
            W = [ca.reshape(x[:nw], nn, 3 * N)]
        elif self.mode == "experience":
            W = [ca.reshape(p[: self.n_base_params], nn, 3 * N)]
        else:
            W = []
        J_ll, J_lr = self.lower_jac(x[self.lower_idx], refs_now, *W)
        return self._assemble(J_ll, J_lr, J_oo, J_ro)


# ----------------------------------------------------------------------------- cache

_KEPT: dict[int, dict] = {}


def _kept(network: Network) -> dict:
    key = id(network)
    if key not in _KEPT:
        _KEPT[key] = {}
        weakref.finalize(network, _KEPT.pop, key, None)
    return _KEPT[key]


@dataclass(eq=False)
class _Hybrid:
    """A hybrid network with its backend and segment integrators (kept per network)."""

    net: HybridNetwork
    backend: RhsBackend
    integrators: OrderedDict = field(default_factory=OrderedDict)
    outputs: dict = field(default_factory=dict)
    built: int = 0

    def integrator(self, rel: np.ndarray, settings) -> CvodesIntegrator:
        key = (tuple(np.round(rel, 9)), repr(settings))
        if key in self.integrators:
            self.integrators.move_to_end(key)
            return self.integrators[key]
        integ = CvodesIntegrator(self.net, self.backend, rel, settings)
        self.built += 1
        self.integrators[key] = integ
        while len(self.integrators) > MAX_SEGMENT_INTEGRATORS:
            self.integrators.popitem(last=False)
        return integ

    def output_map(self, n: int) -> BufferedCall:
        if n not in self.outputs:
            if len(self.outputs) > 16:
                self.outputs.pop(next(iter(self.outputs)))
            self.outputs[n] = BufferedCall(self.net.outputs.map(n))
        return self.outputs[n]


def _backend(hn: HybridNetwork, settings) -> RhsBackend:
    nj = HybridNewtonJacobian(hn)
    if getattr(settings, "compile", False):
        from .compile import CompileError, compile_network_rhs, compiler_available

        if compiler_available():
            proxy = _CompileProxy(hn)
            try:
                f, info = compile_network_rhs(proxy, jacobian=nj)
                return RhsBackend("compiled", f, nj, info)
            except CompileError:
                pass
    return RhsBackend("vm", nj.rhs_with_jacobian(hn.rhs), nj)


@dataclass
class _CompileProxy:
    """What :func:`formlearn_sym.compile.compile_network_rhs` reads of a network."""

    hn: HybridNetwork

    @property
    def layout(self):
        return self.hn.layout

    @property
    def n_params(self):
        return self.hn.n_params

    @property
    def rhs(self):
        return self.hn.rhs

    @property
    def scenario(self):
        return self.hn.scenario

    @property
    def mode(self):
        return f"{self.hn.mode}_comms"


def hybrid_for(network: Network, settings) -> _Hybrid:
    """The hybrid network, backend and integrators of ``network`` (built once, kept)."""
    kept = _kept(network)
    setup = comms_setup(network.scenario)
    key = (repr(setup), bool(getattr(settings, "compile", False)))
    if kept.get("key") != key:
        hn = build_hybrid_network(network, setup)
        kept.clear()
        kept.update(key=key, hybrid=_Hybrid(hn, _backend(hn, settings)))
    return kept["hybrid"]


# ----------------------------------------------------------------------------- the run


def _merge(times: np.ndarray) -> np.ndarray:
    """Sorted times with points closer than _TOL merged (the first kept)."""
    t = np.sort(times)
    if t.size < 2:
        return t
    keep = np.concatenate([[True], np.diff(t) > _TOL])
    return t[keep]


def _boot_messages(network: Network, x0: np.ndarray) -> np.ndarray:
    """Every agent's message at t = 0 of the continuous observer (the boot exchange), 48×N."""
    sc = network.scenario
    N = sc.n_agents
    lay = network.layout
    up = network.upper if network.upper is not None else upper_function(sc, network.kernels)
    ag = x0[lay.n_weights: lay.leader.start].reshape(N, AGENT_BLOCK).T
    obs = ag[6:AGENT_BLOCK, :]
    obs_dot = np.asarray(up(obs=obs, chi0=x0[lay.leader])["obs_dot"])
    return np.vstack([obs[0:6], obs[6:42], obs_dot[0:6]])


@dataclass
class HybridStats:
    """Counts of a hybrid run (``SimulationResult.stats["comms"]``)."""

    segments: int = 0
    deliveries: int = 0
    lost: int = 0
    outage: int = 0
    dropped_stale: int = 0
    clipped: int = 0
    sends: int = 0
    integrators_built: int = 0
    segment_cpu_s: float = 0.0

    def to_dict(self) -> dict:
        d = dict(self.__dict__)
        d["cpu_s_per_segment"] = self.segment_cpu_s / self.segments if self.segments else 0.0
        return d


def simulate_hybrid(network: Network, duration: float, x0: np.ndarray | None = None,
                    weights: np.ndarray | None = None, window=None, progress=False, rhs=None,
                    settings=None, max_memory_gb: float | None = None):
    """:func:`formlearn_sym.simulate.simulate` for a non-ideal ``[comms]`` (module docstring).

    Same parameters and result (:class:`~formlearn_sym.simulate.SimulationResult`, on the
    regular output grid); ``stats["comms"]`` adds the event counts
    (:class:`HybridStats`). ``rhs`` (a replacement right-hand side) is not supported.
    """
    from .simulate import SimulationResult

    sc = network.scenario
    so = settings or sc.solver
    if so.method == "auto":  # formlearn_sym.solver_choice: a hybrid run is CVODES's
        so = dataclasses.replace(so, method="bdf")
    if rhs is not None:
        raise ValueError("simulate(rhs=...) cannot replace the hybrid right-hand side of a "
                         "non-ideal [comms]")
    if so.method not in ("bdf", "adams"):
        raise ValueError(f"a non-ideal [comms] needs solver.method bdf or adams, got {so.method!r}")
    if not (duration > 0 and math.isfinite(duration)):
        raise ValueError(f"duration must be positive and finite, got {duration}")
    plan = ChunkPlan.of(duration, so)
    check_resources(estimate_resources(sc, duration, so, network.mode), max_memory_gb)
    N = sc.n_agents
    with StopSignals(defer=False) as stop:
        t_create = time.perf_counter()
        hy = hybrid_for(network, so)
        hn = hy.net
        create_s = time.perf_counter() - t_create
        setup = hn.setup
        p_base = network.params(weights)
        x = network.initial_state(weights if network.mode == "learning" else None) \
            if x0 is None else np.asarray(x0, float).copy()
        nb = network.layout.size
        boot = _boot_messages(network, x)
        qs = setup.quant
        st = HybridStats()

        def q(m):
            v, c = quantize(m, qs)
            st.clipped += c
            return v

        boot_q = {j: q(boot[:, j - 1]) for j in range(1, N + 1)}
        A0 = np.asarray(sc.leader.A0, float)
        boot_q[0] = q(leader_message_np(A0, x[network.layout.leader]))  # a sampled leader's boot
        buffers = ReceiverBuffers(boot_q)
        held = np.concatenate([boot_q[hn.links[e][0]] for e in hn.sampled]) if hn.sampled \
            else np.zeros(0)
        y = np.concatenate([np.concatenate([boot_q[hn.links[e][0]][0:6],
                                            boot_q[hn.links[e][0]][42:48]]) for e in hn.sampled]) \
            if hn.layout.n_hold else np.zeros(0)
        xa = np.concatenate([x, y])
        p = np.concatenate([p_base, hn.weights_at(0.0), held])

        # the events, the output grid, the send times
        ev = EventSchedule(setup.link_model, setup.topology, duration, setup.outages).all()
        st.lost = int(np.sum(ev.outcome == 1))
        st.outage = int(np.sum(ev.outcome == 2))
        dl = ev.outcome == DELIVERED
        d_time = ev.deliver[dl]
        if setup.tick > 0:
            d_time = np.ceil(d_time / setup.tick - 1e-9) * setup.tick
        keep = d_time <= duration + _TOL
        d_time, d_send = d_time[keep], ev.send[dl][keep]
        d_sender, d_recv = ev.sender[dl][keep], ev.receiver[dl][keep]
        order = np.lexsort((d_recv, d_sender, d_send, d_time))
        d_time, d_send, d_sender, d_recv = d_time[order], d_send[order], d_sender[order], d_recv[order]
        switches = [m.start for m in setup.topology.modes(0.0, duration) if m.start > 0]
        bounds = _merge(np.concatenate([d_time[d_time > _TOL], switches, [duration]]))
        bounds = bounds[bounds <= duration + _TOL]
        out_t = np.concatenate([t0 + grid for t0, _, grid in plan.chunks()])
        senders = setup.link_model.senders(N)
        # the leader too when it is sampled (comms.leader_period > 0): its message is χ0's
        send_t = {j: setup.link_model.broadcast_times(j, N, 0.0, duration) for j in senders}
        all_send = _merge(np.concatenate([v for v in send_t.values()] + [np.zeros(0)]))
        sent: dict[tuple[int, float], np.ndarray] = {}

        def record_sends(ts, X, pp):
            for c, t in enumerate(ts):
                msgs = None
                for j, times in send_t.items():
                    if times.size and np.min(np.abs(times - t)) <= _TOL:
                        k = float(times[np.argmin(np.abs(times - t))])
                        if j == 0:
                            sent[(j, k)] = q(leader_message_np(A0, X[network.layout.leader, c]))
                            st.sends += 1
                            continue
                        if msgs is None:
                            msgs = np.asarray(hn.messages(x=X[:, c], p=pp)["msgs"])
                        sent[(j, k)] = q(msgs[:, j - 1])
                        st.sends += 1

        rec = Recorder(network, duration, window)
        check = EnvelopeCheck(network)
        rec.record(np.array([0.0]), x[:, None], network_outputs(hy, xa[:, None], p))
        diagnosis = check(np.array([0.0]), x[:, None])
        status = "ok" if diagnosis is None else "diverged"
        record_sends(np.array([0.0]), xa[:, None], p)
        stop.defer = True
        totals: dict = {}
        t, kd = 0.0, 0
        t_wall = time.perf_counter()
        for b in bounds:
            if status != "ok" or stop.received is not None:
                break
            outs = out_t[(out_t > t + _TOL) & (out_t <= b + _TOL)]
            snd = all_send[(all_send > t + _TOL) & (all_send <= b + _TOL)]
            pts = _merge(np.concatenate([outs, snd, [b]]))
            # a grid time within _TOL of an output time is that output time
            if outs.size:
                idx = np.searchsorted(outs, pts - _TOL)
                idx = np.clip(idx, 0, outs.size - 1)
                close = np.abs(outs[idx] - pts) <= _TOL
                pts = np.where(close, outs[idx], pts)
            integ = hy.integrator(pts - t, so)
            st.integrators_built = hy.built
            c0 = time.process_time()
            try:
                X = np.asarray(integ(x0=xa, p=p)["xf"])
            except RuntimeError as exc:
                status = "failed"
                diagnosis = {"time": float(t), "agent": None, "state": None, "value": None,
                             "reason": str(exc).splitlines()[0], "solver_stats": dict(totals)}
                break
            st.segment_cpu_s += time.process_time() - c0
            st.segments += 1
            s = integ.stats()
            for key in ("nsteps", "nfevals", "nlinsetups", "netfails", "nncfails", "nniters"):
                totals[key] = totals.get(key, 0) + int(s.get(key, 0))
            is_out = np.isin(pts, outs)
            ts_o, X_o = pts[is_out], X[:, is_out]
            if ts_o.size:
                diag = check(ts_o, X_o[:nb])
                if diag is not None:
                    cut = int(np.searchsorted(ts_o, diag["time"]))
                    ts_o, X_o = ts_o[:cut], X_o[:, :cut]
                    diagnosis, status = diag, "diverged"
                    diag["solver_stats"] = dict(totals)
                if ts_o.size:
                    rec.record(ts_o, np.asfortranarray(X_o[:nb]), network_outputs(hy, X_o, p))
            record_sends(pts, X, p)
            xa = X[:, -1].copy()
            t = float(b)
            if status != "ok":
                break
            # deliveries at b, then the parameters of b+
            changed = set()
            while kd < d_time.size and d_time[kd] <= b + _TOL:
                j, i, ts_ = int(d_sender[kd]), int(d_recv[kd]), float(d_send[kd])
                m = sent.get((j, ts_))
                if m is not None and buffers.offer(i, j, ts_, m):
                    changed.add((j, i))
                st.deliveries += 1
                kd += 1
            p = p.copy()
            E = len(hn.links)
            nbp = network.n_params
            p[nbp: nbp + E] = hn.weights_at(t + _TOL)
            for k, e in enumerate(hn.sampled):
                j, i = hn.links[e]
                if (j, i) not in changed:
                    continue
                v = buffers.value(i, j, t, setup.hold)
                p[nbp + E + 48 * k: nbp + E + 48 * (k + 1)] = v
                if hn.layout.n_hold:
                    off = nb + 12 * k
                    xa[off: off + 6] = v[0:6]
                    xa[off + 6: off + 12] = v[42:48]
        wall = time.perf_counter() - t_wall
    st.dropped_stale = buffers.dropped
    if stop.received is not None and status == "ok":
        status = "interrupted"
        diagnosis = {"time": float(rec.t_last), "agent": None, "state": None, "value": None,
                     "signal": int(stop.received), "reason": "interrupted", "solver_stats": totals}
    totals.update({"create_s": create_s, "wall_s": wall, "n_chunks": st.segments,
                   "n_states": hn.layout.size, "method": so.method, "rtol": so.rtol,
                   "atol": so.atol, "comms": st.to_dict(), "backend": hy.backend.kind})
    cat = rec.arrays(window_complete=(status == "ok"))
    return SimulationResult(
        mode=network.mode, period=sc.leader.period,
        offsets=np.array([a.offset for a in sc.agents], float),
        time=cat["time"], eta=cat["eta"], nu=cat["nu"], tau=cat["tau"], z1=cat["z1"],
        z2=cat["z2"], WS=cat["WS"], F=cat["F"], eta_ref=cat["eta_ref"], chi_hat=cat["chi_hat"],
        A_hat_error=cat["A_hat_error"], chi0=cat["chi0"], weight_norms=cat["weight_norms"],
        period_mean_weights=cat["period_mean_weights"],
        window_mean_weights=cat["window_mean_weights"],
        window=tuple(window) if window is not None else None,
        final_state=xa[:nb].copy(), status=status, diagnosis=diagnosis, stats=totals)


def network_outputs(hy: _Hybrid, X: np.ndarray, p: np.ndarray) -> dict:
    """The hybrid outputs at the columns of X (all with parameters p)."""
    n = X.shape[1]
    return hy.output_map(n)(x=np.asfortranarray(X), p=np.tile(p[:, None], (1, n)))

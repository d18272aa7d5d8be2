"""The fleet's nodes: one per agent (its generated firmware step) and one for the plants and leader.

Each node is a loop over the sample instants with a bounded wait at every point; it runs
the same in a process of its own (Zenoh) or a thread (in-process transport).

Handshake (publish/subscribe is not durable, so nothing is sent before every route
exists): every node subscribes first, then publishes a *probe* on each of its keys every
20 ms; a node that has received a probe on every key it subscribes to reports *ready*
(and keeps probing); when every node is ready the orchestrator sends *go* until every
node acknowledged it. Data a node receives before its own go is kept.

Lockstep (:attr:`NodeConfig.mode` ``"lockstep"``): the SIL's sample loop
(:func:`~formlearn_sym.export.sil.run_sil`) cut at the agent boundary. At t_k the plant
publishes every agent's measurement and the leader's message for t_k; agent i waits for its
measurement and for the message of t_k of every node its slots hear, steps, and publishes
τ_k and its message for t_k+1; the plant waits for every τ_k, integrates the plants over
[t_k, t_k+1) with the SIL's CVODES integrators and advances the leader. The same numbers
in the same order: equal to the SIL bit for bit (float64 packets).

Realtime (``"realtime"``): the plant ticks on the wall clock every h; at tick k it integrates
with the newest τ it has (late ones counted), then publishes; an agent steps as soon as a
measurement arrives (older queued ones are skipped and counted) with the newest message of
each neighbour (a message older than t_k counted stale). Every packet's one-way latency is
recorded per link.
"""

from __future__ import annotations

import json
import time
from array import array
from collections import Counter, defaultdict, deque
from dataclasses import asdict, dataclass

import numpy as np

from ..upper.observer import MESSAGE_SIZE
from .frames import (BOOT, DATA, END, PROBE, Keys, WireCodec, attachment, pack_act, pack_sense,
                     read_attachment, unpack_act, unpack_sense)
from .transport import Inbox, Transport

__all__ = ["NodeConfig", "FleetTimeout", "FleetStopped", "Node", "AgentNode", "PlantNode",
           "initial_state"]

#: Probe and ready period of the handshake, s.
PROBE_PERIOD = 0.02
#: How long a node keeps reading after its last step for packets still in flight, s.
DRAIN_S = 0.5


class FleetTimeout(RuntimeError):
    """A node waited longer than its timeout (the message names the node, step and wait)."""


class FleetStopped(RuntimeError):
    """The orchestrator said stop (another node failed, or a signal)."""


@dataclass(frozen=True)
class NodeConfig:
    """Everything a node needs, as JSON for a worker process.

    Attributes
    ----------
    run : str
        Run id (the keys' prefix).
    generated : str
        The generation folder.
    firmware_library, wire_library : str
        Host builds of ``fl_firmware.c`` and ``fl_wire.c``.
    wire_format : str
    h : float
    steps : int
        Sample instants 0..steps (``round(duration / h)``, as the SIL).
    mode : {"lockstep", "realtime"}
    firmware : {"learning", "experience"}
    initial : {"scenario", "orbit"}
    wait_timeout : float
        Longest wait for any packet, s.
    handshake_timeout : float
    port : int
        The orchestrator's Zenoh port (0: in-process).
    parent_pid : int
        The orchestrator's pid (a node whose parent changed ends).
    """

    run: str
    generated: str
    firmware_library: str
    wire_library: str
    wire_format: str
    h: float
    steps: int
    mode: str
    firmware: str
    initial: str
    wait_timeout: float
    handshake_timeout: float
    port: int = 0
    parent_pid: int = 0

    def to_json(self) -> str:
        return json.dumps(asdict(self))

    @classmethod
    def from_json(cls, text: str) -> "NodeConfig":
        return cls(**json.loads(text))


def initial_state(scenario, initial: str, firmware: str, W):
    """The SIL's ``initial`` for ``--initial scenario|orbit`` (on the orbit with the knowledge
    as Ŵ(0) when learning with weights, as the tests of the SIL)."""
    from ..export.sil import on_orbit_initial

    if initial == "scenario":
        return None
    return on_orbit_initial(scenario, W if (firmware == "learning" and W is not None) else None)


def _sil_pieces(cfg: NodeConfig):
    """Scenario, firmware agents, CVODES plants and states exactly as :func:`run_sil` builds
    them (its helpers: the same objects give the same bits)."""
    from ..export.codegen import load_generated
    from ..export.sil import FirmwareLibrary, build_fleet  # run_sil's own constructor

    scenario, W, _ = load_generated(cfg.generated)
    lib = FirmwareLibrary(cfg.firmware_library)
    init = initial_state(scenario, cfg.initial, cfg.firmware, W)
    fleet = build_fleet(scenario, lib, cfg.firmware, init, cfg.h, 1e-10, 1e-12)
    return scenario, lib, fleet.agents, fleet.plants, fleet.states


class Node:
    """Subscriptions, publishers, the handshake and a bounded receive with statistics."""

    name = "node"

    def __init__(self, cfg: NodeConfig, transport: Transport, subs: list[str], pubs: list[str]):
        from ..export.wire import WireLibrary

        self.cfg = cfg
        self.keys = Keys(cfg.run)
        self.codec = WireCodec(WireLibrary(cfg.wire_library), cfg.wire_format, cfg.h)
        self.inbox = Inbox()
        self.subs = list(subs)
        for key in self.subs + [self.keys.ctl("go"), self.keys.ctl("stop"), self.keys.ctl("end")]:
            transport.subscribe(key, self.inbox)
        self.pubs = list(pubs)
        ctl = [self.keys.ctl("ready"), self.keys.ctl("started")]
        # one publisher per key: its routes are the ones the handshake's probes proved
        self._put = {k: transport.publisher(k) for k in self.pubs + ctl}
        self._stash: deque = deque()
        self.sent: Counter = Counter()
        self.received: Counter = Counter()
        self.latency: dict[str, array] = defaultdict(lambda: array("q"))  # ns, per packet
        self.ended = False

    def put(self, key: str, payload: bytes, kind: int = DATA) -> None:
        self._put[key](payload, attachment(kind, time.monotonic_ns()))
        if kind in (DATA, BOOT):
            self.sent[key] += 1

    def handshake(self) -> dict:
        """Probe until every route is live, report ready, return the go's content."""
        deadline = time.monotonic() + self.cfg.handshake_timeout
        live: set[str] = set()
        last = 0.0
        while True:
            self.check_parent()
            now = time.monotonic()
            if now > deadline:
                missing = sorted(set(self.subs) - live)
                raise FleetTimeout(f"{self.name}: handshake: nothing heard on {missing or 'ctl/go'} "
                                   f"within {self.cfg.handshake_timeout:g} s")
            if now - last >= PROBE_PERIOD:
                last = now
                for key in self.pubs:
                    self.put(key, b"", PROBE)
                if live >= set(self.subs):
                    self.put(self.keys.ctl("ready"), self.name.encode(), PROBE)
            s = self.inbox.get(PROBE_PERIOD / 2)
            if s is None:
                continue
            if s.key == self.keys.ctl("go"):
                self.put(self.keys.ctl("started"), self.name.encode(), PROBE)
                return json.loads(s.payload.decode() or "{}")
            if s.key == self.keys.ctl("stop"):
                raise FleetStopped(f"{self.name}: stopped by the orchestrator")
            if read_attachment(s.attachment)[0] == PROBE:
                live.add(s.key)
            else:
                self._stash.append(s)  # a node that already started: keep its data

    def receive(self, timeout: float):
        """The next data sample within ``timeout`` s (None if none); probes and repeated
        go's are skipped, a stop raises, the end of the plant sets :attr:`ended`."""
        deadline = time.monotonic() + timeout
        while True:
            if self._stash:
                s = self._stash.popleft()
            else:
                s = self.inbox.get(deadline - time.monotonic())
                if s is None:
                    return None
            kind, sent_ns = read_attachment(s.attachment)
            if s.key == self.keys.ctl("stop"):
                raise FleetStopped(f"{self.name}: stopped by the orchestrator")
            if s.key == self.keys.ctl("end"):
                if kind != END:  # the plant's handshake probes this key too
                    continue
                self.ended = True
                return s
            if kind not in (DATA, BOOT) or s.key not in self.subs:
                continue
            self.received[s.key] += 1
            self.latency[s.key].append(s.recv_ns - sent_ns)
            return s

    def drain(self, expected: dict[str, int] | None = None) -> None:
        """Read what is still in flight: until ``expected`` counts are met or :data:`DRAIN_S`."""
        deadline = time.monotonic() + DRAIN_S
        while time.monotonic() < deadline:
            if expected is not None and all(self.received[k] >= n for k, n in expected.items()):
                return
            self.receive(max(0.0, deadline - time.monotonic()))

    def stats(self) -> dict:
        """Counts per key, the latencies received per key (:func:`~formlearn_sym.deploy.
        linkstats.latency_summary`, ms) and this node's CPU time."""
        from .linkstats import latency_summary

        return {"sent": dict(self.sent), "received": dict(self.received),
                "latency_ms": {k: latency_summary(v) for k, v in self.latency.items()},
                "cpu_s": time.process_time() if self.cfg.port else time.thread_time()}

    def check_parent(self) -> None:
        """End when the orchestrator is gone (its pid no longer our parent)."""
        import os

        if self.cfg.parent_pid and os.getppid() != self.cfg.parent_pid:
            raise FleetStopped(f"{self.name}: the orchestrator is gone")


class AgentNode(Node):
    """Agent i: its firmware step, its slots, nothing else of the fleet."""

    def __init__(self, cfg: NodeConfig, transport: Transport, agent_id: int):
        self.name = f"agent_{agent_id}"
        sc, lib, agents, _, _ = _sil_pieces(cfg)
        self.agent = next(a for a in agents if a.agent_id == agent_id)
        self.boot_fn = lib.function("message")
        self.heard = [j for j in self.agent.slot_nodes if j >= 0]
        k = Keys(cfg.run)
        super().__init__(cfg, transport, [k.sense(agent_id)] + [k.msg(j) for j in self.heard],
                         [k.msg(agent_id), k.act(agent_id)])
        self.id = agent_id
        self.pre: dict[int, np.ndarray] = {}
        self.data: dict[int, dict[int, np.ndarray]] = {j: {} for j in self.heard}
        self.latest: dict[int, tuple[int, np.ndarray]] = {}
        self.sense: dict[int, tuple] = {}
        self.counts = Counter()
        self.k_now = 0  # the step the node is at (unwraps the packets' 16-bit sequence)

    def _take(self, s) -> None:
        """File one sample: a measurement, a neighbour's boot or step message."""
        if s.key == self.keys.sense(self.id):
            k, eta, nu, tau_app = unpack_sense(s.payload)
            self.sense[k] = (eta, nu, tau_app)
            return
        j = int(s.key.rsplit("/", 1)[-1])
        sender, seq, msg = self.codec.unpack(s.payload, self.k_now)
        if sender != j:  # a packet must name the node of its key
            self.counts["bad_sender"] += 1
            return
        if read_attachment(s.attachment)[0] == BOOT:
            self.pre[sender] = msg
            return
        if sender == 0 and seq == 0:
            self.pre[0] = msg  # the leader's exact message is its boot message too
        self.data[sender][seq] = msg
        if seq >= self.latest.get(sender, (-1,))[0]:
            self.latest[sender] = (seq, msg)

    def _wait(self, done, what, until_end: bool = False) -> None:
        """Take samples until ``done()``; at most :attr:`NodeConfig.wait_timeout` s (and, with
        ``until_end``, until the plant's end)."""
        deadline = time.monotonic() + self.cfg.wait_timeout
        while not done():
            self.check_parent()
            if self.ended:
                if until_end:
                    return
                raise FleetTimeout(f"{self.name}: the run ended while it waited for {what()}")
            left = deadline - time.monotonic()
            s = self.receive(left) if left > 0 else None
            if s is None:
                raise FleetTimeout(f"{self.name}: waited {self.cfg.wait_timeout:g} s for {what()}")
            if s.key != self.keys.ctl("end"):
                self._take(s)

    def _boot(self) -> None:
        ag = self.agent
        pre = np.concatenate([ag.chi_hat, ag.A_hat.ravel(order="F"), np.zeros(6)])
        self.put(self.keys.msg(self.id), self.codec.pack(pre, self.id, 0), BOOT)
        self._wait(lambda: all(j in self.pre for j in self.heard),
                   lambda: f"the boot messages of {[j for j in self.heard if j not in self.pre]}")
        msg = self.boot_fn(ag.slots(self.pre), ag.slot_weights, ag.chi_hat, ag.A_hat)[0].ravel()
        self.put(self.keys.msg(self.id), self.codec.pack(msg, self.id, 0))
        self._wait(lambda: all(0 in self.data[j] for j in self.heard),
                   lambda: f"the first messages of {[j for j in self.heard if 0 not in self.data[j]]}")

    def _lockstep_inputs(self, k: int):
        self._wait(lambda: k in self.sense and all(k in self.data[j] for j in self.heard),
                   lambda: f"step {k}: " + ", ".join(
                       (["its measurement"] if k not in self.sense else [])
                       + [f"the message of node {j}" for j in self.heard if k not in self.data[j]]))
        bus = {j: self.data[j].pop(k) for j in self.heard}
        for j in self.heard:  # older ones are never used again
            for old in [s for s in self.data[j] if s < k]:
                del self.data[j][old]
        return k, self.sense.pop(k), bus

    def _realtime_inputs(self, last: int):
        self._wait(lambda: any(k > last for k in self.sense), lambda: f"a measurement after step {last}",
                   until_end=True)
        newer = sorted(k for k in self.sense if k > last)
        if not newer:
            return None
        k = newer[-1]
        self.counts["skipped"] += len(newer) - 1
        meas = self.sense[k]
        self.sense.clear()
        bus = {}
        for j in self.heard:
            seq, msg = self.latest[j]
            self.counts["stale"] += seq < k
            bus[j] = msg
        for j in self.heard:
            self.data[j].clear()
        return k, meas, bus

    def run(self) -> dict:
        """Handshake, boot, the step loop; returns the messages sent and the statistics."""
        self.handshake()
        self._boot()
        steps = self.cfg.steps
        messages = np.full((steps + 1, MESSAGE_SIZE), np.nan)
        k = -1
        for _ in range(steps + 1):
            got = (self._lockstep_inputs(k + 1) if self.cfg.mode == "lockstep"
                   else self._realtime_inputs(k))
            if got is None:
                break
            k, (eta, nu, tau_app), bus = got
            self.k_now = k + 1
            ag = self.agent
            tau, msg, z1 = ag(self.cfg.h, bus, eta, nu, tau_app if ag.thrust_feedback else None)
            self.put(self.keys.act(self.id), pack_act(k, tau, z1))
            self.put(self.keys.msg(self.id), self.codec.pack(msg, self.id, k + 1))
            messages[k] = msg
            self.counts["steps"] += 1
            if k >= steps:
                break
        n = self.cfg.steps + 1
        self.drain({self.keys.msg(j): (n if j == 0 else n + 2) for j in self.heard}
                   if self.cfg.mode == "lockstep" else None)
        return {"name": self.name, "messages": messages, **self.stats(), "counts": dict(self.counts)}


class PlantNode(Node):
    """The N plants (CVODES, as the SIL) and the virtual leader."""

    name = "plant"

    def __init__(self, cfg: NodeConfig, transport: Transport):
        from ..export.sil import navigation_noise

        sc, _, agents, plants, x = _sil_pieces(cfg)
        self.scenario, self.agents, self.plants, self.x = sc, agents, plants, x
        self.ids = [a.agent_id for a in agents]
        self.noise = navigation_noise(sc, cfg.steps * cfg.h)
        k = Keys(cfg.run)
        super().__init__(cfg, transport, [k.act(i) for i in self.ids],
                         [k.sense(i) for i in self.ids] + [k.msg(0), k.ctl("end")])
        self.acts: dict[int, dict[int, tuple]] = {i: {} for i in self.ids}
        self.counts = Counter()

    def _take(self, s) -> None:
        if s.key.rsplit("/", 2)[-2] == "act":
            k, tau, z1 = unpack_act(s.payload)
            self.acts[int(s.key.rsplit("/", 1)[-1])][k] = (tau, z1)

    def _collect(self, k: int):
        """τ_k, z1_k of every agent: waited for (lockstep) or the newest by the tick (realtime)."""
        cfg = self.cfg
        if cfg.mode == "lockstep":
            deadline = time.monotonic() + cfg.wait_timeout
            while not all(k in self.acts[i] for i in self.ids):
                self.check_parent()
                s = self.receive(deadline - time.monotonic())
                if s is None:
                    late = [i for i in self.ids if k not in self.acts[i]]
                    raise FleetTimeout(f"plant: step {k}: waited {cfg.wait_timeout:g} s for the "
                                       f"thrust of agents {late}")
                self._take(s)
            return [self.acts[i].pop(k) for i in self.ids]
        tick = self.t0 + (k + 1) * cfg.h
        while True:
            left = tick - time.monotonic()
            if left <= 0:
                break
            s = self.receive(left)
            if s is not None:
                self._take(s)
        self.counts["overruns"] += (time.monotonic() - tick) > cfg.h
        out = []
        for i in self.ids:
            have = [j for j in self.acts[i] if j <= k]
            if not have:
                out.append(self.last.get(i, (np.zeros(3), np.full(3, np.nan))))
                self.counts["late"] += 1
                continue
            j = max(have)
            self.counts["late"] += j < k
            self.last[i] = self.acts[i][j]
            for old in have:
                del self.acts[i][old]
            out.append(self.last[i])
        return out

    def run(self) -> dict:
        """Handshake, the leader's first message, the step loop; returns the trajectories."""
        from ..export.sil import plant_params
        from .reference import LeaderReference

        cfg, sc = self.cfg, self.scenario
        self.handshake()
        leader = LeaderReference(sc, cfg.h)
        N, steps = len(self.ids), cfg.steps
        out = {k: np.zeros((steps + 1, N, 3)) for k in ("eta", "nu", "tau", "z1")}
        self.t0 = time.monotonic()
        self.last: dict[int, tuple] = {}
        for k in range(steps + 1):
            self.put(self.keys.msg(0), self.codec.pack(leader.message(), 0, k))
            n_k = self.noise(k * cfg.h) if self.noise is not None else None
            for n, ag in enumerate(self.agents):
                xi = self.x[ag.agent_id]
                meas = xi[0:6] if n_k is None else xi[0:6] + n_k[ag.agent_id]
                self.put(self.keys.sense(ag.agent_id),
                         pack_sense(k, meas[0:3], meas[3:6], xi[6:9] if xi.size > 6 else np.zeros(3)))
                out["eta"][k, n], out["nu"][k, n] = xi[0:3], xi[3:6]
            for n, (tau, z1) in enumerate(self._collect(k)):
                out["tau"][k, n], out["z1"][k, n] = tau, z1
            if k == steps:
                break
            for n, ag in enumerate(self.agents):
                res = self.plants[n](x0=self.x[ag.agent_id], p=plant_params(sc, out["tau"][k, n], k * cfg.h))
                self.x[ag.agent_id] = np.asarray(res["xf"]).ravel()
            leader.advance()
        wall = time.monotonic() - self.t0
        if cfg.mode == "realtime":
            for _ in range(3):
                self.put(self.keys.ctl("end"), b"", END)
        self.drain({self.keys.act(i): steps + 1 for i in self.ids} if cfg.mode == "lockstep" else None)
        return {"name": self.name, **out, "wall_s": wall, **self.stats(), "counts": dict(self.counts)}

"""The SIL with the messages routed through the scenario's ``[comms]`` link model.

:class:`LinkBus` replaces the synchronous bus of the sample loop by the events of
:class:`~formlearn_sym.comms.schedule.EventSchedule`: the same link model, topology,
outages, duration and seed as the engine's run (:class:`~formlearn_sym.solver.link_events.
LinkEvents`), hence the same sends, losses and deliveries. Every sampled sender goes through
it, the virtual leader too when ``comms.leader_period > 0``. The packets are bytes in
``comms.format`` (:class:`PacketCodec`: :mod:`formlearn_sym.comms.quantize`, or the generated
``fl_wire`` C). Together with the sea in the plants and the noise in the navigation output
(:mod:`~formlearn_sym.export.sil.loop`), every combination of options runs in one loop.
"""

from __future__ import annotations

import math

import numpy as np

from ...comms.quantize import decode, encode, message_bytes, quantize
from ...comms.schedule import LOST, OUTAGE, EventSchedule, ReceiverBuffers, SteppedHold
from ...comms.setup import comms_setup
from ...linalg import expm
from ...scenario import Scenario
from ...upper.observer import leader_message_np
from .agents import FirmwareAgent, boot_messages, build_fleet
from .library import CFunction, FirmwareLibrary
from .loop import IdealBus, SilResult, check_mode, fleet_loop

__all__ = ["PacketCodec", "LinkBus", "run_sil_comms"]

_TOL = 1e-9  # two instants closer than this are one (s), as the engine's events


class PacketCodec:
    """Puts a message on the wire and takes it off, counting packets, bytes and clips.

    Parameters
    ----------
    quant : QuantSettings
        ``comms.format`` and its ranges.
    wire_library : WireLibrary, optional
        The generated ``fl_wire`` C (:func:`~formlearn_sym.export.wire.build_wire_library`)
        instead of :func:`~formlearn_sym.comms.quantize.encode` / ``decode`` (the same bytes).
    """

    def __init__(self, quant, wire_library=None):
        self.quant, self.wire = quant, wire_library
        self._seq: dict[int, int] = {}
        self.packets = self.bytes = self.clipped = self.boot_packets = 0

    def send(self, sender: int, msg: np.ndarray, stamp: float, boot: bool = False) -> np.ndarray:
        """The message as every receiver decodes it from sender's packet stamped ``stamp``
        (``boot``: a packet of the boot exchange, counted apart from the run's broadcasts)."""
        seq = self._seq.get(sender, 0)
        self._seq[sender] = seq + 1
        if self.wire is None:
            data = encode(msg, sender, seq, stamp, self.quant)
            if self.quant.format == "int16":
                self.clipped += quantize(msg, self.quant)[1]
            out = decode(data, self.quant).message
        else:
            data, clipped = self.wire.pack(self.quant.format, msg, sender, seq, stamp)
            self.clipped += clipped
            rc, pkt = self.wire.unpack(data)
            if rc != 0:
                raise RuntimeError(f"fl_msg_unpack refused the packet of node {sender} (code {rc})")
            out = np.array(pkt.msg)
        if boot:
            self.boot_packets += 1
        else:
            self.packets += 1
            self.bytes += len(data)
        return out


class LinkBus(IdealBus):
    """The bus of :func:`run_sil_comms`: messages sent, lost, delayed and held as the link
    model says.

    * **Sends.** At a send time t_s agent j's packet carries the message its step formed
      for the first sample instant ≥ t_s (the step at t_s − h or later; a send at t = 0:
      the message of its boot state, formed with what it holds then, as the engine's);
      the leader's carries the exact [χ0(t_s), vec A0, A0 χ0(t_s)].
    * **Deliveries.** The packets delivered at or before t_k enter the receivers' buffers
      (:class:`~formlearn_sym.comms.schedule.ReceiverBuffers`) before the step at t_k, so
      a delivery is seen at most h late: the SIL and the engine agree to O(h).
    * **What a step reads.** Slot j of agent i holds the buffer's value at t_k with the
      scenario's hold (the propagating one stepped by exp(Â h),
      :class:`~formlearn_sym.comms.schedule.SteppedHold`, unless ``stepped_hold`` is
      False); a link from a continuous sender is the synchronous bus's; a switching
      topology sets each slot's weight to a_ij while its link is up, 0 otherwise.

    Parameters
    ----------
    scenario : Scenario
    h, duration : float
    messages : dict of int to (48,) array
        The bus after boot; every sampled sender's boot message is held by every receiver
        (as sent: quantised) until a newer one is delivered.
    agents : list of FirmwareAgent
    message_fn : CFunction
        The firmware's ``message`` (an agent's message from its state and its slots).
    wire_library : WireLibrary, optional
        See :class:`PacketCodec`.
    stepped_hold : bool
        Evaluate the propagating hold by steps (default) or by exp(Â·age) every time.
    """

    def __init__(self, scenario: Scenario, h: float, duration: float,
                 messages: dict[int, np.ndarray], agents: list[FirmwareAgent],
                 message_fn: CFunction, wire_library=None, stepped_hold: bool = True):
        super().__init__(scenario, h, messages)
        setup = self.setup = comms_setup(scenario)
        N = scenario.n_agents
        self.senders = frozenset(setup.link_model.senders(N))
        self.codec = PacketCodec(setup.quant, wire_library)
        self.buffers = ReceiverBuffers({j: self.codec.send(j, messages[j], 0.0, boot=True)
                                        for j in sorted(self.senders)})
        self.stepped = (SteppedHold(self.buffers, h)
                        if setup.hold == "propagate" and stepped_hold else None)
        self._agents = {ag.agent_id: ag for ag in agents}
        self._message = message_fn
        self._chi0_start = np.asarray(scenario.leader.chi0, float)
        self._weights = {(j, i): w for j, i, w in setup.graph.edges}
        self._sent: dict[tuple[int, float], np.ndarray] = {}
        self._schedule(EventSchedule(setup.link_model, setup.topology, duration, setup.outages).all())
        self._plan_sends(h, duration, N)
        self._t, self._up = 0.0, set()

    def _schedule(self, ev) -> None:
        """The deliveries in the order the engine applies them (ticks rounded up)."""
        self._lost = int(np.sum(ev.outcome == LOST))
        self._outage = int(np.sum(ev.outcome == OUTAGE))
        self._d_time, self._d_send, self._d_sender, self._d_recv = ev.deliveries(self.setup.tick)
        self._kd = 0
        self._deliveries = 0

    def _plan_sends(self, h: float, duration: float, N: int) -> None:
        """Which step's message each agent's send carries; the leader's send times."""
        lm = self.setup.link_model
        self._sends_at: dict[int, list[tuple[int, float]]] = {}
        self._boot_sends: list[tuple[int, float]] = []
        for j in sorted(self.senders - {0}):
            for ts in lm.broadcast_times(j, N, 0.0, duration):
                # the step at t_k forms the message for t_k + h: the first instant >= t_s
                ks = int(math.ceil(ts / h - _TOL)) - 1
                (self._boot_sends if ks < 0 else self._sends_at.setdefault(ks, [])).append(
                    (j, float(ts)))
        self._leader_sends = [float(ts) for ts in lm.broadcast_times(0, N, 0.0, duration)]
        self._kl = 0

    # ------------------------------------------------------------------ the loop's calls

    def begin(self, k: int, t: float) -> None:
        """Step k at t_k: the links up, the sends due (before the deliveries at t_k, as in
        the engine), then the deliveries at or before t_k."""
        self._t = t
        self._up = {(j, i) for j, i, _ in self.setup.topology.graph_at(t + _TOL).edges}
        while self._kl < len(self._leader_sends) and self._leader_sends[self._kl] <= t + _TOL:
            ts = self._leader_sends[self._kl]
            chi0 = expm(self.A0 * ts) @ self._chi0_start
            self._sent[(0, ts)] = self.codec.send(0, leader_message_np(self.A0, chi0), ts)
            self._kl += 1
        if k == 0:
            for j, ts in self._boot_sends:
                ag = self._agents[j]
                seen, w = self.read(ag)
                m = self._message(ag.slots(seen), w, ag.chi_hat, ag.A_hat)[0]
                self._sent[(j, ts)] = self.codec.send(j, m.ravel().astype(float), ts)
        self._deliver(t)

    def _deliver(self, t: float) -> None:
        while self._kd < self._d_time.size and self._d_time[self._kd] <= t + _TOL:
            kd = self._kd
            key = (int(self._d_sender[kd]), float(self._d_send[kd]))
            if key in self._sent:
                self.buffers.offer(int(self._d_recv[kd]), key[0], key[1], self._sent[key])
            self._deliveries += 1
            self._kd += 1

    def read(self, agent: FirmwareAgent) -> tuple[dict[int, np.ndarray], np.ndarray]:
        """The messages ``agent`` reads at t_k (held ones for sampled senders) and its
        slots' a_ij(t_k)."""
        i, t = agent.agent_id, self._t
        seen = dict(self.messages)
        for j in agent.slot_nodes:
            if j in self.senders:
                seen[j] = (self.buffers.value(i, j, t, self.setup.hold) if self.stepped is None
                           else self.stepped.value(i, j, t))
        w = np.array([self._weights.get((j, i), 0.0) if (j, i) in self._up else 0.0
                      for j in agent.slot_nodes])
        return seen, w

    def publish(self, k: int, agent_id: int, msg: np.ndarray) -> None:
        """The step's message (for t_k + h) on the synchronous part, and in every packet
        whose send time it serves."""
        super().publish(k, agent_id, msg)
        for j, ts in self._sends_at.get(k, ()):
            if j == agent_id:
                self._sent[(j, ts)] = self.codec.send(j, msg, ts)

    @property
    def info(self) -> dict:
        """``packet_bytes`` (one packet in the format), ``packets_sent`` and ``bytes_sent``
        (the run's broadcasts, the leader's included), ``boot_packets`` (the boot exchange),
        ``deliveries``, ``lost``, ``outage``, ``dropped_stale`` (a packet older than the held
        one), ``clipped`` (int16 entries saturated), ``format``, ``wire`` (``"python"`` or
        ``"c"``), ``hold_exponentials`` (matrix exponentials of the stepped propagating
        hold, else None)."""
        c = self.codec
        return {"packet_bytes": message_bytes(c.quant.format), "bytes_sent": c.bytes,
                "packets_sent": c.packets, "boot_packets": c.boot_packets,
                "deliveries": self._deliveries, "lost": self._lost, "outage": self._outage,
                "dropped_stale": self.buffers.dropped, "clipped": c.clipped,
                "format": c.quant.format, "wire": "python" if c.wire is None else "c",
                "hold_exponentials": None if self.stepped is None else self.stepped.exponentials}


def run_sil_comms(scenario: Scenario, library: FirmwareLibrary, h: float, duration: float,
                  mode: str = "learning", initial: dict[int, dict] | None = None,
                  plant_rtol: float = 1e-10, plant_atol: float = 1e-12,
                  wire_library=None, stepped_hold: bool = True) -> SilResult:
    """:func:`~formlearn_sym.export.sil.loop.run_sil` with the messages routed through the
    scenario's ``[comms]`` link model (:class:`LinkBus`).

    Every option composes: the sea's (thrust and rate limits, anti-windup, current, waves,
    navigation noise) with any link (sampled, delayed, lossy, quantised, zero-order or
    propagating hold, switching topology, outages, a sampled leader).

    Parameters
    ----------
    scenario, library, h, duration, mode, initial, plant_rtol, plant_atol
        As for :func:`~formlearn_sym.export.sil.loop.run_sil`.
    wire_library : WireLibrary, optional
        Pack and unpack every packet with the generated ``fl_wire`` C (a
        :class:`~formlearn_sym.export.wire.WireLibrary` built from the scenario's
        ``fl_wire.c``) instead of :mod:`formlearn_sym.comms.quantize`: the same bytes
        (tested), so the firmware's wire format is in the loop.
    stepped_hold : bool
        The propagating hold by steps of exp(Â h) (default; the same values to rounding),
        or exp(Â·age) for every slot and step.

    Returns
    -------
    SilResult
        ``info`` as :attr:`LinkBus.info`.
    """
    check_mode(mode)
    fleet = build_fleet(scenario, library, mode, initial, h, plant_rtol, plant_atol)
    bus = LinkBus(scenario, h, duration, boot_messages(scenario, library, fleet.agents),
                  fleet.agents, library.function("message"), wire_library, stepped_hold)
    return fleet_loop(scenario, library, mode, h, duration, fleet, bus)

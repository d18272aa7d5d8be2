"""The link events of a run: the sends, the deliveries and the receivers' buffers.

With sampled links (a non-ideal ``[comms]``) every sender broadcasts its estimates at its own
send times and each packet reaches its receivers after a delay, or is lost
(:class:`~formlearn_sym.comms.schedule.EventSchedule`). :class:`LinkEvents` forms the
messages at the send times (the engine integrates to them), quantises them as the wire
format does, and at each delivery instant writes the messages the receivers keep into the
held blocks of p (and, with the propagating hold, into its states): the restarts of the
event-driven engine (:mod:`formlearn_sym.solver.events`) that are known only as the run
reaches them. :class:`DeliveryPlan` works out before the run which packet each receiver
keeps.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ..comms.quantize import Quantizer
from ..comms.schedule import LOST, OUTAGE, EventSchedule, ReceiverBuffers
from ..network.assembly import Network, boot_messages
from ..upper.observer import leader_message_np
from .buffered import BufferedCall
from .events import TOL, merge_times, times_within

__all__ = ["LinkStats", "DeliveryPlan", "LinkEvents"]


@dataclass
class LinkStats:
    """Counts of the link events of a run (``SimulationResult.stats["comms"]``)."""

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


class DeliveryPlan:
    """Which message each delivery of a run writes, worked out when the run starts.

    A receiver keeps, per sender, the delivered packet with the latest send time; one not
    newer than the message it holds is dropped (:class:`~formlearn_sym.comms.schedule.
    ReceiverBuffers`). That depends on the send times alone, so the buffers are played
    through the whole delivery table once, here: a delivery then writes a kept message into
    its link's slot. A send instant's messages are kept (:meth:`keep`) until the last
    delivery that reads them.

    Parameters
    ----------
    table : tuple of 4 arrays
        The run's deliveries (delivery time, send time, sender, receiver), in the order a
        receiver applies them (:meth:`~formlearn_sym.comms.schedule.EventChunk.deliveries`).
    who : list of list of (int, float)
        Each send instant's senders (ascending) and their exact send times.
    slots : list of (int, int)
        The sampled links (sender, receiver): a delivery over link k writes slot k.
    buffers : ReceiverBuffers
        Played through here (its ``dropped`` counts the stale packets).
    """

    def __init__(self, table, who, slots, buffers: ReceiverBuffers):
        d_time, d_send, d_sender, d_recv = table
        self.d_time = d_time
        slot = {link: k for k, link in enumerate(slots)}
        where = {(j, t): (u, r) for u, w in enumerate(who) for r, (j, t) in enumerate(w)}
        none = np.zeros(0)  # a placeholder: the buffers' rule reads the send times only
        n = d_time.size
        self._slot = [-1] * n  # −1: dropped as stale, or over a link with no slot
        self._src: list[tuple[int, int, float] | None] = [None] * n
        last_use = np.full(len(who), -1)
        for k, (j, i, ts) in enumerate(zip(d_sender.tolist(), d_recv.tolist(), d_send.tolist())):
            src = where.get((j, ts))
            if src is None:  # no such send (the engine offers only recorded messages)
                continue
            if buffers.offer(i, j, ts, none):
                self._slot[k] = slot.get((j, i), -1)
                if self._slot[k] >= 0:
                    self._src[k] = (src[0], src[1], ts)
                    last_use[src[0]] = k
        self._last_use = last_use
        self._free = np.argsort(last_use, kind="stable")  # instants by their last delivery
        self._kf = 0
        self._k = 0  # the next delivery
        self._kept: dict[int, np.ndarray] = {}

    def keep(self, u: int, messages: np.ndarray) -> None:
        """Keep the (48, n) ``messages`` of send instant ``u`` (one column per sender, as in
        ``who``) if a delivery still to come reads one of them."""
        if self._last_use[u] >= self._k:
            self._kept[u] = np.ascontiguousarray(messages.T)  # a sender's message per row

    def due(self, t: float) -> tuple[int, dict[int, tuple[np.ndarray, float]]]:
        """The deliveries up to the instant ``t`` not applied yet: how many, and for each
        slot they change its last kept message (48,) and that message's send time."""
        k0, k1 = self._k, int(np.searchsorted(self.d_time, t + TOL, "right"))
        if k1 <= k0:
            return 0, {}
        self._k = k1
        last = {}
        for k in range(k0, k1):
            if self._slot[k] >= 0:
                last[self._slot[k]] = k
        out = {}
        for s, k in last.items():
            u, r, ts = self._src[k]
            out[s] = (self._kept[u][r], ts)
        free, use = self._free, self._last_use
        while self._kf < free.size and use[free[self._kf]] < k1:
            self._kept.pop(int(free[self._kf]), None)
            self._kf += 1
        return k1 - k0, out


class LinkEvents:
    """Sends and deliveries over the sampled links of ``network`` (its ``[comms]``).

    Parameters
    ----------
    network : Network
        With sampled links (``network.links`` not None).
    duration : float
        The run's length (s).
    x0 : (n,) array
        The initial state (the boot exchange: every receiver holds every sender's message of
        t = 0 until a newer one is delivered).

    Notes
    -----
    The seeded events are those of :class:`~formlearn_sym.comms.schedule.EventSchedule`;
    delivery times are rounded up to ``comms.tick`` when it is set. Messages are quantised
    (``comms.format``) when sent.

    Which packet each receiver keeps depends on the send times only (a packet not newer than
    the held one is dropped), so the receivers' buffers are played through once, when the
    run starts (:class:`DeliveryPlan`): a delivery then only copies the message it keeps
    into p. Each delivery instant costs the run a stepper call of its own, so what is done
    per instant is kept to a few array operations.
    """

    def __init__(self, network: Network, duration: float, x0: np.ndarray):
        self.net = network
        self.links = network.links
        setup = self.links.setup
        self.setup = setup
        N = network.scenario.n_agents
        self.stats = LinkStats()
        self._quantize = Quantizer(setup.quant)
        boot = boot_messages(network, x0)
        self._boot = {j: self._q(boot[:, j]) for j in range(0, N + 1)}
        self.buffers = ReceiverBuffers(self._boot)
        self._A0 = np.asarray(network.scenario.leader.A0, float)
        ev = EventSchedule(setup.link_model, setup.topology, duration, setup.outages).all()
        self.stats.lost = int(np.sum(ev.outcome == LOST))
        self.stats.outage = int(np.sum(ev.outcome == OUTAGE))
        self.d_time, self.d_send, self.d_sender, self.d_recv = ev.deliveries(setup.tick, duration)
        self.send_times = {j: setup.link_model.broadcast_times(j, N, 0.0, duration)
                           for j in setup.link_model.senders(N)}
        self._all_sends = merge_times(*self.send_times.values())
        # who sends at each instant of _all_sends, and the exact send time of each
        self._who: list[list[tuple[int, float]]] = [[] for _ in range(self._all_sends.size)]
        for j, times in sorted(self.send_times.items()):  # each instant's senders ascending
            idx = np.clip(np.searchsorted(self._all_sends, times - TOL), 0, self._all_sends.size - 1)
            for k, t in zip(idx, times):
                self._who[int(k)].append((j, float(t)))
        # per instant: the columns of the agents' broadcasts (48×N) it sends, and the leader
        self._cols = [np.array([j - 1 for j, _ in who if j > 0], dtype=np.intp) for who in self._who]
        self._ks = 0  # the next send instant (sends are recorded in time order)
        # the leader's broadcast [χ0, vec A0, A0 χ0]: vec A0 is the same in every one
        self._m0 = leader_message_np(self._A0, np.zeros(6))
        lay = network.layout
        pl = network.param_layout
        self._sampled_links = [self.links.links[e] for e in self.links.sampled]
        self._held_start = pl.slice("held").start if pl.has("held") else None
        self._hold_start = lay.hold.start if lay.n_hold else None
        self._leader = lay.leader
        # the network's broadcasts alone, expanded and called zero-copy: a send costs microseconds
        self._upper = BufferedCall(network.messages.expand())
        self.plan = DeliveryPlan((self.d_time, self.d_send, self.d_sender, self.d_recv),
                                 self._who, self._sampled_links, self.buffers)

    def _q(self, m: np.ndarray) -> np.ndarray:
        """The message (48,) or messages (48, k) as the receivers see them."""
        v, c = self._quantize(m)
        self.stats.clipped += c
        return v

    def initial(self, p: np.ndarray, x: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """p and x (copies) with the held messages and the propagating hold at t = 0: every
        sender's boot message, as sent (quantised)."""
        p, x = np.array(p, float), np.array(x, float)
        pl, lay = self.net.param_layout, self.net.layout
        senders = [self.links.links[e][0] for e in self.links.sampled]
        if pl.has("held"):
            p[pl.slice("held")] = np.concatenate([self._boot[j] for j in senders])
        if lay.n_hold:
            x[lay.hold] = np.concatenate([np.r_[self._boot[j][0:6], self._boot[j][42:48]]
                                          for j in senders])
        return p, x

    # ------------------------------------------------------------------ schedule

    def restarts(self, t0: float, t1: float) -> np.ndarray:
        """Delivery instants in (t0, t1]."""
        # sorted: the instants of (t0, t1] by search, not by a mask of the run
        return merge_times(times_within(self.d_time, t0, t1))

    def samples(self, t0: float, t1: float) -> np.ndarray:
        """Send instants in (t0, t1] (the state is needed there)."""
        return times_within(self._all_sends, t0, t1)

    # ------------------------------------------------------------------ state

    def _instant(self, t: float) -> int:
        """The send instant at ``t``, or −1."""
        s, u = self._all_sends, self._ks
        if u < s.size and abs(s[u] - t) <= TOL:
            return u
        u = min(int(np.searchsorted(s, t - TOL)), s.size - 1)
        return u if abs(s[u] - t) <= TOL else -1

    def record_sends(self, ts: np.ndarray, X: np.ndarray, p: np.ndarray) -> None:
        """Form the messages sent at the instants ``ts`` (columns of X, parameters p)."""
        if not self._all_sends.size:
            return
        for c, t in enumerate(ts):
            u = self._instant(float(t))
            if u < 0:
                continue
            self._ks = u + 1
            who, cols = self._who[u], self._cols[u]
            M = np.empty((48, len(who)))
            if cols.size:
                lead = len(who) - cols.size  # sorted: the leader first, if it sends
                M[:, lead:] = self._messages(X[:, c], p)[:, cols]
            if who[0][0] == 0:
                chi0 = X[self._leader, c]
                M[:, 0] = self._m0
                M[0:6, 0] = chi0
                M[42:48, 0] = self._A0 @ chi0
            q = self._q(M)  # every sender of the instant at once
            self.stats.sends += len(who)
            self.plan.keep(u, q)

    def _messages(self, x: np.ndarray, p: np.ndarray) -> np.ndarray:
        """Every agent's broadcast at the state x (48×N): the upper block's ``msgs``."""
        return self._upper(x=x, p=p)["msgs"]

    def deliver(self, t: float, p: np.ndarray, x: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Apply every delivery at the instant ``t``: the held messages in p and, with the
        propagating hold, its states in x. Both are written in place (the engine's own
        copies) and returned."""
        n, kept = self.plan.due(t)
        if not n:
            return p, x
        self.stats.deliveries += n
        held0, hold0, hold = self._held_start, self._hold_start, self.setup.hold
        for s, (m, ts) in kept.items():
            v = self.buffers.held_value(m, t - ts, hold)
            p[held0 + 48 * s: held0 + 48 * (s + 1)] = v
            if hold0 is not None:
                off = hold0 + 12 * s
                x[off: off + 6] = v[0:6]
                x[off + 6: off + 12] = v[42:48]
        return p, x

    def finish(self) -> dict:
        """The counts, when the run ends."""
        self.stats.dropped_stale = self.buffers.dropped
        return self.stats.to_dict()

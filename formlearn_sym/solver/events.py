"""The events of a run, merged from every source's own schedule.

A run is a sequence of segments between **restarts**, the instants where a held input of p
changes: navigation updates, Gauss–Markov current samples and topology switches (fixed in
advance, :class:`~formlearn_sym.network.inputs.HeldInputs`) and message deliveries
(:class:`LinkEvents`: their content is the sender's state at its send time, so they are
applied as the run reaches them). Between restarts the integrator needs the state at the
**sample** times: the output grid and the send times of the sampled links.

Conventions (every path of the engine keeps them):

* a held input is right-continuous: the value delivered or sampled at t is in effect from
  t on, and the outputs recorded at t use it;
* a send at t reads the state and the messages before the deliveries at t;
* simultaneous deliveries are one restart.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ..comms.quantize import quantize
from .buffered import BufferedCall
from ..comms.schedule import LOST, OUTAGE, EventSchedule, ReceiverBuffers
from ..network.assembly import Network, boot_messages
from ..upper.observer import leader_message_np

__all__ = ["TOL", "merge_times", "times_within", "LinkStats", "LinkEvents"]

#: Two event times closer than this are one instant (s).
TOL = 1e-9


def times_within(v: np.ndarray, a: float, b: float) -> np.ndarray:
    """The times of sorted ``v`` in (a, b] (each end widened by :data:`TOL`): a slice."""
    return v[np.searchsorted(v, a + TOL, "right"): np.searchsorted(v, b + TOL, "right")]


def merge_times(*arrays: np.ndarray) -> np.ndarray:
    """The sorted union of ``arrays`` with times closer than :data:`TOL` merged (first kept)."""
    t = np.sort(np.concatenate([np.asarray(a, float).ravel() for a in arrays] + [np.zeros(0)]))
    if t.size < 2:
        return t
    return t[np.concatenate([[True], np.diff(t) > TOL])]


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
    """

    def __init__(self, network: Network, duration: float, x0: np.ndarray):
        self.net = network
        self.links = network.links
        setup = self.links.setup
        self.setup = setup
        N = network.scenario.n_agents
        self.stats = LinkStats()
        boot = boot_messages(network, x0)
        self._boot = {j: self._q(boot[:, j]) for j in range(0, N + 1)}
        self.buffers = ReceiverBuffers(self._boot)
        self._A0 = np.asarray(network.scenario.leader.A0, float)
        ev = EventSchedule(setup.link_model, setup.topology, duration, setup.outages).all()
        self.stats.lost = int(np.sum(ev.outcome == LOST))
        self.stats.outage = int(np.sum(ev.outcome == OUTAGE))
        self.d_time, self.d_send, self.d_sender, self.d_recv = ev.deliveries(setup.tick, duration)
        self._kd = 0
        self.send_times = {j: setup.link_model.broadcast_times(j, N, 0.0, duration)
                           for j in setup.link_model.senders(N)}
        self._all_sends = merge_times(*self.send_times.values())
        # who sends at each instant of _all_sends, and the exact send time of each
        self._who: list[list[tuple[int, float]]] = [[] for _ in range(self._all_sends.size)]
        for j, times in sorted(self.send_times.items()):  # each instant's senders ascending
            idx = np.clip(np.searchsorted(self._all_sends, times - TOL), 0, self._all_sends.size - 1)
            for k, t in zip(idx, times):
                self._who[int(k)].append((j, float(t)))
        self._sent: dict[tuple[int, float], np.ndarray] = {}
        # the leader's broadcast [χ0, vec A0, A0 χ0]: vec A0 is the same in every one
        self._m0 = leader_message_np(self._A0, np.zeros(6))
        lay = network.layout
        # where a delivery writes: looked up once, not at each of the run's deliveries
        pl = network.param_layout
        self._sampled_links = [self.links.links[e] for e in self.links.sampled]
        self._held_start = pl.slice("held").start if pl.has("held") else None
        self._hold_start = lay.hold.start if lay.n_hold else None
        self._leader = lay.leader
        # the network's broadcasts alone, expanded and called zero-copy: a send costs microseconds
        self._upper = BufferedCall(network.messages.expand())

    def _q(self, m: np.ndarray) -> np.ndarray:
        """The message (48,) or messages (48, k) as the receivers see them."""
        v, c = quantize(m, self.setup.quant)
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

    def record_sends(self, ts: np.ndarray, X: np.ndarray, p: np.ndarray) -> None:
        """Form the messages sent at the instants ``ts`` (columns of X, parameters p)."""
        s = self._all_sends
        if not s.size:
            return
        for c, t in enumerate(ts):
            k = min(int(np.searchsorted(s, t - TOL)), s.size - 1)
            who = self._who[k] if abs(s[k] - t) <= TOL else ()
            if not who:
                continue
            senders = [j for j, _ in who]
            M = np.empty((48, len(who)))
            if senders[-1] > 0:  # sorted: an agent sends
                M[:] = self._messages(X[:, c], p)[:, [max(j - 1, 0) for j in senders]]
            if senders[0] == 0:
                chi0 = X[self._leader, c]
                M[:, 0] = self._m0
                M[0:6, 0] = chi0
                M[42:48, 0] = self._A0 @ chi0
            q = self._q(M)  # every sender of the instant at once
            for (j, tj), col in zip(who, q.T):
                self._sent[(j, tj)] = col
            self.stats.sends += len(who)

    def _messages(self, x: np.ndarray, p: np.ndarray) -> np.ndarray:
        """Every agent's broadcast at the state x (48×N): the upper block's ``msgs``."""
        return self._upper(x=x, p=p)["msgs"]

    def deliver(self, t: float, p: np.ndarray, x: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Apply every delivery at the instant ``t``: the held messages in p (a copy) and, with
        the propagating hold, its states in x (a copy)."""
        changed = set()
        while self._kd < self.d_time.size and self.d_time[self._kd] <= t + TOL:
            k = self._kd
            j, i, ts = int(self.d_sender[k]), int(self.d_recv[k]), float(self.d_send[k])
            m = self._sent.get((j, ts))
            if m is not None and self.buffers.offer(i, j, ts, m):
                changed.add((j, i))
            self.stats.deliveries += 1
            self._kd += 1
        if not changed:
            return p, x
        p, x = p.copy(), x.copy()
        held0, hold0 = self._held_start, self._hold_start
        for k, (j, i) in enumerate(self._sampled_links):
            if (j, i) not in changed:
                continue
            v = self.buffers.value(i, j, t, self.setup.hold)
            p[held0 + 48 * k: held0 + 48 * (k + 1)] = v
            if hold0 is not None:
                off = hold0 + 12 * k
                x[off: off + 6] = v[0:6]
                x[off + 6: off + 12] = v[42:48]
        return p, x

    def finish(self) -> dict:
        """The counts, when the run ends."""
        self.stats.dropped_stale = self.buffers.dropped
        return self.stats.to_dict()

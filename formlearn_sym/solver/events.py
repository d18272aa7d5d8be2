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

from ..comms.quantize import Quantizer
from .buffered import BufferedCall
from ..comms.schedule import LOST, OUTAGE, EventSchedule, ReceiverBuffers
from ..network.assembly import Network, boot_messages
from ..upper.observer import leader_message_np

__all__ = ["TOL", "merge_times", "times_within", "batch_grid", "BatchGrids", "LinkStats",
           "LinkEvents"]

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


def batch_grid(a: float, b: float, outs: np.ndarray, sends: np.ndarray):
    """(points, output mask, send mask) of the interval (a, b]: its outputs, sends and b."""
    o, s = times_within(outs, a, b), times_within(sends, a, b)
    if o.size and abs(o[-1] - b) <= TOL:  # the common cases: outputs only, or sends on them
        is_send = np.zeros(o.size, bool)
        if not s.size:
            return o, np.ones(o.size, bool), is_send
        k = np.minimum(np.searchsorted(o, s - TOL), o.size - 1)
        if np.all(np.abs(o[k] - s) <= TOL):
            is_send[k] = True
            return o, np.ones(o.size, bool), is_send
    pts = merge_times(o, s, [b])
    if o.size:  # a grid time within TOL of an output time is that output time
        idx = np.clip(np.searchsorted(o, pts - TOL), 0, o.size - 1)
        pts = np.where(np.abs(o[idx] - pts) <= TOL, o[idx], pts)
    is_out = np.isin(pts, o)
    is_send = np.abs(pts[:, None] - s[None, :]).min(axis=1) <= TOL if s.size else \
        np.zeros(pts.size, bool)
    return pts, is_out, is_send


class BatchGrids:
    """The grids of a chunk's batches (:func:`batch_grid` of each), found for all at once.

    In the common case (a batch ends on an output time and each of its sends falls on one)
    a batch's grid is a slice of the chunk's output times and its masks are slices of two
    arrays made once per chunk (views: read them, do not write them); any other batch gets
    :func:`batch_grid`. Either way the arrays are those :func:`batch_grid` returns.

    Parameters
    ----------
    starts, bounds : (n,) arrays
        Each batch's start and end (s), increasing.
    outs, sends : arrays
        The chunk's output and send times (s), sorted.
    """

    def __init__(self, starts: np.ndarray, bounds: np.ndarray, outs: np.ndarray,
                 sends: np.ndarray):
        self.starts, self.bounds, self.outs, self.sends = starts, bounds, outs, sends
        # the slices of times_within(v, a, b) for every batch
        self.o = (np.searchsorted(outs, starts + TOL, "right"),
                  np.searchsorted(outs, bounds + TOL, "right"))
        self.s = (np.searchsorted(sends, starts + TOL, "right"),
                  np.searchsorted(sends, bounds + TOL, "right"))
        self.ones = np.ones(outs.size, bool)
        self.send_on = np.zeros(outs.size, bool)  # the outputs a send falls on
        if sends.size and outs.size:
            k = np.minimum(np.searchsorted(outs, sends - TOL), outs.size - 1)
            on = np.abs(outs[k] - sends) <= TOL
            self.send_on[k[on]] = True
        self.n_on = np.r_[0, np.cumsum(self.send_on)]
        last = np.maximum(self.o[1] - 1, 0)
        self.ends_on = (self.o[1] > self.o[0]) & (np.abs(outs[last] - bounds) <= TOL) \
            if outs.size else np.zeros(bounds.size, bool)

    def __call__(self, n: int):
        """(points, output mask, send mask) of batch ``n``."""
        i, j = int(self.o[0][n]), int(self.o[1][n])
        si, sj = int(self.s[0][n]), int(self.s[1][n])
        if self.ends_on[n] and self.n_on[j] - self.n_on[i] == sj - si:
            return self.outs[i:j], self.ones[i:j], self.send_on[i:j]
        return batch_grid(float(self.starts[n]), float(self.bounds[n]), self.outs, self.sends)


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

    Which packet each receiver keeps depends on the send times only (a packet not newer than
    the held one is dropped), so the receivers' buffers are played through once, when the
    run starts (:meth:`_plan`): a delivery then only copies the message it keeps into p.
    Each delivery instant costs the run a stepper call of its own, so what is done per
    instant is kept to a few array operations.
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
        self._plan()

    def _plan(self) -> None:
        """Play the receivers' buffers through the delivery table: for each delivery the
        link slot it writes (−1: dropped as stale, or a link with no slot) and where its
        message will be kept (send instant, sender's row); :attr:`buffers` counts the drops."""
        slot = {link: k for k, link in enumerate(self._sampled_links)}
        where = {(j, t): (u, r) for u, who in enumerate(self._who) for r, (j, t) in enumerate(who)}
        # a placeholder: the buffers' rule looks at the send times only
        none = np.zeros(0)
        n = self.d_time.size
        self._d_slot = [-1] * n
        self._d_src: list[tuple[int, int, float] | None] = [None] * n
        last_use = np.full(len(self._who), -1)
        for k, (j, i, ts) in enumerate(zip(self.d_sender.tolist(), self.d_recv.tolist(),
                                           self.d_send.tolist())):
            src = where.get((j, ts))
            if src is None:  # no such send (the engine offers only recorded messages)
                continue
            if self.buffers.offer(i, j, ts, none):
                self._d_slot[k] = slot.get((j, i), -1)
                if self._d_slot[k] >= 0:
                    self._d_src[k] = (src[0], src[1], ts)
                    last_use[src[0]] = k
        # the sends' messages are kept until their last delivery (by instant)
        self._last_use = last_use
        self._free = np.argsort(last_use, kind="stable")
        self._kf = 0
        self._kept: dict[int, np.ndarray] = {}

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
            if self._last_use[u] >= self._kd:  # a delivery still to come keeps one of them
                self._kept[u] = np.ascontiguousarray(q.T)  # a sender's message per row

    def _messages(self, x: np.ndarray, p: np.ndarray) -> np.ndarray:
        """Every agent's broadcast at the state x (48×N): the upper block's ``msgs``."""
        return self._upper(x=x, p=p)["msgs"]

    def deliver(self, t: float, p: np.ndarray, x: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Apply every delivery at the instant ``t``: the held messages in p and, with the
        propagating hold, its states in x. Both are written in place (the engine's own
        copies) and returned."""
        k0 = self._kd
        k1 = int(np.searchsorted(self.d_time, t + TOL, "right"))
        if k1 <= k0:
            return p, x
        self._kd = k1
        self.stats.deliveries += k1 - k0
        changed = {}  # slot → its last kept delivery of the instant
        for k in range(k0, k1):
            s = self._d_slot[k]
            if s >= 0:
                changed[s] = k
        held0, hold0, hold = self._held_start, self._hold_start, self.setup.hold
        for s, k in changed.items():
            u, r, ts = self._d_src[k]
            v = self.buffers.held_value(self._kept[u][r], t - ts, hold)
            p[held0 + 48 * s: held0 + 48 * (s + 1)] = v
            if hold0 is not None:
                off = hold0 + 12 * s
                x[off: off + 6] = v[0:6]
                x[off + 6: off + 12] = v[42:48]
        free, last = self._free, self._last_use
        while self._kf < free.size and last[free[self._kf]] < k1:
            self._kept.pop(int(free[self._kf]), None)
            self._kf += 1
        return p, x

    def finish(self) -> dict:
        """The counts, when the run ends."""
        self.stats.dropped_stale = self.buffers.dropped
        return self.stats.to_dict()

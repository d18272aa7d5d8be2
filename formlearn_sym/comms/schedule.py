"""The communication events of a run: who sends when, who receives what when, what is lost.

:class:`EventSchedule` turns a :class:`~formlearn_sym.comms.link.LinkModel`, a
:class:`~formlearn_sym.comms.topology.TopologySchedule` and optional link outages into a
seeded, reproducible list of events over [0, T]: one per (broadcast, link) with the send time,
sender j, receiver i and the delivery time (NaN when lost). Events come in chunks sorted by
their **key**, the delivery time (the send time for a lost packet), so a 1000 s run with 1 s
messages costs a few milliseconds and never holds more than a chunk.

Reproducibility: every link j → i has its own random stream (seeded from ``(seed, j, i)``),
consumed in packet order, three uniforms per broadcast of j (loss-chain move, loss, delay
jitter) whether or not the link exists in the current mode. The events therefore do not depend
on the chunk length, and adding a link does not change the draws of the others.

Receivers' buffers (:class:`ReceiverBuffers`): receiver i holds, per sender j, the delivered
message with the **latest send time**; a packet that arrives after a newer one from the same
sender (possible with random delay) is dropped. Before the first delivery a receiver holds the
sender's message of t = 0 (the boot exchange, as in the firmware SIL). Between deliveries the
held message is used either as is (zero-order hold) or with its estimate propagated from its
time stamp by the sender's Â (``hold="propagate"``).
"""

from __future__ import annotations

import bisect
import math
from dataclasses import dataclass
from typing import Iterator

import numpy as np

from ..errors import ScenarioError
from ..linalg import expm
from ..upper.graph import Digraph
from ..upper.observer import MESSAGE_SIZE, message_layout
from .link import LinkModel
from .topology import Mode, TopologySchedule

__all__ = ["DELIVERED", "LOST", "OUTAGE", "OutageSettings", "Outage", "EventChunk",
           "EventSchedule", "ReceiverBuffers"]

#: Event outcomes.
DELIVERED, LOST, OUTAGE = 0, 1, 2


@dataclass(frozen=True)
class Outage:
    """Link ``sender → receiver`` is down on [start, end)."""

    sender: int
    receiver: int
    start: float
    end: float


@dataclass(frozen=True)
class OutageSettings:
    """Random link outages: each link alternates up/down with exponential durations.

    Parameters
    ----------
    mean_up : float
        Mean time a link stays up, s (default ``inf``: no random outages).
    mean_down : float
        Mean outage length, s (default 0).
    fixed : tuple of Outage
        Outages at given times, in addition to the random ones.
    """

    mean_up: float = math.inf
    mean_down: float = 0.0
    fixed: tuple[Outage, ...] = ()

    def __post_init__(self):
        if not self.mean_up > 0:
            raise ScenarioError("comms.outages.mean_up", f"must be > 0, got {self.mean_up!r}")
        if not (math.isfinite(self.mean_down) and self.mean_down >= 0):
            raise ScenarioError("comms.outages.mean_down", f"must be finite and >= 0, got {self.mean_down!r}")


@dataclass(frozen=True)
class EventChunk:
    """Events of one chunk, sorted by key (delivery time, or send time if lost).

    Attributes
    ----------
    send : (n,) float
    sender, receiver : (n,) int
    deliver : (n,) float
        Delivery time; NaN when not delivered.
    outcome : (n,) int
        ``DELIVERED``, ``LOST`` (loss model) or ``OUTAGE`` (link down).
    """

    send: np.ndarray
    sender: np.ndarray
    receiver: np.ndarray
    deliver: np.ndarray
    outcome: np.ndarray

    def __len__(self) -> int:
        return len(self.send)

    def deliveries(self, tick: float = 0.0, until: float | None = None) -> tuple[np.ndarray, ...]:
        """The delivered packets in the order a receiver applies them: (delivery time, send
        time, sender, receiver), sorted by those keys in that order; delivery times rounded
        up to ``tick`` (s) when it is > 0, and only those up to ``until`` (s) when given.
        The engine's link events and the SIL's links both take them from here."""
        dl = self.outcome == DELIVERED
        d_time = self.deliver[dl]
        if tick > 0:  # 1e-9: instants closer than a nanosecond are one (the engine's rule)
            d_time = np.ceil(d_time / tick - 1e-9) * tick
        keep = slice(None) if until is None else d_time <= until + 1e-9
        cols = [d_time[keep], self.send[dl][keep], self.sender[dl][keep], self.receiver[dl][keep]]
        order = np.lexsort((cols[3], cols[2], cols[1], cols[0]))
        return tuple(c[order] for c in cols)

    @property
    def key(self) -> np.ndarray:
        """Sort key: the delivery time, or the send time of an undelivered packet."""
        return np.where(np.isnan(self.deliver), self.send, self.deliver)

    @staticmethod
    def concatenate(chunks) -> "EventChunk":
        chunks = list(chunks)
        if not chunks:
            e = np.zeros(0)
            return EventChunk(e, e.astype(int), e.astype(int), e, e.astype(int))
        return EventChunk(*(np.concatenate([getattr(c, f) for c in chunks])
                            for f in ("send", "sender", "receiver", "deliver", "outcome")))


def _sorted(ev: EventChunk) -> EventChunk:
    o = np.lexsort((ev.receiver, ev.sender, ev.send, ev.key))
    return EventChunk(ev.send[o], ev.sender[o], ev.receiver[o], ev.deliver[o], ev.outcome[o])


class _LinkStream:
    """Random stream and loss-chain state of one link."""

    def __init__(self, seed: int, j: int, i: int):
        self.rng = np.random.Generator(np.random.PCG64(np.random.SeedSequence([seed, 1, j, i])))
        self.orng = np.random.Generator(np.random.PCG64(np.random.SeedSequence([seed, 2, j, i])))
        self.chain = 0
        self.down: list[tuple[float, float]] = []  # random outages generated so far
        self.horizon = 0.0  # outages known up to here
        self.up = True


class EventSchedule:
    """The seeded communication events of a run over [0, duration].

    Parameters
    ----------
    link_model : LinkModel
    topology : TopologySchedule or Digraph
        Who hears whom, and when (a Digraph is a constant topology).
    duration : float
        End of the run, s. Broadcasts at send times in [0, duration); deliveries after
        ``duration`` are not listed.
    outages : OutageSettings
        Random and fixed link outages (default: none).

    Notes
    -----
    Only sampled senders (period > 0) produce events; links from a continuous sender (the
    leader by default) stay ideal and continuous.
    """

    def __init__(self, link_model: LinkModel, topology: TopologySchedule | Digraph,
                 duration: float, outages: OutageSettings = OutageSettings()):
        if isinstance(topology, Digraph):
            topology = TopologySchedule.constant(topology)
        if not (math.isfinite(duration) and duration > 0):
            raise ScenarioError("comms.duration", f"must be a finite number > 0, got {duration!r}")
        self.model = link_model
        self.topology = topology
        self.duration = float(duration)
        self.outages = outages
        self.n = topology.n_agents
        self.senders = link_model.senders(self.n)
        self.links = sorted((j, i) for j, i in topology.all_edges() if j in self.senders)

    # ------------------------------------------------------------------ outages

    def _advance_outages(self, s: _LinkStream, t: float) -> None:
        if not math.isfinite(self.outages.mean_up):
            return
        while s.horizon <= t:
            if s.up:
                s.horizon += s.orng.exponential(self.outages.mean_up)
            else:
                d = s.orng.exponential(self.outages.mean_down)
                s.down.append((s.horizon, s.horizon + d))
                s.horizon += d
            s.up = not s.up

    def _is_down(self, s: _LinkStream, j: int, i: int, t: np.ndarray) -> np.ndarray:
        down = np.zeros(len(t), bool)
        if len(t) and math.isfinite(self.outages.mean_up):
            self._advance_outages(s, float(t.max()))
            if s.down:
                # the random outages are generated in order and do not overlap: the last
                # one starting at or before t decides (a search, not a scan of all of them)
                iv = np.asarray(s.down, float)
                k = np.searchsorted(iv[:, 0], t, side="right") - 1
                down |= (k >= 0) & (t < iv[np.maximum(k, 0), 1])
        for o in self.outages.fixed:
            if o.sender == j and o.receiver == i:
                down |= (t >= o.start) & (t < o.end)
        return down

    # ------------------------------------------------------------------ events

    def chunks(self, length: float = 100.0) -> Iterator[EventChunk]:
        """Events in chunks of ``length`` s of key time, each chunk sorted by key.

        Generation is lazy: chunk k draws the broadcasts with send times in its interval and
        releases every pending event whose key is before the interval's end (later broadcasts
        cannot come before it).
        """
        if not length > 0:
            raise ValueError("chunk length must be > 0")
        streams = {(j, i): _LinkStream(self.model.seed, j, i) for j, i in self.links}
        pending = EventChunk.concatenate([])
        t0 = 0.0
        while t0 < self.duration:
            t1 = min(self.duration, t0 + length)
            new = [pending]
            for j in self.senders:
                ts = self.model.broadcast_times(j, self.n, t0, t1)
                if not len(ts):
                    continue
                present = {i: np.array([any(jj == j and ii == i for jj, ii, _ in
                                            self.topology.graph_at(t).edges) for t in ts])
                           for i in range(1, self.n + 1) if (j, i) in streams}
                for i, has in present.items():
                    s = streams[(j, i)]
                    L = self.model.link_settings(j, i)
                    u = s.rng.random((len(ts), 3))
                    lost, s.chain = L.loss.draw(u, s.chain)
                    delay = L.delay + L.jitter * u[:, 2]
                    down = self._is_down(s, j, i, ts)
                    outcome = np.where(down, OUTAGE, np.where(lost, LOST, DELIVERED))
                    deliver = np.where(outcome == DELIVERED, ts + delay, np.nan)
                    keep = has & ~(np.nan_to_num(deliver, nan=-1.0) > self.duration)
                    new.append(EventChunk(ts[keep], np.full(keep.sum(), j), np.full(keep.sum(), i),
                                          deliver[keep], outcome[keep]))
            allev = _sorted(EventChunk.concatenate(new))
            last = t1 >= self.duration
            ready = np.ones(len(allev), bool) if last else allev.key < t1
            out = EventChunk(*(getattr(allev, f)[ready] for f in
                               ("send", "sender", "receiver", "deliver", "outcome")))
            pending = EventChunk(*(getattr(allev, f)[~ready] for f in
                                   ("send", "sender", "receiver", "deliver", "outcome")))
            yield out
            t0 = t1

    def all(self, length: float = 100.0) -> EventChunk:
        """Every event of the run, sorted by key."""
        return EventChunk.concatenate(self.chunks(length))

    def effective_modes(self, t0: float = 0.0, t1: float | None = None) -> list[Mode]:
        """Modes of the topology with the links in outage removed (for joint connectivity)."""
        t1 = self.duration if t1 is None else t1
        streams = {(j, i): _LinkStream(self.model.seed, j, i) for j, i in self.links}
        cuts = {t0, t1}
        intervals: dict[tuple[int, int], list[tuple[float, float]]] = {}
        for (j, i), s in streams.items():
            self._advance_outages(s, t1)
            iv = list(s.down) + [(o.start, o.end) for o in self.outages.fixed
                                 if o.sender == j and o.receiver == i]
            intervals[(j, i)] = iv
            for a, b in iv:
                cuts.update(x for x in (a, b) if t0 < x < t1)
        for m in self.topology.modes(t0, t1):
            cuts.add(m.start)
        cuts = sorted(cuts)
        # per link, the outage intervals sorted by start and the running maximum of their
        # ends: link (j, i) is down at a iff some interval with start <= a ends after a
        # (a bisection per cut and link, not a scan of every interval)
        down = {}
        for key, iv in intervals.items():
            iv = sorted(iv)
            starts = [x for x, _ in iv]
            reach, hi = [], -math.inf
            for _, y in iv:
                hi = max(hi, y)
                reach.append(hi)
            down[key] = (starts, reach)
        out = []
        for a, b in zip(cuts, cuts[1:]):
            g = self.topology.graph_at(a)
            edges = [(j, i, w) for j, i, w in g.edges if not _down_at(down.get((j, i)), a)]
            out.append(Mode(a, b, Digraph(g.n, edges)))
        return out


def _down_at(intervals, a: float) -> bool:
    """Whether ``a`` lies in one of the intervals [x, y) given as (sorted starts, running
    maximum of the ends)."""
    if not intervals or not intervals[0]:
        return False
    k = bisect.bisect_right(intervals[0], a) - 1
    return k >= 0 and intervals[1][k] > a


# the message's blocks, looked up once (a delivery reads them for every held message)
_CHI_HAT, _A_HAT, _CHI_HAT_DOT = (message_layout()[k] for k in ("chi_hat", "A_hat", "chi_hat_dot"))


class ReceiverBuffers:
    """What each receiver holds from each sender: the delivered message with the latest send time.

    Parameters
    ----------
    initial : dict of int to (48,) array
        Every sender's message at t = 0 (the boot exchange), held by every receiver until a
        newer one is delivered.
    """

    def __init__(self, initial: dict[int, np.ndarray]):
        self._init = {j: np.asarray(m, float).reshape(MESSAGE_SIZE) for j, m in initial.items()}
        self._held: dict[tuple[int, int], tuple[float, np.ndarray]] = {}
        self.dropped = 0
        # exp(Â·age) by the exact bits of (Â, age): the receivers of one packet, and every
        # packet of an instant once Â has converged, share one exponential (the same result)
        self._expm: dict[tuple[bytes, float], np.ndarray] = {}

    def offer(self, receiver: int, sender: int, send_time: float, message: np.ndarray) -> bool:
        """Deliver a packet; returns False (and counts it) if it is not newer than the held one."""
        stamp, _ = self.held(receiver, sender)
        if send_time <= stamp and (receiver, sender) in self._held:
            self.dropped += 1
            return False
        self._held[(receiver, sender)] = (float(send_time), np.asarray(message, float).copy())
        return True

    def held(self, receiver: int, sender: int) -> tuple[float, np.ndarray]:
        """(send time stamp, message) held by ``receiver`` from ``sender``."""
        return self._held.get((receiver, sender), (0.0, self._init[sender]))

    def value(self, receiver: int, sender: int, t: float, hold: str = "zoh") -> np.ndarray:
        """The message ``receiver`` uses at time ``t`` for ``sender``.

        ``hold="zoh"``: the held message as is. ``hold="propagate"``: its χ̂ and χ̂̇ blocks
        multiplied by exp(Â (t − stamp)) with the message's own Â (A0 once converged).
        """
        stamp, m = self.held(receiver, sender)
        return self.held_value(m, t - stamp, hold)

    def propagator(self, A_hat: np.ndarray, age: float) -> np.ndarray:
        """exp(Â·age) for a message's block ``A_hat`` (36 numbers, column-major), kept by
        the exact bits of (Â, age): every message of an instant shares one once Â has
        converged (and, quantised, Â is the same in every message from then on)."""
        key = (A_hat.tobytes(), float(age))
        E = self._expm.get(key)
        if E is None:
            if len(self._expm) > 256:
                self._expm.clear()
            E = self._expm[key] = expm(A_hat.reshape(6, 6, order="F") * age)
        return E

    def held_value(self, message: np.ndarray, age: float, hold: str = "zoh") -> np.ndarray:
        """A (48,) ``message`` as used ``age`` s after its send time stamp (a new array):
        :meth:`value` for a message the caller keeps itself (the engine's link events)."""
        m = message
        if hold == "zoh":
            return m.copy()
        if hold != "propagate":
            raise ValueError(f"hold must be 'zoh' or 'propagate', got {hold!r}")
        E = self.propagator(m[_A_HAT], age)
        out = m.copy()
        out[_CHI_HAT] = E @ m[_CHI_HAT]
        out[_CHI_HAT_DOT] = E @ m[_CHI_HAT_DOT]
        return out


class SteppedHold:
    """The propagating hold evaluated on a fixed step h, for the firmware SIL.

    :meth:`ReceiverBuffers.value` with ``hold="propagate"`` computes exp(Â·(t − stamp)) for
    every slot and step (a 6×6 matrix exponential each). Here the first use of a held message
    (sender j, stamp t_s) at t computes it once as there; at the next step t + h the
    propagated χ̂ and χ̂̇ blocks are multiplied by E_h = exp(Â h), one exponential per distinct
    Â (all of them A0 once converged): exp(Â (a + h)) = exp(Â h) exp(Â a) exactly in
    arithmetic, so the two differ only by rounding (≈ 1e-16 relative per step, tested to
    1e-12 over 500 steps). Any other time falls back to the direct exponential. A message's
    propagated value is shared by every receiver that holds it; a message is known by its
    sender, its stamp and its content (a packet sent at t = 0 is not the boot message it
    replaces, though both are stamped 0).

    Parameters
    ----------
    buffers : ReceiverBuffers
    h : float
        The step (> 0), s.
    max_entries : int
        Propagated messages kept (least recently used dropped; default 4096).
    """

    def __init__(self, buffers: ReceiverBuffers, h: float, max_entries: int = 4096):
        from collections import OrderedDict

        if not (math.isfinite(h) and h > 0):
            raise ValueError(f"h must be a finite number > 0, got {h!r}")
        self.buffers, self.h = buffers, float(h)
        self._Eh: dict[bytes, np.ndarray] = {}
        self._state: "OrderedDict[tuple[int, float, bytes], tuple[float, np.ndarray]]" = OrderedDict()
        self._max = int(max_entries)
        self.exponentials = 0  #: matrix exponentials evaluated

    def _expm(self, A: np.ndarray, tau: float) -> np.ndarray:
        self.exponentials += 1
        return expm(A * tau)

    def value(self, receiver: int, sender: int, t: float) -> np.ndarray:
        """The message ``receiver`` uses at ``t`` for ``sender`` (propagating hold)."""
        stamp, m = self.buffers.held(receiver, sender)
        key = (sender, stamp, m.tobytes())
        lay = message_layout()
        blocks = np.concatenate([m[lay["chi_hat"]], m[lay["chi_hat_dot"]]]).reshape(2, 6).T
        st = self._state.get(key)
        A = m[lay["A_hat"]].reshape(6, 6, order="F")
        if st is not None and st[0] == t:
            prop = st[1]
        elif st is not None and abs(t - st[0] - self.h) <= 1e-9 * max(1.0, abs(t)):
            kA = A.tobytes()
            Eh = self._Eh.get(kA)
            if Eh is None:
                Eh = self._Eh[kA] = self._expm(A, self.h)
            prop = Eh @ st[1]
        else:
            prop = self._expm(A, t - stamp) @ blocks
        self._state[key] = (t, prop)
        self._state.move_to_end(key)
        while len(self._state) > self._max:
            self._state.popitem(last=False)
        out = m.copy()
        out[lay["chi_hat"]] = prop[:, 0]
        out[lay["chi_hat_dot"]] = prop[:, 1]
        return out


__all__ += ["SteppedHold"]

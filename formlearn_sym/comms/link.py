"""The acoustic link model: when agents broadcast, how long a packet takes, whether it arrives.

The distributed observer (3)(4) assumes every agent hears its neighbours' estimates
continuously and instantly. An acoustic modem sends a message every few seconds (often one
agent at a time on a shared channel), a packet takes a second or more, and packets get lost,
one at a time or in bursts. :class:`LinkModel` describes all of that as data:

* **broadcast period** per agent (``periods``), with an offset per agent, or **TDMA**
  (:class:`TdmaSettings`): agents transmit in turn, one slot each, the frame repeating;
* **delay** of each packet: a fixed part plus a random part uniform on ``[0, jitter]``
  (bounded, so the event schedule can be generated in chunks and a delay of at most
  ``delay + jitter`` enters the stability map);
* **loss**: independent per packet (:class:`BernoulliLoss`) or bursty
  (:class:`GilbertElliottLoss`, a two-state Markov chain per link);
* **per-link overrides** (:class:`LinkOverride`) of delay, jitter and loss;
* one ``seed`` for everything random.

The default model is ideal and continuous (``periods = 0``): the paper's assumption and the
toolkit's behaviour without a ``[comms]`` section.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Union

import numpy as np

from ..errors import ScenarioError

__all__ = [
    "BernoulliLoss",
    "GilbertElliottLoss",
    "LossModel",
    "LinkSettings",
    "LinkOverride",
    "TdmaSettings",
    "LinkModel",
]


def _prob(path: str, p: float) -> None:
    if not (isinstance(p, (int, float)) and 0.0 <= float(p) <= 1.0):
        raise ScenarioError(path, f"must be a probability in [0, 1], got {p!r}")


def _nonneg(path: str, v: float) -> None:
    if not (isinstance(v, (int, float)) and math.isfinite(float(v)) and float(v) >= 0.0):
        raise ScenarioError(path, f"must be a finite number >= 0, got {v!r}")


@dataclass(frozen=True)
class BernoulliLoss:
    """Each packet on a link is lost independently with probability ``p``.

    Parameters
    ----------
    p : float
        Loss probability per packet (default 0: no loss).
    """

    p: float = 0.0

    def __post_init__(self):
        _prob("comms.loss.p", self.p)

    @property
    def loss_rate(self) -> float:
        """Long-run fraction of packets lost, ``p``."""
        return float(self.p)

    @property
    def mean_burst_length(self) -> float:
        """Mean number of consecutive losses in a burst, 1/(1 − p) (geometric run length)."""
        return math.inf if self.p >= 1.0 else 1.0 / (1.0 - self.p)

    def draw(self, u: np.ndarray, state: int) -> tuple[np.ndarray, int]:
        """Loss flags for packets given uniforms ``u`` of shape (n, 2) (column 1 is used).

        Returns ``(lost, state)``; the state is unused (0) and returned unchanged.
        """
        return u[:, 1] < self.p, state


@dataclass(frozen=True)
class GilbertElliottLoss:
    """Bursty loss: a two-state (good G / bad B) Markov chain per link, advanced per packet.

    Before each packet the chain moves G → B with probability ``p_gb`` and B → G with
    probability ``p_bg``; the packet is then lost with probability ``loss_good`` in G and
    ``loss_bad`` in B. Every link starts in G.

    Parameters
    ----------
    p_gb : float
        P(G → B) per packet (default 0).
    p_bg : float
        P(B → G) per packet (default 1).
    loss_good, loss_bad : float
        Loss probability in each state (defaults 0 and 1: the Gilbert channel, where a burst
        of losses is exactly a sojourn in B).

    Notes
    -----
    Stationary probabilities π_B = p_gb / (p_gb + p_bg), π_G = 1 − π_B; stationary loss rate
    π_G·loss_good + π_B·loss_bad; the sojourn in B lasts 1/p_bg packets on average (geometric),
    which for the Gilbert channel is the mean burst length.
    """

    p_gb: float = 0.0
    p_bg: float = 1.0
    loss_good: float = 0.0
    loss_bad: float = 1.0

    def __post_init__(self):
        for name in ("p_gb", "p_bg", "loss_good", "loss_bad"):
            _prob(f"comms.loss.{name}", getattr(self, name))
        if self.p_gb + self.p_bg <= 0:
            raise ScenarioError("comms.loss", "p_gb + p_bg must be > 0 (else the chain never moves)")

    @classmethod
    def from_rate_and_burst(cls, loss_rate: float, mean_burst: float) -> "GilbertElliottLoss":
        """The Gilbert channel (loss 0 in G, 1 in B) with a given loss rate and mean burst length.

        p_bg = 1 / mean_burst and p_gb = p_bg·rate / (1 − rate), from π_B = rate.
        """
        _prob("comms.loss.rate", loss_rate)
        if not (mean_burst >= 1.0):
            raise ScenarioError("comms.loss.mean_burst", f"must be >= 1 packet, got {mean_burst!r}")
        if loss_rate >= 1.0:
            raise ScenarioError("comms.loss.rate", "must be < 1 for a bursty channel")
        p_bg = 1.0 / mean_burst
        return cls(p_gb=min(1.0, p_bg * loss_rate / (1.0 - loss_rate)), p_bg=p_bg)

    @property
    def stationary_bad(self) -> float:
        """π_B = p_gb / (p_gb + p_bg)."""
        return self.p_gb / (self.p_gb + self.p_bg)

    @property
    def loss_rate(self) -> float:
        """Stationary loss rate (1 − π_B)·loss_good + π_B·loss_bad."""
        pb = self.stationary_bad
        return (1.0 - pb) * self.loss_good + pb * self.loss_bad

    @property
    def mean_burst_length(self) -> float:
        """Mean sojourn in the bad state, 1/p_bg packets (the mean loss burst of a Gilbert channel)."""
        return math.inf if self.p_bg == 0 else 1.0 / self.p_bg

    def draw(self, u: np.ndarray, state: int) -> tuple[np.ndarray, int]:
        """Loss flags for consecutive packets of one link from uniforms ``u`` (n, 2).

        Column 0 moves the chain, column 1 decides the loss. ``state`` is 0 (G) or 1 (B)
        before the first packet; the state after the last packet is returned.
        """
        lost = np.empty(len(u), bool)
        s = state
        for k in range(len(u)):
            if s == 0:
                s = 1 if u[k, 0] < self.p_gb else 0
            else:
                s = 0 if u[k, 0] < self.p_bg else 1
            lost[k] = u[k, 1] < (self.loss_bad if s else self.loss_good)
        return lost, s


LossModel = Union[BernoulliLoss, GilbertElliottLoss]


@dataclass(frozen=True)
class LinkSettings:
    """Delay and loss of one directed link j → i.

    Parameters
    ----------
    delay : float
        Fixed part of the packet delay, s (default 0).
    jitter : float
        Random part, uniform on [0, jitter] s, drawn per packet (default 0).
    loss : BernoulliLoss or GilbertElliottLoss
        Loss model (default: no loss).
    """

    delay: float = 0.0
    jitter: float = 0.0
    loss: LossModel = field(default_factory=BernoulliLoss)

    def __post_init__(self):
        _nonneg("comms.delay", self.delay)
        _nonneg("comms.jitter", self.jitter)

    @property
    def max_delay(self) -> float:
        """Largest possible delay, ``delay + jitter``."""
        return float(self.delay + self.jitter)


@dataclass(frozen=True)
class LinkOverride:
    """Delay/jitter/loss of one link j → i that differ from the model's default link.

    Parameters
    ----------
    sender, receiver : int
        Node j (0 the leader, 1..N) and agent i (1..N).
    delay, jitter : float or None
        Replacements (``None``: keep the default).
    loss : loss model or None
        Replacement (``None``: keep the default).
    """

    sender: int
    receiver: int
    delay: float | None = None
    jitter: float | None = None
    loss: LossModel | None = None


@dataclass(frozen=True)
class TdmaSettings:
    """Time-division access to a shared channel: senders transmit in turn, one slot each.

    Sender ``order[k]`` transmits at ``t = offset + k·slot + n·frame`` (n = 0, 1, …), with
    frame = slot × len(order): every sender broadcasts once per frame.

    Parameters
    ----------
    slot : float
        Slot length, s (> 0).
    order : tuple of int
        Transmission order of the senders (default: agents 1..N in id order).
    offset : float
        Start of the first frame, s (default 0).
    """

    slot: float
    order: tuple[int, ...] = ()
    offset: float = 0.0

    def __post_init__(self):
        if not (isinstance(self.slot, (int, float)) and self.slot > 0 and math.isfinite(self.slot)):
            raise ScenarioError("comms.tdma.slot", f"must be a finite number > 0, got {self.slot!r}")
        if len(set(self.order)) != len(self.order):
            raise ScenarioError("comms.tdma.order", "must not name a sender twice")
        _nonneg("comms.tdma.offset", self.offset)


@dataclass(frozen=True)
class LinkModel:
    """When every node broadcasts and what happens to each packet on each link.

    Parameters
    ----------
    periods : float or tuple of float
        Broadcast period of each agent, s; one number for all or one per agent 1..N.
        0 (the default) means continuous, ideal communication (the paper's assumption).
    offsets : float or tuple of float
        First broadcast of each agent, s (default 0). Ignored with TDMA.
    tdma : TdmaSettings or None
        Shared channel with one slot per sender (default ``None``: each agent on its own
        period). Overrides ``periods``.
    leader_period : float
        Period of the leader's message, s (default 0: the agents that see the leader know its
        state continuously, as the virtual leader is a reference they compute). With TDMA and
        a nonzero leader period the leader's own clock is used; it does not take a slot
        unless 0 is listed in ``tdma.order``.
    link : LinkSettings
        Default delay and loss of every link (default: no delay, no loss).
    overrides : tuple of LinkOverride
        Per-link exceptions.
    seed : int
        Seed of every random draw (delay jitter, losses, outages) (default 0).
    """

    periods: float | tuple[float, ...] = 0.0
    offsets: float | tuple[float, ...] = 0.0
    tdma: TdmaSettings | None = None
    leader_period: float = 0.0
    link: LinkSettings = field(default_factory=LinkSettings)
    overrides: tuple[LinkOverride, ...] = ()
    seed: int = 0

    def __post_init__(self):
        for name in ("periods", "offsets"):
            v = getattr(self, name)
            vals = v if isinstance(v, tuple) else (v,)
            for k, x in enumerate(vals):
                _nonneg(f"comms.{name}" + (f"[{k}]" if isinstance(v, tuple) else ""), x)
        _nonneg("comms.leader_period", self.leader_period)
        seen = set()
        for k, o in enumerate(self.overrides):
            key = (int(o.sender), int(o.receiver))
            if key in seen:
                raise ScenarioError(f"comms.overrides[{k}]", f"link {key[0]}->{key[1]} overridden twice")
            seen.add(key)
            if key[0] == key[1] or key[0] < 0 or key[1] < 1:
                raise ScenarioError(f"comms.overrides[{k}]",
                                    "needs sender j >= 0 and receiver i >= 1 with i != j")
            for name in ("delay", "jitter"):
                if getattr(o, name) is not None:
                    _nonneg(f"comms.overrides[{k}].{name}", getattr(o, name))
        pers = self.periods if isinstance(self.periods, tuple) else (self.periods,)
        if self.tdma is None and self.leader_period == 0 and all(float(x) == 0 for x in pers):
            links = [self.link] + [LinkSettings(o.delay or 0.0, o.jitter or 0.0,
                                                o.loss or BernoulliLoss()) for o in self.overrides]
            if any(L.max_delay > 0 or L.loss.loss_rate > 0 for L in links):
                raise ScenarioError("comms.periods", "a delay or packet loss needs a broadcast "
                                    "period > 0 (continuous links are ideal)")
        if not isinstance(self.seed, int) or self.seed < 0:
            raise ScenarioError("comms.seed", f"must be an integer >= 0, got {self.seed!r}")

    # ------------------------------------------------------------------ queries

    def period(self, sender: int, n_agents: int) -> float:
        """Broadcast period of node ``sender`` (0 the leader), s; 0 means continuous."""
        if sender == 0 and not (self.tdma and 0 in self.tdma.order):
            return float(self.leader_period)
        if self.tdma is not None:
            return self.tdma.slot * len(self._order(n_agents))
        return self._per_agent(self.periods, sender, n_agents, "periods")

    def offset(self, sender: int, n_agents: int) -> float:
        """Time of the first broadcast of node ``sender``, s."""
        if self.tdma is not None and (sender != 0 or 0 in self.tdma.order):
            return self.tdma.offset + self.tdma.slot * self._order(n_agents).index(sender)
        if sender == 0:
            return 0.0
        return self._per_agent(self.offsets, sender, n_agents, "offsets")

    def senders(self, n_agents: int) -> tuple[int, ...]:
        """Nodes whose messages are sampled (the leader only with a nonzero period)."""
        out = tuple(j for j in range(0, n_agents + 1) if self.period(j, n_agents) > 0)
        return out

    def is_ideal(self, n_agents: int) -> bool:
        """True when nothing is sampled, delayed or lost: today's continuous observer."""
        links = [self.link] + [self.link_settings(o.sender, o.receiver) for o in self.overrides]
        return (not self.senders(n_agents)
                and all(L.max_delay == 0 and L.loss.loss_rate == 0 for L in links))

    def link_settings(self, sender: int, receiver: int) -> LinkSettings:
        """Delay/jitter/loss of link ``sender → receiver`` after the overrides."""
        for o in self.overrides:
            if int(o.sender) == sender and int(o.receiver) == receiver:
                return LinkSettings(
                    delay=self.link.delay if o.delay is None else o.delay,
                    jitter=self.link.jitter if o.jitter is None else o.jitter,
                    loss=self.link.loss if o.loss is None else o.loss)
        return self.link

    def max_delay(self) -> float:
        """Largest delay any packet can have, s."""
        return max([self.link.max_delay]
                   + [self.link_settings(o.sender, o.receiver).max_delay for o in self.overrides])

    def broadcast_times(self, sender: int, n_agents: int, t0: float, t1: float) -> np.ndarray:
        """Send times of node ``sender`` in [t0, t1) (empty for a continuous sender)."""
        T = self.period(sender, n_agents)
        if T <= 0:
            return np.zeros(0)
        off = self.offset(sender, n_agents)
        k0 = max(0, math.ceil((t0 - off) / T - 1e-12))
        k1 = math.ceil((t1 - off) / T - 1e-12)
        return off + T * np.arange(k0, max(k0, k1), dtype=float)

    def _order(self, n_agents: int) -> tuple[int, ...]:
        if not self.tdma.order:
            return tuple(range(1, n_agents + 1))
        missing = sorted(set(range(1, n_agents + 1)) - set(self.tdma.order))
        if missing or any(not 0 <= j <= n_agents for j in self.tdma.order):
            raise ScenarioError("comms.tdma.order",
                                f"must list every agent 1..{n_agents} once (and optionally the "
                                f"leader 0); missing {missing}" if missing else
                                f"names a node outside 0..{n_agents}")
        return tuple(self.tdma.order)

    @staticmethod
    def _per_agent(v, sender: int, n_agents: int, name: str) -> float:
        if not isinstance(v, tuple):
            return float(v)
        if len(v) != n_agents:
            raise ScenarioError(f"comms.{name}", f"needs one value per agent ({n_agents}), got {len(v)}")
        return float(v[sender - 1])

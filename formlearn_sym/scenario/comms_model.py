"""The ``[comms]`` section of a scenario: acoustic links between the agents (issue 16).

Declared like every other section (:mod:`.schema`); :func:`formlearn_sym.comms.setup.
comms_setup` maps it onto the link model (:class:`~formlearn_sym.comms.link.LinkModel`),
the topology schedule, the outages and the message format. The default, no ``[comms]``
table, is ideal continuous communication: the paper's assumption, and the section is left
out of the written scenario (``omit_default``), so the hashes of existing scenarios do not
change.
"""

from __future__ import annotations

from dataclasses import dataclass

from .schema import Rule, edge_list, integer, integer_list, number, number_or_list, string, table, tables

__all__ = ["LossSection", "TdmaSection", "OutageSection", "RangesSection", "LinkOverrideSection",
           "TopologyModeSection", "CommsSettings", "NONNEG", "PROBABILITY", "HOLDS", "FORMATS",
           "MIN_PERIOD_S", "MIN_TICK_S"]

#: >= 0.
NONNEG = Rule(">= 0", lambda x: x >= 0, lambda x: f"must be >= 0, got {x}")
#: A probability.
PROBABILITY = Rule("in [0, 1]", lambda x: 0 <= x <= 1, lambda x: f"must be a probability in [0, 1], got {x}")
_POS = Rule("> 0", lambda x: x > 0, lambda x: f"must be positive, got {x}")
#: Shortest broadcast period, TDMA slot, topology cycle and mean outage time (0 switches the
#: feature off): every broadcast is an event of the run (formlearn_sym.solver.event_estimate), and acoustic
#: links send every few seconds; at 1 ms a 2 s run already has thousands of events.
MIN_PERIOD_S = 1e-3
#: Smallest ``tick`` (0: exact delivery times): below it the rounding changes nothing, and
#: a tick of 1e-320 s overflows delivery / tick.
MIN_TICK_S = 1e-6


def _zero_or_at_least(minimum: float, zero: str, what: str) -> Rule:
    def message(x):
        if x < 0:
            return f"must be >= 0, got {x}"
        rate = f": {1 / x:.3g} {what} per second of the run" if what else ""
        return f"must be 0 ({zero}) or at least {minimum:g} s, got {x:g}{rate}"
    return Rule(f"0 ({zero}) or >= {minimum:g}", lambda x: x == 0 or x >= minimum, message)


_PERIOD = _zero_or_at_least(MIN_PERIOD_S, "continuous", "broadcasts (events)")
_SLOT = _zero_or_at_least(MIN_PERIOD_S, "no TDMA", "TDMA slots (events)")
_OUTAGE = _zero_or_at_least(MIN_PERIOD_S, "no random outages", "outage switches per link (events)")
_CYCLE = _zero_or_at_least(MIN_PERIOD_S, "the last mode holds", "topology cycles (events)")
_TICK = _zero_or_at_least(MIN_TICK_S, "exact", "")
#: Hold modes of the receivers' buffers (:class:`~formlearn_sym.comms.schedule.ReceiverBuffers`).
HOLDS = ("zoh", "propagate")
#: Message formats (:mod:`formlearn_sym.comms.quantize`).
FORMATS = ("float64", "float32", "int16")


@dataclass(frozen=True)
class LossSection:
    """``[comms.loss]``: packet loss on every link (overridable per link)."""

    model: str = string("bernoulli", choices=("bernoulli", "gilbert_elliott"),
                        doc="Independent losses (bernoulli, probability p) or a two-state "
                            "bursty channel (gilbert_elliott).")
    p: float = number(0.0, rule=PROBABILITY, doc="bernoulli: loss probability per packet.")
    p_gb: float = number(0.0, rule=PROBABILITY, doc="gilbert_elliott: P(good → bad) per packet.")
    p_bg: float = number(1.0, rule=PROBABILITY, doc="gilbert_elliott: P(bad → good) per packet.")
    loss_good: float = number(0.0, rule=PROBABILITY, doc="gilbert_elliott: loss probability in the good state.")
    loss_bad: float = number(1.0, rule=PROBABILITY, doc="gilbert_elliott: loss probability in the bad state.")


@dataclass(frozen=True)
class TdmaSection:
    """``[comms.tdma]``: a shared channel, the senders transmitting in turn."""

    slot: float = number(0.0, unit="s", rule=_SLOT,
                         doc="Slot length; 0: no TDMA (each agent on its own period).")
    order: tuple[int, ...] = integer_list((), minimum=0,
                                          doc="Transmission order (default agents 1..N; 0 adds the leader).")
    offset: float = number(0.0, unit="s", rule=NONNEG, doc="Start of the first frame.")


@dataclass(frozen=True)
class OutageSection:
    """``[comms.outages]``: random link outages (each link up/down, exponential durations)."""

    mean_up: float = number(0.0, unit="s", rule=_OUTAGE,
                            doc="Mean time a link stays up; 0: no random outages.")
    mean_down: float = number(0.0, unit="s", rule=_OUTAGE, doc="Mean length of an outage.")


@dataclass(frozen=True)
class RangesSection:
    """``[comms.ranges]``: the ranges ±R of the int16 message format."""

    position: float = number(1000.0, unit="m, rad", rule=_POS, doc="χ̂ entries x, y, ψ.")
    velocity: float = number(100.0, unit="m/s, rad/s", rule=_POS, doc="χ̂ entries u, v, r.")
    A_hat: float = number(10.0, unit="1/s", rule=_POS, doc="Â entries.")
    chi_hat_dot: float = number(100.0, rule=_POS, doc="χ̂̇ entries.")


@dataclass(frozen=True)
class LinkOverrideSection:
    """``[[comms.overrides]]``: delay, jitter or loss of one link that differ from the default."""

    sender: int = integer(minimum=0, doc="Node j (0 the leader).")
    receiver: int = integer(minimum=1, doc="Agent i.")
    delay: float | None = number(None, unit="s", rule=NONNEG, optional=True, doc="Fixed delay.")
    jitter: float | None = number(None, unit="s", rule=NONNEG, optional=True, doc="Random delay bound.")
    loss_p: float | None = number(None, rule=PROBABILITY, optional=True,
                                  doc="Independent loss probability of this link.")


@dataclass(frozen=True)
class TopologyModeSection:
    """``[[comms.topology]]``: from ``start`` on, only these links of ``[graph]`` are up."""

    start: float = number(unit="s", rule=NONNEG, doc="Start of this mode (the first at 0, increasing).")
    edges: tuple[tuple[int, int], ...] = edge_list(
        (), doc="Links [from, to] up in this mode (each an edge of [graph], with its weight).")


@dataclass(frozen=True)
class CommsSettings:
    """``[comms]``: how the agents' observer messages travel (default: ideal, continuous).

    Attributes
    ----------
    periods, offsets : float or tuple
        Broadcast period and first broadcast of each agent (one value or one per agent), s;
        period 0 = continuous.
    leader_period : float
        The leader's message period (0: continuous, the default).
    delay, jitter : float
        Packet delay = ``delay`` + uniform on [0, ``jitter``], s.
    seed : int
        Seed of every random draw.
    hold : {"zoh", "propagate"}
        What a receiver does between deliveries.
    format : {"float64", "float32", "int16"}
        Number format of the message on the wire.
    tick : float
        Delivery times rounded up to a multiple of ``tick`` (0: exact), bounding the number of
        distinct segments of the hybrid simulation.
    window : float
        Window of the joint-connectivity check (0: the topology cycle, or the whole run).
    loss, tdma, outages, ranges, overrides, topology, topology_cycle
        See the sub-tables.
    """

    periods: float | tuple[float, ...] = number_or_list(0.0, unit="s", rule=_PERIOD,
                                                 doc="Broadcast period per agent (one value or one "
                                                     "per agent); 0: continuous.")
    offsets: float | tuple[float, ...] = number_or_list(0.0, unit="s", rule=NONNEG,
                                                 doc="First broadcast per agent (ignored with TDMA).")
    leader_period: float = number(0.0, unit="s", rule=_PERIOD,
                                  doc="Period of the leader's message; 0: continuous.")
    delay: float = number(0.0, unit="s", rule=NONNEG, doc="Fixed part of every packet's delay.")
    jitter: float = number(0.0, unit="s", rule=NONNEG,
                           doc="Random part of the delay, uniform on [0, jitter], per packet.")
    seed: int = integer(0, minimum=0, maximum=2**63 - 1, doc="Seed of every random draw (jitter, losses, outages).")
    hold: str = string("zoh", choices=HOLDS, doc="Between deliveries: hold the message (zoh) or "
                                                  "propagate its estimate by exp(Â·age) (propagate).")
    format: str = string("float64", choices=FORMATS, doc="Number format of the 48 message numbers.")
    tick: float = number(0.0, unit="s", rule=_TICK,
                         doc="Delivery times rounded up to multiples of tick; 0: exact.")
    window: float = number(0.0, unit="s", rule=NONNEG,
                           doc="Joint-connectivity window of the check; 0: topology_cycle, else the run.")
    topology_cycle: float = number(0.0, unit="s", rule=_CYCLE,
                                   doc="The [[comms.topology]] schedule repeats with this period; 0: "
                                       "the last mode holds.")
    loss: LossSection = table(LossSection, doc="Packet loss.")
    tdma: TdmaSection = table(TdmaSection, doc="Time-division channel.")
    outages: OutageSection = table(OutageSection, doc="Random link outages.")
    ranges: RangesSection = table(RangesSection, doc="int16 ranges.")
    overrides: tuple[LinkOverrideSection, ...] = tables(LinkOverrideSection,
                                                        doc="Per-link delay, jitter, loss.")
    topology: tuple[TopologyModeSection, ...] = tables(TopologyModeSection,
                                                       doc="Switching topology: modes over [graph].")

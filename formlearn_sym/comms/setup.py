"""The scenario's ``[comms]`` section as the objects of this package.

:func:`comms_setup` maps :class:`~formlearn_sym.scenario.comms_model.CommsSettings` one to
one onto a :class:`~formlearn_sym.comms.link.LinkModel`, a
:class:`~formlearn_sym.comms.topology.TopologySchedule` (the ``[[comms.topology]]`` modes
over the links of ``[graph]``, or ``[graph]`` itself), the
:class:`~formlearn_sym.comms.schedule.OutageSettings` and the
:class:`~formlearn_sym.comms.quantize.QuantSettings`. Every inconsistency is a
:class:`~formlearn_sym.errors.ScenarioError` naming the ``comms.*`` field and the rule.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

from ..errors import ScenarioError
from ..upper.graph import Digraph
from .link import BernoulliLoss, GilbertElliottLoss, LinkModel, LinkOverride, LinkSettings, TdmaSettings
from .quantize import MessageRanges, QuantSettings
from .schedule import OutageSettings
from .topology import TopologySchedule

__all__ = ["CommsSetup", "comms_setup", "comms_active"]


@dataclass(frozen=True)
class CommsSetup:
    """Everything a hybrid run, the check and the SIL need about the links.

    Attributes
    ----------
    link_model : LinkModel
    topology : TopologySchedule
    outages : OutageSettings
    quant : QuantSettings
    hold : str
        ``"zoh"`` or ``"propagate"``.
    tick : float
        Delivery times rounded up to multiples of it (0: exact).
    window : float
        Joint-connectivity window (0: the cycle, else the whole run).
    graph : Digraph
        ``[graph]``: every link that can exist, with its weight.
    """

    link_model: LinkModel
    topology: TopologySchedule
    outages: OutageSettings
    quant: QuantSettings
    hold: str
    tick: float
    window: float
    graph: Digraph

    @property
    def ideal(self) -> bool:
        """Nothing sampled, delayed, lost, quantised or switched: today's continuous run."""
        return (self.link_model.is_ideal(self.graph.n) and len(self.topology.graphs) == 1
                and set(self.topology.graphs[0].edges) == set(self.graph.edges))


def _loss(sec, path: str):
    if sec.model == "bernoulli":
        return BernoulliLoss(sec.p)
    try:
        return GilbertElliottLoss(sec.p_gb, sec.p_bg, sec.loss_good, sec.loss_bad)
    except ScenarioError as exc:
        raise ScenarioError(path, exc.rule) from None


def _topology(cs, graph: Digraph) -> TopologySchedule:
    if not cs.topology:
        if cs.topology_cycle:
            raise ScenarioError("comms.topology_cycle", "needs [[comms.topology]] modes")
        return TopologySchedule.constant(graph)
    weights = {(j, i): w for j, i, w in graph.edges}
    times, graphs = [], []
    for k, mode in enumerate(cs.topology):
        for m, (j, i) in enumerate(mode.edges):
            if (j, i) not in weights:
                raise ScenarioError(f"comms.topology[{k}].edges[{m}]",
                                    f"link {j}->{i} is not an edge of [graph] (graph.edges lists "
                                    "every link that can exist; the modes say which are up)")
        times.append(mode.start)
        graphs.append(Digraph(graph.n, [(j, i, weights[(j, i)]) for j, i in mode.edges]))
    if times[0] != 0 or any(b <= a for a, b in zip(times, times[1:])):
        raise ScenarioError("comms.topology", "the modes' start times must begin at 0 and increase "
                                              f"strictly, got {times}")
    cyc = cs.topology_cycle or None
    if cyc is not None and not cyc > times[-1]:
        raise ScenarioError("comms.topology_cycle", f"must be larger than the last start time "
                                                    f"{times[-1]}, got {cyc}")
    return TopologySchedule(tuple(times), tuple(graphs), cyc)


def comms_setup(scenario) -> CommsSetup:
    """The link objects of ``scenario.comms`` (see the module docstring).

    Raises
    ------
    ScenarioError
        Naming the ``comms.*`` field and the rule it breaks.
    """
    cs, N = scenario.comms, scenario.n_agents
    graph = Digraph(N, scenario.edges)
    for name in ("periods", "offsets"):
        v = getattr(cs, name)
        if isinstance(v, tuple) and len(v) != N:
            raise ScenarioError(f"comms.{name}", f"needs one value (every agent) or one per agent "
                                                 f"({N}), got {len(v)}")
    tdma = None
    if cs.tdma.slot > 0:
        order = cs.tdma.order
        if order and (sorted(set(order) - {0}) != list(range(1, N + 1))
                      or len(set(order)) != len(order)):
            raise ScenarioError("comms.tdma.order", f"must list every agent 1..{N} once (and "
                                                    f"optionally the leader 0), got {list(order)}")
        tdma = TdmaSettings(cs.tdma.slot, tuple(order), cs.tdma.offset)
    elif cs.tdma.order or cs.tdma.offset:
        raise ScenarioError("comms.tdma.slot", "must be > 0 when comms.tdma.order or offset is given")
    overrides = []
    for k, o in enumerate(cs.overrides):
        if not (o.sender <= N and o.receiver <= N) or o.sender == o.receiver:
            raise ScenarioError(f"comms.overrides[{k}]", f"link {o.sender}->{o.receiver} needs "
                                                         f"nodes 0..{N}, receiver 1..{N}, no self-loop")
        overrides.append(LinkOverride(o.sender, o.receiver, o.delay, o.jitter,
                                      None if o.loss_p is None else BernoulliLoss(o.loss_p)))
    link = LinkSettings(cs.delay, cs.jitter, _loss(cs.loss, "comms.loss"))
    model = LinkModel(periods=cs.periods, offsets=cs.offsets, tdma=tdma,
                      leader_period=cs.leader_period, link=link, overrides=tuple(overrides),
                      seed=int(cs.seed))
    if cs.outages.mean_up > 0:
        if not cs.outages.mean_down > 0:
            raise ScenarioError("comms.outages.mean_down", "must be > 0 with random outages "
                                                           "(comms.outages.mean_up > 0)")
        outages = OutageSettings(cs.outages.mean_up, cs.outages.mean_down)
    else:
        if cs.outages.mean_down:
            raise ScenarioError("comms.outages.mean_up", "must be > 0 when comms.outages.mean_down "
                                                         "is given")
        outages = OutageSettings()
    r = cs.ranges
    quant = QuantSettings(cs.format, MessageRanges(r.position, r.velocity, r.A_hat, r.chi_hat_dot))
    topo = _topology(cs, graph)
    senders = model.senders(N)
    if cs.format != "float64" and not senders:
        raise ScenarioError("comms.format", "a message format needs a broadcast period > 0 "
                                            "(continuous links carry exact values)")
    if (outages.mean_up != math.inf or cs.overrides) and not senders:
        raise ScenarioError("comms.periods", "outages and link overrides need a broadcast period > 0 "
                                             "(continuous links are ideal)")
    return CommsSetup(model, topo, outages, quant, cs.hold, float(cs.tick), float(cs.window), graph)


def comms_active(scenario) -> bool:
    """True when ``[comms]`` is not ideal: the engine holds the messages between deliveries
    (:mod:`formlearn_sym.solver.events`)."""
    return not comms_setup(scenario).ideal

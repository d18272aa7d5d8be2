"""The events of a run, counted before anything is built, and the limit on them.

A run restarts its integrator at every *event*: each hold edge k/f_s of the navigation
noise (:mod:`formlearn_sym.sea.navigation`), each delivery time and topology switch of a
non-ideal ``[comms]`` (:mod:`formlearn_sym.solver.events`); the event list of ``[comms]`` also
holds one entry per broadcast and link, and every link in random outage switches up and
down. None of these counts depends on the duration alone, and a hostile or mistyped
scenario (``navigation.rate_hz = 1e5``, ``comms.tdma.slot = 1e-9``) asks for billions of
them: such a run would never end, or exhaust memory building its schedule.

:func:`estimate_events` counts them analytically from the scenario's fields, per source
and without generating any schedule (microseconds, whatever the counts): every source says
which TOML field sets it. :func:`check_events` refuses (:class:`EventLimitError`, exit 2
like any bad input) a phase with more than :data:`MAX_EVENTS_PER_PHASE` events, naming the
largest source, its field and the count. ``formlearn run`` checks every phase before it
stages anything; :func:`formlearn_sym.solver.engine.simulate` checks the phase it runs.

The limit: one event is one integrator restart (hold edges, delivery segments): for the
low-rank loop one stage evaluation (microseconds), for CVODES a fresh start, measured at
1.5-3 ms of CPU on the ``scaled`` preset (5 agents, 7,926 states, Adams on CasADi's
virtual machine: 2 s of ``navigation.rate_hz = 1000`` are 2,000 edges in 3.2 s), and one
broadcast or packet is a few hundred bytes of schedule and held message. At
:data:`MAX_EVENTS_PER_PHASE` = 2,000,000 a phase takes about 1-2 hours and well under
1 GB for its events; the default run (1000 s at 10 Hz navigation, or 1 s broadcasts) has
10,000-40,000. The limit is an argument (``max_events``) for a longer run on purpose.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

from ..comms.event_counts import EventSource, comms_events, count_in
from ..errors import ScenarioError

__all__ = ["MAX_EVENTS_PER_PHASE", "MAX_INTEGRATOR_BUILD_S", "INTEGRATOR_COST", "EventSource",
           "EventEstimate", "EventLimitError", "estimate_events", "check_events", "count_in"]

#: Largest number of events (hold edges, broadcasts, packets, topology switches, outage
#: transitions) of one simulated phase (see the module docstring for the measured cost).
MAX_EVENTS_PER_PHASE = 2_000_000
#: Largest CPU time (s) one phase may spend building segment integrators. CVODES (bdf, adams)
#: needs one per distinct output grid of its segments (kept in an LRU of 64; the low-rank
#: loop takes any grid and builds none); with random
#: ``comms.jitter`` and ``comms.tick = 0`` every segment has its own. Measured on ``scaled``
#: (7,926 states, virtual machine): 1.25 s CPU and 95 MB per integrator in learning mode,
#: 5 ms and 2 MB in experience mode (:data:`INTEGRATOR_COST`).
MAX_INTEGRATOR_BUILD_S = 900.0
#: Cost of one segment integrator per state of the network, by mode: (CPU s, bytes).
INTEGRATOR_COST = {"learning": (1.6e-4, 12_000), "experience": (1e-6, 300), "oracle": (1e-6, 300)}


class EventLimitError(ScenarioError):
    """A phase would have more events than :data:`MAX_EVENTS_PER_PHASE` (exit code 2)."""


@dataclass(frozen=True)
class EventEstimate:
    """The events of one phase of ``duration`` seconds, by source.

    Attributes
    ----------
    duration : float
    sources : tuple of EventSource
        Every source with a nonzero count (empty for the paper's setting).
    """

    duration: float
    sources: tuple[EventSource, ...] = ()
    integrators: EventSource | None = None
    integrator_cost: tuple[float, float] = (0.0, 0.0)

    @property
    def integrator_build_s(self) -> float:
        """Estimated CPU seconds spent building segment integrators (see ``integrators``)."""
        return self.integrators.count * self.integrator_cost[0] if self.integrators else 0.0

    @property
    def integrator_bytes(self) -> float:
        """Memory of the segment integrators kept (at most 64 of them)."""
        if not self.integrators:
            return 0.0
        from .steppers import MAX_SEGMENT_INTEGRATORS

        return min(self.integrators.count, MAX_SEGMENT_INTEGRATORS) * self.integrator_cost[1]

    def _sum(self, kind: str) -> float:
        return float(sum(s.count for s in self.sources if s.kind == kind))

    @property
    def hold_edges(self) -> float:
        """Hold edges k/f_s of the navigation noise in (0, duration)."""
        return self._sum("hold_edges")

    @property
    def sends(self) -> float:
        """Broadcasts of every sampled sender (one message formed each)."""
        return self._sum("sends")

    @property
    def packets(self) -> float:
        """Entries of the event list: one per broadcast and link (delivered, lost or in outage)."""
        return self._sum("packets")

    @property
    def switches(self) -> float:
        """Topology switches of ``[[comms.topology]]``."""
        return self._sum("switches")

    @property
    def outage_transitions(self) -> float:
        """Up/down transitions of the links in random outage (expected)."""
        return self._sum("outages")

    @property
    def total(self) -> float:
        return float(sum(s.count for s in self.sources))

    def largest(self) -> EventSource | None:
        """The source with the most events (None without any)."""
        return max(self.sources, key=lambda s: s.count, default=None)

    def summary(self) -> str:
        """One line: the total and every source."""
        parts = ", ".join(f"{_fmt(s.count)} {s.what} ({s.field} = {s.value})" for s in self.sources)
        return f"~{_fmt(self.total)} events in {self.duration:g} s" + (f": {parts}" if parts else "")


def _fmt(x: float) -> str:
    return f"{x:.0f}" if x < 1e6 else f"{x:.3g}"


def _navigation(sc, duration: float) -> list[EventSource]:
    nav = sc.navigation
    if not nav.enabled:
        return []
    n = count_in(0.0, duration, 1.0 / nav.rate_hz, 1.0 / nav.rate_hz)
    return [EventSource("hold_edges", "navigation.rate_hz", f"{nav.rate_hz:g} Hz", n,
                        "hold edges of the navigation noise")]


def estimate_events(scenario, duration: float, include_comms: bool = True,
                    mode: str = "learning", method: str | None = None) -> EventEstimate:
    """The events of one phase of ``duration`` seconds of ``scenario``, by source.

    Analytical: the navigation rate, the broadcast periods and TDMA frame, the topology
    schedule and the outages' mean times give the counts; no schedule is generated.

    Parameters
    ----------
    scenario : Scenario
    duration : float
        Simulated seconds of the phase (> 0).
    include_comms : bool
        Count the ``[comms]`` events (default); false counts the navigation only.
    mode : {"learning", "experience", "oracle"}
        The network mode, for the cost of CVODES' segment integrators.
    method : str, optional
        The integration method (default: the scenario's, ``auto`` resolved); ``lowrank``
        builds no segment integrators.

    Returns
    -------
    EventEstimate

    Raises
    ------
    ScenarioError
        If ``[comms]`` does not map onto a link model (as when the scenario is loaded).
    """
    duration = float(duration)
    if not (math.isfinite(duration) and duration > 0):
        raise ValueError(f"duration must be positive and finite, got {duration}")
    src, grids = _navigation(scenario, duration), None
    if include_comms:
        more, grids = comms_events(scenario, duration)
        src += more
    cost = (0.0, 0.0)
    if grids is not None:
        from .choice import resolve_method

        if (method or resolve_method(scenario)) == "lowrank":
            grids = None  # one C context serves every grid
    if grids is not None:
        from ..network.layout import StateLayout

        n_states = StateLayout(scenario.n_agents, scenario.lattice.size,
                               with_weights=(mode == "learning")).size
        per_s, per_b = INTEGRATOR_COST.get(mode, INTEGRATOR_COST["learning"])
        cost = (per_s * n_states, per_b * n_states)
    return EventEstimate(duration, tuple(src), grids, cost)


def check_events(estimate: EventEstimate, max_events: float | None = None,
                 phase: str = "phase") -> None:
    """Raise :class:`EventLimitError` if ``estimate`` has more events than the limit.

    The error's path is the field of the largest source; its message has that source's
    count and the total.

    Parameters
    ----------
    estimate : EventEstimate
    max_events : float, optional
        Default :data:`MAX_EVENTS_PER_PHASE`.
    phase : str
        Named in the message (``"learning phase"``).
    """
    limit = MAX_EVENTS_PER_PHASE if max_events is None else max_events
    g = estimate.integrators
    if g is not None and not estimate.integrator_build_s <= MAX_INTEGRATOR_BUILD_S:
        raise EventLimitError(g.field, (
            f"{g.value} gives every delivery segment its own output grid: ~{_fmt(g.count)} "
            f"{g.what} in the {estimate.duration:g} s {phase}, about "
            f"{estimate.integrator_cost[0]:.2g} s of CPU each for this network, more than the "
            f"limit of {MAX_INTEGRATOR_BUILD_S:g} s; set comms.tick (delivery times rounded "
            f"up to its multiples) to a step near the jitter"))
    if estimate.total <= limit:
        return
    big = estimate.largest()
    raise EventLimitError(big.field, (
        f"{big.value} gives ~{_fmt(big.count)} {big.what} in the {estimate.duration:g} s "
        f"{phase} ({_fmt(estimate.total)} events in all), more than the limit of "
        f"{limit:,.0f} events per phase; make the events rarer or the run shorter"))

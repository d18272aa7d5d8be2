"""The events of a ``[comms]`` section, counted from its fields: no schedule is drawn.

Each broadcast, each packet over a link, each switch of the topology schedule and each
transition of a link in random outage is one event; :func:`comms_events` counts them over a
phase analytically (microseconds, however many there are), per source, naming the TOML field
that sets each count. The engine's limit on events (:mod:`formlearn_sym.solver.event_estimate`)
and the connectivity check (:mod:`formlearn_sym.check.comms`) read them.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

from .setup import comms_setup

__all__ = ["EventSource", "count_in", "comms_events"]


@dataclass(frozen=True)
class EventSource:
    """One kind of event of a phase and the field that sets how many there are.

    Attributes
    ----------
    kind : str
        ``"hold_edges"``, ``"sends"``, ``"packets"``, ``"switches"`` or ``"outages"``.
    field : str
        The TOML path of the field that sets the count (``navigation.rate_hz``).
    value : str
        That field's value as text (``"1e+05 Hz"``).
    count : float
        Expected number over the phase (a float: it may be astronomically large).
    what : str
        The events in words.
    """

    kind: str
    field: str
    value: str
    count: float
    what: str


def count_in(t0: float, t1: float, first: float, period: float) -> float:
    """How many of first + k·period (k = 0, 1, ...) lie in [t0, t1), as a float (inf if
    there are too many to count in floating point)."""
    if not period > 0 or t1 <= max(t0, first):
        return 0.0
    hi = (t1 - first) / period  # Python floats: an overflow is inf, not an exception
    lo = max(0.0, (t0 - first) / period)
    if not math.isfinite(hi) or hi > 2**52:
        return math.inf if not math.isfinite(hi) else float(hi)
    return float(max(0, math.ceil(hi - 1e-12) - math.ceil(lo - 1e-12)))


def _period_field(lm, j: int) -> str:
    if lm.tdma is not None and (j != 0 or 0 in lm.tdma.order):
        return "comms.tdma.slot"
    return "comms.leader_period" if j == 0 else "comms.periods"


def comms_events(sc, duration: float) -> tuple[list[EventSource], EventSource | None]:
    """The events of ``[comms]`` over ``duration`` seconds of ``sc``, by source (broadcasts,
    packets, topology switches, outage transitions), and the distinct segment grids that
    random jitter makes (:func:`_segment_grids`; None without), counted from the fields."""
    setup = comms_setup(sc)
    if setup.ideal:
        return [], None
    lm, topo, N = setup.link_model, setup.topology, sc.n_agents
    senders = lm.senders(N)
    links = {(j, i) for j, i in topo.all_edges() if j in senders}
    out: dict[tuple[str, str], list] = {}

    def add(kind, fld, value, n, what):
        key = (kind, fld)
        if key in out:
            out[key][3] += n
        else:
            out[key] = [kind, fld, value, n, what]

    for j in senders:
        T = lm.period(j, N)
        n = count_in(0.0, duration, lm.offset(j, N), T)
        fld = _period_field(lm, j)
        val = f"{lm.tdma.slot:g} s" if fld == "comms.tdma.slot" else f"{T:g} s"
        add("sends", fld, val, n, "broadcasts")
        fan = sum(1 for jj, _ in links if jj == j)
        if fan:
            add("packets", fld, val, n * fan, "packets over the links")
    if len(topo.times) > 1:
        if topo.cycle is not None:
            n = sum(count_in(0.0, duration, s, topo.cycle) for s in topo.times) - 1.0
            add("switches", "comms.topology_cycle", f"{topo.cycle:g} s", max(n, 0.0),
                "topology switches")
        else:
            n = float(sum(1 for s in topo.times if 0 < s < duration))
            add("switches", "comms.topology", f"{len(topo.times)} modes", n, "topology switches")
    grids = _segment_grids(setup, lm, N, sum(v[3] for v in out.values() if v[0] == "packets"))
    o = setup.outages
    if math.isfinite(o.mean_up) and links:
        per_link = 2.0 * duration / (o.mean_up + o.mean_down) + 1.0
        add("outages", "comms.outages.mean_up",
            f"{o.mean_up:g} s (mean_down {o.mean_down:g} s)", len(links) * per_link,
            "link outage transitions")
    return [EventSource(*v) for v in out.values() if v[3] > 0], grids


def _segment_grids(setup, lm, N: int, packets: float) -> EventSource | None:
    """Distinct output grids of the hybrid segments when random jitter makes them differ.

    With a random delay every delivery time is new and so is every segment's grid, unless
    ``comms.tick`` rounds the delivery times (then at most jitter / tick + 1 offsets per
    sender recur). Periodic schedules without jitter repeat their grids.
    """
    jitter = max([lm.link.jitter] + [lm.link_settings(o.sender, o.receiver).jitter
                                     for o in lm.overrides])
    if not (jitter > 0 and packets > 0):
        return None
    if setup.tick > 0:
        n = min(packets, len(lm.senders(N)) * (jitter / setup.tick + 1.0))
        value = f"{setup.tick:g} s with comms.jitter = {jitter:g} s"
    else:
        n = packets
        value = f"0 with comms.jitter = {jitter:g} s"
    return EventSource("integrators", "comms.tick", value, n, "segment integrators built")

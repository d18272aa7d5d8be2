"""Switching topologies: a schedule of digraphs, Assumption 2 per mode and joint connectivity.

A :class:`TopologySchedule` is a list of modes ``(start time, Digraph)``; mode k holds on
``[t_k, t_{k+1})``, and with ``cycle`` set the whole list repeats with that period. Assumption 2
(a directed spanning tree rooted at the leader 0) may fail in every single mode and the
observer still converge, if the **union** of the digraphs over every window of some length
has a spanning tree rooted at 0 (joint connectivity). :func:`connectivity_report` checks both.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

from ..errors import ScenarioError
from ..upper.graph import Digraph

__all__ = ["TopologySchedule", "Mode", "ModeReport", "WindowReport", "ConnectivityReport",
           "union_graph", "connectivity_report"]


@dataclass(frozen=True)
class Mode:
    """One interval ``[start, end)`` of constant topology."""

    start: float
    end: float
    graph: Digraph


@dataclass(frozen=True)
class TopologySchedule:
    """Digraphs switched at given times.

    Parameters
    ----------
    times : tuple of float
        Start of each mode, strictly increasing, the first 0.
    graphs : tuple of Digraph
        Digraph of each mode (same number of agents).
    cycle : float or None
        If set, the schedule repeats with this period (> the last start time); default
        ``None``: the last mode holds forever.
    """

    times: tuple[float, ...]
    graphs: tuple[Digraph, ...]
    cycle: float | None = None

    def __post_init__(self):
        if len(self.times) != len(self.graphs) or not self.times:
            raise ScenarioError("comms.topology", "needs one start time per digraph (at least one)")
        if self.times[0] != 0 or any(b <= a for a, b in zip(self.times, self.times[1:])):
            raise ScenarioError("comms.topology.times", "must start at 0 and increase strictly")
        if len({g.n for g in self.graphs}) != 1:
            raise ScenarioError("comms.topology.graphs", "every mode must have the same agents")
        if self.cycle is not None and not (math.isfinite(self.cycle) and self.cycle > self.times[-1]):
            raise ScenarioError("comms.topology.cycle", "must be larger than the last start time")

    @classmethod
    def constant(cls, graph: Digraph) -> "TopologySchedule":
        """One mode forever (the scenario's fixed digraph)."""
        return cls((0.0,), (graph,))

    @property
    def n_agents(self) -> int:
        return self.graphs[0].n

    def graph_at(self, t: float) -> Digraph:
        """The digraph active at time ``t``."""
        if self.cycle is not None:
            t = math.fmod(t, self.cycle)
        k = max(k for k, s in enumerate(self.times) if s <= t + 1e-12)
        return self.graphs[k]

    def modes(self, t0: float, t1: float) -> list[Mode]:
        """The modes intersecting [t0, t1), clipped to it, in time order."""
        out: list[Mode] = []
        if self.cycle is None:
            bounds = list(self.times) + [math.inf]
            for k, g in enumerate(self.graphs):
                a, b = max(t0, bounds[k]), min(t1, bounds[k + 1])
                if b > a:
                    out.append(Mode(a, b, g))
            return out
        c0 = math.floor(t0 / self.cycle)
        c = c0
        while c * self.cycle < t1:
            bounds = [c * self.cycle + s for s in self.times] + [(c + 1) * self.cycle]
            for k, g in enumerate(self.graphs):
                a, b = max(t0, bounds[k]), min(t1, bounds[k + 1])
                if b > a:
                    out.append(Mode(a, b, g))
            c += 1
        return out

    def all_edges(self) -> set[tuple[int, int]]:
        """Every link (j, i) that exists in some mode."""
        return {(j, i) for g in self.graphs for j, i, _ in g.edges}


def union_graph(graphs) -> Digraph:
    """The digraph with every edge of ``graphs`` (the largest weight where they repeat)."""
    graphs = list(graphs)
    w: dict[tuple[int, int], float] = {}
    for g in graphs:
        for j, i, a in g.edges:
            w[(j, i)] = max(a, w.get((j, i), 0.0))
    return Digraph(graphs[0].n, [(j, i, a) for (j, i), a in sorted(w.items())])


@dataclass(frozen=True)
class ModeReport:
    """Assumption 2 in one mode."""

    start: float
    end: float
    spanning_tree: bool
    unreachable: tuple[int, ...]


@dataclass(frozen=True)
class WindowReport:
    """Assumption 2 for the union of the digraphs over one window [start, start + window)."""

    start: float
    end: float
    spanning_tree: bool
    unreachable: tuple[int, ...]


@dataclass(frozen=True)
class ConnectivityReport:
    """Assumption 2 per mode and joint connectivity over every window.

    Attributes
    ----------
    modes : tuple of ModeReport
    windows : tuple of WindowReport
        One window starting at each mode start in [t0, t1 − window].
    window : float
    every_mode_connected : bool
        Assumption 2 holds in every mode.
    jointly_connected : bool
        The union over every window has a spanning tree rooted at the leader.
    """

    modes: tuple[ModeReport, ...]
    windows: tuple[WindowReport, ...]
    window: float
    every_mode_connected: bool
    jointly_connected: bool

    def format_text(self) -> str:
        n_bad = sum(not m.spanning_tree for m in self.modes)
        L = [f"Assumption 2 per mode: {len(self.modes) - n_bad}/{len(self.modes)} modes have a "
             "spanning tree rooted at the leader"]
        bad = [w for w in self.windows if not w.spanning_tree]
        L.append(f"joint connectivity over {self.window:g} s windows: "
                 + ("yes" if self.jointly_connected else
                    f"no (e.g. [{bad[0].start:g}, {bad[0].end:g}) s: agents "
                    f"{', '.join(map(str, bad[0].unreachable))} unreachable)"))
        return "\n".join(L)


def connectivity_report(modes: list[Mode], window: float) -> ConnectivityReport:
    """Assumption 2 per mode and for the union over every window of length ``window``.

    Parameters
    ----------
    modes : list of Mode
        Consecutive modes (e.g. ``TopologySchedule.modes(t0, t1)`` or the effective modes of an
        event schedule with outages).
    window : float
        Window length, s (> 0). Windows start at every mode start with room for a whole
        window before the end of the last mode (at least one window: the whole span).
    """
    if not window > 0:
        raise ScenarioError("comms.window", f"must be > 0, got {window!r}")
    mrep = tuple(ModeReport(m.start, m.end, m.graph.has_spanning_tree(), tuple(m.graph.unreachable()))
                 for m in modes)
    t_end = modes[-1].end
    starts = [m.start for m in modes if m.start + window <= t_end + 1e-9] or [modes[0].start]
    wrep = []
    # the modes are consecutive: those meeting [s, e) are an index range [lo, hi) that only
    # moves forward as s does; the union is kept as edge counts (linear, not a scan of every
    # mode per window)
    count: dict[tuple[int, int], int] = {}
    lo = hi = 0
    n = modes[0].graph.n
    for s in starts:
        e = min(s + window, t_end)
        while hi < len(modes) and modes[hi].start < e:
            for j, i, _ in modes[hi].graph.edges:
                count[(j, i)] = count.get((j, i), 0) + 1
            hi += 1
        while lo < hi and not modes[lo].end > s:
            for j, i, _ in modes[lo].graph.edges:
                count[(j, i)] -= 1
                if not count[(j, i)]:
                    del count[(j, i)]
            lo += 1
        g = Digraph(n, [(j, i, 1.0) for (j, i) in sorted(count)])
        wrep.append(WindowReport(s, e, g.has_spanning_tree(), tuple(g.unreachable())))
    return ConnectivityReport(mrep, tuple(wrep), float(window),
                              all(m.spanning_tree for m in mrep),
                              all(w.spanning_tree for w in wrep))

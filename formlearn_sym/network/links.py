"""Which observer links of a network are sampled: the structure a non-ideal ``[comms]`` adds.

With ideal links (the default) every agent's observer (3)(4) reads its neighbours' live
estimates and p has no link block. Otherwise the upper layer sums Σ_j a_ij(t) m̃_ij over
the links of ``[graph]``: m̃_ij is the last message received from j (a held input of p) on
a sampled link and the live message on a continuous one; a_ij(t) are held inputs too
(switching topologies, outages). With ``hold = "propagate"`` the χ̂ and χ̂̇ blocks of each
held message are states y with ẏ = Â_msg y.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ..comms.setup import comms_setup
from ..scenario import Scenario

__all__ = ["LinkStructure", "link_structure"]


@dataclass(frozen=True)
class LinkStructure:
    """The sampled-link structure of a network.

    Attributes
    ----------
    links : tuple of (j, i)
        Every link of ``[graph]``, in order (the ``a`` block of p follows it).
    sampled : tuple of int
        Indices into ``links`` of the sampled links (the sender's period > 0), in the order
        of the ``held`` block of p.
    hold : str
        ``"zoh"`` or ``"propagate"``.
    setup : CommsSetup
        The scenario's link objects (:func:`formlearn_sym.comms.setup.comms_setup`).
    """

    links: tuple
    sampled: tuple
    hold: str
    setup: object

    @property
    def n_hold(self) -> int:
        """States of the propagating hold (12 per sampled link)."""
        return 12 * len(self.sampled) if self.hold == "propagate" else 0

    def weights_at(self, t: float) -> np.ndarray:
        """a_ij(t) of every link: its [graph] weight while its topology mode has it, else 0."""
        g = self.setup.topology.graph_at(t)
        cache = self.__dict__.setdefault("_weights", {})  # one vector per mode's digraph
        if id(g) not in cache:
            up = {(j, i) for j, i, _ in g.edges}
            w = {(j, i): a for j, i, a in self.setup.graph.edges}
            cache[id(g)] = (g, np.array([w[e] if e in up else 0.0 for e in self.links]))
        return cache[id(g)][1].copy()

    def weights_at_times(self, ts) -> np.ndarray:
        """:meth:`weights_at` of each time of ``ts``: (len(ts), n_links), one lookup of the
        topology modes for all of them."""
        topo = self.setup.topology
        tt = np.asarray(ts, float).ravel()
        if topo.cycle is not None:
            tt = np.fmod(tt, topo.cycle)
        # the mode of t is the last one starting at or before t (graph_at's rule)
        k = np.searchsorted(np.asarray(topo.times, float), tt + 1e-12, side="right") - 1
        out = np.empty((tt.size, len(self.links)))
        for m in np.unique(k):
            out[k == m] = self.weights_at(topo.times[m])
        return out

    def key(self) -> tuple:
        """What the compiled graph depends on (the numbers of the link model do not)."""
        return (self.links, self.sampled, self.hold)


def link_structure(scenario: Scenario) -> LinkStructure | None:
    """The :class:`LinkStructure` of ``scenario``, or None for ideal links."""
    setup = comms_setup(scenario)
    if setup.ideal:
        return None
    links = tuple((j, i) for j, i, _ in scenario.edges)
    senders = set(setup.link_model.senders(scenario.n_agents))
    sampled = tuple(e for e, (j, _) in enumerate(links) if j in senders)
    return LinkStructure(links, sampled, setup.hold, setup)

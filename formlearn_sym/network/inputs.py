"""The held inputs of p whose values the scenario fixes in advance, and when they change.

The navigation noise is held between navigation updates k/f_s; the Gauss–Markov current is
one cubic piece between two of its samples; a switching topology (``[[comms.topology]]``)
sets the link weights a_ij(t) per mode. Their values at any time and the times they change
(the simulation restarts its integrator there) come from this module; the messages held over
sampled links depend on the simulated state and come from the engine's link events
(:mod:`formlearn_sym.solver.events`).
"""

from __future__ import annotations

import numpy as np

from ..scenario import Scenario
from ..sea.current import current_signal
from ..sea.navigation import NoiseTable, hold_index, noise_table
from .kernels import current_horizon
from .layout import ParamLayout
from .links import LinkStructure

__all__ = ["HeldInputs"]

_TOL = 1e-9  # two change times closer than this are one (s)


class HeldInputs:
    """The state-independent held inputs of one network (``t0``, ``nav``, ``gm``, ``a``).

    Parameters
    ----------
    scenario : Scenario
    params : ParamLayout
        The network's layout of p.
    links : LinkStructure or None
        The sampled-link structure (None: ideal links, no ``a`` block).
    """

    def __init__(self, scenario: Scenario, params: ParamLayout, links: LinkStructure | None):
        self.scenario, self.params, self.links = scenario, params, links
        self._noise = None
        self._pieces = None

    # ------------------------------------------------------------------ sources

    def noise_at(self, t) -> np.ndarray:
        """The navigation noise held at absolute times ``t``: (len(t), 6·N), column-major
        per time (agent i's six channels [x, y, ψ, u, v, r] at 6(i−1)..6i−1)."""
        tt = np.atleast_1d(np.asarray(t, float))
        nav = self.scenario.navigation
        tab = self.reserve(float(tt.max()) if tt.size else 0.0)
        k = np.clip(hold_index(tt, nav.rate_hz), 0, tab.time.size - 1)
        return tab.values[k].reshape(tt.size, -1)

    def reserve(self, until: float, grow: float = 2.0) -> NoiseTable:
        """The navigation noise table, drawn anew up to ``grow`` × ``until`` (at least
        100 s) if it does not reach ``until`` (s). :meth:`noise_at` grows it by doubling;
        a run of known length draws it once (``grow`` = 1: :func:`~formlearn_sym.solver.
        engine.simulate` does). The streams are prefix-consistent, so the values are the
        same either way."""
        tab = self._noise
        if tab is None or tab.time[-1] < until:
            horizon = max(grow * until, 100.0)
            tab = self._noise = noise_table(self.scenario.navigation,
                                            [a.id for a in self.scenario.agents], horizon)
        return tab

    def current_pieces(self) -> tuple[np.ndarray, np.ndarray]:
        """The Gauss–Markov current's knots and cubic coefficients (drawn once, kept)."""
        if self._pieces is None:
            self._pieces = current_signal(self.scenario.current,
                                          current_horizon(self.scenario)).pieces()
        return self._pieces

    def gm_at(self, t) -> np.ndarray:
        """The ``gm`` block at ``t``: [t_k, x coefficients (4), y coefficients (4)]; an array
        of times gives one row per time."""
        knots, coef = self.current_pieces()
        tt = np.atleast_1d(np.asarray(t, float))
        k = np.clip(np.searchsorted(knots, tt + _TOL, side="right") - 1, 0, knots.size - 1)
        out = np.concatenate([knots[k, None], coef[k, 0], coef[k, 1]], axis=1)
        return out[0] if np.ndim(t) == 0 else out

    # ------------------------------------------------------------------ p

    def values(self, times) -> list[tuple[slice, np.ndarray]]:
        """Every state-independent held block for the intervals that start at ``times``:
        (where it sits in p, its values with one row per time)."""
        tt = np.atleast_1d(np.asarray(times, float))
        pl, out = self.params, []
        if pl.has("t0"):
            out.append((pl.slice("t0"), tt[:, None]))
        if pl.has("nav"):
            out.append((pl.slice("nav"), self.noise_at(tt)))
        if pl.has("gm"):
            out.append((pl.slice("gm"), self.gm_at(tt)))
        if pl.has("a"):
            out.append((pl.slice("a"), self.links.weights_at_times(tt + _TOL)))
        return out

    def set(self, p: np.ndarray, t: float) -> np.ndarray:
        """``p`` (a copy) with every state-independent held block set for the interval that
        starts at absolute time ``t``."""
        p = np.array(p, float)
        for where, v in self.values([t]):
            p[where] = v[0]
        return p

    def changes(self, t0: float, t1: float) -> np.ndarray:
        """The times in (t0, t1] where a block of :meth:`set` changes (the integrator's
        restarts), sorted, points closer than 1e-9 s merged."""
        out = []
        sc, pl = self.scenario, self.params
        if pl.has("nav"):
            h = 1.0 / sc.navigation.rate_hz
            k0, k1 = np.floor(t0 / h + _TOL) + 1, np.floor(t1 / h + _TOL)
            out.append(h * np.arange(k0, k1 + 1))
        if pl.has("gm"):
            knots, _ = self.current_pieces()
            out.append(knots[(knots > t0 + _TOL) & (knots <= t1 + _TOL)])
        if pl.has("a"):
            out.append(np.array([m.start for m in self.links.setup.topology.modes(t0, t1)
                                 if t0 + _TOL < m.start <= t1 + _TOL]))
        if not out:
            return np.zeros(0)
        t = np.sort(np.concatenate(out))
        t = t[(t > t0 + _TOL) & (t <= t1 + _TOL)]
        if t.size < 2:
            return t
        return t[np.concatenate([[True], np.diff(t) > _TOL])]


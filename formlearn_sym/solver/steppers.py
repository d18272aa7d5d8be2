"""Segment steppers: every integrator behind the one interface the engine calls.

``stepper.integrate(x0, P, ends, grid, continued, out) -> X`` integrates the network from
``x0`` through consecutive segments: segment k has the parameters ``P[:, k]`` (its held
inputs constant, its time from its own start) and ends at ``ends[k]``; the state is returned
at every point of ``grid`` (times relative to the start of the first segment, increasing,
the last one the last end) as an (n_states, len(grid)) column-major array, written into
``out`` when it is given (such an array, e.g. columns of the engine's chunk block).
``continued`` says the first segment continues the last call across an event (not a fresh
start).

:class:`GridStepper`
    Any method of the integrator registry (:mod:`formlearn_sym.solver.integrators`: CVODES
    ``bdf`` and ``adams``, or a plug-in): an integrator's output grid is fixed when it is
    built, so one is kept per relative grid (least recently used dropped past
    :data:`MAX_SEGMENT_INTEGRATORS`). Periodic schedules (equal periods, fixed delays,
    TDMA, navigation updates) repeat their relative grids, so a handful serve a run.
:class:`LowRankStepper`
    The low-rank DP5(4) loop (:mod:`formlearn_sym.solver.lowrank`): one C context for any
    grid. An explicit method restarts at no cost (no Jacobian, no history): a segment
    starts with the step size the last one ended with.
"""

from __future__ import annotations

from collections import OrderedDict
from typing import Protocol

import numpy as np

__all__ = ["Stepper", "GridStepper", "LowRankStepper", "MAX_SEGMENT_INTEGRATORS", "make_stepper"]

#: Integrators a :class:`GridStepper` keeps (one per distinct relative grid).
MAX_SEGMENT_INTEGRATORS = 64


class Stepper(Protocol):
    """What the engine calls (see the module docstring)."""

    def integrate(self, x0: np.ndarray, P: np.ndarray, ends: np.ndarray, grid: np.ndarray,
                  continued: bool = False, out: np.ndarray | None = None) -> np.ndarray: ...

    def stats(self) -> dict: ...


class GridStepper:
    """A registered integrator per relative grid (module docstring).

    Parameters
    ----------
    network : Network
    backend : RhsBackend
        The right-hand side the integrators are built on.
    settings : SolverSettings
        With ``method`` resolved (not ``auto``).
    """

    def __init__(self, network, backend, settings):
        self.network, self.backend, self.settings = network, backend, settings
        self._kept: OrderedDict = OrderedDict()
        self._last = None
        self.built = 0

    def integrator(self, grid: np.ndarray):
        """The integrator on ``grid`` (built once, then reused)."""
        from .integrators import make_integrator

        key = tuple(np.round(grid, 9))
        if key in self._kept:
            self._kept.move_to_end(key)
            return self._kept[key]
        integ = make_integrator(self.network, self.backend, np.asarray(grid, float), self.settings)
        self.built += 1
        self._kept[key] = integ
        while len(self._kept) > MAX_SEGMENT_INTEGRATORS:
            self._kept.popitem(last=False)
        return integ

    def integrate(self, x0: np.ndarray, P: np.ndarray, ends: np.ndarray, grid: np.ndarray,
                  continued: bool = False, out: np.ndarray | None = None) -> np.ndarray:
        """One integrator call per segment (CVODES restarts at each one), each segment's
        output columns written into ``out`` (or a new array) as it ends."""
        ends, grid = np.asarray(ends, float), np.asarray(grid, float)
        self._stats = None  # a failed call reports its integrator's own statistics
        if ends.size == 1:
            self._stats = self._one(x0, P[:, 0], grid)
            if out is None:
                return self._X
            out[...] = self._X
            return out
        X = np.empty((np.size(x0), grid.size), order="F") if out is None else out
        j, x, a, totals = 0, x0, 0.0, {}
        for k, b in enumerate(ends):
            inside = grid[(grid > a + 1e-9) & (grid < b - 1e-9)]
            rel = np.concatenate([inside, [b]]) - a
            st = self._one(x, P[:, k], rel)
            for key, v in st.items():
                if isinstance(v, (int, float)) and not isinstance(v, bool):
                    totals[key] = totals.get(key, 0) + v
            # the inside points are grid points; the segment's end is one if a grid point is there
            m = rel.size if np.abs(grid - (a + rel[-1])).min() <= 1e-9 else rel.size - 1
            Xs = np.asarray(self._X, float)
            X[:, j: j + m] = Xs[:, :m]
            # a copy: an integrator may hand out the same output buffer at its next call
            x, a, j = Xs[:, -1].copy(), float(b), j + m
        self._stats = totals
        return X

    def _one(self, x0, p, grid) -> dict:
        self._last = self.integrator(grid)
        self._X = self._last(x0=x0, p=p)["xf"]
        return self._last.stats()

    def stats(self) -> dict:
        st = getattr(self, "_stats", None)
        if st is None:
            return self._last.stats() if self._last is not None else {}
        return dict(st)


class LowRankStepper:
    """The low-rank DP5(4) loop on any grid (module docstring).

    Parameters
    ----------
    network : Network
    settings : SolverSettings
    """

    def __init__(self, network, settings):
        from .lowrank.build import build_lowrank
        from .lowrank.integrator import LowRankIntegrator

        self.integ = LowRankIntegrator(network, build_lowrank(network), None, settings)
        self.built = 1
        self._h = 0.0

    def integrate(self, x0: np.ndarray, P: np.ndarray, ends: np.ndarray, grid: np.ndarray,
                  continued: bool = False, out: np.ndarray | None = None) -> np.ndarray:
        """Every segment in one call of the C loop (it lands on each end and goes on)."""
        grid = np.asarray(grid, float)
        # continued at an event: the last segment's step, capped by the first segment's
        # length (no starting-step estimate); else the standard estimate
        h = min(self._h, float(ends[0])) if continued else 0.0
        X = self.integ.run_segments(x0, P, ends, grid, first_step=h, out=out)
        st = self.integ.stats()
        # the last step of a segment is cut to land on its end: carry the one before it
        self._h = max(st["h_last"], st.get("h_free", 0.0))
        return X

    def stats(self) -> dict:
        return self.integ.stats()


def make_stepper(network, backend, settings):
    """The stepper of ``settings.method`` (resolved) for ``network``."""
    if settings.method == "lowrank":
        return LowRankStepper(network, settings)
    return GridStepper(network, backend, settings)

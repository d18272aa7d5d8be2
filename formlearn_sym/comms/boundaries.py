"""Where the sampled observer stops being stable: the largest stable period and delay.

:func:`largest_stable_period` and :func:`largest_stable_delay` find where the spectral radius
of :func:`~formlearn_sym.comms.error_map.period_map` crosses 1 by a grid scan and bisection;
:func:`radius_grid` tabulates it over periods × delays (the axes of a sweep).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, replace

import numpy as np

from .error_map import ErrorJacobian, SamplingSettings, period_map

__all__ = ["Boundary", "largest_stable_period", "largest_stable_delay", "RadiusGrid", "radius_grid"]



@dataclass(frozen=True)
class Boundary:
    """Where the spectral radius of the period map crosses 1 along one parameter.

    Attributes
    ----------
    quantity : {"period", "delay"}
    search_range : (float, float)
    value : float
        Largest stable value found (the range's upper end if stable throughout; NaN if
        unstable already at the lower end).
    bracket : (float, float)
        Last stable and first unstable value (equal to ``value`` and inf if stable throughout).
    stable_throughout : bool
    radius_at_value : float
        ρ at ``value``.
    evaluations : int
        Period maps computed.
    """

    quantity: str
    search_range: tuple[float, float]
    value: float
    bracket: tuple[float, float]
    stable_throughout: bool
    radius_at_value: float
    evaluations: int


def _bisect(rho, grid: np.ndarray, quantity: str, rtol: float) -> Boundary:
    n_eval = 0
    last_ok, r_ok = None, math.nan
    for v in grid:
        r = rho(v)
        n_eval += 1
        if r >= 1.0:
            if last_ok is None:
                return Boundary(quantity, (grid[0], grid[-1]), math.nan, (math.nan, float(v)),
                                False, r, n_eval)
            lo, hi = last_ok, float(v)
            while hi - lo > rtol * max(hi, 1e-12):
                mid = 0.5 * (lo + hi)
                rm = rho(mid)
                n_eval += 1
                if rm < 1.0:
                    lo, r_ok = mid, rm
                else:
                    hi = mid
            return Boundary(quantity, (float(grid[0]), float(grid[-1])), lo, (lo, hi), False,
                            r_ok, n_eval)
        last_ok, r_ok = float(v), r
    return Boundary(quantity, (float(grid[0]), float(grid[-1])), float(grid[-1]),
                    (float(grid[-1]), math.inf), True, r_ok, n_eval)


def largest_stable_period(jac: ErrorJacobian, settings: SamplingSettings,
                          search: tuple[float, float] = (0.01, 60.0), n_grid: int = 25,
                          delay_in_periods: float | None = None, rtol: float = 1e-3) -> Boundary:
    """Largest period T for which ρ < 1, other settings fixed.

    A log-spaced grid of ``n_grid`` periods over ``search`` (default 0.01–60 s) finds the first
    unstable period; bisection between it and the last stable one then narrows the crossing to
    ``rtol``. Stability is assumed to be lost only once along the grid (a crossing and a return
    between two grid points would be missed).

    Parameters
    ----------
    delay_in_periods : float or None
        If given, the delay scales with the period (d = this × T); else ``settings.delay`` s.
    """
    def rho(T):
        d = settings.delay if delay_in_periods is None else delay_in_periods * T
        return period_map(jac, replace(settings, period=float(T), delay=d)).spectral_radius
    grid = np.geomspace(search[0], search[1], n_grid)
    return _bisect(rho, grid, "period", rtol)


def largest_stable_delay(jac: ErrorJacobian, settings: SamplingSettings,
                         search: tuple[float, float] | None = None, n_grid: int = 13,
                         rtol: float = 1e-3) -> Boundary:
    """Largest delay d for which ρ < 1 at ``settings.period``.

    Linear grid of ``n_grid`` delays over ``search`` (default 0 to 6 periods), then bisection.
    """
    search = (0.0, 6.0 * settings.period) if search is None else search

    def rho(d):
        return period_map(jac, replace(settings, delay=float(d))).spectral_radius
    return _bisect(rho, np.linspace(search[0], search[1], n_grid), "delay", rtol)


@dataclass(frozen=True)
class RadiusGrid:
    """Spectral radii over a grid of periods and delays (for drawing the stability boundary).

    Attributes
    ----------
    periods : (P,) array
    delays : (Q,) array
        In seconds, or in periods if ``delay_in_periods``.
    delay_in_periods : bool
    radii : (P, Q) array
        ρ of the period map at each (period, delay).
    """

    periods: np.ndarray
    delays: np.ndarray
    delay_in_periods: bool
    radii: np.ndarray


def radius_grid(jac: ErrorJacobian, periods, delays, hold: str = "zoh", own: str = "continuous",
                delay_in_periods: bool = False) -> RadiusGrid:
    """ρ of :func:`period_map` for every period × delay (the axes of a period/delay sweep)."""
    P = np.asarray(periods, float)
    Q = np.asarray(delays, float)
    R = np.array([[period_map(jac, SamplingSettings(float(T), float(d * T if delay_in_periods else d),
                                                    hold, own)).spectral_radius for d in Q]
                  for T in P])
    return RadiusGrid(P, Q, bool(delay_in_periods), R)

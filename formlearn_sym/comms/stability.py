"""Stability of the distributed observer with sampled, delayed neighbour messages.

The pieces, each in its own module (all importable from here and from
:mod:`formlearn_sym.comms`):

* :mod:`~formlearn_sym.comms.error_map` — the error dynamics χ̃ = χ̂ − 1⊗χ0 between
  receptions (from the CasADi Jacobian of the observer Function) and their exact map over one
  period, the delay carried as augmented state; stable iff its spectral radius ρ < 1.
* :mod:`~formlearn_sym.comms.boundaries` — :func:`largest_stable_period` and
  :func:`largest_stable_delay` find where ρ crosses 1 by a grid scan and bisection;
  :func:`radius_grid` tabulates ρ.
* :mod:`~formlearn_sym.comms.cycle_maps` — a TDMA frame (staggered senders) and a switching
  topology's cycle of modes.
* :mod:`~formlearn_sym.comms.decay` — :func:`simulate_sampled_error` integrates the observer
  itself (CVODES, held inputs) as an independent check of ρ.

This module assembles them into what ``formlearn check`` reports
(:func:`check_sampled_observer`).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, replace

import numpy as np

from ..upper.graph import Digraph
from .boundaries import (Boundary, RadiusGrid, largest_stable_delay, largest_stable_period,
                         radius_grid)
from .cycle_maps import FrameMap, SwitchingReport, switching_map, tdma_frame_map
from .decay import SimulatedDecay, simulate_sampled_error
from .error_map import (ErrorJacobian, PeriodMap, SamplingSettings, error_jacobian, period_map,
                        sampled_observer_error_function, sampled_observer_error_jacobian_function,
                        spectral_radius)

__all__ = [
    "SamplingSettings",
    "ErrorJacobian",
    "PeriodMap",
    "Boundary",
    "SwitchingReport",
    "SimulatedDecay",
    "sampled_observer_error_function",
    "sampled_observer_error_jacobian_function",
    "error_jacobian",
    "period_map",
    "spectral_radius",
    "largest_stable_period",
    "largest_stable_delay",
    "switching_map",
    "RadiusGrid",
    "radius_grid",
    "FrameMap",
    "tdma_frame_map",
    "simulate_sampled_error",
    "SampledObserverReport",
    "check_sampled_observer",
]


@dataclass(frozen=True)
class SampledObserverReport:
    """What ``formlearn check`` reports about the sampled, delayed observer.

    Attributes
    ----------
    settings : SamplingSettings
        The scenario's period, delay and hold (own estimate continuous).
    beta1, beta2 : float
    spectral_radius : float
        ρ of the hybrid period map of χ̃ at ``settings``.
    estimator_radius : float
        ρ of the same map for the Â estimates: eq. (4) is eq. (3) with A0 → 0 and β1 → β2
        (entry by entry), so its sampled map is :func:`period_map` of that system; with
        switching, the per-period radius of its product over the cycle.
    fully_discrete_radius : float
        ρ with the own estimate held too (contrast: a discrete-time implementation).
    period_boundary : Boundary
        Largest stable period, the delay kept at the same number of periods.
    delay_boundary : Boundary
        Largest stable delay at the scenario's period.
    switching : SwitchingReport or None
        Per-mode radii and the product over one cycle, if modes were given.
    """

    settings: SamplingSettings
    beta1: float
    beta2: float
    spectral_radius: float
    estimator_radius: float
    fully_discrete_radius: float
    period_boundary: Boundary
    delay_boundary: Boundary
    switching: SwitchingReport | None = None

    @property
    def ok(self) -> bool:
        """ρ < 1 at the scenario's settings; with switching, ρ of the cycle's product < 1
        (single modes may be marginal: joint connectivity is enough)."""
        if self.switching is not None:
            return self.switching.stable and self.estimator_radius < 1
        return self.spectral_radius < 1 and self.estimator_radius < 1

    def to_dict(self) -> dict:
        def bnd(b: Boundary) -> dict:
            return {"quantity": b.quantity, "search_range": list(b.search_range),
                    "value": b.value, "bracket": list(b.bracket),
                    "stable_throughout": b.stable_throughout,
                    "radius_at_value": b.radius_at_value, "evaluations": b.evaluations}
        d = {"period": self.settings.period, "delay": self.settings.delay,
             "hold": self.settings.hold, "beta1": self.beta1, "beta2": self.beta2,
             "spectral_radius": self.spectral_radius, "estimator_radius": self.estimator_radius,
             "fully_discrete_radius": self.fully_discrete_radius,
             "period_boundary": bnd(self.period_boundary),
             "delay_boundary": bnd(self.delay_boundary), "ok": self.ok}
        if self.switching is not None:
            sw = self.switching
            d["switching"] = {"mode_radii": list(sw.mode_radii), "sequence": list(sw.sequence),
                              "product_radius": sw.product_radius,
                              "per_period_radius": sw.per_period_radius,
                              "product_norm": sw.product_norm}
        return d

    def format_text(self) -> str:
        s = self.settings
        tag = "ok" if self.ok else "FAIL"

        def bnd(b: Boundary, unit: str = "s") -> str:
            lo, hi = b.search_range
            if b.stable_throughout:
                return f"stable over the whole search range {lo:g}-{hi:g} {unit}"
            if math.isnan(b.value):
                return f"unstable already at {lo:g} {unit}"
            return f"{b.value:.4g} {unit} (unstable from {b.bracket[1]:.4g} {unit})"
        L = [f"[{tag}] sampled observer  period {s.period:g} s, delay {s.delay:g} s, "
             f"{s.hold} hold: spectral radius of the period map {self.spectral_radius:.4g} "
             f"(chi_hat), {self.estimator_radius:.4g} (A_hat)",
             f"      largest stable period (delay {s.delay / s.period:g} periods): "
             + bnd(self.period_boundary),
             f"      largest stable delay at {s.period:g} s: " + bnd(self.delay_boundary),
             f"      for contrast, own estimate held too: spectral radius "
             f"{self.fully_discrete_radius:.4g}"]
        if self.switching is not None:
            sw = self.switching
            L.append(f"      switching: mode radii {', '.join(f'{r:.4g}' for r in sw.mode_radii)}; "
                     f"product over the cycle {sw.product_radius:.4g} "
                     f"({sw.per_period_radius:.4g} per period, norm {sw.product_norm:.4g})")
        return "\n".join(L)


def check_sampled_observer(graph: Digraph, A0: np.ndarray, beta1: float,
                           settings: SamplingSettings, beta2: float = 1.0,
                           period_search: tuple[float, float] = (0.01, 60.0),
                           delay_search: tuple[float, float] | None = None,
                           modes=None, sequence=None, n_grid: tuple[int, int] = (13, 7)
                           ) -> SampledObserverReport:
    """The sampled-observer part of ``formlearn check``.

    Parameters
    ----------
    graph : Digraph
        The scenario's digraph.
    A0 : (6, 6) array
    beta1, beta2 : float
    settings : SamplingSettings
        The scenario's communication (``own`` is ignored: the hybrid scheme is checked, the
        fully discrete one reported for contrast).
    period_search, delay_search
        Search ranges of :func:`largest_stable_period` (default 0.01–60 s) and
        :func:`largest_stable_delay` (default 0 to 6 periods).
    modes, sequence : optional
        Digraphs of a switching topology and the mode of each period of its cycle
        (:func:`switching_map`).
    n_grid : (int, int)
        Grid points of the period and delay scans before bisection (default 13 and 7: each
        point is one dense eigenproblem of size 6N × (lags + 1)).

    Returns
    -------
    SampledObserverReport
    """
    hyb = replace(settings, own="continuous")
    jac = error_jacobian(graph, A0, beta1, beta2)
    rho = period_map(jac, hyb).spectral_radius
    rho_d = period_map(jac, replace(hyb, own="held")).spectral_radius
    # Â: eq. (4) is eq. (3) with A0 = 0 and gain β2, the zero-order hold then being exact
    rho_A = period_map(error_jacobian(graph, np.zeros((6, 6)), beta2, beta2),
                       replace(hyb, hold="zoh")).spectral_radius
    pb = largest_stable_period(jac, hyb, search=period_search, n_grid=n_grid[0],
                               delay_in_periods=hyb.delay / hyb.period)
    db = largest_stable_delay(jac, hyb, search=delay_search, n_grid=n_grid[1])
    sw = None
    if modes is not None:
        seq = tuple(sequence) if sequence is not None else tuple(range(len(modes)))
        sw = switching_map(modes, seq, A0, beta1, hyb, beta2)
        rho_A = switching_map(modes, seq, np.zeros((6, 6)), beta2, replace(hyb, hold="zoh"),
                              beta2).per_period_radius
    return SampledObserverReport(hyb, float(beta1), float(beta2), rho, rho_A, rho_d, pb, db, sw)

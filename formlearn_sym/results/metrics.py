"""Figures of merit of a run (what ``summary.json`` holds).

All tracking figures are against the *true* leader: e = η_i − (η_0 + d_i), in the
horizontal plane, RMS over the last ``phases.metric_periods`` leader periods of a phase
(the window [t_end − periods·T, t_end]). Control effort is measured over the same
window and over the whole phase. The compute cost of a control step, which counts the
firmware's operations, is :mod:`formlearn_sym.export.cost`. Every key, its shape, unit
and definition: ``docs/summary.md``.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np

from ..scenario import Lattice, Scenario
from ..sea.actuators import saturation_fraction
from ..solver.result import SimulationResult

__all__ = ["FIGURES_OF_MERIT", "AXES", "UNITS", "tracking_rms", "observer_error_final", "weight_drift",
           "weight_drift_windows", "rbf_basis_numpy", "approximation_rel_rms", "ControlEffort",
           "control_effort", "saturated_fraction",
           "SATURATION_UNITS", "phase_summary",
           "summary_legend"]

#: Names of the three body axes of ν, τ, F and of the columns of W̄ (surge, sway, yaw).
AXES: tuple[str, str, str] = ("u", "v", "r")

#: Unit of every numeric key of ``summary.json`` (phase keys without the phase prefix).
UNITS: dict[str, str] = {
    "duration_s": "s",
    "tracking_rms": "m",
    "tracking_max_last": "m",
    "observer_error_final": "1 (mixed: m, m/s, rad, rad/s of chi_0)",
    "weight_drift": "1 (relative)",
    "approx_rel_rms": "1 (relative)",
    "W_bar_norm": "N (axes u, v), N·m (axis r)",
    "window": "s",
    "ratio_to_learning": "1",
    "tau_rms": "N (axes u, v), N·m (axis r)",
    "energy_J": "J",
    "energy_J_phase": "J",
    "effort_window_s": "s",
    "wall_s": "s",
    "leader_period_s": "s",
    "learning_s": "s",
    "experience_s": "s",
    "weight_drift_windows_s": "s",
    "compute_cost": "operations per control step (ratio: 1)",
}

#: Units of the keys a thrust-limited scenario adds (``[actuators]`` / ``[[agents]] tau_max``).
SATURATION_UNITS: dict[str, str] = {"saturated_fraction": "1 (fraction of the phase's samples)"}


def tracking_rms(result: SimulationResult, periods: float = 2.0) -> np.ndarray:
    """RMS of |η_xy − η_d,xy| over the last ``periods`` periods, per agent (N,)."""
    m = result.last_periods(periods)
    e = result.tracking_error()[m][:, :, :2]
    return np.sqrt(np.mean(np.sum(e**2, axis=2), axis=0))


def observer_error_final(result: SimulationResult) -> np.ndarray:
    """|χ̂_0^i − χ0| at the end, per agent (N,)."""
    return result.observer_error()[-1]


def weight_drift(result: SimulationResult) -> np.ndarray:
    """Relative change of the period-mean weights between the last two complete periods.

    ‖W̄_p − W̄_{p−1}‖_F / ‖W̄_p‖_F per agent, with W̄_p the mean of Ŵ over the leader
    period [pT, (p+1)T] counted from t = 0, and p the last period that ends by t_end
    (:func:`weight_drift_windows` gives the two intervals; when t_end is not a multiple
    of T the time after the last complete period does not enter). NaN with fewer than
    two complete periods.
    """
    P = result.period_mean_weights
    if P.shape[0] < 2:
        return np.full(result.n_agents, np.nan)
    a, b = P[-1], P[-2]
    num = np.linalg.norm((a - b).reshape(a.shape[0], -1), axis=1)
    den = np.linalg.norm(a.reshape(a.shape[0], -1), axis=1)
    return num / np.where(den > 0, den, np.nan)


def weight_drift_windows(result: SimulationResult) -> list[list[float]] | None:
    """The two intervals [s] :func:`weight_drift` compares, earlier first; None if < 2."""
    p = result.period_mean_weights.shape[0]
    if p < 2:
        return None
    T = float(result.period)
    return [[(p - 2) * T, (p - 1) * T], [(p - 1) * T, p * T]]


def rbf_basis_numpy(lattice: Lattice, Z: np.ndarray) -> np.ndarray:
    """S(Z) for many points Z (m, 3) -> (m, N_n), separable evaluation (eq. 15)."""
    Z = np.atleast_2d(Z)
    e = [np.exp(-(((Z[:, k:k + 1] - c[None, :]) / lattice.widths[k]) ** 2))
         for k, c in enumerate(lattice.axes())]
    return np.einsum("ma,mb,mc->mabc", *e).reshape(Z.shape[0], -1)


def approximation_rel_rms(result: SimulationResult, W_bar: np.ndarray, lattice: Lattice,
                          periods: float = 2.0) -> np.ndarray:
    """RMS(F − W̄ᵀS(ν)) / RMS(F) along the last ``periods`` periods, shape (N, 3)."""
    m = result.last_periods(periods)
    nu, F = result.nu[m], result.F[m]
    out = np.zeros((result.n_agents, 3))
    for i in range(result.n_agents):
        WS = rbf_basis_numpy(lattice, nu[:, i, :]) @ W_bar[i]
        err = np.sqrt(np.mean((F[:, i, :] - WS) ** 2, axis=0))
        ref = np.sqrt(np.mean(F[:, i, :] ** 2, axis=0))
        out[i] = err / np.where(ref > 0, ref, np.nan)
    return out


# ----------------------------------------------------------------------------- effort

@dataclass(frozen=True)
class ControlEffort:
    """Control effort of one phase over a time window.

    Attributes
    ----------
    tau_rms : (N, 3) array
        RMS of τ per agent and axis (u, v, r): N, N, N·m.
    energy_J : (N,) array
        Mechanical energy ∫|τᵀν| dt per agent, J (τᵀν is the power the thrusters
        deliver to the body, W; its absolute value counts braking as effort too).
    window_s : (float, float)
        The interval [a, b] of the integrals, s.
    """

    tau_rms: np.ndarray
    energy_J: np.ndarray
    window_s: tuple[float, float]


def _trapz(y: np.ndarray, t: np.ndarray) -> np.ndarray:
    """∫ y dt along axis 0 by the trapezoidal rule (0 for a single sample)."""
    if t.size < 2:
        return np.zeros(y.shape[1:])
    dt = np.diff(t).reshape((-1,) + (1,) * (y.ndim - 1))
    return np.sum(dt * (y[1:] + y[:-1]) / 2, axis=0)


def control_effort(result: SimulationResult, periods: float | None = None,
                   window: tuple[float, float] | None = None) -> ControlEffort:
    """RMS τ and ∫|τᵀν| dt per agent over the last ``periods`` periods.

    With ``periods`` None: over ``window`` = (a, b) [s] if given, else the whole phase.
    Both integrals use the trapezoidal rule on the output samples; the RMS is
    sqrt(∫τ² dt / (b − a)).
    """
    t = result.time
    if periods is not None:
        m = result.last_periods(periods)
    elif window is not None:
        m = (t >= window[0] - 1e-9) & (t <= window[1] + 1e-9)
    else:
        m = np.ones(t.size, bool)
    t, tau, nu = t[m], result.tau[m], result.nu[m]
    a, b = float(t[0]), float(t[-1])
    span = b - a
    if span > 0:
        rms = np.sqrt(_trapz(tau**2, t) / span)
    else:
        rms = np.abs(tau[0])
    power = np.abs(np.sum(tau * nu, axis=2))  # (n, N), W
    return ControlEffort(rms, _trapz(power, t), (a, b))


# ----------------------------------------------------------------------------- summaries

def saturated_fraction(res: SimulationResult, tau_max: np.ndarray) -> np.ndarray:
    """Fraction of the phase's samples at which each agent's axis sits at its thrust limit.

    ``res.tau`` is the force the plant received (saturated), on the uniform output grid,
    so this is the fraction of time saturated (:func:`formlearn_sym.sea.actuators.saturation_fraction`).

    Parameters
    ----------
    res : SimulationResult
    tau_max : (N, 3) or (3,) array
        Limits (N, N, N·m); ``inf`` gives 0.

    Returns
    -------
    (N, 3) array in [0, 1]
    """
    return saturation_fraction(res.tau, tau_max)


def phase_summary(res: SimulationResult, periods: float,
                  tau_max: np.ndarray | None = None) -> dict[str, Any]:
    """Tracking, observer, effort and solver figures of one phase.

    With ``tau_max`` (N, 3), the scenario's finite thrust limits, the summary also holds
    ``saturated_fraction`` (N, 3), the fraction of the phase's samples at the limit.
    """
    d: dict[str, Any] = {
        "status": res.status,
        "duration_s": float(res.time[-1]),
        "tracking_rms": tracking_rms(res, periods).tolist() if res.ok else None,
        "tracking_max_last": (np.abs(res.tracking_error()[res.last_periods(periods)][:, :, :2])
                              .max(axis=(0, 2)).tolist() if res.ok else None),
        "observer_error_final": observer_error_final(res).tolist(),
        "wall_s": float(res.stats.get("wall_s", np.nan) + res.stats.get("create_s", 0.0)),
        "solver": {k: v for k, v in res.stats.items()},
    }
    if res.ok:
        last, whole = control_effort(res, periods), control_effort(res)
        d["tau_rms"] = last.tau_rms.tolist()
        d["energy_J"] = last.energy_J.tolist()
        d["energy_J_phase"] = whole.energy_J.tolist()
        d["effort_window_s"] = list(last.window_s)
    if res.mode == "learning":
        w = weight_drift_windows(res)
        if w is not None:
            d["weight_drift_windows_s"] = w
    if tau_max is not None:
        d["saturated_fraction"] = saturated_fraction(res, tau_max).tolist()
    if res.diagnosis is not None:
        d["diagnosis"] = res.diagnosis
    return d


def summary_legend(scenario: Scenario) -> dict[str, Any]:
    """The keys that name the layout of ``summary.json``'s arrays: agent ids, axes, units.

    Per-agent arrays run over ``agents`` (the scenario's agent ids, in order); the
    last dimension of (N, 3) arrays runs over ``axes``.
    """
    units = dict(UNITS)
    if scenario.thrust_limited:  # only then do the phases hold it (default summaries unchanged)
        units.update(SATURATION_UNITS)
    return {"agents": [int(a.id) for a in scenario.agents], "axes": list(AXES), "units": units}


#: The summary figures a sweep tabulates and plots against every axis (column, label).
FIGURES_OF_MERIT: tuple[tuple[str, str], ...] = (
    ("learning.tracking_rms.max", "learning tracking RMS (m), worst agent"),
    ("experience.tracking_rms.max", "experience (27) tracking RMS (m), worst agent"),
    ("experience_zero.tracking_rms.max", "baseline W̄ = 0 tracking RMS (m), worst agent"),
    ("experience.ratio_to_learning.max", "experience / learning RMS, worst agent"),
    ("learning.approx_rel_rms.max", "W̄ᵀS vs F relative RMS, worst"),
    ("learning.weight_drift.max", "weight drift per period, worst agent"),
)

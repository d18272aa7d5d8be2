"""Figures of merit of a run (what ``summary.json`` holds).

All tracking figures are against the *true* leader: e = η_i − (η_0 + d_i), in the
horizontal plane, RMS over the last ``phases.metric_periods`` leader periods.
"""

from __future__ import annotations

import numpy as np

from .scenario import Lattice
from .simulate import SimulationResult

__all__ = ["tracking_rms", "observer_error_final", "weight_drift", "rbf_basis_numpy",
           "approximation_rel_rms"]


def tracking_rms(result: SimulationResult, periods: float = 2.0) -> np.ndarray:
    """RMS of |η_xy − η_d,xy| over the last ``periods`` periods, per agent (N,)."""
    m = result.last_periods(periods)
    e = result.tracking_error()[m][:, :, :2]
    return np.sqrt(np.mean(np.sum(e**2, axis=2), axis=0))


def observer_error_final(result: SimulationResult) -> np.ndarray:
    """|χ̂_0^i − χ0| at the end, per agent (N,)."""
    return result.observer_error()[-1]


def weight_drift(result: SimulationResult) -> np.ndarray:
    """Relative change of the period-mean weights between the last two periods, per agent.

    ‖W̄_p − W̄_{p−1}‖_F / ‖W̄_p‖_F with W̄_p the mean over period p; NaN with < 2 periods.
    """
    P = result.period_mean_weights
    if P.shape[0] < 2:
        return np.full(result.n_agents, np.nan)
    a, b = P[-1], P[-2]
    num = np.linalg.norm((a - b).reshape(a.shape[0], -1), axis=1)
    den = np.linalg.norm(a.reshape(a.shape[0], -1), axis=1)
    return num / np.where(den > 0, den, np.nan)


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

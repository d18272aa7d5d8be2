"""The wave spectra a ``[waves]`` table names, sampled on its bins: what the table means.

The elevation spectra S(ω) (m²·s/rad) on significant wave height H_s (m) and peak period
T_p (s), ω_p = 2π/T_p (the formulas are in :mod:`formlearn_sym.sea.waves`), and their
sampling on K equal bins of ``omega_range`` × ω_p: the bin midpoints ω_j and the elevation
amplitudes A_j = √(2 S(ω_j) Δω_j). They sit with the scenario because a sea state is
checked when it is read (``scenario.rules.wave_force_is_finite``); the wave force built
from them is :mod:`formlearn_sym.sea.waves`'.
"""

from __future__ import annotations

import numpy as np

__all__ = ["pierson_moskowitz", "pierson_moskowitz_variance", "jonswap", "spectrum_bins"]


def pierson_moskowitz(omega, Hs: float, Tp: float):
    """Pierson–Moskowitz elevation spectrum S(ω) (m²·s/rad) on H_s (m), T_p (s)."""
    w = np.asarray(omega, float)
    Hs, wp = np.float64(Hs), 2 * np.pi / np.float64(Tp)  # NumPy floats: overflow is inf
    return 5.0 / 16.0 * Hs**2 * wp**4 * w**-5.0 * np.exp(-1.25 * (wp / w) ** 4)


def pierson_moskowitz_variance(a: float, b: float, Hs: float, Tp: float) -> float:
    """Exact ∫_a^b S_PM(ω) dω (m²), for checking a sampled spectrum."""
    wp = 2 * np.pi / Tp
    return Hs**2 / 16.0 * (np.exp(-1.25 * (wp / b) ** 4) - np.exp(-1.25 * (wp / a) ** 4))


def jonswap(omega, Hs: float, Tp: float, gamma: float = 3.3):
    """JONSWAP elevation spectrum (m²·s/rad): S_PM times the peak enhancement γ^r."""
    w = np.asarray(omega, float)
    wp = 2 * np.pi / np.float64(Tp)
    s = np.where(w <= wp, 0.07, 0.09)
    r = np.exp(-((w - wp) ** 2) / (2 * s**2 * wp**2))
    return (1 - 0.287 * np.log(gamma)) * pierson_moskowitz(w, Hs, Tp) * gamma**r


def spectrum_bins(settings) -> tuple[np.ndarray, np.ndarray]:
    """(ω_j, A_j) of a spectral ``[waves]`` table (``settings.spectrum`` not None): the bin
    midpoints (rad/s) and elevation amplitudes (m). Absurd ``Hs`` or ``Tp`` give
    non-finite amplitudes (NumPy floats overflow to inf, no exception)."""
    wp = 2 * np.pi / settings.Tp
    lo, hi = settings.omega_range
    K = settings.n_components
    edges = np.linspace(lo * wp, hi * wp, K + 1)
    w = 0.5 * (edges[:-1] + edges[1:])
    dw = np.diff(edges)
    if settings.spectrum == "pierson-moskowitz":
        S = pierson_moskowitz(w, settings.Hs, settings.Tp)
    else:
        S = jonswap(w, settings.Hs, settings.Tp, settings.gamma)
    return w, np.sqrt(2 * S * dw)

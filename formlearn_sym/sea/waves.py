"""Wave force: a time-varying generalized force τ_w(t) per axis, a sum of sinusoids.

    τ_w,k(t) = Σ_j a_kj cos(ω_j t + φ_kj),      k = X (N), Y (N), N (N·m)

with amplitudes a_kj, angular frequencies ω_j (rad/s) and seeded phases φ_kj. It enters
the plant (1) as an external force: M ν̇ + C ν + D ν + Δ = τ + τ_w.

From a spectrum
---------------
A wave-elevation spectrum S(ω) (m²·s/rad) sampled on K bins of width Δω_j gives the
elevation ζ(t) = Σ_j A_j cos(ω_j t + φ_j) with A_j = √(2 S(ω_j) Δω_j), so that
Var ζ = Σ_j A_j²/2 → ∫ S dω as Δω → 0. The force is a **simple linear force model**,
not a seakeeping RAO: τ_w,k = G_k ζ(t) with a stated gain G_k per axis (N/m, N/m,
N·m/m), the same phase on every axis (one wave train drives all three). Two spectra on
significant wave height H_s (m) and peak period T_p (s), ω_p = 2π/T_p:

* Pierson–Moskowitz (two-parameter, ITTC form):
  S(ω) = (5/16) H_s² ω_p⁴ ω⁻⁵ exp(−(5/4)(ω_p/ω)⁴); ∫_a^b S dω =
  (H_s²/16)[exp(−(5/4)(ω_p/b)⁴) − exp(−(5/4)(ω_p/a)⁴)], in total H_s²/16.
* JONSWAP: S_J(ω) = (1 − 0.287 ln γ) S_PM(ω) γ^{exp(−(ω − ω_p)²/(2 s² ω_p²))},
  s = 0.07 for ω ≤ ω_p, 0.09 above; the factor keeps the variance ≈ H_s²/16.

Bins are equal on [ω_lo, ω_hi] = ``omega_range`` × ω_p with ω_j the bin midpoint. Equal
spacing makes the sum periodic with period 2π/Δω; choose K so that exceeds the run.

The CasADi Function takes the parameters as inputs (``amplitude``, ``omega``, ``phase``),
not baked in: the network can carry them in its parameter vector p, so one integrator
(and one compiled library) serves every chunk, every seed and every sea state of a
sweep; only the time t must be absolute (chunk start + integrator time).
"""

from __future__ import annotations

from dataclasses import dataclass

import casadi as ca
import numpy as np

from ..scenario.spectra import (jonswap, pierson_moskowitz, pierson_moskowitz_variance,
                              spectrum_bins)
from .gauss_markov import stream
from .settings import Waves

__all__ = [
    "wave_force",
    "wave_quadratures",
    "wave_force_quadrature",
    "wave_force_function",
    "pierson_moskowitz",
    "jonswap",
    "pierson_moskowitz_variance",
    "WaveTrain",
    "wave_train",
]


def wave_force(t, amplitude, omega, phase):
    """τ_w(t) = Σ_j a_kj cos(ω_j t + φ_kj), per axis k (CasADi or NumPy scalars/arrays).

    Parameters
    ----------
    t : scalar
        Time (s).
    amplitude : (3, K)
        Force amplitudes a_kj (N, N, N·m).
    omega : (K) or (1, K)
        Angular frequencies ω_j (rad/s).
    phase : (3, K)
        Phases φ_kj (rad).

    Notes
    -----
    NumPy inputs evaluate the definition; CasADi inputs the quadrature form of
    :func:`wave_force_quadrature` (with numeric amplitudes and phases its coefficients
    are numbers, e.g. :meth:`WaveTrain.function`).
    """
    if isinstance(amplitude, np.ndarray):
        om = np.asarray(omega, float).reshape(1, -1)
        return np.sum(amplitude * np.cos(om * t + phase), axis=1)
    return wave_force_quadrature(t, amplitude * ca.cos(phase), omega, amplitude * ca.sin(phase))


def wave_quadratures(amplitude: np.ndarray, phase: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(a_kj cos φ_kj, a_kj sin φ_kj): the coefficients of :func:`wave_force_quadrature`."""
    a, ph = np.asarray(amplitude, float), np.asarray(phase, float)
    return a * np.cos(ph), a * np.sin(ph)


def wave_force_quadrature(t, a_cos, omega, a_sin):
    """τ_w,k(t) = Σ_j (a_cos,kj cos ω_j t − a_sin,kj sin ω_j t) (CasADi): the wave sum of
    :func:`wave_force` by the angle-addition formula, with a_cos = a cos φ, a_sin = a sin φ
    (:func:`wave_quadratures`).

    One cosine and one sine per component serve the three axes (the direct form takes a
    cosine per axis and component): the network evaluates it at every stage of the
    integrator. The two forms differ by the rounding of ω_j t + φ_kj in the direct one (a
    few ulp of ω_j t) and of the products: 4e-14 of Σ|a| at t = 2000 s (measured).
    """
    wt = ca.reshape(omega, 1, omega.numel()) * t
    c, s = ca.repmat(ca.cos(wt), 3, 1), ca.repmat(ca.sin(wt), 3, 1)
    return ca.sum2(a_cos * c - a_sin * s)


def wave_force_function(n_components: int, name: str = "wave_force") -> ca.Function:
    """``wave_force(t, a_cos[3×K], omega[K], a_sin[3×K]) -> (tau_w[3])``: the quadrature
    form :func:`wave_force_quadrature`, its coefficients from :func:`wave_quadratures`.

    Parameters as inputs keep one integrator reusable across chunks and sea states.

    Parameters
    ----------
    n_components : int
        K, the number of sinusoids.
    name : str
        Function name.
    """
    K = int(n_components)
    t = ca.SX.sym("t")
    ac, w, as_ = ca.SX.sym("a_cos", 3, K), ca.SX.sym("omega", K), ca.SX.sym("a_sin", 3, K)
    return ca.Function(name, [t, ac, w, as_], [wave_force_quadrature(t, ac, w, as_)],
                       ["t", "a_cos", "omega", "a_sin"], ["tau_w"])


@dataclass(frozen=True)
class WaveTrain:
    """One seeded realisation of τ_w(t): the parameters of :func:`wave_force_function`.

    Attributes
    ----------
    amplitude : (3, K) array
        a_kj (N, N, N·m).
    omega : (K,) array
        ω_j (rad/s).
    phase : (3, K) array
        φ_kj (rad).
    elevation_amplitude : (K,) array or None
        A_j (m) when sampled from a spectrum.
    """

    amplitude: np.ndarray
    omega: np.ndarray
    phase: np.ndarray
    elevation_amplitude: np.ndarray | None = None

    @property
    def n_components(self) -> int:
        """K."""
        return int(self.omega.size)

    def force(self, t) -> np.ndarray:
        """τ_w at times ``t`` (NumPy), shape (n, 3)."""
        tt = np.atleast_1d(np.asarray(t, float))
        return np.stack([wave_force(x, self.amplitude, self.omega, self.phase) for x in tt])

    def variance(self) -> np.ndarray:
        """Σ_j a_kj²/2 per axis: the time-average of τ_w,k² (N², N², N²·m²)."""
        return 0.5 * np.sum(self.amplitude**2, axis=1)

    def params(self) -> dict[str, np.ndarray]:
        """Keyword inputs for the Function of :func:`wave_force_function`."""
        a_cos, a_sin = wave_quadratures(self.amplitude, self.phase)
        return {"a_cos": a_cos, "omega": self.omega, "a_sin": a_sin}

    def function(self, name: str = "wave_force") -> ca.Function:
        """``wave_force(t) -> (tau_w[3])`` with this realisation baked in (SIL, plots): the
        network's quadrature form with the same coefficients."""
        t = ca.SX.sym("t")
        q = self.params()
        expr = wave_force_quadrature(t, ca.DM(q["a_cos"]), ca.DM(self.omega), ca.DM(q["a_sin"]))
        return ca.Function(name, [t], [expr], ["t"], ["tau_w"])


def wave_train(settings: Waves) -> WaveTrain:
    """Draw the seeded realisation of ``settings``.

    Given sinusoids: phases φ_kj uniform in [0, 2π), independent per axis
    (``stream(seed, 0)``). Spectrum: K equal bins on ``omega_range`` × ω_p, A_j from the
    spectrum at the midpoints, one phase per component shared by the axes
    (``stream(seed, 0)``), a_kj = G_k A_j.

    Returns
    -------
    WaveTrain
        Empty (K = 0) when the option is off. Absurd ``Hs``, ``Tp`` or ``gain`` give
        non-finite amplitudes here (no exception); the scenario rule
        ``wave_force_is_finite`` refuses them at load.
    """
    with np.errstate(over="ignore", invalid="ignore", divide="ignore", under="ignore"):
        return _wave_train(settings)


def _wave_train(settings: Waves) -> WaveTrain:
    rng = stream(settings.seed, 0)
    if settings.spectrum is None:
        A = np.asarray(settings.amplitude, float).reshape(-1, 3).T
        w = np.asarray(settings.frequency, float)
        ph = rng.uniform(0, 2 * np.pi, A.shape)
        return WaveTrain(A, w, ph)
    w, elev = spectrum_bins(settings)
    ph1 = rng.uniform(0, 2 * np.pi, w.size)
    A = np.asarray(settings.gain, float)[:, None] * elev[None, :]
    return WaveTrain(A, w, np.tile(ph1, (3, 1)), elev)

"""Small dense linear algebra shared across the package: SPD tests and the matrix exponential."""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

__all__ = ["SPDTest", "sym_eig", "is_spd", "expm", "expm_taylor"]


@dataclass(frozen=True)
class SPDTest:
    """Outcome of :func:`is_spd`; true in a boolean context iff the matrix is SPD.

    Attributes
    ----------
    ok : bool
        Symmetric (to the relative tolerance) and every eigenvalue of the symmetric part > 0.
    eigenvalues : ndarray
        Eigenvalues of the symmetric part ½(K + Kᵀ), ascending (NaN for a non-finite K).
    asymmetry : float
        max |K − Kᵀ| (``inf`` for a non-finite K).
    symmetric : bool
        ``asymmetry`` ≤ 1e-12·max(1, max|K|).
    """

    ok: bool
    eigenvalues: np.ndarray
    asymmetry: float
    symmetric: bool

    def __bool__(self) -> bool:
        return self.ok


def sym_eig(K: np.ndarray) -> tuple[np.ndarray, float]:
    """Eigenvalues of the symmetric part of ``K`` (ascending) and its asymmetry max|K − Kᵀ|."""
    K = np.asarray(K, float)
    return np.linalg.eigvalsh(0.5 * (K + K.T)), float(np.abs(K - K.T).max())


def is_spd(K: np.ndarray) -> SPDTest:
    """Whether a square matrix is symmetric positive definite.

    Symmetry is tested to 1e-12·max(1, max|K|) (entries read from TOML are exact, so any
    asymmetry beyond round-off is a typo); definiteness on the eigenvalues of ½(K + Kᵀ).

    Parameters
    ----------
    K : (n, n) array_like

    Returns
    -------
    SPDTest
    """
    K = np.asarray(K, float)
    if not np.all(np.isfinite(K)):
        return SPDTest(False, np.full(K.shape[0], np.nan), math.inf, False)
    try:
        lam, asym = sym_eig(K)
    except np.linalg.LinAlgError:  # pragma: no cover - finite symmetric input converges
        return SPDTest(False, np.full(K.shape[0], np.nan), math.inf, False)
    symmetric = asym <= 1e-12 * max(1.0, float(np.abs(K).max()))
    return SPDTest(bool(symmetric and lam.min() > 0), lam, asym, bool(symmetric))


def expm(A: np.ndarray) -> np.ndarray:
    """The matrix exponential e^A (:func:`scipy.linalg.expm`).

    SciPy's linalg package is imported here, on first use, not when the package is: it costs
    about half a second, and most commands (a run of the default preset among them) never
    need it.
    """
    from scipy.linalg import expm as _expm

    return _expm(A)


def expm_taylor(A: np.ndarray) -> np.ndarray:
    """e^A of a small matrix by scaling and squaring a degree-18 Taylor polynomial, NumPy only.

    For the scenario rules, which run on every load: they need one exponential of a 6×6
    matrix, and importing SciPy for it would cost more than the rest of the load. With
    ‖A/2^s‖₁ ≤ 1/2 the truncation error of the polynomial is below e^½·(½)^19/19! ≈ 3e-23
    (relative), so the result agrees with :func:`expm` to the round-off that the s squarings
    amplify (``tests/test_linalg.py``).
    """
    A = np.asarray(A, float)
    if A.ndim != 2 or A.shape[0] != A.shape[1]:
        raise ValueError(f"expm_taylor needs a square matrix, got shape {A.shape}")
    norm = float(np.abs(A).sum(axis=0).max()) if A.size else 0.0
    if not math.isfinite(norm):
        raise ValueError("expm_taylor: the matrix is not finite")
    s = max(0, math.ceil(math.log2(norm / 0.5))) if norm > 0.5 else 0
    X = A / 2.0 ** s
    term = np.eye(A.shape[0])
    E = term.copy()
    for k in range(1, 19):
        term = term @ X / k
        E = E + term
    for _ in range(s):
        E = E @ E
    return E

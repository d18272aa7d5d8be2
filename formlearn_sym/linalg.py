"""Small dense linear-algebra tests shared by the checks: symmetric positive definiteness."""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

__all__ = ["SPDTest", "sym_eig", "is_spd"]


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

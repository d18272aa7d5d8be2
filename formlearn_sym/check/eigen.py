"""Eigen-analysis helpers of the checks: block-triangular eigenvalues, grouping, matching.

The presets' tree digraph makes H defective (eigenvalue 1 with a Jordan block of size 3);
a dense eigen-solver then perturbs the eigenvalues of I⊗A0 − β1 H⊗I6 by (ε‖J‖)^{1/3}.
:func:`block_eigvals` works on the block-triangular (strongly connected component) form of
the sparsity pattern instead, which is exact to round-off.
"""

from __future__ import annotations

import math
from typing import Iterable

import numpy as np

from .report import EigenGroup

__all__ = ["EPS", "block_eigvals", "group_eigenvalues", "match_eigenvalues", "scale"]

#: Machine epsilon of float64.
EPS = float(np.finfo(float).eps)


def scale(M: np.ndarray) -> float:
    """max(1, ‖M‖₂): the factor that makes the checks' tolerances relative."""
    return max(1.0, float(np.linalg.norm(M, 2))) if M.size else 1.0


def block_eigvals(M: np.ndarray) -> np.ndarray:
    """Eigenvalues of a square matrix through its block-triangular (Frobenius) form.

    The strongly connected components of the sparsity pattern of ``M`` (entry ``M[i, j] != 0``
    is an edge j → i) order it into block-triangular form, whose eigenvalues are the union of
    those of the diagonal blocks. This is exact, and it keeps Jordan chains that run *between*
    blocks (as in H⊗I for a tree digraph) from degrading the accuracy to (ε‖M‖)^{1/k}.

    Parameters
    ----------
    M : (n, n) array

    Returns
    -------
    (n,) complex array
        Eigenvalues, ordered by block.
    """
    from scipy.sparse import csr_matrix
    from scipy.sparse.csgraph import connected_components

    M = np.asarray(M, float)
    n = M.shape[0]
    if n == 0:
        return np.zeros(0, complex)
    n_comp, labels = connected_components(csr_matrix(M != 0), directed=True, connection="strong")
    out = []
    for c in range(n_comp):
        idx = np.flatnonzero(labels == c)
        out.append(np.linalg.eigvals(M[np.ix_(idx, idx)]).astype(complex))
    return np.concatenate(out)


def group_eigenvalues(eigs: Iterable[complex], radius: float) -> tuple[EigenGroup, ...]:
    """Cluster eigenvalues closer than ``radius`` (single linkage) into their means.

    Parameters
    ----------
    eigs : iterable of complex
    radius : float
        Absolute clustering radius.

    Returns
    -------
    tuple of EigenGroup
        Sorted by decreasing real part, then increasing imaginary part.
    """
    ev = np.asarray(list(eigs), complex)
    n = ev.size
    parent = list(range(n))

    def find(a: int) -> int:
        while parent[a] != a:
            parent[a] = parent[parent[a]]
            a = parent[a]
        return a

    if n:
        d = np.abs(ev[:, None] - ev[None, :])
        for i, j in zip(*np.nonzero(np.triu(d <= radius, 1))):
            parent[find(i)] = find(j)
    clusters: dict[int, list[int]] = {}
    for i in range(n):
        clusters.setdefault(find(i), []).append(i)
    groups = [EigenGroup(complex(ev[idx].mean()), len(idx)) for idx in clusters.values()]
    return tuple(sorted(groups, key=lambda g: (-round(g.value.real, 12), round(g.value.imag, 12))))


def match_eigenvalues(a: np.ndarray, b: np.ndarray) -> float:
    """Largest distance between two eigenvalue multisets under the optimal one-to-one matching.

    Parameters
    ----------
    a, b : complex arrays of equal length

    Returns
    -------
    float
        ``inf`` if the lengths differ.
    """
    from scipy.optimize import linear_sum_assignment

    a, b = np.asarray(a, complex), np.asarray(b, complex)
    if a.size != b.size:
        return math.inf
    if a.size == 0:
        return 0.0
    d = np.abs(a[:, None] - b[None, :])
    r, c = linear_sum_assignment(d)
    return float(d[r, c].max())

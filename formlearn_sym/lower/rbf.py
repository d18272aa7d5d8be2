"""Gaussian RBF network on a regular lattice, eq. (15).

    s_j(Z) = exp(−Σ_k ((Z_k − ξ_jk)/γ_k)²),    Ŵᵀ S(Z) = [Ŵ_1ᵀS, Ŵ_2ᵀS, Ŵ_3ᵀS]

On a lattice the Gaussian is separable: s_j = Π_k e_k[i_k] with
e_k = exp(−((Z_k − c_k)/γ_k)²) over the axis coordinates c_k, so an 8×8×8 lattice
needs 24 exponentials instead of 512. Neuron j = (i_1 n_2 + i_2) n_3 + i_3 (axis 0
slowest), which is ``kron(e_1, kron(e_2, e_3))``.
"""

from __future__ import annotations

import casadi as ca
import numpy as np

from ..scenario import Lattice

__all__ = ["rbf_axis_factors", "rbf_basis", "rbf_basis_direct", "nn_output", "rbf_function"]


def rbf_axis_factors(lattice: Lattice, Z) -> list:
    """The per-axis Gaussian factors e_k(Z_k), k = 1..3 (separable form of eq. 15)."""
    out = []
    for k, c in enumerate(lattice.axes()):
        d = (Z[k] - ca.DM(c)) / lattice.widths[k]
        out.append(ca.exp(-d * d))
    return out


def rbf_basis(lattice: Lattice, Z):
    """Regressor S(Z) ∈ R^{N_n} of eq. (15), separable evaluation."""
    e1, e2, e3 = rbf_axis_factors(lattice, Z)
    return ca.kron(e1, ca.kron(e2, e3))


def rbf_basis_direct(lattice: Lattice, Z: np.ndarray) -> np.ndarray:
    """S(Z) by the textbook formula, one exponential per neuron (NumPy; reference for tests)."""
    xi = lattice.centres()
    g = np.asarray(lattice.widths)
    return np.exp(-np.sum(((np.asarray(Z, float)[None, :] - xi) / g) ** 2, axis=1))


def nn_output(W, S):
    """Ŵᵀ S(Z) of eqs. (15)/(16): W is N_n × 3, one column per output k."""
    return ca.mtimes(W.T, S)


def rbf_function(lattice: Lattice, name: str = "rbf") -> ca.Function:
    """``rbf(Z[3]) -> (S[N_n])``: the lattice basis as a Function."""
    Z = ca.SX.sym("Z", 3)
    return ca.Function(name, [Z], [rbf_basis(lattice, Z)], ["Z"], ["S"])

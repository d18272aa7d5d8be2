"""Weight adaptation with σ-modification, eq. (17).

    Ŵ̇_k = −Γ_k (S(Z) z2_k + σ_k Ŵ_k),   k = 1, 2, 3

Written for all three outputs at once: Ŵ̇ = −Γ (S z2ᵀ + σ Ŵ) with Ŵ ∈ R^{N_n×3}.
"""

from __future__ import annotations

import casadi as ca

__all__ = ["adaptation_law", "adaptation_function"]


def adaptation_law(S, z2, W, Gamma, sigma):
    """Eq. (17): Ŵ̇ = −Γ (S z2ᵀ + σ Ŵ); S (N_n), z2 (3), W (N_n×3)."""
    return -Gamma * (ca.mtimes(S, z2.T) + sigma * W)


def adaptation_function(n_neurons: int, name: str = "adaptation") -> ca.Function:
    """``adaptation(S[N_n], z2[3], W[N_n×3], Gamma, sigma) -> (W_dot[N_n×3])``, eq. (17).

    Built from MX so the generated code is a loop (an outer product and an axpy), not
    3·N_n unrolled scalar lines.
    """
    S = ca.MX.sym("S", n_neurons)
    z2 = ca.MX.sym("z2", 3)
    W = ca.MX.sym("W", n_neurons, 3)
    Gamma = ca.MX.sym("Gamma")
    sigma = ca.MX.sym("sigma")
    return ca.Function(
        name, [S, z2, W, Gamma, sigma], [adaptation_law(S, z2, W, Gamma, sigma)],
        ["S", "z2", "W", "Gamma", "sigma"], ["W_dot"],
    )

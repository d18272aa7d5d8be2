"""Dormand–Prince 5(4) with the weights in low-rank stage form (simulation method ``lowrank``).

Holds the low-rank method's kernels, C loop, build and integrator; may import the rest of the
solver, network, lower and the base modules.

The adaptation law (17), Ŵ̇ = −Γ(S(ν) z2ᵀ + σŴ), is linear in Ŵ with a rank-1 forcing.
In an explicit Runge–Kutta step from Ŵ_n every stage value is therefore

    Y_s = α_s Ŵ_n + Σ_{l<s} S_l u_{s,l}ᵀ        (α_s scalars, u_{s,l} 3-vectors),

with α_s and u_{s,l} following from the tableau, Γ, σ and the z2 of the earlier stages,
and the controller needs only Y_sᵀS_s = α_s (Ŵ_nᵀS_s) + Σ_l u_{s,l}(S_l·S_s), where S_l·S_s
of the separable Gaussian lattice is a product of three per-axis dot products. A step
reads the weights once per stage and writes them once, and it is the same Runge–Kutta
method on the same ODE: the error estimate and dense output are the full-vector ones.

Pieces: :mod:`.kernels` (the physics as CasADi graphs: axis factors and the non-weight
derivative given ŴᵀS), ``lowrank.c`` (the loop), :mod:`.build` (compile and cache),
:mod:`.integrator` (the drop-in for the CVODES integrator call of
:func:`formlearn_sym.solver.engine.simulate`).
"""

from .build import LowRankLibrary, build_lowrank
from .integrator import LowRankIntegrator, LowRankSettings, lowrank_integrator
from .kernels import axes_function, lowrank_kernels, rest_function

__all__ = ["LowRankIntegrator", "LowRankSettings", "lowrank_integrator", "LowRankLibrary",
           "build_lowrank", "axes_function", "rest_function", "lowrank_kernels"]

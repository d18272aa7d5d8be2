"""The network right-hand side with a fused weight kernel, for CVODES (``solver.rhs = "fused"``).

Holds the fused right-hand side's kernel, build and timing; may import the rest of the solver,
network, scenario and the base modules.

The compiled graph (:func:`formlearn_sym.solver.compiled_rhs.compile_network_rhs`) evaluates the
adaptation law (17), Ŵ̇ = −Γ(S z2ᵀ + σŴ), ŴᵀS and S(ν) as separate mapped kernels, each
streaming the 7,680 weights (or S) through memory. Here one hand-written C function
(``fused.c``) does the weights in two passes per agent — ŴᵀS with the separable S formed on
the fly, then, after the CasADi-generated non-weight kernels give z2, Ŵ̇ — and is handed to
CasADi's ``cvodes`` as a ``casadi.external`` with the same signature as ``network.rhs`` and
the same block Newton Jacobian (:mod:`formlearn_sym.solver.newton`) as its ``jac_`` symbol.

Pieces: :mod:`.build` (generate, compile, cache, load); the kernels are those of
:mod:`formlearn_sym.solver.lowrank.kernels`. Selected by :func:`formlearn_sym.solver.backend.rhs_backend`
for ``bdf``/``adams`` with ``solver.compile = true`` and ``solver.rhs = "fused"``.
"""

from .build import (WEIGHT_MODES, FusedUnsupported, build_fused_rhs, fused_defines, fused_flags,
                    fused_functions, fused_refusal)

__all__ = ["WEIGHT_MODES", "FusedUnsupported", "build_fused_rhs", "fused_defines", "fused_flags",
           "fused_functions", "fused_refusal"]

"""What :func:`formlearn_sym.simulate.simulate` calls for ``solver.method = "lowrank"``."""

from __future__ import annotations

import dataclasses
import warnings

from ..compile import compiler_available
from ..network import Network
from .integrator import LowRankIntegrator, lowrank_integrator

__all__ = ["lowrank_hook"]


def lowrank_hook(network: Network, grid, so):
    """(settings, integrator, CompileInfo) for a simulation with method ``lowrank``.

    Without a C compiler the method cannot run: the settings come back as CVODES Adams
    on CasADi's virtual machine (the faster VM method, docs/speed.md), with a warning,
    and the integrator as None, so the caller builds its CVODES integrator.
    """
    if not compiler_available():
        warnings.warn("solver.method = \"lowrank\" needs a C compiler ($CC or gcc), none "
                      "found; using CVODES Adams on CasADi's virtual machine",
                      RuntimeWarning, stacklevel=3)
        return dataclasses.replace(so, method="adams", compile=False), None, None
    integ: LowRankIntegrator = lowrank_integrator(network, grid, so)
    return so, integ, integ.library.info

"""The network's right-hand side as one compiled library: the ``compiled`` backend.

The MX graph of the network is generated as it is composed and built with gcc into the
compile cache of :mod:`formlearn_sym.solver.compile`, with its forward derivative and the
Newton-matrix Jacobian of :mod:`formlearn_sym.solver.newton` as ``casadi.external`` symbols
(:func:`compile_network_rhs`). The fused alternative (``solver.rhs = "fused"``) is
:mod:`formlearn_sym.solver.fused`.
"""

from __future__ import annotations

import os
import time
from pathlib import Path
from typing import Sequence

import casadi as ca

from .compile import (DEFAULT_FLAGS, CompileInfo, _distrusted, _load, fast_key, index_put,
                      indexed_library)
from .libverify import library_holds
from .newton import NewtonJacobian

__all__ = ["compile_network_rhs"]


def compile_network_rhs(network, flags: Sequence[str] = DEFAULT_FLAGS,
                        directory: Path | None = None,
                        jacobian=None) -> tuple[ca.Function, CompileInfo]:
    """The whole network right-hand side as one compiled ``casadi.external``, cached on disk.

    The MX graph of :func:`~formlearn_sym.network.assembly.build_network` is generated as it is
    composed: the per-agent SX kernels become small C functions and the ``map`` calls
    loops over them, so the C stays small (about 250 kB with its derivative) and gcc
    -O2 builds it in seconds, unlike one expanded SX function (see docs/speed.md).
    The library holds three symbols that ``casadi.external`` picks up by name:

    ``network_rhs(x, p) -> x_dot``
        The right-hand side (``network_rhs(x, p, t)`` for a time-dependent network).
    ``fwd1_network_rhs``
        Its exact forward derivative (AD), so the external can be differentiated
        (directional derivatives, Krylov solvers).
    ``jac_network_rhs``
        **The Newton-matrix Jacobian, not the exact one**: :func:`formlearn_sym.solver.newton.
        newton_jacobian` (exact observer and lower-layer blocks, weights only through
        −Γσ). CVODES BDF factorizes it (sparse LU, ~10 k nonzeros); Adams with
        functional iteration never evaluates it. Without a ``jac_`` symbol
        ``casadi.external`` would declare a dense 7,926² Jacobian and CVODES' set-up
        would never end. Do not use this Function where the exact Jacobian is needed.

    The cache key is the SHA-256 of the generated C (which contains every constant of
    the scenario), the compiler command and CasADi's version: a second run with the
    same scenario structure and parameters loads the library without compiling.

    Parameters
    ----------
    network : Network
    flags : sequence of str
    directory : Path, optional
        Cache folder (default :func:`~formlearn_sym.solver.compile.cache_dir`).
    jacobian : NewtonJacobian, optional
        The network's Newton Jacobian, if one is already built (its pieces are reused).

    Returns
    -------
    casadi.Function, CompileInfo

    Raises
    ------
    CompileError
        See :func:`~formlearn_sym.solver.compile.compile_functions`.
    """
    nj = jacobian if jacobian is not None else NewtonJacobian(network)
    x = ca.MX.sym("x", network.layout.size)
    p = ca.MX.sym("p", network.n_params)
    # a time-dependent network (network.time_input) keeps its third input t
    ins, names = ([x, p, ca.MX.sym("t")], ["x", "p", "t"]) if getattr(network, "time_input", False) \
        else ([x, p], ["x", "p"])
    rhs = ca.Function("network_rhs", ins, [network.rhs(*ins)], names, ["x_dot"])
    name = f"{network.mode}_rhs"  # the structure names a library, not the scenario
    # the index key: the right-hand side's graph, the Jacobian's class (its code is in
    # package_digest), the compiler: a warm run loads the library without deriving the
    # Newton matrix or generating 1.5 MB of C (0.9 s CPU on `scaled`)
    t0 = time.perf_counter()
    cc = os.environ.get("CC", "gcc")
    key = fast_key([rhs], "network_rhs+fwd1+jac", f"{type(nj).__module__}.{type(nj).__qualname__}",
                   name, cc, *flags)
    hit = indexed_library(key, directory)
    if hit is not None:
        # the Newton matrix is not derived on this path (that is what the index saves): its
        # symbol and the right-hand side's values vouch for the library
        if library_holds(hit[0], [rhs], symbols=("fwd1_network_rhs", "jac_network_rhs")):
            try:
                f = ca.external("network_rhs", str(hit[0]))
                return f, CompileInfo(hit[0], True, time.perf_counter() - t0, 0.0, hit[1],
                                      ["network_rhs"])
            except RuntimeError:
                pass  # the full path below rebuilds it (with its warning)
        else:
            _distrusted(hit[0], name)
    loaded, info = _load([rhs, rhs.forward(1), nj.external()], name, flags, directory,
                         ["network_rhs"], index_key="")
    index_put("lib", key, f"{info.library.name} {info.source_bytes}", directory)
    return loaded["network_rhs"], info

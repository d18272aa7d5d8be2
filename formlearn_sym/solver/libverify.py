"""Whether a cached library holds what it is trusted for (:func:`library_holds`).

An index entry of :mod:`formlearn_sym.solver.compile` names a library by file name, with a
checksum anyone can recompute: an edited, stale or crafted entry can name another cached
library (another scenario's right-hand side, the lowrank loop instead of its kernels).
Loading that one would integrate the wrong function or end a run on an undefined symbol, so
a library found through the index is compared with the Functions it must hold first.
"""

from __future__ import annotations

from pathlib import Path
from typing import Sequence

import casadi as ca

__all__ = ["library_holds"]


def library_holds(lib: Path, functions: Sequence[ca.Function] = (),
                  same_as: dict[str, ca.Function] | None = None,
                  symbols: Sequence[str] = ()) -> bool:
    """Whether the library ``lib`` holds what it is trusted for.

    Each Function of ``functions`` (and each symbol of ``same_as``, compared with the
    Function it maps to) must load with ``casadi.external`` under its name, with the same
    inputs and outputs (sparsity) and the same values at a seeded point (relative 1e-6:
    compiled C and CasADi's virtual machine differ by round-off, another scenario's
    constants by far more); each name of ``symbols`` must be defined. An index entry, whose
    checksum anyone can recompute, may name another cached library: loading that one would
    end the run on an undefined symbol or, worse, integrate another scenario.
    """
    import ctypes

    import numpy as np

    try:
        handle = ctypes.CDLL(str(lib))
        for name in symbols:
            getattr(handle, name)
    except (OSError, AttributeError):
        return False
    pairs = [(f.name(), f) for f in functions] + list((same_as or {}).items())
    rng = np.random.default_rng(20240611)
    for name, ref in pairs:
        try:
            ext = ca.external(name, str(lib))
        except RuntimeError:
            return False
        if (ext.n_in(), ext.n_out()) != (ref.n_in(), ref.n_out()) or not all(
                ext.sparsity_in(i) == ref.sparsity_in(i) for i in range(ref.n_in())) or not all(
                ext.sparsity_out(i) == ref.sparsity_out(i) for i in range(ref.n_out())):
            return False
        args = [ca.DM(ref.sparsity_in(i), rng.uniform(-0.5, 0.5, ref.nnz_in(i)))
                for i in range(ref.n_in())]
        with np.errstate(all="ignore"):
            try:
                got, want = ext.call(args), ref.call(args)
            except RuntimeError:
                return False
            for a, b in zip(got, want):
                a, b = np.asarray(a.nonzeros(), float), np.asarray(b.nonzeros(), float)
                scale = max(1.0, float(np.max(np.abs(b[np.isfinite(b)]), initial=0.0)))
                if not np.allclose(a, b, rtol=1e-6, atol=1e-9 * scale, equal_nan=True):
                    return False
    return True

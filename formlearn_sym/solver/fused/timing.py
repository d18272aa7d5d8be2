"""Seconds per call of a compiled right-hand side outside CVODES (benchmarks, docs).

:func:`time_rhs` calls a function of a shared library in CasADi's external C API from a
small C loop (``timing.c``), so neither Python nor CasADi's call machinery is in the
figure: the fused right-hand side and the compiled graph
(:func:`formlearn_sym.solver.compiled_rhs.compile_network_rhs`) are timed on the same footing.
"""

from __future__ import annotations

import ctypes
from pathlib import Path

import numpy as np

from ..compile import build_c_source
from ..lowrank.build import native_flags

__all__ = ["time_rhs", "compare"]

_SOURCE = Path(__file__).with_name("timing.c")
_LOOP: ctypes.CDLL | None = None


def _loop() -> ctypes.CDLL:
    global _LOOP
    if _LOOP is None:
        info = build_c_source(_SOURCE, "fused_timing", native_flags(), None)
        lib = ctypes.CDLL(str(info.library))
        lib.fu_time.restype = ctypes.c_double
        lib.fu_time.argtypes = [ctypes.c_void_p] * 5 + [ctypes.c_long, ctypes.c_int]
        _LOOP = lib
    return _LOOP


def time_rhs(library: str | Path, symbol: str, x: np.ndarray, p: np.ndarray, n: int = 2000,
             cpu: bool = True) -> tuple[float, np.ndarray]:
    """Seconds per call of ``symbol(x, p) -> x_dot`` of ``library``, and the x_dot computed.

    Parameters
    ----------
    library : path
        A shared library exporting ``symbol`` and ``symbol_work`` (CasADi's C API).
    symbol : str
        ``fused_rhs`` or ``network_rhs``.
    x, p : ndarray
        State and parameters (p may be empty).
    n : int
        Calls (after one untimed call).
    cpu : bool
        CPU time of the process (default; insensitive to other processes' load) or wall.
    """
    lib = ctypes.CDLL(str(library))
    f = ctypes.cast(getattr(lib, symbol), ctypes.c_void_p).value
    w = ctypes.cast(getattr(lib, symbol + "_work"), ctypes.c_void_p).value
    x = np.ascontiguousarray(x, float)
    p = np.ascontiguousarray(p, float).reshape(-1)
    pp = p if p.size else np.zeros(1)
    out = np.empty_like(x)
    loop = _loop()
    args = (f, w, x.ctypes.data, pp.ctypes.data, out.ctypes.data)
    if loop.fu_time(*args, 1, int(cpu)) < 0:
        raise RuntimeError(f"{symbol} of {library} failed")
    dt = loop.fu_time(*args, int(n), int(cpu))
    if dt < 0:
        raise RuntimeError(f"{symbol} of {library} failed")
    return dt, out


def compare(preset: str = "scaled", t_state: float = 5.0, n: int = 5000,
            repeats: int = 5) -> dict:
    """CPU µs per call of the fused right-hand side and of the compiled graph, outside CVODES.

    Both at the state the compiled ``bdf`` run reaches at ``t_state`` s (learning
    network of ``preset``), ``n`` calls per timing, the median of ``repeats``; also the
    largest difference of the two derivatives relative to the largest entry.
    """
    import dataclasses
    import os
    import statistics

    from ..compiled_rhs import compile_network_rhs
    from ...network.assembly import build_network
    from ...scenario import load_preset
    from ..engine import simulate
    from .build import build_fused_rhs

    sc = load_preset(preset)
    net = build_network(sc, "learning")
    _, finfo = build_fused_rhs(net)
    _, ginfo = compile_network_rhs(net)
    x = simulate(net, t_state, settings=dataclasses.replace(sc.solver, method="bdf",
                                                           compile=True)).final_state
    p = net.params()
    tf, tg = [], []
    for _ in range(repeats):
        dt, of = time_rhs(finfo.library, "fused_rhs", x, p, n)
        tf.append(dt)
        dt, og = time_rhs(ginfo.library, "network_rhs", x, p, n)
        tg.append(dt)
    return {"fused_cpu_us": 1e6 * statistics.median(tf), "graph_cpu_us": 1e6 * statistics.median(tg),
            "fused_all_us": [1e6 * v for v in tf], "graph_all_us": [1e6 * v for v in tg],
            "max_rel_diff": float(np.max(np.abs(of - og)) / np.max(np.abs(og))),
            "load": os.getloadavg()}


if __name__ == "__main__":
    import json
    import sys

    print(json.dumps(compare(*(sys.argv[1:2] or ["scaled"])), indent=1))

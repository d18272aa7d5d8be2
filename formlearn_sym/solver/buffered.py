"""Zero-copy calls of a casadi.Function through its buffer (no DM conversion).

``Function.__call__`` converts every argument and result to DM; for the 7,926 × 200 state
block of a chunk that costs more than integrating it. :class:`BufferedCall` binds NumPy
arrays to the function's buffer instead.
"""

from __future__ import annotations

from typing import Any

import casadi as ca
import numpy as np

__all__ = ["BufferedCall"]


class BufferedCall:
    """Zero-copy numeric evaluation of a casadi.Function on numpy arrays.

    ``Function.__call__`` converts every argument and result to a DM element by element:
    for one 20 s chunk of the learning network (7,926 × 200 samples) that costs more
    than integrating it (docs/speed.md). ``Function.buffer`` reads and writes numpy
    memory directly. Arguments are taken column-major (CasADi's order); results are
    fresh arrays of the output shapes, so they can be kept.
    """

    def __init__(self, f: ca.Function):
        self.f = f
        self.buf, self._eval = f.buffer()
        self.shapes_in = [f.size_in(i) for i in range(f.n_in())]
        self.shapes_out = [f.size_out(i) for i in range(f.n_out())]
        # looked up once: a SWIG call per name and call is most of a small function's cost
        self._index = {f.name_in(i): i for i in range(f.n_in())}
        self._names_out = [f.name_out(j) for j in range(f.n_out())]
        self._cumulative: dict[str, float] = {}
        self._given: frozenset[str] | None = None

    def stats(self) -> dict[str, Any]:
        """Statistics of the last call ({} if CasADi has none).

        The buffer's memory keeps its timers and call counters (``t_wall_*``,
        ``t_proc_*``, ``n_call_*``) running across calls, while the solver counters
        (``nsteps``, …) are per call; the running ones are returned as differences.
        """
        try:
            st = dict(self.buf.stats())
        except RuntimeError:
            return {}
        for k, v in list(st.items()):
            if k.startswith(("t_wall_", "t_proc_", "n_call_")) and isinstance(v, (int, float)):
                st[k] = v - self._cumulative.get(k, 0)
                self._cumulative[k] = v
        return st

    def __call__(self, **kwargs: np.ndarray) -> dict[str, np.ndarray]:
        # the buffer keeps the pointers of earlier calls: an input given before must be
        # given again, or CasADi would read freed memory
        given = frozenset(kwargs)
        if self._given is not None and given != self._given:
            raise ValueError(f"{self.f.name()}: buffered calls must pass the same inputs "
                             f"every time ({sorted(self._given)}), got {sorted(given)}")
        self._given = given
        keep = []
        for name, val in kwargs.items():
            i = self._index.get(name)
            if i is None:
                i = self.f.index_in(name)  # CasADi's error naming the inputs
            r, c = self.shapes_in[i]
            a = np.asarray(val, float).reshape(r, c, order="F")
            a = np.ascontiguousarray(a.T)  # row-major (c, r) is column-major (r, c)
            keep.append(a)
            self.buf.set_arg(i, memoryview(a))
        outs = {}
        for j, (r, c) in enumerate(self.shapes_out):
            o = np.empty((c, r))
            keep.append(o)
            self.buf.set_res(j, memoryview(o))
            outs[self._names_out[j]] = o
        self._eval()
        return {k: v.T for k, v in outs.items()}

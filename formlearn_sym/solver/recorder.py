"""The recorder of a run: integrator samples reduced to the signals a user looks at.

Weights are not stored at every sample (7,680 numbers each): the recorder keeps their
per-agent, per-output norms at every sample, their mean over every complete leader
period, and their mean over the averaging window of eq. (24), all computed exactly
for the piecewise-linear interpolant of the samples. Period means are streamed: a
period's accumulator exists from its first sample to its last, so the memory does not
grow with the number of periods beyond the finished means themselves.
"""

from __future__ import annotations

import contextlib
import ctypes
import glob
import os

import numpy as np

from ..network.layout import AGENT_BLOCK, unpack_weights
from ..network.assembly import Network

__all__ = ["SIGNALS", "Window", "Recorder", "one_blas_thread"]

#: Per-agent 3-vector signals of a result, shape (n_samples, N, 3) each.
SIGNALS = ("eta", "nu", "tau", "z1", "z2", "WS", "F", "eta_ref")
_STORED = ("time", *SIGNALS, "chi_hat", "A_hat_error", "chi0", "weight_norms")
_OUTPUTS = ("tau", "z1", "z2", "WS", "F", "eta_ref")


_BLAS_LOCAL: list = []  # the thread-local setters of the OpenBLAS libraries, found once


def _blas_local_setters() -> list:
    """``openblas_set_num_threads_local`` of every OpenBLAS NumPy and SciPy ship (each wheel
    bundles its own: SciPy's serves its LAPACK, e.g. the matrix exponentials of the
    propagating hold), or an empty list."""
    if not _BLAS_LOCAL:
        fns = []
        site = os.path.dirname(os.path.dirname(np.__file__))
        for folder in ("numpy.libs", "scipy.libs", os.path.join("numpy", ".dylibs")):
            for lib in sorted(glob.glob(os.path.join(site, folder, "*openblas*"))):
                try:
                    fn = getattr(ctypes.CDLL(lib), "openblas_set_num_threads_local")
                except (OSError, AttributeError):
                    continue
                fn.restype, fn.argtypes = ctypes.c_int, [ctypes.c_int]
                fns.append(fn)
        _BLAS_LOCAL.append(fns)
    return _BLAS_LOCAL[0]


@contextlib.contextmanager
def one_blas_thread():
    """NumPy's and SciPy's BLAS on the calling thread only, for this thread, while inside.

    A recorder's matrix–vector products are small (7,680 × 200); OpenBLAS would wake its
    thread pool for them, and the pool then spins for a while after every call: measured
    on 2 cores, 1000 s of ``scaled`` with the ``lowrank`` method took 7.0 s of CPU instead
    of 4.3 s, the C loop itself slowed down 1.6× by the spinning threads
    (docs/speed.md). The results are the same bits (OpenBLAS splits gemv by rows).
    Uses OpenBLAS' thread-local setting, so other threads are not affected; without
    NumPy's OpenBLAS it does nothing.
    """
    setters = _blas_local_setters()
    previous = [s(1) for s in setters]
    try:
        yield
    finally:
        for s, n in zip(setters, previous):
            s(n)


class Window:
    """Exact ∫ of the piecewise-linear interpolant of sampled vectors over [a, b]."""

    def __init__(self, a: float, b: float, size: int):
        self.a, self.b = a, b
        self.acc = np.zeros(size)

    def add(self, t: np.ndarray, first: np.ndarray, X: np.ndarray) -> None:
        """t (m+1,): sample times; ``first`` (size,): the sample at t[0] (the previous
        chunk's last); X (size, m): the samples at t[1:]."""
        t0, t1 = t[:-1], t[1:]
        lo = np.clip(t0, self.a, self.b)
        hi = np.clip(t1, self.a, self.b)
        length = hi - lo
        if not np.any(length > 0):
            return
        theta = ((lo + hi) / 2 - t0) / (t1 - t0)
        c = np.zeros(t.size)
        c[:-1] += length * (1 - theta)
        c[1:] += length * theta
        with one_blas_thread():
            self.acc += first * c[0] + X @ c[1:]

    def mean(self) -> np.ndarray:
        return self.acc / (self.b - self.a)


#: Samples per block of :func:`_weight_norms` (16 × 7,680 weights = 1 MB, in cache).
_NORM_BLOCK = 16


def _weight_norms(W: np.ndarray, N: int, nn: int) -> np.ndarray:
    """‖Ŵ_k,i‖ per sample, agent and output: (m, N, 3) from the (m, N·3·nn) weight rows.

    The same sums as ``np.linalg.norm(W.reshape(m, N, 3, nn), axis=3)`` (squares, then
    NumPy's pairwise sum along the neurons, then the square root: equal to the last
    bit), a block of samples at a time, so the squares never leave the cache.
    """
    m = W.shape[0]
    Wr = W.reshape(m, N, 3, nn)
    out = np.empty((m, N, 3))
    sq = np.empty((min(_NORM_BLOCK, m), N, 3, nn))
    for i in range(0, m, _NORM_BLOCK):
        blk = Wr[i: i + _NORM_BLOCK]
        q = sq[: blk.shape[0]]
        np.multiply(blk, blk, out=q)
        np.sqrt(np.add.reduce(q, axis=3), out=out[i: i + _NORM_BLOCK])
    return out


def _held_rows(network: Network) -> tuple[str, np.ndarray] | None:
    """Where each sampled link's held χ̂ (6) is: the propagating hold's states in x, else the
    held message in p (its first 6 entries); None without sampled links."""
    links = network.links
    if links is None or not links.sampled:
        return None
    if links.hold == "propagate":
        start, step, src = network.layout.hold.start, 12, "x"
    else:
        start, step, src = network.param_layout.slice("held").start, 48, "p"
    return src, np.concatenate([np.arange(start + step * k, start + step * k + 6)
                                for k in range(len(links.sampled))])


class Recorder:
    """Collects the samples of one run, chunk by chunk.

    Parameters
    ----------
    network : Network
    duration : float
        The run's length (periods beyond it are never opened).
    window : (t_a, t_b), optional
        Averaging window of eq. (24) (learning mode only).
    """

    def __init__(self, network: Network, duration: float, window: tuple[float, float] | None):
        sc, lay = network.scenario, network.layout
        self.layout = lay
        self.N, self.nn = sc.n_agents, sc.lattice.size
        self.A0 = np.asarray(sc.leader.A0, float).ravel(order="F")  # vec column-major
        self.store: dict[str, list] = {k: [] for k in _STORED}
        self.period = sc.leader.period
        self.n_periods = int(np.floor(duration / self.period + 1e-9)) if lay.with_weights else 0
        self.window = Window(*window, lay.n_weights) if (window is not None and lay.with_weights) \
            else None
        self._open: list[Window] = []  # periods with samples so far, not finished
        self._next_period = 0
        self._means: list[np.ndarray] = []
        self.t_last = 0.0
        self._w_last: np.ndarray | None = None
        self._held = _held_rows(network)
        if self._held is not None:
            self.store["held"] = []

    def record(self, ts: np.ndarray, X: np.ndarray, outs: dict,
               p: np.ndarray | None = None) -> None:
        """Samples at times ts (m,): states X (n, m, column-major) and the mapped outputs;
        ``p`` the parameters (per sample (n_p, m), or one (n_p,)): with sampled links the
        held estimates are recorded from them (or from the propagating hold's states)."""
        # X.T is C-contiguous; the stored pieces are copies, so a chunk's full state
        # buffer (weights included) is freed after the chunk
        lay, N, st = self.layout, self.N, self.store
        m = ts.size
        XT = X.T
        agents = XT[:, lay.n_weights: lay.agents_stop].reshape(m, N, AGENT_BLOCK)
        st["time"].append(ts)
        st["eta"].append(agents[:, :, 0:3].copy())
        st["nu"].append(agents[:, :, 3:6].copy())
        st["chi_hat"].append(agents[:, :, 6:12].copy())
        st["A_hat_error"].append(np.linalg.norm(agents[:, :, 12:48] - self.A0[None, None, :], axis=2))
        st["chi0"].append(XT[:, lay.leader].copy())
        for name in _OUTPUTS:
            # map concatenates the 3×N blocks of the samples horizontally
            v = np.asarray(outs[name]).reshape(3, N, m, order="F")
            st[name].append(v.transpose(2, 1, 0).copy())
        if lay.with_weights:
            st["weight_norms"].append(_weight_norms(XT[:, : lay.n_weights], N, self.nn))
        else:
            st["weight_norms"].append(np.zeros((m, N, 3)))
        if self._held is not None:
            src, rows = self._held
            A = X if src == "x" else np.asarray(p, float)
            A = A if A.ndim == 2 else np.repeat(A[:, None], m, axis=1)
            st["held"].append(A[rows, :].T.reshape(m, -1, 6).copy())
        self._weights(ts, X)

    def _weights(self, ts: np.ndarray, X: np.ndarray) -> None:
        """Add the samples to the open periods and the window; finish the periods that ended."""
        if not self.layout.with_weights:
            self.t_last = float(ts[-1])
            return
        Xw = X[: self.layout.n_weights]
        if self._w_last is None:  # the t = 0 sample: the start of every interval
            self._w_last = Xw[:, -1].copy()
            self.t_last = float(ts[-1])
            return
        while self._next_period < self.n_periods and self._next_period * self.period < ts[-1]:
            k = self._next_period
            self._open.append(Window(k * self.period, (k + 1) * self.period, Xw.shape[0]))
            self._next_period += 1
        tt = np.concatenate([[self.t_last], ts])
        for b in self._open:
            if b.b > self.t_last and b.a < ts[-1]:
                b.add(tt, self._w_last, Xw)
        if self.window is not None:
            self.window.add(tt, self._w_last, Xw)
        self._w_last = Xw[:, -1].copy()
        self.t_last = float(ts[-1])
        self._finish_periods(self.t_last)

    def _finish_periods(self, t_end: float) -> None:
        while self._open and self._open[0].b <= t_end:
            self._means.append(self._open.pop(0).mean())

    def trim(self) -> None:
        """Drop a sample recorded half-way (an interrupt inside :meth:`record`)."""
        n = min(len(v) for v in self.store.values())
        for v in self.store.values():
            del v[n:]

    def arrays(self, window_complete: bool) -> dict[str, np.ndarray | None]:
        """The joined signals, ``period_mean_weights`` and ``window_mean_weights``.

        A period counts as complete when the samples reach its end (to 1e-6 s); the
        window mean is returned only if ``window_complete``.
        """
        # a period ending within round-off of the last sample is complete
        while self._open and self._open[0].b <= self.t_last + 1e-6:
            self._means.append(self._open.pop(0).mean())
        out = {k: np.concatenate(v, axis=0) for k, v in self.store.items()}
        N, nn = self.N, self.nn
        out["period_mean_weights"] = np.array([unpack_weights(m, N, nn) for m in self._means]) \
            if self._means else np.zeros((0, N, nn, 3))
        out["window_mean_weights"] = unpack_weights(self.window.mean(), N, nn) \
            if (self.window is not None and window_complete) else None
        return out

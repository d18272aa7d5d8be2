"""The low-rank DP5(4) integrator: one C context, any output grid.

:meth:`LowRankIntegrator.run` integrates one segment (``x0``, its parameters ``p``, the
output grid relative to the segment's start) and returns the state at every point of the
grid as an (n_states, n_out) column-major array; :meth:`stats` gives the counters of the
last call. Built with a fixed grid it also behaves like the buffered ``casadi.integrator``
of the integrator registry (``integ(x0=..., p=...)`` returns ``{"xf": X}``). The
integration itself runs in C (:mod:`.build`); see the module docstring of
:mod:`formlearn_sym.solver.lowrank` for the method.
"""

from __future__ import annotations

import ctypes
import time
import weakref
from dataclasses import dataclass
from typing import Any

import numpy as np

from ...network.assembly import Network
from .build import LowRankLibrary, build_lowrank

__all__ = ["LowRankIntegrator", "LowRankSettings", "lowrank_integrator", "lowrank_factory", "loop_seconds",
           "WEIGHT_MODES"]

#: How each network mode's weights enter the loop (see lowrank.c).
WEIGHT_MODES = {"learning": 1, "experience": 2, "oracle": 0}


@dataclass(frozen=True)
class LowRankSettings:
    """Settings of the low-rank DP5(4) integrator.

    Attributes
    ----------
    rtol, atol : float
        Tolerances of the error test, over every state including the weights
        (default 1e-6, 1e-8, the shipped presets' values).
    min_step : float
        A step below this fails the call (default 1e-9 s).
    max_num_steps : int
        Step attempts allowed between two output points, like CVODES' limit
        (default 100000).
    fixed_step : float
        > 0: fixed steps of this size, no error control (tests, studies); default 0.
    first_step : float
        > 0: the first step of every call; default 0 (the standard starting-step
        estimate, which costs one extra evaluation).
    """

    rtol: float = 1e-6
    atol: float = 1e-8
    min_step: float = 1e-9
    max_num_steps: int = 100000
    fixed_step: float = 0.0
    first_step: float = 0.0

    @classmethod
    def from_solver(cls, so) -> "LowRankSettings":
        """From a :class:`~formlearn_sym.scenario.SolverSettings`."""
        return cls(rtol=so.rtol, atol=so.atol, min_step=so.min_step,
                   max_num_steps=int(so.max_num_steps))


_FAILURES = {1: "non-finite state", 2: "step below solver.min_step", 3: "too many steps",
             4: "kernel failure"}


def _ptr(a: np.ndarray) -> ctypes.c_void_p:
    return ctypes.c_void_p(a.ctypes.data)


class LowRankIntegrator:
    """DP5(4) with low-rank weight stages over one output grid.

    Parameters
    ----------
    network : Network
        Learning (weights as states), experience (W̄ as p) or oracle network.
    library : LowRankLibrary
        From :func:`~formlearn_sym.solver.lowrank.build.build_lowrank` for this network.
    grid : (n_out,) array or None
        Output times relative to the start of a call, increasing, > 0; the last one is
        where a call ends (for ``integ(x0=, p=)``; :meth:`run` takes its own).
    settings : LowRankSettings or SolverSettings
    """

    def __init__(self, network: Network, library: LowRankLibrary, grid: np.ndarray,
                 settings) -> None:
        if not isinstance(settings, LowRankSettings):
            settings = LowRankSettings.from_solver(settings)
        self.settings = settings
        self.library = library
        self.grid = None if grid is None else _checked_grid(grid)
        lay, sc = network.layout, network.scenario
        self.n = lay.size
        self.n_params = network.n_params
        # p left out: the network's own numbers at t = 0 (W̄ has no default)
        self._p_default = None if network.mode == "experience" else network.params()
        # what the C context needs, so the integrator keeps no reference to the network
        # (the backend that caches it lives as long as the network)
        self._create_args = (sc.n_agents, *sc.lattice.nodes, lay.size - lay.n_weights,
                             WEIGHT_MODES[network.mode], float(sc.gains.Gamma),
                             float(sc.gains.sigma))
        s = settings
        # Γ, σ are numbers of p: read from it at every call, like every other number
        pl = network.param_layout
        self._adapt = pl.slice("adapt")
        self._opts = np.array([s.rtol, s.atol, s.min_step, float(s.max_num_steps),
                               s.fixed_step, s.first_step, 0.0, 0.0, float(pl.n_weights)])
        self._stats = np.zeros(7)
        #: seconds spent inside the C loop, summed over all calls (benchmarks)
        self.total_wall_s = 0.0
        _LIVE.add(self)
        self._ctx = None
        self._context()

    def _context(self):
        """The C context (created on first use, so a pickled copy rebuilds its own)."""
        if self._ctx:
            return self._ctx
        lib = self.library
        self._ctx = lib.loop.lr_create(
            *self._create_args,
            lib.address("lr_axes"), lib.address("lr_axes_work"),
            lib.address("lr_rest"), lib.address("lr_rest_work"))
        if not self._ctx:
            raise RuntimeError("lowrank: lr_create failed (out of memory, a kernel work query, "
                               "or a loop built for another lattice)")
        self._msg = ctypes.create_string_buffer(512)
        return self._ctx

    def __getstate__(self):
        # the C context is process memory: a copy builds its own on first use
        return {k: v for k, v in self.__dict__.items() if k not in ("_ctx", "_msg")}

    def __setstate__(self, state):
        self.__dict__.update(state)
        self._ctx = None
        _LIVE.add(self)

    def __del__(self):
        ctx = getattr(self, "_ctx", None)
        if ctx:
            self.library.loop.lr_free(ctx)
            self._ctx = None

    def _inputs(self, x0, p) -> tuple[np.ndarray, np.ndarray]:
        x = np.ascontiguousarray(np.asarray(x0, float).ravel())
        if x.size != self.n:
            raise ValueError(f"x0 has {x.size} values, the network {self.n} states")
        if p is None:
            if self._p_default is None:
                raise ValueError("p (with W̄) is required in experience mode")
            p = self._p_default
        pp = np.ascontiguousarray(np.asarray(p, float).ravel())
        if pp.size != self.n_params:
            raise ValueError(f"p has {pp.size} values, the network {self.n_params} parameters")
        return x, pp if pp.size else np.zeros(1)

    def __call__(self, x0, p=None) -> dict[str, np.ndarray]:
        """Integrate from ``x0`` over the grid given at construction; ``{"xf": X}``."""
        if self.grid is None:
            raise ValueError("this integrator has no grid of its own: call run(x0, p, grid)")
        return {"xf": self.run(x0, p, self.grid)}

    def run(self, x0, p, grid: np.ndarray, first_step: float = 0.0,
            ends: np.ndarray | None = None, out: np.ndarray | None = None) -> np.ndarray:
        """Integrate from ``x0`` with parameters ``p`` over ``grid`` (relative to the start).

        Parameters
        ----------
        x0 : (n,) array
        p : (n_params,) array, or (n_params, n_seg) with ``ends``
            The parameters, or those of each segment.
        grid : (n_out,) array
            Increasing output times > 0; the last one is where the call ends.
        first_step : float
            > 0: the first step (a segment that continues the last one); 0: the settings'.
        ends : (n_seg,) array, optional
            Where each segment of ``p`` ends (increasing, the last one ``grid[-1]``): the
            loop lands on each end, takes the next column of ``p`` and goes on with its step
            size (held inputs that change at known times, in one call).
        out : (n, n_out) float array, column-major contiguous, optional
            Where to write the result (returned); default a new array.

        Returns
        -------
        (n, n_out) array, column-major

        Raises
        ------
        RuntimeError
            Non-finite state, step below ``min_step``, too many steps, with the time.
        """
        g = _checked_grid(grid)
        P = None if p is None else np.asarray(p, float)
        if P is not None and P.ndim == 2:
            x, _ = self._inputs(x0, P[:, 0])
            P = np.asfortranarray(P)
            e = np.ascontiguousarray(ends, float)
            if e.shape != (P.shape[1],) or np.any(np.diff(e) <= 0) or abs(e[-1] - g[-1]) > 1e-12 * (1 + g[-1]):
                raise ValueError("ends must be increasing, one per column of p, the last the grid's end")
        else:
            x, P = self._inputs(x0, P)
            e = g[-1:].copy()
        return self._call(x, P, e, g, first_step, _out_block(out, self.n, g.size))

    def run_segments(self, x0: np.ndarray, P: np.ndarray, ends: np.ndarray, grid: np.ndarray,
                     first_step: float = 0.0, out: np.ndarray | None = None) -> np.ndarray:
        """:meth:`run` for the arrays the engine builds, with cheaper checks (a batch of a
        run with a lossy link lasts about a second of simulated time: the checks of
        :meth:`run` cost a tenth of what its loop does).

        ``x0`` (n,) and ``ends``, ``grid`` contiguous float64, both increasing, ``ends``
        ending at ``grid[-1]``; ``P`` (n_params, len(ends)) column-major float64; ``out``
        as in :meth:`run`. Anything else goes through :meth:`run` (and its errors).
        """
        if not (isinstance(x0, np.ndarray) and isinstance(P, np.ndarray)
                and isinstance(ends, np.ndarray) and isinstance(grid, np.ndarray)
                and x0.dtype == np.float64 and x0.shape == (self.n,) and x0.flags.c_contiguous
                and P.dtype == np.float64 and P.ndim == 2 and P.shape == (self.n_params, ends.size)
                and P.flags.f_contiguous and ends.dtype == np.float64 and ends.ndim == 1
                and ends.flags.c_contiguous and grid.dtype == np.float64 and grid.ndim == 1
                and grid.flags.c_contiguous and grid.size and ends.size and grid[0] > 0
                and abs(ends[-1] - grid[-1]) <= 1e-12 * (1 + grid[-1])
                and (grid[1:] > grid[:-1]).all() and (ends[1:] > ends[:-1]).all()):
            return self.run(x0, P if P.shape[1] > 1 else P[:, 0], grid, first_step,
                            ends if P.shape[1] > 1 else None, out)
        X = _out_block(out, self.n, grid.size)
        if P.shape[1] == 1:  # one segment: it ends where the grid does
            return self._call(x0, P[:, 0], grid[-1:], grid, first_step, X)
        return self._call(x0, P, ends, grid, first_step, X)

    def _call(self, x, P, e, g, first_step: float, X: np.ndarray) -> np.ndarray:
        opts = self._opts
        opts[6:8] = P[self._adapt] if P.ndim == 1 else P[self._adapt, 0]
        opts[5] = first_step if first_step > 0 else self.settings.first_step
        t0 = time.perf_counter()
        rc = self.library.loop.lr_run(self._context(), x.ctypes.data, P.ctypes.data, P.shape[0],
                                      e.size, e.ctypes.data, g.ctypes.data, g.size, X.ctypes.data,
                                      opts.ctypes.data, self._stats.ctypes.data, self._msg,
                                      len(self._msg))
        self.total_wall_s += time.perf_counter() - t0
        if rc:
            raise RuntimeError(f"{self._msg.value.decode()} [{_FAILURES.get(rc, rc)}]")
        return X

    def stats(self) -> dict[str, Any]:
        """Counters of the last call: ``nsteps`` (accepted), ``nfevals`` (evaluations of the
        non-weight right-hand side, one per stage), ``netfails`` (rejected steps), plus
        ``h_last``, ``tcur`` and ``err_last``."""
        st = self._stats
        return {"nsteps": int(st[0]), "nfevals": int(st[1]), "netfails": int(st[2]),
                "h_last": float(st[3]), "tcur": float(st[4]), "err_last": float(st[5]),
                "h_free": float(st[6])}

    def step(self, x0, h: float, p=None) -> tuple[np.ndarray, float]:
        """One uncontrolled DP5 step of size ``h``: (x1, error norm). For tests."""
        x, pp = self._inputs(x0, p)
        Gamma, sigma = pp[self._adapt]
        self.library.loop.lr_set(self._context(), float(Gamma), float(sigma), int(self._opts[8]))
        x1 = np.empty(self.n)
        err = np.zeros(1)
        rc = self.library.loop.lr_step(self._context(), _ptr(x), _ptr(pp), float(h),
                                       self.settings.rtol, self.settings.atol, _ptr(x1), _ptr(err))
        if rc:
            raise RuntimeError(f"lowrank: step failed ({_FAILURES.get(rc, rc)})")
        return x1, float(err[0])

    def dense(self, h: float, theta: float) -> np.ndarray:
        """The continuous extension of the last :meth:`step` at t0 + θh. For tests."""
        out = np.empty(self.n)
        self.library.loop.lr_dense(self._context(), float(h), float(theta), _ptr(out))
        return out


def _checked_grid(grid) -> np.ndarray:
    g = np.ascontiguousarray(grid, float)
    if g.ndim != 1 or g.size == 0 or not g[0] > 0 or np.any(np.diff(g) <= 0):
        raise ValueError("grid must be increasing output times > 0 (relative to the start)")
    return g


def _out_block(out: np.ndarray | None, n: int, m: int) -> np.ndarray:
    """A new (n, m) column-major block, or ``out`` once it is checked to be one."""
    if out is None:
        return np.empty((n, m), order="F")
    if not (isinstance(out, np.ndarray) and out.dtype == np.float64 and out.shape == (n, m)
            and out.flags.f_contiguous and out.flags.writeable):
        raise ValueError(f"out must be a writeable column-major float64 array of shape ({n}, {m})")
    return out


_LIVE: "weakref.WeakSet[LowRankIntegrator]" = weakref.WeakSet()


def loop_seconds() -> float:
    """Seconds spent inside the C loop by every live low-rank integrator (benchmarks)."""
    return sum(i.total_wall_s for i in list(_LIVE))


def lowrank_integrator(network: Network, grid: np.ndarray, settings,
                       native: bool = True) -> LowRankIntegrator:
    """Build (or reuse) the library for ``network`` and an integrator over ``grid``.

    :func:`formlearn_sym.solver.engine.simulate` gets it through the integrator registry
    (``solver.method = "lowrank"``), whose backend keeps one per grid and settings.
    """
    return LowRankIntegrator(network, build_lowrank(network, native=native), grid, settings)


def lowrank_factory(network: Network, backend, grid: np.ndarray, settings) -> LowRankIntegrator:
    """The registry's factory (:func:`formlearn_sym.solver.integrators.register_integrator`)."""
    return lowrank_integrator(network, grid, settings)

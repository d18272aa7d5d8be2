"""The low-rank DP5(4) integrator as a drop-in for the CVODES integrator call.

:class:`LowRankIntegrator` behaves like the buffered ``casadi.integrator`` that
:func:`formlearn_sym.simulate.simulate` calls once per chunk: ``integ(x0=..., p=...)``
returns ``{"xf": X}`` with the state at every point of the output grid (relative to the
chunk start) as an (n_states, n_out) column-major array, and :meth:`stats` gives the
counters of the last call. The integration itself runs in C (:mod:`.build`); see the
module docstring of :mod:`formlearn_sym.lowrank` for the method.
"""

from __future__ import annotations

import ctypes
import time
import weakref
from dataclasses import dataclass
from typing import Any

import numpy as np

from ..network import Network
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
        From :func:`~formlearn_sym.lowrank.build.build_lowrank` for this network.
    grid : (n_out,) array
        Output times relative to the start of a call, increasing, > 0; the last one is
        where a call ends.
    settings : LowRankSettings or SolverSettings
    """

    def __init__(self, network: Network, library: LowRankLibrary, grid: np.ndarray,
                 settings) -> None:
        if not isinstance(settings, LowRankSettings):
            settings = LowRankSettings.from_solver(settings)
        self.settings = settings
        self.library = library
        self.grid = np.ascontiguousarray(grid, float)
        if self.grid.ndim != 1 or self.grid.size == 0 or self.grid[0] <= 0 or \
                np.any(np.diff(self.grid) <= 0):
            raise ValueError("grid must be increasing output times > 0 (relative to the start)")
        lay, sc = network.layout, network.scenario
        self.n = lay.size
        self.n_params = network.n_params
        # what the C context needs, so the integrator keeps no reference to the network
        # (the backend that caches it lives as long as the network)
        self._create_args = (sc.n_agents, *sc.lattice.nodes, lay.size - lay.n_weights,
                             WEIGHT_MODES[network.mode], float(sc.gains.Gamma),
                             float(sc.gains.sigma))
        s = settings
        self._opts = np.array([s.rtol, s.atol, s.min_step, float(s.max_num_steps),
                               s.fixed_step, s.first_step])
        self._stats = np.zeros(6)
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
        pp = np.ascontiguousarray(np.zeros(0) if p is None else np.asarray(p, float).ravel())
        if pp.size != self.n_params:
            raise ValueError(f"p has {pp.size} values, the network {self.n_params} parameters")
        return x, pp if pp.size else np.zeros(1)

    def __call__(self, x0, p=None) -> dict[str, np.ndarray]:
        """Integrate from ``x0`` over the grid; ``{"xf": X}``, X (n_states, n_out) column-major.

        Raises
        ------
        RuntimeError
            Non-finite state, step below ``min_step``, too many steps, with the time.
        """
        x, pp = self._inputs(x0, p)
        X = np.empty((self.n, self.grid.size), order="F")
        t0 = time.perf_counter()
        rc = self.library.loop.lr_run(self._context(), _ptr(x), _ptr(pp), _ptr(self.grid),
                                      self.grid.size, _ptr(X), _ptr(self._opts),
                                      _ptr(self._stats), self._msg, len(self._msg))
        self.total_wall_s += time.perf_counter() - t0
        if rc:
            raise RuntimeError(f"{self._msg.value.decode()} [{_FAILURES.get(rc, rc)}]")
        return {"xf": X}

    def stats(self) -> dict[str, Any]:
        """Counters of the last call: ``nsteps`` (accepted), ``nfevals`` (evaluations of the
        non-weight right-hand side, one per stage), ``netfails`` (rejected steps), plus
        ``h_last``, ``tcur`` and ``err_last``."""
        st = self._stats
        return {"nsteps": int(st[0]), "nfevals": int(st[1]), "netfails": int(st[2]),
                "h_last": float(st[3]), "tcur": float(st[4]), "err_last": float(st[5])}

    def step(self, x0, h: float, p=None) -> tuple[np.ndarray, float]:
        """One uncontrolled DP5 step of size ``h``: (x1, error norm). For tests."""
        x, pp = self._inputs(x0, p)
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


_LIVE: "weakref.WeakSet[LowRankIntegrator]" = weakref.WeakSet()


def loop_seconds() -> float:
    """Seconds spent inside the C loop by every live low-rank integrator (benchmarks)."""
    return sum(i.total_wall_s for i in list(_LIVE))


def lowrank_integrator(network: Network, grid: np.ndarray, settings,
                       native: bool = True) -> LowRankIntegrator:
    """Build (or reuse) the library for ``network`` and an integrator over ``grid``.

    :func:`formlearn_sym.simulate.simulate` gets it through the integrator registry
    (``solver.method = "lowrank"``), whose backend keeps one per grid and settings.
    """
    return LowRankIntegrator(network, build_lowrank(network, native=native), grid, settings)


def lowrank_factory(network: Network, backend, grid: np.ndarray, settings) -> LowRankIntegrator:
    """The registry's factory (:func:`formlearn_sym.integrators.register_integrator`)."""
    return lowrank_integrator(network, grid, settings)

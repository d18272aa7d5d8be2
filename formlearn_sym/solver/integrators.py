"""Integrators of the solver layer, one registry selected by ``solver.method``.

Built in: ``bdf`` and ``adams``, both CVODES through CasADi (:class:`CvodesIntegrator`,
options in :func:`integrator_options`). Another method plugs in with one line::

    register_integrator("name", Factory)

The contract a method must keep (what :func:`formlearn_sym.solver.engine.simulate` and the
failure diagnosis rely on):

* **Construction** ``Factory(network, backend, grid, settings)``: ``network`` the
  :class:`~formlearn_sym.network.assembly.Network`, ``backend`` its
  :class:`~formlearn_sym.solver.backend.RhsBackend` (``backend.rhs`` is ``network_rhs(x, p)``
  with the Newton-matrix Jacobian, ``backend.jacobian`` the
  :class:`~formlearn_sym.solver.newton.NewtonJacobian`, ``backend.kind`` ``"vm"``,
  ``"compiled"``, ``"fused"`` or ``"given"``), ``grid`` a 1-D float array of the output times
  **relative to the chunk start** (increasing, last = chunk length), ``settings`` the
  :class:`~formlearn_sym.scenario.SolverSettings`. The object is built once and reused
  for every chunk and later run with the same grid and settings (the network is
  autonomous); it must not keep a reference to ``network`` (the backend caching it
  lives as long as the network).
* **Call** ``integ(x0=x, p=p)`` with ``x`` the (n_states,) state at the chunk start and
  ``p`` the (n_params,) parameters (a time-dependent network, ``network.time_input``,
  reads the chunk's start time from p and the integrator's time from the chunk start as
  the right-hand side's third input ``t``); returns ``{"xf": X}`` with ``X`` of shape
  (n_states, n_out), column ``j`` the state at ``grid[j]``, column-major (Fortran-
  ordered, as CasADi returns it) and owned by the caller (not overwritten later).
* **Statistics** ``integ.stats()``: a dict for the last call (per call, not
  cumulative) with the integer counters ``nsteps``, ``nfevals``, ``nlinsetups``,
  ``netfails``, ``nncfails``, ``nniters`` (0 where a method has no such thing), and
  optionally ``t_wall_daeF`` (seconds in the right-hand side) and, after a failure,
  ``tcur`` (time reached, relative to the chunk start).
* **Failure** raises ``RuntimeError`` with a one-line reason in its message; CVODES
  flags are quoted as ``returned "CV_..."``.
"""

from __future__ import annotations

from typing import Any, Callable, Protocol

import casadi as ca
import numpy as np

from .buffered import BufferedCall

__all__ = ["Integrator", "IntegratorFactory", "CvodesIntegrator", "integrator_options",
           "register_integrator", "integrator_methods", "make_integrator"]


class Integrator(Protocol):
    """What a registered method builds (see the module docstring for the contract)."""

    def __call__(self, *, x0: np.ndarray, p: np.ndarray) -> dict[str, np.ndarray]: ...

    def stats(self) -> dict[str, Any]: ...


#: ``Factory(network, backend, grid, settings) -> Integrator``.
IntegratorFactory = Callable[[Any, Any, np.ndarray, Any], Integrator]

_REGISTRY: dict[str, IntegratorFactory] = {}


def register_integrator(method: str, factory: IntegratorFactory) -> None:
    """Make ``solver.method = method`` build its integrators with ``factory``."""
    _REGISTRY[method] = factory


def integrator_methods() -> tuple[str, ...]:
    """The registered method names."""
    return tuple(_REGISTRY)


def make_integrator(network, backend, grid: np.ndarray, settings) -> Integrator:
    """The integrator of ``settings.method`` (see the module docstring); ``auto`` is resolved
    for ``network``'s scenario first (:func:`formlearn_sym.solver.choice.resolve_settings`),
    as :func:`~formlearn_sym.solver.engine.simulate` does."""
    if settings.method == "auto":
        from .choice import resolve_settings

        settings = resolve_settings(network.scenario, settings)
    try:
        factory = _REGISTRY[settings.method]
    except KeyError:
        raise ValueError(f"solver.method must be one of {sorted(_REGISTRY)}, "
                         f"got {settings.method!r}") from None
    return factory(network, backend, np.asarray(grid, float), settings)


def integrator_options(settings, max_num_steps: int | None = None) -> dict[str, Any]:
    """CVODES options for :class:`~formlearn_sym.scenario.SolverSettings`.

    ``bdf``: BDF with Newton iteration and a sparse direct solve (CSparse LU) of the
    Newton matrix built from :func:`formlearn_sym.solver.newton.newton_jacobian` (the
    right-hand sides of :mod:`formlearn_sym.solver.backend` carry it as their Jacobian).
    ``adams``: Adams–Moulton with functional (fixed-point) iteration, no Jacobian at all.
    """
    opts: dict[str, Any] = {
        "abstol": settings.atol,
        "reltol": settings.rtol,
        "max_num_steps": int(max_num_steps or settings.max_num_steps),
        "disable_internal_warnings": True,
        # a diverging state makes the RHS return inf thousands of times: one line each
        # would bury the diagnosis, which simulate() reports instead
        "show_eval_warnings": False,
        # diverging runs shrink the step without bound; fail fast instead of spending
        # max_num_steps on it
        "min_step_size": settings.min_step,
    }
    if settings.method == "adams":
        opts.update({"linear_multistep_method": "adams", "nonlinear_solver_iteration": "functional"})
    elif settings.method == "bdf":
        # the Newton Jacobian is block diagonal after the weights (weights first, see
        # network.py): its LU has ~10 k nonzeros, a set-up costs ~0.4 ms (docs/speed.md)
        opts.update({"linear_multistep_method": "bdf", "nonlinear_solver_iteration": "newton",
                     "newton_scheme": "direct", "linear_solver": "csparse"})
    else:
        raise ValueError(f"solver.method must be 'adams' or 'bdf', got {settings.method!r}")
    return opts


class CvodesIntegrator:
    """CVODES (``bdf`` or ``adams``) on the backend's right-hand side, called zero-copy.

    Attributes
    ----------
    function : casadi.Function
        The ``casadi.integrator`` (inputs ``x0``, ``p``; output ``xf`` on the grid).
    """

    def __init__(self, network, backend, grid: np.ndarray, settings):
        xs = ca.MX.sym("x", network.layout.size)
        ps = ca.MX.sym("p", network.n_params)
        dae = {"x": xs, "p": ps}
        if getattr(network, "time_input", False):
            # a time-dependent network reads the integrator's own time t (from the chunk
            # start; t0 is in p), so one integrator still serves every chunk
            dae["t"] = ts = ca.MX.sym("t")
            dae["ode"] = backend.rhs(xs, ps, ts)
        else:
            dae["ode"] = backend.rhs(xs, ps)
        self.function = ca.integrator("formation", "cvodes", dae, 0.0, grid,
                                      integrator_options(settings))
        self._call = BufferedCall(self.function)

    def __call__(self, *, x0: np.ndarray, p: np.ndarray) -> dict[str, np.ndarray]:
        return self._call(x0=x0, p=p)

    def stats(self) -> dict[str, Any]:
        return self._call.stats()


register_integrator("bdf", CvodesIntegrator)
register_integrator("adams", CvodesIntegrator)


def _lowrank(network, backend, grid, settings):
    # imported when first used: it generates and compiles its own C (issue 17)
    from .lowrank.integrator import lowrank_factory

    return lowrank_factory(network, backend, grid, settings)


register_integrator("lowrank", _lowrank)

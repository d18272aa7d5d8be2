"""Right-hand-side backends: the network's ODE as the integrators evaluate it.

The route of a run is network (the model, :mod:`formlearn_sym.network`) → backend (this
module) → integrator (:mod:`formlearn_sym.integrators`) → recorder
(:mod:`formlearn_sym.recorder`). A backend is the right-hand side ``network_rhs(x, p)``
carrying the Newton-matrix Jacobian of :mod:`formlearn_sym.newton` as its Jacobian, in
one of two forms:

``vm``
    CasADi's virtual machine (``solver.compile = false``, or no C compiler, or the
    compiled library cannot be built).
``compiled``
    One shared library for the whole composed graph (:func:`formlearn_sym.compile.
    compile_network_rhs`), cached on disk and verified.

A backend owns everything derived for its network: the Newton Jacobian pieces, the
integrators built on it (a few, by output grid and settings) and the buffered output
maps. :func:`rhs_backend` keeps one backend of each kind per network for as long as the
network lives (a weak reference: the network itself holds no solver state).
"""

from __future__ import annotations

import warnings
import weakref
from collections import OrderedDict
from dataclasses import dataclass, field

import casadi as ca
import numpy as np

from .buffered import BufferedCall
from .compile import CompileError, CompileInfo, compile_network_rhs, compiler_available
from .network import Network
from .newton import NewtonJacobian

__all__ = ["BufferedCall", "RhsBackend", "rhs_backend"]

#: Integrators kept per backend (a run uses one for its full chunks, one for a shorter
#: last chunk; each holds work memory of the state size).
MAX_INTEGRATORS = 2

_BACKENDS: dict[int, dict[str, "RhsBackend"]] = {}
_warned_no_compiler = False


@dataclass(eq=False)
class RhsBackend:
    """One right-hand side of a network, with what is built on it.

    Attributes
    ----------
    kind : str
        ``vm``, ``compiled`` or ``given`` (a right-hand side passed in by the caller).
    rhs : casadi.Function
        ``network_rhs(x, p) -> (x_dot)``; its Jacobian is the Newton matrix (except for
        ``given``, whose Jacobian is whatever the caller attached).
    jacobian : NewtonJacobian
        The network's Newton-matrix Jacobian.
    compile_info : CompileInfo or None
        What compiling did (``compiled`` only).
    """

    kind: str
    rhs: ca.Function
    jacobian: NewtonJacobian
    compile_info: CompileInfo | None = None
    _integrators: OrderedDict = field(default_factory=OrderedDict, repr=False)
    _output_maps: dict = field(default_factory=dict, repr=False)

    def integrator(self, network: Network, grid: np.ndarray, settings):
        """The integrator of ``settings.method`` on output ``grid`` (built once, then reused).

        The network is autonomous, so one integrator serves every chunk of a run and
        every later run with the same grid and settings.
        """
        from .integrators import make_integrator

        key = (tuple(np.round(grid, 12)), repr(settings))
        if key in self._integrators:
            self._integrators.move_to_end(key)
            return self._integrators[key]
        integ = make_integrator(network, self, grid, settings)
        self._integrators[key] = integ
        while len(self._integrators) > MAX_INTEGRATORS:
            self._integrators.popitem(last=False)
        return integ

    def outputs(self, network: Network, n: int) -> BufferedCall:
        """``network.outputs`` mapped over ``n`` samples, buffered (the last two sizes kept)."""
        if n not in self._output_maps:
            if len(self._output_maps) >= MAX_INTEGRATORS:
                self._output_maps.pop(next(iter(self._output_maps)))
            self._output_maps[n] = BufferedCall(network.outputs.map(n))
        return self._output_maps[n]


def _warn_no_compiler(method: str) -> None:
    """The missing-compiler warning, once per process; it suggests Adams only if not in use."""
    global _warned_no_compiler
    if _warned_no_compiler:
        return
    _warned_no_compiler = True
    hint = "" if method == "adams" else \
        ' (there, solver.method = "adams" is the faster method, docs/speed.md)'
    warnings.warn("solver.compile = true but no C compiler ($CC or gcc) was found; using "
                  f"CasADi's virtual machine{hint}", RuntimeWarning, stacklevel=4)


def _per_network(network: Network) -> dict[str, RhsBackend]:
    key = id(network)
    if key not in _BACKENDS:
        _BACKENDS[key] = {}
        # the entry dies with the network (backends hold no reference to it)
        weakref.finalize(network, _BACKENDS.pop, key, None)
    return _BACKENDS[key]


def _vm(network: Network, kept: dict[str, RhsBackend]) -> RhsBackend:
    if "vm" not in kept:
        nj = kept["compiled"].jacobian if "compiled" in kept else NewtonJacobian(network)
        kept["vm"] = RhsBackend("vm", nj.rhs_with_jacobian(network.rhs), nj)
    return kept["vm"]


def rhs_backend(network: Network, settings, rhs: ca.Function | None = None) -> RhsBackend:
    """The backend ``settings`` asks for, built once per network and kept.

    Parameters
    ----------
    network : Network
    settings : SolverSettings
        ``compile`` selects the compiled backend; without a C compiler, or when the
        library cannot be built or loaded, the VM backend is used with a one-line warning.
    rhs : casadi.Function, optional
        A replacement right-hand side with the signature of ``network.rhs``: a backend of
        kind ``given`` around it (kept only as long as the caller keeps ``rhs``).

    Returns
    -------
    RhsBackend
    """
    kept = _per_network(network)
    if rhs is not None:
        b = kept.get("given")
        if b is None or b.rhs is not rhs:
            nj = next((v.jacobian for v in kept.values()), None) or NewtonJacobian(network)
            b = kept["given"] = RhsBackend("given", rhs, nj)
        return b
    if not getattr(settings, "compile", False):
        return _vm(network, kept)
    if not compiler_available():
        _warn_no_compiler(settings.method)
        return _vm(network, kept)
    if "compiled" not in kept:
        nj = kept["vm"].jacobian if "vm" in kept else NewtonJacobian(network)
        try:
            f, info = compile_network_rhs(network, jacobian=nj)
        except CompileError as exc:
            warnings.warn(f"compiling the network failed, using CasADi's virtual machine: "
                          f"{str(exc).splitlines()[0]}", RuntimeWarning, stacklevel=3)
            kept["compiled"] = _vm(network, kept)  # do not retry (and warn) on every call
            return kept["compiled"]
        kept["compiled"] = RhsBackend("compiled", f, nj, info)
    return kept["compiled"]

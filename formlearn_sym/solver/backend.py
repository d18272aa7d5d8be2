"""Right-hand-side backends: the network's ODE as the integrators evaluate it.

The route of a run is network (the model, :mod:`formlearn_sym.network.assembly`) → backend (this
module) → integrator (:mod:`formlearn_sym.solver.integrators`) → recorder
(:mod:`formlearn_sym.solver.recorder`). A backend is the right-hand side ``network_rhs(x, p)``
carrying the Newton-matrix Jacobian of :mod:`formlearn_sym.solver.newton` as its Jacobian, in
one of two forms:

``vm``
    CasADi's virtual machine (``solver.compile = false``, or no C compiler, or the
    compiled library cannot be built).
``compiled``
    One shared library for the whole composed graph (:func:`formlearn_sym.solver.compiled_rhs.
    compile_network_rhs`), cached on disk and verified.
``fused``
    ``solver.rhs = "fused"``: the hand-written fused weight kernel of
    :mod:`formlearn_sym.solver.fused` with CasADi-generated kernels for the rest, one shared
    library with the same Newton matrix, cached like ``compiled`` (bdf/adams with
    ``compile = true``; where it cannot be built, ``compiled`` with a warning).

A backend owns everything derived for its network: the Newton Jacobian pieces, the
integrators built on it (a few, by output grid and settings) and the output maps
(:class:`OutputMap`: ``network.outputs`` over the samples of a chunk, on the virtual
machine or compiled with the same cache as the right-hand side). :func:`rhs_backend` keeps one backend of each kind per network for as long as the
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
from .compile import CompileError, CompileInfo, compile_functions, compiler_available
from .compiled_rhs import compile_network_rhs
from ..network.assembly import Network
from .newton import NewtonJacobian

__all__ = ["BufferedCall", "OutputMap", "RhsBackend", "rhs_backend", "compiled_outputs"]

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
        ``vm``, ``compiled``, ``fused``, ``given`` (a right-hand side passed in by the caller) or
        ``plain`` (``network.rhs`` without the Newton matrix, for ``solver.method =
        "lowrank"``, which needs no Jacobian).
    rhs : casadi.Function
        ``network_rhs(x, p) -> (x_dot)``; its Jacobian is the Newton matrix (except for
        ``given``, whose Jacobian is whatever the caller attached).
    jacobian : NewtonJacobian
        The network's Newton-matrix Jacobian.
    compile_info : CompileInfo or None
        What compiling did (``compiled`` and ``fused`` only).
    """

    kind: str
    rhs: ca.Function
    jacobian: NewtonJacobian
    compile_info: CompileInfo | None = None
    _integrators: OrderedDict = field(default_factory=OrderedDict, repr=False)
    _output_maps: dict = field(default_factory=dict, repr=False)
    _output_blocks: dict = field(default_factory=dict, repr=False)
    _outputs_external: object = field(default=None, repr=False)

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

    def outputs(self, network: Network, n: int, compiled: bool | None = None) -> "OutputMap":
        """``network.outputs`` over ``n`` samples (:class:`OutputMap`; the last two sizes kept).

        Parameters
        ----------
        network : Network
        n : int
            Samples per call.
        compiled : bool, optional
            Evaluate the compiled single-sample function (:func:`compiled_outputs`,
            cached on disk like the right-hand side) instead of CasADi's virtual
            machine; default: when this backend is compiled. Without a C compiler, or
            if the library cannot be built, the virtual machine is used.
        """
        use = (self.kind in ("compiled", "fused")) if compiled is None else bool(compiled)
        f = network.outputs
        if use:
            if self._outputs_external is None:
                self._outputs_external = compiled_outputs(network) or False
            f = self._outputs_external or network.outputs
        key = (n, f is not network.outputs)
        if key not in self._output_maps:
            if len(self._output_maps) >= MAX_INTEGRATORS:
                self._output_maps.pop(next(iter(self._output_maps)))
            blocks = self._output_blocks.setdefault(key[1], {})
            self._output_maps[key] = OutputMap(f, n, p_per_sample=network.p_per_sample,
                                               blocks=blocks)
        return self._output_maps[key]


#: Most samples one mapped call takes. ``Function.map(n)`` builds the dense n-column
#: sparsity of every input, which costs ~50 ns per entry: 0.1 s for a 200-sample chunk of
#: the learning network (7,926 states) and 2–4 s for 2,601 samples, so the samples of a
#: chunk are taken in blocks of this size (the same per-sample calls, so the same bits).
MAP_BLOCK = 32


def _block_sizes(n: int, block: int = MAP_BLOCK) -> list[int]:
    """Full blocks of ``block`` samples, then the remainder."""
    return [block] * (n // block) + ([n % block] if n % block else [])


class OutputMap:
    """A single-sample function (``network.outputs``) mapped over ``n`` samples, buffered.

    The parameter input ``p`` is the same for every sample: it is passed once (a vector)
    and not repeated per sample (CasADi ``map`` with ``p`` as a non-mapped input; for the
    experience network p is W̄, 7,680 values). Every other input is mapped: given as
    (size, n), column-major, one column per sample. Results are (rows, cols·n), the
    samples' blocks side by side, as ``Function.map`` returns them. The samples are
    evaluated in blocks of at most :data:`MAP_BLOCK` (maps of a block size are built once
    per function and shared by every ``OutputMap`` of it).

    Parameters
    ----------
    f : casadi.Function
        ``network.outputs`` or its compiled external (same signature).
    n : int
        Samples per call.
    p_per_sample : bool
        ``p`` varies from sample to sample (a time-dependent network: t0 and held
        navigation noise live in p, :meth:`~formlearn_sym.network.assembly.Network.params_at`),
        so it is mapped like the other inputs.
    blocks : dict, optional
        The per-block-size buffered maps of ``f`` to share (filled as needed).
    """

    def __init__(self, f: ca.Function, n: int, p_per_sample: bool = False,
                 blocks: dict[int, BufferedCall] | None = None):
        names = [f.name_in(i) for i in range(f.n_in())]
        # an empty p (the learning network) is mapped too: nothing to repeat, and a map with
        # a non-mapped input is an extra MX wrapper around the Map
        self._repeated = [name == "p" and not p_per_sample and f.nnz_in(i) > 0
                          for i, name in enumerate(names)]
        self._f = f
        self.n = n
        self.p_per_sample = p_per_sample
        self.sizes = _block_sizes(n)
        self._blocks = {} if blocks is None else blocks
        for b in set(self.sizes):
            self._block(b)

    def _block(self, b: int) -> BufferedCall:
        if b not in self._blocks:
            self._blocks[b] = BufferedCall(self._f.map(b, self._repeated, [False] * self._f.n_out()))
        return self._blocks[b]

    def __call__(self, **kwargs: np.ndarray) -> dict[str, np.ndarray]:
        """``x=`` (and any other mapped input) (size, n); ``p=`` one parameter vector.

        Raises
        ------
        ValueError
            ``p`` given per sample (more than one column): it is the same for all.
        """
        p = kwargs.get("p")
        if p is not None and not self.p_per_sample:
            p = np.asarray(p, float)
            if p.ndim == 2 and p.shape[1] > 1:
                raise ValueError(f"p is the same for every sample: pass one vector of "
                                 f"{p.shape[0]} values, not {p.shape[1]} columns")
            kwargs["p"] = p.ravel()
        if len(self.sizes) == 1:
            return self._block(self.sizes[0])(**kwargs)
        f = self._f
        mapped = {}
        for k, v in kwargs.items():
            i = f.index_in(k)
            if not self._repeated[i]:
                rows = f.size1_in(i) * f.size2_in(i)
                mapped[k] = np.asarray(v, float).reshape(rows, self.n, order="F")
        parts: dict[str, list[np.ndarray]] = {}
        a = 0
        for b in self.sizes:
            args = {k: (mapped[k][:, a: a + b] if k in mapped else v) for k, v in kwargs.items()}
            for name, out in self._block(b)(**args).items():
                parts.setdefault(name, []).append(out)
            a += b
        return {name: np.concatenate(v, axis=1) for name, v in parts.items()}


_OUTPUT_FUNCTIONS: dict[int, ca.Function | None] = {}


def compiled_outputs(network: Network) -> ca.Function | None:
    """``network.outputs`` compiled to C (one ``casadi.external``), or None without a compiler.

    Built with :func:`formlearn_sym.solver.compile.compile_functions` (generic ``-O2`` flags, no
    derivatives), cached on disk by the SHA-256 of the C and verified like the
    right-hand side's library; kept per network for as long as it lives. A failed build
    warns once and returns None (the caller stays on the virtual machine). The compiled
    function evaluates the same graph in the same order as CasADi's virtual machine
    (equal to it to round-off, ``tests/test_speedpath.py``).
    """
    key = id(network)
    if key in _OUTPUT_FUNCTIONS:
        return _OUTPUT_FUNCTIONS[key]
    f = None
    if compiler_available():
        name = f"{network.mode}_outputs"  # the structure names a library, not the scenario
        try:
            loaded, _ = compile_functions([network.outputs], name, with_forward=False)
            f = loaded[network.outputs.name()]
        except CompileError as exc:
            warnings.warn(f"compiling the output map failed, using CasADi's virtual machine: "
                          f"{str(exc).splitlines()[0]}", RuntimeWarning, stacklevel=3)
    _OUTPUT_FUNCTIONS[key] = f
    weakref.finalize(network, _OUTPUT_FUNCTIONS.pop, key, None)
    return f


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


def _jacobian(network: Network, kept: dict[str, RhsBackend]) -> NewtonJacobian:
    """The network's Newton-matrix Jacobian: the one its backends share (built on first use),
    or a new one."""
    return next((v.jacobian for v in kept.values()), None) or NewtonJacobian(network)


def _vm(network: Network, kept: dict[str, RhsBackend]) -> RhsBackend:
    if "vm" not in kept:
        nj = _jacobian(network, kept)
        kept["vm"] = RhsBackend("vm", nj.rhs_with_jacobian(network.rhs), nj)
    return kept["vm"]


def _plain(network: Network, kept: dict[str, RhsBackend]) -> RhsBackend:
    """``network.rhs`` itself, for methods that never ask for a Jacobian (``lowrank``).

    The low-rank loop compiles its own kernels; its backend's right-hand side serves the
    failure diagnosis only, so the Newton matrix is not composed (0.2 s per network);
    ``jacobian`` is there, built on first use.
    """
    if "plain" not in kept:
        kept["plain"] = RhsBackend("plain", network.rhs, _jacobian(network, kept))
    return kept["plain"]


def _fused(network: Network, kept: dict[str, RhsBackend]) -> RhsBackend | None:
    """The ``fused`` backend (:mod:`formlearn_sym.solver.fused`), or None (with a warning) when the
    network's graph is not one it reproduces or its library cannot be built."""
    from .fused import FusedUnsupported, build_fused_rhs

    nj = _jacobian(network, kept)
    try:
        f, info = build_fused_rhs(network, jacobian=nj)
    except (FusedUnsupported, CompileError) as exc:
        warnings.warn(f'solver.rhs = "fused": {str(exc).splitlines()[0]}; using the '
                      "compiled graph", RuntimeWarning, stacklevel=4)
        return None
    return RhsBackend("fused", f, nj, info)


def rhs_backend(network: Network, settings, rhs: ca.Function | None = None) -> RhsBackend:
    """The backend ``settings`` asks for, built once per network and kept.

    Parameters
    ----------
    network : Network
    settings : SolverSettings
        ``compile`` selects the compiled backend; without a C compiler, or when the
        library cannot be built or loaded, the VM backend is used with a one-line warning.
        ``rhs = "fused"`` (with ``compile``, for ``bdf``/``adams``) selects the ``fused``
        backend; where it cannot apply, the compiled graph with a one-line warning.
        ``method = "lowrank"`` gets the ``plain`` backend (no Jacobian is composed).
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
            b = kept["given"] = RhsBackend("given", rhs, _jacobian(network, kept))
        return b
    if getattr(settings, "method", None) == "lowrank":
        return _plain(network, kept)
    if not getattr(settings, "compile", False):
        return _vm(network, kept)
    if not compiler_available():
        _warn_no_compiler(settings.method)
        return _vm(network, kept)
    if getattr(settings, "rhs", "graph") == "fused" and settings.method in ("bdf", "adams"):
        if "fused" not in kept:
            # where it cannot apply: the compiled graph, and no retry (or warning) per call
            kept["fused"] = _fused(network, kept) or _compiled(network, kept)
        return kept["fused"]
    return _compiled(network, kept)


def _compiled(network: Network, kept: dict[str, RhsBackend]) -> RhsBackend:
    """The ``compiled`` backend (the VM one, warned, if the library cannot be built)."""
    if "compiled" not in kept:
        nj = _jacobian(network, kept)
        try:
            f, info = compile_network_rhs(network, jacobian=nj)
        except CompileError as exc:
            warnings.warn(f"compiling the network failed, using CasADi's virtual machine: "
                          f"{str(exc).splitlines()[0]}", RuntimeWarning, stacklevel=4)
            kept["compiled"] = _vm(network, kept)  # do not retry (and warn) on every call
            return kept["compiled"]
        kept["compiled"] = RhsBackend("compiled", f, nj, info)
    return kept["compiled"]

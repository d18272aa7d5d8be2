"""Compile the low-rank integrator: CasADi kernels and the hand-written loop, cached.

Two shared libraries, both in the compile cache (:func:`formlearn_sym.solver.compile.cache_dir`):

* the kernels ``lr_axes`` and ``lr_rest`` (:mod:`formlearn_sym.solver.lowrank.kernels`), generated
  by CasADi's CodeGenerator and built by :mod:`formlearn_sym.solver.compile` (its key is the
  SHA-256 of the C, the compiler command and CasADi's version);
* the loop ``lowrank.c`` of this package, rendered with the lattice shape (``-DLR_N1=…``,
  so its innermost loops have a fixed length and vectorize; every other size is a run-time
  argument): one build per lattice shape, keyed by the SHA-256 of the source and the
  compiler command with those defines.

Native code generation (``-O3 -march=native``, the default here) is a property of the
machine, so the flags carry a tag of the host CPU and with it the cache key: a cache
directory shared between different machines never hands one a library built for another.
The loop is 2.6× faster at -O3 -march=native than at -O2 generic (docs/speed.md).
"""

from __future__ import annotations

import ctypes
import hashlib
import platform
import warnings
import weakref
from dataclasses import dataclass
from pathlib import Path

from ..compile import CacheWarning, CompileError, CompileInfo, _build_library, build_c_source
from ...network.assembly import Network
from .kernels import lowrank_kernels

__all__ = ["LowRankLibrary", "build_lowrank", "built_libraries", "native_flags", "GENERIC_FLAGS"]

GENERIC_FLAGS = ("-O2", "-fPIC", "-shared", "-fno-math-errno")
_SOURCE = Path(__file__).with_name("lowrank.c")


def _host_tag() -> str:
    cpu = platform.machine()
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith(("model name", "flags")):
                cpu += line
    except OSError:
        pass
    return hashlib.sha256(cpu.encode()).hexdigest()[:12]


def native_flags() -> tuple[str, ...]:
    """``-O3 -march=native`` with a host-CPU tag (a no-op define) that enters the cache key."""
    return ("-O3", "-march=native", "-fPIC", "-shared", "-fno-math-errno",
            f"-DFL_HOST_{_host_tag()}")


@dataclass
class LowRankLibrary:
    """The loaded pieces of the low-rank integrator for one network.

    Attributes
    ----------
    loop : ctypes.CDLL
        The DP5 loop (``lr_create``, ``lr_run``, ``lr_step``, ``lr_dense``, ``lr_free``).
    kernels : ctypes.CDLL
        The CasADi-generated ``lr_axes`` / ``lr_rest`` (and their ``_work`` functions).
    info : CompileInfo
        Combined: ``cached`` if both came from the cache, ``compile_s`` summed.
    flags : tuple of str
    """

    loop: ctypes.CDLL
    kernels: ctypes.CDLL
    info: CompileInfo
    flags: tuple[str, ...]

    def __reduce__(self):
        # the libraries are files in the cache: a pickled network (a sweep worker) reloads them
        return (_load_library, (str(self.loop._name), str(self.kernels._name), self.info, self.flags))

    def address(self, name: str) -> int:
        """Address of a kernel symbol (passed to ``lr_create`` as a function pointer)."""
        return ctypes.cast(getattr(self.kernels, name), ctypes.c_void_p).value


def _declare(loop: ctypes.CDLL) -> None:
    vp, dp, i, d = ctypes.c_void_p, ctypes.c_void_p, ctypes.c_int, ctypes.c_double
    loop.lr_create.restype = vp
    loop.lr_create.argtypes = [i, i, i, i, i, i, d, d, vp, vp, vp, vp]
    loop.lr_free.restype = None
    loop.lr_free.argtypes = [vp]
    loop.lr_run.restype = i
    loop.lr_run.argtypes = [vp, dp, dp, i, i, dp, dp, i, dp, dp, dp, ctypes.c_char_p, i]
    loop.lr_step.restype = i
    loop.lr_step.argtypes = [vp, dp, dp, d, d, d, dp, dp]
    loop.lr_dense.restype = i
    loop.lr_dense.argtypes = [vp, d, d, dp]
    loop.lr_set.restype = i
    loop.lr_set.argtypes = [vp, d, d, i]


def _load_library(loop_path: str, kernels_path: str, info: CompileInfo,
                  flags: tuple[str, ...]) -> LowRankLibrary:
    loop = ctypes.CDLL(loop_path)
    _declare(loop)
    return LowRankLibrary(loop, ctypes.CDLL(kernels_path), info, flags)


_LIBS: dict[int, dict] = {}


def built_libraries(network: Network) -> dict:
    """The libraries built for ``network`` so far, by flag set (they live as long as it)."""
    key = id(network)
    if key not in _LIBS:
        _LIBS[key] = {}
        weakref.finalize(network, _LIBS.pop, key, None)
    return _LIBS[key]


def build_lowrank(network: Network, native: bool = True,
                  directory: Path | None = None) -> LowRankLibrary:
    """Generate, compile (or load from the cache) and load the pieces for ``network``.

    Kept per network and flag set (:func:`built_libraries`), so repeated simulations
    reuse them.

    Parameters
    ----------
    network : Network
    native : bool
        ``-O3 -march=native`` (default) or the project's generic ``-O2``.
    directory : Path, optional
        Cache folder (default :func:`formlearn_sym.solver.compile.cache_dir`).
    """
    flags = native_flags() if native else GENERIC_FLAGS
    memo = built_libraries(network)
    if flags in memo:
        return memo[flags]
    name = f"{network.mode}_lowrank"  # the structure names a library, not the scenario
    kernels = lowrank_kernels(network)
    n1, n2, n3 = network.scenario.lattice.nodes
    shape = ("-fopenmp-simd", f"-DLR_N1={n1}", f"-DLR_N2={n2}", f"-DLR_N3={n3}")
    for attempt in (0, 1):
        kinfo = _build_library(kernels, name, flags, directory)
        linfo = build_c_source(_SOURCE, f"lowrank_loop_{n1}x{n2}x{n3}", (*flags, *shape), directory)
        info = CompileInfo(kinfo.library, kinfo.cached and linfo.cached,
                           kinfo.codegen_s, kinfo.compile_s + linfo.compile_s,
                           kinfo.source_bytes + linfo.source_bytes, ["lr_axes", "lr_rest"])
        try:
            lib = _load_library(str(linfo.library), str(kinfo.library), info, flags)
            break
        except (OSError, AttributeError) as exc:
            gone = [p for p in (kinfo.library, linfo.library) if not Path(p).exists()]
            if not gone:
                raise CompileError(f"cannot load the lowrank libraries: {exc}") from None
            if attempt:
                raise CompileError(f"the lowrank library {gone[0]} was removed from the compile "
                                   "cache again between its build and its loading (is a "
                                   "`formlearn cache clear` running?)") from None
            warnings.warn(f"the lowrank library {gone[0]} was removed from the compile cache "
                          "between its build and its loading (a `formlearn cache clear`?); "
                          "building it again", CacheWarning, stacklevel=2)
    memo[flags] = lib
    return lib

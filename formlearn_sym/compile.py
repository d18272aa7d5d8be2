"""Compile CasADi Functions to a shared library with gcc, cached on disk.

The C source is generated first (milliseconds); its SHA-256, together with the
compiler command and CasADi's version, names the cache entry. A second run with the
same scenario structure loads the library without compiling. Libraries are written
to a temporary name and renamed, so concurrent runs never load half a file.
"""

from __future__ import annotations

import hashlib
import os
import shutil
import subprocess
import tempfile
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Sequence

import casadi as ca

from .newton import external_jacobian_function

__all__ = ["CompileInfo", "cache_dir", "compile_functions", "compiler_available",
           "compile_network_rhs"]

DEFAULT_FLAGS = ("-O2", "-fPIC", "-shared", "-fno-math-errno")


@dataclass
class CompileInfo:
    """What :func:`compile_functions` did.

    Attributes
    ----------
    library : Path
        The shared object.
    cached : bool
        True if it was loaded from the cache without compiling.
    codegen_s, compile_s : float
        Seconds spent generating C and compiling it.
    source_bytes : int
        Size of the generated C.
    """

    library: Path
    cached: bool
    codegen_s: float
    compile_s: float
    source_bytes: int
    functions: list[str] = field(default_factory=list)


def cache_dir() -> Path:
    """``$FORMLEARN_CACHE`` or ``~/.cache/formlearn_sym``."""
    env = os.environ.get("FORMLEARN_CACHE")
    return Path(env) if env else Path.home() / ".cache" / "formlearn_sym"


def compiler_available(cc: str | None = None) -> bool:
    """True if the C compiler (``$CC`` or gcc) is on the PATH."""
    return shutil.which(cc or os.environ.get("CC", "gcc")) is not None


def compile_functions(functions: Sequence[ca.Function], name: str,
                      flags: Sequence[str] = DEFAULT_FLAGS,
                      directory: Path | None = None,
                      with_forward: bool = True) -> tuple[dict[str, ca.Function], CompileInfo]:
    """Generate C for ``functions``, compile (or reuse) a shared library, load it back.

    Parameters
    ----------
    functions : sequence of casadi.Function
        Functions to put in one library (names must differ).
    name : str
        Library base name.
    flags : sequence of str
        Compiler flags.
    directory : Path, optional
        Cache folder (default :func:`cache_dir`).
    with_forward : bool
        Also compile each function's first-order forward derivative, so the loaded
        externals can be differentiated (CVODES builds a Jacobian Function at init even
        when it never calls it; Krylov solvers call Jacobian-vector products).

    Returns
    -------
    dict of str to casadi.Function, CompileInfo
        The loaded ``casadi.external`` functions by name, and what was done.
    """
    parts: list[ca.Function] = []
    for f in functions:
        parts.append(f)
        if with_forward:
            # casadi.external finds "fwd1_<name>" and uses it for derivatives
            parts.append(f.forward(1))
    info = _build_library(parts, name, flags, directory)
    info.functions = [f.name() for f in functions]
    loaded = {f.name(): ca.external(f.name(), str(info.library)) for f in functions}
    return loaded, info


def _build_library(functions: Sequence[ca.Function], name: str, flags: Sequence[str],
                   directory: Path | None) -> CompileInfo:
    """Generate one C file for ``functions`` (as given, no derivatives added), compile or reuse."""
    cc = os.environ.get("CC", "gcc")
    t0 = time.perf_counter()
    root = Path(directory) if directory is not None else cache_dir()
    root.mkdir(parents=True, exist_ok=True)
    with tempfile.TemporaryDirectory(dir=root) as tmp:
        cfile = f"{name}.c"
        cg = ca.CodeGenerator(cfile, {"with_header": False})
        for f in functions:
            cg.add(f)
        old = os.getcwd()
        os.chdir(tmp)
        try:
            cg.generate()
        finally:
            os.chdir(old)
        src = Path(tmp, cfile).read_bytes()
        codegen_s = time.perf_counter() - t0
        key = hashlib.sha256(src + " ".join([cc, *flags, ca.__version__]).encode()).hexdigest()[:20]
        lib = root / f"{name}_{key}.so"
        compile_s = 0.0
        cached = lib.exists()
        if not cached:
            t1 = time.perf_counter()
            tmp_lib = Path(tmp, f"{name}.so")
            proc = subprocess.run([cc, *flags, cfile, "-o", tmp_lib.name, "-lm"], cwd=tmp,
                                  capture_output=True, text=True)
            if proc.returncode != 0:
                raise RuntimeError(f"{cc} failed on generated {cfile}:\n{proc.stderr[-4000:]}")
            os.replace(tmp_lib, lib)
            compile_s = time.perf_counter() - t1
    return CompileInfo(lib, cached, codegen_s, compile_s, len(src), [f.name() for f in functions])


def compile_network_rhs(network, flags: Sequence[str] = DEFAULT_FLAGS,
                        directory: Path | None = None) -> tuple[ca.Function, CompileInfo]:
    """The whole network right-hand side as one compiled ``casadi.external``, cached on disk.

    The MX graph of :func:`~formlearn_sym.network.build_network` is generated as it is
    composed: the per-agent SX kernels become small C functions and the ``map`` calls
    loops over them, so the C stays small (about 250 kB with its derivative) and gcc
    -O2 builds it in seconds, unlike one expanded SX function (see docs/speed.md).
    The library holds three symbols that ``casadi.external`` picks up by name:

    ``network_rhs(x, p) -> x_dot``
        The right-hand side.
    ``fwd1_network_rhs``
        Its exact forward derivative (AD), so the external can be differentiated
        (directional derivatives, Krylov solvers).
    ``jac_network_rhs``
        **The Newton-matrix Jacobian, not the exact one**: :func:`formlearn_sym.newton.
        newton_jacobian` (exact observer and lower-layer blocks, weights only through
        −Γσ). CVODES BDF factorizes it (sparse LU, ~10 k nonzeros); Adams with
        functional iteration never evaluates it. Without a ``jac_`` symbol
        ``casadi.external`` would declare a dense 7,926² Jacobian and CVODES' set-up
        would never end. Do not use this Function where the exact Jacobian is needed.

    The cache key is the SHA-256 of the generated C (which contains every constant of
    the scenario), the compiler command and CasADi's version: a second run with the
    same scenario structure and parameters loads the library without compiling.

    Returns
    -------
    casadi.Function, CompileInfo
    """
    x = ca.MX.sym("x", network.layout.size)
    p = ca.MX.sym("p", network.n_params)
    rhs = ca.Function("network_rhs", [x, p], [network.rhs(x, p)], ["x", "p"], ["x_dot"])
    fwd = rhs.forward(1)
    jac = external_jacobian_function(network)
    name = f"{network.scenario.name}_{network.mode}_rhs".replace("-", "_")
    info = _build_library([rhs, fwd, jac], name, flags, directory)
    return ca.external("network_rhs", str(info.library)), info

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

__all__ = ["CompileInfo", "cache_dir", "compile_functions", "compiler_available"]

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
    cc = os.environ.get("CC", "gcc")
    t0 = time.perf_counter()
    root = Path(directory) if directory is not None else cache_dir()
    root.mkdir(parents=True, exist_ok=True)
    with tempfile.TemporaryDirectory(dir=root) as tmp:
        cfile = f"{name}.c"
        cg = ca.CodeGenerator(cfile, {"with_header": False})
        for f in functions:
            cg.add(f)
            if with_forward:
                # casadi.external finds "fwd1_<name>" and uses it for derivatives
                cg.add(f.forward(1))
        old = os.getcwd()
        os.chdir(tmp)
        try:
            cg.generate()
        finally:
            os.chdir(old)
        src = Path(tmp, cfile).read_bytes()
        codegen_s = time.perf_counter() - t0
        key = hashlib.sha256(
            src + " ".join([cc, *flags, ca.__version__]).encode()
        ).hexdigest()[:20]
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
    loaded = {f.name(): ca.external(f.name(), str(lib)) for f in functions}
    return loaded, CompileInfo(lib, cached, codegen_s, compile_s, len(src),
                               [f.name() for f in functions])

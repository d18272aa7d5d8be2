"""Host builds of the generated C: shared libraries for the tests and the SIL loop.

The flags are the firmware's: ``-std=c99 -Wall -Wextra -Werror -pedantic``. CasADi's
generated functions all share one ABI, ``f(arg, res, iw, w, mem)``, and leaf functions do
not use ``iw``, ``w`` or ``mem``, so the *generated* units alone add
``-Wno-unused-parameter`` (:data:`GENERATED_EXTRA`); hand-written C gets no exception.
The single-precision unit adds ``-Wdouble-promotion -Wfloat-conversion`` (:data:`F32_EXTRA`):
any double arithmetic left in it is a build error.
"""

from __future__ import annotations

import hashlib
import os
import shutil
import subprocess
import tempfile
import warnings
from pathlib import Path
from typing import Iterable, Sequence

__all__ = [
    "STRICT_FLAGS",
    "GENERATED_EXTRA",
    "F32_EXTRA",
    "ALLOCATORS",
    "BuildError",
    "cc",
    "unit_flags",
    "compile_objects",
    "build_shared",
    "undefined_symbols",
    "allocation_symbols",
]

#: Flags of every C file of the export (the issue's list).
STRICT_FLAGS = ("-std=c99", "-Wall", "-Wextra", "-Werror", "-pedantic")
#: Added for CasADi-generated units only (fixed ABI with parameters a leaf does not use).
GENERATED_EXTRA = ("-Wno-unused-parameter",)
#: Added for the single-precision unit: no implicit float→double anywhere.
F32_EXTRA = ("-Wdouble-promotion", "-Wfloat-conversion")
#: Symbols whose presence would mean dynamic allocation.
ALLOCATORS = frozenset({"malloc", "calloc", "realloc", "free", "aligned_alloc",
                        "posix_memalign", "memalign", "valloc", "pvalloc", "reallocarray",
                        "sbrk", "brk", "mmap", "alloca"})


class BuildError(RuntimeError):
    """A compiler or tool invocation failed; the message carries its stderr."""


def cc() -> str:
    """The host C compiler: ``$CC`` or ``gcc``."""
    return os.environ.get("CC", "gcc")


def unit_flags(unit: str) -> list[str]:
    """Warning flags for one C unit (generated units get :data:`GENERATED_EXTRA`)."""
    flags = list(STRICT_FLAGS)
    if unit.startswith("fl_") and not unit.startswith("fl_registry"):
        flags += GENERATED_EXTRA
    if unit.endswith("_f32"):
        flags += F32_EXTRA
    return flags


def compile_objects(sources: Iterable[Path], obj_dir: Path, flags: Sequence[str] = ("-O2",),
                    compiler: str | None = None, include: Sequence[Path] = ()) -> list[Path]:
    """Compile C sources to objects, in parallel (one process per source).

    Raises
    ------
    BuildError
        With the compiler's output if any source fails.
    """
    obj_dir = Path(obj_dir)
    obj_dir.mkdir(parents=True, exist_ok=True)
    compiler = compiler or cc()
    procs = []
    for src in sources:
        src = Path(src)
        obj = obj_dir / (src.stem + ".o")
        cmd = [compiler, *unit_flags(src.stem), *flags, *[f"-I{p}" for p in include],
               "-c", str(src), "-o", str(obj)]
        procs.append((cmd, obj, subprocess.Popen(cmd, stdout=subprocess.PIPE,
                                                 stderr=subprocess.STDOUT, text=True)))
    objs = []
    errors = []
    for cmd, obj, p in procs:
        out, _ = p.communicate()
        if p.returncode != 0:
            errors.append(f"$ {' '.join(cmd)}\n{out[-4000:]}")
        objs.append(obj)
    if errors:
        raise BuildError("\n".join(errors))
    return objs


def build_shared(generated: Path, units: Sequence[str], out: Path | None = None,
                 flags: Sequence[str] = ("-O2",)) -> Path:
    """Build a shared library from ``generated/<unit>.c`` for ``units``.

    Position-independent code, the strict flags, ``-lm``. Used by the tests
    (``casadi.external``) and the SIL loop (ctypes).

    Parameters
    ----------
    generated : Path
        Generated directory.
    units : sequence of str
        Unit names, e.g. ``["fl_blocks", "fl_firmware"]``.
    out : Path, optional
        Library path. Default: a cache entry under
        :func:`formlearn_sym.solver.compile.cache_dir` ``/export`` named by the SHA-256 of the
        sources, flags and compiler, reused when its ``.sha256`` vouches for it
        (rebuilt with a :class:`~formlearn_sym.solver.compile.CacheWarning` otherwise).
    flags : sequence of str
        Optimization flags (the warning flags come from :func:`unit_flags`).
    """
    srcs = [Path(generated) / f"{u}.c" for u in units]
    cached = out is None
    if cached:
        from ..solver.compile import CacheWarning, cache_dir, cache_subdir, verified_library

        h = hashlib.sha256()
        for src in srcs:
            h.update(src.read_bytes())
        for hdr in sorted(Path(generated).glob("*.h")):
            h.update(hdr.read_bytes())
        h.update(" ".join([cc(), *flags, *units]).encode())
        name = f"lib{'_'.join(units)}_{h.hexdigest()[:16]}.so"
        folder = cache_subdir(cache_dir(), "export")
        if folder is None:  # never write through a link out of the cache
            warnings.warn(f"{cache_dir() / 'export'} is not a folder of the compile cache (a "
                          "symbolic link?); building into a temporary folder", CacheWarning,
                          stacklevel=2)
            folder = Path(tempfile.mkdtemp(prefix="formlearn_sym-export-"))
        out = folder / name
        state = verified_library(out)
        if state:
            return out
        if state is False:
            warnings.warn(f"cached library {out} failed its checksum (truncated or replaced); "
                          "rebuilding it", CacheWarning, stacklevel=2)
    out = Path(out)
    out.parent.mkdir(parents=True, exist_ok=True)
    with tempfile.TemporaryDirectory(dir=out.parent) as tmp:
        objs = compile_objects(srcs, Path(tmp), [*flags, "-fPIC"])
        tmp_lib = Path(tmp) / out.name
        cmd = [cc(), "-shared", *map(str, objs), "-o", str(tmp_lib), "-lm"]
        p = subprocess.run(cmd, capture_output=True, text=True)
        if p.returncode != 0:
            raise BuildError(f"$ {' '.join(cmd)}\n{p.stderr[-4000:]}")
        if cached:  # a checksum beside it, as for the network libraries
            from ..solver.compile import install_library

            install_library(tmp_lib, out)
        else:
            os.replace(tmp_lib, out)  # atomic: concurrent builders never load half a file
    return out


def undefined_symbols(obj: Path, nm: str = "nm") -> set[str]:
    """Undefined (imported) symbols of an object file, from ``nm -u``."""
    tool = shutil.which(nm)
    if tool is None:
        raise BuildError(f"{nm} not found")
    p = subprocess.run([tool, "-u", str(obj)], capture_output=True, text=True, check=True)
    return {line.split()[-1] for line in p.stdout.splitlines() if line.strip()}


def allocation_symbols(obj: Path, nm: str = "nm") -> set[str]:
    """The allocator symbols (:data:`ALLOCATORS`) an object imports: must be empty."""
    return {s for s in undefined_symbols(obj, nm) if s.split("@")[0] in ALLOCATORS}

"""Compile CasADi Functions to a shared library with gcc, cached on disk and verified.

The C source is generated first (milliseconds); its SHA-256, together with the
compiler command and CasADi's version, names the cache entry. A second run with the
same scenario structure loads the library without compiling.

The cache is not trusted blindly:

* every library is written to a temporary name and renamed, so concurrent runs never
  load half a file;
* beside each library ``<lib>.so.sha256`` holds its SHA-256 and file name (the format
  of ``sha256sum``), written after a successful build and compared before every load.
  A truncated, empty, garbage or swapped library fails the comparison and is rebuilt
  with a one-line :class:`CacheWarning` (loading it would crash the process: SIGBUS);
* a cache folder that cannot be written falls back to a temporary cache for the
  process, with a one-line warning;
* file names do not grow with the scenario name: a short prefix of it plus the hash.

A warm run need not generate the C at all to find its library: ``index/`` holds one small
entry per **fast key** — the SHA-256 of the CasADi Functions' serialization (which holds
the whole graph and every constant), the source of this package (:func:`package_digest`:
a change of the code that generates C or derives a Jacobian misses), CasADi's version, the
compiler command and flags — naming the library built for it (:func:`index_get`,
:func:`index_put`). An entry is written atomically and carries a checksum of its own
content; the library it names must still pass its ``.sha256`` check. Anything else is a
miss, and the library is found (or built) by the SHA-256 of the generated C as before.
The same index stores other results that are expensive to derive and keyed the same way
(the operation counts of :func:`formlearn_sym.export.cost.compute_cost`).

Where the cache lives (:func:`cache_dir`): ``$FORMLEARN_CACHE``, else
``$XDG_CACHE_HOME/formlearn_sym``, else ``~/.cache/formlearn_sym``.
:func:`cache_info` and :func:`clear_cache` show and free it; they only ever touch the
files this package writes there.
"""

from __future__ import annotations

import hashlib
import logging
import os
import re
import shutil
import subprocess
import tempfile
import time
import warnings
from dataclasses import dataclass, field
from pathlib import Path
from typing import Sequence

import casadi as ca

from .cachefiles import INDEX_DIR, CacheInfo, cache_dir, cache_info, cache_subdir, clear_cache
from .cachefiles import LIB_RE as _LIB_RE
from .cachefiles import TMP_PREFIX as _TMP_PREFIX
from .libverify import library_holds

__all__ = ["CompileInfo", "CompileError", "CacheWarning", "CacheInfo", "cache_dir",
           "cache_info", "clear_cache", "compile_functions", "compiler_available",
           "install_library", "verified_library", "package_digest",
           "fast_key", "index_get", "index_get_json", "index_put", "indexed_library", "build_c_source",
           "generate_c", "library_holds", "cache_subdir"]

DEFAULT_FLAGS = ("-O2", "-fPIC", "-shared", "-fno-math-errno")
#: Longest part of a library file name taken from the (user-chosen) library name.
NAME_PREFIX_CHARS = 40

_MAX_INDEX_BYTES = 2**20  # an index entry is a line of text (a cost table: a few kB)
_package_digest: str | None = None
#: Each build that runs the compiler is announced here (``compile_start``: name, bytes of C;
#: ``compile_end``: seconds), so a command can say what it builds (formlearn run does).
log = logging.getLogger("formlearn_sym.compile")
_fallback_root: Path | None = None


class CompileError(RuntimeError):
    """A library could not be built or loaded (callers fall back to the virtual machine)."""


class CacheWarning(RuntimeWarning):
    """The compile cache was repaired or replaced (a bad entry rebuilt, a temporary cache used)."""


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


def compiler_available(cc: str | None = None) -> bool:
    """True if the C compiler (``$CC`` or gcc) is on the PATH."""
    return shutil.which(cc or os.environ.get("CC", "gcc")) is not None


def _sha256(path: Path) -> str:
    return hashlib.sha256(path.read_bytes()).hexdigest()


def _checksum_file(lib: Path) -> Path:
    return lib.with_name(lib.name + ".sha256")


def _verified(lib: Path) -> bool | None:
    """None if ``lib`` is absent, True if its checksum file vouches for it, else False."""
    if not lib.exists():
        return None
    try:
        fields = _checksum_file(lib).read_text().split()
        return len(fields) == 2 and fields[1] == lib.name and _sha256(lib) == fields[0]
    except (OSError, UnicodeDecodeError):
        return False


def verified_library(lib: Path) -> bool | None:
    """Whether a cached library may be loaded: None if absent, True if its ``.sha256``
    vouches for it, False if it does not (truncated, replaced or without a checksum)."""
    return _verified(Path(lib))


def install_library(built: Path, lib: Path) -> Path:
    """Install the freshly built ``built`` as ``lib`` (atomically), then its checksum.

    The folder of ``lib`` must be writable; the checksum is written last, so a crash in
    between leaves an entry that fails :func:`verified_library` and is rebuilt.
    """
    _install(built, lib)
    _install(built, _checksum_file(lib), f"{_sha256(lib)}  {lib.name}\n".encode())
    return lib


def _writable(root: Path) -> Path:
    """``root`` if files can be created in it, else the process's temporary cache (warned once)."""
    global _fallback_root
    try:
        root.mkdir(parents=True, exist_ok=True)
        fd, probe = tempfile.mkstemp(dir=root, prefix=_TMP_PREFIX)
        os.close(fd)
        os.unlink(probe)
        return root
    except OSError as exc:
        if _fallback_root is None:
            try:
                _fallback_root = Path(tempfile.mkdtemp(prefix="formlearn_sym-cache-"))
            except OSError as exc2:
                raise CompileError(f"compile cache {root} is not writable and no temporary "
                                   f"folder can be made ({exc2.strerror or exc2})") from None
            warnings.warn(f"compile cache {root} is not writable ({exc.strerror or exc}); "
                          f"using the temporary cache {_fallback_root} for this process",
                          CacheWarning, stacklevel=4)
        return _fallback_root


def _install(src: Path, dest: Path, data: bytes | None = None) -> None:
    """Copy ``src`` (or write ``data``) to ``dest`` atomically (temporary name, rename)."""
    fd, tmp = tempfile.mkstemp(dir=dest.parent, prefix=_TMP_PREFIX)
    try:
        with os.fdopen(fd, "wb") as fh:
            fh.write(src.read_bytes() if data is None else data)
        os.chmod(tmp, 0o755 if data is None else 0o644)
        os.replace(tmp, dest)
    except BaseException:
        Path(tmp).unlink(missing_ok=True)
        raise


def package_digest() -> str:
    """SHA-256 of this package's source (every ``.py``, ``.c`` and ``.toml`` file under
    ``formlearn_sym/``, by relative path), computed once per process (a few ms)."""
    global _package_digest
    if _package_digest is None:
        pkg = Path(__file__).resolve().parents[1]  # formlearn_sym/, not this sub-package
        h = hashlib.sha256()
        files = sorted(p for p in pkg.rglob("*") if p.suffix in (".py", ".c", ".toml")
                       and "__pycache__" not in p.parts and p.is_file())
        for p in files:
            data = p.read_bytes()
            h.update(f"{p.relative_to(pkg).as_posix()}\0{len(data)}\0".encode())
            h.update(data)
        _package_digest = h.hexdigest()
    return _package_digest


def fast_key(functions: Sequence[ca.Function], *parts: str) -> str:
    """The index key of ``functions`` (40 hex digits): SHA-256 of their serialization,
    :func:`package_digest`, CasADi's version and ``parts`` (compiler, flags, what is built)."""
    h = hashlib.sha256()
    for f in functions:
        text = f.serialize()
        h.update(f"{len(text)}\0".encode())
        h.update(text.encode())
    h.update("\0".join([package_digest(), ca.__version__, *parts]).encode())
    return h.hexdigest()[:40]


def _index_file(root: Path, kind: str, key: str) -> Path:
    return root / INDEX_DIR / f"{kind}_{key}.idx"


def _entry_sum(kind: str, key: str, text: str) -> str:
    return hashlib.sha256(f"{kind}\0{key}\0{text}".encode()).hexdigest()


def index_get(kind: str, key: str, directory: Path | None = None) -> str | None:
    """The text stored under (``kind``, ``key``), or None if absent or not vouched for by
    its checksum (a truncated or edited entry is a miss)."""
    roots = [Path(directory) if directory is not None else cache_dir()]
    if _fallback_root is not None:
        roots.append(_fallback_root)
    for root in roots:
        try:
            if (root / INDEX_DIR).is_symlink():
                continue
            with open(_index_file(root, kind, key), "rb") as fh:
                raw = fh.read(_MAX_INDEX_BYTES + 1).decode()  # entries are small
            if len(raw) > _MAX_INDEX_BYTES:
                continue
        except (OSError, UnicodeDecodeError):
            continue
        head, sep, text = raw.partition("\n")
        if sep and head == _entry_sum(kind, key, text):
            return text
    return None


def index_get_json(kind: str, key: str) -> object | None:
    """The JSON value stored under (``kind``, ``key``), or None (absent, or not JSON)."""
    import json

    text = index_get(kind, key)
    if text is None:
        return None
    try:
        return json.loads(text)
    except ValueError:
        return None


def index_put(kind: str, key: str, text: str, directory: Path | None = None) -> None:
    """Store ``text`` under (``kind``, ``key``): atomically, its checksum on the first line.
    A cache that cannot be written is not an error (the entry is simply not kept)."""
    root = Path(directory) if directory is not None else cache_dir()
    try:
        folder = cache_subdir(_writable(root), INDEX_DIR)
        if folder is None:  # a link (or a file) where the index belongs: not written through
            return
        dest = folder / f"{kind}_{key}.idx"
        _install(dest, dest, f"{_entry_sum(kind, key, text)}\n{text}".encode())
    except (OSError, CompileError):
        pass


def build_c_source(src: Path, name: str, flags: Sequence[str],
                   directory: Path | None = None) -> CompileInfo:
    """Compile one hand-written C file (``src``) to a cached, checksummed shared object.

    The library is ``<cache>/<name>_<key>.so``, the key the SHA-256 of the source, the
    compiler and its flags; it is installed atomically with its ``.sha256`` like the
    generated libraries, and one that fails its checksum is rebuilt (with a warning).

    Raises
    ------
    CompileError
        The compiler failed (its last output lines are in the message).
    """
    cc = os.environ.get("CC", "gcc")
    root = _writable(Path(directory) if directory is not None else cache_dir())
    code = Path(src).read_bytes()
    key = hashlib.sha256(code + " ".join([cc, *flags]).encode()).hexdigest()[:20]
    lib = root / f"{name}_{key}.so"
    state = verified_library(lib)
    if state:
        return CompileInfo(lib, True, 0.0, 0.0, len(code), [])
    if state is False and _checksum_file(lib).exists():  # (older builds had none)
        warnings.warn(f"cached library {lib} failed its checksum (truncated or replaced); "
                      "rebuilding it", CacheWarning, stacklevel=3)
    t0 = time.perf_counter()
    log.info("compiling %s", name, extra={"fl_event": "compile_start", "fl_name": name,
                                           "fl_bytes": len(code)})
    with tempfile.TemporaryDirectory(prefix="formlearn_sym-build-") as tmp:
        tmp_lib = Path(tmp, f"{name}.so")
        try:
            proc = subprocess.run([cc, *flags, str(src), "-o", str(tmp_lib), "-lm"],
                                  capture_output=True, text=True)
        except OSError as exc:  # the compiler vanished or cannot be executed
            raise CompileError(f"{cc} could not run on {Path(src).name}: {exc}") from None
        if proc.returncode != 0:
            raise CompileError(f"{cc} failed on {Path(src).name}:\n{proc.stderr[-4000:]}")
        # atomic, with its checksum (concurrent runs never load half a file, a damaged
        # one is rebuilt instead of loaded)
        install_library(tmp_lib, lib)
    log.info("compiled %s", name, extra={"fl_event": "compile_end", "fl_name": name,
                                          "fl_seconds": time.perf_counter() - t0})
    return CompileInfo(lib, False, 0.0, time.perf_counter() - t0, len(code), [])


def _distrusted(lib: Path, name: str) -> None:
    warnings.warn(f"the compile-cache index names {lib} for {name}, but that library does not "
                  "hold its functions; building the right one", CacheWarning, stacklevel=4)


def indexed_library(key: str, directory: Path | None) -> tuple[Path, int] | None:
    """The verified library the index names for ``key`` and its C size, or None."""
    text = index_get("lib", key, directory)
    if text is None:
        return None
    fields = text.split()
    if len(fields) != 2 or not _LIB_RE.match(fields[0]) or not fields[1].isdigit():
        return None
    roots = [Path(directory) if directory is not None else cache_dir()]
    if _fallback_root is not None:
        roots.append(_fallback_root)
    for root in roots:
        lib = root / fields[0]
        if _verified(lib):
            return lib, int(fields[1])
    return None


def _file_prefix(name: str) -> str:
    """A short file-name-safe prefix of ``name`` (the hash that follows makes it unique)."""
    return re.sub(r"[^A-Za-z0-9_]", "_", name)[:NAME_PREFIX_CHARS] or "lib"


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
        Library base name (a prefix of it names the file).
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

    Raises
    ------
    CompileError
        The compiler failed or the library cannot be loaded even after a rebuild.
    """
    parts: list[ca.Function] = []
    for f in functions:
        parts.append(f)
        if with_forward:
            # casadi.external finds "fwd1_<name>" and uses it for derivatives
            parts.append(f.forward(1))
    names = [f.name() for f in functions]
    loaded, info = _load(parts, name, flags, directory, names)
    info.functions = names
    return loaded, info


def _load(parts, name, flags, directory, symbols,
          index_key: str | None = None) -> tuple[dict[str, ca.Function], CompileInfo]:
    """Build or reuse the library of ``parts`` and load ``symbols`` from it (one rebuild on failure)."""
    for attempt in (0, 1):
        try:
            info = _build_library(parts, name, flags, directory, force=bool(attempt),
                                  index_key=index_key)
        except OSError as exc:  # e.g. no writable temporary folder for the generated C
            raise CompileError(f"cannot build the library {name}: {exc.strerror or exc}") from None
        try:
            return {s: ca.external(s, str(info.library)) for s in symbols}, info
        except RuntimeError as exc:
            gone = not info.library.exists()
            if attempt:
                why = ("it was removed from the compile cache again while loading (is a "
                       "`formlearn cache clear` running?)" if gone else
                       str(exc).strip().splitlines()[-1][:200])
                raise CompileError(f"cannot load {info.library}: {why}") from None
            warnings.warn(f"cached library {info.library} "
                          + ("was removed from the compile cache before it was loaded (a "
                             "`formlearn cache clear`?)" if gone else "does not load")
                          + "; rebuilding it", CacheWarning, stacklevel=3)
    raise AssertionError("unreachable")


def _build_library(functions: Sequence[ca.Function], name: str, flags: Sequence[str],
                   directory: Path | None, force: bool = False,
                   index_key: str | None = None) -> CompileInfo:
    """Generate one C file for ``functions`` (as given, no derivatives added), compile or reuse.

    ``index_key``: the fast key of the index (default: :func:`fast_key` of ``functions``,
    the compiler and the flags; ``""``: no index). A verified library under it is returned
    without generating C; a library found or built by the C's hash is entered under it.
    """
    cc = os.environ.get("CC", "gcc")
    t0 = time.perf_counter()
    root = Path(directory) if directory is not None else cache_dir()
    if index_key is None:
        index_key = fast_key(functions, "lib", name, cc, *flags)
    if index_key and not force:
        hit = indexed_library(index_key, directory)
        if hit is not None:
            if library_holds(hit[0], functions):
                return CompileInfo(hit[0], True, time.perf_counter() - t0, 0.0, hit[1],
                                   [f.name() for f in functions])
            _distrusted(hit[0], name)
    info = _build_by_source(functions, name, flags, directory, force, cc, t0, root)
    if index_key:
        index_put("lib", index_key, f"{info.library.name} {info.source_bytes}", directory)
    return info


def generate_c(functions: Sequence[ca.Function], folder: Path, filename: str) -> Path:
    """CasADi's C for ``functions`` (one file, no header) written as ``folder/filename``.

    CasADi's CodeGenerator writes into the working directory, so it runs from ``folder``.
    """
    cg = ca.CodeGenerator(filename, {"with_header": False})
    for f in functions:
        cg.add(f)
    old = os.getcwd()
    os.chdir(folder)
    try:
        cg.generate()
    finally:
        os.chdir(old)
    return Path(folder, filename)


def _build_by_source(functions, name, flags, directory, force, cc, t0, root) -> CompileInfo:
    """The library of ``functions`` found or built by the SHA-256 of their generated C."""
    with tempfile.TemporaryDirectory(prefix="formlearn_sym-build-") as tmp:
        cfile = "fl_library.c"
        src = generate_c(functions, Path(tmp), cfile).read_bytes()
        codegen_s = time.perf_counter() - t0
        key = hashlib.sha256(src + " ".join([cc, *flags, ca.__version__]).encode()).hexdigest()[:20]
        lib_name = f"{_file_prefix(name)}_{key}.so"
        for folder in dict.fromkeys([root, *([_fallback_root] if _fallback_root else [])]):
            state = None if force else _verified(folder / lib_name)
            if state:
                return CompileInfo(folder / lib_name, True, codegen_s, 0.0, len(src),
                                   [f.name() for f in functions])
            if state is False:
                warnings.warn(f"cached library {folder / lib_name} failed its checksum "
                              "(truncated or replaced); rebuilding it", CacheWarning, stacklevel=4)
        t1 = time.perf_counter()
        log.info("compiling %s", name, extra={"fl_event": "compile_start", "fl_name": name,
                                               "fl_bytes": len(src)})
        tmp_lib = Path(tmp, "fl_library.so")
        try:
            proc = subprocess.run([cc, *flags, cfile, "-o", tmp_lib.name, "-lm"], cwd=tmp,
                                  capture_output=True, text=True)
        except OSError as exc:
            raise CompileError(f"cannot run the C compiler {cc}: {exc.strerror or exc}") from None
        if proc.returncode != 0:
            raise CompileError(f"{cc} failed on generated {cfile}:\n{proc.stderr[-4000:]}")
        lib = _writable(root) / lib_name
        try:
            install_library(tmp_lib, lib)
        except OSError as exc:
            raise CompileError(f"cannot write {lib}: {exc.strerror or exc}") from None
        compile_s = time.perf_counter() - t1
        log.info("compiled %s", name, extra={"fl_event": "compile_end", "fl_name": name,
                                              "fl_seconds": compile_s})
    return CompileInfo(lib, False, codegen_s, compile_s, len(src), [f.name() for f in functions])

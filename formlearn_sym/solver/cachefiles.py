"""The files of the compile cache: where it is, which files are its own, info and clear.

The cache (:func:`cache_dir`) holds the shared libraries of :mod:`formlearn_sym.solver.compile`
(``<name>_<20 hex>.so``, each with a ``.sha256`` beside it naming it), the export builds
(``export/lib<units>_<16 hex>.so``), the index (``index/<kind>_<40 hex>.idx``, its first
line a checksum) and temporary files (``.fl-tmp-*``). :func:`cache_info` and
:func:`clear_cache` count and remove those and nothing else: a sub-folder that is a symbolic
link is never entered, not even if it is swapped for one meanwhile (every folder is opened
without following links and examined through its descriptor), only regular files of this
user are taken, and a library counts only when its checksum file names it.
:func:`cache_subdir` gives the sub-folders the cache writes into, never a link out of it.
"""

from __future__ import annotations

import os
import re
import stat
from dataclasses import dataclass
from pathlib import Path

__all__ = ["CacheInfo", "cache_dir", "cache_info", "clear_cache", "cache_subdir", "INDEX_DIR",
           "LIB_RE", "EXPORT_RE", "INDEX_RE", "TMP_PREFIX"]

#: Names of the network libraries, the export builds and the index entries.
LIB_RE = re.compile(r"^[^/]+_[0-9a-f]{20}\.so$")
EXPORT_RE = re.compile(r"^lib[A-Za-z0-9_]+_[0-9a-f]{16}\.so$")
INDEX_RE = re.compile(r"^[a-z_]+_[0-9a-f]{40}\.idx$")
#: Prefix of the temporary files the cache writes (then renames).
TMP_PREFIX = ".fl-tmp-"
INDEX_DIR = "index"


@dataclass(frozen=True)
class CacheInfo:
    """The compile cache folder and what formlearn_sym keeps in it.

    Attributes
    ----------
    path : Path
        The folder (:func:`cache_dir`).
    n_libraries : int
        Shared libraries (network right-hand sides and exported firmware builds).
    total_bytes : int
        Size of all files counted, checksums included.
    """

    path: Path
    n_libraries: int
    total_bytes: int


def cache_dir() -> Path:
    """``$FORMLEARN_CACHE``, else ``$XDG_CACHE_HOME/formlearn_sym``, else ``~/.cache/formlearn_sym``.

    A relative ``XDG_CACHE_HOME`` is ignored, as the XDG base directory specification
    requires.
    """
    env = os.environ.get("FORMLEARN_CACHE")
    if env:
        return Path(env)
    xdg = os.environ.get("XDG_CACHE_HOME")
    if xdg and os.path.isabs(xdg):
        return Path(xdg) / "formlearn_sym"
    return Path.home() / ".cache" / "formlearn_sym"


def _owned_files(root: Path, remove: bool = False) -> tuple[list[Path], int]:
    """The files of ``root`` (and of its ``export/`` and ``index/``) that formlearn_sym wrote,
    and their total size; with ``remove``, removed as they are found.

    The sub-folders are opened relative to the cache folder without following links
    (``O_NOFOLLOW``), and every file is examined and removed through its folder's descriptor:
    a sub-folder that is a symbolic link is never entered, even if it is swapped for one
    meanwhile. Only regular files of this user with the names this package gives are
    taken; other files, links and folders are left alone.
    """
    out: list[Path] = []
    size = 0
    flags = os.O_RDONLY | getattr(os, "O_DIRECTORY", 0) | getattr(os, "O_NOFOLLOW", 0)
    try:
        root_fd = os.open(root, os.O_RDONLY | getattr(os, "O_DIRECTORY", 0))
    except OSError:
        return out, size
    try:
        for sub, pattern in ((None, LIB_RE), ("export", EXPORT_RE), (INDEX_DIR, INDEX_RE)):
            try:
                fd = root_fd if sub is None else os.open(sub, flags, dir_fd=root_fd)
            except OSError:  # absent, not a folder, or a link: not entered
                continue
            try:
                folder = root if sub is None else root / sub
                names = os.listdir(fd)
                regular = {n: st for n in names if (st := _regular(n, fd)) is not None}
                # decided before anything is removed: a library is known by its checksum file
                chosen = [(n, st) for n, st in regular.items()
                          if _written_here(n, pattern, regular, fd)]
                for name, st in chosen:
                    if remove:
                        try:
                            os.unlink(name, dir_fd=fd)
                        except OSError:
                            continue
                    out.append(folder / name)
                    size += st.st_size
            finally:
                if fd != root_fd:
                    os.close(fd)
    finally:
        os.close(root_fd)
    return out, size


def _regular(name: str, fd: int):
    """lstat of ``name`` in the folder ``fd`` if it is a regular file of this user, else None."""
    try:
        st = os.stat(name, dir_fd=fd, follow_symlinks=False)
    except OSError:
        return None
    return st if stat.S_ISREG(st.st_mode) and st.st_uid == os.getuid() else None


def _head(name: str, fd: int, n: int = 256) -> str:
    """The first ``n`` bytes of ``name`` in the folder ``fd`` as text ("" if unreadable)."""
    try:
        h = os.open(name, os.O_RDONLY | getattr(os, "O_NOFOLLOW", 0), dir_fd=fd)
    except OSError:
        return ""
    try:
        return os.read(h, n).decode("ascii", "replace")
    except OSError:
        return ""
    finally:
        os.close(h)


def _written_here(name: str, pattern, regular: dict, fd: int) -> bool:
    """Whether the cache wrote ``name``: its name, and what the cache puts beside or in it.

    A library counts when its ``.sha256`` names it, a checksum file when it names a library
    of the pattern, an index entry when it starts with its 64-digit checksum line, a
    temporary file by its prefix.
    """
    if name.startswith(TMP_PREFIX):
        return True
    if name.endswith(".so.sha256"):
        fields = _head(name, fd).split()
        return bool(pattern.match(name[:-7])) and len(fields) == 2 and fields[1] == name[:-7]
    if not pattern.match(name):
        return False
    if name.endswith(".idx"):
        return re.match(r"^[0-9a-f]{64}\n", _head(name, fd, 65)) is not None
    side = name + ".sha256"
    if side not in regular:
        return False
    fields = _head(side, fd).split()
    return len(fields) == 2 and fields[1] == name


def cache_info(directory: Path | None = None) -> CacheInfo:
    """Where the compile cache is, how many libraries it holds and their size in bytes."""
    root = Path(directory) if directory is not None else cache_dir()
    files, size = _owned_files(root)
    return CacheInfo(root, sum(p.suffix == ".so" for p in files), size)


def clear_cache(directory: Path | None = None) -> CacheInfo:
    """Remove the files formlearn_sym wrote into the cache folder, and nothing else.

    Other files, folders and symbolic links there are left alone, and a sub-folder that is a
    link is not followed (see :func:`_owned_files`).

    Returns
    -------
    CacheInfo
        What was removed (its path, number of libraries and bytes).
    """
    root = Path(directory) if directory is not None else cache_dir()
    files, size = _owned_files(root, remove=True)
    return CacheInfo(root, sum(p.suffix == ".so" for p in files), size)


def cache_subdir(root: Path, name: str) -> Path | None:
    """``root/name``, created if needed, if it is a real folder inside ``root``; None if it is
    a symbolic link or anything else (the cache never writes through a link out of itself)."""
    sub = Path(root) / name
    try:
        sub.mkdir(parents=True, exist_ok=True)
        st = sub.lstat()
        if stat.S_ISDIR(st.st_mode) and sub.resolve(strict=True).parent == Path(root).resolve(strict=True):
            return sub
    except (OSError, RuntimeError):
        return None
    return None

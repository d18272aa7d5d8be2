"""Output folders a command owns: checked, staged, locked, committed.

A command that writes several files into a folder the user named (``formlearn run
--out``, ``formlearn codegen --out``) never leaves that folder half-old, half-new:

1. :func:`prepare_output_dir` checks the path (a folder or creatable, writable) and turns
   every ``OSError`` into an :class:`~formlearn_sym.errors.OutputError` naming the path;
2. :class:`OutputLock` makes the folder one process's at a time (a second process gets an
   ``OutputError`` naming the owner's pid);
3. the new files are written into a staging folder *inside* it (same file system, so the
   final moves are renames, which need no space), and only then
4. moved over the old ones; files are deleted only if they are plain names inside the
   folder (:func:`member`), so no manifest or file list can point a deletion elsewhere.
"""

from __future__ import annotations

import errno
import json
import os
import re
import secrets
import shutil
from pathlib import Path
from typing import Iterable

from .errors import OutputError

__all__ = ["prepare_output_dir", "member", "new_staging_dir", "remove_stale_staging",
           "OutputLock", "STAGING_PREFIX"]

#: Name prefix of staging folders; a folder with this prefix found while holding the lock
#: is left over from a killed process and is removed.
STAGING_PREFIX = ".formlearn-staging-"

_PLAIN = re.compile(r"^[A-Za-z0-9_][A-Za-z0-9_.\-]{0,200}$")


def _why(exc: OSError) -> str:
    if exc.errno == errno.ENOSPC:
        return "no space left on the device"
    if exc.errno in (errno.EACCES, errno.EPERM, errno.EROFS):
        return "not writable (permission denied or read-only file system)"
    return exc.strerror or str(exc)


def prepare_output_dir(path: str | os.PathLike, what: str = "output folder") -> Path:
    """Create ``path`` if needed and check that it is a writable folder.

    Raises
    ------
    OutputError
        If ``path`` names a file, cannot be created, or is not writable.
    """
    out = Path(path)
    if out.exists() and not out.is_dir():
        raise OutputError(f"{what} {out} exists and is not a folder")
    try:
        out.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        raise OutputError(f"cannot create the {what} {out}: {_why(exc)}") from None
    if not os.access(out, os.W_OK | os.X_OK):
        raise OutputError(f"{what} {out} is not writable")
    return out


def member(folder: Path, name: str) -> Path | None:
    """``folder / name`` if ``name`` is a plain file name that stays inside ``folder``.

    ``None`` for anything else (``../x``, absolute paths, sub-paths, hidden names):
    names read from files a user can edit (an old manifest) must never reach outside.
    """
    if not isinstance(name, str) or not _PLAIN.match(name) or name in (".", ".."):
        return None
    p = folder / name
    try:
        if p.resolve().parent != folder.resolve():  # a symlink pointing elsewhere
            return None
    except (OSError, RuntimeError):
        return None
    return p


def new_staging_dir(out: Path) -> Path:
    """A fresh staging folder inside ``out`` (raises OutputError on a full or read-only disk)."""
    d = out / f"{STAGING_PREFIX}{os.getpid()}-{secrets.token_hex(4)}"
    try:
        d.mkdir()
    except OSError as exc:
        raise OutputError(f"cannot write into {out}: {_why(exc)}") from None
    return d


def remove_stale_staging(out: Path, keep: Iterable[Path] = ()) -> None:
    """Remove staging folders of killed processes (call while holding the lock)."""
    keep = {Path(k).resolve() for k in keep}
    for p in out.glob(STAGING_PREFIX + "*"):
        if p.is_dir() and not p.is_symlink() and p.resolve() not in keep:
            shutil.rmtree(p, ignore_errors=True)


class OutputLock:
    """Exclusive ownership of an output folder for the life of a ``with`` block.

    An advisory ``flock`` on ``<out>/.formlearn.lock`` (released by the kernel when the
    process dies, so ``kill -9`` leaves no stale lock) plus the owner's pid and command
    in the file, for the message the second process prints.

    Parameters
    ----------
    out : Path
        The folder.
    command : str
        What holds it (``"formlearn run"``), written into the lock file.
    """

    NAME = ".formlearn.lock"

    def __init__(self, out: Path, command: str = "formlearn"):
        from filelock import FileLock

        self.out = Path(out)
        self.path = self.out / self.NAME
        self.command = command
        self._lock = FileLock(str(self.path), timeout=0, mode=0o666)

    def owner(self) -> str:
        """The holder as text (``"pid 1234 (formlearn run)"``), or ``"another process"``."""
        try:
            info = json.loads((self.out / ".formlearn.owner").read_text())
            return f"pid {int(info['pid'])} ({str(info.get('command', ''))[:80]})"
        except (OSError, ValueError, KeyError, TypeError):
            return "another process"

    def __enter__(self) -> "OutputLock":
        from filelock import Timeout

        try:
            self._lock.acquire()
        except Timeout:
            raise OutputError(f"{self.out} is in use by {self.owner()}; wait for it to finish "
                              f"or choose another --out") from None
        except OSError as exc:
            raise OutputError(f"cannot lock {self.out}: {_why(exc)}") from None
        try:
            (self.out / ".formlearn.owner").write_text(
                json.dumps({"pid": os.getpid(), "command": self.command}) + "\n")
        except OSError:
            pass  # the owner note is only for the message; the flock is what counts
        return self

    def __exit__(self, *exc) -> None:
        try:
            (self.out / ".formlearn.owner").unlink(missing_ok=True)
        except OSError:
            pass
        self._lock.release()

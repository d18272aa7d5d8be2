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
           "OutputLock", "STAGING_PREFIX", "commit_run_set", "resume_commit"]

#: Name prefix of staging folders; a folder with this prefix found while holding the lock
#: is left over from a killed process and is removed.
STAGING_PREFIX = ".formlearn-staging-"

_STAGING_NAME = re.compile(re.escape(STAGING_PREFIX) + r"[0-9]+-[0-9a-f]{8}$")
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
        self._lock = FileLock(str(self.path), timeout=0)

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


_JOURNAL = ".formlearn-commit.json"


def commit_run_set(out: Path, stage: Path, names: Iterable[str], keep_previous: bool) -> None:
    """Move the files ``names`` of ``stage`` over those of ``out``; idempotent, journalled.

    With ``keep_previous`` the set now in ``out`` is first moved into ``out/previous/``
    (replacing an older one), so a failed or interrupted re-run does not destroy the last
    good results; without it the old set (and ``previous/``) is removed. Names of the set
    that the new run did not produce (figures after ``--no-figures``) do not survive as
    stale files. A process killed half-way leaves the journal ``.formlearn-commit.json``;
    :func:`resume_commit` (called by the next owner) finishes the same commit.
    """
    names = [n for n in names if member(out, n) is not None]
    journal = {"stage": stage.name, "names": names, "keep_previous": bool(keep_previous),
               "produced": [n for n in names if (stage / n).exists()],
               "phase": "previous" if keep_previous else "replace"}
    _write_journal(out, journal)
    _run_commit(out, journal)


def resume_commit(out: Path) -> None:
    """Finish a commit that a killed process left half-done (see :func:`commit_run_set`)."""
    try:
        journal = json.loads((out / _JOURNAL).read_text())
        name = str(journal["stage"])
        stage = out / name if _STAGING_NAME.match(name) else None  # only our own staging
    except FileNotFoundError:
        return
    except (OSError, ValueError, KeyError, TypeError):
        stage = None
    if stage is None or not stage.is_dir():
        (out / _JOURNAL).unlink(missing_ok=True)  # nothing left to move: the commit was done
        return
    _run_commit(out, journal)


def _write_journal(out: Path, journal: dict) -> None:
    tmp = out / (_JOURNAL + ".tmp")
    tmp.write_text(json.dumps(journal))
    os.replace(tmp, out / _JOURNAL)


def _remove(p: Path) -> None:
    if p.is_dir() and not p.is_symlink():
        shutil.rmtree(p)
    elif p.exists() or p.is_symlink():
        p.unlink()


def _run_commit(out: Path, journal: dict) -> None:
    stage = out / journal["stage"]
    names = [n for n in journal["names"] if member(out, n) is not None]
    if journal["phase"] == "previous":
        # the old set moves into previous.new/, which becomes previous/ in one rename
        pnew = out / ".formlearn-previous-new"
        pnew.mkdir(exist_ok=True)
        for n in names:
            if (out / n).exists():
                _remove(pnew / n)
                os.replace(out / n, pnew / n)
        _remove(out / "previous")
        os.replace(pnew, out / "previous")
        journal = dict(journal, phase="replace")
        _write_journal(out, journal)
    elif not journal["keep_previous"]:
        _remove(out / "previous")
    produced = set(journal.get("produced", ()))
    for n in names:
        if n not in produced:
            _remove(out / n)  # stale: the new run did not write it
        elif (stage / n).exists():  # not yet moved (a resumed commit skips the moved ones)
            _remove(out / n)
            os.replace(stage / n, out / n)
    shutil.rmtree(stage, ignore_errors=True)
    (out / _JOURNAL).unlink(missing_ok=True)

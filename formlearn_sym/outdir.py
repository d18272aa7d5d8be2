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
from .interrupts import signals_held

__all__ = ["prepare_output_dir", "member", "new_staging_dir", "remove_stale_staging",
           "OutputLock", "STAGING_PREFIX", "commit_run_set", "resume_commit", "PREVIOUS_MODES"]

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
    in ``.formlearn.owner``, for the message the second process prints. On POSIX the lock
    file is removed when the block ends (while still locked; a process that opened the
    file just before finds it unlinked after its own flock and takes the new one), so a
    finished command leaves no empty file behind; elsewhere it stays.

    Parameters
    ----------
    out : Path
        The folder.
    command : str
        What holds it (``"formlearn run"``), written into the lock file.
    """

    NAME = ".formlearn.lock"

    def __init__(self, out: Path, command: str = "formlearn"):
        self.out = Path(out)
        self.path = self.out / self.NAME
        self.command = command
        self._fd: int | None = None
        self._lock = None
        try:
            import fcntl  # noqa: F401
        except ImportError:  # not POSIX: filelock's own lock (the file stays)
            from filelock import FileLock

            self._lock = FileLock(str(self.path), timeout=0)

    def _flock(self) -> None:
        """Lock ``self.path`` (POSIX), taking a fresh file if the previous owner removed it."""
        import fcntl

        for _ in range(5):
            try:
                fd = os.open(self.path, os.O_RDWR | os.O_CREAT, 0o644)
            except OSError as exc:
                raise OutputError(f"cannot lock {self.out}: {_why(exc)}") from None
            try:
                fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
            except BlockingIOError:
                os.close(fd)
                raise OutputError(f"{self.out} is in use by {self.owner()}; wait for it to "
                                  f"finish or choose another --out") from None
            except OSError as exc:
                os.close(fd)
                raise OutputError(f"cannot lock {self.out}: {_why(exc)}") from None
            try:
                same = os.fstat(fd).st_ino == os.stat(self.path).st_ino
            except OSError:
                same = False
            if same:
                self._fd = fd
                return
            os.close(fd)  # the file was removed between our open and our lock: again
        raise OutputError(f"{self.out} is in use by {self.owner()}; wait for it to finish or "
                          f"choose another --out")

    def owner(self) -> str:
        """The holder as text (``"pid 1234 (formlearn run)"``), or ``"another process"``."""
        try:
            info = json.loads((self.out / ".formlearn.owner").read_text())
            return f"pid {int(info['pid'])} ({str(info.get('command', ''))[:80]})"
        except (OSError, ValueError, KeyError, TypeError):
            return "another process"

    def __enter__(self) -> "OutputLock":
        if self._lock is None:
            self._flock()
        else:
            from filelock import Timeout

            try:
                self._lock.acquire()
            except Timeout:
                raise OutputError(f"{self.out} is in use by {self.owner()}; wait for it to "
                                  f"finish or choose another --out") from None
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
        if self._lock is not None:
            self._lock.release()
            return
        try:
            self.path.unlink(missing_ok=True)  # still ours: the flock is held until the close
        except OSError:
            pass
        fd, self._fd = self._fd, None
        if fd is not None:
            os.close(fd)


_JOURNAL = ".formlearn-commit.json"


#: What :func:`commit_run_set` does with ``out/previous/``: ``"move"`` the set now in
#: ``out`` there (it replaces an older one), ``"keep"`` it as it is, ``"drop"`` it.
PREVIOUS_MODES = ("move", "keep", "drop")


def commit_run_set(out: Path, stage: Path, names: Iterable[str], keep_previous: bool = False,
                   previous: str | None = None) -> None:
    """Move the files ``names`` of ``stage`` over those of ``out``; idempotent, journalled.

    ``previous`` (one of :data:`PREVIOUS_MODES`) says what happens to ``out/previous/``:
    ``"move"`` first moves the set now in ``out`` there (replacing an older one), so a
    failed or interrupted re-run does not destroy the last good results; ``"keep"`` leaves
    it as it is (a second failed re-run after a good one: the good run stays in
    ``previous/``); ``"drop"`` removes it with the old set. Without ``previous``,
    ``keep_previous`` chooses ``"move"`` (true) or ``"drop"``. Names of the set that the
    new run did not produce (figures after ``--no-figures``) do not survive as stale
    files. A process killed half-way leaves the journal ``.formlearn-commit.json``;
    :func:`resume_commit` (called by the next owner) finishes the same commit.
    """
    mode = previous if previous is not None else ("move" if keep_previous else "drop")
    if mode not in PREVIOUS_MODES:
        raise ValueError(f"previous must be one of {PREVIOUS_MODES}, got {mode!r}")
    names = [n for n in names if member(out, n) is not None]
    journal = {"stage": stage.name, "names": names, "keep_previous": mode != "drop",
               "previous": mode, "produced": [n for n in names if (stage / n).exists()],
               "phase": "previous" if mode == "move" else "replace"}
    # a stop signal meanwhile waits for the end of the commit: the folder is never half-moved
    with signals_held():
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
    with signals_held():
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
    elif journal.get("previous", "move" if journal.get("keep_previous") else "drop") == "drop":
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

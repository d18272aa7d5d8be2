"""Signals that end a run: SIGINT, SIGTERM and SIGHUP all end it the same way.

Ctrl-C raises ``KeyboardInterrupt`` (Python's own handler, which the simulation turns into
a clean stop at the next chunk); :func:`ending_signals` makes SIGTERM and SIGHUP raise
:class:`~formlearn_sym.errors.Interrupted` — a ``KeyboardInterrupt`` carrying the signal
number — so every path that keeps partial results on Ctrl-C keeps them for these too,
and the command exits ``128 + signal``.
"""

from __future__ import annotations

import contextlib
import signal
import threading
from typing import Iterator

from .errors import Interrupted

__all__ = ["ending_signals", "signal_of", "signal_name"]

_ENDING = tuple(s for s in (getattr(signal, "SIGTERM", None), getattr(signal, "SIGHUP", None))
                if s is not None)


def _raise(signum, frame):
    raise Interrupted(signum)


@contextlib.contextmanager
def ending_signals() -> Iterator[None]:
    """Within the block, SIGTERM and SIGHUP raise :class:`Interrupted` (main thread only)."""
    if threading.current_thread() is not threading.main_thread():
        yield
        return
    old = {s: signal.signal(s, _raise) for s in _ENDING}
    try:
        yield
    finally:
        for s, h in old.items():
            signal.signal(s, h)


def signal_of(exc: BaseException) -> int:
    """The signal number behind a ``KeyboardInterrupt`` (SIGINT unless it says otherwise)."""
    return int(getattr(exc, "signum", signal.SIGINT))


def signal_name(signum: int) -> str:
    """``"SIGTERM"`` for 15, and so on."""
    try:
        return signal.Signals(signum).name
    except ValueError:
        return f"signal {signum}"

"""Time in tests that must pass on a loaded machine.

A test that bounds how long something takes bounds its CPU time (this process's and that of
every child process it waited for, gcc included), not the wall clock: the CPU time of a
computation hardly changes when other work shares the cores, the wall time grows with the
load. Timeouts of subprocesses are hang guards (:data:`HANG_S`), never timing requirements.
"""

from __future__ import annotations

import contextlib
import resource
import signal
import threading
from dataclasses import dataclass

__all__ = ["HANG_S", "CpuClock", "cpu_clock", "deadline"]

#: Timeout of a subprocess or wait that would otherwise hang a test forever: far above what
#: the slowest such step takes on a loaded 2-core machine with a cold compile cache.
HANG_S = 900.0


def _cpu_now() -> float:
    me = resource.getrusage(resource.RUSAGE_SELF)
    kids = resource.getrusage(resource.RUSAGE_CHILDREN)
    return me.ru_utime + me.ru_stime + kids.ru_utime + kids.ru_stime


@dataclass
class CpuClock:
    """CPU seconds since :func:`cpu_clock` started it (this process and its waited-for children)."""

    start: float

    def elapsed(self) -> float:
        return _cpu_now() - self.start


def cpu_clock() -> CpuClock:
    """Start a :class:`CpuClock`; ``clock.elapsed()`` reads it."""
    return CpuClock(_cpu_now())


@contextlib.contextmanager
def deadline(seconds: int):
    """Raise TimeoutError in the block after ``seconds`` (SIGALRM; a no-op where there is
    none, or off the main thread): a hang guard for code that never returned before a fix."""
    if not hasattr(signal, "SIGALRM") or threading.current_thread() is not threading.main_thread():
        yield
        return

    def expire(signum, frame):
        raise TimeoutError(f"no answer within {seconds} s")

    previous = signal.signal(signal.SIGALRM, expire)
    signal.alarm(seconds)
    try:
        yield
    finally:
        signal.alarm(0)
        signal.signal(signal.SIGALRM, previous)

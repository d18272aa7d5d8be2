"""What a command says while the compiler runs: what it builds, how long that should take.

A first run of a scenario's structure compiles its libraries (seconds for the low-rank
kernels, minutes for CVODES' whole right-hand side with its Jacobian); later runs load them
from the cache. :mod:`formlearn_sym.solver.compile` announces every compiler run on the
``formlearn_sym.compile`` logger; :func:`compile_notices` prints one line when a build starts
(its size and an estimate) and one when it ends, and on a terminal a live count of the
seconds in between.

The estimate is the build's size over the rate of the last build on this machine (kept in
the compile cache's index; :data:`DEFAULT_RATE` before the first one), so it follows the
machine and its load.
"""

from __future__ import annotations

import contextlib
import hashlib
import logging
import sys
import threading
import time
from typing import Iterator

__all__ = ["compile_notices", "DEFAULT_RATE", "estimate_seconds"]

#: Bytes of C per second of gcc -O2 before a build was timed here (measured on the shared
#: 2-core development machine: 124 kB of low-rank kernels in 3.5-5.3 s).
DEFAULT_RATE = 30e3
_RATE_KEY = hashlib.sha256(b"formlearn_sym compile rate").hexdigest()[:40]


def _rate() -> float:
    from ..solver.compile import index_get

    try:
        r = float(index_get("compile_rate", _RATE_KEY) or DEFAULT_RATE)
    except ValueError:
        r = DEFAULT_RATE
    return r if r > 0 else DEFAULT_RATE


def _keep_rate(n_bytes: int, seconds: float) -> None:
    from ..solver.compile import index_put

    if seconds > 0.5 and n_bytes > 10_000:  # tiny builds time the start-up, not the rate
        index_put("compile_rate", _RATE_KEY, repr(n_bytes / seconds))


def estimate_seconds(n_bytes: int) -> float:
    """How long gcc should take for ``n_bytes`` of C here (the last measured rate)."""
    return max(1.0, n_bytes / _rate())


class _Notices(logging.Handler):
    """Prints the compiler runs of :mod:`formlearn_sym.solver.compile` as they happen."""

    def __init__(self, prefix: str, live: bool):
        super().__init__(logging.INFO)
        self.prefix, self.live = prefix, live
        self._started: dict[str, tuple[float, int]] = {}
        self._stop: threading.Event | None = None
        self._thread: threading.Thread | None = None

    def _say(self, text: str) -> None:
        print(f"{self.prefix}: note: {text}", file=sys.stderr, flush=True)

    def emit(self, record: logging.LogRecord) -> None:
        event, name = getattr(record, "fl_event", None), getattr(record, "fl_name", "?")
        if event == "compile_start":
            n = int(getattr(record, "fl_bytes", 0))
            self._started[name] = (time.perf_counter(), n)
            self._say(f"compiling {name} ({n / 1e3:.0f} kB of C; about "
                      f"{estimate_seconds(n):.0f} s here, once: later runs load it from the cache)")
            if self.live:
                self._tick(name)
        elif event == "compile_end":
            self._halt()
            t0, n = self._started.pop(name, (time.perf_counter(), 0))
            seconds = float(getattr(record, "fl_seconds", time.perf_counter() - t0))
            _keep_rate(n, seconds)
            self._say(f"compiled {name} in {seconds:.1f} s")

    def _tick(self, name: str) -> None:
        """A live count of the seconds on the terminal until the build ends."""
        self._halt()
        stop, t0 = threading.Event(), time.perf_counter()

        def run() -> None:
            while not stop.wait(1.0):
                sys.stderr.write(f"\r  compiling {name}: {time.perf_counter() - t0:.0f} s ")
                sys.stderr.flush()
            sys.stderr.write("\r\033[K")
            sys.stderr.flush()

        self._stop, self._thread = stop, threading.Thread(target=run, daemon=True)
        self._thread.start()

    def _halt(self) -> None:
        if self._stop is not None:
            self._stop.set()
            self._thread.join(timeout=2.0)
            self._stop = self._thread = None


@contextlib.contextmanager
def compile_notices(prefix: str = "formlearn", live: bool = False) -> Iterator[None]:
    """Print what the compiler builds while inside (``live``: a ticking count on a terminal)."""
    logger = logging.getLogger("formlearn_sym.compile")
    handler = _Notices(prefix, live)
    old = logger.level
    logger.addHandler(handler)
    logger.setLevel(logging.INFO)
    try:
        yield
    finally:
        handler._halt()
        logger.removeHandler(handler)
        logger.setLevel(old)

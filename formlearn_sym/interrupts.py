"""Signals that end a run (SIGINT, SIGTERM, SIGHUP) turned into a clean stop.

While a :class:`StopSignals` block is active, the first such signal only sets
:attr:`StopSignals.received` to its number: the simulation loop finishes its chunk and
returns with status ``"interrupted"`` and every sample so far. A second signal raises
:class:`SignalInterrupt` (a KeyboardInterrupt carrying the signal number) at once. A
caller exits with ``128 + signal`` (:class:`formlearn_sym.errors.ExitCode`).

Handlers are installed only in the main thread, over any disposition but "ignore" (a
caller's own handler, e.g. one that raises to end a command, is suspended: inside
CasADi an exception from it would surface as an integrator failure and lose the signal);
the previous handlers are restored on exit. Blocks nest: a caller can wrap a whole
pipeline in ``StopSignals(defer=False)`` (a signal between simulations raises
:class:`SignalInterrupt` at once) while each simulation inside stops at the end of its
chunk.
"""

from __future__ import annotations

import signal
import threading

from .errors import Interrupted, signal_name

__all__ = ["STOP_SIGNALS", "SignalInterrupt", "StopSignals", "signal_of", "signal_name"]

#: The signals that end a run, where the platform has them.
STOP_SIGNALS = tuple(getattr(signal, n) for n in ("SIGINT", "SIGTERM", "SIGHUP") if hasattr(signal, n))


#: A stop signal that must take effect at once (``signum`` is its number): the one
#: exception type of :mod:`formlearn_sym.errors`, so callers catch a single class.
SignalInterrupt = Interrupted


def signal_of(exc: BaseException) -> int:
    """The signal number behind a ``KeyboardInterrupt`` (SIGINT unless it names another)."""
    return int(getattr(exc, "signum", signal.SIGINT))




class StopSignals:
    """Context manager: the first stop signal is recorded, a second one interrupts.

    Attributes
    ----------
    received : int or None
        Number of the first stop signal received inside the block.
    defer : bool
        While False, even the first signal raises :class:`SignalInterrupt` (use it
        around work that cannot stop at a clean point, e.g. compiling).
    """

    def __init__(self, defer: bool = True):
        self.received: int | None = None
        self.defer = defer
        self._old: dict[int, object] = {}

    def _handler(self, signum, frame):
        if self.received is not None or not self.defer:
            self.received = self.received or signum
            raise SignalInterrupt(signum)
        self.received = signum

    def __enter__(self) -> "StopSignals":
        if threading.current_thread() is threading.main_thread():
            for s in STOP_SIGNALS:
                old = signal.getsignal(s)
                if old is not None and old != signal.SIG_IGN:
                    self._old[s] = signal.signal(s, self._handler)
        return self

    def __exit__(self, *exc) -> None:
        for s, old in self._old.items():
            signal.signal(s, old)
        self._old.clear()

    @property
    def name(self) -> str | None:
        """``"SIGTERM"`` etc. for :attr:`received`."""
        return None if self.received is None else signal.Signals(self.received).name

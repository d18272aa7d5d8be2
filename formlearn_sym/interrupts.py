"""Signals that end a run (SIGINT, SIGTERM, SIGHUP) turned into a clean stop.

While a :class:`StopSignals` block is active, the first such signal only sets
:attr:`StopSignals.received` to its number: the simulation loop finishes its chunk and
returns with status ``"interrupted"`` and every sample so far. A second signal raises
:class:`SignalInterrupt` (a KeyboardInterrupt carrying the signal number) at once. A
caller exits with ``128 + signal`` (:class:`formlearn_sym.errors.ExitCode`).

Handlers are installed only in the main thread, over any disposition but "ignore" (a
caller's own handler, e.g. one that raises to end a command, is suspended: inside
CasADi an exception from it would surface as an integrator failure and lose the signal);
the previous handlers are restored on exit. A signal that must raise but arrives while
CasADi's Python wrappers run is sent again a moment later instead (CasADi calls back into
its wrappers while choosing an overload and clears whatever they raise: the interrupt would
be lost and the command run to its end). Blocks nest: a caller can wrap a whole
pipeline in ``StopSignals(defer=False)`` (a signal between simulations raises
:class:`SignalInterrupt` at once) while each simulation inside stops at the end of its
chunk.
"""

from __future__ import annotations

import signal
import threading

from .errors import Interrupted, signal_name

__all__ = ["STOP_SIGNALS", "SignalInterrupt", "StopSignals", "signals_held", "signal_of", "signal_name"]

#: The signals that end a run, where the platform has them.
STOP_SIGNALS = tuple(getattr(signal, n) for n in ("SIGINT", "SIGTERM", "SIGHUP") if hasattr(signal, n))


#: A stop signal that must take effect at once (``signum`` is its number): the one
#: exception type of :mod:`formlearn_sym.errors`, so callers catch a single class.
SignalInterrupt = Interrupted


def signal_of(exc: BaseException) -> int:
    """The signal number behind a ``KeyboardInterrupt`` (SIGINT unless it names another)."""
    return int(getattr(exc, "signum", signal.SIGINT))


#: Delay before a signal that arrived inside CasADi's Python wrappers is sent again (s).
RESEND_DELAY_S = 0.02


def _inside_casadi(frame) -> bool:
    """Whether ``frame`` (where a signal handler interrupted) is CasADi's Python code."""
    name = frame.f_globals.get("__name__", "") if frame is not None else ""
    return name == "casadi" or name.startswith("casadi.")


def _resend(signum: int) -> threading.Timer:
    """Send ``signum`` to this process again after :data:`RESEND_DELAY_S` (the timer, which
    the block cancels if it ends first)."""
    import os

    t = threading.Timer(RESEND_DELAY_S, os.kill, (os.getpid(), signum))
    t.daemon = True
    t.start()
    return t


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
        self._timer: threading.Timer | None = None  # a signal being sent again

    def _handler(self, signum, frame):
        if self._timer is not None:
            # the signal sent again (or one more while it was pending): the same interrupt,
            # raised now if the block still wants it at once, else left to the chunk loop
            self._timer = None
            if self.defer:
                return
        if self.received is not None or not self.defer:
            self.received = self.received or signum
            if _inside_casadi(frame):
                # CasADi's wrappers call back into Python while choosing an overload (a
                # ``shape`` property, say) and clear any exception raised there: raised now,
                # the interrupt would be lost and the run go on to its end. The signal is
                # sent again in a moment, to be raised outside CasADi.
                self._timer = _resend(signum)
                return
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
        if self._timer is not None:  # the interrupt was taken: no second signal after the block
            self._timer.cancel()
            self._timer = None
        for s, old in self._old.items():
            signal.signal(s, old)
        self._old.clear()

    @property
    def name(self) -> str | None:
        """``"SIGTERM"`` etc. for :attr:`received`."""
        return None if self.received is None else signal.Signals(self.received).name


class signals_held:
    """Context manager: the stop signals wait until the block ends, then take effect.

    For work that must not stop half-way, such as moving a run's files into its folder: a
    signal sent meanwhile (a user's second Ctrl-C, or one this module sends again, see
    :func:`_resend`) is recorded and raised again, in order, once the block is done, so the
    handlers in force then act on it. (Blocking the signal would not do: a signal sent to
    the process reaches whichever thread does not block it, and Python runs its handler in
    the main thread all the same.) Outside the main thread it does nothing.
    """

    def __enter__(self) -> "signals_held":
        self._old: dict[int, object] = {}
        self._held: list[int] = []
        if threading.current_thread() is threading.main_thread():
            for s in STOP_SIGNALS:
                old = signal.getsignal(s)
                if old is not None and old != signal.SIG_IGN:
                    self._old[s] = signal.signal(s, lambda signum, frame: self._held.append(signum))
        return self

    def __exit__(self, *exc) -> None:
        for s, old in self._old.items():
            signal.signal(s, old)
        self._old.clear()
        for s in self._held:
            signal.raise_signal(s)

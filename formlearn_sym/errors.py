"""Exception types of formlearn_sym.

Every error a user can cause carries the place it came from (a TOML path such as
``agents[2].delta[1]``) and the rule it broke, so the message can be acted on
without reading a traceback.
"""

from __future__ import annotations

import enum

__all__ = [
    "ExitCode",
    "FormlearnError",
    "ScenarioError",
    "SettingError",
    "KnowledgeError",
    "DivergenceError",
    "ResultsFileError",
    "OutputError",
    "Interrupted",
    "signal_name",
]


class ExitCode(enum.IntEnum):
    """Exit status of every ``formlearn`` subcommand.

    A script can tell a failed condition (``FAILS``) from bad input (``BAD_INPUT``), a
    diverged simulation (``DIVERGED``) and a bug in formlearn_sym itself (``BUG``). A run
    ended by a signal exits ``128 + signal number`` (``INTERRUPTED`` = 130 for SIGINT,
    143 for SIGTERM, 129 for SIGHUP).
    """

    OK = 0
    FAILS = 1
    BAD_INPUT = 2
    DIVERGED = 3
    BUG = 4
    INTERRUPTED = 130


class FormlearnError(Exception):
    """Base class of every error raised on purpose by formlearn_sym."""


class ScenarioError(FormlearnError, ValueError):
    """A scenario (TOML file or Python object) breaks a rule.

    Parameters
    ----------
    path : str
        Dotted TOML path of the offending field, e.g. ``"gains.K1"``.
    rule : str
        What the field must satisfy, in words.
    """

    def __init__(self, path: str, rule: str):
        self.path = path
        self.rule = rule
        super().__init__(f"{path}: {rule}" if path else rule)


class SettingError(ScenarioError):
    """An environment variable or argument of a run breaks a rule (exit code 2 like bad input).

    ``path`` is its name (``"$FORMLEARN_MAX_MEMORY_GB"``, ``"max_memory_gb"``).
    """


class KnowledgeError(FormlearnError, ValueError):
    """A stored knowledge file (learned weights) does not fit the scenario."""


class DivergenceError(FormlearnError, RuntimeError):
    """A simulation left its envelope or the integrator failed.

    Parameters
    ----------
    message : str
        Human-readable diagnosis (time, agent, state).
    diagnosis : dict
        The same as data: ``time``, ``agent``, ``state``, ``value``, ``reason`` and,
        where the integrator failed, ``solver_stats``.
    """

    def __init__(self, message: str, diagnosis: dict):
        self.diagnosis = diagnosis
        super().__init__(message)


class ResultsFileError(FormlearnError, ValueError):
    """A results file (``results.npz`` of ``formlearn run``) is missing or malformed."""


class OutputError(FormlearnError, OSError):
    """An output folder cannot be used: not a folder, not writable, full, in use, or foreign.

    Nothing inside it has been changed when this is raised.
    """


class Interrupted(KeyboardInterrupt):
    """A run ended by a signal (SIGINT, SIGTERM or SIGHUP).

    Parameters
    ----------
    signum : int
        The signal number; the command exits ``128 + signum``.
    """

    def __init__(self, signum: int):
        self.signum = int(signum)
        super().__init__(signal_name(self.signum))

    @property
    def exit_code(self) -> int:
        """128 + the signal number (130 for SIGINT: :attr:`ExitCode.INTERRUPTED`)."""
        return 128 + self.signum


def signal_name(signum: int) -> str:
    """``"SIGTERM"`` for 15, and so on."""
    import signal

    try:
        return signal.Signals(signum).name
    except ValueError:
        return f"signal {signum}"

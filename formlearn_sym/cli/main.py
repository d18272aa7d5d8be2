"""Command line: formlearn run | check | codegen | pil | fleet | sweep | presets | cache.

Exit codes (:class:`formlearn_sym.errors.ExitCode`): 0 success; 1 a checked condition
fails (``check``); 2 bad input or an unusable environment (the scenario, a weights file
or an output folder breaks a rule; the message names it); 3 the simulation diverged or
the integrator failed (the partial files are on disk); 4 a bug in formlearn_sym (one line
and the path of a log with the traceback); 128 + n a signal n ended the run (130 Ctrl-C,
143 SIGTERM, 129 SIGHUP; the partial files are on disk).
"""

from __future__ import annotations

import argparse
import math
import os
import sys
import time
import traceback
import warnings
from pathlib import Path
from typing import Sequence

# only the standard library and errors.py here: `formlearn --version` and `--help` must not
# pay for NumPy and CasADi (about 1.5 s); each subcommand imports what it needs
from ..errors import ExitCode

__all__ = ["main", "build_parser", "load_from_args", "add_scenario_arguments", "COMMANDS"]

EXIT_OK, EXIT_INPUT, EXIT_DIVERGED = ExitCode.OK, ExitCode.BAD_INPUT, ExitCode.DIVERGED

#: The subcommands and their one-line help, in the order ``formlearn --help`` lists them.
COMMANDS: dict[str, str] = {
    "run": "learn (16)(17), store (24), reuse (27); write summary, results, figures, report",
    "check": "Assumptions 1-2, Theorems 1-2, the lower layer (and partial PE from a run)",
    "codegen": "export the per-agent controllers and firmware step as C",
    "pil": "processor-in-the-loop: one agent's firmware step on an emulated Cortex-M (QEMU) "
           "against the host build",
    "fleet": "the firmware as a fleet of processes over Zenoh (lockstep or real time)",
    "sweep": "many runs over grids, seeds and digraphs, on Dask",
    "presets": "list the shipped presets",
    "cache": "show or clear the compile cache (compiled right-hand sides)",
}

_COMMAND = "formlearn"  # the prefix of every message: "formlearn <subcommand>"


def __getattr__(name: str):
    # the scenario arguments every subcommand shares, importable from here without
    # importing the scenario package (NumPy) with this module
    if name in ("add_scenario_arguments", "load_from_args"):
        from ..scenario import select

        return getattr(select, name)
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")


def _say(kind: str, message: str) -> None:
    """``formlearn <subcommand>: <kind>: <message>`` on stderr: every subcommand's shape
    (``kind`` error, warning, DIVERGED, note; an interrupt: ``interrupted by SIGINT; ...``)."""
    print(f"{_COMMAND}: {kind}: {message}" if kind else f"{_COMMAND}: {message}", file=sys.stderr)


def _run_args_problem(args: argparse.Namespace, sc) -> str | None:
    """What is wrong with ``run``'s numeric options for scenario ``sc`` (None: nothing)."""
    for flag, val in (("--duration", args.duration), ("--experience-duration", args.experience_duration)):
        if val is not None and not (math.isfinite(val) and val > 0):
            return f"{flag} must be a positive, finite number of seconds, got {val:g}"
    if args.duration is not None and args.duration < sc.phases.window_periods * sc.leader.period:
        return (f"--duration {args.duration:g} s is shorter than the averaging window "
                f"(phases.window_periods = {sc.phases.window_periods:g} periods = "
                f"{sc.phases.window_periods * sc.leader.period:.4g} s)")
    if args.max_memory_gb is not None and not (math.isfinite(args.max_memory_gb)
                                               and args.max_memory_gb > 0):
        return f"--max-memory-gb must be a positive number, got {args.max_memory_gb:g}"
    return None


def _cmd_run(args: argparse.Namespace) -> int:
    import dataclasses

    from ..errors import DivergenceError
    from ..interrupts import signal_name, signal_of
    from ..run.pipeline import format_summary, run_pipeline
    from .notices import compile_notices
    from ..scenario.select import load_from_args

    sc = load_from_args(args)
    problem = _run_args_problem(args, sc)
    if problem:
        _say("error", problem)
        return EXIT_INPUT
    if args.method is not None:
        sc = dataclasses.replace(sc, solver=dataclasses.replace(sc.solver, method=args.method))
    out = args.out or Path("runs") / sc.name
    live = not args.no_progress and sys.stderr.isatty()
    try:
        with compile_notices("formlearn run", live=live):  # a first run compiles: say what
            res = run_pipeline(sc, out, duration=args.duration,
                               experience_duration=args.experience_duration, progress=live,
                               figures=not args.no_figures, max_memory_gb=args.max_memory_gb)
    except DivergenceError as exc:
        _say("DIVERGED", str(exc))
        _say("note", f"partial results written to {out}/ (summary.json has the diagnosis, "
                     "report.html the check)")
        return EXIT_DIVERGED
    except KeyboardInterrupt as exc:  # Ctrl-C, or errors.Interrupted for TERM/HUP
        signum = signal_of(exc)
        _say("", f"interrupted by {signal_name(signum)}; partial results in {out}/ "
                 f"(summary.json has \"status\": \"interrupted\")")
        return 128 + signum
    print(format_summary(res.summary))
    n = len(res.files)
    print(f"[formlearn] wrote {n} file{'s' if n != 1 else ''} to {out}/")
    return EXIT_OK


def _cmd_cache(args: argparse.Namespace) -> int:
    from ..solver.compile import cache_info, clear_cache

    if args.action == "clear":
        gone = clear_cache()
        print(f"formlearn cache: removed {gone.n_libraries} libraries "
              f"({gone.total_bytes / 1e6:.1f} MB) from {gone.path}")
    else:
        info = cache_info()
        print(f"formlearn cache: {info.path}: {info.n_libraries} libraries, "
              f"{info.total_bytes / 1e6:.1f} MB (FORMLEARN_CACHE, else $XDG_CACHE_HOME/"
              f"formlearn_sym, else ~/.cache/formlearn_sym; `formlearn cache clear` frees it)")
    return EXIT_OK


def _cmd_presets(args: argparse.Namespace) -> int:
    from ..scenario import PRESETS, load_preset

    width = max(len(n) for n in PRESETS)
    for name in PRESETS:
        sc = load_preset(name)
        print(f"{name:{width}s}  {' '.join(str(sc.description).split())}")
    return EXIT_OK


def _unavailable(name: str, exc: Exception):
    def run(args):
        _say("error", f"unavailable: {exc}")
        return EXIT_INPUT
    return run


def _add_run(r: argparse.ArgumentParser) -> None:
    from ..scenario.select import add_scenario_arguments

    add_scenario_arguments(r)
    r.add_argument("--out", type=Path, default=None, help="output folder (default runs/<preset>)")
    r.add_argument("--duration", type=float, default=None,
                   help="learning-phase length in seconds (default: the scenario's phases.learning_s)")
    r.add_argument("--experience-duration", type=float, default=None,
                   help="experience-phase length in seconds (default: phases.experience_s)")
    r.add_argument("--no-figures", action="store_true", help="skip figures/*.png")
    r.add_argument("--no-progress", action="store_true",
                   help="no progress bars and no compile progress (one line per build remains)")
    r.add_argument("--method", default=None, choices=_methods(),
                   help="integration method (overrides the scenario's solver.method)")
    r.add_argument("--max-memory-gb", type=float, default=None, metavar="GB",
                   help="refuse a run whose estimated memory exceeds GB (default 8, or "
                        "$FORMLEARN_MAX_MEMORY_GB)")
    r.set_defaults(func=_cmd_run)


def _add_check(c: argparse.ArgumentParser) -> None:
    try:
        from ..check.cli import add_check_arguments, check_command

        add_check_arguments(c)
        c.set_defaults(func=check_command)
    except ImportError as exc:  # pragma: no cover - only while the module is absent
        c.set_defaults(func=_unavailable("check", exc))


def _add_codegen(g: argparse.ArgumentParser) -> None:
    try:
        from ..deploy.fmu import add_fmu_arguments, codegen_fmu_command
        from ..export import add_codegen_arguments

        add_codegen_arguments(g)
        add_fmu_arguments(g)  # --fmu: FMI units of the generation (formlearn_sym.deploy)
        g.set_defaults(func=codegen_fmu_command)
    except ImportError as exc:  # pragma: no cover
        g.set_defaults(func=_unavailable("codegen", exc))


def _add_fleet(fl: argparse.ArgumentParser) -> None:
    from ..deploy.fleet_cli import add_fleet_arguments, fleet_command  # zenoh imported when it runs

    add_fleet_arguments(fl)
    fl.set_defaults(func=fleet_command)


def _add_pil(pil: argparse.ArgumentParser) -> None:
    from ..deploy.pil_cli import add_pil_arguments, pil_command

    add_pil_arguments(pil)
    pil.set_defaults(func=pil_command)


def _add_sweep(sw: argparse.ArgumentParser) -> None:
    from ..sweep import add_sweep_arguments, sweep_command  # imports Dask only when it runs

    add_sweep_arguments(sw)
    sw.set_defaults(func=sweep_command)


def _add_presets(ps: argparse.ArgumentParser) -> None:
    ps.set_defaults(func=_cmd_presets)


def _add_cache(ca_: argparse.ArgumentParser) -> None:
    ca_.add_argument("action", nargs="?", choices=("info", "clear"), default="info",
                     help="info (default): where it is and its size; clear: remove the "
                          "libraries formlearn_sym built (nothing else in the folder)")
    ca_.set_defaults(func=_cmd_cache)


_ADD = {"run": _add_run, "check": _add_check, "codegen": _add_codegen, "pil": _add_pil, "fleet": _add_fleet,
        "sweep": _add_sweep, "presets": _add_presets, "cache": _add_cache}


def build_parser(only: str | None | bool = None) -> argparse.ArgumentParser:
    """The ``formlearn`` argument parser.

    Parameters
    ----------
    only : str, False or None
        ``None`` (default): every subcommand with its options. A subcommand's name: only
        that one gets its options (what :func:`main` parses with: the others' imports are
        not paid for). ``False``: none does (``formlearn --help``, ``--version``).
    """
    from .. import __version__

    p = argparse.ArgumentParser(
        prog="formlearn",
        description="Formation learning control of heterogeneous AUVs (Yuan, Licht & He): "
                    "simulate, check and export the scheme. Exit codes: 0 ok, 1 a condition "
                    "fails, 2 bad input, 3 diverged, 4 internal error, 128+n signal n.")
    p.add_argument("--version", action="version", version=f"formlearn_sym {__version__}")
    sub = p.add_subparsers(dest="command", required=True)
    for name, text in COMMANDS.items():
        sp = sub.add_parser(name, help=text, description=text)
        if only is None or only == name:
            _ADD[name](sp)
    return p


def _command_of(argv: Sequence[str]) -> str | bool:
    """The subcommand ``argv`` names (its first word that is not an option), else False."""
    for a in argv:
        if not a.startswith("-"):
            return a if a in COMMANDS else False
    return False


def _methods() -> tuple[str, ...]:
    from .. import scenario

    return tuple(getattr(scenario, "SOLVER_METHODS", ("bdf", "adams")))


def _crash_log(exc: BaseException) -> str:
    """Write the traceback of an unexpected error to a log file; its path (or a note)."""
    import tempfile

    text = "".join(traceback.format_exception(type(exc), exc, exc.__traceback__))
    try:
        fd, path = tempfile.mkstemp(prefix=f"formlearn-crash-{time.strftime('%Y%m%d-%H%M%S')}-",
                                    suffix=".log")
        with os.fdopen(fd, "w") as fh:
            fh.write(f"formlearn {' '.join(sys.argv[1:])}\n{text}")
        return path
    except OSError:
        return "(no log: the temporary folder is not writable)"


def _show_warning(message, category, filename, lineno, file=None, line=None) -> None:
    """Warnings as one line ``formlearn <subcommand>: warning: ...`` (no source line, no file)."""
    print(f"{_COMMAND}: warning: {message}", file=file if file is not None else sys.stderr)


def main(argv: Sequence[str] | None = None) -> int:
    """Entry point of the ``formlearn`` console script."""
    global _COMMAND
    argv = list(sys.argv[1:] if argv is None else argv)
    args = build_parser(_command_of(argv)).parse_args(argv)
    _COMMAND = f"formlearn {args.command}"
    old_show = warnings.showwarning
    warnings.showwarning = _show_warning
    try:
        return _dispatch(args)
    finally:
        warnings.showwarning = old_show
        _COMMAND = "formlearn"


def _dispatch(args: argparse.Namespace) -> int:
    """Run the parsed subcommand; every error a user can cause becomes one line and a code."""
    from ..errors import DivergenceError, FormlearnError, ScenarioError, SettingError
    from ..interrupts import StopSignals, signal_name, signal_of
    from ..scenario import ScenarioWarning

    warnings.simplefilter("always", ScenarioWarning)
    warnings.filterwarnings("ignore", category=FutureWarning, module="casadi")
    try:
        # a signal outside a simulation ends the command at once (exit 128 + n); inside
        # one, simulate() stops at the end of its chunk and keeps the samples
        with StopSignals(defer=False):
            return int(args.func(args) or 0)
    except DivergenceError as exc:
        _say("DIVERGED", str(exc))
        return EXIT_DIVERGED
    except SettingError as exc:  # an environment variable or argument, not the scenario
        _say("error", str(exc))
        return EXIT_INPUT
    except ScenarioError as exc:
        _say("error", f"invalid scenario: {exc}")
        return EXIT_INPUT
    except FormlearnError as exc:  # knowledge, results file, output folder: bad input
        _say("error", str(exc))
        return EXIT_INPUT
    except KeyboardInterrupt as exc:
        _say("", f"interrupted by {signal_name(signal_of(exc))}")
        return 128 + signal_of(exc)
    except BrokenPipeError:
        # a reader that went away (`formlearn ... | head`): not an error of ours
        try:
            sys.stdout = open(os.devnull, "w")
        except OSError:
            pass
        return EXIT_OK
    except MemoryError:
        # past the estimate of formlearn_sym.solver.resources (which names the field it blames):
        # the machine has less memory than the limit says
        _say("error", "out of memory: this machine has less memory than the run needs (within "
                      "the limit of $FORMLEARN_MAX_MEMORY_GB, default 8 GB); lower that limit to "
                      "the memory this machine has, so such runs are refused before they start")
        return EXIT_INPUT
    except OSError as exc:  # an environment fault no command anticipated (full disk, ...)
        where = f" ({exc.filename})" if getattr(exc, "filename", None) else ""
        _say("error", f"{exc.strerror or exc}{where}")
        return EXIT_INPUT
    except Exception as exc:  # a bug: one line, the traceback in a log, a distinct exit code
        log = _crash_log(exc)
        _say("internal error", f"{type(exc).__name__}: {str(exc)[:200]}; this is a bug in "
                               f"formlearn_sym; traceback in {log}")
        return ExitCode.BUG


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())

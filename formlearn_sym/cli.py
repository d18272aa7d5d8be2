"""Command line: formlearn run | check | codegen | sweep | presets | cache.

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

from .cliargs import add_scenario_arguments, load_from_args
from .errors import ExitCode

__all__ = ["main", "build_parser", "load_from_args", "add_scenario_arguments"]

EXIT_OK, EXIT_FAIL, EXIT_INPUT, EXIT_DIVERGED = (ExitCode.OK, ExitCode.FAILS, ExitCode.BAD_INPUT,
                                                 ExitCode.DIVERGED)


def _cmd_run(args: argparse.Namespace) -> int:
    import dataclasses

    from .errors import DivergenceError
    from .pipeline import format_summary, run_pipeline
    from .interrupts import signal_name, signal_of

    sc = load_from_args(args)
    for flag, val in (("--duration", args.duration), ("--experience-duration", args.experience_duration)):
        if val is not None and not (math.isfinite(val) and val > 0):
            print(f"formlearn: {flag} must be a positive, finite number of seconds, got {val:g}",
                  file=sys.stderr)
            return EXIT_INPUT
    if args.duration is not None and args.duration < sc.phases.window_periods * sc.leader.period:
        print(f"formlearn: --duration {args.duration:g} s is shorter than the averaging window "
              f"(phases.window_periods = {sc.phases.window_periods:g} periods = "
              f"{sc.phases.window_periods * sc.leader.period:.4g} s)", file=sys.stderr)
        return EXIT_INPUT
    if args.max_memory_gb is not None:
        if not (math.isfinite(args.max_memory_gb) and args.max_memory_gb > 0):
            print(f"formlearn: --max-memory-gb must be a positive number, got {args.max_memory_gb:g}",
                  file=sys.stderr)
            return EXIT_INPUT
        os.environ["FORMLEARN_MAX_MEMORY_GB"] = repr(args.max_memory_gb)
    if args.method is not None:
        sc = dataclasses.replace(sc, solver=dataclasses.replace(sc.solver, method=args.method))
    out = args.out or Path("runs") / sc.name
    try:
        res = run_pipeline(sc, out, duration=args.duration, experience_duration=args.experience_duration,
                           progress=not args.no_progress and sys.stderr.isatty(),
                           figures=not args.no_figures)
    except DivergenceError as exc:
        print(f"formlearn: DIVERGED: {exc}", file=sys.stderr)
        print(f"formlearn: partial results written to {out}/ (summary.json has the diagnosis)",
              file=sys.stderr)
        return EXIT_DIVERGED
    except KeyboardInterrupt as exc:  # Ctrl-C, or errors.Interrupted for TERM/HUP
        signum = signal_of(exc)
        print(f"formlearn: interrupted by {signal_name(signum)}; partial results in {out}/ "
              f"(summary.json has \"status\": \"interrupted\")", file=sys.stderr)
        return 128 + signum
    print(format_summary(res.summary))
    print(f"[formlearn] wrote {len(res.files)} files to {out}/")
    return EXIT_OK


def _cmd_cache(args: argparse.Namespace) -> int:
    from .compile import cache_info, clear_cache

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
    from .scenario import PRESETS, load_preset

    width = max(len(n) for n in PRESETS)
    for name in PRESETS:
        sc = load_preset(name)
        print(f"{name:{width}s}  {' '.join(str(sc.description).split())}")
    return EXIT_OK


def build_parser() -> argparse.ArgumentParser:
    """The ``formlearn`` argument parser."""
    from . import __version__

    p = argparse.ArgumentParser(
        prog="formlearn",
        description="Formation learning control of heterogeneous AUVs (Yuan, Licht & He): "
                    "simulate, check and export the scheme. Exit codes: 0 ok, 1 a condition "
                    "fails, 2 bad input, 3 diverged, 4 internal error, 128+n signal n.")
    p.add_argument("--version", action="version", version=f"formlearn_sym {__version__}")
    sub = p.add_subparsers(dest="command", required=True)

    r = sub.add_parser("run", help="learn (16)(17), store (24), reuse (27); write summary, results, figures")
    add_scenario_arguments(r)
    r.add_argument("--out", type=Path, default=None, help="output folder (default runs/<preset>)")
    r.add_argument("--duration", type=float, default=None,
                   help="learning-phase length in seconds (default: the scenario's phases.learning_s)")
    r.add_argument("--experience-duration", type=float, default=None,
                   help="experience-phase length in seconds (default: phases.experience_s)")
    r.add_argument("--no-figures", action="store_true", help="skip figures/*.png")
    r.add_argument("--no-progress", action="store_true", help="no progress bars")
    r.add_argument("--method", default=None, choices=_methods(),
                   help="integration method (overrides the scenario's solver.method)")
    r.add_argument("--max-memory-gb", type=float, default=None, metavar="GB",
                   help="refuse a run whose estimated memory exceeds GB (default 8, or "
                        "$FORMLEARN_MAX_MEMORY_GB)")
    r.set_defaults(func=_cmd_run)

    c = sub.add_parser("check", help="Assumptions 1-2, Theorems 1-2 (and partial PE from a run)")
    try:
        from .check import add_check_arguments, check_command

        add_check_arguments(c)
        c.set_defaults(func=check_command)
    except ImportError as exc:  # pragma: no cover - only while the module is absent
        c.set_defaults(func=lambda a, e=exc: (print(f"formlearn check unavailable: {e}"), 2)[1])

    g = sub.add_parser("codegen", help="export the per-agent controllers and firmware step as C")
    try:
        from .export import add_codegen_arguments, codegen_command

        add_codegen_arguments(g)
        g.set_defaults(func=codegen_command)
    except ImportError as exc:  # pragma: no cover
        g.set_defaults(func=lambda a, e=exc: (print(f"formlearn codegen unavailable: {e}"), 2)[1])

    sw = sub.add_parser("sweep", help="many runs over grids, seeds and digraphs, on Dask")
    from .sweep import add_sweep_arguments, sweep_command  # imports Dask only when it runs

    add_sweep_arguments(sw)
    sw.set_defaults(func=sweep_command)

    ps = sub.add_parser("presets", help="list the shipped presets")
    ps.set_defaults(func=_cmd_presets)

    ca_ = sub.add_parser("cache", help="show or clear the compile cache (compiled right-hand sides)")
    ca_.add_argument("action", nargs="?", choices=("info", "clear"), default="info",
                     help="info (default): where it is and its size; clear: remove the "
                          "libraries formlearn_sym built (nothing else in the folder)")
    ca_.set_defaults(func=_cmd_cache)
    return p


def _methods() -> tuple[str, ...]:
    from . import scenario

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
    """Warnings as one line ``formlearn: warning: ...`` (no source line, no file name)."""
    print(f"formlearn: warning: {message}", file=file if file is not None else sys.stderr)


def main(argv: Sequence[str] | None = None) -> int:
    """Entry point of the ``formlearn`` console script."""
    from .errors import DivergenceError, FormlearnError, ScenarioError
    from .scenario import ScenarioWarning
    from .interrupts import StopSignals, signal_name, signal_of

    warnings.simplefilter("always", ScenarioWarning)
    warnings.filterwarnings("ignore", category=FutureWarning, module="casadi")
    args = build_parser().parse_args(argv)
    old_show = warnings.showwarning
    warnings.showwarning = _show_warning
    try:
        # a signal outside a simulation ends the command at once (exit 128 + n); inside
        # one, simulate() stops at the end of its chunk and keeps the samples
        with StopSignals(defer=False):
            return int(args.func(args) or 0)
    except DivergenceError as exc:
        print(f"formlearn: DIVERGED: {exc}", file=sys.stderr)
        return EXIT_DIVERGED
    except ScenarioError as exc:
        print(f"formlearn: invalid scenario: {exc}", file=sys.stderr)
        return EXIT_INPUT
    except FormlearnError as exc:  # knowledge, results file, output folder: bad input
        print(f"formlearn: {exc}", file=sys.stderr)
        return EXIT_INPUT
    except KeyboardInterrupt as exc:
        signum = signal_of(exc)
        print(f"formlearn: interrupted by {signal_name(signum)}", file=sys.stderr)
        return 128 + signum
    except BrokenPipeError:
        # a reader that went away (`formlearn ... | head`): not an error of ours
        try:
            sys.stdout = open(os.devnull, "w")
        except OSError:
            pass
        return EXIT_OK
    except MemoryError:
        print("formlearn: out of memory: the run needs more memory than this machine has; "
              "shorten it or raise output_dt", file=sys.stderr)
        return EXIT_INPUT
    except OSError as exc:  # an environment fault no command anticipated (full disk, ...)
        where = f" ({exc.filename})" if getattr(exc, "filename", None) else ""
        print(f"formlearn: {exc.strerror or exc}{where}", file=sys.stderr)
        return EXIT_INPUT
    except Exception as exc:  # a bug: one line, the traceback in a log, a distinct exit code
        log = _crash_log(exc)
        print(f"formlearn: internal error ({type(exc).__name__}: {str(exc)[:200]}); this is a "
              f"bug in formlearn_sym; traceback in {log}", file=sys.stderr)
        return ExitCode.BUG
    finally:
        warnings.showwarning = old_show


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())

"""Command line: ``formlearn run | check | codegen | sweep | presets``.

Exit codes: 0 success; 1 a checked condition fails (``check``); 2 bad input (the
scenario or a weights file breaks a rule; the message names the field); 3 the
simulation diverged or the integrator failed (the partial files are on disk).
"""

from __future__ import annotations

import argparse
import math
import sys
import warnings
from pathlib import Path
from typing import Sequence

__all__ = ["main", "build_parser", "load_from_args", "add_scenario_arguments"]

EXIT_OK, EXIT_FAIL, EXIT_INPUT, EXIT_DIVERGED = 0, 1, 2, 3


def add_scenario_arguments(p: argparse.ArgumentParser) -> None:
    """``--preset NAME | --scenario FILE`` (mutually exclusive; default preset ``scaled``)."""
    g = p.add_mutually_exclusive_group()
    g.add_argument("--preset", default=None, help="shipped preset: scaled (default) or paper")
    g.add_argument("--scenario", type=Path, default=None, help="scenario TOML file")


def load_from_args(args: argparse.Namespace):
    """The scenario named by ``--preset``/``--scenario``; raises ScenarioError."""
    from .scenario import load_preset, load_scenario

    if getattr(args, "scenario", None) is not None:
        return load_scenario(args.scenario)
    return load_preset(args.preset or "scaled")


def _cmd_run(args: argparse.Namespace) -> int:
    from .errors import DivergenceError, ScenarioError
    from .pipeline import format_summary, run_pipeline

    try:
        sc = load_from_args(args)
    except ScenarioError as exc:
        print(f"formlearn: invalid scenario: {exc}", file=sys.stderr)
        return EXIT_INPUT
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
    out = args.out or Path("runs") / sc.name
    try:
        out.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        print(f"formlearn: cannot create the output folder {out}: {exc.strerror or exc}", file=sys.stderr)
        return EXIT_INPUT
    try:
        res = run_pipeline(sc, out, duration=args.duration, experience_duration=args.experience_duration,
                           progress=not args.no_progress and sys.stderr.isatty(),
                           figures=not args.no_figures)
    except DivergenceError as exc:
        print(f"formlearn: DIVERGED: {exc}", file=sys.stderr)
        print(f"formlearn: partial results written to {out}/ (summary.json has the diagnosis)",
              file=sys.stderr)
        return EXIT_DIVERGED
    except KeyboardInterrupt:
        print(f"formlearn: interrupted; partial results in {out}/ (summary.json has "
              f"\"status\": \"interrupted\")", file=sys.stderr)
        return 130
    print(format_summary(res.summary))
    print(f"[formlearn] wrote {len(res.files)} files to {out}/")
    return EXIT_OK


def _cmd_presets(args: argparse.Namespace) -> int:
    from .scenario import PRESETS, load_preset

    for name in PRESETS:
        sc = load_preset(name)
        print(f"{name:8s} {sc.description}")
    return EXIT_OK


def build_parser() -> argparse.ArgumentParser:
    """The ``formlearn`` argument parser."""
    p = argparse.ArgumentParser(prog="formlearn", description=__doc__.splitlines()[0])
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
    return p


def _show_warning(message, category, filename, lineno, file=None, line=None) -> None:
    """Warnings as one line ``formlearn: warning: ...`` (no source line, no file name)."""
    print(f"formlearn: warning: {message}", file=file if file is not None else sys.stderr)


def main(argv: Sequence[str] | None = None) -> int:
    """Entry point of the ``formlearn`` console script."""
    from .errors import DivergenceError, FormlearnError
    from .scenario import ScenarioWarning

    warnings.simplefilter("always", ScenarioWarning)
    warnings.filterwarnings("ignore", category=FutureWarning, module="casadi")
    args = build_parser().parse_args(argv)
    old_show = warnings.showwarning
    warnings.showwarning = _show_warning
    try:
        return int(args.func(args) or 0)
    except DivergenceError as exc:
        print(f"formlearn: DIVERGED: {exc}", file=sys.stderr)
        return EXIT_DIVERGED
    except FormlearnError as exc:  # ScenarioError, KnowledgeError from any command: bad input
        print(f"formlearn: {exc}", file=sys.stderr)
        return EXIT_INPUT
    except KeyboardInterrupt:
        print("formlearn: interrupted", file=sys.stderr)
        return 130
    finally:
        warnings.showwarning = old_show


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())

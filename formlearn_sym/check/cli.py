"""``formlearn check``: parse the options, run the check, print the report, exit with a code."""

from __future__ import annotations

import argparse
import json
import sys
import warnings
from typing import Any, Sequence

from ..scenario.select import add_scenario_arguments
from ..errors import ExitCode, ResultsFileError, ScenarioError
from ..io import json_text
from ..scenario import ScenarioWarning
from .excitation import DEFAULT_PE_THRESHOLD
from .run import run_check

__all__ = ["add_check_arguments", "check_command", "main"]


def add_check_arguments(parser: argparse.ArgumentParser) -> argparse.ArgumentParser:
    """Add the options of ``formlearn check`` to ``parser``.

    ``--preset NAME`` | ``--scenario FILE`` (:func:`formlearn_sym.cli.main.add_scenario_arguments`;
    default preset ``scaled``), ``--results FILE``, ``--phase NAME``, ``--json``,
    ``--pe-threshold X``.

    Returns
    -------
    argparse.ArgumentParser
        The same parser.
    """
    add_scenario_arguments(parser)
    parser.add_argument("--results", metavar="FILE", default=None,
                        help="results.npz of 'formlearn run': adds partial PE levels per agent")
    parser.add_argument("--phase", metavar="NAME", default=None,
                        help="phase of the results file to use (default learning)")
    parser.add_argument("--json", action="store_true", help="print the report as JSON")
    parser.add_argument("--pe-threshold", type=float, default=DEFAULT_PE_THRESHOLD, metavar="X",
                        help="activation threshold of the neurons near the orbit "
                             f"(default {DEFAULT_PE_THRESHOLD})")
    return parser


def _bad_input(exc: Exception, kind: str, as_json: bool) -> ExitCode:
    what = "invalid scenario: " if kind == "scenario" else ""
    print(f"formlearn check: error: {what}{exc}", file=sys.stderr)
    if as_json:
        err: dict[str, Any] = {"kind": kind, "message": str(exc)}
        if isinstance(exc, ScenarioError):
            err.update(path=exc.path, rule=exc.rule)
        print(json.dumps({"ok": False, "error": err}, indent=2))
    return ExitCode.BAD_INPUT


def _load(args: argparse.Namespace):
    """The scenario of the arguments, a misspelt root table named first
    (:func:`formlearn_sym.scenario.select.load_from_args`)."""
    from ..scenario.select import load_from_args

    return load_from_args(args)


def check_command(args: argparse.Namespace) -> ExitCode:
    """Run ``formlearn check`` for parsed ``args``; print the report; return the exit code.

    Returns
    -------
    ExitCode
        ``OK`` every condition holds; ``FAILS`` a condition fails; ``BAD_INPUT`` the scenario
        (or results file) cannot be read — including scenario files the loader rejects
        (unreachable agents, β ≤ 0, gains not SPD), whose
        :class:`~formlearn_sym.errors.ScenarioError` message is printed.
    """
    as_json = bool(getattr(args, "json", False))
    try:
        with warnings.catch_warnings(record=True) as caught:
            warnings.simplefilter("always", ScenarioWarning)
            sc = _load(args)
        for w in caught:
            print(f"formlearn check: warning: {w.message}", file=sys.stderr)
        report = run_check(sc, results_path=getattr(args, "results", None),
                           pe_threshold=getattr(args, "pe_threshold", DEFAULT_PE_THRESHOLD),
                           phase=getattr(args, "phase", None))
    except ScenarioError as exc:
        return _bad_input(exc, "scenario", as_json)
    except ResultsFileError as exc:
        return _bad_input(exc, "results", as_json)
    print(json_text(report.to_dict(), sort_keys=False) if as_json else report.format_text())
    return ExitCode.OK if report.ok else ExitCode.FAILS


def main(argv: Sequence[str] | None = None) -> int:
    """Stand-alone entry point: ``python -m formlearn_sym.check [options]``."""
    parser = argparse.ArgumentParser(prog="formlearn check",
                                     description="Check the paper's conditions for a scenario.")
    add_check_arguments(parser)
    return int(check_command(parser.parse_args(argv)))

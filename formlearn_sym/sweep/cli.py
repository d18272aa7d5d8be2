"""``formlearn sweep``: its arguments, its exit status and ``--dry-run``.

Exit status (:class:`~formlearn_sym.errors.ExitCode`): ``OK`` every point has a final
status (ok, diverged, failed or invalid); ``FAILS`` some points ended ``error`` or
``killed`` (run again to retry them); ``BAD_INPUT`` bad spec or arguments, or more points
than ``--max-points``; 128 + the signal when SIGINT (130), SIGTERM (143) or SIGHUP (129)
ended it (the complete points are kept, the interrupted one runs again on resume).
"""

from __future__ import annotations

import argparse
import copy
import dataclasses
import json
import os
import sys
from pathlib import Path

from ..errors import ExitCode, ScenarioError
from ..scenario import SOLVER_METHODS
from .estimate import estimate_sweep
from .points import iter_points
from .runner import COMPLETE, SweepInterrupted, run_sweep
from .spec import DEFAULT_MAX_POINTS, SweepSpec, load_sweep_spec

__all__ = ["add_sweep_arguments", "sweep_command", "dry_run"]


def add_sweep_arguments(p: argparse.ArgumentParser) -> None:
    """Arguments of ``formlearn sweep``."""
    p.add_argument("spec", type=Path, metavar="SPEC", help="sweep spec TOML (see docs/sweep.md)")
    p.add_argument("--out", type=Path, default=None,
                   help="output folder (default runs/sweeps/<spec name>)")
    p.add_argument("--scheduler", default=None, metavar="ADDRESS",
                   help="address of a running Dask scheduler, e.g. tcp://host:8786 "
                        "(default: start a LocalCluster on this machine)")
    p.add_argument("--workers", type=int, default=None, metavar="N",
                   help="worker processes of the LocalCluster (default: number of cores)")
    p.add_argument("--serial", action="store_true",
                   help="run the points one by one in this process, without Dask")
    p.add_argument("--force", action="store_true", help="run points that are already complete again")
    p.add_argument("--dry-run", action="store_true",
                   help="list the points and estimate the time, then exit")
    p.add_argument("--max-points", type=int, default=DEFAULT_MAX_POINTS, metavar="N",
                   help=f"refuse a spec with more points (default {DEFAULT_MAX_POINTS})")
    p.add_argument("--method", default=None, choices=SOLVER_METHODS,
                   help="integration method of every point (overrides the base scenario's "
                        "solver.method; part of each point's key)")
    p.add_argument("--no-plots", action="store_true", help="skip plots/*.png")
    p.add_argument("--no-progress", action="store_true", help="no progress bar")


def dry_run(spec: SweepSpec, workers: int, serial: bool, out=None) -> None:
    """Print the points one by one as they are validated, then the time estimate."""
    out = out or sys.stdout
    print(f"{spec.name}: {spec.n_points} points over {', '.join(spec.axes) or '(no axes)'}",
          file=out, flush=True)
    valid = []
    for p in iter_points(spec):
        tag = "invalid: " + (p.error or "") if p.scenario is None else p.key
        print(f"  {p.index:4d} {json.dumps(p.values)}  {tag}", file=out)
        if p.scenario is not None:
            valid.append(p.scenario)
    est = estimate_sweep(valid, spec.run, 1 if serial else workers, cluster=not serial)
    print(f"estimated time: {est.describe()}", file=out, flush=True)


def _bad(msg: str) -> int:
    print(f"formlearn sweep: error: {msg}", file=sys.stderr)
    return ExitCode.BAD_INPUT


def _check_args(args: argparse.Namespace) -> str | None:
    if args.workers is not None and args.workers < 1:
        return "--workers must be >= 1"
    if args.max_points < 1:
        return "--max-points must be >= 1"
    if args.scheduler and args.serial:
        return "--scheduler and --serial exclude each other"
    return None


def _dry_run_command(spec: SweepSpec, args: argparse.Namespace) -> int:
    try:
        dry_run(spec, args.workers or os.cpu_count() or 1, args.serial)
    except BrokenPipeError:  # `formlearn sweep --dry-run | head`: the reader left, not an error
        devnull = os.open(os.devnull, os.O_WRONLY)
        os.dup2(devnull, sys.stdout.fileno())  # so the flush at exit does not fail again
    return ExitCode.OK


def sweep_command(args: argparse.Namespace) -> int:
    """``formlearn sweep`` (the exit status is described in this module's docstring)."""
    problem = _check_args(args)
    if problem:
        return _bad(problem)
    try:
        spec = load_sweep_spec(args.spec, max_points=args.max_points)
    except ScenarioError as exc:
        return _bad(f"invalid sweep spec {args.spec}: {exc}")
    if getattr(args, "method", None) is not None:
        base = copy.deepcopy(spec.base)
        base.setdefault("solver", {})["method"] = args.method
        spec = dataclasses.replace(spec, base=base)
    if args.dry_run:
        return _dry_run_command(spec, args)
    if not args.serial:
        try:
            import distributed  # noqa: F401
        except ImportError:
            return _bad("formlearn sweep needs Dask: pip install 'formlearn_sym[sweep]' (or use --serial)")
    try:
        res = run_sweep(spec, args.out, scheduler=args.scheduler, workers=args.workers,
                        serial=args.serial, force=args.force, progress=not args.no_progress,
                        plots=not args.no_plots)
    except SweepInterrupted as exc:
        print(f"formlearn sweep: {exc}; complete points are kept, run the same command "
              "to resume", file=sys.stderr)
        return exc.exit_code
    except OSError as exc:
        return _bad(f"sweep failed: {exc}")
    bad = {k: v for k, v in res.counts.items() if k not in COMPLETE}
    return ExitCode.FAILS if bad else ExitCode.OK

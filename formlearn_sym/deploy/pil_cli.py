"""``formlearn pil``: the processor-in-the-loop run from the command line.

Exit status: 0 the target matches the host (:data:`~formlearn_sym.deploy.pil.MATH_FREE`
bit for bit, τ and Ŵ within :data:`~formlearn_sym.deploy.pil.BOUNDS`); 1 it does not;
2 bad input or a missing tool (the message names it).
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

from ..errors import ExitCode
from .pil import MAX_STEPS, PRECISIONS, STARTS, PilSettings, run_pil
from .pil_build import PIL_TARGETS, PilError

__all__ = ["add_pil_arguments", "pil_command"]


def add_pil_arguments(parser: argparse.ArgumentParser) -> None:
    """Add the ``formlearn pil`` options to ``parser``."""
    d = PilSettings()
    parser.add_argument("--target", choices=sorted(PIL_TARGETS), default=d.target,
                        help="emulated processor: " + "; ".join(
                            f"{k}: {t.description}" for k, t in sorted(PIL_TARGETS.items())))
    parser.add_argument("--precision", choices=PRECISIONS, default=d.precision,
                        help=f"firmware unit to run (default {d.precision})")
    parser.add_argument("--mode", choices=("learning", "experience"), default=d.mode,
                        help=f"step (16)(17) or (27) (default {d.mode})")
    parser.add_argument("--agent", type=int, default=d.agent, help=f"agent id (default {d.agent})")
    parser.add_argument("--steps", type=int, default=d.steps,
                        help=f"steps to run, 1..{MAX_STEPS} (default {d.steps})")
    parser.add_argument("--h", type=float, default=d.h, help=f"sample period in s (default {d.h:g})")
    parser.add_argument("--start", choices=STARTS, default=d.start,
                        help="closed loop recorded from the converged formation (orbit, default) "
                             "or the scenario's initial state")
    parser.add_argument("--generated", type=Path, default=Path("generated"), metavar="DIR",
                        help="folder written by `formlearn codegen` (default ./generated)")
    parser.add_argument("--work", type=Path, default=None, metavar="DIR",
                        help="keep the builds and the input/output files here (default: a "
                             "temporary folder, removed)")
    parser.add_argument("--timeout", type=float, default=d.timeout_s, metavar="S",
                        help=f"limit of each build's run in s (default {d.timeout_s:g})")
    parser.add_argument("--json", action="store_true", help="print the result as JSON")


def pil_command(args: argparse.Namespace) -> int:
    """Run ``formlearn pil``; return the exit status."""
    from ..export.build import BuildError

    settings = PilSettings(args.target, args.precision, args.mode, args.agent, args.steps,
                           args.h, args.start, args.timeout)
    try:
        res = run_pil(args.generated, settings, args.work)
    except (PilError, BuildError) as exc:
        print(f"formlearn pil: error: {exc}", file=sys.stderr)
        return ExitCode.BAD_INPUT
    if args.json:
        print(json.dumps(res.to_json(), indent=1, sort_keys=True))
    else:
        print(res.summary())
    return ExitCode.OK if res.bounds_ok else ExitCode.FAILS

"""The ``formlearn fleet`` command line: arguments, the summary it prints, ``--links-out``.

Exit codes: 0 done; 1 lockstep with float64 packets differs from :func:`run_sil` (a bug:
it must be bit for bit); 2 bad input or an unusable environment (not a generation, no
weights for ``--firmware experience``, Zenoh absent, the port in use, a node that failed or
timed out: every node is ended first); 128 + n a signal n (every node ended too).
"""

from __future__ import annotations

import argparse
import json
import os
import sys
from pathlib import Path

from ..errors import ExitCode

__all__ = ["add_fleet_arguments", "fleet_command", "format_summary"]


def add_fleet_arguments(p: argparse.ArgumentParser) -> None:
    """The options of ``formlearn fleet``."""
    from .fleet import MODES, TRANSPORTS, FleetSettings

    d = FleetSettings()
    p.add_argument("--generated", type=Path, default=d.generated, metavar="DIR",
                   help="a folder `formlearn codegen --out DIR` wrote (default: generated)")
    p.add_argument("--transport", choices=TRANSPORTS, default=d.transport,
                   help="zenoh: one process per agent and one for the plants and the leader, "
                        "over Eclipse Zenoh on 127.0.0.1 (default); inproc: the same nodes as "
                        "threads of this process")
    p.add_argument("--mode", choices=MODES, default=d.mode,
                   help="lockstep: the SIL's sample loop over the network, equal to run_sil bit "
                        "for bit (default); realtime: the plants tick on the wall clock, "
                        "latency and loss measured per link")
    p.add_argument("--duration", type=float, default=d.duration, metavar="S",
                   help=f"simulated time, s (default {d.duration:g})")
    p.add_argument("--h", type=float, default=d.h, metavar="S",
                   help=f"sample period, s (default {d.h:g})")
    p.add_argument("--firmware", choices=("learning", "experience"), default=d.firmware,
                   help="which firmware step the agents run (experience needs a generation "
                        "with --weights)")
    p.add_argument("--initial", choices=("scenario", "orbit"), default=d.initial,
                   help="start from the scenario's initial state (default) or on the converged "
                        "formation")
    p.add_argument("--port", type=int, default=d.port, metavar="P",
                   help="Zenoh port of the orchestrator on 127.0.0.1 (default 0: a free one)")
    p.add_argument("--wait-timeout", type=float, default=d.wait_timeout, metavar="S",
                   help=f"longest any node waits for a packet, s (default {d.wait_timeout:g})")
    p.add_argument("--timeout", type=float, default=None, metavar="S",
                   help="longest run after the start, s (default 60 + 30 x duration)")
    p.add_argument("--no-compare", action="store_true",
                   help="lockstep: do not run run_sil for max_abs_diff_vs_sil")
    p.add_argument("--links-out", type=Path, default=None, metavar="FILE",
                   help="write the measured links as a [comms] section (TOML) for the link model")
    p.add_argument("--json", action="store_true", help="print the measurements as JSON")


def format_summary(sm: dict) -> str:
    """The text summary of a run (without ``--json``)."""
    msg = [r for r in sm["links"] if r["kind"] == "msg"]
    p50 = [r["latency_ms"]["p50"] for r in msg if r["latency_ms"]["n"]]
    p99 = [r["latency_ms"]["p99"] for r in msg if r["latency_ms"]["n"]]
    where = (f"{sm['nodes']} processes over Zenoh" if sm["transport"] == "zenoh"
             else f"{sm['nodes']} threads in-process")
    lines = [f"formlearn fleet: {where} ({sm['mode']}), {sm['steps']} steps of "
             f"{sm['h'] * 1e3:g} ms: loop {sm['loop_s']:.2f} s wall "
             f"({sm['real_time_factor']:.2f}x real time), start-up {sm['startup_s']:.1f} s"]
    if sm["max_abs_diff_vs_sil"] is not None:
        d = sm["max_abs_diff_vs_sil"]
        lines.append(f"  max |fleet - run_sil| over eta, nu, tau, z1, messages: {d:.3g}"
                     + (" (bit for bit)" if d == 0 else ""))
    if p50:
        lines.append(f"  {len(msg)} message links ({sm['packet_bytes']}-byte {sm['format']} packets): "
                     f"one-way latency p50 {min(p50):.3g}-{max(p50):.3g} ms, p99 up to {max(p99):.3g} ms; "
                     f"lost {sm['messages_lost']} of {sm['messages_sent']}")
    plant = sm["counts"].get("plant", {})
    if sm["mode"] == "realtime" and plant.get("overruns"):
        lines.append(f"  note: the plant process fell behind the wall clock in {plant['overruns']} of "
                     f"{sm['steps']} steps (an overloaded machine); {plant.get('late', 0)} thrusts "
                     f"arrived after their tick")
    return "\n".join(lines)


def _write_links(path: Path, sm: dict, rows: list) -> None:
    from ..errors import OutputError
    from .linkstats import comms_section

    header = (f"measured by formlearn fleet --transport {sm['transport']} --mode {sm['mode']} "
              f"--duration {sm['duration']:g} --h {sm['h']:g} ({sm['format']} packets); append to a "
              f"scenario file")
    text = comms_section(rows, sm["h"], header)
    tmp = path.with_name(path.name + ".tmp")
    try:
        tmp.write_text(text)
        os.replace(tmp, path)
    except OSError as exc:
        raise OutputError(f"--links-out {path}: {exc.strerror or exc}") from None


def fleet_command(args: argparse.Namespace) -> int:
    """Run ``formlearn fleet``; see the module docstring for the exit codes."""
    from ..errors import OutputError
    from .fleet import FleetError, FleetSettings, run_fleet

    if args.links_out is not None and not Path(args.links_out).parent.is_dir():
        print(f"formlearn fleet: error: --links-out {args.links_out}: its folder does not exist",
              file=sys.stderr)
        return ExitCode.BAD_INPUT
    s = FleetSettings(generated=args.generated, transport=args.transport, mode=args.mode,
                      duration=args.duration, h=args.h, firmware=args.firmware, initial=args.initial,
                      port=args.port, wait_timeout=args.wait_timeout, timeout=args.timeout,
                      compare=not args.no_compare)
    def started() -> None:
        print(f"formlearn fleet: every node started ({args.transport}, {args.mode}); running "
              f"{args.duration:g} s", file=sys.stderr, flush=True)

    try:
        res = run_fleet(s, on_start=started)
        if args.links_out is not None:
            _write_links(Path(args.links_out), res.summary, res.links)
    except (FleetError, OutputError) as exc:
        print(f"formlearn fleet: error: {str(exc).splitlines()[0]}", file=sys.stderr)
        return ExitCode.BAD_INPUT
    sm = res.summary
    print(json.dumps(sm, indent=1) if args.json else format_summary(sm))
    if sm["max_abs_diff_vs_sil"] not in (None, 0.0) and sm["format"] == "float64":
        print("formlearn fleet: the lockstep run differs from run_sil (it must not)", file=sys.stderr)
        return ExitCode.FAILS
    return ExitCode.OK

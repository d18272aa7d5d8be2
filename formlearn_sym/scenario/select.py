"""The ``--preset NAME | --scenario FILE`` arguments every subcommand shares.

A leaf module, so the subcommands (``check``, ``codegen``, ``sweep``) use it without
importing the ``formlearn`` entry point that imports them.
"""

from __future__ import annotations

import argparse
from pathlib import Path

from .load import PRESETS, load_preset, load_scenario

__all__ = ["add_scenario_arguments", "load_from_args"]


def add_scenario_arguments(p: argparse.ArgumentParser) -> None:
    """``--preset NAME | --scenario FILE`` (mutually exclusive; default preset ``scaled``)."""
    g = p.add_mutually_exclusive_group()
    g.add_argument("--preset", default=None, metavar="NAME",
                   help=f"shipped preset: {', '.join(PRESETS)} (default scaled)")
    g.add_argument("--scenario", type=Path, default=None, metavar="FILE",
                   help="scenario TOML file")


def load_from_args(args: argparse.Namespace):
    """The scenario named by ``--preset``/``--scenario``; raises ScenarioError."""
    if getattr(args, "scenario", None) is not None:
        return load_scenario(args.scenario)
    return load_preset(args.preset or "scaled")

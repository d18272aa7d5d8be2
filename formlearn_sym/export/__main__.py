"""``python -m formlearn_sym.export [--preset NAME | --scenario FILE] [--weights F] [--out DIR]``:
the same as ``formlearn codegen``."""

from __future__ import annotations

import argparse
import sys

from .codegen import add_codegen_arguments, codegen_command

__all__ = ["main"]


def main(argv: list[str] | None = None) -> int:
    """Parse the ``formlearn codegen`` options and run it."""
    parser = argparse.ArgumentParser(prog="python -m formlearn_sym.export",
                                     description="Generate the embedded C of a scenario.")
    add_codegen_arguments(parser)
    return codegen_command(parser.parse_args(argv))


if __name__ == "__main__":
    sys.exit(main())

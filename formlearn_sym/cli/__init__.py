"""The command line: ``formlearn run | check | codegen | sweep | cache | presets``.

Holds the argument parsers and the exit-code policy; may import every other package.
"""

from .main import build_parser, main

__all__ = ["build_parser", "main"]

"""``python -m formlearn_sym.check [options]``: the same as ``formlearn check``."""

import sys

from .cli import main

sys.exit(main())

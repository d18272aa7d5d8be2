"""``python -m formlearn_sym.cli``: the ``formlearn`` command."""

import sys

from .main import main

sys.exit(main())

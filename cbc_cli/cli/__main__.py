"""python -m cbc_cli.cli: the ``cbc`` app."""

import sys

from . import main

sys.exit(main())

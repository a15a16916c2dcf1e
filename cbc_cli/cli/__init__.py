"""The ``cbc`` command line: parses, calls, prints. No physics and no campaign logic here: a
campaign is :func:`cbc_cli.campaign.run_campaign`, the design, comparison and analysis are their
modules'; each command group below only maps options to calls and results to lines and exit codes.

Heavy modules (numba, h5py, scipy, matplotlib) are imported inside the commands so
that ``cbc --help`` and ``cbc validate`` start fast.
"""

import sys

from . import run, design, data, target  # noqa: F401  (registers the commands, in this order)
from .common import EXIT_BAD_INPUT, EXIT_FAILED_SCURVES, EXIT_INTERRUPTED, app, clean_errors  # noqa: F401


def main():  # pragma: no cover - console entry point
    app()


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())

"""Compare mesh smoothing methods on one mesh: quality, distance to the input and to ground truth.

Thin wrapper: the implementation is ``workbench/cli/smooth_compare.py``; the same command is
``workbench smooth`` once the package is installed. Options: ``--help``.
"""
import sys

from workbench.cli.smooth_compare import main

if __name__ == "__main__":
    sys.exit(main())

"""Measure the fitted face against ground truth (NoW-style scan-to-mesh error), per capture.

Thin wrapper: the implementation is ``workbench/cli/measure_fit.py``; the same command is
``workbench measure-fit`` once the package is installed. Options: ``--help``.
"""
import sys

from workbench.cli.measure_fit import main

if __name__ == "__main__":
    sys.exit(main())

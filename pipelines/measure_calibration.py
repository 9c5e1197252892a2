"""Calibration accuracy on synthetic boards: errors per parameter over board count, coverage,

Thin wrapper: the implementation is ``workbench/cli/measure_calibration.py``; the same command is
``workbench measure-calibration`` once the package is installed. Options: ``--help``.
"""
import sys

from workbench.cli.measure_calibration import main

if __name__ == "__main__":
    sys.exit(main())

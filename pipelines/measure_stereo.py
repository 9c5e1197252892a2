"""Measure the stereo front end on the dev data and print a table (issue 3).

Thin wrapper: the implementation is ``workbench/cli/measure_stereo.py``; the same command is
``workbench measure-stereo`` once the package is installed. Options: ``--help``.
"""
import sys

from workbench.cli.measure_stereo import main

if __name__ == "__main__":
    sys.exit(main())

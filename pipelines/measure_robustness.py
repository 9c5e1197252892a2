"""Measure the front end on hard captures and across resolutions (capture-robustness figures).

Thin wrapper: the implementation is ``workbench/cli/measure_robustness.py``; the same command is
``workbench measure-robustness`` once the package is installed. Options: ``--help``.
"""
import sys

from workbench.cli.measure_robustness import main

if __name__ == "__main__":
    sys.exit(main())

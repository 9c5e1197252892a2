"""Reconstruct every subject of a dataset and evaluate it against its ground truth (issue 7).

Thin wrapper: the implementation is ``workbench/cli/benchmark.py``; the same command is
``workbench benchmark`` once the package is installed. Options: ``--help``.
"""
import sys

from workbench.cli.benchmark import main

if __name__ == "__main__":
    sys.exit(main())

"""Stereo front end: capture folder -> verified sparse 3-D face points (paper §2.1-2.4).

Thin wrapper: the implementation is ``workbench/cli/stereo.py``; the same command is
``workbench stereo`` once the package is installed. Options: ``--help``.
"""
import sys

from workbench.cli.stereo import main

if __name__ == "__main__":
    sys.exit(main())

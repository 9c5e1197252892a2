"""Reconstruct a textured parametric face from one stereo capture.

Thin wrapper: the implementation is ``workbench/cli/reconstruct.py``; the same command is
``workbench reconstruct`` once the package is installed. Options: ``--help``.
"""
import sys

from workbench.cli.reconstruct import main

if __name__ == "__main__":
    sys.exit(main())

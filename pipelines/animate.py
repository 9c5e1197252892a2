"""Animate a reconstructed face: emotion frames, a morph-target avatar, renders and a report.

Thin wrapper: the implementation is ``workbench/cli/animate.py``; the same command is
``workbench animate`` once the package is installed. Options: ``--help``.
"""
import sys

from workbench.cli.animate import main

if __name__ == "__main__":
    sys.exit(main())

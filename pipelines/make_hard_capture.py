"""Render a synthetic stereo capture under real-capture conditions (capture/ + gt/).

Thin wrapper: the implementation is ``workbench/cli/make_hard_capture.py``; the same command is
``workbench make-hard-capture`` once the package is installed. Options: ``--help``.
"""
import sys

from workbench.cli.make_hard_capture import main

if __name__ == "__main__":
    sys.exit(main())

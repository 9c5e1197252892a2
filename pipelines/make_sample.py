"""Render a synthetic stereo capture (capture/ + gt/) of the workbench face template.

Thin wrapper: the implementation is ``workbench/cli/make_sample.py``; the same command is
``workbench make-sample`` once the package is installed. Options: ``--help``.
"""
import sys

from workbench.cli.make_sample import main

if __name__ == "__main__":
    sys.exit(main())

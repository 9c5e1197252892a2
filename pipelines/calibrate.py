"""Calibrate a stereo rig (or one camera) from images of a planar board -> calib.json + report.

Thin wrapper: the implementation is ``workbench/cli/calibrate.py``; the same command is
``workbench calibrate`` once the package is installed. Options: ``--help``.
"""
import sys

from workbench.cli.calibrate import main

if __name__ == "__main__":
    sys.exit(main())

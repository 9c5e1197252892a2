"""Place the five key points by hand in both views of a capture, in a local web page.

Thin wrapper: the implementation is ``workbench/cli/pick_landmarks.py``; the same command is
``workbench pick-landmarks`` once the package is installed. Options: ``--help``.
"""
import sys

from workbench.cli.pick_landmarks import main

if __name__ == "__main__":
    sys.exit(main())

"""Low-bandwidth telepresence: the three display levels measured, an offline viewer, a live server.

Thin wrapper: the implementation is ``workbench/cli/telepresence.py``; the same command is
``workbench telepresence`` once the package is installed. Options: ``--help``.
"""
import sys

from workbench.cli.telepresence import main

if __name__ == "__main__":
    sys.exit(main())

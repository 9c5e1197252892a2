"""The demo: reconstruct -> animate -> smooth_compare on the bundled sample capture.

Thin wrapper: the implementation is ``workbench/cli/demo.py``; the same command is
``workbench demo`` once the package is installed. Options: ``--help``.
"""
import sys

from workbench.cli.demo import main

if __name__ == "__main__":
    sys.exit(main())

"""Worked example captures of the paper's three acquisition set-ups (§2.1), made by the synthetic rig.

Thin wrapper: the implementation is ``workbench/cli/make_setup_examples.py``; the same command is
``workbench make-setup-examples`` once the package is installed. Options: ``--help``.
"""
import sys

from workbench.cli.make_setup_examples import main

if __name__ == "__main__":
    sys.exit(main())

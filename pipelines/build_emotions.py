"""Build ``meshes/emotions.json``: FACS action-unit fields and EMFACS emotions on the full template.

Thin wrapper: the implementation is ``workbench/cli/build_emotions.py``; the same command is
``workbench build-emotions`` once the package is installed. Options: ``--help``.
"""
import sys

from workbench.cli.build_emotions import main

if __name__ == "__main__":
    sys.exit(main())

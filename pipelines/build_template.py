"""Regenerate the face template files in meshes/ from the MediaPipe canonical face.

Thin wrapper: the implementation is ``workbench/cli/build_template.py``; the same command is
``workbench build-template`` once the package is installed. Options: ``--help``.
"""
import sys

from workbench.cli.build_template import main

if __name__ == "__main__":
    sys.exit(main())

"""Time the renderer, the texture bake and the report against OpenCV SIFT, on one thread.

Thin wrapper: the implementation is ``workbench/cli/bench_render.py``; the same command is
``workbench bench-render`` once the package is installed. Options: ``--help``.
"""
import sys

from workbench.cli.bench_render import main

if __name__ == "__main__":
    sys.exit(main())

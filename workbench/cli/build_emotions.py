"""Build ``meshes/emotions.json``: FACS action-unit fields and EMFACS emotions on the full template.

Deterministic: running it twice gives byte-identical files. Usage::

    python pipelines/build_emotions.py [--out meshes/emotions.json]
"""
from __future__ import annotations

from workbench.cli._paths import REPO

import argparse
import logging
import sys
from pathlib import Path



def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--out", type=Path, default=REPO / "workbench" / "meshes" / "emotions.json",
                    help="output JSON (default: %(default)s)")
    args = ap.parse_args(argv)
    logging.basicConfig(level=logging.INFO, format="%(levelname)s %(name)s: %(message)s")
    from workbench import io
    from workbench.affect import library as affect
    from workbench.template import load_template

    lib = affect.build_library(load_template("full"))
    io.write_json(args.out, affect.library_to_json(lib))
    log = logging.getLogger("workbench")
    for code, au in lib.action_units.items():
        log.info("%s %-22s %3d vertices, max %.2f mm", code, au.name, len(au.vertex_indices),
                 float(abs(au.displacements_mm).max(initial=0)))
    log.info("wrote %s", args.out)
    return 0


if __name__ == "__main__":
    sys.exit(main())

"""Worked example captures of the paper's three acquisition set-ups (§2.1), made by the synthetic rig.

    python pipelines/make_setup_examples.py OUT_DIR [--seed 7] [--views 15] [--slide-mm 80] [--turn-deg 15]

Writes OUT_DIR/a_stereo_rig/, b_camera_slide/, c_head_turn/, each ``capture/``, ``gt/`` and the
``boards/`` its camera(s) would take: :mod:`workbench.synth.setup_examples` says what each holds.
"""
from __future__ import annotations

import argparse
import logging
import sys
from pathlib import Path

from workbench import log


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("out_dir", type=Path, help="folder to write a_stereo_rig/, b_camera_slide/, c_head_turn/ into")
    ap.add_argument("--seed", type=int, default=7, help="subject, scene and noise seed (default: %(default)s)")
    ap.add_argument("--views", type=int, default=15, help="board images per camera (default: %(default)s)")
    ap.add_argument("--slide-mm", type=float, default=80.0,
                    help="set-up b: how far the camera slides, mm (default: %(default)s)")
    ap.add_argument("--turn-deg", type=float, default=15.0,
                    help="set-up c: how far the head turns, degrees (default: %(default)s)")
    args = ap.parse_args(argv)
    logging.basicConfig(level=logging.INFO, format="%(message)s")
    from workbench.synth.setup_examples import run

    try:
        paths = run(args.out_dir, args.seed, args.views, args.slide_mm, args.turn_deg)
    except ValueError as exc:
        print(f"make_setup_examples: {exc}", file=sys.stderr)
        return 2
    for p in paths:
        log.info("wrote %s (capture/, gt/, boards/)", p)
    return 0


if __name__ == "__main__":
    sys.exit(main())

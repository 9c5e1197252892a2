"""Render a synthetic stereo capture under real-capture conditions (capture/ + gt/).

    python pipelines/make_hard_capture.py OUT_DIR --conditions neck,hair,hand --rig general --seed 3
    python pipelines/make_hard_capture.py OUT_DIR --conditions panel,jpeg_artefacts,high_resolution,large_head_yaw

Conditions (combine with commas; their meaning: ../shared/data/stereo_hard_dev/README.md):
hand, panel, wood_panel (skin-coloured clutter), neck, hair (render-only: in the images and depth
maps, not in gt/mesh.ply or the masks), photometric_mismatch, defocus_blur, jpeg_artefacts,
lens_distortion, large_head_yaw, and high_resolution (= --scale 2 unless --scale is given).
--yaw sets the head yaw in degrees (up to +-25 keeps the five key points visible).
The folder follows the dev-set format; gt/meta.json lists hard_conditions, hard_details and
render_only_objects like stereo_hard_dev. Every random choice derives from --seed.
"""
from __future__ import annotations

import argparse
import dataclasses
import logging
import sys
import time
from pathlib import Path


from workbench import io
from workbench import synth

log = logging.getLogger("workbench.make_hard_capture")


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("out", type=Path, help="output folder (gets capture/ and gt/)")
    ap.add_argument("--conditions", default="",
                    help="comma-separated condition names, e.g. neck,hair,hand (default: none, a plain capture)")
    ap.add_argument("--rig", choices=io.RIG_TYPES, default="parallel", help="rig type (default: %(default)s)")
    ap.add_argument("--seed", type=int, default=0, help="seed of every random choice (default: %(default)s)")
    ap.add_argument("--scale", type=float, default=None,
                    help="image size and focal length x this (640x480 at f = 1000 px); default 1, or 2 with "
                         "high_resolution")
    ap.add_argument("--yaw", type=float, default=None, help="head yaw, degrees (default: random within +-6, "
                                                             "18 with large_head_yaw)")
    ap.add_argument("--supersampling", type=int, default=3, help="s x s samples per pixel (default: %(default)s)")
    ap.add_argument("--click-noise-px", type=float, default=1.0,
                    help="sigma of the click noise on capture/landmarks.json, px (default: %(default)s)")
    args = ap.parse_args(argv)
    logging.basicConfig(level=logging.INFO, format="%(message)s")

    names = [n.strip() for n in args.conditions.split(",") if n.strip()]
    high_res = "high_resolution" in names
    try:
        conditions = synth.conditions_preset(*[n for n in names if n != "high_resolution"])
        if args.yaw is not None:
            conditions = dataclasses.replace(conditions, head_yaw_deg=args.yaw)
    except ValueError as exc:
        ap.error(str(exc))
    scale = args.scale if args.scale is not None else (2.0 if high_res else 1.0)
    t0 = time.perf_counter()
    capture, meta = synth.build_test_capture(rig=args.rig, conditions=conditions, seed=args.seed,
                                             image_scale=scale, supersampling=args.supersampling,
                                             click_noise_px=args.click_noise_px, name=args.out.name,
                                             generator="pipelines/make_hard_capture.py (workbench.synth.synthetic)")
    synth.write_capture_folder(args.out, capture, meta)
    log.info("wrote %s (%s rig, seed %d, %dx%d, conditions %s) in %.2f s", args.out, args.rig, args.seed,
             *capture.rig.left.image_size_px, meta["hard_conditions"] or "none", time.perf_counter() - t0)
    return 0


if __name__ == "__main__":
    sys.exit(main())

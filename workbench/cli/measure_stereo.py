"""Measure the stereo front end on the dev data and print a table.

    python pipelines/measure_stereo.py [--data ../shared/data/stereo_dev]

For each capture and each matcher (svd, relaxation, and the reference baseline sift = OpenCV
SIFT + Lowe ratio test, all followed by the same verification and depth code):
verified matches; fraction within 1.5 px of the true correspondence (left pixel
back-projected with gt/depth_left.png, moved by the true R, t, projected with K_right);
median distance of the sparse points to gt/mesh.ply (general rigs: the unit-baseline cloud
is scaled by the TRUE baseline first; "best-scale" additionally fits one scale factor,
which is what the alignment stage will do); skin IoU against gt/mask_*.png; seconds per
stage. Then the SVD matching time at 500 x 500 corners and how both matchers' time grows
from 250 to 2000 corners. Runs single-threaded (BLAS threads = 1), as the targets are
for one core. The measurement is :mod:`workbench.eval.stereo_eval`.
"""
from __future__ import annotations

from workbench.cli._paths import REPO

import os

from workbench import THREAD_ENV_VARS

for _v in THREAD_ENV_VARS:   # forced: the figures are one-thread figures
    os.environ[_v] = "1"

import argparse
import sys
from pathlib import Path

import numpy as np

from workbench.eval.stereo_eval import measure_captures, measure_scaling
from workbench.stereo.matching import METHODS

DEFAULT_DATA = REPO.parent / "shared" / "data" / "stereo_dev"


def _fmt(v, spec):
    return format(v, spec) if isinstance(v, (int, float)) and np.isfinite(v) else str(v)


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--data", type=Path, default=DEFAULT_DATA, help="stereo_dev folder; default %(default)s")
    args = p.parse_args(argv)
    if not args.data.is_dir():
        print(f"measure_stereo: data folder {args.data} does not exist", file=sys.stderr)
        return 2
    rows = measure_captures(args.data)
    hdr = (f"{'subject':<11}{'rig':<9}{'matcher':<11}{'matches':>8}{'<=1.5px':>9}{'med px':>8}"
           f"{'surf mm':>9}{'bestsc mm':>10}{'IoU L/R':>12}{'seg s':>7}{'corn s':>7}{'match s':>8}"
           f"{'verif s':>8}{'depth s':>8}{'total s':>8}")
    print("Per capture (general rigs: cloud scaled by the TRUE baseline for 'surf mm'; 'bestsc mm' fits one scale)")
    print(hdr)
    for r in rows:
        if "error" in r:
            print(f"{r['subject']:<11}{r['rig']:<9}{r['matcher']:<11}  FAILED: {r['error']}")
            continue
        t = r["timings_s"]
        corn = t.get("corners", 0.0)
        mt = t.get("matching", t.get("features_and_matching", 0.0))
        print(f"{r['subject']:<11}{r['rig']:<9}{r['matcher']:<11}{r['verified_matches']:>8}"
              f"{100 * r['frac_within_px']:>8.1f}%{r['median_match_error_px']:>8.3f}{r['median_surface_mm']:>9.3f}"
              f"{r['best_scale_surface_mm']:>10.3f}{r['iou_left']:>7.3f}/{r['iou_right']:.3f}"
              f"{t.get('segmentation', 0):>7.3f}{corn:>7.3f}{mt:>8.3f}{t.get('verification', 0):>8.3f}"
              f"{t.get('depth', 0):>8.3f}{r['total_s']:>8.3f}")
    print("\nMedian over captures (targets: matches >= 400, >= 98 % within 1.5 px, parallel surf <= 1.0 mm, IoU >= 0.9)")
    for method in METHODS:
        ok = [r for r in rows if r["matcher"] == method and "error" not in r]
        if not ok:
            print(f"{method:<11} all failed")
            continue
        par = [r["median_surface_mm"] for r in ok if r["rig"] == "parallel"]
        gen = [r["median_surface_mm"] for r in ok if r["rig"] == "general"]
        gen_bs = [r["best_scale_surface_mm"] for r in ok if r["rig"] == "general"]
        print(f"{method:<11} matches {np.median([r['verified_matches'] for r in ok]):>6.0f}  "
              f"within 1.5 px {100 * np.median([r['frac_within_px'] for r in ok]):5.1f} %  "
              f"surf parallel {_fmt(np.median(par) if par else np.nan, '.3f')} mm  "
              f"general {_fmt(np.median(gen) if gen else np.nan, '.2f')} mm (best scale "
              f"{_fmt(np.median(gen_bs) if gen_bs else np.nan, '.3f')})  "
              f"IoU {np.median([r['iou_left'] for r in ok] + [r['iou_right'] for r in ok]):.3f}  "
              f"total {np.median([r['total_s'] for r in ok]):.3f} s  failed {sum(1 for r in rows if r['matcher'] == method) - len(ok)}")
    subject = args.data / "subject_04"
    print(f"\nMatching time vs corners per image ({subject.name}, one core, best of 5; NCC + gating + matcher + "
          "sub-pixel refinement)")
    print(f"{'n_left':>7}{'n_right':>8}  {'matcher':<11}{'ms':>8}{'matches':>9}  {'blocks (largest)':<20}")
    for r in measure_scaling(subject):
        print(f"{r['n_left']:>7}{r['n_right']:>8}  {r['matcher']:<11}{r['ms']:>8.1f}{r['matches']:>9}  "
              f"{r['n_blocks']} ({r['largest_block'][0]}x{r['largest_block'][1]})")
    return 0


if __name__ == "__main__":
    sys.exit(main())

"""Stereo front end: capture folder -> verified sparse 3-D face points (paper §2.1-2.4).

    python pipelines/stereo.py CAPTURE_DIR --out OUT_DIR [--matcher svd|relaxation|sift]

Writes, only once everything succeeded (built in a temporary folder next to OUT_DIR, then
moved into it; :func:`workbench.pipeline.stereo_folder`):

- ``sparse.ply``   point cloud in the left-camera frame, with colours: mm for calibrated
  (parallel) rigs, unit-baseline units for general rigs (scale unknown);
- ``matches.json`` pixel pairs, scores, epipolar (row or Sampson) and reprojection errors,
  and the check used (rectified rows, or F);
- ``stereo.json``  counts per stage, skin models and boxes, R/T of general pairs, depth
  comparison (eqs 6-7 vs linear triangulation), seconds per stage, resolved config;
- ``fig2_skin.png`` skin mask and face box of both images (paper fig 2);
- ``fig3_matches.png`` match arrows on the left image (paper fig 3);
- ``disparity_hist.png`` and ``report.html`` (self-contained; images beside it).

Exit status 0 on success; 2 with a message on stderr when the capture is malformed or the
data cannot support a reconstruction (too little skin, < 8 verified matches, degenerate F).
"""
from __future__ import annotations

from workbench.cli._paths import REPO

import argparse
import logging
import sys
from pathlib import Path

from workbench.stereo.matching import METHODS

DEFAULT_CAPTURE = REPO.parent / "shared" / "data" / "stereo_dev" / "subject_01"


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("capture_dir", type=Path, nargs="?", default=DEFAULT_CAPTURE,
                   help="capture folder (holding left.png, right.png, calib.json, landmarks.json, or their "
                        "parent); default %(default)s")
    p.add_argument("--out", type=Path, default=None,
                   help="output folder; default reports/stereo_<capture name>_<matcher>")
    p.add_argument("--matcher", choices=METHODS, default="relaxation",
                   help="svd (Pilu), relaxation (Zhang et al.) or sift (reference baseline); default %(default)s")
    args = p.parse_args(argv)
    logging.basicConfig(level=logging.INFO, format="%(levelname)s %(name)s: %(message)s")
    cap = args.capture_dir.resolve()
    name = cap.parent.name if cap.name == "capture" else cap.name
    out = args.out or REPO / "reports" / f"stereo_{name}_{args.matcher}"
    from workbench.pipeline import STEREO_RESULT_FILES, stereo_folder

    try:
        out = stereo_folder(args.capture_dir, out, args.matcher)
    except Exception as exc:  # noqa: BLE001 - every failure ends as error.json and one line
        from workbench.cli._errors import fail

        return fail("stereo", exc, out, STEREO_RESULT_FILES)
    print(f"stereo: wrote {out}")
    return 0


if __name__ == "__main__":
    sys.exit(main())

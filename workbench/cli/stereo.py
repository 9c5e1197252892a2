"""Stereo front end: capture folder -> verified sparse 3-D face points (paper §2.1-2.4).

    python pipelines/stereo.py CAPTURE_DIR --out OUT_DIR [--matcher svd|relaxation|sift]

Writes, only once everything succeeded (built in a temporary folder next to OUT_DIR, then
renamed onto it):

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
import dataclasses
import logging
import os
import shutil
import sys
import tempfile
from pathlib import Path

import numpy as np


from workbench import io, log
from workbench.stereo.matching import METHODS

DEFAULT_CAPTURE = REPO.parent / "shared" / "data" / "stereo_dev" / "subject_01"


def _matches_json(result) -> dict:
    return {
        "units": "px; integer (u, v) is a pixel centre",
        "check": result.check,
        "F": None if result.F is None else result.F.tolist(),
        "F_convention": "x_right^T F x_left = 0 (pixels)",
        "epipolar_error": "|v_left - v_right| (rectified)" if result.F is None else "Sampson distance (px)",
        "matches": [
            {"uv_left": [round(float(a), 3) for a in l], "uv_right": [round(float(a), 3) for a in r],
             "ncc": round(float(c), 4), "score": float(s), "epipolar_error_px": round(float(e), 4),
             "reprojection_error_px": round(float(p), 4)}
            for l, r, c, s, e, p in zip(result.uv_left_px, result.uv_right_px, result.match_ncc,
                                        result.match_score, result.epipolar_error_px, result.reprojection_error_px)
        ],
    }


def _stereo_json(capture, result, config, out_dir: Path) -> dict:
    from workbench.io import display_path

    return {
        "capture": display_path(capture.path, out_dir),  # no absolute path of this machine
        "rig": capture.calib.rig,
        "units": ("mm, left-camera frame" if result.metric else
                  "unit baseline (|T| = 1), left-camera frame: the scale of a general pair is unknown; "
                  "the alignment stage fixes it"),
        "n_points": int(len(result.points_cam)),
        "stats": result.stats,
        "skin": {"left": result.skin_left.to_json(), "right": result.skin_right.to_json()},
        "geometry": result.geometry.to_json(),
        "depth_comparison": result.depth_comparison,
        "timings_s": result.timings_s,
        "config": dataclasses.asdict(config),
    }


STEREO_RESULT_FILES = ("sparse.ply", "matches.json", "stereo.json", "report.html")


def _publish(tmp: Path, out_dir: Path) -> None:
    """Move the finished temp folder onto ``out_dir`` (replacing an older run)."""
    if out_dir.exists():
        old = Path(tempfile.mkdtemp(dir=out_dir.parent, prefix=f".{out_dir.name}.old."))
        os.replace(out_dir, old / out_dir.name)
        os.replace(tmp, out_dir)
        shutil.rmtree(old, ignore_errors=True)
    else:
        os.replace(tmp, out_dir)


def run(capture_dir: Path, out_dir: Path, matcher: str = "relaxation") -> Path:
    """Reconstruct ``capture_dir`` and write the outputs to ``out_dir``; returns ``out_dir``."""
    from workbench.stereo import matching
    from workbench.stereo import two_view as stereo

    capture = io.read_capture(capture_dir)
    config = stereo.StereoConfig(matching=dataclasses.replace(matching.MatchingConfig(), method=matcher))
    result = stereo.reconstruct_sparse(capture, config)
    log.info("%s: %d points (%s)", capture_dir, len(result.points_cam), result.stats)

    out_dir = Path(out_dir).resolve()
    out_dir.parent.mkdir(parents=True, exist_ok=True)
    tmp = Path(tempfile.mkdtemp(dir=out_dir.parent, prefix=f".{out_dir.name}.tmp."))
    try:
        io.write_ply_points(tmp / "sparse.ply", result.points_cam, result.colors_rgb)
        io.write_json(tmp / "matches.json", _matches_json(result))
        io.write_json(tmp / "stereo.json", _stereo_json(capture, result, config, out_dir))
        from workbench.report.pages import stereo_page

        page = stereo_page(tmp, capture, result, dataclasses.asdict(config))
        page.add_timings(result.timings_s)
        page.add_config(dataclasses.asdict(config))
        page.write(tmp)
        os.chmod(tmp, 0o755)
        _publish(tmp, out_dir)
    except BaseException:
        shutil.rmtree(tmp, ignore_errors=True)
        raise
    return out_dir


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
    try:
        out = run(args.capture_dir, out, args.matcher)
    except Exception as exc:  # noqa: BLE001 - every failure ends as error.json and one line
        from workbench.cli._errors import fail

        return fail("stereo", exc, out, STEREO_RESULT_FILES)
    print(f"stereo: wrote {out}")
    return 0


if __name__ == "__main__":
    sys.exit(main())

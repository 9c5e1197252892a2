"""Calibrate a stereo rig (or one camera) from images of a planar board -> calib.json + report.

    python pipelines/calibrate.py IMAGE_DIR --board 9x6 --square-mm 25 --out calib.json

IMAGE_DIR holds board pairs ``left_<id>.png`` / ``right_<id>.png`` (matched by ``<id>``; .png,
.jpg, .bmp or .tif). With only ``left_*`` images one camera is calibrated and both views of
calib.json get its intrinsics: rig ``"general"`` (one camera, the head turns), or with
``--move-mm B`` rig ``"parallel"`` (the camera slid B mm along its x axis between the shots).
The work is :func:`workbench.acquire.board_folder.calibrate_folder`.

``--board COLSxROWS`` counts inner corners (a board of 10 x 7 squares is 9x6). ChArUco boards:
``--charuco DICT_5X5_100 --marker-mm 18`` (inner corners and square size as for a chessboard).

Writes, only once everything succeeded:

- ``calib.json`` in the capture format (``rig: "calibrated"``, ``K_*``, ``dist_*``, ``R``, ``t`` mm
  with ``X_right = R X_left + t``, ``baseline_mm``, ``image_size``), plus the RMS reprojection
  errors (``reprojection_rms_px``: per camera and stereo) and how it was made (``calibration``);
- ``<out stem>_report/report.html`` beside it: detected corners per image, per-image
  reprojection errors, the distortion field over the whole image and its predicted uncertainty,
  the distortion models compared.

Images in which the board is not found are skipped with a warning naming them (``--strict``
makes that an error). Exit status (README: Exit codes) 0 on success; 2 for invalid input:
a missing / unreadable / non-8-bit / oversized image, images of different sizes, unpaired
``left_*`` / ``right_*`` files, bad options; 1 when the images are valid but the board cannot be
used: not found in most images (the message names the size it finds, e.g. ``--board 9x6``), in a
named image with ``--strict``, or in too few views or pairs (the images without it named). On
failure ``error.json`` (``stage``, ``error``, ``file``) is written beside the ``calib.json`` path
and nothing else: an earlier ``calib.json`` there is left as it was.
"""
from __future__ import annotations

from workbench.cli._paths import REPO

import argparse
import logging
import math
import sys
from pathlib import Path


from workbench import io

DEFAULT_IMAGES = REPO.parent / "shared" / "data" / "calib_dev"


def run(image_dir: Path, out_json: Path, board, config, strict: bool = False, move_mm: float | None = None) -> dict:
    """Calibrate from ``image_dir`` and write ``out_json`` and its report; returns the calib dict."""
    from workbench.acquire.board_folder import calibrate_folder
    from workbench.report.calibration import write_calibration_report

    fc = calibrate_folder(image_dir, board, config, strict, move_mm)
    out_json = Path(out_json).resolve()
    report_name = out_json.stem + "_report"
    # calib.json and its report replace an older run's; the folder's other files stay
    with io.staged_output(out_json.parent, stale=("error.json",)) as tmp:
        write_calibration_report(tmp / report_name, fc, board, config)
        io.write_json(tmp / out_json.name, fc.calib)
    return fc.calib
def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("image_dir", type=Path, nargs="?", default=DEFAULT_IMAGES,
                   help="folder of left_<id>.png / right_<id>.png board images; default %(default)s")
    p.add_argument("--board", default="9x6", help="inner corners COLSxROWS (squares - 1 per side); default %(default)s")
    p.add_argument("--square-mm", type=float, default=25.0, help="square side in mm; default %(default)s")
    p.add_argument("--charuco", metavar="DICT", default=None,
                   help="the board is ChArUco with this cv2.aruco dictionary, e.g. DICT_5X5_100; default chessboard")
    p.add_argument("--marker-mm", type=float, default=None, help="ChArUco marker side in mm; default 0.7 x square")
    p.add_argument("--out", type=Path, default=None,
                   help="calib.json to write (its report goes to <stem>_report/ beside it); "
                        "default reports/calibrate_<folder name>/calib.json")
    p.add_argument("--model", default="auto", help="distortion model: auto, none, k1, k1p, k1k2, k1k2p (k3 = 0) or "
                   "k1k2k3p; default %(default)s (the richest radial order the boards' coverage supports)")
    p.add_argument("--stereo-mode", choices=("refine", "fix_intrinsics"), default="refine",
                   help="stereoCalibrate refines the intrinsics jointly or keeps them; default %(default)s")
    p.add_argument("--detector", choices=("auto", "sb", "classic"), default="auto",
                   help="chessboard detector: findChessboardCornersSB, classic + cornerSubPix, or SB then "
                        "classic; default %(default)s")
    p.add_argument("--min-views", type=int, default=4, help="fewest usable views per camera; default %(default)s")
    p.add_argument("--move-mm", type=float, default=None,
                   help="one camera only: it slid this far (mm) along its x axis between the two shots -> rig "
                        "'parallel'; default none (rig 'general')")
    p.add_argument("--strict", action="store_true", help="an image without the board is an error, not skipped")
    args = p.parse_args(argv)
    logging.basicConfig(level=logging.INFO, format="%(levelname)s %(name)s: %(message)s")
    out = args.out or REPO / "reports" / f"calibrate_{args.image_dir.resolve().name}" / "calib.json"
    if out.is_dir():
        out = out / "calib.json"
    from workbench.acquire import calibration as cal

    # bad options are argparse errors (exit 2, usage line); only the files get error.json
    try:
        kw = {}
        if args.charuco:
            kw = dict(kind="charuco", dictionary=args.charuco, marker_mm=args.marker_mm)
        board = cal.BoardSpec.parse(args.board, args.square_mm, **kw)
        if board.kind == "charuco":
            board.opencv_charuco()
        config = cal.CalibrationConfig(distortion_model=args.model, stereo_mode=args.stereo_mode,
                                       detector=args.detector, min_views=args.min_views)
    except ValueError as exc:
        p.error(str(exc))
    except ImportError as exc:
        p.error(f"--charuco: {exc}")
    if args.move_mm is not None and not (math.isfinite(args.move_mm) and args.move_mm > 0):
        p.error(f"--move-mm must be a positive distance in mm; got {args.move_mm}")
    out = out.resolve()
    try:
        calib = run(args.image_dir, out, board, config, args.strict, args.move_mm)
    except Exception as exc:  # noqa: BLE001 - every failure ends as error.json and one line
        from workbench.cli._errors import fail

        # nothing of this run is published; an earlier calib.json stays (it may be a capture's own)
        return fail("calibrate", exc, out.parent)
    rms = calib["reprojection_rms_px"]
    extra = f", baseline {calib['baseline_mm']:.2f} mm" if "baseline_mm" in calib else ""
    print(f"calibrate: wrote {out} (rig {calib['rig']}, RMS {rms}{extra}); report {out.with_name(out.stem + '_report')}"
          "/report.html")
    return 0


if __name__ == "__main__":
    sys.exit(main())

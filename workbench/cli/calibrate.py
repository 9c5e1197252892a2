"""Calibrate a stereo rig (or one camera) from images of a planar board -> calib.json + report.

    python pipelines/calibrate.py IMAGE_DIR --board 9x6 --square-mm 25 --out calib.json

IMAGE_DIR holds board pairs ``left_<id>.png`` / ``right_<id>.png`` (matched by ``<id>``; .png,
.jpg, .bmp or .tif). With only ``left_*`` images one camera is calibrated and both views of
calib.json get its intrinsics: rig ``"general"`` (one camera, the head turns), or with
``--move-mm B`` rig ``"parallel"`` (the camera slid B mm along its x axis between the shots).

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
makes that an error). Exit status 0 on success; 2 with a message naming the file on bad input
(unpaired images, no board in any image / wrong board size, too few views, unreadable images).
"""
from __future__ import annotations

from workbench.cli._paths import REPO

import argparse
import logging
import os
import re
import shutil
import sys
import tempfile
import time
from pathlib import Path


from workbench import io, log
from workbench.types import StageError

DEFAULT_IMAGES = REPO.parent / "shared" / "data" / "calib_dev"
IMAGE_EXTS = (".png", ".jpg", ".jpeg", ".bmp", ".tif", ".tiff")


def find_pairs(image_dir: Path) -> tuple[list[str], dict, dict]:
    """``left_<id>`` / ``right_<id>`` files -> (ids in order, id -> left path, id -> right path).

    Raises CaptureError naming the file for an unpaired image or a folder with no ``left_*``.
    """
    image_dir = Path(image_dir)
    if not image_dir.is_dir():
        raise io.CaptureError(f"{image_dir}: image folder does not exist")
    found = {"left": {}, "right": {}}
    for p in sorted(image_dir.iterdir()):
        m = re.fullmatch(r"(left|right)_(.+)", p.stem)
        if m and p.suffix.lower() in IMAGE_EXTS and p.is_file():
            side, key = m.groups()
            if key in found[side]:
                raise io.CaptureError(f"{p}: a second {side} image with id '{key}' ({found[side][key].name}); "
                                      "keep one file per id")
            found[side][key] = p
    left, right = found["left"], found["right"]
    if not left:
        raise io.CaptureError(f"{image_dir}: no left_*.png images (expected board images named left_<id>.png, "
                              "and right_<id>.png for a stereo rig)")
    if right:
        for key, p in right.items():
            if key not in left:
                raise io.CaptureError(f"{p}: has no partner left_{key}{p.suffix} (pairs are matched by the part "
                                      "after 'left_' / 'right_'); add it or remove this file")
        for key, p in left.items():
            if key not in right:
                raise io.CaptureError(f"{p}: has no partner right_{key}{p.suffix} (pairs are matched by the part "
                                      "after 'left_' / 'right_'); add it or remove this file")
    ids = sorted(left, key=lambda k: (len(k), k))
    return ids, left, right


def _read_gray(path: Path, size: tuple[int, int] | None):
    import cv2

    rgb = io.read_image_rgb(path)
    h, w = rgb.shape[:2]
    if size is not None and (w, h) != tuple(size):
        raise io.CaptureError(f"{path}: image is {w}x{h} but the other board images are {size[0]}x{size[1]}; "
                              "all images of a calibration must come from the same camera mode")
    return cv2.cvtColor(rgb, cv2.COLOR_RGB2GRAY)


def _publish(tmp: Path, out_json: Path, report_dir: Path) -> None:
    """Move the finished files from ``tmp`` onto their places (replacing an older run)."""
    if report_dir.exists():
        old = Path(tempfile.mkdtemp(dir=report_dir.parent, prefix=f".{report_dir.name}.old."))
        os.replace(report_dir, old / report_dir.name)
        shutil.rmtree(old, ignore_errors=True)
    os.replace(tmp / "report", report_dir)
    os.replace(tmp / "calib.json", out_json)


def run(image_dir: Path, out_json: Path, board, config, strict: bool = False, move_mm: float | None = None) -> dict:
    """Calibrate from ``image_dir`` and write ``out_json`` and its report; returns the calib dict."""
    from workbench.acquire import calibration as cal
    from workbench.report import calibration as rep

    t0 = time.perf_counter()
    ids, left_paths, right_paths = find_pairs(image_dir)
    stereo = bool(right_paths)
    if move_mm is not None and stereo:
        raise ValueError("--move-mm is for one camera moved between two shots; this folder holds right_* images too")
    size, grays, dets, skipped = None, {}, {"left": [], "right": []}, {}
    sides = ("left", "right") if stereo else ("left",)
    for key in ids:
        for side in sides:
            path = (left_paths if side == "left" else right_paths)[key]
            g = _read_gray(path, size)
            size = size or (g.shape[1], g.shape[0])
            d = cal.detect_board(g, board, config, path.name)
            if d is None:
                skipped[path.name] = f"no {board.inner_corners[0]}x{board.inner_corners[1]} {board.kind} found"
                if strict:
                    raise StageError("calibration", f"{path}: {skipped[path.name]} (--strict); remove the image, "
                                     "fix the view or check --board (inner corners: squares - 1 per side)")
            grays[path.name] = g
            dets[side].append(d)
    n_found = sum(d is not None for side in sides for d in dets[side])
    if n_found <= len(grays) // 2:
        # mostly missing: most likely a wrong --board; say which size the images hold
        first = next(name for name in grays if name in skipped)
        hint = cal.suggest_board_size(grays[first], board)
        if hint:
            advice = f"a {hint[0]}x{hint[1]} board is found in {first}: pass --board {hint[0]}x{hint[1]}"
        elif board.kind == "charuco":
            advice = (f"check --charuco (the marker dictionary; got {board.dictionary}), --board (inner corners: "
                      "squares - 1 per side) and --marker-mm")
        else:
            advice = "check --board (it counts inner corners: squares - 1 per side) and that the whole board is in view"
        raise StageError("calibration", f"a {board.inner_corners[0]}x{board.inner_corners[1]} {board.kind} was found in "
                         f"{n_found} of the {len(grays)} images in {image_dir}; {advice}")
    for name, why in skipped.items():
        log.warning("%s: %s; image skipped", Path(image_dir) / name, why)
    t_detect = time.perf_counter() - t0

    if stereo:
        result = cal.calibrate_rig(dets["left"], dets["right"], ids, board, size, config)
        calib = cal.stereo_calib_json(result, board, config, skipped)
        cams = {"left": result.left, "right": result.right}
    else:
        result = cal.calibrate_camera([d for d in dets["left"] if d is not None], size, config, "left")
        calib = cal.mono_calib_json(result, board, config, skipped, move_mm)
        cams = {"camera": result}
    notes = [w for c in cams.values() for w in c.warnings]
    if stereo:
        import numpy as np

        med = float(np.median(result.per_view_rms_px))
        for name, e in zip(result.view_names, result.per_view_rms_px):
            if e.max() > max(10 * med, 1.0):
                notes.append(f"pair {name}: stereo reprojection error {e.max():.2f} px (median {med:.3f}); the board "
                             "may have moved between the two shots")
    for n in notes:
        log.warning("%s", n)
    calib["calibration"]["warnings"] = notes
    t_calib = time.perf_counter() - t0 - t_detect

    out_json = Path(out_json).resolve()
    report_dir = out_json.with_name(out_json.stem + "_report")
    out_json.parent.mkdir(parents=True, exist_ok=True)
    tmp = Path(tempfile.mkdtemp(dir=out_json.parent, prefix=f".{out_json.stem}.tmp."))
    try:
        figs = {"fields": [], "corners": []}
        all_dets = {side: [d for d in dets[side] if d is not None] for side in sides}
        for (name, cam), side in zip(cams.items(), sides):
            png = f"distortion_{side}.png"
            io.write_image_rgb(tmp / "report" / png, rep.distortion_field_png(cam, all_dets[side], name))
            figs["fields"].append(png)
        names = [d.name for d in all_dets["left"]]
        series = {}
        if stereo:
            names = list(result.view_names)
            series = {"left (stereo)": result.per_view_rms_px[:, 0], "right (stereo)": result.per_view_rms_px[:, 1]}
        else:
            series = {"camera": result.per_view_rms_px}
        io.write_image_rgb(tmp / "report" / "per_view_errors.png", rep.per_view_errors_png(names, series))
        figs["errors"] = "per_view_errors.png"
        for (name, cam), side in zip(cams.items(), sides):
            # one half-size sheet per camera: PNG-encoding every full-size image took 0.5 s each
            drawn = [rep.detection_png(grays[d.name], d, cam, board) for d in all_dets[side]]
            png = f"corners_{side}.png"
            io.write_image_rgb(tmp / "report" / png, rep.contact_sheet(drawn))
            figs["corners"].append(png)
        page = rep.calibration_report(result, board, figs, config, skipped, notes)
        page.add_timings({"detect": t_detect, "calibrate": t_calib, "report": time.perf_counter() - t0 - t_detect - t_calib})
        page.write(tmp / "report")
        io.write_json(tmp / "calib.json", calib)
        os.chmod(tmp / "report", 0o755)
        _publish(tmp, out_json, report_dir)
    finally:
        shutil.rmtree(tmp, ignore_errors=True)
    return calib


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
    try:
        from workbench.acquire import calibration as cal

        kw = {}
        if args.charuco:
            kw = dict(kind="charuco", dictionary=args.charuco, marker_mm=args.marker_mm)
        board = cal.BoardSpec.parse(args.board, args.square_mm, **kw)
        config = cal.CalibrationConfig(distortion_model=args.model, stereo_mode=args.stereo_mode,
                                       detector=args.detector, min_views=args.min_views)
        calib = run(args.image_dir, out, board, config, args.strict, args.move_mm)
    except (StageError, ValueError, ImportError) as exc:
        print(f"calibrate: failed, nothing written to {out}: {exc}", file=sys.stderr)
        return 2
    rms = calib["reprojection_rms_px"]
    extra = f", baseline {calib['baseline_mm']:.2f} mm" if "baseline_mm" in calib else ""
    print(f"calibrate: wrote {out} (rig {calib['rig']}, RMS {rms}{extra}); report {out.with_name(out.stem + '_report')}"
          "/report.html")
    return 0


if __name__ == "__main__":
    sys.exit(main())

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
makes that an error). Every image goes through :mod:`workbench.io` (file checks, the pixel limit
read from the header, decoding). Exit status (README: Exit codes) 0 on success; 2 for invalid input:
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
MIN_BOARD_IMAGE_SIDE_PX = 32     # as capture images: below this no board corners can be told apart


def find_pairs(image_dir: Path) -> tuple[list[str], dict, dict]:
    """``left_<id>`` / ``right_<id>`` files -> (ids in order, id -> left path, id -> right path).

    Raises CaptureError naming the file for an unpaired image, a second image of one id, or a
    folder with no ``left_*``. Entries that are not regular files (folders, FIFOs, symlink loops)
    are kept, so that reading them names the defect instead of calling the image unpaired.
    """
    image_dir = Path(image_dir)
    if not image_dir.is_dir():
        what = "is a file, not an image folder" if image_dir.exists() else "image folder does not exist"
        raise io.CaptureError(f"{image_dir}: {what}", file=image_dir)
    found = {"left": {}, "right": {}}
    for p in sorted(image_dir.iterdir()):
        m = re.fullmatch(r"(left|right)_(.+)", p.stem)
        if m and p.suffix.lower() in IMAGE_EXTS:
            side, key = m.groups()
            if key in found[side]:
                raise io.CaptureError(f"{p}: a second {side} image with id '{key}' ({found[side][key].name}); "
                                      "keep one file per id", file=p)
            found[side][key] = p
    left, right = found["left"], found["right"]
    if not left:
        what = f"only right_* images ({len(right)})" if right else "no left_*.png images"
        raise io.CaptureError(f"{image_dir}: {what} (expected board images named left_<id>.png, "
                              "and right_<id>.png for a stereo rig)", file=image_dir)
    if right:
        alone = [(p, "left", k) for k, p in right.items() if k not in left] + \
                [(p, "right", k) for k, p in left.items() if k not in right]     # (file, missing partner, id)
        if alone:
            p, partner, key = alone[0]
            more = f"; {len(alone) - 1} more unpaired" if len(alone) > 1 else ""
            raise io.CaptureError(f"{p}: has no partner {partner}_{key}{p.suffix} ({len(left)} left_* and "
                                  f"{len(right)} right_* images; pairs are matched by the part after 'left_' / "
                                  f"'right_'{more}); add it or remove this file", file=p)
    ids = sorted(left, key=lambda k: (len(k), k))
    return ids, left, right


def check_image_sizes(paths: list[Path]) -> tuple[int, int] | None:
    """The one (width, height) of all board images from their headers, before any is decoded;
    CaptureError naming an image whose size differs from the others' (the most common size).
    None when no header says it (formats other than PNG/JPEG are checked as they are decoded)."""
    from collections import Counter

    sizes = {p: io.image_size_px(p) for p in paths}
    counts = Counter(wh for wh in sizes.values() if wh is not None)
    if not counts:
        return None
    (w, h), n = counts.most_common(1)[0]
    for p, wh in sizes.items():
        if wh is not None and wh != (w, h):
            raise io.CaptureError(f"{p}: image is {wh[0]}x{wh[1]} but {n} of the other board images are {w}x{h}; "
                                  "all images of a calibration must come from the same camera mode", file=p)
    return w, h


def _read_gray(path: Path, size: tuple[int, int] | None):
    gray = io.read_image_gray(path)
    h, w = gray.shape[:2]
    if min(w, h) < MIN_BOARD_IMAGE_SIDE_PX:
        raise io.CaptureError(f"{path}: image is {w}x{h} px; a board image needs at least {MIN_BOARD_IMAGE_SIDE_PX} px "
                              "a side", file=path)
    if size is not None and (w, h) != tuple(size):
        raise io.CaptureError(f"{path}: image is {w}x{h} but the other board images are {size[0]}x{size[1]}; "
                              "all images of a calibration must come from the same camera mode", file=path)
    return gray


def _missing(names: list[str]) -> str:
    return ", ".join(names[:6]) + (f" and {len(names) - 6} more" if len(names) > 6 else "")


def _stage_error(message: str, file=None) -> StageError:
    """A StageError of the calibration stage that names the image it is about (error.json ``file``)."""
    exc = StageError("calibration", message)
    exc.file = None if file is None else str(file)
    return exc


def _check_enough_views(ids, paths, dets, sides, board_name: str, min_views: int) -> None:
    """StageError naming the images without the board when a camera, or the pairs, fall short of
    ``min_views`` usable views (before any calibration runs)."""
    for side in sides:
        miss = [paths[side][k] for i, k in enumerate(ids) if dets[side][i] is None]
        if len(ids) - len(miss) < min_views:
            cam = side if len(sides) == 2 else "camera"
            where = f"; not found in {_missing([m.name for m in miss])}" if miss else ""
            raise _stage_error(f"{cam}: a {board_name} was found in {len(ids) - len(miss)} of the {len(ids)} "
                               f"{side}_* images, need >= {min_views} (--min-views){where}: take more views with "
                               "the whole board in sight", miss[0] if miss else None)
    if len(sides) == 2:
        miss = [paths["left" if dets["left"][i] is None else "right"][k] for i, k in enumerate(ids)
                if dets["left"][i] is None or dets["right"][i] is None]
        if len(ids) - len(miss) < min_views:
            raise _stage_error(f"stereo: the board was found in both images of {len(ids) - len(miss)} of the "
                               f"{len(ids)} pairs, need >= {min_views} (--min-views); missing in "
                               f"{_missing([m.name for m in miss])}: take more pairs with the whole board seen by "
                               "both cameras", miss[0])


def _publish(tmp: Path, out_json: Path, report_dir: Path) -> None:
    """Move the finished files from ``tmp`` onto their places (replacing an older run)."""
    if report_dir.exists():
        old = Path(tempfile.mkdtemp(dir=report_dir.parent, prefix=f".{report_dir.name}.old."))
        os.replace(report_dir, old / report_dir.name)
        shutil.rmtree(old, ignore_errors=True)
    os.replace(tmp / "report", report_dir)
    os.replace(tmp / "calib.json", out_json)
    (out_json.parent / "error.json").unlink(missing_ok=True)   # an earlier failure no longer holds


def run(image_dir: Path, out_json: Path, board, config, strict: bool = False, move_mm: float | None = None) -> dict:
    """Calibrate from ``image_dir`` and write ``out_json`` and its report; returns the calib dict."""
    from workbench.acquire import calibration as cal
    from workbench.report import calibration as rep

    t0 = time.perf_counter()
    ids, left_paths, right_paths = find_pairs(image_dir)
    stereo = bool(right_paths)
    if move_mm is not None and stereo:
        raise io.CaptureError(f"{image_dir}: --move-mm is for one camera moved between two shots; this folder "
                              "holds right_* images too (a two-camera rig: drop --move-mm)", file=image_dir)
    sides = ("left", "right") if stereo else ("left",)
    paths = {"left": left_paths, "right": right_paths}
    size = check_image_sizes([paths[side][key] for key in ids for side in sides])
    grays, dets, skipped = {}, {"left": [], "right": []}, {}
    board_name = f"{board.inner_corners[0]}x{board.inner_corners[1]} {board.kind}"
    for key in ids:                   # every image read and checked before any board search
        for side in sides:
            path = paths[side][key]
            g = _read_gray(path, size)
            size = size or (g.shape[1], g.shape[0])
            grays[path.name] = g
    for key in ids:
        for side in sides:
            path = paths[side][key]
            g = grays[path.name]
            d = cal.detect_board(g, board, config, path.name)
            if d is None:
                skipped[path.name] = f"no {board_name} found"
                if strict:
                    raise _stage_error(f"{path}: {skipped[path.name]} (--strict); remove the image, fix the view "
                                       "or check --board (inner corners: squares - 1 per side)", path)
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
        raise _stage_error(f"a {board_name} was found in {n_found} of the {len(grays)} images in {image_dir}; {advice}",
                           image_dir)
    for name, why in skipped.items():
        log.warning("%s: %s; image skipped", Path(image_dir) / name, why)
    _check_enough_views(ids, paths, dets, sides, board_name, config.min_views)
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
            # one half-size sheet per camera: PNG-encoding every full-size image is slow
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

"""Reconstruct a textured parametric face from one stereo capture.

    python pipelines/reconstruct.py CAPTURE_DIR --out OUT_DIR [--matcher svd|relaxation|sift]
        [--fit none|paper|joint|fine] [--template full|paper] [--landmarks file|auto]
        [--no-texture] [--no-report]

Writes into OUT_DIR: face.ply (fitted mesh, left-camera frame, mm, template connectivity and
vertex order), sparse.ply (the sparse corners, same frame), fill.ply (the fill points the fit
also used where no corner is, same frame; workbench/stereo/fill.py), params.json, timings.json,
and with texture face.obj / face.mtl / face_texture.png. All files appear only when every stage
succeeded; on failure the pipeline writes error.json (stage, error, file/field) and exits 2 for
invalid input, 1 for a capture the method cannot handle (README: Exit codes).

The five key points come from the capture's landmarks.json (``--landmarks file``, the default)
or are found in both images (``--landmarks auto``: MediaPipe's face mesh, matched between the
views; needs ``pip install '.[auto]'``; workbench/acquire/landmarks_auto.py), as they are when the capture
has no landmarks.json. Automatic points are written to OUT_DIR/landmarks.json (capture format:
check them, correct them with pipelines/pick_landmarks.py, copy them into the capture) and drawn
in OUT_DIR/landmarks.png.
"""
from __future__ import annotations

import argparse
import dataclasses
import logging
import shutil
import sys
import tempfile
import time
from pathlib import Path


from workbench import io, log
from workbench.fit.deformation import FIT_MODES
from workbench.stereo.matching import METHODS
from workbench.template import TEMPLATE_VARIANTS
from workbench.texture import texturing
from workbench.types import StageError

RESULT_FILES = ("face.ply", "sparse.ply", "fill.ply", "params.json", "timings.json", "face.obj", "face.mtl",
                "face_texture.png", "report.html", "landmarks.json", "landmarks.png")


def run(capture_dir: Path, out_dir: Path, matcher: str = "relaxation", fit: str = "fine", template: str = "full",
        texture: bool = True, report: bool = True, landmarks: str | None = None) -> dict:
    """Run the pipeline; returns params.json's content. Raises StageError / CaptureError.

    ``landmarks``: "file" (landmarks.json), "auto" (detected) or None (file when the capture
    has one, else auto).
    """
    from workbench.pipeline import build_config, params_json, read_capture_landmarks, reconstruct

    config = build_config(matcher, fit, template)
    t_lm = time.perf_counter()
    capture, auto = read_capture_landmarks(capture_dir, landmarks)
    t_lm = time.perf_counter() - t_lm
    if auto is not None:
        log.info("landmarks: found by %s (%d of 5 matched between the views) in %.2f s", auto.detector,
                 int(auto.refined.sum()), t_lm)
    t0 = time.perf_counter()
    rec = reconstruct(capture, config)
    params = params_json(rec, capture, config, out_dir)
    params["landmarks_source"] = "capture landmarks.json" if auto is None else f"automatic: {auto.detector}"
    timings = dict(rec.timings_s)
    out_dir.mkdir(parents=True, exist_ok=True)
    for name in RESULT_FILES:  # a stale result must not pass for this run's
        (out_dir / name).unlink(missing_ok=True)
    (out_dir / "error.json").unlink(missing_ok=True)
    with tempfile.TemporaryDirectory(dir=out_dir, prefix=".partial-") as tmp:
        tmp = Path(tmp)
        io.write_ply_mesh(tmp / "face.ply", rec.vertices_cam_mm, rec.template.faces,
                          comment="fitted face; left camera frame (OpenCV), mm; template vertex order")
        io.write_ply_points(tmp / "sparse.ply", rec.points_cam_mm, rec.sparse.colors_rgb)
        io.write_ply_points(tmp / "fill.ply", rec.fill_cam_mm, None if rec.fill is None else rec.fill.colors_rgb)
        if texture:
            t1 = time.perf_counter()
            tm = texturing.texture_reconstruction(rec, capture)
            t2 = time.perf_counter()
            texturing.write_textured_obj(tmp, tm.vertices, tm.faces, tm.uvs, tm.texture_rgb)
            # "texture" is the bake (in memory), as bench_render measures it; writing the files apart
            timings["texture"], timings["texture_files"] = t2 - t1, time.perf_counter() - t2
        timings["reconstruct_with_outputs"] = time.perf_counter() - t0
        if auto is not None:
            from workbench.acquire.landmarks_auto import landmarks_json, overlay_image

            timings["landmarks_auto"] = t_lm
            io.write_json(tmp / "landmarks.json", landmarks_json(auto))
            io.write_image_rgb(tmp / "landmarks.png", overlay_image(capture.left_rgb, capture.right_rgb, auto))
        io.write_json(tmp / "params.json", params)
        io.write_json(tmp / "timings.json", {"units": "s", **timings})
        if report:
            from workbench.report.pages import reconstruct_report

            reconstruct_report(tmp, rec, capture, params, timings)
        for f in sorted(tmp.iterdir()):
            shutil.move(str(f), out_dir / f.name)
    return params


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("capture_dir", type=Path,
                    help="capture folder (left.png, right.png, calib.json; landmarks.json unless --landmarks auto)")
    ap.add_argument("--out", type=Path, required=True, help="output folder")
    ap.add_argument("--matcher", default="relaxation", choices=METHODS, help="corner matcher (default: %(default)s)")
    ap.add_argument("--fit", default="fine", choices=FIT_MODES,
                    help="parameter estimation mode; none = alignment only (default: %(default)s)")
    ap.add_argument("--template", default="full", choices=TEMPLATE_VARIANTS, help="template resolution (default: %(default)s)")
    ap.add_argument("--landmarks", default=None, choices=["file", "auto"],
                    help="the five key points: the capture's landmarks.json, or found automatically (needs "
                         "pip install '.[auto]'); default: file, auto when the capture has no landmarks.json")
    ap.add_argument("--no-texture", action="store_true", help="skip the texture bake")
    ap.add_argument("--no-report", action="store_true", help="skip report.html")
    args = ap.parse_args(argv)
    logging.basicConfig(level=logging.INFO, format="%(message)s")
    try:
        params = run(args.capture_dir, args.out, args.matcher, args.fit, args.template,
                     texture=not args.no_texture, report=not args.no_report, landmarks=args.landmarks)
    except Exception as exc:  # noqa: BLE001 - every failure ends as error.json and one line
        from workbench.cli._errors import fail

        return fail("reconstruct", exc, args.out, RESULT_FILES)
    c = params["correspondence"]
    log.info("face.ply written to %s: %d of %d template vertices matched, rms %.2f mm, scale %s",
             args.out, c["matched"], c["template_vertices"], params["residuals"]["rms_mm"], params["scale_source"])
    return 0


if __name__ == "__main__":
    sys.exit(main())

"""Reconstruct a textured parametric face from one stereo capture.

    python pipelines/reconstruct.py CAPTURE_DIR --out OUT_DIR [--matcher svd|relaxation|sift]
        [--fit none|paper|joint|fine] [--template full|paper] [--landmarks file|auto]
        [--no-texture] [--no-report]

Writes into OUT_DIR: face.ply (fitted mesh, left-camera frame, mm, template connectivity and
vertex order), sparse.ply (the sparse corners, same frame), fill.ply (the fill points the fit
also used where no corner is, same frame; workbench/stereo/fill.py), params.json, timings.json,
and with texture face.obj / face.mtl / face_texture.png. All files appear only when every stage
succeeded; on failure the pipeline writes error.json (stage, error, file/field) and exits 2 for
invalid input, 1 for a capture the method cannot handle (README: Exit codes). The work is
:func:`workbench.pipeline.reconstruct_folder`.

The five key points come from the capture's landmarks.json (``--landmarks file``, the default)
or are found in both images (``--landmarks auto``: MediaPipe's face mesh, matched between the
views; needs ``pip install '.[auto]'``; workbench/acquire/landmarks_auto.py), as they are when the capture
has no landmarks.json. Automatic points are written to OUT_DIR/landmarks.json (capture format:
check them, correct them with pipelines/pick_landmarks.py, copy them into the capture) and drawn
in OUT_DIR/landmarks.png.
"""
from __future__ import annotations

import argparse
import logging
import sys
from pathlib import Path


from workbench import log
from workbench.fit.deformation import FIT_MODES
from workbench.stereo.matching import METHODS
from workbench.template import TEMPLATE_VARIANTS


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
    from workbench.pipeline import RESULT_FILES, reconstruct_folder

    try:
        params = reconstruct_folder(args.capture_dir, args.out, args.matcher, args.fit, args.template,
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

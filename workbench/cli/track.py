"""Track a video of the person: six emotion weights and a head pose per frame (the sender).

Usage::

    python pipelines/track.py VIDEO --reconstruct RECON_DIR --out DIR [--calib CALIB_JSON]
        [--capture CAPTURE_DIR] [--basis au|au_all|emotion] [--mapping JSON|none] [--no-filter]

VIDEO is the sender's camera (anything OpenCV's FFmpeg backend reads: mp4v, VP8/VP9, MJPG).
RECON_DIR is an output folder of ``pipelines/reconstruct.py`` (face.ply, params.json,
face_texture.png). CALIB_JSON holds the video camera's ``image_size`` [w, h], ``K`` and ``dist``
(default: the reconstruction's left camera, from its capture's calib.json). The capture's
left image (``--capture``, default the reconstruction's ``neutral_view.png`` or the capture
params.json names) calibrates where MediaPipe puts each landmark on this person, and its
corners on the face's rigid part, found again in each frame, anchor the pose
(``workbench.affect.tracking``).

Writes into DIR: ``track.json`` (``fps``, ``n_frames``, ``frames[]`` with ``index``, ``t_s``,
``found``, ``weights`` {happy, sad, fear, disgust, anger, surprise} in [0, 1], ``pose_deg``
{yaw, pitch, roll} in the telepresence stream's convention and ``R_camera``, the head's rotation
relative to its pose in the reconstruction in the video camera's frame: a head point X moves to
``R_camera (X - c) + c``), ``track.html`` (weights and pose over time, a filmstrip of frames beside
the avatar at the tracked weights and pose, per-stage timings as a fraction of real time) and
``filmstrip.png``. Files appear only when everything succeeded; on failure DIR gets error.json and
the exit status is 2 for invalid input, 1 otherwise (README: Exit codes). The work is
``workbench.affect.video_tracking`` (the tracked video, track.json) and ``workbench.report.track``
(track.html, the filmstrip).
"""
from __future__ import annotations

import argparse
import logging
import sys
import time
from pathlib import Path

import numpy as np

from workbench import io

log = logging.getLogger("workbench")
RESULT_FILES = ("track.json", "track.html", "filmstrip.png")
FILMSTRIP_FRAMES = 8


def run(video: Path, rdir: Path, out: Path, calib: Path | None = None, capture: Path | None = None,
        config=None, mapping_path="default") -> dict:
    """Track and write DIR's files (built in a temporary folder beside it, moved in when all succeeded)."""
    t_start = time.perf_counter()             # before the lazy imports: they are part of the command's time
    with io.staged_output(out, (*RESULT_FILES, "error.json")) as tmp:
        result = _run(Path(video), Path(rdir), tmp, calib, capture, config, mapping_path, t_start)
    return result


def _avatar(rec, texture):
    """avatar(weights, pose_deg) -> the face as the telepresence receiver shows it (the displayed avatar), 220 px high."""
    from workbench import telepresence as tp
    from workbench.affect import library as affect

    model = tp.receiver_model(rec.template, affect.load_library(rec.template.variant))
    face_mm = tp.face_frame_mm(rec.vertices_cam_mm, rec.sim)
    draw = tp.FrameRenderer(model, texture, tp.video_camera(face_mm, 200, 220))
    state = None if model.display is None else model.display.neutral(face_mm)
    return lambda weights, pose_deg: draw(tp.shown(model, face_mm, weights, pose_deg, state))


def _run(video: Path, rdir: Path, out: Path, calib, capture, config, mapping_path, t_start: float) -> dict:
    from workbench.affect import tracking as tk, video_source
    from workbench.affect import video_tracking as vt
    from workbench.report.track import filmstrip, track_report

    config = config or tk.TrackerConfig()
    t_all = time.perf_counter()
    rec, person, camera, mapping, timings = vt.prepare_tracking(rdir, calib, capture, config, mapping_path)
    cap, info = video_source.open_video(video)
    cap.release()
    n_guess = max(info.n_frames, 1)
    keep = set(np.linspace(0, n_guess - 1, FILMSTRIP_FRAMES).round().astype(int).tolist())
    res = vt.track_video(video, rec, person, camera, config, mapping, keep)
    warnings = vt.check_result(video, res, vt.eye_distance_px(person, camera.K))
    for w in warnings:
        log.warning("track: %s", w)
    timings.update(res["timings_s"])
    t1 = time.perf_counter()
    tex_path = Path(rdir) / "face_texture.png"
    texture = io.read_image_rgb(tex_path) if tex_path.is_file() else None
    strip = filmstrip(res, sorted(keep), None if texture is None else _avatar(rec, texture))
    if strip is not None:
        io.write_image_rgb(out / "filmstrip.png", strip)
    timings["filmstrip"] = time.perf_counter() - t1
    doc = vt.track_document(video, rec, person, camera, config, mapping, res, warnings)
    timings["total"] = time.perf_counter() - t_all
    doc["speed"]["command_s_over_video_s"] = (time.perf_counter() - t_start) / doc["duration_s"]
    doc["speed"]["command_note"] = ("the whole command over the video's duration: loading the modules and the "
                                    "reconstruction, the landmark calibration, tracking and the filmstrip; a "
                                    "live sender pays the start-up once")
    track_report(out, doc, res["frames"], strip is not None, texture is not None, timings)
    io.write_json(out / "track.json", doc)
    return doc


def main(argv=None) -> int:
    from workbench.affect import tracking as tk

    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("video", type=Path, help="the sender's video")
    ap.add_argument("--reconstruct", type=Path, required=True, metavar="RECON_DIR",
                    help="output folder of pipelines/reconstruct.py")
    ap.add_argument("--out", type=Path, required=True, help="write track.json, track.html here")
    ap.add_argument("--calib", type=Path, default=None, metavar="CALIB_JSON", help="the video camera's calibration JSON (image_size, K, "
                    "dist); default: the reconstruction's left camera")
    ap.add_argument("--capture", type=Path, default=None, metavar="CAPTURE_DIR", help="the reconstruction's capture folder (default: the "
                    "one params.json names); its left image calibrates the landmarks")
    ap.add_argument("--basis", default="au", choices=tk.BASES, help="fit the action units the six emotions use (au) "
                    "or all of them (au_all), then the emotion mapping; or the six emotion fields (default: %(default)s)")
    ap.add_argument("--mapping", default="default", help="emotion mapping JSON, 'none' for the library's "
                    "prototypes (default: workbench/affect/track_mapping.json)")
    ap.add_argument("--no-filter", action="store_true", help="no temporal filter")
    args = ap.parse_args(argv)
    logging.basicConfig(level=logging.INFO, format="%(levelname)s %(name)s: %(message)s")
    try:
        config = tk.TrackerConfig(basis=args.basis, **({"min_cutoff_hz": None} if args.no_filter else {}))
    except ValueError as exc:
        ap.error(str(exc))
    mapping = {"default": "default", "none": None}.get(args.mapping, args.mapping)
    try:
        doc = run(args.video, args.reconstruct, args.out, args.calib, args.capture, config, mapping)
    except Exception as exc:  # noqa: BLE001 - every failure ends as error.json and one line
        from workbench.cli._errors import fail

        return fail("track", exc, args.out, RESULT_FILES)
    print(f"{doc['n_frames']} frames, face found on {doc['found_frames']}, tracked at "
          f"{doc['speed']['track_s_over_video_s']:.2f}x real time (the whole command "
          f"{doc['speed']['command_s_over_video_s']:.2f}x, with start-up and filmstrip); wrote {args.out}/track.json "
          "and track.html")
    return 0


if __name__ == "__main__":
    sys.exit(main())

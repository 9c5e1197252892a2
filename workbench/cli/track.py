"""Track a video of the person: six emotion weights and a head pose per frame (the sender).

Usage::

    python pipelines/track.py VIDEO --reconstruct RECON_DIR --out DIR [--calib CALIB_JSON]
        [--capture CAPTURE_DIR] [--basis au|au_all|emotion] [--mapping JSON|none] [--no-filter]

VIDEO is the sender's camera (anything OpenCV's FFmpeg backend reads: mp4v, VP8/VP9, MJPG).
RECON_DIR is an output folder of ``pipelines/reconstruct.py`` (face.ply, params.json,
face_texture.png). CALIB_JSON holds the video camera's ``image_size`` [w, h], ``K`` and ``dist``
(default: the reconstruction's left camera, from its capture's calib.json). The capture's
left image (``--capture``, default the capture params.json names) calibrates where MediaPipe
puts each landmark on this person (``workbench.affect.tracking``).

Writes into DIR: ``track.json`` (``fps``, ``n_frames``, ``frames[]`` with ``index``, ``t_s``,
``found``, ``weights`` {happy, sad, fear, disgust, anger, surprise} in [0, 1], ``pose_deg``
{yaw, pitch, roll} in the telepresence stream's convention and ``R_camera``, the head's rotation
relative to its pose in the reconstruction in the video camera's frame: a head point X moves to
``R_camera (X - c) + c``), ``track.html`` (weights and pose over time, a filmstrip of frames beside
the avatar at the tracked weights and pose, per-stage timings as a fraction of real time) and
``filmstrip.png``. Files appear only when everything succeeded; on failure DIR gets error.json and
the exit status is 2 for invalid input, 1 otherwise (README: Exit codes).
"""
from __future__ import annotations

import argparse
import html
import logging
import math
import sys
import time
from pathlib import Path

import numpy as np

from workbench import io
from workbench.affect.tracking_run import check_result, eye_distance_px, frame_records, track_video

log = logging.getLogger("workbench")
RESULT_FILES = ("track.json", "track.html", "filmstrip.png")
FILMSTRIP_FRAMES = 8


def _svg_plot(t, series: dict, title: str, ylabel: str, ylim=None, width=820, height=230, found=None) -> str:
    """Line plot of named series over time (self-contained SVG); grey bands where no face was found."""
    colours = ["#d62728", "#1f77b4", "#9467bd", "#2ca02c", "#ff7f0e", "#17becf", "#8c564b"]
    t = np.asarray(t, float)
    vals = np.concatenate([np.asarray(v, float) for v in series.values()])
    lo, hi = ylim if ylim else (float(np.nanmin(vals)), float(np.nanmax(vals)))
    if hi - lo < 1e-9:
        hi = lo + 1.0
    L, R, T, B = 50, 110, 24, 30
    tx = lambda x: L + (width - L - R) * (x - t[0]) / max(t[-1] - t[0], 1e-9)  # noqa: E731
    ty = lambda y: T + (height - T - B) * (1 - (y - lo) / (hi - lo))  # noqa: E731
    p = [f'<svg xmlns="http://www.w3.org/2000/svg" width="{width}" height="{height}" font-family="sans-serif" '
         f'font-size="11"><text x="{L}" y="14" font-weight="bold">{html.escape(title)}</text>']
    if found is not None:
        dt = (t[-1] - t[0]) / max(len(t) - 1, 1)
        for i, f in enumerate(found):
            if not f:
                p.append(f'<rect x="{tx(t[i] - dt / 2):.1f}" y="{T}" width="{max(tx(t[0] + dt) - tx(t[0]), 1):.1f}" '
                         f'height="{height - T - B}" fill="#ddd"/>')
    for k in range(5):
        y = lo + (hi - lo) * k / 4
        p.append(f'<line x1="{L}" x2="{width - R}" y1="{ty(y):.1f}" y2="{ty(y):.1f}" stroke="#eee"/>'
                 f'<text x="{L - 4}" y="{ty(y) + 4:.1f}" text-anchor="end">{y:.3g}</text>')
    for k in range(int(t[-1]) + 1):
        p.append(f'<text x="{tx(k):.1f}" y="{height - B + 14}" text-anchor="middle">{k}</text>')
    p.append(f'<text x="{(L + width - R) / 2}" y="{height - 4}" text-anchor="middle" fill="#666">time (s)</text>'
             f'<text x="12" y="{(T + height - B) / 2}" fill="#666" transform="rotate(-90 12 {(T + height - B) / 2})" '
             f'text-anchor="middle">{html.escape(ylabel)}</text>')
    for j, (name, v) in enumerate(series.items()):
        c = colours[j % len(colours)]
        pts = " ".join(f"{tx(a):.1f},{ty(b):.1f}" for a, b in zip(t, np.asarray(v, float)) if math.isfinite(b))
        p.append(f'<polyline fill="none" stroke="{c}" stroke-width="1.5" points="{pts}"/>'
                 f'<text x="{width - R + 8}" y="{T + 14 * j + 8}" fill="{c}">{html.escape(name)}</text>')
    return "".join(p) + "</svg>"


def _filmstrip(rec, texture, res, indices) -> np.ndarray | None:
    """Rows of (video frame, avatar at the tracked weights and pose) for ``indices``."""
    import cv2

    from workbench import telepresence as tp
    from workbench.affect import library as affect

    model = tp.receiver_model(rec.template, affect.load_library(rec.template.variant))
    face_mm = tp.face_frame_mm(rec.vertices_cam_mm, rec.sim)
    cam = tp.video_camera(face_mm, 200, 220)
    draw = tp.FrameRenderer(model, texture, cam) if texture is not None else None
    tiles = []
    for i in indices:
        img = res["kept"].get(i)
        if img is None:
            continue
        fr = res["frames"][i]
        h, w = img.shape[:2]
        s = 220 / h
        vid = cv2.resize(img[:, :, ::-1], (int(round(w * s)), 220), interpolation=cv2.INTER_AREA)
        parts = [vid]
        if draw is not None:
            parts.append(draw(tp.animate(model, face_mm, fr.weights, fr.pose_deg)))
        tile = np.concatenate(parts, axis=1)
        cap = np.full((40, tile.shape[1], 3), 255, np.uint8)
        top = max(zip(fr.weights, tp.EMOTIONS))
        lab1 = f"frame {i}, {fr.t_s:.2f} s" + ("" if fr.found else " (no face: held)")
        lab2 = (f"{top[1]} {top[0]:.2f}" if top[0] >= 0.3 else "neutral") + \
            f"  yaw {fr.pose_deg[0]:+.0f} pitch {fr.pose_deg[1]:+.0f} roll {fr.pose_deg[2]:+.0f}"
        cv2.putText(cap, lab1, (6, 15), cv2.FONT_HERSHEY_SIMPLEX, 0.45, (0, 0, 0), 1, cv2.LINE_AA)
        cv2.putText(cap, lab2, (6, 33), cv2.FONT_HERSHEY_SIMPLEX, 0.45, (0, 0, 0), 1, cv2.LINE_AA)
        tiles.append(np.concatenate([tile, cap], axis=0))
    if not tiles:
        return None
    wmax = max(t.shape[1] for t in tiles)
    tiles = [np.pad(t, ((0, 0), (0, wmax - t.shape[1]), (0, 0)), constant_values=255) for t in tiles]
    cols = 2
    rows = []
    for r in range(0, len(tiles), cols):
        row = tiles[r:r + cols]
        while len(row) < cols:
            row.append(np.full_like(tiles[0], 255))
        rows.append(np.concatenate(row, axis=1))
    return np.concatenate(rows, axis=0)


def run(video: Path, rdir: Path, out: Path, calib: Path | None = None, capture: Path | None = None,
        config=None, mapping_path="default") -> dict:
    """Track and write DIR's files (built in a temporary folder beside it, moved in when all succeeded)."""
    with io.staged_output(out, (*RESULT_FILES, "error.json")) as tmp:
        result = _run(Path(video), Path(rdir), tmp, calib, capture, config, mapping_path)
    return result


def prepare(rdir: Path, calib: Path | None, capture: Path | None, config, mapping_path="default"):
    """(reconstruction, person, camera, mapping, timings): everything the sender needs before frame 0."""
    from workbench.affect import tracking as tk

    timings = {}
    t0 = time.perf_counter()
    rec, person, camera, mapping = tk.prepare_sender(rdir, calib, capture, config, mapping_path)
    timings["load_and_calibrate"] = time.perf_counter() - t0
    return rec, person, camera, mapping, timings


def _run(video: Path, rdir: Path, out: Path, calib, capture, config, mapping_path) -> dict:
    from workbench import io
    from workbench.affect import tracking as tk

    config = config or tk.TrackerConfig()
    t_all = time.perf_counter()
    rec, person, camera, mapping, timings = prepare(rdir, calib, capture, config, mapping_path)
    cap, info = tk.open_video(video)
    cap.release()
    n_guess = max(info.n_frames, 1)
    keep = set(np.linspace(0, n_guess - 1, FILMSTRIP_FRAMES).round().astype(int).tolist())
    res = track_video(video, rec, person, camera, config, mapping, keep)
    info, frames = res["info"], res["frames"]
    n = len(frames)
    duration = n / info.fps
    warnings = check_result(video, res, eye_distance_px(person, camera.K))
    for w in warnings:
        log.warning("track: %s", w)
    timings.update(res["timings_s"])
    t1 = time.perf_counter()
    tex_path = Path(rdir) / "face_texture.png"
    texture = io.read_image_rgb(tex_path) if tex_path.is_file() else None
    strip = _filmstrip(rec, texture, res, sorted(keep))
    if strip is not None:
        io.write_image_rgb(out / "filmstrip.png", strip)
    timings["filmstrip"] = time.perf_counter() - t1
    found = [f.found for f in frames]
    track_s = sum(v for k, v in res["timings_s"].items())
    doc = {
        "video": video.name, "reconstruct_dir": rec.name, "fps": info.fps, "n_frames": n, "duration_s": duration,
        "camera": {"source": camera.source, "image_size": list(camera.image_size), "K": camera.K.tolist(),
                   "dist": camera.dist.tolist()},
        "frame": "video camera, OpenCV axes (x right, y down, z forward), mm; R_camera: head point X moves to "
                 "R_camera (X - c) + c, relative to the head's pose in the reconstruction; pose_deg: "
                 "workbench.telepresence.pose_matrix(yaw, pitch, roll) = the same rotation in the face frame",
        "method": {"landmarks": "MediaPipe face mesh 0.10 (tracking mode), face oval left out",
                   "landmark_calibration": res["person"].calibration, "basis": config.basis,
                   "basis_names": list(person.basis_names), "mapping": mapping.source,
                   "filter": ("none" if config.min_cutoff_hz is None else
                              f"one-euro on the weights, min cutoff {config.min_cutoff_hz} Hz, beta {config.beta}"
                              + ("; and on the rotation" if config.filter_pose else "; rotation unfiltered"))},
        "found_frames": int(sum(found)), "found_fraction": sum(found) / n,
        "residual_px_median": float(np.median([f.residual_px for f in frames if f.found])),
        "warnings": warnings,
        "speed": {"track_s_over_video_s": track_s / duration,
                  "stages_over_video_s": {k: v / duration for k, v in res["timings_s"].items()},
                  "note": "wall time of each stage over the video's duration (1 = real time), one compute thread"},
        "frames": frame_records(frames),
    }
    io.write_json(out / "track.json", doc)
    timings["total"] = time.perf_counter() - t_all
    _report(out, doc, frames, strip is not None, texture is not None, timings)
    return doc


def _report(out: Path, doc: dict, frames, have_strip: bool, have_avatar: bool, timings: dict) -> None:
    from workbench.affect.tracking import EMOTIONS
    from workbench.report.html import Report

    t = [f.t_s for f in frames]
    found = [f.found for f in frames]
    rep = Report(f"Track: {doc['video']} with {doc['reconstruct_dir']}")
    rep.add_text("What this is", (
        f"{doc['n_frames']} frames at {doc['fps']:g} fps ({doc['duration_s']:.1f} s); face found on "
        f"{doc['found_frames']} ({100 * doc['found_fraction']:.1f} %). Per frame MediaPipe's face mesh, then the "
        f"head pose and the {doc['method']['basis']} intensities fitted jointly to the landmarks (the person's own "
        f"fitted face and displacement fields; landmarks calibrated on: {doc['method']['landmark_calibration']}), "
        f"then the emotion weights ({doc['method']['mapping']}) and the filter ({doc['method']['filter']}). "
        "Grey bands: no face (the values of the last found frame are held)."))
    if doc["warnings"]:
        rep.add_table("Warnings", [{"warning": w} for w in doc["warnings"]])
    W = np.array([f.weights for f in frames])
    P = np.array([f.pose_deg for f in frames])
    rep.add_html("<figure>" + _svg_plot(t, {e: W[:, k] for k, e in enumerate(EMOTIONS)}, "Emotion weights",
                                        "weight", (0.0, 1.0), found=found) + "</figure>")
    rep.add_html("<figure>" + _svg_plot(t, {n: P[:, k] for k, n in enumerate(("yaw", "pitch", "roll"))},
                                        "Head pose (stream convention)", "degrees", found=found) + "</figure>")
    if have_strip:
        rep.add_figure("Filmstrip: video frame and the avatar at the tracked weights and pose", "filmstrip.png",
                       "avatar: the telepresence receiver's emotion rule and pose" if have_avatar else
                       "no face_texture.png in the reconstruction: video frames only")
    sp = doc["speed"]
    rep.add_table("Speed as a fraction of real time (wall time / video duration)",
                  [{"stage": k, "fraction_of_real_time": v} for k, v in sp["stages_over_video_s"].items()]
                  + [{"stage": "track (sum)", "fraction_of_real_time": sp["track_s_over_video_s"]}])
    rep.add_config(doc["method"], "Method")
    rep.add_timings({k: v for k, v in timings.items() if k != "total"})
    rep.write(out, "track.html")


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
          f"{doc['speed']['track_s_over_video_s']:.2f}x real time; wrote {args.out}/track.json and track.html")
    return 0


if __name__ == "__main__":
    sys.exit(main())

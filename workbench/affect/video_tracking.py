"""A video tracked into emotion weights and head pose per frame, as ``workbench track`` writes it
(the sender). The tracker itself is :mod:`workbench.affect.tracking`; this module runs it over a
whole video, checks the result (no face, someone else's face) and lays out track.json.

Frames: the video camera's (OpenCV axes), mm; ``pose_deg`` in the telepresence stream's convention.
"""
from __future__ import annotations

import math
import time
from pathlib import Path

import numpy as np

from workbench import io
from workbench.affect import tracking as tk, video_source
from workbench.affect.tracking import EMOTIONS
from workbench.types import StageError

NO_FACE_WARN_S = 1.0          # a stretch without a face at least this long gets a warning
# median residual of the rigid landmarks (tracking.RIGID_MM) / eye distance above this: probably
# someone else. On the dev videos the same person gave 0.0149 / 0.0175 and the other person's
# reconstruction 0.0268 / 0.0308; 0.022 is about the geometric mean of the closest pair. (The RMS of
# all landmarks separated them less, 0.024-0.028 against 0.036-0.048: the AUs absorb part of
# another face.)
IDENTITY_RESIDUAL = 0.022


def no_face_stretches(found, fps: float, min_s: float = NO_FACE_WARN_S) -> list:
    """[(first, last)] frame ranges without a face lasting at least ``min_s`` seconds."""
    out, start = [], None
    for i, f in enumerate(list(found) + [True]):
        if not f and start is None:
            start = i
        elif f and start is not None:
            if (i - start) / fps >= min_s:
                out.append((start, i - 1))
            start = None
    return out


def eye_distance_px(person, K) -> float:
    """Distance of the inner eye corners of the neutral face projected by K (face scale, px)."""
    from workbench.template import load_template

    kp = load_template("full").key_points
    X = person.neutral_mm[[kp["left_eye_inner_corner"], kp["right_eye_inner_corner"]]]
    x = X @ np.asarray(K).T
    x = x[:, :2] / x[:, 2:]
    return float(np.linalg.norm(x[0] - x[1]))


def prepare_tracking(rdir: Path, calib: Path | None, capture: Path | None, config, mapping_path="default"):
    """(reconstruction, person, camera, mapping, timings): everything the sender needs before frame 0."""
    timings = {}
    t0 = time.perf_counter()
    rec, person, camera, mapping = tk.prepare_sender(rdir, calib, capture, config, mapping_path)
    timings["load_and_calibrate"] = time.perf_counter() - t0
    return rec, person, camera, mapping, timings



def track_video(video: Path, rec, person, camera, config, mapping, keep_frames=(), keep_all: bool = False) -> dict:
    """Run the tracker over ``video``; frames listed in ``keep_frames`` (all with ``keep_all``)
    are kept (BGR) for figures."""
    cap, info = video_source.open_video(video)
    cap.release()
    if (info.width, info.height) != tuple(camera.image_size_px):
        raise io.CaptureError(f"{video}: frames are {info.width}x{info.height} px but the calibration ({camera.name}) "
                           f"is for {camera.image_size_px[0]}x{camera.image_size_px[1]} px: pass the video camera's own "
                           "calibration with --calib CALIB_JSON", file=video, field="image_size")
    frames, kept = [], {}
    timings = {"decode": 0.0, "landmarks": 0.0, "fit": 0.0, "map_filter": 0.0}
    tracker = tk.Tracker(person, camera.K, camera.dist_coeffs, mapping, config, camera.image_size_px)
    try:
        it = video_source.video_frames(video)
        while True:
            t0 = time.perf_counter()
            try:
                i, t_s, img = next(it)
            except StopIteration:
                break
            timings["decode"] += time.perf_counter() - t0
            fr = tracker.step(img, t_s)
            for k, v in fr.timings_s.items():
                timings[k] += v
            frames.append(fr)
            if keep_all or i in keep_frames:
                kept[i] = img
    finally:
        tracker.close()
    return {"info": info, "frames": frames, "kept": kept, "timings_s": timings, "person": tracker.person}


def check_result(video: Path, res: dict, eye_px: float) -> list:
    """Warnings (and StageError when no face at all) for the tracked frames."""
    frames, fps = res["frames"], res["info"].fps
    found = [f.found for f in frames]
    warnings = []
    if not any(found):
        raise StageError("track", f"{video}: MediaPipe's face mesh found no face in any of the {len(frames)} frames "
                         "(is the face in view, lit and at least ~80 px wide?)")
    for a, b in no_face_stretches(found, fps):
        warnings.append(f"{video.name}: no face in frames {a}-{b} ({(b - a + 1) / fps:.1f} s); the stream holds "
                        f"the values of frame {a - 1 if a > 0 else 'none (zeros)'} there")
    res_px = float(np.median([f.rigid_residual_px for f in frames if f.found]))
    rel = res_px / eye_px
    if rel > IDENTITY_RESIDUAL:
        warnings.append(f"{video.name}: the reconstruction fits this face badly (median residual of the landmarks "
                        f"no expression moves {res_px:.2f} px = {rel:.3f} of the eye distance, above "
                        f"{IDENTITY_RESIDUAL}): the video probably shows someone else than the reconstruction, "
                        "or another camera")
    return warnings


def frame_records(frames) -> list:
    """track.json's ``frames[]``: per frame index, time, found, weights, pose, R_camera, residual."""
    out = []
    for f in frames:
        out.append({"index": f.index, "t_s": round(f.t_s, 4), "found": bool(f.found),
                    "weights": {e: round(float(w), 4) for e, w in zip(EMOTIONS, f.weights)},
                    "pose_deg": {k: round(float(v), 3) for k, v in zip(("yaw", "pitch", "roll"), f.pose_deg)},
                    "R_camera": np.round(f.R_camera, 6).tolist(),
                    **({"held": True} if f.held else {}),
                    "residual_px": None if not math.isfinite(f.residual_px) else round(f.residual_px, 3)})
    return out


def track_document(video: Path, rec, person, camera, config, mapping, res: dict, warnings: list) -> dict:
    """track.json's content (the CLI's docstring names the keys) of a :func:`track_video` result."""
    info, frames = res["info"], res["frames"]
    n = len(frames)
    duration = n / info.fps
    found = [f.found for f in frames]
    track_s = sum(v for k, v in res["timings_s"].items())
    doc = {
        "video": video.name, "reconstruct_dir": rec.name, "fps": info.fps, "n_frames": n, "duration_s": duration,
        "camera": {"source": camera.name, "image_size": list(camera.image_size_px), "K": camera.K.tolist(),
                   "dist": camera.dist_coeffs.tolist()},
        "frame": "video camera, OpenCV axes (x right, y down, z forward), mm; R_camera: head point X moves to "
                 "R_camera (X - c) + c, relative to the head's pose in the reconstruction; pose_deg: "
                 "workbench.telepresence.pose_matrix(yaw, pitch, roll) = the same rotation in the face frame",
        "method": {"landmarks": "MediaPipe face mesh 0.10 (tracking mode), face oval left out",
                   "landmark_calibration": res["person"].calibration, "basis": config.basis,
                   "basis_names": list(person.basis_names), "mapping": mapping.source,
                   "filter": ("none" if config.min_cutoff_hz is None else
                              f"one-euro on the weights, min cutoff {config.min_cutoff_hz} Hz, beta {config.beta}"
                              + ("; and on the rotation" if config.filter_pose else "; rotation unfiltered")),
                   "dead_zone": config.dead_zone},
        "found_frames": int(sum(found)), "found_fraction": sum(found) / n,
        "residual_px_median": float(np.median([f.residual_px for f in frames if f.found])),
        "rigid_residual_px_median": float(np.median([f.rigid_residual_px for f in frames if f.found])),
        "rigid_residual_over_eye_distance": float(np.median([f.rigid_residual_px for f in frames if f.found]))
        / eye_distance_px(person, camera.K),
        "warnings": warnings,
        "speed": {"track_s_over_video_s": track_s / duration,
                  "stages_over_video_s": {k: v / duration for k, v in res["timings_s"].items()},
                  "note": "wall time of each stage over the video's duration (1 = real time), one compute thread"},
        "frames": frame_records(frames),
    }
    return doc

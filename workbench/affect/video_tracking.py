"""A video tracked into emotion weights and head pose per frame, as ``workbench track`` writes it
(the sender). The tracker itself is :mod:`workbench.affect.tracking`; this module builds what it
needs from a reconstruction folder (the person's model, the camera, the mapping), runs it over a
whole video or a live camera (:class:`Sender`), checks the result (no face, someone else's face)
and lays out track.json.

Frames: the video camera's (OpenCV axes), mm; ``pose_deg`` in the telepresence stream's convention.
"""
from __future__ import annotations

import dataclasses
import logging
import math
import time
from pathlib import Path

import numpy as np

from workbench import _checks, io
from workbench.acquire.landmarks_auto import LandmarkDetector
from workbench.affect import tracking as tk, video_source
from workbench.affect.emotion_mapping import MAPPING_FILE, load_mapping
from workbench.affect.tracking import (EMOTIONS, PersonModel, Tracker, TrackerConfig, calibrate_landmarks,
                                       person_model, pose_gradient)
from workbench.affect.video_source import camera_frames, open_video, read_video_calib, video_frames
from workbench.camera import Camera
from workbench.conversions import undistort_px
from workbench.types import StageError

log = logging.getLogger("workbench")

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
    rec, person, camera, mapping = prepare_sender(rdir, calib, capture, config, mapping_path)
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
    """track.json's ``frames[]``: per frame index, time, found, weights, pose, R_camera, residual, and
    how many anchors the pose was fitted to."""
    out = []
    for f in frames:
        out.append({"index": f.index, "t_s": round(f.t_s, 4), "found": bool(f.found),
                    "weights": {e: round(float(w), 4) for e, w in zip(EMOTIONS, f.weights)},
                    "pose_deg": {k: round(float(v), 3) for k, v in zip(("yaw", "pitch", "roll"), f.pose_deg)},
                    "R_camera": np.round(f.R_camera, 6).tolist(),
                    **({"held": True} if f.held else {}),
                    "residual_px": None if not math.isfinite(f.residual_px) else round(f.residual_px, 3),
                    "anchors": int(f.anchors)})
    return out


def _anchor_text(person, config, frames) -> str:
    """track.json ``method.anchors``: whether the pose was fitted to anchors of the neutral reference, and how many."""
    if not config.anchors:
        return "off"
    if person.reference is None:
        return "none: no neutral reference image (the landmarks were not calibrated on the capture)"
    n = [f.anchors for f in frames if f.found]
    return (f"points of {person.reference.source} found again by Lucas-Kanade, on the face's rigid part "
            f"(basis motion < {config.anchor_rigid_mm:g} mm), weight {config.anchor_weight:g}, in the pose passes: "
            f"median {int(np.median(n)) if n else 0} per frame, none on {sum(k == 0 for k in n)} of {len(n)} frames")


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
                   "landmark_calibration": res["person"].calibration_text, "basis": config.basis,
                   "basis_names": list(person.basis_names), "mapping": mapping.source,
                   "filter": ("none" if config.min_cutoff_hz is None else
                              f"one-euro on the weights, min cutoff {config.min_cutoff_hz} Hz, beta {config.beta}"
                              + ("; and on the rotation" if config.filter_pose else "; rotation unfiltered")),
                   "anchors": _anchor_text(person, config, frames),
                   "dead_zone": config.dead_zone,
                   "neutral_reference": (f"the mean intensities of the first {config.neutral_frames} frames with a face "
                                         "(the sender is taken to start with a neutral face)" if config.neutral_frames
                                         else "the neutral capture's calibration alone")},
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


# ----------------------------------------------------------------------------- from a reconstruction folder


def capture_dir_of(rdir: Path, params: dict) -> Path | None:
    """The capture folder a reconstruction names (params.json ``capture_dir``), or None: relative to
    the reconstruction, else to the working directory (``io.display_path`` writes one or the other)."""
    rec = params.get("capture_dir")
    if not rec:
        return None
    for cand in (Path(rdir) / rec, Path(rec)):
        if (cand / "calib.json").is_file():
            return cand
    return None


def default_camera(rec, capture_dir=None) -> Camera:
    """The left camera of a reconstruction (``affect.library.FittedFace``): its capture's calib.json
    (``capture_dir``, default the one params.json names), else the camera of its ``neutral_view``."""
    rdir = rec.params.path.parent
    cdir = Path(capture_dir) if capture_dir is not None else capture_dir_of(rdir, rec.params.data)
    if cdir is not None:
        cal = io.read_calibration(cdir / "calib.json")
        return cal.camera("left", name="reconstruction's left camera (capture calib.json)")
    view = neutral_view_of(rdir, rec.params.data)
    if view is None:
        raise io.CaptureError(f"{rec.name}/params.json: its 'capture_dir' does not lead to a capture folder and it "
                              "has no 'neutral_view', so the video camera is unknown: pass --calib CALIB_JSON "
                              "(image_size, K, dist)", field="capture_dir")
    _, K, dist, size = view
    try:
        return Camera(K, image_size_px=size, dist_coeffs=dist, name="reconstruction's left camera (params.json "
                      "neutral_view)")
    except ValueError as exc:
        raise io.CaptureError(f"{rec.name}/params.json: 'neutral_view' camera: {exc}; reconstruct the capture "
                              f"again", field="neutral_view") from exc


def neutral_view_of(rdir: Path, params: dict):
    """(path, K, dist, image size (w, h)) of the reconstruction's own ``neutral_view.png``
    (``pipeline.neutral_view``), or None when it has none; the image itself is not read."""
    nv = params.get("neutral_view")
    if not nv or not (Path(rdir) / str(nv.get("file", ""))).is_file():
        return None
    try:
        K = _checks.as_array(nv["K"], "neutral_view K", (3, 3))
        dist = _checks.as_array(nv["dist"], "neutral_view dist", (5,))
        size = tuple(int(x) for x in nv["image_size"])
    except (KeyError, TypeError, ValueError) as exc:
        raise io.CaptureError(f"{Path(rdir).name}/params.json: 'neutral_view' needs K (3x3), dist (5) and image_size "
                              f"({exc}); reconstruct the capture again", field="neutral_view") from exc
    return Path(rdir) / nv["file"], K, dist, size


def build_person(rec, config: TrackerConfig | None = None, library=None,
                 capture_dir=None) -> PersonModel:
    """The person's model of a reconstruction (``affect.library.FittedFace``), landmarks calibrated on
    the neutral face at the reconstruction's pose as the left camera saw it: the capture's left
    image (``capture_dir``), else the reconstruction's own ``neutral_view.png`` (a copy of it),
    else the capture params.json names; without any, left for the first video frame (module
    docstring, step 2). Then for the head's turns, on renders of the avatar (its texture)."""
    import cv2

    from workbench.affect import library as affect

    config = config or TrackerConfig()
    library = library or affect.load_library(rec.template.variant)
    if rec.template.n_vertices != 468:
        raise StageError("track", f"the tracker needs the 'full' template (468 vertices = MediaPipe's landmarks); "
                         f"this reconstruction uses {rec.template.variant!r} ({rec.template.n_vertices} vertices)")
    person = person_model(rec.template, library, rec.vertices_cam_mm, rec.sim, config.basis)
    rdir = rec.params.path.parent
    view = None
    if capture_dir is None:
        view = neutral_view_of(rdir, rec.params.data)
    if view is not None:
        path, K, dist, size = view
        img = io.read_image_rgb(path)
        if (img.shape[1], img.shape[0]) != size:
            raise io.CaptureError(f"{rec.name}/{path.name}: {img.shape[1]}x{img.shape[0]} px but params.json "
                                  f"neutral_view image_size is {size[0]}x{size[1]}; reconstruct the capture again",
                                  file=path)
        source = "the reconstruction's neutral_view.png (capture left image, neutral, reconstruction pose)"
    else:
        cdir = Path(capture_dir) if capture_dir is not None else capture_dir_of(rdir, rec.params.data)
        if cdir is None:
            if rec.params.data.get("capture_dir"):
                log.warning("track: %s has no neutral_view.png and the capture its params.json names (%s) is not "
                            "found; the first video frame calibrates the landmarks, their turns are not calibrated "
                            "and whether the video shows this person cannot be checked (pass --capture "
                            "CAPTURE_DIR, or reconstruct again)", rec.name, rec.params.data["capture_dir"])
            return person
        if not (cdir / "left.png").is_file() or not (cdir / "calib.json").is_file():
            raise io.CaptureError(f"{cdir}: not a capture folder (left.png, calib.json)", file=cdir)
        cal = io.read_calibration(cdir / "calib.json")
        img, K, dist, size = io.read_image_rgb(cdir / "left.png"), cal.K_left, cal.dist_left, cal.image_size_px
        source = "capture left image (neutral, reconstruction pose)"
    det = LandmarkDetector(static=True, min_detection_confidence=config.min_detection_confidence)
    try:
        lm = det(np.ascontiguousarray(img[:, :, ::-1]))
        if lm is None:
            log.warning("track: no face found in %s; the first video frame calibrates the landmarks", source)
            return person
        lm = undistort_px(lm, K, dist)
        person = dataclasses.replace(person.with_landmarks(calibrate_landmarks(person, lm, K), source),
                                     reference=tk.ReferenceView(cv2.cvtColor(img, cv2.COLOR_RGB2GRAY), np.asarray(K, float),
                                                                np.zeros(5) if dist is None else np.asarray(dist, float),
                                                                source))
        tex_path = rdir / "face_texture.png"
        if config.pose_calibration_deg is None or not tex_path.is_file():
            return person
        G = pose_gradient(person, rec.template.faces, rec.template.uvs, io.read_image_rgb(tex_path), K, size,
                          config.pose_calibration_deg, det)
    finally:
        det.close()
    if G is None:
        log.warning("track: no face found in a turned render of the avatar; the landmarks are not calibrated for turns")
        return person
    return dataclasses.replace(person, pose_gradient_mm=G, turn_calibration=f"renders of the avatar at "
                               f"+-{config.pose_calibration_deg:g} deg")


def prepare_sender(rdir, calib=None, capture=None, config: TrackerConfig | None = None, mapping_path="default"):
    """(reconstruction, person, camera, mapping): all the sender needs before its first frame.

    ``calib``: the video camera's JSON (default the reconstruction's left camera); ``capture``:
    the capture folder (default the one params.json names); ``mapping_path``: "default" (the
    shipped :data:`MAPPING_FILE` for the AU basis), None (the library's prototypes) or a path."""
    from workbench.affect.library import read_fitted_face

    config = config or TrackerConfig()
    rec = read_fitted_face(rdir)
    camera = read_video_calib(calib) if calib is not None else default_camera(rec, capture)
    person = build_person(rec, config, capture_dir=capture)
    if mapping_path == "default":
        mapping_path = MAPPING_FILE if config.basis == "au" else None   # the shipped map is for "au"
    return rec, person, camera, load_mapping(person, mapping_path, config.basis)


class Sender:
    """The telepresence sender loop's front half: frames from a video file or a live camera,
    tracked at the source's own rate (``realtime``: a video is paced to its frame rate against the
    wall clock, as a camera delivers it, and a frame whose successor is already due when it is read
    is decoded but not tracked, as a camera's frames are lost to a slow reader, so the avatar
    keeps up with the video on a machine that tracks slower than real time:
    :attr:`frames_skipped`). ``frames()`` yields :class:`TrackFrame`; encode each with
    ``telepresence.quantize(config, f.weights[None], f.pose_deg[None])`` and a ``StreamEncoder``.

    >>> # s = Sender("RECON_DIR"); for f in s.frames("video.mp4"): send(f.weights, f.pose_deg)
    """

    def __init__(self, rdir, calib=None, capture=None, config: TrackerConfig | None = None, mapping_path="default"):
        self.config = config or TrackerConfig()
        self.rec, self.person, self.camera, self.mapping = prepare_sender(rdir, calib, capture, self.config,
                                                                           mapping_path)
        self.last_read_monotonic: float | None = None    # time.monotonic() when the last frame was read
        self.frames_skipped = 0                          # realtime: frames read too late to track

    def fps(self, source) -> float:
        """The frame rate of a video file (a camera: 15, what the stream is set to)."""
        if isinstance(source, int):
            return 15.0
        cap, info = open_video(source)
        cap.release()
        return info.fps

    def frames(self, source, realtime: bool = False):
        """Iterator of TrackFrame over ``source``: a video path or a camera index (int)."""
        it = camera_frames(source) if isinstance(source, int) else video_frames(source)
        paced = realtime and not isinstance(source, int)
        period = 1.0 / self.fps(source) if paced else 0.0
        t_wall = None
        with Tracker(self.person, self.camera.K, self.camera.dist_coeffs, self.mapping, self.config,
                     self.camera.image_size_px) as tracker:
            for _, t_s, img in it:
                if paced:
                    if t_wall is None:                        # the clock starts at the first frame
                        t_wall = time.monotonic() - t_s
                    wait = t_wall + t_s - time.monotonic()
                    if wait > 0:
                        time.sleep(wait)
                    elif -wait > period:                      # the next frame is due already
                        self.frames_skipped += 1
                        continue
                self.last_read_monotonic = time.monotonic()   # the frame is in hand: latency starts here
                yield tracker.step(img, t_s)

"""The telepresence measurement: the three display levels of the paper's §1 for one reconstruct
folder, an offline viewer and a report (``pipelines/telepresence.py --out``), and the live server
built from a reconstruct folder (``--serve``).

The reconstruct folder is read by ``workbench.affect.library.read_fitted_face`` (params.json,
face.ply / face.obj) and :func:`read_face_texture` (face_texture.png), every file through
:mod:`workbench.io`.

:func:`measure_telepresence` plays the scripted animation (``workbench.telepresence.animation.SCRIPT``: every emotion
and three blends, 11.4 s at 25 fps, with head motion), or the animation tracked from the sender's
video (:func:`track_sender`), and writes into the output folder: ``avatar.wbav`` (the package),
``stream.wbes`` (the emotion stream file), ``video.webm`` (the same animation rendered offscreen, VP9;
with a sender, its own video re-encoded), ``telepresence.json``, ``viewer.html`` (plays avatar +
stream in a browser, no server), ``report.html`` and, with a sender, the tracker's ``track.json``.
The files appear only when everything succeeded (``workbench.io.staged_output``).
"""
from __future__ import annotations

import logging
import math
import time
from dataclasses import asdict, dataclass
from pathlib import Path

import numpy as np

from workbench.telepresence.animation import Animation, scripted_animation
from workbench.telepresence.bench import browser_latency
from workbench.telepresence.frames import FrameRenderer, video_camera
from workbench.telepresence.package import AvatarConfig, decode_avatar, encode_avatar
from workbench.telepresence.report import write_report
from workbench.telepresence.receiver import (EMOTICONS, EMOTION_RULE, EMOTIONS, animate, shown,
                                             emoticon_events, face_frame_mm, pose_matrix, receiver_model)
from workbench.telepresence.stream import (StreamConfig, bits_by_kind, coding_alternatives, decode_frames, dequantize,
                                           encode_frames, encode_stream_header, pack_stream, quantize, unpack_stream)
from workbench.telepresence.video import encode_video, grid, letterbox, record_camera
from workbench.telepresence.viewer import viewer_html

log = logging.getLogger("workbench")

AVATAR_FILE, STREAM_FILE, VIDEO_FILE = "avatar.wbav", "stream.wbes", "video.webm"
QUALITY_SWEEP = (("webp", 30), ("webp", 50), ("webp", 70), ("webp", 90),
                 ("jpeg", 30), ("jpeg", 50), ("jpeg", 70), ("jpeg", 90))
SWEEP_SIZES_PX = (256, 512)
VIDEO_SIZE_PX = (320, 352)            # width, height: a CIF-sized head-and-shoulders crop
MIN_TEXTURE_SIDE_PX = 16              # AvatarConfig.texture_size_px's lower bound
RESULT_FILES = (AVATAR_FILE, STREAM_FILE, VIDEO_FILE, "video_mp4v.mp4", "telepresence.json", "viewer.html",
                "report.html", "avatar_quality.png", "frame_compare.png", "track.json")
CAMERA_SECONDS = 10.0                 # --camera: how long to record when --seconds is not given


def read_face_texture(rdir) -> np.ndarray:
    """(h, w, 3) uint8 face_texture.png of a reconstruct folder (the template's UV layout);
    CaptureError when it is missing or smaller than MIN_TEXTURE_SIDE_PX a side."""
    from workbench import io

    tpath = Path(rdir) / "face_texture.png"
    if not tpath.exists() and not tpath.is_symlink():
        raise io.CaptureError(f"{tpath}: texture is missing (run pipelines/reconstruct.py without --no-texture)",
                              file=tpath)
    texture = io.read_image_rgb(tpath)
    h, w = texture.shape[:2]
    if min(w, h) < MIN_TEXTURE_SIDE_PX:
        raise io.CaptureError(f"{tpath}: texture is {w}x{h} px; need at least {MIN_TEXTURE_SIDE_PX} px a side",
                              file=tpath)
    return texture


def read_avatar_source(rdir):
    """(fitted face, its face-frame vertices (n, 3) mm, texture): what the sender's avatar is made of."""
    from workbench.affect.library import read_fitted_face

    face = read_fitted_face(rdir)
    texture = read_face_texture(rdir)
    return face, face_frame_mm(face.vertices_cam_mm, face.sim), texture


def _uncoded_frames(face, animation) -> np.ndarray:
    """(T, n, 3) face-frame vertices of the animation without any coding: affect's percentage
    transfer and blend in float64, float pose."""
    from workbench.affect import library as affect

    library = affect.load_library(face.template.variant)
    frames = affect.emotion_frames(library, face.template, face.vertices_cam_mm, face.sim, "percentage",
                                   emotions=EMOTIONS)
    u = face_frame_mm(face.vertices_cam_mm, face.sim)
    targets = np.stack([face_frame_mm(frames[e], face.sim) - u for e in EMOTIONS])   # (6, n, 3)
    out = u[None] + np.einsum("te,enj->tnj", animation.weights, targets)
    return np.stack([out[i] @ pose_matrix(*animation.pose_deg[i]).T for i in range(len(out))])


def _decoded_frames(model, avatar, config, values) -> np.ndarray:
    w, pose = dequantize(config, values)
    return np.stack([animate(model, avatar.vertices_mm, w[i], None if pose is None else pose[i])
                     for i in range(len(values))])


def _shown(model, neutral_mm, config=None, values_row=None) -> np.ndarray:
    """The vertices the receiver shows for one frame: the displayed avatar (lips closed at
    neutral, mouth interior, eyes, folds) where the template has one, else the 468 decoded ones."""
    if values_row is None:
        w, pose = np.zeros(len(EMOTIONS)), None
    else:
        ws, poses = dequantize(config, np.asarray(values_row)[None])
        w, pose = ws[0], None if poses is None else poses[0]
    return shown(model, neutral_mm, w, pose)


@dataclass(frozen=True, eq=False)
class Tracked:
    """The sender's result: the animation tracked from the video, its frames and track.json."""

    animation: object
    fps_exact: float
    frames_rgb: list
    track_doc: dict
    video_name: str


def track_sender(rdir: Path, video: Path, calib: Path | None, capture: Path | None, fps_out: int | None = None):
    """Track the sender's video (as ``pipelines/track.py``: ``workbench.affect.video_tracking``) into
    an Animation at the video's rate."""
    from workbench.affect import tracking as tk
    from workbench.affect import video_tracking as vt

    config = tk.TrackerConfig()
    rec, person, camera, mapping = vt.prepare_sender(rdir, calib, capture, config)
    res = vt.track_video(video, rec, person, camera, config, mapping, keep_all=True)
    warnings = vt.check_result(video, res, vt.eye_distance_px(person, camera.K))
    for w in warnings:
        log.warning("telepresence: %s", w)
    frames = res["frames"]
    fps = res["info"].fps
    W = np.array([f.weights for f in frames])
    P = np.array([f.pose_deg for f in frames])
    states = tuple("tracked" if f.found else "no face: held" for f in frames)
    anim = Animation(int(fps_out or max(1, round(fps))), W, P, states)
    doc = {"video": video.name, "reconstruct_dir": rec.name, "fps": fps, "n_frames": len(frames),
           "duration_s": len(frames) / fps, "found_frames": int(sum(f.found for f in frames)), "warnings": warnings,
           "method": {"landmark_calibration": res["person"].calibration_text, "basis": config.basis,
                      "mapping": mapping.source},
           "speed": {"track_s_over_video_s": sum(res["timings_s"].values()) / (len(frames) / fps)},
           "frames": vt.frame_records(frames)}
    rgb = [np.ascontiguousarray(res["kept"][i][:, :, ::-1]) for i in range(len(frames))]
    return Tracked(anim, fps, rgb, doc, video.name)


def _build(face, face_mm, texture, avatar_cfg, stream_cfg, animation=None):
    from workbench.affect import library as affect

    model = receiver_model(face.template, affect.load_library(face.template.variant))
    package = encode_avatar(face_mm, texture, model, avatar_cfg)
    if animation is None:
        animation = scripted_animation(stream_cfg.fps, head_motion=stream_cfg.pose)
    values = quantize(stream_cfg, animation.weights, animation.pose_deg if stream_cfg.pose else None)
    return model, package, animation, values


def measure_telepresence(rdir: Path, out: Path, avatar_cfg=None, stream_cfg=None, video_crf=(40, 30, 50),
                         latency_s: float = 0.0, video_size_px=VIDEO_SIZE_PX, sender: dict | None = None) -> dict:
    """Measure the three levels for reconstruct folder ``rdir`` and write the files into ``out``
    (module docstring): built in a temporary folder beside it, moved in only when everything
    succeeded (an earlier run's results are removed then). Returns telepresence.json's content.

    ``video_crf``: VP9 constant-quality values, the first is video.webm; ``latency_s`` > 0: also
    serve the live page to headless Chromium that long (:func:`workbench.telepresence.bench.browser_latency`);
    ``video_size_px``: (width, height) of the rendered video; ``sender``: None (the script) or
    {"video": path or "camera": index, "seconds", "calib", "capture"} (the tracked sender)."""
    from workbench import io

    with io.staged_output(out, (*RESULT_FILES, "error.json", "video_vp9_crf*.webm")) as tmp:
        if sender is not None and sender.get("camera") is not None:
            sender = {**sender, "video": record_camera(sender["camera"], sender.get("seconds") or CAMERA_SECONDS,
                                                       tmp / "camera.avi")}
        result = _measure(rdir, tmp, avatar_cfg, stream_cfg, video_crf, latency_s, video_size_px, sender)
        (tmp / "camera.avi").unlink(missing_ok=True)
    return result


def _measure(rdir: Path, out: Path, avatar_cfg, stream_cfg, video_crf, latency_s: float, video_size_px,
             sender: dict | None = None) -> dict:
    from workbench import io

    avatar_cfg = avatar_cfg or AvatarConfig()
    stream_cfg = stream_cfg or (StreamConfig() if sender is None else StreamConfig.for_tracking())
    timings: dict = {}
    t0 = time.perf_counter()
    face, face_mm, texture = read_avatar_source(rdir)
    timings["load"] = time.perf_counter() - t0

    tracked = None
    if sender is not None:
        t1 = time.perf_counter()
        tracked = track_sender(Path(rdir), Path(sender["video"]), sender.get("calib"), sender.get("capture"))
        stream_cfg = StreamConfig(**{**asdict(stream_cfg), "fps": tracked.animation.fps})
        timings["track"] = time.perf_counter() - t1

    # ---- level 2: the avatar package and the emotion stream
    t1 = time.perf_counter()
    model, package, animation, values = _build(face, face_mm, texture, avatar_cfg, stream_cfg,
                                               None if tracked is None else tracked.animation)
    packets = encode_frames(stream_cfg, values)
    stream = pack_stream(stream_cfg, packets)
    timings["encode"] = time.perf_counter() - t1
    t1 = time.perf_counter()
    avatar = decode_avatar(package, model)
    cfg_back, packets_back = unpack_stream(stream)
    values_back, decoder = decode_frames(cfg_back, packets_back)
    if not np.array_equal(values_back, values):
        raise RuntimeError("the emotion stream did not decode to the values that were encoded")
    decoded = _decoded_frames(model, avatar, cfg_back, values_back)
    timings["decode"] = time.perf_counter() - t1
    vertex_err = np.linalg.norm(avatar.vertices_mm - face_mm, axis=1)
    uncoded = _uncoded_frames(face, animation)
    anim_err = np.linalg.norm(decoded - uncoded, axis=2)                      # (T, n)
    zero_pose = np.zeros_like(animation.pose_deg)
    expr_only = np.linalg.norm(
        _decoded_frames(model, avatar, StreamConfig(**{**asdict(stream_cfg), "pose": False}), values[:, :6])
        - _uncoded_frames(face, Animation(animation.fps, animation.weights, zero_pose, animation.states)), axis=2)

    # ---- level 1: the emoticon
    events = emoticon_events(animation.weights)
    emoticon_bits = 2 * len(events)

    # ---- level 3: raw video of the same (uncoded) animation, or the sender's own video
    t1 = time.perf_counter()
    cam = video_camera(face_mm, *video_size_px)
    draw = FrameRenderer(model, texture, cam)
    if tracked is None:
        frames = [draw(v) for v in uncoded]
        timings["render_video_frames"] = time.perf_counter() - t1
    else:
        frames = tracked.frames_rgb
    out.mkdir(parents=True, exist_ok=True)
    t1 = time.perf_counter()
    videos = []
    for k, crf in enumerate(video_crf):
        name = VIDEO_FILE if k == 0 else f"video_vp9_crf{crf}.webm"
        videos.append({"file": name, **encode_video(frames, out / name, stream_cfg.fps, "VP90", crf)})
    videos.append({"file": "video_mp4v.mp4", **encode_video(frames, out / "video_mp4v.mp4", stream_cfg.fps, "mp4v", None)})
    timings["encode_video"] = time.perf_counter() - t1
    main_video = videos[0]

    # ---- avatar size against texture quality, with a render of each
    t1 = time.perf_counter()
    sweep, pictures, labels = [], [], []
    small_cam = video_camera(face_mm, 200, 220)
    for size in SWEEP_SIZES_PX:
        for fmt, q in QUALITY_SWEEP:
            cfg = AvatarConfig(avatar_cfg.vertex_step_mm, fmt, q, size)
            pkg = encode_avatar(face_mm, texture, model, cfg)
            av = decode_avatar(pkg, model)
            sweep.append({"format": fmt, "quality": q, "texture_px": size, "package_bytes": len(pkg),
                          "texture_bytes": len(av.texture_bytes), "within_25KB": len(pkg) <= 25_000,
                          "chosen": (fmt, q, size) == (avatar_cfg.texture_format, avatar_cfg.texture_quality,
                                                       avatar_cfg.texture_size_px)})
            if size == avatar_cfg.texture_size_px:
                pictures.append(FrameRenderer(model, av.texture_rgb, small_cam)(_shown(model, av.vertices_mm)))
                labels.append(f"{fmt} q{q}: {len(pkg) / 1000:.1f} KB")
    pictures.append(FrameRenderer(model, texture, small_cam)(_shown(model, face_mm)))
    labels.append(f"source PNG {texture.shape[1]}px")
    io.write_image_rgb(out / "avatar_quality.png", grid(pictures, labels, 3))
    timings["quality_sweep"] = time.perf_counter() - t1

    # one frame three ways: the raw render, the decoded video, the avatar from package + stream
    k = len(frames) // 3
    fit = (lambda im: letterbox(im, *video_size_px)) if tracked is not None else (lambda im: im)  # noqa: E731
    raw_name = "sender's video" if tracked is not None else "raw render"
    io.write_image_rgb(out / "frame_compare.png", grid(
        [fit(frames[k]), fit(main_video["_sample"] if main_video["_sample"] is not None else frames[k]),
         FrameRenderer(model, avatar.texture_rgb, cam)(_shown(model, avatar.vertices_mm, stream_cfg, values[k])),
         fit(frames[k // 2])],
        [f"{raw_name}, frame {k}", f"VP9 crf {main_video['crf']} decoded", "avatar: package + stream",
         f"{raw_name}, frame {k // 2}"], 4))

    # ---- files
    (out / AVATAR_FILE).write_bytes(package)
    (out / STREAM_FILE).write_bytes(stream)
    io.write_text(out / "viewer.html", viewer_html(model, live=False, avatar=package, stream=stream,
                                                   title=f"Telepresence viewer: {face.name} (offline)"))

    latency = {"ran": False, "reason": "not requested (--browser-latency SECONDS)"}
    if latency_s > 0:
        from workbench.telepresence.server import LiveServer

        source = None
        if tracked is not None and sender.get("video") is not None:
            # the sender loop live in the server (decode -> track -> encode -> send), as --serve --video
            # runs it, so the latency starts at the frame read, not at a replayed table
            from workbench.telepresence.sender import tracking_source

            source = tracking_source(rdir, Path(sender["video"]), stream_cfg, sender.get("calib"), sender.get("capture"))
        server = LiveServer(viewer_html(model, live=True, title=f"Telepresence: {face.name}"), package,
                            stream_cfg, values if source is None else None, source=source).start()
        try:
            latency = browser_latency(server, latency_s)
        finally:
            server.stop()
        latency["source"] = ("the sender's video, tracked live in the server (decode -> track -> encode -> send)"
                             if source is not None else "the script")

    duration = animation.duration_s if tracked is None else animation.n_frames / tracked.fps_exact
    stream_kbit = len(stream) * 8 / duration / 1000
    levels = [
        {"level": "1 emoticon", "sent_once_bytes": 0, "streamed_bytes": math.ceil(emoticon_bits / 8),
         "total_bytes": math.ceil(emoticon_bits / 8), "kbit_s": emoticon_bits / duration / 1000,
         "what": f"{len(events)} state changes x 2 bits ({', '.join(EMOTICONS)})"},
        {"level": "2 avatar: stream only", "sent_once_bytes": 0, "streamed_bytes": len(stream),
         "total_bytes": len(stream), "kbit_s": stream_kbit,
         "what": f"{len(packets)} packets + 1 length byte each + {len(encode_stream_header(stream_cfg))} "
                 "byte header"},
        {"level": "2 avatar: package + stream", "sent_once_bytes": len(package), "streamed_bytes": len(stream),
         "total_bytes": len(package) + len(stream), "kbit_s": (len(package) + len(stream)) * 8 / duration / 1000,
         "what": f"package once ({len(package)} B) amortised over {duration:.1f} s"},
    ]
    for v in videos:
        fh, fw = frames[0].shape[:2]
        levels.append({"level": f"3 video {v['codec']}" + (f" crf {v['crf']}" if v["crf"] is not None else " default"),
                       "sent_once_bytes": 0, "streamed_bytes": v["bytes"], "total_bytes": v["bytes"],
                       "kbit_s": v["bytes"] * 8 / duration / 1000,
                       "what": f"{fw}x{fh} px, PSNR {v['psnr_mean_db']:.1f} dB mean"
                               + (" (the sender's video re-encoded)" if tracked is not None else "")})
    for r in levels:
        r["x_stream"] = r["kbit_s"] / stream_kbit

    timings["total"] = time.perf_counter() - t0
    fh, fw = frames[0].shape[:2]
    video_kbit = main_video["bytes"] * 8 / duration / 1000
    result = {
        "source": "script" if tracked is None else "video",
        "avatar_file": AVATAR_FILE, "stream_file": STREAM_FILE, "video_file": VIDEO_FILE,
        "fps": stream_cfg.fps, "duration_s": duration, "frames": animation.n_frames,
        "avatar_bytes": len(package), "stream_bytes": len(stream), "video_bytes": main_video["bytes"],
        "decode_max_error_mm": float(vertex_err.max()),
        "animated_max_error_mm": float(anim_err.max()), "animated_mean_error_mm": float(anim_err.mean()),
        "expression_only_max_error_mm": float(expr_only.max()),
        "stream_kbit_s": stream_kbit, "video_kbit_s": video_kbit,
        "video_over_stream": video_kbit / stream_kbit,
        "video_codec": f"VP9 (OpenCV VideoWriter fourcc VP90, FFmpeg libvpx-vp9), constant quality crf "
                       f"{main_video['crf']}, {fw}x{fh} px, {stream_cfg.fps} fps"
                       + ("; the sender's video (decoded from its file) re-encoded" if tracked is not None else ""),
        "video_psnr_mean_db": main_video["psnr_mean_db"],
        "emoticon_bits": emoticon_bits, "emoticon_events": events,
        "reconstruct_dir": face.name, "renderer": "workbench",
        "avatar_config": asdict(avatar_cfg), "stream_config": asdict(stream_cfg),
        "avatar_sections_bytes": avatar.sections,
        "shared_tables": {"template": f"{model.template_id} version {model.template_version:08x}",
                          "emotion_rule": f"{EMOTION_RULE} version {model.rule_version:08x}",
                          "receiver_app_bytes": len(viewer_html(model, live=True))},
        "levels": levels, "avatar_quality": sweep, "bits_by_frame_type": bits_by_kind(packets),
        "coding_alternatives": coding_alternatives(stream_cfg, values, packets),
        "videos": [{k_: v_ for k_, v_ in v.items() if not k_.startswith("_")} for v in videos],
        "decoder": {"shown": decoder.shown, "dropped_corrupt": decoder.dropped_corrupt,
                    "skipped_waiting": decoder.skipped_waiting},
        "latency": latency, "timings_s": timings,
    }
    if tracked is not None:
        result["sender"] = {k: v for k, v in tracked.track_doc.items() if k != "frames"}
        io.write_json(out / "track.json", tracked.track_doc)
    io.write_json(out / "telepresence.json", result)
    write_report(out, face.name, result, animation)
    return result




def live_server(rdir: Path, port: int = 0, avatar_cfg=None, stream_cfg=None, source=None):
    """The live server (not started) of reconstruct folder ``rdir``: its avatar package and the
    receiver page; the frames from ``source`` (a frame source, e.g. :func:`workbench.telepresence.sender.tracking_source`)
    or else the scripted animation, looped."""
    from workbench.telepresence.server import LiveServer

    avatar_cfg = avatar_cfg or AvatarConfig()
    stream_cfg = stream_cfg or StreamConfig()
    face, face_mm, texture = read_avatar_source(rdir)
    model, package, animation, values = _build(face, face_mm, texture, avatar_cfg, stream_cfg)
    page = viewer_html(model, live=True, title=f"Telepresence: {face.name}")
    log.info("telepresence: avatar %d bytes, stream %d fps, keyframe every %d frames", len(package),
             stream_cfg.fps, stream_cfg.keyframe_interval)
    return LiveServer(page, package, stream_cfg, values if source is None else None, source=source, port=port)

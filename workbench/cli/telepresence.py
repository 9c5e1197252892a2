"""Low-bandwidth telepresence: the three display levels measured, an offline viewer, a live server.

Usage::

    python pipelines/telepresence.py RECON_DIR --out DIR [--texture-format webp|jpeg]
        [--texture-quality Q] [--texture-size PX] [--renderer auto|workbench|numpy]
        [--video-crf 40,30,50] [--browser-latency SECONDS]
    python pipelines/telepresence.py RECON_DIR --video VIDEO [--calib CALIB_JSON] [--capture CAPTURE_DIR] --out DIR
    python pipelines/telepresence.py RECON_DIR --camera N [--seconds S] [--calib CALIB_JSON] --out DIR
    python pipelines/telepresence.py RECON_DIR --serve [--port P] [--seconds S]

RECON_DIR is an output folder of ``pipelines/reconstruct.py``: ``params.json``
(``template``, ``camera_from_template``), ``face.ply`` (or ``face.obj``; template connectivity,
left camera frame, mm) and ``face_texture.png``.

``--out`` plays the scripted animation (``workbench.telepresence.codec.SCRIPT``: every emotion and
three blends, 11.4 s at 25 fps, with head motion) at the three levels of the paper's §1 and
writes into DIR: ``avatar.wbav`` (the package), ``stream.wbes`` (the emotion stream file),
``video.webm`` (the same animation rendered offscreen, VP9), ``telepresence.json``,
``viewer.html`` (plays avatar + stream in a browser, no server) and ``report.html``.

``--serve --video VIDEO`` / ``--serve --camera N`` run the sender in the live server: each frame
is decoded, tracked, encoded and sent at the source's frame rate (``telepresence.sender.TrackingSource``).

``--video VIDEO`` (the sender): the stream carries what ``pipelines/track.py`` finds in the
video of the person (``workbench.affect.tracking``: six emotion weights and the head pose per
frame, at the video's frame rate) instead of the script; ``telepresence.json`` says
``"source": "video"`` with the video's ``duration_s``, and the raw-video level is the sender's own
video re-encoded (VP9 at the ``--video-crf`` values, full frame size) in ``video_bytes``; DIR also
gets the tracker's ``track.json``. ``--camera N`` records ``--seconds`` (default 10) from live camera
N first (CaptureError when there is none), then does the same.

Every input is read through :mod:`workbench.io` (params.json with its size, depth and field
checks, the mesh, the texture with the pixel limit). The files appear only when everything
succeeded (built in a temporary folder beside DIR); on failure DIR gets error.json (``stage``,
``error``, ``file``, ``field``) and the exit status is 2 for an invalid reconstruct folder or bad
options, 1 otherwise (README: Exit codes).

``--serve`` serves the live receiver on 127.0.0.1: the page at ``http://127.0.0.1:P/`` and the
WebSocket at ``/ws`` (avatar once, then one packet per frame, looped; late joiners start at the
next keyframe; the page reconnects when the connection drops; only the page's own origin may open
the WebSocket, a client without an Origin header needs the token printed at start). Ctrl-C stops
it and prints the send-to-painted latencies the pages reported.
"""
from __future__ import annotations

import argparse
import html
import json
import logging
import math
import shutil
import subprocess
import sys
import tempfile
import time
from dataclasses import asdict, dataclass
from pathlib import Path

import numpy as np



log = logging.getLogger("workbench")

AVATAR_FILE, STREAM_FILE, VIDEO_FILE = "avatar.wbav", "stream.wbes", "video.webm"
QUALITY_SWEEP = (("webp", 30), ("webp", 50), ("webp", 70), ("webp", 90),
                 ("jpeg", 30), ("jpeg", 50), ("jpeg", 70), ("jpeg", 90))
SWEEP_SIZES_PX = (256, 512)
VIDEO_SIZE_PX = (320, 352)            # width, height: a CIF-sized head-and-shoulders crop
CHROMIUM = shutil.which("chromium") or shutil.which("chromium-browser")
MIN_TEXTURE_SIDE_PX = 16              # AvatarConfig.texture_size_px's lower bound
RESULT_FILES = (AVATAR_FILE, STREAM_FILE, VIDEO_FILE, "video_mp4v.mp4", "telepresence.json", "viewer.html",
                "report.html", "avatar_quality.png", "frame_compare.png", "track.json")
CAMERA_SECONDS = 10.0                 # --camera: how long to record when --seconds is not given


@dataclass(frozen=True, eq=False)
class Reconstruction:
    name: str
    template: object
    sim: object                       # camera_from_template
    vertices_cam_mm: np.ndarray
    texture_rgb: np.ndarray

    @property
    def face_mm(self) -> np.ndarray:
        """Face frame: template axes, true size (module docstring of workbench.telepresence.codec)."""
        return (self.vertices_cam_mm - self.sim.t) @ self.sim.R


def load_reconstruction(rdir: Path) -> Reconstruction:
    """Read a reconstruct folder through :mod:`workbench.io`; CaptureError naming the missing or
    malformed file and field (params.json, face.ply / face.obj, face_texture.png)."""
    from workbench import io
    from workbench.affect import library as affect

    face = affect.read_fitted_face(rdir)
    rdir = Path(rdir)
    tpath = rdir / "face_texture.png"
    if not tpath.exists() and not tpath.is_symlink():
        raise io.CaptureError(f"{tpath}: texture is missing (run pipelines/reconstruct.py without --no-texture)",
                              file=tpath)
    texture = io.read_image_rgb(tpath)
    h, w = texture.shape[:2]
    if min(w, h) < MIN_TEXTURE_SIDE_PX:
        raise io.CaptureError(f"{tpath}: texture is {w}x{h} px; need at least {MIN_TEXTURE_SIDE_PX} px a side",
                              file=tpath)
    return Reconstruction(face.name, face.template, face.sim, face.vertices_cam_mm, texture)


def _uncoded_frames(rec: Reconstruction, animation) -> np.ndarray:
    """(T, n, 3) face-frame vertices of the animation without any coding: affect's percentage
    transfer and blend in float64, float pose."""
    from workbench.affect import library as affect
    from workbench.telepresence.codec import EMOTIONS, pose_matrix

    library = affect.load_library(rec.template.variant)
    frames = affect.emotion_frames(library, rec.template, rec.vertices_cam_mm, rec.sim, "percentage",
                                   emotions=EMOTIONS)
    to_face = lambda x: (x - rec.sim.t) @ rec.sim.R  # noqa: E731
    u = rec.face_mm
    targets = np.stack([to_face(frames[e]) - u for e in EMOTIONS])            # (6, n, 3)
    out = u[None] + np.einsum("te,enj->tnj", animation.weights, targets)
    return np.stack([out[i] @ pose_matrix(*animation.pose_deg[i]).T for i in range(len(out))])


def _decoded_frames(model, avatar, config, values) -> np.ndarray:
    from workbench.telepresence import codec as tp

    w, pose = tp.dequantize(config, values)
    return np.stack([tp.animate(model, avatar.vertices_mm, w[i], None if pose is None else pose[i])
                     for i in range(len(values))])


def _shown(model, neutral_mm, config=None, values_row=None) -> np.ndarray:
    """The vertices the receiver shows for one frame: the displayed avatar (lips closed at
    neutral, mouth interior, eyes, folds) where the template has one, else the 468 decoded ones."""
    from workbench.telepresence import codec as tp

    if values_row is None:
        w, pose = np.zeros(len(tp.EMOTIONS)), None
    else:
        ws, poses = tp.dequantize(config, np.asarray(values_row)[None])
        w, pose = ws[0], None if poses is None else poses[0]
    if model.display is None:
        return tp.animate(model, neutral_mm, w, pose)
    return tp.animate_display(model, neutral_mm, w, pose)


def _grid(images, labels, cols: int) -> np.ndarray:
    """Images (same size) in a grid with a caption strip under each."""
    import cv2

    h, w = images[0].shape[:2]
    rows = -(-len(images) // cols)
    out = np.full((rows * (h + 22), cols * w, 3), 255, np.uint8)
    for k, (img, lab) in enumerate(zip(images, labels)):
        r, c = divmod(k, cols)
        out[r * (h + 22):r * (h + 22) + h, c * w:(c + 1) * w] = img
        cv2.putText(out, lab, (c * w + 6, r * (h + 22) + h + 16), cv2.FONT_HERSHEY_SIMPLEX, 0.45, (0, 0, 0), 1,
                    cv2.LINE_AA)
    return out


def _encode_video(frames, path: Path, fps: int, codec: str, crf: int | None) -> dict:
    """Write frames with OpenCV's VideoWriter; return size, bitrate and PSNR of the decoded video."""
    import cv2

    h, w = frames[0].shape[:2]
    params = [cv2.VIDEOWRITER_PROP_CRF, int(crf)] if crf is not None else []
    t0 = time.perf_counter()
    wr = cv2.VideoWriter(str(path), cv2.CAP_FFMPEG, cv2.VideoWriter_fourcc(*codec), fps, (w, h), params)
    if not wr.isOpened():
        raise RuntimeError(f"OpenCV's VideoWriter cannot open codec {codec!r} for {path.name}")
    for f in frames:
        wr.write(np.ascontiguousarray(f[:, :, ::-1]))
    wr.release()
    enc_s = time.perf_counter() - t0
    cap = cv2.VideoCapture(str(path))
    psnr, first = [], None
    while True:
        ok, img = cap.read()
        if not ok or len(psnr) >= len(frames):
            break
        rgb = img[:, :, ::-1]
        psnr.append(cv2.PSNR(np.ascontiguousarray(rgb), frames[len(psnr)]))
        if len(psnr) == len(frames) // 3:
            first = rgb.copy()
    cap.release()
    n = path.stat().st_size
    return {"codec": codec, "crf": crf, "bytes": n, "kbit_s": n * 8 / (len(frames) / fps) / 1000,
            "psnr_mean_db": float(np.mean(psnr)) if psnr else None, "psnr_min_db": float(np.min(psnr)) if psnr else None,
            "frames_decoded": len(psnr), "encode_s": enc_s, "_sample": first}


def _bar_chart_svg(rows, title: str) -> str:
    """Horizontal bars of kbit/s on a log axis (self-contained SVG)."""
    vals = [max(r["kbit_s"], 1e-4) for r in rows]
    lo = math.floor(math.log10(min(vals))) if vals else -4
    hi = math.ceil(math.log10(max(vals))) if vals else 3
    W, left, right, bar, gap = 820, 200, 120, 26, 12
    H = 40 + len(rows) * (bar + gap) + 44
    span = max(hi - lo, 1)
    x = lambda v: left + (W - left - right) * (math.log10(v) - lo) / span  # noqa: E731
    parts = [f'<svg xmlns="http://www.w3.org/2000/svg" width="{W}" height="{H}" font-family="sans-serif" '
             f'font-size="12"><text x="{left}" y="16" font-weight="bold">{html.escape(title)}</text>']
    for e in range(lo, hi + 1):
        xe = x(10.0 ** e)
        parts.append(f'<line x1="{xe:.1f}" y1="28" x2="{xe:.1f}" y2="{H - 38}" stroke="#ddd"/>'
                     f'<text x="{xe:.1f}" y="{H - 24}" text-anchor="middle">{10.0 ** e:g}</text>')
    colours = {"1": "#7a9", "2": "#48c", "3": "#c64"}                # by display level
    for i, (r, v) in enumerate(zip(rows, vals)):
        y = 36 + i * (bar + gap)
        parts.append(f'<text x="{left - 8}" y="{y + bar / 2 + 4:.1f}" text-anchor="end">{html.escape(r["level"])}</text>'
                     f'<rect x="{left}" y="{y}" width="{max(x(v) - left, 1):.1f}" height="{bar}" '
                     f'fill="{colours.get(r["level"][:1], "#888")}"/>'
                     f'<text x="{x(v) + 6:.1f}" y="{y + bar / 2 + 4:.1f}">{v:.3g} kbit/s</text>')
    parts.append(f'<text x="{(left + W - right) / 2:.0f}" y="{H - 6}" text-anchor="middle" fill="#666">'
                 'kbit/s (log scale)</text></svg>')
    return "".join(parts)


def browser_latency(server, seconds: float) -> dict:
    """Open the live page in headless Chromium for ``seconds``; the server's latency stats."""
    if CHROMIUM is None:
        return {"ran": False, "reason": "Debian package 'chromium' is not installed"}
    with tempfile.TemporaryDirectory() as prof:
        cmd = [CHROMIUM, "--headless", "--no-sandbox", "--no-first-run", "--disable-background-networking",
               "--disable-component-update", "--disable-sync", "--enable-unsafe-swiftshader",
               f"--user-data-dir={prof}", "--remote-debugging-port=0", "--window-size=800,700", server.url]
        p = subprocess.Popen(cmd, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
        try:
            time.sleep(seconds)
        finally:
            p.terminate()
            try:
                p.wait(10)
            except subprocess.TimeoutExpired:
                p.kill()
    st = server.stats()
    page = {}
    for key in ("wait_ms", "paint_ms"):     # the page's own split of its part (telepresence.js paint())
        x = [r[key] for r in list(server.reports) if r.get("t") == "painted" and isinstance(r.get(key), (int, float))]
        if x:
            page[key] = {"median": float(np.median(x)), "p90": float(np.percentile(x, 90)), "count": len(x)}
    return {"ran": True, "seconds": seconds, **st, "page_ms": page,
            "note": "server send time of a packet to the arrival of the page's 'painted' report for it (sent "
                    "after three.js rendered the frame in requestAnimationFrame): one loopback round trip "
                    "more than send -> painted; headless Chromium, SwiftShader WebGL"}


@dataclass(frozen=True, eq=False)
class Tracked:
    """The sender's result: the animation tracked from the video, its frames and track.json."""

    animation: object
    fps_exact: float
    frames_rgb: list
    track_doc: dict
    video_name: str


def _letterbox(img, w: int, h: int) -> np.ndarray:
    """``img`` scaled to fit w x h, centred on white."""
    import cv2

    s = min(w / img.shape[1], h / img.shape[0])
    r = cv2.resize(img, (max(1, int(img.shape[1] * s)), max(1, int(img.shape[0] * s))), interpolation=cv2.INTER_AREA)
    out = np.full((h, w, 3), 255, np.uint8)
    y, x = (h - r.shape[0]) // 2, (w - r.shape[1]) // 2
    out[y:y + r.shape[0], x:x + r.shape[1]] = r
    return out


def record_camera(index: int, seconds: float, path: Path) -> Path:
    """Record ``seconds`` of live camera ``index`` into ``path`` (MJPG avi); CaptureError naming the
    camera when there is none or it gives no frames."""
    import cv2

    from workbench.affect import tracking as tk

    writer = None
    t_end = None
    try:
        for i, t_s, img in tk.camera_frames(index):
            if writer is None:
                h, w = img.shape[:2]
                writer = cv2.VideoWriter(str(path), cv2.VideoWriter_fourcc(*"MJPG"), 15.0, (w, h))
                t_end = t_s + seconds
            writer.write(img)
            if t_s >= t_end:
                break
    finally:
        if writer is not None:
            writer.release()
    return path


def track_sender(rdir: Path, video: Path, calib: Path | None, capture: Path | None, fps_out: int | None = None):
    """Track the sender's video (``workbench.affect.video_tracking``) into an Animation at the video's rate."""
    from workbench.affect import tracking as tk
    from workbench.affect import video_tracking as vt
    from workbench.telepresence import codec as tp

    config = tk.TrackerConfig()
    rec, person, camera, mapping, _ = vt.prepare_tracking(rdir, calib, capture, config)
    res = vt.track_video(video, rec, person, camera, config, mapping, keep_all=True)
    warnings = vt.check_result(video, res, vt.eye_distance_px(person, camera.K))
    for w in warnings:
        log.warning("telepresence: %s", w)
    frames = res["frames"]
    fps = res["info"].fps
    W = np.array([f.weights for f in frames])
    P = np.array([f.pose_deg for f in frames])
    states = tuple("tracked" if f.found else "no face: held" for f in frames)
    anim = tp.Animation(int(fps_out or max(1, round(fps))), W, P, states)
    doc = {"video": video.name, "reconstruct_dir": rec.name, "fps": fps, "n_frames": len(frames),
           "duration_s": len(frames) / fps, "found_frames": int(sum(f.found for f in frames)), "warnings": warnings,
           "method": {"landmark_calibration": res["person"].calibration, "basis": config.basis,
                      "mapping": mapping.source},
           "speed": {"track_s_over_video_s": sum(res["timings_s"].values()) / (len(frames) / fps)},
           "frames": vt.frame_records(frames)}
    rgb = [np.ascontiguousarray(res["kept"][i][:, :, ::-1]) for i in range(len(frames))]
    return Tracked(anim, fps, rgb, doc, video.name)


def _build(rec: Reconstruction, avatar_cfg, stream_cfg, animation=None):
    from workbench.affect import library as affect
    from workbench.telepresence import codec as tp

    model = tp.receiver_model(rec.template, affect.load_library(rec.template.variant))
    package = tp.encode_avatar(rec.face_mm, rec.texture_rgb, model, avatar_cfg)
    if animation is None:
        animation = tp.scripted_animation(stream_cfg.fps, head_motion=stream_cfg.pose)
    values = tp.quantize(stream_cfg, animation.weights, animation.pose_deg if stream_cfg.pose else None)
    return model, package, animation, values


def run(rdir: Path, out: Path, avatar_cfg=None, stream_cfg=None, renderer: str = "auto", video_crf=(40, 30, 50),
        latency_s: float = 0.0, video_size_px=VIDEO_SIZE_PX, sender: dict | None = None) -> dict:
    """Measure the three levels for reconstruct folder ``rdir`` and write the files into ``out``:
    built in a temporary folder beside it, moved in only when everything succeeded (an earlier
    run's results are removed then)."""
    from workbench import io

    with io.staged_output(out, (*RESULT_FILES, "error.json", "video_vp9_crf*.webm")) as tmp:
        if sender is not None and sender.get("camera") is not None:
            sender = {**sender, "video": record_camera(sender["camera"], sender.get("seconds") or CAMERA_SECONDS,
                                                       tmp / "camera.avi")}
        result = _run(rdir, tmp, avatar_cfg, stream_cfg, renderer, video_crf, latency_s, video_size_px, sender)
        (tmp / "camera.avi").unlink(missing_ok=True)
    return result


def _run(rdir: Path, out: Path, avatar_cfg, stream_cfg, renderer: str, video_crf, latency_s: float,
         video_size_px, sender: dict | None = None) -> dict:
    from workbench import io
    from workbench.telepresence import codec as tp
    from workbench.report.html import Report

    avatar_cfg = avatar_cfg or tp.AvatarConfig()
    stream_cfg = stream_cfg or tp.StreamConfig()
    timings: dict = {}
    t0 = time.perf_counter()
    rec = load_reconstruction(rdir)
    timings["load"] = time.perf_counter() - t0

    tracked = None
    if sender is not None:
        t1 = time.perf_counter()
        tracked = track_sender(Path(rdir), Path(sender["video"]), sender.get("calib"), sender.get("capture"))
        stream_cfg = tp.StreamConfig(**{**asdict(stream_cfg), "fps": tracked.animation.fps})
        timings["track"] = time.perf_counter() - t1

    # ---- level 2: the avatar package and the emotion stream
    t1 = time.perf_counter()
    model, package, animation, values = _build(rec, avatar_cfg, stream_cfg,
                                               None if tracked is None else tracked.animation)
    packets = tp.encode_frames(stream_cfg, values)
    stream = tp.pack_stream(stream_cfg, packets)
    timings["encode"] = time.perf_counter() - t1
    t1 = time.perf_counter()
    avatar = tp.decode_avatar(package, model)
    cfg_back, packets_back = tp.unpack_stream(stream)
    values_back, decoder = tp.decode_frames(cfg_back, packets_back)
    if not np.array_equal(values_back, values):
        raise RuntimeError("the emotion stream did not decode to the values that were encoded")
    decoded = _decoded_frames(model, avatar, cfg_back, values_back)
    timings["decode"] = time.perf_counter() - t1
    vertex_err = np.linalg.norm(avatar.vertices_mm - rec.face_mm, axis=1)
    uncoded = _uncoded_frames(rec, animation)
    anim_err = np.linalg.norm(decoded - uncoded, axis=2)                      # (T, n)
    zero_pose = np.zeros_like(animation.pose_deg)
    expr_only = np.linalg.norm(
        _decoded_frames(model, avatar, tp.StreamConfig(**{**asdict(stream_cfg), "pose": False}), values[:, :6])
        - _uncoded_frames(rec, tp.Animation(animation.fps, animation.weights, zero_pose, animation.states)), axis=2)

    # ---- level 1: the emoticon
    events = tp.emoticon_events(animation.weights)
    emoticon_bits = 2 * len(events)

    # ---- level 3: raw video of the same (uncoded) animation, or the sender's own video
    t1 = time.perf_counter()
    cam = tp.video_camera(rec.face_mm, *video_size_px)
    draw = tp.FrameRenderer(model, rec.texture_rgb, cam, renderer)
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
        videos.append({"file": name, **_encode_video(frames, out / name, stream_cfg.fps, "VP90", crf)})
    videos.append({"file": "video_mp4v.mp4", **_encode_video(frames, out / "video_mp4v.mp4", stream_cfg.fps, "mp4v", None)})
    timings["encode_video"] = time.perf_counter() - t1
    main_video = videos[0]

    # ---- avatar size against texture quality, with a render of each
    t1 = time.perf_counter()
    sweep, pictures, labels = [], [], []
    small_cam = tp.video_camera(rec.face_mm, 200, 220)
    for size in SWEEP_SIZES_PX:
        for fmt, q in QUALITY_SWEEP:
            cfg = tp.AvatarConfig(avatar_cfg.vertex_step_mm, fmt, q, size)
            pkg = tp.encode_avatar(rec.face_mm, rec.texture_rgb, model, cfg)
            av = tp.decode_avatar(pkg, model)
            sweep.append({"format": fmt, "quality": q, "texture_px": size, "package_bytes": len(pkg),
                          "texture_bytes": len(av.texture_bytes), "within_25KB": len(pkg) <= 25_000,
                          "chosen": (fmt, q, size) == (avatar_cfg.texture_format, avatar_cfg.texture_quality,
                                                       avatar_cfg.texture_size_px)})
            if size == avatar_cfg.texture_size_px:
                pictures.append(tp.FrameRenderer(model, av.texture_rgb, small_cam, draw.used)(_shown(model, av.vertices_mm)))
                labels.append(f"{fmt} q{q}: {len(pkg) / 1000:.1f} KB")
    pictures.append(tp.FrameRenderer(model, rec.texture_rgb, small_cam, draw.used)(_shown(model, rec.face_mm)))
    labels.append(f"source PNG {rec.texture_rgb.shape[1]}px")
    io.write_image_rgb(out / "avatar_quality.png", _grid(pictures, labels, 3))
    timings["quality_sweep"] = time.perf_counter() - t1

    # one frame three ways: the raw render, the decoded video, the avatar from package + stream
    k = len(frames) // 3
    fit = (lambda im: _letterbox(im, *video_size_px)) if tracked is not None else (lambda im: im)  # noqa: E731
    raw_name = "sender's video" if tracked is not None else "raw render"
    io.write_image_rgb(out / "frame_compare.png", _grid(
        [fit(frames[k]), fit(main_video["_sample"] if main_video["_sample"] is not None else frames[k]),
         tp.FrameRenderer(model, avatar.texture_rgb, cam, draw.used)(_shown(model, avatar.vertices_mm, stream_cfg, values[k])),
         fit(frames[k // 2])],
        [f"{raw_name}, frame {k}", f"VP9 crf {main_video['crf']} decoded", "avatar: package + stream",
         f"{raw_name}, frame {k // 2}"], 4))

    # ---- files
    (out / AVATAR_FILE).write_bytes(package)
    (out / STREAM_FILE).write_bytes(stream)
    io.write_text(out / "viewer.html", tp.viewer_html(model, live=False, avatar=package, stream=stream,
                                                      title=f"Telepresence viewer: {rec.name} (offline)"))

    latency = {"ran": False, "reason": "not requested (--browser-latency SECONDS)"}
    if latency_s > 0:
        from workbench.telepresence.server import LiveServer

        source = None
        if tracked is not None and sender.get("video") is not None:
            # the sender loop live in the server (decode -> track -> encode -> send), as --serve --video
            # runs it, so the latency starts at the frame read, not at a replayed table
            from workbench.affect import tracking as tk
            from workbench.telepresence.sender import TrackingSource

            source = TrackingSource(tk.Sender(rdir, sender.get("calib"), sender.get("capture")),
                                    Path(sender["video"]), stream_cfg)
        server = LiveServer(tp.viewer_html(model, live=True, title=f"Telepresence: {rec.name}"), package,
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
         "what": f"{len(events)} state changes x 2 bits ({', '.join(tp.EMOTICONS)})"},
        {"level": "2 avatar: stream only", "sent_once_bytes": 0, "streamed_bytes": len(stream),
         "total_bytes": len(stream), "kbit_s": stream_kbit,
         "what": f"{len(packets)} packets + 1 length byte each + {len(tp.encode_stream_header(stream_cfg))} "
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
        "reconstruct_dir": rec.name, "renderer": draw.used, "renderer_fallback_reason": draw.fallback_reason,
        "avatar_config": asdict(avatar_cfg), "stream_config": asdict(stream_cfg),
        "avatar_sections_bytes": avatar.sections,
        "shared_tables": {"template": f"{model.template_id} version {model.template_version:08x}",
                          "emotion_rule": f"{tp.EMOTION_RULE} version {model.rule_version:08x}",
                          "receiver_app_bytes": len(tp.viewer_html(model, live=True))},
        "levels": levels, "avatar_quality": sweep, "bits_by_frame_type": tp.bits_by_kind(packets),
        "coding_alternatives": tp.coding_alternatives(stream_cfg, values, packets),
        "videos": [{k_: v_ for k_, v_ in v.items() if not k_.startswith("_")} for v in videos],
        "decoder": {"shown": decoder.shown, "dropped_corrupt": decoder.dropped_corrupt,
                    "skipped_waiting": decoder.skipped_waiting},
        "latency": latency, "timings_s": timings,
    }
    if tracked is not None:
        result["sender"] = {k: v for k, v in tracked.track_doc.items() if k != "frames"}
        io.write_json(out / "track.json", tracked.track_doc)
    io.write_json(out / "telepresence.json", result)
    _report(out, rec, result, animation)
    return result


def _report(out: Path, rec, res: dict, animation) -> None:
    from workbench.telepresence import codec as tp
    from workbench.report.html import Report

    rep = Report(f"Telepresence: {rec.name}")
    rep.add_text("What travels", (
        "The paper's §1: the face is modelled once, the avatar is sent once, afterwards only the emotion travels, "
        "at one of three display levels. Both ends share the template (connectivity, UVs, regions) and the emotion "
        f"library: {res['shared_tables']['template']}, rule {res['shared_tables']['emotion_rule']} (the receiver "
        f"app, viewer.html without the data, is {res['shared_tables']['receiver_app_bytes'] / 1000:.0f} KB: "
        "three.js, the decoder and these tables, installed once like any app). The package carries only quantized "
        "vertex positions, the texture and a versioned header with a CRC-32; the emotion displacements are "
        "derived on the receiver by the percentage-transfer rule from the decoded face.\n\n"
        + (f"The animation: {animation.n_frames} frames at {res['fps']} fps ({res['duration_s']:.1f} s) through "
           + ", ".join(n for n, _ in tp.SCRIPT) + ", each held 0.6 s and eased over 0.5 s, with head motion "
           "(yaw +-8, pitch +-4, roll +-2 deg). " if res["source"] == "script" else
           f"The animation: tracked from the sender's video {res['sender']['video']} ({animation.n_frames} frames at "
           f"{res['sender']['fps']:g} fps, {res['duration_s']:.1f} s; face found on {res['sender']['found_frames']}; "
           f"track.json), the emotion weights and head pose of workbench.affect.tracking; level 3 is that video "
           "re-encoded. ")
        + "Open viewer.html to watch avatar + stream decoded in the browser."))
    rep.add_table("The three display levels (same animation)", res["levels"],
                  ["level", "sent_once_bytes", "streamed_bytes", "total_bytes", "kbit_s", "x_stream", "what"])
    rep.add_html("<figure>" + _bar_chart_svg(res["levels"], "Bitrate of each level") + "</figure>")
    rep.add_table("Targets", [
        {"target": "avatar package <= 25 KB", "measured": f"{res['avatar_bytes']} B", "met": res["avatar_bytes"] <= 25_000},
        {"target": "emotion stream <= 2 kbit/s", "measured": f"{res['stream_kbit_s']:.3f} kbit/s",
         "met": res["stream_kbit_s"] <= 2.0},
        {"target": "video >= 100 x stream", "measured": f"{res['video_over_stream']:.0f} x",
         "met": res["video_over_stream"] >= 100},
        {"target": "decoded animated mesh within 0.2 mm", "measured": f"{res['animated_max_error_mm']:.3f} mm max",
         "met": res["animated_max_error_mm"] <= 0.2},
    ])
    rep.add_table("Decoding error (mm)", {
        "package vertices, max (quantization step "
        f"{res['avatar_config']['vertex_step_mm']} mm)": res["decode_max_error_mm"],
        "animated mesh, max over frames and vertices": res["animated_max_error_mm"],
        "animated mesh, mean": res["animated_mean_error_mm"],
        "expression only (no pose), max": res["expression_only_max_error_mm"],
    })
    rep.add_table("Avatar package sections (bytes)", res["avatar_sections_bytes"])
    rep.add_table("Avatar size against texture quality", res["avatar_quality"])
    rep.add_figure(f"The decoded avatar at each quality ({res['avatar_config']['texture_size_px']} px texture)",
                   "avatar_quality.png", f"renderer: {res['renderer']}")
    rep.add_table("Emotion stream: bits per frame by frame type", res["bits_by_frame_type"])
    rep.add_table("Emotion stream: the same frames under other codings", res["coding_alternatives"])
    rep.add_table("Raw video (OpenCV VideoWriter; PSNR of the decoded video against the rendered frames)",
                  res["videos"], ["file", "codec", "crf", "bytes", "kbit_s", "psnr_mean_db", "psnr_min_db",
                                  "encode_s"])
    rep.add_text("Video codec", res["video_codec"] + ". The OpenCV wheel has no H.264 encoder; VP9 is the "
                 "strongest codec it has. The frames are clean renders on a white background, the easiest "
                 "case for a video codec, so a camera's noisy frames would cost more.")
    rep.add_figure("One frame: raw render, decoded video, avatar decoded from package + stream", "frame_compare.png")
    rep.add_table("Emoticon level: the state changes (frame, code)",
                  [{"frame": f, "time_s": f / res["fps"], "emoticon": tp.EMOTICONS[c]} for f, c in res["emoticon_events"]])
    lat = res["latency"]
    rep.add_table("Loopback latency, live server to painted frame",
                  {k: (json.dumps(v) if isinstance(v, dict) else v) for k, v in lat.items()})
    rep.add_config({"avatar": res["avatar_config"], "stream": res["stream_config"], "renderer": res["renderer"]})
    rep.add_timings({k: v for k, v in res["timings_s"].items() if k != "total"})
    rep.write(out)


def serve(rdir: Path, port: int, seconds: float | None, avatar_cfg=None, stream_cfg=None, source=None) -> dict:
    """Serve the live viewer; ``source``: a frame source (``workbench.telepresence.server``), else the script."""
    from workbench.telepresence import codec as tp
    from workbench.telepresence.server import LiveServer

    avatar_cfg = avatar_cfg or tp.AvatarConfig()
    stream_cfg = stream_cfg or tp.StreamConfig()
    rec = load_reconstruction(rdir)
    model, package, animation, values = _build(rec, avatar_cfg, stream_cfg)
    page = tp.viewer_html(model, live=True, title=f"Telepresence: {rec.name}")
    server = LiveServer(page, package, stream_cfg, values if source is None else None, source=source, port=port)
    log.info("telepresence: avatar %d bytes, stream %d fps, keyframe every %d frames", len(package),
             stream_cfg.fps, stream_cfg.keyframe_interval)
    # the port is known once the server listens; start() returns then
    server.start()
    print(f"serving {server.url} (Ctrl-C stops); a client without a browser's Origin header connects to "
          f"{server.ws_url}", flush=True)
    try:
        t_end = None if seconds is None else time.monotonic() + seconds
        while (t_end is None or time.monotonic() < t_end) and not server.source_ended.is_set():
            time.sleep(0.2)
    except KeyboardInterrupt:
        pass
    finally:
        server.stop()
    st = server.stats()
    print(json.dumps(st), flush=True)
    return st


def _serve_sender(args, avatar_cfg, stream_cfg) -> int:
    """--serve with --video/--camera: the live server's frames come from the tracked sender
    (decode -> track -> encode -> send at the source's frame rate)."""
    from workbench.affect import tracking as tk
    from workbench.cli._errors import fail
    from workbench.telepresence import codec as tp

    try:
        sender = tk.Sender(args.reconstruct_dir, args.calib, args.capture)
        src_spec = args.camera if args.camera is not None else args.video
        fps = sender.fps(src_spec)
        cfg = tp.StreamConfig(**{**asdict(stream_cfg), "fps": max(1, int(round(fps)))})
        from workbench.telepresence.sender import TrackingSource

        source = TrackingSource(sender, src_spec, cfg)
        st = serve(args.reconstruct_dir, args.port, args.seconds, avatar_cfg, cfg, source=source)
    except Exception as exc:  # noqa: BLE001 - one line and an exit code, as the other paths
        return fail("telepresence", exc, None)
    return 0 if not st.get("source_error") else 1


def main(argv=None) -> int:
    from workbench.telepresence import codec as tp

    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("reconstruct_dir", type=Path, help="output folder of pipelines/reconstruct.py")
    mode = ap.add_mutually_exclusive_group(required=True)
    mode.add_argument("--out", type=Path, help="write the measurements, viewer.html and report.html here")
    mode.add_argument("--serve", action="store_true", help="serve the live viewer on 127.0.0.1")
    src = ap.add_mutually_exclusive_group()
    src.add_argument("--video", type=Path, default=None, help="--out: the stream from this video of the person "
                     "(tracked: pipelines/track.py) instead of the script")
    src.add_argument("--camera", type=int, default=None, metavar="N", help="--out: record --seconds (default "
                     f"{CAMERA_SECONDS:g}) from live camera N, then as --video")
    ap.add_argument("--calib", type=Path, default=None, help="--video/--camera: the camera's calibration JSON "
                    "(image_size, K, dist); default: the reconstruction's left camera")
    ap.add_argument("--capture", type=Path, default=None, help="--video/--camera: the reconstruction's capture "
                    "folder (default: the one params.json names)")
    ap.add_argument("--port", type=int, default=8765, help="--serve: TCP port (default: %(default)s; 0 = any free)")
    ap.add_argument("--seconds", type=float, default=None, help="--serve: stop after this many seconds (default: run "
                    "until Ctrl-C)")
    d = tp.AvatarConfig()
    ap.add_argument("--texture-format", default=d.texture_format, choices=sorted(tp.TEXTURE_FORMATS),
                    help="texture codec in the package (default: %(default)s)")
    ap.add_argument("--texture-quality", type=int, default=d.texture_quality, help="1-100 (default: %(default)s)")
    ap.add_argument("--texture-size", type=int, default=d.texture_size_px, help="texture side, px (default: %(default)s)")
    ap.add_argument("--vertex-step", type=float, default=d.vertex_step_mm, help="vertex quantization, mm "
                    "(default: %(default)s)")
    s = tp.StreamConfig()
    ap.add_argument("--fps", type=int, default=s.fps, help="frames per second (default: %(default)s)")
    ap.add_argument("--keyframe-interval", type=int, default=s.keyframe_interval,
                    help="frames between keyframes (default: %(default)s)")
    ap.add_argument("--no-pose", action="store_true", help="no head pose in the stream or the animation")
    ap.add_argument("--renderer", default="auto", choices=list(tp.RENDERERS),
                    help="video frames: workbench.render.rendering, the numpy fallback, or auto = workbench falling back to "
                         "numpy (default: %(default)s)")
    ap.add_argument("--video-crf", default="40,30,50", help="VP9 constant-quality values; the first is video.webm "
                    "(default: %(default)s)")
    ap.add_argument("--video-size", default=f"{VIDEO_SIZE_PX[0]}x{VIDEO_SIZE_PX[1]}", help="raw video frame size, "
                    "WxH px (default: %(default)s)")
    ap.add_argument("--browser-latency", type=float, default=0.0, metavar="SECONDS",
                    help="--out: also serve the live page to headless Chromium this long and record the latency "
                         "(default: off)")
    args = ap.parse_args(argv)
    logging.basicConfig(level=logging.INFO, format="%(levelname)s %(name)s: %(message)s")
    # bad options are argparse errors (exit 2, usage line); bad files end as error.json
    try:
        avatar_cfg = tp.AvatarConfig(args.vertex_step, args.texture_format, args.texture_quality, args.texture_size)
        stream_cfg = tp.StreamConfig(fps=args.fps, keyframe_interval=args.keyframe_interval, pose=not args.no_pose)
    except ValueError as exc:
        ap.error(str(exc))
    try:
        crfs = tuple(int(x) for x in args.video_crf.split(",") if x.strip())
    except ValueError:
        crfs = ()
    if not crfs or any(not 0 <= c <= 63 for c in crfs):
        ap.error(f"--video-crf must list integers in [0, 63]; got {args.video_crf!r}")
    try:
        vw, vh = (int(x) for x in args.video_size.lower().split("x"))
    except ValueError:
        ap.error(f"--video-size must be WxH in pixels; got {args.video_size!r}")
    if not (32 <= vw <= 1920 and 32 <= vh <= 1920):
        ap.error(f"--video-size must be between 32x32 and 1920x1920; got {args.video_size!r}")
    if not (math.isfinite(args.browser_latency) and args.browser_latency >= 0):
        ap.error(f"--browser-latency must be a number of seconds >= 0; got {args.browser_latency}")
    sender = None
    if args.video is not None or args.camera is not None:
        if args.serve:
            return _serve_sender(args, avatar_cfg, stream_cfg)
        if args.no_pose:
            ap.error("--no-pose does not apply to --video/--camera: the sender's stream carries the tracked pose")
        if args.seconds is not None and not (math.isfinite(args.seconds) and args.seconds > 0):
            ap.error(f"--seconds must be > 0; got {args.seconds}")
        sender = {"video": args.video, "camera": args.camera, "calib": args.calib, "capture": args.capture,
                  "seconds": args.seconds}
    elif args.calib is not None or args.capture is not None:
        ap.error("--calib and --capture go with --video VIDEO or --camera N")
    try:
        if args.serve:
            serve(args.reconstruct_dir, args.port, args.seconds, avatar_cfg, stream_cfg)
            return 0
        res = run(args.reconstruct_dir, args.out, avatar_cfg, stream_cfg, args.renderer, crfs, args.browser_latency,
                  (vw, vh), sender)
    except Exception as exc:  # noqa: BLE001 - every failure ends as error.json (with --out) and one line
        from workbench.cli._errors import fail

        return fail("telepresence", exc, args.out, RESULT_FILES)
    print(f"source {res['source']}: avatar {res['avatar_bytes']} B, stream {res['stream_bytes']} B ({res['stream_kbit_s']:.2f} kbit/s), "
          f"video {res['video_bytes']} B ({res['video_kbit_s']:.0f} kbit/s, {res['video_over_stream']:.0f}x), "
          f"decoded animation within {res['animated_max_error_mm']:.3f} mm; wrote {args.out}/report.html")
    return 0


if __name__ == "__main__":
    sys.exit(main())

"""workbench.telepresence (bits, package, stream, viewer) and pipelines/telepresence.py: codec round trips, rejection of bad
input, keyframe joining, the live server over a real socket, and the viewers in headless Chromium."""
from __future__ import annotations

import asyncio
import base64
import dataclasses
import json
import os
import re
import shutil
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

from workbench.affect import library as affect
from workbench.affect import transfer as tr
from workbench import telepresence as tp
from workbench.telepresence import bits
from workbench.telepresence.server import LiveServer
from workbench.geometry import Similarity
from workbench.template import load_template

CHROMIUM = shutil.which("chromium") or shutil.which("chromium-browser")
CHROMIUM_FLAGS = ["--headless", "--no-sandbox", "--no-first-run", "--disable-background-networking",
                  "--disable-component-update", "--disable-sync", "--enable-unsafe-swiftshader",
                  "--enable-logging=stderr", "--v=0"]


@pytest.fixture(scope="module")
def model(template):
    return tp.receiver_model(template, affect.load_library("full"))


@pytest.fixture(scope="module")
def sim():
    a = np.radians(7.0)
    R = np.array([[1, 0, 0], [0, np.cos(a), -np.sin(a)], [0, np.sin(a), np.cos(a)]]) @ np.diag([1.0, -1.0, -1.0])
    return Similarity(R, np.array([12.0, -5.0, 650.0]), 1.04)


@pytest.fixture(scope="module")
def face(template, sim):
    """(face-frame vertices, camera-frame vertices) of a deformed, resized template."""
    rng = np.random.default_rng(3)
    alpha = rng.uniform(-0.6, 0.6, len(template.parameters))
    v_tpl = template.deform(alpha)
    cam = sim.apply(v_tpl)
    return (cam - sim.t) @ sim.R, cam


@pytest.fixture(scope="module")
def texture():
    """A 512 px skin-like texture with smooth shading and fine noise (deterministic)."""
    rng = np.random.default_rng(5)
    y, x = np.mgrid[0:512, 0:512] / 512.0
    base = np.stack([200 + 30 * x, 150 + 30 * y, 120 + 20 * x * y], axis=2)
    spots = (rng.random((512, 512)) > 0.995)[..., None] * -60
    return np.clip(base + spots + rng.normal(0, 3, (512, 512, 1)), 0, 255).astype(np.uint8)


# ----------------------------------------------------------------------------- bits


def test_exp_golomb_round_trip_and_crc8():
    vals = [0, 1, -1, 2, -7, 100, -255, 4095, -40000]
    for k in (0, 1, 4, 9):
        bw = bits.BitWriter()
        for v in vals:
            bw.write_se(v, k)
        bw.write(0b101, 3)
        br = bits.BitReader(bw.getvalue(), "test")
        assert [br.read_se(k) for _ in vals] == vals and br.read(3) == 0b101
        assert sum(bits.ue_bits(bits.zigzag(v), k) for v in vals) + 3 <= 8 * len(bw.getvalue())
    assert bits.crc8(b"123456789") == 0xF4                     # CRC-8/SMBUS check value
    with pytest.raises(tp.CodecError, match="truncated"):
        bits.BitReader(b"\x00", "x").read_ue(0)


# ----------------------------------------------------------------------------- avatar package


def test_avatar_round_trip_within_half_step(model, face, texture):
    u, _ = face
    cfg = tp.AvatarConfig(vertex_step_mm=0.05)
    pkg = tp.encode_avatar(u, texture, model, cfg)
    av = tp.decode_avatar(pkg, model)
    err = np.abs(av.vertices_mm - u)
    assert err.max() <= 0.025 + 1e-6                           # half a step per coordinate
    assert av.texture_rgb.shape == (512, 512, 3) and av.texture_format == "webp"
    assert sum(av.sections.values()) == len(pkg)
    assert len(pkg) <= 25_000
    # a texture at the same quality decodes close to the source (WebP, not garbage)
    assert np.abs(av.texture_rgb.astype(float) - texture).mean() < 8
    # coarser steps give proportionally coarser vertices and a smaller package
    pkg2 = tp.encode_avatar(u, texture, model, tp.AvatarConfig(vertex_step_mm=0.4))
    assert np.abs(tp.decode_avatar(pkg2, model).vertices_mm - u).max() <= 0.2 + 1e-6
    assert len(pkg2) < len(pkg)


def test_avatar_rejects_corrupt_truncated_and_foreign(model, face, texture):
    pkg = tp.encode_avatar(face[0], texture, model, tp.AvatarConfig(texture_size_px=64))
    bad = bytearray(pkg)
    bad[len(pkg) // 2] ^= 0x10
    with pytest.raises(tp.CodecError, match="checksum mismatch"):
        tp.decode_avatar(bytes(bad), model)
    with pytest.raises(tp.CodecError, match="truncated"):
        tp.decode_avatar(pkg[:len(pkg) // 3] + pkg[-4:], model)
    with pytest.raises(tp.CodecError, match="does not start with"):
        tp.decode_avatar(b"GIF89a" + pkg[6:], model)
    with pytest.raises(tp.CodecError, match="template"):
        tp.decode_avatar(pkg, dataclasses.replace(model, template_version=model.template_version ^ 1))
    with pytest.raises(tp.CodecError, match="emotion rule"):
        tp.decode_avatar(pkg, dataclasses.replace(model, rule_version=model.rule_version ^ 1))
    with pytest.raises(ValueError, match="vertices_face_mm must have shape"):
        tp.encode_avatar(face[0][:10], texture, model)
    with pytest.raises(ValueError, match="texture_format must be one of"):
        tp.AvatarConfig(texture_format="png")


# ----------------------------------------------------------------------------- the emotion rule


def test_rule_equals_affect_percentage_transfer(model, template, face, sim):
    u, cam = face
    assert np.allclose(model.local_dimensions(u), tr.local_dimensions(u, template.faces, template.labels))
    frames = affect.emotion_frames(affect.load_library("full"), template, cam, sim, "percentage")
    for i, e in enumerate(tp.EMOTIONS):
        w = np.zeros(6)
        w[i] = 1.0
        assert np.abs(tp.animate(model, u, w) - (frames[e] - sim.t) @ sim.R).max() < 1e-9, e
    # a blend is the weighted sum of the displacements (affect.blend)
    w = np.array([0.5, 0, 0, 0, 0, 0.5])
    ref = affect.blend(cam, frames, {"happy": 0.5, "surprise": 0.5})
    assert np.abs(tp.animate(model, u, w) - (ref - sim.t) @ sim.R).max() < 1e-9


def test_receiver_display_equals_the_senders_displayed_avatar(model, template, face, sim):
    """The receiver's displayed avatar (animate_display) is the one pipelines/animate.py shows and
    puts into avatar.glb (affect.avatar.emotion_display of the percentage frames), blends included."""
    from workbench.affect import avatar

    u, cam = face
    lib = affect.load_library("full")
    frames = affect.emotion_frames(lib, template, cam, sim, "percentage")
    base = {e: (frames[e] - sim.t) @ sim.R for e in frames}
    neutral, shown = avatar.emotion_display(model.display, lib, base["neutral"], base)
    np.testing.assert_allclose(tp.animate_display(model, u, np.zeros(6)), neutral, atol=1e-9)
    for i, e in enumerate(tp.EMOTIONS):
        w = np.zeros(6)
        w[i] = 1.0
        assert np.abs(tp.animate_display(model, u, w) - shown[e]).max() < 1e-9, e
    w = np.array([0.5, 0, 0, 0, 0, 0.5])                       # as glTF morph targets blend
    ref = neutral + 0.5 * (shown["happy"] - neutral) + 0.5 * (shown["surprise"] - neutral)
    assert np.abs(tp.animate_display(model, u, w) - ref).max() < 1e-9
    # pose turns the whole display about the face origin
    posed = tp.animate_display(model, u, w, (20.0, 0.0, 0.0))
    np.testing.assert_allclose(posed, ref @ tp.pose_matrix(20, 0, 0).T, atol=1e-9)
    # what every figure of the receiver draws (the track filmstrip, the video level): the display
    np.testing.assert_array_equal(tp.shown(model, u, w, (20.0, 0.0, 0.0), model.display.neutral(u)), posed)
    paper = tp.receiver_model(load_template("paper"), affect.load_library("paper"))
    up = np.asarray(load_template("paper").vertices_mm, float)
    np.testing.assert_array_equal(tp.shown(paper, up, w), tp.animate(paper, up, w))
    # the avatar package carries none of it: still only the 468 vertices and the texture
    pkg = tp.encode_avatar(u, np.full((512, 512, 3), 128, np.uint8), model)
    assert tp.decode_avatar(pkg, model).vertices_mm.shape == (468, 3) and len(pkg) <= 25_000


def test_decoded_animation_within_target(model, face, texture):
    """Package + stream decode to within 0.2 mm of the uncoded animation, pose included."""
    u, _ = face
    av = tp.decode_avatar(tp.encode_avatar(u, texture, model, tp.AvatarConfig(texture_size_px=64)), model)
    anim = tp.scripted_animation()
    cfg = tp.StreamConfig()
    q = tp.quantize(cfg, anim.weights, anim.pose_deg)
    vals, _ = tp.decode_frames(*tp.unpack_stream(tp.pack_stream(cfg, tp.encode_frames(cfg, q))))
    w, pose = tp.dequantize(cfg, vals)
    worst = 0.0
    for i in range(0, anim.n_frames, 3):
        ref = tp.animate(model, u, anim.weights[i], anim.pose_deg[i])
        worst = max(worst, np.linalg.norm(tp.animate(model, av.vertices_mm, w[i], pose[i]) - ref, axis=1).max())
    assert 0 < worst <= 0.2


# ----------------------------------------------------------------------------- stream


def test_stream_round_trip_exact_and_under_2_kbit(model):
    anim = tp.scripted_animation()
    assert anim.duration_s >= 10 and anim.fps >= 25
    assert {n for n, _ in tp.SCRIPT} <= set(anim.states)
    for cfg in (tp.StreamConfig(), tp.StreamConfig.for_tracking(),
                tp.StreamConfig(pose=False, predictor=1, keyframe_interval=10, weight_bits=6)):
        q = tp.quantize(cfg, anim.weights, anim.pose_deg if cfg.pose else None)
        data = tp.pack_stream(cfg, tp.encode_frames(cfg, q))
        cfg2, packets = tp.unpack_stream(data)
        assert cfg2 == cfg
        vals, dec = tp.decode_frames(cfg2, packets)
        assert np.array_equal(vals, q) and dec.shown == len(q) and dec.dropped_corrupt == 0
        w, pose = tp.dequantize(cfg, vals)
        assert np.abs(w - anim.weights).max() <= 0.5 / ((1 << cfg.weight_bits) - 1) + 1e-12
        if cfg.pose:
            assert np.abs(pose - anim.pose_deg).max() <= cfg.pose_step_deg / 2 + 1e-9
        assert len(data) * 8 / anim.duration_s <= 2000
    kinds = {r["frame_type"]: r for r in tp.bits_by_kind(packets)}
    assert kinds["still"]["max_bits"] == 16 and kinds["key"]["min_bits"] > kinds["still"]["max_bits"]


def test_stream_rejects_corrupt_header_and_truncated_file():
    cfg = tp.StreamConfig(pose=False)
    data = tp.pack_stream(cfg, tp.encode_frames(cfg, np.zeros((5, 6), np.int64)))
    bad = bytearray(data)
    bad[6] ^= 1
    with pytest.raises(tp.CodecError, match="stream header: checksum mismatch"):
        tp.unpack_stream(bytes(bad))
    with pytest.raises(tp.CodecError, match="packet 4 truncated"):
        tp.unpack_stream(data[:-1])
    with pytest.raises(tp.CodecError, match="stream header: truncated"):
        tp.unpack_stream(data[:10])
    with pytest.raises(ValueError, match="weight values must lie in"):
        tp.StreamEncoder(cfg).encode(np.array([0, 0, 0, 0, 0, 256]))
    with pytest.raises(ValueError, match="predictor must be 1 or 2"):
        tp.StreamConfig(predictor=3)


def _scripted_packets(cfg):
    anim = tp.scripted_animation()
    q = tp.quantize(cfg, anim.weights, anim.pose_deg)
    return q, tp.encode_frames(cfg, q)


def test_late_joiner_starts_at_next_keyframe():
    cfg = tp.StreamConfig(keyframe_interval=25)
    q, packets = _scripted_packets(cfg)
    dec = tp.StreamDecoder(cfg)
    shown = {i: dec.feed(p) for i, p in enumerate(packets) if i >= 7}
    first = min(i for i, f in shown.items() if f is not None)
    assert first == 25 and shown[first].keyframe
    assert dec.skipped_waiting == 25 - 7
    assert all(shown[i].values == tuple(q[i]) for i in shown if i >= 25)


def test_corrupt_frame_dropped_and_lost_frame_resyncs_at_keyframe():
    cfg = tp.StreamConfig(keyframe_interval=10)
    q, packets = _scripted_packets(cfg)
    packets = list(packets)
    bad = bytearray(packets[13])
    bad[0] ^= 0x01                                   # the sequence number: CRC-8 catches it
    packets[13] = bytes(bad)
    dec = tp.StreamDecoder(cfg)
    out = [dec.feed(p) for p in packets[:41] if p is not packets[33]]   # frame 33 lost in transit
    idx = [i for i in range(41) if i != 33]
    shown = {i for i, f in zip(idx, out) if f is not None}
    assert dec.dropped_corrupt == 1 and "checksum" in dec.errors[0]
    assert 13 not in shown and not any(i in shown for i in range(14, 20)) and 20 in shown
    assert dec.gaps == 1 and not any(i in shown for i in range(34, 40)) and 40 in shown
    for i, f in zip(idx, out):
        if f is not None:
            assert f.values == tuple(q[i])              # never a wrong frame, only a missing one


def test_emoticon_two_bits_per_change():
    anim = tp.scripted_animation()
    ev = tp.emoticon_events(anim.weights)
    assert ev[0] == (0, 0) and {c for _, c in ev} == {0, 1, 2, 3}
    assert all(a[1] != b[1] for a, b in zip(ev, ev[1:]))


# ----------------------------------------------------------------------------- live server


async def _ws_client(port: int, path: str = "/ws", n_messages: int = 3, send: bytes | None = None):
    r, w = await asyncio.open_connection("127.0.0.1", port)
    key = base64.b64encode(os.urandom(16)).decode()
    w.write(f"GET {path} HTTP/1.1\r\nHost: 127.0.0.1:{port}\r\nUpgrade: websocket\r\nConnection: Upgrade\r\n"
            f"Origin: http://127.0.0.1:{port}\r\nSec-WebSocket-Key: {key}\r\nSec-WebSocket-Version: 13\r\n\r\n".encode())
    head = await r.readuntil(b"\r\n\r\n")
    assert head.startswith(b"HTTP/1.1 101 ")
    if send is not None:                                   # one masked text frame, as a browser sends
        mask = os.urandom(4)
        w.write(bytes([0x81, 0x80 | len(send)]) + mask + bytes(b ^ mask[i % 4] for i, b in enumerate(send)))
    msgs = []
    for _ in range(n_messages):
        b0, b1 = await asyncio.wait_for(r.readexactly(2), 5)
        n = b1 & 0x7F
        if n == 126:
            n = int.from_bytes(await r.readexactly(2), "big")
        msgs.append(await r.readexactly(n))
    w.close()
    return msgs


def test_live_server_sends_avatar_once_and_joins_at_keyframe(model, face, texture):
    cfg = tp.StreamConfig(fps=50, keyframe_interval=10)
    anim = tp.scripted_animation(50)
    q = tp.quantize(cfg, anim.weights, anim.pose_deg)
    pkg = tp.encode_avatar(face[0], texture, model, tp.AvatarConfig(texture_size_px=64))
    srv = LiveServer("<!DOCTYPE html><title>t</title>", pkg, cfg, q).start()
    try:
        time.sleep(0.13)                                   # join mid-interval
        msgs = asyncio.run(_ws_client(srv.port, n_messages=4))
        assert msgs[0] == pkg and tp.decode_stream_header(msgs[1]) == cfg
        dec = tp.StreamDecoder(cfg)
        first = dec.feed(msgs[2])
        assert first is not None and first.keyframe        # the first packet a joiner gets is a keyframe
        assert dec.feed(msgs[3]) is not None
        have = pkg[-4:][::-1].hex()
        msgs = asyncio.run(_ws_client(srv.port, f"/ws?have={have}", 2))
        assert msgs[0][:4] == tp.STREAM_MAGIC                # cached avatar is not sent again
        assert all(f is not None and f % 10 == 0 for f in srv.stats()["first_frames"])
        # a client's JSON report (as the page's "painted" and "canvas" messages) is recorded
        asyncio.run(_ws_client(srv.port, n_messages=3, send=json.dumps({"t": "x"}).encode()))
        assert _wait(lambda: any(r.get("t") == "x" and r["client"] == 3 for r in srv.reports), 5)
        import urllib.request

        with urllib.request.urlopen(srv.url, timeout=5) as resp:
            assert resp.status == 200 and b"<title>t</title>" in resp.read()
        with pytest.raises(urllib.error.HTTPError, match="404"):
            urllib.request.urlopen(srv.url + "nothing", timeout=5)
        st = srv.stats()
        assert st["connections"] == 3 and st["avatar_sends"] == 2
    finally:
        srv.stop()
    with pytest.raises(ValueError, match="loopback"):
        LiveServer("", pkg, cfg, q, host="0.0.0.0")


def _chromium(url: str, profile: Path, extra=()) -> subprocess.Popen:
    return subprocess.Popen([CHROMIUM, *CHROMIUM_FLAGS, f"--user-data-dir={profile}", "--remote-debugging-port=0",
                             "--window-size=800,700", *extra, url], stdout=subprocess.DEVNULL,
                            stderr=subprocess.DEVNULL)


def _wait(cond, timeout_s: float) -> bool:
    t_end = time.monotonic() + timeout_s
    while time.monotonic() < t_end:
        if cond():
            return True
        time.sleep(0.1)
    return False


@pytest.mark.skipif(CHROMIUM is None, reason="Debian package 'chromium' is not installed (apt-get install -y chromium)")
@pytest.mark.timeout(120)
def test_served_viewer_paints_frames_and_reconnects_in_chromium(model, face, texture, tmp_path):
    cfg = tp.StreamConfig()
    anim = tp.scripted_animation()
    q = tp.quantize(cfg, anim.weights, anim.pose_deg)
    pkg = tp.encode_avatar(face[0], texture, model, tp.AvatarConfig(texture_size_px=128))
    av = tp.decode_avatar(pkg, model)
    srv = LiveServer(tp.viewer_html(model, live=True), pkg, cfg, q).start()
    browser = _chromium(srv.url, tmp_path / "profile")
    try:
        def reports(kind, client=None):
            return [r for r in list(srv.reports) if r.get("t") == kind and (client is None or r["client"] == client)]
        assert _wait(lambda: len({r["hash"] for r in reports("canvas")}) >= 3, 40), \
            f"canvas did not change 3 times; reports {list(srv.reports)[-5:]}, stats {srv.stats()}"
        painted = [r for r in reports("painted") if "sent_values" in r]
        assert len(painted) >= 10
        for r in painted[:20]:                               # the browser decoded what was sent
            assert r["values"] == r["sent_values"]
            w, pose = tp.dequantize(cfg, np.array(r["values"]))
            # the displayed avatar (9106 vertices) as the Python receiver derives it; float32 positions
            assert abs(r["vsum"] - tp.animate_display(model, av.vertices_mm, w).sum()) < 0.05
        assert all(r["ink_px"] > 5000 for r in reports("canvas"))     # a face, not an empty canvas
        assert srv.stats()["first_frames"][0] % cfg.keyframe_interval == 0
        # the connection drops: the page reconnects, is not sent the avatar again, joins at a keyframe
        assert srv.drop_clients() == 1
        assert _wait(lambda: len(reports("painted", 2)) >= 5, 30), f"no reconnect: {srv.stats()}"
        st = srv.stats()
        assert st["connections"] == 2 and st["avatar_sends"] == 1
        assert st["first_frames"][1] % cfg.keyframe_interval == 0
        assert st["latency_ms"]["median"] < 500
    finally:
        browser.terminate()
        browser.wait(10)
        srv.stop()


# ----------------------------------------------------------------------------- the pipeline


def _write_recon(d: Path, template, sim, cam, texture):
    from workbench import io
    from workbench import meshio

    d.mkdir(parents=True)
    meshio.write_ply_mesh(d / "face.ply", cam, template.faces)
    io.write_image_rgb(d / "face_texture.png", texture)
    io.write_json(d / "params.json", {"template": "full", "camera_from_template": {
        "R": sim.R.tolist(), "t": sim.t.tolist(), "scale": sim.scale}})
    return d


def _pipeline(repo_root, *args, timeout=300):
    return subprocess.run([sys.executable, str(repo_root / "pipelines" / "telepresence.py"), *map(str, args)],
                          capture_output=True, text=True, timeout=timeout)


@pytest.fixture(scope="module")
def offline_run(repo_root, template, sim, face, texture, tmp_path_factory):
    root = tmp_path_factory.mktemp("tele")
    rdir = _write_recon(root / "recon", template, sim, face[1], texture)
    out = root / "out"
    r = _pipeline(repo_root, rdir, "--out", out, "--video-size", "96x104", "--video-crf", "40")
    assert r.returncode == 0, r.stdout[-2000:] + r.stderr[-3000:]
    return root, out


def test_pipeline_out_writes_the_files_and_meets_the_targets(offline_run):
    root, out = offline_run
    res = json.loads((out / "telepresence.json").read_text())
    keys = {"avatar_file", "stream_file", "video_file", "fps", "duration_s", "avatar_bytes", "stream_bytes",
            "video_bytes", "decode_max_error_mm"}
    assert keys <= set(res)
    for k in ("avatar_file", "stream_file", "video_file"):
        assert "/" not in res[k] and (out / res[k]).is_file()
    assert res["avatar_bytes"] == (out / res["avatar_file"]).stat().st_size <= 25_000
    assert res["stream_bytes"] == (out / res["stream_file"]).stat().st_size
    assert res["video_bytes"] == (out / res["video_file"]).stat().st_size
    assert res["fps"] >= 25 and res["duration_s"] >= 10
    assert res["stream_kbit_s"] <= 2.0 and res["decode_max_error_mm"] <= 0.05 and res["animated_max_error_mm"] <= 0.2
    assert [lv["level"][0] for lv in res["levels"]] == ["1", "2", "2", "3", "3"]
    for name in ("telepresence.json", "report.html", "viewer.html"):
        text = (out / name).read_text()
        assert str(root) not in text and "/tmp/" not in text, f"{name} holds an absolute path"
    rep = (out / "report.html").read_text()
    assert "<svg" in rep and "The three display levels" in rep and "https://" not in rep
    viewer = (out / "viewer.html").read_text()
    # (the embedded base64 tables may spell "cdn" by chance: look outside them)
    prose = re.sub(r"[A-Za-z0-9+/=]{64,}", "", viewer)
    assert "cdn" not in prose.lower() and "<script src" not in viewer


@pytest.mark.skipif(CHROMIUM is None, reason="Debian package 'chromium' is not installed (apt-get install -y chromium)")
@pytest.mark.timeout(120)
def test_offline_viewer_plays_in_chromium(offline_run, tmp_path):
    _, out = offline_run
    shot = tmp_path / "viewer.png"
    r = subprocess.run([CHROMIUM, *CHROMIUM_FLAGS, f"--user-data-dir={tmp_path / 'profile'}", "--window-size=900,700",
                        "--virtual-time-budget=4000", f"--screenshot={shot}", (out / "viewer.html").as_uri()],
                       capture_output=True, text=True, timeout=100)
    console = re.findall(r'CONSOLE[^\]]*\] "(.*?)", source', r.stderr)
    assert not [c for c in console if "Uncaught" in c or "Error" in c or "telepresence-viewer: avatar" in c], console
    m = [re.search(r"(\d+) px painted, hash \d+, textured 1", c) for c in console]
    assert any(x and int(x.group(1)) > 5000 for x in m), console
    assert shot.is_file()


def test_pipeline_bad_input_names_the_file(repo_root, tmp_path, template, sim, face, texture):
    # invalid input: exit 2, one line naming the file (the whole corpus: tests/cli/test_bad_input_tools.py)
    r = _pipeline(repo_root, tmp_path / "nowhere", "--out", tmp_path / "o")
    assert r.returncode == 2 and "nowhere: reconstruct folder not found" in r.stderr
    rdir = _write_recon(tmp_path / "recon", template, sim, face[1], texture)
    (rdir / "face_texture.png").unlink()
    r = _pipeline(repo_root, rdir, "--out", tmp_path / "o")
    assert r.returncode == 2 and "face_texture.png: texture is missing" in r.stderr
    (rdir / "face.ply").unlink()
    r = _pipeline(repo_root, rdir, "--out", tmp_path / "o")
    assert r.returncode == 2 and "face.ply: face mesh is missing" in r.stderr
    (rdir / "params.json").write_text("{}")
    r = _pipeline(repo_root, rdir, "--out", tmp_path / "o")
    assert r.returncode == 2 and "params.json: 'template' must be" in r.stderr and "Traceback" not in r.stderr
    assert json.loads((tmp_path / "o" / "error.json").read_text())["field"] == "template"


NODE = shutil.which("node")

_NODE_SCRIPT = r"""
const fs = require('fs'), vm = require('vm');
globalThis.window = globalThis;
vm.runInThisContext(fs.readFileSync(process.argv[2], 'utf8'));
const T = window.Telepresence, inp = JSON.parse(fs.readFileSync(0, 'utf8'));
const b = (s) => Uint8Array.from(Buffer.from(s, 'base64'));
const assets = inp.assets;
assets._template = new Float64Array(b(assets.template_mm).buffer);
const out = {};
const av = T.decodeAvatar(b(inp.avatar), assets);
out.vertices = Array.from(av.vertices);
out.texture_bytes = av.textureBytes.length;
for (const [name, data] of Object.entries(inp.bad_avatars)) {
  try { T.decodeAvatar(b(data), assets); out[name] = 'accepted'; } catch (e) { out[name] = e.message; }
}
const {cfg, packets} = T.unpackStream(b(inp.stream));
cfg.nChannels = 6 + (cfg.pose ? 3 : 0);
const dec = new T.StreamDecoder(cfg, 6);
out.values = packets.map((p) => { const f = dec.feed(p); return f ? f.values : null; });
out.dropped = dec.droppedCorrupt; out.gaps = dec.gaps;
const fm = new T.FaceModel(assets), dm = new T.DisplayModel(assets.display, assets._template);
fm.setNeutral(av.vertices); dm.setNeutral(av.vertices);
const base = fm.animate(inp.weights, new Float64Array(av.vertices.length));
out.display = Array.from(dm.frame(base, inp.weights, new Float64Array(3 * assets.display.n_vertices)));
out.display_neutral = Array.from(dm.neutral);
try { T.unpackStream(b(inp.stream).subarray(0, inp.truncate_at)); out.truncated = 'accepted'; }
catch (e) { out.truncated = e.message; }
process.stdout.write(JSON.stringify(out));
"""


@pytest.mark.skipif(NODE is None, reason="node is not installed")
def test_browser_decoder_matches_python_decoder(model, face, texture, tmp_path):
    """workbench/telepresence/web/telepresence.js decodes the same bytes to the same numbers and rejects the same defects."""
    pkg = tp.encode_avatar(face[0], texture, model, tp.AvatarConfig(texture_size_px=64))
    cfg = tp.StreamConfig(keyframe_interval=10)
    q, packets = _scripted_packets(cfg)
    packets = list(packets)
    bad = bytearray(packets[13])
    bad[-2] ^= 0x04
    packets[13] = bytes(bad)
    stream = tp.pack_stream(cfg, packets)
    flipped = bytearray(pkg)
    flipped[len(pkg) // 2] ^= 1
    b64 = lambda x: base64.b64encode(bytes(x)).decode()  # noqa: E731
    inp = {"assets": tp.viewer_assets(model), "avatar": b64(pkg), "stream": b64(stream), "truncate_at": len(stream) - 2,
           "weights": [0.3, 0.0, 0.2, 0.0, 0.1, 0.7],
           "bad_avatars": {"corrupt": b64(flipped), "truncated": b64(pkg[:200] + pkg[-4:]), "magic": b64(b"XXXX" + pkg[4:])}}
    script = tmp_path / "check.js"
    script.write_text(_NODE_SCRIPT)
    r = subprocess.run([NODE, str(script), str(tp.WEB_DIR / "telepresence.js")], input=json.dumps(inp),
                       capture_output=True, text=True, timeout=60)
    assert r.returncode == 0, r.stderr[-2000:]
    out = json.loads(r.stdout)
    py = tp.decode_avatar(pkg, model)
    assert np.abs(np.array(out["vertices"]).reshape(-1, 3) - py.vertices_mm).max() < 1e-9
    assert out["texture_bytes"] == len(py.texture_bytes)
    # the displayed avatar (subdivision, closed lips, interior following the jaw, folds): the same
    # vertices from the same tables as the Python receiver, and the sender's frame of that blend
    w = np.array([0.3, 0.0, 0.2, 0.0, 0.1, 0.7])
    js_disp = np.array(out["display"]).reshape(-1, 3)
    assert js_disp.shape == (model.display.n_vertices, 3)
    dd = np.abs(js_disp - tp.animate_display(model, py.vertices_mm, w)).max(1)
    assert dd.max() < 1e-6
    assert np.abs(np.array(out["display_neutral"]).reshape(-1, 3) - model.display.neutral(py.vertices_mm).vertices_mm
                  ).max() < 1e-6
    assert "checksum mismatch" in out["corrupt"] and "truncated" in out["truncated"] and "WBAV" in out["magic"]
    vals, dec = tp.decode_frames(cfg, packets)
    js = [v if v is not None else [-1] * cfg.n_channels for v in out["values"]]
    assert np.array_equal(np.array(js), vals)                 # same frames shown, same values, same drops
    assert out["dropped"] == dec.dropped_corrupt == 1 and "truncated" in out["truncated"]

"""pipelines/track.py and telepresence --video: outputs, and bad input (exit codes, error.json)."""
from __future__ import annotations

import json

import numpy as np
import pytest

pytest.importorskip("mediapipe")


@pytest.fixture(scope="module")
def recon(repo_root, tmp_path_factory):
    from workbench.cli import reconstruct

    out = tmp_path_factory.mktemp("track_cli") / "rec"
    assert reconstruct.main([str(repo_root / "samples" / "sample_capture"), "--out", str(out), "--no-report"]) == 0
    return out, repo_root / "samples" / "sample_capture" / "capture"


@pytest.fixture(scope="module")
def clip(recon, tmp_path_factory):
    """A 12-frame mp4v clip of the sample's face (a smile and a turn), the capture's own camera."""
    import cv2

    from tests.affect.test_tracking import render_clip

    e = np.eye(6)
    script = [(np.zeros(6), [0, 0, 0])] * 4 + [(0.5 * e[0], [3, 0, 0]), (e[0], [6, 0, 0])] * 2 + \
        [(np.zeros(6), [-5, 3, 0])] * 4
    frames, _ = render_clip(recon, script)
    path = tmp_path_factory.mktemp("track_clip") / "clip.mp4"
    h, w = frames[0].shape[:2]
    wr = cv2.VideoWriter(str(path), cv2.VideoWriter_fourcc(*"mp4v"), 15.0, (w, h))
    for f in frames:
        wr.write(f)
    wr.release()
    return path, frames


def _track(argv):
    from workbench.cli import track

    return track.main([str(a) for a in argv])


def _error(out):
    return json.loads((out / "error.json").read_text())


def test_track_writes_json_and_html(recon, clip, tmp_path):
    rdir, cap = recon
    out = tmp_path / "t"
    assert _track([clip[0], "--reconstruct", rdir, "--capture", cap, "--out", out]) == 0
    doc = json.loads((out / "track.json").read_text())
    assert doc["fps"] == pytest.approx(15.0) and doc["n_frames"] == 12 == len(doc["frames"])
    f = doc["frames"][5]
    assert set(f) >= {"index", "t_s", "found", "weights", "pose_deg", "R_camera"}
    assert f["index"] == 5 and f["t_s"] == pytest.approx(5 / 15, abs=1e-3) and f["found"] is True
    assert list(f["weights"]) == ["happy", "sad", "fear", "disgust", "anger", "surprise"]
    assert all(0.0 <= v <= 1.0 for fr in doc["frames"] for v in fr["weights"].values())
    R = np.array(f["R_camera"])
    np.testing.assert_allclose(R @ R.T, np.eye(3), atol=1e-5)
    assert abs(f["pose_deg"]["yaw"] - 6.0) < 4.0          # the clip turns 6 deg there
    assert doc["found_frames"] == 12 and doc["warnings"] == []
    assert "first 5 frames" in doc["method"]["neutral_reference"]
    # the pose passes also fit points of the capture's left image found again in each frame
    assert doc["method"]["anchors"].startswith("points of capture left image") and "median" in doc["method"]["anchors"]
    assert np.median([fr["anchors"] for fr in doc["frames"]]) >= 10
    sp = doc["speed"]        # the whole command includes start-up and the filmstrip: more than the tracking
    assert sp["command_s_over_video_s"] > sp["track_s_over_video_s"] > sum(sp["stages_over_video_s"].values()) * 0.9
    page = (out / "track.html").read_text()
    assert "Emotion weights" in page and "filmstrip.png" in page and "fraction of real time" in page
    assert (out / "filmstrip.png").stat().st_size > 10_000
    assert "/tmp/" not in (out / "track.json").read_text()       # no absolute paths of this machine


@pytest.mark.parametrize("case", ["missing", "empty", "garbage"])
def test_unreadable_video_is_an_input_error(recon, tmp_path, case, capsys):
    rdir, cap = recon
    video = tmp_path / "v.mp4"
    if case == "empty":
        video.write_bytes(b"")
    elif case == "garbage":
        video.write_bytes(np.random.default_rng(0).integers(0, 255, 5000, dtype=np.uint8).tobytes())
    out = tmp_path / "o"
    assert _track([video, "--reconstruct", rdir, "--capture", cap, "--out", out]) == 2
    err = _error(out)
    assert err["stage"] == "input" and err["file"].endswith("v.mp4")
    assert {"missing": "missing", "empty": "empty", "garbage": "not a video"}[case] in err["error"]
    assert not (out / "track.json").exists()
    assert "Traceback" not in capsys.readouterr().err


def test_calibration_of_another_size_is_an_input_error(recon, clip, tmp_path):
    rdir, cap = recon
    calib = tmp_path / "calib.json"
    calib.write_text(json.dumps({"image_size": [320, 240], "K": [[500, 0, 160], [0, 500, 120], [0, 0, 1]],
                                 "dist": [0, 0, 0, 0, 0]}))
    out = tmp_path / "o"
    assert _track([clip[0], "--reconstruct", rdir, "--capture", cap, "--calib", calib, "--out", out]) == 2
    err = _error(out)
    assert err["field"] == "image_size" and "320x240" in err["error"] and err["file"].endswith("clip.mp4")


def test_bad_calibration_field_is_named(recon, clip, tmp_path):
    rdir, cap = recon
    calib = tmp_path / "calib.json"
    calib.write_text(json.dumps({"image_size": [640, 480], "K": [[0, 0, 1], [0, 1, 0], [0, 0, 1]]}))
    out = tmp_path / "o"
    assert _track([clip[0], "--reconstruct", rdir, "--capture", cap, "--calib", calib, "--out", out]) == 2
    assert _error(out)["field"] == "K"


def test_no_face_anywhere_is_a_method_error_and_a_long_gap_warns(recon, clip, tmp_path):
    import cv2

    rdir, cap = recon
    h, w = clip[1][0].shape[:2]
    blank = tmp_path / "blank.mp4"
    wr = cv2.VideoWriter(str(blank), cv2.VideoWriter_fourcc(*"mp4v"), 15.0, (w, h))
    for _ in range(5):
        wr.write(np.full((h, w, 3), 200, np.uint8))
    wr.release()
    out = tmp_path / "o"
    assert _track([blank, "--reconstruct", rdir, "--capture", cap, "--out", out]) == 1
    assert _error(out)["stage"] == "track" and "no face" in _error(out)["error"]
    # face, then 17 frames (1.1 s) without, then face again: a warning naming the frames
    gap = tmp_path / "gap.mp4"
    wr = cv2.VideoWriter(str(gap), cv2.VideoWriter_fourcc(*"mp4v"), 15.0, (w, h))
    for f in clip[1][:3] + [np.full((h, w, 3), 200, np.uint8)] * 17 + clip[1][:3]:
        wr.write(f)
    wr.release()
    out2 = tmp_path / "o2"
    assert _track([gap, "--reconstruct", rdir, "--capture", cap, "--out", out2]) == 0
    doc = json.loads((out2 / "track.json").read_text())
    assert any("frames 3-19" in w for w in doc["warnings"]), doc["warnings"]
    held = doc["frames"][10]
    assert held["found"] is False and held["held"] is True and held["weights"] == doc["frames"][2]["weights"]


def test_bad_reconstruct_folder(clip, tmp_path):
    out = tmp_path / "o"
    assert _track([clip[0], "--reconstruct", tmp_path / "nope", "--out", out]) == 2
    assert "reconstruct folder not found" in _error(out)["error"]


def test_telepresence_from_the_video(recon, clip, tmp_path):
    from workbench.cli import telepresence

    rdir, cap = recon
    out = tmp_path / "tp"
    assert telepresence.main([str(rdir), "--video", str(clip[0]), "--capture", str(cap), "--out", str(out),
                              "--video-crf", "40", "--texture-size", "256"]) == 0
    d = json.loads((out / "telepresence.json").read_text())
    assert d["source"] == "video" and d["duration_s"] == pytest.approx(12 / 15) and d["frames"] == 12
    assert d["video_bytes"] == (out / "video.webm").stat().st_size
    assert "re-encoded" in d["video_codec"] and d["stream_kbit_s"] < 2.0
    assert json.loads((out / "track.json").read_text())["n_frames"] == 12


def test_sender_object_tracks_a_video(recon, clip):
    from workbench.affect import video_tracking as vt

    rdir, cap = recon
    s = vt.Sender(rdir, capture=cap)
    assert s.fps(clip[0]) == pytest.approx(15.0)
    frames = list(s.frames(clip[0]))
    assert len(frames) == 12 and all(f.found for f in frames) and s.frames_skipped == 0
    assert abs(frames[5].pose_deg[0] - 6.0) < 4.0


def test_live_sender_skips_the_frames_a_slow_tracker_cannot_keep_up_with(recon, clip, monkeypatch):
    """At the video's pace, a tracker 2.5 frames slow tracks about every third frame and keeps the
    video's clock (as a slow reader of a camera would), instead of falling behind."""
    import time

    from workbench.affect import tracking as tk
    from workbench.affect import video_tracking as vt

    rdir, cap = recon
    s = vt.Sender(rdir, capture=cap)
    step = tk.Tracker.step

    def slow(self, img, t_s):
        time.sleep(2.5 / 15)
        return step(self, img, t_s)

    monkeypatch.setattr(tk.Tracker, "step", slow)
    t0 = time.monotonic()
    frames = list(s.frames(clip[0], realtime=True))
    wall = time.monotonic() - t0
    assert len(frames) + s.frames_skipped == 12
    assert 3 <= len(frames) <= 6 and s.frames_skipped >= 6
    ts = [f.t_s for f in frames]
    assert ts[0] == 0.0 and ts == sorted(ts) and ts[-1] >= 8 / 15
    assert wall < 12 * 2.5 / 15                  # not every frame tracked one after the other


def test_tracking_source_says_when_it_read_each_frame(recon, clip):
    """The live server's frame source gives the frame's read time (the start of read -> painted):
    after the call began, before the tracking of that frame ended."""
    import time

    from workbench.affect import video_tracking as vt
    from workbench import telepresence as tp

    rdir, cap = recon
    from workbench.telepresence.sender import TrackingSource

    src = TrackingSource(vt.Sender(rdir, capture=cap), clip[0], tp.StreamConfig())
    try:
        for _ in range(3):
            t0 = time.monotonic()
            values, found, t_read = src.next_frame()
            t1 = time.monotonic()
            assert found and values.shape == (tp.StreamConfig().n_channels,)
            assert t0 <= t_read <= t1
    finally:
        src.close()


def test_no_camera_is_a_clear_input_error(recon, tmp_path):
    from workbench.cli import telepresence

    rdir, cap = recon
    out = tmp_path / "tp"
    assert telepresence.main([str(rdir), "--camera", "57", "--capture", str(cap), "--out", str(out)]) == 2
    err = json.loads((out / "error.json").read_text())
    assert "camera 57" in err["error"] and "no camera" in err["error"]


def test_serve_runs_the_sender_at_the_video_rate(recon, clip, capsys):
    """--serve --video: decode -> track -> encode -> send; the source ends with the video."""
    import time

    from workbench.cli import telepresence

    rdir, cap = recon
    t0 = time.monotonic()
    assert telepresence.main([str(rdir), "--serve", "--video", str(clip[0]), "--capture", str(cap), "--port", "0",
                              "--seconds", "20"]) == 0
    took = time.monotonic() - t0
    out = capsys.readouterr().out
    st = json.loads(out.strip().splitlines()[-1])
    assert st["frames_produced"] == 12 and st["frames_found"] == 12
    assert st["source_ended"] is True and st["source_error"] is None
    assert took >= 12 / 15 * 0.9          # paced at 15 fps, not as fast as it can

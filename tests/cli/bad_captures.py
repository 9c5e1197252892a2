"""The malformed-capture corpus: each case is a mutation of the bundled sample capture.

``CASES`` lists (name, class, mutate, exit code, words the message must hold); ``make_case``
writes one case folder. Nothing here is committed as data: the corpus is generated per session.
"""
from __future__ import annotations

import json
import os
import shutil
from pathlib import Path

import cv2
import numpy as np

SAMPLE = Path(__file__).resolve().parents[2] / "samples" / "sample_capture" / "capture"


def rejection(rc, code, err, words, out: Path, result_files=()):
    """The checks every rejected run shares: ``(problems, last stderr line, error.json or None)``.

    Problems: a wrong exit code (then nothing else is checked), a traceback, words missing from
    the message, no error.json, result files left behind. Callers add their error.json checks.
    """
    if rc != code:
        return [f"exit code {rc}, expected {code}: {err}"], "", None
    bad = ["traceback"] if "Traceback" in err else []
    line = err.strip().splitlines()[-1] if err.strip() else ""
    bad += [f"message lacks {w!r}: {line}" for w in words if w not in line]
    bad += [f"result file left: {f}" for f in result_files if (out / f).exists()]
    if not (out / "error.json").is_file():
        return bad + ["no error.json"], line, None
    return bad, line, json.loads((out / "error.json").read_text())


def _edit(name, fn):
    def mutate(cap: Path):
        d = json.loads((cap / name).read_text())
        out = fn(d)
        (cap / name).write_text(json.dumps(d if out is None else out))
    return mutate


def _calib(fn):
    return _edit("calib.json", fn)


def _lm(fn):
    return _edit("landmarks.json", fn)


def _write(name, data: bytes | str):
    def mutate(cap: Path):
        p = cap / name
        p.unlink()
        p.write_bytes(data if isinstance(data, bytes) else data.encode())
    return mutate


def _remove(name):
    return lambda cap: (cap / name).unlink()


def _png(name, fn):
    def mutate(cap: Path):
        img = cv2.imread(str(cap / name), cv2.IMREAD_UNCHANGED)
        cv2.imwrite(str(cap / name), fn(img))
    return mutate


def _both(fn):
    def mutate(cap: Path):
        for n in ("left.png", "right.png"):
            _png(n, fn)(cap)
    return mutate


def _symlink_loop(name):
    def mutate(cap: Path):
        (cap / name).unlink()
        os.symlink(cap / (name + ".b"), cap / name)
        os.symlink(cap / name, cap / (name + ".b"))
    return mutate


def _dir(name):
    def mutate(cap: Path):
        (cap / name).unlink()
        (cap / name).mkdir()
    return mutate


def _patch_png_size(name, w, h):
    def mutate(cap: Path):
        b = bytearray((cap / name).read_bytes())
        b[16:20], b[20:24] = w.to_bytes(4, "big"), h.to_bytes(4, "big")
        (cap / name).write_bytes(bytes(b))
    return mutate


def _jpeg_named_png(name, w, h):
    def mutate(cap: Path):   # a real JPEG whose frame header claims w x h
        ok, buf = cv2.imencode(".jpg", cv2.imread(str(cap / name)))
        b = bytearray(buf.tobytes())
        i = next(i for i in range(2, len(b) - 9) if b[i] == 0xFF and b[i + 1] in (0xC0, 0xC2))
        b[i + 5:i + 7], b[i + 7:i + 9] = h.to_bytes(2, "big"), w.to_bytes(2, "big")
        (cap / name).write_bytes(bytes(b))
    return mutate


def _swap_files(a, b):
    def mutate(cap: Path):
        os.replace(cap / a, cap / "tmp")
        os.replace(cap / b, cap / a)
        os.replace(cap / "tmp", cap / b)
    return mutate


def _set(keys, value):
    def fn(d):
        x = d
        for k in keys[:-1]:
            x = x[k]
        x[keys[-1]] = value
    return fn


def _points(fn):
    return _lm(lambda d: fn(d["points"]))


def _deep(n):
    return "[" * n + "]" * n


def _swap_clicks(p):
    for v in p.values():
        v["left"], v["right"] = v["right"], v["left"]


def _shift_right_rows(p, dv=30.0):
    for v in p.values():
        v["right"][1] += dv


def _grey(img):
    g = cv2.cvtColor(img, cv2.COLOR_BGR2GRAY)
    return cv2.cvtColor(g, cv2.COLOR_GRAY2BGR)


def _noise(seed):
    return lambda img: np.random.default_rng(seed).integers(0, 256, img.shape, dtype=np.uint8)


def _wall(seed):   # a blue-grey wall with sensor noise: colour, no skin
    return lambda im: np.clip(np.array([140, 110, 90]) + np.random.default_rng(seed).normal(0, 2, im.shape), 0, 255
                              ).astype(np.uint8)


def _small_in_large_frame(factor=0.25, size=(6000, 4500), disparity_px=120, textured=True):
    """The sample shrunk by ``factor`` and pasted into a ``size`` frame (27 MP by default), its
    calibration and clicks moved with it: a face of about 58 px in a large photo. ``textured``: the
    background is a smooth pattern that shifts by ``disparity_px`` between the views, as a far
    scene does; otherwise it is flat (the same in both views)."""
    def mutate(cap: Path):
        W, H = size
        ox, oy = int(W * 0.48), int(H * 0.47)
        m = lambda a: (a + 0.5) * factor - 0.5    # noqa: E731 - INTER_AREA pixel-centre mapping
        x, y = np.arange(W), np.arange(H)
        for shift, n in ((0, "left.png"), (disparity_px, "right.png")):
            im = cv2.imread(str(SAMPLE / n))
            sm = cv2.resize(im, (round(im.shape[1] * factor), round(im.shape[0] * factor)), interpolation=cv2.INTER_AREA)
            wave = np.zeros((H, W), np.int16)
            if textured:
                wave += (25 * np.sin(2 * np.pi * (x - shift) / 700)).astype(np.int16)[None]
                wave += (15 * np.sin(2 * np.pi * y / 500)).astype(np.int16)[:, None]
            canvas = np.empty((H, W, 3), np.uint8)
            for c, base in enumerate((150, 140, 120)):      # BGR: a warm grey wall
                canvas[:, :, c] = (wave + base).astype(np.uint8)
            canvas[oy:oy + sm.shape[0], ox:ox + sm.shape[1]] = sm
            cv2.imwrite(str(cap / n), canvas, [cv2.IMWRITE_PNG_COMPRESSION, 1])
        d = json.loads((cap / "calib.json").read_text())
        d["image_size"] = [W, H]
        for k in ("K_left", "K_right"):
            d[k][0][0] *= factor
            d[k][1][1] *= factor
            d[k][0][2], d[k][1][2] = m(d[k][0][2]) + ox, m(d[k][1][2]) + oy
        (cap / "calib.json").write_text(json.dumps(d))
        lm = json.loads((cap / "landmarks.json").read_text())
        for v in lm["points"].values():
            for side in ("left", "right"):
                v[side] = [m(v[side][0]) + ox, m(v[side][1]) + oy]
        (cap / "landmarks.json").write_text(json.dumps(lm))
    return mutate


HTML = "<script>alert('x')</script><b>&amp;"

# (name, class, mutate, exit code, words in the message)
CASES = [
    # --- input files
    ("missing_left", "input files", _remove("left.png"), 2, ["left.png", "missing"]),
    ("missing_right", "input files", _remove("right.png"), 2, ["right.png", "missing"]),
    ("missing_calib", "input files", _remove("calib.json"), 2, ["calib.json", "missing"]),
    ("empty_calib", "input files", _write("calib.json", b""), 2, ["calib.json", "not readable as JSON"]),
    ("empty_landmarks", "input files", _write("landmarks.json", b""), 2, ["landmarks.json", "JSON"]),
    ("truncated_calib", "input files", _write("calib.json", '{"image_size": [640, 4'), 2, ["calib.json", "JSON"]),
    ("left_is_directory", "input files", _dir("left.png"), 2, ["left.png", "is a directory"]),
    ("calib_is_directory", "input files", _dir("calib.json"), 2, ["calib.json", "is a directory"]),
    ("calib_symlink_loop", "input files", _symlink_loop("calib.json"), 2, ["calib.json", "symlink loop"]),
    ("right_symlink_loop", "input files", _symlink_loop("right.png"), 2, ["right.png", "symlink loop"]),
    ("calib_dangling_link", "input files",
     lambda cap: ((cap / "calib.json").unlink(), os.symlink(cap / "nowhere.json", cap / "calib.json")), 2,
     ["calib.json", "symlink"]),
    ("calib_is_dev_zero", "input files",
     lambda cap: ((cap / "calib.json").unlink(), os.symlink("/dev/zero", cap / "calib.json")), 2,
     ["calib.json", "not a regular file"]),
    ("calib_not_utf8", "input files", _write("calib.json", b'{"rig": "\xff\xfe"}'), 2, ["calib.json", "UTF-8"]),
    # --- images
    ("left_empty_file", "images", _write("left.png", b""), 2, ["left.png", "not a readable image"]),
    ("left_text_as_png", "images", _write("left.png", "hello, not a picture"), 2, ["left.png", "not a readable image"]),
    ("right_truncated_png", "images", lambda cap: (cap / "right.png").write_bytes((cap / "right.png").read_bytes()[:400]),
     2, ["right.png"]),
    ("left_half_size", "images", _png("left.png", lambda im: cv2.resize(im, (320, 240))), 2,
     ["left.png", "320x240", "image_size"]),
    ("left_1x1", "images", _png("left.png", lambda im: im[:1, :1]), 2, ["left.png", "1x1 px", "need at least"]),
    ("right_16bit", "images", _png("right.png", lambda im: im.astype(np.uint16) * 257), 2, ["right.png", "8-bit"]),
    ("left_48mp_header", "images", _patch_png_size("left.png", 8000, 6000), 2,
     ["left.png", "8000x6000", "40 MP"]),
    ("left_jpeg_27000x9000", "images", _jpeg_named_png("left.png", 27000, 9000), 2, ["left.png", "40 MP"]),
    # --- calibration
    ("K_string_number", "calibration", _calib(_set(["K_left", 0, 0], "1000")), 2, ["calib.json", "K_left", "numbers"]),
    ("calib_top_array", "calibration", _calib(lambda d: [d]), 2, ["calib.json", "object", "array"]),
    ("K_is_object", "calibration", _calib(_set(["K_left"], {"fx": 1000})), 2, ["calib.json", "K_left", "object"]),
    ("K_nan", "calibration", _write("calib.json", json.dumps(json.loads((SAMPLE / "calib.json").read_text()) | {
        "K_right": [[float("nan"), 0, 320], [0, 1000, 240], [0, 0, 1]]})), 2, ["calib.json", "K_right", "NaN"]),
    ("K_singular", "calibration", _calib(_set(["K_left"], [[0, 0, 0], [0, 0, 0], [0, 0, 1]])), 2,
     ["calib.json", "K_left", "singular"]),
    ("K_ragged", "calibration", _calib(_set(["K_left"], [[1000, 0], [0, 1000, 240], [0, 0, 1]])), 2,
     ["calib.json", "K_left"]),
    ("K_huge_number", "calibration", _write("calib.json", (SAMPLE / "calib.json").read_text().replace("1000.0", "1e400", 1)),
     2, ["calib.json", "K_left", "infinite"]),
    ("K_right_missing", "calibration", _calib(lambda d: d.pop("K_right") and None), 2, ["calib.json", "K_right", "missing"]),
    ("rig_unknown", "calibration", _calib(_set(["rig"], "fisheye")), 2, ["calib.json", "rig", "fisheye"]),
    ("rig_wrong_for_pose", "calibration", _calib(_set(["t"], [60.0, 0.0, 0.0])), 2, ["calib.json", "parallel"]),
    ("image_size_strings", "calibration", _calib(_set(["image_size"], ["640", "480"])), 2, ["calib.json", "image_size"]),
    ("image_size_bool", "calibration", _calib(_set(["image_size"], [True, 480])), 2, ["calib.json", "image_size"]),
    ("R_not_rotation", "calibration", _calib(_set(["R"], [[2, 0, 0], [0, 1, 0], [0, 0, 1]])), 2, ["calib.json", "R", "rotation"]),
    ("t_zero", "calibration", _calib(_set(["t"], [0, 0, 0])), 2, ["calib.json", "'t'", "apart"]),
    ("t_null", "calibration", _calib(_set(["t"], None)), 2, ["calib.json", "'t'", "null"]),
    ("dist_wrong_shape", "calibration", _calib(_set(["dist_left"], [0.1, 0.0])), 2, ["calib.json", "dist_left", "shape"]),
    ("baseline_string", "calibration", _calib(_set(["baseline_mm"], "60")), 2, ["calib.json", "baseline_mm", "number"]),
    ("parallel_K_differ", "calibration", _calib(_set(["K_right", 0, 0], 1100.0)), 2, ["calib.json", "K_left == K_right"]),
    # --- landmarks
    ("points_array", "landmarks", _lm(_set(["points"], [])), 2, ["landmarks.json", "points", "object"]),
    ("landmarks_top_array", "landmarks", _lm(lambda d: [d]), 2, ["landmarks.json", "object", "array"]),
    ("nose_missing", "landmarks", _points(lambda p: p.pop("nose_tip") and None), 2, ["landmarks.json", "nose_tip", "missing"]),
    ("nose_is_list", "landmarks", _points(_set(["nose_tip"], [1, 2])), 2, ["landmarks.json", "points.nose_tip", "object"]),
    ("nose_right_missing", "landmarks", _points(lambda p: p["nose_tip"].pop("right") and None), 2,
     ["landmarks.json", "points.nose_tip.right", "missing"]),
    ("click_strings", "landmarks", _points(_set(["nose_tip", "left"], ["393", "220"])), 2,
     ["landmarks.json", "points.nose_tip.left", "numbers"]),
    ("click_three_numbers", "landmarks", _points(_set(["nose_tip", "left"], [393, 220, 1])), 2,
     ["landmarks.json", "points.nose_tip.left", "shape"]),
    ("click_nan", "landmarks", lambda cap: _points(_set(["nose_tip", "left"], [float("nan"), 220.0]))(cap), 2,
     ["landmarks.json", "points.nose_tip.left", "NaN"]),
    ("click_off_image", "landmarks", _points(_set(["nose_tip", "right"], [900.0, 220.0])), 2,
     ["landmarks.json", "points.nose_tip.right", "outside the 640x480 image"]),
    ("click_negative", "landmarks", _points(_set(["left_mouth_corner", "left"], [-5.0, 10.0])), 2,
     ["landmarks.json", "left_mouth_corner", "outside"]),
    ("clicks_duplicated", "landmarks",
     _points(lambda p: p["left_mouth_corner"].__setitem__("left", list(p["right_mouth_corner"]["left"]))), 2,
     ["landmarks.json", "right_mouth_corner", "left_mouth_corner", "same pixel"]),
    ("clicks_rows_disagree", "landmarks", _points(_shift_right_rows), 2,
     ["landmarks.json", "rows of the clicks disagree on a 'parallel' rig"]),
    ("clicks_swapped_views", "landmarks", _points(_swap_clicks), 1, ["views look swapped"]),
    # --- content (valid files the method cannot use)
    ("identical_views", "content", lambda cap: shutil.copy(cap / "left.png", cap / "right.png"), 1,
     ["left.png and right.png are the same image"]),
    ("greyscale_pair", "content", _both(_grey), 1, ["greyscale", "colour"]),
    ("single_channel_pair", "content", _both(lambda im: cv2.cvtColor(im, cv2.COLOR_BGR2GRAY)), 1, ["greyscale"]),
    ("swapped_images", "content", _swap_files("left.png", "right.png"), 1, ["swapped"]),
    ("uniform_grey", "content", lambda cap: (_png("left.png", lambda im: np.full_like(im, 128))(cap),
                                             _png("right.png", lambda im: np.full_like(im, 110))(cap)), 1,
     ["left.png and right.png are greyscale"]),
    ("wall_no_face", "content", lambda cap: [_png(n, _wall(seed))(cap) for seed, n in enumerate(("left.png", "right.png"))],
     1, ["left.png", "no skin"]),
    ("noise_images", "content", lambda cap: (_png("left.png", _noise(1))(cap), _png("right.png", _noise(2))(cap)), 1,
     ["left.png", "no skin"]),
    ("face_too_small_27mp", "content", _small_in_large_frame(), 1,
     ["face is too small in the frame", "a face about 58 px wide", "need >= 0.5 px/mm (about 70 px)"]),
    # --- hostile
    ("html_in_rig", "hostile", _calib(_set(["rig"], HTML)), 2, ["calib.json", "rig"]),
    ("html_in_K", "hostile", _calib(_set(["K_left", 1, 1], HTML)), 2, ["calib.json", "K_left", "numbers"]),
    ("html_as_landmark", "hostile", _points(_set(["nose_tip"], HTML)), 2, ["landmarks.json", "nose_tip", "object"]),
    ("calib_100000_deep", "hostile", _write("calib.json", _deep(100_000)), 2, ["calib.json", "nests", "levels"]),
    ("landmarks_100000_deep", "hostile", _write("landmarks.json", '{"points": ' + _deep(100_000) + "}"), 2,
     ["landmarks.json", "nests"]),
    ("calib_50mb", "hostile", _write("calib.json", b'{"pad": "' + b"x" * (50 << 20) + b'"}'), 2,
     ["calib.json", "bytes", "at most"]),
    ("calib_fifo", "hostile", lambda cap: ((cap / "calib.json").unlink(), os.mkfifo(cap / "calib.json")), 2,
     ["calib.json", "not a regular file"]),
    ("html_html_file_as_png", "hostile", _write("left.png", "<html><body>" + HTML + "</body></html>"), 2,
     ["left.png", "not a readable image"]),
]


def make_case(root: Path, name: str) -> Path:
    """Write case ``name`` as ROOT/NAME (a copy of the sample capture, mutated); returns it."""
    mutate = next(c[2] for c in CASES if c[0] == name)
    cap = root / name
    shutil.copytree(SAMPLE, cap)
    mutate(cap)
    return cap


# ============================================================================= calibrate
# Cases mutate a folder of 5 small synthetic board pairs (left_00..04.png / right_00..04.png,
# 320x240 grey, a 9x6 chessboard): (name, class, mutate, extra arguments, exit code, words).

BOARD_IDS = [f"{i:02d}" for i in range(5)]


def make_board_folder(root: Path) -> Path:
    """The valid board folder every calibrate case starts from (rendered, not committed)."""
    from workbench.acquire import calibration as cal
    from workbench.camera import Camera
    from workbench.synth import board_synth as bs
    from workbench.synth.rig import StereoRig

    rig = bs.toed_in_rig()

    def half(c):
        K = c.K.copy()
        K[:2] /= 2
        K[:2, 2] = (c.K[:2, 2] + 0.5) / 2 - 0.5
        return Camera(K, c.R_cam_from_world, c.t_cam_from_world_mm, (320, 240), c.dist_coeffs)

    rig = StereoRig("calibrated", half(rig.left), half(rig.right))
    views = bs.render_rig_views(rig, cal.BoardSpec((9, 6), 25.0), len(BOARD_IDS), supersample=1, seed=0)
    root.mkdir(parents=True)
    for i, l, r in zip(BOARD_IDS, views.left, views.right):
        cv2.imwrite(str(root / f"left_{i}.png"), l)
        cv2.imwrite(str(root / f"right_{i}.png"), r)
    return root


def _blank(*names):
    def mutate(d: Path):
        for n in names:
            cv2.imwrite(str(d / n), np.full((240, 320), 128, np.uint8))
    return mutate


def _each_image(fn):
    def mutate(d: Path):
        for p in sorted(d.glob("*.png")):
            cv2.imwrite(str(p), fn(cv2.imread(str(p), cv2.IMREAD_UNCHANGED)))
    return mutate


def _only(side):
    def mutate(d: Path):
        for p in d.glob(f"{'right' if side == 'left' else 'left'}_*.png"):
            p.unlink()
    return mutate


def _rename(a, b):
    return lambda d: os.replace(d / a, d / b)


def _then(*fns):
    def mutate(d: Path):
        for f in fns:
            f(d)
    return mutate


def _link(name, target):
    def mutate(d: Path):
        (d / name).unlink()
        os.symlink(target, d / name)
    return mutate


CALIB_CASES = [
    # --- input files
    ("calib_folder_missing", "input files", lambda d: shutil.rmtree(d), [], 2, ["does not exist"]),
    ("calib_folder_is_file", "input files", lambda d: (shutil.rmtree(d), d.write_text("not a folder")), [], 2,
     ["is a file, not an image folder"]),
    ("calib_folder_empty", "input files", lambda d: [p.unlink() for p in d.iterdir()], [], 2,
     ["no left_*.png images"]),
    ("calib_only_right", "input files", _only("right"), [], 2, ["only right_* images (5)"]),
    ("calib_unpaired_right", "input files", _remove("left_02.png"), [], 2,
     ["right_02.png", "has no partner left_02.png", "4 left_* and 5 right_* images"]),
    ("calib_left_is_directory", "input files", _dir("left_01.png"), [], 2, ["left_01.png", "is a directory"]),
    ("calib_right_symlink_loop", "input files", _symlink_loop("right_03.png"), [], 2, ["right_03.png", "symlink loop"]),
    ("calib_dangling_link", "input files", _link("left_04.png", "/nonexistent/board.png"), [], 2,
     ["left_04.png", "dangling symlink"]),
    ("calib_duplicate_id", "input files", lambda d: shutil.copy(d / "left_01.png", d / "left_01.jpg"), [], 2,
     ["left_01", "a second left image with id '01'"]),
    ("calib_move_mm_on_a_rig", "input files", lambda d: None, ["--move-mm", "60"], 2,
     ["--move-mm is for one camera", "right_* images too"]),
    # --- images
    ("calib_empty_image", "images", _write("left_02.png", b""), [], 2, ["left_02.png", "not a readable image"]),
    ("calib_text_as_png", "images", _write("right_00.png", "hello, not a picture"), [], 2,
     ["right_00.png", "not a readable image"]),
    ("calib_truncated_png", "images", lambda d: (d / "right_01.png").write_bytes((d / "right_01.png").read_bytes()[:300]),
     [], 2, ["right_01.png", "not a readable image"]),
    ("calib_size_mismatch", "images", _png("right_02.png", lambda im: cv2.resize(im, (160, 120))), [], 2,
     ["right_02.png", "160x120", "9 of the other board images are 320x240", "same camera mode"]),
    ("calib_16bit", "images", _png("left_03.png", lambda im: im.astype(np.uint16) * 257), [], 2,
     ["left_03.png", "8-bit"]),
    ("calib_48mp_header", "images", _patch_png_size("left_00.png", 8000, 6000), [], 2,
     ["left_00.png", "8000x6000", "40 MP"]),
    ("calib_jpeg_27000x9000", "images",
     _then(_jpeg_named_png("right_04.png", 27000, 9000), _rename("right_04.png", "right_04.jpg")),
     [], 2, ["right_04.jpg", "27000x9000", "40 MP"]),
    ("calib_all_tiny", "images", _each_image(lambda im: cv2.resize(im, (24, 18))), [], 2,
     ["24x18 px", "at least 32 px"]),
    # --- content: valid images the method cannot use (exit 1, the images named)
    ("calib_wrong_board", "content", lambda d: None, ["--board", "8x6"], 1,
     ["8x6 chessboard was found in 0 of the 10 images", "pass --board 9x6"]),
    ("calib_strict_blank", "content", _blank("left_02.png"), ["--strict"], 1,
     ["left_02.png", "no 9x6 chessboard found (--strict)"]),
    ("calib_too_few_right", "content", _blank("right_01.png", "right_03.png"), [], 1,
     ["right: a 9x6 chessboard was found in 3 of the 5 right_* images, need >= 4",
      "not found in right_01.png, right_03.png"]),
    ("calib_too_few_pairs", "content", _blank("left_01.png", "right_03.png"), [], 1,
     ["stereo: the board was found in both images of 3 of the 5 pairs, need >= 4", "missing in left_01.png, right_03.png"]),
    ("calib_mono_too_few", "content", _then(_only("left"), _remove("left_04.png"), _remove("left_03.png")), [], 1,
     ["camera: a 9x6 chessboard was found in 3 of the 3 left_* images, need >= 4"]),
    ("calib_noise_images", "content", _each_image(_noise(3)), [], 1,
     ["found in 0 of the 10 images", "check --board"]),
    # --- hostile
    ("calib_html_as_png", "hostile", _write("left_01.png", "<html><body>" + HTML + "</body></html>"), [], 2,
     ["left_01.png", "not a readable image"]),
    ("calib_html_in_name", "hostile", lambda d: shutil.copy(d / "left_00.png", d / "left_<b>x&amp;'.png"), [], 2,
     ["left_<b>x&amp;'.png", "has no partner right_<b>x&amp;'.png"]),
    ("calib_dev_zero", "hostile", _link("right_02.png", "/dev/zero"), [], 2, ["right_02.png", "not a regular file"]),
    ("calib_fifo", "hostile", lambda d: ((d / "left_03.png").unlink(), os.mkfifo(d / "left_03.png")), [], 2,
     ["left_03.png", "not a regular file"]),
]


def make_calib_case(root: Path, base: Path, name: str) -> Path:
    """Write calibrate case ``name`` as ROOT/NAME (a copy of the board folder ``base``, mutated)."""
    mutate = next(c[2] for c in CALIB_CASES if c[0] == name)
    d = root / name
    shutil.copytree(base, d)
    mutate(d)
    return d


# ============================================================================= telepresence
# Cases mutate a reconstruct output folder (params.json, face.ply, face_texture.png):
# (name, class, mutate, exit code, words).

def make_recon_folder(root: Path, template) -> Path:
    """A minimal valid reconstruct folder: the template itself as the fitted face, 600 mm away."""
    from workbench import io
    from workbench import meshio

    root.mkdir(parents=True)
    io.write_json(root / "params.json", {"template": template.variant, "camera_from_template": {
        "R": np.diag([1.0, -1.0, -1.0]).tolist(), "t": [0.0, 0.0, 600.0], "scale": 1.0}})
    meshio.write_ply_mesh(root / "face.ply", template.vertices_mm * [1, -1, -1] + [0, 0, 600], template.faces)
    io.write_image_rgb(root / "face_texture.png", np.full((64, 64, 3), (200, 150, 120), np.uint8))
    return root


def _cft(key, value):
    return _edit("params.json", lambda d: d["camera_from_template"].__setitem__(key, value))


TELE_CASES = [
    # --- input files
    ("tele_folder_missing", "input files", lambda r: shutil.rmtree(r), 2, ["reconstruct folder not found"]),
    ("tele_folder_is_file", "input files", lambda r: (shutil.rmtree(r), r.write_text("x")), 2,
     ["is a file, not a reconstruct folder"]),
    ("tele_params_missing", "input files", _remove("params.json"), 2, ["params.json", "missing"]),
    ("tele_params_empty", "input files", _write("params.json", b""), 2, ["params.json", "not readable as JSON"]),
    ("tele_params_truncated", "input files", _write("params.json", '{"template": "fu'), 2, ["params.json", "JSON"]),
    ("tele_params_not_utf8", "input files", _write("params.json", b'{"template": "\xff"}'), 2, ["params.json", "UTF-8"]),
    ("tele_params_is_directory", "input files", _dir("params.json"), 2, ["params.json", "is a directory"]),
    ("tele_face_missing", "input files", _remove("face.ply"), 2, ["face.ply", "face mesh is missing"]),
    ("tele_face_symlink_loop", "input files", _symlink_loop("face.ply"), 2, ["face.ply", "symlink loop"]),
    ("tele_texture_missing", "input files", _remove("face_texture.png"), 2,
     ["face_texture.png", "texture is missing", "without --no-texture"]),
    ("tele_texture_is_directory", "input files", _dir("face_texture.png"), 2, ["face_texture.png", "is a directory"]),
    # --- params.json fields (wrong types and values)
    ("tele_params_array", "params", _write("params.json", "[1, 2]"), 2, ["params.json", "object", "array"]),
    ("tele_template_missing", "params", _edit("params.json", lambda d: d.pop("template") and None), 2,
     ["params.json", "'template'", "nothing (missing)"]),
    ("tele_template_number", "params", _edit("params.json", _set(["template"], 3)), 2, ["params.json", "'template'", "3"]),
    ("tele_cft_missing", "params", _edit("params.json", lambda d: d.pop("camera_from_template") and None), 2,
     ["params.json", "camera_from_template", "missing"]),
    ("tele_cft_array", "params", _edit("params.json", _set(["camera_from_template"], [1, 2, 3])), 2,
     ["params.json", "camera_from_template", "array"]),
    ("tele_R_strings", "params", _cft("R", [["1", 0, 0], [0, 1, 0], [0, 0, 1]]), 2,
     ["params.json", "camera_from_template.R", "numbers"]),
    ("tele_R_not_rotation", "params", _cft("R", [[2, 0, 0], [0, 1, 0], [0, 0, 1]]), 2,
     ["params.json", "camera_from_template.R", "not a rotation"]),
    ("tele_R_wrong_shape", "params", _cft("R", [[1, 0], [0, 1]]), 2, ["params.json", "camera_from_template.R", "shape"]),
    ("tele_t_null", "params", _cft("t", None), 2, ["params.json", "camera_from_template.t", "null"]),
    ("tele_t_nan", "params", lambda r: (r / "params.json").write_text(
        (r / "params.json").read_text().replace("600.0", "NaN")), 2, ["params.json", "camera_from_template.t", "NaN"]),
    ("tele_scale_string", "params", _cft("scale", "1"), 2, ["params.json", "camera_from_template.scale", "'1'"]),
    ("tele_scale_negative", "params", _cft("scale", -1.0), 2, ["params.json", "camera_from_template.scale", "positive"]),
    # --- meshes and images
    ("tele_face_junk", "meshes", _write("face.ply", "hello\n"), 2, ["face.ply", "not a triangle mesh"]),
    ("tele_face_wrong_template", "meshes", _write("face.ply", "ply\nformat ascii 1.0\nelement vertex 3\n"
                                                  "property float x\nproperty float y\nproperty float z\n"
                                                  "element face 1\nproperty list uchar int vertex_indices\n"
                                                  "end_header\n0 0 0\n1 0 0\n0 1 0\n3 0 1 2\n"), 2,
     ["face.ply", "expected 468 vertices of the 'full' template", "'template' is 'full'"]),
    ("tele_face_obj_nan", "meshes", _then(_remove("face.ply"), lambda r: (r / "face.obj").write_text("v 0 0 0\nv 1 0 nan\nv 0 1 0\nf 1 2 3\n")),
     2, ["face.obj", "NaN"]),
    ("tele_texture_empty", "images", _write("face_texture.png", b""), 2, ["face_texture.png", "not a readable image"]),
    ("tele_texture_text", "images", _write("face_texture.png", "not a png"), 2, ["face_texture.png", "not a readable image"]),
    ("tele_texture_16bit", "images", _png("face_texture.png", lambda im: im.astype(np.uint16) * 257), 2,
     ["face_texture.png", "8-bit"]),
    ("tele_texture_8px", "images", _png("face_texture.png", lambda im: im[:8, :8]), 2,
     ["face_texture.png", "8x8 px", "at least 16 px"]),
    ("tele_texture_48mp_header", "images", _patch_png_size("face_texture.png", 8000, 6000), 2,
     ["face_texture.png", "8000x6000", "40 MP"]),
    # --- hostile
    ("tele_params_100000_deep", "hostile", _write("params.json", _deep(100_000)), 2, ["params.json", "nests", "levels"]),
    ("tele_params_2mb", "hostile", _write("params.json", b'{"pad": "' + b"x" * (2 << 20) + b'"}'), 2,
     ["params.json", "bytes", "at most"]),
    ("tele_template_html", "hostile", _edit("params.json", _set(["template"], HTML)), 2, ["params.json", "'template'"]),
    ("tele_template_path", "hostile", _edit("params.json", _set(["template"], "../../etc/passwd")), 2,
     ["params.json", "'template'", "passwd"]),
    ("tele_params_fifo", "hostile", lambda r: ((r / "params.json").unlink(), os.mkfifo(r / "params.json")), 2,
     ["params.json", "not a regular file"]),
    ("tele_texture_html", "hostile", _write("face_texture.png", "<html>" + HTML + "</html>"), 2,
     ["face_texture.png", "not a readable image"]),
]


def make_tele_case(root: Path, base: Path, name: str) -> Path:
    """Write telepresence case ``name`` as ROOT/NAME (a copy of reconstruct folder ``base``, mutated)."""
    mutate = next(c[2] for c in TELE_CASES if c[0] == name)
    r = root / name
    shutil.copytree(base, r)
    mutate(r)
    return r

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

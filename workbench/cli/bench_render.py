"""Time the renderer, the texture bake and the report against OpenCV SIFT, on one thread.

    python pipelines/bench_render.py [CAPTURE_DIR ...] [--out DIR] [--renders 200] [--json OUT.json]

Every figure is a ratio to a reference measured in the same run on the same capture: OpenCV
SIFT detect + describe of both images (default settings, whole images) plus a 2-NN ratio-test
match (Lowe, 0.8), the best of 3 (machines of one kind differ several-fold in speed; the
ratio does not). Per capture (default: the four subjects of the shared stereo dev set, else
the bundled sample):

- ``core``    : timings.json ``total`` of a reconstruct without texture or report (the method);
- ``texture`` : timings.json ``texture`` (the bake; writing face.obj / face_texture.png is
                ``texture_files``), with
                the bake alone (median of 5 bakes of the same reconstruction) and the texture's
                PNG encoding beside it;
- ``report``  : wall time of a reconstruct with texture and report minus one without the report
                (all figures and the HTML), with the share spent encoding PNGs in
                ``io.write_image_rgb`` beside it (timed by wrapping it for this measurement).

Then the renderer alone: a textured and an untextured front view of the template at 640x480
and 1280x960 (median of 5), and ``--renders`` renders alternating idle gaps (sleep) and busy
gaps (numpy work) of 0.2 s between them, counting stalls (a render over 10x the median or 2 s).

Everything runs on one compute thread: OMP/BLAS variables are set before numpy loads, OpenCV
gets ``setNumThreads(1)`` and Open3D follows ``OMP_NUM_THREADS`` (``workbench.surface.closest``).
"""
from __future__ import annotations

from workbench.cli._paths import REPO

import os

from workbench import THREAD_ENV_VARS

for _var in THREAD_ENV_VARS:   # forced, not defaulted: the figures are one-thread figures
    os.environ[_var] = "1"

import argparse
import json
import statistics
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

from workbench.eval.reference import sift_reference_s

ROOT = REPO

DEV = ROOT.parent / "shared" / "data" / "stereo_dev"
SAMPLE = ROOT / "samples" / "sample_capture" / "capture"


class _PngTimer:
    """Adds up the seconds spent in ``workbench.io.write_image_rgb`` while active."""

    def __enter__(self):
        from workbench import io

        self.seconds, self._io, self._orig = 0.0, io, io.write_image_rgb

        def timed(*a, **k):
            t0 = time.perf_counter()
            try:
                return self._orig(*a, **k)
            finally:
                self.seconds += time.perf_counter() - t0

        io.write_image_rgb = timed
        return self

    def __exit__(self, *exc):
        self._io.write_image_rgb = self._orig


def bench_capture(capture_dir: Path, out: Path, bake_repeats: int = 5) -> dict:
    from workbench import io
    from workbench.texture import texturing
    from workbench.pipeline import build_config, reconstruct, reconstruct_folder

    capture = io.read_capture(capture_dir)
    sift = sift_reference_s(capture)
    bare, full = out / "bare", out / "report"
    t0 = time.perf_counter()
    reconstruct_folder(capture_dir, bare, report=False)
    t_bare = time.perf_counter() - t0
    with _PngTimer() as png_bare:
        reconstruct_folder(capture_dir, out / "bare_again", report=False)
    with _PngTimer() as png_full:
        t0 = time.perf_counter()
        reconstruct_folder(capture_dir, full, report=True)
        t_full = time.perf_counter() - t0
    timings = json.loads((bare / "timings.json").read_text())
    # the bake alone, and the PNG encoding of its texture, on the same reconstruction
    rec = reconstruct(capture, build_config("relaxation", "fine", "full"))
    views = [texturing.left_view(capture, rec.sparse.skin_left.mask)] + (
        [texturing.right_view(capture, mask=rec.sparse.skin_right.mask)]
        if capture.calib.R_right_from_left is not None else [])
    bakes = []
    for _ in range(bake_repeats):         # one bake is short: a single timing is mostly noise
        t0 = time.perf_counter()
        tm = texturing.texture_mesh(rec.vertices_cam_mm, rec.template.faces, views, rec.template)
        bakes.append(time.perf_counter() - t0)
    t_bake = statistics.median(bakes)
    t0 = time.perf_counter()
    io.write_image_rgb(out / "texture_probe.png", tm.texture_rgb)
    t_png = time.perf_counter() - t0
    sift = min(sift, sift_reference_s(capture))
    row = {"capture": capture_dir.parent.name if capture_dir.name == "capture" else capture_dir.name,
           "sift_s": sift, "core_s": timings["total"], "texture_s": timings.get("texture", float("nan")),
           "bake_s": t_bake, "texture_png_s": t_png, "texture_size_px": int(tm.texture_rgb.shape[0]),
           "report_s": t_full - t_bare, "report_png_s": png_full.seconds - png_bare.seconds, "bare_run_s": t_bare}
    row["report_without_png_s"] = row["report_s"] - row["report_png_s"]
    for k in ("core", "texture", "bake", "texture_png", "report", "report_png", "report_without_png"):
        row[f"{k}_x_sift"] = row[f"{k}_s"] / sift
    return row


def bench_renders(n_renders: int, gap_s: float = 0.2) -> dict:
    from workbench.render import rendering
    from workbench.template import load_template

    t = load_template("full")
    rng = np.random.default_rng(0)
    tex = np.clip(rng.normal(150, 40, (512, 512, 3)), 0, 255).astype(np.uint8)
    out = {}
    for w, h in ((640, 480), (1280, 960)):
        for name, kw in (("untextured", {}), ("textured", dict(uvs=t.uvs, texture=tex))):
            ts = []
            for _ in range(5):
                t0 = time.perf_counter()
                rendering.render_mesh(t.vertices_mm, t.faces, width=w, height=h, **kw)
                ts.append(time.perf_counter() - t0)
            out[f"render_{w}x{h}_{name}_s"] = statistics.median(ts)
    ts, kinds = [], []
    for i in range(n_renders):
        if i % 2:
            time.sleep(gap_s)
            kinds.append("idle")
        else:
            t_end = time.perf_counter() + gap_s
            a = rng.random((300, 300))
            while time.perf_counter() < t_end:
                a = np.linalg.qr(a)[0]
            kinds.append("busy")
        t0 = time.perf_counter()
        rendering.render_mesh(t.vertices_mm, t.faces, uvs=t.uvs, texture=tex, view=("front", "left30", "profile")[i % 3])
        ts.append(time.perf_counter() - t0)
    med = statistics.median(ts)
    limit = max(10 * med, 2.0)
    out.update(gap_renders=n_renders, gap_s=gap_s, gap_render_median_s=med, gap_render_max_s=max(ts),
               stalls=int(sum(x > limit for x in ts)), stall_limit_s=limit,
               idle_gap_max_s=max(x for x, k in zip(ts, kinds) if k == "idle"),
               busy_gap_max_s=max(x for x, k in zip(ts, kinds) if k == "busy"))
    return out


def main(argv=None) -> int:
    import cv2

    cv2.setNumThreads(1)
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("captures", type=Path, nargs="*", help="capture folders (default: the dev set's four, else the sample)")
    ap.add_argument("--out", type=Path, default=None, help="working folder for the runs (default: a temporary one)")
    ap.add_argument("--renders", type=int, default=200, help="renders with idle / busy gaps (default: %(default)s)")
    ap.add_argument("--json", type=Path, default=None, help="also write the numbers here")
    args = ap.parse_args(argv)
    captures = args.captures or (sorted(DEV.glob("subject_*/capture")) if DEV.is_dir() else [SAMPLE])
    with tempfile.TemporaryDirectory() as tmp:
        out = args.out or Path(tmp)
        # one untimed run first: imports, template loading and caches would count against capture 1
        from workbench.pipeline import reconstruct_folder

        reconstruct_folder(captures[0], out / "warm_up")
        rows = []
        for c in captures:
            row = bench_capture(c, out / (c.parent.name if c.name == "capture" else c.name))
            rows.append(row)
            print(f"{row['capture']}: SIFT {row['sift_s']:.3f} s | core {row['core_x_sift']:.2f}x | texture "
                  f"{row['texture_x_sift']:.2f}x (bake {row['bake_x_sift']:.2f}x at {row['texture_size_px']} px, "
                  f"PNG {row['texture_png_x_sift']:.2f}x) | report {row['report_x_sift']:.2f}x "
                  f"(PNG encoding {row['report_png_x_sift']:.2f}x)", flush=True)
    summary = {k: statistics.median(r[k] for r in rows) for k in rows[0] if k != "capture"}
    print("median over captures: " + ", ".join(f"{k} {summary[k]:.2f}" for k in
                                              ("core_x_sift", "texture_x_sift", "bake_x_sift", "texture_png_x_sift",
                                               "report_x_sift", "report_png_x_sift", "report_without_png_x_sift")))
    renders = bench_renders(args.renders) if args.renders > 0 else {}
    for k, v in renders.items():
        print(f"{k}: {v:.3f}" if isinstance(v, float) else f"{k}: {v}")
    if args.json:
        from workbench import io

        io.write_json(args.json, {"captures": rows, "median": summary, "renders": renders,
                                  "threads": 1, "reference": "OpenCV SIFT detect+describe both images + 2-NN ratio match"})
    return 0


if __name__ == "__main__":
    sys.exit(main())

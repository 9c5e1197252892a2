"""Speed of the reconstruction, the bake, the report and the renderer, as ratios to one-thread
OpenCV SIFT of the same capture measured in the same run (``pipelines/bench_render.py`` prints
them; the module docstring there says what each figure is). :func:`cold_runs` times fresh
processes against the warm figures: a user's single run.
"""
from __future__ import annotations

import json
import os
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

from workbench.eval.reference import sift_reference_s


class PngTimer:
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
    with PngTimer() as png_bare:
        reconstruct_folder(capture_dir, out / "bare_again", report=False)
    with PngTimer() as png_full:
        t0 = time.perf_counter()
        reconstruct_folder(capture_dir, full, report=True)
        t_full = time.perf_counter() - t0
    # warm figures: medians over the three runs above (the report comes after the texture), as
    # cold_runs takes medians over its fresh processes, so one slow run moves neither
    runs = [json.loads((d / "timings.json").read_text()) for d in (bare, out / "bare_again", full)]
    core_s = statistics.median(t["total"] for t in runs)          # the method, before texture and report
    texture_s = statistics.median(t.get("texture", float("nan")) for t in runs)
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
           "sift_s": sift, "core_s": core_s, "texture_s": texture_s,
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





def cold_runs(capture_dir: Path, out: Path, repeats: int = 3) -> dict:
    """``timings.json`` ``total`` and ``texture`` of ``pipelines/reconstruct.py --no-report`` in
    fresh processes (one thread): the first with an empty derived-data cache (a machine's first
    run), then ``repeats`` with the cache it left (a user's later runs), each followed by the same
    reconstruct in this (warm) process, so that the fresh / warm ratio compares runs taken minutes
    apart on a machine whose speed drifts by tens of per cent, not one run against another taken
    later. Seconds; medians of the cached and of the warm runs."""
    from workbench import THREAD_ENV_VARS
    from workbench.pipeline import reconstruct_folder

    repo = Path(__file__).resolve().parents[2]
    env = {**os.environ, **{v: "1" for v in THREAD_ENV_VARS}}
    runs, warm = [], []

    def timed(folder):
        t = json.loads((folder / "timings.json").read_text())
        return t["total"], t.get("texture", float("nan"))

    with tempfile.TemporaryDirectory() as cache:
        env["WORKBENCH_CACHE_DIR"] = cache
        for i in range(1 + repeats):
            dst = out / f"cold_{i}"
            subprocess.run([sys.executable, str(repo / "pipelines" / "reconstruct.py"), str(capture_dir), "--out",
                            str(dst), "--no-report"], check=True, env=env, capture_output=True)
            runs.append(timed(dst))
            if i:
                reconstruct_folder(capture_dir, out / f"warm_{i}", report=False)
                warm.append(timed(out / f"warm_{i}"))
    return {"first_total_s": runs[0][0], "first_texture_s": runs[0][1],
            "fresh_total_s": statistics.median(r[0] for r in runs[1:]),
            "fresh_texture_s": statistics.median(r[1] for r in runs[1:]), "fresh_runs": repeats,
            "warm_total_s": statistics.median(r[0] for r in warm),
            "warm_texture_s": statistics.median(r[1] for r in warm)}

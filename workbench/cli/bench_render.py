"""Time the renderer, the texture bake and the report against OpenCV SIFT, on one thread.

    python pipelines/bench_render.py [CAPTURE_DIR ...] [--out DIR] [--renders 200] [--cold 3] [--json OUT.json]

Every figure is a ratio to a reference measured in the same run on the same capture: OpenCV
SIFT detect + describe of both images (default settings, whole images) plus a 2-NN ratio-test
match (Lowe, 0.8), the best of 3 (machines of one kind differ several-fold in speed; the
ratio does not). Per capture (default: the four subjects of the shared stereo dev set, else
the bundled sample):

- ``core``    : timings.json ``total`` (the method, before texture and report), median of the
                capture's three reconstructs in the bench process;
- ``texture`` : timings.json ``texture`` (the bake; writing face.obj / face_texture.png is
                ``texture_files``), median of the same three, with
                the bake alone (median of 5 bakes of the same reconstruction) and the texture's
                PNG encoding beside it;
- ``report``  : wall time of a reconstruct with texture and report minus one without the report
                (all figures and the HTML), with the share spent encoding PNGs in
                ``io.write_image_rgb`` beside it (timed by wrapping it for this measurement).

With ``--cold N`` (default 3) each capture is also reconstructed in fresh processes
(``eval.speed.cold_runs``): the first with an empty derived-data cache (``workbench.cache``), then
N with the cache it left, each followed by the same reconstruct in the warm bench process; the
ratio fresh / warm is of those interleaved runs' medians (the machine's speed drifts between
runs taken minutes apart).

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
import statistics
import sys
import tempfile
from pathlib import Path

from workbench.eval.speed import bench_capture, bench_renders, cold_runs

ROOT = REPO

DEV = ROOT.parent / "shared" / "data" / "stereo_dev"
SAMPLE = ROOT / "samples" / "sample_capture" / "capture"


def main(argv=None) -> int:
    import cv2

    cv2.setNumThreads(1)
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("captures", type=Path, nargs="*", help="capture folders (default: the dev set's four, else the sample)")
    ap.add_argument("--out", type=Path, default=None, help="working folder for the runs (default: a temporary one)")
    ap.add_argument("--renders", type=int, default=200, help="renders with idle / busy gaps (default: %(default)s)")
    ap.add_argument("--json", type=Path, default=None, help="also write the numbers here")
    ap.add_argument("--cold", type=int, default=3, metavar="N",
                    help="also run reconstruct in N + 1 fresh processes per capture (the first with an empty "
                         "derived-data cache) against the warm figures; 0 = off (default: %(default)s)")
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
            if args.cold > 0:
                cold = cold_runs(c, out / (row["capture"] + "_cold"), args.cold)
                row.update(cold)
                for k in ("first_total", "first_texture", "fresh_total", "fresh_texture"):
                    row[f"{k}_x_sift"] = row[f"{k}_s"] / row["sift_s"]
                print(f"    fresh processes: core {row['fresh_total_x_sift']:.2f}x, texture "
                      f"{row['fresh_texture_x_sift']:.2f}x (warm {row['core_x_sift']:.2f}x, {row['texture_x_sift']:.2f}x; "
                      f"fresh / warm, interleaved {row['fresh_total_s'] / row['warm_total_s']:.2f}, "
                      f"{row['fresh_texture_s'] / row['warm_texture_s']:.2f}); the machine's first run (empty cache): "
                      f"core {row['first_total_x_sift']:.2f}x, texture {row['first_texture_x_sift']:.2f}x", flush=True)
    summary = {k: statistics.median(r[k] for r in rows) for k in rows[0] if k != "capture"}
    if args.cold > 0:
        print(f"median fresh / warm (interleaved): core "
              f"{statistics.median(r['fresh_total_s'] / r['warm_total_s'] for r in rows):.2f}, "
              f"texture {statistics.median(r['fresh_texture_s'] / r['warm_texture_s'] for r in rows):.2f}")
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

"""Measure the front end on hard captures and across resolutions (capture-robustness figures).

    python pipelines/measure_robustness.py [DATASET_DIR ...] [--sweep SUBJECT_DIR] [--scales 0.5,0.75,1,2,4,6]
        [--json OUT.json]

Per subject (capture/ + gt/) of each dataset: its conditions (gt/meta.json ``hard_conditions``),
verified matches, fill points (workbench/stereo/fill.py), the fraction of matches within 1.5 px
of the true correspondence, scan-to-mesh error after rigid alignment (median / p90) and as-is
on metric rigs, the scale error of general
rigs (mm per stereo unit against the true baseline), and the method core time as a multiple of
OpenCV SIFT detect+describe of both images plus a 2-NN ratio-test match of the same pair,
timed in the same run on one thread.

The sweep resamples one capture by each factor (images INTER_AREA down / INTER_CUBIC up, K and
clicks with the pixel-centre convention) and reports corners, matches, error and core time, as
a multiple of the native run's core time and of SIFT on the native pair. The measurement is
:mod:`workbench.eval.robustness`.
"""
from __future__ import annotations

from workbench.cli._paths import REPO

import argparse
import json
import sys
from pathlib import Path

import numpy as np

from workbench import io
from workbench.eval.reference import sift_reference_s
from workbench.eval.robustness import resample_capture, run_one

DEFAULT_DATASETS = [REPO.parent / "shared" / "data" / d for d in ("stereo_dev", "stereo_hard_dev")]


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("datasets", type=Path, nargs="*", default=DEFAULT_DATASETS)
    ap.add_argument("--sweep", type=Path, help="subject folder to resample (default: the first subject)")
    ap.add_argument("--scales", default="0.5,0.75,1,2,4,6", help="resolution factors (default: %(default)s)")
    ap.add_argument("--no-sweep", action="store_true")
    ap.add_argument("--json", type=Path)
    args = ap.parse_args(argv)
    import cv2

    from workbench.eval.evaluation import read_ground_truth
    from workbench.pipeline import build_config

    cv2.setNumThreads(1)
    config = build_config()
    results = {"datasets": {}, "sweep": []}
    for ds in args.datasets:
        subjects = sorted(p for p in ds.iterdir() if (p / "capture").is_dir() and (p / "gt").is_dir())
        rows = []
        print(f"\n{ds.name}")
        print(f"{'subject':11s} {'rig':8s} {'conditions':58s} {'pts':>4s} {'fill':>4s} {'<1.5px':>6s} {'rigid med':>9s} "
              f"{'p90':>5s} {'as-is':>5s} {'scale err':>9s} {'core xSIFT':>10s}")
        for subject in subjects:
            meta = json.loads((subject / "gt" / "meta.json").read_text())
            cond = ",".join(meta.get("hard_conditions", [])) or "clean"
            cap = io.read_capture(subject / "capture")
            gt = read_ground_truth(subject)
            r = run_one(subject, cap, gt, config)
            r.update(subject=subject.name, rig=cap.calib.rig, conditions=cond, sift_s=sift_reference_s(cap))
            rows.append(r)
            if "error" in r:
                print(f"{subject.name:11s} {cap.calib.rig:8s} {cond:58s} FAILED {r['error']}")
                continue
            se = f"{100 * r['scale_error']:+8.1f}%" if "scale_error" in r else f"{'metric':>9s}"
            asis = f"{r['as_is']['median']:5.2f}" if r["metric"] else "  -  "
            print(f"{subject.name:11s} {cap.calib.rig:8s} {cond:58s} {r['points']:4d} {r['fill']:4d} "
                  f"{100 * r.get('frac_within_1p5px', float('nan')):5.1f}% {r['rigid']['median']:9.2f} "
                  f"{r['rigid']['p90']:5.2f} {asis} {se} {r['core_s'] / r['sift_s']:10.2f}")
        ok = [r for r in rows if "error" not in r]
        if ok:
            gen = [abs(r["scale_error"]) for r in ok if "scale_error" in r]
            print(f"median: rigid {np.median([r['rigid']['median'] for r in ok]):.2f} mm, p90 "
                  f"{np.median([r['rigid']['p90'] for r in ok]):.2f} mm; as-is (metric) "
                  f"{np.median([r['as_is']['median'] for r in ok if r['metric']] or [np.nan]):.2f} mm; "
                  f"|scale error| {100 * np.median(gen) if gen else float('nan'):.1f} %; core "
                  f"{np.median([r['core_s'] / r['sift_s'] for r in ok]):.2f} x SIFT; failed {len(rows) - len(ok)}")
        results["datasets"][ds.name] = rows
    if not args.no_sweep:
        subject = args.sweep or sorted(p for p in args.datasets[0].iterdir() if (p / "capture").is_dir())[0]
        base = io.read_capture(subject / "capture")
        gt = read_ground_truth(subject)
        sift = sift_reference_s(base)
        print(f"\nresolution sweep of {subject.parent.name}/{subject.name} (SIFT on the native pair {sift * 1e3:.0f} ms)")
        print(f"{'factor':>6s} {'size':>10s} {'corners L/R':>12s} {'pts':>5s} {'rigid med':>9s} {'p90':>5s} "
              f"{'core/native':>11s} {'core xSIFT':>10s}")
        native = None
        for f in [float(x) for x in args.scales.split(",")]:
            cap = resample_capture(base, f)
            r = run_one(subject, cap, gt, config, pixel_metrics=(f == 1))
            r["factor"] = f
            results["sweep"].append(r)
            if "error" in r:
                print(f"{f:6.2f} FAILED {r['error']}")
                continue
            if f == 1:
                native = r["core_s"]
            w, h = cap.calib.image_size_px
            rel = r["core_s"] / native if native else float("nan")
            print(f"{f:6.2f} {w:>4d}x{h:<5d} {r['corners']['left']:>5d}/{r['corners']['right']:<6d} {r['points']:5d} "
                  f"{r['rigid']['median']:9.2f} {r['rigid']['p90']:5.2f} {rel:11.2f} {r['core_s'] / sift:10.2f}")
    if args.json:
        io.write_json(args.json, results)
    return 0


if __name__ == "__main__":
    sys.exit(main())

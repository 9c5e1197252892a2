"""Measure the fitted face against ground truth (NoW-style scan-to-mesh error), per capture.

    python pipelines/measure_fit.py [DATASET_DIR] [--configs none:full,joint:full,...] [--matcher svd]
        [--json OUT.json]

For every subject folder (capture/ + gt/) and every fit:template configuration, runs the
reconstruct chain (no texture) and prints median / mean / p90 scan-to-mesh error in mm, as-is in
the camera frame (parallel rigs) and after rigid and similarity alignment, plus the landmark error.
"""
from __future__ import annotations

from workbench.cli._paths import REPO

import argparse
import sys
import time
from pathlib import Path

import numpy as np


from workbench import io
from workbench.eval.scan_eval import read_gt_five_points, scan_to_mesh
from workbench.types import StageError

DEFAULT_DATASET = REPO.parent / "shared" / "data" / "stereo_dev"
DEFAULT_CONFIGS = "none:full,paper:full,joint:full,fine:full,none:paper,paper:paper,joint:paper,fine:paper"


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("dataset", type=Path, nargs="?", default=DEFAULT_DATASET, help="dataset folder (default: %(default)s)")
    ap.add_argument("--configs", default=DEFAULT_CONFIGS, help="comma list of fit:template (default: %(default)s)")
    ap.add_argument("--matcher", default="relaxation", help="matcher (default: %(default)s)")
    ap.add_argument("--json", type=Path, help="also write all numbers here")
    ap.add_argument("--set", default="", help="FitConfig overrides, e.g. tikhonov=0,landmark_weight=1")
    args = ap.parse_args(argv)
    from workbench.eval.evaluation import read_ground_truth
    from workbench.pipeline import build_config, reconstruct

    overrides = {}
    for kv in filter(None, args.set.split(",")):
        k, v = kv.split("=")
        kind = type(getattr(__import__("workbench.fit.deformation", fromlist=["FitConfig"]).FitConfig(), k))
        overrides[k] = v.lower() in ("1", "true", "yes") if kind is bool else kind(v)
    subjects = sorted(p for p in args.dataset.iterdir() if (p / "capture").is_dir() and (p / "gt").is_dir())
    if not subjects:
        print(f"{args.dataset}: no subject folders with capture/ and gt/", file=sys.stderr)
        return 1
    rows = []
    for cfg in args.configs.split(","):
        fit, template = cfg.split(":")
        for subject in subjects:
            gt = read_ground_truth(subject)
            tip = read_gt_five_points(subject)["nose_tip"]
            capture = io.read_capture(subject / "capture")
            t0 = time.perf_counter()
            try:
                rec = reconstruct(capture, build_config(args.matcher, fit, template, **overrides))
            except StageError as exc:
                rows.append({"subject": subject.name, "fit": fit, "template": template, "error": str(exc)})
                continue
            sec = time.perf_counter() - t0
            five = read_gt_five_points(subject)
            gt_lm = np.array([five[k] for k in io.KEY_POINT_NAMES])
            pred_lm = rec.vertices_cam_mm[[rec.template.key_points[k] for k in io.KEY_POINT_NAMES]]
            e = scan_to_mesh(gt.mesh_vertices_mm, tip, rec.vertices_cam_mm, rec.template.faces,
                             landmark_pairs=(gt_lm, pred_lm))
            lm_err = np.linalg.norm(gt_lm - pred_lm, axis=1)
            rows.append({"subject": subject.name, "rig": gt.rig, "fit": fit, "template": template, "seconds": sec,
                         "scale": rec.fit.cam_from_template.scale, "landmark_err_mm": float(lm_err.mean()),
                         "points": int(len(rec.points_cam_mm)),
                         "matched": int(len(rec.fit.correspondence.vertex_indices)), **e})
    hdr = f"{'config':13s} {'subject':11s} {'rig':8s} {'pts':>4s} {'match':>5s} {'scale':>6s} " \
          f"{'as-is med':>9s} {'rigid med':>9s} {'mean':>6s} {'p90':>6s} {'sim med':>7s} {'p90':>6s} {'lm':>5s} {'s':>5s}"
    print(hdr)
    for r in rows:
        name = f"{r['fit']}:{r['template']}"
        if "error" in r:
            print(f"{name:13s} {r['subject']:11s} FAILED {r['error']}")
            continue
        print(f"{name:13s} {r['subject']:11s} {r['rig']:8s} {r['points']:4d} {r['matched']:5d} {r['scale']:6.3f} "
              f"{r['as_is']['median']:9.2f} {r['rigid']['median']:9.2f} {r['rigid']['mean']:6.2f} {r['rigid']['p90']:6.2f} "
              f"{r['similarity']['median']:7.2f} {r['similarity']['p90']:6.2f} {r['landmark_err_mm']:5.2f} {r['seconds']:5.2f}")
    print("\nmedian over captures:")
    for cfg in args.configs.split(","):
        fit, template = cfg.split(":")
        ok = [r for r in rows if r["fit"] == fit and r["template"] == template and "error" not in r]
        if not ok:
            continue
        med = lambda key, stat: float(np.median([r[key][stat] for r in ok]))  # noqa: E731
        par = [r for r in ok if r["rig"] == "parallel"]
        asis = float(np.median([r["as_is"]["median"] for r in par])) if par else float("nan")
        print(f"  {cfg:13s} rigid median {med('rigid', 'median'):.2f} p90 {med('rigid', 'p90'):.2f} | "
              f"similarity median {med('similarity', 'median'):.2f} p90 {med('similarity', 'p90'):.2f} | "
              f"as-is (parallel) median {asis:.2f} | s/capture {np.median([r['seconds'] for r in ok]):.2f} "
              f"| failed {sum(1 for r in rows if r['fit'] == fit and r['template'] == template and 'error' in r)}")
    if args.json:
        io.write_json(args.json, rows)
    return 0


if __name__ == "__main__":
    sys.exit(main())

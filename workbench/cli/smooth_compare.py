"""Compare mesh smoothing methods on one mesh: quality, distance to the input and to ground truth.

Usage::

    python pipelines/smooth_compare.py MESH --out OUT_DIR [--methods loop,ls3loop,butterfly,taubin]
        [--iterations K] [--gt GT_MESH_PLY]

MESH is a PLY or OBJ triangle mesh (mm; ``workbench.meshio.read_mesh``). The comparison is
``workbench.surface.comparison``, the figures and page ``workbench.report.smoothing``.
Subdivision methods (loop, ls3loop, butterfly) run
``smoothing.subdivide`` K times (K in 1..3) carrying the UVs (template UVs for template-
connectivity meshes, the OBJ's ``vt`` otherwise); fairing methods (taubin, hclaplacian) run
``smoothing.fair`` with 10 K steps. With ``--gt`` the scan-to-mesh error of the GT vertices
within 95 mm of the GT nose tip (gt/landmarks.json beside the GT mesh, else the GT vertex
nearest the camera) is measured before and after. Writes into OUT_DIR the figures that
:func:`workbench.report.smoothing.write_smoothing_figures` lists (``shaded.png``,
``wireframe_closeup.png``, ``curvature.png``, ``distance.png``, ``hist_aspect.png``,
``hist_dihedral.png``), ``quality.json`` and ``report.html`` (tables with units in the headers).

Inputs are named relative to OUT_DIR in the outputs, never by an absolute path.
"""
from __future__ import annotations

import argparse
import logging
import sys
import time
from pathlib import Path

log = logging.getLogger("workbench")
RESULT_FILES = ("quality.json", "shaded.png", "wireframe_closeup.png", "curvature.png", "distance.png",
                "hist_aspect.png", "hist_dihedral.png", "report.html")


def run(mesh_path: Path, out: Path, methods, iterations: int, gt_path: Path | None) -> dict:
    """Compare ``methods`` on the mesh and write OUT's files (only once all succeeded); returns quality.json's content."""
    from workbench import io
    from workbench import meshio
    from workbench.eval.scan_eval import NOW_RADIUS_MM, read_gt_scan
    from workbench.report.smoothing import smoothing_report, write_smoothing_figures
    from workbench.surface import comparison, quality

    t0 = time.perf_counter()
    v, f, uvs = meshio.read_mesh(mesh_path)
    if uvs is None:
        uvs = comparison.template_uvs(v, f)
    frame = comparison.guess_frame(v)
    gt = read_gt_scan(gt_path, NOW_RADIUS_MM) if gt_path else None
    results = {"mesh": io.display_path(mesh_path, out), "iterations": iterations, "frame": frame, "methods": {},
               "uvs": "carried" if uvs is not None else "none (mesh has no UVs)"}
    timings = {"read": time.perf_counter() - t0}
    cmp = comparison.compare_smoothing(v, f, methods, iterations, uvs, None if gt is None else gt[0])
    if gt is not None:
        results["gt"] = {"mesh": io.display_path(gt_path, out), "radius_mm": NOW_RADIUS_MM, "points": len(gt[0]),
                         "nose_tip_source": gt[2], "before": cmp.gt_before}
    results["methods"] = cmp.methods
    timings.update(cmp.timings_s)
    with io.staged_output(out, (*RESULT_FILES, "error.json")) as tmp:
        t1 = time.perf_counter()
        figures = write_smoothing_figures(tmp, cmp.meshes, frame)
        timings["figures"] = time.perf_counter() - t1
        results["timings_s"] = timings
        results["quality_input"] = quality.mesh_quality(v, f)
        io.write_json(tmp / "quality.json", results)
        smoothing_report(f"Smoothing comparison: {Path(mesh_path).name}", results, figures).write(tmp)
    return results


def main(argv=None) -> int:
    from workbench.surface import smoothing

    valid = list(smoothing.METHODS) + list(smoothing.FAIRING_METHODS)
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("mesh", type=Path, help="PLY or OBJ triangle mesh, mm")
    ap.add_argument("--out", type=Path, required=True, help="output folder")
    ap.add_argument("--methods", default="loop,ls3loop,butterfly,taubin",
                    help=f"comma-separated, from {','.join(valid)} (default: %(default)s)")
    ap.add_argument("--iterations", type=int, default=1, help="subdivision iterations 1..3 (default: %(default)s)")
    ap.add_argument("--gt", type=Path, default=None, help="ground-truth mesh PLY (mm, same frame)")
    args = ap.parse_args(argv)
    logging.basicConfig(level=logging.INFO, format="%(levelname)s %(name)s: %(message)s")
    methods = [m.strip() for m in args.methods.split(",") if m.strip()]
    bad = [m for m in methods if m not in valid]
    if bad or not methods:
        log.error("unknown method(s) %s; valid methods: %s", bad, ", ".join(valid))
        return 2
    try:
        res = run(args.mesh, args.out, methods, args.iterations, args.gt)
    except Exception as exc:  # noqa: BLE001 - every failure ends as error.json and one line
        from workbench.cli._errors import fail

        return fail("smooth_compare", exc, args.out, RESULT_FILES)
    log.info("wrote %s (%s)", args.out / "quality.json", ", ".join(res["methods"]))
    return 0


if __name__ == "__main__":
    sys.exit(main())

"""Run the benchmark over a dataset into a folder: each subject's reconstruct files and
metrics.json as it completes, summary.json after every subject, and report.html at the end.

    OUT_DIR/subjects/<name>/  face.ply, sparse.ply, params.json, timings.json, face.obj/.mtl/
                              _texture.png (the reconstruct files: workbench.pipeline.ReconstructionFiles)
                              and metrics.json (or error.json + metrics.json)
    OUT_DIR/summary.json      medians over subjects; rewritten after every subject, with
                              "status": "running" until the run is "complete" (or "interrupted")
    OUT_DIR/report.html       with its PNG figures in OUT_DIR/figures/

The per-subject job, its scheduling and the aggregation are :mod:`workbench.eval.benchmark`.
"""
from __future__ import annotations

import sys
import time
from datetime import datetime, timezone
from pathlib import Path

from workbench import io
from workbench.eval.benchmark import (
    VARIANTS, BenchmarkConfig, SubjectResult, bar_chart_png, iter_results, list_subjects, summarize)

SUBJECT_FILES = ("face.ply", "sparse.ply", "params.json", "timings.json", "face.obj", "face.mtl",
                 "face_texture.png", "metrics.json", "error.json")


def write_subject(subject_out: Path, result: SubjectResult) -> None:
    """The subject's reconstruct files and metrics.json, replacing an earlier run's."""
    with io.staged_output(subject_out, SUBJECT_FILES) as tmp:
        if result.outputs is not None:
            result.outputs.write(tmp)
        if result.record.get("status") != "ok":
            io.write_json(tmp / "error.json", {k: result.record[k] for k in ("stage", "error", "file", "field")
                                               if result.record.get(k) is not None})
    io.write_json(subject_out / "metrics.json", result.record)  # last: its presence marks the subject done


def run_benchmark(dataset_dir: Path, out_dir: Path, config: BenchmarkConfig = BenchmarkConfig(), workers: int = 1,
                  scheduler: str | None = None, report: bool = True, progress=None) -> dict:
    """Run the benchmark; returns the summary (also written to ``out_dir/summary.json``).

    ``progress``: None, or an object told ``start(n_subjects)`` and ``step(name, ok)`` as
    subjects complete. Raises ValueError when the dataset has no subject folders (nothing is
    written then) and ImportError when ``scheduler`` is given without dask.distributed.
    """
    subjects = list_subjects(dataset_dir)
    out_dir = Path(out_dir)
    (out_dir / "subjects").mkdir(parents=True, exist_ok=True)
    execution = {"workers": None if scheduler else int(workers), "scheduler": scheduler,
                 "started_utc": datetime.now(timezone.utc).isoformat(timespec="seconds"),
                 "python": sys.version.split()[0]}
    records, results = [], []
    if progress is not None:
        progress.start(len(subjects))
    t0 = time.perf_counter()

    def write_summary(status: str) -> dict:
        s = summarize(records, str(dataset_dir), config, n_subjects=len(subjects))
        s["status"] = status
        s["execution"] = {**execution, "wall_time_s": time.perf_counter() - t0}
        io.write_json(out_dir / "summary.json", s)
        return s

    write_summary("running")
    try:
        for result in iter_results(subjects, config, workers=workers, scheduler=scheduler):
            write_subject(out_dir / "subjects" / result.name, result)
            records.append(result.record)
            results.append(result)
            if progress is not None:
                progress.step(result.name, result.record.get("status") == "ok")
            write_summary("running")
    except KeyboardInterrupt:
        write_summary("interrupted")
        raise
    summary = write_summary("complete")
    if report:
        write_benchmark_report(out_dir, summary, results)
    return summary


# ----------------------------------------------------------------------------- report


def _fmt_stats(d) -> str:
    if not isinstance(d, dict) or d.get("median") is None:
        return ""
    return f"{d['median']:.2f} / {d['mean']:.2f} / {d['p90']:.2f}"


def _variant_rows(summary: dict) -> list[dict]:
    rows = []
    for name in VARIANTS:
        agg = summary if name == "method" else summary.get("baselines", {}).get(name)
        if agg is None:
            continue
        s2m = agg["scan_to_mesh_mm"]
        rows.append({
            "variant": name, "subjects ok": agg["subjects_ok"],
            "rigid s2m med / mean / p90 mm": _fmt_stats(s2m["rigid"]),
            "as-is (parallel) mm": _fmt_stats(s2m["as_is_parallel"]),
            "similarity mm": _fmt_stats(s2m["similarity"]),
            "matches": agg["matches"]["median"], "precision@1.5px": agg["match_precision_1p5px"]["median"],
            "sparse mm (as-is)": agg["sparse_error_mm"]["median"],
            "sparse mm (similarity)": agg["sparse_error_similarity_mm"]["median"],
            "5-pt mm (as-is)": agg["landmark_error_mm"]["median"],
            "IoU L": agg["skin_iou"]["left"]["median"], "IoU R": agg["skin_iou"]["right"]["median"],
            "reconstruct s": agg["timings_s"].get("reconstruct", {}).get("median"),
        })
    return rows


def _subject_table(record: dict) -> list[dict]:
    cols = {"method": record.get("method", {}), **record.get("baselines", {})}

    def g(m, path):
        for k in path.split("."):
            m = m.get(k) if isinstance(m, dict) else None
        return m

    keys = [("rig", None), ("status", "status"),
            ("skin IoU left", "skin_iou.left"), ("skin IoU right", "skin_iou.right"),
            ("corners left", "corners.left"), ("corners right", "corners.right"),
            ("verified matches", "verified_matches"), ("precision @1.5 px", "match_precision_1p5px"),
            ("median match error px", "median_match_error_px"),
            ("sparse median mm (as-is)", "sparse_error_mm.as_is.median"),
            ("sparse median mm (similarity)", "sparse_error_mm.similarity.median"),
            ("5-point mean mm (as-is)", "landmark_error_mm.as_is.mean"),
            ("5-point mean mm (similarity)", "landmark_error_mm.similarity.mean"),
            ("s2m as-is median mm", "scan_to_mesh_mm.as_is.median"),
            ("s2m rigid median mm", "scan_to_mesh_mm.rigid.median"), ("s2m rigid p90 mm", "scan_to_mesh_mm.rigid.p90"),
            ("s2m similarity median mm", "scan_to_mesh_mm.similarity.median"),
            ("mm per stereo unit", "scale.mm_per_stereo_unit"), ("reconstruct s", "timings_s.reconstruct"),
            ("error", "error")]
    rows = []
    for label, path in keys:
        row = {"metric": label}
        for v, m in cols.items():
            row[v] = record.get("rig") if path is None else (g(m, path) if path != "status" else m.get("status", "ok"))
        rows.append(row)
    return rows


def write_benchmark_report(out_dir: Path, summary: dict, results: list[SubjectResult]) -> None:
    """report.html and figures/*.png of a benchmark run into ``out_dir``."""
    from workbench.report.html import Report, histogram_png

    import numpy as np

    fig_dir = out_dir / "figures"
    r = Report(f"Benchmark: {summary['dataset']}")
    failed = summary["failed"]
    r.add_text("Run", f"{summary['succeeded']} of {summary['subjects']} subjects evaluated, {len(failed)} failed. "
                      f"Method: matcher {summary['config']['matcher']}, fit {summary['config']['fit']}, template "
                      f"{summary['config']['template']}. Aggregates are medians over subjects of the per-subject "
                      "value; scan-to-mesh errors are NoW-style (gt scan vertices within 95 mm of the nose tip to "
                      "the fitted surface), as-is only for parallel (metric) rigs. Wall time "
                      f"{summary['execution']['wall_time_s']:.1f} s.")
    r.add_table("Aggregate (median over subjects)", _variant_rows(summary))
    if "smoothing" in summary:
        rows = []
        for s, d in summary["smoothing"].items():
            rows.append({"smoothing": s, "rigid s2m med / mean / p90 mm": _fmt_stats(d["scan_to_mesh_mm"]["rigid"]),
                         "as-is (parallel) mm": _fmt_stats(d["scan_to_mesh_mm"]["as_is_parallel"]),
                         "similarity mm": _fmt_stats(d["scan_to_mesh_mm"]["similarity"]),
                         "Δ rigid median vs none, mm": (d.get("delta_rigid_median_mm") or {}).get("median")})
        r.add_table("Smoothing of the fitted mesh (scan-to-mesh, median over subjects)", rows)
    if failed:
        r.add_table("Failed subjects", failed)
    overview = []
    for res in sorted(results, key=lambda x: x.name):
        m = res.record.get("method", {})
        overview.append({"subject": res.name, "rig": res.record.get("rig"), "status": res.record.get("status"),
                         "rigid s2m median mm": ((m.get("scan_to_mesh_mm") or {}).get("rigid") or {}).get("median"),
                         "matches": m.get("verified_matches"), "precision@1.5px": m.get("match_precision_1p5px"),
                         "subject s": (res.record.get("timings_s") or {}).get("subject"),
                         "error": res.record.get("error", "")})
    r.add_table("Subjects", overview)

    pooled = {v: np.concatenate([res.distances[v] for res in results if v in res.distances])
              for v in VARIANTS if any(v in res.distances for res in results)}
    if pooled:
        hi = max(float(np.percentile(d, 99)) for d in pooled.values())
        img = histogram_png(pooled, bins=np.linspace(0, max(hi, 1e-3), 41), xlabel="rigid scan-to-mesh distance, mm",
                            title="per-vertex error, all subjects (clipped at p99)")
        io.write_image_rgb(fig_dir / "scan_to_mesh_hist.png", img)
        r.add_figure("Scan-to-mesh error histogram", "figures/scan_to_mesh_hist.png",
                     "gt vertices within 95 mm of the nose tip, after rigid ICP; one series per variant")
    stages = {k: v["median"] for k, v in summary["timings_s"].items() if v["median"] is not None and k != "subject"}
    if stages:
        io.write_image_rgb(fig_dir / "stage_times.png",
                           bar_chart_png(list(stages), list(stages.values()), "seconds (median over subjects)",
                                         "seconds per stage"))
        r.add_figure("Seconds per stage", "figures/stage_times.png",
                     "stereo.* are parts of stereo; reconstruct = stereo + alignment + fit")
    ok = [res for res in results if res.record.get("status") == "ok"]
    if ok:
        labels = [res.name for res in sorted(ok, key=lambda x: x.name)]
        vals = [res.record["method"]["scan_to_mesh_mm"]["rigid"]["median"] for res in sorted(ok, key=lambda x: x.name)]
        io.write_image_rgb(fig_dir / "subject_errors.png",
                           bar_chart_png(labels, vals, "rigid scan-to-mesh median, mm", "method, per subject"))
        r.add_figure("Scan-to-mesh error per subject", "figures/subject_errors.png")
    for res in sorted(results, key=lambda x: x.name):
        r.add_table(f"Subject {res.name}", _subject_table(res.record))
        if res.record.get("status") == "ok" and "smoothing" in res.record:
            rows = [{"smoothing": s, "vertices": d.get("vertices"),
                     "rigid median mm": ((d.get("scan_to_mesh_mm") or {}).get("rigid") or {}).get("median"),
                     "Δ vs none mm": d.get("delta_rigid_median_mm"), "error": d.get("error", "")}
                    for s, d in res.record["smoothing"].items()]
            r.add_table(f"Subject {res.name}: smoothing", rows)
    r.add_timings({k: v["median"] for k, v in summary["timings_s"].items()
                   if v["median"] is not None and k in ("read_capture", "stereo", "alignment", "fit",
                                                        "read_ground_truth", "evaluation", "smoothing")},
                  "Seconds per subject (median over subjects)")
    r.add_config(summary["config"])
    r.write(out_dir)

"""Evaluation: ground truth readers, metrics, scan-to-mesh error and the benchmark.

Public names are imported lazily from their modules (``import workbench.eval`` stays cheap).
"""
from __future__ import annotations

from workbench._lazy import lazy_exports

_EXPORTS = {
    # benchmark
    "BenchmarkConfig": "benchmark",
    "SMOOTHING_VARIANTS": "benchmark",
    "SubjectResult": "benchmark",
    "VARIANTS": "benchmark",
    "bar_chart_png": "benchmark",
    "iter_results": "benchmark",
    "list_subjects": "benchmark",
    "run_subject": "benchmark",
    "strip_timings": "benchmark",
    "summarize": "benchmark",
    "worker_setup": "benchmark",
    # benchmark_run
    "run_benchmark": "benchmark_run",
    "write_benchmark_report": "benchmark_run",
    "write_subject": "benchmark_run",
    # evaluation
    "GroundTruth": "evaluation",
    "mask_iou": "evaluation",
    "match_errors_px": "evaluation",
    "read_ground_truth": "evaluation",
    "stereo_metrics": "evaluation",
    "surface_distance_mm": "evaluation",
    "true_right_px": "evaluation",
    # transfer
    "transfer_comparison": "transfer",
    # scan_eval
    "align_scan_to_mesh": "scan_eval",
    "read_gt_five_points": "scan_eval",
    "read_gt_scan": "scan_eval",
    "scan_to_mesh": "scan_eval",
}
__all__ = sorted(_EXPORTS)

__getattr__, __dir__ = lazy_exports(__name__, _EXPORTS, globals())

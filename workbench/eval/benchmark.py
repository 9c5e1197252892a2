"""Benchmark over a dataset: the per-subject job, its scheduling, and the aggregation.

A dataset is a folder of subject folders, each with ``capture/`` (what a rig user has) and
``gt/`` (ground truth), as ``../shared/data/stereo_dev``. :func:`run_subject` is the job
for one subject. It keeps the two readers apart:

1. **Reconstruction** reads ``capture/`` only (:func:`workbench.io.read_capture`) and runs
   :func:`workbench.pipeline.reconstruct` for the method and for the baselines
   (``template_only``: the undeformed template, fit ``"none"``; ``sift``: SIFT matching in
   place of the method's matcher).
2. **Evaluation** then reads ``gt/`` through :mod:`workbench.eval.evaluation` and
   :mod:`workbench.eval.scan_eval` (the only modules that read it) and measures each
   reconstruction: skin IoU, corners, verified matches, match precision, sparse-point
   distance to the true surface, five-point landmark error, NoW-style scan-to-mesh error, and
   the scan-to-mesh error of the fitted mesh after each smoothing method.

The job never raises on bad data: a subject that cannot be read, reconstructed or evaluated
comes back as a record with ``status = "failed"`` and the error message. It is a module-level
function of picklable arguments, so :func:`iter_results` can run it in local worker processes
(``concurrent.futures``, spawn) or on a Dask distributed cluster (extra ``workbench[dask]``).
:func:`summarize` turns the records into ``summary.json`` (medians over subjects).

Library code: nothing here prints or writes files; :mod:`workbench.eval.benchmark_run` writes the
per-subject outputs, the summary and the report as results arrive.

Units: millimetres, left-camera frame, pixels with integer = pixel centre (as the dataset).
"""
from __future__ import annotations

import contextlib
import dataclasses
import math
import os
import time
import traceback
from dataclasses import dataclass
from pathlib import Path
from typing import Iterable, Iterator

import numpy as np

from workbench import THREAD_ENV_VARS, _checks
from workbench.fit.deformation import FIT_MODES
from workbench.geometry import umeyama
from workbench.stereo.matching import CORNER_MATCHERS
from workbench.surface.smoothing import METHODS as SUBDIVISION_METHODS
from workbench.template import TEMPLATE_VARIANTS
from workbench.pipeline import build_config
from workbench.types import StageError

__all__ = [
    "BenchmarkConfig", "SubjectResult", "VARIANTS", "SMOOTHING_VARIANTS",
    "list_subjects", "run_subject", "iter_results", "summarize", "strip_timings", "worker_setup",
    "bar_chart_png",
]

SMOOTHING_VARIANTS = (*SUBDIVISION_METHODS, "taubin")
"""Smoothed meshes measured: three subdivision schemes (1 iteration) and Taubin fairing."""

TIMING_KEYS = ("timings_s", "execution")
"""Keys whose values depend on the machine and the run (removed by :func:`strip_timings`)."""


@dataclass(frozen=True)
class BenchmarkConfig:
    """What the benchmark runs on every subject.

    matcher, fit, template : the method's reconstruct settings (defaults: those of
                             pipelines/reconstruct.py)
    texture                : also bake the texture of the method's mesh (as reconstruct does)
    baselines              : also run the template-only (fit "none") and SIFT baselines
    smoothing              : also measure the smoothed fitted meshes (``SMOOTHING_VARIANTS``)
    match_tolerance_px     : a match is correct within this distance of the true one (1.5 px)
    subdivision_iterations : 1-to-4 splits of each subdivision scheme (1)
    fairing_steps          : Taubin smoothing steps (10, the fairing default of smoothing.py)
    """

    matcher: str = "relaxation"
    fit: str = "fine"
    template: str = "full"
    texture: bool = True
    baselines: bool = True
    smoothing: bool = True
    match_tolerance_px: float = 1.5
    subdivision_iterations: int = 1
    fairing_steps: int = 10

    def __post_init__(self):
        _checks.check_choice(self.matcher, "matcher", CORNER_MATCHERS)
        _checks.check_choice(self.fit, "fit", FIT_MODES)
        _checks.check_choice(self.template, "template", TEMPLATE_VARIANTS)
        if not (isinstance(self.match_tolerance_px, (int, float)) and self.match_tolerance_px > 0):
            raise ValueError(f"match_tolerance_px must be > 0; got {self.match_tolerance_px!r}")

    def variants(self) -> dict:
        """Variant name -> (matcher, fit): the method first, then the baselines if enabled."""
        out = {"method": (self.matcher, self.fit)}
        if self.baselines:
            out["template_only"] = (self.matcher, "none")
            out["sift"] = ("sift", self.fit)
        return out


VARIANTS = ("method", "template_only", "sift")


@dataclass(frozen=True, eq=False)
class SubjectResult:
    """What :func:`run_subject` returns for one subject.

    name      : subject folder name
    record    : dict, the ``metrics.json`` document; ``record["status"]`` is "ok" or "failed"
    outputs   : workbench.pipeline.ReconstructionFiles of the method (no fill.ply), or None when
                the reconstruction failed
    distances : variant -> (k,) float64 per-vertex rigid scan-to-mesh distances, mm (histograms)
    """

    name: str
    record: dict
    outputs: object
    distances: dict


# ============================================================================ subjects


def list_subjects(dataset_dir) -> list[Path]:
    """Subject folders of a dataset: every non-hidden sub-folder, sorted by name.

    A folder is listed even when it lacks ``capture/`` or ``gt/``, so that it shows up as a
    failed subject with the reason instead of silently disappearing.

    Raises
    ------
    ValueError
        If ``dataset_dir`` is not a folder or has no sub-folder.
    """
    from workbench.io import CaptureError

    d = Path(dataset_dir)
    if not d.is_dir():
        raise CaptureError(f"{d}: dataset_dir must be a folder of subject folders; {d} is not a folder", file=d)
    subjects = sorted((p for p in d.iterdir() if p.is_dir() and not p.name.startswith((".", "_"))),
                      key=lambda p: p.name)
    if not subjects:
        n_files = sum(1 for _ in d.iterdir())
        raise CaptureError(f"dataset_dir {d} has no subject folders (expected sub-folders with capture/ and gt/; "
                         f"found 0 folders, {n_files} other entries)", file=d)
    return subjects


def _error_text(exc: BaseException) -> str:
    if isinstance(exc, StageError):
        return str(exc)
    return f"{type(exc).__name__}: {exc}"


def _failed(name: str, stage: str, exc_or_text, extra: dict | None = None) -> dict:
    text = exc_or_text if isinstance(exc_or_text, str) else _error_text(exc_or_text)
    rec = {"subject": name, "status": "failed", "stage": stage, "error": text}
    if extra:
        rec.update(extra)
    return rec


def run_subject(subject_dir, config: BenchmarkConfig = BenchmarkConfig()) -> SubjectResult:
    """Reconstruct one subject from ``capture/`` and evaluate it against ``gt/``.

    Parameters
    ----------
    subject_dir : str or Path
        Folder with ``capture/`` and ``gt/``.
    config : BenchmarkConfig

    Returns
    -------
    SubjectResult
        ``record`` holds, per variant (``method`` and, if enabled, ``baselines``), the metrics
        of :func:`_variant_metrics`, plus ``smoothing`` and ``timings_s``. On any failure
        the record has ``status = "failed"``, the ``stage`` ("input", a reconstruct stage,
        "evaluation") and the ``error`` message; nothing is raised.
    """
    subject_dir = Path(subject_dir)
    name = subject_dir.name
    t_subject = time.perf_counter()
    missing = [d for d in ("capture", "gt") if not (subject_dir / d).is_dir()]
    if missing:
        what = " and ".join(m + "/" for m in missing)
        return SubjectResult(name, _failed(name, "input", f"{subject_dir}: missing {what} "
                                           "(a subject folder needs capture/ and gt/)"), None, {})
    try:
        # ---- 1. reconstruction: capture/ only
        recs, errors, timings = _reconstruct_variants(subject_dir / "capture", config)
    except Exception as exc:  # capture unreadable (CaptureError): nothing can run for this subject
        from workbench.io import CaptureError

        where = {k: v for k in ("file", "field") if (v := getattr(exc, k, None))} if isinstance(exc, CaptureError) else {}
        return SubjectResult(name, _failed(name, "input" if isinstance(exc, CaptureError) else "reconstruct", exc,
                                           where), None, {})
    if "method" not in recs:
        err = errors["method"]
        return SubjectResult(name, _failed(name, err["stage"], err["error"], {"rig": timings.get("_rig")}), None, {})
    capture, rec_m = recs["method"]
    from workbench.pipeline import ReconstructionFiles, params_json

    params = params_json(rec_m, capture, build_config(config.matcher, config.fit, config.template))
    rec_timings = dict(rec_m.timings_s)
    textured, texture_error = None, None
    if config.texture:
        t0 = time.perf_counter()
        try:
            textured = _texture(rec_m, capture)
        except Exception as exc:  # a texture problem does not void the geometry's evaluation
            texture_error = _error_text(exc)
        rec_timings["texture"] = timings["texture"] = time.perf_counter() - t0
    outputs = ReconstructionFiles.of(rec_m, params, rec_timings, textured, fill=False)
    try:
        # ---- 2. evaluation: gt/ only, through workbench.eval.evaluation and workbench.eval.scan_eval
        t0 = time.perf_counter()
        truth = _read_truth(subject_dir)
        timings["read_ground_truth"] = time.perf_counter() - t0
        record, distances = _evaluate(name, capture.calib.rig, recs, errors, truth, config, timings)
    except Exception as exc:
        tb = traceback.format_exception_only(type(exc), exc)[-1].strip()
        rec = _failed(name, "evaluation", exc, {"rig": capture.calib.rig, "detail": tb})
        return SubjectResult(name, rec, outputs, {})
    if config.texture:
        record["texture"] = {"status": "ok" if texture_error is None else "failed", "error": texture_error,
                             "uv_source": getattr(textured, "uv_source", None)}
        record["timings_s"]["texture"] = timings["texture"]
    record["timings_s"]["subject"] = time.perf_counter() - t_subject
    return SubjectResult(name, record, outputs, distances)


def _reconstruct_variants(capture_dir: Path, config: BenchmarkConfig):
    """Read the capture once and reconstruct each variant; StageErrors are kept per variant."""
    from workbench import io
    from workbench.pipeline import reconstruct

    timings: dict = {}
    t0 = time.perf_counter()
    capture = io.read_capture(capture_dir)
    timings["read_capture"] = time.perf_counter() - t0
    timings["_rig"] = capture.calib.rig
    recs, errors = {}, {}
    for variant, (matcher, fit) in config.variants().items():
        t1 = time.perf_counter()
        try:
            rec = reconstruct(capture, build_config(matcher, fit, config.template))
        except Exception as exc:  # StageError: the data fell short; anything else: recorded, not fatal
            errors[variant] = {"stage": getattr(exc, "stage", "reconstruct"), "error": _error_text(exc)}
        else:
            recs[variant] = (capture, rec)
        timings[f"_wall.{variant}"] = time.perf_counter() - t1
    return recs, errors, timings


def _texture(rec, capture):
    """The texture of ``reconstruct`` (both views where the rig has a pose, skin masks), computed, not written."""
    from workbench.texture import texturing

    return texturing.texture_reconstruction(rec, capture)


@dataclass(frozen=True, eq=False)
class _Truth:
    gt: object                 # workbench.eval.evaluation.GroundTruth
    five_points_mm: np.ndarray  # (5, 3), order io.KEY_POINT_NAMES, left-camera frame


def _read_truth(subject_dir: Path) -> _Truth:
    from workbench.eval.evaluation import read_ground_truth
    from workbench.io import KEY_POINT_NAMES
    from workbench.eval.scan_eval import read_gt_five_points

    gt = read_ground_truth(subject_dir)
    five = read_gt_five_points(subject_dir)
    missing = [k for k in KEY_POINT_NAMES if k not in five]
    if missing:
        raise ValueError(f"{subject_dir / 'gt' / 'landmarks.json'}: five_points lacks {missing}")
    return _Truth(gt, np.array([five[k] for k in KEY_POINT_NAMES], float))


# ============================================================================ evaluation


def _stats(d: np.ndarray) -> dict:
    d = np.asarray(d, float)
    if d.size == 0:
        return {"median": None, "mean": None, "p90": None, "n": 0}
    return {"median": float(np.median(d)), "mean": float(np.mean(d)), "p90": float(np.percentile(d, 90)),
            "n": int(d.size)}


def _scan_to_mesh(truth: _Truth, vertices_mm: np.ndarray, faces: np.ndarray) -> tuple[dict, np.ndarray]:
    """scan_eval.scan_to_mesh's {as_is, rigid, similarity} and the rigid per-vertex distances.

    The same computation as :func:`workbench.eval.scan_eval.scan_to_mesh` (same radius, ICP and
    distance functions), unrolled to keep the distances for the histogram; the test suite
    checks that both agree.
    """
    from workbench.surface.closest import point_to_surface_mm
    from workbench.eval.scan_eval import NOW_RADIUS_MM, align_scan_to_mesh

    G = truth.gt.mesh_vertices_mm
    tip = truth.five_points_mm[2]  # nose tip (io.KEY_POINT_NAMES order)
    scan = G[np.linalg.norm(G - tip, axis=1) <= NOW_RADIUS_MM]
    if len(scan) == 0:
        raise ValueError(f"no ground-truth vertex lies within {NOW_RADIUS_MM} mm of the nose tip {tip.tolist()}")
    out = {"as_is": _stats(point_to_surface_mm(scan, vertices_mm, faces))}
    rigid = None
    for name, with_scale in (("rigid", False), ("similarity", True)):
        d = point_to_surface_mm(align_scan_to_mesh(scan, vertices_mm, faces, with_scale), vertices_mm, faces)
        out[name] = _stats(d)
        rigid = d if name == "rigid" else rigid
    return out, rigid


def _sparse_errors(truth: _Truth, rec) -> dict:
    """Distance of the sparse points (mm, as reconstruct returns them) to the true surface.

    ``as_is``: in the camera frame; for general rigs the scale is the alignment stage's
    template-size assumption, so this includes the scale error. ``similarity``: after a
    similarity that maps the triangulated key points onto the true five points, refined by
    trimmed ICP of the points onto the true surface (evaluation only), i.e. shape error.
    """
    from workbench.surface.closest import point_to_surface_mm
    from workbench.eval.scan_eval import align_scan_to_mesh

    gv, gf = truth.gt.mesh_vertices_mm, truth.gt.mesh_faces
    pts = np.asarray(rec.points_cam_mm, float)
    moved = align_scan_to_mesh(umeyama(np.asarray(rec.landmarks_cam_mm, float), truth.five_points_mm, True).apply(pts),
                               gv, gf, with_scale=True)
    return {"as_is": _stats(point_to_surface_mm(pts, gv, gf)),
            "similarity": _stats(point_to_surface_mm(moved, gv, gf))}


def _landmark_errors(truth: _Truth, rec) -> dict:
    """Five-point 3-D error: fitted template key-point vertices vs the true five points, mm."""
    from workbench.io import KEY_POINT_NAMES

    pred = np.asarray(rec.vertices_cam_mm, float)[[rec.template.key_points[k] for k in KEY_POINT_NAMES]]
    d = np.linalg.norm(pred - truth.five_points_mm, axis=1)
    d_sim = np.linalg.norm(umeyama(pred, truth.five_points_mm, True).apply(pred) - truth.five_points_mm, axis=1)
    return {"as_is": {"mean": float(d.mean()), "max": float(d.max()),
                      "per_point": {k: float(v) for k, v in zip(KEY_POINT_NAMES, d)}},
            "similarity": {"mean": float(d_sim.mean()), "max": float(d_sim.max())}}


def _variant_metrics(truth: _Truth, rec, config: BenchmarkConfig, matcher: str, fit: str) -> tuple[dict, np.ndarray]:
    """Metrics of one reconstruction; returns (metrics, rigid per-vertex scan distances)."""
    from workbench.eval.evaluation import stereo_metrics

    t0 = time.perf_counter()
    st = stereo_metrics(truth.gt, rec.sparse, tolerance_px=config.match_tolerance_px)
    s2m, rigid = _scan_to_mesh(truth, rec.vertices_cam_mm, rec.template.faces)
    corners = rec.sparse.stats.get("corners", {})
    m = {
        "matcher": matcher, "fit": fit, "template": config.template,
        "skin_iou": {"left": st["iou_left"], "right": st["iou_right"]},
        "corners": {"left": corners.get("left"), "right": corners.get("right")},
        "verified_matches": st["verified_matches"],
        "match_precision_1p5px": st["frac_within_px"],
        "match_tolerance_px": config.match_tolerance_px,
        "median_match_error_px": st["median_match_error_px"],
        "sparse_points": int(len(rec.points_cam_mm)),
        "sparse_error_mm": _sparse_errors(truth, rec),
        "sparse_error_true_baseline_mm": {"median": st["median_surface_mm"], "p90": st["p90_surface_mm"],
                                          "note": "evaluation.stereo_metrics: general-rig cloud scaled by the true "
                                                  "baseline, estimated pose kept"},
        "landmark_error_mm": _landmark_errors(truth, rec),
        "scan_to_mesh_mm": s2m,
        "scale": {"mm_per_stereo_unit": float(rec.mm_per_stereo_unit), "source": rec.scale_source,
                  "template_scale": float(rec.fit.cam_from_template.scale)},
        "fitted_vertices_matched": int(len(rec.fit.correspondence.vertex_indices)),
    }
    timings = {k: float(v) for k, v in rec.timings_s.items() if k != "total"}
    timings["reconstruct"] = float(rec.timings_s["total"])
    timings["evaluation"] = time.perf_counter() - t0
    m["timings_s"] = timings
    return m, rigid


def _smoothing_metrics(truth: _Truth, rec, config: BenchmarkConfig) -> dict:
    """Scan-to-mesh error of the fitted mesh after each smoothing method (and unsmoothed)."""
    from workbench.surface import smoothing

    V, F = rec.vertices_cam_mm, rec.template.faces
    base, _ = _scan_to_mesh(truth, V, F)
    out = {"none": {"scan_to_mesh_mm": base, "vertices": int(len(V))}}
    for method in SMOOTHING_VARIANTS:
        t0 = time.perf_counter()
        try:
            if method in smoothing.METHODS:
                r = smoothing.subdivide(V, F, method, config.subdivision_iterations)
                how = f"subdivide {method} x{config.subdivision_iterations}"
            else:
                r = smoothing.fair(V, F, method, config.fairing_steps)
                how = f"fair {method} {config.fairing_steps} steps"
            s2m, _ = _scan_to_mesh(truth, r.vertices, r.faces)
        except (StageError, ValueError) as exc:
            out[method] = {"error": _error_text(exc)}
            continue
        out[method] = {
            "how": how, "vertices": int(len(r.vertices)), "scan_to_mesh_mm": s2m,
            "delta_rigid_median_mm": s2m["rigid"]["median"] - base["rigid"]["median"],
            "timings_s": {"smoothing": time.perf_counter() - t0},
        }
    return out


def _evaluate(name, rig, recs, errors, truth, config, timings):
    record = {"subject": name, "status": "ok", "rig": rig}
    distances = {}
    variants = config.variants()
    t0 = time.perf_counter()
    metrics = {}
    for variant, (matcher, fit) in variants.items():
        if variant in recs:
            metrics[variant], distances[variant] = _variant_metrics(truth, recs[variant][1], config, matcher, fit)
            metrics[variant]["timings_s"]["variant_wall"] = timings[f"_wall.{variant}"]
        else:
            metrics[variant] = {"matcher": matcher, "fit": fit, "template": config.template, "status": "failed",
                                **errors[variant]}
    t_eval = time.perf_counter() - t0
    record["method"] = metrics.pop("method")
    if config.baselines:
        record["baselines"] = metrics
    t1 = time.perf_counter()
    if config.smoothing:
        record["smoothing"] = _smoothing_metrics(truth, recs["method"][1], config)
    t_smooth = time.perf_counter() - t1
    st = record["method"]["timings_s"]
    record["timings_s"] = {
        "read_capture": timings["read_capture"],
        "reconstruct": st["reconstruct"],
        **{k: v for k, v in st.items() if k not in ("reconstruct", "evaluation", "variant_wall")},
        "read_ground_truth": timings["read_ground_truth"],
        "evaluation": t_eval,
        "smoothing": t_smooth,
    }
    return _clean(record), distances


def _clean(obj):
    """JSON-ready copy: numpy scalars to Python, non-finite floats to None."""
    if isinstance(obj, dict):
        return {str(k): _clean(v) for k, v in obj.items()}
    if isinstance(obj, (list, tuple)):
        return [_clean(v) for v in obj]
    if isinstance(obj, (bool, np.bool_)):
        return bool(obj)
    if isinstance(obj, (int, np.integer)):
        return int(obj)
    if isinstance(obj, (float, np.floating)):
        x = float(obj)
        return x if math.isfinite(x) else None
    if isinstance(obj, np.ndarray):
        return _clean(obj.tolist())
    return obj


# ============================================================================ scheduling


def worker_setup() -> None:
    """One compute thread per worker process (OpenCV; BLAS/OpenMP through threadpoolctl if present).

    The environment variables in ``workbench.THREAD_ENV_VARS`` only act before numpy is imported, so
    :func:`iter_results` also sets them for the local worker processes it starts.
    """
    import cv2

    cv2.setNumThreads(1)
    for var in THREAD_ENV_VARS:
        os.environ.setdefault(var, "1")
    try:
        from threadpoolctl import threadpool_limits
    except ImportError:
        return
    threadpool_limits(1)


@contextlib.contextmanager
def _single_thread_env():
    """Set THREAD_ENV_VARS to 1 (where unset) while local worker processes start; restore after."""
    saved = {v: os.environ.get(v) for v in THREAD_ENV_VARS}
    for v in THREAD_ENV_VARS:
        os.environ.setdefault(v, "1")
    try:
        yield
    finally:
        for v, old in saved.items():
            if old is None:
                os.environ.pop(v, None)
            else:
                os.environ[v] = old


def _crashed(subject: Path, exc: BaseException) -> SubjectResult:
    return SubjectResult(subject.name, _failed(subject.name, "worker", f"the worker running this subject failed: "
                                               f"{_error_text(exc)}"), None, {})


def iter_results(subjects: Iterable, config: BenchmarkConfig, workers: int = 1,
                 scheduler: str | None = None) -> Iterator[SubjectResult]:
    """Run :func:`run_subject` on every subject and yield the results as they complete.

    Parameters
    ----------
    subjects : iterable of Path
    config : BenchmarkConfig
    workers : int
        Local worker processes (>= 1), a ``ProcessPoolExecutor`` with the ``spawn`` start
        method and one compute thread each (also for 1, so that results never depend on the
        worker count). Ignored when ``scheduler`` is given.
    scheduler : str, optional
        Address of a running Dask distributed scheduler (``tcp://host:port``). Its workers need
        this package installed and the dataset at the same path.

    Yields
    ------
    SubjectResult
        In completion order. A worker that dies yields a failed record for its subject; the
        other subjects go on.

    Raises
    ------
    ValueError
        If ``workers < 1``.
    ImportError
        If ``scheduler`` is given and dask.distributed is not installed (extra ``workbench[dask]``).
    """
    subjects = [Path(s) for s in subjects]
    if isinstance(workers, bool) or not isinstance(workers, (int, np.integer)) or workers < 1:
        raise ValueError(f"workers must be an int >= 1; got {workers!r}")
    if scheduler is not None:
        yield from _iter_dask(subjects, config, scheduler)
        return
    # Even one worker runs in a spawned single-threaded process: multithreaded BLAS/OpenCV
    # reductions differ in the last bits, and the fit is chaotic enough (a 1e-4 mm change can
    # flip one correspondence) that results would then depend on the worker count.
    import concurrent.futures as cf
    import multiprocessing as mp

    with _single_thread_env():
        pool = cf.ProcessPoolExecutor(max_workers=min(int(workers), len(subjects)),
                                      mp_context=mp.get_context("spawn"), initializer=worker_setup)
        try:
            futures = {pool.submit(run_subject, str(s), config): s for s in subjects}
            for fut in cf.as_completed(futures):
                try:
                    yield fut.result()
                except Exception as exc:  # BrokenProcessPool, unpicklable result, ...
                    yield _crashed(futures[fut], exc)
        finally:
            pool.shutdown(wait=True, cancel_futures=True)


def _iter_dask(subjects: list, config: BenchmarkConfig, scheduler: str) -> Iterator[SubjectResult]:
    try:
        from dask.distributed import Client, as_completed
    except ImportError as exc:
        raise ImportError("--scheduler (Dask) needs an extra: pip install 'workbench[dask]'") from exc
    client = Client(scheduler)
    try:
        client.run(worker_setup)
        # pure=False: a rerun must recompute, not reuse a cached result of an older dataset state
        futures = {client.submit(run_subject, str(s), config, pure=False): s for s in subjects}
        for fut in as_completed(list(futures)):
            try:
                yield fut.result()
            except Exception as exc:  # worker lost, unpicklable result, ...
                yield _crashed(futures[fut], exc)
    finally:
        client.close()


# ============================================================================ aggregation


def _get(d: dict, path: str):
    for k in path.split("."):
        if not isinstance(d, dict) or k not in d:
            return None
        d = d[k]
    return d


def _median(values) -> dict:
    v = [float(x) for x in values if x is not None and isinstance(x, (int, float)) and math.isfinite(x)]
    return {"median": float(np.median(v)) if v else None, "n": len(v)}


def _median_stats(rows: list[dict], path: str) -> dict:
    """Median over subjects of each of median/mean/p90 at ``path``."""
    out = {stat: _median([_get(r, f"{path}.{stat}") for r in rows])["median"] for stat in ("median", "mean", "p90")}
    out["n"] = sum(1 for r in rows if _get(r, f"{path}.median") is not None)
    return out


def _aggregate_variant(rows: list[tuple[str, dict]]) -> dict:
    """Aggregate one variant; rows = (rig, metrics) of the subjects where it ran."""
    ok = [m for _, m in rows if m.get("status", "ok") == "ok"]
    par = [m for rig, m in rows if rig == "parallel" and m.get("status", "ok") == "ok"]
    stages: list[str] = []
    for m in ok:
        stages += [k for k in m.get("timings_s", {}) if k not in stages]
    return {
        "subjects_ok": len(ok),
        "scan_to_mesh_mm": {"rigid": _median_stats(ok, "scan_to_mesh_mm.rigid"),
                            "as_is_parallel": _median_stats(par, "scan_to_mesh_mm.as_is"),
                            "similarity": _median_stats(ok, "scan_to_mesh_mm.similarity")},
        "matches": _median([m["verified_matches"] for m in ok]),
        "match_precision_1p5px": _median([m["match_precision_1p5px"] for m in ok]),
        "median_match_error_px": _median([m["median_match_error_px"] for m in ok]),
        "sparse_error_mm": _median([_get(m, "sparse_error_mm.as_is.median") for m in ok]),
        "sparse_error_parallel_mm": _median([_get(m, "sparse_error_mm.as_is.median") for m in par]),
        "sparse_error_similarity_mm": _median([_get(m, "sparse_error_mm.similarity.median") for m in ok]),
        "landmark_error_mm": _median([_get(m, "landmark_error_mm.as_is.mean") for m in ok]),
        "landmark_error_parallel_mm": _median([_get(m, "landmark_error_mm.as_is.mean") for m in par]),
        "landmark_error_similarity_mm": _median([_get(m, "landmark_error_mm.similarity.mean") for m in ok]),
        "skin_iou": {s: _median([_get(m, f"skin_iou.{s}") for m in ok]) for s in ("left", "right")},
        "corners": {s: _median([_get(m, f"corners.{s}") for m in ok]) for s in ("left", "right")},
        "timings_s": {k: _median([m["timings_s"].get(k) for m in ok]) for k in stages},
    }


def summarize(records: Iterable[dict], dataset: str, config: BenchmarkConfig, n_subjects: int | None = None) -> dict:
    """``summary.json`` from per-subject records (any order; sorted by subject here).

    Aggregates are medians over subjects of the per-subject values (``n`` = subjects that
    contributed). ``scan_to_mesh_mm.as_is_parallel``, ``sparse_error_parallel_mm`` and
    ``landmark_error_parallel_mm`` use the parallel (metric) rigs only; the as-is
    ``sparse_error_mm`` and ``landmark_error_mm`` of general rigs include the error of the
    alignment's template-size scale assumption, the ``*_similarity_mm`` values remove it.
    Baselines are aggregated over the subjects where the method ran (paired comparison).
    ``baselines`` holds the same keys for ``template_only`` and ``sift``; a baseline that
    failed on a subject where the method ran is listed in its ``failed``.
    """
    records = sorted(records, key=lambda r: r["subject"])
    ok = [r for r in records if r.get("status") == "ok"]
    failed = [{"subject": r["subject"], "stage": r.get("stage", ""), "error": r.get("error", "")}
              for r in records if r.get("status") != "ok"]
    method = _aggregate_variant([(r["rig"], r["method"]) for r in ok])
    summary = {
        "dataset": str(dataset),
        "subjects": int(n_subjects if n_subjects is not None else len(records)),
        "completed": len(records),
        "succeeded": len(ok),
        "failed": failed,
        "config": {**dataclasses.asdict(config),
                   "reconstruct": dataclasses.asdict(build_config(config.matcher, config.fit, config.template))},
        "rigs": {r["subject"]: r["rig"] for r in ok},
        **method,
    }
    if config.baselines:
        summary["baselines"] = {}
        for v in VARIANTS[1:]:
            rows = [(r["rig"], r["baselines"][v]) for r in ok if v in r.get("baselines", {})]
            agg = _aggregate_variant(rows)
            agg["failed"] = [{"subject": r["subject"], "stage": r["baselines"][v].get("stage", ""),
                              "error": r["baselines"][v].get("error", "")}
                             for r in ok if r.get("baselines", {}).get(v, {}).get("status") == "failed"]
            summary["baselines"][v] = agg
    if config.smoothing:
        sm = {}
        for s in ("none", *SMOOTHING_VARIANTS):
            rows = [(r["rig"], r["smoothing"][s]) for r in ok if "scan_to_mesh_mm" in r.get("smoothing", {}).get(s, {})]
            ms = [m for _, m in rows]
            sm[s] = {"scan_to_mesh_mm": {
                "rigid": _median_stats(ms, "scan_to_mesh_mm.rigid"),
                "as_is_parallel": _median_stats([m for rig, m in rows if rig == "parallel"], "scan_to_mesh_mm.as_is"),
                "similarity": _median_stats(ms, "scan_to_mesh_mm.similarity")}}
            if s != "none":
                sm[s]["delta_rigid_median_mm"] = _median([m.get("delta_rigid_median_mm") for m in ms])
                sm[s]["errors"] = [{"subject": r["subject"], "error": r["smoothing"][s]["error"]}
                                   for r in ok if "error" in r.get("smoothing", {}).get(s, {})]
        summary["smoothing"] = sm
    stages: list[str] = []
    for r in ok:
        stages += [k for k in r.get("timings_s", {}) if k not in stages]
    summary["timings_s"] = {k: _median([r["timings_s"].get(k) for r in ok]) for k in stages}
    return _clean(summary)


def strip_timings(obj):
    """Copy of a summary/record without the machine-dependent keys (``TIMING_KEYS``)."""
    if isinstance(obj, dict):
        return {k: strip_timings(v) for k, v in obj.items() if k not in TIMING_KEYS}
    if isinstance(obj, list):
        return [strip_timings(v) for v in obj]
    return obj


# ============================================================================ figures


def bar_chart_png(labels, values, xlabel: str = "", title: str = "", width: int = 640) -> np.ndarray:
    """Horizontal bar chart (one bar per label) drawn with OpenCV; returns (h, width, 3) uint8 RGB.

    Parameters
    ----------
    labels : sequence of str
    values : sequence of float >= 0 (non-finite values are drawn as 0 and labelled "n/a")
    xlabel, title : str
    width : int, pixels (>= 320); the height follows the number of bars

    Examples
    --------
    >>> bar_chart_png(["a", "b"], [1.0, 2.5], "s").shape[1:]
    (640, 3)
    """
    import cv2

    labels = [str(x) for x in labels]
    vals = np.array([float(v) if v is not None else np.nan for v in values], float)
    if len(labels) != len(vals) or not labels:
        raise ValueError(f"labels and values must be non-empty and of one length; got {len(labels)} and {len(vals)}")
    if width < 320:
        raise ValueError(f"width must be >= 320 px; got {width}")
    font, fs = cv2.FONT_HERSHEY_SIMPLEX, 0.42
    bar_h, gap = 18, 6
    label_w = min(width // 2, 12 + max(cv2.getTextSize(s, font, fs, 1)[0][0] for s in labels))
    top = 30 if title else 10
    h = top + len(labels) * (bar_h + gap) + (40 if xlabel else 24)
    img = np.full((h, width, 3), 255, np.uint8)
    x0, x1 = label_w, width - 70
    vmax = float(np.nanmax(vals)) if np.isfinite(vals).any() and np.nanmax(vals) > 0 else 1.0
    if title:
        cv2.putText(img, title, (8, 20), font, 0.5, (0, 0, 0), 1, cv2.LINE_AA)
    for i, (lab, v) in enumerate(zip(labels, vals)):
        y = top + i * (bar_h + gap)
        (tw, th), _ = cv2.getTextSize(lab, font, fs, 1)
        cv2.putText(img, lab, (x0 - 8 - tw, y + bar_h // 2 + th // 2), font, fs, (0, 0, 0), 1, cv2.LINE_AA)
        if np.isfinite(v):
            xe = int(round(x0 + max(v, 0) / vmax * (x1 - x0)))
            cv2.rectangle(img, (x0, y), (max(xe, x0 + 1), y + bar_h), (31, 119, 180), -1)
            txt = f"{v:.3g}"
        else:
            xe, txt = x0, "n/a"
        cv2.putText(img, txt, (xe + 4, y + bar_h // 2 + th // 2), font, fs, (0, 0, 0), 1, cv2.LINE_AA)
    yb = top + len(labels) * (bar_h + gap)
    cv2.line(img, (x0, top - 2), (x0, yb), (0, 0, 0), 1)
    cv2.line(img, (x0, yb), (x1, yb), (0, 0, 0), 1)
    for t in np.linspace(0, vmax, 5):
        x = int(round(x0 + t / vmax * (x1 - x0)))
        cv2.line(img, (x, yb), (x, yb + 4), (0, 0, 0), 1)
        s = f"{t:.2g}"
        (tw, th), _ = cv2.getTextSize(s, font, fs, 1)
        cv2.putText(img, s, (x - tw // 2, yb + 8 + th), font, fs, (0, 0, 0), 1, cv2.LINE_AA)
    if xlabel:
        (tw, th), _ = cv2.getTextSize(xlabel, font, fs, 1)
        cv2.putText(img, xlabel, ((x0 + x1) // 2 - tw // 2, h - 6), font, fs, (0, 0, 0), 1, cv2.LINE_AA)
    return img

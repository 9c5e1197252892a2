"""Stereo -> alignment -> correspondence -> fit: one capture to a fitted parametric face.

The chain of the paper (§2.1-2.7). Reads only the capture (never ``gt/``). The result is in the
left-camera frame (OpenCV axes), millimetres. Parallel and calibrated rigs are metric by their
baseline, and so is a general rig whose calib.json gives ``baseline_mm`` (how far the camera
moved). Otherwise the scale of a general rig is unknown and comes from a size prior: the
subject's face is assumed to have adult-norm size, measured by two cues (the spread of the five
key points and the width of the fitted surface); ``params.json`` ``scale_source`` names which.
The paper's skin-box scale is still computed and reported (``box_scale_factor``), not used:
a neck, hair or a skin-coloured board beside the face change the box.

Also the folder runs of the commands (capture folder in, output folder out, published with
:func:`workbench.io.staged_output`): :func:`reconstruct_folder` (with :class:`ReconstructionFiles`,
the one writer of a reconstruct folder) and :func:`stereo_folder`.
"""
from __future__ import annotations

import time
from pathlib import Path
from dataclasses import dataclass, field

import numpy as np

from workbench import log
from workbench.geometry import Similarity
from workbench.fit.alignment import box_scale, horn_similarity
from workbench.fit.deformation import FitConfig, FitResult, fit_template
from workbench.io import KEY_POINT_NAMES, Capture
from workbench.stereo.fill import FillPoints, fill_points
from workbench.stereo.two_view import SparseResult, StereoConfig, reconstruct_sparse, triangulate_raw
from workbench.template import Template, load_template
from workbench.types import StageError

# What the stages import inside their functions (so that importing one stage stays light) is loaded
# with the pipeline, so that a fresh process's first reconstruction times the method, not module
# loading (which on a machine without byte-code caches includes compiling them).
import cv2  # noqa: E402,F401
import scipy.optimize  # noqa: E402,F401
import scipy.sparse.csgraph  # noqa: E402,F401
import scipy.spatial  # noqa: E402,F401
import workbench.stereo.working  # noqa: E402,F401


@dataclass(frozen=True)
class ReconstructConfig:
    template: str = "full"             # "full" (468 vertices) or "paper" (186)
    stereo: StereoConfig = field(default_factory=StereoConfig)
    fit: FitConfig = field(default_factory=FitConfig)
    max_landmark_depth_ratio: float = 3.0  # landmarks deeper than this x their median are wrong


@dataclass(frozen=True, eq=False)
class Reconstruction:
    """A fitted face and everything measured on the way.

    vertices_cam_mm : (n, 3) fitted mesh, left-camera frame, mm (template connectivity)
    points_cam_mm   : (m, 3) the sparse corners in the same frame and unit
    fill_cam_mm     : (k, 3) the fill points (:mod:`workbench.stereo.fill`) the fit also used
    landmarks_cam_mm: (5, 3) triangulated key points (order io.KEY_POINT_NAMES)
    """

    template: Template
    sparse: SparseResult
    fit: FitResult
    vertices_cam_mm: np.ndarray
    points_cam_mm: np.ndarray
    landmarks_cam_mm: np.ndarray
    mm_per_stereo_unit: float
    scale_source: str
    alignment: dict
    timings_s: dict
    fill: FillPoints | None = None
    fill_cam_mm: np.ndarray = field(default_factory=lambda: np.zeros((0, 3)))


def build_config(matcher: str = "relaxation", fit: str = "fine", template: str = "full",
                 **fit_overrides) -> ReconstructConfig:
    """A ReconstructConfig from the pipeline's choices (matcher, fit mode, template variant)."""
    import dataclasses

    base = StereoConfig()
    stereo = dataclasses.replace(base, matching=dataclasses.replace(base.matching, method=matcher))
    return ReconstructConfig(template=template, stereo=stereo, fit=FitConfig(mode=fit, **fit_overrides))


def _outline(template: Template) -> np.ndarray:
    """Boundary vertices of the template (its face oval)."""
    return template.topology.boundary_vertices


def _has_landmarks(capture_dir: Path) -> bool:
    capture_dir = Path(capture_dir)
    if not (capture_dir / "calib.json").exists() and (capture_dir / "capture").is_dir():
        capture_dir = capture_dir / "capture"
    return (capture_dir / "landmarks.json").is_file()


def read_capture_landmarks(capture_dir, landmarks: str | None = None):
    """(Capture, AutoLandmarks or None): a capture folder with its five key points.

    ``landmarks``: "file" (the capture's landmarks.json), "auto" (found in both images,
    :mod:`workbench.acquire.landmarks_auto`; needs ``pip install 'workbench[auto]'``) or None (file
    when the capture has one, else auto). The ImportError of a missing extra names it.
    """
    from workbench import io

    capture_dir = Path(capture_dir)
    missing = landmarks is None and not _has_landmarks(capture_dir)
    landmarks = ("auto" if missing else "file") if landmarks is None else landmarks
    if landmarks == "file":
        return io.read_capture(capture_dir), None
    if landmarks != "auto":
        raise ValueError(f"landmarks must be one of ['auto', 'file'] or None; got {landmarks!r}")
    from workbench.acquire.landmarks_auto import read_capture_auto

    try:
        return read_capture_auto(capture_dir)
    except ImportError as exc:
        if missing:
            raise ImportError(f"{capture_dir} has no landmarks.json, so the five key points must be found "
                              f"automatically, and {exc}") from exc
        raise


def align_template(template: Template, capture: Capture, sparse: SparseResult,
                   config: ReconstructConfig) -> tuple[Similarity, np.ndarray, float, str, dict]:
    """Horn similarity from the five landmarks (§2.5); the paper's skin-box scale is reported.

    Returns (cam_from_template in mm, landmarks in mm, mm per stereo unit, scale source, report).
    """
    lm = triangulate_raw(sparse, capture.landmarks_left_px, capture.landmarks_right_px)
    if not np.all(np.isfinite(lm)) or np.any(lm[:, 2] <= 0):
        bad = [n for n, z in zip(KEY_POINT_NAMES, lm[:, 2]) if not (np.isfinite(z) and z > 0)]
        raise StageError("alignment", f"landmarks {bad} triangulate behind the camera or at infinity "
                         f"(Z = {np.round(lm[:, 2], 3).tolist()}); check landmarks.json left/right points")
    z = lm[:, 2]
    if z.max() > config.max_landmark_depth_ratio * np.median(z):
        raise StageError("alignment", f"landmark depths {np.round(z, 3).tolist()} are inconsistent "
                         "(one is far behind the others); check landmarks.json")
    src = template.key_point_array(KEY_POINT_NAMES)
    T = horn_similarity(src, lm)
    if np.linalg.det(T.R) < 0.5:
        raise StageError("alignment", "Horn alignment is degenerate (no proper rotation)")
    centre = src.mean(0)
    skin = getattr(sparse.skin_left, "working", sparse.skin_left)  # the box of the working image
    f_box = box_scale(template.vertices_mm, T, sparse.geometry.K_left, skin.box_px, centre,
                      outline=_outline(template))
    residual = np.linalg.norm(T.apply(src) - lm, axis=1)
    if sparse.metric:
        mm_per_unit = 1.0
        source = {"parallel": "calibrated baseline (parallel rig)", "calibrated": "calibrated baseline (calibrated rig)",
                  "general": "baseline_mm of calib.json (general rig)"}[capture.calib.rig]
    else:
        # provisional: the five key points are assumed as far apart as the template's (adult
        # norms); reconstruct() then refines the scale from the fitted face's width
        mm_per_unit = 1.0 / T.scale
        source = "size prior: key-point spread (general rig: stereo scale unknown)"
    report = {
        "horn_scale": T.scale,
        "box_scale_factor": f_box,
        "horn_scale_mm": T.scale * mm_per_unit,
        "box_scale_mm": T.scale * f_box * mm_per_unit,
        "scale_used": source,
        "landmark_residual_mm": (residual * mm_per_unit).tolist(),
    }
    T_mm = Similarity(T.R, T.t * mm_per_unit, T.scale * mm_per_unit)
    return T_mm, lm * mm_per_unit, mm_per_unit, source, report


def reconstruct(capture: Capture, config: ReconstructConfig = ReconstructConfig()) -> Reconstruction:
    """Run the whole chain on one capture; StageError names the stage that could not proceed."""
    timings = {}
    t0 = time.perf_counter()
    template = load_template(config.template)
    sparse = reconstruct_sparse(capture, config.stereo, template)
    timings.update({f"stereo.{k}": v for k, v in sparse.timings_s.items()})
    timings["stereo"] = time.perf_counter() - t0

    t1 = time.perf_counter()
    T, lm_mm, mm_per_unit, source, report = align_template(template, capture, sparse, config)
    timings["alignment"] = time.perf_counter() - t1
    log.info("alignment: scale %.4f (%s), box factor %.3f", T.scale, source, report["box_scale_factor"])

    fill = None
    if config.stereo.fill.enabled:
        fill = fill_points(sparse, config.stereo.fill, config.stereo.matching)
        timings["stereo.fill"] = fill.seconds
        log.info("fill: %d points where no corner is%s", len(fill.points_cam),
                 f" ({fill.stats['skipped']})" if "skipped" in fill.stats else "")
    fill_mm = (fill.points_cam if fill is not None else np.zeros((0, 3))) * mm_per_unit
    pts_mm = sparse.points_cam * mm_per_unit
    t2 = time.perf_counter()
    weights = np.r_[np.ones(len(pts_mm)), np.full(len(fill_mm), config.stereo.fill.weight)]
    fields = None
    if config.fit.expression:
        from workbench.affect.library import EMOTION_NAMES, load_library

        lib = load_library(template.variant)
        fields = {e: lib.displacement_mm(e) for e in EMOTION_NAMES if e != "neutral"}
    fit = fit_template(template, np.vstack([pts_mm, fill_mm]), T, config.fit, landmarks_cam=lm_mm,
                       point_weights=weights, expression_fields=fields)
    if not sparse.metric:
        c, cues = _size_prior_correction(template, fit)
        report["scale_cues_mm_per_unit"] = {k: v * mm_per_unit for k, v in cues.items()}
        fit, pts_mm, lm_mm, fill_mm = _rescaled(fit, c), pts_mm * c, lm_mm * c, fill_mm * c
        mm_per_unit *= c
        source = ("size prior: geometric mean of the key-point spread and the fitted face width "
                  "(general rig without baseline_mm: stereo scale unknown; adult norms, ~4 % per SD)")
        report["scale_used"] = source
    timings["fit"] = time.perf_counter() - t2
    timings["total"] = time.perf_counter() - t0
    return Reconstruction(template, sparse, fit, fit.vertices_cam, pts_mm, lm_mm, mm_per_unit, source, report, timings,
                          fill, fill_mm)


# full-template vertices at the two ends of the face width at eye level (MediaPipe canonical face)
FACE_WIDTH_VERTICES = (234, 454)


def _size_prior_correction(template: Template, fit: FitResult) -> tuple[float, dict]:
    """Scale factor for a general-rig fit from the size prior, and the cues it combines.

    Two cues of the face's size, each assuming adult norms (the template's size): the spread
    of the five key points (the provisional scale, factor 1) and the width of the fitted
    surface between :data:`FACE_WIDTH_VERTICES`. They err independently (expression moves the
    mouth corners; the width rests on the fitted cheeks), so their geometric mean is used.
    """
    idx = [int(np.flatnonzero(template.full_index == i)[0]) for i in FACE_WIDTH_VERTICES]
    w_prior = float(np.linalg.norm(template.vertices_mm[idx[0]] - template.vertices_mm[idx[1]]))
    w_fit = float(np.linalg.norm(fit.vertices_cam[idx[0]] - fit.vertices_cam[idx[1]]))
    width = w_prior / w_fit
    c = float(np.sqrt(width))
    return c, {"key_point_spread": 1.0, "face_width": width, "combined": c}


def _rescaled(fit: FitResult, c: float) -> FitResult:
    """The same fit with the camera frame scaled by ``c`` (template-frame shape unchanged)."""
    import dataclasses

    T = fit.cam_from_template
    neutral = None if fit.vertices_neutral_cam is None else fit.vertices_neutral_cam * c
    return dataclasses.replace(fit, vertices_cam=fit.vertices_cam * c, vertices_neutral_cam=neutral,
                               cam_from_template=Similarity(T.R, T.t * c, T.scale * c))


def params_json(rec: Reconstruction, capture: Capture, config: ReconstructConfig, out_dir=None) -> dict:
    """The ``params.json`` document of a reconstruction.

    ``capture_dir`` names the capture folder relative to ``out_dir`` (the folder params.json goes
    to; :func:`workbench.io.display_path`), so that no absolute path of this machine is
    written and a moved pair of folders still resolves; without ``out_dir``, its folder name.
    """
    import dataclasses

    from workbench.io import display_path

    fit = rec.fit
    last = fit.history[-1]
    return {
        "capture_dir": display_path(capture.path, out_dir) if out_dir is not None else capture.path.name,
        "template": rec.template.variant,
        "fit_mode": fit.mode,
        "units": "mm",
        "frame": "left camera (OpenCV: x right, y down, z forward)",
        "alpha": {n: float(a) for n, a in zip(rec.template.parameter_names, fit.alpha)},
        "alpha_clamped": list(fit.clamped),
        "expression": dict(fit.expression),
        "camera_from_template": fit.cam_from_template.to_json(),
        "camera_from_template_initial": rec.alignment,
        "scale_source": rec.scale_source,
        "mm_per_stereo_unit": rec.mm_per_stereo_unit,
        "stereo_metric": rec.sparse.metric,
        "fine_offsets_mm": {"max": float(np.linalg.norm(fit.offsets_mm, axis=1).max()),
                            "mean": float(np.linalg.norm(fit.offsets_mm, axis=1).mean())},
        "correspondence": {"matched": int(len(fit.correspondence.vertex_indices)),
                           "gated": int(fit.correspondence.n_gated),
                           "template_vertices": rec.template.n_vertices,
                           "sparse_points": int(len(rec.points_cam_mm)),
                           "fill_points": int(len(rec.fill_cam_mm))},
        "fill": None if rec.fill is None else rec.fill.stats,
        "residuals": {"rms_mm": last["rms_mm"], "rms_normal_mm": last["rms_normal_mm"],
                      "iterations": len(fit.history), "history": list(fit.history)},
        "stereo": {"stats": rec.sparse.stats, "check": rec.sparse.check,
                   "geometry": rec.sparse.geometry.to_json()},
        "config": dataclasses.asdict(config),
    }


# ----------------------------------------------------------------------------- the output folder

RESULT_FILES = ("face.ply", "sparse.ply", "fill.ply", "params.json", "timings.json", "face.obj", "face.mtl",
                "face_texture.png", "report.html", "landmarks.json", "landmarks.png", "neutral_view.png")
NEUTRAL_VIEW_FILE = "neutral_view.png"


def neutral_view(capture: Capture) -> tuple[np.ndarray, dict]:
    """(the capture's left image, its params.json entry): the sender's reference of the neutral face
    at the reconstruction's pose, kept with the reconstruction so that ``track`` calibrates its
    landmarks on it without the capture folder. The whole image, raw pixels: MediaPipe's landmarks
    on a crop of it moved by 1.1 px (median) on the dev captures, which moved the tracker's figures
    by several points."""
    cal = capture.calib
    return capture.left_rgb, {"file": NEUTRAL_VIEW_FILE, "image_size": [int(v) for v in cal.image_size_px],
                              "K": np.asarray(cal.K_left).tolist(), "dist": np.asarray(cal.dist_left).tolist(),
                              "note": "the capture's left image (raw pixels); the sender calibrates its landmarks "
                                      "on it (workbench.affect.video_tracking)"}


@dataclass(frozen=True, eq=False)
class ReconstructionFiles:
    """The files of a reconstruct folder, as arrays; :meth:`write` is the one writer of them
    (``workbench reconstruct`` and the benchmark's subject folders).

    vertices_cam_mm : (n, 3) float64, fitted mesh, left-camera frame (OpenCV), mm -> face.ply
    faces           : (m, 3) int64, template connectivity
    points_cam_mm   : (k, 3) float64, sparse points, same frame and unit -> sparse.ply
    colors_rgb      : (k, 3) uint8, left-image colour of each sparse point
    params          : dict, the ``params.json`` document (:func:`params_json`)
    timings_s       : dict, seconds per stage (-> timings.json, ``"units": "s"``)
    textured        : workbench.texture.texturing.TexturedMesh or None -> face.obj / .mtl / _texture.png
    fill_cam_mm     : (j, 3) fill points the fit used, same frame, or None (no fill.ply)
    fill_colors_rgb : (j, 3) uint8 or None
    """

    vertices_cam_mm: np.ndarray
    faces: np.ndarray
    points_cam_mm: np.ndarray
    colors_rgb: np.ndarray
    params: dict
    timings_s: dict
    textured: object = None
    fill_cam_mm: np.ndarray | None = None
    fill_colors_rgb: np.ndarray | None = None

    @classmethod
    def of(cls, rec: Reconstruction, params: dict, timings_s: dict, textured=None, fill: bool = True):
        """The files of ``rec``; ``fill`` False leaves fill.ply out."""
        return cls(rec.vertices_cam_mm, rec.template.faces, rec.points_cam_mm, rec.sparse.colors_rgb, params,
                   timings_s, textured, rec.fill_cam_mm if fill else None,
                   None if rec.fill is None or not fill else rec.fill.colors_rgb)

    def write(self, folder, t_start: float | None = None) -> None:
        """Write the files into ``folder`` (timings.json last). ``timings_s`` gains
        ``texture_files`` (writing the textured OBJ) and, with ``t_start`` (a perf_counter
        value), ``reconstruct_with_outputs``: from ``t_start`` to the mesh files written."""
        from workbench import io
        from workbench import meshio

        folder = Path(folder)
        meshio.write_ply_mesh(folder / "face.ply", self.vertices_cam_mm, self.faces,
                          comment="fitted face; left camera frame (OpenCV), mm; template vertex order")
        meshio.write_ply_points(folder / "sparse.ply", self.points_cam_mm, self.colors_rgb)
        if self.fill_cam_mm is not None:
            meshio.write_ply_points(folder / "fill.ply", self.fill_cam_mm, self.fill_colors_rgb)
        if self.textured is not None:
            from workbench.texture.obj_files import write_textured_obj

            t0, t = time.perf_counter(), self.textured
            write_textured_obj(folder, t.vertices, t.faces, t.uvs, t.texture_rgb)
            self.timings_s["texture_files"] = time.perf_counter() - t0
        if t_start is not None:
            self.timings_s["reconstruct_with_outputs"] = time.perf_counter() - t_start
        io.write_json(folder / "params.json", self.params)
        io.write_json(folder / "timings.json", {"units": "s", **self.timings_s})


def reconstruct_folder(capture_dir, out_dir, matcher: str = "relaxation", fit: str = "fine", template: str = "full",
                       texture: bool = True, report: bool = True, landmarks: str | None = None) -> dict:
    """Reconstruct the capture in ``capture_dir`` into the folder ``out_dir`` (``workbench
    reconstruct``); returns params.json's content. Raises StageError / CaptureError.

    ``landmarks``: "file" (landmarks.json), "auto" (detected) or None (file when the capture
    has one, else auto). The files (:data:`RESULT_FILES`) appear only when every stage succeeded,
    replacing an earlier run's (:func:`workbench.io.staged_output`).
    """
    from workbench import io

    out_dir = Path(out_dir)
    config = build_config(matcher, fit, template)
    t_lm = time.perf_counter()
    capture, auto = read_capture_landmarks(capture_dir, landmarks)
    t_lm = time.perf_counter() - t_lm
    if auto is not None:
        log.info("landmarks: found by %s (%d of 5 matched between the views) in %.2f s", auto.detector,
                 int(auto.refined.sum()), t_lm)
    t0 = time.perf_counter()
    rec = reconstruct(capture, config)
    params = params_json(rec, capture, config, out_dir)
    params["landmarks_source"] = "capture landmarks.json" if auto is None else f"automatic: {auto.detector}"
    timings = dict(rec.timings_s)
    textured = None
    if texture:
        from workbench.texture import texturing

        t1 = time.perf_counter()
        textured = texturing.texture_reconstruction(rec, capture)
        # "texture" is the bake (in memory), as bench_render measures it; writing the files apart
        timings["texture"] = time.perf_counter() - t1
    if auto is not None:
        timings["landmarks_auto"] = t_lm
    view, params["neutral_view"] = neutral_view(capture)
    with io.staged_output(out_dir, (*RESULT_FILES, "error.json")) as tmp:
        ReconstructionFiles.of(rec, params, timings, textured).write(tmp, t_start=t0)
        io.write_image_rgb(tmp / NEUTRAL_VIEW_FILE, view)
        if auto is not None:
            from workbench.acquire.landmarks_auto import landmarks_json, overlay_image

            io.write_json(tmp / "landmarks.json", landmarks_json(auto))
            io.write_image_rgb(tmp / "landmarks.png", overlay_image(capture.left_rgb, capture.right_rgb, auto))
        if report:
            from workbench.report.pages import reconstruct_report

            reconstruct_report(tmp, rec, capture, params, timings)
    return params


# ----------------------------------------------------------------------------- the stereo folder

def matches_json(result: SparseResult) -> dict:
    """matches.json of a stereo result: pixel pairs, scores, epipolar and reprojection errors."""
    return {
        "units": "px; integer (u, v) is a pixel centre",
        "check": result.check,
        "F": None if result.F is None else result.F.tolist(),
        "F_convention": "x_right^T F x_left = 0 (pixels)",
        "epipolar_error": "|v_left - v_right| (rectified)" if result.F is None else "Sampson distance (px)",
        "matches": [
            {"uv_left": [round(float(a), 3) for a in l], "uv_right": [round(float(a), 3) for a in r],
             "ncc": round(float(c), 4), "score": float(s), "epipolar_error_px": round(float(e), 4),
             "reprojection_error_px": round(float(p), 4)}
            for l, r, c, s, e, p in zip(result.uv_left_px, result.uv_right_px, result.match_ncc,
                                        result.match_score, result.epipolar_error_px, result.reprojection_error_px)
        ],
    }


def stereo_json(capture: Capture, result: SparseResult, config: StereoConfig, out_dir: Path) -> dict:
    """stereo.json of a stereo result; the capture named relative to ``out_dir``."""
    import dataclasses

    from workbench.io import display_path

    return {
        "capture": display_path(capture.path, out_dir),  # no absolute path of this machine
        "rig": capture.calib.rig,
        "units": ("mm, left-camera frame" if result.metric else
                  "unit baseline (|T| = 1), left-camera frame: the scale of a general pair is unknown; "
                  "the alignment stage fixes it"),
        "n_points": int(len(result.points_cam)),
        "stats": result.stats,
        "skin": {"left": result.skin_left.to_json(), "right": result.skin_right.to_json()},
        "geometry": result.geometry.to_json(),
        "depth_comparison": result.depth_comparison,
        "timings_s": result.timings_s,
        "config": dataclasses.asdict(config),
    }


STEREO_RESULT_FILES = (  # the files stereo_folder writes besides the figures
    "sparse.ply", "matches.json", "stereo.json", "report.html")


def stereo_folder(capture_dir, out_dir, matcher: str = "relaxation") -> Path:
    """The stereo front end of ``capture_dir`` into the folder ``out_dir`` (``workbench stereo``:
    sparse.ply, matches.json, stereo.json, the figures and report.html, replacing everything of an
    earlier run there, only once everything succeeded); returns ``out_dir`` resolved."""
    import dataclasses

    from workbench import io
    from workbench import meshio
    from workbench.stereo import matching
    from workbench.stereo import two_view as stereo

    capture = io.read_capture(capture_dir)
    config = stereo.StereoConfig(matching=dataclasses.replace(matching.MatchingConfig(), method=matcher))
    result = stereo.reconstruct_sparse(capture, config)
    log.info("%s: %d points (%s)", capture_dir, len(result.points_cam), result.stats)

    out_dir = Path(out_dir).resolve()
    with io.staged_output(out_dir, stale=("*",)) as tmp:
        meshio.write_ply_points(tmp / "sparse.ply", result.points_cam, result.colors_rgb)
        io.write_json(tmp / "matches.json", matches_json(result))
        io.write_json(tmp / "stereo.json", stereo_json(capture, result, config, out_dir))
        from workbench.report.pages import stereo_page

        page = stereo_page(tmp, capture, result, dataclasses.asdict(config))
        page.add_timings(result.timings_s)
        page.add_config(dataclasses.asdict(config))
        page.write(tmp)
    return out_dir

"""Camera and stereo-rig calibration from views of a planar board (paper §2.1).

The paper calibrated its rig with Bouguet's Camera Calibration Toolbox; this is the same method
(Zhang's planar calibration followed by a joint stereo refinement) through OpenCV:

1. :func:`~workbench.acquire.board_detection.detect_board` finds the board's inner corners in one grey image: a chessboard with
   ``findChessboardCornersSB`` (sub-pixel, measured 0.04 px median error on the shared
   ``calib_dev`` set against 0.07 px for ``findChessboardCorners`` + ``cornerSubPix``), falling
   back to the classic detector; or a ChArUco board with OpenCV's aruco module. Corners are put in
   one canonical order so that both views of a pair agree (:func:`~workbench.acquire.board_detection.canonical_grid_order`).
2. :func:`calibrate_camera`: ``calibrateCamera`` per camera with a distortion model of
   :data:`DISTORTION_MODELS` (default ``"auto"``, below); every model's held-out reprojection error
   (K-fold over views) and predicted field uncertainty are measured for the report.
3. :func:`calibrate_stereo`: ``stereoCalibrate`` on the views seen by both cameras, refining
   intrinsics and extrinsics jointly (default; against fixed intrinsics it halved the focal-length
   error and cut the baseline error on synthetic rigs, README) or with intrinsics fixed, giving
   ``X_right = R X_left + t`` (mm).

Choosing the distortion model. A radial polynomial is only constrained where boards were seen;
beyond them it extrapolates freely: a free k3 bent the image corners by 3 px on the shared
``calib_dev`` rig family, and on synthetic boards covering the central 60 % of the image a free k2
did so by 4 px. The held-out reprojection error cannot see this (it is measured where boards
are; models differed by 1-3 % there). ``"auto"`` therefore propagates the intrinsics' covariance to
the distortion field over the whole image (:func:`field_uncertainty_px`) and takes the richest
radial order (k1, k1 k2, k1 k2 k3; tangential p1 p2 always) whose predicted field uncertainty
stays small (:func:`select_distortion_model`). With boards reaching the image corners this gives
k1 k2 p1 p2 (k3 = 0, Bouguet's default); with poor coverage or few views, k1 p1 p2. A richer model
that fits held-out views significantly better is reported as a warning with advice.
:func:`distortion_field` measures the pixel displacement a model adds over the whole image, to
compare models against each other and against the truth.

Units: mm for the board and the extrinsics, pixels for images (integer = pixel centre), OpenCV
camera frames (x right, y down, z forward), distortion ``[k1, k2, p1, p2, k3]``.

Examples
--------
>>> board = BoardSpec.parse("9x6", 25.0)
>>> board.inner_corners, board.object_points_mm()[10].tolist()
((9, 6), [25.0, 25.0, 0.0])
"""
from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass, field

import numpy as np

from workbench import _checks
from workbench.conversions import undistort_normalized
from workbench.types import StageError

BOARD_KINDS = ("chessboard", "charuco")
DETECTORS = ("auto", "sb", "classic")
STEREO_MODES = ("fix_intrinsics", "refine")
# name -> (estimated coefficients, description); order = increasing complexity
DISTORTION_MODELS = {
    "none": ((), "pinhole, no distortion"),
    "k1": (("k1",), "one radial term"),
    "k1p": (("k1", "p1", "p2"), "one radial + two tangential terms"),
    "k1k2": (("k1", "k2"), "two radial terms"),
    "k1k2p": (("k1", "k2", "p1", "p2"), "two radial + two tangential terms, k3 = 0 (Bouguet's default)"),
    "k1k2k3p": (("k1", "k2", "p1", "p2", "k3"), "OpenCV's full 5-term model (free k3)"),
}
MODEL_CHOICES = tuple(DISTORTION_MODELS) + ("auto",)


# ----------------------------------------------------------------------------- types


@dataclass(frozen=True)
class BoardSpec:
    """A planar calibration board.

    inner_corners : (cols, rows) inner corners (a board of 10 x 7 squares has 9 x 6)
    square_mm     : side of one square, mm
    kind          : "chessboard" or "charuco"
    marker_mm     : ChArUco marker side, mm (default 0.7 * square_mm)
    dictionary    : ChArUco marker dictionary, an OpenCV ``cv2.aruco.DICT_*`` name

    Board frame: inner corner (i, j) is at (square_mm * i, square_mm * j, 0) mm, corner index
    ``j * cols + i``; z points into the board.
    """

    inner_corners: tuple[int, int]
    square_mm: float
    kind: str = "chessboard"
    marker_mm: float | None = None
    dictionary: str = "DICT_5X5_100"

    def __post_init__(self):
        _checks.check_choice(self.kind, "board kind", BOARD_KINDS)
        c = self.inner_corners
        if not (isinstance(c, tuple) and len(c) == 2 and all(isinstance(x, (int, np.integer)) for x in c)):
            raise ValueError(f"inner_corners must be a (cols, rows) tuple of integers; got {c!r}")
        if min(c) < 2:
            raise ValueError(f"inner_corners must both be >= 2; got {c}")
        if self.kind == "chessboard" and c[0] == c[1]:
            raise ValueError(f"a square grid of inner corners ({c[0]}x{c[1]}) has no defined orientation; "
                             "use a board with different counts, e.g. 9x6")
        if not (math.isfinite(self.square_mm) and self.square_mm > 0):
            raise ValueError(f"square_mm must be a positive number of millimetres; got {self.square_mm!r}")
        if self.kind == "charuco":
            if self.marker_mm is None:
                object.__setattr__(self, "marker_mm", 0.7 * self.square_mm)
            if not 0 < self.marker_mm < self.square_mm:
                raise ValueError(f"marker_mm must lie in (0, square_mm = {self.square_mm}); got {self.marker_mm}")

    @classmethod
    def parse(cls, text: str, square_mm: float, **kw) -> "BoardSpec":
        """Board from a ``"COLSxROWS"`` inner-corner string, e.g. ``"9x6"``."""
        parts = str(text).lower().replace("×", "x").split("x")
        try:
            cols, rows = (int(p) for p in parts)
        except ValueError:
            raise ValueError(f"board must be COLSxROWS inner corners such as '9x6'; got {text!r}") from None
        return cls((cols, rows), float(square_mm), **kw)

    @property
    def n_corners(self) -> int:
        return self.inner_corners[0] * self.inner_corners[1]

    @property
    def orientation_ambiguous(self) -> bool:
        """True when the chessboard looks the same turned by 180° (cols + rows even)."""
        return self.kind == "chessboard" and sum(self.inner_corners) % 2 == 0

    def object_points_mm(self) -> np.ndarray:
        """(cols * rows, 3) float64 board-frame corner positions in corner-index order."""
        cols, rows = self.inner_corners
        jj, ii = np.mgrid[0:rows, 0:cols]
        pts = np.stack([ii.ravel(), jj.ravel(), np.zeros(cols * rows)], -1) * self.square_mm
        return pts.astype(np.float64)

    def opencv_charuco(self):
        """The matching ``cv2.aruco.CharucoBoard``; ImportError naming the need when aruco is missing."""
        import cv2

        if not hasattr(cv2, "aruco"):
            raise ImportError("ChArUco boards need OpenCV's aruco module, which this OpenCV wheel lacks "
                              "(opencv-python-headless >= 4.7 has it)")
        name = self.dictionary
        if not name.startswith("DICT_") or not hasattr(cv2.aruco, name):
            raise ValueError(f"dictionary must name a cv2.aruco dictionary such as 'DICT_5X5_100'; got {name!r}")
        d = cv2.aruco.getPredefinedDictionary(getattr(cv2.aruco, name))
        cols, rows = self.inner_corners
        return cv2.aruco.CharucoBoard((cols + 1, rows + 1), self.square_mm, self.marker_mm, d)

    def to_json(self) -> dict:
        d = {"kind": self.kind, "inner_corners": list(self.inner_corners), "square_mm": self.square_mm}
        if self.kind == "charuco":
            d.update(marker_mm=self.marker_mm, dictionary=self.dictionary)
        return d


@dataclass(frozen=True)
class CalibrationConfig:
    detector: str = "auto"               # "sb" (findChessboardCornersSB), "classic" (+ cornerSubPix), or SB then classic
    subpix_window_px: int = 5            # cornerSubPix half-window for the classic detector (11 x 11 window)
    min_charuco_corners: int = 8         # fewer ChArUco corners in a view: the view is not used
    distortion_model: str = "auto"       # a key of DISTORTION_MODELS, or "auto": see select_distortion_model
    max_field_std_p95_px: float = 0.15   # "auto": a model's predicted field uncertainty (1 sigma, p95 over the
    max_field_std_px: float = 0.3        #   image) and its worst point must stay below these (see select_distortion_model)
    heldout_alpha: float = 1e-3          # significance for the held-out under-fitting warning
    heldout_folds: int = 5               # K-fold over views for the held-out reprojection error
    compare_models: bool = True          # measure every model's held-out error (for the report)
    stereo_mode: str = "refine"          # joint refinement: focal and baseline errors measured lower (README)
    min_views: int = 4                   # Zhang's method needs >= 3 views of a plane; 4 leaves one to spare

    def __post_init__(self):
        _checks.check_choice(self.detector, "detector", DETECTORS)
        _checks.check_choice(self.distortion_model, "distortion_model", MODEL_CHOICES)
        _checks.check_choice(self.stereo_mode, "stereo_mode", STEREO_MODES)
        if self.min_views < 3:
            raise ValueError(f"min_views must be >= 3 (planar calibration needs 3 views); got {self.min_views}")
        if self.heldout_folds < 2:
            raise ValueError(f"heldout_folds must be >= 2; got {self.heldout_folds}")


@dataclass(frozen=True, eq=False)
class BoardDetection:
    """Board corners found in one image.

    name             : the image's file name (no folder)
    corners_px       : (n, 2) float64, distorted pixel positions, integer = pixel centre
    ids              : (n,) int64 corner indices into :meth:`BoardSpec.object_points_mm`
    object_points_mm : (n, 3) float64, board frame
    method           : the detector that found it
    """

    name: str
    corners_px: np.ndarray
    ids: np.ndarray
    object_points_mm: np.ndarray
    method: str

    def __post_init__(self):
        n = len(self.corners_px)
        _checks.set_readonly(self, "corners_px", (-1, 2))
        _checks.set_readonly(self, "ids", (n,), np.int64)
        _checks.set_readonly(self, "object_points_mm", (n, 3))


@dataclass(frozen=True, eq=False)
class CameraCalibration:
    """Intrinsics of one camera.

    K                     : (3, 3) float64, px
    dist                  : (5,) float64, OpenCV [k1, k2, p1, p2, k3]
    image_size_px         : (width, height)
    rms_px                : RMS reprojection error over all corners of the used views, px
    per_view_rms_px       : (v,) float64, one per view in ``view_names`` order
    view_names            : image names of the used views
    R_cam_from_board      : (v, 3, 3) float64
    t_cam_from_board_mm   : (v, 3) float64
    distortion_model      : the model used (a key of DISTORTION_MODELS)
    model_stats           : model -> {"rms_px", "heldout_rms_px" (K-fold over views), "n_heldout"
                            (residuals), "field_std_p95_px", "field_std_max_px", "K", "dist"} for the
                            models measured (single-camera fits)
    coverage              : {"area": fraction of the image covered by boards,
                             "radial": largest corner radius seen / image corner radius}
    field_std_px          : (gh, gw) float64, 1-sigma uncertainty of the chosen model's distortion field
                            on the 20 px grid of :func:`distortion_field` (px)
    warnings              : advice on weak data (few views, a model the coverage cannot support)
    """

    K: np.ndarray
    dist: np.ndarray
    image_size_px: tuple[int, int]
    rms_px: float
    per_view_rms_px: np.ndarray
    view_names: tuple[str, ...]
    R_cam_from_board: np.ndarray
    t_cam_from_board_mm: np.ndarray
    distortion_model: str
    model_stats: dict = field(default_factory=dict)
    coverage: dict = field(default_factory=dict)
    field_std_px: np.ndarray | None = None
    warnings: tuple[str, ...] = ()

    def __post_init__(self):
        v = len(self.view_names)
        _checks.set_readonly(self, "K", (3, 3))
        _checks.set_readonly(self, "dist", (5,))
        _checks.set_readonly(self, "per_view_rms_px", (v,))
        _checks.set_readonly(self, "R_cam_from_board", (v, 3, 3))
        _checks.set_readonly(self, "t_cam_from_board_mm", (v, 3))

    @property
    def camera(self):
        """The calibrated camera as a :class:`workbench.camera.Camera` (its own frame the world)."""
        from workbench.camera import Camera

        return Camera(self.K, image_size_px=self.image_size_px, dist_coeffs=self.dist, name="calibrated camera")

    def to_json(self) -> dict:
        return {
            "K": self.K.tolist(), "dist": self.dist.tolist(), "distortion_model": self.distortion_model,
            "rms_px": self.rms_px, "n_views": len(self.view_names),
            "per_view_rms_px": dict(zip(self.view_names, np.round(self.per_view_rms_px, 4).tolist())),
            "model_stats": self.model_stats, "coverage": self.coverage,
        }


@dataclass(frozen=True, eq=False)
class StereoCalibration:
    """A calibrated two-camera rig.

    left, right          : CameraCalibration (after the stereo step: refined if stereo_mode = "refine")
    R_right_from_left    : (3, 3) float64
    t_right_from_left_mm : (3,) float64; ``X_right = R X_left + t``
    rms_px               : stereo RMS reprojection error over both views of all pairs, px
    per_view_rms_px      : (v, 2) float64, [left, right] per pair in ``view_names`` order
    view_names           : pair names (the suffix shared by ``left_*`` / ``right_*``)
    stereo_mode          : "fix_intrinsics" or "refine"
    """

    left: CameraCalibration
    right: CameraCalibration
    R_right_from_left: np.ndarray
    t_right_from_left_mm: np.ndarray
    rms_px: float
    per_view_rms_px: np.ndarray
    view_names: tuple[str, ...]
    stereo_mode: str

    def __post_init__(self):
        _checks.set_readonly(self, "R_right_from_left", (3, 3))
        _checks.set_readonly(self, "t_right_from_left_mm", (3,))
        _checks.set_readonly(self, "per_view_rms_px", (len(self.view_names), 2))

    @property
    def baseline_mm(self) -> float:
        return float(np.linalg.norm(self.t_right_from_left_mm))


@dataclass(frozen=True, eq=False)
class DistortionField:
    """The pixel displacement a lens model adds, on a grid over the whole image.

    u_px, v_px      : (gw,), (gh,) float64 grid columns / rows (raw image pixels, including the
                      image's border pixels)
    displacement_px : (gh, gw, 2) float64, raw pixel minus the ideal (undistorted, same K) pixel
    """

    u_px: np.ndarray
    v_px: np.ndarray
    displacement_px: np.ndarray

    def __post_init__(self):
        _checks.set_readonly(self, "u_px", (-1,))
        _checks.set_readonly(self, "v_px", (-1,))
        _checks.set_readonly(self, "displacement_px", (len(self.v_px), len(self.u_px), 2))


def rounded(a, nd: int = 6) -> list:
    """``a`` as nested lists rounded to ``nd`` decimals (the JSON outputs' precision)."""
    return np.round(np.asarray(a, np.float64), nd).tolist()


# ----------------------------------------------------------------------------- single camera


def _model_flags(model: str) -> int:
    import cv2

    free = set(DISTORTION_MODELS[model][0])
    flags = 0
    if "k1" not in free:
        flags |= cv2.CALIB_FIX_K1
    if "k2" not in free:
        flags |= cv2.CALIB_FIX_K2
    if "k3" not in free:
        flags |= cv2.CALIB_FIX_K3
    if "p1" not in free:
        flags |= cv2.CALIB_ZERO_TANGENT_DIST
    return flags


def _calibrate(obj, img, image_size, model):
    import cv2

    K0 = np.eye(3)
    d0 = np.zeros(5)
    crit = (cv2.TERM_CRITERIA_COUNT | cv2.TERM_CRITERIA_EPS, 200, 1e-12)
    rms, K, dist, rvecs, tvecs, _, _, per_view = cv2.calibrateCameraExtended(
        obj, img, image_size, K0, d0, flags=_model_flags(model), criteria=crit)
    return float(rms), K, np.asarray(dist, np.float64).reshape(-1)[:5], rvecs, tvecs, np.asarray(per_view).reshape(-1)


def _heldout_rms(obj, img, image_size, model, folds, rng_seed=0) -> tuple[float, int]:
    """RMS reprojection error of held-out views (pose by solvePnP, intrinsics from the other folds)."""
    import cv2

    n = len(obj)
    k = min(folds, n)
    order = np.random.default_rng(rng_seed).permutation(n)
    sq, count = 0.0, 0
    for f in range(k):
        test = order[f::k]
        train = np.setdiff1d(order, test)
        if len(train) < 3:
            continue
        _, K, dist, _, _, _ = _calibrate([obj[i] for i in train], [img[i] for i in train], image_size, model)
        for i in test:
            ok, rvec, tvec = cv2.solvePnP(obj[i], img[i], K, dist, flags=cv2.SOLVEPNP_ITERATIVE)
            if not ok:
                continue
            rvec, tvec = cv2.solvePnPRefineLM(obj[i], img[i], K, dist, rvec, tvec)
            proj, _ = cv2.projectPoints(obj[i], rvec, tvec, K, dist)
            e = proj.reshape(-1, 2) - img[i].reshape(-1, 2)
            sq += float((e ** 2).sum())
            count += len(e)
    return (math.sqrt(sq / count) if count else float("nan")), 2 * count


_PARAM_NAMES = ("fx", "fy", "cx", "cy", "k1", "k2", "p1", "p2", "k3")


def _free_params(model: str) -> list[int]:
    """Indices into _PARAM_NAMES of the parameters a model estimates."""
    free = DISTORTION_MODELS[model][0]
    return [0, 1, 2, 3] + [4 + ("k1", "k2", "p1", "p2", "k3").index(c) for c in free]


def intrinsics_covariance(obj, img, K, dist, rvecs, tvecs, model: str) -> np.ndarray:
    """Covariance of the free intrinsics of ``model`` (order :data:`_PARAM_NAMES`, fixed ones 0).

    First-order propagation of the residual noise through the full bundle of views: per view
    the projection Jacobian of ``cv2.projectPoints`` (rotation, translation, f, c, distortion);
    the views' poses are eliminated by the Schur complement; sigma^2 is estimated from the
    residuals. Returns (9, 9) float64, px^2 / px units as in K and dist.
    """
    import cv2

    free = _free_params(model)
    m = len(free)
    S = np.zeros((m, m))
    sq, n_res = 0.0, 0
    for o, i, r, t in zip(obj, img, rvecs, tvecs):
        proj, J = cv2.projectPoints(np.asarray(o, np.float64), r, t, K, dist)
        res = proj.reshape(-1, 2) - np.asarray(i, np.float64).reshape(-1, 2)
        sq += float((res ** 2).sum())
        n_res += res.size
        Je = J[:, :6]                                            # (2n, 6) this view's pose
        Ji = J[:, 6:15][:, free]                                 # (2n, m) shared intrinsics
        Hee = Je.T @ Je
        Hie = Ji.T @ Je
        S += Ji.T @ Ji - Hie @ np.linalg.solve(Hee, Hie.T)
    dof = max(n_res - m - 6 * len(obj), 1)
    sigma2 = sq / dof
    cov = np.zeros((9, 9))
    try:
        cov[np.ix_(free, free)] = sigma2 * np.linalg.inv(S)
    except np.linalg.LinAlgError:
        cov[np.ix_(free, free)] = np.inf
    return cov


def field_uncertainty_px(K, dist, cov: np.ndarray, image_size, step_px: float = 20.0) -> np.ndarray:
    """1-sigma uncertainty of the distortion field (px, (gh, gw)) from the intrinsics' covariance.

    Where boards were seen the field is pinned by the corners; beyond them its uncertainty
    grows with the polynomial's order: this is how far the model may extrapolate wrongly.
    """
    theta = np.array([K[0, 0], K[1, 1], K[0, 2], K[1, 2], *np.asarray(dist).reshape(-1)[:5]], np.float64)
    free = [k for k in range(9) if cov[k, k] > 0]
    base = distortion_field(K, dist, image_size, step_px)
    gh, gw = base.displacement_px.shape[:2]
    if not free:
        return np.zeros((gh, gw))
    if not np.all(np.isfinite(cov[np.ix_(free, free)])):
        return np.full((gh, gw), np.inf)
    J = np.zeros((gh * gw * 2, len(free)))
    for col, k in enumerate(free):
        h = 1e-3 if k < 4 else 1e-6                               # px for f, c; unitless for distortion
        fields = []
        for sgn in (1, -1):
            th = theta.copy()
            th[k] += sgn * h
            Kp = np.array([[th[0], K[0, 1], th[2]], [0, th[1], th[3]], [0, 0, 1]])
            fields.append(distortion_field(Kp, th[4:], image_size, step_px).displacement_px)
        J[:, col] = ((fields[0] - fields[1]) / (2 * h)).ravel()
    C = cov[np.ix_(free, free)]
    var = np.einsum("ij,jk,ik->i", J, C, J).reshape(gh, gw, 2).sum(-1)   # trace of each 2x2 covariance
    return np.sqrt(np.maximum(var, 0.0))


def board_coverage(detections: list[BoardDetection], K: np.ndarray, dist: np.ndarray,
                   image_size: tuple[int, int]) -> dict:
    """How much of the image the boards covered.

    Returns {"area": fraction of image pixels inside at least one view's board outline,
    "radial": largest normalised (undistorted) radius of any corner / that of the image corners}.
    """
    import cv2

    w, h = image_size
    mask = np.zeros((h // 4 + 1, w // 4 + 1), np.uint8)
    for d in detections:
        hull = cv2.convexHull((d.corners_px / 4).astype(np.float32)).astype(np.int32)
        cv2.fillConvexPoly(mask, hull, 1)
    all_px = np.vstack([d.corners_px for d in detections])
    r_seen = np.linalg.norm(undistort_normalized(all_px, K, dist), axis=1).max()
    img_corners = np.array([[0, 0], [w - 1, 0], [0, h - 1], [w - 1, h - 1]], float)
    r_img = np.linalg.norm(undistort_normalized(img_corners, K, dist), axis=1).max()
    return {"area": round(float(mask.mean()), 4), "radial": round(float(r_seen / r_img), 4)}


def calibrate_camera(detections: list[BoardDetection], image_size: tuple[int, int],
                     config: CalibrationConfig = CalibrationConfig(), camera: str = "camera") -> CameraCalibration:
    """Calibrate one camera from its board views (Zhang's method via ``calibrateCamera``).

    Parameters
    ----------
    detections : list of BoardDetection, one per view (at least ``config.min_views``)
    image_size : (width, height) px
    camera : name used in error messages ("left", "right")

    Raises StageError when there are too few views or a view holds too few corners.
    """
    if len(detections) < config.min_views:
        raise StageError("calibration", f"{camera}: a board was found in {len(detections)} image(s), need >= "
                         f"{config.min_views} (calibration.min_views); take more views of the board")
    obj = [d.object_points_mm.astype(np.float32) for d in detections]
    img = [d.corners_px.astype(np.float32).reshape(-1, 1, 2) for d in detections]
    for d in detections:
        if len(d.ids) < 6:
            raise StageError("calibration", f"{camera}: {d.name} has {len(d.ids)} board corners, need >= 6")
    if config.compare_models:
        models = list(DISTORTION_MODELS)
    elif config.distortion_model == "auto":
        models = list(AUTO_MODELS)
    else:
        models = [config.distortion_model]
    stats, fits = {}, {}
    for m in models:
        fits[m] = _calibrate(obj, img, image_size, m)
        rms, K, dist, rvecs, tvecs, _ = fits[m]
        std = field_uncertainty_px(K, dist, intrinsics_covariance(obj, img, K, dist, rvecs, tvecs, m), image_size)
        st = {"rms_px": round(rms, 5), "field_std_p95_px": round(float(np.percentile(std, 95)), 4),
              "field_std_max_px": round(float(std.max()), 4), "K": rounded(K), "dist": rounded(dist, 8)}
        if config.compare_models:
            ho, n_ho = _heldout_rms(obj, img, image_size, m, config.heldout_folds)
            st.update(heldout_rms_px=round(ho, 5), n_heldout=n_ho)
        stats[m] = st
        fits[m] = fits[m] + (std,)
    model = config.distortion_model
    if model == "auto":
        model = select_distortion_model(stats, config)
    rms, K, dist, rvecs, tvecs, per_view, std = fits[model]
    warnings = []
    if len(detections) < 10:
        warnings.append(f"{camera}: only {len(detections)} views; 10-20 views of the board at varied tilts "
                        "and positions reaching the image corners calibrate reliably")
    w = underfit_warning(stats, model, config)
    if w:
        warnings.append(f"{camera}: {w}")
    import cv2

    R = np.array([cv2.Rodrigues(r)[0] for r in rvecs])
    t = np.array([np.asarray(v).reshape(3) for v in tvecs])
    return CameraCalibration(
        K=K, dist=dist, image_size_px=tuple(int(x) for x in image_size), rms_px=rms, per_view_rms_px=per_view,
        view_names=tuple(d.name for d in detections), R_cam_from_board=R, t_cam_from_board_mm=t,
        distortion_model=model, model_stats=stats, coverage=board_coverage(detections, K, dist, image_size),
        field_std_px=std, warnings=tuple(warnings))


AUTO_MODELS = ("k1p", "k1k2p", "k1k2k3p")   # "auto" chooses the radial order; tangential terms always kept


def select_distortion_model(model_stats: dict, config: CalibrationConfig = CalibrationConfig()) -> str:
    """Choose the radial order of the distortion model (``"auto"``).

    The richest of :data:`AUTO_MODELS` whose distortion field the boards determine over the whole
    image: its predicted 1-sigma field uncertainty (the intrinsics' covariance propagated to the
    field, :func:`field_uncertainty_px`) is at most ``max_field_std_p95_px`` at the 95th percentile
    of a grid over the image and ``max_field_std_px`` at worst. A radial term the boards did not
    constrain (k3, or k2 when the boards stayed near the centre) fails this, since it
    extrapolates freely beyond them; ``"k1p"`` is the fallback. Tangential terms are second
    order like k1 and are always kept: dropping them biased the rotation on synthetic rigs.

    The thresholds are set from the synthetic study (README): the predicted uncertainty matched the
    measured field error at good coverage and underestimated it up to 5x at poor coverage.

    Examples
    --------
    >>> st = {m: {"field_std_p95_px": u, "field_std_max_px": 2 * u}
    ...       for m, u in [("k1p", 0.02), ("k1k2p", 0.07), ("k1k2k3p", 0.4)]}
    >>> select_distortion_model(st)
    'k1k2p'
    """
    chosen = AUTO_MODELS[0]
    for m in AUTO_MODELS[1:]:
        st = model_stats.get(m)
        if st and st["field_std_p95_px"] <= config.max_field_std_p95_px and st["field_std_max_px"] <= config.max_field_std_px:
            chosen = m
    return chosen


def underfit_warning(model_stats: dict, chosen: str, config: CalibrationConfig = CalibrationConfig()) -> str | None:
    """A message when a richer model fits held-out views significantly better than ``chosen``.

    Likelihood-ratio test on the held-out residuals (``n`` of them):
    ``n (rms_chosen^2 / rms_rich^2 - 1) > chi2_{1 - alpha}(extra terms)``. That happens when the
    lens needs a term the boards' coverage cannot pin down over the whole image.
    """
    from scipy.special import chdtri                             # chi-square inverse survival function

    a = model_stats.get(chosen, {})
    if "heldout_rms_px" not in a:
        return None
    n_chosen = len(DISTORTION_MODELS[chosen][0])
    for m, b in model_stats.items():
        extra = len(DISTORTION_MODELS[m][0]) - n_chosen
        if extra <= 0 or not set(DISTORTION_MODELS[chosen][0]) <= set(DISTORTION_MODELS[m][0]):
            continue
        lr = b["n_heldout"] * (a["heldout_rms_px"] ** 2 / b["heldout_rms_px"] ** 2 - 1)
        if lr > chdtri(extra, config.heldout_alpha):
            return (f"distortion model {m!r} fits held-out views significantly better than {chosen!r} "
                    f"({b['heldout_rms_px']:.4f} vs {a['heldout_rms_px']:.4f} px) but the boards do not pin its "
                    f"field down over the whole image (predicted 1-sigma {b['field_std_max_px']:.2f} px at worst): "
                    "add views with the board near the image corners")
    return None


# ----------------------------------------------------------------------------- stereo


def pair_detections(left: list[BoardDetection], right: list[BoardDetection], pair_names: list[str],
                    board: BoardSpec) -> list[tuple[str, BoardDetection, BoardDetection]]:
    """Match left/right detections of the same pair, keeping the corners both views saw.

    For chessboards whose pattern is symmetric under a 180° turn (cols + rows even), the right
    view's order is turned when its corner-0 -> last-corner direction opposes the left view's
    (both cameras of a rig are upright alike).
    """
    out = []
    for name, dl, dr in zip(pair_names, left, right):
        if dl is None or dr is None:
            continue
        if board.orientation_ambiguous:
            a = dl.corners_px[-1] - dl.corners_px[0]
            b = dr.corners_px[-1] - dr.corners_px[0]
            if a @ b < 0:
                dr = dataclasses.replace(dr, corners_px=dr.corners_px[::-1].copy())
        common, il, ir = np.intersect1d(dl.ids, dr.ids, return_indices=True)
        if len(common) < 6:
            continue
        dl = BoardDetection(dl.name, dl.corners_px[il], common, dl.object_points_mm[il], dl.method)
        dr = BoardDetection(dr.name, dr.corners_px[ir], common, dr.object_points_mm[ir], dr.method)
        out.append((name, dl, dr))
    return out


def calibrate_stereo(pairs: list[tuple[str, BoardDetection, BoardDetection]], left: CameraCalibration,
                     right: CameraCalibration, config: CalibrationConfig = CalibrationConfig(),
                     left_detections: list[BoardDetection] | None = None,
                     right_detections: list[BoardDetection] | None = None) -> StereoCalibration:
    """Rig extrinsics from board pairs seen by both cameras (``stereoCalibrate``).

    ``stereo_mode = "fix_intrinsics"`` keeps each camera's own calibration (which uses every view
    that camera saw); ``"refine"`` re-estimates intrinsics and extrinsics jointly, the same
    distortion model kept, and then re-poses each camera's views (``left_detections`` /
    ``right_detections``, default the paired ones) under the refined intrinsics so that the
    cameras' RMS and per-view errors describe the intrinsics returned. Raises StageError when
    fewer than ``min_views`` pairs remain.
    """
    import cv2

    if left_detections is None:
        left_detections = [dl for _, dl, _ in pairs]
    if right_detections is None:
        right_detections = [dr for _, _, dr in pairs]
    if len(pairs) < config.min_views:
        raise StageError("calibration", f"stereo: {len(pairs)} pair(s) with the board found in both images, need >= "
                         f"{config.min_views} (calibration.min_views)")
    obj = [dl.object_points_mm.astype(np.float32) for _, dl, _ in pairs]
    il = [dl.corners_px.astype(np.float32).reshape(-1, 1, 2) for _, dl, _ in pairs]
    ir = [dr.corners_px.astype(np.float32).reshape(-1, 1, 2) for _, _, dr in pairs]
    if config.stereo_mode == "fix_intrinsics":
        flags = cv2.CALIB_FIX_INTRINSIC
    else:
        # one set of flags serves both cameras: a term either camera's model leaves out stays at its
        # single-camera value (0 where unused) in both, so no camera gains a term it was not fitted with
        flags = cv2.CALIB_USE_INTRINSIC_GUESS | _model_flags(left.distortion_model) | _model_flags(right.distortion_model)
    crit = (cv2.TERM_CRITERIA_COUNT | cv2.TERM_CRITERIA_EPS, 200, 1e-12)
    out = cv2.stereoCalibrateExtended(
        obj, il, ir, left.K.copy(), left.dist.copy(), right.K.copy(), right.dist.copy(), left.image_size_px,
        np.eye(3), np.zeros((3, 1)), flags=flags, criteria=crit)
    rms, K1, d1, K2, d2, R, T = out[:7]
    per_view = np.asarray(out[-1]).reshape(-1, 2)
    if config.stereo_mode == "refine":
        left = with_intrinsics(left, K1, d1, left_detections)
        right = with_intrinsics(right, K2, d2, right_detections)
    return StereoCalibration(left, right, R, np.asarray(T, np.float64).reshape(3), float(rms), per_view,
                             tuple(n for n, _, _ in pairs), config.stereo_mode)


def with_intrinsics(cam: CameraCalibration, K: np.ndarray, dist: np.ndarray,
                    detections: list[BoardDetection]) -> CameraCalibration:
    """``cam`` with new intrinsics; views re-posed by PnP, RMS and per-view errors recomputed."""
    import cv2

    K = np.asarray(K, np.float64)
    dist = np.asarray(dist, np.float64).reshape(-1)[:5]
    by_name = {d.name: d for d in detections}
    Rs, ts, per_view, names = [], [], [], []
    sq, n = 0.0, 0
    for name, R0, t0 in zip(cam.view_names, cam.R_cam_from_board, cam.t_cam_from_board_mm):
        d = by_name.get(name)
        if d is None:
            continue
        rvec = cv2.Rodrigues(R0)[0]
        rvec, tvec = cv2.solvePnPRefineLM(d.object_points_mm, d.corners_px, K, dist, rvec, t0.reshape(3, 1).copy())
        proj, _ = cv2.projectPoints(d.object_points_mm, rvec, tvec, K, dist)
        e2 = ((proj.reshape(-1, 2) - d.corners_px) ** 2).sum(1)
        sq += float(e2.sum())
        n += len(e2)
        per_view.append(math.sqrt(e2.mean()))
        Rs.append(cv2.Rodrigues(rvec)[0])
        ts.append(tvec.reshape(3))
        names.append(name)
    return dataclasses.replace(cam, K=K, dist=dist, rms_px=math.sqrt(sq / max(n, 1)), per_view_rms_px=np.array(per_view),
                               view_names=tuple(names), R_cam_from_board=np.array(Rs).reshape(-1, 3, 3),
                               t_cam_from_board_mm=np.array(ts).reshape(-1, 3))


def calibrate_rig(left: list[BoardDetection | None], right: list[BoardDetection | None], pair_names: list[str],
                  board: BoardSpec, image_size: tuple[int, int],
                  config: CalibrationConfig = CalibrationConfig()) -> StereoCalibration:
    """Calibrate a two-camera rig: each camera from all its views, then the pairs jointly.

    Parameters
    ----------
    left, right : one BoardDetection (or None where no board was found) per pair, same order
    pair_names : the pairs' names (the suffix shared by ``left_*`` / ``right_*``)

    Raises StageError when either camera or the pairs fall short of ``config.min_views``.
    """
    if not (len(left) == len(right) == len(pair_names)):
        raise ValueError(f"left, right and pair_names must have equal lengths; got {len(left)}, {len(right)}, "
                         f"{len(pair_names)}")
    dl = [d for d in left if d is not None]
    dr = [d for d in right if d is not None]
    cl = calibrate_camera(dl, image_size, config, "left")
    cr = calibrate_camera(dr, image_size, config, "right")
    pairs = pair_detections(left, right, pair_names, board)
    return calibrate_stereo(pairs, cl, cr, config, dl, dr)


# ----------------------------------------------------------------------------- distortion field


def distortion_field(K: np.ndarray, dist: np.ndarray, image_size: tuple[int, int],
                     step_px: float = 10.0) -> DistortionField:
    """Displacement the lens model adds at raw pixels over the whole image (border included).

    ``displacement(p) = p - K undistort(K^-1 p)``: where the pixel's ray would land without the
    lens, subtracted from where it lands. Compare two models (each with its own K) by the
    difference of their fields.

    Examples
    --------
    >>> K = np.array([[500., 0, 320], [0, 500, 240], [0, 0, 1]])
    >>> f = distortion_field(K, np.zeros(5), (640, 480))
    >>> f.displacement_px.shape, float(np.abs(f.displacement_px).max()) < 1e-9
    ((49, 65, 2), True)
    """
    K = _checks.as_array(K, "K", (3, 3))
    dist = _checks.as_array(np.asarray(dist, np.float64).reshape(-1)[:5], "dist", (5,))
    w, h = image_size
    u = np.linspace(0, w - 1, int(math.ceil((w - 1) / step_px)) + 1)
    v = np.linspace(0, h - 1, int(math.ceil((h - 1) / step_px)) + 1)
    uu, vv = np.meshgrid(u, v)
    px = np.stack([uu.ravel(), vv.ravel()], -1)
    xy = undistort_normalized(px, K, dist)
    ideal = xy @ K[:2, :2].T + K[:2, 2]
    return DistortionField(u, v, (px - ideal).reshape(len(v), len(u), 2))


def distortion_field_error(K_a, dist_a, K_b, dist_b, image_size, step_px: float = 10.0) -> dict:
    """|field_a - field_b| over the whole image -> {"median_px", "p95_px", "max_px"}."""
    fa = distortion_field(K_a, dist_a, image_size, step_px).displacement_px
    fb = distortion_field(K_b, dist_b, image_size, step_px).displacement_px
    e = np.linalg.norm(fa - fb, axis=-1).ravel()
    return {"median_px": float(np.median(e)), "p95_px": float(np.percentile(e, 95)), "max_px": float(e.max())}

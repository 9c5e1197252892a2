"""The sender: emotion weights and head pose from a video of the person (paper §1's driver).

The avatar is built once from the stereo capture; afterwards a camera watches the same person
and each frame becomes six emotion weights and a head pose (the telepresence stream's channels).

Per frame (:class:`Tracker`):

1. **Landmarks**: MediaPipe's face mesh (``mp.solutions.face_mesh``, tracking mode) gives 468
   points in the template's own vertex order; lens distortion is removed (``cv2.undistortPoints``
   with ``P = K``). The face-oval points are left out: they lie on the silhouette, which slides
   over the surface as the head turns, so they are not fixed points of the face.
2. **The person's landmark model** (:func:`person_model`): the fitted neutral face (``face.ply``,
   left-camera frame, mm) with each vertex moved, at its own depth, onto the ray of MediaPipe's
   landmark in the capture's left image, where the face is known to be neutral and at the
   reconstruction's pose. This calibrates where the detector puts each point on this person
   (its bias against the fitted surface, 1-3 px) and it then turns with the head. Without the
   capture image, the first video frame with a face is taken as neutral instead (and says so).
   The detector's landmarks also slide as the face turns
   (on the dev videos they turned about 0.78x the true pitch): :func:`pose_gradient` renders the
   textured neutral face turned +-``pose_calibration_deg`` about each camera axis and takes how
   each calibrated point moves per radian; :meth:`PersonModel.landmarks_at` adds that at a rotation.
3. **Pose and expression jointly**: ``X = R (B + sum_k a_k A_k - c) + c + T`` with ``B`` the
   landmark model, ``A_k`` the avatar's own displacement fields (each FACS action unit of
   ``meshes/emotions.json`` transferred to this person by ``affect.transfer``, percentage rule,
   as ``animate`` transfers emotions: those the six emotions use, or all with ``basis="au_all"``;
   or the six emotion fields, ``basis="emotion"``), ``c`` the
   face centre. Gauss-Newton on the reprojection error in pixels with Huber weights (IRLS,
   ``huber_px``), the intensities bounded to ``[min_intensity, max_intensity]`` in each step
   (each step from its normal equations, by ``scipy.optimize.lsq_linear``'s BVLS when a bound
   binds), a small ridge toward neutral; started from the last frame,
   or from PnP (``cv2.solvePnP``) when the face is (re)found. Texture points on the face
   (:class:`TexturePoints`: tracked frame to frame by Lucas-Kanade, put on the fitted face when
   found, then moving with the basis fields at the point of the surface where they lie) join the
   fit: they follow the skin, where MediaPipe's landmarks lag a turn and smooth small motions.
   The reported rotation comes from pose-only fits (``pose_passes``, each placing the landmarks at
   the rotation the previous one found) with the turned landmark model and, beside the texture
   points, anchors (:class:`AnchorPoints`): points of the neutral image the landmarks were
   calibrated on, found again in each frame, whose 3-D positions are the fitted face's at the
   reconstruction's pose, so that neither the detector's sliding nor the texture points' drift
   reaches the pose. The intensities are held there (fitting them with the turned model too cost
   accuracy or correlation on the dev videos, README; the mapping is learned on the plain model's
   intensities).
4. **Emotion weights from the intensities** (``mapping``, :func:`load_mapping`): the intensities
   are taken relative to the person's neutral, their mean over the first ``neutral_frames``
   frames with a face (the sender starts with a neutral face, as the paper's driver sits down);
   the weights (each >= 0, summing to at most 1: an interpolation with the neutral face) are then
   the bounded least-squares fit of that displacement by six emotion prototypes, compared in
   millimetres on the landmarks
   (``affect.emotion_mapping``). The prototypes are learned on the dev videos by
   ``pipelines/learn_track_mapping.py`` (``workbench/affect/track_mapping.json``; it names the
   basis it was learned on by a fingerprint and is ignored, with a warning, when the basis has
   changed); without one, the library's own EMFACS recipes.
5. **Temporal filter**: a one-euro filter (Casiez et al., CHI 2012) per weight (and, if asked, per
   rotation component), causal; its lag is a fraction of a frame when the signal moves and about
   ``1 / (2 pi min_cutoff_hz)`` when it is still (where it only removes jitter).
6. **Dead zone** (``dead_zone``, :func:`dead_zone`): weights at the noise floor of a neutral face
   become 0, so that a neutral driver's avatar keeps its lips closed; weights from
   :data:`DOMINANT_WEIGHT` up are untouched.

A frame without a face is ``found = False`` and holds the last values.

Frames: the video camera's OpenCV frame (x right, y down, z forward), mm. ``R_camera`` is the head's
rotation relative to its pose in the reconstruction (the calibration gives the video camera's
intrinsics; it is taken to stand where the capture's left camera stood, as on the dev videos);
``pose_deg`` is the same rotation in the stream's convention
(``workbench.telepresence.pose_matrix``: yaw, pitch, roll in the face frame).
"""
from __future__ import annotations

import dataclasses
import hashlib
import logging
import math
import time
from dataclasses import dataclass, field

import numpy as np

from workbench import _checks
from workbench.acquire.landmarks_auto import LandmarkDetector, face_oval
from workbench.affect.emotion_mapping import EMOTIONS, Mapping, displacement_metric
from workbench.camera import Camera
from workbench.conversions import rodrigues, rotation_vector, scale_K, undistort_px

log = logging.getLogger("workbench")

BASES = ("au", "au_all", "emotion")
FEATURE_REGIONS = ("face", "rigid")       # where TexturePoints seeds its points
DOMINANT_WEIGHT = 0.3      # a weight from which an emotion counts as shown (truth.json's "dominant")
RIGID_MM = 0.5             # landmarks that no basis field at intensity 1 moves further are the rigid ones
MIN_ANCHORS = 6            # fewer anchors found in a frame: the frame has none
ANCHOR_WINDOW_PX = 15      # LK window of an anchor, px
ANCHOR_LK_STOP = (3, 10, 0.03)   # LK's stop (count or eps): the reference and a frame never match exactly
ANCHOR_MIN_NCC = 0.8       # an anchor whose patch correlates less with the reference's is another texture
ANCHOR_GATE_PX = 8.0       # an anchor found further from where the frame's fit puts it is another texture


# ----------------------------------------------------------------------------- configuration


@dataclass(frozen=True)
class TrackerConfig:
    """Settings of :class:`Tracker` (module docstring).

    basis           : "au" (the library's action units that its six emotions use, then the
                      emotion mapping), "au_all" (every action unit, blinks and mouth stretch too)
                      or "emotion" (the six emotion fields directly)
    huber_px        : Huber threshold of the reprojection residual, px
    iterations      : Gauss-Newton steps per frame (warm-started from the last frame)
    ridge           : weight of the pull of each intensity toward 0, per unit intensity, in px^2
    max_intensity   : upper bound of an intensity (1 = the library's documented magnitude)
    features        : also track texture points on the face (:class:`TexturePoints`: pyramidal
                      Lucas-Kanade, forward-backward checked) and fit pose and expression to them
                      with the landmarks
    feature_weight  : weight of a texture point's residual against a landmark's
    feature_region  : "face": points anywhere on the face, each moving with the basis fields where
                      it lies (the skin's own motion, which MediaPipe's landmarks smooth away); on the
                      dev videos, cross-validated, the correlation median rose from 0.80 / 0.84
                      ("rigid") to 0.90 / 0.92 (fear 0.76 / 0.70 -> 0.93 / 0.90), the clear-frame
                      accuracy moved from 68 / 74 % to 76 / 68 %; "rigid": only where no field moves
                      the surface (points for the pose alone, as before)
    min_features, max_features : fewer live points than min_features: detect new ones, up to max_features
    anchors         : in the pose passes, also points of the neutral reference image (the image the
                      landmarks were calibrated on, where the head is at the reconstruction's pose)
                      found again in each frame (:class:`AnchorPoints`): their 3-D positions come
                      from the fitted face, not from the tracker, so they carry neither MediaPipe's
                      sliding nor the drift of points tracked frame to frame. On the dev videos,
                      rotation median / p90 2.14 / 3.65 -> 1.67 / 3.45 deg (subject_01, where the
                      weight, the rigid region and the correlation threshold were chosen: weight 2-4
                      and 1-4 mm gave 1.72-1.85 deg, thresholds 0.8 / 0.9 / none 1.67 / 1.70 / 1.70),
                      1.89 / 3.84 -> 1.63 / 3.44 (subject_02, held out); the intensities are those of
                      the joint fit, which does not see them (with them in it too, over the whole
                      face, maps re-learned: cross-validated accuracy 89 / 76 -> 72 / 59 %)
    anchor_weight   : weight of an anchor's residual against a landmark's
    anchor_rigid_mm : anchors only where no basis field at intensity 1 moves the surface further
                      (forehead, nose, temples: the reference shows them as they are in every frame)
    max_anchors     : corners detected in the reference image (those on the rigid part are kept)
    min_intensity   : lower bound (< 0 lets an AU act in reverse, e.g. lips pressed = AU26 < 0,
                      brows drawn down = AU1 < 0; the mapping then sees the positive and negative
                      parts apart). The scanned model's sad, fear and anger move the face in
                      directions the library's AUs only reach in reverse; on the dev videos the
                      cross-validated clear-frame accuracy rose from 48 / 36 % (bound 0) to 63 / 45 %
                      (-0.5, an earlier library). -1.0: at -0.5 an AU sat on a bound on 78 / 68 %
                      of the dev videos' frames (AU26 alone on 65 / 33 %), and what a saturated AU
                      cannot take the others absorb; at -1.0 on 48 / 34 % (-1.5: 28 / 25 %).
                      Cross-validated accuracy 76.1 / 67.5 % (-0.5), 81.4 / 71.1 (-1.0), 80.5 / 71.1
                      (-1.25), 79.6 / 71.1 (-1.5); correlation median 0.90 / 0.92, 0.88 / 0.93,
                      0.85 / 0.93, 0.82 / 0.93 (chosen on these figures, so they flatter it)
    min_cutoff_hz, beta, d_cutoff_hz : one-euro filter of weights and rotation; min_cutoff_hz
                      None = no filter
    filter_pose     : filter the rotation too (off: on the dev videos the filtered rotation was
                      0.0-0.3 deg further from the truth, median, than the fit's own)
    pose_calibration_deg : turn of the renders that calibrate how the landmarks slide as the head
                      turns (:func:`pose_gradient`); None = no such calibration
    pose_passes     : pose-only fits with the turn-calibrated landmarks, each starting (and placing
                      the landmarks) at the rotation the previous one found; on the dev videos 2
                      passes against 1: median / p90 error 2.05 / 3.82 -> 1.99 / 3.80 deg (subject_01,
                      where it was chosen), 1.95 / 3.83 -> 1.93 / 3.78 (subject_02, held out); 3: no better
    pose_iterations : Gauss-Newton steps of each pose pass (they start at the joint fit's pose): 2
                      measured as 4 on the dev videos (2.06 / 3.65 against 2.07 / 3.66 deg, 1.91 / 3.78
                      against 1.90 / 3.77) for a third fewer steps per frame
    dead_zone       : weights up to this are sent as 0, and from there to :data:`DOMINANT_WEIGHT`
                      they ramp up linearly to it (:func:`dead_zone`); above it they are unchanged,
                      so which emotion dominates, and whether one does, is the same. On the dev
                      videos' neutral frames the mapped weights sum to about 0.55 (each 0.05-0.15,
                      median), which parts the avatar's lips and shows its teeth on a neutral face.
                      0.15: the median over the six emotions of their 90th percentile on the neutral
                      frames of subject_01 (0.166 with the earlier intensity map, 0.169
                      with the prototypes; subject_02, held out: 0.154, 0.067)
    pose_response_ridge : the person's own response of the intensities to the head's turn, learned
                      online (:class:`PoseResponse`) and taken off before the mapping; this ridge
                      (intensity^2 per rad^2 of accumulated turn) keeps it small until turned neutral
                      frames have shown it; None = off. The truly neutral frames' intensities spread
                      with the turn about as far as the sad prototype reaches, differently per person
                      (README), so a response learned on other people does not transfer. On the dev
                      videos, cross-validated: clear-frame accuracy 81.4 / 71.1 -> 88.5 / 72.8 %,
                      correlation median 0.88 / 0.93 -> 0.90 / 0.96 (ridge 0.003-0.03 within 2.7
                      points of it)
    neutral_frames  : the first frames with a face whose mean intensities are the person's neutral
                      (step 4; 5 = a third of a second at 15 fps, the landmarks' jitter averaged);
                      0 = the neutral capture's alone. The capture calibrates the landmark model,
                      but what is left differs per person: on the dev videos, cross-validated,
                      subject_02's neutral frames read as sad without it
    min_detection_confidence, min_tracking_confidence : MediaPipe's thresholds
    """

    basis: str = "au"
    huber_px: float = 1.5
    iterations: int = 4
    ridge: float = 4.0
    max_intensity: float = 1.5
    min_intensity: float = -1.0
    features: bool = True
    feature_weight: float = 1.0
    feature_region: str = "face"
    max_features: int = 150
    min_features: int = 40
    anchors: bool = True
    anchor_weight: float = 3.0
    anchor_rigid_mm: float = 2.0
    max_anchors: int = 200
    min_cutoff_hz: float | None = 1.5
    beta: float = 0.5
    d_cutoff_hz: float = 1.0
    filter_pose: bool = False
    pose_calibration_deg: float | None = 20.0
    pose_passes: int = 2
    pose_iterations: int = 2
    dead_zone: float = 0.15
    pose_response_ridge: float | None = 0.01
    neutral_frames: int = 5
    min_detection_confidence: float = 0.5
    min_tracking_confidence: float = 0.5

    def __post_init__(self):
        _checks.check_choice(self.basis, "basis", BASES)
        _checks.check_choice(self.feature_region, "feature_region", FEATURE_REGIONS)
        if not (isinstance(self.min_features, int) and isinstance(self.max_features, int)
                and 6 <= self.min_features <= self.max_features <= 2000):
            raise ValueError(f"min_features and max_features must be integers with 6 <= min_features <= max_features "
                             f"<= 2000; got {self.min_features!r}, {self.max_features!r}")
        if not (isinstance(self.max_anchors, int) and 6 <= self.max_anchors <= 2000):
            raise ValueError(f"max_anchors must be an integer in [6, 2000]; got {self.max_anchors!r}")
        for name in ("huber_px", "max_intensity", "d_cutoff_hz", "anchor_weight", "anchor_rigid_mm"):
            v = getattr(self, name)
            if not (isinstance(v, (int, float)) and math.isfinite(v) and v > 0):
                raise ValueError(f"{name} must be a positive number; got {v!r}")
        if not (isinstance(self.iterations, int) and 1 <= self.iterations <= 50):
            raise ValueError(f"iterations must be an integer in [1, 50]; got {self.iterations!r}")
        if not (math.isfinite(self.min_intensity) and -self.max_intensity <= self.min_intensity <= 0):
            raise ValueError(f"min_intensity must lie in [-max_intensity, 0]; got {self.min_intensity!r}")
        if not (math.isfinite(self.ridge) and self.ridge >= 0):
            raise ValueError(f"ridge must be >= 0; got {self.ridge!r}")
        if self.pose_calibration_deg is not None and not 2.0 <= self.pose_calibration_deg <= 40.0:
            raise ValueError(f"pose_calibration_deg must lie in [2, 40] or be None; got {self.pose_calibration_deg!r}")
        if not (isinstance(self.pose_passes, int) and 1 <= self.pose_passes <= 10):
            raise ValueError(f"pose_passes must be an integer in [1, 10]; got {self.pose_passes!r}")
        if not (isinstance(self.pose_iterations, int) and 1 <= self.pose_iterations <= 50):
            raise ValueError(f"pose_iterations must be an integer in [1, 50]; got {self.pose_iterations!r}")
        if not (isinstance(self.dead_zone, (int, float)) and 0 <= self.dead_zone < DOMINANT_WEIGHT):
            raise ValueError(f"dead_zone must lie in [0, {DOMINANT_WEIGHT}); got {self.dead_zone!r}")
        if self.pose_response_ridge is not None and not (isinstance(self.pose_response_ridge, (int, float))
                                                         and math.isfinite(self.pose_response_ridge)
                                                         and self.pose_response_ridge > 0):
            raise ValueError(f"pose_response_ridge must be a positive number or None; got {self.pose_response_ridge!r}")
        if not (isinstance(self.neutral_frames, int) and 0 <= self.neutral_frames <= 300):
            raise ValueError(f"neutral_frames must be an integer in [0, 300]; got {self.neutral_frames!r}")
        if self.min_cutoff_hz is not None and not self.min_cutoff_hz > 0:
            raise ValueError(f"min_cutoff_hz must be > 0 or None; got {self.min_cutoff_hz!r}")
        if not self.beta >= 0:
            raise ValueError(f"beta must be >= 0; got {self.beta!r}")
        for name in ("min_detection_confidence", "min_tracking_confidence"):
            if not 0.0 < getattr(self, name) < 1.0:
                raise ValueError(f"{name} must lie in (0, 1); got {getattr(self, name)!r}")


# ----------------------------------------------------------------------------- the person's model


@dataclass(frozen=True, eq=False)
class ReferenceView:
    """The neutral face as a camera saw it with the head at the reconstruction's pose (the image the
    landmark model is calibrated on): ``gray`` (h, w) uint8, that camera's ``K`` (3, 3) px and
    ``dist`` (OpenCV coefficients, zeros without distortion), ``source`` in words."""

    gray: np.ndarray
    K: np.ndarray
    dist: np.ndarray
    source: str


@dataclass(frozen=True, eq=False)
class PersonModel:
    """What the tracker knows of the person (camera frame of the capture's left camera, mm).

    neutral_mm   : (n, 3) the fitted neutral face (face.ply)
    landmarks_mm : (n, 3) the landmark model B (module docstring, step 2)
    basis_mm     : (k, n, 3) displacement fields at intensity 1 (camera frame)
    basis_names  : k names (AU codes or emotions)
    prototypes   : (k, 6) the library's AU recipe of each emotion of :data:`EMOTIONS`
    fingerprint  : hex digest of the basis fields on the template (mapping compatibility)
    calibration  : how ``landmarks_mm`` was calibrated ("capture left image", "first video frame", "none")
    cam_R        : (3, 3) camera_from_template rotation (face frame <-> camera frame)
    pose_gradient_mm : (n, 3, 3) how the landmark model moves with the head's rotation vector, mm
                   per radian (:func:`pose_gradient`), or None
    turn_calibration : how ``pose_gradient_mm`` was found ("" when None)
    reference    : the neutral image the landmarks were calibrated on (:class:`ReferenceView`, the
                   anchors' source), or None
    """

    neutral_mm: np.ndarray
    landmarks_mm: np.ndarray
    basis_mm: np.ndarray
    basis_names: tuple
    prototypes: np.ndarray
    fingerprint: str
    calibration: str
    cam_R: np.ndarray
    template_variant: str = "full"
    pose_gradient_mm: np.ndarray | None = None
    turn_calibration: str = ""
    reference: ReferenceView | None = None

    @property
    def calibration_text(self) -> str:
        """Both calibrations in words (track.json ``method.landmark_calibration``)."""
        return self.calibration + (f"; turns: {self.turn_calibration}" if self.turn_calibration else "")

    @property
    def centre_mm(self) -> np.ndarray:
        return self.neutral_mm.mean(0)

    @property
    def motion_mm(self) -> np.ndarray:
        """(n,) the furthest any basis field at intensity 1 moves each vertex, mm."""
        return np.linalg.norm(self.basis_mm, axis=2).max(0)

    def with_landmarks(self, landmarks_mm, calibration: str) -> "PersonModel":
        return dataclasses.replace(self, landmarks_mm=np.asarray(landmarks_mm, float), calibration=calibration)

    def landmarks_at(self, R) -> np.ndarray:
        """(n, 3) landmark model of the head turned by ``R`` (the reconstruction's pose at I)."""
        if self.pose_gradient_mm is None:
            return self.landmarks_mm
        return self.landmarks_mm + self.pose_gradient_mm @ rotation_vector(R)


def basis_fields(library, basis: str = "au"):
    """(names, (k, n, 3) template-frame fields at intensity 1, (k, 6) prototypes, fingerprint)."""
    _checks.check_choice(basis, "basis", BASES)
    if basis in ("au", "au_all"):
        used = {a for e in EMOTIONS for a in library.emotions[e]}
        names = tuple(a for a in library.action_units if basis == "au_all" or a in used)
        fields = np.stack([library.displacement_mm({a: 1.0}) for a in names])
        protos = np.array([[float(library.emotions[e].get(a, 0.0)) for e in EMOTIONS] for a in names])
    else:
        names = EMOTIONS
        fields = np.stack([library.displacement_mm(e) for e in EMOTIONS])
        protos = np.eye(len(EMOTIONS))
    h = hashlib.sha256(basis.encode() + ",".join(names).encode())
    h.update(np.round(fields, 4).astype("<f8").tobytes())
    return names, fields, protos, h.hexdigest()[:16]


def person_model(template, library, face_cam_mm, cam_from_template, basis: str = "au") -> PersonModel:
    """The person's fields: each basis field transferred to the fitted face as ``animate`` does
    (``affect.transfer``, percentage rule), in the camera frame; landmarks not yet calibrated."""
    from workbench.affect.transfer import transfer

    face = _checks.as_array(face_cam_mm, "face_cam_mm", (template.n_vertices, 3))
    names, fields, protos, fp = basis_fields(library, basis)
    s0 = np.asarray(template.vertices_mm, float)
    target0 = cam_from_template.inverse_apply(face)
    cam = []
    for d in fields:
        moved = transfer(s0, s0 + d, target0, template.faces, template.labels, "percentage")
        cam.append(cam_from_template.apply(moved) - face)
    return PersonModel(face, face.copy(), np.stack(cam), names, protos, fp, "none",
                       np.asarray(cam_from_template.R, float), template.variant)


def calibrate_landmarks(person: PersonModel, landmarks_px, K, R=None, T=None) -> np.ndarray:
    """(n, 3) landmark model: each vertex of the neutral face (posed by ``X = R (x - c) + c + T``,
    default the reconstruction's pose) moved at its depth onto the ray of ``landmarks_px``
    (undistorted px), then posed back."""
    L = _checks.as_array(landmarks_px, "landmarks_px", (len(person.neutral_mm), 2))
    R = np.eye(3) if R is None else np.asarray(R, float)
    T = np.zeros(3) if T is None else np.asarray(T, float)
    c = person.centre_mm
    X = (person.neutral_mm - c) @ R.T + c + T
    rays = np.c_[L, np.ones(len(L))] @ np.linalg.inv(np.asarray(K, float)).T
    moved = rays * X[:, 2:3]
    return (moved - c - T) @ R + c


def pose_gradient(person: PersonModel, faces, uvs, texture, K, image_size, angle_deg: float = 20.0,
                  detector: LandmarkDetector | None = None):
    """(n, 3, 3) how the landmark model moves per radian of head rotation (module docstring,
    step 2), from renders of the textured neutral face turned by +-``angle_deg`` about each camera
    axis, or None when the detector misses a face in one of them. Central differences of
    :func:`calibrate_landmarks`: what the renders share with the video (the detector's sliding
    as the face turns) stays, their constant offset from a real image cancels. ``detector``: a
    static one to use (default: its own)."""
    from workbench.render.rendering import render_mesh

    s = min(1.0, 640.0 / float(image_size[0]))          # a face this size is all the detector needs
    w, h = (int(round(x * s)) for x in image_size)
    K = scale_K(np.asarray(K, float), s)
    cam = Camera(K, image_size_px=(w, h), name="turn calibration render")
    c = person.centre_mm
    th = math.radians(angle_deg)
    G = np.zeros((len(person.neutral_mm), 3, 3))
    det = detector or LandmarkDetector(static=True)
    try:
        for ax in range(3):
            B = []
            for sign in (1.0, -1.0):
                rv = np.zeros(3)
                rv[ax] = sign * th
                R = rodrigues(rv)
                img = render_mesh((person.neutral_mm - c) @ R.T + c, faces, uvs=uvs, texture=texture, view="camera",
                                  camera=cam, background=(0.35, 0.35, 0.35), lighting="portrait")
                lm = det(np.ascontiguousarray(img[:, :, ::-1]))
                if lm is None:
                    return None
                B.append(calibrate_landmarks(person, lm, K, R, np.zeros(3)))
            G[:, :, ax] = (B[0] - B[1]) / (2 * th)
    finally:
        if detector is None:
            det.close()
    return G


# ----------------------------------------------------------------------------- rotations


def stream_pose_deg(R_camera, cam_R) -> np.ndarray:
    """(yaw, pitch, roll) deg with ``pose_matrix(yaw, pitch, roll) = cam_R^T R_camera cam_R``: the
    camera-frame head rotation in the face frame (``telepresence.pose_matrix``: ``R_y R_x R_z``)."""
    from scipy.spatial.transform import Rotation

    P = np.asarray(cam_R).T @ np.asarray(R_camera) @ np.asarray(cam_R)
    return np.degrees(Rotation.from_matrix(P).as_euler("YXZ"))


def camera_rotation(pose_deg, cam_R) -> np.ndarray:
    """Inverse of :func:`stream_pose_deg`."""
    from scipy.spatial.transform import Rotation

    P = Rotation.from_euler("YXZ", np.radians(pose_deg)).as_matrix()
    return np.asarray(cam_R) @ P @ np.asarray(cam_R).T


# ----------------------------------------------------------------------------- filter


class OneEuro:
    """One-euro filter (Casiez, Roussel, Vogel, CHI 2012) of a vector signal, causal."""

    def __init__(self, min_cutoff_hz: float, beta: float, d_cutoff_hz: float):
        self.min_cutoff, self.beta, self.d_cutoff = float(min_cutoff_hz), float(beta), float(d_cutoff_hz)
        self.x = self.dx = self.t = None

    @staticmethod
    def _alpha(cutoff, dt):
        tau = 1.0 / (2 * math.pi * cutoff)
        return 1.0 / (1.0 + tau / dt)

    def __call__(self, x, t_s: float) -> np.ndarray:
        x = np.asarray(x, float)
        if self.x is None or t_s <= self.t:
            self.x, self.dx, self.t = x.copy(), np.zeros_like(x), float(t_s)
            return x.copy()
        dt = t_s - self.t
        dx = (x - self.x) / dt
        a_d = self._alpha(self.d_cutoff, dt)
        self.dx = a_d * dx + (1 - a_d) * self.dx
        cutoff = self.min_cutoff + self.beta * np.abs(self.dx)
        a = np.array([self._alpha(c, dt) for c in np.atleast_1d(cutoff)]).reshape(x.shape)
        self.x = a * x + (1 - a) * self.x
        self.t = float(t_s)
        return self.x.copy()


# ----------------------------------------------------------------------------- the fit


@dataclass
class FitState:
    R: np.ndarray
    T: np.ndarray
    a: np.ndarray
    residual_px: float = float("nan")


def fitted_landmarks(n: int) -> np.ndarray:
    """Indices of the landmarks the fit uses: all but the face oval (module docstring, step 1)."""
    return np.setdiff1d(np.arange(n), face_oval())


def person_metric(person: PersonModel) -> np.ndarray:
    """The mapping's metric of the person's fields on the fitted landmarks (``emotion_mapping``)."""
    return displacement_metric(person.basis_mm[:, fitted_landmarks(len(person.neutral_mm))])


def dead_zone(weights, zero_up_to: float) -> np.ndarray:
    """Weights with their noise floor removed: 0 up to ``zero_up_to``, then a linear ramp that
    reaches :data:`DOMINANT_WEIGHT` at itself, unchanged above it (continuous, non-decreasing).

    >>> dead_zone([0.1, 0.2, 0.3, 0.8], 0.15).round(3).tolist()
    [0.0, 0.1, 0.3, 0.8]
    """
    w = np.asarray(weights, float)
    if zero_up_to <= 0:
        return w.copy()
    ramp = DOMINANT_WEIGHT * np.maximum(w - zero_up_to, 0.0) / (DOMINANT_WEIGHT - zero_up_to)
    return np.where(w >= DOMINANT_WEIGHT, w, ramp)


def _project(X, K):
    Z = X[:, 2]
    return np.stack([K[0, 0] * X[:, 0] / Z + K[0, 1] * X[:, 1] / Z + K[0, 2], K[1, 1] * X[:, 1] / Z + K[1, 2]], 1)


def _solve(H, g) -> np.ndarray:
    """``H x = g`` for symmetric positive semi-definite H; least squares when H is singular (fields
    that coincide with ``ridge`` 0)."""
    try:
        return np.linalg.solve(H, g)
    except np.linalg.LinAlgError:
        return np.linalg.lstsq(H, g, rcond=None)[0]


def _bounded_ls(H, g, lo, hi) -> np.ndarray:
    """argmin ``x^T H x - 2 g^T x`` over ``lo <= x <= hi`` (H symmetric positive semi-definite): the
    normal equations' solution when it is inside the bounds, else BVLS on a factor ``H = U^T U``,
    whose ``|U x - U^-T g|^2`` is the same objective up to a constant, in n rows instead of the
    Jacobian's 2m."""
    from scipy.optimize import lsq_linear

    x = _solve(H, g)
    if np.all(x >= lo) and np.all(x <= hi):
        return x
    try:
        U = np.linalg.cholesky(H).T
        b = np.linalg.solve(U.T, g)
    except np.linalg.LinAlgError:                                 # singular: U = sqrt(L) V^T
        lam, V = np.linalg.eigh(H)
        sq = np.sqrt(np.clip(lam, 0.0, None))
        U = sq[:, None] * V.T
        b = np.where(sq > 1e-12 * sq.max(), (V.T @ g) / np.maximum(sq, 1e-300), 0.0)
    return lsq_linear(U, b, bounds=(lo, hi), method="bvls").x


def fit_frame(person: PersonModel, landmarks_px, K, state: FitState, use, config: TrackerConfig,
              fit_expression: bool = True, points_mm=None, points_px=None, points_basis=None,
              turned: bool = False, points_weight=None) -> FitState:
    """Gauss-Newton with Huber IRLS weights and bounded intensities (module docstring, step 3).

    ``points_mm`` (p, 3) head-frame points of the neutral face seen at ``points_px`` (p, 2)
    undistorted px (the texture points), weighted ``config.feature_weight``; ``points_basis``
    (k, p, 3) the basis fields at them (None: they do not move with the expression);
    ``points_weight`` (p,) a factor on each point's weight (default 1).
    ``turned``: the landmark model as the head's turn moves it (:meth:`PersonModel.landmarks_at`
    at the starting rotation), else the one of the reconstruction's pose."""
    K = np.asarray(K, float)
    B = (person.landmarks_at(state.R) if turned else person.landmarks_mm)[use]
    A = person.basis_mm[:, use]                                   # (k, m, 3)
    l = np.asarray(landmarks_px, float)[use]
    m_lm = len(B)
    pw = np.ones(m_lm)
    if points_mm is not None and len(points_mm):
        B = np.vstack([B, points_mm])
        Ap = np.zeros((A.shape[0], len(points_mm), 3)) if points_basis is None else points_basis
        A = np.concatenate([A, Ap], axis=1)
        l = np.vstack([l, points_px])
        pw = np.r_[pw, config.feature_weight * (np.ones(len(points_mm)) if points_weight is None
                                                 else np.asarray(points_weight, float))]
    c = person.centre_mm
    R, T, a = state.R.copy(), state.T.copy(), state.a.copy()
    k = len(a) if fit_expression else 0
    m = len(B)
    A_flat = A.reshape(len(A), -1)
    fx, fy, s, cx, cy = K[0, 0], K[1, 1], K[0, 1], K[0, 2], K[1, 2]
    for _ in range(config.iterations):
        Xc = (B + (a @ A_flat).reshape(m, 3) - c) @ R.T
        X = Xc + c + T
        iz = 1.0 / X[:, 2]
        u = (fx * X[:, 0] + s * X[:, 1]) * iz + cx
        v = fy * X[:, 1] * iz + cy
        ru, rv = u - l[:, 0], v - l[:, 1]
        w = np.sqrt(pw * np.minimum(1.0, config.huber_px / np.maximum(np.hypot(ru, rv), 1e-9)))  # sqrt IRLS weight
        # gradients of u and v in X, weighted: (m, 3) each
        gu = np.stack([fx * iz, s * iz, -(u - cx) * iz], 1) * w[:, None]
        gv = np.stack([np.zeros(m), fy * iz, -(v - cy) * iz], 1) * w[:, None]
        # rows u then v; columns: rotation (dX/domega = -[Xc]x, so du/domega = Xc x gu), translation,
        # intensities (du/da_k = gu . R A_k = (R^T gu) . A_k)
        J = np.empty((2 * m, 6 + k))
        J[:m, :3], J[m:, :3] = np.cross(Xc, gu), np.cross(Xc, gv)
        J[:m, 3:6], J[m:, 3:6] = gu, gv
        if k:
            J[:m, 6:] = np.einsum("kmj,mj->mk", A, gu @ R)
            J[m:, 6:] = np.einsum("kmj,mj->mk", A, gv @ R)
        b = -np.concatenate([ru * w, rv * w])
        H, g = J.T @ J, J.T @ b                                   # normal equations: 6 + k unknowns
        if k:
            H[6:, 6:] += config.ridge * np.eye(k)
            g[6:] -= config.ridge * a
            lo = np.r_[np.full(6, -np.inf), config.min_intensity - a]
            hi = np.r_[np.full(6, np.inf), config.max_intensity - a]
            step = _bounded_ls(H, g, lo, hi)
        else:
            step = _solve(H, g)
        R = rodrigues(step[:3]) @ R
        T = T + step[3:6]
        if k:
            a = np.clip(a + step[6:], config.min_intensity, config.max_intensity)
    Y = B[:m_lm] + np.tensordot(a, A[:, :m_lm], 1)
    r = _project((Y - c) @ R.T + c + T, K) - l[:m_lm]
    return FitState(R, T, a, float(np.sqrt(np.mean(np.sum(r ** 2, axis=1)))))


def rigid_residual(person: PersonModel, landmarks_px, K, state: FitState, rigid) -> float:
    """Median reprojection residual (px) of the ``rigid`` landmarks at the fitted ``state``."""
    Y = person.landmarks_mm[rigid] + np.tensordot(state.a, person.basis_mm[:, rigid], 1)
    c = person.centre_mm
    r = _project((Y - c) @ state.R.T + c + state.T, np.asarray(K, float)) - np.asarray(landmarks_px, float)[rigid]
    return float(np.median(np.linalg.norm(r, axis=1)))


def pnp_state(person: PersonModel, landmarks_px, K, use, n_basis: int) -> FitState:
    """Pose of the landmark model by PnP (no expression), as a starting point."""
    import cv2

    B = person.landmarks_mm[use]
    ok, rv, tv = cv2.solvePnP(B.astype(np.float64), np.asarray(landmarks_px, float)[use].astype(np.float64),
                              np.asarray(K, float), None, flags=cv2.SOLVEPNP_EPNP)
    if not ok:
        R, t = np.eye(3), np.zeros(3)
    else:
        ok, rv, tv = cv2.solvePnP(B, np.asarray(landmarks_px, float)[use], np.asarray(K, float), None, rv, tv,
                                  True, cv2.SOLVEPNP_ITERATIVE)
        R, t = cv2.Rodrigues(rv)[0], tv.ravel()
    c = person.centre_mm
    return FitState(R, t - c + R @ c, np.zeros(n_basis))


class PoseResponse:
    """How this person's intensities move with the head's turn, learned while tracking: ridge
    regression ``a = N r`` (a: intensities relative to the neutral, r: rotation vector, rad) over the
    frames that read as neutral before any correction (every weight below the dead zone). Selecting
    on the uncorrected weights keeps the regression from feeding on itself: an expression held
    through a turn is read as an expression, not taken for the turn's response (selected on the
    corrected weights, subject_02's sad at a 23-28 deg turn became part of its response and its
    figure fell to 37-67 %)."""

    MIN_FRAMES = 10          # neutral frames before the response is used

    def __init__(self, n_basis: int, ridge: float):
        self.ridge = float(ridge)
        self.xx = np.zeros((3, 3))
        self.xa = np.zeros((3, n_basis))
        self.n = 0
        self.N = np.zeros((n_basis, 3))

    @property
    def learned(self) -> bool:
        """Enough neutral frames seen for the response to be used (before, it is zero)."""
        return self.n >= self.MIN_FRAMES

    def corrected(self, a, rv) -> np.ndarray:
        """The intensities with the learned response to the rotation vector ``rv`` taken off."""
        return np.asarray(a, float) - self.N @ np.asarray(rv, float)

    def add_neutral(self, a, rv) -> None:
        rv = np.asarray(rv, float)
        self.xx += np.outer(rv, rv)
        self.xa += np.outer(rv, np.asarray(a, float))
        self.n += 1
        if self.learned:
            self.N = np.linalg.solve(self.xx + self.ridge * np.eye(3), self.xa).T


# ----------------------------------------------------------------------------- the tracker


@dataclass
class TrackFrame:
    """One tracked frame. weights (6,) of :data:`EMOTIONS`; pose_deg (yaw, pitch, roll);
    R_camera (3, 3); intensities (k,) of the basis relative to the person's neutral
    (``TrackerConfig.neutral_frames``; the mapping sees them less the learned :class:`PoseResponse`,
    and is learned on them as they are); residual_px: RMS
    reprojection residual of the fit (nan when not found); held: values of an earlier frame;
    rigid_residual_px: median residual of the landmarks no basis field moves by more than
    :data:`RIGID_MM` (the face's proportions, which no expression explains: the identity check);
    anchors: how many :class:`AnchorPoints` the pose was fitted to."""

    index: int
    t_s: float
    found: bool
    weights: np.ndarray
    pose_deg: np.ndarray
    R_camera: np.ndarray
    intensities: np.ndarray
    residual_px: float
    held: bool = False
    timings_s: dict = field(default_factory=dict)
    rigid_residual_px: float = float("nan")
    anchors: int = 0


class Tracker:
    """The sender: ``step(frame_bgr, t_s) -> TrackFrame`` per video frame (module docstring).

    Parameters
    ----------
    person : PersonModel (:func:`person_model`, calibrated with :func:`calibrate_landmarks`)
    K, dist : the video camera (3, 3) and (5,) (OpenCV), for frames of ``image_size`` (w, h)
    mapping : Mapping (:func:`load_mapping`)
    """

    def __init__(self, person: PersonModel, K, dist, mapping: Mapping | None = None,
                 config: TrackerConfig | None = None, image_size=None, detector: LandmarkDetector | None = None):
        self.person = person
        self.K = _checks.as_array(K, "K", (3, 3))
        self.dist = np.zeros(5) if dist is None else np.asarray(dist, float).ravel()
        self.config = config or TrackerConfig()
        self.mapping = mapping or Mapping(None, "library prototypes")
        self.image_size = None if image_size is None else tuple(int(x) for x in image_size)
        self.detector = detector or LandmarkDetector(False, self.config.min_detection_confidence,
                                                     self.config.min_tracking_confidence)
        self._pose_config = dataclasses.replace(self.config, iterations=self.config.pose_iterations)
        self.use = fitted_landmarks(len(person.neutral_mm))
        self.rigid = self.use[person.motion_mm[self.use] < RIGID_MM]
        self.metric = person_metric(person)
        self._neutral_sum, self._neutral_n = np.zeros(len(person.basis_names)), 0
        self.state: FitState | None = None
        self._response = (PoseResponse(len(person.basis_names), self.config.pose_response_ridge)
                          if self.config.pose_response_ridge is not None else None)
        self._filt_w = self._filt_r = None
        if self.config.min_cutoff_hz is not None:
            self._filt_w = OneEuro(self.config.min_cutoff_hz, self.config.beta, self.config.d_cutoff_hz)
            self._filt_r = OneEuro(self.config.min_cutoff_hz, self.config.beta, self.config.d_cutoff_hz)
        self._last: TrackFrame | None = None
        self._index = 0
        self.needs_neutral = person.calibration == "none"
        self._feat = None                    # TexturePoints when config.features
        self._anchors = None                 # AnchorPoints when config.anchors and the person has a reference

    def close(self) -> None:
        self.detector.close()

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.close()

    def _check_size(self, img) -> None:
        h, w = img.shape[:2]
        if self.image_size is not None and (w, h) != self.image_size:
            from workbench.io import CaptureError

            raise CaptureError(f"frame {self._index} is {w}x{h} px but the calibration is for "
                               f"{self.image_size[0]}x{self.image_size[1]} px: pass the video camera's own "
                               f"calibration (--calib CALIB_JSON)", field="image_size")

    def step(self, frame_bgr, t_s: float) -> TrackFrame:
        """Track one frame (BGR uint8, the video camera's raw frame) taken at ``t_s`` seconds."""
        img = np.asarray(frame_bgr)
        if img.ndim != 3 or img.shape[2] != 3 or img.dtype != np.uint8:
            raise ValueError(f"frame_bgr must be an (h, w, 3) uint8 image; got {img.shape} {img.dtype}")
        self._check_size(img)
        idx = self._index
        self._index += 1
        tm = {}
        t0 = time.perf_counter()
        lm = self.detector(img)
        tm["landmarks"] = time.perf_counter() - t0
        k = len(self.person.basis_names)
        if lm is None:
            self.state = None
            if self._feat is not None:
                self._feat.reset()
            last = self._last
            if last is None:
                fr = TrackFrame(idx, float(t_s), False, np.zeros(6), np.zeros(3), np.eye(3), np.zeros(k),
                                float("nan"), True, tm)
            else:
                fr = TrackFrame(idx, float(t_s), False, last.weights.copy(), last.pose_deg.copy(),
                                last.R_camera.copy(), last.intensities.copy(), float("nan"), True, tm)
            return fr
        t1 = time.perf_counter()
        lm = undistort_px(lm, self.K, self.dist)
        if self.needs_neutral:
            st = pnp_state(self.person, lm, self.K, self.use, k)
            B = calibrate_landmarks(self.person, lm, self.K, st.R, st.T)
            self.person = self.person.with_landmarks(B, f"first video frame with a face (frame {idx})")
            self.needs_neutral = False
        if self.state is None:
            self.state = pnp_state(self.person, lm, self.K, self.use, k)
            self.state = fit_frame(self.person, lm, self.K, self.state, self.use, self.config, fit_expression=False)
        pts = (None, None, None)
        if self.config.features:
            if self._feat is None:
                self._feat = TexturePoints(self.person, self.K, self.dist, self.config.min_features,
                                           self.config.feature_region, self.config.max_features)
            pts = self._feat.track(img)
        self.state = fit_frame(self.person, lm, self.K, self.state, self.use, self.config, True, *pts)
        if self.config.features:
            self._feat.refresh(img, self.state)
        R_out = self.state.R
        anchors = None
        if self.config.anchors and self.person.reference is not None:
            if self._anchors is None:
                self._anchors = AnchorPoints(self.person, self.K, self.dist, (img.shape[1], img.shape[0]),
                                             self.config.anchor_rigid_mm, self.config.max_anchors)
            anchors = self._anchors.track(img, self.state)
        if self.person.pose_gradient_mm is not None or anchors is not None:
            # the pose again with the turn-calibrated landmarks and the anchors, the expression held:
            # the intensities (and the mapping learned on them) stay those of the plain model
            pose_pts = _join_points(pts, anchors, self.config.anchor_weight)
            st = self.state
            for _ in range(self.config.pose_passes):        # each pass moves the landmarks to its start's turn
                st = fit_frame(self.person, lm, self.K, st, self.use, self._pose_config, False, *pose_pts[:3],
                               turned=True, points_weight=pose_pts[3])
            R_out = st.R
        tm["fit"] = time.perf_counter() - t1
        t2 = time.perf_counter()
        a = self._relative(self.state.a)
        rv = rotation_vector(R_out)
        w = self.mapping.weights(a, self.person.prototypes, self.metric)
        if self._response is not None:
            looks_neutral = w.max() < self.config.dead_zone
            if self._response.learned:                 # else the correction is zero: no second fit
                w = self.mapping.weights(self._response.corrected(a, rv), self.person.prototypes, self.metric)
            if looks_neutral:                      # after this frame's weights: the response of earlier frames
                self._response.add_neutral(a, rv)
        if self._filt_w is not None:
            w = np.clip(self._filt_w(w, t_s), 0.0, 1.0)
            w /= max(1.0, float(w.sum()))          # each weight filtered alone may overshoot the sum's bound
            if self.config.filter_pose:
                rv = self._filt_r(rv, t_s)
        w = dead_zone(w, self.config.dead_zone)
        R = rodrigues(rv)
        pose = stream_pose_deg(R, self.person.cam_R)
        tm["map_filter"] = time.perf_counter() - t2
        fr = TrackFrame(idx, float(t_s), True, w, pose, R, a, self.state.residual_px, False, tm,
                        rigid_residual(self.person, lm, self.K, self.state, self.rigid),
                        0 if anchors is None else len(anchors[0]))
        self._last = fr
        return fr

    def _relative(self, a) -> np.ndarray:
        """Intensities relative to the person's neutral, the mean of the first
        ``neutral_frames`` found frames (this one included while they last)."""
        if self._neutral_n < self.config.neutral_frames:
            self._neutral_sum += a
            self._neutral_n += 1
        if self._neutral_n == 0:
            return a.copy()
        return a - self._neutral_sum / self._neutral_n


def _triangles_mask(uv_px, faces, shape, erode_px: int) -> np.ndarray:
    """(h, w) uint8 mask (255) of the triangles ``faces`` at pixel positions ``uv_px``, eroded by an
    ``erode_px`` square (corners found in it keep their window on the surface)."""
    import cv2

    mask = np.zeros(shape, np.uint8)
    for f in faces:             # one by one: several contours in one call leave their overlaps empty
        cv2.fillConvexPoly(mask, np.round(uv_px[f]).astype(np.int32), 255)
    return cv2.erode(mask, np.ones((erode_px, erode_px), np.uint8))


def _pixel_rays(px, K, dist) -> np.ndarray:
    """(p, 3) unit directions, camera frame, of the rays through raw pixels ``px`` (p, 2)."""
    und = undistort_px(px, K, dist)
    d = np.c_[und, np.ones(len(und))] @ np.linalg.inv(K).T
    return d / np.linalg.norm(d, axis=1, keepdims=True)


class TexturePoints:
    """Texture points on the face, tracked frame to frame by pyramidal Lucas-Kanade with a
    forward-backward check (0.5 px). Each is put on the fitted face when detected (a ray cast into
    the face posed and deformed as the fit found it) and is a material point of the surface from
    then on, its triangle and barycentric coordinates: it moves with the basis fields as the skin
    does. ``region``: "face" (every triangle) or "rigid" (where no basis field moves the surface
    by more than 0.3 mm: points for the pose alone)."""

    def __init__(self, person: PersonModel, K, dist, min_points: int = 40, region: str = "face",
                 max_points: int = 150):
        import open3d as o3d

        from workbench.template import load_template

        _checks.check_choice(region, "feature_region", FEATURE_REGIONS)
        self.person, self.K, self.dist = person, np.asarray(K, float), dist
        self.min_points, self.max_points = int(min_points), int(max_points)
        self.faces = np.asarray(load_template(person.template_variant).faces)
        rigid = (person.motion_mm[self.faces] < 0.3).all(1)
        self.seed_faces = self.faces[rigid] if region == "rigid" else self.faces
        self._o3d = o3d
        self.reset()

    def reset(self) -> None:
        self.gray = None
        self.px = np.zeros((0, 2), np.float32)       # raw (distorted) px, as LK sees them
        self.tri = np.zeros(0, np.int64)
        self.bary = np.zeros((0, 3))
        self._points = None

    def points(self):
        """(the points on the neutral face (p, 3), the basis fields at them (k, p, 3)), head frame, mm;
        kept until the set of points changes (track's fit and refresh use the same)."""
        if self._points is None:
            corners = self.faces[self.tri]                               # (p, 3) vertex indices
            self._points = (np.einsum("pj,pjd->pd", self.bary, self.person.neutral_mm[corners]),
                            np.einsum("pj,kpjd->kpd", self.bary, self.person.basis_mm[:, corners]))
        return self._points

    def _keep(self, ok) -> None:
        self.px, self.tri, self.bary = self.px[ok], self.tri[ok], self.bary[ok]
        self._points = None

    def track(self, bgr):
        """(neutral points (p, 3), undistorted px (p, 2), fields (k, p, 3)) of the points found in this
        frame, or three None."""
        import cv2

        gray = cv2.cvtColor(np.asarray(bgr), cv2.COLOR_BGR2GRAY)
        if self.gray is None or len(self.px) == 0:
            self.gray = gray
            return None, None, None
        p1, st1, _ = cv2.calcOpticalFlowPyrLK(self.gray, gray, self.px.reshape(-1, 1, 2), None, winSize=(15, 15),
                                              maxLevel=2)
        p0, st0, _ = cv2.calcOpticalFlowPyrLK(gray, self.gray, p1, None, winSize=(15, 15), maxLevel=2)
        fb = np.linalg.norm(p0.reshape(-1, 2) - self.px, axis=1)
        self.px = p1.reshape(-1, 2)
        self._keep((st1.ravel() == 1) & (st0.ravel() == 1) & (fb < 0.5))
        self.gray = gray
        if len(self.px) < 6:
            return None, None, None
        mm, A = self.points()
        return mm, undistort_px(self.px, self.K, self.dist), A

    def refresh(self, bgr, state: FitState) -> None:
        """Drop points the fit rejects (> 3 px off) and detect new ones when too few are left."""
        import cv2

        c = self.person.centre_mm
        if len(self.px):
            mm, A = self.points()
            X = (mm + np.tensordot(state.a, A, 1) - c) @ state.R.T + c + state.T
            r = np.linalg.norm(_project(X, self.K) - undistort_px(self.px, self.K, self.dist), axis=1)
            self._keep(r < 3.0)
        if len(self.px) >= self.min_points:
            return
        gray = self.gray if self.gray is not None else cv2.cvtColor(np.asarray(bgr), cv2.COLOR_BGR2GRAY)
        shape = self.person.neutral_mm + np.tensordot(state.a, self.person.basis_mm, 1)
        uv = _project((shape - c) @ state.R.T + c + state.T, self.K)
        mask = _triangles_mask(uv, self.seed_faces, gray.shape, 5)
        for p in self.px:
            cv2.circle(mask, (int(p[0]), int(p[1])), 6, 0, -1)
        new = cv2.goodFeaturesToTrack(gray, self.max_points, 0.01, 6, mask=mask, blockSize=5)
        if new is None:
            return
        new = new.reshape(-1, 2)
        d = _pixel_rays(new, self.K, self.dist)
        # rays in the head frame: X_head = R^T (X - c - T) + c
        o = state.R.T @ (-c - state.T) + c
        dh = d @ state.R
        o3d = self._o3d
        scene = o3d.t.geometry.RaycastingScene()
        scene.add_triangles(o3d.core.Tensor(shape.astype(np.float32)), o3d.core.Tensor(self.faces.astype(np.uint32)))
        hit = scene.cast_rays(o3d.core.Tensor(np.c_[np.tile(o, (len(dh), 1)), dh].astype(np.float32)))
        good = np.isfinite(hit["t_hit"].numpy())
        if not good.any():
            return
        uvb = hit["primitive_uvs"].numpy()[good].astype(float)      # weights of the 2nd and 3rd corner
        self.px = np.vstack([self.px, new[good].astype(np.float32)])
        self.tri = np.r_[self.tri, hit["primitive_ids"].numpy()[good].astype(np.int64)]
        self.bary = np.vstack([self.bary, np.c_[1.0 - uvb.sum(1), uvb]])
        self._points = None
        self.gray = gray


def _join_points(pts, anchors, anchor_weight: float):
    """(points_mm, points_px, points_basis, points_weight) of the texture points ``pts`` (or three
    None) and the ``anchors`` (or None), the anchors weighted ``anchor_weight``."""
    have = [(m, px, A, np.full(len(m), w)) for (m, px, A), w in ((pts, 1.0), (anchors or (None,) * 3, anchor_weight))
            if m is not None and A is not None]
    if not have:
        return None, None, None, None
    return (np.vstack([h[0] for h in have]), np.vstack([h[1] for h in have]),
            np.concatenate([h[2] for h in have], axis=1), np.concatenate([h[3] for h in have]))


def _patch_ncc(img_a, px_a, img_b, px_b, half: int = ANCHOR_WINDOW_PX // 2) -> np.ndarray:
    """(p,) normalized cross-correlation of the (2 half + 1)^2 patches of ``img_a`` at ``px_a``
    (p, 2) and ``img_b`` at ``px_b``, sampled bilinearly: 1 for the same texture under any gain
    and offset of the light, low where LK stopped on another one."""
    import cv2

    if len(px_a) == 0:
        return np.zeros(0)
    d = np.arange(-half, half + 1, dtype=np.float32)
    dx, dy = np.meshgrid(d, d)

    def patches(img, px):
        mx = (np.asarray(px, np.float32)[:, 0, None, None] + dx).reshape(-1, dx.shape[1])
        my = (np.asarray(px, np.float32)[:, 1, None, None] + dy).reshape(-1, dx.shape[1])
        out = cv2.remap(np.asarray(img, np.float32), mx, my, cv2.INTER_LINEAR, borderMode=cv2.BORDER_REPLICATE)
        out = out.reshape(len(px), -1)
        out -= out.mean(1, keepdims=True)
        return out

    a, b = patches(img_a, px_a), patches(img_b, px_b)
    return (a * b).sum(1) / np.maximum(np.sqrt((a * a).sum(1) * (b * b).sum(1)), 1e-9)


def _crop_box(px, w: int, h: int):
    """((x0, y0), (x1, y1)) of the points ``px`` (p, 2) with room for LK's windows at every pyramid
    level (:data:`ANCHOR_WINDOW_PX` at 1/4 scale, and the gate's search), within a w x h image."""
    m = 2 * ANCHOR_WINDOW_PX + ANCHOR_GATE_PX + 8
    lo = np.floor(np.min(px, axis=0) - m).astype(int)
    hi = np.ceil(np.max(px, axis=0) + m).astype(int)
    return (max(0, lo[0]), max(0, lo[1])), (min(w, hi[0]), min(h, hi[1]))


class AnchorPoints:
    """Points of the neutral reference image (:class:`ReferenceView`: the head at the
    reconstruction's pose, R = I), found again in each frame by pyramidal Lucas-Kanade started
    where the frame's fit puts them; kept when LK converges within :data:`ANCHOR_GATE_PX` of that
    and the patch there correlates with the reference's by more than :data:`ANCHOR_MIN_NCC`
    (normalized, so a change of gain or offset of the light does not drop it; LK alone stops on
    some texture near any start). Each is where a ray through a corner of the reference meets the
    fitted neutral face, so its 3-D position is the reconstruction's, not the tracker's: an
    absolute 2D-3D correspondence that neither slides with the detector nor drifts as
    frame-to-frame points do. Only on the rigid part of the face (no basis field moves it more
    than ``rigid_mm``), where the reference shows the surface as it is in every frame. When the
    video camera is not the reference's (another ``K``, distortion or size) the reference is first
    resampled into the video camera: the same place, other intrinsics (the tracker takes the video
    camera to stand where the capture's left camera stood).

    The reference is one image: a frame lit differently, or a head turned far from it, leaves fewer
    anchors. On the dev videos (median per frame 114 / 96) with their frames' gamma at 0.7, or a
    light falling off across the frame: 52-83, and the rotation error 1.98 / 1.94 and 1.86 / 1.69
    deg median, against 2.11 / 2.10 and 2.18 / 1.89 without anchors. A forward-backward check as
    :class:`TexturePoints` has, instead of the correlation, measured no better at twice the cost.
    With fewer than :data:`MIN_ANCHORS` a frame has none, and its pose is fitted as without them."""

    def __init__(self, person: PersonModel, K, dist, image_size, rigid_mm: float = 2.0, max_points: int = 200):
        import cv2
        import open3d as o3d

        from workbench.conversions import project_px
        from workbench.template import load_template

        ref = person.reference
        if ref is None:
            raise ValueError("AnchorPoints needs a person with a reference view (PersonModel.reference)")
        self.person, self.K = person, np.asarray(K, float)
        self.dist = np.zeros(5) if dist is None else np.asarray(dist, float).ravel()
        w, h = (int(x) for x in image_size)
        self.gray = self._in_camera(ref, self.K, self.dist, (w, h))
        faces = np.asarray(load_template(person.template_variant).faces)
        rigid_tri = (person.motion_mm[faces] < rigid_mm).all(1)
        self.points_total = 0
        self.mm = np.zeros((0, 3))
        self.basis = np.zeros((len(person.basis_mm), 0, 3))
        self.px_ref = np.zeros((0, 2), np.float32)
        if not rigid_tri.any():
            return
        uv = project_px(person.neutral_mm, self.K, self.dist)            # raw px of the video camera, R = I
        mask = _triangles_mask(uv, faces[rigid_tri], (h, w), 7)    # corners whose window stays on it
        corners = cv2.goodFeaturesToTrack(self.gray, max_points, 0.01, 5, mask=mask, blockSize=5)
        if corners is None:
            return
        corners = corners.reshape(-1, 2)
        d = _pixel_rays(corners, self.K, self.dist)
        scene = o3d.t.geometry.RaycastingScene()
        scene.add_triangles(o3d.core.Tensor(person.neutral_mm.astype(np.float32)),
                            o3d.core.Tensor(faces.astype(np.uint32)))
        hit = scene.cast_rays(o3d.core.Tensor(np.c_[np.zeros_like(d), d].astype(np.float32)))
        tri = hit["primitive_ids"].numpy().astype(np.int64)
        good = np.isfinite(hit["t_hit"].numpy())
        good[good] = rigid_tri[tri[good]]                             # the visible surface there is rigid
        uvb = hit["primitive_uvs"].numpy()[good].astype(float)        # weights of the 2nd and 3rd corner
        bary = np.c_[1.0 - uvb.sum(1), uvb]
        cidx = faces[tri[good]]
        self.px_ref = corners[good].astype(np.float32)
        self.mm = np.einsum("pj,pjd->pd", bary, person.neutral_mm[cidx])
        self.basis = np.einsum("pj,kpjd->kpd", bary, person.basis_mm[:, cidx])
        self.points_total = len(self.mm)

    @staticmethod
    def _in_camera(ref: ReferenceView, K, dist, size) -> np.ndarray:
        """The reference image as the video camera (``K``, ``dist``, ``size``) would see it from the
        same place: a copy when the cameras agree, else resampled through the rays."""
        import cv2

        from workbench.conversions import project_px

        g = np.asarray(ref.gray)
        rdist = np.asarray(ref.dist, float).ravel()
        if ((g.shape[1], g.shape[0]) == tuple(size) and np.allclose(ref.K, K, atol=1e-9)
                and rdist.shape == dist.shape and np.allclose(rdist, dist, atol=1e-12)):
            return g                                    # read only: LK and the correlation take crops of it
        w, h = size
        u, v = np.meshgrid(np.arange(w, dtype=float), np.arange(h, dtype=float))
        src = project_px(_pixel_rays(np.c_[u.ravel(), v.ravel()], K, dist), np.asarray(ref.K, float),
                         rdist).astype(np.float32)
        return cv2.remap(g, src[:, 0].reshape(h, w), src[:, 1].reshape(h, w), cv2.INTER_LINEAR,
                         borderMode=cv2.BORDER_CONSTANT, borderValue=0)

    def track(self, bgr, state: FitState):
        """(neutral points (p, 3), undistorted px (p, 2), fields (k, p, 3)) of the anchors found in
        this frame near where ``state`` (this frame's fit) puts them, or None."""
        import cv2

        from workbench.conversions import project_px

        if self.points_total < MIN_ANCHORS:
            return None
        c = self.person.centre_mm
        X = (self.mm + np.tensordot(state.a, self.basis, 1) - c) @ state.R.T + c + state.T
        if np.any(X[:, 2] <= 0):
            return None
        pred = project_px(X, self.K, self.dist).astype(np.float32)
        img = np.asarray(bgr)
        (x0, y0), (x1, y1) = _crop_box(np.vstack([pred, self.px_ref]), img.shape[1], img.shape[0])
        if x1 - x0 < ANCHOR_WINDOW_PX or y1 - y0 < ANCHOR_WINDOW_PX:
            return None
        # LK's pyramids on the face alone; one box for both images (LK wants them the same size)
        gray = cv2.cvtColor(img[y0:y1, x0:x1], cv2.COLOR_BGR2GRAY)
        ref = self.gray[y0:y1, x0:x1]
        off = np.array([x0, y0], np.float32)
        win = (ANCHOR_WINDOW_PX, ANCHOR_WINDOW_PX)
        ref_pts = (self.px_ref - off).reshape(-1, 1, 2)
        p1, st1, _ = cv2.calcOpticalFlowPyrLK(ref, gray, ref_pts, (pred - off).reshape(-1, 1, 2),
                                              winSize=win, maxLevel=2, criteria=ANCHOR_LK_STOP,
                                              flags=cv2.OPTFLOW_USE_INITIAL_FLOW)
        p1 = p1.reshape(-1, 2) + off
        ok = (st1.ravel() == 1) & (np.linalg.norm(p1 - pred, axis=1) < ANCHOR_GATE_PX)
        ok[ok] = _patch_ncc(ref, ref_pts.reshape(-1, 2)[ok], gray, p1[ok] - off) > ANCHOR_MIN_NCC
        if ok.sum() < MIN_ANCHORS:
            return None
        return self.mm[ok], undistort_px(p1[ok], self.K, self.dist), self.basis[:, ok]

"""What the receiver knows and shows: the template and emotion-rule tables both ends hold, the
face frame, the animated and the displayed avatar, and the 2-bit emoticon (paper §1).

Shared knowledge
----------------
Sender and receiver both hold the template (connectivity, UVs, regions; ``meshes/``) and the
emotion library (``meshes/emotions.json``): the receiver's app ships them, as it ships three.js.
:func:`receiver_model` derives from them what a receiver needs, identified by two CRC-32
"versions" that every avatar package names, so a receiver with other tables rejects the package
instead of showing a wrong face:

* the *template version*: CRC-32 of the faces, UVs and region labels;
* the *emotion rule version*: CRC-32 of the tables of the rule below.

The emotion rule is the paper's percentage transfer (``workbench.affect.transfer.percentage_transfer``)
made linear: with ``u`` the decoded neutral face (face frame, below), ``E(u)`` its per-vertex
local dimensions (region bounding-box extents blended by the smoothed region memberships ``W``,
``transfer.local_dimensions``) and ``P_e = d_e / E(template)`` the template's emotion displacement
as a fraction of the template's own dimensions, emotion weights ``w`` give

    u(w) = u + sum_e w_e P_e * E(u)            (per vertex and axis)

which equals ``affect.blend`` of ``affect.emotion_frames(..., "percentage")`` (mapped to the face
frame) exactly. So the package carries no emotion fields at all: ``W`` and ``P_e`` are tables of
the template and the library.

The displayed avatar
--------------------
What the viewer shows is ``workbench.affect.avatar``'s display of ``u(w)`` (:func:`animate_display`):
the template without its mouth and eye openings, subdivided (a fixed sparse map of the 468
vertices), the lips closed at neutral, a mouth interior that follows the jaw, eyeballs, and the
emotions' folds blended by the same weights. Its tables (:func:`viewer_assets` ``display``) are the
template's, so it adds nothing to the package; ``telepresence.js`` derives the same vertices.

Face frame
----------
The template's axes (x = subject's left, y up, z toward the viewer) at the fitted face's true
size, origin at the template origin (about the centre of the head): ``u = R^T (x_cam - t)`` with
``camera_from_template = (R, t, s)``. Head pose (yaw about y, pitch about x, roll about z,
degrees) turns the face about that origin: ``R_pose = R_y(yaw) R_x(pitch) R_z(roll)`` (three.js
Euler order ``"YXZ"``).
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from workbench import _checks
from workbench.conversions import matrix_from_euler_yxz_deg
from workbench.geometry import vertex_adjacency

from workbench.telepresence.bits import crc32_arrays

EMOTIONS = ("happy", "sad", "fear", "disgust", "anger", "surprise")   # stream channel order
POSE_CHANNELS = ("yaw_deg", "pitch_deg", "roll_deg")
EMOTION_RULE = "percentage"           # the only rule of version 1 (module docstring)
_SMOOTH_ROUNDS = 3                    # as transfer.local_dimensions

# Emoticon level: 2 bits name one of four faces (paper §1's emoticon display)
EMOTICONS = ("neutral", "positive", "negative", "surprised")
EMOTICON_OF = {"happy": 1, "sad": 2, "fear": 2, "disgust": 2, "anger": 2, "surprise": 3}
EMOTICON_MIN_WEIGHT = 0.5            # below this the face counts as neutral


@dataclass(frozen=True, eq=False)
class ReceiverModel:
    """The template and emotion-rule tables both ends hold (module docstring).

    faces        : (m, 3) int64, template connectivity
    uvs          : (n, 2) float64, u right, v down from the top row
    labels       : (n,) int64, region of each vertex
    template_mm  : (n, 3) float64, template vertices (template frame, mm)
    memberships  : (n, 13) float64, smoothed region memberships W (rows sum to 1)
    ratios       : (6, n, 3) float64, P_e = d_e / E(template) per emotion of :data:`EMOTIONS`
    display      : ``workbench.affect.avatar.DisplayModel`` of the template (None for "paper"): the
                   displayed avatar (subdivision, mouth interior, eyes, folds), derived from the
                   template at the receiver, so it costs no bandwidth
    display_folds: (6, q, 3) float64, each emotion's fold displacement per unit size (template frame)
    """

    template_id: str
    template_version: int
    rule_version: int
    faces: np.ndarray
    uvs: np.ndarray
    labels: np.ndarray
    template_mm: np.ndarray
    memberships: np.ndarray
    ratios: np.ndarray
    display: object = None
    display_folds: np.ndarray | None = None

    def __post_init__(self):
        n = len(self.template_mm)
        _checks.set_readonly(self, "template_mm", (-1, 3))
        _checks.set_readonly(self, "faces", (-1, 3), np.int64)
        _checks.set_readonly(self, "uvs", (n, 2))
        _checks.set_readonly(self, "labels", (n,), np.int64)
        _checks.set_readonly(self, "memberships", (n, -1))
        _checks.set_readonly(self, "ratios", (len(EMOTIONS), n, 3))

    @property
    def n_vertices(self) -> int:
        return len(self.template_mm)

    def local_dimensions(self, vertices_mm) -> np.ndarray:
        """(n, 3) ``E(u) = W @ region extents(u)``, as ``transfer.local_dimensions``."""
        v = _checks.as_array(vertices_mm, "vertices_mm", (self.n_vertices, 3))
        n_regions = self.memberships.shape[1]
        E = np.ones((n_regions, 3))
        for r in range(n_regions):
            m = self.labels == r
            if m.any():
                E[r] = np.maximum(v[m].max(0) - v[m].min(0), 1e-6)
        return self.memberships @ E

    def expression_offsets(self, neutral_mm, weights) -> np.ndarray:
        """(n, 3) mm: ``sum_e w_e P_e * E(neutral)`` for weights (6,) of :data:`EMOTIONS`."""
        w = _checks.as_array(weights, "weights", (len(EMOTIONS),))
        return np.einsum("e,eij->ij", w, self.ratios) * self.local_dimensions(neutral_mm)


def _memberships(faces: np.ndarray, labels: np.ndarray, n: int, n_regions: int) -> np.ndarray:
    """As ``transfer.local_dimensions``' W: one-hot regions, three rounds of one-ring averaging
    (the test checks that both give the same dimensions)."""
    W = np.zeros((n, n_regions))
    W[np.arange(n), labels] = 1.0
    A = vertex_adjacency(n, faces)                                     # (n, n)
    deg = np.asarray(A.sum(1)).ravel()
    for _ in range(_SMOOTH_ROUNDS):
        W = 0.5 * W + 0.5 * (A @ W) / np.maximum(deg, 1)[:, None]
    return W / W.sum(1, keepdims=True)



def receiver_model(template, library) -> ReceiverModel:
    """The receiver's tables for ``template`` and the emotion ``library`` on it.

    Examples
    --------
    >>> from workbench.template import load_template
    >>> from workbench.affect.library import load_library
    >>> m = receiver_model(load_template("full"), load_library("full"))
    >>> m.ratios.shape, round(float(m.memberships.sum(1).max()), 9)
    ((6, 468, 3), 1.0)
    """
    from workbench.affect.transfer import local_dimensions
    from workbench.template import REGION_NAMES

    if library.n_vertices != template.n_vertices:
        raise ValueError(f"library has {library.n_vertices} vertices but the {template.variant!r} template "
                         f"has {template.n_vertices}")
    missing = [e for e in EMOTIONS if e not in library.emotions]
    if missing:
        raise ValueError(f"library lacks the emotions {missing}; has {sorted(library.emotions)}")
    t_mm = np.asarray(template.vertices_mm, float)
    E_src = local_dimensions(t_mm, template.faces, template.labels)
    ratios = np.stack([library.displacement_mm(e) / E_src for e in EMOTIONS])
    W = _memberships(np.asarray(template.faces), np.asarray(template.labels), template.n_vertices,
                     len(REGION_NAMES))
    # versions cover exactly what the receiver uses, at the precision it is shipped (float32)
    tver = crc32_arrays(np.asarray(template.faces, "<i4"), np.asarray(template.uvs, "<f4"),
                         np.asarray(template.labels, "<i4"), t_mm.astype("<f4"))
    rver = crc32_arrays(W.astype("<f4"), ratios.astype("<f4"))
    display = folds = None
    if template.variant == "full":
        from workbench.affect import avatar

        display = avatar.display_model("full")
        folds = np.stack([display.folds_for(library.emotions[e]) for e in EMOTIONS])
    return ReceiverModel(template.variant, tver, rver, template.faces, template.uvs, template.labels, t_mm, W, ratios,
                         display, folds)


def face_frame_mm(vertices_cam_mm, camera_from_template) -> np.ndarray:
    """(n, 3) face-frame vertices (module docstring: template axes, true size) of camera-frame ones:
    ``u = R^T (x_cam - t)``."""
    sim = camera_from_template
    return (np.asarray(vertices_cam_mm, float) - sim.t) @ sim.R


def pose_matrix(yaw_deg: float, pitch_deg: float, roll_deg: float) -> np.ndarray:
    """(3, 3) ``R_y(yaw) R_x(pitch) R_z(roll)`` in the face frame (three.js Euler "YXZ"): the
    stream's head pose (:func:`workbench.conversions.matrix_from_euler_yxz_deg`)."""
    return matrix_from_euler_yxz_deg(yaw_deg, pitch_deg, roll_deg)


def animate(model: ReceiverModel, neutral_mm, weights, pose_deg=None) -> np.ndarray:
    """(n, 3) face-frame vertices of one frame: emotion rule, then head pose about the origin."""
    v = np.asarray(neutral_mm, float) + model.expression_offsets(neutral_mm, weights)
    if pose_deg is not None:
        v = v @ pose_matrix(*np.asarray(pose_deg, float)).T
    return v


def animate_display(model: ReceiverModel, neutral_mm, weights, pose_deg=None, state=None) -> np.ndarray:
    """(N, 3) face-frame vertices of the *displayed* avatar of one frame (``affect.avatar``): the
    emotion rule on the 468 vertices, the display derived from them (lips closed at neutral, mouth
    interior following the jaw, eyes), the emotions' folds blended by the same weights, then head
    pose. ``state``: ``model.display.neutral(neutral_mm)`` to reuse across frames."""
    if model.display is None:
        raise ValueError(f"the {model.template_id!r} template has no displayed avatar (only 'full' has)")
    w = _checks.as_array(weights, "weights", (len(EMOTIONS),))
    st = state if state is not None else model.display.neutral(neutral_mm)
    base = animate(model, neutral_mm, w)
    v = st.frame(base, np.einsum("e,eqj->qj", w, model.display_folds))
    if pose_deg is not None:
        v = v @ pose_matrix(*np.asarray(pose_deg, float)).T
    return v


def shown(model: ReceiverModel, neutral_mm, weights, pose_deg=None, state=None) -> np.ndarray:
    """The vertices the receiver shows for one frame: the displayed avatar (:func:`animate_display`:
    lips closed at neutral, mouth interior, eyes, folds) where the template has one, else the
    template's own (:func:`animate`), whose mouth is bridged by triangles."""
    if model.display is None:
        return animate(model, neutral_mm, weights, pose_deg)
    return animate_display(model, neutral_mm, weights, pose_deg, state)


# ----------------------------------------------------------------------------- emoticon level


def emoticon_codes(weights) -> np.ndarray:
    """(T,) int in 0..3, the 2-bit emoticon of each frame (:data:`EMOTICONS`): the strongest
    emotion if its weight reaches 0.5 (happy = positive, surprise = surprised, the others
    negative), else neutral."""
    w = _checks.as_array(weights, "weights", (-1, len(EMOTIONS)))
    best = w.argmax(1)
    codes = np.array([EMOTICON_OF[EMOTIONS[b]] for b in best], np.int64)
    return np.where(w.max(1) >= EMOTICON_MIN_WEIGHT, codes, 0)


def emoticon_events(weights) -> list:
    """[(frame, code)] at the first frame and at every change: 2 bits each on the wire."""
    c = emoticon_codes(weights)
    return [(int(i), int(c[i])) for i in range(len(c)) if i == 0 or c[i] != c[i - 1]]


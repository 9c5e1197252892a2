"""Affect synthesis: FACS action units on the template, emotions, and transfer to a fitted face.

Paper §3 (fig. 9). Each FACS action unit (Ekman & Friesen, "Facial Action Coding System",
1978) is a smooth displacement field over the full template (template frame: x = subject's
left, y up, z toward the viewer; millimetres), built from a few *handles*: a set of anchor
vertices, a displacement at intensity 1, a falloff radius ``r`` (weight
``smoothstep(1 - d / r)`` of the Euclidean distance ``d`` to the nearest anchor, C1 and
compact) and a *gate* (the regions the handle may move: it keeps the upper lid still when the
lower lid moves, and the upper lip when the jaw drops, across openings the template's
triangles bridge). AU26 (jaw drop) is a rotation of the lower face about a hinge near the
temporomandibular joint, blended by a smooth weight. Magnitudes are documented per AU in
``meshes/EMOTIONS.md`` and in :data:`AU_SPECS`.

Emotions are EMFACS prototypes (Friesen & Ekman 1983, as summarised in Ekman, Friesen &
Hager, FACS Investigator's Guide 2002): sums of AU fields weighted by intensities; the FACS
letter grades map to ``A = 0.2 ... E = 1.0`` (:data:`FACS_INTENSITY`).

Transfer to a fitted face (both work in the fitted face's own template frame, reached with
the reconstruction's ``camera_from_template`` similarity, so any pose works):

* ``"percentage"`` (the paper's per-vertex percentage deformation). With ``W`` (n, 13) the
  region memberships (one-hot labels smoothed by three rounds of one-ring averaging so that
  scales vary continuously across region borders) and ``E_r`` (3,) the axis-aligned
  bounding-box extents of region ``r`` in the template frame, a vertex's local face
  dimensions are ``E_i = sum_r W_ir E_r``. The source displacement is expressed as a
  percentage ``p_i = 100 d_i / E_i`` (per axis) of the template's dimensions and re-scaled by
  the fitted face's own dimensions, ``d'_i = p_i E'_i / 100``; on the template itself
  ``E' = E`` and the targets come back exactly.
* ``"deformation"`` (deformation transfer, Sumner & Popović, "Deformation transfer for
  triangle meshes", SIGGRAPH 2004). Per source triangle the deformation gradient
  ``Q = V' V^-1`` with ``V = [e1, e2, n / sqrt(|n|)]`` (their 4th-vertex construction); the
  target vertices minimise ``sum_t a_t |(E'_t(x) - Q_t E_t) E_t^+|_F^2`` (``E_t``: the
  target's neutral edge matrix (3, 2), ``E_t^+`` its pseudo-inverse, so the residual is the
  difference of in-plane deformation gradients, ``a_t`` the area): a sparse least-squares
  Poisson system solved by LU of its normal equations, with *anchors* held at the target's
  neutral position: the rim vertices that the source expression does not move.

Library code only: :func:`library_to_json` gives the ``meshes/emotions.json`` document;
``pipelines/build_emotions.py`` writes it.
"""
from __future__ import annotations

import json
from dataclasses import dataclass
from functools import lru_cache
from pathlib import Path

import numpy as np

from workbench.geometry import boundary_vertices, vertex_adjacency

from workbench import _checks
from workbench.fit.template import MESHES_DIR, REGION_NAMES
from workbench.types import StageError

TRANSFER_METHODS = ("percentage", "deformation")
FACS_INTENSITY = {"A": 0.2, "B": 0.4, "C": 0.6, "D": 0.8, "E": 1.0}
EMOTION_NAMES = ("neutral", "happy", "sad", "fear", "disgust", "anger", "surprise")
_ROUND_MM = 4            # emotions.json stores displacements to 1e-4 mm
_ZERO_MM = 1e-4          # displacements below this are dropped from the sparse field
_SMOOTH_ROUNDS = 3       # one-ring averaging rounds of the region memberships (percentage transfer)

_LOWER_FACE = ("upper_lip", "lower_lip", "chin", "left_cheek", "right_cheek", "left_jaw", "right_jaw")
_UPPER_FACE = ("forehead", "left_brow", "right_brow")

# EMFACS prototypes; intensities are multiples of the AU fields (1.0 = the documented magnitude).
# Sad and fear take AU4 at 0.6 so that AU1 still wins at the inner brow, which rises obliquely
# (the "grief muscle" look) instead of cancelling out; fear's jaw drop is slighter than surprise's.
EMOTIONS = {
    "neutral": {},
    "happy": {"AU6": 1.0, "AU12": 1.0},
    "sad": {"AU1": 1.0, "AU4": 0.6, "AU15": 1.0},
    "fear": {"AU1": 1.0, "AU2": 1.0, "AU4": 0.6, "AU5": 1.0, "AU7": 0.6, "AU20": 1.0, "AU26": 0.6},
    "disgust": {"AU9": 1.0, "AU15": 1.0, "AU16": 1.0},
    "anger": {"AU4": 1.0, "AU5": 1.0, "AU7": 1.0, "AU23": 1.0},
    "surprise": {"AU1": 1.0, "AU2": 1.0, "AU5": FACS_INTENSITY["B"], "AU26": 1.0},
}
EMFACS = {
    "happy": "AU6+AU12", "sad": "AU1+AU4+AU15", "surprise": "AU1+AU2+AU5B+AU26",
    "fear": "AU1+AU2+AU4+AU5+AU7+AU20+AU26", "disgust": "AU9+AU15+AU16", "anger": "AU4+AU5+AU7+AU23",
    "neutral": "(none)",
}

# name, summary of the field at intensity 1 (template frame; "out" = away from the midline)
AU_SPECS = {
    "AU1": ("inner brow raiser", "inner brow head up 7 mm, 0.5 mm forward; radius 25 mm over brow and forehead"),
    "AU2": ("outer brow raiser", "outer third of the brow up 6 mm; radius 18 mm"),
    "AU4": ("brow lowerer", "inner brow down 4 mm, 3 mm toward the midline, 1 mm forward; radius 18 mm; "
            "upper lid skin follows at 40 %"),
    "AU5": ("upper lid raiser", "upper lid margin up 2.5 mm, 0.3 mm back; radius 6 mm; upper lid only"),
    "AU6": ("cheek raiser", "infraorbital cheek up 3.5 mm, 1.5 mm forward, 0.5 mm out (radius 25 mm); "
            "lower lid margin up 1.5 mm (radius 6 mm)"),
    "AU7": ("lid tightener", "lower lid margin up 2 mm (radius 7 mm), upper lid margin down 0.8 mm (radius 5 mm)"),
    "AU9": ("nose wrinkler", "alae up 3.5 mm (radius 12 mm), upper lip centre up 1.5 mm, nasal root skin down "
            "2 mm, inner brow down 2 mm"),
    "AU12": ("lip corner puller", "lip corners up 5.5 mm, back 4 mm, out 3.5 mm (|d| = 7.6 mm); radius 22 mm"),
    "AU15": ("lip corner depressor", "lip corners down 4.5 mm, out 0.5 mm, back 0.5 mm; radius 20 mm"),
    "AU16": ("lower lip depressor", "lower lip centre down 3.5 mm, 1.5 mm forward; radius 14 mm; lower lip and chin"),
    "AU20": ("lip stretcher", "lip corners out 5 mm, back 2 mm, down 1 mm; radius 22 mm"),
    "AU23": ("lip tightener", "lip corners 2 mm toward the midline (radius 12 mm); vermilion margins 1 mm "
             "toward the lip line and 1 mm forward (radius 8 mm)"),
    "AU26": ("jaw drop", "lower face rotated 4.1 deg about a hinge at (0, 5, -75) mm (11 mm arc at the chin) "
             "plus the condyle's glide (1.5 mm down, 5 mm forward): chin (vertex 152) 9.7 mm down, 2.4 mm "
             "back; lower lip, chin and jaw follow fully, the cheeks fade out"),
}


# ----------------------------------------------------------------------------- data


@dataclass(frozen=True, eq=False)
class ActionUnit:
    """One FACS action unit as a sparse displacement field at intensity 1.

    vertex_indices   : (k,) int64, the vertices it moves (template vertex numbering)
    displacements_mm : (k, 3) float64, template frame, mm
    """

    code: str
    name: str
    description: str
    vertex_indices: np.ndarray
    displacements_mm: np.ndarray

    def __post_init__(self):
        _checks.set_readonly(self, "vertex_indices", (-1,), np.int64)
        _checks.set_readonly(self, "displacements_mm", (len(self.vertex_indices), 3))

    def dense(self, n_vertices: int) -> np.ndarray:
        """(n, 3) float64 field with zeros off the support."""
        out = np.zeros((n_vertices, 3))
        out[self.vertex_indices] = self.displacements_mm
        return out


@dataclass(frozen=True, eq=False)
class EmotionLibrary:
    """AU fields and emotion prototypes for one template variant.

    template_variant : "full" or "paper"
    n_vertices       : vertex count of that template
    action_units     : dict code -> ActionUnit
    emotions         : dict name -> dict AU code -> intensity (EMFACS prototypes)
    """

    template_variant: str
    n_vertices: int
    action_units: dict
    emotions: dict

    def displacement_mm(self, emotion) -> np.ndarray:
        """(n, 3) template-frame displacement of an emotion name or an {AU: intensity} dict."""
        if isinstance(emotion, str):
            _checks.check_choice(emotion, "emotion", self.emotions)
            emotion = self.emotions[emotion]
        d = np.zeros((self.n_vertices, 3))
        for code, w in dict(emotion).items():
            _checks.check_choice(code, "action unit", self.action_units)
            d += float(w) * self.action_units[code].dense(self.n_vertices)
        return d

    def restricted(self, full_index, variant: str = "paper") -> "EmotionLibrary":
        """The library on a sub-template whose vertex k is full-template vertex ``full_index[k]``."""
        idx = _checks.as_array(full_index, "full_index", (-1,), np.int64)
        if len(idx) and (idx.min() < 0 or idx.max() >= self.n_vertices):
            raise ValueError(f"full_index must lie in [0, {self.n_vertices}); got range [{idx.min()}, {idx.max()}]")
        aus = {}
        for code, au in self.action_units.items():
            d = au.dense(self.n_vertices)[idx]
            keep = np.flatnonzero(np.linalg.norm(d, axis=1) > 0)
            aus[code] = ActionUnit(code, au.name, au.description, keep, d[keep])
        return EmotionLibrary(variant, len(idx), aus, {k: dict(v) for k, v in self.emotions.items()})


# ----------------------------------------------------------------------------- building the AUs


def _smoothstep(x):
    x = np.clip(x, 0.0, 1.0)
    return x * x * (3 - 2 * x)


class _Geometry:
    """Named vertex sets of the full template, found from its regions and MediaPipe's contours."""

    def __init__(self, template, sets: dict):
        self.t = template
        self.v = np.asarray(template.vertices_mm, float)
        self.n = len(self.v)
        self.lab = np.asarray(template.labels)
        self.sets = sets

    def region(self, *names) -> np.ndarray:
        return np.isin(self.lab, [REGION_NAMES.index(r) for r in names])

    def side(self, s: int) -> np.ndarray:
        """Mask of the subject's left (s = +1, x > 0) or right (s = -1) half, midline in both."""
        return s * self.v[:, 0] >= -1e-9

    def eye_split(self, s: int):
        """(upper-lid contour, lower-lid contour, upper eye-region mask, lower eye-region mask)."""
        name = "left" if s > 0 else "right"
        contour = np.array(self.sets[f"{name}_eye"])
        c = self.v[contour]
        inner, outer = contour[np.argmin(np.abs(c[:, 0]))], contour[np.argmax(np.abs(c[:, 0]))]
        a, b = self.v[inner], self.v[outer]

        def line_y(x):  # height of the corner-to-corner line at x
            return a[1] + (b[1] - a[1]) * (x - a[0]) / (b[0] - a[0])

        above = self.v[:, 1] > line_y(self.v[:, 0]) + 1e-6
        corners = np.isin(contour, [inner, outer])
        up = contour[above[contour] & ~corners]
        lo = contour[~above[contour] & ~corners]
        eye = self.region(f"{name}_eye")
        return up, lo, eye & above, eye & ~above

    def brow(self, s: int) -> np.ndarray:
        name = "left" if s > 0 else "right"
        return np.array(self.sets[f"{name}_eyebrow"])

    def nearest(self, p) -> int:
        return int(np.argmin(np.linalg.norm(self.v - np.asarray(p, float), axis=1)))


def _handle(g: _Geometry, anchors, disp, radius_mm, gate) -> np.ndarray:
    """(n, 3) field: ``disp`` at the anchors, smoothstep falloff over ``radius_mm``, within ``gate``."""
    anchors = np.atleast_1d(np.asarray(anchors, np.int64))
    d = np.linalg.norm(g.v[:, None, :] - g.v[anchors][None, :, :], axis=2).min(1)  # (n,)
    w = _smoothstep(1.0 - d / radius_mm) * gate
    return w[:, None] * np.asarray(disp, float)[None, :]


def _bilateral(g: _Geometry, make) -> np.ndarray:
    """Sum of ``make(s)`` for s = +1 (subject's left) and -1 (right); ``make`` returns (n, 3)."""
    return make(+1) + make(-1)


def _au_fields(template, sets: dict) -> dict:
    """code -> (n, 3) dense displacement field at intensity 1, full template."""
    g = _Geometry(template, sets)
    v = g.v
    fields = {}
    upper_gate = g.region(*_UPPER_FACE)
    lower_gate = g.region(*_LOWER_FACE)
    kp = template.key_points

    def brow_gate(s):
        up, lo, eye_up, eye_lo = g.eye_split(s)
        return (upper_gate & g.side(s)) + 0.4 * (eye_up & g.side(s))

    def inner_brow(s):
        b = g.brow(s)
        return b[np.argsort(np.abs(v[b, 0]))[:2]]          # the two brow vertices nearest the midline

    def outer_brow(s):
        b = g.brow(s)
        return b[np.abs(v[b, 0]) > np.percentile(np.abs(v[b, 0]), 60)]

    fields["AU1"] = _bilateral(g, lambda s: _handle(g, inner_brow(s), (0, 7.0, 0.5), 25.0, brow_gate(s)))
    fields["AU2"] = _bilateral(g, lambda s: _handle(g, outer_brow(s), (0, 6.0, 0.0), 18.0, brow_gate(s)))
    fields["AU4"] = _bilateral(g, lambda s: _handle(g, inner_brow(s), (-3.0 * s, -4.0, 1.0), 18.0, brow_gate(s)))

    def lid(s, upper: bool, disp, radius):
        up, lo, eye_up, eye_lo = g.eye_split(s)
        return _handle(g, up if upper else lo, disp, radius, (eye_up if upper else eye_lo).astype(float))

    fields["AU5"] = _bilateral(g, lambda s: lid(s, True, (0, 2.5, -0.3), 6.0))

    def cheek(s):
        p = g.nearest((40.0 * s, 8.0, 40.0))
        gate = (g.region("left_cheek" if s > 0 else "right_cheek")).astype(float)
        return _handle(g, [p], (0.5 * s, 3.5, 1.5), 25.0, gate) + lid(s, False, (0, 1.5, 0), 6.0)

    fields["AU6"] = _bilateral(g, cheek)
    fields["AU7"] = _bilateral(g, lambda s: lid(s, False, (0, 2.0, 0), 7.0) + lid(s, True, (0, -0.8, 0), 5.0))

    nose = g.region("nose")
    ala_gate = g.region("nose", "left_cheek", "right_cheek", "upper_lip").astype(float)

    def ala(s):
        idx = np.flatnonzero(nose & (s * v[:, 0] > 10.0) & (v[:, 1] < -5.0))
        return _handle(g, idx, (0, 3.5, 0), 12.0, ala_gate * g.side(s))

    upper_lip_centre = np.flatnonzero(g.region("upper_lip") & (np.abs(v[:, 0]) < 6.0))
    fields["AU9"] = (_bilateral(g, ala)
                     + _handle(g, upper_lip_centre, (0, 1.5, 0), 10.0, g.region("upper_lip").astype(float))
                     + _handle(g, [168], (0, -2.0, 0), 15.0, (g.region("nose", "forehead") & (v[:, 1] > 20)).astype(float))
                     + _bilateral(g, lambda s: _handle(g, inner_brow(s), (0, -2.0, 0), 15.0, brow_gate(s))))

    def corner(s):
        return [kp["left_mouth_corner"] if s > 0 else kp["right_mouth_corner"], 308 if s > 0 else 78]

    def lip_corner(disp, radius):
        return _bilateral(g, lambda s: _handle(g, corner(s), (disp[0] * s, disp[1], disp[2]), radius,
                                               lower_gate & g.side(s)))

    fields["AU12"] = lip_corner((3.5, 5.5, -4.0), 22.0)
    fields["AU15"] = lip_corner((0.5, -4.5, -0.5), 20.0)
    fields["AU20"] = lip_corner((5.0, -1.0, -2.0), 22.0)

    lower_lip = g.region("lower_lip")
    lower_centre = np.flatnonzero(lower_lip & (np.abs(v[:, 0]) < 12.0))
    fields["AU16"] = _handle(g, lower_centre, (0, -3.5, 1.5), 14.0, g.region("lower_lip", "chin").astype(float))

    outer = np.array(sets["lips_outer"])
    up_margin = outer[g.region("upper_lip")[outer] & (np.abs(v[outer, 0]) < 20.0)]
    lo_margin = outer[lower_lip[outer] & (np.abs(v[outer, 0]) < 20.0)]
    fields["AU23"] = (lip_corner((-2.0, 0.0, 0.0), 12.0)
                      + _handle(g, up_margin, (0, -1.0, 1.0), 8.0, g.region("upper_lip").astype(float))
                      + _handle(g, lo_margin, (0, 1.0, 1.0), 8.0, lower_lip.astype(float)))

    # AU26: rotation about the x axis through a hinge near the TMJ, blended below the lip line
    hinge = np.array([0.0, 5.0, -75.0])
    chin = v[152]
    theta = 11.0 / np.linalg.norm((chin - hinge)[1:])                     # 11 mm arc at the chin
    c, s_ = np.cos(theta), np.sin(theta)
    Rx = np.array([[1, 0, 0], [0, c, -s_], [0, s_, c]])
    glide = np.array([0.0, -1.5, 5.0])   # the condyle slides forward and down as the jaw opens
    rot = (v - hinge) @ Rx.T + hinge - v + glide                          # (n, 3) full jaw offset
    y_line = 0.5 * (v[13, 1] + v[14, 1])                                  # between the inner lips
    band = 1.5 + np.maximum(0.0, np.abs(v[:, 0]) - 20.0)                 # sharp in the mouth, soft outside
    w = _smoothstep((y_line - v[:, 1]) / band) * lower_gate
    fields["AU26"] = w[:, None] * rot
    return fields


def build_library(template, sets: dict | None = None) -> EmotionLibrary:
    """Build the AU fields and EMFACS emotions on the full template (deterministic).

    Parameters
    ----------
    template : Template
        The ``"full"`` template (468 vertices, MediaPipe numbering).
    sets : dict, optional
        ``meshes/landmark_sets.json`` (read from ``meshes/`` if omitted).

    Returns
    -------
    EmotionLibrary

    Raises
    ------
    ValueError
        If ``template`` is not the full variant.
    """
    if template.variant != "full":
        raise ValueError(f"template must be the 'full' variant (MediaPipe numbering); got {template.variant!r}; "
                         "build on 'full' and use EmotionLibrary.restricted(template.full_index)")
    if sets is None:
        sets = json.loads((MESHES_DIR / "landmark_sets.json").read_text())
    fields = _au_fields(template, sets)
    aus = {}
    for code, (name, desc) in AU_SPECS.items():
        d = np.round(fields[code], _ROUND_MM)
        keep = np.flatnonzero(np.abs(d).max(1) >= _ZERO_MM)
        aus[code] = ActionUnit(code, name, desc, keep, d[keep])
    return EmotionLibrary("full", template.n_vertices, aus, {k: dict(v) for k, v in EMOTIONS.items()})


def library_to_json(lib: EmotionLibrary) -> dict:
    """The ``meshes/emotions.json`` document (deterministic; displacements to 1e-4 mm)."""
    return {
        "schema": "workbench emotions v1",
        "template": lib.template_variant,
        "n_vertices": lib.n_vertices,
        "units": "mm",
        "frame": "template: x = subject's left, y up, z toward the viewer",
        "index_base": 0,
        "intensity_convention": "field at intensity 1 = the documented magnitude; FACS grades A..E = "
                                + ", ".join(f"{k} {v}" for k, v in FACS_INTENSITY.items()),
        "action_units": [
            {"code": au.code, "name": au.name, "description": au.description,
             "max_displacement_mm": round(float(np.linalg.norm(au.displacements_mm, axis=1).max(initial=0)), 4),
             "vertex_indices": au.vertex_indices.tolist(),
             "displacements_mm": np.round(au.displacements_mm, _ROUND_MM).tolist()}
            for au in lib.action_units.values()
        ],
        "emotions": {name: {"emfacs": EMFACS.get(name, ""), "action_units": dict(w)}
                     for name, w in lib.emotions.items()},
    }


def library_from_json(d: dict, path="<emotions>") -> EmotionLibrary:
    """Parse :func:`library_to_json`'s document; ValueError naming ``path`` on any defect."""
    try:
        n = int(d["n_vertices"])
        aus = {}
        for a in d["action_units"]:
            idx = np.array(a["vertex_indices"], np.int64)
            if len(idx) and (idx.min() < 0 or idx.max() >= n):
                raise ValueError(f"AU {a['code']} vertex index outside [0, {n})")
            aus[a["code"]] = ActionUnit(a["code"], a["name"], a["description"], idx,
                                        np.array(a["displacements_mm"], float).reshape(len(idx), 3))
        emotions = {}
        for name, e in d["emotions"].items():
            for code in e["action_units"]:
                if code not in aus:
                    raise ValueError(f"emotion {name!r} uses unknown AU {code!r}")
            emotions[name] = {k: float(w) for k, w in e["action_units"].items()}
        return EmotionLibrary(d["template"], n, aus, emotions)
    except (KeyError, TypeError, ValueError) as exc:
        raise ValueError(f"{path}: not a valid emotions file ({exc})") from exc


@lru_cache(maxsize=4)
def load_library(variant: str = "full", path: str | None = None) -> EmotionLibrary:
    """Load ``meshes/emotions.json``; ``"paper"`` restricts it with the paper template's full_index."""
    from workbench.fit.template import TEMPLATE_VARIANTS, load_template

    _checks.check_choice(variant, "variant", TEMPLATE_VARIANTS)
    p = Path(path) if path else MESHES_DIR / "emotions.json"
    if not p.is_file():
        raise FileNotFoundError(f"{p}: emotions file is missing; regenerate it with `python pipelines/build_emotions.py`")
    lib = library_from_json(json.loads(p.read_text()), p)
    if variant == "full":
        return lib
    return lib.restricted(load_template(variant).full_index, variant)


# ----------------------------------------------------------------------------- states


def interpolate(a, b, t: float) -> np.ndarray:
    """Vertices ``(1 - t) a + t b`` between two states (n, 3) for ``t`` in [0, 1].

    Examples
    --------
    >>> interpolate(np.zeros((1, 3)), np.ones((1, 3)), 0.25).tolist()
    [[0.25, 0.25, 0.25]]
    """
    a = _checks.as_array(a, "a", (-1, 3))
    b = _checks.as_array(b, "b", (len(a), 3))
    if not (isinstance(t, (int, float, np.floating, np.integer)) and 0.0 <= float(t) <= 1.0):
        raise ValueError(f"t must be a number in [0, 1]; got {t!r}")
    t = float(t)
    if t == 0.0:
        return a.copy()
    if t == 1.0:
        return b.copy()
    return (1.0 - t) * a + t * b


def blend(neutral, targets: dict, weights: dict) -> np.ndarray:
    """Weighted blend of several states: ``neutral + sum_k w_k (targets[k] - neutral)``.

    Parameters
    ----------
    neutral : (n, 3) float
    targets : dict name -> (n, 3) float, absolute positions of each state
    weights : dict name -> float (any real; 1 = the full state)
    """
    n0 = _checks.as_array(neutral, "neutral", (-1, 3))
    out = n0.copy()
    for name, w in weights.items():
        if name not in targets:
            raise ValueError(f"weights names an unknown state {name!r}; known: {sorted(targets)}")
        tgt = _checks.as_array(targets[name], f"targets[{name!r}]", (len(n0), 3))
        out = out + float(w) * (tgt - n0)
    return out


# ----------------------------------------------------------------------------- transfer


def _check_pair(source_neutral, source_target, target_neutral, faces):
    s0 = _checks.as_array(source_neutral, "source_neutral", (-1, 3))
    s1 = _checks.as_array(source_target, "source_target", (len(s0), 3))
    t0 = _checks.as_array(target_neutral, "target_neutral", (len(s0), 3))
    f = _checks.as_array(faces, "faces", (-1, 3), np.int64)
    if len(f) == 0 or f.min() < 0 or f.max() >= len(s0):
        raise ValueError(f"faces must index [0, {len(s0)}); got {len(f)} faces"
                         + (f" with range [{f.min()}, {f.max()}]" if len(f) else ""))
    return s0, s1, t0, f


def _neighbours(faces: np.ndarray, n: int):
    return vertex_adjacency(n, faces)


def region_dimensions(vertices, labels) -> np.ndarray:
    """(13, 3) axis-aligned bounding-box extents (mm) of each region of :data:`REGION_NAMES`.

    Regions with no vertex get NaN.
    """
    v = _checks.as_array(vertices, "vertices", (-1, 3))
    lab = _checks.as_array(labels, "labels", (len(v),), np.int64)
    out = np.full((len(REGION_NAMES), 3), np.nan)
    for r in range(len(REGION_NAMES)):
        m = lab == r
        if m.any():
            out[r] = v[m].max(0) - v[m].min(0)
    return out


def local_dimensions(vertices, faces, labels) -> np.ndarray:
    """(n, 3) per-vertex local face dimensions ``E_i = sum_r W_ir E_r`` (mm; module docstring)."""
    v = _checks.as_array(vertices, "vertices", (-1, 3))
    f = _checks.as_array(faces, "faces", (-1, 3), np.int64)
    lab = _checks.as_array(labels, "labels", (len(v),), np.int64)
    E = region_dimensions(v, lab)
    E = np.where(np.isfinite(E), np.maximum(E, 1e-6), 1.0)        # flat or empty regions: no division by 0
    W = np.zeros((len(v), len(REGION_NAMES)))
    W[np.arange(len(v)), lab] = 1.0
    A = _neighbours(f, len(v))
    deg = np.asarray(A.sum(1)).ravel()
    for _ in range(_SMOOTH_ROUNDS):
        W = 0.5 * W + 0.5 * (A @ W) / np.maximum(deg, 1)[:, None]
    W /= W.sum(1, keepdims=True)
    return W @ E


def percentage_transfer(source_neutral, source_target, target_neutral, faces, labels) -> np.ndarray:
    """Transfer an expression by per-vertex percentage deformation (paper §3).

    Parameters
    ----------
    source_neutral, source_target : (n, 3) float, template frame, mm
    target_neutral : (n, 3) float, the fitted face in its template frame (same connectivity)
    faces : (m, 3) int
    labels : (n,) int, region of each vertex (``template.labels``)

    Returns
    -------
    (n, 3) float64, the target with the expression, same frame as ``target_neutral``

    Examples
    --------
    >>> from workbench.fit.template import load_template
    >>> t = load_template("full"); d = np.zeros_like(t.vertices_mm); d[4, 1] = 2.0
    >>> out = percentage_transfer(t.vertices_mm, t.vertices_mm + d, 1.5 * t.vertices_mm, t.faces, t.labels)
    >>> round(float(out[4, 1] - 1.5 * t.vertices_mm[4, 1]), 6)
    3.0
    """
    s0, s1, t0, f = _check_pair(source_neutral, source_target, target_neutral, faces)
    E_src = local_dimensions(s0, f, labels)
    E_tgt = local_dimensions(t0, f, labels)
    percent = 100.0 * (s1 - s0) / E_src                            # (n, 3) % of local dimensions
    return t0 + percent * E_tgt / 100.0


def _frames(v: np.ndarray, f: np.ndarray) -> np.ndarray:
    """(m, 3, 3) Sumner-Popović frames [e1, e2, n / sqrt(|n|)] as columns."""
    e1 = v[f[:, 1]] - v[f[:, 0]]
    e2 = v[f[:, 2]] - v[f[:, 0]]
    n = np.cross(e1, e2)
    n = n / np.sqrt(np.maximum(np.linalg.norm(n, axis=1, keepdims=True), 1e-300))
    return np.stack([e1, e2, n], axis=2)


def rim_vertices(faces, n: int) -> np.ndarray:
    """Sorted vertices on boundary edges (edges with one face)."""
    return boundary_vertices(faces)


def deformation_transfer(source_neutral, source_target, target_neutral, faces, anchors=None,
                         anchor_positions=None) -> np.ndarray:
    """Deformation transfer (Sumner & Popović 2004) as a sparse least-squares Poisson solve.

    Parameters
    ----------
    source_neutral, source_target : (n, 3) float, template frame, mm
    target_neutral : (n, 3) float, the target in the same frame convention, same connectivity
    faces : (m, 3) int, shared by all three
    anchors : (k,) int, optional
        Vertices held fixed. Default: rim vertices the source does not move (displacement
        below 1e-6 mm); if there are none, the least-moving vertex.
    anchor_positions : (k, 3) float, optional
        Where the anchors go; default their ``target_neutral`` position plus the source's
        displacement there (zero for the default anchors).

    Returns
    -------
    (n, 3) float64, the deformed target

    Raises
    ------
    StageError
        If the system is singular (the mesh has a component without an anchor).
    """
    import scipy.sparse as sp
    import scipy.sparse.linalg as spla

    s0, s1, t0, f = _check_pair(source_neutral, source_target, target_neutral, faces)
    n, m = len(s0), len(f)
    disp = np.linalg.norm(s1 - s0, axis=1)
    if anchors is None:
        rim = rim_vertices(f, n)
        anchors = rim[disp[rim] < 1e-6]
        if len(anchors) == 0:
            anchors = np.array([int(np.argmin(disp))])
    anchors = _checks.as_array(anchors, "anchors", (-1,), np.int64)
    if len(anchors) == 0 or anchors.min() < 0 or anchors.max() >= n:
        raise ValueError(f"anchors must be 1 or more vertex indices in [0, {n}); got {anchors.tolist()[:10]}")
    if anchor_positions is None:
        anchor_positions = t0[anchors] + (s1 - s0)[anchors]
    xa = _checks.as_array(anchor_positions, "anchor_positions", (len(anchors), 3))

    Vs, Vd = _frames(s0, f), _frames(s1, f)
    Q = Vd @ np.linalg.inv(Vs)                                     # (m, 3, 3) source gradients
    Et = _frames(t0, f)[:, :, :2]                                  # (m, 3, 2) target edges
    G = np.linalg.inv(np.einsum("mki,mkj->mij", Et, Et))           # (m, 2, 2) (E^T E)^-1
    L = np.linalg.cholesky(G)                                      # (m, 2, 2), L L^T = (E^T E)^-1
    area = 0.5 * np.linalg.norm(np.cross(Et[:, :, 0], Et[:, :, 1]), axis=1)
    sw = np.sqrt(area)[:, None]                                    # (m, 1)
    # residual (E'(x) - Q E) L, one row per (triangle, column c)
    rows, cols, vals = [], [], []
    rhs = np.einsum("mij,mjk,mkc->mci", Q, Et, L) * sw[:, :, None]  # (m, 2, 3)
    for c in range(2):
        r = 2 * np.arange(m) + c
        a, b = L[:, 0, c] * sw[:, 0], L[:, 1, c] * sw[:, 0]
        rows += [r, r, r]
        cols += [f[:, 1], f[:, 2], f[:, 0]]
        vals += [a, b, -(a + b)]
    A = sp.csr_matrix((np.concatenate(vals), (np.concatenate(rows), np.concatenate(cols))), shape=(2 * m, n))
    b = rhs.reshape(2 * m, 3)
    free = np.setdiff1d(np.arange(n), anchors)
    Af, Ac = A[:, free], A[:, anchors]
    rhs_f = b - Ac @ xa
    M = (Af.T @ Af).tocsc()
    try:
        lu = spla.splu(M)
        xf = lu.solve(np.asarray(Af.T @ rhs_f))
    except RuntimeError as exc:
        raise StageError("affect", f"deformation transfer system ({len(free)} free vertices, {len(anchors)} "
                         f"anchors) is singular: {exc}") from exc
    if not np.all(np.isfinite(xf)):
        raise StageError("affect", f"deformation transfer gave non-finite vertices ({len(anchors)} anchors)")
    out = np.empty((n, 3))
    out[free] = xf
    out[anchors] = xa
    return out


def transfer(source_neutral, source_target, target_neutral, faces, labels, method: str = "percentage") -> np.ndarray:
    """Transfer with ``method`` in :data:`TRANSFER_METHODS` (all in one template-like frame)."""
    _checks.check_choice(method, "method", TRANSFER_METHODS)
    if method == "percentage":
        return percentage_transfer(source_neutral, source_target, target_neutral, faces, labels)
    return deformation_transfer(source_neutral, source_target, target_neutral, faces)


def check_template_connectivity(vertices, faces, template, name: str = "mesh") -> None:
    """ValueError naming ``name`` unless the mesh has the template's vertex count and faces."""
    v = np.asarray(vertices)
    f = np.asarray(faces)
    if v.ndim != 2 or v.shape[1] != 3 or len(v) != template.n_vertices:
        raise ValueError(f"{name}: expected {template.n_vertices} vertices of the {template.variant!r} template; "
                         f"got shape {v.shape}")
    if f.shape != template.faces.shape or not np.array_equal(f, template.faces):
        raise ValueError(f"{name}: connectivity does not match the {template.variant!r} template "
                         f"({len(template.faces)} faces); got {len(f)} faces"
                         + ("" if f.shape != template.faces.shape else
                            f", {int((f != template.faces).any(1).sum())} differ"))


def emotion_frames(library: EmotionLibrary, template, face_cam, cam_from_template, method: str = "percentage",
                   emotions=None) -> dict:
    """Every emotion of ``library`` transferred to a fitted face, in the camera frame.

    Parameters
    ----------
    library : EmotionLibrary, on ``template``'s variant
    template : Template
    face_cam : (n, 3) float, fitted neutral face, left-camera frame, template connectivity
    cam_from_template : workbench.fit.alignment.Similarity
    method : "percentage" or "deformation"
    emotions : iterable of names, optional (default all of the library's)

    Returns
    -------
    dict name -> (n, 3) float64, camera frame (``"neutral"`` is ``face_cam`` itself)
    """
    _checks.check_choice(method, "method", TRANSFER_METHODS)
    if library.n_vertices != template.n_vertices:
        raise ValueError(f"library has {library.n_vertices} vertices but the {template.variant!r} template "
                         f"has {template.n_vertices}")
    face = _checks.as_array(face_cam, "face_cam", (template.n_vertices, 3))
    target0 = cam_from_template.inverse_apply(face)               # fitted face, its template frame
    s0 = np.asarray(template.vertices_mm, float)
    out = {}
    for name in (emotions if emotions is not None else library.emotions):
        d = library.displacement_mm(name)
        if not np.any(d):
            out[name] = face.copy()
            continue
        moved = transfer(s0, s0 + d, target0, template.faces, template.labels, method)
        out[name] = cam_from_template.apply(moved)
    return out

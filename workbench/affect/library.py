"""Affect synthesis: FACS action units on the template, emotions, and their frames on a fitted face.

Paper §3 (fig. 9). Each FACS action unit (Ekman & Friesen, "Facial Action Coding System",
1978) is a smooth displacement field over the full template (template frame: x = subject's
left, y up, z toward the viewer; millimetres), built from a few *handles*: a set of anchor
vertices, a displacement at intensity 1 (one for all anchors, or one per anchor blended
between them), a falloff radius ``r`` (weight ``smoothstep(1 - d / r)`` of the Euclidean
distance ``d`` to the nearest anchor, C1 and compact) and a *gate* (the regions the handle may
move: it keeps the upper lid still when the lower lid moves, and the upper inner lip when the
jaw drops, across openings the template's triangles bridge, so a display that cuts those
triangles opens real eyes and a real mouth). AU26 / AU27 (jaw drop, mouth stretch) rotate the
lower face about a hinge near the temporomandibular joint, blended by a smooth weight; AU45
(blink) brings both lid margins onto a closure line. Magnitudes at intensity E come from
measurements of real faces where there are some (smile, brow lift, frown, lid closure, mouth
opening) and are documented with their sources per AU in ``meshes/EMOTIONS.md`` and
:data:`AU_SPECS`.

Emotions are EMFACS prototypes (Friesen & Ekman 1983, as summarised in Ekman, Friesen &
Hager, FACS Investigator's Guide 2002): sums of AU fields weighted by intensities; the FACS
letter grades map to ``A = 0.2 ... E = 1.0`` (:data:`FACS_INTENSITY`).

Transfer of the emotions to a fitted face: :mod:`workbench.affect.transfer` (the paper's
percentage rule and deformation transfer); :func:`emotion_frames` applies it to every emotion.

Library code only: :func:`library_to_json` gives the ``meshes/emotions.json`` document;
``pipelines/build_emotions.py`` writes it.
"""
from __future__ import annotations

import json
from dataclasses import dataclass
from functools import lru_cache
from pathlib import Path

import numpy as np


from workbench import _checks
from workbench.template import MESHES_DIR, REGION_NAMES
from workbench.affect.transfer import TRANSFER_METHODS, transfer

FACS_INTENSITY = {"A": 0.2, "B": 0.4, "C": 0.6, "D": 0.8, "E": 1.0}
EMOTION_NAMES = ("neutral", "happy", "sad", "fear", "disgust", "anger", "surprise")
_ROUND_MM = 4            # emotions.json stores displacements to 1e-4 mm
_ZERO_MM = 1e-4          # displacements below this are dropped from the sparse field

_LOWER_FACE = ("upper_lip", "lower_lip", "chin", "left_cheek", "right_cheek", "left_jaw", "right_jaw")
_UPPER_FACE = ("forehead", "left_brow", "right_brow")

# EMFACS prototypes (FACS Investigator's Guide, Ekman, Friesen & Hager 2002, after Friesen & Ekman
# 1983); intensities are multiples of the AU fields (1.0 = grade E, the documented magnitude). The
# grades are our own choice within each prototype (meshes/EMOTIONS.md says why for each): sad and fear
# take AU4 at B so that AU1 still wins at the inner brow; surprise takes FACS's AU27 variant at C (a tall
# oval); fear drops the jaw at E under its stretched lips; happy parts the lips (AU25 E, AU26 B) to bare
# the upper teeth as a full smile does; anger takes
# EMFACS's open-mouth prototype (4+5+7+10+23+25,26): the avatar's lips are closed at neutral, so the
# pressed-lips prototypes (4+5+7+23/24) hardly differ from neutral below the brows.
EMOTIONS = {
    "neutral": {},
    "happy": {"AU6": 1.0, "AU12": 1.0, "AU25": 1.0, "AU26": FACS_INTENSITY["B"]},
    "sad": {"AU1": 1.0, "AU4": FACS_INTENSITY["B"], "AU15": 1.0, "AU17": FACS_INTENSITY["C"]},
    "fear": {"AU1": 1.0, "AU2": 1.0, "AU4": FACS_INTENSITY["B"], "AU5": 1.0, "AU7": FACS_INTENSITY["B"], "AU20": 1.0,
             "AU25": 1.0, "AU26": 1.0},
    "disgust": {"AU9": 1.0, "AU10": 1.0, "AU15": FACS_INTENSITY["C"],
                "AU16": FACS_INTENSITY["A"], "AU25": FACS_INTENSITY["B"]},
    "anger": {"AU4": 1.0, "AU5": FACS_INTENSITY["C"], "AU7": 1.0, "AU10": FACS_INTENSITY["D"], "AU23": FACS_INTENSITY["C"],
              "AU25": 1.0, "AU26": FACS_INTENSITY["B"]},
    "surprise": {"AU1": 1.0, "AU2": 1.0, "AU5": FACS_INTENSITY["B"], "AU25": FACS_INTENSITY["C"],
                 "AU27": FACS_INTENSITY["C"]},
}
EMFACS = {
    "happy": "AU6+AU12(+AU25+AU26)", "sad": "AU1+AU4+AU15(+AU17)", "surprise": "AU1+AU2+AU5B+AU27(+AU25)",
    "fear": "AU1+AU2+AU4+AU5+AU7+AU20+AU26(+AU25)", "disgust": "AU9+AU10+AU15+AU16(+AU25)",
    "anger": "AU4+AU5+AU7+AU10+AU23+AU25+AU26", "neutral": "(none)",
}

# Magnitudes at intensity E on the template; sources in meshes/EMOTIONS.md (short keys here).
_JORGE = ("Jorge et al. 2012, Braz J Otorhinolaryngol 78(2), Vicon markers on 12 adults at maximal "
          "contraction")
_READ = "Read et al. 2006, Optom Vis Sci 83(10): vertical palpebral aperture 9.7 +- 1.2 mm in primary gaze"
_ZAWAWI = "Zawawi et al. 2003, J Can Dent Assoc: maximal interincisal opening, mean 48.8 mm in 140 adults"
_FACS = "Ekman, Friesen & Hager 2002 (FACS manual): appearance changes, no millimetres"
_OWN = "own judgement"

# code -> (name, field at intensity 1 in the template frame ("out" = away from the midline), source)
AU_SPECS = {
    "AU1": ("inner brow raiser", "inner brow head up 9 mm, 0.5 mm forward; radius 28 mm, so the brow's "
            "middle rises about half as much and its outer end not at all (oblique brow)",
            f"{_JORGE}: eyebrow lift 6.0-13.1 mm (mean 10.6) for the whole brow; 9 mm at the inner head is "
            f"{_OWN} within it"),
    "AU2": ("outer brow raiser", "outer 40 % of the brow up 9 mm; radius 20 mm (with AU1: the whole brow "
            "up 9-10 mm, arched)", f"{_JORGE}: eyebrow lift 6.0-13.1 mm (mean 10.6)"),
    "AU4": ("brow lowerer", "inner brow head 5.5 mm toward the midline, 8 mm down, 1.5 mm forward (9.8 mm; "
            "radius 18 mm) and the brow's middle 5 mm down (radius 18 mm); upper-lid skin follows at 40 %",
            f"{_JORGE}: frown 4.2-10.9 mm (mean 7.6, SD 3.3); 9.8 mm is {_OWN} within it (visible at 128 px)"),
    "AU5": ("upper lid raiser", "upper lid margin up 3 mm, 0.5 mm back (radius 7 mm, upper lid only): "
            "template aperture 6.7 -> 9.7 mm",
            f"{_OWN}: enough to bare the sclera above the iris (the resting lid covers 1-2 mm of it; "
            f"{_READ})"),
    "AU6": ("cheek raiser", "infraorbital cheek up 4 mm, 1.5 mm forward, 0.5 mm out (radius 25 mm); "
            "lower lid margin up 2 mm (radius 6 mm)", _OWN),
    "AU7": ("lid tightener", "lower lid margin up 2.5 mm (radius 7 mm), upper lid margin down 1 mm "
            "(radius 5 mm): template aperture 6.7 -> 3.2 mm", f"{_OWN} ({_FACS})"),
    "AU9": ("nose wrinkler", "alae and nose sides up 4 mm (radius 12 mm), upper lip centre up 2 mm, "
            "nasal root skin down 3 mm, inner brow down 3 mm, infraorbital cheek up 2 mm and lower lid "
            "margin up 1.5 mm", f"{_OWN} ({_FACS})"),
    "AU10": ("upper lip raiser", "upper lip (vermilion and inner lip) up 4 mm at the centre, 2.4 mm near "
             "the corners, 1 mm forward (radius 10 mm); the upper inner lip rises, so the lips part",
             f"{_OWN} ({_FACS})"),
    "AU12": ("lip corner puller", "lip corners up 8 mm, back 5.5 mm, out 4.5 mm (10.7 mm); radius 24 mm "
             "over lips, cheeks, chin, jaw",
             f"{_JORGE}: oral commissure in a smile 6.5-12.1 mm (mean 9.3); 10.7 mm for a maximal (E) "
             f"smile is {_OWN} within it"),
    "AU15": ("lip corner depressor", "lip corners down 5 mm, out 1 mm, back 0.5 mm; radius 20 mm", _OWN),
    "AU16": ("lower lip depressor", "lower lip centre down 4 mm, 2 mm forward; radius 14 mm; lower lip "
             "and chin (the lower inner lip drops, so the lips part)", _OWN),
    "AU17": ("chin raiser", "chin boss up 3 mm, 2 mm forward (radius 18 mm); lower lip centre up 1.5 mm, "
             "1.5 mm forward (radius 10 mm)", _OWN),
    "AU20": ("lip stretcher", "lip corners out 6 mm, back 2 mm, down 1.5 mm; radius 22 mm", _OWN),
    "AU23": ("lip tightener", "lip corners 2.5 mm toward the midline (radius 12 mm); vermilion margins "
             "1.5 mm toward the lip line, 1 mm forward (radius 8 mm)", _OWN),
    "AU24": ("lip pressor", "vermilion margins 2 mm toward the lip line, 0.5 mm back (the red narrows and "
             "rolls in; radius 8 mm); the inner lips keep their gap", _OWN),
    "AU25": ("lips part", "upper inner lip up 1.5 mm, lower inner lip down 3 mm at the centre, tapering "
             "to 0 at the corners (radius 8 mm): template gap 5.5 -> 10 mm", _OWN),
    "AU26": ("jaw drop", "lower face rotated about a hinge at (0, 5, -75) mm (near the TMJ) plus the "
             "condyle's glide (0.3 mm per mm of opening, forward and down): lower inner lip (vertex 14) "
             "14 mm down, the lateral lower lip gradually less (an oval opening); the upper lip does not move",
             f"{_ZAWAWI}; a relaxed jaw drop of about 30 % of that is {_OWN}"),
    "AU27": ("mouth stretch", "as AU26 but 34 mm at the lower inner lip (about 70 % of the maximal "
             "opening), lip corners 3 mm toward the midline",
             f"{_ZAWAWI}; 70 % of it for a stretched-open mouth is {_OWN}"),
    "AU45": ("blink", "upper lid margin down onto the lower lid margin (0.2 mm above it), the lid skin "
             "above following with radius 9 mm: template aperture 6.7 -> 0.2 mm",
             f"{_JORGE}: eyelid closure 6.9-11.3 mm (mean 9.1) on real faces ({_READ}); on the "
             "template the upper lid travels its own 6.5 mm aperture"),
}


# ----------------------------------------------------------------------------- data


@dataclass(frozen=True, eq=False)
class ActionUnit:
    """One FACS action unit as a sparse displacement field at intensity 1.

    vertex_indices   : (k,) int64, the vertices it moves (template vertex numbering)
    displacements_mm : (k, 3) float64, template frame, mm
    source           : where the magnitude comes from (meshes/EMOTIONS.md has the full references)
    """

    code: str
    name: str
    description: str
    vertex_indices: np.ndarray
    displacements_mm: np.ndarray
    source: str = ""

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
            aus[code] = ActionUnit(code, au.name, au.description, keep, d[keep], au.source)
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
        """(upper-lid contour, lower-lid contour, upper eye-region mask, lower eye-region mask,
        (inner corner, outer corner)); contours sorted from the inner corner outward."""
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
        up, lo = up[np.argsort(np.abs(self.v[up, 0]))], lo[np.argsort(np.abs(self.v[lo, 0]))]
        eye = self.region(f"{name}_eye")
        return up, lo, eye & above, eye & ~above, (int(inner), int(outer))

    def upper_lid_skin(self, s: int) -> np.ndarray:
        """Upper eye region plus the skin up to the brow's lower edge over the eye (the lid and its crease)."""
        up, lo, eye_up, _, (inner, outer) = self.eye_split(s)
        name = "left" if s > 0 else "right"
        brow_lo = np.array(self.sets["contours_ordered"][f"{name}_eyebrow_lower"])
        order = np.argsort(self.v[brow_lo, 0])
        x, y = self.v[:, 0], self.v[:, 1]
        y_brow = np.interp(x, self.v[brow_lo[order], 0], self.v[brow_lo[order], 1])
        ax = s * x                                    # distance out from the midline on this side
        band = ((ax > s * self.v[inner, 0] - 6.0) & (ax < s * self.v[outer, 0] + 4.0) & (y < y_brow - 1.0)
                & (y > self.v[up, 1].min() - 1e-6))
        skin = band & self.region(f"{name}_eye", "forehead", f"{name}_cheek") & ~np.isin(np.arange(self.n), lo)
        return eye_up | skin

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


def _handle_each(g: _Geometry, anchors, disps, radius_mm, gate, sigma_mm: float = 3.0) -> np.ndarray:
    """(n, 3) field with one displacement per anchor: each vertex takes a Gaussian blend (width
    ``sigma_mm``, relative to its nearest anchor) of the anchors' displacements, weighted by the
    smoothstep falloff over ``radius_mm`` and ``gate``; the anchors take exactly their own."""
    anchors = np.atleast_1d(np.asarray(anchors, np.int64))
    D = np.asarray(disps, float).reshape(len(anchors), 3)
    dist = np.linalg.norm(g.v[:, None, :] - g.v[anchors][None, :, :], axis=2)        # (n, k)
    k = np.exp(-0.5 * ((dist - dist.min(1, keepdims=True)) / sigma_mm) ** 2)
    out = (_smoothstep(1.0 - dist.min(1) / radius_mm) * np.asarray(gate, float))[:, None] * (k @ D) / k.sum(1)[:, None]
    out[anchors] = D
    return out


def _bilateral(g: _Geometry, make) -> np.ndarray:
    """``make(+1)`` on the subject's left (x > 0), ``make(-1)`` on the right, their mean on the
    midline (which both halves' gates include); ``make`` returns (n, 3)."""
    left, right = make(+1), make(-1)
    x = g.v[:, 0][:, None]
    return np.where(np.abs(x) < 1e-9, 0.5 * (left + right), left + right)


class _Mouth:
    """The inner-lip contours and the lip line between them (template frame, mm)."""

    def __init__(self, g: _Geometry):
        inner = np.array(g.sets["lips_inner"])
        v = g.v
        self.corners = inner[np.argsort(np.abs(v[inner, 0]))[-2:]]                   # 78, 308
        rest = inner[~np.isin(inner, self.corners)]
        self.upper = rest[g.region("upper_lip")[rest]]
        self.lower = rest[g.region("lower_lip")[rest]]
        outer = np.array(g.sets["lips_outer"])
        self.outer_corners = outer[np.argsort(np.abs(v[outer, 0]))[-2:]]             # 61, 291
        orest = outer[~np.isin(outer, self.outer_corners)]
        self.upper_outer = orest[g.region("upper_lip")[orest]]
        self.lower_outer = orest[g.region("lower_lip")[orest]]
        self.x_corner = float(np.abs(v[self.corners, 0]).mean())
        self.y_corner = float(v[self.corners, 1].mean())

        def chain(idx):
            p = np.concatenate([v[idx], v[self.corners]])
            o = np.argsort(p[:, 0])
            return p[o, 0], p[o, 1]

        self._up, self._lo = chain(self.upper), chain(self.lower)

    def line_y(self, x) -> np.ndarray:
        """Height of the lip line (midway between the inner lips) at x; the corners' height beyond them."""
        x = np.clip(x, -self.x_corner, self.x_corner)
        return 0.5 * (np.interp(x, *self._up) + np.interp(x, *self._lo))

    def taper(self, idx, power: float = 2.0) -> np.ndarray:
        """(k,) 1 at the midline, 0 at the corners: ``1 - (|x| / x_corner) ** power``."""
        return np.clip(1.0 - (np.abs(self.g_v[idx, 0]) / self.x_corner) ** power, 0.0, 1.0)


def _jaw(g: _Geometry, mouth: _Mouth, lower_gate, lip_drop_mm: float) -> np.ndarray:
    """(n, 3) jaw opening: the lower face rotated about a hinge near the temporomandibular joint,
    plus the condyle's forward-down glide, so that the lower inner lip (vertex 14) drops ``lip_drop_mm``."""
    v = g.v
    hinge = np.array([0.0, 5.0, -75.0])
    glide_dir = np.array([0.0, -0.45, 0.9]) / np.hypot(0.45, 0.9)

    def offset(theta, p):
        c, s_ = np.cos(theta), np.sin(theta)
        Rx = np.array([[1, 0, 0], [0, c, -s_], [0, s_, c]])
        return (p - hinge) @ Rx.T + hinge - p + 0.3 * lip_drop_mm * glide_dir

    lo, hi = 0.0, 0.8
    for _ in range(60):                                   # bisection: vertex 14 drops lip_drop_mm
        mid = 0.5 * (lo + hi)
        lo, hi = (mid, hi) if -offset(mid, v[14])[1] < lip_drop_mm else (lo, mid)
    rot = offset(0.5 * (lo + hi), v)
    # weight 1 below the lip line, sharp inside the mouth, soft beyond the corners; the corners
    # themselves follow about a third of the way (an oval opening) and the upper lip not at all
    ax = np.abs(v[:, 0])
    # the band widens toward the corners, so the lateral lower lip follows the jaw gradually
    # (its inner edge least): the opening is an oval, not a slot of constant height
    band = 1.5 + 4.0 * np.clip(ax / mouth.x_corner, 0, 1) ** 4 + np.maximum(0.0, ax - mouth.x_corner)
    corner_bias = 0.4 * _smoothstep((ax - (mouth.x_corner - 6.0)) / 6.0)
    w = _smoothstep((mouth.line_y(v[:, 0]) - v[:, 1]) / band + corner_bias) * lower_gate
    w[mouth.upper] = 0.0
    w[mouth.upper_outer] = 0.0
    return w[:, None] * rot


def _au_fields(template, sets: dict) -> dict:
    """code -> (n, 3) dense displacement field at intensity 1, full template."""
    g = _Geometry(template, sets)
    v = g.v
    fields = {}
    upper_gate = g.region(*_UPPER_FACE)
    lower_gate = g.region(*_LOWER_FACE).astype(float)
    mouth = _Mouth(g)
    mouth.g_v = v

    # ---- brows (AU1, AU2, AU4): forehead and brow move fully, the upper-lid skin at 40 %, the lid margin at 10 %
    def brow_gate(s):
        up = g.eye_split(s)[0]
        gate = (upper_gate & g.side(s)).astype(float)
        skin = g.upper_lid_skin(s) & ~upper_gate
        gate[skin] = 0.4
        gate[up] = 0.1
        return gate

    def inner_brow(s):
        b = g.brow(s)
        return b[np.argsort(np.abs(v[b, 0]))[:2]]          # the two brow vertices nearest the midline

    def outer_brow(s):
        b = g.brow(s)
        return b[np.abs(v[b, 0]) > np.percentile(np.abs(v[b, 0]), 60)]

    def mid_brow(s):
        b = g.brow(s)
        x = np.abs(v[b, 0])
        return b[(x > np.percentile(x, 30)) & (x < np.percentile(x, 70))]

    fields["AU1"] = _bilateral(g, lambda s: _handle(g, inner_brow(s), (0, 9.0, 0.5), 28.0, brow_gate(s)))
    def au2(s):
        # the brow from its middle outward: 10 mm over the lateral limbus (the arch), 8.5 mm at the
        # tail, fading toward the middle where AU1's falloff takes over (AU1 + AU2: 9-10 mm throughout)
        b = g.brow(s)
        b = b[np.abs(v[b, 0]) > 20.0]
        x = np.abs(v[b, 0])
        up = 10.0 * _smoothstep((x - 18.0) / 20.0) - 1.5 * _smoothstep((x - 42.0) / 15.0)
        return _handle_each(g, b, np.c_[0 * up, up, 0 * up], 20.0, brow_gate(s))

    fields["AU2"] = _bilateral(g, au2)
    def au4(s):
        i, m = inner_brow(s), mid_brow(s)
        disp = np.r_[np.tile([-5.5 * s, -8.0, 1.5], (len(i), 1)), np.tile([0, -5.0, 0], (len(m), 1))]
        return _handle_each(g, np.r_[i, m], disp, 18.0, brow_gate(s))

    fields["AU4"] = _bilateral(g, au4)

    # ---- lids: the upper and lower margins move independently (gated by the corner-to-corner line)
    def lid_profile(s, idx, ramp_mm=6.0):
        """(k,) 1 along the middle of the lid, fading to 0 at the canthi (which stay put)."""
        _, _, _, _, (inner, outer) = g.eye_split(s)
        d = np.minimum(np.abs(v[idx, 0] - v[inner, 0]), np.abs(v[idx, 0] - v[outer, 0]))
        return _smoothstep(d / ramp_mm)

    def lid(s, upper: bool, disp, radius):
        up, lo, eye_up, eye_lo, corners = g.eye_split(s)
        idx = up if upper else lo
        gate = (g.upper_lid_skin(s) if upper else eye_lo).astype(float)
        gate[list(corners)] = 0.0
        return _handle_each(g, idx, lid_profile(s, idx)[:, None] * np.asarray(disp, float), radius, gate)

    fields["AU5"] = _bilateral(g, lambda s: lid(s, True, (0, 3.0, -0.5), 7.0))
    fields["AU7"] = _bilateral(g, lambda s: lid(s, False, (0, 2.5, 0), 7.0) + lid(s, True, (0, -1.0, 0), 5.0))

    def blink(s):
        # the lids meet on a closure line 10 % of the way up from the lower lid in the middle and
        # 60 % near the canthi (where the lower lid dips below the corners' skin); 0.2 mm apart
        up, lo, _, eye_lo, (inner, outer) = g.eye_split(s)

        def chain(idx):
            c = np.concatenate([idx, [inner, outer]])
            c = c[np.argsort(v[c, 0])]
            return lambda x: np.interp(x, v[c, 0], v[c, 1])

        y_up, y_lo = chain(up), chain(lo)

        def closure(x):
            beta = 0.1 + 0.5 * (1.0 - lid_profile_x(s, x, 8.0))
            return y_lo(x) + beta * (y_up(x) - y_lo(x))

        d_up = np.zeros((len(up), 3))
        d_up[:, 1] = closure(v[up, 0]) + 0.1 - v[up, 1]
        d_lo = np.zeros((len(lo), 3))
        d_lo[:, 1] = closure(v[lo, 0]) - 0.1 - v[lo, 1]
        gate_up = g.upper_lid_skin(s).astype(float)
        gate_lo = eye_lo.astype(float)
        gate_up[[inner, outer]] = gate_lo[[inner, outer]] = 0.0
        return _handle_each(g, up, d_up, 9.0, gate_up) + _handle_each(g, lo, d_lo, 5.0, gate_lo)

    def lid_profile_x(s, x, ramp_mm):
        _, _, _, _, (inner, outer) = g.eye_split(s)
        return _smoothstep(np.minimum(np.abs(x - v[inner, 0]), np.abs(x - v[outer, 0])) / ramp_mm)

    fields["AU45"] = _bilateral(g, blink)

    def cheek(s):
        p = g.nearest((40.0 * s, 8.0, 40.0))
        gate = (g.region("left_cheek" if s > 0 else "right_cheek")).astype(float)
        return _handle(g, [p], (0.5 * s, 4.0, 1.5), 25.0, gate) + lid(s, False, (0, 2.0, 0), 6.0)

    fields["AU6"] = _bilateral(g, cheek)

    # ---- nose and upper lip
    nose = g.region("nose")
    ala_gate = g.region("nose", "left_cheek", "right_cheek", "upper_lip").astype(float)

    def ala(s):
        idx = np.flatnonzero(nose & (s * v[:, 0] > 10.0) & (v[:, 1] < -5.0))
        return _handle(g, idx, (0, 4.0, 0), 12.0, ala_gate * g.side(s))

    upper_lip_gate = g.region("upper_lip").astype(float)
    upper_lip_centre = np.flatnonzero(g.region("upper_lip") & (np.abs(v[:, 0]) < 6.0))
    def infraorbital(s):
        # FACS: AU9 also pushes the infraorbital triangle up and narrows the eye from below
        p = g.nearest((25.0 * s, 12.0, 45.0))
        gate = g.region("left_cheek" if s > 0 else "right_cheek").astype(float)
        return _handle(g, [p], (0, 2.0, 0.5), 15.0, gate) + lid(s, False, (0, 1.5, 0), 6.0)

    fields["AU9"] = (_bilateral(g, ala) + _bilateral(g, infraorbital)
                     + _handle(g, upper_lip_centre, (0, 2.0, 0), 10.0, upper_lip_gate)
                     + _handle(g, [168], (0, -3.0, 0), 15.0, (g.region("nose", "forehead") & (v[:, 1] > 20)).astype(float))
                     + _bilateral(g, lambda s: _handle(g, inner_brow(s), (0, -3.0, 0), 15.0, brow_gate(s))))

    upper_all = np.concatenate([mouth.upper, mouth.upper_outer])
    f10 = 1.0 - 0.4 * (np.abs(v[upper_all, 0]) / mouth.x_corner) ** 2
    fields["AU10"] = _handle_each(g, upper_all, f10[:, None] * [0, 4.0, 1.0], 10.0,
                                  g.region("upper_lip", "left_cheek", "right_cheek").astype(float))

    # ---- lip corners
    def corner(s):
        kp = template.key_points
        return [kp["left_mouth_corner"] if s > 0 else kp["right_mouth_corner"], 308 if s > 0 else 78]

    def lip_corner(disp, radius):
        return _bilateral(g, lambda s: _handle(g, corner(s), (disp[0] * s, disp[1], disp[2]), radius,
                                               lower_gate * g.side(s)))

    # vertical > anterior-posterior > lateral, the order [Coulson 2000] measured in smiles
    fields["AU12"] = lip_corner((4.5, 8.0, -5.5), 24.0)
    fields["AU15"] = lip_corner((1.0, -5.0, -0.5), 20.0)
    fields["AU20"] = lip_corner((6.0, -1.5, -2.0), 22.0)

    # ---- lips and chin: upper and lower lips gated separately (the template's triangles bridge the mouth)
    lower_lip = g.region("lower_lip")
    lower_lip_gate = g.region("lower_lip", "chin").astype(float)
    lower_centre = np.flatnonzero(lower_lip & (np.abs(v[:, 0]) < 12.0))
    fields["AU16"] = _handle(g, lower_centre, (0, -4.0, 2.0), 14.0, lower_lip_gate)

    chin = g.region("chin")
    boss = np.flatnonzero(chin & (np.abs(v[:, 0]) < 8.0) & (v[:, 1] < -70.0) & (v[:, 1] > -85.0))
    lo_mid = mouth.lower_outer[np.abs(v[mouth.lower_outer, 0]) < 8.0]
    fields["AU17"] = (_handle(g, boss, (0, 3.0, 2.0), 18.0, g.region("chin", "lower_lip", "left_jaw", "right_jaw").astype(float))
                      + _handle(g, lo_mid, (0, 1.5, 1.5), 10.0, lower_lip_gate))

    def inner_lips(up_disp, lo_disp, radius=8.0):
        tu, tl = mouth.taper(mouth.upper), mouth.taper(mouth.lower)
        return (_handle_each(g, mouth.upper, tu[:, None] * up_disp, radius, upper_lip_gate)
                + _handle_each(g, mouth.lower, tl[:, None] * lo_disp, radius, lower_lip_gate))

    def margins(d_mm, fwd_mm, radius=8.0):
        up = mouth.upper_outer[np.abs(v[mouth.upper_outer, 0]) < 20.0]
        lo = mouth.lower_outer[np.abs(v[mouth.lower_outer, 0]) < 20.0]
        return (_handle(g, up, (0, -d_mm, fwd_mm), radius, upper_lip_gate)
                + _handle(g, lo, (0, d_mm, fwd_mm), radius, lower_lip.astype(float)))

    fields["AU23"] = lip_corner((-2.5, 0.0, 0.0), 12.0) + margins(1.5, 1.0)
    # pressed lips roll in: the red narrows; the inner lips keep their gap (a display that closes the
    # neutral lips, as the avatar does, would otherwise push them through each other)
    fields["AU24"] = margins(2.0, -0.5)
    fields["AU25"] = inner_lips(np.array([0, 1.5, 0]), np.array([0, -3.0, 0]))

    # ---- jaw
    fields["AU26"] = _jaw(g, mouth, lower_gate, 14.0)
    fields["AU27"] = _jaw(g, mouth, lower_gate, 34.0) + lip_corner((-3.0, 0.0, 0.0), 14.0)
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
    for code, (name, desc, source) in AU_SPECS.items():
        d = np.round(fields[code], _ROUND_MM)
        keep = np.flatnonzero(np.abs(d).max(1) >= _ZERO_MM)
        aus[code] = ActionUnit(code, name, desc, keep, d[keep], source)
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
            {"code": au.code, "name": au.name, "description": au.description, "source": au.source,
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
                                        np.array(a["displacements_mm"], float).reshape(len(idx), 3),
                                        str(a.get("source", "")))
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
    from workbench.template import TEMPLATE_VARIANTS, load_template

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


@dataclass(frozen=True, eq=False)
class FittedFace:
    """The fitted face of a reconstruct output folder, checked against its template.

    vertices_cam_mm : (n, 3) float64, left-camera frame, mm, the template's vertex order
    sim             : camera_from_template similarity (``workbench.geometry.Similarity``)
    """

    name: str
    params: object              # workbench.io.ReconstructParams
    template: object
    sim: object
    vertices_cam_mm: np.ndarray
    mesh_path: Path


def read_fitted_face(rdir) -> FittedFace:
    """params.json and face.ply (or face.obj) of a reconstruct folder, the mesh checked against the
    template params.json names; CaptureError naming the file and field otherwise. The one reader
    that animate, telepresence and the tracker share."""
    from workbench import io
    from workbench import meshio
    from workbench.geometry import Similarity
    from workbench.template import load_template

    rdir = Path(rdir)
    if not rdir.is_dir():
        what = "is a file, not a reconstruct folder" if rdir.exists() else "reconstruct folder not found"
        raise io.CaptureError(f"{rdir}: {what} (run pipelines/reconstruct.py CAPTURE --out {rdir})", file=rdir)
    params = io.read_reconstruct_params(rdir / "params.json")
    try:
        sim = Similarity(params.R, params.t, params.scale)
    except ValueError as exc:
        raise io.CaptureError(f"{params.path}: 'camera_from_template' is not a similarity ({exc})", file=params.path,
                              field="camera_from_template") from exc
    template = load_template(params.template)
    ply, obj = rdir / "face.ply", rdir / "face.obj"
    if ply.exists() or ply.is_symlink():
        (verts, faces), mesh_path = meshio.read_ply_mesh(ply), ply
    elif obj.exists() or obj.is_symlink():
        (verts, faces, _), mesh_path = meshio.read_obj_mesh(obj), obj
    else:
        raise io.CaptureError(f"{ply}: face mesh is missing (neither face.ply nor face.obj in {rdir})", file=ply)
    try:
        check_template_connectivity(verts, faces, template, name=str(mesh_path))
    except ValueError as exc:
        raise io.CaptureError(f"{exc} (params.json 'template' is {params.template!r})", file=mesh_path) from exc
    return FittedFace(rdir.resolve().name, params, template, sim, np.asarray(verts, float), mesh_path)


def emotion_frames(library: EmotionLibrary, template, face_cam, cam_from_template, method: str = "percentage",
                   emotions=None) -> dict:
    """Every emotion of ``library`` transferred to a fitted face, in the camera frame.

    Parameters
    ----------
    library : EmotionLibrary, on ``template``'s variant
    template : Template
    face_cam : (n, 3) float, fitted neutral face, left-camera frame, template connectivity
    cam_from_template : workbench.geometry.Similarity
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

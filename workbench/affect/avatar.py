"""The avatar as displayed: the fitted face plus everything a viewer derives from the template.

The fit works on the 468-vertex template, whose mouth and eye openings are triangulated (the
MediaPipe canonical mesh is one disc). A viewer that shows those bridging triangles stretches
the photo over them: the neutral face shows a dark, half-open mouth (the template's inner lips
are 5.8 mm apart and the person's lip line is baked onto the bridge) and lids that move drag the
eye's texture. The *display* built here, from the template and a fitted face alone (so a
telepresence receiver derives it at no bandwidth), is:

* **Face**: the template's triangles minus the mouth and eye openings (``landmark_sets.json``
  ``filled_regions``), refined by :data:`SUBDIVISION_ROUNDS` rounds of Loop subdivision
  (Loop 1987, with Warren's weights and the boundary rules of Hoppe et al. 1994; the paper's
  receiver smooths too). The refined vertices are a fixed sparse linear map ``S`` of the base
  vertices, so sender and receiver get the same vertices from the same 468.
* **Lip closure**: at neutral the upper and lower inner-lip contours are moved to meet halfway
  (pairs of ``lips_inner`` vertices; each goes 0.2 mm past the halfway point, as pressed lips,
  so that no crack between the two edges lets a ray through; 40 % of the move spreads to the
  next lip ring), and their texture coordinates move with them to where the bake put the photo's
  lip line, so the photo's lips reach the seam. The offset
  is computed once from the neutral face and added in every frame: an expression that moves the
  lips apart (jaw drop, lip parting) opens the mouth by exactly that separation.
* **Mouth interior**: a closed cavity ("mouth bag") hung from the inner-lip contour, upper
  teeth fixed to the skull, lower teeth and a tongue that follow the jaw. The jaw's motion in a
  frame is the linearised rigid motion (translation ``t``, small rotation ``w``) that best fits
  the displacement of the lower face-oval vertices (least squares), so it follows whatever
  action-unit fields move the jaw. The cavity's rings blend from the lip contour (which they
  follow) to the skull (upper half) or the jaw (lower half).
* **Eyes**: an eyeball (ellipsoid, 12 mm radius, widened to cover the fissure) behind each eye
  opening, fixed to the skull, showing the photo's eye inside the neutral opening (grown by
  1.5 mm) and a plain sclera beyond, which only lids opening further uncover, and a lid-margin skirt (2.5 mm deep) from the eye contour into the ball: lids that
  open, tighten or blink uncover or cover the ball instead of stretching the eye's texture.
* **Folds** (:data:`FOLDS`): displacements of the refined face along its neutral normals,
  defined along curves of the template and driven by action units, scaled with the AU
  intensities of each emotion: the nasolabial fold (AU12, AU6, AU9), the glabellar furrows
  (AU4), the transverse lines of the nasal root (AU9), horizontal forehead lines (AU1, AU2) and
  the bunched lower lid of a raised cheek (AU6, AU7 at half: a roll 2.6 mm below the margin,
  the lid-cheek furrow under it, three crow's-feet lines at the outer canthus).
  Sizes are our judgement, not measurements: grooves along the normal of 2.2 mm (nasolabial,
  with a 2.6 mm cheek bulge beside it), 2.8 mm (glabellar, 0.9 mm bunching between), 2.5 mm
  (nasal root), 2.4 mm (forehead, 0.7 mm bunching between lines) and 0.8 mm (lid-cheek furrow,
  crow's feet; the roll 0.9 mm out), Gaussian cross-sections 1.3-2.2 mm wide; deeper than resting wrinkles so that they show at the receiver's display
  sizes, where a shallower groove on the 2-3 mm refined mesh hardly changes the shading (at
  1.6, 2.0 and 1.5 mm the smile's fold, the frown and the nose wrinkle hardly showed in the
  project's renders at 256 px; under three.js's soft environment light they still show little,
  so :func:`crease_shading` darkens them there too: each skin vertex's loss of sky against the
  neutral's, as ``avatar.glb``'s colour morph targets).
* **Texture**: the face texture with a palette strip painted into its top rows, which the
  template's UVs never use (v < 0.107): the interior's colours (cavity, teeth, tongue, sclera,
  lid margin) come from there, so every viewer needs one texture and one material.

Frames: everything is in the fitted face's template frame (x = subject's left, y up, z toward
the viewer, mm), the frame of :func:`DisplayModel.frame`'s inputs. All tables depend only on the
template; :func:`display_model` builds them deterministically.
"""
from __future__ import annotations

import json
from dataclasses import dataclass
from functools import lru_cache

import numpy as np

from workbench import _checks
from workbench.surface.subdivision import loop_subdivision
from workbench.template import MESHES_DIR

SUBDIVISION_ROUNDS = 2
_PALETTE_ROWS = 0.09                  # top fraction of the texture used for the palette (UVs start at 0.107)

# palette patches (RGB 0..255, from -> to across the patch): judgement, chosen to look like the
# anatomy under the renderers' light (no shadows there, so depth is painted in)
PALETTE = {
    "cavity": ((52, 18, 20), (8, 3, 3)),           # oral mucosa in shadow -> the dark of the pharynx: an open
                                                   # mouth reads by its dark cavity, not by its teeth
    "teeth": ((234, 228, 212), (150, 138, 118)),    # enamel front -> back of the arch (cheeks' shadow): at
                                                   # (206, 196, 172) the smile's teeth looked grey-green
    "tongue": ((122, 56, 56), (58, 26, 26)),       # in the mouth's shadow: darker than lips
    "sclera": ((206, 198, 190), (146, 122, 112)),  # in the open eye -> toward the corners (lid shadow)
    "lid_margin": ((132, 84, 76), (132, 84, 76)),
}
_PATCHES = tuple(PALETTE)             # order of the patches along the strip; the cavity is a gradient

# fold gains per action unit (intensity-weighted, capped at 1.2); a new AU is simply absent here
FOLDS = {
    "nasolabial": {"AU12": 1.0, "AU6": 0.3, "AU9": 0.6, "AU10": 0.8, "AU11": 0.5, "AU13": 0.5},
    "glabellar": {"AU4": 1.0},
    "nasal_root": {"AU9": 1.0},
    "forehead": {"AU1": 0.6, "AU2": 0.5},
    "lower_lid": {"AU6": 1.0, "AU7": 0.5},
}
_FOLD_CAP = 1.2


def _sets() -> dict:
    return json.loads((MESHES_DIR / "landmark_sets.json").read_text())


# ----------------------------------------------------------------------------- the display model


@dataclass(frozen=True, eq=False)
class DisplayModel:
    """Template-derived tables of the displayed avatar (module docstring).

    n_base        : template vertex count (468)
    S             : (N_f, n_base) scipy CSR, refined face vertices = S @ base
    faces         : (M, 3) int64, all display triangles (face first, then interior), CCW from outside
    uvs           : (N, 2) float64, v down; N = N_f + N_i
    closure_pairs : (k, 2) int64, (upper, lower) inner-lip base vertices that meet at neutral
    closure_spread: (j, 4) float: (base vertex, pair row, weight, +1 upper / -1 lower) of the spread closure
    anchor        : (N_i, N_f) scipy CSR, anchor weights of interior vertices
    offsets_mm    : (N_i, 3) template-frame offset of each interior vertex from its anchor, per mm of
                    template (multiplied by the face's size s)
    follow        : (N_i,) weight of the anchor's motion
    jaw           : (N_i,) weight of the jaw's motion
    jaw_handles   : (h,) base vertices whose displacement defines the jaw motion
    fold_index    : (q,) refined face vertices some fold moves
    folds_mm      : dict fold name -> (q, 3) template-frame displacement at gain 1 (per unit size s)
    parts         : dict part name -> (start, stop) of its vertices in the display
    """

    n_base: int
    S: object
    faces: np.ndarray
    uvs: np.ndarray
    closure_pairs: np.ndarray
    closure_spread: np.ndarray
    anchor: object
    offsets_mm: np.ndarray
    follow: np.ndarray
    jaw: np.ndarray
    jaw_handles: np.ndarray
    fold_index: np.ndarray
    folds_mm: dict
    parts: dict
    template_mm: np.ndarray

    @property
    def n_face(self) -> int:
        return self.S.shape[0]

    @property
    def n_vertices(self) -> int:
        return self.n_face + len(self.offsets_mm)

    @property
    def n_face_triangles(self) -> int:
        return self.parts["face_triangles"][1]

    # ---- per avatar

    def size(self, base_neutral) -> float:
        """Least-squares size of the template in the fitted face (as the avatar package's scale)."""
        T = self.template_mm
        v = np.asarray(base_neutral, float)
        return float(np.float32(np.sum(v * T) / np.sum(T * T)))

    def closure_offsets(self, base_neutral) -> np.ndarray:
        """(n_base, 3) mm: the constant offsets that make the neutral inner lips meet halfway."""
        v = np.asarray(base_neutral, float)
        up, lo = self.closure_pairs[:, 0], self.closure_pairs[:, 1]
        half = _closing_move(v[lo] - v[up])                                  # (k, 3)
        out = np.zeros_like(v)
        out[up] += half
        out[lo] -= half
        for b, row, w, sign in self.closure_spread:
            out[int(b)] += sign * w * half[int(row)]
        return out

    def neutral(self, base_neutral) -> "DisplayState":
        """The per-avatar state: the display's neutral vertices and what frames need."""
        base = _checks.as_array(base_neutral, "base_neutral", (self.n_base, 3))
        s = self.size(base)
        closure = self.closure_offsets(base)
        face0 = np.asarray(self.S @ (base + closure))
        interior0 = np.asarray(self.anchor @ face0) + s * self.offsets_mm
        h = base[self.jaw_handles]
        return DisplayState(self, base.copy(), closure, s, np.vstack([face0, interior0]), h.mean(0))

    def folds_for(self, au_intensities: dict) -> np.ndarray:
        """(q, 3) template-frame fold displacement (per unit size) of an {AU: intensity} dict."""
        out = np.zeros((len(self.fold_index), 3))
        for name, gains in FOLDS.items():
            g = min(_FOLD_CAP, sum(gains.get(code, 0.0) * float(w) for code, w in au_intensities.items()))
            if g > 0:
                out += g * self.folds_mm[name]
        return out


LIP_PRESS_MM = 0.2     # each lip moves this far past the halfway point: pressed lips leave no crack


def _closing_move(d):
    """(k, 3) move of each upper lip vertex toward its lower partner (``d`` = lower - upper):
    halfway plus :data:`LIP_PRESS_MM` (the lower one moves by minus this)."""
    d = np.asarray(d, float)
    n = np.linalg.norm(d, axis=1, keepdims=True)
    return 0.5 * d + LIP_PRESS_MM * d / np.maximum(n, 1e-9)


def jaw_motion(handles_neutral, handle_displacement) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(t, w, c): the linearised rigid motion ``d(p) = t + w x (p - c)`` best fitting the handles'
    displacements in least squares (c = their neutral centroid)."""
    h = np.asarray(handles_neutral, float)
    d = np.asarray(handle_displacement, float)
    c = h.mean(0)
    r = h - c
    # unknowns (t, w): d_k = t - [r_k]x w ; normal equations of the 6 x 6 system
    A = np.zeros((3 * len(h), 6))
    for k, (x, y, z) in enumerate(r):
        A[3 * k:3 * k + 3, :3] = np.eye(3)
        A[3 * k:3 * k + 3, 3:] = -np.array([[0, -z, y], [z, 0, -x], [-y, x, 0]])
    sol = np.linalg.solve(A.T @ A, A.T @ d.ravel())
    return sol[:3], sol[3:], c


@dataclass(frozen=True, eq=False)
class DisplayState:
    """One avatar's display at neutral (``vertices_mm``, (N, 3)); :meth:`frame` gives expressions."""

    model: DisplayModel
    base_neutral: np.ndarray
    closure: np.ndarray
    size: float
    vertices_mm: np.ndarray
    jaw_centre: np.ndarray

    def frame(self, base_vertices, folds=None) -> np.ndarray:
        """(N, 3) display vertices of a frame of the base face (same frame as the neutral).

        ``folds`` (q, 3): template-frame fold displacement per unit size (:meth:`DisplayModel.folds_for`,
        blended like the emotions)."""
        m = self.model
        base = _checks.as_array(base_vertices, "base_vertices", (m.n_base, 3))
        face = np.asarray(m.S @ (base + self.closure))
        if folds is not None:
            face[m.fold_index] += self.size * np.asarray(folds, float)
        d_face = face - self.vertices_mm[:m.n_face]
        t, w, c = jaw_motion(self.base_neutral[m.jaw_handles], (base - self.base_neutral)[m.jaw_handles])
        p = self.vertices_mm[m.n_face:]
        d_jaw = t + np.cross(w, p - c)
        d_int = m.follow[:, None] * np.asarray(m.anchor @ d_face) + m.jaw[:, None] * d_jaw
        return np.vstack([face, p + d_int])


# ----------------------------------------------------------------------------- building


def _ordered(sets, name):
    return list(sets["contours_ordered"][name])


def _lip_pairs(sets) -> tuple[np.ndarray, list, list]:
    loop = _ordered(sets, "lips_inner")                # 78, lower ..., 308, upper ... back
    i78, i308 = loop.index(78), loop.index(308)
    lower = loop[i78 + 1:i308]
    upper = loop[i308 + 1:][::-1]
    if len(lower) != len(upper):
        raise ValueError(f"inner-lip contours differ in length ({len(upper)} upper, {len(lower)} lower)")
    return np.array(list(zip(upper, lower)), np.int64), upper, lower


def _palette_uv(name: str, t: float = 0.0) -> tuple[float, float]:
    """UV (v down) inside the palette strip: patch ``name``, ``t`` in [0, 1] from its first to its
    second colour."""
    k = _PATCHES.index(name)
    w = 1.0 / len(_PATCHES)
    return ((k + 0.15 + 0.7 * float(np.clip(t, 0, 1))) * w, 0.5 * _PALETTE_ROWS)


def paint_palette(texture_rgb) -> np.ndarray:
    """A copy of a face texture with the palette strip painted into its top rows: patch k spans
    columns [k, k + 1) * w / K, its colour ramps from the first to the second colour between 15 %
    and 85 % of its width (the telepresence viewer paints the same, :func:`palette_spec`)."""
    tex = np.array(_checks.as_array(texture_rgb, "texture_rgb", (-1, -1, 3), np.uint8), copy=True)
    h, w = tex.shape[:2]
    rows = int(np.floor(_PALETTE_ROWS * h))
    K = len(_PATCHES)
    x = (np.arange(w) + 0.5) / w * K                                       # patch coordinate per column
    k = np.minimum(x.astype(int), K - 1)
    t = np.clip((x - k - 0.15) / 0.7, 0, 1)[:, None]
    c0 = np.array([PALETTE[_PATCHES[j]][0] for j in k], float)
    c1 = np.array([PALETTE[_PATCHES[j]][1] for j in k], float)
    tex[:rows] = np.clip(np.rint((1 - t) * c0 + t * c1), 0, 255).astype(np.uint8)[None]
    return tex


def palette_spec() -> dict:
    """The palette as the telepresence viewer paints it (same rule as :func:`paint_palette`)."""
    return {"rows_fraction": _PALETTE_ROWS, "patches": [[list(PALETTE[p][0]), list(PALETTE[p][1])] for p in _PATCHES],
            "start": 0.15, "span": 0.7}


class _Builder:
    def __init__(self, n_face):
        self.n_face = n_face
        self.rows, self.cols, self.vals = [], [], []
        self.offsets, self.follow, self.jaw, self.uvs = [], [], [], []
        self.faces = []
        self.parts = {}

    @property
    def count(self):
        return len(self.offsets)

    def add(self, anchor: dict, offset, follow, jaw, uv) -> int:
        i = self.count
        for c, w in anchor.items():
            self.rows.append(i), self.cols.append(c), self.vals.append(w)
        self.offsets.append(np.asarray(offset, float))
        self.follow.append(float(follow))
        self.jaw.append(float(jaw))
        self.uvs.append(uv)
        return self.n_face + i

    def tri(self, a, b, c):
        self.faces.append((a, b, c))


def _box(builder, anchor, c_tpl, corners_tpl, follow, jaw, uv, ends=(True, True)):
    """A hexahedron from 8 template points (order: x0y0z0, x1y0z0, x1y1z0, x0y1z0, then z1);
    ``ends``: whether to close its x1 and x0 ends (an end against the next box of a row is left
    open: two coincident faces seen edge-on rasterise as a hairline through whatever is in front)."""
    idx = [builder.add(anchor, p - c_tpl, follow, jaw, uv) for p in corners_tpl]
    quads = [(0, 3, 2, 1), (4, 5, 6, 7), (0, 1, 5, 4), (2, 3, 7, 6)]
    quads += [q for q, keep in zip([(1, 2, 6, 5), (0, 4, 7, 3)], ends) if keep]
    for a, b, c, d in quads:
        builder.tri(idx[a], idx[b], idx[c]), builder.tri(idx[a], idx[c], idx[d])


def _point_in_tri_uv(p2, tv2, tuv):
    """UV at 2-D point p2 of triangles tv2 (k, 3, 2) with UVs tuv (k, 3, 2); nearest triangle if outside
    (the first of the least outside, by its most negative barycentric coordinate)."""
    tv2, tuv = np.asarray(tv2, float), np.asarray(tuv, float)
    T = np.stack([tv2[:, 1] - tv2[:, 0], tv2[:, 2] - tv2[:, 0]], axis=2)      # (k, 2, 2): edges as columns
    l12 = np.linalg.solve(T, (np.asarray(p2, float) - tv2[:, 0])[..., None])[..., 0]
    lam = np.c_[1 - l12.sum(1), l12]
    i = int(np.argmin(-np.minimum(0.0, lam.min(1))))
    w = np.clip(lam[i], 0, None)
    return w / w.sum() @ tuv[i]


def _refined_loop(faces, n_base: int, base_loop) -> tuple[list, list]:
    """The refined face's boundary loop through ``base_loop`` (same direction): (refined vertex
    indices, for each the base segment (a, b) it lies on)."""
    e = np.sort(np.concatenate([faces[:, [0, 1]], faces[:, [1, 2]], faces[:, [2, 0]]]), axis=1)
    u, cnt = np.unique(e, axis=0, return_counts=True)
    nbr = {}
    for a, c in u[cnt == 1]:
        nbr.setdefault(int(a), []).append(int(c))
        nbr.setdefault(int(c), []).append(int(a))

    def walk(prev, cur):
        path = [prev, cur]
        while path[-1] >= n_base:
            path.append(next(x for x in nbr[path[-1]] if x != path[-2]))
        return path

    start = int(base_loop[0])
    first = next(x for x in nbr[start] if walk(start, x)[-1] == int(base_loop[1]))
    out, seg = [], []
    for k in range(len(base_loop)):
        a, c = int(base_loop[k]), int(base_loop[(k + 1) % len(base_loop)])
        nxt = first if k == 0 else next(x for x in nbr[a] if x != out[-1])
        path = walk(a, nxt)
        if path[-1] != c:
            raise ValueError(f"the refined mouth boundary does not run from {a} to {c}")
        out += path[:-1]
        seg += [(a, c)] * (len(path) - 1)
    return out, seg


def _add_mouth(b: _Builder, template, face_index_of, sets, pairs, S, faces) -> None:
    """Cavity, teeth and tongue (template frame; the template's lips closed halfway)."""
    v = np.array(template.vertices_mm, float)
    up, lo = pairs[:, 0], pairs[:, 1]
    half = _closing_move(v[lo] - v[up])
    vc = v.copy()
    vc[up] += half
    vc[lo] -= half
    loop = _ordered(sets, "lips_inner")
    mouth = vc[loop]
    m = mouth.mean(0)
    stomion = 0.5 * (vc[13] + vc[14])
    centre_anchor = {face_index_of[i]: 1.0 / len(loop) for i in loop}
    # --- cavity: rings from each vertex of the refined inner-lip boundary back to a tip 38 mm behind
    # the lips (hung from the refined boundary, not the base loop's chords: those leave a crack
    # against the subdivided lip curve that lets the background through at the corners)
    upper_set = set(int(x) for x in up)
    lower_set = set(int(x) for x in lo)
    n_rings = 6
    depth = 38.0
    tip_tpl = np.array([0.0, stomion[1] - 4.0, stomion[2] - depth])
    rloop, rseg = _refined_loop(faces, len(v), loop)
    vr = np.asarray(S @ vc)
    cols = []
    for r, (sa, sb) in zip(rloop, rseg):
        c = vr[r]
        ends = {sa, sb} if r >= len(v) else {r}
        sign = 1.0 if ends & upper_set else (-1.0 if ends & lower_set else 0.0)
        col = [r]                                                           # ring 0: the lip vertex itself
        for k in range(1, n_rings + 1):
            t = k / (n_rings + 1)
            g = t * t * (3 - 2 * t)
            # straight back first (behind the lips), then up to the palate / down to the floor; no bulge
            # at the corners, where the cheeks' surface is close behind the lips
            p = np.array([c[0] * (1 - 0.55 * t * t), c[1] + (tip_tpl[1] - c[1]) * g,
                          c[2] + (tip_tpl[2] - c[2]) * np.sqrt(t)])
            corner = max(0.0, 1 - (c[0] / 22.0) ** 2)
            bulge = (10.0 if sign > 0 else 13.0) * np.sin(np.pi * t) ** 1.5 * (0.25 + 0.75 * corner)
            p[1] += sign * bulge
            jaw = (1.0 if sign < 0 else 0.0) if sign != 0 else 0.5
            follow = 1 - min(1.0, t * 2.2)
            col.append(b.add({r: 1.0}, p - c, follow, jaw * (1 - follow),
                             _palette_uv("cavity", min(1.0, t * 1.1))))
        cols.append(col)
    tip = b.add(centre_anchor, tip_tpl - m, 0.0, 0.5, _palette_uv("cavity", 1.0))
    L = len(cols)
    # lips_inner runs 78 -> lower -> 308 -> upper: seen from the front that is counter-clockwise, so
    # quads (i, i+1) between rings face into the cavity (toward the viewer) with this order
    for j in range(L):
        c0, c1 = cols[j], cols[(j + 1) % L]
        for k in range(n_rings):
            b.tri(c0[k], c0[k + 1], c1[k + 1]), b.tri(c0[k], c1[k + 1], c1[k])
        b.tri(c0[-1], tip, c1[-1])
    # --- teeth: per-tooth boxes along an arch behind the lips (template mm; central incisor first)
    front_z = stomion[2] - 5.5                                   # incisors behind the lips
    widths_u = [8.5, 6.6, 7.6, 7.0, 6.8]
    widths_l = [5.3, 5.9, 6.8, 7.0, 7.0]
    arch_half = 21.0                                                       # canine-to-canine ~ 35 mm

    def arch(s_mm):        # point along the arch at arc position s (mm from the midline), x and z
        ang = s_mm / (arch_half * 1.3)
        return np.array([arch_half * 1.3 * np.sin(ang), 0.0, -arch_half * 1.3 * (1 - np.cos(ang)) * 1.6])

    def teeth(widths, edge_y, height, z_front, up_side, jaw, depth_mm):
        for side in (-1, 1):
            s0 = 0.0
            for k, w in enumerate(widths):
                gap = 0.0          # contiguous: dark gaps between bright teeth read as a clenched grimace
                p0, p1 = arch(s0 + gap), arch(s0 + w - gap)
                p0[0] *= side
                p1[0] *= side
                s0 += w
                y0, y1 = (edge_y, edge_y + height) if up_side else (edge_y - height, edge_y)
                corners = []
                for zb in (0.0, -depth_mm):
                    for (px, pz), yy in (((p0[0], p0[2]), y0), ((p1[0], p1[2]), y0), ((p1[0], p1[2]), y1),
                                         ((p0[0], p0[2]), y1)):
                        corners.append(np.array([px, yy, z_front + pz + zb]))
                # the row is contiguous: only the last tooth's distal end is closed (x1 is distal)
                ends = (k == len(widths) - 1, False)
                if side < 0:       # keep the box's winding outward after mirroring (x0 and x1 swap)
                    corners = [corners[i] for i in (1, 0, 3, 2, 5, 4, 7, 6)]
                    ends = ends[::-1]
                _box(b, centre_anchor, m, corners, 0.0, jaw, _palette_uv("teeth", (s0 - w / 2) / 30.0), ends)

    # at rest with the lips apart ~2-3 mm of the upper incisors show (Vig & Brundo, J Prosthet Dent
    # 1978: 1.9 mm men, 3.4 mm women); the lower incisors far less (the same study), so an open mouth
    # shows the upper teeth and the dark cavity;, their edges sit 2 mm below the upper ones, behind the lower lip,
    # which the jaw carries down with them
    up_edge = stomion[1] - 2.5
    teeth(widths_u, up_edge, 10.0, front_z, True, 0.0, 6.5)
    teeth(widths_l, up_edge - 2.0, 9.0, front_z - 2.5, False, 1.0, 6.0)
    # --- tongue: a flattened ellipsoid on the floor of the mouth, behind the lower teeth
    c_t = np.array([0.0, up_edge - 7.5, front_z - 19.0])
    _tongue(b, centre_anchor, m, c_t)


def _tongue(b, anchor, m, c_t):
    """Tongue: the upper half of an ellipsoid (semi-axes 17, 5, 17 mm), dorsum up, following the jaw."""
    a = np.array([17.0, 5.0, 17.0])
    n_u, n_v = 8, 16
    grid = []
    for i in range(n_u + 1):
        th = 0.5 * np.pi * i / n_u                                         # 0 = top
        ring = []
        for j in range(n_v):
            ph = 2 * np.pi * j / n_v
            p = c_t + a * np.array([np.sin(th) * np.cos(ph), np.cos(th), np.sin(th) * np.sin(ph)])
            ring.append(b.add(anchor, p - m, 0.0, 1.0, _palette_uv("tongue", np.sin(th) * (0.5 - 0.5 * np.sin(ph)))))
            if i == 0:
                break
        grid.append(ring)
    top = grid[0][0]
    for j in range(n_v):
        r = grid[1]
        b.tri(top, r[(j + 1) % n_v], r[j])
    for r0, r1 in zip(grid[1:-1], grid[2:]):
        for j in range(n_v):
            a0, b0, a1, b1 = r0[j], r0[(j + 1) % n_v], r1[j], r1[(j + 1) % n_v]
            b.tri(a0, b0, b1), b.tri(a0, b1, a1)


def _add_eye(b: _Builder, template, face_index_of, sets, side: str, opening_tris):
    v = np.array(template.vertices_mm, float)
    loop = _ordered(sets, f"{side}_eye")
    ring = v[loop]
    c = ring.mean(0)
    anchor = {face_index_of[i]: 1.0 / len(loop) for i in loop}
    # eyeball: radius 12 mm (adult axial length ~24 mm), widened in x to cover the fissure
    ax = max(12.0, np.abs(ring[:, 0] - c[0]).max() + 2.0)
    axes = np.array([ax, 12.0, 12.0])
    # centre depth: every contour vertex at least 0.8 mm in front of the ball
    q = (ring[:, :2] - c[:2]) / axes[:2]
    hz = axes[2] * np.sqrt(np.clip(1 - (q ** 2).sum(1), 0, None))
    cz = float(np.min(ring[:, 2] - 0.8 - hz))
    centre = np.array([c[0], c[1], cz])
    f = np.asarray(template.faces)[opening_tris]
    tv2 = v[f][:, :, :2]
    tuv = np.asarray(template.uvs)[f]
    # the ball's front as rings that follow the eye contour (template frame, on the ellipsoid): inside
    # the neutral opening grown by 1.5 mm they show the photo (the person's own eye, as at neutral),
    # outside it the palette's sclera, which only lids opening further than at neutral uncover; the
    # seam between the two is a ring, so it stays smooth
    n_around = 64
    closed = np.vstack([ring[:, :2], ring[:1, :2]])
    seg = np.linalg.norm(np.diff(closed, axis=0), axis=1)
    arc = np.concatenate([[0], np.cumsum(seg)])
    at = np.linspace(0, arc[-1], n_around, endpoint=False)
    contour2 = np.stack([np.interp(at, arc, closed[:, 0]), np.interp(at, arc, closed[:, 1])], 1)   # (A, 2)
    radial = contour2 - c[:2]
    rlen = np.linalg.norm(radial, axis=1, keepdims=True)
    unit = radial / rlen
    ellipse_r = 1.0 / np.sqrt((unit[:, :1] / axes[0]) ** 2 + (unit[:, 1:] / axes[1]) ** 2)    # footprint (A, 1)
    inner_scales = [0.25, 0.5, 0.75, 1.0]                         # fractions of the contour radius
    r_max = 0.97 * ellipse_r                                      # stay on the ball's front
    r_seam = np.minimum(rlen + 1.5, rlen + 0.5 * (r_max - rlen))  # the opening grown by 1.5 mm
    n_outer = 4                                                   # sclera rings from the seam to the rim

    def on_ball(p2):
        q = (p2 - centre[:2]) / axes[:2]
        z = centre[2] + axes[2] * np.sqrt(np.clip(1 - (q ** 2).sum(-1), 0, None))
        return np.concatenate([p2, np.atleast_1d(z)[..., None] if np.ndim(z) else [z]], -1)

    def ring_pts(radius):
        return c[:2] + unit * radius

    def photo(p):
        return tuple(_point_in_tri_uv(p[:2], tv2, tuv))

    def sclera(k):
        return _palette_uv("sclera", k / n_outer)

    centre_pt = on_ball(c[:2])
    pole = b.add(anchor, centre_pt - c, 0, 0, photo(centre_pt))
    rings_ix = []
    for f_ in inner_scales:
        pts2 = ring_pts(f_ * rlen)
        rings_ix.append([b.add(anchor, on_ball(p2) - c, 0, 0, photo(on_ball(p2))) for p2 in pts2])
    rings_ix.append([b.add(anchor, on_ball(p2) - c, 0, 0, photo(on_ball(p2))) for p2 in ring_pts(r_seam)])
    sclera_rings = []
    for k in range(n_outer + 1):
        pts2 = ring_pts(r_seam + (r_max - r_seam) * k / n_outer)
        sclera_rings.append([b.add(anchor, on_ball(p2) - c, 0, 0, sclera(k)) for p2 in pts2])
    A = n_around
    # contour order: the eye loops run inner corner -> lower lid -> outer corner -> upper lid, which is
    # clockwise seen from the front on the subject's left (x > 0 to the viewer's right) and
    # counter-clockwise on the right; wind every triangle toward the viewer (+z)
    ccw = np.cross(np.append(radial[0], 0), np.append(radial[A // 8], 0))[2] > 0

    def fan(r0, r1):
        for k in range(A):
            a0, b0, a1, b1 = r0[k], r0[(k + 1) % A], r1[k], r1[(k + 1) % A]
            if ccw:
                b.tri(a0, a1, b1), b.tri(a0, b1, b0)
            else:
                b.tri(a0, b1, a1), b.tri(a0, b0, b1)

    for k in range(A):
        a_, b_ = rings_ix[0][k], rings_ix[0][(k + 1) % A]
        b.tri(pole, a_, b_) if ccw else b.tri(pole, b_, a_)
    for r0, r1 in zip(rings_ix[:-1], rings_ix[1:]):
        fan(r0, r1)
    for r0, r1 in zip(sclera_rings[:-1], sclera_rings[1:]):
        fan(r0, r1)
    # lid-margin skirt: the contour and a copy 2.5 mm deeper, moving with the lids
    L = len(loop)
    inner = [b.add({face_index_of[i]: 1.0}, (0.0, 0.0, -2.5), 1.0, 0.0, _palette_uv("lid_margin")) for i in loop]
    outer = [b.add({face_index_of[i]: 1.0}, (0.0, 0.0, 0.0), 1.0, 0.0, _palette_uv("lid_margin")) for i in loop]
    # eye loops run inner corner -> lower lid -> outer corner -> upper lid; the skirt faces the eye's axis
    s = 1.0 if side == "left" else -1.0
    for j in range(L):
        a0, b0, a1, b1 = outer[j], outer[(j + 1) % L], inner[j], inner[(j + 1) % L]
        if s > 0:
            b.tri(a0, a1, b1), b.tri(a0, b1, b0)
        else:
            b.tri(a0, b1, a1), b.tri(a0, b0, b1)


def _curve_folds(template, face_v, face_n) -> dict:
    """Fold displacement fields (n_face, 3) at gain 1, along curves on the template (mm)."""
    v = np.asarray(template.vertices_mm, float)
    out = {}

    def groove(poly_pts, depth, sigma, ridge=0.0, ridge_off=0.0, ridge_sigma=1.0, side_dir=None, taper=True):
        """Groove of ``depth`` mm (Gaussian, ``sigma`` mm wide) along a polyline, with an optional ridge
        beside it (offset toward ``side_dir``), tapering to zero at the ends; along -normal."""
        P = np.asarray(poly_pts, float)
        seg_a, seg_b = P[:-1], P[1:]
        d = face_v[:, None, :] - seg_a[None]
        ab = seg_b - seg_a
        t = np.clip(np.einsum("nkj,kj->nk", d, ab) / np.einsum("kj,kj->k", ab, ab), 0, 1)
        closest = seg_a[None] + t[..., None] * ab[None]
        dist = np.linalg.norm(face_v[:, None, :] - closest, axis=2)
        k = np.argmin(dist, axis=1)
        dmin = dist[np.arange(len(face_v)), k]
        lengths = np.linalg.norm(ab, axis=1)
        s = (np.concatenate([[0], np.cumsum(lengths)])[k] + t[np.arange(len(face_v)), k] * lengths[k]) / lengths.sum()
        end = np.sin(np.pi * np.clip(s, 0, 1)) ** 0.5 if taper else 1.0
        amount = -depth * np.exp(-(dmin / sigma) ** 2)
        if ridge:
            cp = closest[np.arange(len(face_v)), k]
            off = face_v - cp
            sgn = np.sign(off @ np.asarray(side_dir, float)) if side_dir is not None else 1.0
            dr = np.where(sgn > 0, np.abs(dmin - ridge_off), np.inf)
            amount = amount + ridge * np.exp(-(dr / ridge_sigma) ** 2)
        return (amount * end)[:, None] * face_n

    # nasolabial fold: from beside the ala (above, lateral of the alar crease) to beside the lip corner
    nl = np.zeros_like(face_v)
    for sgn, ala, corner in ((1, 358, 287), (-1, 129, 57)):
        a, c = v[ala], v[corner]
        pts = [a + [sgn * 2.0, 2.0, 0], 0.55 * a + 0.45 * c + [sgn * 6.0, 0, 0], c + [sgn * 6.0, -4.0, 0]]
        nl += groove(pts, 2.2, 2.2, ridge=2.6, ridge_off=4.5, ridge_sigma=4.0, side_dir=[sgn, 0.3, 0])
    out["nasolabial"] = nl
    # glabellar furrows: two vertical lines 4 mm either side of the midline, brow head level upward
    gl = np.zeros_like(face_v)
    brow_y = 0.5 * (v[55, 1] + v[285, 1])
    for sgn in (1, -1):
        x = sgn * 5.0
        pts = [np.array([x, brow_y - 3.0, 0]), np.array([x * 1.2, brow_y + 14.0, 0])]
        pts = [_on_surface(face_v, p) for p in pts]
        gl += groove(pts, 2.8, 1.8, ridge=0.9, ridge_off=4.0, ridge_sigma=2.0)
    out["glabellar"] = gl
    # nasal root: three transverse lines across the bridge between the inner eye corners
    nr = np.zeros_like(face_v)
    y0 = 0.5 * (v[133, 1] + v[362, 1])
    for dy in (-1.0, 3.5, 8.0):
        pts = [_on_surface(face_v, np.array([x, y0 + dy + 0.02 * x * x, 0])) for x in np.linspace(-9, 9, 7)]
        nr += groove(pts, 2.5, 1.6)
    out["nasal_root"] = nr
    # forehead: three horizontal lines, gently arched, 12-30 mm above the brows
    fh = np.zeros_like(face_v)
    yb = np.mean(v[[105, 334, 66, 296], 1])
    for dy in (11.0, 18.5, 26.0):
        pts = [_on_surface(face_v, np.array([x, yb + dy - 0.004 * x * x, 0])) for x in np.linspace(-42, 42, 15)]
        fh += groove(pts, 2.4, 2.0, ridge=0.7, ridge_off=3.7, ridge_sigma=1.8)   # skin bunched between lines
    out["forehead"] = fh
    # lower lid: the raised cheek (AU6) and the tightened lid (AU7) bunch the lower-lid skin into a
    # roll below the margin, with the lid-cheek furrow under it and crow's feet at the outer canthus
    sets = _sets()
    ll = np.zeros_like(face_v)
    for side in ("left", "right"):
        loop = _ordered(sets, f"{side}_eye")
        xs = v[loop, 0]
        i_in, i_out = int(np.argmin(np.abs(xs))), int(np.argmax(np.abs(xs)))
        a_, b_ = sorted((i_in, i_out))
        seg = loop[a_:b_ + 1]
        lower = seg if v[seg, 1].mean() < v[loop, 1].mean() else loop[b_:] + loop[:a_ + 1]
        P = v[lower]
        P = P[np.argsort(np.abs(P[:, 0]))]
        roll = [_on_surface(face_v, p + [0, -2.6, 0]) for p in P[1:-1]]
        furrow = [_on_surface(face_v, p + [0, -6.0, 0]) for p in P[1:-1]]
        ll += groove(roll, -0.9, 1.6)                       # a negative groove: the roll bulges out
        ll += groove(furrow, 0.8, 1.6)
        sgn = np.sign(P[-1, 0])
        cth = P[-1]
        for ang in (-30.0, 0.0, 30.0):
            t = np.radians(ang)
            dvec = np.array([sgn * np.cos(t), np.sin(t), 0.0])
            pts = [_on_surface(face_v, cth + dvec * r) for r in (4.0, 8.0, 12.0)]
            ll += groove(pts, 0.8, 1.3)
    out["lower_lid"] = ll
    return out


def _on_surface(face_v, p):
    """The surface point (x, y, z) nearest to x, y of ``p`` (z from the nearest vertices in x, y)."""
    d = np.linalg.norm(face_v[:, :2] - p[:2], axis=1)
    k = np.argsort(d)[:4]
    w = 1.0 / np.maximum(d[k], 1e-6)
    return np.array([p[0], p[1], float(np.sum(w * face_v[k, 2]) / w.sum())])


@lru_cache(maxsize=2)
def display_model(variant: str = "full") -> DisplayModel:
    """The display tables of the template ``variant`` (only "full": the MediaPipe numbering)."""
    import scipy.sparse as sp

    from workbench.template import load_template
    from workbench.geometry import vertex_normals

    if variant != "full":
        raise ValueError(f"the displayed avatar needs the 'full' template (MediaPipe numbering); got {variant!r}")
    template = load_template("full")
    sets = _sets()
    n = template.n_vertices
    filled = sets["filled_regions"]["triangles"]
    openings = set(filled["mouth_opening"]) | set(filled["left_eye_opening"]) | set(filled["right_eye_opening"])
    faces = np.asarray(template.faces)
    keep = np.array([i not in openings for i in range(len(faces))])
    f = faces[keep]
    S = sp.identity(n, format="csr")
    for _ in range(SUBDIVISION_ROUNDS):
        Si, f = loop_subdivision(f, S.shape[0])
        S = (Si @ S).tocsr()
    S.eliminate_zeros()
    n_face = S.shape[0]
    pairs, upper, lower = _lip_pairs(sets)
    # spread half of each lip vertex's closure to its next ring in the lip band (a smooth lip)
    lips_band = set(sets["filled_regions"]["vertices"]["lips"])
    inner = set(sets["lips_inner"])
    adj = {}
    for a, b_, c in faces[keep]:
        for x, y in ((a, b_), (b_, c), (c, a)):
            adj.setdefault(int(x), set()).add(int(y))
            adj.setdefault(int(y), set()).add(int(x))
    spread = []
    for row, (u, l_) in enumerate(pairs):
        for vtx, sign in ((u, 1), (l_, -1)):
            for nb in sorted(adj[int(vtx)]):
                if nb in lips_band and nb not in inner:
                    spread.append((nb, row, 0.4, sign))
    # a vertex next to two lip vertices gets the mean, not the sum
    agg = {}
    for b_, row, w, sign in spread:
        agg.setdefault(b_, []).append((row, w, sign))
    spread = [(b_, row, w / len(lst), sign) for b_, lst in agg.items() for row, w, sign in lst]
    closure_spread = np.array(spread, float).reshape(-1, 4)

    tv = np.array(template.vertices_mm, float)
    half = _closing_move(tv[pairs[:, 1]] - tv[pairs[:, 0]])
    clos = np.zeros_like(tv)
    clos[pairs[:, 0]] += half
    clos[pairs[:, 1]] -= half
    face_v = np.asarray(S @ (tv + clos))
    face_n = vertex_normals(face_v, f)
    # the closed lips' texture: each inner-lip pair takes the UV halfway between them (where the bake
    # put the photo's lip line), the next lip ring 40 % of that move, so the photo's lips reach the seam
    uv0 = np.asarray(template.uvs, float).copy()
    half_uv = 0.5 * (uv0[pairs[:, 1]] - uv0[pairs[:, 0]])
    uv_move = np.zeros_like(uv0)
    uv_move[pairs[:, 0]] += half_uv
    uv_move[pairs[:, 1]] -= half_uv
    for b_, row, w, sign in closure_spread:
        uv_move[int(b_)] += sign * w * half_uv[int(row)]
    face_uv = np.asarray(S @ (uv0 + uv_move))
    face_index_of = {i: i for i in range(n)}       # Loop keeps old vertices first, in order

    b = _Builder(n_face)
    _add_mouth(b, template, face_index_of, sets, pairs, S, f)
    b.parts["mouth"] = (n_face, n_face + b.count)
    n_before = b.count
    for side in ("left", "right"):
        _add_eye(b, template, face_index_of, sets, side, filled[f"{side}_eye_opening"])
    b.parts["eyes"] = (n_face + n_before, n_face + b.count)

    anchor = sp.csr_matrix((b.vals, (b.rows, b.cols)), shape=(b.count, n_face))
    folds_full = _curve_folds(template, face_v, face_n)
    moved = np.zeros(n_face, bool)
    for fld in folds_full.values():
        moved |= np.abs(fld).max(1) > 1e-3
    fold_index = np.flatnonzero(moved)
    folds = {k: np.where(np.abs(fld[fold_index]) > 1e-4, fld[fold_index], 0.0) for k, fld in folds_full.items()}

    oval = _ordered(sets, "face_oval")
    mouth_y = tv[[61, 291], 1].mean()
    jaw_handles = np.array(sorted(i for i in oval if tv[i, 1] < mouth_y - 12.0), np.int64)

    all_faces = np.vstack([f, np.array(b.faces, np.int64).reshape(-1, 3)])
    uvs = np.vstack([face_uv, np.array(b.uvs, float).reshape(-1, 2)])
    parts = dict(b.parts)
    parts["face"] = (0, n_face)
    parts["face_triangles"] = (0, len(f))
    return DisplayModel(n, S, all_faces, uvs, pairs, closure_spread, anchor, np.array(b.offsets, float),
                        np.array(b.follow), np.array(b.jaw), jaw_handles, fold_index, folds, parts, tv)


def emotion_display(model: DisplayModel, library, base_neutral, base_frames: dict) -> tuple[np.ndarray, dict]:
    """(neutral (N, 3), name -> (N, 3)) display vertices of each emotion frame of the base face.

    ``base_frames``: name -> (n, 3) the emotion's base vertices (either transfer rule), same frame
    as ``base_neutral``; the folds come from the library's AU intensities of each emotion."""
    state = model.neutral(base_neutral)
    out = {}
    for name, v in base_frames.items():
        aus = library.emotions.get(name, {})
        out[name] = state.frame(v, model.folds_for(aus) if aus else None)
    return state.vertices_mm, out


def crease_shading(model: DisplayModel, neutral_mm, frames: dict, n_rays: int = 64) -> dict:
    """name -> (N,) brightness change of each display vertex in that frame, in [-1, 0]: how much
    less of a uniform sky the skin sees than at neutral (:func:`workbench.geometry.ambient_occlusion`
    of both meshes), on the face's skin only (the mouth interior and the eyes paint their depth in
    their palette colours, :data:`PALETTE`), darkening only, changes below one ray's worth dropped.
    A groove of the folds then darkens in a viewer lit by an environment alone (three.js's
    ``RoomEnvironment``), where it has no directional light to shade it (``gltf`` ``morph_shading``).
    ``frames``: name -> (N, 3) display vertices (:func:`emotion_display`), same frame as ``neutral_mm``."""
    from workbench.geometry import ambient_occlusion

    faces = model.faces
    n_face = model.n_face
    ao0 = ambient_occlusion(neutral_mm, faces, n_rays)
    out = {}
    for name, v in frames.items():
        d = np.zeros(len(ao0))
        d[:n_face] = np.minimum(ambient_occlusion(v, faces, n_rays)[:n_face] - ao0[:n_face], 0.0)
        d[d > -1.5 / n_rays] = 0.0
        out[name] = d
    return out


def face_shadow_receivers(faces) -> np.ndarray:
    """(m,) bool: the triangles of the displayed avatar ``faces`` (as :func:`display_model` builds
    them, e.g. read back from ``avatar.glb``) that should receive cast shadows in a render: all
    but the mouth interior's, whose palette colours already paint the mouth's shadow in
    (:data:`PALETTE`); the skin, lids and eyeballs do (a lowered brow shades the eye)."""
    f = _checks.as_array(faces, "faces", (-1, 3), np.int64)
    model = display_model()
    if len(f) and f.max() >= model.n_vertices:
        raise ValueError(f"faces must index the displayed avatar's {model.n_vertices} vertices; got index {f.max()}")
    m0, m1 = model.parts["mouth"]
    return ~((f >= m0) & (f < m1)).any(axis=1)

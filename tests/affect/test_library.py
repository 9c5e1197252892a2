"""Tests of workbench.affect.library: AU fields, emotions.json, both transfer methods, interpolation."""
from __future__ import annotations

import json
import re

import numpy as np
import pytest

from workbench.affect import library as affect
from workbench.affect import transfer as tr
from workbench.geometry import Similarity
from workbench.template import MESHES_DIR, REGION_NAMES


@pytest.fixture(scope="module")
def library(template):
    return affect.build_library(template)


def test_emotions_json_is_current_and_deterministic(library):
    on_disk = json.loads((MESHES_DIR / "emotions.json").read_text())
    # the same document as a fresh build (JSON round trip for float formatting)
    assert on_disk == json.loads(json.dumps(affect.library_to_json(library)))
    assert json.dumps(affect.library_to_json(affect.build_library(library_template()))) == \
        json.dumps(affect.library_to_json(library))


def library_template():
    from workbench.template import load_template
    return load_template("full")


def test_library_contents(library):
    assert set(library.emotions) == set(affect.EMOTION_NAMES)
    assert set(library.emotions["happy"]) == {"AU6", "AU12", "AU25", "AU26"}
    assert set(library.emotions["fear"]) == {"AU1", "AU2", "AU4", "AU5", "AU7", "AU20", "AU25", "AU26"}
    assert {"AU10", "AU17", "AU24", "AU25", "AU26", "AU27", "AU45"} <= set(library.action_units)
    assert library.emotions["surprise"]["AU5"] == affect.FACS_INTENSITY["B"]
    # every EMFACS prototype's AUs (the bracketed ones optional) are in the emotion
    for name, proto in affect.EMFACS.items():
        required = set(re.findall(r"AU\d+", re.sub(r"\(.*?\)", "", proto)))
        assert required <= set(library.emotions[name]), name
    assert not np.any(library.displacement_mm("neutral"))
    assert all(au.source for au in library.action_units.values())
    loaded = affect.load_library("full")
    for code, au in library.action_units.items():
        np.testing.assert_allclose(loaded.action_units[code].dense(468), au.dense(468), atol=1e-9)
        assert loaded.action_units[code].source == au.source


def _aperture(v, up, lo):
    """Smallest vertical distance (mm) from the upper contour down to the lower contour at the same x."""
    lo = sorted(lo, key=lambda i: v[i, 0])
    return float(min(v[u, 1] - np.interp(v[u, 0], v[lo, 0], v[lo, 1]) for u in up))


def _eye_contours(template, side):
    c = json.loads((MESHES_DIR / "landmark_sets.json").read_text())["contours_ordered"][f"{side}_eye"]
    # a loop from the inner corner along one lid to the outer corner, then back along the other
    k = c.index(263 if side == "left" else 33)
    a, b = c[1:k], c[k + 1:]
    y = template.vertices_mm[:, 1]
    lo, up = (a, b) if y[a].mean() < y[b].mean() else (b, a)
    return lo, up, [c[0], c[k]]                     # lower lid, upper lid, corners


_MEASURES = {
    # EMOTIONS.md "Checked on the template" label -> (AU, function of the displaced vertices and field)
    "AU1 inner brow head (336) rise": ("AU1", lambda v, d: d[336, 1]),
    "AU2 outer brow tail (300) rise": ("AU2", lambda v, d: d[300, 1]),
    "AU4 inner brow head (336) displacement": ("AU4", lambda v, d: np.linalg.norm(d[336])),
    "AU5 lid aperture": ("AU5", lambda v, d: v[386, 1] - v[374, 1]),
    "AU6 lid aperture": ("AU6", lambda v, d: v[386, 1] - v[374, 1]),
    "AU7 lid aperture": ("AU7", lambda v, d: v[386, 1] - v[374, 1]),
    "AU45 lid aperture": ("AU45", lambda v, d: v[386, 1] - v[374, 1]),
    "AU10 upper lip (13) rise": ("AU10", lambda v, d: d[13, 1]),
    "AU12 lip corner (291) excursion": ("AU12", lambda v, d: np.linalg.norm(d[291])),
    "AU15 lip corner (291) drop": ("AU15", lambda v, d: -d[291, 1]),
    "AU16 lower lip (14) drop": ("AU16", lambda v, d: -d[14, 1]),
    "AU20 lip corner (291) excursion": ("AU20", lambda v, d: np.linalg.norm(d[291])),
    "AU25 inner-lip gap": ("AU25", lambda v, d: v[13, 1] - v[14, 1]),
    "AU26 lower inner lip (14) drop": ("AU26", lambda v, d: -d[14, 1]),
    "AU26 chin (152) displacement": ("AU26", lambda v, d: np.linalg.norm(d[152])),
    "AU27 lower inner lip (14) drop": ("AU27", lambda v, d: -d[14, 1]),
}


def test_documented_magnitudes_are_what_the_fields_do(template, library):
    """Every figure of EMOTIONS.md's "Checked on the template" table, measured on the built fields."""
    doc = (MESHES_DIR / "EMOTIONS.md").read_text()
    table = doc[doc.index("### Checked on the template"):doc.index("## Emotions")]
    rows = dict(re.findall(r"^\| (AU\d+ [^|]+?) \| ([\d.]+) \|$", table, re.M))
    assert set(rows) == set(_MEASURES), set(rows) ^ set(_MEASURES)
    for label, (code, fn) in _MEASURES.items():
        d = library.action_units[code].dense(468)
        got = float(fn(template.vertices_mm + d, d))
        assert abs(got - float(rows[label])) <= 0.1, (label, got, rows[label])
    # the measured anchors of the literature (EMOTIONS.md sources): within the reported ranges
    d12 = np.linalg.norm(library.action_units["AU12"].dense(468)[[61, 291]], axis=1)
    assert np.all((6.45 <= d12) & (d12 <= 12.11))                      # Jorge 2012, smile commissure
    brow = _brow(template)
    lift = (library.action_units["AU1"].dense(468) + library.action_units["AU2"].dense(468))[brow, 1]
    assert np.all((6.0 <= lift) & (lift <= 13.08))                     # Jorge 2012, eyebrow lift


def _brow(template, side="left"):
    return np.array(json.loads((MESHES_DIR / "landmark_sets.json").read_text())[f"{side}_eyebrow"])


def test_au_directions(template, library):
    kp = template.key_points
    d12 = library.action_units["AU12"].dense(468)[kp["left_mouth_corner"]]
    assert d12[0] > 0 and d12[1] > 0 and d12[2] < 0 and 10 < np.linalg.norm(d12) < 11.5   # up, back, out
    d15 = library.action_units["AU15"].dense(468)[kp["right_mouth_corner"]]
    assert d15[1] < -4
    chin = library.action_units["AU26"].dense(468)[152]
    assert 13 < np.linalg.norm(chin) < 15 and chin[1] < -12
    assert library.action_units["AU1"].dense(468)[107, 1] > 8                    # inner brow up
    # bilateral AUs are mirror-symmetric about x = 0
    v = template.vertices_mm
    mirror = np.array([np.argmin(np.linalg.norm(v - p * [-1, 1, 1], axis=1)) for p in v])
    for code in ("AU1", "AU2", "AU4", "AU5", "AU6", "AU7", "AU12", "AU26", "AU45"):
        d = library.action_units[code].dense(468)
        np.testing.assert_allclose(d[mirror] * [-1, 1, 1], d, atol=2e-3)


def test_lips_and_lids_move_independently(template, library):
    sets = json.loads((MESHES_DIR / "landmark_sets.json").read_text())
    inner = sets["lips_inner"]
    upper = [i for i in inner if template.labels[i] == REGION_NAMES.index("upper_lip") and i not in (78, 308)]
    lower = [i for i in inner if template.labels[i] == REGION_NAMES.index("lower_lip")]
    for code in ("AU26", "AU27", "AU16"):
        d = library.action_units[code].dense(468)
        assert np.abs(d[upper, 1:]).max() == 0.0, code              # the upper inner lip does not follow the jaw down
        assert d[14, 1] < -3.5, code
        assert (d[lower, 1] < -0.5).all(), code                    # the whole lower inner lip goes down
    d25 = library.action_units["AU25"].dense(468)
    assert d25[13, 1] > 1 and d25[14, 1] < -2.5                     # both inner lips move apart
    assert np.abs(d25[[78, 308]]).max() < 0.3                       # the corners stay
    for side in ("left", "right"):
        lo, up, corners = _eye_contours(template, side)
        d5 = library.action_units["AU5"].dense(468)
        assert np.abs(d5[lo]).max() == 0.0 and d5[up, 1].max() > 2.9  # AU5: upper lid only
        d7 = library.action_units["AU7"].dense(468)
        assert d7[lo, 1].max() > 2.4 and d7[up, 1].min() < -0.9
        for code in ("AU5", "AU6", "AU7", "AU45"):
            assert np.abs(library.action_units[code].dense(468)[corners]).max() == 0.0, code   # canthi stay
        v45 = template.vertices_mm + library.action_units["AU45"].dense(468)
        assert 0.0 < _aperture(v45, up, lo) and _aperture(v45, up, lo) < 0.5                # lids closed, not crossed
        assert _aperture(template.vertices_mm, up, lo) > 1.0


def _face_cosines(v0, v1, faces):
    n0 = np.cross(v0[faces[:, 1]] - v0[faces[:, 0]], v0[faces[:, 2]] - v0[faces[:, 0]])
    n1 = np.cross(v1[faces[:, 1]] - v1[faces[:, 0]], v1[faces[:, 2]] - v1[faces[:, 0]])
    return np.einsum("ij,ij->i", n0, n1) / (np.linalg.norm(n0, axis=1) * np.linalg.norm(n1, axis=1))


def test_no_flipped_triangles(template, library):
    """Each AU at E, each emotion and blends of any two emotions keep every triangle's orientation."""
    v0, f = template.vertices_mm, template.faces
    for code, au in library.action_units.items():
        assert _face_cosines(v0, v0 + au.dense(468), f).min() > 0.0, code
    names = list(affect.EMOTION_NAMES)
    for i, a in enumerate(names):
        for b in names[i:]:
            for t in (0.0, 0.25, 0.5, 0.75):
                d = (1 - t) * library.displacement_mm(a) + t * library.displacement_mm(b)
                assert _face_cosines(v0, v0 + d, f).min() > 0.0, (a, b, t)


@pytest.mark.parametrize("method", tr.TRANSFER_METHODS)
def test_no_flips_on_a_deformed_face(template, library, method):
    alpha = np.zeros(len(template.parameters))
    alpha[:6] = [0.8, -0.6, 0.5, 0.7, -0.9, 0.4]
    t0 = template.deform(alpha)
    s0 = template.vertices_mm
    for name in affect.EMOTION_NAMES[1:]:
        out = tr.transfer(s0, s0 + library.displacement_mm(name), t0, template.faces, template.labels, method)
        assert _face_cosines(t0, out, template.faces).min() > 0.0, name


def test_emotion_brow_shapes(template, library):
    v0 = template.vertices_mm
    inner, outer = 336, 300                                          # left brow head and tail
    brow = _brow(template)
    d = library.displacement_mm("sad")
    # oblique: the inner head rises and moves toward the midline, far more than the tail
    assert d[inner, 1] > 5 and d[inner, 1] - d[outer, 1] > 5 and d[inner, 0] < -1
    assert (v0 + d)[inner, 1] - (v0 + d)[outer, 1] > v0[inner, 1] - v0[outer, 1] + 5
    d = library.displacement_mm("anger")
    assert d[inner, 1] < -5 and d[inner, 0] < -3 and d[brow, 1].max() < 0.1    # down and together
    d = library.displacement_mm("surprise")
    assert d[brow, 1].min() > 8                                                 # the whole brow up
    assert (v0 + d)[14, 1] - (v0 + d)[13, 1] < -20                              # jaw open
    d = library.displacement_mm("fear")
    assert d[brow, 1].min() > 5 and d[inner, 0] < -2                            # raised and drawn together
    assert np.ptp(d[brow, 1]) < np.ptp(library.displacement_mm("sad")[brow, 1])  # flatter than sad's
    happy = library.displacement_mm("happy")
    assert happy[291, 1] > 5.5 and happy[374, 1] > 1.5   # corners up 8 mm (AU26 B takes 2.4 mm back), cheek pushes the lower lid


@pytest.mark.parametrize("method", tr.TRANSFER_METHODS)
def test_transfer_to_template_reproduces_targets(template, library, method):
    s0 = template.vertices_mm
    for name in library.emotions:
        target = s0 + library.displacement_mm(name)
        out = tr.transfer(s0, target, s0, template.faces, template.labels, method)
        assert np.abs(out - target).max() < 1e-6, (name, np.abs(out - target).max())


@pytest.mark.parametrize("method", tr.TRANSFER_METHODS)
def test_transfer_through_camera_pose(template, library, method):
    """Template placed in the camera (R = diag(1, -1, -1), t = (0, 0, 650)): frames map back exactly."""
    sim = Similarity(np.diag([1.0, -1, -1]), np.array([0, 0, 650.0]), 1.0)
    frames = affect.emotion_frames(library, template, sim.apply(template.vertices_mm), sim, method)
    for name, v in frames.items():
        want = template.vertices_mm + library.displacement_mm(name)
        assert np.abs(sim.inverse_apply(v) - want).max() < 1e-6


def test_percentage_transfer_scales_with_face(template, library):
    s0 = template.vertices_mm
    d = library.displacement_mm("happy")
    out = tr.percentage_transfer(s0, s0 + d, 1.2 * s0, template.faces, template.labels)
    np.testing.assert_allclose(out - 1.2 * s0, 1.2 * d, atol=1e-9)


def test_methods_differ_moderately_on_a_deformed_face(template, library):
    alpha = np.zeros(len(template.parameters))
    alpha[:6] = [0.8, -0.6, 0.5, 0.7, -0.9, 0.4]
    t0 = template.deform(alpha)
    s0 = template.vertices_mm
    d = library.displacement_mm("surprise")
    a = tr.percentage_transfer(s0, s0 + d, t0, template.faces, template.labels)
    b = tr.deformation_transfer(s0, s0 + d, t0, template.faces)
    diff = np.linalg.norm(a - b, axis=1)
    assert 0 < diff.mean() < 2.0 and diff.max() < 10.0


def test_interpolate_and_blend(template, library):
    a = template.vertices_mm
    b = a + library.displacement_mm("happy")
    np.testing.assert_array_equal(affect.interpolate(a, b, 0.0), a)
    np.testing.assert_array_equal(affect.interpolate(a, b, 1), b)
    np.testing.assert_allclose(affect.interpolate(a, b, 0.5), 0.5 * (a + b))
    c = a + library.displacement_mm("sad")
    mixed = affect.blend(a, {"happy": b, "sad": c}, {"happy": 0.3, "sad": 0.7})
    np.testing.assert_allclose(mixed, a + 0.3 * (b - a) + 0.7 * (c - a))
    with pytest.raises(ValueError, match="t must be"):
        affect.interpolate(a, b, 1.5)
    with pytest.raises(ValueError, match="unknown state"):
        affect.blend(a, {"happy": b}, {"anger": 1.0})


def test_paper_variant_restriction(paper_template, library):
    lib = library.restricted(paper_template.full_index)
    assert lib.n_vertices == paper_template.n_vertices
    np.testing.assert_allclose(lib.displacement_mm("fear"),
                               library.displacement_mm("fear")[paper_template.full_index])
    s0 = paper_template.vertices_mm
    target = s0 + lib.displacement_mm("fear")
    for method in tr.TRANSFER_METHODS:
        out = tr.transfer(s0, target, s0, paper_template.faces, paper_template.labels, method)
        assert np.abs(out - target).max() < 1e-6
    # its coarser triangles (one spans 12 mm of the lid) keep their orientation too
    for code, au in lib.action_units.items():
        assert _face_cosines(s0, s0 + au.dense(lib.n_vertices), paper_template.faces).min() > 0.0, code
    for name in affect.EMOTION_NAMES:
        assert _face_cosines(s0, s0 + lib.displacement_mm(name), paper_template.faces).min() > 0.0, name


def test_bad_input(template, paper_template, library):
    with pytest.raises(ValueError, match="face.ply: connectivity does not match"):
        affect.check_template_connectivity(template.vertices_mm, template.faces[::-1], template, "face.ply")
    with pytest.raises(ValueError, match="face.ply: expected 468 vertices"):
        affect.check_template_connectivity(paper_template.vertices_mm, paper_template.faces, template, "face.ply")
    with pytest.raises(ValueError, match="method must be one of"):
        tr.transfer(template.vertices_mm, template.vertices_mm, template.vertices_mm, template.faces,
                        template.labels, "magic")
    with pytest.raises(ValueError, match="emotion must be one of"):
        library.displacement_mm("smug")
    with pytest.raises(ValueError, match="target_neutral must have shape"):
        tr.deformation_transfer(template.vertices_mm, template.vertices_mm, template.vertices_mm[:10],
                                    template.faces)
    with pytest.raises(ValueError, match="'full' variant"):
        affect.build_library(paper_template)


def test_documented_emotions_are_the_library_s(library):
    """EMOTIONS.md's emotion table names the prototype and the intensities the library uses."""
    doc = (MESHES_DIR / "EMOTIONS.md").read_text()
    table = doc[doc.index("## Emotions (EMFACS prototypes)"):doc.index("## Limits")]
    rows = re.findall(r"^\| (\w+) \| ([^|]+) \| ([^|]+) \|$", table, re.M)
    seen = set()
    for name, emfacs, used in rows:
        if name not in library.emotions:
            continue
        seen.add(name)
        want = {c: float(w) for c, w in re.findall(r"(AU\d+) ([\d.]+)", used)}
        assert want == library.emotions[name], name
        assert name == "neutral" or emfacs.strip() == affect.EMFACS[name], name
    assert seen == set(affect.EMOTION_NAMES)


def test_documented_brow_table(template, library):
    """EMOTIONS.md's brow table (left brow) is what the emotions do, to 0.1 mm."""
    doc = (MESHES_DIR / "EMOTIONS.md").read_text()
    table = doc[doc.index("| emotion | inner brow head (336)"):doc.index("## Limits")]
    brow = _brow(template)
    num = lambda t: float(t.replace("\u2212", "-").replace("+", ""))
    rows = re.findall(r"^\| (\w+) \| ([\d.]+) (up|down)(?:, ([\d.]+) toward the midline)? \| "
                      r"([\u2212+]?[\d.]+) \u2026 ([\u2212+]?[\d.]+) \|", table, re.M)
    assert {r[0] for r in rows} == {"sad", "fear", "anger", "surprise"}
    for name, dy, sense, dx, lo, hi in rows:
        d = library.displacement_mm(name)
        assert abs(d[336, 1] - (1 if sense == "up" else -1) * float(dy)) <= 0.1, name
        assert abs(-d[336, 0] - (float(dx) if dx else 0.0)) <= 0.1, name
        assert abs(d[brow, 1].min() - num(lo)) <= 0.1 and abs(d[brow, 1].max() - num(hi)) <= 0.1, name

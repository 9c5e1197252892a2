"""Tests of workbench.affect.library: AU fields, emotions.json, both transfer methods, interpolation."""
from __future__ import annotations

import json

import numpy as np
import pytest

from workbench.affect import library as affect
from workbench.fit.alignment import Similarity
from workbench.fit.template import MESHES_DIR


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
    from workbench.fit.template import load_template
    return load_template("full")


def test_library_contents(library):
    assert set(library.emotions) == set(affect.EMOTION_NAMES)
    assert set(library.emotions["happy"]) == {"AU6", "AU12"}
    assert set(library.emotions["fear"]) == {"AU1", "AU2", "AU4", "AU5", "AU7", "AU20", "AU26"}
    assert library.emotions["surprise"]["AU5"] == affect.FACS_INTENSITY["B"]
    assert not np.any(library.displacement_mm("neutral"))
    loaded = affect.load_library("full")
    for code, au in library.action_units.items():
        np.testing.assert_allclose(loaded.action_units[code].dense(468), au.dense(468), atol=1e-9)


def test_au_directions(template, library):
    kp = template.key_points
    d12 = library.action_units["AU12"].dense(468)[kp["left_mouth_corner"]]
    assert d12[0] > 0 and d12[1] > 0 and d12[2] < 0 and 6 < np.linalg.norm(d12) < 9   # up, back, out
    d15 = library.action_units["AU15"].dense(468)[kp["right_mouth_corner"]]
    assert d15[1] < -3
    chin = library.action_units["AU26"].dense(468)[152]
    assert 9 < np.linalg.norm(chin) < 11 and chin[1] < -8
    assert np.linalg.norm(library.action_units["AU26"].dense(468)[13]) < 0.5   # upper lip stays
    assert library.action_units["AU1"].dense(468)[107, 1] > 5                    # inner brow up
    # bilateral AUs are mirror-symmetric about x = 0
    v = template.vertices_mm
    mirror = np.array([np.argmin(np.linalg.norm(v - p * [-1, 1, 1], axis=1)) for p in v])
    for code in ("AU1", "AU6", "AU12", "AU26"):
        d = library.action_units[code].dense(468)
        np.testing.assert_allclose(d[mirror] * [-1, 1, 1], d, atol=2e-3)


@pytest.mark.parametrize("method", affect.TRANSFER_METHODS)
def test_transfer_to_template_reproduces_targets(template, library, method):
    s0 = template.vertices_mm
    for name in library.emotions:
        target = s0 + library.displacement_mm(name)
        out = affect.transfer(s0, target, s0, template.faces, template.labels, method)
        assert np.abs(out - target).max() < 1e-6, (name, np.abs(out - target).max())


@pytest.mark.parametrize("method", affect.TRANSFER_METHODS)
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
    out = affect.percentage_transfer(s0, s0 + d, 1.2 * s0, template.faces, template.labels)
    np.testing.assert_allclose(out - 1.2 * s0, 1.2 * d, atol=1e-9)


def test_methods_differ_moderately_on_a_deformed_face(template, library):
    alpha = np.zeros(len(template.parameters))
    alpha[:6] = [0.8, -0.6, 0.5, 0.7, -0.9, 0.4]
    t0 = template.deform(alpha)
    s0 = template.vertices_mm
    d = library.displacement_mm("surprise")
    a = affect.percentage_transfer(s0, s0 + d, t0, template.faces, template.labels)
    b = affect.deformation_transfer(s0, s0 + d, t0, template.faces)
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
    for method in affect.TRANSFER_METHODS:
        out = affect.transfer(s0, target, s0, paper_template.faces, paper_template.labels, method)
        assert np.abs(out - target).max() < 1e-6


def test_bad_input(template, paper_template, library):
    with pytest.raises(ValueError, match="face.ply: connectivity does not match"):
        affect.check_template_connectivity(template.vertices_mm, template.faces[::-1], template, "face.ply")
    with pytest.raises(ValueError, match="face.ply: expected 468 vertices"):
        affect.check_template_connectivity(paper_template.vertices_mm, paper_template.faces, template, "face.ply")
    with pytest.raises(ValueError, match="method must be one of"):
        affect.transfer(template.vertices_mm, template.vertices_mm, template.vertices_mm, template.faces,
                        template.labels, "magic")
    with pytest.raises(ValueError, match="emotion must be one of"):
        library.displacement_mm("smug")
    with pytest.raises(ValueError, match="target_neutral must have shape"):
        affect.deformation_transfer(template.vertices_mm, template.vertices_mm, template.vertices_mm[:10],
                                    template.faces)
    with pytest.raises(ValueError, match="'full' variant"):
        affect.build_library(paper_template)

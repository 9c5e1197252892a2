"""Tests of pipelines/animate.py and pipelines/smooth_compare.py (end to end, small inputs)."""
from __future__ import annotations

import importlib.util
import json
import shutil
from pathlib import Path

import numpy as np
import pytest

from workbench import io
from workbench import meshio
from workbench.geometry import Similarity

PIPELINES = Path(__file__).resolve().parents[2] / "pipelines"


def _load(name):
    return importlib.import_module(f"workbench.cli.{name}")


@pytest.fixture
def recon_dir(tmp_path, template):
    """A fake reconstruct output: deformed template in the camera, a texture, params.json."""
    alpha = np.zeros(len(template.parameters))
    alpha[:4] = [0.5, -0.4, 0.3, 0.6]
    sim = Similarity(np.diag([1.0, -1, -1]), np.array([0.0, 0.0, 650.0]), 1.0)
    d = tmp_path / "rec"
    meshio.write_ply_mesh(d / "face.ply", sim.apply(template.deform(alpha)), template.faces)
    i, j = np.mgrid[0:128, 0:128]
    tex = np.stack([120 + 60 * np.sin(j / 9.0), 110 + 50 * np.cos(i / 11.0), np.full((128, 128), 90)], -1)
    io.write_image_rgb(d / "face_texture.png", tex.astype(np.uint8))
    io.write_json(d / "params.json", {"template": "full", "capture_dir": None,
                                      "camera_from_template": sim.to_json()})
    return d


def test_animate_end_to_end(recon_dir, tmp_path, template):
    animate = _load("animate")
    out = tmp_path / "anim"
    res = animate.run(recon_dir, out, steps=3, method="deformation", validate=shutil.which("node") is not None)
    face_v, face_f = meshio.read_ply_mesh(recon_dir / "face.ply")
    for name in ("neutral", "happy", "sad", "fear", "disgust", "anger", "surprise"):
        v, f = meshio.read_ply_mesh(out / "emotions" / f"{name}.ply")
        np.testing.assert_array_equal(f, face_f)
        assert v.shape == face_v.shape
    np.testing.assert_allclose(meshio.read_ply_mesh(out / "emotions" / "neutral.ply")[0], face_v, atol=1e-5)
    for png in ("emotions_grid.png", "interpolation_strip.png"):
        assert io.read_image_rgb(out / png).std() > 5
    assert (out / "report.html").is_file()
    info = json.loads((out / "animate.json").read_text())
    assert info["transfer"] == "deformation" and "timings_s" in info
    assert max(r["deformation_max_err_mm"] for r in info["comparison"]["on_template"]) < 1e-6
    if res["gltf_validation"].get("ran"):
        assert res["gltf_validation"]["errors_zero"], res["gltf_validation"]

    # GLB round trip: our reader and Open3D as an independent one
    from workbench.affect import gltf

    from workbench.affect import avatar

    dm = avatar.display_model("full")
    g = gltf.read_glb(out / "avatar.glb")
    # the displayed avatar: subdivided face (old vertices first) + mouth interior + eyes
    assert g["vertices"].shape == (dm.n_vertices, 3) and len(g["faces"]) == len(dm.faces) > dm.n_face_triangles
    assert g["morph_target_names"] == ["happy", "sad", "fear", "disgust", "anger", "surprise"]
    assert set(g["morph_normal_deltas"]) == set(g["morph_target_names"])
    assert g["texture_png"] is not None and g["uvs"].shape == (dm.n_vertices, 2)
    assert g["vertices"][:, 1].max() > 0.05 and g["vertices"][152, 1] < -0.05   # upright: chin low
    # surprise (jaw drop) moves the lower teeth down with the jaw, not the upper teeth
    lo, hi = dm.parts["mouth"]
    d = g["morph_targets"]["surprise"][lo:hi] - g["vertices"][lo:hi]
    jaw = dm.jaw[lo - dm.n_face:hi - dm.n_face]
    assert d[jaw == 1, 1].mean() < -0.004 and np.abs(d[(jaw == 0) & (dm.follow[lo - dm.n_face:hi - dm.n_face] == 0)]).max() < 1e-6
    # read back for the project's renderer: the displayed surprise with its open mouth
    av = gltf.read_avatar(out / "avatar.glb")
    assert list(av["frames"])[0] == "neutral" and av["texture_rgb"].shape == (128, 128, 3)
    from workbench.render import rendering

    img = rendering.render_mesh(av["frames"]["surprise"], av["faces"], uvs=av["uvs"], texture=av["texture_rgb"],
                                width=200, height=220)
    assert img.shape == (220, 200, 3) and img.std() > 5
    import open3d as o3d

    m = o3d.io.read_triangle_mesh(str(out / "avatar.glb"))
    assert len(m.vertices) == dm.n_vertices and len(m.triangles) == len(dm.faces)


def test_animate_paper_template_is_shown_as_fitted(tmp_path, paper_template):
    """The displayed avatar needs the MediaPipe numbering: a 'paper' reconstruction keeps its own mesh."""
    sim = Similarity(np.diag([1.0, -1, -1]), np.array([0.0, 0.0, 650.0]), 1.0)
    d = tmp_path / "rec"
    meshio.write_ply_mesh(d / "face.ply", sim.apply(paper_template.vertices_mm), paper_template.faces)
    io.write_image_rgb(d / "face_texture.png", np.full((64, 64, 3), 150, np.uint8))
    io.write_json(d / "params.json", {"template": "paper", "capture_dir": None, "camera_from_template": sim.to_json()})
    res = _load("animate").run(d, tmp_path / "anim", steps=2, validate=False)
    from workbench.affect import gltf

    g = gltf.read_glb(tmp_path / "anim" / "avatar.glb")
    assert g["vertices"].shape == (paper_template.n_vertices, 3) and isinstance(res["display"], str)


def test_animate_rejects_wrong_connectivity(recon_dir, paper_template):
    meshio.write_ply_mesh(recon_dir / "face.ply", paper_template.vertices_mm, paper_template.faces)
    animate = _load("animate")
    with pytest.raises(ValueError, match="face.ply: expected 468 vertices"):
        animate.run(recon_dir, recon_dir / "out")
    assert animate.main([str(recon_dir), "--out", str(recon_dir / "out"), "--no-validate"]) == 2


def test_animate_rejects_missing_params(tmp_path):
    animate = _load("animate")
    with pytest.raises(ValueError, match="params.json is missing"):
        animate.run(tmp_path, tmp_path / "out")


def test_subdivided_emotion_frames_share_connectivity(template):
    from workbench.affect import library as affect
    from workbench.surface import smoothing

    lib = affect.load_library("full")
    frames = [template.vertices_mm + lib.displacement_mm(n) for n in ("happy", "surprise")]
    r = smoothing.subdivide(template.vertices_mm, template.faces, "loop", 1, uvs=template.uvs, frames=frames)
    assert len(r.frames) == 2 and all(fr.shape == r.vertices.shape for fr in r.frames)
    assert r.uvs.shape == (len(r.vertices), 2)


def test_smooth_compare_bad_input(tmp_path, template):
    sc = _load("smooth_compare")
    good = tmp_path / "face.ply"
    meshio.write_ply_mesh(good, template.vertices_mm, template.faces)
    assert sc.main([str(good), "--out", str(tmp_path / "o"), "--methods", "loop,nonsense"]) == 2
    quad = tmp_path / "quad.ply"
    quad.write_text("ply\nformat ascii 1.0\nelement vertex 4\nproperty float x\nproperty float y\n"
                    "property float z\nelement face 1\nproperty list uchar int vertex_indices\nend_header\n"
                    "0 0 0\n1 0 0\n1 1 0\n0 1 0\n4 0 1 2 3\n")
    with pytest.raises(ValueError, match="quad.ply: face 0 has 4 corners"):
        sc.run(quad, tmp_path / "o", ["loop"], 1, None)
    junk = tmp_path / "junk.ply"
    junk.write_text("hello\n")
    with pytest.raises(ValueError, match="junk.ply"):
        sc.run(junk, tmp_path / "o", ["loop"], 1, None)
    with pytest.raises(ValueError, match="missing.obj: mesh file is missing"):
        sc.run(tmp_path / "missing.obj", tmp_path / "o", ["loop"], 1, None)


def test_smooth_compare_smoke(tmp_path, template):
    sc = _load("smooth_compare")
    mesh = tmp_path / "face.ply"
    meshio.write_ply_mesh(mesh, template.vertices_mm, template.faces)
    res = sc.run(mesh, tmp_path / "o", ["butterfly", "taubin"], 1, None)
    q = json.loads((tmp_path / "o" / "quality.json").read_text())
    assert q["methods"]["butterfly"]["after.n_vertices"] == 1833 and res["uvs"] == "carried"
    for png in ("shaded.png", "wireframe_closeup.png", "curvature.png", "distance.png", "hist_aspect.png",
                "hist_dihedral.png"):
        assert (tmp_path / "o" / png).is_file()
    page = (tmp_path / "o" / "report.html").read_text()
    assert "after." not in page and "468.0" not in page and "1833.0" not in page   # labels, integer counts
    assert "<th>Hausdorff to input (mm)</th>" in page and "<th>dihedral mean (deg)</th>" in page
    for text in (page, (tmp_path / "o" / "quality.json").read_text()):
        assert str(tmp_path) not in text                                      # no machine paths


def test_animate_bakes_from_a_capture_relative_to_the_moved_run(tmp_path, template, repo_root):
    # a run folder and its capture, params.json naming the capture relative to the run; the
    # pair is moved, and animate still finds the capture (and writes no absolute path)
    sample = repo_root / "samples" / "sample_capture" / "capture"
    base = tmp_path / "before_move"
    shutil.copytree(sample, base / "capture")
    rec = base / "rec"
    sim = Similarity(np.diag([1.0, -1, -1]), np.array([0.0, 0.0, 600.0]), 1.0)
    meshio.write_ply_mesh(rec / "face.ply", sim.apply(template.vertices_mm), template.faces)
    io.write_json(rec / "params.json", {"template": "full", "capture_dir": "../capture",
                                        "camera_from_template": sim.to_json()})
    moved = tmp_path / "after_move"
    shutil.move(str(base), str(moved))
    animate = _load("animate")
    out = moved / "anim"
    res = animate.run(moved / "rec", out, steps=2, validate=False)
    assert res["texture"]["source"] == "baked from ../capture/left.png"
    assert res["reconstruct_dir"] == "../rec"
    for name in ("animate.json", "report.html"):
        assert str(tmp_path) not in (out / name).read_text()
    # the capture gone: the error says what to pass
    shutil.rmtree(moved / "capture")
    with pytest.raises(ValueError, match="pass --capture CAPTURE_DIR"):
        animate.run(moved / "rec", out, steps=2, validate=False)
    assert animate.main([str(moved / "rec"), "--out", str(out), "--no-validate",
                         "--capture", str(tmp_path / "nowhere")]) == 1

"""The top-level API (workbench.read_capture / reconstruct / animate / smooth / mesh_quality) in Open3D terms."""
from __future__ import annotations

import numpy as np
import pytest

import workbench
from workbench import geometry

o3d = pytest.importorskip("open3d")


@pytest.fixture(scope="module")
def rec(repo_root):
    return workbench.reconstruct(workbench.read_capture(repo_root / "samples" / "sample_capture"))


def test_reconstruct_returns_open3d_geometry(rec):
    m, p = rec.mesh, rec.points
    assert isinstance(m, o3d.geometry.TriangleMesh) and isinstance(p, o3d.geometry.PointCloud)
    assert len(m.vertices) == 468 and len(m.triangles) == len(rec.faces)
    assert m.has_vertex_normals() and m.has_triangle_uvs() and m.has_textures()
    assert np.array_equal(np.asarray(m.vertices), rec.result.vertices_cam_mm)          # template order, mm
    assert np.array_equal(np.asarray(m.triangles), rec.result.template.faces)
    assert np.array_equal(np.asarray(m.textures[0]), rec.texture.texture_rgb)
    tuv = np.asarray(m.triangle_uvs).reshape(-1, 3, 2)
    assert np.allclose(tuv, rec.result.template.uvs[rec.result.template.faces])
    assert len(p.points) > 300 and p.has_colors()
    assert np.array_equal(np.asarray(p.points), rec.result.points_cam_mm)
    assert 300 < np.median(np.asarray(m.vertices)[:, 2]) < 1000                          # in front of the camera, mm


def test_reconstruct_texture_is_the_pipelines(rec, repo_root, tmp_path):
    """The API's in-memory bake is the one face_texture.png holds (one function, no file writes)."""
    from workbench.pipeline import reconstruct_folder
    from workbench import io
    from workbench import meshio

    reconstruct_folder(repo_root / "samples" / "sample_capture", tmp_path, report=False)
    assert np.array_equal(io.read_image_rgb(tmp_path / "face_texture.png"), np.asarray(rec.mesh.textures[0]))
    v, f = meshio.read_ply_mesh(tmp_path / "face.ply")
    assert np.allclose(v, np.asarray(rec.mesh.vertices), atol=1e-5) and np.array_equal(f, np.asarray(rec.mesh.triangles))
    # the sender's neutral reference travels with the reconstruction: the left image and its camera
    import json

    cap = io.read_capture(repo_root / "samples" / "sample_capture")
    nv = json.loads((tmp_path / "params.json").read_text())["neutral_view"]
    assert np.array_equal(io.read_image_rgb(tmp_path / nv["file"]), cap.left_rgb)
    assert np.allclose(nv["K"], cap.calib.K_left) and np.allclose(nv["dist"], cap.calib.dist_left)
    assert nv["image_size"] == list(cap.calib.image_size_px)


def test_reconstruct_options_and_rejects(repo_root):
    cap = workbench.read_capture(repo_root / "samples" / "sample_capture")
    r = workbench.reconstruct(cap, fit="none", texture=False)
    assert not r.mesh.has_textures() and r.texture is None and len(r.mesh.vertices) == 468
    with pytest.raises(ValueError, match="matcher must be one of"):
        workbench.reconstruct(cap, matcher="svdd")
    with pytest.raises(TypeError, match="capture must be"):
        workbench.reconstruct(42)
    with pytest.raises(ValueError, match="landmarks='auto' needs a capture folder"):
        workbench.reconstruct(cap, landmarks="auto")


def test_animate_name_weight_and_blend(rec):
    v0 = np.asarray(rec.mesh.vertices)
    zero = workbench.animate(rec, "happy", 0.0)
    assert np.allclose(np.asarray(zero.vertices), v0)
    full = np.asarray(workbench.animate(rec, "happy", 1.0).vertices)
    part = np.asarray(workbench.animate(rec, "happy", 0.7).vertices)
    assert np.allclose(part, v0 + 0.7 * (full - v0))                                      # linear in the weight
    assert 1.0 < np.abs(full - v0).max() < 30.0                                          # mm: a visible, bounded smile
    sad = np.asarray(workbench.animate(rec, "sad").vertices)
    mix = workbench.animate(rec, {"happy": 0.5, "sad": 0.5})
    assert np.allclose(np.asarray(mix.vertices), v0 + 0.5 * (full - v0) + 0.5 * (sad - v0))
    assert mix.has_textures() and mix.has_vertex_normals()
    with pytest.raises(ValueError, match="emotion must be among"):
        workbench.animate(rec, "hapy")
    with pytest.raises(TypeError, match="emotion must be a name or a dict"):
        workbench.animate(rec, 3)


def test_smooth_methods_and_inputs(rec):
    loop = workbench.smooth(rec.mesh, "loop")
    assert isinstance(loop, o3d.geometry.TriangleMesh) and len(loop.vertices) == 1833 and len(loop.triangles) == 4 * 898
    assert loop.has_textures() and loop.has_vertex_normals()
    v, f = geometry.from_open3d(rec.mesh)
    taubin = workbench.smooth((v, f), "taubin")
    assert np.array_equal(np.asarray(taubin.triangles), f) and not taubin.has_textures()
    assert np.asarray(rec.mesh.vertices).tobytes() == v.tobytes()                        # input untouched
    with pytest.raises(ValueError, match="method must be one of"):
        workbench.smooth(rec.mesh, "lop")


def test_mesh_quality_is_smooth_compares(rec):
    from workbench.surface import quality

    q = workbench.mesh_quality(rec.mesh)
    assert isinstance(q, workbench.MeshQuality)
    assert q.as_dict() == quality.mesh_quality(*geometry.from_open3d(rec.mesh))
    assert q.n_vertices == 468 and q.n_faces == 898 and q.n_boundary_edges == 36 and 1.0 <= q.aspect_median < 2.0
    with pytest.raises(TypeError, match="TriangleMesh or a"):
        workbench.mesh_quality("face.ply")


def test_import_is_cheap_and_names_the_api():
    import subprocess
    import sys

    code = "import sys, workbench; print(int('open3d' in sys.modules), int('numpy' in sys.modules))"
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True).stdout.split()
    assert out == ["0", "0"]
    for name in ("read_capture", "reconstruct", "animate", "smooth", "mesh_quality", "to_open3d", "from_open3d"):
        assert name in workbench.__all__ and callable(getattr(workbench, name))

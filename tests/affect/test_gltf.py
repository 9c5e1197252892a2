"""Tests for workbench.affect.gltf: GLB layout, round trip, an independent reader, the validator."""
import json
import shutil
import struct
import subprocess
from pathlib import Path

import numpy as np
import pytest

from workbench.affect import gltf

TOOLS = Path(__file__).resolve().parents[2] / "tools"
VALIDATOR_JS = TOOLS / "validate_gltf.js"
VALIDATOR_PKG = TOOLS / "gltf-validator" / "node_modules" / "gltf-validator" / "package.json"


def face_like(k=6):
    """A k x k grid bent into a half cylinder (mm), faces counter-clockwise from +Z."""
    s, t = np.meshgrid(np.linspace(0, 1, k), np.linspace(0, 1, k))
    s, t = s.ravel(), t.ravel()
    angle = (s - 0.5) * np.pi
    v = np.c_[80 * np.sin(angle), 120 * t - 60, 80 * np.cos(angle) - 40]   # (n, 3) mm
    i = (np.arange(k - 1)[None, :] + k * np.arange(k - 1)[:, None]).ravel()
    f = np.r_[np.c_[i, i + 1, i + k], np.c_[i + 1, i + k + 1, i + k]]
    return v, f, np.c_[s, t]


def texture():
    img = np.zeros((64, 32, 3), np.uint8)
    img[..., 0] = np.arange(32, dtype=np.uint8)[None, :] * 8
    img[..., 1] = np.arange(64, dtype=np.uint8)[:, None] * 4
    img[..., 2] = 200
    return img


def targets(v):
    return {"happy": v + [0, 2.5, 1.0], "sad": v * [1, 0.9, 1], "surprise": v + np.sin(v) * 3}


@pytest.fixture
def glb_file(tmp_path):
    v, f, uv = face_like()
    path = tmp_path / "face.glb"
    gltf.write_glb(path, v, f, uvs=uv, texture_rgb=texture(), morph_targets=targets(v))
    return path


def test_glb_layout_alignment_and_header(glb_file):
    data = glb_file.read_bytes()
    magic, version, length = struct.unpack_from("<III", data, 0)
    assert (magic, version, length) == (0x46546C67, 2, len(data))
    json_len, json_type = struct.unpack_from("<II", data, 12)
    assert json_type == 0x4E4F534A and json_len % 4 == 0
    body = data[20:20 + json_len]
    assert body.rstrip(b" ") == body.strip()                         # padded with spaces only
    bin_len, bin_type = struct.unpack_from("<II", data, 20 + json_len)
    assert bin_type == 0x004E4942 and bin_len % 4 == 0
    doc = json.loads(body)
    assert doc["asset"]["version"] == "2.0"
    assert doc["buffers"][0]["byteLength"] <= bin_len
    assert all(view["byteOffset"] % 4 == 0 for view in doc["bufferViews"])
    images = doc["images"]
    assert images[0]["mimeType"] == "image/png" and "uri" not in images[0]
    png = data[28 + json_len + doc["bufferViews"][images[0]["bufferView"]]["byteOffset"]:][:8]
    assert png == b"\x89PNG\r\n\x1a\n"
    mesh = doc["meshes"][0]
    assert mesh["extras"]["targetNames"] == ["happy", "sad", "surprise"]
    assert mesh["weights"] == [0.0, 0.0, 0.0]
    prim = mesh["primitives"][0]
    assert set(prim["attributes"]) == {"POSITION", "NORMAL", "TEXCOORD_0"}
    for target in prim["targets"]:
        acc = doc["accessors"][target["POSITION"]]
        assert "min" in acc and "max" in acc
    assert doc["accessors"][prim["indices"]]["componentType"] == 5123   # uint16 for 36 vertices


def test_round_trip_positions_targets_uvs(glb_file):
    v, f, uv = face_like()
    got = gltf.read_glb(glb_file)
    assert got["vertices"].shape == v.shape
    np.testing.assert_allclose(got["vertices"], v * 1e-3, rtol=1e-6, atol=1e-7)   # float32, m
    np.testing.assert_array_equal(got["faces"], f)
    np.testing.assert_allclose(got["uvs"], np.c_[uv[:, 0], 1 - uv[:, 1]], atol=1e-7)
    assert got["morph_target_names"] == ["happy", "sad", "surprise"]
    assert len(got["morph_targets"]) == 3
    for name, positions in targets(v).items():
        np.testing.assert_allclose(got["morph_targets"][name], positions * 1e-3, atol=1e-7)
        assert got["morph_normal_deltas"][name].shape == v.shape
    np.testing.assert_allclose(np.linalg.norm(got["normals"], axis=1), 1.0, atol=1e-6)
    # Accessor min/max equal the stored float32 data exactly.
    doc = got["json"]
    acc = doc["accessors"][doc["meshes"][0]["primitives"][0]["attributes"]["POSITION"]]
    np.testing.assert_array_equal(acc["min"], got["vertices"].min(axis=0))
    np.testing.assert_array_equal(acc["max"], got["vertices"].max(axis=0))
    cv2 = pytest.importorskip("cv2")
    img = cv2.imdecode(np.frombuffer(got["texture_png"], np.uint8), cv2.IMREAD_COLOR)[:, :, ::-1]
    np.testing.assert_array_equal(img, texture())


def test_scale_and_top_left_uvs(tmp_path):
    v, f, uv = face_like(3)
    path = tmp_path / "m.glb"
    gltf.write_glb(path, v, f, uvs=uv, scale=1.0, uv_origin="top-left", morph_targets=None,
                   morph_normals=False)
    got = gltf.read_glb(path)
    np.testing.assert_allclose(got["vertices"], v, rtol=1e-6)
    np.testing.assert_allclose(got["uvs"], uv, atol=1e-7)
    assert got["morph_target_names"] == [] and "targets" not in got["json"]["meshes"][0]["primitives"][0]


def test_rotation_applied(tmp_path):
    v, f, _ = face_like(3)
    rot = np.array([[1, 0, 0], [0, -1, 0], [0, 0, -1]], float)      # OpenCV camera -> y up
    path = tmp_path / "r.glb"
    gltf.write_glb(path, v, f, gltf_from_src=rot, morph_targets={"a": v + [0, 1, 0]})
    got = gltf.read_glb(path)
    np.testing.assert_allclose(got["vertices"], v @ rot.T * 1e-3, atol=1e-7)
    np.testing.assert_allclose(got["morph_targets"]["a"], (v + [0, 1, 0]) @ rot.T * 1e-3, atol=1e-7)


def test_uint32_indices_for_large_meshes():
    k = 260                                                         # 67600 vertices > 65535
    x, y = np.meshgrid(np.arange(k, dtype=float), np.arange(k, dtype=float))
    v = np.c_[x.ravel(), y.ravel(), np.zeros(k * k)]
    i = (np.arange(k - 1)[None, :] + k * np.arange(k - 1)[:, None]).ravel()
    f = np.r_[np.c_[i, i + 1, i + k], np.c_[i + 1, i + k + 1, i + k]]
    got = gltf.parse_glb(gltf.glb_bytes(v, f))
    doc = got["json"]
    assert doc["accessors"][doc["meshes"][0]["primitives"][0]["indices"]]["componentType"] == 5125
    np.testing.assert_array_equal(got["faces"], f)


def test_open3d_reads_same_vertex_count(glb_file):
    o3d = pytest.importorskip("open3d")
    model = o3d.io.read_triangle_model(str(glb_file))
    assert len(model.meshes) == 1
    mesh = model.meshes[0].mesh
    v, f, _ = face_like()
    assert np.asarray(mesh.vertices).shape == v.shape
    assert np.asarray(mesh.triangles).shape == f.shape


@pytest.mark.parametrize("kwargs, match", [
    (dict(vertices=np.zeros((4, 2))), r"vertices must have shape \(n, 3\); got \(4, 2\)"),
    (dict(faces=np.array([[0, 1, 99]])), r"faces indices must lie in \[0, 36\)"),
    (dict(faces=np.array([[0.0, 1.0, 2.0]])), r"faces must hold integer"),
    (dict(uvs=np.zeros((3, 2))), r"uvs must have shape \(36, 2\); got \(3, 2\)"),
    (dict(texture_rgb=np.zeros((4, 4, 3), np.uint8), uvs=None), r"texture_rgb needs uvs"),
    (dict(texture_rgb=np.zeros((4, 4), np.uint8)), r"texture_rgb must be an \(h, w, 3\) uint8"),
    (dict(morph_targets={"a": np.zeros((3, 3))}), r"morph_targets\['a'\] must have shape \(36, 3\)"),
    (dict(scale=0.0), r"scale must be a positive float"),
    (dict(uv_origin="center"), r"uv_origin must be one of \['bottom-left', 'top-left'\]"),
    (dict(gltf_from_src=np.diag([1.0, 1.0, -1.0])), r"gltf_from_src must be a proper rotation"),
])
def test_rejects_bad_input(kwargs, match):
    v, f, uv = face_like()
    args = dict(vertices=v, faces=f, uvs=uv)
    args.update(kwargs)
    with pytest.raises(ValueError, match=match):
        gltf.glb_bytes(args.pop("vertices"), args.pop("faces"), **args)


@pytest.mark.parametrize("shading, match", [
    ({"frown": np.zeros(4)}, "names no morph target"),
    ({"smile": np.full(4, 0.2)}, r"must lie in \[-1, 0\]"),
    ({"smile": np.zeros(3)}, "morph_shading"),
])
def test_morph_shading_is_checked(shading, match):
    v = np.array([[0, 0, 0], [10, 0, 0], [0, 10, 0], [10, 10, 0]], float)
    f = np.array([[0, 1, 2], [1, 3, 2]])
    with pytest.raises(ValueError, match=match):
        gltf.glb_bytes(v, f, morph_targets={"smile": v + [0, 0, 1]}, morph_shading=shading)


def test_parse_rejects_non_glb():
    with pytest.raises(ValueError, match="GLB 2.0 header"):
        gltf.parse_glb(b"not a glb file at all.....")


def test_khronos_validator_zero_errors_and_warnings(tmp_path):
    node = shutil.which("node")
    if node is None:
        pytest.skip("node not on PATH: the Khronos glTF-Validator runs on node")
    if not VALIDATOR_PKG.exists():
        pytest.skip("gltf-validator not installed: run tools/validate_gltf.sh FILE once "
                    "(installs it under tools/gltf-validator)")
    v, f, uv = face_like()
    files = [tmp_path / "full.glb", tmp_path / "plain.glb", tmp_path / "targets.glb"]
    gltf.write_glb(files[0], v, f, uvs=uv, texture_rgb=texture(), morph_targets=targets(v))
    gltf.write_glb(files[1], v, f)
    gltf.write_glb(files[2], v, f, uvs=uv, texture_rgb=texture(), morph_targets=targets(v),
                   morph_normals=False, normals=np.tile([0.0, 0.0, 2.0], (len(v), 1)))
    out = subprocess.run([node, str(VALIDATOR_JS), *map(str, files)], capture_output=True,
                         text=True, timeout=120)
    assert out.returncode == 0, out.stdout + out.stderr
    for path in files:
        assert f"{path}: 0 errors, 0 warnings" in out.stdout, out.stdout


def test_displayed_avatar_glb_validates_with_morph_normals(tmp_path, template):
    """The displayed avatar (affect.avatar): one primitive of face + mouth interior + eyes, a morph
    target per emotion with NORMAL deltas that move where the folds are; validator-clean."""
    from workbench.affect import avatar
    from workbench.affect import library as affect

    dm = avatar.display_model("full")
    lib = affect.load_library("full")
    st = dm.neutral(template.vertices_mm)
    targets = {e: st.frame(template.vertices_mm + lib.displacement_mm(e), dm.folds_for(lib.emotions[e]))
               for e in ("happy", "anger", "surprise")}
    path = tmp_path / "display.glb"
    shading = avatar.crease_shading(dm, st.vertices_mm, targets)
    gltf.write_glb(path, st.vertices_mm, dm.faces, uvs=dm.uvs, texture_rgb=avatar.paint_palette(texture()),
                   morph_targets=targets, uv_origin="top-left", morph_shading=shading)
    g = gltf.read_glb(path)
    # the folds' grooves darken for environment-lit viewers: anger between the brows, happy beside
    # the nose and mouth; the mouth interior and eyes keep their painted colours
    v0 = st.vertices_mm
    for e in targets:
        np.testing.assert_allclose(g["morph_shading"][e], shading[e], atol=1e-6)
        assert shading[e][dm.n_face:].max() == 0 and shading[e][dm.n_face:].min() == 0
    brows = (np.abs(v0[:, 0]) < 8) & (v0[:, 1] > 45) & (np.arange(len(v0)) < dm.n_face)
    cheeks = (np.abs(v0[:, 0]) > 15) & (np.abs(v0[:, 0]) < 45) & (v0[:, 1] < 0) & (np.arange(len(v0)) < dm.n_face)
    assert shading["anger"][brows].min() < -0.1 and shading["happy"][brows].min() > -0.05
    assert shading["happy"][cheeks].min() < -0.1
    assert g["vertices"].shape == (dm.n_vertices, 3) and len(g["faces"]) == len(dm.faces)
    for e in targets:
        dn = np.linalg.norm(g["morph_normal_deltas"][e], axis=1)
        assert dn[dm.fold_index].max() > 0.2, e                  # folds turn the normals
    # anger's glabellar furrows turn normals between the brows, where happy's field does not
    between_brows = dm.fold_index[(np.abs(st.vertices_mm[dm.fold_index, 0]) < 8)
                                  & (st.vertices_mm[dm.fold_index, 1] > 45)]
    assert np.linalg.norm(g["morph_normal_deltas"]["anger"][between_brows], axis=1).max() > 0.2
    node = shutil.which("node")
    if node is None or not VALIDATOR_PKG.exists():
        pytest.skip("node or the gltf-validator package is missing (tools/validate_gltf.sh installs it)")
    out = subprocess.run([node, str(VALIDATOR_JS), str(path)], capture_output=True, text=True, timeout=120)
    assert out.returncode == 0 and f"{path}: 0 errors, 0 warnings" in out.stdout, out.stdout[-3000:]

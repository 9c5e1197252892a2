"""glTF 2.0 binary (.glb) writer and minimal reader for a textured face with morph targets.

Written by hand with ``json``, ``struct`` and numpy, because Open3D's GLB writer produces
files the Khronos glTF-Validator rejects (PITFALLS: a data URI inside the GLB container,
accessor min/max that do not match the data). Files written here validate with zero
errors and zero warnings (``tools/validate_gltf.sh``).

Layout of a file from :func:`glb_bytes`: one scene, one node, one mesh with one triangle
primitive: ``POSITION`` and ``NORMAL`` (float32 VEC3), optional ``TEXCOORD_0`` (float32
VEC2), indices (uint16 when every index is below 65535, else uint32), one PBR material
(with an embedded PNG ``baseColorTexture`` when a texture is given), and one morph target
per expression: ``POSITION`` deltas and, by default, ``NORMAL`` deltas. Target names go to
``mesh.extras.targetNames``, which three.js and Blender read; ``mesh.weights`` are zeros.

Units and frames: glTF positions are metres in a right-handed frame with +Y up and the
front facing +Z. Positions are multiplied by ``scale`` (default 0.001, millimetres to
metres) and rotated by ``gltf_from_src`` if given; pass positions in a y-up frame (the
canonical face template is) or give the rotation. glTF texture coordinates have their
origin at the top-left of the image with v pointing down; ``uv_origin`` says which
convention the caller's UVs use (OBJ, OpenGL and xatlas-style atlases: bottom-left).

References
----------
Khronos Group, "glTF 2.0 Specification", sections 3.6 (buffers), 3.7 (accessors), 3.7.2.1
(morph targets), 4.4 (GLB), https://registry.khronos.org/glTF/specs/2.0/glTF-2.0.html
"""
from __future__ import annotations

import json
import struct
from pathlib import Path

import numpy as np

from workbench.geometry import vertex_normals

from workbench import _checks

_GLB_MAGIC = 0x46546C67          # b"glTF" little-endian
_CHUNK_JSON = 0x4E4F534A         # b"JSON"
_CHUNK_BIN = 0x004E4942          # b"BIN\0"
_ARRAY_BUFFER = 34962
_ELEMENT_ARRAY_BUFFER = 34963
_FLOAT, _UINT16, _UINT32 = 5126, 5123, 5125
_UV_ORIGINS = ("bottom-left", "top-left")
_COMPONENTS = {"SCALAR": 1, "VEC2": 2, "VEC3": 3, "VEC4": 4, "MAT4": 16}
_DTYPES = {5120: np.int8, 5121: np.uint8, 5122: np.int16, 5123: np.uint16, 5125: np.uint32,
           5126: np.float32}


def write_glb(path, vertices, faces, *, uvs=None, texture_rgb=None, morph_targets=None,
              normals=None, scale: float = 0.001, gltf_from_src=None,
              uv_origin: str = "bottom-left", morph_normals: bool = True,
              name: str = "face", morph_shading=None) -> None:
    """Write a triangle mesh with texture and morph targets as a binary glTF 2.0 file.

    Parameters
    ----------
    path : str or Path
        Output file, normally ending in ``.glb``.
    vertices, faces, uvs, texture_rgb, morph_targets, normals, scale, gltf_from_src, \
uv_origin, morph_normals, name
        As for :func:`glb_bytes`.

    Raises
    ------
    ValueError
        As for :func:`glb_bytes`.
    """
    data = glb_bytes(vertices, faces, uvs=uvs, texture_rgb=texture_rgb,
                     morph_targets=morph_targets, normals=normals, scale=scale, morph_shading=morph_shading,
                     gltf_from_src=gltf_from_src, uv_origin=uv_origin,
                     morph_normals=morph_normals, name=name)
    Path(path).write_bytes(data)


def glb_bytes(vertices, faces, *, uvs=None, texture_rgb=None, morph_targets=None,
              normals=None, scale: float = 0.001, gltf_from_src=None,
              uv_origin: str = "bottom-left", morph_normals: bool = True,
              name: str = "face", morph_shading=None) -> bytes:
    """Encode a triangle mesh with texture and morph targets as GLB bytes.

    Parameters
    ----------
    vertices : (n, 3) float
        Positions in the caller's unit (the workbench uses millimetres) and frame.
    faces : (m, 3) int
        0-based triangles, counter-clockwise seen from the front (glTF front faces).
    uvs : (n, 2) float, optional
        Per-vertex texture coordinates in ``uv_origin`` convention; required with
        ``texture_rgb``.
    texture_rgb : (h, w, 3) uint8, optional
        Base-colour texture, RGB order; embedded as PNG (``cv2.imencode``).
    morph_targets : dict of str to (n, 3) float, optional
        Expression name -> *absolute* vertex positions in the same unit and frame as
        ``vertices``; stored as deltas from ``vertices``. Insertion order is target order.
    normals : (n, 3) float, optional
        Per-vertex normals in the frame of ``vertices``; area-weighted face normals if
        omitted. Normalised before writing.
    scale : float
        Metres per input unit (glTF assumes metres): 0.001 for millimetres, 1 for metres.
    gltf_from_src : (3, 3) float, optional
        Rotation from the input frame to glTF's (+Y up, +Z front), applied to positions,
        normals and morph targets.
    uv_origin : str
        ``"bottom-left"`` (v up; flipped to glTF's v = 1 - v) or ``"top-left"`` (as glTF).
    morph_normals : bool
        Also store NORMAL deltas per target (recomputed from each target's positions; if
        ``normals`` is given, the delta is taken relative to the recomputed base normals
        so that a non-moving target has zero normal delta).
    name : str
        Node and mesh name.
    morph_shading : dict of str to (n,) float, optional
        Target name -> change of each vertex's brightness factor at weight 1 (e.g. -0.2: 20 %
        darker), stored as ``COLOR_0`` deltas of the target over a white ``COLOR_0`` (glTF
        multiplies vertex colour into the base colour), so that a viewer lit by an environment
        alone, without the shading a directional light gives a groove, still shows it. Targets
        without an entry get zero deltas; the factor at weight 1 must stay in [0, 1].

    Returns
    -------
    bytes
        A complete GLB file (12-byte header, JSON chunk, BIN chunk).

    Raises
    ------
    ValueError
        On malformed arrays (naming the argument), ``texture_rgb`` without ``uvs``,
        ``scale <= 0``, a non-rotation ``gltf_from_src``, or an unknown ``uv_origin``.

    Examples
    --------
    >>> import numpy as np
    >>> v = np.array([[0, 0, 0], [10, 0, 0], [0, 10, 0]], float)
    >>> data = glb_bytes(v, np.array([[0, 1, 2]]), morph_targets={"smile": v + [0, 0, 1]})
    >>> data[:4], len(data) % 4
    (b'glTF', 0)
    >>> parse_glb(data)["morph_target_names"]
    ['smile']
    """
    vertices, faces = _checks.triangle_mesh(vertices, faces)
    n = len(vertices)
    if not np.isfinite(scale) or scale <= 0:
        raise ValueError(f"scale must be a positive float (metres per input unit); got {scale!r}")
    _checks.check_choice(uv_origin, "uv_origin", _UV_ORIGINS)
    rot = np.eye(3)
    if gltf_from_src is not None:
        rot = _checks.as_array(gltf_from_src, "gltf_from_src", (3, 3))
        if not np.allclose(rot @ rot.T, np.eye(3), atol=1e-6) or np.linalg.det(rot) <= 0:
            raise ValueError("gltf_from_src must be a proper rotation (R R^T = I, det = +1); "
                             f"got det {np.linalg.det(rot):.6g}")
    if uvs is not None:
        uvs = _checks.as_array(uvs, "uvs", (n, 2))
    if texture_rgb is not None:
        texture_rgb = np.asarray(texture_rgb)
        if texture_rgb.ndim != 3 or texture_rgb.shape[2] != 3 or texture_rgb.dtype != np.uint8:
            raise ValueError("texture_rgb must be an (h, w, 3) uint8 array; got "
                             f"{texture_rgb.shape} {texture_rgb.dtype}")
        if uvs is None:
            raise ValueError("texture_rgb needs uvs (n, 2); got uvs=None")
    targets = {}
    for key, value in (morph_targets or {}).items():
        if not isinstance(key, str) or not key:
            raise ValueError(f"morph_targets keys must be non-empty str; got {key!r}")
        targets[key] = _checks.as_array(value, f"morph_targets[{key!r}]", (n, 3))
    if normals is not None:
        normals = _checks.as_array(normals, "normals", (n, 3))
    shading = {}
    for key, value in (morph_shading or {}).items():
        if key not in targets:
            raise ValueError(f"morph_shading[{key!r}] names no morph target; targets: {', '.join(targets) or 'none'}")
        d = _checks.as_array(value, f"morph_shading[{key!r}]", (n,))
        if not (np.all(d >= -1.0) and np.all(d <= 0.0)):
            raise ValueError(f"morph_shading[{key!r}] must lie in [-1, 0] (a darkening of the white base); "
                             f"got {d.min():.3g}..{d.max():.3g}")
        shading[key] = d

    pos_m = (vertices @ rot.T) * scale                              # (n, 3) metres, glTF frame
    base_normals = _unit(vertex_normals(pos_m, faces))             # (n, 3) unit; +Z where undefined
    nrm = base_normals if normals is None else _unit(normals @ rot.T)

    builder = _Builder()
    attributes = {
        "POSITION": builder.accessor(pos_m.astype(np.float32), "VEC3", _ARRAY_BUFFER, True),
        "NORMAL": builder.accessor(nrm.astype(np.float32), "VEC3", _ARRAY_BUFFER, False),
    }
    if uvs is not None:
        uv = uvs.copy()
        if uv_origin == "bottom-left":
            uv[:, 1] = 1.0 - uv[:, 1]
        attributes["TEXCOORD_0"] = builder.accessor(uv.astype(np.float32), "VEC2",
                                                    _ARRAY_BUFFER, False)
    if shading:
        attributes["COLOR_0"] = builder.accessor(np.ones((n, 3), np.float32), "VEC3", _ARRAY_BUFFER, False)
    index_dtype = np.uint16 if faces.max() < 65535 else np.uint32   # 65535 = restart value
    indices = builder.accessor(faces.reshape(-1).astype(index_dtype), "SCALAR",
                               _ELEMENT_ARRAY_BUFFER, False)

    gltf_targets = []
    for tname, positions in targets.items():
        tgt_m = (positions @ rot.T) * scale                         # (n, 3)
        # Delta in float32 from the float32 base, so base + delta reproduces the target.
        delta = tgt_m.astype(np.float32) - pos_m.astype(np.float32)
        entry = {"POSITION": builder.accessor(delta, "VEC3", _ARRAY_BUFFER, True)}
        if morph_normals:
            dn = (_unit(vertex_normals(tgt_m, faces)) - base_normals).astype(np.float32)
            entry["NORMAL"] = builder.accessor(dn, "VEC3", _ARRAY_BUFFER, True)
        if shading:
            dc = np.repeat(shading.get(tname, np.zeros(n))[:, None], 3, axis=1).astype(np.float32)
            entry["COLOR_0"] = builder.accessor(dc, "VEC3", _ARRAY_BUFFER, False)
        gltf_targets.append(entry)

    material = {"name": f"{name}_material", "doubleSided": True,
                "pbrMetallicRoughness": {"metallicFactor": 0.0, "roughnessFactor": 1.0}}
    doc: dict = {}
    if texture_rgb is not None:
        image_view = builder.view(_encode_png(texture_rgb), None)
        doc["images"] = [{"bufferView": image_view, "mimeType": "image/png"}]
        doc["samplers"] = [{"magFilter": 9729, "minFilter": 9987,          # LINEAR, LINEAR_MIPMAP_LINEAR
                            "wrapS": 33071, "wrapT": 33071}]               # CLAMP_TO_EDGE
        doc["textures"] = [{"sampler": 0, "source": 0}]
        material["pbrMetallicRoughness"]["baseColorTexture"] = {"index": 0, "texCoord": 0}

    primitive = {"attributes": attributes, "indices": indices, "material": 0, "mode": 4}
    mesh = {"name": name, "primitives": [primitive]}
    if gltf_targets:
        primitive["targets"] = gltf_targets
        mesh["weights"] = [0.0] * len(gltf_targets)
        mesh["extras"] = {"targetNames": list(targets)}

    binary = builder.binary()
    doc.update({
        "asset": {"version": "2.0", "generator": "workbench.affect.gltf"},
        "scene": 0,
        "scenes": [{"nodes": [0]}],
        "nodes": [{"name": name, "mesh": 0}],
        "meshes": [mesh],
        "materials": [material],
        "accessors": builder.accessors,
        "bufferViews": builder.views,
        "buffers": [{"byteLength": len(binary)}],
    })
    json_bytes = json.dumps(doc, separators=(",", ":")).encode("utf-8")
    json_bytes += b" " * (-len(json_bytes) % 4)                    # JSON chunk: pad with spaces
    total = 12 + 8 + len(json_bytes) + 8 + len(binary)
    return b"".join([
        struct.pack("<III", _GLB_MAGIC, 2, total),
        struct.pack("<II", len(json_bytes), _CHUNK_JSON), json_bytes,
        struct.pack("<II", len(binary), _CHUNK_BIN), binary,
    ])


def read_glb(path) -> dict:
    """Read a GLB file written by :func:`write_glb` (or any simple one) back into numpy.

    Parameters
    ----------
    path : str or Path

    Returns
    -------
    dict
        As for :func:`parse_glb`.
    """
    return parse_glb(Path(path).read_bytes())


def read_avatar(path) -> dict:
    """The states of an ``avatar.glb`` (``pipelines/animate.py``) ready for ``workbench.render``.

    Returns a dict: ``frames`` name -> (n, 3) float64 millimetres in glTF's axes (the face's
    template axes: y up, z toward the viewer), ``"neutral"`` first, then each morph target at
    weight 1; ``faces`` (m, 3); ``uvs`` (n, 2) with v down from the image top (the renderer's
    convention); ``texture_rgb`` (h, w, 3) uint8 or None.
    """
    import cv2

    g = read_glb(path)
    frames = {"neutral": 1000.0 * g["vertices"]}
    frames.update({k: 1000.0 * v for k, v in g["morph_targets"].items()})
    tex = None
    if g["texture_png"] is not None:
        bgr = cv2.imdecode(np.frombuffer(g["texture_png"], np.uint8), cv2.IMREAD_COLOR)
        if bgr is None:
            raise ValueError(f"{path}: the embedded texture does not decode")
        tex = np.ascontiguousarray(bgr[:, :, ::-1])
    return {"frames": frames, "faces": g["faces"], "uvs": g["uvs"], "texture_rgb": tex}


def parse_glb(data: bytes) -> dict:
    """Parse GLB bytes: chunks, then the first primitive's accessors, into numpy.

    A minimal reader independent of the writer's code paths (it follows only the file's
    JSON), meant for round-trip tests. It handles dense and byte-strided accessors and the
    single embedded buffer; sparse accessors and external URIs are not supported.

    Parameters
    ----------
    data : bytes
        A complete GLB file.

    Returns
    -------
    dict with keys
        ``vertices`` (n, 3) float64, metres in the glTF frame (as stored);
        ``faces`` (m, 3) int64;
        ``normals`` (n, 3) float64 or None;
        ``uvs`` (n, 2) float64 or None, glTF convention (origin top-left, v down);
        ``morph_target_names`` list of str (``mesh.extras.targetNames``, else ``target_<k>``);
        ``morph_targets`` dict name -> (n, 3) float64 absolute positions (base + delta);
        ``morph_normal_deltas`` dict name -> (n, 3) float64 (only targets that have them);
        ``morph_shading`` dict name -> (n,) float64 brightness deltas (``COLOR_0``'s red channel;
        only targets that have them);
        ``weights`` list of float;
        ``texture_png`` bytes or None (the base-colour image);
        ``json`` dict (the parsed JSON chunk).

    Raises
    ------
    ValueError
        If ``data`` is not a GLB 2.0 file or its JSON points outside the buffer.
    """
    if len(data) < 20:
        raise ValueError(f"data must be a GLB file of at least 20 bytes; got {len(data)}")
    magic, version, length = struct.unpack_from("<III", data, 0)
    if magic != _GLB_MAGIC or version != 2:
        raise ValueError(f"data must start with a GLB 2.0 header; got magic {magic:#x}, "
                         f"version {version}")
    if length != len(data):
        raise ValueError(f"data length must match the GLB header ({length} bytes); got {len(data)}")
    chunks, offset = {}, 12
    while offset < length:
        chunk_len, chunk_type = struct.unpack_from("<II", data, offset)
        chunks.setdefault(chunk_type, data[offset + 8: offset + 8 + chunk_len])
        offset += 8 + chunk_len
    if _CHUNK_JSON not in chunks:
        raise ValueError("data must contain a JSON chunk; got none")
    doc = json.loads(chunks[_CHUNK_JSON].decode("utf-8"))
    binary = chunks.get(_CHUNK_BIN, b"")

    def view_bytes(index: int) -> bytes:
        view = doc["bufferViews"][index]
        start = view.get("byteOffset", 0)
        end = start + view["byteLength"]
        if end > len(binary):
            raise ValueError(f"bufferViews[{index}] must end inside the BIN chunk "
                             f"({len(binary)} bytes); got end {end}")
        return binary[start:end]

    def accessor(index: int) -> np.ndarray:
        acc = doc["accessors"][index]
        dtype = np.dtype(_DTYPES[acc["componentType"]]).newbyteorder("<")
        comps = _COMPONENTS[acc["type"]]
        count = acc["count"]
        view = doc["bufferViews"][acc["bufferView"]]
        raw = view_bytes(acc["bufferView"])
        stride = view.get("byteStride", dtype.itemsize * comps)
        start = acc.get("byteOffset", 0)
        rows = [np.frombuffer(raw, dtype=dtype, count=comps, offset=start + i * stride)
                for i in range(count)] if stride != dtype.itemsize * comps else None
        if rows is None:
            out = np.frombuffer(raw, dtype=dtype, count=count * comps, offset=start)
        else:
            out = np.concatenate(rows) if rows else np.zeros(0, dtype)
        return out.reshape(count, comps) if comps > 1 else out

    mesh = doc["meshes"][0]
    prim = mesh["primitives"][0]
    attrs = prim["attributes"]
    vertices = accessor(attrs["POSITION"]).astype(np.float64)
    if "indices" in prim:
        faces = accessor(prim["indices"]).astype(np.int64).reshape(-1, 3)
    else:
        faces = np.arange(len(vertices), dtype=np.int64).reshape(-1, 3)
    normals = accessor(attrs["NORMAL"]).astype(np.float64) if "NORMAL" in attrs else None
    uvs = accessor(attrs["TEXCOORD_0"]).astype(np.float64) if "TEXCOORD_0" in attrs else None
    targets = prim.get("targets", [])
    names = list(mesh.get("extras", {}).get("targetNames", []))
    if len(names) != len(targets):
        names = [f"target_{k}" for k in range(len(targets))]
    morph, morph_normals, morph_shading = {}, {}, {}
    for tname, target in zip(names, targets):
        morph[tname] = vertices + accessor(target["POSITION"]).astype(np.float64)
        if "NORMAL" in target:
            morph_normals[tname] = accessor(target["NORMAL"]).astype(np.float64)
        if "COLOR_0" in target:
            morph_shading[tname] = accessor(target["COLOR_0"]).astype(np.float64)[:, 0]
    texture_png = None
    pbr = doc.get("materials", [{}])[prim["material"]].get("pbrMetallicRoughness", {}) \
        if "material" in prim else {}
    if "baseColorTexture" in pbr:
        image = doc["images"][doc["textures"][pbr["baseColorTexture"]["index"]]["source"]]
        texture_png = view_bytes(image["bufferView"])
    return {"vertices": vertices, "faces": faces, "normals": normals, "uvs": uvs,
            "morph_target_names": names, "morph_targets": morph,
            "morph_normal_deltas": morph_normals, "morph_shading": morph_shading,
            "weights": list(mesh.get("weights", [])),
            "texture_png": texture_png, "json": doc}


class _Builder:
    """Accumulates 4-byte-aligned buffer views and accessors of one BIN buffer."""

    def __init__(self):
        self.parts: list[bytes] = []
        self.offset = 0
        self.views: list[dict] = []
        self.accessors: list[dict] = []

    def view(self, payload: bytes, target: int | None) -> int:
        view = {"buffer": 0, "byteOffset": self.offset, "byteLength": len(payload)}
        if target is not None:
            view["target"] = target
        self.views.append(view)
        padded = payload + b"\x00" * (-len(payload) % 4)            # next view 4-byte aligned
        self.parts.append(padded)
        self.offset += len(padded)
        return len(self.views) - 1

    def accessor(self, array: np.ndarray, kind: str, target: int | None,
                 min_max: bool) -> int:
        component = {np.float32: _FLOAT, np.uint16: _UINT16, np.uint32: _UINT32}[array.dtype.type]
        array = np.ascontiguousarray(array, dtype=array.dtype.newbyteorder("<"))
        acc = {"bufferView": self.view(array.tobytes(), target), "componentType": component,
               "count": int(len(array)), "type": kind}
        if min_max:
            flat = array.reshape(len(array), -1)
            cast = float if component == _FLOAT else int
            # float32 -> Python float is exact, so the JSON bounds equal the stored values.
            acc["min"] = [cast(x) for x in flat.min(axis=0)]
            acc["max"] = [cast(x) for x in flat.max(axis=0)]
        self.accessors.append(acc)
        return len(self.accessors) - 1

    def binary(self) -> bytes:
        return b"".join(self.parts)


def _unit(vectors: np.ndarray) -> np.ndarray:
    """Rows scaled to unit length; zero rows become +Z (glTF needs unit normals)."""
    length = np.linalg.norm(vectors, axis=1, keepdims=True)        # (n, 1)
    out = np.where(length > 1e-12, vectors / np.maximum(length, 1e-300), [0.0, 0.0, 1.0])
    return out


def _encode_png(texture_rgb: np.ndarray) -> bytes:
    import cv2

    ok, buf = cv2.imencode(".png", np.ascontiguousarray(texture_rgb[:, :, ::-1]))
    if not ok:
        raise ValueError(f"texture_rgb could not be encoded as PNG; got shape {texture_rgb.shape}")
    return buf.tobytes()


def validate_glb(glb, script) -> dict:
    """Run the Khronos glTF validator ``script`` (``tools/validate_gltf.sh`` of a checkout) on
    ``glb``: {ran, exit_code, summary, errors_zero}, or {ran: False, reason} without node."""
    import shutil
    import subprocess
    from pathlib import Path

    glb = Path(glb)
    if not shutil.which("node"):
        return {"ran": False, "reason": "node not found"}
    try:
        # run beside the file so that the summary names it, not this machine's path to it
        p = subprocess.run([str(script), glb.name], capture_output=True, text=True, timeout=300, cwd=glb.parent)
    except (OSError, subprocess.TimeoutExpired) as exc:
        return {"ran": False, "reason": str(exc)}
    first = (p.stdout.strip().splitlines() or [""])[0]
    return {"ran": True, "exit_code": p.returncode, "summary": first, "errors_zero": p.returncode == 0}

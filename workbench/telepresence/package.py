"""The avatar package: the fitted neutral face and its texture, sent once (paper §1).

Avatar package (version 1; little-endian)
-----------------------------------------
======  ==========================================================================
bytes   field
======  ==========================================================================
4       magic ``b"WBAV"``
1       format version (1)
1 + L   template id: length, ASCII (``"full"``)
4       template version (u32), 4: emotion rule version (u32)
2       vertex count n (u16)
4       vertex step q (float32, mm), 4: scale s (float32)
1       Exp-Golomb order k of the vertex residuals
4 + V   vertex residuals: length, then ``3 n`` zigzag Exp-Golomb-k codes of
        ``round((u - s T) / q)`` (``T`` the template vertices), vertex-major
1       texture format (1 = JPEG, 2 = WebP); 2 + 2 width, height; 4 + X length, bytes
4       CRC-32 of every byte before it
======  ==========================================================================

Decoding gives ``s T + q r``: within ``q / 2`` per coordinate of the fitted face.
"""
from __future__ import annotations

import struct
import zlib
from dataclasses import dataclass, field

import numpy as np

from workbench import _checks

from workbench.telepresence.bits import FORMAT_VERSION, BitReader, BitWriter, CodecError, ue_bits
from workbench.telepresence.receiver import ReceiverModel

AVATAR_MAGIC = b"WBAV"
TEXTURE_FORMATS = {"jpeg": 1, "webp": 2}
_TEXTURE_EXT = {"jpeg": ".jpg", "webp": ".webp"}


@dataclass(frozen=True)
class AvatarConfig:
    """Settings of :func:`encode_avatar`.

    vertex_step_mm   : quantization step of the face vertices (0.05: max error 0.043 mm, well
                       inside the 0.2 mm budget that the emotions and pose share)
    texture_format   : "webp" (about half of JPEG's bytes at the same quality here) or "jpeg"
    texture_quality  : encoder quality 1-100 (70: the sample's freckles and lips stay sharp)
    texture_size_px  : the texture is resized to this square size (512: 4 texels per pixel of a
                       ~250 px face render)
    """

    vertex_step_mm: float = 0.05
    texture_format: str = "webp"
    texture_quality: int = 70
    texture_size_px: int = 512

    def __post_init__(self):
        if not (0 < self.vertex_step_mm <= 10):
            raise ValueError(f"vertex_step_mm must be in (0, 10]; got {self.vertex_step_mm}")
        _checks.check_choice(self.texture_format, "texture_format", TEXTURE_FORMATS)
        if not (1 <= int(self.texture_quality) <= 100):
            raise ValueError(f"texture_quality must be in [1, 100]; got {self.texture_quality}")
        if not (16 <= int(self.texture_size_px) <= 4096):
            raise ValueError(f"texture_size_px must be in [16, 4096]; got {self.texture_size_px}")


@dataclass(frozen=True, eq=False)
class Avatar:
    """A decoded avatar package.

    vertices_mm  : (n, 3) float64, face frame, mm (within step / 2 per coordinate of the source)
    texture_rgb  : (h, w, 3) uint8
    """

    template_id: str
    template_version: int
    rule_version: int
    vertex_step_mm: float
    scale: float
    vertices_mm: np.ndarray
    texture_format: str
    texture_bytes: bytes
    texture_rgb: np.ndarray
    sections: dict = field(default_factory=dict)   # name -> bytes of each part of the package

    def __post_init__(self):
        _checks.set_readonly(self, "vertices_mm", (-1, 3))
        _checks.set_readonly(self, "texture_rgb", (-1, -1, 3), np.uint8)


def encode_texture(texture_rgb, config: AvatarConfig) -> bytes:
    """The texture resized to ``config.texture_size_px`` and compressed (JPEG or WebP)."""
    import cv2

    tex = _checks.as_array(texture_rgb, "texture_rgb", (-1, -1, 3), np.uint8)
    s = int(config.texture_size_px)
    interp = cv2.INTER_AREA if s < max(tex.shape[:2]) else cv2.INTER_CUBIC
    small = cv2.resize(np.ascontiguousarray(tex[:, :, ::-1]), (s, s), interpolation=interp)
    flag = cv2.IMWRITE_WEBP_QUALITY if config.texture_format == "webp" else cv2.IMWRITE_JPEG_QUALITY
    ok, buf = cv2.imencode(_TEXTURE_EXT[config.texture_format], small, [flag, int(config.texture_quality)])
    if not ok:
        raise RuntimeError(f"OpenCV could not encode a {config.texture_format} texture")
    return buf.tobytes()


def _decode_texture(data: bytes, fmt: str, w: int, h: int) -> np.ndarray:
    import cv2

    img = cv2.imdecode(np.frombuffer(data, np.uint8), cv2.IMREAD_COLOR)
    if img is None:
        raise CodecError(f"avatar package: the {fmt} texture ({len(data)} bytes) does not decode")
    if img.shape[:2] != (h, w):
        raise CodecError(f"avatar package: texture is {img.shape[1]}x{img.shape[0]}, header says {w}x{h}")
    return np.ascontiguousarray(img[:, :, ::-1])


def _best_k(values: np.ndarray) -> int:
    z = np.where(values >= 0, 2 * values, -2 * values - 1)
    costs = [int(sum(ue_bits(int(u), k) for u in z)) for k in range(12)]
    return int(np.argmin(costs))


def encode_avatar(vertices_face_mm, texture_rgb, model: ReceiverModel, config: AvatarConfig = AvatarConfig()) -> bytes:
    """The avatar package (module docstring) of a fitted face.

    Parameters
    ----------
    vertices_face_mm : (n, 3) float, the fitted neutral face in the face frame, mm
        (``R^T (x_cam - t)``), template vertex order
    texture_rgb : (h, w, 3) uint8, in the template's UV layout
    model : ReceiverModel
    config : AvatarConfig
    """
    v = _checks.as_array(vertices_face_mm, "vertices_face_mm", (model.n_vertices, 3))
    T = model.template_mm
    scale = np.float32(np.sum(v * T) / np.sum(T * T))       # least-squares size of the template
    q = np.float32(config.vertex_step_mm)
    r = np.rint((v - float(scale) * T) / float(q)).astype(np.int64).ravel()   # (3n,) vertex-major
    k = _best_k(r)
    bw = BitWriter()
    for x in r:
        bw.write_se(int(x), k)
    vbytes = bw.getvalue()
    tex = encode_texture(texture_rgb, config)
    s = int(config.texture_size_px)
    tid = model.template_id.encode("ascii")
    head = (AVATAR_MAGIC + struct.pack("<BB", FORMAT_VERSION, len(tid)) + tid
            + struct.pack("<IIHffB", model.template_version, model.rule_version, model.n_vertices, q, scale, k))
    body = (head + struct.pack("<I", len(vbytes)) + vbytes
            + struct.pack("<BHHI", TEXTURE_FORMATS[config.texture_format], s, s, len(tex)) + tex)
    return body + struct.pack("<I", zlib.crc32(body) & 0xFFFFFFFF)


class _Cursor:
    def __init__(self, data: bytes, what: str):
        self.data, self.pos, self.what = data, 0, what

    def take(self, n: int, field_name: str) -> bytes:
        if self.pos + n > len(self.data):
            raise CodecError(f"{self.what}: truncated at {field_name} (needs {self.pos + n} bytes, "
                             f"got {len(self.data)})")
        b = self.data[self.pos:self.pos + n]
        self.pos += n
        return b

    def unpack(self, fmt: str, field_name: str):
        return struct.unpack(fmt, self.take(struct.calcsize(fmt), field_name))


def decode_avatar(data: bytes, model: ReceiverModel) -> Avatar:
    """Parse and check an avatar package; :class:`CodecError` names the first defect."""
    data = bytes(data)
    what = "avatar package"
    if len(data) < 8 or data[:4] != AVATAR_MAGIC:
        raise CodecError(f"{what}: does not start with {AVATAR_MAGIC!r} (got {data[:4]!r}, {len(data)} bytes)")
    crc_stored = struct.unpack("<I", data[-4:])[0]
    c = _Cursor(data[:-4], what)
    c.take(4, "magic")
    version, tid_len = c.unpack("<BB", "version")
    if version != FORMAT_VERSION:
        raise CodecError(f"{what}: format version {version}, this receiver reads {FORMAT_VERSION}")
    tid = c.take(tid_len, "template id").decode("ascii", "replace")
    tver, rver, n, q, scale, k = c.unpack("<IIHffB", "header")
    (vlen,) = c.unpack("<I", "vertex section length")
    vbytes = c.take(vlen, "vertex residuals")
    fmt_code, w, h, tlen = c.unpack("<BHHI", "texture header")
    tex = c.take(tlen, "texture")
    if c.pos != len(c.data):
        raise CodecError(f"{what}: {len(c.data) - c.pos} unexpected bytes before the checksum")
    crc = zlib.crc32(data[:-4]) & 0xFFFFFFFF
    if crc != crc_stored:
        raise CodecError(f"{what}: checksum mismatch (CRC-32 {crc:08x}, stored {crc_stored:08x}): corrupt")
    if tid != model.template_id or tver != model.template_version:
        raise CodecError(f"{what}: made for template {tid!r} version {tver:08x}; this receiver has "
                         f"{model.template_id!r} version {model.template_version:08x}")
    if rver != model.rule_version:
        raise CodecError(f"{what}: emotion rule version {rver:08x}; this receiver has {model.rule_version:08x}")
    if n != model.n_vertices:
        raise CodecError(f"{what}: {n} vertices, template has {model.n_vertices}")
    fmts = {v: k_ for k_, v in TEXTURE_FORMATS.items()}
    if fmt_code not in fmts:
        raise CodecError(f"{what}: unknown texture format code {fmt_code}")
    br = BitReader(vbytes, f"{what} vertex residuals")
    r = np.array([br.read_se(k) for _ in range(3 * n)], np.int64).reshape(n, 3)
    verts = float(scale) * model.template_mm + float(q) * r
    rgb = _decode_texture(tex, fmts[fmt_code], w, h)
    sections = {"header": len(data) - 4 - vlen - 4 - tlen - 9, "vertices": vlen + 4, "texture": tlen + 9,
                "checksum": 4}
    return Avatar(tid, tver, rver, float(q), float(scale), verts, fmts[fmt_code], tex, rgb, sections)


"""Low-bandwidth telepresence: the avatar sent once, emotion codes after (paper §1).

The paper's use case: a driver's face is modelled once and the avatar ("185 points and one
texture") is sent to a remote observer once; afterwards only the emotion travels, at one of three
display levels: a two-bit emoticon, the animated avatar, or raw video. This module is the codec
and the receiver; ``pipelines/telepresence.py`` measures the three levels and serves a viewer
(the live server is :mod:`workbench.telepresence.server`).

Shared knowledge
----------------
Sender and receiver both hold the template (connectivity, UVs, regions; ``meshes/``) and the
emotion library (``meshes/emotions.json``): the receiver's app ships them, as it ships three.js.
:func:`receiver_model` derives from them what a receiver needs, identified by two CRC-32
"versions" that every avatar package names, so a receiver with other tables rejects the package
instead of showing a wrong face:

* the *template version*: CRC-32 of the faces, UVs and region labels;
* the *emotion rule version*: CRC-32 of the tables of the rule below.

The emotion rule is the paper's percentage transfer (``workbench.affect.library.percentage_transfer``)
made linear: with ``u`` the decoded neutral face (face frame, below), ``E(u)`` its per-vertex
local dimensions (region bounding-box extents blended by the smoothed region memberships ``W``,
``affect.local_dimensions``) and ``P_e = d_e / E(template)`` the template's emotion displacement
as a fraction of the template's own dimensions, emotion weights ``w`` give

    u(w) = u + sum_e w_e P_e * E(u)            (per vertex and axis)

which equals ``affect.blend`` of ``affect.emotion_frames(..., "percentage")`` (mapped to the face
frame) exactly. So the package carries no emotion fields at all: ``W`` and ``P_e`` are tables of
the template and the library.

The displayed avatar
--------------------
What the viewer shows is ``workbench.affect.avatar``'s display of ``u(w)`` (:func:`animate_display`):
the template without its mouth and eye openings, subdivided (a fixed sparse map of the 468
vertices), the lips closed at neutral, a mouth interior that follows the jaw, eyeballs, and the
emotions' folds blended by the same weights. Its tables (:func:`viewer_assets` ``display``) are the
template's, so it adds nothing to the package; ``telepresence.js`` derives the same vertices.

Face frame
----------
The template's axes (x = subject's left, y up, z toward the viewer) at the fitted face's true
size, origin at the template origin (about the centre of the head): ``u = R^T (x_cam - t)`` with
``camera_from_template = (R, t, s)``. Head pose (yaw about y, pitch about x, roll about z,
degrees) turns the face about that origin: ``R_pose = R_y(yaw) R_x(pitch) R_z(roll)`` (three.js
Euler order ``"YXZ"``).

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

Emotion stream (version 1)
--------------------------
A header (magic ``b"WBES"``, fps, keyframe interval, weight bits, pose step, predictor, channel
count, CRC-32), then one packet per frame (one WebSocket message; in a file each is prefixed by
its length byte). Channels: the six emotion weights (:data:`EMOTIONS`; neutral is what is left)
quantized to ``weight_bits`` on [0, 1], then, if the header says so, yaw/pitch/roll quantized to
``pose_step_deg``. A packet is

* byte 0: bit 7 = keyframe, bits 0-6 = frame number mod 128;
* keyframe payload: each weight in ``weight_bits`` fixed bits, each pose value signed
  Exp-Golomb-4; delta payload: empty if no channel changed from its prediction, else each
  channel's prediction residual signed Exp-Golomb-0. The prediction is the previous frame
  (``predictor = 1``) or the linear extrapolation ``2 x[t-1] - x[t-2]`` once two frames since the
  keyframe are known (``predictor = 2``); bits are padded with zeros to a byte;
* last byte: CRC-8 (polynomial 0x07) of the bytes before it.

A receiver that starts, reconnects, misses a frame number or gets a packet that fails its CRC
shows nothing new until the next keyframe (:class:`StreamDecoder`): late joiners start there and
a lost or corrupt frame costs at most one keyframe interval.
"""
from __future__ import annotations

import base64
import json
import logging
import math
import struct
import zlib
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from workbench.geometry import vertex_adjacency, vertex_normals

from workbench import _checks

log = logging.getLogger("workbench")

FORMAT_VERSION = 1
AVATAR_MAGIC = b"WBAV"
STREAM_MAGIC = b"WBES"
EMOTIONS = ("happy", "sad", "fear", "disgust", "anger", "surprise")   # stream channel order
POSE_CHANNELS = ("yaw_deg", "pitch_deg", "roll_deg")
TEXTURE_FORMATS = {"jpeg": 1, "webp": 2}
_TEXTURE_EXT = {"jpeg": ".jpg", "webp": ".webp"}
_TEXTURE_MIME = {"jpeg": "image/jpeg", "webp": "image/webp"}
EMOTION_RULE = "percentage"           # the only rule of version 1 (module docstring)
_SMOOTH_ROUNDS = 3                    # as affect.local_dimensions
_SEQ_MOD = 128
_POSE_K = 4                           # Exp-Golomb order of keyframe pose values
WEB_DIR = Path(__file__).resolve().parent / "web"

# Emoticon level: 2 bits name one of four faces (paper §1's emoticon display)
EMOTICONS = ("neutral", "positive", "negative", "surprised")
_EMOTICON_OF = {"happy": 1, "sad": 2, "fear": 2, "disgust": 2, "anger": 2, "surprise": 3}
_EMOTICON_MIN_WEIGHT = 0.5            # below this the face counts as neutral


class CodecError(ValueError):
    """A package, stream header or packet that is malformed, truncated or fails its checksum."""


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


@dataclass(frozen=True)
class StreamConfig:
    """Settings of the emotion stream (written into its header).

    fps                : frames per second (25: PAL video's rate, the video level uses it too)
    keyframe_interval  : frames between keyframes (25: a late joiner waits at most 1 s)
    weight_bits        : bits per emotion weight on [0, 1] (8: 1/255 steps, <= 0.021 mm of the
                         largest emotion field, 10.7 mm)
    pose               : send head pose (yaw, pitch, roll)
    pose_step_deg      : pose quantization (0.05 deg: <= 0.05 mm at 120 mm from the pivot)
    predictor          : 1 = previous frame, 2 = linear extrapolation (fewer bits on ramps)
    """

    fps: int = 25
    keyframe_interval: int = 25
    weight_bits: int = 8
    pose: bool = True
    pose_step_deg: float = 0.05
    predictor: int = 2

    def __post_init__(self):
        if not (1 <= int(self.fps) <= 120):
            raise ValueError(f"fps must be in [1, 120]; got {self.fps}")
        if not (1 <= int(self.keyframe_interval) <= 65535):
            raise ValueError(f"keyframe_interval must be in [1, 65535]; got {self.keyframe_interval}")
        if not (2 <= int(self.weight_bits) <= 16):
            raise ValueError(f"weight_bits must be in [2, 16]; got {self.weight_bits}")
        if not (0 < self.pose_step_deg <= 10):
            raise ValueError(f"pose_step_deg must be in (0, 10]; got {self.pose_step_deg}")
        if self.predictor not in (1, 2):
            raise ValueError(f"predictor must be 1 or 2; got {self.predictor}")
        # the header carries the step as float32: both ends use that value
        object.__setattr__(self, "pose_step_deg", float(np.float32(self.pose_step_deg)))

    @property
    def n_channels(self) -> int:
        return len(EMOTIONS) + (len(POSE_CHANNELS) if self.pose else 0)


# ----------------------------------------------------------------------------- bits


def _crc8(data: bytes) -> int:
    """CRC-8, polynomial x^8 + x^2 + x + 1 (0x07), initial value 0.

    Examples
    --------
    >>> hex(_crc8(b"123456789"))
    '0xf4'
    """
    crc = 0
    for b in data:
        crc = _CRC8_TABLE[crc ^ b]
    return crc


def _crc8_table():
    t = []
    for i in range(256):
        c = i
        for _ in range(8):
            c = ((c << 1) ^ 0x07) & 0xFF if c & 0x80 else (c << 1) & 0xFF
        t.append(c)
    return t


_CRC8_TABLE = _crc8_table()


def _zigzag(v: int) -> int:
    return 2 * v if v >= 0 else -2 * v - 1


def _unzigzag(u: int) -> int:
    return u >> 1 if u % 2 == 0 else -((u + 1) >> 1)


def _ue_bits(u: int, k: int) -> int:
    """Length of the order-k Exp-Golomb code of u >= 0."""
    return 2 * ((u + (1 << k)).bit_length() - 1) - k + 1


class _BitWriter:
    def __init__(self):
        self._bits: list[str] = []

    def write(self, value: int, n: int) -> None:
        if n:
            self._bits.append(format(value, f"0{n}b"))

    def write_ue(self, u: int, k: int) -> None:
        """Order-k Exp-Golomb: (len - 1 - k) zeros, then u + 2^k in binary."""
        x = u + (1 << k)
        n = x.bit_length()
        self._bits.append("0" * (n - 1 - k) + format(x, "b"))

    def write_se(self, v: int, k: int) -> None:
        self.write_ue(_zigzag(v), k)

    def getvalue(self) -> bytes:
        s = "".join(self._bits)
        s += "0" * (-len(s) % 8)
        return int(s, 2).to_bytes(len(s) // 8, "big") if s else b""


class _BitReader:
    def __init__(self, data: bytes, what: str):
        self._s = "".join(format(b, "08b") for b in data)
        self._pos = 0
        self._what = what

    def read(self, n: int) -> int:
        if self._pos + n > len(self._s):
            raise CodecError(f"{self._what}: truncated (needs more than {len(self._s)} bits)")
        v = int(self._s[self._pos:self._pos + n], 2) if n else 0
        self._pos += n
        return v

    def read_ue(self, k: int) -> int:
        z = 0
        while True:
            if self._pos >= len(self._s):
                raise CodecError(f"{self._what}: truncated Exp-Golomb code at bit {self._pos}")
            if self._s[self._pos] == "1":
                break
            z += 1
            self._pos += 1
            if z > 40:
                raise CodecError(f"{self._what}: corrupt Exp-Golomb code (over 40 leading zeros)")
        return self.read(z + k + 1) - (1 << k)

    def read_se(self, k: int) -> int:
        return _unzigzag(self.read_ue(k))


# ----------------------------------------------------------------------------- what the receiver knows


@dataclass(frozen=True, eq=False)
class ReceiverModel:
    """The template and emotion-rule tables both ends hold (module docstring).

    faces        : (m, 3) int64, template connectivity
    uvs          : (n, 2) float64, u right, v down from the top row
    labels       : (n,) int64, region of each vertex
    template_mm  : (n, 3) float64, template vertices (template frame, mm)
    memberships  : (n, 13) float64, smoothed region memberships W (rows sum to 1)
    ratios       : (6, n, 3) float64, P_e = d_e / E(template) per emotion of :data:`EMOTIONS`
    display      : ``workbench.affect.avatar.DisplayModel`` of the template (None for "paper"): the
                   displayed avatar (subdivision, mouth interior, eyes, folds), derived from the
                   template at the receiver, so it costs no bandwidth
    display_folds: (6, q, 3) float64, each emotion's fold displacement per unit size (template frame)
    """

    template_id: str
    template_version: int
    rule_version: int
    faces: np.ndarray
    uvs: np.ndarray
    labels: np.ndarray
    template_mm: np.ndarray
    memberships: np.ndarray
    ratios: np.ndarray
    display: object = None
    display_folds: np.ndarray | None = None

    def __post_init__(self):
        n = len(self.template_mm)
        _checks.set_readonly(self, "template_mm", (-1, 3))
        _checks.set_readonly(self, "faces", (-1, 3), np.int64)
        _checks.set_readonly(self, "uvs", (n, 2))
        _checks.set_readonly(self, "labels", (n,), np.int64)
        _checks.set_readonly(self, "memberships", (n, -1))
        _checks.set_readonly(self, "ratios", (len(EMOTIONS), n, 3))

    @property
    def n_vertices(self) -> int:
        return len(self.template_mm)

    def local_dimensions(self, vertices_mm) -> np.ndarray:
        """(n, 3) ``E(u) = W @ region extents(u)``, as ``affect.local_dimensions``."""
        v = _checks.as_array(vertices_mm, "vertices_mm", (self.n_vertices, 3))
        n_regions = self.memberships.shape[1]
        E = np.ones((n_regions, 3))
        for r in range(n_regions):
            m = self.labels == r
            if m.any():
                E[r] = np.maximum(v[m].max(0) - v[m].min(0), 1e-6)
        return self.memberships @ E

    def expression_offsets(self, neutral_mm, weights) -> np.ndarray:
        """(n, 3) mm: ``sum_e w_e P_e * E(neutral)`` for weights (6,) of :data:`EMOTIONS`."""
        w = _checks.as_array(weights, "weights", (len(EMOTIONS),))
        return np.einsum("e,eij->ij", w, self.ratios) * self.local_dimensions(neutral_mm)


def _memberships(faces: np.ndarray, labels: np.ndarray, n: int, n_regions: int) -> np.ndarray:
    """As ``affect.local_dimensions``' W: one-hot regions, three rounds of one-ring averaging
    (the test checks that both give the same dimensions)."""
    W = np.zeros((n, n_regions))
    W[np.arange(n), labels] = 1.0
    A = vertex_adjacency(n, faces)                                     # (n, n)
    deg = np.asarray(A.sum(1)).ravel()
    for _ in range(_SMOOTH_ROUNDS):
        W = 0.5 * W + 0.5 * (A @ W) / np.maximum(deg, 1)[:, None]
    return W / W.sum(1, keepdims=True)


def _crc32_arrays(*arrays) -> int:
    crc = 0
    for a in arrays:
        crc = zlib.crc32(np.ascontiguousarray(a).tobytes(), crc)
    return crc & 0xFFFFFFFF


def receiver_model(template, library) -> ReceiverModel:
    """The receiver's tables for ``template`` and the emotion ``library`` on it.

    Examples
    --------
    >>> from workbench.template import load_template
    >>> from workbench.affect.library import load_library
    >>> m = receiver_model(load_template("full"), load_library("full"))
    >>> m.ratios.shape, round(float(m.memberships.sum(1).max()), 9)
    ((6, 468, 3), 1.0)
    """
    from workbench.affect import library as affect
    from workbench.template import REGION_NAMES

    if library.n_vertices != template.n_vertices:
        raise ValueError(f"library has {library.n_vertices} vertices but the {template.variant!r} template "
                         f"has {template.n_vertices}")
    missing = [e for e in EMOTIONS if e not in library.emotions]
    if missing:
        raise ValueError(f"library lacks the emotions {missing}; has {sorted(library.emotions)}")
    t_mm = np.asarray(template.vertices_mm, float)
    E_src = affect.local_dimensions(t_mm, template.faces, template.labels)
    ratios = np.stack([library.displacement_mm(e) / E_src for e in EMOTIONS])
    W = _memberships(np.asarray(template.faces), np.asarray(template.labels), template.n_vertices,
                     len(REGION_NAMES))
    # versions cover exactly what the receiver uses, at the precision it is shipped (float32)
    tver = _crc32_arrays(np.asarray(template.faces, "<i4"), np.asarray(template.uvs, "<f4"),
                         np.asarray(template.labels, "<i4"), t_mm.astype("<f4"))
    rver = _crc32_arrays(W.astype("<f4"), ratios.astype("<f4"))
    display = folds = None
    if template.variant == "full":
        from workbench.affect import avatar

        display = avatar.display_model("full")
        folds = np.stack([display.folds_for(library.emotions[e]) for e in EMOTIONS])
    return ReceiverModel(template.variant, tver, rver, template.faces, template.uvs, template.labels, t_mm, W, ratios,
                         display, folds)


def pose_matrix(yaw_deg: float, pitch_deg: float, roll_deg: float) -> np.ndarray:
    """(3, 3) ``R_y(yaw) R_x(pitch) R_z(roll)`` in the face frame (three.js Euler "YXZ").

    Examples
    --------
    >>> np.round(pose_matrix(90, 0, 0) @ [0, 0, 1.0], 6).tolist()
    [1.0, 0.0, 0.0]
    """
    y, p, r = np.radians([yaw_deg, pitch_deg, roll_deg])
    Ry = np.array([[math.cos(y), 0, math.sin(y)], [0, 1, 0], [-math.sin(y), 0, math.cos(y)]])
    Rx = np.array([[1, 0, 0], [0, math.cos(p), -math.sin(p)], [0, math.sin(p), math.cos(p)]])
    Rz = np.array([[math.cos(r), -math.sin(r), 0], [math.sin(r), math.cos(r), 0], [0, 0, 1]])
    return Ry @ Rx @ Rz


def animate(model: ReceiverModel, neutral_mm, weights, pose_deg=None) -> np.ndarray:
    """(n, 3) face-frame vertices of one frame: emotion rule, then head pose about the origin."""
    v = np.asarray(neutral_mm, float) + model.expression_offsets(neutral_mm, weights)
    if pose_deg is not None:
        v = v @ pose_matrix(*np.asarray(pose_deg, float)).T
    return v


def animate_display(model: ReceiverModel, neutral_mm, weights, pose_deg=None, state=None) -> np.ndarray:
    """(N, 3) face-frame vertices of the *displayed* avatar of one frame (``affect.avatar``): the
    emotion rule on the 468 vertices, the display derived from them (lips closed at neutral, mouth
    interior following the jaw, eyes), the emotions' folds blended by the same weights, then head
    pose. ``state``: ``model.display.neutral(neutral_mm)`` to reuse across frames."""
    if model.display is None:
        raise ValueError(f"the {model.template_id!r} template has no displayed avatar (only 'full' has)")
    w = _checks.as_array(weights, "weights", (len(EMOTIONS),))
    st = state if state is not None else model.display.neutral(neutral_mm)
    base = animate(model, neutral_mm, w)
    v = st.frame(base, np.einsum("e,eqj->qj", w, model.display_folds))
    if pose_deg is not None:
        v = v @ pose_matrix(*np.asarray(pose_deg, float)).T
    return v


# ----------------------------------------------------------------------------- avatar package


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
    costs = [int(sum(_ue_bits(int(u), k) for u in z)) for k in range(12)]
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
    bw = _BitWriter()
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
    br = _BitReader(vbytes, f"{what} vertex residuals")
    r = np.array([br.read_se(k) for _ in range(3 * n)], np.int64).reshape(n, 3)
    verts = float(scale) * model.template_mm + float(q) * r
    rgb = _decode_texture(tex, fmts[fmt_code], w, h)
    sections = {"header": len(data) - 4 - vlen - 4 - tlen - 9, "vertices": vlen + 4, "texture": tlen + 9,
                "checksum": 4}
    return Avatar(tid, tver, rver, float(q), float(scale), verts, fmts[fmt_code], tex, rgb, sections)


# ----------------------------------------------------------------------------- emotion stream


def encode_stream_header(config: StreamConfig) -> bytes:
    body = (STREAM_MAGIC + struct.pack("<BBHBBfBB", FORMAT_VERSION, config.fps, config.keyframe_interval,
                                       config.weight_bits, int(config.pose), config.pose_step_deg,
                                       config.predictor, config.n_channels))
    return body + struct.pack("<I", zlib.crc32(body) & 0xFFFFFFFF)


_HEADER_LEN = 4 + struct.calcsize("<BBHBBfBB") + 4


def decode_stream_header(data: bytes) -> StreamConfig:
    data = bytes(data)
    what = "stream header"
    if len(data) < _HEADER_LEN:
        raise CodecError(f"{what}: truncated ({len(data)} bytes, needs {_HEADER_LEN})")
    if data[:4] != STREAM_MAGIC:
        raise CodecError(f"{what}: does not start with {STREAM_MAGIC!r} (got {data[:4]!r})")
    body, (crc_stored,) = data[:_HEADER_LEN - 4], struct.unpack("<I", data[_HEADER_LEN - 4:_HEADER_LEN])
    if zlib.crc32(body) & 0xFFFFFFFF != crc_stored:
        raise CodecError(f"{what}: checksum mismatch: corrupt")
    version, fps, kint, wbits, pose, pstep, pred, nch = struct.unpack("<BBHBBfBB", body[4:])
    if version != FORMAT_VERSION:
        raise CodecError(f"{what}: format version {version}, this receiver reads {FORMAT_VERSION}")
    try:
        cfg = StreamConfig(fps, kint, wbits, bool(pose), float(pstep), pred)
    except ValueError as exc:
        raise CodecError(f"{what}: {exc}") from exc
    if cfg.n_channels != nch:
        raise CodecError(f"{what}: {nch} channels, expected {cfg.n_channels}")
    return cfg


def quantize(config: StreamConfig, weights, pose_deg=None) -> np.ndarray:
    """(T, C) int64 channel values of frames: weights (T, 6) on [0, 1] (clipped), pose (T, 3) deg."""
    w = _checks.as_array(weights, "weights", (-1, len(EMOTIONS)))
    top = (1 << config.weight_bits) - 1
    cols = [np.rint(np.clip(w, 0.0, 1.0) * top).astype(np.int64)]
    if config.pose:
        if pose_deg is None:
            raise ValueError("pose_deg is required when config.pose is set")
        p = _checks.as_array(pose_deg, "pose_deg", (len(w), 3))
        if np.abs(p).max(initial=0) > 90:
            raise ValueError(f"pose_deg must lie in [-90, 90]; got max |angle| {np.abs(p).max():.1f}")
        cols.append(np.rint(p / config.pose_step_deg).astype(np.int64))
    return np.concatenate(cols, axis=1)


def dequantize(config: StreamConfig, values) -> tuple[np.ndarray, np.ndarray | None]:
    """(weights (..., 6), pose (..., 3) deg or None) of channel values."""
    v = np.asarray(values, np.int64)
    w = v[..., :len(EMOTIONS)] / float((1 << config.weight_bits) - 1)
    pose = v[..., len(EMOTIONS):] * float(config.pose_step_deg) if config.pose else None
    return w, pose


def _predict(config: StreamConfig, history: list) -> np.ndarray:
    if config.predictor == 2 and len(history) >= 2:
        return 2 * history[-1] - history[-2]
    return history[-1]


class StreamEncoder:
    """Packets of successive frames; keyframe at every ``keyframe_interval``-th frame.

    Examples
    --------
    >>> cfg = StreamConfig(pose=False, keyframe_interval=2)
    >>> enc = StreamEncoder(cfg)
    >>> [len(enc.encode(np.array([0, 0, 0, 0, 0, v]))) for v in (0, 0, 0, 255)]
    [8, 2, 8, 5]
    """

    def __init__(self, config: StreamConfig):
        self.config = config
        self.frame = 0              # number of the next frame
        self._history: list = []    # channel values since the last keyframe

    def encode(self, values, keyframe: bool | None = None) -> bytes:
        """The packet of the next frame's channel values (C,) int; ``keyframe`` forces either kind."""
        cfg = self.config
        v = np.asarray(values, np.int64).ravel()
        if len(v) != cfg.n_channels:
            raise ValueError(f"values must have {cfg.n_channels} channels; got {len(v)}")
        top = (1 << cfg.weight_bits) - 1
        nw = len(EMOTIONS)
        if v[:nw].min() < 0 or v[:nw].max() > top:
            raise ValueError(f"weight values must lie in [0, {top}]; got range [{v[:nw].min()}, {v[:nw].max()}]")
        key = (self.frame % cfg.keyframe_interval == 0) if keyframe is None else bool(keyframe)
        if not self._history:
            key = True
        bw = _BitWriter()
        if key:
            for x in v[:nw]:
                bw.write(int(x), cfg.weight_bits)
            for x in v[nw:]:
                bw.write_se(int(x), _POSE_K)
            self._history = []
        else:
            res = v - _predict(cfg, self._history)
            if np.any(res):
                for x in res:
                    bw.write_se(int(x), 0)
        self._history = (self._history + [v])[-2:]
        body = bytes([(0x80 if key else 0) | (self.frame % _SEQ_MOD)]) + bw.getvalue()
        self.frame += 1
        return body + bytes([_crc8(body)])


@dataclass(frozen=True)
class Frame:
    """A frame the decoder accepted: number mod 128, keyframe flag, channel values (C,) int64."""

    seq: int
    keyframe: bool
    values: tuple


def parse_packet(config: StreamConfig, packet: bytes, history: list | None = None) -> Frame:
    """Parse one packet; deltas need ``history`` (the last 1-2 frames' values since the keyframe).

    Raises CodecError on a bad checksum, truncation or out-of-range values.
    """
    p = bytes(packet)
    if len(p) < 2:
        raise CodecError(f"stream packet: truncated ({len(p)} bytes, needs >= 2)")
    if _crc8(p[:-1]) != p[-1]:
        raise CodecError(f"stream packet: checksum mismatch (CRC-8 {_crc8(p[:-1]):02x}, stored {p[-1]:02x})")
    key, seq = bool(p[0] & 0x80), p[0] & 0x7F
    nw = len(EMOTIONS)
    br = _BitReader(p[1:-1], f"stream packet {seq}")
    if key:
        v = [br.read(config.weight_bits) for _ in range(nw)]
        v += [br.read_se(_POSE_K) for _ in range(config.n_channels - nw)]
        v = np.array(v, np.int64)
    else:
        if not history:
            raise ValueError("a delta packet needs the previous frame's values (history)")
        pred = _predict(config, history)
        if len(p) == 2:
            v = pred.copy()
        else:
            v = pred + np.array([br.read_se(0) for _ in range(config.n_channels)], np.int64)
    top = (1 << config.weight_bits) - 1
    if v[:nw].min() < 0 or v[:nw].max() > top:
        raise CodecError(f"stream packet {seq}: weight outside [0, {top}] after decoding: out of sync or corrupt")
    return Frame(seq, key, tuple(int(x) for x in v))


class StreamDecoder:
    """Receiver state: joins at a keyframe, drops corrupt packets, resynchronises at keyframes.

    :meth:`feed` returns the :class:`Frame` to show, or None (waiting for a keyframe, dropped).
    Counters: ``shown``, ``dropped_corrupt``, ``skipped_waiting``, ``gaps``.
    """

    def __init__(self, config: StreamConfig):
        self.config = config
        self._history: list = []
        self._last_seq: int | None = None
        self.shown = self.dropped_corrupt = self.skipped_waiting = self.gaps = 0
        self.errors: list[str] = []

    @property
    def synchronised(self) -> bool:
        return bool(self._history)

    def reset(self) -> None:
        """Forget the stream (a reconnect): wait for the next keyframe."""
        self._history, self._last_seq = [], None

    def feed(self, packet: bytes) -> Frame | None:
        p = bytes(packet)
        if len(p) >= 2 and _crc8(p[:-1]) == p[-1]:
            key, seq = bool(p[0] & 0x80), p[0] & 0x7F
            if self._history and self._last_seq is not None and seq != (self._last_seq + 1) % _SEQ_MOD and not key:
                self.gaps += 1                       # a frame went missing: deltas are useless now
                self._history = []
            if not key and not self._history:
                self.skipped_waiting += 1
                self._last_seq = seq
                return None
        try:
            fr = parse_packet(self.config, p, self._history)
        except CodecError as exc:
            self.dropped_corrupt += 1
            self.errors.append(str(exc))
            self._history = []                       # the next delta would build on a frame we lack
            return None
        self._history = ([] if fr.keyframe else self._history) + [np.array(fr.values, np.int64)]
        self._history = self._history[-2:]
        self._last_seq = fr.seq
        self.shown += 1
        return fr


def pack_stream(config: StreamConfig, packets) -> bytes:
    """Stream file: header, then each packet prefixed by its length (one byte)."""
    out = [encode_stream_header(config)]
    for i, p in enumerate(packets):
        if not 2 <= len(p) <= 255:
            raise ValueError(f"packet {i} has {len(p)} bytes; a stream file holds 2-255 byte packets")
        out.append(bytes([len(p)]) + p)
    return b"".join(out)


def unpack_stream(data: bytes) -> tuple[StreamConfig, list]:
    """(config, packets) of a stream file; CodecError on a bad header or a truncated packet."""
    data = bytes(data)
    cfg = decode_stream_header(data[:_HEADER_LEN])
    packets, pos = [], _HEADER_LEN
    while pos < len(data):
        n = data[pos]
        if pos + 1 + n > len(data):
            raise CodecError(f"stream file: packet {len(packets)} truncated (needs {n} bytes at offset {pos + 1}, "
                             f"{len(data) - pos - 1} left)")
        packets.append(data[pos + 1:pos + 1 + n])
        pos += 1 + n
    return cfg, packets


def encode_frames(config: StreamConfig, values) -> list:
    """Packets of all frames (T, C) from frame 0."""
    enc = StreamEncoder(config)
    return [enc.encode(v) for v in np.asarray(values, np.int64)]


def decode_frames(config: StreamConfig, packets) -> tuple[np.ndarray, StreamDecoder]:
    """(values (T, C) int64 with -1 rows for frames not shown, the decoder with its counters)."""
    dec = StreamDecoder(config)
    out = np.full((len(packets), config.n_channels), -1, np.int64)
    for i, p in enumerate(packets):
        fr = dec.feed(p)
        if fr is not None:
            out[i] = fr.values
    return out, dec


# ----------------------------------------------------------------------------- the scripted animation


@dataclass(frozen=True, eq=False)
class Animation:
    """A scripted performance.

    weights   : (T, 6) float64 on [0, 1], emotions of :data:`EMOTIONS`
    pose_deg  : (T, 3) float64, yaw, pitch, roll (deg)
    states    : tuple of T names of the scripted state each frame belongs to
    """

    fps: int
    weights: np.ndarray
    pose_deg: np.ndarray
    states: tuple

    def __post_init__(self):
        _checks.set_readonly(self, "weights", (-1, len(EMOTIONS)))
        _checks.set_readonly(self, "pose_deg", (len(self.weights), 3))

    @property
    def n_frames(self) -> int:
        return len(self.weights)

    @property
    def duration_s(self) -> float:
        return self.n_frames / self.fps


# every emotion of the library and three blends; each held, then eased into the next
SCRIPT = (
    ("neutral", {}),
    ("happy", {"happy": 1.0}),
    ("happy + surprise", {"happy": 0.5, "surprise": 0.5}),
    ("surprise", {"surprise": 1.0}),
    ("fear", {"fear": 1.0}),
    ("fear + sad", {"fear": 0.4, "sad": 0.6}),
    ("sad", {"sad": 1.0}),
    ("disgust", {"disgust": 1.0}),
    ("anger + disgust", {"anger": 0.6, "disgust": 0.4}),
    ("anger", {"anger": 1.0}),
    ("neutral", {}),
)


def scripted_animation(fps: int = 25, hold_s: float = 0.6, ease_s: float = 0.5, head_motion: bool = True) -> Animation:
    """The measurement animation: :data:`SCRIPT`'s states, each held ``hold_s`` then eased
    (smoothstep) over ``ease_s`` into the next, with a slow head motion (yaw +-8, pitch +-4,
    roll +-2 deg, incommensurate periods). At the defaults: 11.4 s, 285 frames at 25 fps.

    Examples
    --------
    >>> a = scripted_animation()
    >>> a.n_frames, a.duration_s, {n for n, _ in SCRIPT} <= set(a.states)
    (285, 11.4, True)
    """
    if fps < 1 or hold_s < 0 or ease_s <= 0:
        raise ValueError(f"need fps >= 1, hold_s >= 0, ease_s > 0; got {fps}, {hold_s}, {ease_s}")
    keys = [np.array([w.get(e, 0.0) for e in EMOTIONS]) for _, w in SCRIPT]
    rows, states = [], []
    n_hold, n_ease = int(round(hold_s * fps)), int(round(ease_s * fps))
    for i, (name, _) in enumerate(SCRIPT):
        rows += [keys[i]] * n_hold
        states += [name] * n_hold
        if i + 1 < len(SCRIPT):
            for j in range(n_ease):
                x = (j + 1) / (n_ease + 1)
                s = x * x * (3 - 2 * x)
                rows.append((1 - s) * keys[i] + s * keys[i + 1])
                states.append(f"{name} -> {SCRIPT[i + 1][0]}")
    w = np.array(rows)
    t = np.arange(len(w)) / fps
    if head_motion:
        pose = np.stack([8.0 * np.sin(2 * np.pi * t / 5.0), 4.0 * np.sin(2 * np.pi * t / 3.7 + 0.5),
                         2.0 * np.sin(2 * np.pi * t / 7.3 + 1.0)], axis=1)
    else:
        pose = np.zeros((len(w), 3))
    return Animation(int(fps), w, pose, tuple(states))


# ----------------------------------------------------------------------------- emoticon level


def emoticon_codes(weights) -> np.ndarray:
    """(T,) int in 0..3, the 2-bit emoticon of each frame (:data:`EMOTICONS`): the strongest
    emotion if its weight reaches 0.5 (happy = positive, surprise = surprised, the others
    negative), else neutral."""
    w = _checks.as_array(weights, "weights", (-1, len(EMOTIONS)))
    best = w.argmax(1)
    codes = np.array([_EMOTICON_OF[EMOTIONS[b]] for b in best], np.int64)
    return np.where(w.max(1) >= _EMOTICON_MIN_WEIGHT, codes, 0)


def emoticon_events(weights) -> list:
    """[(frame, code)] at the first frame and at every change: 2 bits each on the wire."""
    c = emoticon_codes(weights)
    return [(int(i), int(c[i])) for i in range(len(c)) if i == 0 or c[i] != c[i - 1]]


# ----------------------------------------------------------------------------- measuring the coding


def frame_kind(packet: bytes) -> str:
    """"key", "delta" (some channel off its prediction) or "still" (empty delta payload)."""
    p = bytes(packet)
    return "key" if p[0] & 0x80 else ("still" if len(p) == 2 else "delta")


def coding_alternatives(config: StreamConfig, values, packets) -> list:
    """Bits per frame of the same quantized frames under other codings, for the report.

    Every row but "zlib, whole stream" can be decoded packet by packet, so it could travel live.
    """
    v = np.asarray(values, np.int64)
    T, C = v.shape
    nw = len(EMOTIONS)
    rows = []

    def row(name, total_bits, note, streamable=True):
        rows.append({"coding": name, "bits_per_frame": total_bits / T, "kbit_s": total_bits / T * config.fps / 1000,
                     "streamable": streamable, "note": note})

    row("float32 per channel", T * C * 32, "uncompressed floats, no header")
    fixed = nw * config.weight_bits + (C - nw) * 16
    row("fixed width", T * (fixed + 16), f"{config.weight_bits} bits per weight, 16 per pose angle, 1 byte "
        "header + 1 byte CRC-8")
    deltas = np.diff(np.vstack([np.zeros((1, C), np.int64), v]), axis=0)
    zl = sum(len(zlib.compress(d.astype("<i2").tobytes(), 9)) for d in deltas) * 8
    row("delta + zlib per frame", zl + T * 16, "int16 deltas, zlib level 9 per packet, + 2 bytes")
    row("delta + zlib, whole stream", len(zlib.compress(deltas.astype("<i2").tobytes(), 9)) * 8,
        "one zlib stream over all frames: a lower reference, not decodable per packet", streamable=False)
    for pred in (1, 2):
        cfg = StreamConfig(**{**config.__dict__, "predictor": pred})
        bits = sum(len(p) for p in encode_frames(cfg, v)) * 8
        chosen = " (the wire format)" if pred == config.predictor else ""
        row(f"predictor {pred} + Exp-Golomb{chosen}", bits, "this module's packets: keyframes every "
            f"{config.keyframe_interval} frames, 1 byte header + 1 byte CRC-8")
    # order-0 entropy of the delta frames' residual symbols, per channel: what an ideal adaptive
    # arithmetic coder of this size of data could approach (packet header and CRC still needed)
    hist, res = [], []
    for i in range(T):
        if i % config.keyframe_interval == 0:
            hist = []
        elif hist:
            res.append(v[i] - _predict(config, hist))
        hist = (hist + [v[i]])[-2:]
    res = np.array(res)
    ent = 0.0
    for c in range(C):
        _, counts = np.unique(res[:, c], return_counts=True)
        pr = counts / counts.sum()
        ent += float(-(counts * np.log2(pr)).sum())
    n_key = int(np.ceil(T / config.keyframe_interval))
    row("entropy bound of the residuals", ent + n_key * (fixed - 0) + T * 16,
        "order-0 entropy per channel of the delta residuals + fixed-width keyframes + 2 bytes per packet")
    return rows


def bits_by_kind(packets) -> list:
    """Rows {kind, frames, mean/min/max bits} per packet kind."""
    kinds: dict = {}
    for p in packets:
        kinds.setdefault(frame_kind(p), []).append(len(p) * 8)
    return [{"frame_type": k, "frames": len(b), "mean_bits": float(np.mean(b)), "min_bits": int(min(b)),
             "max_bits": int(max(b))} for k, b in sorted(kinds.items())]


# ----------------------------------------------------------------------------- video level: renders

RENDERERS = ("auto", "workbench", "numpy")
_SUN_DIR = np.array([-0.45, 0.55, 1.0]) / np.linalg.norm([-0.45, 0.55, 1.0])   # face frame, from upper left


def video_camera(neutral_mm, width: int, height: int):
    """The fixed camera of every video frame: ``workbench.render.camera.view_camera("front")`` at the neutral
    face's bounding-box centre, so head motion shows as motion (a per-frame "front" view would
    re-centre each frame)."""
    from workbench.render.camera import view_camera

    v = np.asarray(neutral_mm, float)
    return view_camera("front", 0.5 * (v.min(0) + v.max(0)), width, height)


def _render_numpy(vertices, faces, uvs, texture, cam) -> np.ndarray:
    """Fallback textured render (z-buffer, perspective-correct UVs, Lambert from the upper left)."""
    from workbench.texture import texturing

    M = np.asarray(cam.cam_from_world, float)
    pc = vertices @ M[:3, :3].T + M[:3, 3]                             # (n, 3) OpenCV camera
    z = pc[:, 2]
    px = (pc @ np.asarray(cam.K, float).T)[:, :2] / z[:, None]
    tri, bary = texturing.rasterize(px, faces, (cam.height, cam.width), depth=z)
    img = np.full((cam.height, cam.width, 3), 255.0)
    cov = tri >= 0
    fk = faces[tri[cov]]                                               # (k, 3)
    wgt = bary[cov] / z[fk]
    wgt /= wgt.sum(1, keepdims=True)
    uv = np.einsum("kj,kjc->kc", wgt, uvs[fk])
    import cv2

    S_h, S_w = texture.shape[:2]
    k = len(uv)
    rows = max(1, -(-k // 1024))                                       # remap wants map sides < 32767
    maps = np.zeros((rows * 1024, 2), np.float32)
    maps[:k] = uv * [S_w, S_h] - 0.5                                   # texel centres at integers
    maps = maps.reshape(rows, 1024, 2)
    albedo = cv2.remap(texture, maps[..., 0], maps[..., 1], cv2.INTER_LINEAR,
                       borderMode=cv2.BORDER_REPLICATE).reshape(-1, 3)[:k].astype(np.float64)
    vn = vertex_normals(vertices, faces)
    shade = 0.3 + 0.7 * np.clip(vn @ _SUN_DIR, 0, 1)                  # (n,)
    img[cov] = albedo * np.einsum("kj,kj->k", bary[cov], shade[fk])[:, None]
    return np.clip(np.rint(img), 0, 255).astype(np.uint8)


@dataclass
class FrameRenderer:
    """Renders face-frame meshes with the template's UVs and one texture through a fixed camera.

    ``renderer``: "workbench" (``workbench.render.rendering.render_mesh``, the project's one renderer),
    "numpy" (this module's z-buffer fallback: same camera, Lambert shading, no anti-aliasing) or
    "auto" (workbench, falling back to numpy for good if it raises). ``used`` says which drew.
    Called with the template's n vertices it draws the template mesh; with the displayed avatar's
    (:func:`animate_display`) it draws that, with the palette painted into the texture.
    """

    model: ReceiverModel
    texture_rgb: np.ndarray
    camera: object
    renderer: str = "auto"
    used: str = ""
    fallback_reason: str = ""

    def __post_init__(self):
        _checks.check_choice(self.renderer, "renderer", RENDERERS)
        self.used = "numpy" if self.renderer == "numpy" else "workbench"

    def __call__(self, vertices_mm) -> np.ndarray:
        d = self.model.display
        v = np.asarray(vertices_mm, float)
        if d is not None and v.ndim == 2 and len(v) == d.n_vertices:
            from workbench.affect import avatar

            if getattr(self, "_painted", None) is None:
                self._painted = avatar.paint_palette(self.texture_rgb)
            faces, uvs, tex = d.faces, d.uvs, self._painted
        else:
            v = _checks.as_array(vertices_mm, "vertices_mm", (self.model.n_vertices, 3))
            faces, uvs, tex = np.asarray(self.model.faces), np.asarray(self.model.uvs), self.texture_rgb
        if self.used == "workbench":
            from workbench.render import rendering

            cam = self.camera
            try:
                return rendering.render_mesh(
                    v, faces, uvs=uvs, texture=tex, view="camera", frame="camera",
                    camera=cam)
            except (RuntimeError, OSError) as exc:
                if self.renderer == "workbench":
                    raise
                self.used, self.fallback_reason = "numpy", f"workbench.render.rendering failed: {exc}"
                log.warning("telepresence: %s; rendering with the numpy fallback", self.fallback_reason)
        return _render_numpy(v, faces, uvs, tex, self.camera)


# ----------------------------------------------------------------------------- the receiver page


def _b64(a) -> str:
    return base64.b64encode(np.ascontiguousarray(a).tobytes()).decode("ascii")


def viewer_assets(model: ReceiverModel) -> dict:
    """The receiver's tables as JSON-able base64 little-endian arrays (the app's data, like three.js)."""
    return {
        "template_id": model.template_id, "template_version": model.template_version,
        "rule_version": model.rule_version, "n_vertices": model.n_vertices, "n_faces": len(model.faces),
        "n_regions": int(model.memberships.shape[1]), "emotions": list(EMOTIONS), "emoticons": list(EMOTICONS),
        "emoticon_of": [_EMOTICON_OF[e] for e in EMOTIONS], "emoticon_min_weight": _EMOTICON_MIN_WEIGHT,
        "faces": _b64(np.asarray(model.faces, "<u2")), "uvs": _b64(np.asarray(model.uvs, "<f4")),
        "labels": _b64(np.asarray(model.labels, "u1")), "template_mm": _b64(np.asarray(model.template_mm, "<f8")),
        "memberships": _b64(np.asarray(model.memberships, "<f4")), "ratios": _b64(np.asarray(model.ratios, "<f4")),
        "display": _display_assets(model),
    }


def _csr_assets(M) -> dict:
    M = M.tocsr()
    return {"rows": int(M.shape[0]), "cols": int(M.shape[1]), "indptr": _b64(np.asarray(M.indptr, "<u4")),
            "indices": _b64(np.asarray(M.indices, "<u2")), "data": _b64(np.asarray(M.data, "<f8"))}


def _display_assets(model: ReceiverModel):
    """The displayed avatar's tables (``affect.avatar.DisplayModel``) for the viewer, or None."""
    d = model.display
    if d is None:
        return None
    from workbench.affect import avatar

    return {
        "n_face": d.n_face, "n_vertices": d.n_vertices, "n_faces": len(d.faces),
        "S": _csr_assets(d.S), "anchor": _csr_assets(d.anchor),
        "faces": _b64(np.asarray(d.faces, "<u2")), "uvs": _b64(np.asarray(d.uvs, "<f4")),
        "closure_pairs": _b64(np.asarray(d.closure_pairs, "<u2")),
        "closure_spread": _b64(np.asarray(d.closure_spread, "<f8")), "n_spread": len(d.closure_spread),
        "lip_press_mm": avatar.LIP_PRESS_MM,
        "offsets": _b64(np.asarray(d.offsets_mm, "<f8")), "follow": _b64(np.asarray(d.follow, "<f8")),
        "jaw": _b64(np.asarray(d.jaw, "<f8")), "jaw_handles": _b64(np.asarray(d.jaw_handles, "<u2")),
        "fold_index": _b64(np.asarray(d.fold_index, "<u2")), "folds": _b64(np.asarray(model.display_folds, "<f8")),
        "palette": avatar.palette_spec(),
    }


def _web_file(name: str) -> str:
    p = WEB_DIR / name
    if not p.is_file():
        hint = " (run `npm ci && npm run build` in workbench/telepresence/web)" if name.startswith("three") else ""
        raise FileNotFoundError(f"{p}: viewer file is missing{hint}")
    return p.read_text(encoding="utf-8")


def _script_json(obj) -> str:
    return json.dumps(obj, separators=(",", ":")).replace("</", "<\\/")


_PAGE = """<!DOCTYPE html>
<html lang="en"><head><meta charset="utf-8"><meta name="viewport" content="width=device-width,initial-scale=1">
<title>{title}</title>
<style>
body{{font:14px system-ui,sans-serif;margin:16px;background:#f4f4f2;color:#222}}
#wrap{{display:flex;gap:16px;align-items:flex-start;flex-wrap:wrap}}
canvas#face{{background:#fff;border:1px solid #ccc;width:400px;height:440px}}
#emoticon{{font-size:72px;line-height:1;width:96px;text-align:center}}
#status{{font:12px ui-monospace,monospace;white-space:pre;background:#fff;border:1px solid #ccc;padding:8px;min-width:320px}}
</style></head><body>
<h1>{title}</h1>
<p>{intro}</p>
<div id="wrap"><canvas id="face" width="400" height="440"></canvas>
<div><div id="emoticon" title="2-bit emoticon level">&#x1F610;</div><div id="status">starting…</div></div></div>
<script>{three}</script>
<script>{client}</script>
<script>
Telepresence.start({config});
</script>
</body></html>
"""


def viewer_html(model: ReceiverModel, *, live: bool, avatar: bytes | None = None, stream: bytes | None = None,
                title: str = "Telepresence viewer") -> str:
    """A self-contained receiver page: three.js (bundled), the decoder, the template tables.

    ``live=True``: connects to ``ws://<page host>/ws`` and reconnects when dropped. ``live=False``:
    plays the embedded ``avatar`` package and ``stream`` file in a loop, no server needed.
    """
    import html

    if not live and (avatar is None or stream is None):
        raise ValueError("an offline viewer needs the avatar package and the stream file")
    cfg = {"assets": viewer_assets(model), "mode": "live" if live else "offline"}
    if not live:
        cfg["avatar"] = base64.b64encode(bytes(avatar)).decode("ascii")
        cfg["stream"] = base64.b64encode(bytes(stream)).decode("ascii")
    intro = ("Live: the avatar package arrives once over the WebSocket, then one emotion packet per frame; "
             "a late joiner starts at the next keyframe and a dropped connection reconnects."
             if live else "Offline: the avatar package and the emotion stream of this run, embedded in the page "
                          "and decoded here, played in a loop.")
    return _PAGE.format(title=html.escape(title), intro=html.escape(intro), three=_web_file("three.bundle.min.js"),
                        client=_web_file("telepresence.js"), config=_script_json(cfg))

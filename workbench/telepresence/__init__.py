"""Low-bandwidth telepresence (paper §1): avatar package, emotion codes and the web viewer (web/).

Public names are imported lazily from their modules (``import workbench.telepresence`` stays cheap).
"""
from __future__ import annotations

from workbench._lazy import lazy_exports

_EXPORTS = {
    # codec
    "Animation": "codec",
    "Avatar": "codec",
    "AvatarConfig": "codec",
    "CodecError": "codec",
    "Frame": "codec",
    "FrameRenderer": "codec",
    "LiveServer": "server",
    "ReceiverModel": "codec",
    "ScriptedSource": "server",
    "ServerLimits": "server",
    # sender
    "TrackingSource": "sender",
    "StreamConfig": "codec",
    "StreamDecoder": "codec",
    "StreamEncoder": "codec",
    "animate": "codec",
    "animate_display": "codec",
    "bits_by_kind": "codec",
    "coding_alternatives": "codec",
    "decode_avatar": "codec",
    "decode_frames": "codec",
    "decode_stream_header": "codec",
    "dequantize": "codec",
    "emoticon_codes": "codec",
    "emoticon_events": "codec",
    "encode_avatar": "codec",
    "encode_frames": "codec",
    "encode_stream_header": "codec",
    "encode_texture": "codec",
    "frame_kind": "codec",
    "pack_stream": "codec",
    "parse_packet": "codec",
    "pose_matrix": "codec",
    "quantize": "codec",
    "receiver_model": "codec",
    "scripted_animation": "codec",
    "unpack_stream": "codec",
    "video_camera": "codec",
    "viewer_assets": "codec",
    "viewer_html": "codec",
}
__all__ = sorted(_EXPORTS)

__getattr__, __dir__ = lazy_exports(__name__, _EXPORTS, globals())

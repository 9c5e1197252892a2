"""Low-bandwidth telepresence (paper §1): the avatar sent once, emotion codes after.

The paper's use case: a driver's face is modelled once and the avatar ("185 points and one
texture") is sent to a remote observer once; afterwards only the emotion travels, at one of three
display levels: a two-bit emoticon, the animated avatar, or raw video. The modules:

``bits``       CRC-8, Exp-Golomb codes, bit writer and reader, :class:`CodecError`
``receiver``   what both ends hold (:class:`ReceiverModel`), the face frame, the animated avatar, the emoticon
``package``    the avatar package (sent once)
``stream``     the emotion stream (one packet per frame) and the measurement of its coding
``animation``  the scripted performance
``frames``     frames of the raw-video level, drawn by ``workbench.render``
``viewer``     the receiver page (three.js in web/)
``server``     the live server; ``sender`` its tracked frame source
``measure``    the three levels measured for a reconstruct folder (``pipelines/telepresence.py``),
               with ``video`` (VideoWriter and PSNR) and ``report`` (report.html)
``bench``      the live server's load and latency (``pipelines/bench_server.py``)

Public names are imported lazily from their modules (``import workbench.telepresence`` stays cheap).
"""
from __future__ import annotations

from workbench._lazy import lazy_exports

_EXPORTS = {
    # bits
    "CodecError": "bits",
    # receiver
    "EMOTICONS": "receiver",
    "EMOTION_RULE": "receiver",
    "EMOTIONS": "receiver",
    "ReceiverModel": "receiver",
    "animate": "receiver",
    "animate_display": "receiver",
    "emoticon_codes": "receiver",
    "emoticon_events": "receiver",
    "face_frame_mm": "receiver",
    "pose_matrix": "receiver",
    "receiver_model": "receiver",
    "shown": "receiver",
    # package
    "Avatar": "package",
    "AvatarConfig": "package",
    "AVATAR_MAGIC": "package",
    "TEXTURE_FORMATS": "package",
    "decode_avatar": "package",
    "encode_avatar": "package",
    "encode_texture": "package",
    # stream
    "Frame": "stream",
    "STREAM_MAGIC": "stream",
    "StreamConfig": "stream",
    "StreamDecoder": "stream",
    "StreamEncoder": "stream",
    "bits_by_kind": "stream",
    "coding_alternatives": "stream",
    "decode_frames": "stream",
    "decode_stream_header": "stream",
    "dequantize": "stream",
    "encode_frames": "stream",
    "encode_stream_header": "stream",
    "frame_kind": "stream",
    "pack_stream": "stream",
    "parse_packet": "stream",
    "quantize": "stream",
    "unpack_stream": "stream",
    # animation
    "Animation": "animation",
    "SCRIPT": "animation",
    "scripted_animation": "animation",
    # frames
    "FrameRenderer": "frames",
    "video_camera": "frames",
    # viewer
    "WEB_DIR": "viewer",
    "viewer_assets": "viewer",
    "viewer_html": "viewer",
    # server, sender
    "LiveServer": "server",
    "ScriptedSource": "server",
    "ServerLimits": "server",
    "TrackingSource": "sender",
    "tracking_source": "sender",
    # measure, video, report
    "Tracked": "measure",
    "live_server": "measure",
    "measure_telepresence": "measure",
    "read_avatar_source": "measure",
    "read_face_texture": "measure",
    "track_sender": "measure",
    "encode_video": "video",
    "record_camera": "video",
    "write_report": "report",
    # bench
    "ServerProcess": "bench",
    "benchmark": "bench",
    "browser_latency": "bench",
}
__all__ = sorted(_EXPORTS)

__getattr__, __dir__ = lazy_exports(__name__, _EXPORTS, globals())

"""The video sender as the live server's frame source: decode -> track -> quantize, one frame per
call (:class:`workbench.telepresence.server.LiveServer`'s ``source=``)."""
from __future__ import annotations

from dataclasses import asdict

from workbench.affect.video_tracking import Sender
from workbench.telepresence.stream import StreamConfig, quantize

__all__ = ["TrackingSource", "tracking_source"]


def tracking_source(rdir, source, stream_config: StreamConfig | None = None, calib=None,
                    capture=None) -> "TrackingSource":
    """The tracked sender of reconstruct folder ``rdir`` on ``source`` (a video path or a camera
    index), its stream at the source's frame rate (``stream_config``, default
    :meth:`StreamConfig.for_tracking`, with its ``fps`` replaced)."""
    sender = Sender(rdir, calib, capture)
    stream_config = stream_config or StreamConfig.for_tracking()
    cfg = StreamConfig(**{**asdict(stream_config), "fps": max(1, int(round(sender.fps(source))))})
    return TrackingSource(sender, source, cfg)


class TrackingSource:
    """A frame source for the live server (``workbench.telepresence.server``: ``fps``,
    ``next_frame() -> (values, found, t_read) | None``, ``paces_itself``, ``close()``): decode ->
    track -> quantize, one frame per call; ``t_read`` (monotonic s) is when the frame was read, so
    the server measures frame read -> painted. Both pace themselves: a camera's reads block until
    the next frame, a video is read at its own frame rate against the wall clock and the frames a
    slow machine cannot track in time are skipped (``Sender.frames(realtime=True)``;
    :attr:`frames_skipped`), so the avatar keeps the video's pace."""

    def __init__(self, sender: Sender, source, stream_config):
        self.sender, self.config = sender, stream_config
        self.paces_itself = True
        self.fps = sender.fps(source)
        self._frames = sender.frames(source, realtime=True)
        self.found = self.tracked = 0

    def next_frame(self):
        try:
            f = next(self._frames)
        except StopIteration:
            return None
        self.tracked += 1
        self.found += bool(f.found)
        v = quantize(self.config, f.weights[None], f.pose_deg[None] if self.config.pose else None)[0]
        return v, bool(f.found), self.sender.last_read_monotonic

    @property
    def frames_skipped(self) -> int:
        return self.sender.frames_skipped

    def close(self) -> None:
        self._frames.close()

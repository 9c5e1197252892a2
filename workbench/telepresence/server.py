"""The live telepresence server: the viewer page and the emotion stream on 127.0.0.1.

Built on the ``websockets`` package (asyncio API): one port serves the page over plain HTTP
(``GET /``; ``/favicon.ico`` answers 204 so the browser logs no error) and the WebSocket at
``/ws``. The library does the RFC 6455 work (handshake, masking in C, fragments, control
frames, close codes 1002/1007/1009, keepalive pings, open/close timeouts, flow control); this
module decides who may connect, what each viewer is sent, and what is kept.

Who may connect
---------------
* ``Host`` must be ``127.0.0.1:P`` or ``localhost:P`` (``[::1]:P`` on IPv6), for the page and
  the WebSocket alike: a DNS-rebound name gets 421 and nothing else.
* The WebSocket's ``Origin`` must be the page's own (``http://127.0.0.1:P``,
  ``http://localhost:P``): any other origin, ``null`` included, gets 403 and no stream bytes.
* No ``Origin`` header (a browser always sends one, so this is a non-browser client): allowed
  only with the per-run token, ``ws://127.0.0.1:P/ws?token=...`` (:attr:`LiveServer.ws_url`,
  printed at start by ``--serve``). The page does not need it.

What a viewer gets
------------------
The avatar package (unless it names the package's CRC-32 in ``?have=``: a reconnecting page has
it), the stream header, then one packet per frame from the next keyframe on. Each packet is
encoded once and written to every viewer (``websockets.broadcast``). A viewer whose unsent bytes
in the server pass :attr:`ServerLimits.slow_bytes` gets nothing until the next keyframe after it
has caught up, so a slow viewer costs at most that much memory and shows no stale backlog.

Frame source
------------
What drives the stream: by default :class:`ScriptedSource` (the given values, looped); a live
sender (video or camera tracking) passes its own ``source=``. A source is any object with

``fps``
    frames per second it produces (float; within 0.5 of the stream's ``StreamConfig.fps``).
``next_frame()``
    returns ``(values, found)`` or ``(values, found, t_read)`` for the next frame: ``values`` a
    (C,) int64 row of channel values as :func:`workbench.telepresence.stream.quantize` makes them
    (``C = config.n_channels``), or ``None`` to repeat the previous row; ``found`` a bool, whether
    the sender saw a face in this frame (counted in :meth:`LiveServer.stats`); ``t_read`` the
    ``time.monotonic()`` at which the frame was read from its camera or file, so that the
    statistics also hold frame read -> painted (``read_to_painted_ms``). Returns ``None`` when the
    source has ended: the server sets :attr:`LiveServer.source_ended` and stops (``run()``
    returns, ``--serve`` ends).
``paces_itself`` (optional, default False)
    True when ``next_frame`` blocks until its frame is due (a camera): the server then does not
    sleep between frames. Otherwise the server calls it every ``1 / fps`` seconds.
``close()`` (optional)
    called once when the server stops.

``next_frame`` runs in one worker thread (never two calls at once, never on the event loop), so
decoding and tracking do not stall the viewers (only the default :class:`ScriptedSource`, a table
lookup, is called on the loop). A producer up to 1 s late (a busy machine) catches up; later than
that it continues from now instead of sending a burst of stale frames. An exception in
``next_frame`` stops the frames, is logged and kept in :attr:`LiveServer.source_error`.

What is kept
------------
Counters, the last :attr:`ServerLimits.history_kept` finished viewers' summaries, the last
:attr:`ServerLimits.reports_kept` client reports (each cut to a few small fields), reservoirs of
:attr:`ServerLimits.latency_samples` send-to-painted (and, for a source that gives read times,
read-to-painted) latencies: memory does not grow with the number of connections, messages or
frames. Both end at the arrival of the page's "painted" report, so they include its trip back
over loopback: upper bounds of send -> painted and read -> painted.
"""
from __future__ import annotations

import asyncio
import base64
import collections
import concurrent.futures
import hmac
import http
import json
import logging
import math
import random
import secrets
import socket
import threading
import time
from dataclasses import dataclass
from urllib.parse import parse_qs, urlsplit

import numpy as np
from websockets.asyncio.server import ServerConnection, broadcast, serve
from websockets.datastructures import Headers
from websockets.exceptions import ConnectionClosed
from websockets.http11 import Response

from workbench.telepresence.stream import StreamConfig, StreamEncoder, encode_stream_header

log = logging.getLogger("workbench")
# the library logs every connection at INFO: with 100 viewers that drowns the pipeline's own lines
_ws_log = logging.getLogger("workbench.telepresence.websockets")
_ws_log.setLevel(logging.WARNING)


class _NoHandshakeTracebacks(logging.Filter):
    """websockets < 17 logs a malformed request (a client's fault, answered 4xx) as an ERROR with a
    traceback; 17 logs it at DEBUG. Dropped here, so that a hostile client cannot fill the log."""

    def filter(self, record: logging.LogRecord) -> bool:
        return not str(record.msg).startswith("opening handshake failed")


_ws_log.addFilter(_NoHandshakeTracebacks())

_SEQ_MOD = 128                     # frame numbers on the wire are mod 128 (stream module docstring)
_CATCH_UP_S = 1.0                  # a producer this late (a busy machine) catches up; later: continues from now
LOOPBACK = ("127.0.0.1", "localhost", "::1")


@dataclass(frozen=True)
class ServerLimits:
    """Bounds of :class:`LiveServer` (every one is reached by a test of tests/telepresence/test_server.py).

    max_viewers          : WebSocket viewers at once; the next gets 503
    max_connections      : TCP connections at once (viewers, page loads, handshakes in progress);
                           beyond it a new connection is closed at once (descriptors stay bounded)
    max_message_bytes    : largest whole message a client may send, fragments joined (the page's
                           reports are ~150 bytes); over it: close 1009
    max_reports_per_s    : messages a client may send per second (the page sends <= 2 per painted
                           frame); over it: close 1008
    slow_bytes           : unsent bytes of one viewer beyond which it skips to the next keyframe
    write_limit_bytes    : the library's high-water mark of a viewer's write buffer (the avatar
                           send waits below it)
    socket_send_bytes    : SO_SNDBUF of each connection: the kernel holds little more than this of
                           a stalled viewer's backlog, so the server sees it behind (slow_bytes)
                           instead of the kernel queueing stale frames
    reports_kept         : last client reports kept (:attr:`LiveServer.reports`)
    history_kept         : last finished viewers' summaries kept
    latency_samples      : reservoir size of the latency statistics
    open_timeout_s       : TCP connect to finished handshake (or HTTP answer)
    close_timeout_s      : closing handshake
    ping_interval_s      : keepalive ping period; a viewer that does not answer within
    ping_timeout_s         this is closed (1011): the idle timeout of a dead or stalled viewer
    """

    max_viewers: int = 256
    max_connections: int = 400
    max_message_bytes: int = 4096
    max_reports_per_s: int = 120
    slow_bytes: int = 1 << 16
    write_limit_bytes: int = 1 << 16
    socket_send_bytes: int = 1 << 16
    reports_kept: int = 512
    history_kept: int = 256
    latency_samples: int = 4096
    open_timeout_s: float = 10.0
    close_timeout_s: float = 5.0
    ping_interval_s: float = 10.0
    ping_timeout_s: float = 10.0

    def __post_init__(self):
        for name in ("max_viewers", "max_connections", "max_message_bytes", "max_reports_per_s", "slow_bytes",
                     "write_limit_bytes", "socket_send_bytes", "reports_kept", "history_kept", "latency_samples"):
            if int(getattr(self, name)) < 1:
                raise ValueError(f"{name} must be >= 1; got {getattr(self, name)}")
        for name in ("open_timeout_s", "close_timeout_s", "ping_interval_s", "ping_timeout_s"):
            v = getattr(self, name)
            if not (math.isfinite(v) and v > 0):
                raise ValueError(f"{name} must be a positive number of seconds; got {v}")


class ScriptedSource:
    """The default frame source: rows of ``values`` (T, C) int64, looped, ``found`` always True."""

    paces_itself = False

    def __init__(self, values, fps: float):
        self.values = np.asarray(values, np.int64)
        if self.values.ndim != 2 or len(self.values) == 0:
            raise ValueError(f"values must have shape (T >= 1, C); got {self.values.shape}")
        self.fps = float(fps)
        self._i = 0

    def next_frame(self):
        v = self.values[self._i % len(self.values)]
        self._i += 1
        return v, True


class _Reservoir:
    """A uniform sample of at most ``size`` values of a stream (Vitter's algorithm R), plus exact
    count, min and max: the latency statistics stay the same size however long the server runs."""

    def __init__(self, size: int, seed: int = 0):
        self.size, self.n = int(size), 0
        self.samples = np.empty(self.size)
        self.min, self.max = math.inf, -math.inf
        self._rng = random.Random(seed)

    def add(self, x: float) -> None:
        if self.n < self.size:
            self.samples[self.n] = x
        else:
            j = self._rng.randrange(self.n + 1)
            if j < self.size:
                self.samples[j] = x
        self.n += 1
        self.min, self.max = min(self.min, x), max(self.max, x)

    def summary_ms(self) -> dict | None:
        if self.n == 0:
            return None
        s = np.sort(self.samples[:min(self.n, self.size)])
        return {"median": 1000 * float(s[len(s) // 2]), "p90": 1000 * float(s[int(0.9 * (len(s) - 1))]),
                "min": 1000 * self.min, "max": 1000 * self.max, "count": self.n, "sampled": len(s)}


_REPORT_KEYS = 16                  # fields kept of one report
_REPORT_STR = 64                   # characters kept of a string field
_REPORT_LIST = 32                  # numbers kept of a list field


def _report_value(v):
    """A report field cut to a small scalar, a short string or a short list of numbers (else None)."""
    if isinstance(v, bool) or v is None:
        return v
    if isinstance(v, int):
        return v if abs(v) < 1 << 63 else None
    if isinstance(v, float):
        return v
    if isinstance(v, str):
        return v[:_REPORT_STR]
    if isinstance(v, list) and len(v) <= _REPORT_LIST and all(
            isinstance(x, (int, float)) and not isinstance(x, bool) and abs(x) < 1 << 63 for x in v):
        return list(v)
    return None


def parse_report(text: str) -> dict | None:
    """A client's JSON report as a small dict (``t`` a short string; at most 16 fields of numbers,
    short strings or short number lists), or None when it is not one.

    Examples
    --------
    >>> parse_report('{"t": "painted", "seq": 3, "values": [1, 2], "x": {"deep": 1}}')
    {'t': 'painted', 'seq': 3, 'values': [1, 2]}
    >>> parse_report('[1, 2]') is None, parse_report('{"t": 5}') is None
    (True, True)
    """
    try:
        msg = json.loads(text)
    except (ValueError, RecursionError):       # RecursionError: a deeply nested array
        return None
    if not isinstance(msg, dict) or not isinstance(msg.get("t"), str) or len(msg["t"]) > _REPORT_STR:
        return None
    out = {}
    for k, v in msg.items():
        if len(out) == _REPORT_KEYS:
            break
        if isinstance(k, str) and len(k) <= _REPORT_STR and k != "client":
            v = _report_value(v)
            if v is not None:
                out[k] = v
    return out


def _valid_key(key: str) -> bool:
    """RFC 6455 4.2.1: the key is the base64 of 16 bytes (24 ASCII characters)."""
    if len(key) != 24 or not key.isascii():
        return False
    try:
        return len(base64.b64decode(key, validate=True)) == 16
    except ValueError:
        return False


class _Viewer:
    """State of one connected viewer; dropped when it leaves (only a summary tuple stays)."""

    __slots__ = ("id", "conn", "ready", "waiting_keyframe", "first_frame", "frames_sent", "skips", "avatar_sent",
                 "window_start", "window_count")

    def __init__(self, vid: int, conn: ServerConnection):
        self.id, self.conn = vid, conn
        self.ready = False                  # avatar and header written: stream packets may follow
        self.waiting_keyframe = True
        self.first_frame: int | None = None
        self.frames_sent = self.skips = 0
        self.avatar_sent = False
        self.window_start, self.window_count = 0.0, 0


class LiveServer:
    """HTTP + WebSocket server on 127.0.0.1: the page at ``/``, the stream at ``/ws`` (module docstring).

    ``LiveServer(page_html, avatar, config, values)`` loops ``values`` (T, C) at ``config.fps``;
    ``LiveServer(page_html, avatar, config, source=...)`` takes the frames from a frame source.
    Clients answer each painted frame with ``{"t": "painted", "seq": ...}``: the server keeps a
    bounded sample of send-to-painted latencies and the last reports (:attr:`reports`).

    Use :meth:`start` / :meth:`stop` (a background thread) or :meth:`run` (blocking).
    """

    def __init__(self, page_html: str, avatar: bytes, config: StreamConfig, values=None, *, source=None,
                 host: str = "127.0.0.1", port: int = 0, limits: ServerLimits | None = None):
        if host not in LOOPBACK:
            raise ValueError(f"host must be a loopback address {LOOPBACK}; got {host!r}")
        if (values is None) == (source is None):
            raise ValueError("give either values (T, C) to loop or a frame source, not both or neither")
        if source is None:
            source = ScriptedSource(values, config.fps)
            if source.values.shape[1] != config.n_channels:
                raise ValueError(f"values must have shape (T >= 1, {config.n_channels}); got {source.values.shape}")
        for attr in ("fps", "next_frame"):
            if not hasattr(source, attr):
                raise TypeError(f"a frame source needs 'fps' and 'next_frame()' (module docstring); "
                                f"{type(source).__name__} has no {attr!r}")
        if not (math.isfinite(float(source.fps)) and abs(float(source.fps) - config.fps) <= 0.5):
            raise ValueError(f"the frame source runs at {source.fps} fps but the stream header says {config.fps}: "
                             "make StreamConfig.fps the source's rate")
        if not (isinstance(port, int) and 0 <= port <= 65535):
            raise ValueError(f"port must be an integer in [0, 65535]; got {port!r}")
        self.page = page_html.encode("utf-8")
        self.avatar = bytes(avatar)
        self._avatar_crc = self.avatar[-4:][::-1].hex()
        self.config = config
        self.source = source
        self.limits = limits or ServerLimits()
        self.header = encode_stream_header(config)
        self.host, self.port = host, port
        self.token = secrets.token_urlsafe(16)
        self.reports: collections.deque = collections.deque(maxlen=self.limits.reports_kept)
        self.history: collections.deque = collections.deque(maxlen=self.limits.history_kept)
        self.counters: collections.Counter = collections.Counter()
        self.close_codes: collections.Counter = collections.Counter()
        self.frames_produced = self.frames_found = 0
        self.source_ended = threading.Event()
        self.source_error: str | None = None
        self._viewers: dict[int, _Viewer] = {}
        self._tcp_open = 0
        self._latency = _Reservoir(self.limits.latency_samples)
        self._read_latency = _Reservoir(self.limits.latency_samples)
        # seq -> (send time, frame number, values, read time or None) of the last 128 frames
        self._ring: list = [None] * _SEQ_MOD
        self._lock = threading.Lock()
        self._loop: asyncio.AbstractEventLoop | None = None
        self._thread: threading.Thread | None = None
        self._ready = threading.Event()
        self._stop: asyncio.Event | None = None
        self._start_error: BaseException | None = None

    # ---- addresses

    @property
    def _hostname(self) -> str:
        return "[::1]" if self.host == "::1" else "127.0.0.1" if self.host == "localhost" else self.host

    @property
    def url(self) -> str:
        return f"http://{self._hostname}:{self.port}/"

    @property
    def ws_url(self) -> str:
        """The stream's address for a non-browser client (no Origin header): carries the token."""
        return f"ws://{self._hostname}:{self.port}/ws?token={self.token}"

    def _names(self) -> list[str]:
        names = ["[::1]"] if self.host == "::1" else ["127.0.0.1", "localhost"]
        return [f"{n}:{self.port}" for n in names] + (names if self.port == 80 else [])

    # ---- public control

    def start(self, timeout_s: float = 10.0) -> "LiveServer":
        self._thread = threading.Thread(target=self._thread_main, daemon=True, name="telepresence-server")
        self._thread.start()
        if not self._ready.wait(timeout_s):
            raise RuntimeError(f"telepresence server did not start within {timeout_s} s")
        if self._start_error is not None:
            raise self._start_error
        return self

    def _thread_main(self):
        try:
            asyncio.run(self._main(None))
        except BaseException as exc:  # noqa: BLE001 - handed to start()'s caller
            self._start_error = exc
            self._ready.set()

    def run(self, seconds: float | None = None) -> None:
        """Serve in this thread until Ctrl-C, :meth:`stop`, the source's end, or for ``seconds``."""
        asyncio.run(self._main(seconds))

    def stop(self) -> None:
        if self._loop is not None and self._stop is not None:
            try:
                self._loop.call_soon_threadsafe(self._stop.set)
            except RuntimeError:                 # the loop has already finished
                pass
        if self._thread is not None:
            self._thread.join(15)

    def drop_clients(self) -> int:
        """Close every WebSocket abruptly (no close frame), as a lost connection; returns the count."""
        viewers = list(self._viewers.values())
        if self._loop is not None:
            for v in viewers:
                self._loop.call_soon_threadsafe(v.conn.transport.abort)
        return len(viewers)

    def recent_frames(self) -> list[tuple[int, float]]:
        """(frame number, ``time.monotonic()`` when it was written to the viewers) of the last 128 frames."""
        with self._lock:
            return sorted((e[1], e[0]) for e in self._ring if e is not None)

    def stats(self) -> dict:
        counters = dict(self.counters)         # one C-level copy: the loop thread may add a key meanwhile
        with self._lock:
            live = sorted((v.id, v.first_frame) for v in list(self._viewers.values()))
            history = sorted([(h["id"], h["first_frame"]) for h in self.history] + live)
            latency = self._latency.summary_ms()
            return {
                "connections": counters.get("viewers", 0), "clients_now": len(self._viewers),
                "tcp_open": self._tcp_open,
                "frames_produced": self.frames_produced, "frames_found": self.frames_found,
                # frames a self-pacing source read too late to track (telepresence.sender)
                "frames_skipped": int(getattr(self.source, "frames_skipped", 0)),
                "painted_acks": self._latency.n, "avatar_sends": counters.get("avatar_sends", 0),
                # the first frame number each viewer got (a keyframe), the last finished ones and those connected
                "first_frames": [f for _, f in history],
                "keyframe_skips": counters.get("keyframe_skips", 0),
                "reports": counters.get("reports", 0), "reports_dropped": counters.get("reports_dropped", 0),
                "refused": {k[8:]: n for k, n in counters.items() if k.startswith("refused_")},
                "close_codes": {str(k): n for k, n in sorted(self.close_codes.items(), key=lambda kv: str(kv[0]))},
                "latency_ms": latency,
                # frame read -> painted report, when the source says when it read each frame
                "read_to_painted_ms": self._read_latency.summary_ms(),
                "source_ended": self.source_ended.is_set(), "source_error": self.source_error,
            }

    # ---- internals: server

    async def _main(self, seconds):
        self._loop = asyncio.get_running_loop()
        self._stop = asyncio.Event()
        family = socket.AF_INET6 if self.host == "::1" else socket.AF_INET
        sock = socket.create_server((self._hostname.strip("[]"), self.port), family=family,
                                    backlog=min(1024, self.limits.max_connections))
        self.port = sock.getsockname()[1]
        lim = self.limits
        names = [n.lower() for n in self._names()]
        self._hosts = frozenset(names)
        self._origins = [f"http://{n}" for n in names]
        executor = concurrent.futures.ThreadPoolExecutor(1, thread_name_prefix="telepresence-source")
        server = await serve(
            self._handler, sock=sock, origins=[*self._origins, None], process_request=self._process_request,
            compression=None,               # tiny binary packets: deflate state per viewer costs ~64 KB for nothing
            server_header=None, open_timeout=lim.open_timeout_s, close_timeout=lim.close_timeout_s,
            ping_interval=lim.ping_interval_s, ping_timeout=lim.ping_timeout_s, max_size=lim.max_message_bytes,
            max_queue=16, write_limit=lim.write_limit_bytes, logger=_ws_log, create_connection=self._connection_class())
        self._ready.set()
        producer = asyncio.create_task(self._produce(executor))
        try:
            waits = [asyncio.ensure_future(self._stop.wait()), producer]
            done, _ = await asyncio.wait(waits, timeout=seconds, return_when=asyncio.FIRST_COMPLETED)
            waits[0].cancel()
        finally:
            producer.cancel()
            server.close()
            await server.wait_closed()
            executor.shutdown(wait=False, cancel_futures=True)
            close = getattr(self.source, "close", None)
            if callable(close):
                close()

    def _connection_class(self):
        owner = self

        class Connection(ServerConnection):
            """Counts open TCP connections; one over :attr:`ServerLimits.max_connections` is closed at once."""

            def connection_made(self, transport):
                super().connection_made(transport)
                owner._tcp_open += 1
                if owner._tcp_open > owner.limits.max_connections:
                    owner.counters["refused_connections"] += 1
                    transport.abort()
                    return
                sock = transport.get_extra_info("socket")
                if sock is not None:
                    sock.setsockopt(socket.SOL_SOCKET, socket.SO_SNDBUF, owner.limits.socket_send_bytes)

            def connection_lost(self, exc):
                owner._tcp_open -= 1
                super().connection_lost(exc)

        return Connection

    def _response(self, status: int, body: bytes, ctype: str) -> Response:
        st = http.HTTPStatus(status)
        headers = Headers([("Content-Type", ctype), ("Content-Length", str(len(body))), ("Cache-Control", "no-store"),
                           ("X-Content-Type-Options", "nosniff"), ("Referrer-Policy", "no-referrer"),
                           ("Connection", "close")])
        return Response(st.value, st.phrase, headers, body)

    def _refuse(self, status: int, why: str, counter: str) -> Response:
        self.counters[f"refused_{counter}"] += 1
        return self._response(status, why.encode() + b"\n", "text/plain; charset=utf-8")

    def _process_request(self, conn: ServerConnection, request) -> Response | None:
        """Every request, page or WebSocket: Host, then path; for /ws Origin or token, and the viewer limit."""
        hosts = request.headers.get_all("Host")
        if len(hosts) != 1 or hosts[0].lower() not in self._hosts:
            return self._refuse(421, f"this server answers only to {' or '.join(sorted(self._hosts))}", "host")
        if getattr(request, "method", "GET") != "GET":     # websockets < 17 refuses other methods itself
            return self._refuse(405, "only GET", "method")
        parts = urlsplit(request.path)
        if parts.path == "/ws":
            origins = request.headers.get_all("Origin")
            if len(origins) > 1:
                return self._refuse(400, "more than one Origin header", "origin")
            if origins and origins[0] not in self._origins:
                return self._refuse(403, "WebSocket refused: only the page's own origin may connect", "origin")
            if not origins:
                token = parse_qs(parts.query).get("token", [""])[0]
                if not hmac.compare_digest(token.encode(), self.token.encode()):
                    return self._refuse(403, "WebSocket refused: a client without an Origin header needs the token "
                                             "printed at start (ws://.../ws?token=...)", "token")
            keys = request.headers.get_all("Sec-WebSocket-Key")
            if len(keys) == 1 and not _valid_key(keys[0]):       # websockets < 16 answers 500 with a traceback
                return self._refuse(400, "Sec-WebSocket-Key must be 16 bytes in base64", "handshake")
            if len(self._viewers) >= self.limits.max_viewers:
                return self._refuse(503, f"{self.limits.max_viewers} viewers already", "busy")
            return None                      # the library checks the rest of the handshake (400/426)
        if parts.path in ("/", "/index.html"):
            return self._response(200, self.page, "text/html; charset=utf-8")
        if parts.path == "/favicon.ico":     # the browser asks by itself; a 404 would be a console error
            return self._response(204, b"", "image/x-icon")
        return self._response(404, b"not found\n", "text/plain; charset=utf-8")

    async def _handler(self, conn: ServerConnection):
        with self._lock:
            self.counters["viewers"] += 1
            viewer = _Viewer(self.counters["viewers"], conn)
        self._viewers[viewer.id] = viewer
        try:
            have = parse_qs(urlsplit(conn.request.path).query).get("have", [""])[0]
            # a reconnecting page that names this package's CRC-32 already has it: not sent again
            if have.lower() != self._avatar_crc:
                await conn.send(self.avatar)
                viewer.avatar_sent = True
                self.counters["avatar_sends"] += 1
            await conn.send(self.header)
            viewer.ready = True
            log.debug("telepresence: viewer %d connected (avatar %s)", viewer.id,
                      "sent" if viewer.avatar_sent else "cached by the client")
            async for message in conn:
                if not self._on_message(viewer, message):
                    await conn.close(1008, "more messages than the report limit")
                    break
        except ConnectionClosed:
            pass
        finally:
            self._viewers.pop(viewer.id, None)
            # the code the server sent (a protocol error: 1002, 1007, 1009...), else the client's, else none
            sent, rcvd = conn.protocol.close_sent, conn.protocol.close_rcvd
            code = sent.code if sent is not None else rcvd.code if rcvd is not None else "abort"
            with self._lock:
                self.close_codes[code] += 1
                self.history.append({"id": viewer.id, "first_frame": viewer.first_frame, "avatar_sent":
                                     viewer.avatar_sent, "frames": viewer.frames_sent, "skips": viewer.skips,
                                     "close_code": code})
            log.debug("telepresence: viewer %d gone after %d frames", viewer.id, viewer.frames_sent)

    def _on_message(self, viewer: _Viewer, message) -> bool:
        """Record one client message; False when the client is over its message rate."""
        now = time.monotonic()
        if now - viewer.window_start >= 1.0:
            viewer.window_start, viewer.window_count = now, 0
        viewer.window_count += 1
        if viewer.window_count > self.limits.max_reports_per_s:
            self.counters["refused_report_rate"] += 1
            return False
        msg = parse_report(message) if isinstance(message, str) else None
        with self._lock:
            if msg is None:
                self.counters["reports_dropped"] += 1
                return True
            self.counters["reports"] += 1
            msg["client"] = viewer.id
            seq = msg.get("seq")
            if msg["t"] == "painted" and isinstance(seq, int) and 0 <= seq < _SEQ_MOD and self._ring[seq] is not None:
                t_sent, frame_no, values, t_read = self._ring[seq]
                if viewer.first_frame is not None and frame_no >= viewer.first_frame:
                    self._latency.add(now - t_sent)
                    if t_read is not None:
                        self._read_latency.add(now - t_read)
                    msg["frame"], msg["sent_values"] = frame_no, list(values)
            self.reports.append(msg)
        return True

    # ---- internals: frames

    async def _produce(self, executor):
        loop = asyncio.get_running_loop()
        enc = StreamEncoder(self.config)
        period = 1.0 / float(self.source.fps)
        paced = bool(getattr(self.source, "paces_itself", False))
        n_ch = self.config.n_channels
        last = None
        t_next = time.monotonic()
        i = 0
        inline = type(self.source) is ScriptedSource     # a table lookup: no thread hop needed
        while True:
            try:
                item = self.source.next_frame() if inline else await loop.run_in_executor(executor, self.source.next_frame)
                if item is None:
                    log.info("telepresence: the frame source ended after %d frames", i)
                    break
                values, found = item[0], item[1]
                t_read = float(item[2]) if len(item) > 2 and item[2] is not None else None
                if values is None:
                    if last is None:
                        raise ValueError("the first frame has no values (None means: repeat the previous row)")
                    values = last
                v = np.asarray(values, np.int64)
                if v.shape != (n_ch,):
                    raise ValueError(f"the frame source gave values of shape {v.shape}; the stream needs ({n_ch},)")
                packet = enc.encode(v)
            except asyncio.CancelledError:
                raise
            except Exception as exc:  # noqa: BLE001 - a broken source ends the frames, not the server
                self.source_error = f"{type(exc).__name__}: {exc}"
                log.error("telepresence: the frame source failed at frame %d: %s", i, self.source_error)
                break
            last = v
            now = time.monotonic()
            with self._lock:
                self.frames_produced += 1
                self.frames_found += bool(found)
                self._ring[packet[0] & 0x7F] = (now, i, tuple(int(x) for x in v), t_read)
            self._fan_out(packet, i)
            i += 1
            if not paced:
                t_next += period
                delay = t_next - time.monotonic()
                if delay < -_CATCH_UP_S:        # far behind (a slow source): no burst of stale frames
                    t_next, delay = time.monotonic(), 0.0
                await asyncio.sleep(max(0.0, delay))
        self.source_ended.set()

    def _fan_out(self, packet: bytes, frame_no: int) -> None:
        """Write one packet to every viewer that is synchronised and not behind."""
        key = bool(packet[0] & 0x80)
        slow = self.limits.slow_bytes
        targets = []
        for v in list(self._viewers.values()):
            if not v.ready:
                continue
            behind = v.conn.transport.get_write_buffer_size() > slow
            if v.waiting_keyframe:
                if not key or behind:
                    continue
                v.waiting_keyframe = False
                if v.first_frame is None:
                    v.first_frame = frame_no
            elif behind:                        # skip to the next keyframe instead of buffering
                v.waiting_keyframe = True
                v.skips += 1
                self.counters["keyframe_skips"] += 1
                continue
            v.frames_sent += 1
            targets.append(v.conn)
        broadcast(targets, packet)

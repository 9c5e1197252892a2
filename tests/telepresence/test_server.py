"""workbench.telepresence.server against hostile clients, on 127.0.0.1 only.

The server runs in its own process (``workbench.telepresence.bench.ServerProcess``) so that its
memory (VmRSS) and log are its own. Malformed handshakes and frames are written with plain
sockets (a WebSocket library will not send them). Every case asserts the HTTP status or close
code, the server's memory or counters, no traceback in its log, and that a fresh viewer gets
the avatar, the header and a decodable stream afterwards.
"""
from __future__ import annotations

import asyncio
import base64
import json
import os
import re
import select
import shutil
import socket
import struct
import subprocess
import sys
import threading
import time
import urllib.error
import urllib.request

import numpy as np
import pytest

from workbench.telepresence.bench import ServerProcess
from workbench import telepresence as tp
from workbench.telepresence.server import LiveServer, ServerLimits, parse_report

CHROMIUM = shutil.which("chromium") or shutil.which("chromium-browser")
LIMITS = dict(ping_interval_s=2.0, ping_timeout_s=2.0, close_timeout_s=1.0)
MAX_MESSAGE = ServerLimits().max_message_bytes
_WS_MAJOR = int(__import__("websockets").__version__.split(".")[0])


@pytest.fixture(scope="module")
def server(tmp_path_factory):
    # keyframe every 5 frames: a fresh viewer is synchronised within 0.2 s
    with ServerProcess(tmp_path_factory.mktemp("srv") / "server.log", keyframe_interval=5, **LIMITS) as srv:
        yield srv
    assert "Traceback" not in srv.stderr_path.read_text()


# ----------------------------------------------------------------------------- raw client


def _request(port: int, *, origin: str | None = "own", host: str | None = None, key: str | None = None,
             path: str = "/ws", extra: str = "", version: str = "13") -> bytes:
    key = key if key is not None else base64.b64encode(os.urandom(16)).decode()
    lines = [f"GET {path} HTTP/1.1", f"Host: {host or f'127.0.0.1:{port}'}", "Upgrade: websocket",
             "Connection: Upgrade", f"Sec-WebSocket-Key: {key}", f"Sec-WebSocket-Version: {version}"]
    if origin is not None:
        lines.append(f"Origin: {f'http://127.0.0.1:{port}' if origin == 'own' else origin}")
    return ("\r\n".join(lines) + "\r\n" + extra + "\r\n").encode("utf-8")


def _frame(op: int, payload: bytes = b"", fin: bool = True, rsv: int = 0, mask: bool = True,
           length: int | None = None) -> bytes:
    """One client frame; ``length`` overrides the length field (the payload is still what is sent)."""
    n = len(payload) if length is None else length
    b0 = (0x80 if fin else 0) | (rsv << 4) | op
    m = 0x80 if mask else 0
    if n < 126:
        head = struct.pack("!BB", b0, m | n)
    elif n < 1 << 16:
        head = struct.pack("!BBH", b0, m | 126, n)
    else:
        head = struct.pack("!BBQ", b0, m | 127, n)
    if not mask:
        return head + payload
    key = os.urandom(4)
    data = (np.frombuffer(payload, np.uint8) ^ np.resize(np.frombuffer(key, np.uint8), len(payload))).tobytes()
    return head + key + data


def _server_frames(data: bytes) -> list[tuple[int, bytes]]:
    """(opcode, payload) of the complete unmasked server frames in ``data``."""
    out, i = [], 0
    while i + 2 <= len(data):
        op, n = data[i] & 0x0F, data[i + 1] & 0x7F
        j = i + 2
        if n == 126:
            if j + 2 > len(data):
                break
            n, j = struct.unpack("!H", data[j:j + 2])[0], j + 2
        elif n == 127:
            if j + 8 > len(data):
                break
            n, j = struct.unpack("!Q", data[j:j + 8])[0], j + 8
        if j + n > len(data):
            break
        out.append((op, data[j:j + n]))
        i = j + n
    return out


class Raw:
    """A plain-socket client: sends a request, reads the status, then frames until the close."""

    def __init__(self, port: int, request: bytes, rcvbuf: int | None = None):
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_STREAM)
        if rcvbuf:
            self.sock.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, rcvbuf)
        self.sock.settimeout(5)
        self.sock.connect(("127.0.0.1", port))
        self.sock.sendall(request)
        self.buf = b""
        while b"\r\n\r\n" not in self.buf:
            chunk = self.sock.recv(65536)
            if not chunk:
                break
            self.buf += chunk
        head, _, self.buf = self.buf.partition(b"\r\n\r\n")
        self.head = head.decode("latin-1")
        m = re.match(r"HTTP/1\.1 (\d{3})", self.head)
        self.status = int(m.group(1)) if m else None

    def _recv(self, end: float) -> bool:
        """One more chunk into ``buf`` before ``end``; False when none came (time out, or the TCP close)."""
        if not select.select([self.sock], [], [], max(end - time.monotonic(), 0))[0]:
            return False
        try:
            chunk = self.sock.recv(65536)
        except (ConnectionResetError, OSError):
            return False
        if not chunk:
            return False
        self.buf += chunk
        return True

    def read_all(self, timeout: float = 3.0) -> bytes:
        """Everything until the server closes the TCP connection (or ``timeout``)."""
        end = time.monotonic() + timeout
        while time.monotonic() < end and self._recv(end):
            pass
        return self.buf

    def _close_frame(self) -> int | None:
        for op, payload in _server_frames(self.buf):
            if op == 0x8:
                return struct.unpack("!H", payload[:2])[0] if len(payload) >= 2 else 1005
        return None

    def close_code(self, timeout: float = 3.0) -> int | None:
        """The code of the server's close frame (None: no close frame before the TCP close)."""
        end = time.monotonic() + timeout
        while (code := self._close_frame()) is None and time.monotonic() < end and self._recv(end):
            pass
        return code

    def send(self, data: bytes) -> bool:
        try:
            self.sock.sendall(data)
            return True
        except (BrokenPipeError, ConnectionResetError):
            return False

    def close(self):
        self.sock.close()


def _fresh_viewer(srv, n_packets: int = 4):
    """A well-behaved viewer: the avatar, the stream header, then packets from a keyframe on that decode."""
    from websockets.sync.client import connect

    with connect(f"ws://127.0.0.1:{srv.port}/ws", origin=srv.origin, compression=None, open_timeout=10,
                 max_size=1 << 20) as ws:
        assert ws.recv(timeout=10) == srv.avatar
        cfg = tp.decode_stream_header(ws.recv(timeout=10))
        dec = tp.StreamDecoder(cfg)
        frames = [dec.feed(ws.recv(timeout=5)) for _ in range(n_packets)]
    assert frames[0] is not None and frames[0].keyframe
    assert all(f is not None for f in frames)
    return frames


def _rss_mb(srv, settle_s: float = 0.5) -> float:
    time.sleep(settle_s)
    return srv.stats()["rss_kb"] / 1024


def _idle_stats(srv, timeout_s: float = 5.0) -> dict:
    """The server's stats once every client has gone (closing handshakes finish asynchronously)."""
    end = time.monotonic() + timeout_s
    st = srv.stats()
    while time.monotonic() < end and (st["clients_now"] or st["tcp_open"]):
        time.sleep(0.1)
        st = srv.stats()
    return st


def _no_traceback(srv):
    assert "Traceback" not in srv.stderr(), srv.stderr()[-3000:]


# ----------------------------------------------------------------------------- who may connect


@pytest.mark.parametrize("origin", ["https://evil.example", "null", "http://127.0.0.1:1", "http://localhost.evil.example",
                                    "http://127.0.0.1"])
def test_foreign_origin_gets_no_upgrade_and_no_stream_bytes(server, origin):
    before = server.stats()["avatar_sends"]
    c = Raw(server.port, _request(server.port, origin=origin))
    body = c.read_all(2)
    c.close()
    assert c.status == 403
    assert b"WBAV" not in body and b"WBES" not in body and len(body) < 200
    assert server.stats()["avatar_sends"] == before
    _fresh_viewer(server)


def test_dns_rebinding_and_missing_origin(server):
    p = server.port
    c = Raw(p, f"GET / HTTP/1.1\r\nHost: evil.example:{p}\r\n\r\n".encode())
    assert c.status == 421 and b"<title>" not in c.read_all(2)
    c = Raw(p, _request(p, host=f"evil.example:{p}", origin=f"http://evil.example:{p}"))
    assert c.status == 421 and b"WBAV" not in c.read_all(2)
    c = Raw(p, _request(p, origin=None))                              # no Origin, no token
    assert c.status == 403 and b"WBAV" not in c.read_all(2)
    c = Raw(p, _request(p, origin=None, path="/ws?token=wrong"))
    assert c.status == 403
    c = Raw(p, _request(p, origin=None, path=f"/ws?token={server.token}"))   # a non-browser client with the token
    assert c.status == 101
    c.close()
    c = Raw(p, _request(p, origin="own", extra="Origin: https://evil.example\r\n"))   # two Origin headers
    assert c.status == 400
    c = Raw(p, _request(p, origin=f"http://localhost:{p}", host=f"localhost:{p}"))
    assert c.status == 101
    c.close()
    _fresh_viewer(server)
    _no_traceback(server)


def test_page_favicon_and_unknown_paths(server):
    p = server.port
    with urllib.request.urlopen(f"http://127.0.0.1:{p}/", timeout=5) as r:
        assert r.status == 200 and b"<title>bench</title>" in r.read()
    with urllib.request.urlopen(f"http://127.0.0.1:{p}/favicon.ico", timeout=5) as r:
        assert r.status == 204
    with pytest.raises(urllib.error.HTTPError, match="404"):
        urllib.request.urlopen(f"http://127.0.0.1:{p}/nothing", timeout=5)
    c = Raw(p, f"POST / HTTP/1.1\r\nHost: 127.0.0.1:{p}\r\nContent-Length: 5\r\n\r\nhello".encode())
    assert c.status != 200 and b"<title>" not in c.read_all(2)
    c = Raw(p, f"GET /ws HTTP/1.1\r\nHost: 127.0.0.1:{p}\r\nOrigin: http://127.0.0.1:{p}\r\n\r\n".encode())
    assert c.status == 426                                            # /ws without the upgrade
    _no_traceback(server)


# ----------------------------------------------------------------------------- malformed handshakes


@pytest.mark.parametrize("case", ["non_ascii_key", "short_key", "no_key", "version_12", "no_upgrade", "long_header",
                                  "many_headers", "garbage_line", "http_2"])
def test_malformed_handshake_is_a_4xx_without_traceback(server, case):
    p = server.port
    req = {
        "non_ascii_key": lambda: _request(p, key="dGhlIHNhbXBsZSBub25jZQ\u00e9\u00e9=="),
        "short_key": lambda: _request(p, key="c2hvcnQ="),
        "no_key": lambda: _request(p).replace(b"Sec-WebSocket-Key", b"X-Nothing"),
        "version_12": lambda: _request(p, version="12"),
        "no_upgrade": lambda: _request(p).replace(b"Upgrade: websocket\r\n", b""),
        "long_header": lambda: _request(p, extra="X-Long: " + "a" * 9000 + "\r\n"),
        "many_headers": lambda: _request(p, extra="".join(f"X-{i}: {i}\r\n" for i in range(200))),
        "garbage_line": lambda: b"\xff\xfe GARBAGE\r\n\r\n",
        "http_2": lambda: _request(p).replace(b"HTTP/1.1", b"HTTP/2.0", 1),
    }[case]()
    c = Raw(p, req)
    rest = c.read_all(2)
    c.close()
    assert c.status != 101 and b"WBAV" not in rest
    # an unparseable request line is closed unanswered; so are overlong headers before websockets 17 (431 since)
    unanswered = ("garbage_line", "http_2") + (("long_header", "many_headers") if _WS_MAJOR < 17 else ())
    if case not in unanswered:
        assert c.status is not None and 400 <= c.status < 500, c.head
    _no_traceback(server)
    _fresh_viewer(server)


# ----------------------------------------------------------------------------- malformed frames


_BAD_FRAMES = {
    "reserved_opcode_3": (_frame(0x3, b"x"), 1002),
    "reserved_control_opcode_11": (_frame(0xB, b"x"), 1002),
    "rsv1": (_frame(0x1, b"{}", rsv=4), 1002),
    "rsv2": (_frame(0x2, b"x", rsv=2), 1002),
    "rsv3": (_frame(0x2, b"x", rsv=1), 1002),
    "stray_continuation": (_frame(0x0, b"x"), 1002),
    "unmasked": (_frame(0x1, b"{}", mask=False), 1002),
    "invalid_utf8": (_frame(0x1, b'{"t": "\xff\xfe"}'), 1007),
    "invalid_utf8_across_fragments": (_frame(0x1, b'{"t": "\xe2', fin=False) + _frame(0x0, b'\x28\xa1"}'), 1007),
    "long_ping": (_frame(0x9, b"p" * 126), 1002),
    "fragmented_ping": (_frame(0x9, b"p", fin=False), 1002),
    "close_code_999": (_frame(0x8, struct.pack("!H", 999)), 1002),
    "close_code_1005": (_frame(0x8, struct.pack("!H", 1005)), 1002),
    "close_one_byte": (_frame(0x8, b"\x03"), 1002),
    "close_bad_utf8_reason": (_frame(0x8, struct.pack("!H", 1000) + b"\xff"), 1007),
    "length_2_pow_63": (_frame(0x2, b"", length=1 << 63), (1002, 1009)),
    "message_over_cap": (_frame(0x1, b"x" * (MAX_MESSAGE + 1)), 1009),
    "text_then_binary_in_fragments": (_frame(0x1, b"{", fin=False) + _frame(0x2, b"}"), 1002),
}


@pytest.mark.parametrize("case", list(_BAD_FRAMES))
def test_malformed_frame_is_closed_with_its_code(server, case):
    data, want = _BAD_FRAMES[case]
    c = Raw(server.port, _request(server.port))
    assert c.status == 101
    c.send(data)
    code = c.close_code()
    c.close()
    assert code in (want if isinstance(want, tuple) else (want,)), (case, code)
    _no_traceback(server)
    _fresh_viewer(server, 2)


def test_ping_inside_fragments_keeps_the_message(server):
    before = server.stats()["reports"]
    c = Raw(server.port, _request(server.port))
    assert c.status == 101
    c.send(_frame(0x1, b'{"t": "fr', fin=False) + _frame(0x9, b"ping-1") + _frame(0x0, b'agment"}'))
    end = time.monotonic() + 3
    while time.monotonic() < end and not any(op == 0xA for op, _ in _server_frames(c.buf)):
        c.read_all(0.2)
    pongs = [p for op, p in _server_frames(c.buf) if op == 0xA]
    assert pongs[:1] == [b"ping-1"]
    assert not any(op == 0x8 for op, _ in _server_frames(c.buf))       # still open
    c.send(_frame(0x8, struct.pack("!H", 1000)))
    assert c.close_code() == 1000
    c.close()
    assert server.stats()["reports"] == before + 1


# ----------------------------------------------------------------------------- floods


def test_never_ending_fragments_closed_1009_memory_bounded(server):
    rss0 = _rss_mb(server)
    c = Raw(server.port, _request(server.port))
    assert c.status == 101
    chunk, sent, code = b"y" * 1000, 0, None
    c.sock.setblocking(False)
    first = True
    while sent < 20 << 20:                           # at most 20 MiB; the server must close long before
        try:
            c.sock.sendall(_frame(0x2 if first else 0x0, chunk, fin=False))
        except (BlockingIOError, BrokenPipeError, ConnectionResetError):
            pass
        first = False
        sent += len(chunk)
        try:
            data = c.sock.recv(65536)
            c.buf += data
        except BlockingIOError:
            pass
        if any(op == 0x8 for op, _ in _server_frames(c.buf)):
            break
    c.sock.setblocking(True)
    code = c.close_code()
    c.close()
    assert code == 1009
    assert sent < 4 << 20, f"the server let {sent} bytes of one message through"
    assert _rss_mb(server, 1.0) - rss0 <= 10
    _fresh_viewer(server)


def test_report_floods_closed_and_bounded(server):
    rss0 = _rss_mb(server)
    st0 = server.stats()
    # 150 reports of 63 KB (the old server kept them all): the first is over the cap
    c = Raw(server.port, _request(server.port))
    for _ in range(150):
        if not c.send(_frame(0x1, json.dumps({"t": "x", "pad": "a" * 63_000}).encode())):
            break
    assert c.close_code() == 1009
    c.close()
    # reports under the cap as fast as the socket takes them: closed for the rate (1008)
    report = json.dumps({"t": "painted", **{f"k{i:03d}": "v" * 12 for i in range(160)}}).encode()
    assert len(report) < MAX_MESSAGE
    c = Raw(server.port, _request(server.port))
    for _ in range(1000):
        if not c.send(_frame(0x1, report)):
            break
    assert c.close_code() == 1008
    c.close()

    # five clients just under the rate limit for 2 s: every report recorded, only a bounded tail kept
    def paced(n):
        cl = Raw(server.port, _request(server.port))
        for _ in range(n):
            cl.send(_frame(0x1, report))
            time.sleep(1 / 90)
        cl.send(_frame(0x8, struct.pack("!H", 1000)))
        cl.close_code()
        cl.close()

    threads = [threading.Thread(target=paced, args=(180,)) for _ in range(5)]
    for t in threads:
        t.start()
    for t in threads:
        t.join(30)
    st = _idle_stats(server)
    assert st["reports"] - st0["reports"] >= 5 * 170
    assert st["reports_kept"] <= ServerLimits().reports_kept and st["clients_now"] == 0
    assert st["refused"].get("report_rate", 0) >= 1
    assert _rss_mb(server, 1.0) - rss0 <= 20
    _fresh_viewer(server)
    _no_traceback(server)


def test_500_connect_disconnects_leave_no_memory(server):
    from websockets.sync.client import connect

    def churn(n):
        for i in range(n):
            kind = i % 3
            if kind == 0:                                     # a polite viewer: header, then close 1000
                with connect(f"ws://127.0.0.1:{server.port}/ws", origin=server.origin, compression=None,
                             max_size=1 << 20) as ws:
                    ws.recv(timeout=5)
                    ws.recv(timeout=5)
            elif kind == 1:                                   # handshake, then the TCP connection drops
                c = Raw(server.port, _request(server.port))
                assert c.status == 101
                c.sock.setsockopt(socket.SOL_SOCKET, socket.SO_LINGER, struct.pack("ii", 1, 0))
                c.close()
            else:                                             # half a request, then gone
                s = socket.create_connection(("127.0.0.1", server.port))
                s.sendall(b"GET /ws HTTP/1.1\r\nHost: 127.0.0.1:")
                s.close()

    churn(60)                                                 # warm-up: the allocator's pools
    rss0 = _rss_mb(server, 1.0)
    t0 = time.monotonic()
    churn(500)
    took = time.monotonic() - t0
    st = _idle_stats(server)
    growth = _rss_mb(server, 0.5) - rss0
    assert st["clients_now"] == 0 and st["tcp_open"] == 0
    assert st["history_kept"] <= ServerLimits().history_kept
    assert growth <= 2, f"server memory grew {growth:.2f} MB over 500 connect/disconnects ({took:.1f} s)"
    _fresh_viewer(server)
    _no_traceback(server)


# ----------------------------------------------------------------------------- slow and many viewers


def test_stalled_viewer_is_bounded_and_dropped_while_others_keep_the_rate(server):
    # a viewer that never reads (and never answers a ping), with a tiny receive window
    timeouts0 = server.stats()["close_codes"].get("1011", 0)
    stalled = Raw(server.port, _request(server.port), rcvbuf=2048)
    assert stalled.status == 101
    end = time.monotonic() + 3
    while time.monotonic() < end and server.stats()["clients_now"] == 0:    # its handler starts after the 101
        time.sleep(0.05)
    rss0 = _rss_mb(server, 0.2)
    t0 = time.monotonic()
    frames = _fresh_viewer(server, 25)                   # one second of stream meanwhile
    assert time.monotonic() - t0 < 3.0 and len(frames) == 25
    # the keepalive (2 s + 2 s here) closes it; the close handshake times out after 1 s
    end = time.monotonic() + 10
    while time.monotonic() < end and server.stats()["clients_now"] > 0:
        time.sleep(0.2)
    st = server.stats()
    assert st["clients_now"] == 0, st
    assert st["close_codes"].get("1011", 0) >= timeouts0 + 1        # keepalive ping timeout
    assert _rss_mb(server) - rss0 <= 2
    stalled.close()
    _fresh_viewer(server)


class _FakeTransport:
    def __init__(self):
        self.buffered = 0

    def get_write_buffer_size(self):
        return self.buffered


class _FakeConn:
    def __init__(self):
        self.transport = _FakeTransport()
        self.got: list = []


def test_behind_viewer_skips_to_the_next_keyframe(monkeypatch):
    """The fan-out alone: a viewer over slow_bytes gets nothing until a keyframe after it caught up."""
    import workbench.telepresence.server as server_mod

    cfg = tp.StreamConfig(fps=25, keyframe_interval=10)
    anim = tp.scripted_animation(25)
    values = tp.quantize(cfg, anim.weights, anim.pose_deg)[:60]
    srv = LiveServer("", b"WBAV", cfg, values, limits=ServerLimits(slow_bytes=1000))
    monkeypatch.setattr(server_mod, "broadcast", lambda conns, pkt: [c.got.append(pkt) for c in conns])
    slow, fine = _FakeConn(), _FakeConn()
    for i, conn in enumerate((slow, fine)):
        v = server_mod._Viewer(i + 1, conn)
        v.ready = True
        srv._viewers[v.id] = v
    enc = tp.StreamEncoder(cfg)
    for i, row in enumerate(values):
        slow.transport.buffered = 5000 if 13 <= i < 27 else 0          # behind for frames 13-26
        srv._fan_out(enc.encode(row), i)
    seqs = [p[0] & 0x7F for p in slow.got]
    assert seqs == [*range(0, 13), *range(30, 60)]                     # resumes at keyframe 30, not 27
    assert len(fine.got) == 60 and srv.counters["keyframe_skips"] == 1
    dec = tp.StreamDecoder(cfg)
    shown = [f for f in (dec.feed(p) for p in slow.got) if f is not None]
    assert [f.seq for f in shown] == seqs and dec.skipped_waiting == 0   # every packet it got is usable
    np.testing.assert_array_equal(np.array([f.values for f in shown]), values[seqs])


def test_100_concurrent_viewers_each_get_the_avatar_and_100_packets_in_10_s(server):
    from websockets.asyncio.client import connect

    async def viewer(results):
        async with connect(f"ws://127.0.0.1:{server.port}/ws", origin=server.origin, compression=None,
                           max_size=1 << 20, open_timeout=20) as ws:
            ok = await ws.recv() == server.avatar
            await ws.recv()
            n = 0
            while n < 100:
                await ws.recv()
                n += 1
            results.append((ok, n))

    async def main():
        results = []
        await asyncio.wait_for(asyncio.gather(*(viewer(results) for _ in range(100))), 10)
        return results

    t0 = time.monotonic()
    results = asyncio.run(main())
    assert len(results) == 100 and all(ok and n >= 100 for ok, n in results), time.monotonic() - t0
    _fresh_viewer(server)
    _no_traceback(server)


# ----------------------------------------------------------------------------- in-process: source, reports


def test_parse_report_keeps_small_fields_only():
    big = json.dumps({"t": "canvas", "hash": 12, **{f"f{i}": i for i in range(100)}, "nested": {"a": [1]},
                      "list": list(range(100)), "s": "z" * 1000})
    r = parse_report(big)
    assert r["t"] == "canvas" and r["hash"] == 12 and len(r) == 16 and "nested" not in r and "list" not in r
    assert parse_report("[" * 100_000) is None                 # deep nesting: no RecursionError
    assert parse_report('{"t": "x", "client": 7}') == {"t": "x"}   # the server sets the client id itself
    assert parse_report('{"t": "x", "n": 1' + "0" * 30 + "}") == {"t": "x"}


class _Source:
    """A frame source with faces found on odd frames, None (repeat) every third, ending after n."""

    def __init__(self, values, fps, n, delay_s=0.0):
        self.values, self.fps, self.n, self.delay_s = values, fps, n, delay_s
        self.i, self.closed = 0, False
        self.threads = set()

    def next_frame(self):
        self.threads.add(threading.current_thread().name)
        if self.delay_s:
            time.sleep(self.delay_s)
        if self.i >= self.n:
            return None
        i, self.i = self.i, self.i + 1
        return (None if i % 3 == 2 else self.values[i]), i % 2 == 1

    def close(self):
        self.closed = True


def _receive_until_the_source_ends(srv, report_painted: bool = False) -> list:
    """The packets a token client (no Origin) gets after the avatar and the header, until the
    server stops with its source; with ``report_painted`` it acknowledges each as the page does."""
    from websockets.sync.client import connect

    packets = []
    with connect(srv.ws_url, compression=None) as ws:
        ws.recv(timeout=5)
        ws.recv(timeout=5)
        try:
            while True:
                p = ws.recv(timeout=3)
                packets.append(p)
                if report_painted:
                    ws.send(json.dumps({"t": "painted", "seq": p[0] & 0x7F}))
        except Exception:                                        # the server stops when the source ends
            pass
    assert srv.source_ended.wait(5)
    return packets


def test_frame_source_drives_the_stream_and_ends_it():
    cfg = tp.StreamConfig(fps=50, keyframe_interval=5)
    anim = tp.scripted_animation(50)
    values = tp.quantize(cfg, anim.weights, anim.pose_deg)
    src = _Source(values, 50.0, 40)
    srv = LiveServer("<title>t</title>", b"WBAV" + b"\0" * 8, cfg, source=src).start()
    try:
        packets = _receive_until_the_source_ends(srv)
    finally:
        srv.stop()
    st = srv.stats()
    assert st["frames_produced"] == 40 and st["frames_found"] == 20 and src.closed
    assert src.threads == {next(iter(src.threads))} and "telepresence-source" in next(iter(src.threads))
    dec = tp.StreamDecoder(cfg)
    shown = [f for f in (dec.feed(p) for p in packets) if f is not None]
    assert len(shown) >= 10
    want = [values[i - 1] if i % 3 == 2 else values[i] for i in range(40)]   # None repeats the row before
    for f in shown:
        i = next(k for k in range(40) if k % 128 == f.seq)
        np.testing.assert_array_equal(f.values, want[i])


def test_read_times_of_a_source_give_read_to_painted_latency():
    """A source that says when it read each frame (here 80 ms before it returns it, as a tracker
    would spend) gets read -> painted statistics that are the send -> painted ones plus that time;
    a source without read times gets none."""
    cfg = tp.StreamConfig(fps=25, keyframe_interval=5)
    values = tp.quantize(cfg, *(lambda a: (a.weights, a.pose_deg))(tp.scripted_animation(25)))

    class Timed(_Source):
        def next_frame(self):
            item = super().next_frame()
            return None if item is None else (item[0], item[1], time.monotonic() - 0.080)

    for src, timed in ((Timed(values, 25.0, 30), True), (_Source(values, 25.0, 30), False)):
        srv = LiveServer("<title>t</title>", b"WBAV" + b"\0" * 8, cfg, source=src).start()
        try:
            _receive_until_the_source_ends(srv, report_painted=True)
        finally:
            srv.stop()
        st = srv.stats()
        assert st["latency_ms"] is not None and st["latency_ms"]["count"] >= 10
        if timed:
            rp = st["read_to_painted_ms"]
            assert rp["count"] == st["latency_ms"]["count"]
            assert 80.0 <= rp["min"] and abs(rp["median"] - st["latency_ms"]["median"] - 80.0) < 20.0
        else:
            assert st["read_to_painted_ms"] is None


def test_slow_source_does_not_stall_the_page_and_bad_sources_are_refused():
    cfg = tp.StreamConfig(fps=25)
    values = np.zeros((5, cfg.n_channels), np.int64)
    srv = LiveServer("<title>t</title>", b"WBAV", cfg, source=_Source(values, 25.0, 10 ** 6, delay_s=0.3)).start()
    try:
        times = []
        for _ in range(5):
            t0 = time.monotonic()
            with urllib.request.urlopen(srv.url, timeout=5) as r:
                assert r.status == 200
            times.append(time.monotonic() - t0)
        assert max(times) < 0.2, times                 # the 0.3 s next_frame runs off the event loop
    finally:
        srv.stop()

    class Broken(_Source):
        def next_frame(self):
            raise RuntimeError("tracker lost the camera")

    srv = LiveServer("", b"WBAV", cfg, source=Broken(values, 25.0, 5)).start()
    assert srv.source_ended.wait(5)
    srv.stop()
    assert "tracker lost the camera" in srv.stats()["source_error"]
    with pytest.raises(ValueError, match="fps"):
        LiveServer("", b"WBAV", cfg, source=_Source(values, 30.0, 5))
    with pytest.raises(ValueError, match="either values"):
        LiveServer("", b"WBAV", cfg, values, source=_Source(values, 25.0, 5))
    with pytest.raises(TypeError, match="next_frame"):
        LiveServer("", b"WBAV", cfg, source=object())
    with pytest.raises(ValueError, match="loopback"):
        LiveServer("", b"WBAV", cfg, values, host="0.0.0.0")


def test_viewer_and_connection_limits():
    cfg = tp.StreamConfig(fps=25)
    values = np.zeros((5, cfg.n_channels), np.int64)
    srv = LiveServer("<title>t</title>", b"WBAV", cfg, values, limits=ServerLimits(max_viewers=3, max_connections=6,
                                                                                   open_timeout_s=1.0)).start()
    try:
        p = srv.port
        viewers = [Raw(p, _request(p)) for _ in range(3)]
        assert [v.status for v in viewers] == [101] * 3
        extra = Raw(p, _request(p))
        assert extra.status == 503
        idle = [socket.create_connection(("127.0.0.1", p)) for _ in range(3)]    # never send a request
        time.sleep(0.3)
        over = socket.create_connection(("127.0.0.1", p))
        over.settimeout(3)
        assert over.recv(10) == b""                                  # closed at once: the 7th connection
        time.sleep(1.5)                                              # open timeout frees the idle ones
        for s in idle:
            s.settimeout(1)
            assert s.recv(10) == b""
        assert srv.stats()["refused"].get("connections", 0) >= 1
        for v in viewers:
            v.close()
        time.sleep(0.5)
        c = Raw(p, _request(p))
        assert c.status == 101
        c.close()
    finally:
        srv.stop()


# ----------------------------------------------------------------------------- the real page in Chromium


@pytest.mark.skipif(CHROMIUM is None, reason="Debian package 'chromium' is not installed (apt-get install -y chromium)")
@pytest.mark.timeout(120)
def test_viewer_page_has_no_console_errors(template, tmp_path):
    """The live page painting frames with no console error (headless Chromium does not ask for
    /favicon.ico by itself: its 204 is checked in test_page_favicon_and_unknown_paths)."""
    from workbench.affect import library as affect

    model = tp.receiver_model(template, affect.load_library("full"))
    rng = np.random.default_rng(1)
    tex = np.clip(rng.normal(170, 20, (64, 64, 3)), 0, 255).astype(np.uint8)
    pkg = tp.encode_avatar(template.vertices_mm, tex, model, tp.AvatarConfig(texture_size_px=64))
    cfg = tp.StreamConfig()
    anim = tp.scripted_animation()
    srv = LiveServer(tp.viewer_html(model, live=True), pkg, cfg, tp.quantize(cfg, anim.weights, anim.pose_deg)).start()
    try:
        p = subprocess.Popen([CHROMIUM, "--headless", "--no-sandbox", "--no-first-run", "--disable-background-networking",
                              "--disable-component-update", "--disable-sync", "--enable-unsafe-swiftshader",
                              "--enable-logging=stderr", "--v=0", f"--user-data-dir={tmp_path / 'profile'}",
                              "--window-size=800,700", srv.url], stdout=subprocess.DEVNULL, stderr=subprocess.PIPE,
                             text=True)
        end = time.monotonic() + 40
        while time.monotonic() < end and sum(r.get("t") == "painted" for r in list(srv.reports)) < 20:
            time.sleep(0.2)
        time.sleep(1.0)
        p.terminate()
        _, err = p.communicate(timeout=15)
    finally:
        srv.stop()
    assert sum(r.get("t") == "painted" for r in srv.reports) >= 20
    console = [ln for ln in err.splitlines() if "CONSOLE" in ln or "Failed to load resource" in ln]
    bad = [ln for ln in console if re.search(r"\b(error|failed|404|uncaught)\b", ln, re.I)]
    assert not bad, bad


# ----------------------------------------------------------------------------- the command


def test_serve_command_prints_the_token_and_streams(template, tmp_path):
    """``pipelines/telepresence.py RECON --serve --port 0 --seconds S``: the page, the stream for a
    client with the printed token, and the stats line when it stops."""
    from websockets.sync.client import connect

    from workbench import io
    from workbench import meshio
    from workbench.cli._paths import REPO

    rdir = tmp_path / "recon"
    rdir.mkdir()
    R, t = np.diag([1.0, -1.0, -1.0]), np.array([0.0, 0.0, 650.0])          # template frame -> camera
    meshio.write_ply_mesh(rdir / "face.ply", template.vertices_mm @ R.T + t, template.faces)
    io.write_image_rgb(rdir / "face_texture.png", np.full((64, 64, 3), 180, np.uint8))
    io.write_json(rdir / "params.json", {"template": "full", "camera_from_template": {
        "R": R.tolist(), "t": t.tolist(), "scale": 1.0}})
    env = {**os.environ, "PYTHONPATH": os.pathsep.join([str(REPO), os.environ.get("PYTHONPATH", "")])}
    p = subprocess.Popen([sys.executable, str(REPO / "pipelines" / "telepresence.py"), str(rdir), "--serve", "--port",
                          "0", "--seconds", "5", "--texture-size", "64"], stdout=subprocess.PIPE, stderr=subprocess.PIPE,
                         text=True, env=env, cwd=tmp_path)
    try:
        line = p.stdout.readline()
        m = re.search(r"serving (http://127\.0\.0\.1:\d+/) .* connects to (ws://127\.0\.0\.1:\d+/ws\?token=\S+)", line)
        assert m, line + p.stderr.read()
        with urllib.request.urlopen(m.group(1), timeout=10) as r:
            assert r.status == 200 and b"Telepresence.start" in r.read()
        with connect(m.group(2), compression=None, max_size=1 << 20, open_timeout=10) as ws:   # no Origin: the token
            assert ws.recv(timeout=10)[:4] == tp.AVATAR_MAGIC
            cfg = tp.decode_stream_header(ws.recv(timeout=10))
            assert cfg.fps == 25
            dec = tp.StreamDecoder(cfg)
            assert all(dec.feed(ws.recv(timeout=5)) is not None for _ in range(5))
        out, err = p.communicate(timeout=30)
    finally:
        if p.poll() is None:
            p.kill()
    assert p.returncode == 0, err[-2000:]
    st = json.loads(out.strip().splitlines()[-1])
    assert st["connections"] == 1 and st["avatar_sends"] == 1 and st["frames_produced"] >= 100
    assert "Traceback" not in err

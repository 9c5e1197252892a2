"""How many viewers the live telepresence server serves at full frame rate, and its CPU per viewer
(:func:`benchmark`; ``pipelines/bench_server.py`` prints its rows), and a browser's latency
(:func:`browser_latency`, ``pipelines/telepresence.py --browser-latency``).

The server (``workbench.telepresence.server.LiveServer``, the scripted stream at 25 fps, a
20 KB avatar) runs in its own process; the viewers are WebSocket clients with the page's Origin
in ``--client-procs`` other processes (minimal asyncio WebSocket viewers, so that the clients
cost little beside the server). For each viewer count N, fresh viewers connect during a warm-up
(3 s + N / 200 s), each must get the avatar and the header, then for ``--seconds`` every viewer
records the frame number and arrival time of each packet, and the server's send time of every
frame is read from it (``time.monotonic()`` is one clock for all processes of the machine).
Figures per N:

- ``viewers_missing_frames``: viewers that did not get every frame the server sent in the
  window (dropped, or skipped to a keyframe because they fell behind);
- ``latency_p50_ms`` / ``latency_p99_ms``: the server's send of a frame to its arrival at a
  viewer, over all packets (the fan-out and the viewers' own scheduling); ``on_time``: p99 under
  one frame period (40 ms);
- ``server_fps`` (and ``idle_server_fps`` with no viewer): frames the server sent per second,
  25 when its loop keeps real time;
- ``server_cpu``: server CPU seconds per second of wall time (1.0 = one core), and
  ``cpu_per_viewer_pct``: (server CPU at N - with no viewer) / N, % of one core;
- ``client_cpu``: the same for the client processes (they share the machine with the server);
- ``joined_p99_s``: connect to first packet; ``load_avg_1min``: the machine's load (other work).

"Served at 25 fps" means every viewer connected, got the avatar and every frame of the window,
and the server sent >= 98 % of 25 frames per second. Speed is a ratio to real time (CPU seconds
per second), so no reference timing is needed; the machine may be shared, which the idle-server
rate and the load average make visible.

``python -m workbench.telepresence.bench --child`` (internal) runs one server and answers ``stats`` /
``frames`` / ``quit`` lines on stdin with one JSON line each (the tests' hostile-client corpus uses the
same process: :class:`ServerProcess`); ``--clients`` runs one process of viewers.
"""
from __future__ import annotations

import argparse
import asyncio
import base64
import json
import os
import shutil
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

FPS = 25
AVATAR_BYTES = 20_000          # about a real package (webp 512 px texture + vertices)
CHROMIUM = shutil.which("chromium") or shutil.which("chromium-browser")
_ROOT = Path(__file__).resolve().parents[2]   # the folder holding this workbench: the child processes import it


# ----------------------------------------------------------------------------- the server process


def _rss_kb() -> int:
    for line in Path("/proc/self/status").read_text().splitlines():
        if line.startswith("VmRSS:"):
            return int(line.split()[1])
    return -1


def stand_in_avatar(n_bytes: int = AVATAR_BYTES, seed: int = 0) -> bytes:
    """Stand-in avatar bytes (the server does not decode the package): magic + seeded noise."""
    return b"WBAV" + np.random.default_rng(seed).integers(0, 256, n_bytes - 4, dtype=np.uint8).tobytes()


def _child(args) -> int:
    import logging

    from workbench.telepresence import animation, stream
    from workbench.telepresence.server import LiveServer, ServerLimits

    logging.basicConfig(level=logging.WARNING, format="%(levelname)s %(name)s: %(message)s", stream=sys.stderr)
    cfg = stream.StreamConfig(fps=args.fps, keyframe_interval=args.keyframe_interval)
    anim = animation.scripted_animation(cfg.fps)
    values = stream.quantize(cfg, anim.weights, anim.pose_deg)
    limits = ServerLimits(**json.loads(args.limits))
    srv = LiveServer("<!DOCTYPE html><title>bench</title><p>bench page", stand_in_avatar(args.avatar_bytes), cfg, values,
                     limits=limits).start()
    print(json.dumps({"port": srv.port, "token": srv.token, "pid": os.getpid()}), flush=True)
    for line in sys.stdin:
        cmd = line.strip()
        if cmd == "stats":
            t = os.times()
            print(json.dumps({**srv.stats(), "rss_kb": _rss_kb(), "cpu_s": t.user + t.system,
                              "reports_kept": len(srv.reports), "history_kept": len(srv.history)}), flush=True)
        elif cmd == "frames":
            print(json.dumps(srv.recent_frames()), flush=True)
        elif cmd == "quit":
            break
    srv.stop()
    return 0


class ServerProcess:
    """A :class:`~workbench.telepresence.server.LiveServer` in a child process (its memory and CPU
    are its own): ``port``, ``token``, :meth:`stats` (server stats + ``rss_kb``, ``cpu_s``)."""

    def __init__(self, stderr_path: Path, fps: int = FPS, keyframe_interval: int = 25,
                 avatar_bytes: int = AVATAR_BYTES, **limits):
        env = {**os.environ, "PYTHONPATH": os.pathsep.join([str(_ROOT), os.environ.get("PYTHONPATH", "")])}
        self.stderr_path = Path(stderr_path)
        self._err = open(self.stderr_path, "w")
        self.proc = subprocess.Popen(
            [sys.executable, "-m", "workbench.telepresence.bench", "--child", "--fps", str(fps), "--keyframe-interval",
             str(keyframe_interval), "--avatar-bytes", str(avatar_bytes), "--limits", json.dumps(limits)],
            stdin=subprocess.PIPE, stdout=subprocess.PIPE, stderr=self._err, text=True, cwd=_ROOT, env=env)
        line = self.proc.stdout.readline()
        if not line:
            self.close()
            raise RuntimeError(f"the server process did not start: {self.stderr_path.read_text()[-2000:]}")
        info = json.loads(line)
        self.port, self.token, self.pid = info["port"], info["token"], info["pid"]
        self.avatar = stand_in_avatar(avatar_bytes)
        self.origin = f"http://127.0.0.1:{self.port}"

    def stats(self) -> dict:
        self.proc.stdin.write("stats\n")
        self.proc.stdin.flush()
        return json.loads(self.proc.stdout.readline())

    def recent_frames(self) -> list:
        """(frame number, send time) of the server's last 128 frames (``time.monotonic()``)."""
        self.proc.stdin.write("frames\n")
        self.proc.stdin.flush()
        return [tuple(x) for x in json.loads(self.proc.stdout.readline())]

    def stderr(self) -> str:
        self._err.flush()
        return self.stderr_path.read_text()

    def close(self) -> None:
        if self.proc.poll() is None:
            try:
                self.proc.stdin.write("quit\n")
                self.proc.stdin.flush()
                self.proc.wait(20)
            except (OSError, subprocess.TimeoutExpired):
                self.proc.kill()
                self.proc.wait(10)
        self._err.close()

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.close()


# ----------------------------------------------------------------------------- a browser's latency


def browser_latency(server, seconds: float) -> dict:
    """Open the live page in headless Chromium for ``seconds``; the server's latency stats."""
    if CHROMIUM is None:
        return {"ran": False, "reason": "Debian package 'chromium' is not installed"}
    with tempfile.TemporaryDirectory() as prof:
        cmd = [CHROMIUM, "--headless", "--no-sandbox", "--no-first-run", "--disable-background-networking",
               "--disable-component-update", "--disable-sync", "--enable-unsafe-swiftshader",
               f"--user-data-dir={prof}", "--remote-debugging-port=0", "--window-size=800,700", server.url]
        p = subprocess.Popen(cmd, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
        try:
            time.sleep(seconds)
        finally:
            p.terminate()
            try:
                p.wait(10)
            except subprocess.TimeoutExpired:
                p.kill()
    st = server.stats()
    page = {}
    for key in ("wait_ms", "paint_ms"):     # the page's own split of its part (telepresence.js paint())
        x = [r[key] for r in list(server.reports) if r.get("t") == "painted" and isinstance(r.get(key), (int, float))]
        if x:
            page[key] = {"median": float(np.median(x)), "p90": float(np.percentile(x, 90)), "count": len(x)}
    return {"ran": True, "seconds": seconds, **st, "page_ms": page,
            "note": "server send time of a packet to the arrival of the page's 'painted' report for it (sent "
                    "after three.js rendered the frame in requestAnimationFrame): one loopback round trip "
                    "more than send -> painted; headless Chromium, SwiftShader WebGL"}


# ----------------------------------------------------------------------------- viewers


class _Viewer(asyncio.Protocol):
    """A minimal WebSocket viewer (raw asyncio protocol, so that one client process can carry
    hundreds): the page's handshake with its Origin, then it records each packet's frame number
    and arrival time, and answers pings."""

    def __init__(self, port: int, origin: str, avatar: bytes, rec: dict, done: asyncio.Future):
        self.port, self.origin, self.avatar, self.rec, self.done = port, origin, avatar, rec, done
        self.buf, self.open, self.n_msgs = b"", False, 0

    def connection_made(self, transport):
        self.transport = transport
        key = base64.b64encode(os.urandom(16)).decode()
        transport.write(f"GET /ws HTTP/1.1\r\nHost: 127.0.0.1:{self.port}\r\nUpgrade: websocket\r\n"
                        f"Connection: Upgrade\r\nSec-WebSocket-Key: {key}\r\nSec-WebSocket-Version: 13\r\n"
                        f"Origin: {self.origin}\r\n\r\n".encode())

    def data_received(self, data):
        now = time.monotonic()
        self.buf += data
        if not self.open:
            head, sep, rest = self.buf.partition(b"\r\n\r\n")
            if not sep:
                return
            if not head.startswith(b"HTTP/1.1 101"):
                self._finish(f"handshake answered {head[:40]!r}")
                return
            self.open, self.buf = True, rest
        buf, i = self.buf, 0
        while i + 2 <= len(buf):
            op, n, j = buf[i] & 0x0F, buf[i + 1] & 0x7F, i + 2
            if n == 126:
                if j + 2 > len(buf):
                    break
                n, j = int.from_bytes(buf[j:j + 2], "big"), j + 2
            elif n == 127:
                if j + 8 > len(buf):
                    break
                n, j = int.from_bytes(buf[j:j + 8], "big"), j + 8
            if j + n > len(buf):
                break
            payload = buf[j:j + n]
            i = j + n
            if op == 0x9:                                   # ping: a masked pong with the same payload
                self.transport.write(bytes([0x8A, 0x80 | n]) + b"\0\0\0\0" + payload)
            elif op == 0x8:
                self._finish("closed by the server")
                return
            elif op == 0x2:
                self.n_msgs += 1
                if self.n_msgs == 1:
                    self.rec["avatar_ok"] = payload == self.avatar
                elif self.n_msgs > 2:                       # 2: the stream header
                    self.rec["seq"].append(payload[0] & 0x7F)
                    self.rec["t"].append(round(now, 6))
        self.buf = buf[i:]

    def connection_lost(self, exc):
        self._finish(None if exc is None else f"connection lost: {exc}")

    def _finish(self, error):
        if error and not self.done.done():
            self.rec["error"] = error
        if not self.done.done():
            self.done.set_result(None)
        self.transport.close()


def _clients_main(port: int, origin: str, n: int, end_at: float, avatar_bytes: int) -> dict:
    """One client process: n viewers, each recording (frame number mod 128, arrival time) of every
    packet until ``end_at`` (``time.monotonic()``: one clock for every process of the machine)."""
    avatar = stand_in_avatar(avatar_bytes)
    recs = [{"avatar_ok": False, "seq": [], "t": [], "error": None} for _ in range(n)]

    async def go():
        loop = asyncio.get_running_loop()
        dones = []
        for k, rec in enumerate(recs):
            done = loop.create_future()
            dones.append(done)
            try:
                await loop.create_connection(lambda r=rec, d=done: _Viewer(port, origin, avatar, r, d), "127.0.0.1", port)
            except OSError as exc:
                rec["error"] = f"connect: {exc}"
                done.set_result(None)
            if k % 50 == 49:
                await asyncio.sleep(0.05)                    # a few hundred at once would overrun the backlog
        await asyncio.sleep(max(end_at - time.monotonic(), 0))

    t0 = os.times()
    asyncio.run(go())
    t1 = os.times()
    return {"viewers": recs, "cpu_s": (t1.user + t1.system) - (t0.user + t0.system)}


def _match(rec: dict, sends: dict) -> tuple[np.ndarray, np.ndarray]:
    """(frame numbers, send-to-arrival latencies) of one viewer's packets: each packet is the latest
    frame with its number mod 128 sent before it arrived."""
    by_res: dict = {}
    for f, t in sorted(sends.items()):
        by_res.setdefault(f % 128, ([], []))
        by_res[f % 128][0].append(t)
        by_res[f % 128][1].append(f)
    frames, lat = [], []
    for seq, t in zip(rec["seq"], rec["t"]):
        ts, fs = by_res.get(seq, ([], []))
        k = int(np.searchsorted(ts, t, side="right")) - 1
        if k >= 0:
            frames.append(fs[k])
            lat.append(t - ts[k])
    return np.asarray(frames, int), np.asarray(lat)


def measure(n_viewers: int, seconds: float, client_procs: int, tmp: Path) -> dict:
    env = {**os.environ, "PYTHONPATH": os.pathsep.join([str(_ROOT), os.environ.get("PYTHONPATH", "")])}
    warmup_s = 3.0 + n_viewers / 200                  # connect, avatar, the first keyframe
    with ServerProcess(tmp / f"server_{n_viewers}.log", max_viewers=max(256, 2 * n_viewers),
                       max_connections=max(400, 3 * n_viewers)) as srv:
        time.sleep(1.0)
        s0, t0 = srv.stats(), time.monotonic()
        time.sleep(2.0)
        s1, t1 = srv.stats(), time.monotonic()
        idle_cpu = (s1["cpu_s"] - s0["cpu_s"]) / (t1 - t0)
        idle_fps = (s1["frames_produced"] - s0["frames_produced"]) / (t1 - t0)
        t_launch = time.monotonic()
        start_at = t_launch + warmup_s
        end_at = start_at + seconds
        share = [n_viewers // client_procs + (i < n_viewers % client_procs) for i in range(client_procs)]
        procs = [subprocess.Popen([sys.executable, "-m", "workbench.telepresence.bench", "--clients", str(srv.port),
                                   srv.origin, str(k), repr(end_at), str(AVATAR_BYTES)],
                                  stdout=subprocess.PIPE, text=True, cwd=_ROOT, env=env) for k in share if k]
        sends: dict = {}
        a = b = None
        while time.monotonic() < end_at + 0.5:            # the ring holds 128 frames (5 s): read it every second
            sends.update(dict(srv.recent_frames()))
            now = time.monotonic()
            if a is None and now >= start_at:
                a, ta = srv.stats(), now
            if now <= end_at:
                b, tb = srv.stats(), now
            time.sleep(min(1.0, seconds / 4))       # >= 2 samples in the window, also at --seconds 1
        results = [json.loads(p.communicate(timeout=seconds + warmup_s + 120)[0]) for p in procs]
        sends.update(dict(srv.recent_frames()))           # the frames of the last second, before they age out
        errors = srv.stderr()
        load = os.getloadavg()[0]
    viewers = [v for r in results for v in r["viewers"]]
    window = {f for f, t in sends.items() if start_at <= t <= end_at - 0.5}   # arrivals of the last ones may be late
    missed, lats, joins = [], [], []
    for v in viewers:
        frames, lat = _match(v, sends)
        if len(v["t"]):
            joins.append(v["t"][0] - t_launch)
        ok = frames[np.asarray([sends[f] >= start_at for f in frames], bool)] if len(frames) else frames
        missed.append(len(window - set(ok.tolist())))
        lats.append(lat[np.asarray(v["t"]) >= start_at] if len(lat) == len(v["t"]) else lat)
    lat = np.concatenate(lats) if lats else np.zeros(0)
    t_sent = np.sort([sends[f] for f in window])
    server_cpu = (b["cpu_s"] - a["cpu_s"]) / (tb - ta)
    row = {
        "viewers": n_viewers, "connected": sum(v["error"] is None for v in viewers),
        "avatar_ok": sum(v["avatar_ok"] for v in viewers), "frames_in_window": len(window),
        "joined_p99_s": float(np.percentile(joins, 99)) if joins else None, "warmup_s": warmup_s,
        "viewers_missing_frames": sum(m > 0 for m in missed), "missed_max": max(missed) if missed else None,
        "latency_p50_ms": 1000 * float(np.percentile(lat, 50)) if len(lat) else None,
        "latency_p99_ms": 1000 * float(np.percentile(lat, 99)) if len(lat) else None,
        "latency_max_ms": 1000 * float(lat.max()) if len(lat) else None,
        "server_fps": (len(t_sent) - 1) / (t_sent[-1] - t_sent[0]) if len(t_sent) > 1 else 0.0,
        "send_gap_max_ms": 1000 * float(np.diff(t_sent).max()) if len(t_sent) > 1 else None,
        "idle_server_fps": idle_fps, "server_cpu": server_cpu, "idle_server_cpu": idle_cpu,
        "cpu_per_viewer_pct": 100 * (server_cpu - idle_cpu) / n_viewers,
        "client_cpu": sum(r["cpu_s"] for r in results) / (end_at - t_launch),
        "server_rss_mb": b["rss_kb"] / 1024, "keyframe_skips": b["keyframe_skips"],
        "load_avg_1min": load,
        "errors": sorted({v["error"] for v in viewers if v["error"]})[:3],
        "server_tracebacks": errors.count("Traceback"),
    }
    # served at 25 fps: every viewer there, every frame of the window delivered, the server at real time
    row["served_at_fps"] = bool(row["connected"] == n_viewers and row["avatar_ok"] == n_viewers
                                and row["viewers_missing_frames"] == 0 and row["server_fps"] >= 0.98 * FPS)
    row["on_time"] = bool(row["latency_p99_ms"] is not None and row["latency_p99_ms"] < 1000 / FPS)
    return row


def benchmark(counts, seconds: float = 10.0, client_procs: int = 2, on_row=None) -> list:
    """One :func:`measure` row per viewer count; ``on_row(row)`` is called after each (to print it)."""
    rows = []
    with tempfile.TemporaryDirectory() as tmp:
        for n in counts:
            rows.append(measure(n, seconds, client_procs, Path(tmp)))
            if on_row is not None:
                on_row(rows[-1])
    return rows


def _main(argv) -> int:
    """The internal processes: ``--clients PORT ORIGIN N END_AT AVATAR_BYTES`` or ``--child ...``."""
    if argv[:1] == ["--clients"]:
        port, origin, n, end_at, avatar_bytes = argv[1:6]
        print(json.dumps(_clients_main(int(port), origin, int(n), float(end_at), int(avatar_bytes))))
        return 0
    ap = argparse.ArgumentParser(prog="python -m workbench.telepresence.bench")
    ap.add_argument("--child", action="store_true", required=True)
    ap.add_argument("--fps", type=int, default=FPS)
    ap.add_argument("--keyframe-interval", type=int, default=25)
    ap.add_argument("--avatar-bytes", type=int, default=AVATAR_BYTES)
    ap.add_argument("--limits", default="{}")
    return _child(ap.parse_args(argv))


if __name__ == "__main__":
    sys.exit(_main(sys.argv[1:]))

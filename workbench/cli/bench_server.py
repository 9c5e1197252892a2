"""How many viewers the live telepresence server serves at full frame rate, and its CPU per viewer.

    python pipelines/bench_server.py [--viewers 25,50,100,200,400] [--seconds 10] [--client-procs 2]
        [--json OUT.json]

The measurement is :func:`workbench.telepresence.bench.benchmark` (its docstring defines every
figure); this command prints one line per viewer count.
"""
from __future__ import annotations

import argparse
import json
import os
import sys
from pathlib import Path


def main(argv=None) -> int:
    from workbench.telepresence import bench

    ap = argparse.ArgumentParser(description=__doc__ + "\n" + bench.__doc__,
                                 formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--viewers", default="25,50,100,200,400", help="viewer counts to measure (default: %(default)s)")
    ap.add_argument("--seconds", type=float, default=10.0, help="measured window per count (default: %(default)s)")
    ap.add_argument("--client-procs", type=int, default=2, help="processes the viewers run in (default: %(default)s)")
    ap.add_argument("--json", type=Path, default=None, help="also write the rows here")
    args = ap.parse_args(argv)
    try:
        counts = [int(x) for x in args.viewers.split(",") if x.strip()]
    except ValueError:
        counts = []
    if not counts or min(counts) < 1 or max(counts) > 2000:
        ap.error(f"--viewers must list counts in [1, 2000]; got {args.viewers!r}")
    if not (1 <= args.seconds <= 120):
        ap.error(f"--seconds must be in [1, 120]; got {args.seconds}")
    if not (1 <= args.client_procs <= 8):
        ap.error(f"--client-procs must be in [1, 8]; got {args.client_procs}")
    fps = bench.FPS
    print(f"live server load, {fps} fps stream, {bench.AVATAR_BYTES} B avatar, {args.seconds:g} s per count, viewers "
          f"in {args.client_procs} client processes on the same machine ({os.cpu_count()} cores, possibly shared)")
    print(f"{'viewers':>7} {'served':>6} {'p99<40':>6} {'missing':>7} {'lat50':>6} {'lat99':>7} {'srv_fps':>7} "
          f"{'idle_fps':>8} {'srv_cpu':>7} {'%/view':>6} {'cli_cpu':>7} {'rss_MB':>6} {'load':>5}")

    def show(r):
        f = lambda x, w=6: f"{x:>{w}.1f}" if x is not None else f"{'-':>{w}}"  # noqa: E731
        print(f"{r['viewers']:>7} {'yes' if r['served_at_fps'] else 'NO':>6} {'yes' if r['on_time'] else 'no':>6} "
              f"{r['viewers_missing_frames']:>7} {f(r['latency_p50_ms'])} {f(r['latency_p99_ms'], 7)} "
              f"{r['server_fps']:>7.2f} {r['idle_server_fps']:>8.2f} {r['server_cpu']:>7.3f} "
              f"{r['cpu_per_viewer_pct']:>6.3f} {r['client_cpu']:>7.3f} {r['server_rss_mb']:>6.1f} "
              f"{r['load_avg_1min']:>5.1f}" + (f"  errors: {r['errors']}" if r["errors"] else ""), flush=True)

    rows = bench.benchmark(counts, args.seconds, args.client_procs, on_row=show)
    served = [r["viewers"] for r in rows if r["served_at_fps"]]
    first_bad = next((r["viewers"] for r in rows if not r["served_at_fps"]), None)
    print(f"served at {fps} fps: up to {max(served) if served else 0} viewers measured"
          + (f"; frames dropped or late from {first_bad}" if first_bad else "; none of the counts dropped frames"))
    if args.json:
        args.json.write_text(json.dumps(rows, indent=1))
    return 0


if __name__ == "__main__":
    sys.exit(main())

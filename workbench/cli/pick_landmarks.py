"""Place the five key points by hand in both views of a capture, in a local web page.

    python pipelines/pick_landmarks.py CAPTURE [--port 0] [--open] [--out landmarks.json]

Serves a page on http://127.0.0.1:PORT/?token=... (only this machine can reach it, and only with
the token, new each run, that the printed URL carries; ``--port 0``, the default, picks a free
port) showing the capture's left and right images. Click to
place the highlighted key point (the subject's own sides: right/left mouth corner, nose tip,
right/left inner eye corner), drag markers to move them, zoom with the wheel and pan by dragging;
the epipolar curve of the active point is drawn in the other view for ``parallel`` and
``calibrated`` rigs. Points of an existing ``landmarks.json`` (typed by hand, or automatic guesses)
are loaded to be dragged. Save writes ``landmarks.json`` in the capture format (``points.NAME.left``
/ ``.right`` = [u, v] px, integer = pixel centre, the exact sub-pixel click position) into the
capture folder, or to ``--out``. Done (or Ctrl-C) stops the server.

Exit status 0 after Done / Ctrl-C; 2 with a message naming the file when the capture cannot be
read (calib.json, left.png, right.png) or the port is taken.
"""
from __future__ import annotations

from workbench.cli._paths import REPO

import argparse
import logging
import sys
from pathlib import Path


from workbench import log

DEFAULT_CAPTURE = REPO / "samples" / "sample_capture" / "capture"


def run(capture: Path, port: int = 0, out: Path | None = None, open_browser: bool = False) -> int:
    """Serve the picker for ``capture`` until Done / Ctrl-C; returns how many times it saved."""
    from workbench.acquire.landmark_picker import PickerServer, PickerSession

    session = PickerSession.open(capture, out)
    server = PickerServer(session, port)
    for note in session.notes:
        log.warning("%s", note)
    print(f"pick_landmarks: {session.capture_dir.name}: open {server.url} in a browser; Save writes "
          f"{session.out_path}; Done or Ctrl-C stops", flush=True)
    if open_browser:
        import webbrowser

        webbrowser.open(server.url)
    try:
        server.serve_until_done()
    except KeyboardInterrupt:
        pass
    return session.saves


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("capture", type=Path, nargs="?", default=DEFAULT_CAPTURE,
                   help="capture folder (holding left.png, right.png, calib.json, or its parent); default %(default)s")
    p.add_argument("--port", type=int, default=0, help="TCP port on 127.0.0.1; 0 = a free one; default %(default)s")
    p.add_argument("--out", type=Path, default=None,
                   help="landmarks.json to write; default CAPTURE/landmarks.json (its points are loaded if present)")
    p.add_argument("--open", action="store_true", help="open the page in the default browser")
    args = p.parse_args(argv)
    logging.basicConfig(level=logging.INFO, format="%(levelname)s %(name)s: %(message)s")
    try:
        saves = run(args.capture, args.port, args.out, args.open)
    except ValueError as exc:                       # CaptureError is a ValueError
        print(f"pick_landmarks: {exc}", file=sys.stderr)
        return 2
    print(f"pick_landmarks: stopped ({saves} save{'s' if saves != 1 else ''})")
    return 0


if __name__ == "__main__":
    sys.exit(main())

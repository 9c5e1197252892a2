"""The page and figures of a tracked video (``workbench track``): track.html with SVG plots of
the weights and pose over time, and the filmstrip of video frames beside the avatar.
"""
from __future__ import annotations

import html
import math
from pathlib import Path

import numpy as np

from workbench.affect.tracking import EMOTIONS
from workbench.report.html import Report


def svg_plot(t, series: dict, title: str, ylabel: str, ylim=None, width=820, height=230, found=None) -> str:
    """Line plot of named series over time (self-contained SVG); grey bands where no face was found."""
    colours = ["#d62728", "#1f77b4", "#9467bd", "#2ca02c", "#ff7f0e", "#17becf", "#8c564b"]
    t = np.asarray(t, float)
    vals = np.concatenate([np.asarray(v, float) for v in series.values()])
    lo, hi = ylim if ylim else (float(np.nanmin(vals)), float(np.nanmax(vals)))
    if hi - lo < 1e-9:
        hi = lo + 1.0
    L, R, T, B = 50, 110, 24, 30
    tx = lambda x: L + (width - L - R) * (x - t[0]) / max(t[-1] - t[0], 1e-9)  # noqa: E731
    ty = lambda y: T + (height - T - B) * (1 - (y - lo) / (hi - lo))  # noqa: E731
    p = [f'<svg xmlns="http://www.w3.org/2000/svg" width="{width}" height="{height}" font-family="sans-serif" '
         f'font-size="11"><text x="{L}" y="14" font-weight="bold">{html.escape(title)}</text>']
    if found is not None:
        dt = (t[-1] - t[0]) / max(len(t) - 1, 1)
        for i, f in enumerate(found):
            if not f:
                p.append(f'<rect x="{tx(t[i] - dt / 2):.1f}" y="{T}" width="{max(tx(t[0] + dt) - tx(t[0]), 1):.1f}" '
                         f'height="{height - T - B}" fill="#ddd"/>')
    for k in range(5):
        y = lo + (hi - lo) * k / 4
        p.append(f'<line x1="{L}" x2="{width - R}" y1="{ty(y):.1f}" y2="{ty(y):.1f}" stroke="#eee"/>'
                 f'<text x="{L - 4}" y="{ty(y) + 4:.1f}" text-anchor="end">{y:.3g}</text>')
    for k in range(int(t[-1]) + 1):
        p.append(f'<text x="{tx(k):.1f}" y="{height - B + 14}" text-anchor="middle">{k}</text>')
    p.append(f'<text x="{(L + width - R) / 2}" y="{height - 4}" text-anchor="middle" fill="#666">time (s)</text>'
             f'<text x="12" y="{(T + height - B) / 2}" fill="#666" transform="rotate(-90 12 {(T + height - B) / 2})" '
             f'text-anchor="middle">{html.escape(ylabel)}</text>')
    for j, (name, v) in enumerate(series.items()):
        c = colours[j % len(colours)]
        pts = " ".join(f"{tx(a):.1f},{ty(b):.1f}" for a, b in zip(t, np.asarray(v, float)) if math.isfinite(b))
        p.append(f'<polyline fill="none" stroke="{c}" stroke-width="1.5" points="{pts}"/>'
                 f'<text x="{width - R + 8}" y="{T + 14 * j + 8}" fill="{c}">{html.escape(name)}</text>')
    return "".join(p) + "</svg>"


def filmstrip(res: dict, indices, avatar=None) -> np.ndarray | None:
    """Rows of (video frame, avatar at the tracked weights and pose) for ``indices`` of a
    :func:`workbench.affect.video_tracking.track_video` result; ``avatar(weights, pose_deg)``
    draws the avatar (220 px high), None: video frames only."""
    import cv2

    tiles = []
    for i in indices:
        img = res["kept"].get(i)
        if img is None:
            continue
        fr = res["frames"][i]
        h, w = img.shape[:2]
        s = 220 / h
        vid = cv2.resize(img[:, :, ::-1], (int(round(w * s)), 220), interpolation=cv2.INTER_AREA)
        parts = [vid]
        if avatar is not None:
            parts.append(avatar(fr.weights, fr.pose_deg))
        tile = np.concatenate(parts, axis=1)
        cap = np.full((40, tile.shape[1], 3), 255, np.uint8)
        top = max(zip(fr.weights, EMOTIONS))
        lab1 = f"frame {i}, {fr.t_s:.2f} s" + ("" if fr.found else " (no face: held)")
        lab2 = (f"{top[1]} {top[0]:.2f}" if top[0] >= 0.3 else "neutral") + \
            f"  yaw {fr.pose_deg[0]:+.0f} pitch {fr.pose_deg[1]:+.0f} roll {fr.pose_deg[2]:+.0f}"
        cv2.putText(cap, lab1, (6, 15), cv2.FONT_HERSHEY_SIMPLEX, 0.45, (0, 0, 0), 1, cv2.LINE_AA)
        cv2.putText(cap, lab2, (6, 33), cv2.FONT_HERSHEY_SIMPLEX, 0.45, (0, 0, 0), 1, cv2.LINE_AA)
        tiles.append(np.concatenate([tile, cap], axis=0))
    if not tiles:
        return None
    wmax = max(t.shape[1] for t in tiles)
    tiles = [np.pad(t, ((0, 0), (0, wmax - t.shape[1]), (0, 0)), constant_values=255) for t in tiles]
    cols = 2
    rows = []
    for r in range(0, len(tiles), cols):
        row = tiles[r:r + cols]
        while len(row) < cols:
            row.append(np.full_like(tiles[0], 255))
        rows.append(np.concatenate(row, axis=1))
    return np.concatenate(rows, axis=0)


def track_report(out: Path, doc: dict, frames, have_strip: bool, have_avatar: bool, timings: dict) -> None:
    """track.html into ``out``: weights and pose over time, the filmstrip, speed, method, timings."""
    t = [f.t_s for f in frames]
    found = [f.found for f in frames]
    rep = Report(f"Track: {doc['video']} with {doc['reconstruct_dir']}")
    rep.add_text("What this is", (
        f"{doc['n_frames']} frames at {doc['fps']:g} fps ({doc['duration_s']:.1f} s); face found on "
        f"{doc['found_frames']} ({100 * doc['found_fraction']:.1f} %). Per frame MediaPipe's face mesh, then the "
        f"head pose and the {doc['method']['basis']} intensities fitted jointly to the landmarks (the person's own "
        f"fitted face and displacement fields; landmarks calibrated on: {doc['method']['landmark_calibration']}), "
        f"then the emotion weights ({doc['method']['mapping']}) and the filter ({doc['method']['filter']}). "
        "Grey bands: no face (the values of the last found frame are held)."))
    if doc["warnings"]:
        rep.add_table("Warnings", [{"warning": w} for w in doc["warnings"]])
    W = np.array([f.weights for f in frames])
    P = np.array([f.pose_deg for f in frames])
    rep.add_html("<figure>" + svg_plot(t, {e: W[:, k] for k, e in enumerate(EMOTIONS)}, "Emotion weights",
                                        "weight", (0.0, 1.0), found=found) + "</figure>")
    rep.add_html("<figure>" + svg_plot(t, {n: P[:, k] for k, n in enumerate(("yaw", "pitch", "roll"))},
                                        "Head pose (stream convention)", "degrees", found=found) + "</figure>")
    if have_strip:
        rep.add_figure("Filmstrip: video frame and the avatar at the tracked weights and pose", "filmstrip.png",
                       "avatar: the telepresence receiver's emotion rule and pose" if have_avatar else
                       "no face_texture.png in the reconstruction: video frames only")
    sp = doc["speed"]
    rep.add_table("Speed as a fraction of real time (wall time / video duration)",
                  [{"stage": k, "fraction_of_real_time": v} for k, v in sp["stages_over_video_s"].items()]
                  + [{"stage": "track (sum)", "fraction_of_real_time": sp["track_s_over_video_s"]}]
                  + [{"stage": "the whole command (start-up, calibration, filmstrip)",
                      "fraction_of_real_time": sp["command_s_over_video_s"]}])
    rep.add_config(doc["method"], "Method")
    rep.add_timings({k: v for k, v in timings.items() if k != "total"})
    rep.write(out, "track.html")

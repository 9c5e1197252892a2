"""The telepresence measurement's report.html: the three levels, the targets, the coding and the
video figures, from telepresence.json's result (:func:`workbench.telepresence.measure.run`)."""
from __future__ import annotations

import html
import json
import math
from pathlib import Path

from workbench.telepresence.animation import SCRIPT
from workbench.telepresence.receiver import EMOTICONS


def bar_chart_svg(rows, title: str) -> str:
    """Horizontal bars of kbit/s on a log axis (self-contained SVG)."""
    vals = [max(r["kbit_s"], 1e-4) for r in rows]
    lo = math.floor(math.log10(min(vals))) if vals else -4
    hi = math.ceil(math.log10(max(vals))) if vals else 3
    W, left, right, bar, gap = 820, 200, 120, 26, 12
    H = 40 + len(rows) * (bar + gap) + 44
    span = max(hi - lo, 1)
    x = lambda v: left + (W - left - right) * (math.log10(v) - lo) / span  # noqa: E731
    parts = [f'<svg xmlns="http://www.w3.org/2000/svg" width="{W}" height="{H}" font-family="sans-serif" '
             f'font-size="12"><text x="{left}" y="16" font-weight="bold">{html.escape(title)}</text>']
    for e in range(lo, hi + 1):
        xe = x(10.0 ** e)
        parts.append(f'<line x1="{xe:.1f}" y1="28" x2="{xe:.1f}" y2="{H - 38}" stroke="#ddd"/>'
                     f'<text x="{xe:.1f}" y="{H - 24}" text-anchor="middle">{10.0 ** e:g}</text>')
    colours = {"1": "#7a9", "2": "#48c", "3": "#c64"}                # by display level
    for i, (r, v) in enumerate(zip(rows, vals)):
        y = 36 + i * (bar + gap)
        parts.append(f'<text x="{left - 8}" y="{y + bar / 2 + 4:.1f}" text-anchor="end">{html.escape(r["level"])}</text>'
                     f'<rect x="{left}" y="{y}" width="{max(x(v) - left, 1):.1f}" height="{bar}" '
                     f'fill="{colours.get(r["level"][:1], "#888")}"/>'
                     f'<text x="{x(v) + 6:.1f}" y="{y + bar / 2 + 4:.1f}">{v:.3g} kbit/s</text>')
    parts.append(f'<text x="{(left + W - right) / 2:.0f}" y="{H - 6}" text-anchor="middle" fill="#666">'
                 'kbit/s (log scale)</text></svg>')
    return "".join(parts)


def write_report(out: Path, name: str, res: dict, animation) -> None:
    """report.html in ``out`` for the run of reconstruct folder ``name``."""
    from workbench.report.html import Report

    rep = Report(f"Telepresence: {name}")
    rep.add_text("What travels", (
        "The paper's §1: the face is modelled once, the avatar is sent once, afterwards only the emotion travels, "
        "at one of three display levels. Both ends share the template (connectivity, UVs, regions) and the emotion "
        f"library: {res['shared_tables']['template']}, rule {res['shared_tables']['emotion_rule']} (the receiver "
        f"app, viewer.html without the data, is {res['shared_tables']['receiver_app_bytes'] / 1000:.0f} KB: "
        "three.js, the decoder and these tables, installed once like any app). The package carries only quantized "
        "vertex positions, the texture and a versioned header with a CRC-32; the emotion displacements are "
        "derived on the receiver by the percentage-transfer rule from the decoded face.\n\n"
        + (f"The animation: {animation.n_frames} frames at {res['fps']} fps ({res['duration_s']:.1f} s) through "
           + ", ".join(n for n, _ in SCRIPT) + ", each held 0.6 s and eased over 0.5 s, with head motion "
           "(yaw +-8, pitch +-4, roll +-2 deg). " if res["source"] == "script" else
           f"The animation: tracked from the sender's video {res['sender']['video']} ({animation.n_frames} frames at "
           f"{res['sender']['fps']:g} fps, {res['duration_s']:.1f} s; face found on {res['sender']['found_frames']}; "
           f"track.json), the emotion weights and head pose of workbench.affect.tracking; level 3 is that video "
           "re-encoded. ")
        + "Open viewer.html to watch avatar + stream decoded in the browser."))
    rep.add_table("The three display levels (same animation)", res["levels"],
                  ["level", "sent_once_bytes", "streamed_bytes", "total_bytes", "kbit_s", "x_stream", "what"])
    rep.add_html("<figure>" + bar_chart_svg(res["levels"], "Bitrate of each level") + "</figure>")
    rep.add_table("Targets", [
        {"target": "avatar package <= 25 KB", "measured": f"{res['avatar_bytes']} B", "met": res["avatar_bytes"] <= 25_000},
        {"target": "emotion stream <= 2 kbit/s", "measured": f"{res['stream_kbit_s']:.3f} kbit/s",
         "met": res["stream_kbit_s"] <= 2.0},
        {"target": "video >= 100 x stream", "measured": f"{res['video_over_stream']:.0f} x",
         "met": res["video_over_stream"] >= 100},
        {"target": "decoded animated mesh within 0.2 mm", "measured": f"{res['animated_max_error_mm']:.3f} mm max",
         "met": res["animated_max_error_mm"] <= 0.2},
    ])
    rep.add_table("Decoding error (mm)", {
        "package vertices, max (quantization step "
        f"{res['avatar_config']['vertex_step_mm']} mm)": res["decode_max_error_mm"],
        "animated mesh, max over frames and vertices": res["animated_max_error_mm"],
        "animated mesh, mean": res["animated_mean_error_mm"],
        "expression only (no pose), max": res["expression_only_max_error_mm"],
    })
    rep.add_table("Avatar package sections (bytes)", res["avatar_sections_bytes"])
    rep.add_table("Avatar size against texture quality", res["avatar_quality"])
    rep.add_figure(f"The decoded avatar at each quality ({res['avatar_config']['texture_size_px']} px texture)",
                   "avatar_quality.png", f"renderer: {res['renderer']}")
    rep.add_table("Emotion stream: bits per frame by frame type", res["bits_by_frame_type"])
    rep.add_table("Emotion stream: the same frames under other codings", res["coding_alternatives"])
    rep.add_table("Raw video (OpenCV VideoWriter; PSNR of the decoded video against the rendered frames)",
                  res["videos"], ["file", "codec", "crf", "bytes", "kbit_s", "psnr_mean_db", "psnr_min_db",
                                  "encode_s"])
    rep.add_text("Video codec", res["video_codec"] + ". The OpenCV wheel has no H.264 encoder; VP9 is the "
                 "strongest codec it has. The frames are clean renders on a white background, the easiest "
                 "case for a video codec, so a camera's noisy frames would cost more.")
    rep.add_figure("One frame: raw render, decoded video, avatar decoded from package + stream", "frame_compare.png")
    rep.add_table("Emoticon level: the state changes (frame, code)",
                  [{"frame": f, "time_s": f / res["fps"], "emoticon": EMOTICONS[c]} for f, c in res["emoticon_events"]])
    lat = res["latency"]
    rep.add_table("Loopback latency, live server to painted frame",
                  {k: (json.dumps(v) if isinstance(v, dict) else v) for k, v in lat.items()})
    rep.add_config({"avatar": res["avatar_config"], "stream": res["stream_config"], "renderer": res["renderer"]})
    rep.add_timings({k: v for k, v in res["timings_s"].items() if k != "total"})
    rep.write(out)

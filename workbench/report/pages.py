"""The figures and HTML pages of the stereo and reconstruct pipelines (paper figs 2-5).

Figures are drawn from a run's results (OpenCV for image overlays, the ray-casting renderer
:mod:`workbench.render.rendering` for meshes) and written next to ``report.html`` in the run's folder
through :mod:`workbench.io`. Pages name the capture relative to the run folder (or by its last
two folder names), never by an absolute path of the machine that made them.
"""
from __future__ import annotations

from pathlib import Path

import numpy as np

from workbench import io, log


# ----------------------------------------------------------------------------- image figures


# report panels are at most this wide: a 40 MP capture drew 14592 px, 31 MB figures
FIGURE_MAX_WIDTH_PX = 1280


def _display(img: np.ndarray):
    """``img`` at most :data:`FIGURE_MAX_WIDTH_PX` wide (INTER_AREA), and the scale used."""
    import cv2

    s = min(1.0, FIGURE_MAX_WIDTH_PX / img.shape[1])
    if s == 1.0:
        return img, 1.0
    size = (max(1, round(img.shape[1] * s)), max(1, round(img.shape[0] * s)))
    return cv2.resize(img, size, interpolation=cv2.INTER_AREA), s


def _px(uv, s: float) -> tuple[int, int]:
    """A raw pixel position drawn at display scale ``s`` (pixel centres map to pixel centres)."""
    return int(round((uv[0] + 0.5) * s - 0.5)), int(round((uv[1] + 0.5) * s - 0.5))


def skin_figure(capture, sparse) -> np.ndarray:
    """Skin mask with its box and row/column-sum profiles, left | right (paper fig 2)."""
    import cv2

    panels = []
    for img, skin in ((capture.left_rgb, sparse.skin_left), (capture.right_rgb, sparse.skin_right)):
        img, s = _display(img)
        mask = skin.mask
        if s != 1.0:
            mask = cv2.resize(mask.astype(np.uint8), (img.shape[1], img.shape[0]), interpolation=cv2.INTER_NEAREST) > 0
        vis = (0.45 * img).astype(np.uint8)
        vis[mask] = img[mask]
        u0, v0, u1, v1 = skin.box_px
        cv2.rectangle(vis, _px((u0, v0), s), _px((u1, v1), s), (255, 40, 40), 2)
        cols, rows = mask.sum(axis=0), mask.sum(axis=1)
        h, w = mask.shape
        pc = (h - 1 - 60 * cols / max(cols.max(), 1)).astype(np.int32)
        pr = (60 * rows / max(rows.max(), 1)).astype(np.int32)
        cv2.polylines(vis, [np.c_[np.arange(w), pc].astype(np.int32)], False, (255, 255, 0), 1)
        cv2.polylines(vis, [np.c_[pr, np.arange(h)].astype(np.int32)], False, (255, 255, 0), 1)
        cv2.putText(vis, f"skin {int(skin.mask.sum())} px  box {skin.box_px}", (8, 20),
                    cv2.FONT_HERSHEY_SIMPLEX, 0.5, (255, 255, 255), 1, cv2.LINE_AA)
        panels.append(vis)
    return np.hstack(panels)


def match_figure(capture, sparse) -> np.ndarray:
    """Left image with an arrow from each left corner to its match's right position (fig 3)."""
    import cv2

    vis, s = _display(capture.left_rgb)
    vis = vis.copy()
    for uvl, uvr in zip(sparse.uv_left_px, sparse.uv_right_px):
        cv2.arrowedLine(vis, _px(uvl, s), _px(uvr, s), (40, 255, 40), 1, cv2.LINE_AA, tipLength=0.05)
        cv2.circle(vis, _px(uvl, s), 2, (255, 40, 40), -1)
    cv2.putText(vis, f"{len(sparse.uv_left_px)} verified matches ({sparse.check}); arrows: left -> right position",
                (8, 20), cv2.FONT_HERSHEY_SIMPLEX, 0.45, (255, 255, 255), 1, cv2.LINE_AA)
    right, _ = _display(capture.right_rgb)
    return np.hstack([vis, right])


def _heat(values: np.ndarray, vmax: float) -> np.ndarray:
    """(n,) -> (n, 3) uint8 blue (0) .. red (vmax) colours."""
    from workbench.report.html import colormap_rgb

    return colormap_rgb(values, 0.0, max(vmax, 1e-9), "jet")


def capture_label(capture, out_dir, recorded: str | None = None) -> str:
    """How a page in ``out_dir`` names its capture (:func:`workbench.io.display_path`).

    ``recorded`` is params.json's ``capture_dir``, relative to the run folder; when the page is
    written in a temporary folder inside the run folder, it tells which folder that is."""
    import os

    from workbench.io import display_path

    out_dir = Path(out_dir)
    if recorded and not os.path.isabs(str(recorded)):
        for base in (out_dir, out_dir.parent):
            if os.path.realpath(base / recorded) == os.path.realpath(capture.path):
                return display_path(capture.path, base)
    return display_path(capture.path, out_dir)


# ----------------------------------------------------------------------------- pages


def stereo_page(out_dir: Path, capture, sparse, config_dict: dict, title: str = "Stereo front end",
                capture_name: str | None = None):
    """Figs 2 and 3, counts, the disparity histogram; returns the Report (not yet written).

    ``capture_name`` is how the page names the capture (default :func:`capture_label`)."""
    from workbench.report.html import Report, histogram_png

    out_dir = Path(out_dir)
    io.write_image_rgb(out_dir / "fig2_skin.png", skin_figure(capture, sparse))
    io.write_image_rgb(out_dir / "fig3_matches.png", match_figure(capture, sparse))
    disp = sparse.uv_left_px[:, 0] - sparse.uv_right_px[:, 0]
    io.write_image_rgb(out_dir / "disparity_hist.png",
                       histogram_png({"x_left - x_right": disp}, bins=30, xlabel="disparity (px)",
                                     title="Disparity of the verified matches"))
    rep = Report(title)
    rep.add_text("Input", f"Capture: {capture_name or capture_label(capture, out_dir)}\nRig: {capture.calib.rig}; image "
                 f"{capture.calib.image_size_px[0]}x{capture.calib.image_size_px[1]} px.\n"
                 + ("Points are in millimetres (calibrated parallel rig)." if sparse.metric else
                    "Points are in unit-baseline units: the scale of a general pair is unknown until alignment."))
    rep.add_table("Counts per stage", _flatten(sparse.stats))
    rep.add_figure("Fig. 2 — skin segmentation and face box", "fig2_skin.png",
                   "Biggest skin blob of each image (bright), its bounding box (red) from the row/column sums (yellow).")
    rep.add_figure("Fig. 3 — verified corner matches", "fig3_matches.png",
                   f"Arrows from each left corner to its right-image position; check: {sparse.check}.")
    rep.add_figure("Disparity histogram", "disparity_hist.png", "")
    if sparse.depth_comparison:
        rep.add_table("Depth: paper eqs 6-7 vs linear triangulation", _flatten(sparse.depth_comparison))
    return rep


def _flatten(d: dict, prefix: str = "") -> dict:
    out = {}
    for k, v in d.items():
        key = f"{prefix}{k}"
        if isinstance(v, dict):
            out.update(_flatten(v, key + "."))
        else:
            out[key] = v
    return out


def reconstruct_report(out_dir: Path, rec, capture, params: dict, timings: dict) -> Path:
    """Write figs 2-5, tables and an interactive viewer for one reconstruction; returns the page."""
    from workbench.render import rendering
    from workbench.render.compositing import image_grid, overlay_on_image
    from workbench.surface.closest import point_to_surface_mm
    from workbench.report.html import histogram_png, mesh_viewer_html

    out_dir = Path(out_dir)
    rep = stereo_page(out_dir, capture, rec.sparse, params.get("config", {}), title="Reconstruction",
                      capture_name=capture_label(capture, out_dir, params.get("capture_dir")))
    t = rec.template
    fit = rec.fit
    tex_path = out_dir / "face_texture.png"
    texture = io.read_image_rgb(tex_path) if tex_path.is_file() else None
    # fig 4: template vs deformed (template frame), coloured by the displacement
    disp = np.linalg.norm(fit.vertices_template_mm - t.vertices_mm, axis=1)
    vmax = max(float(np.percentile(disp, 99)), 1.0)
    log.info("rendering report figures")
    views = []
    for view in ("front", "left30", "profile"):   # 480x360 panels: the page shows them at that size
        views.append(rendering.render_mesh(t.vertices_mm, t.faces, view=view, width=480, height=360))
        views.append(rendering.render_mesh(fit.vertices_template_mm, t.faces, view=view, width=480, height=360,
                                           vertex_colors=_heat(disp, vmax)))
    labels = ["template", f"fitted (colour = |d|, red = {vmax:.1f} mm)"] * 3
    io.write_image_rgb(out_dir / "fig4_template_vs_fitted.png", image_grid(views, 2, labels))
    rep.add_figure("Fig. 4 — template and fitted face", "fig4_template_vs_fitted.png",
                   "Left: the template; right: the fitted face in the template's frame, coloured by how far "
                   "each vertex moved (blue 0 mm, red at the 99th percentile).")
    # fig 5: back-projection onto the left photo (its lens model included) + textured 3-D model
    import cv2

    from workbench.camera import Camera
    from workbench.conversions import scale_K

    w, h = capture.calib.image_size_px
    pw = min(w, 640)                                 # panels at most 640 px wide, the capture's aspect
    ph = int(round(h * pw / w))
    # drawn at panel size (K scaled with the pixel-centre convention; the lens model is in
    # normalised coordinates, so it stays): a 40 MP capture rendered at 40 MP took 38 s
    photo = capture.left_rgb if pw == w else cv2.resize(capture.left_rgb, (pw, ph), interpolation=cv2.INTER_AREA)
    cam = Camera(scale_K(capture.calib.K_left, pw / w), image_size_px=(pw, ph), dist_coeffs=capture.calib.dist_left)
    wire = rendering.render_mesh_layers(rec.vertices_cam_mm, t.faces, view="camera", camera=cam,
                                        vertex_colors=_heat(np.zeros(t.n_vertices), 1.0), wireframe=True,
                                        line_rgb=(0.24, 0.9, 1.0))
    overlay = overlay_on_image(photo, wire.rgb, wire.coverage_mask, alpha=0.55)
    panels = [overlay]
    if texture is not None:
        for view in ("front", "left30", "right30"):
            panels.append(rendering.render_mesh(fit.vertices_template_mm, t.faces, uvs=t.uvs, texture=texture,
                                                view=view, width=pw, height=ph))
    io.write_image_rgb(out_dir / "fig5_backprojection.png",
                       image_grid(panels, 2, ["fitted mesh over the left image", "textured: front",
                                                        "textured: left 30°", "textured: right 30°"][:len(panels)]))
    rep.add_figure("Fig. 5 — back-projection and textured model", "fig5_backprojection.png",
                   "The fitted mesh rendered through the left camera's calibration (lens distortion included) "
                   "over its image, visible triangle edges drawn, and the model textured from the images.")
    # residuals
    d = point_to_surface_mm(rec.points_cam_mm, rec.vertices_cam_mm, t.faces)
    io.write_image_rgb(out_dir / "residual_hist.png",
                       histogram_png({"corner to fitted surface": np.minimum(d, 10.0)}, bins=40,
                                     xlabel="distance (mm, clipped at 10)", title="Fit residuals"))
    rep.add_figure("Fit residuals", "residual_hist.png",
                   f"Distance of each sparse corner to the fitted surface: median {np.median(d):.2f} mm, "
                   f"90th percentile {np.percentile(d, 90):.2f} mm.")
    rep.add_table("Parameters α (−1 … 1)", [{"parameter": k, "alpha": v} for k, v in params["alpha"].items()])
    rep.add_table("Alignment and correspondence", {
        "scale source": params["scale_source"], **{f"initial.{k}": v for k, v in params["camera_from_template_initial"].items()
                                                  if not isinstance(v, list)},
        "final scale": params["camera_from_template"]["scale"], **params["correspondence"],
        "rms residual (mm)": params["residuals"]["rms_mm"], "rms normal residual (mm)": params["residuals"]["rms_normal_mm"],
    })
    rep.add_timings({k: v for k, v in timings.items() if "." not in k and k not in ("total", "reconstruct_with_outputs")})
    colors = sample_texture(texture, t.uvs) if texture is not None else None
    rep.add_html("<h2>Interactive 3-D view</h2><p>Drag to rotate.</p>"
                 + mesh_viewer_html(fit.vertices_template_mm, t.faces, colors=colors, frame="template"))
    rep.add_config(params.get("config", {}))
    return rep.write(out_dir)


def sample_texture(texture: np.ndarray, uvs: np.ndarray) -> np.ndarray:
    """(n, 3) uint8 texture colour at each per-vertex UV (v down)."""
    h, w = texture.shape[:2]
    c = np.clip((uvs[:, 0] * w).astype(int), 0, w - 1)
    r = np.clip((uvs[:, 1] * h).astype(int), 0, h - 1)
    return texture[r, c]


def animate_report(title: str, result: dict, shown0, shown_faces, shown_uvs, shown_tex, shown: dict, timings: dict):
    """The page of ``workbench animate``: ``result`` is animate.json's content, ``shown0`` /
    ``shown`` the displayed avatar's neutral and emotion vertices (template frame, mm) on
    ``shown_faces`` with ``shown_uvs`` into ``shown_tex``; emotions_grid.png and
    interpolation_strip.png beside the page. Returns the Report."""
    import json

    from workbench.report.html import Report, mesh_viewer_html

    method, steps, comparison = result["transfer"], result["steps"], result["comparison"]
    tex_stats, bandwidth, validation = result["texture"], result["bandwidth"], result["gltf_validation"]
    rep = Report(title)
    rep.add_text("Method", f"Emotions (EMFACS prototypes from FACS AU fields, meshes/emotions.json) transferred "
                 f"to the fitted face by '{method}' transfer in the face's own template frame. "
                 "See meshes/EMOTIONS.md for the AU magnitudes.")
    rep.add_figure("Six emotions and neutral (frontal, textured)", "emotions_grid.png")
    rep.add_figure(f"Neutral to happy in {steps} steps", "interpolation_strip.png")
    rep.add_table("Transfer on the template itself (max error, mm)", comparison["on_template"])
    rep.add_table("Percentage vs deformation transfer on the fitted face (mm)", comparison["on_fitted_face"])
    rep.add_table("Per-region displacement ratio target / source", comparison["region_ratio_target_over_source"])
    tex_rows = [{"measure": k, **v} for k, v in tex_stats.items() if k.startswith("photometric")]
    if tex_rows:
        rep.add_table("Texture: left-only vs left+right blend (photometric error, grey levels)", tex_rows)
        rep.add_text("Texture note", tex_stats.get("note", ""))
    rep.add_table("Bandwidth", {k: (json.dumps(v) if isinstance(v, dict) else v) for k, v in bandwidth.items()})
    rep.add_table("glTF validation", validation)
    rep.add_html("<h2>Interactive avatar</h2><p>Drag to rotate; the sliders blend the emotions (morph targets, "
                 "as in avatar.glb).</p>" + mesh_viewer_html(
                     shown0, shown_faces, colors=sample_texture(shown_tex, shown_uvs),
                     morph_targets={n: v for n, v in shown.items() if n != "neutral"}))
    rep.add_timings({k: v for k, v in timings.items() if k != "total"})
    return rep


def demo_index(out: Path, capture_name: str, sections: list[dict], timings: dict) -> Path:
    """OUT/index.html of ``workbench demo``: one section per step (title, href, thumb, facts)
    linking its report, and the seconds per step; ``capture_name`` as the page names the input."""
    import html

    rows = []
    for s in sections:
        thumb = f'<a href="{html.escape(s["href"])}"><img src="{html.escape(s["thumb"])}" alt="{html.escape(s["title"])}"></a>' \
            if s.get("thumb") else ""
        facts = "".join(f"<li>{html.escape(k)}: {html.escape(str(v))}</li>" for k, v in s.get("facts", {}).items())
        rows.append(f'<section><h2><a href="{html.escape(s["href"])}">{html.escape(s["title"])}</a></h2>'
                    f'{thumb}<ul>{facts}</ul></section>')
    t = "".join(f"<tr><td>{html.escape(k)}</td><td>{v:.1f} s</td></tr>" for k, v in timings.items())
    page = f"""<!DOCTYPE html>
<html lang="en"><head><meta charset="utf-8"><title>workbench demo</title>
<style>body{{font-family:sans-serif;max-width:1100px;margin:2em auto;color:#222}}
section{{border-top:1px solid #ccc;padding:0.5em 0}} img{{max-width:100%;max-height:320px;border:1px solid #ddd}}
table{{border-collapse:collapse}} td{{padding:2px 10px;border-bottom:1px solid #eee}}</style></head>
<body><h1>Parametric face modelling and affect synthesis — demo</h1>
<p>Input: the bundled synthetic capture <code>{html.escape(capture_name)}</code> (a parallel stereo rig; the
face is the template deformed within its bounds and textured with a procedural skin, so its ground truth is
exact). Each section links to its pipeline's full report.</p>
{''.join(rows)}
<h2>Time per step</h2><table>{t}</table>
<p>Figures are ray-cast on the CPU (Open3D's Embree scene, <code>workbench/render/rendering.py</code>): no display, GPU or
renderer process.</p></body></html>
"""
    path = out / "index.html"
    io.write_text(path, page)
    return path

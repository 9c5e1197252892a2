"""Figures and the HTML page of a calibration run (arrays and a Report; the pipeline writes files).

- :func:`detection_png`: one board image with the detected corners (corner 0 ringed, the row
  direction drawn) and the calibrated model's reprojections;
- :func:`per_view_errors_png`: per-image RMS reprojection error bars;
- :func:`distortion_field_png`: the pixel displacement the lens model adds over the whole image
  (colour = magnitude, arrows = direction, exaggerated), its predicted 1-sigma uncertainty, and
  the outline of the image area the boards covered;
- :func:`calibration_report`: the page, from a StereoCalibration or CameraCalibration.

Examples
--------
>>> import numpy as np
>>> img = per_view_errors_png(["a", "b"], {"left": np.array([0.1, 0.2])})
>>> img.shape[2], img.dtype.name
(3, 'uint8')
"""
from __future__ import annotations

import math

import numpy as np

from workbench.acquire import calibration as cal
from workbench.conversions import rotation_angle_deg, rotation_vector
from workbench.report.html import PALETTE_RGB, Report


def _text(img, s, org, scale=0.5, color=(20, 20, 20), thick=1, halo=(255, 255, 255)):
    import cv2

    if halo is not None:
        cv2.putText(img, s, org, cv2.FONT_HERSHEY_SIMPLEX, scale, halo, thick + 2, cv2.LINE_AA)
    cv2.putText(img, s, org, cv2.FONT_HERSHEY_SIMPLEX, scale, color, thick, cv2.LINE_AA)


_ON_DARK = {"color": (255, 255, 255), "halo": (0, 0, 0)}


def detection_png(gray: np.ndarray, det: cal.BoardDetection, cam: cal.CameraCalibration | None = None,
                  board: cal.BoardSpec | None = None) -> np.ndarray:
    """(h, w, 3) uint8 RGB: ``gray`` with detected corners (green), reprojections (red +) and RMS."""
    import cv2

    img = cv2.cvtColor(np.asarray(gray), cv2.COLOR_GRAY2RGB)
    sh = 8                                                       # sub-pixel drawing: 3 fractional bits
    pts = np.round(det.corners_px * (1 << 3)).astype(np.int32)
    if board is not None and board.kind == "chessboard":
        cols = board.inner_corners[0]
        rows = len(det.corners_px) // cols
        for j in range(rows):
            cv2.polylines(img, [pts[j * cols:(j + 1) * cols].reshape(-1, 1, 2)], False, (80, 160, 255), 1,
                          cv2.LINE_AA, 3)
    for p in pts:
        cv2.circle(img, tuple(int(x) for x in p), 3 * sh, (40, 200, 40), 1, cv2.LINE_AA, 3)
    cv2.circle(img, tuple(int(x) for x in pts[0]), 7 * sh, (255, 160, 0), 2, cv2.LINE_AA, 3)
    label = f"{det.name}: {len(det.ids)} corners ({det.method})"
    if cam is not None and det.name in cam.view_names:
        i = cam.view_names.index(det.name)
        rvec = cv2.Rodrigues(cam.R_cam_from_board[i])[0]
        proj, _ = cv2.projectPoints(det.object_points_mm, rvec, cam.t_cam_from_board_mm[i], cam.K, cam.dist)
        for q in proj.reshape(-1, 2):
            u, v = (int(round(x)) for x in q)
            cv2.drawMarker(img, (u, v), (230, 30, 30), cv2.MARKER_CROSS, 7, 1, cv2.LINE_AA)
        label += f", RMS {cam.per_view_rms_px[i]:.3f} px"
    _text(img, label, (8, 20))
    _text(img, "green o detected, red + reprojected, orange ring = corner 0", (8, img.shape[0] - 10), 0.42)
    return img


def contact_sheet(images: list[np.ndarray], scale: float = 0.5, per_row: int = 4) -> np.ndarray:
    """Thumbnails of equal-size RGB images in rows -> one (H, W, 3) uint8 image."""
    import cv2

    if not images:
        raise ValueError("images must hold at least one image")
    h, w = images[0].shape[:2]
    tw, th = int(round(w * scale)), int(round(h * scale))
    thumbs = [cv2.resize(im, (tw, th), interpolation=cv2.INTER_AREA) for im in images]
    rows = int(math.ceil(len(thumbs) / per_row))
    sheet = np.full((rows * (th + 4), min(per_row, len(thumbs)) * (tw + 4), 3), 255, np.uint8)
    for k, t in enumerate(thumbs):
        r, c = divmod(k, per_row)
        sheet[r * (th + 4):r * (th + 4) + th, c * (tw + 4):c * (tw + 4) + tw] = t
    return sheet


def per_view_errors_png(names: list[str], series: dict, width: int = 900, height: int = 320) -> np.ndarray:
    """Grouped bars of per-view RMS reprojection error (px): ``series`` label -> (v,) values."""
    import cv2

    names = [str(n) for n in names]
    vals = {k: np.asarray(v, float) for k, v in series.items()}
    for k, v in vals.items():
        if v.shape != (len(names),):
            raise ValueError(f"series[{k!r}] must have one value per name ({len(names)}); got shape {v.shape}")
    img = np.full((height, width, 3), 255, np.uint8)
    x0, y0, x1, y1 = 60, 30, width - 15, height - 60
    top = max([float(np.nanmax(v)) for v in vals.values() if v.size] + [1e-3]) * 1.15
    step = 10 ** math.floor(math.log10(top / 4))
    step = next(m * step for m in (1, 2, 5, 10) if top / (m * step) <= 6)
    for t in np.arange(0, top + 1e-12, step):
        y = int(round(y1 - (y1 - y0) * t / top))
        cv2.line(img, (x0, y), (x1, y), (225, 225, 225), 1)
        _text(img, f"{t:.3g}", (8, y + 4), 0.4)
    n, k = max(len(names), 1), max(len(vals), 1)
    gw = (x1 - x0) / n
    bw = max(1, int(gw * 0.8 / k))
    for si, (label, v) in enumerate(vals.items()):
        color = PALETTE_RGB[si % len(PALETTE_RGB)]
        for i, e in enumerate(v):
            if not math.isfinite(e):
                continue
            xa = int(x0 + i * gw + gw * 0.1 + si * bw)
            cv2.rectangle(img, (xa, int(round(y1 - (y1 - y0) * e / top))), (xa + bw - 1, y1), color, -1)
        cv2.rectangle(img, (x1 - 150, y0 + 4 + 18 * si), (x1 - 138, y0 + 16 + 18 * si), color, -1)
        _text(img, label, (x1 - 132, y0 + 15 + 18 * si), 0.42)
    cv2.line(img, (x0, y1), (x1, y1), (60, 60, 60), 1)
    every = max(1, int(math.ceil(n / 30)))
    for i, name in enumerate(names):
        if i % every == 0:
            org = (int(x0 + i * gw + gw * 0.1), y1 + 16)
            _text(img, name[-12:], org, 0.35)
    _text(img, "RMS reprojection error per image (px)", (x0, 20), 0.5)
    return img


def distortion_field_png(cam: cal.CameraCalibration, detections: list[cal.BoardDetection] | None = None,
                         title: str = "") -> np.ndarray:
    """Two panels over the image frame: the model's displacement field and its predicted uncertainty.

    Left: colour = |displacement| (px, scale bar), arrows = direction, drawn 20x / scaled so the
    longest is 40 px. Right: predicted 1-sigma uncertainty of the field (px). White outline: the
    union of the boards' outlines (where the model was measured).
    """
    import cv2

    w, h = cam.image_size_px
    fld = cal.distortion_field(cam.K, cam.dist, (w, h), step_px=4.0)
    mag = np.linalg.norm(fld.displacement_px, axis=-1)
    mag_img = cv2.resize(mag.astype(np.float32), (w, h), interpolation=cv2.INTER_LINEAR)
    std = cam.field_std_px if cam.field_std_px is not None else np.zeros((2, 2))
    std_img = cv2.resize(np.asarray(std, np.float32), (w, h), interpolation=cv2.INTER_LINEAR)
    mask = np.zeros((h, w), np.uint8)
    for d in detections or []:
        cv2.fillConvexPoly(mask, cv2.convexHull(d.corners_px.astype(np.float32)).astype(np.int32), 255)
    contours, _ = cv2.findContours(mask, cv2.RETR_EXTERNAL, cv2.CHAIN_APPROX_SIMPLE)
    panels = []
    for name, field_img in (("displacement", mag_img), ("1-sigma uncertainty", std_img)):
        hi = float(np.nanmax(field_img)) if np.isfinite(field_img).any() else 1.0
        hi = hi if hi > 1e-9 else 1.0
        norm = np.clip(np.nan_to_num(field_img / hi, posinf=1.0) * 255, 0, 255).astype(np.uint8)
        panel = cv2.cvtColor(cv2.applyColorMap(norm, cv2.COLORMAP_VIRIDIS), cv2.COLOR_BGR2RGB)
        if name == "displacement":
            f = cal.distortion_field(cam.K, cam.dist, (w, h), step_px=40.0)
            d = f.displacement_px
            longest = float(np.linalg.norm(d, axis=-1).max())
            scale = 40.0 / longest if longest > 1e-9 else 0.0
            for j, v in enumerate(f.v_px):
                for i, u in enumerate(f.u_px):
                    tip = (int(round(u + scale * d[j, i, 0])), int(round(v + scale * d[j, i, 1])))
                    cv2.arrowedLine(panel, (int(round(u)), int(round(v))), tip, (255, 255, 255), 1, cv2.LINE_AA,
                                    tipLength=0.25)
            note = f"|d| max {longest:.2f} px (arrows x{scale:.0f})"
        else:
            note = f"max {hi:.2f} px, p95 {float(np.percentile(std, 95)):.2f} px"
        cv2.drawContours(panel, contours, -1, (255, 255, 255), 2, cv2.LINE_AA)
        cv2.drawContours(panel, contours, -1, (0, 0, 0), 1, cv2.LINE_AA)
        bar = np.linspace(255, 0, h // 2).astype(np.uint8)[:, None].repeat(14, 1)
        bar = cv2.cvtColor(cv2.applyColorMap(bar, cv2.COLORMAP_VIRIDIS), cv2.COLOR_BGR2RGB)
        panel[h // 4:h // 4 + len(bar), w - 24:w - 10] = bar
        _text(panel, f"{hi:.2f}", (w - 70, h // 4 + 4), 0.4, **_ON_DARK)
        _text(panel, "0", (w - 40, h // 4 + len(bar)), 0.4, **_ON_DARK)
        _text(panel, f"{title} {name} (px)".strip(), (8, 20), 0.5, **_ON_DARK)
        _text(panel, note, (8, h - 10), 0.45, **_ON_DARK)
        panels.append(panel)
    gap = np.full((h, 8, 3), 255, np.uint8)
    return np.hstack([panels[0], gap, panels[1]])


def model_comparison_rows(cam: cal.CameraCalibration) -> list[dict]:
    """One table row per measured model: fit, held-out error, predicted and actual extrapolation."""
    chosen = cal.distortion_field(cam.K, cam.dist, cam.image_size_px, 10.0).displacement_px
    rows = []
    for m, st in cam.model_stats.items():
        other = cal.distortion_field(np.array(st["K"]), np.array(st["dist"]), cam.image_size_px, 10.0).displacement_px
        diff = np.linalg.norm(other - chosen, axis=-1)
        rows.append({
            "model": m + (" (chosen)" if m == cam.distortion_model else ""),
            "terms": ", ".join(cal.DISTORTION_MODELS[m][0]) or "-",
            "RMS px": st["rms_px"], "held-out RMS px": st.get("heldout_rms_px"),
            "field 1-sigma p95 px": st["field_std_p95_px"], "field 1-sigma max px": st["field_std_max_px"],
            "field vs chosen, max px": round(float(diff.max()), 3),
        })
    return rows


def _camera_rows(cams: dict) -> list[dict]:
    rows = []
    for name, c in cams.items():
        rows.append({"camera": name, "fx px": c.K[0, 0], "fy px": c.K[1, 1], "cx px": c.K[0, 2], "cy px": c.K[1, 2],
                     "k1": c.dist[0], "k2": c.dist[1], "p1": c.dist[2], "p2": c.dist[3], "k3": c.dist[4],
                     "model": c.distortion_model, "views": len(c.view_names), "RMS px": c.rms_px,
                     "board area covered": c.coverage.get("area"), "radial reach": c.coverage.get("radial")})
    return rows


def calibration_report(result, board: cal.BoardSpec, figures: dict, config: cal.CalibrationConfig,
                       skipped: dict, notes: list[str]) -> Report:
    """The calibration page.

    Parameters
    ----------
    result : StereoCalibration or CameraCalibration
    figures : {"fields": [relative png, ...], "errors": relative png, "corners": [relative png, ...]}
    skipped : image name -> reason it was not used
    notes : warnings and advice to show first
    """
    stereo = isinstance(result, cal.StereoCalibration)
    cams = {"left": result.left, "right": result.right} if stereo else {"camera": result}
    r = Report("Calibration" + (" of a stereo rig" if stereo else " of one camera"))
    summary = (f"Board: {board.kind}, {board.inner_corners[0]} x {board.inner_corners[1]} inner corners, "
               f"{board.square_mm:g} mm squares. ")
    if stereo:
        summary += (f"{len(result.view_names)} pairs used for the rig; stereo RMS reprojection error "
                    f"{result.rms_px:.3f} px. Baseline {result.baseline_mm:.2f} mm.")
    else:
        summary += f"{len(result.view_names)} views used; RMS reprojection error {result.rms_px:.3f} px."
    r.add_text("Summary", summary)
    if notes or skipped:
        lines = list(notes) + [f"{k}: not used ({v})" for k, v in skipped.items()]
        r.add_text("Warnings", "\n\n".join(lines))
    r.add_table("Intrinsics", _camera_rows(cams))
    if stereo:
        R = result.R_right_from_left
        rvec_deg = np.degrees(rotation_vector(R))
        r.add_table("Extrinsics (X_right = R X_left + t, mm)", {
            "t mm": np.round(result.t_right_from_left_mm, 3).tolist(), "baseline mm": round(result.baseline_mm, 3),
            "rotation angle deg": round(rotation_angle_deg(R, np.eye(3)), 4),
            "rotation vector deg": np.round(rvec_deg, 4).tolist(), "R": np.round(R, 6).tolist(),
            "stereo mode": result.stereo_mode, "stereo RMS px": round(result.rms_px, 4)})
    for name, c in cams.items():
        if c.model_stats:
            r.add_table(f"Distortion models, {name} camera (single-camera fits)", model_comparison_rows(c))
    r.add_text("How the distortion model was chosen", (
        "Every model is fitted; its held-out RMS is the reprojection error of views left out of the fit "
        f"({config.heldout_folds}-fold over views, pose by PnP). The field 1-sigma columns propagate the "
        "intrinsics' covariance to the distortion field over the whole image, including where no board was: "
        "that is how far the model may extrapolate wrongly. 'auto' takes the richest radial order whose "
        f"predicted 1-sigma stays within {config.max_field_std_p95_px} px (p95) and {config.max_field_std_px} px "
        "(max); tangential terms are always kept. 'field vs chosen' is how far each model's field departs "
        "from the chosen one anywhere in the image."))
    for png in figures.get("fields", []):
        r.add_figure("Distortion field", png, "Left: displacement the lens model adds (raw minus ideal pixel), "
                     "arrows exaggerated; right: its predicted 1-sigma uncertainty. White outline: image area "
                     "covered by boards.")
    if figures.get("errors"):
        r.add_figure("Reprojection error per image", figures["errors"], "RMS over each image's corners")
    for png in figures.get("corners", []):
        r.add_figure("Detected corners" if png == figures["corners"][0] else "", png,
                     f"{png}: detected corners (green), reprojections (red), corner 0 ringed; half size")
    r.add_config(config)
    return r


def write_calibration_report(folder, fc, board: cal.BoardSpec, config: cal.CalibrationConfig) -> None:
    """The figures and report.html of a :class:`workbench.acquire.board_folder.FolderCalibration`
    into ``folder``, with ``fc.timings_s`` and the time the report took."""
    import time
    from pathlib import Path

    from workbench import io

    t0 = time.perf_counter()
    folder = Path(folder)
    figs = {"fields": [], "corners": []}
    for (name, cam), side in zip(fc.cameras.items(), fc.sides):
        png = f"distortion_{side}.png"
        io.write_image_rgb(folder / png, distortion_field_png(cam, fc.detections[side], name))
        figs["fields"].append(png)
    if fc.stereo:
        names = list(fc.result.view_names)
        series = {"left (stereo)": fc.result.per_view_rms_px[:, 0], "right (stereo)": fc.result.per_view_rms_px[:, 1]}
    else:
        names = [d.name for d in fc.detections["left"]]
        series = {"camera": fc.result.per_view_rms_px}
    io.write_image_rgb(folder / "per_view_errors.png", per_view_errors_png(names, series))
    figs["errors"] = "per_view_errors.png"
    for (name, cam), side in zip(fc.cameras.items(), fc.sides):
        # one half-size sheet per camera: PNG-encoding every full-size image is slow
        drawn = [detection_png(fc.grays[d.name], d, cam, board) for d in fc.detections[side]]
        png = f"corners_{side}.png"
        io.write_image_rgb(folder / png, contact_sheet(drawn))
        figs["corners"].append(png)
    page = calibration_report(fc.result, board, figs, config, fc.skipped, fc.notes)
    page.add_timings({**fc.timings_s, "report": time.perf_counter() - t0})
    page.write(folder)

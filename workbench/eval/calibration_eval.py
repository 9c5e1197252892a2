"""Calibration accuracy on synthetic boards: errors per parameter over board count, coverage,
noise, blur and lens, for each distortion model and stereo mode.

``workbench measure-calibration`` (``pipelines/measure_calibration.py``) runs it.

Each scenario renders a board set through the toed-in synthetic rig of
:func:`workbench.synth.board_synth.toed_in_rig` (640 x 480, f ~ 990 px, 96 mm baseline), detects the
corners once, and calibrates it with every (distortion model, stereo mode) combination. Errors
against the truth, worst of the two cameras: focal length (%), principal point (px), distortion
field over the whole image (p95 and max px, see :func:`workbench.acquire.calibration.distortion_field`),
rotation (deg), baseline (%); :func:`summarize_runs` takes the median and max over seeds.
"""
from __future__ import annotations

import numpy as np

from workbench.conversions import rotation_angle_deg

# name -> (n_views, coverage, noise_sigma, blur_sigma_px, lens k3)
SCENARIOS = {
    "base (12 pairs, 0.9 coverage, noise 1.5)": (12, 0.9, 1.5, 0.0, 0.0),
    "6 pairs": (6, 0.9, 1.5, 0.0, 0.0),
    "20 pairs": (20, 0.9, 1.5, 0.0, 0.0),
    "coverage 0.6": (12, 0.6, 1.5, 0.0, 0.0),
    "coverage 0.4": (12, 0.4, 1.5, 0.0, 0.0),
    "noise 4": (12, 0.9, 4.0, 0.0, 0.0),
    "blur 1.5 px": (12, 0.9, 1.5, 1.5, 0.0),
    "lens with k3 = 0.5": (12, 0.9, 1.5, 0.0, 0.5),
    "k3 = 0.5, coverage 0.6": (12, 0.6, 1.5, 0.0, 0.5),
}
COMBOS = [("auto", "fix_intrinsics"), ("auto", "refine"), ("k1k2p", "fix_intrinsics"), ("k1k2p", "refine"),
          ("k1k2k3p", "fix_intrinsics")]
METRICS = ("focal_pct", "pp_px", "field_p95_px", "field_max_px", "R_deg", "baseline_pct", "rms_stereo_px")
TARGETS = {"focal_pct": 0.5, "pp_px": 3.0, "field_p95_px": 0.5, "field_max_px": 1.0, "R_deg": 0.1, "baseline_pct": 0.5}


def errors(stereo, rig) -> dict:
    """Errors of a StereoCalibration against the true rig (a synth.rig.StereoRig), worst of the two cameras."""
    from workbench.acquire import calibration as cal

    out = {"focal_pct": 0.0, "pp_px": 0.0, "field_p95_px": 0.0, "field_max_px": 0.0}
    for est, true in ((stereo.left, rig.left), (stereo.right, rig.right)):
        f = 100 * np.abs(np.diag(est.K)[:2] / np.diag(true.K)[:2] - 1)
        out["focal_pct"] = max(out["focal_pct"], float(f.max()))
        out["pp_px"] = max(out["pp_px"], float(np.linalg.norm(est.K[:2, 2] - true.K[:2, 2])))
        fe = cal.distortion_field_error(est.K, est.dist, true.K, true.dist_coeffs, true.image_size_px)
        out["field_p95_px"] = max(out["field_p95_px"], fe["p95_px"])
        out["field_max_px"] = max(out["field_max_px"], fe["max_px"])
    out["R_deg"] = rotation_angle_deg(stereo.R_right_from_left, rig.R_right_from_left)
    out["baseline_pct"] = 100 * abs(stereo.baseline_mm / rig.baseline_mm - 1)
    out["rms_stereo_px"] = stereo.rms_px
    return out


def run_scenario(n_views, coverage, noise, blur, k3, seed, combos=COMBOS) -> dict:
    from workbench.synth import board_synth
    from workbench.acquire import board_detection
    from workbench.acquire import calibration as cal

    rig = board_synth.toed_in_rig(k3=k3)
    board = cal.BoardSpec((9, 6), 25.0)
    views = board_synth.render_rig_views(rig, board, n_views, coverage=coverage, noise_sigma=noise,
                                         blur_sigma_px=blur, seed=seed)
    names = [f"{i:02d}" for i in range(n_views)]
    left = [board_detection.detect_board(g, board, name=f"left_{n}.png") for g, n in zip(views.left, names)]
    right = [board_detection.detect_board(g, board, name=f"right_{n}.png") for g, n in zip(views.right, names)]
    found = sum(d is not None for d in left + right)
    pairs = cal.pair_detections(left, right, names, board)
    res = {}
    for model, mode in combos:
        config = cal.CalibrationConfig(distortion_model=model, stereo_mode=mode, compare_models=False)
        cl = cal.calibrate_camera([d for d in left if d is not None], rig.left.image_size_px, config, "left")
        cr = cal.calibrate_camera([d for d in right if d is not None], rig.right.image_size_px, config, "right")
        st = cal.calibrate_stereo(pairs, cl, cr, config, [d for d in left if d], [d for d in right if d])
        e = errors(st, rig)
        e["model_left"], e["model_right"] = cl.distortion_model, cr.distortion_model
        e["coverage_area"] = cl.coverage["area"]
        e["coverage_radial"] = cl.coverage["radial"]
        res[f"{model}/{mode}"] = e
    res["_found"] = f"{found}/{2 * n_views}"
    return res


def markdown_table(summary: dict) -> str:
    head = ("| scenario | model / stereo | focal % | pp px | field p95 px | field max px | R deg | baseline % "
            "| stereo RMS px | coverage area / radial |")
    lines = [head, "|" + "---|" * 10]
    for scen, combos in summary.items():
        for combo, m in combos.items():
            cells = [f"{m[k]['median']:.3f} ({m[k]['max']:.3f})" for k in METRICS]
            lines.append(f"| {scen} | {combo} | " + " | ".join(cells)
                         + f" | {m['coverage_area']['median']:.2f} / {m['coverage_radial']['median']:.2f} |")
    return "\n".join(lines) + "\n"


def summarize_runs(runs: list[dict]) -> dict:
    """Median and max over seeds of each combination's metrics (runs: :func:`run_scenario` results)."""
    summary = {}
    for combo in [k for k in runs[0] if not k.startswith("_")]:
        summary[combo] = {
            k: {"median": float(np.median([r[combo][k] for r in runs])), "max": float(np.max([r[combo][k] for r in runs]))}
            for k in (*METRICS, "coverage_area", "coverage_radial")}
        summary[combo]["models"] = sorted({f"{r[combo]['model_left']}/{r[combo]['model_right']}" for r in runs})
    return summary

"""Animate a reconstructed face: emotion frames, a morph-target avatar, renders and a report.

Usage::

    python pipelines/animate.py RECONSTRUCT_DIR --out OUT_DIR [--steps N]
        [--transfer percentage|deformation] [--texture-size PX] [--capture CAPTURE_DIR] [--no-validate]

Reads RECONSTRUCT_DIR/face.ply (fitted mesh, left camera frame, mm, template connectivity),
params.json (``template``, ``capture_dir``, ``camera_from_template``) and the texture
(face_texture.png if present, else baked here from the capture's images). ``capture_dir`` in
params.json is the capture folder relative to RECONSTRUCT_DIR, so a run folder moved together
with its capture still works; --capture overrides it. Outputs name their inputs relative to
OUT_DIR, never by an absolute path. Writes into
OUT_DIR: ``emotions/<name>.ply`` (face.ply's connectivity and vertex order, camera frame),
``avatar.glb`` (the displayed avatar of ``workbench.affect.avatar``: subdivided face, mouth
interior and eyes, textured neutral + one morph target per emotion with normals, upright in
glTF's y-up frame), ``emotions_grid.png``, ``interpolation_strip.png``, ``animate.json`` (timings and the
comparison numbers) and ``report.html``.
"""
from __future__ import annotations

from workbench.cli._paths import REPO

import argparse
import json
import logging
import os
import shutil
import subprocess
import sys
import time
from pathlib import Path

import numpy as np

log = logging.getLogger("workbench")
RESULT_FILES = ("avatar.glb", "emotions_grid.png", "interpolation_strip.png", "animate.json", "report.html")


def _load_reconstruction(rdir: Path):
    from workbench.affect import library as affect

    face = affect.read_fitted_face(rdir)
    return face.params.data, face.template, face.sim, face.vertices_cam_mm


def _relative(path: Path, start: Path) -> str:
    """``path`` as the outputs name it: relative, never an absolute path of this machine."""
    from workbench.io import display_path

    return display_path(path, start)


def resolve_capture_dir(rdir: Path, params: dict, capture_dir: Path | None = None) -> Path:
    """The capture folder of a reconstruction: ``capture_dir`` if given, else params.json's
    ``capture_dir`` taken relative to the reconstruct folder ``rdir``; ValueError naming what to
    pass when neither is a capture folder."""
    if capture_dir is not None:
        cand = Path(capture_dir)
        if not (cand / "calib.json").is_file():
            raise ValueError(f"{cand}: not a capture folder (no calib.json); pass --capture CAPTURE_DIR "
                             f"with left.png, right.png, calib.json")
        return cand
    recorded = params.get("capture_dir")
    if recorded:
        cand = rdir / recorded          # an absolute recorded path stays absolute (older runs)
        if (cand / "calib.json").is_file():
            return cand
        raise ValueError(f"{rdir}: params.json's capture_dir {recorded!r} does not lead from the reconstruct "
                         f"folder to a capture folder (moved without its capture?); pass --capture CAPTURE_DIR")
    raise ValueError(f"{rdir}: no face_texture.png to use and params.json names no capture_dir to bake one from; "
                     "pass --capture CAPTURE_DIR")


def _texture(rdir: Path, params: dict, template, verts, size_px, timings: dict, out: Path,
             capture_dir: Path | None = None) -> tuple[np.ndarray, dict]:
    """(texture, comparison dict): face_texture.png if present, else a bake from the capture."""
    from workbench import io
    from workbench.texture import texturing

    stats: dict = {}
    png = rdir / "face_texture.png"
    if png.is_file() and capture_dir is None:
        stats["source"] = _relative(png, out)
        return io.read_image_rgb(png), stats
    cap_dir = resolve_capture_dir(rdir, params, capture_dir)
    t0 = time.perf_counter()
    capture = io.read_capture(cap_dir)
    cfg = texturing.TextureConfig(size_px=size_px)
    left = texturing.left_view(capture)
    bake_l = texturing.bake_texture(verts, template.faces, template.uvs, [left], cfg)
    timings["texture_bake_left"] = time.perf_counter() - t0
    stats.update(source=f"baked from {_relative(cap_dir, out)}/left.png", left_only=bake_l.stats)
    if capture.calib.R_right_from_left is not None:
        right = texturing.right_view(capture)
        t1 = time.perf_counter()
        bake_lr = texturing.bake_texture(verts, template.faces, template.uvs, [left, right], cfg)
        timings["texture_bake_left_right"] = time.perf_counter() - t1
        stats["left_right"] = bake_lr.stats
        for label, bake in (("left_only", bake_l), ("left_right", bake_lr)):
            for view in (left, right):
                stats[f"photometric_{label}_in_{view.name}"] = texturing.photometric_error(
                    verts, template.faces, template.uvs, bake.texture_rgb, view)
        stats["note"] = ("photometric error of the textured fitted mesh rendered back (unshaded, one ray per "
                         "pixel centre) into each image, on the covered pixels eroded by 2 px; a view used "
                         "in the bake is not held out, so it favours the blend in the right image")
    else:
        stats["left_right"] = "skipped: general rig (right pose not in calib.json)"
    return bake_l.texture_rgb, stats


def _comparison(library, template, verts, sim, frames, other) -> dict:
    """Both transfer methods on the template itself and on the fitted face."""
    from workbench.affect import library as affect
    from workbench.template import REGION_NAMES

    s0 = np.asarray(template.vertices_mm, float)
    on_template, on_face, ratios = [], [], []
    target0 = sim.inverse_apply(verts)
    for name in library.emotions:
        d = library.displacement_mm(name)
        if not np.any(d):
            continue
        row = {"emotion": name}
        for method in affect.TRANSFER_METHODS:
            out = affect.transfer(s0, s0 + d, s0, template.faces, template.labels, method)
            row[f"{method}_max_err_mm"] = float(np.abs(out - (s0 + d)).max())
        on_template.append(row)
        a = sim.inverse_apply(frames["percentage"][name])
        b = sim.inverse_apply(frames["deformation"][name])
        diff = np.linalg.norm(a - b, axis=1)
        on_face.append({"emotion": name, "max_diff_mm": float(diff.max()), "mean_diff_mm": float(diff.mean()),
                        "max_source_disp_mm": float(np.linalg.norm(d, axis=1).max())})
        for method, moved in (("percentage", a), ("deformation", b)):
            r = {"emotion": name, "method": method}
            dt = np.linalg.norm(moved - target0, axis=1)
            ds = np.linalg.norm(d, axis=1)
            for k, reg in enumerate(REGION_NAMES):
                m = (template.labels == k) & (ds > 0.1)
                if m.any():
                    r[reg] = float(dt[m].mean() / ds[m].mean())
            ratios.append(r)
    return {"on_template": on_template, "on_fitted_face": on_face, "region_ratio_target_over_source": ratios,
            "note": "camera-frame results mapped back with camera_from_template (mm / scale); ratio = mean "
                    "|target displacement| / mean |source displacement| over a region's vertices that the "
                    "source moves > 0.1 mm"}


def _validate(glb: Path) -> dict:
    script = REPO / "tools" / "validate_gltf.sh"
    if not shutil.which("node"):
        return {"ran": False, "reason": "node not found"}
    try:
        # run beside the file so that the summary names it, not this machine's path to it
        p = subprocess.run([str(script), glb.name], capture_output=True, text=True, timeout=300, cwd=glb.parent)
    except (OSError, subprocess.TimeoutExpired) as exc:
        return {"ran": False, "reason": str(exc)}
    first = (p.stdout.strip().splitlines() or [""])[0]
    return {"ran": True, "exit_code": p.returncode, "summary": first, "errors_zero": p.returncode == 0}


def run(rdir: Path, out: Path, steps: int = 6, method: str = "percentage", texture_size: int | None = None,
        validate: bool = True, capture_dir: Path | None = None) -> dict:
    """Animate the reconstruction in ``rdir`` into ``out``; returns animate.json's content.

    ``texture_size`` None bakes at the size the images support (texturing.auto_texture_size);
    ``capture_dir`` overrides params.json's (and forces a bake from it)."""
    from workbench import io
    from workbench.affect import library as affect
    from workbench.affect import gltf
    from workbench.render import rendering
    from workbench.render.compositing import image_grid
    from workbench.report.html import Report

    timings: dict = {}
    t0 = time.perf_counter()
    params, template, sim, verts = _load_reconstruction(rdir)
    library = affect.load_library(template.variant)
    timings["load"] = time.perf_counter() - t0

    texture, tex_stats = _texture(rdir, params, template, verts, texture_size, timings, out, capture_dir)

    frames = {}
    for m in affect.TRANSFER_METHODS:
        t1 = time.perf_counter()
        frames[m] = affect.emotion_frames(library, template, verts, sim, m)
        timings[f"transfer_{m}"] = time.perf_counter() - t1
    chosen = frames[method]
    out.mkdir(parents=True, exist_ok=True)
    for name, v in chosen.items():
        io.write_ply_mesh(out / "emotions" / f"{name}.ply", v, template.faces,
                          comment=f"emotion {name} ({method} transfer); left camera frame (OpenCV), mm; "
                                  "face.ply's vertex order")

    # the displayed avatar (affect.avatar): openings removed, subdivided, lips closed at neutral,
    # mouth interior and eyes, folds; in the face's template frame (upright, any head pose)
    t1 = time.perf_counter()
    from workbench.affect import avatar as display

    dmodel = display.display_model(template.variant) if template.variant == "full" else None
    base = {n: sim.inverse_apply(v) for n, v in chosen.items()}
    if dmodel is not None:
        shown0, shown = display.emotion_display(dmodel, library, base["neutral"], base)
        shown_faces, shown_uvs, shown_tex = dmodel.faces, dmodel.uvs, display.paint_palette(texture)
    else:                          # the paper template has no MediaPipe numbering: its own mesh as fitted
        shown0, shown = base["neutral"], base
        shown_faces, shown_uvs, shown_tex = template.faces, template.uvs, texture
    timings["display"] = time.perf_counter() - t1

    t1 = time.perf_counter()
    morphs = {n: v for n, v in shown.items() if n != "neutral"}
    glb_path = out / "avatar.glb"
    # positions are already in the face's template axes (y up, z toward the viewer), glTF's frame
    gltf.write_glb(glb_path, shown0, shown_faces, uvs=shown_uvs, texture_rgb=shown_tex,
                   morph_targets=morphs, scale=0.001, uv_origin="top-left", name="avatar")
    base_bytes = len(gltf.glb_bytes(shown0, shown_faces, uvs=shown_uvs, texture_rgb=shown_tex,
                                    scale=0.001, uv_origin="top-left"))
    timings["glb"] = time.perf_counter() - t1
    validation = _validate(glb_path) if validate else {"ran": False, "reason": "--no-validate"}

    # renders of the displayed avatar: upright and frontal whatever the head pose
    t1 = time.perf_counter()
    def render(v_face):
        return rendering.render_mesh(v_face, shown_faces, uvs=shown_uvs, texture=shown_tex,
                                     view="front", width=400, height=440)
    names = ["neutral", "happy", "sad", "fear", "disgust", "anger", "surprise"]
    grid = image_grid([render(shown[n]) for n in names], 4, names)
    io.write_image_rgb(out / "emotions_grid.png", grid)
    ts = np.linspace(0.0, 1.0, steps)
    strip = image_grid([render(affect.interpolate(shown["neutral"], shown["happy"], float(t)))
                                  for t in ts], steps, [f"t = {t:.2f}" for t in ts])
    io.write_image_rgb(out / "interpolation_strip.png", strip)
    timings["render"] = time.perf_counter() - t1

    t1 = time.perf_counter()
    comparison = _comparison(library, template, verts, sim, frames, None)
    timings["comparison"] = time.perf_counter() - t1
    n = len(shown0)
    n_aus = {k: len(v) for k, v in library.emotions.items()}
    bandwidth = {
        "avatar_bytes_once": base_bytes,
        "avatar_with_morph_targets_bytes": glb_path.stat().st_size,
        "morph_target_float32_bytes_per_emotion": n * 3 * 4,
        "au_code_bytes_per_emotion": {k: 2 * c for k, c in n_aus.items()},
        "note": "an emotion sent as AU codes costs 1 byte AU id + 1 byte intensity per AU; the receiver "
                "rebuilds the frame from the shared AU fields (emotions.json) and the avatar",
    }
    result = {
        "reconstruct_dir": _relative(rdir, out), "transfer": method, "template": template.variant, "steps": steps,
        "emotions": list(chosen), "texture": tex_stats,
        "display": ({"vertices": len(shown0), "triangles": len(shown_faces),
                     "parts": {k: list(v) for k, v in dmodel.parts.items()}} if dmodel is not None else
                    "the paper template is shown as fitted"), "comparison": comparison, "bandwidth": bandwidth,
        "gltf_validation": validation, "timings_s": timings,
    }
    timings["total"] = time.perf_counter() - t0
    io.write_json(out / "animate.json", result)

    rep = Report(f"Affect synthesis: {rdir.name}")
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
    from workbench.report.html import mesh_viewer_html
    from workbench.report.pages import sample_texture

    rep.add_html("<h2>Interactive avatar</h2><p>Drag to rotate; the sliders blend the emotions (morph targets, "
                 "as in avatar.glb).</p>" + mesh_viewer_html(
                     shown0, shown_faces, colors=sample_texture(shown_tex, shown_uvs),
                     morph_targets={n: v for n, v in shown.items() if n != "neutral"}))
    rep.add_timings({k: v for k, v in timings.items() if k != "total"})
    rep.write(out)
    return result


def main(argv=None) -> int:
    from workbench.affect import library as affect

    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("reconstruct_dir", type=Path, help="output folder of pipelines/reconstruct.py")
    ap.add_argument("--out", type=Path, required=True, help="output folder")
    ap.add_argument("--steps", type=int, default=6, help="frames in the neutral-to-happy strip (default: %(default)s)")
    ap.add_argument("--transfer", default="percentage", choices=list(affect.TRANSFER_METHODS),
                    help="expression transfer method (default: %(default)s)")
    ap.add_argument("--texture-size", type=int, default=None,
                    help="texels per side if baked here (default: what the images support, e.g. 512 at 640x480)")
    ap.add_argument("--capture", type=Path, default=None,
                    help="capture folder to bake the texture from (default: params.json's capture_dir, "
                         "relative to RECONSTRUCT_DIR)")
    ap.add_argument("--no-validate", action="store_true", help="skip the Khronos glTF validator")
    args = ap.parse_args(argv)
    logging.basicConfig(level=logging.INFO, format="%(levelname)s %(name)s: %(message)s")
    if args.steps < 2:
        ap.error(f"--steps must be >= 2; got {args.steps}")
    try:
        res = run(args.reconstruct_dir, args.out, args.steps, args.transfer, args.texture_size, not args.no_validate,
                  args.capture)
    except Exception as exc:  # noqa: BLE001 - every failure ends as error.json and one line
        from workbench.cli._errors import fail

        return fail("animate", exc, args.out, RESULT_FILES)
    log.info("wrote %s (%d emotions, glTF: %s)", args.out, len(res["emotions"]),
             res["gltf_validation"].get("summary", res["gltf_validation"].get("reason")))
    return 0


if __name__ == "__main__":
    sys.exit(main())

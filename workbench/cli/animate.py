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
import logging
import sys
import time
from pathlib import Path

import numpy as np

log = logging.getLogger("workbench")
RESULT_FILES = ("avatar.glb", "emotions_grid.png", "interpolation_strip.png", "animate.json", "report.html")


def run(rdir: Path, out: Path, steps: int = 6, method: str = "percentage", texture_size: int | None = None,
        validate: bool = True, capture_dir: Path | None = None) -> dict:
    """Animate the reconstruction in ``rdir`` into ``out``; returns animate.json's content.

    ``texture_size`` None bakes at the size the images support (texturing.auto_texture_size);
    ``capture_dir`` overrides params.json's (and forces a bake from it)."""
    from workbench import io
    from workbench.affect import library as affect
    from workbench.affect.transfer import TRANSFER_METHODS
    from workbench.texture.folder_texture import face_texture

    timings: dict = {}
    t0 = time.perf_counter()
    face = affect.read_fitted_face(rdir)
    params, template, sim, verts = face.params.data, face.template, face.sim, face.vertices_cam_mm
    library = affect.load_library(template.variant)
    timings["load"] = time.perf_counter() - t0

    texture, tex_stats = face_texture(rdir, params, template, verts, texture_size, timings, out, capture_dir)

    frames = {}
    for m in TRANSFER_METHODS:
        t1 = time.perf_counter()
        frames[m] = affect.emotion_frames(library, template, verts, sim, m)
        timings[f"transfer_{m}"] = time.perf_counter() - t1
    with io.staged_output(out, (*RESULT_FILES, "emotions", "error.json")) as tmp:
        result = _write(tmp, out, rdir, method, steps, validate, library, template, sim, verts, frames, texture,
                        tex_stats, timings, t0)
    return result


def _write(tmp: Path, out: Path, rdir: Path, method, steps, validate, library, template, sim, verts, frames, texture,
           tex_stats, timings, t0) -> dict:
    """Every file of the run into ``tmp`` (published into ``out`` by the caller)."""
    from workbench import io
    from workbench import meshio
    from workbench.affect import avatar as display
    from workbench.affect import gltf
    from workbench.affect import library as affect
    from workbench.eval.transfer import transfer_comparison
    from workbench.render import rendering
    from workbench.render.compositing import image_grid
    from workbench.report.pages import animate_report

    chosen = frames[method]
    for name, v in chosen.items():
        meshio.write_ply_mesh(tmp / "emotions" / f"{name}.ply", v, template.faces,
                          comment=f"emotion {name} ({method} transfer); left camera frame (OpenCV), mm; "
                                  "face.ply's vertex order")

    # the displayed avatar (affect.avatar): openings removed, subdivided, lips closed at neutral,
    # mouth interior and eyes, folds; in the face's template frame (upright, any head pose)
    t1 = time.perf_counter()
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
    glb_path = tmp / "avatar.glb"
    # positions are already in the face's template axes (y up, z toward the viewer), glTF's frame
    shading = display.crease_shading(dmodel, shown0, morphs) if dmodel is not None else None
    gltf.write_glb(glb_path, shown0, shown_faces, uvs=shown_uvs, texture_rgb=shown_tex,
                   morph_targets=morphs, scale=0.001, uv_origin="top-left", name="avatar",
                   morph_shading=shading)
    base_bytes = len(gltf.glb_bytes(shown0, shown_faces, uvs=shown_uvs, texture_rgb=shown_tex,
                                    scale=0.001, uv_origin="top-left"))
    timings["glb"] = time.perf_counter() - t1
    validation = (gltf.validate_glb(glb_path, REPO / "tools" / "validate_gltf.sh") if validate
                  else {"ran": False, "reason": "--no-validate"})

    # renders of the displayed avatar: upright and frontal whatever the head pose
    t1 = time.perf_counter()
    receivers = display.face_shadow_receivers(shown_faces) if dmodel is not None else None
    def render(v_face):      # the portrait key + fill: expressions' shapes show as shading
        return rendering.render_mesh(v_face, shown_faces, uvs=shown_uvs, texture=shown_tex,
                                     view="front", width=400, height=440, lighting="portrait",
                                     shadow_receivers=receivers)
    names = ["neutral", "happy", "sad", "fear", "disgust", "anger", "surprise"]
    grid = image_grid([render(shown[n]) for n in names], 4, names)
    io.write_image_rgb(tmp / "emotions_grid.png", grid)
    ts = np.linspace(0.0, 1.0, steps)
    strip = image_grid([render(affect.interpolate(shown["neutral"], shown["happy"], float(t)))
                                  for t in ts], steps, [f"t = {t:.2f}" for t in ts])
    io.write_image_rgb(tmp / "interpolation_strip.png", strip)
    timings["render"] = time.perf_counter() - t1

    t1 = time.perf_counter()
    comparison = transfer_comparison(library, template, verts, sim, frames)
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
        "reconstruct_dir": io.display_path(rdir, out), "transfer": method, "template": template.variant, "steps": steps,
        "emotions": list(chosen), "texture": tex_stats,
        "display": ({"vertices": len(shown0), "triangles": len(shown_faces),
                     "parts": {k: list(v) for k, v in dmodel.parts.items()}} if dmodel is not None else
                    "the paper template is shown as fitted"), "comparison": comparison, "bandwidth": bandwidth,
        "gltf_validation": validation, "timings_s": timings,
    }
    timings["total"] = time.perf_counter() - t0
    io.write_json(tmp / "animate.json", result)
    animate_report(f"Affect synthesis: {rdir.name}", result, shown0, shown_faces, shown_uvs, shown_tex, shown,
                   timings).write(tmp)
    return result


def main(argv=None) -> int:
    from workbench.affect.transfer import TRANSFER_METHODS

    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("reconstruct_dir", type=Path, help="output folder of pipelines/reconstruct.py")
    ap.add_argument("--out", type=Path, required=True, help="output folder")
    ap.add_argument("--steps", type=int, default=6, help="frames in the neutral-to-happy strip (default: %(default)s)")
    ap.add_argument("--transfer", default="percentage", choices=list(TRANSFER_METHODS),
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

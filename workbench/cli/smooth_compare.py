"""Compare mesh smoothing methods on one mesh: quality, distance to the input and to ground truth.

Usage::

    python pipelines/smooth_compare.py MESH --out OUT_DIR [--methods loop,ls3loop,butterfly,taubin]
        [--iterations K] [--gt GT_MESH_PLY]

MESH is a PLY or OBJ triangle mesh (mm). Subdivision methods (loop, ls3loop, butterfly) run
``smoothing.subdivide`` K times (K in 1..3) carrying the UVs (template UVs for template-
connectivity meshes, the OBJ's ``vt`` otherwise); fairing methods (taubin, hclaplacian) run
``smoothing.fair`` with 10 K steps. With ``--gt`` the scan-to-mesh error of the GT vertices
within 95 mm of the GT nose tip (gt/landmarks.json beside the GT mesh, else the GT vertex
nearest the camera) is measured before and after. Writes into OUT_DIR:

- ``shaded.png``: every mesh flat-shaded and untextured (each triangle its own normal, so the
  facets are the geometry itself), front and left 30 deg;
- ``wireframe_closeup.png``: the same close-up (around the nose tip) of every mesh, flat-shaded
  with its visible edges drawn;
- ``curvature.png``: mean curvature per vertex (cotangent Laplacian) on one colour scale, with
  its colour bar in 1/mm;
- ``distance.png``: each method's distance to the input surface, colour bar in mm;
- ``hist_aspect.png``, ``hist_dihedral.png``: before (the input) and after (each method)
  histograms of triangle aspect ratio and dihedral angle, overlaid per method;
- ``quality.json`` and ``report.html`` (tables with units in the headers).

Inputs are named relative to OUT_DIR in the outputs, never by an absolute path.
"""
from __future__ import annotations

import argparse
import json
import logging
import os
import sys
import time
from pathlib import Path

import numpy as np

log = logging.getLogger("workbench")
GT_RADIUS_MM = 95.0
RESULT_FILES = ("quality.json", "shaded.png", "wireframe_closeup.png", "curvature.png", "distance.png",
                "hist_aspect.png", "hist_dihedral.png", "report.html")


def _read_mesh(path: Path):
    """(vertices, faces, uvs or None, texture or None) of a PLY/OBJ; ValueError naming the file."""
    from workbench import io

    io.check_input_file(path, "a mesh file")
    uvs = texture = None
    suffix = path.suffix.lower()
    try:
        if suffix == ".obj":
            _check_obj_triangles(path)
            v, f, uv_up = io.read_obj_mesh(path)
            if uv_up is not None:
                uvs = np.column_stack([uv_up[:, 0], 1.0 - uv_up[:, 1]])   # OBJ v-up -> ours (v down)
        elif suffix == ".ply":
            _check_ply_triangles(path)
            v, f = io.read_ply_mesh(path)
        else:
            raise ValueError(f"{path}: unsupported mesh format {suffix!r} (expected .ply or .obj)")
    except io.CaptureError:
        raise
    except (UnicodeDecodeError, IndexError, ValueError) as exc:
        if str(exc).startswith(f"{path}: "):   # our own checks name the file and the defect already
            raise io.CaptureError(str(exc), file=path) from exc
        raise io.CaptureError(f"{path}: not readable as a triangle mesh ({exc})", file=path) from exc
    tex = path.parent / "face_texture.png"
    if tex.is_file():
        texture = io.read_image_rgb(tex)
    return v, f, uvs, texture


def _check_obj_triangles(path: Path) -> None:
    for k, line in enumerate(path.read_text().splitlines(), 1):
        p = line.split()
        if p and p[0] == "f" and len(p) != 4:
            raise ValueError(f"{path}: line {k}: only triangle meshes are supported; got a face with {len(p) - 1} corners")


def _check_ply_triangles(path: Path) -> None:
    """Open3D silently triangulates polygons; refuse ASCII PLYs with non-triangle faces."""
    data = path.read_bytes()
    head_end = data.find(b"end_header")
    if head_end < 0:
        raise ValueError(f"{path}: not a PLY file (no end_header)")
    header = data[:head_end].decode("ascii", "replace").splitlines()
    if not header or header[0].strip() != "ply":
        raise ValueError(f"{path}: not a PLY file (first line {header[0]!r})")
    if not any("format ascii" in h for h in header):
        return
    counts, order = {}, []
    for h in header:
        p = h.split()
        if p[:1] == ["element"]:
            counts[p[1]] = int(p[2])
            order.append(p[1])
    body = data[head_end:].split(b"\n", 1)[1].decode("ascii", "replace").splitlines()
    skip = 0
    for el in order:
        if el == "face":
            for k, line in enumerate(body[skip:skip + counts[el]]):
                n = line.split()[:1]
                if n and n[0] != "3":
                    raise ValueError(f"{path}: face {k} has {n[0]} corners; only triangle meshes are supported")
            return
        skip += counts[el]


def _gt_points(gt_path: Path):
    from workbench import io

    gv, gf = io.read_ply_mesh(gt_path)
    lm = gt_path.parent / "landmarks.json"
    source = "vertex nearest the camera (min z)"
    nose = gv[np.argmin(gv[:, 2])]
    if lm.is_file():
        try:
            nose = np.array(json.loads(lm.read_text())["five_points"]["nose_tip"]["xyz_left"], float)
            source = f"{lm.name} five_points.nose_tip (beside the GT mesh)"
        except (KeyError, TypeError, ValueError):
            pass
    sel = np.linalg.norm(gv - nose, axis=1) <= GT_RADIUS_MM
    return gv[sel], nose, source


def _relative(path: Path, start: Path) -> str:
    """``path`` as the outputs name it: relative, never an absolute path of this machine."""
    from workbench.io import display_path

    return display_path(path, start)


def _template_axes(v: np.ndarray, frame: str) -> np.ndarray:
    """Vertices in the template's axes (y up, z toward the viewer) for the standard views."""
    return v * [1.0, -1.0, -1.0] if frame == "camera" else v


def _closeup_camera(v_ref: np.ndarray, width: int, height: int, zoom: float = 3.2):
    """A camera of the ``left30`` orientation, ``zoom`` times closer-framed, centred on the point
    nearest the viewer (the nose tip of a face): the region where smoothing shows most."""
    from workbench.render.camera import ViewCamera, view_camera

    centre = 0.5 * (v_ref.min(0) + v_ref.max(0))
    cam = view_camera("left30", centre, width, height)
    tip = v_ref[np.argmax(v_ref[:, 2])]
    look = view_camera("left30", tip, width, height)
    K = look.K.copy()
    K[0, 0] *= zoom
    K[1, 1] *= zoom
    return ViewCamera(K, look.cam_from_world, width, height), cam


def _colour_panels(meshes: dict, values: dict, vmin: float, vmax: float, cmap: str, frame_axes, w=360, h=400):
    """Front renders of each mesh coloured per vertex by ``values[name]`` (NaN: grey)."""
    from workbench.render import rendering
    from workbench.report.html import colormap_rgb

    imgs = []
    for name, (mv, mf, _) in meshes.items():
        if name not in values:
            continue
        val = values[name]
        col = colormap_rgb(val, vmin, vmax, cmap)
        col[~np.isfinite(val)] = 170
        # unlit: the colour is the value alone, not value times shading; outlined for the shape
        imgs.append(rendering.render_mesh(frame_axes(mv), mf, vertex_colors=col, view="front", width=w, height=h,
                                          shading="unlit", silhouette=True))
    return imgs


def _hist_grid(before: np.ndarray, after: dict, bins, xlabel: str, title: str) -> np.ndarray:
    """One overlaid before/after histogram per method, 2 per row."""
    from workbench.render.compositing import image_grid
    from workbench.report.html import histogram_png

    panels = [histogram_png({"input (before)": before, f"{m} (after)": a}, bins=bins, xlabel=xlabel,
                            title=f"{title}: {m}", width=520, height=300, share=True) for m, a in after.items()]
    return image_grid(panels, 2)


def run(mesh_path: Path, out: Path, methods, iterations: int, gt_path: Path | None) -> dict:
    from workbench import io
    from workbench.surface import quality
    from workbench.render import rendering
    from workbench.render.compositing import image_grid
    from workbench.surface import smoothing
    from workbench.surface.closest import point_to_surface_mm
    from workbench.report.html import Report, colorbar_png
    from workbench.template import TEMPLATE_VARIANTS, load_template

    t0 = time.perf_counter()
    v, f, uvs, _ = _read_mesh(mesh_path)   # the texture is not shown: geometry is
    for variant in TEMPLATE_VARIANTS:
        tpl = load_template(variant)
        if uvs is None and len(v) == tpl.n_vertices and np.array_equal(f, tpl.faces):
            uvs = np.asarray(tpl.uvs, float)
    frame = "camera" if np.median(v[:, 2]) > 200 else "template"   # a face 0.2 m+ in front of a camera
    gt = _gt_points(gt_path) if gt_path else None
    results = {"mesh": _relative(mesh_path, out), "iterations": iterations, "frame": frame, "methods": {},
               "uvs": "carried" if uvs is not None else "none (mesh has no UVs)"}
    if gt is not None:
        results["gt"] = {"mesh": _relative(gt_path, out), "radius_mm": GT_RADIUS_MM, "points": len(gt[0]),
                         "nose_tip_source": gt[2]}
        d0 = point_to_surface_mm(gt[0], v, f)
        results["gt"]["before"] = {"mean_mm": float(d0.mean()), "median_mm": float(np.median(d0)),
                                   "p95_mm": float(np.percentile(d0, 95))}
    timings = {"read": time.perf_counter() - t0}
    meshes = {"input": (v, f, uvs)}
    for m in methods:
        t1 = time.perf_counter()
        if m in smoothing.METHODS:
            r = smoothing.subdivide(v, f, m, iterations, uvs=uvs)
            meshes[m] = (r.vertices, r.faces, r.uvs)
        else:
            r = smoothing.fair(v, f, m, 10 * iterations)
            meshes[m] = (r.vertices, r.faces, uvs)
        timings[m] = time.perf_counter() - t1
        mv, mf, _ = meshes[m]
        entry = quality.compare((v, f), (mv, mf))
        if gt is not None:
            d = point_to_surface_mm(gt[0], mv, mf)
            entry["gt_after_mean_mm"] = float(d.mean())
            entry["gt_after_median_mm"] = float(np.median(d))
            entry["gt_after_p95_mm"] = float(np.percentile(d, 95))
            entry["gt_mean_change_mm"] = float(d.mean()) - results["gt"]["before"]["mean_mm"]
        results["methods"][m] = entry

    t1 = time.perf_counter()
    out.mkdir(parents=True, exist_ok=True)
    axes = lambda mv: _template_axes(mv, frame)   # noqa: E731 - standard views want template axes
    labels = [f"{name}: {len(mv)} vertices, {len(mf)} faces" for name, (mv, mf, _) in meshes.items()]
    # 1. geometry itself: flat-shaded, untextured, front and left 30 deg
    panels = []
    for name, (mv, mf, _) in meshes.items():
        for view in ("front", "left30"):
            panels.append(rendering.render_mesh(axes(mv), mf, view=view, shading="flat", width=360, height=400))
    io.write_image_rgb(out / "shaded.png", image_grid(
        panels, 4, [f"{lab.split(':')[0]} ({view})" for lab in labels for view in ("front", "left 30°")]))
    # 2. the same close-up of every mesh, wireframe over flat shading
    cam, _ = _closeup_camera(axes(v), 420, 420, zoom=2.6)
    close = [rendering.render_mesh(axes(mv), mf, view="camera", frame="camera", camera=cam, shading="flat",
                                   wireframe=True, line_width_px=1.0)
             for mv, mf, _ in meshes.values()]
    io.write_image_rgb(out / "wireframe_closeup.png", image_grid(close, min(3, len(close)), labels))
    # 3. curvature on one scale; 4. distance to the input
    curv = {n: quality.mean_curvature(mv, mf) for n, (mv, mf, _) in meshes.items()}
    allc = np.concatenate([c[np.isfinite(c)] for c in curv.values()])
    c_max = float(np.percentile(allc, 95)) if allc.size else 1.0
    cpanels = _colour_panels(meshes, curv, 0.0, max(c_max, 1e-6), "magma", axes)
    io.write_image_rgb(out / "curvature.png", np.vstack([
        image_grid(cpanels, min(len(cpanels), 5), [n for n in meshes]),
        colorbar_png(0.0, max(c_max, 1e-6), "mean curvature H (1/mm), clipped at the 95th percentile", "magma",
                     width=min(len(cpanels), 5) * 366 + 6)]))
    dist = {n: point_to_surface_mm(mv, v, f) for n, (mv, mf, _) in meshes.items() if n != "input"}
    if dist:
        d_max = max(float(np.percentile(np.concatenate(list(dist.values())), 99)), 1e-3)
        dpanels = _colour_panels(meshes, dist, 0.0, d_max, "viridis", axes)
        io.write_image_rgb(out / "distance.png", np.vstack([
            image_grid(dpanels, min(len(dpanels), 4), list(dist)),
            colorbar_png(0.0, d_max, "distance of each vertex to the input surface (mm), clipped at the 99th percentile",
                         "viridis", width=min(len(dpanels), 4) * 366 + 6)]))
    # 5. before/after histograms, overlaid per method
    after = {m: meshes[m] for m in meshes if m != "input"}
    if after:
        asp_b = np.minimum(quality.aspect_ratios(v, f), 5.0)
        io.write_image_rgb(out / "hist_aspect.png", _hist_grid(
            asp_b, {m: np.minimum(quality.aspect_ratios(mv, mf), 5.0) for m, (mv, mf, _) in after.items()},
            np.linspace(1.0, 5.0, 41), "aspect ratio R / 2r (1 = equilateral; clipped at 5)", "triangle aspect ratio"))
        dih_b = quality.dihedral_angles_deg(v, f)
        top = float(max(10.0, np.ceil(np.percentile(dih_b, 99) / 5) * 5))   # a few folds would squash the rest
        io.write_image_rgb(out / "hist_dihedral.png", _hist_grid(
            np.minimum(dih_b, top), {m: np.minimum(quality.dihedral_angles_deg(mv, mf), top) for m, (mv, mf, _) in after.items()},
            np.linspace(0.0, top, 41), f"dihedral angle between neighbouring faces (deg, clipped at {top:.0f})",
            "dihedral angle"))
    timings["figures"] = time.perf_counter() - t1
    results["timings_s"] = timings
    results["quality_input"] = quality.mesh_quality(v, f)
    io.write_json(out / "quality.json", results)

    rep = Report(f"Smoothing comparison: {mesh_path.name}")
    rep.add_text("Input", f"{results['mesh']}: {len(v)} vertices, {len(f)} faces, frame guessed '{frame}', UVs "
                 f"{results['uvs']}; iterations {iterations} (fairing: {10 * iterations} steps). Lengths in mm, "
                 "angles in degrees, curvature in 1/mm.")
    rep.add_table("Mesh size and triangle shape", _shape_rows(results))
    rep.add_table("Smoothness and distance", _smoothness_rows(results, gt is not None))
    if gt is not None:
        b = results["gt"]["before"]
        rep.add_table("Scan-to-mesh error of the GT vertices near the nose tip, input mesh",
                      {"mean (mm)": b["mean_mm"], "median (mm)": b["median_mm"], "95th percentile (mm)": b["p95_mm"],
                       "GT vertices": results["gt"]["points"]})
    rep.add_figure("Shaded geometry (flat shading, no texture)", "shaded.png",
                   "Each triangle shaded with its own normal: facets are the mesh itself, not the texture.")
    rep.add_figure("Wireframe close-up of the same region", "wireframe_closeup.png",
                   "One camera for every mesh, around the point nearest the viewer (the nose tip); visible edges.")
    rep.add_figure("Mean curvature", "curvature.png",
                   "Unsigned discrete mean curvature per vertex on one colour scale; grey: boundary vertices.")
    if dist:
        rep.add_figure("Distance to the input surface", "distance.png",
                       "Distance of each vertex of a smoothed mesh to the input surface, one colour scale.")
    if after:
        rep.add_figure("Triangle aspect ratio, before and after", "hist_aspect.png")
        rep.add_figure("Dihedral angle, before and after", "hist_dihedral.png")
    rep.add_timings(timings)
    rep.write(out)
    return results


def _shape_rows(results: dict) -> list:
    q0 = results["quality_input"]
    rows = [{"mesh": "input", "vertices": q0["n_vertices"], "faces": q0["n_faces"],
             "aspect ratio, median": q0["aspect_median"], "aspect ratio, 95th pct": q0["aspect_p95"],
             "boundary edges": q0["n_boundary_edges"]}]
    for m, e in results["methods"].items():
        rows.append({"mesh": m, "vertices": e["after.n_vertices"], "faces": e["after.n_faces"],
                     "aspect ratio, median": e["after.aspect_median"], "aspect ratio, 95th pct": e["after.aspect_p95"],
                     "boundary edges": e["after.n_boundary_edges"]})
    return rows


def _smoothness_rows(results: dict, with_gt: bool) -> list:
    q0 = results["quality_input"]
    rows = [{"mesh": "input", "dihedral mean (deg)": q0["dihedral_mean_deg"], "dihedral 95th pct (deg)": q0["dihedral_p95_deg"],
             "curvature jump per edge (1/mm)": q0["mean_curvature_edge_diff_mean"]}]
    for m, e in results["methods"].items():
        r = {"mesh": m, "dihedral mean (deg)": e["after.dihedral_mean_deg"],
             "dihedral 95th pct (deg)": e["after.dihedral_p95_deg"],
             "curvature jump per edge (1/mm)": e["after.mean_curvature_edge_diff_mean"],
             "mean distance to input (mm)": e["mean_after_to_before"], "Hausdorff to input (mm)": e["hausdorff"]}
        if with_gt:
            r["GT scan-to-mesh mean (mm)"] = e["gt_after_mean_mm"]
        rows.append(r)
    return rows


def main(argv=None) -> int:
    from workbench.surface import smoothing

    valid = list(smoothing.METHODS) + list(smoothing.FAIRING_METHODS)
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("mesh", type=Path, help="PLY or OBJ triangle mesh, mm")
    ap.add_argument("--out", type=Path, required=True, help="output folder")
    ap.add_argument("--methods", default="loop,ls3loop,butterfly,taubin",
                    help=f"comma-separated, from {','.join(valid)} (default: %(default)s)")
    ap.add_argument("--iterations", type=int, default=1, help="subdivision iterations 1..3 (default: %(default)s)")
    ap.add_argument("--gt", type=Path, default=None, help="ground-truth mesh PLY (mm, same frame)")
    args = ap.parse_args(argv)
    logging.basicConfig(level=logging.INFO, format="%(levelname)s %(name)s: %(message)s")
    methods = [m.strip() for m in args.methods.split(",") if m.strip()]
    bad = [m for m in methods if m not in valid]
    if bad or not methods:
        log.error("unknown method(s) %s; valid methods: %s", bad, ", ".join(valid))
        return 2
    try:
        res = run(args.mesh, args.out, methods, args.iterations, args.gt)
    except Exception as exc:  # noqa: BLE001 - every failure ends as error.json and one line
        from workbench.cli._errors import fail

        return fail("smooth_compare", exc, args.out, RESULT_FILES)
    log.info("wrote %s (%s)", args.out / "quality.json", ", ".join(res["methods"]))
    return 0


if __name__ == "__main__":
    sys.exit(main())

"""Child process that owns Open3D's Filament ``OffscreenRenderer`` (see :mod:`workbench.rendering`).

Run as ``python _filament_worker.py READ_FD WRITE_FD``; it imports only numpy and open3d, so
it starts the same whatever the parent's ``sys.path``. It receives jobs as pickled dicts over
a ``multiprocessing.connection.Connection`` and answers each with
``("ok", rgb (h, w, 3) uint8, depth (h, w) float32 or None)`` or ``("error", message)``.

Job keys: ``width``, ``height``, ``background`` (4 floats), ``K`` (3, 3) already in Open3D's
pixel convention, ``cam_from_world`` (4, 4), ``want_depth``, and ``geoms``: a list of dicts
with ``kind`` "mesh" (``vertices``, ``faces``, ``vertex_colors``, optional ``triangle_uvs``
and ``texture`` sRGB-encoded uint8) or "points" (``points``, ``colors``, ``point_size``).
A job ``{"sleep_s": s}`` sleeps, then answers ``("ok", None, None)``: it lets tests exercise
the parent's stall recovery.

Filament's own log lines go to stderr: the parent reads nothing from this process's stdout.
"""
from __future__ import annotations

import os
import sys

os.environ.setdefault("EGL_PLATFORM", "surfaceless")
os.environ.setdefault("OPEN3D_CPU_RENDERING", "true")


def _render(job: dict):
    """Draw one job with a new renderer; return (rgb, depth or None)."""
    import numpy as np
    import open3d as o3d

    rendering = o3d.visualization.rendering
    w, h = int(job["width"]), int(job["height"])
    with o3d.utility.VerbosityContextManager(o3d.utility.VerbosityLevel.Warning):
        renderer = rendering.OffscreenRenderer(w, h)
    scene = renderer.scene
    try:
        scene.view.set_post_processing(False)  # no tone mapping: exact colours
        scene.view.set_shadowing(False)
        renderer.render_to_image()  # an empty first frame; without it frames take seconds
        scene.set_background([float(c) for c in job["background"]])
        for i, g in enumerate(job["geoms"]):
            mat = rendering.MaterialRecord()
            mat.shader = "defaultUnlit"  # shading is computed by the parent
            if g["kind"] == "mesh":
                geom = o3d.geometry.TriangleMesh(o3d.utility.Vector3dVector(g["vertices"]),
                                                 o3d.utility.Vector3iVector(g["faces"]))
                geom.vertex_colors = o3d.utility.Vector3dVector(g["vertex_colors"])
                # without normals, renders stalled far more often (measured)
                geom.vertex_normals = o3d.utility.Vector3dVector(g["vertex_normals"])
                if g.get("texture") is not None:
                    geom.triangle_uvs = o3d.utility.Vector2dVector(g["triangle_uvs"])
                    geom.triangle_material_ids = o3d.utility.IntVector(np.zeros(len(g["faces"]), np.int32))
                    mat.albedo_img = o3d.geometry.Image(np.ascontiguousarray(g["texture"]))
            else:
                geom = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(g["points"]))
                geom.colors = o3d.utility.Vector3dVector(g["colors"])
                mat.point_size = float(g["point_size"])
            scene.add_geometry(f"g{i}", geom, mat)
        renderer.setup_camera(job["K"], job["cam_from_world"], w, h)
        rgb = np.array(renderer.render_to_image(), dtype=np.uint8, copy=True)
        depth = None
        if job["want_depth"]:
            depth = np.array(renderer.render_to_depth_image(z_in_view_space=True), dtype=np.float32, copy=True)
        return rgb, depth
    finally:
        scene.clear_geometry()  # no geometry may outlive the renderer: Filament aborts on it


def _serve(conn) -> None:
    import gc
    import time

    while True:
        try:
            job = conn.recv()
        except EOFError:
            break
        if job is None:
            break
        if "sleep_s" in job:
            time.sleep(float(job["sleep_s"]))
            conn.send(("ok", None, None))
            continue
        try:
            # A renderer that is reused stalls far more often than a fresh one (measured, see
            # workbench.rendering), so every job gets a new one (~0.25 s).
            rgb, depth = _render(job)
            answer = ("ok", rgb, depth)
        except Exception as exc:  # reported to the parent, which raises it with context
            answer = ("error", f"{type(exc).__name__}: {exc}")
        gc.collect()  # the old renderer must be gone before the next starts: two abort
        conn.send(answer)


def main(argv: list[str]) -> int:
    from multiprocessing.connection import Connection

    read_fd, write_fd = int(argv[1]), int(argv[2])
    # One duplex channel from two pipes: jobs in on read_fd, answers out on write_fd.
    conn_in = Connection(read_fd, writable=False)
    conn_out = Connection(write_fd, readable=False)

    class _Duplex:
        recv = staticmethod(conn_in.recv)
        send = staticmethod(conn_out.send)

    _serve(_Duplex())
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv))

"""Headless renders of meshes and point clouds by ray casting (Open3D ``RaycastingScene``, CPU).

Everything here takes numpy arrays and returns ``(h, w, 3) uint8`` RGB arrays; saving them is
the pipelines' job (:mod:`workbench.io`). Nothing needs a display, a GPU, a child process or
an environment variable: the mesh goes into Embree's BVH (:class:`workbench.surface.closest.MeshScene`),
one ray per pixel is cast through the OpenCV pinhole model, and the hits (triangle id and
barycentrics) are shaded in numpy. The same input gives the same bytes on every run.

Cameras, frames and views: :mod:`workbench.render.camera`; the ray casting alone:
:mod:`workbench.render.visibility`; figures from renders: :mod:`workbench.render.compositing`.

Anti-aliasing
-------------
Adaptive supersampling: after the pixel-centre pass, every pixel that has a silhouette or a
depth step (more than :data:`DEPTH_STEP_REL` of the depth) to a 4-neighbour is cast again with
``supersample x supersample`` rays on a regular sub-pixel grid and its samples are averaged
(background included). Interior pixels need no more rays: vertex-colour and Lambert shading
vary smoothly, the wireframe lines and point discs carry an analytic coverage. Textures are
sampled bilinearly at the exact (perspective-correct, from the ray's own barycentrics) UV;
when the texture is denser than the screen (median over the drawn triangles of
sqrt(texel area / pixel area) above 1.25) it is first reduced once, whole, by that factor with
``cv2.INTER_AREA`` -- one level for the image, so there are no mip-level seams.

Shading
-------
albedo x (:data:`AMBIENT_WEIGHT` + :data:`SUN_WEIGHT` max(0, n . l)), with the sun fixed
relative to the camera (from the viewer's upper left, :data:`LIGHT_DIR_CAM`) and each normal
turned toward the eye, since both sides of a surface are drawn (``lighting="sun"``, the
default). ``lighting="portrait"`` lights a face as a portrait photographer does
(:data:`PORTRAIT_LIGHTS`): a key light from the camera's upper left that casts shadows (one
shadow ray per hit toward it), a weaker fill from the right near eye height and a low ambient,
so that the shapes of expressions (brows lowered or raised, furrows, folds, an open mouth) show
as shading; the renders of expressions use it. ``shading="smooth"``
interpolates area-weighted vertex normals, ``"flat"`` uses each triangle's own normal (facets
show, as geometry comparisons want), ``"unlit"`` shows the albedo itself. Colours are written
as given (no tone mapping or gamma): a white surface facing the light shows exactly 255.
Options: a wireframe overlay of the visible triangle edges (``wireframe=True``: the
screen-space distance to the hit triangle's edges, as in Baerentzen et al., "Single-pass
wireframe rendering", SIGGRAPH 2006 sketches), silhouette outlines (``silhouette=True``),
and point clouds drawn as depth-tested discs of ``point_size_px`` diameter.

Speed: ``pipelines/bench_render.py`` times it against OpenCV SIFT (figures: ``docs/PERFORMANCE.md``).
"""
from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from workbench import _checks
from workbench.camera import Camera
from workbench.conversions import project_px, sample_bilinear
from workbench.geometry import vertex_normals
from workbench.render.camera import DEFAULT_SIZE_PX, TEMPLATE_FROM_CAMERA, VIEWS, calibrated_camera, view_camera
from workbench.render.visibility import projected_box

FRAMES = ("template", "camera")
SHADINGS = ("smooth", "flat", "unlit")
LIGHTINGS = ("sun", "portrait")
DEFAULT_MESH_RGB = (0.78, 0.76, 0.74)  # light neutral grey: shading reads well, not skin-like
DEFAULT_POINT_RGB = (0.10, 0.25, 0.75)
DEFAULT_LINE_RGB = (0.15, 0.17, 0.22)
LIGHT_DIR_CAM = (0.45, 0.55, 1.0)  # direction of travel in OpenCV camera axes: from upper left
# a white surface facing the light shows SUN_WEIGHT + AMBIENT_WEIGHT = 1: albedo unchanged there
SUN_WEIGHT = 0.7
AMBIENT_WEIGHT = 0.3
# lighting="portrait": a photographer's key + fill for faces (module docstring, "Shading"). Each
# light: (direction of travel in OpenCV camera axes, weight, casts shadows). The key comes from
# above and to the camera's left (azimuth 30 deg, elevation 35 deg: the classic "loop" portrait
# key, whose nose shadow stays short), so that a lowered brow, a furrow or a fold turns away from it and darkens; the fill from
# the other side near eye height fills what the key leaves in shade at about a third of the key
# (a 3:1 key-to-fill lighting ratio, the usual portrait ratio), and a low ambient keeps shadowed
# skin from going black. Light from above is the direction in which observers read faces best
# (Johnston, Hill & Carman 1992, "Recognising faces: effects of lighting direction, inversion, and
# brightness reversal", Perception 21: lighting from below impairs recognition).
_KEY_AZ, _KEY_EL = math.radians(30.0), math.radians(35.0)
_FILL_AZ, _FILL_EL = math.radians(-50.0), math.radians(10.0)
PORTRAIT_LIGHTS = (
    ((math.sin(_KEY_AZ) * math.cos(_KEY_EL), math.sin(_KEY_EL), math.cos(_KEY_AZ) * math.cos(_KEY_EL)), 0.72, True),
    ((math.sin(_FILL_AZ) * math.cos(_FILL_EL), math.sin(_FILL_EL), math.cos(_FILL_AZ) * math.cos(_FILL_EL)), 0.26,
     False),
)
PORTRAIT_AMBIENT = 0.14
SHADOW_OFFSET_MM = 0.3  # shadow rays start this far along the normal (no self-shadowing acne)
# the key is a soft box, not a point: its shadow is the fraction of SHADOW_SAMPLES rays toward points
# of a disc of SHADOW_SOFTNESS_DEG angular radius (a fixed pattern: deterministic) that are blocked,
# so that cast shadows (nose, brow over the eye, lips over the teeth) have a penumbra instead of
# the faceted hard edge of a low-polygon mesh
SHADOW_SAMPLES = 8
SHADOW_SOFTNESS_DEG = 8.0
SUPERSAMPLE = 3  # 3 x 3 rays in a pixel on a silhouette or depth step: 1/9 coverage steps
# a depth step between neighbouring pixels larger than this fraction of the depth is an edge to
# anti-alias (2 %: 8 mm at 410 mm; a smooth surface steps that much only beyond ~87 deg)
DEPTH_STEP_REL = 0.02
POINT_DEPTH_TOLERANCE_MM = 1.0  # a point this far behind the surface still shows (on-surface points)
TEXTURE_REDUCE_ABOVE = 1.25  # texels per pixel (linear) above which the texture is reduced first


@dataclass(frozen=True, eq=False)
class RenderResult:
    """One render with the layers it was made from.

    rgb           : (h, w, 3) uint8
    coverage_mask : (h, w) bool, the pixel-centre ray hit the mesh or a point disc covers it
    depth_mm      : (h, w) float32, distance along the optical axis at the pixel centre, inf on
                    background
    camera        : the :class:`Camera` used (world frame = the template's axes for the
                    standard views, the given camera's frame for ``view="camera"``)
    triangle_ids  : (h, w) int64, mesh triangle hit by the pixel-centre ray, -1 elsewhere
    normals_cam   : (h, w, 3) float32, unit shading normal there in the camera frame, turned
                    toward the camera; 0 elsewhere
    """

    rgb: np.ndarray
    coverage_mask: np.ndarray
    depth_mm: np.ndarray
    camera: Camera
    triangle_ids: np.ndarray = None
    normals_cam: np.ndarray = None


# --------------------------------------------------------------------------- shading


def _colors01(colors, n: int, name: str) -> np.ndarray:
    arr = np.asarray(colors)
    if arr.ndim == 1:
        arr = np.broadcast_to(arr, (n, arr.shape[0]))
    if np.issubdtype(arr.dtype, np.integer):
        out = _checks.as_array(arr, name, (n, 3), np.float64) / 255.0
    else:
        out = _checks.as_array(arr, name, (n, 3), np.float64)
        if out.size and (out.min() < 0 or out.max() > 1):
            raise ValueError(f"{name} as floats must lie in [0, 1]; got range [{out.min():.3g}, {out.max():.3g}]")
    return out


def _resolve_frame(frame, view) -> str:
    if frame is None:
        return "camera" if view == "camera" else "template"
    _checks.check_choice(frame, "frame", FRAMES)
    if view == "camera" and frame != "camera":
        raise ValueError(f"view='camera' needs the mesh in the camera's frame (frame='camera'); got frame={frame!r}")
    return frame


def _interp(bary: np.ndarray, corners: np.ndarray, table: np.ndarray) -> np.ndarray:
    """(q, c) = sum_j bary[:, j] table[corners[:, j]]: per-vertex values at hit points
    (``np.take`` rows: several times faster than fancy indexing on (q, 3) gathers)."""
    out = np.take(table, corners[:, 0], axis=0) * bary[:, 0:1]
    for j in (1, 2):
        g = np.take(table, corners[:, j], axis=0)
        g *= bary[:, j:j + 1]
        out += g
    return out


class _MeshShader:
    """Everything needed to shade ray hits on one mesh for one camera."""

    def __init__(self, v, f, cam: Camera, colors01, uvs, texture, shading, wireframe, line_rgb,
                 line_width_px, lighting="sun", shadow_receivers=None):
        from workbench.surface.closest import MeshScene

        self.v, self.f, self.cam = v, f, cam
        self.scene = MeshScene(v, f)
        self.eye = cam.centre_world_mm
        a, b, c = (v[f[:, k]] for k in range(3))
        fn = np.cross(b - a, c - a)
        self.face_n = fn / np.maximum(np.linalg.norm(fn, axis=1, keepdims=True), 1e-300)  # (m, 3)
        self.vert_n = vertex_normals(v, f) if shading == "smooth" else None
        self.shading = shading
        R = cam.cam_from_world[:3, :3]
        lw = -(R.T @ np.asarray(LIGHT_DIR_CAM, float))
        self.to_light = lw / np.linalg.norm(lw)                          # (3,) world
        self.receives = shadow_receivers                                  # (m,) bool or None: all
        self.lights = None                                                # portrait: [(to_light, weight, shadows)]
        if lighting == "portrait":
            self.lights = []
            for d, wgt, shadows in PORTRAIT_LIGHTS:
                lw = -(R.T @ np.asarray(d, float))
                self.lights.append((lw / np.linalg.norm(lw), float(wgt), bool(shadows)))
        self.colors = colors01                                            # (n, 3) in [0, 1]
        self.uvs, self.texture = uvs, texture                             # texture float32 (H, W, 3) 0..1
        self.line = None
        if wireframe:
            pc = cam.to_cam(v)
            ideal = project_px(pc, cam.K, None)                         # (n, 2) undistorted pixels
            ok = (pc[f, 2] > 0).all(1)                                     # (m,) triangles in front
            self.line = (ideal, ok, np.asarray(line_rgb, float), float(line_width_px))

    def reduce_texture(self, tri_hit: np.ndarray) -> None:
        """Pre-reduce the texture once if it is denser than the screen (module docstring)."""
        if self.texture is None or len(tri_hit) == 0:
            return
        import cv2

        th, tw = self.texture.shape[:2]
        count = np.bincount(tri_hit, minlength=len(self.f))              # (m,) pixels per triangle
        drawn = np.flatnonzero(count)
        fu = self.f[drawn]
        uv = self.uvs[fu] * [tw, th]                                     # (d, 3, 2) texels
        px = project_px(self.cam.to_cam(self.v[fu.ravel()]), self.cam.K, None).reshape(-1, 3, 2)

        def area(p):
            return 0.5 * np.abs((p[:, 1, 0] - p[:, 0, 0]) * (p[:, 2, 1] - p[:, 0, 1])
                                - (p[:, 2, 0] - p[:, 0, 0]) * (p[:, 1, 1] - p[:, 0, 1]))

        a_px = area(px)
        ok = a_px > 1e-9
        if not ok.any():
            return
        ratio = np.sqrt(area(uv)[ok] / a_px[ok])                         # texels per pixel, linear
        order = np.argsort(ratio, kind="stable")
        w = np.cumsum(count[drawn][ok][order])
        median = float(ratio[order][np.searchsorted(w, 0.5 * w[-1])])    # over drawn pixels
        if median > TEXTURE_REDUCE_ABOVE:
            size = (max(1, int(round(tw / median))), max(1, int(round(th / median))))
            # average only texels on (or within a texel of) the UV triangles, so that a gutter
            # of another colour does not bleed into the charts' borders
            chart = np.zeros((th, tw), np.uint8)
            pts = np.rint(self.uvs[self.f] * [tw, th] * 16 - 8).astype(np.int32)   # 4 fraction bits
            for tri_uv in pts:   # one by one: several contours in one call leave their overlaps empty
                cv2.fillConvexPoly(chart, tri_uv, 1, lineType=cv2.LINE_8, shift=4)
            chart = cv2.dilate(chart, np.ones((3, 3), np.uint8)).astype(np.float32)
            num = cv2.resize(self.texture * chart[:, :, None], size, interpolation=cv2.INTER_AREA)
            den = cv2.resize(chart, size, interpolation=cv2.INTER_AREA)[:, :, None]
            plain = cv2.resize(self.texture, size, interpolation=cv2.INTER_AREA)
            self.texture = np.where(den > 1e-6, num / np.maximum(den, 1e-6), plain).astype(np.float32)

    def shade(self, hits, dirs: np.ndarray, ideal_uv: np.ndarray):
        """(k,) hits of rays ``dirs`` (k, 3) through ideal pixels (k, 2) -> (rgb (k, 3) in
        [0, 1], normals (k, 3) world, turned toward the eye)."""
        k = len(hits.t)
        rgb = np.zeros((k, 3))
        nrm = np.zeros((k, 3))
        m = hits.hit
        if not m.any():
            return rgb, nrm
        tri = hits.face_ids[m]
        bary = hits.barycentric[m]                                       # (q, 3)
        fv = np.take(self.f, tri, axis=0)                                # (q, 3)
        fn = np.take(self.face_n, tri, axis=0)
        # the eye sees the side its ray arrives from: flip normals that point along the ray
        side = np.where(np.einsum("qc,qc->q", fn, dirs[m]) > 0, -1.0, 1.0)[:, None]
        if self.vert_n is not None:
            n = _interp(bary, fv, self.vert_n)
            n /= np.maximum(np.linalg.norm(n, axis=1, keepdims=True), 1e-300)
            n *= side
        else:
            n = fn * side
        nrm[m] = n
        if self.texture is not None:
            th, tw = self.texture.shape[:2]
            uv = _interp(bary, fv, self.uvs) * [tw, th] - 0.5            # texel coordinates
            albedo = sample_bilinear(self.texture, uv).astype(np.float64)
            if self.colors is not None:
                albedo *= _interp(bary, fv, self.colors)
        else:
            albedo = _interp(bary, fv, self.colors)
        if self.shading == "unlit":
            col = albedo
        elif self.lights is None:
            lam = np.clip(np.einsum("qc,c->q", n, self.to_light), 0.0, None)
            col = albedo * np.clip(AMBIENT_WEIGHT + SUN_WEIGHT * lam, 0.0, 1.0)[:, None]
        else:
            light = np.full(len(n), PORTRAIT_AMBIENT)
            pos = None
            for to_light, wgt, shadows in self.lights:
                lam = np.clip(np.einsum("qc,c->q", n, to_light), 0.0, None)
                if shadows and len(lam):
                    if pos is None:                                      # (q, 3) hit points, world
                        pos = self.eye + dirs[m] * np.asarray(hits.t, np.float64)[m][:, None]
                        pos = pos + SHADOW_OFFSET_MM * n
                    lit = lam > 0
                    if self.receives is not None:
                        lit &= np.take(self.receives, tri)
                    lit = np.flatnonzero(lit)
                    seen = np.zeros(len(lit))
                    for ray in _soft_directions(to_light):
                        ray = np.ascontiguousarray(np.broadcast_to(ray, (len(lit), 3)))
                        seen += ~self.scene.cast(pos[lit], ray, exact=False).hit
                    lam[lit] *= seen / SHADOW_SAMPLES
                light += wgt * lam
            col = albedo * np.clip(light, 0.0, 1.0)[:, None]
        if self.line is not None:
            ideal, ok, line_rgb, width = self.line
            p = np.take(ideal, fv, axis=0)                               # (q, 3, 2)
            q = ideal_uv[m]                                              # (q, 2)
            d = np.full(len(q), np.inf)
            for i in range(3):
                a, b = p[:, i], p[:, (i + 1) % 3]
                e = b - a
                L = np.linalg.norm(e, axis=1)
                cr = np.abs(e[:, 0] * (q[:, 1] - a[:, 1]) - e[:, 1] * (q[:, 0] - a[:, 0]))
                d = np.minimum(d, np.where(L > 1e-9, cr / np.maximum(L, 1e-300), np.inf))
            cover = np.clip(0.5 * width + 0.5 - d, 0.0, 1.0) * np.take(ok, tri)
            col = col * (1 - cover[:, None]) + line_rgb * cover[:, None]
        rgb[m] = col
        return rgb, nrm


def _soft_directions(to_light: np.ndarray) -> np.ndarray:
    """(SHADOW_SAMPLES, 3) unit directions toward points of the key's disc (a ring of samples at
    0.7 of the disc's angular radius around ``to_light``)."""
    a = np.cross(to_light, [0.0, 1.0, 0.0] if abs(to_light[1]) < 0.9 else [1.0, 0.0, 0.0])
    a /= np.linalg.norm(a)
    b = np.cross(to_light, a)
    r = math.tan(math.radians(SHADOW_SOFTNESS_DEG)) * 0.7
    ang = 2 * np.pi * (np.arange(SHADOW_SAMPLES) + 0.5) / SHADOW_SAMPLES
    d = to_light[None, :] + r * (np.cos(ang)[:, None] * a + np.sin(ang)[:, None] * b)
    return d / np.linalg.norm(d, axis=1, keepdims=True)


def _edge_pixels(hit: np.ndarray, depth: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(h, w) masks: pixels with a silhouette or depth step to a 4-neighbour (both sides), and
    the near side only (drawn as the silhouette line)."""
    edge = np.zeros(hit.shape, bool)
    near = np.zeros(hit.shape, bool)
    z = np.where(hit, depth, np.inf)
    for axis in (0, 1):
        a = [slice(None)] * 2
        b = [slice(None)] * 2
        a[axis], b[axis] = slice(None, -1), slice(1, None)
        ha, hb, za, zb = hit[tuple(a)], hit[tuple(b)], z[tuple(a)], z[tuple(b)]
        with np.errstate(invalid="ignore"):
            step = np.abs(za - zb) > DEPTH_STEP_REL * np.minimum(za, zb)
        jump = (ha != hb) | (ha & hb & step)
        edge[tuple(a)] |= jump
        edge[tuple(b)] |= jump
        near[tuple(a)] |= jump & (za < zb)
        near[tuple(b)] |= jump & (zb < za)
    return edge, near


# --------------------------------------------------------------------------- rendering


def render_mesh_layers(
    vertices,
    faces,
    *,
    vertex_colors=None,
    uvs=None,
    texture=None,
    point_cloud=None,
    point_colors=None,
    point_size_px: float = 3.0,
    view: str = "front",
    frame: str | None = None,
    camera: Camera | dict | None = None,
    width: int | None = None,
    height: int | None = None,
    background=(1.0, 1.0, 1.0),
    shading: str = "smooth",
    wireframe: bool = False,
    silhouette: bool = False,
    line_rgb=DEFAULT_LINE_RGB,
    line_width_px: float = 1.0,
    supersample: int = SUPERSAMPLE,
    lighting: str = "sun",
    shadow_receivers=None,
) -> RenderResult:
    """Render a triangle mesh offscreen, shaded by a fixed sun light plus ambient, and return the
    image with its layers: coverage mask, depth, triangle ids, normals and the camera (no extra
    cost: they come from the same rays). :func:`render_mesh` returns the image alone; use the
    layers for back-projection overlays: ``overlay_on_image(photo, res.rgb, res.coverage_mask)``.

    Parameters
    ----------
    vertices : (n, 3) float, mm, or None (with ``faces`` None: only ``point_cloud``)
        In the template frame (x = subject's left, y up, z toward the viewer) or the OpenCV
        camera frame (x right, y down, z forward), see ``frame``.
    faces : (m, 3) int, 0-based
        Either winding; both sides are drawn.
    vertex_colors : (n, 3) uint8, or float in [0, 1], optional
        Per-vertex colour, interpolated; default a light neutral grey. With a texture it tints it.
    uvs : (n, 2) float, optional
        Per-vertex texture coordinates, u to the right, v DOWN from the top image row
        (``v = row / height``), as in ``meshes/``. Needs ``texture``.
    texture : (H, W, 3) uint8 RGB, optional
    view : {"front", "left30", "right30", "profile", "camera"}
        Standard views look at the bounding-box centre with fixed framing (module docstring);
        ``"camera"`` renders through ``camera``.
    frame : {"template", "camera"}, optional
        Frame of ``vertices`` and ``point_cloud``; default "camera" for ``view="camera"``,
        else "template". ``view="camera"`` needs "camera".
    camera : Camera or dict, optional
        For ``view="camera"``: a :class:`workbench.camera.Camera`, or ``K`` (3, 3) px,
        ``width``, ``height`` px, optionally ``dist`` (5,) OpenCV distortion of the raw image, and
        ``cam_from_world`` (4, 4), mm, for a mesh given in another frame (default identity).
    width, height : int, optional
        Image size for the standard views (default 640x480); for ``view="camera"`` omit them
        or give the camera's size.
    background : (3,) float in [0, 1]
        Exact background RGB.
    point_cloud : (k, 3) float, mm, optional
        Points drawn with the mesh as depth-tested discs, in the same frame.
    point_colors : (k, 3) uint8 or float in [0, 1], optional
    point_size_px : float
        Disc diameter, pixels.
    shading : {"smooth", "flat", "unlit"}
        Interpolated vertex normals, per-triangle normals (shows facets), or albedo only.
    wireframe : bool
        Draw the visible triangle edges over the surface (``line_rgb``, ``line_width_px``).
    silhouette : bool
        Outline silhouettes and depth steps with ``line_rgb`` (1 px, on the nearer side).
    line_rgb : (3,) uint8 or float in [0, 1]
    line_width_px : float
    supersample : int in [1, 16]
        Rays per pixel along each axis at silhouettes and depth steps (1: no anti-aliasing).
    lighting : {"sun", "portrait"}
        The fixed sun plus ambient, or the key (with shadows) + fill + ambient of portraits
        (:data:`PORTRAIT_LIGHTS`), which the renders of expressions use.
    shadow_receivers : (m,) bool, optional
        With ``lighting="portrait"``: the triangles that receive cast shadows (default all);
        surfaces whose colours already paint their shadow in (a mouth interior) can be left out.

    Returns
    -------
    RenderResult (``.rgb`` the (h, w, 3) uint8 image)

    Raises
    ------
    ValueError
        On malformed input.
    """
    _checks.check_choice(view, "view", VIEWS)
    _checks.check_choice(shading, "shading", SHADINGS)
    _checks.check_choice(lighting, "lighting", LIGHTINGS)
    frame = _resolve_frame(frame, view)
    bg = _checks.as_array(background, "background", (3,))
    if bg.min() < 0 or bg.max() > 1:
        raise ValueError(f"background must be RGB in [0, 1]; got {bg.tolist()}")
    line = _colors01(line_rgb, 1, "line_rgb")[0]
    if int(supersample) != supersample or not 1 <= supersample <= 16:
        raise ValueError(f"supersample must be an integer in [1, 16]; got {supersample}")
    if not line_width_px > 0:
        raise ValueError(f"line_width_px must be > 0; got {line_width_px}")
    if not point_size_px > 0:
        raise ValueError(f"point_size_px must be > 0; got {point_size_px}")

    parts = []  # vertices / points, in the caller's frame
    v = f = None
    if vertices is not None:
        v, f = _checks.triangle_mesh(vertices, faces)
        parts.append(v)  # framing from all vertices, as callers that build the same camera do
    pts = None
    if point_cloud is not None:
        pts = _checks.as_array(point_cloud, "point_cloud", (-1, 3))
        if len(pts) == 0:
            raise ValueError("point_cloud must hold at least one point; got 0")
        parts.append(pts)
    elif point_colors is not None:
        raise ValueError("point_colors given without point_cloud")
    if not parts:
        raise ValueError("nothing to render: vertices and point_cloud are both None")

    if view == "camera":
        cam = calibrated_camera(camera, width, height)
        to_world = np.eye(3)
    else:
        if camera is not None:
            raise ValueError(f"camera is only used with view='camera'; got view={view!r}")
        w, h = DEFAULT_SIZE_PX if width is None and height is None else (width, height)
        to_world = TEMPLATE_FROM_CAMERA if frame == "camera" else np.eye(3)
        allpts = np.concatenate(parts) @ to_world.T
        center = (allpts.min(0) + allpts.max(0)) / 2
        cam = view_camera(view, center, w, h)
    W, H = cam.width, cam.height

    rgb = np.empty((H, W, 3), np.float32)                            # in [0, 1]
    rgb[:] = bg
    depth = np.full((H, W), np.inf)
    tri_img = np.full((H, W), -1, np.int64)
    nrm_img = np.zeros((H, W, 3), np.float32)
    if v is not None:
        vw = v @ to_world.T
        colors = None
        tex = None
        uv = None
        if texture is not None or uvs is not None:
            if texture is None or uvs is None:
                raise ValueError("uvs and texture must be given together; got only " + ("uvs" if texture is None else "texture"))
            uv = _checks.as_array(uvs, "uvs", (len(v), 2))
            t8 = np.asarray(texture)
            if t8.dtype != np.uint8 or t8.ndim != 3 or t8.shape[2] != 3:
                raise ValueError(f"texture must be (H, W, 3) uint8 RGB; got shape {t8.shape}, dtype {t8.dtype}")
            tex = t8.astype(np.float32) / 255.0
            if vertex_colors is not None:
                colors = _colors01(vertex_colors, len(v), "vertex_colors")
        else:
            colors = _colors01(DEFAULT_MESH_RGB if vertex_colors is None else vertex_colors, len(v), "vertex_colors")
        recv = None
        if shadow_receivers is not None:
            recv = np.asarray(shadow_receivers)
            if recv.dtype != bool or recv.shape != (len(f),):
                raise ValueError(f"shadow_receivers must be a ({len(f)},) bool array; got shape {recv.shape}, "
                                 f"dtype {recv.dtype}")
        sh = _MeshShader(vw, f, cam, colors, uv, tex, shading, wireframe, line, line_width_px, lighting, recv)
        box = projected_box(cam, vw[np.unique(f)])
        if box is not None:
            x0, y0, x1, y1 = box
            ys, xs = np.mgrid[y0:y1 + 1, x0:x1 + 1]
            u_c, v_c = xs.ravel().astype(np.float64), ys.ravel().astype(np.float64)
            dirs = cam.rays(u_c, v_c)
            hits = sh.scene.cast(cam.centre_world_mm, dirs, exact=False)
            sh.reduce_texture(hits.face_ids[hits.hit])
            col, nrm = sh.shade(hits, dirs, _ideal_px(cam, u_c, v_c))
            hb = hits.hit.reshape(ys.shape)
            db = sh.scene.plane_t(hits, cam.centre_world_mm, dirs).reshape(ys.shape)   # exact depth
            col = np.where(hits.hit[:, None], col, bg).reshape(ys.shape + (3,))
            edge, near = _edge_pixels(hb, db)
            s = int(supersample)
            ey, ex = np.nonzero(edge)
            if s > 1 and len(ey):
                off = (np.arange(s) + 0.5) / s - 0.5                     # (s,) sub-pixel offsets
                oy, ox = np.meshgrid(off, off, indexing="ij")
                su = (ex[:, None] + x0 + ox.ravel()[None, :]).ravel()    # (e * s * s,)
                sv = (ey[:, None] + y0 + oy.ravel()[None, :]).ravel()
                sdirs = cam.rays(su, sv)
                sub = sh.scene.cast(cam.centre_world_mm, sdirs, exact=False)
                scol, _ = sh.shade(sub, sdirs, _ideal_px(cam, su, sv))
                scol = np.where(sub.hit[:, None], scol, bg)
                col[ey, ex] = scol.reshape(len(ey), s * s, 3).mean(1)
            if silhouette:
                col[near] = line
            sl = (slice(y0, y1 + 1), slice(x0, x1 + 1))
            rgb[sl] = col
            depth[sl] = db
            tri_img[sl] = hits.face_ids.reshape(ys.shape)
            R = cam.cam_from_world[:3, :3]
            nrm_img[sl] = np.einsum("kc,dc->kd", nrm, R).reshape(ys.shape + (3,))
    if pts is not None:
        pc = DEFAULT_POINT_RGB if point_colors is None else point_colors
        _draw_points(rgb, depth, cam, pts @ to_world.T, _colors01(pc, len(pts), "point_colors"), float(point_size_px))
    out = np.clip(np.rint(rgb * np.float32(255.0)), 0, 255).astype(np.uint8)
    return RenderResult(rgb=out, coverage_mask=np.isfinite(depth), depth_mm=depth.astype(np.float32), camera=cam,
                        triangle_ids=tri_img, normals_cam=nrm_img)


def _ideal_px(cam: Camera, u, v) -> np.ndarray:
    """(k, 2) undistorted ("ideal") pixel positions of raw pixels: the plane where projected
    edges are straight (equal to (u, v) without distortion)."""
    uv = np.stack([np.asarray(u, float).ravel(), np.asarray(v, float).ravel()], 1)
    return cam.undistort_px(uv) if cam.has_distortion else uv


def _draw_points(rgb, depth, cam: Camera, pts_world, colors, size_px: float) -> None:
    """Draw points as anti-aliased discs of diameter ``size_px``, depth-tested against the
    mesh (:data:`POINT_DEPTH_TOLERANCE_MM`) and each other (nearest wins); in place."""
    H, W = depth.shape
    pc = cam.to_cam(pts_world)
    front = pc[:, 2] > 0
    if not front.any():
        return
    pc, colors = pc[front], colors[front]
    uv = project_px(pc, cam.K, cam.dist_coeffs if cam.has_distortion else None)  # (k, 2)
    r = 0.5 * size_px
    reach = int(math.ceil(r + 0.5))
    oy, ox = np.mgrid[-reach:reach + 1, -reach:reach + 1]
    ox, oy = ox.ravel(), oy.ravel()                                    # (s,)
    cu, cv = np.rint(uv[:, 0]).astype(np.int64), np.rint(uv[:, 1]).astype(np.int64)
    px = cu[:, None] + ox[None, :]                                     # (k, s)
    py = cv[:, None] + oy[None, :]
    dist = np.hypot(px - uv[:, :1], py - uv[:, 1:2])
    cover = np.clip(r + 0.5 - dist, 0.0, 1.0)                          # analytic disc coverage
    z = np.broadcast_to(pc[:, 2:3], px.shape)
    ok = (cover > 0) & (px >= 0) & (px < W) & (py >= 0) & (py < H)
    pid = np.broadcast_to(np.arange(len(pc))[:, None], px.shape)
    px, py, cover, z, pid = px[ok], py[ok], cover[ok], z[ok], pid[ok]
    pix = py * W + px
    flat_depth = depth.ravel()
    vis = z <= flat_depth[pix] + POINT_DEPTH_TOLERANCE_MM
    pix, cover, z, pid = pix[vis], cover[vis], z[vis], pid[vis]
    order = np.lexsort((pid, z, pix))                                   # per pixel: nearest first
    pix, cover, z, pid = pix[order], cover[order], z[order], pid[order]
    first = np.r_[True, pix[1:] != pix[:-1]]
    pix, cover, z, pid = pix[first], cover[first], z[first], pid[first]
    flat = rgb.reshape(-1, 3)
    flat[pix] = flat[pix] * (1 - cover[:, None]) + colors[pid] * cover[:, None]
    solid = cover >= 0.5
    flat_depth[pix[solid]] = np.minimum(flat_depth[pix[solid]], z[solid])


def render_mesh(vertices, faces, **options) -> np.ndarray:
    """Render a triangle mesh offscreen: the (h, w, 3) uint8 RGB image of
    :func:`render_mesh_layers`, which lists the keyword ``options`` (views, frames, cameras,
    textures, point clouds, shading, lines, lighting).

    Examples
    --------
    >>> v = np.array([[-50.0, -50, 0], [50, -50, 0], [0, 50, 0]])
    >>> img = render_mesh(v, [[0, 1, 2]], width=64, height=48)
    >>> img.shape, img[24, 32].tolist() != [255, 255, 255], img[0, 0].tolist()
    ((48, 64, 3), True, [255, 255, 255])
    """
    return render_mesh_layers(vertices, faces, **options).rgb


def render_points(
    points,
    colors=None,
    *,
    view: str = "front",
    frame: str | None = None,
    camera: dict | None = None,
    width: int | None = None,
    height: int | None = None,
    background=(1.0, 1.0, 1.0),
    point_size_px: float = 3.0,
) -> np.ndarray:
    """Render a point cloud (unlit anti-aliased discs of diameter ``point_size_px``, nearest
    in front) with the views of :func:`render_mesh`.

    Parameters
    ----------
    points : (k, 3) float, mm, in ``frame``
    colors : (k, 3) uint8 or float in [0, 1], optional; default dark blue

    Returns
    -------
    (h, w, 3) uint8 RGB
    """
    if not point_size_px > 0:
        raise ValueError(f"point_size_px must be > 0; got {point_size_px}")
    return render_mesh_layers(
        None, None, point_cloud=points, point_colors=colors, point_size_px=point_size_px,
        view=view, frame=frame, camera=camera, width=width, height=height, background=background,
    ).rgb

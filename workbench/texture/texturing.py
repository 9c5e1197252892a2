"""Texture atlas and texture bake from the stereo images (paper §2.8, fig. 5).

Two steps:

1. **UV layout.** A mesh with the template's connectivity (any avatar or emotion frame, any
   pose) uses the template's own UVs, so every frame shares one texture layout. Any other
   mesh (subdivided, decimated, a user's mesh) gets an xatlas atlas (``xatlas.parametrize``);
   xatlas splits vertices along chart seams, so :class:`UVLayout` carries ``vertex_map``:
   output vertex ``k`` is input vertex ``vertex_map[k]``.
2. **Bake.** Every texel of the texture is a point on the surface: the mesh triangles are
   rasterised in UV space at the texture resolution (:func:`rasterize`) and camera-frame
   positions are interpolated with the (exact, affine) UV barycentrics. Each texel point is
   projected into each camera with its lens model (``cv2.projectPoints`` with the capture's
   ``dist``: the photos are raw, distorted images), tested for facing the camera and for
   visibility against what that camera sees through its pixel centres
   (:func:`workbench.render.visibility.visible_surface`, the renderer's ray casting, distortion
   included), and the image is sampled bilinearly. The visibility test compares the depth at
   which the pixel's own ray meets the texel's triangle plane with the depth of the first hit,
   so it carries no slope error from the texel not lying on the pixel centre. Texels seen by
   several cameras are blended with weights ``cos(theta) ** blend_power`` (``theta``: angle
   between the surface normal and the ray to the camera). Texels no camera saw (self-occluded,
   grazing, outside the images) and the gutter between charts are filled by a push-pull
   pyramid (Gortler et al., "The Lumigraph", SIGGRAPH 1996, §3.3 pull-push), so there are
   no black holes on the face and bilinear lookups at chart borders do not bleed.

Conventions: texture coordinates ``uvs`` are u right, v DOWN from the top image row, as in
``meshes/``; texel ``(i, j)`` of an ``(S, S)`` texture has its centre at
``((j + 0.5) / S, (i + 0.5) / S)``. OBJ files store ``v`` upward: :func:`write_textured_obj`
flips it. Camera poses are ``X_cam = R X_left + t`` (OpenCV ``stereoCalibrate``), in the unit
of the mesh vertices (mm for calibrated rigs; for general rigs pass the stereo stage's ``R``
and ``t`` scaled to the mesh unit).

:func:`render_textured` renders the textured mesh back into a camera image, unshaded, through the
same ray casting (perspective-correct UVs from the hits' barycentrics, bilinear lookup, same
pixel convention and lens model), to measure the photometric error of a bake.
"""
from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from workbench.geometry import vertex_normals

from workbench import _checks
from workbench.texture.push_pull import pull_push
from workbench.texture.raster import first_hit_depth, uv_raster
from workbench.types import StageError

# used inside the bake: loaded with this module, so the first bake of a process times the bake
import workbench.render.camera  # noqa: E402,F401
import workbench.render.visibility  # noqa: E402,F401
import workbench.surface.closest  # noqa: E402,F401

UV_SOURCES = ("template", "xatlas")


@dataclass(frozen=True)
class TextureConfig:
    """Settings of :func:`bake_texture`.

    size_px             : texture width = height, texels; None (default): the smallest power
                          of two in [256, 2048] at which the median texel of the sharpest
                          view covers at most ``max_texel_px`` pixels
                          (:func:`auto_texture_size`: 512 for the 640x480 dev set, where a
                          1024 texture only repeats the image at 0.26 px per texel)
    max_texel_px        : the automatic size's bound on the median texel footprint, pixels
                          (0.75: finer than the image's own detail, which bilinear lookup keeps)
    depth_tolerance_rel : a texel is visible if its depth exceeds the first hit of the nearest
                          pixel's ray by at most this fraction of the mesh's bounding-box
                          diagonal (1 %: ~2 mm on a face; below the nose's self-occlusion)
    min_cos             : texels seen more obliquely than arccos(min_cos) are not sampled
                          (0.15: ~81 deg; grazing samples smear)
    blend_power         : view weight = cos(theta) ** blend_power
    fill                : "pushpull" (fill unseen texels and gutter) or "none" (leave black)
    """

    size_px: int | None = None
    max_texel_px: float = 0.75
    depth_tolerance_rel: float = 0.01
    min_cos: float = 0.15
    blend_power: float = 2.0
    fill: str = "pushpull"

    def __post_init__(self):
        if self.size_px is not None and (isinstance(self.size_px, bool) or not isinstance(self.size_px, (int, np.integer))
                                         or not 8 <= self.size_px <= 8192):
            raise ValueError(f"size_px must be None (automatic) or an int in [8, 8192]; got {self.size_px!r}")
        if not 0 < self.max_texel_px <= 16:
            raise ValueError(f"max_texel_px must be in (0, 16]; got {self.max_texel_px}")
        if not 0 < self.depth_tolerance_rel < 1:
            raise ValueError(f"depth_tolerance_rel must be in (0, 1); got {self.depth_tolerance_rel}")
        if not 0 <= self.min_cos < 1:
            raise ValueError(f"min_cos must be in [0, 1); got {self.min_cos}")
        if not self.blend_power >= 0:
            raise ValueError(f"blend_power must be >= 0; got {self.blend_power}")
        _checks.check_choice(self.fill, "fill", ("pushpull", "none"))


@dataclass(frozen=True, eq=False)
class UVLayout:
    """A mesh with per-vertex texture coordinates.

    vertices   : (n', 3) float64, the input vertices, split along seams for xatlas (same frame)
    faces      : (m, 3) int64, one per input face, in input order
    uvs        : (n', 2) float64, u right, v DOWN from the texture's top row, in [0, 1]
    vertex_map : (n',) int64, input vertex of each output vertex (identity for "template")
    source     : "template" or "xatlas"
    """

    vertices: np.ndarray
    faces: np.ndarray
    uvs: np.ndarray
    vertex_map: np.ndarray
    source: str

    def __post_init__(self):
        n = len(self.vertices)
        _checks.set_readonly(self, "vertices", (-1, 3))
        _checks.set_readonly(self, "faces", (-1, 3), np.int64)
        _checks.set_readonly(self, "uvs", (n, 2))
        _checks.set_readonly(self, "vertex_map", (n,), np.int64)
        _checks.check_choice(self.source, "source", UV_SOURCES)


@dataclass(frozen=True, eq=False)
class View:
    """One camera that saw the face.

    image_rgb : (h, w, 3) uint8, undistorted
    K         : (3, 3) float64, pixels
    R         : (3, 3) float64, ``X_cam = R X_left + t``
    t         : (3,) float64, in the unit of the mesh vertices
    name      : label for statistics ("left", "right")
    mask      : (h, w) bool or None; only pixels inside it are sampled (e.g. the skin mask, so a
                mesh a little wider than the face does not pick up the background)
    dist      : (5,) float64, OpenCV [k1, k2, p1, p2, k3] of ``image_rgb`` (raw, distorted
                pixels); zeros for an undistorted image
    """

    image_rgb: np.ndarray
    K: np.ndarray
    R: np.ndarray = field(default_factory=lambda: np.eye(3))
    t: np.ndarray = field(default_factory=lambda: np.zeros(3))
    name: str = "left"
    mask: np.ndarray | None = None
    dist: np.ndarray = field(default_factory=lambda: np.zeros(5))

    def __post_init__(self):
        from workbench.camera import Camera

        img = np.asarray(self.image_rgb)
        if img.ndim != 3 or img.shape[2] != 3 or img.dtype != np.uint8:
            raise ValueError(f"image_rgb must be (h, w, 3) uint8; got shape {img.shape}, dtype {img.dtype}")
        _checks.set_readonly(self, "image_rgb", img.shape, np.uint8)
        if self.mask is not None:
            _checks.set_readonly(self, "mask", img.shape[:2], bool)
        h, w = img.shape[:2]
        cam = Camera(self.K, self.R, self.t, (w, h), self.dist, self.name)     # validates K, R, t, dist
        for name, value in (("K", cam.K), ("R", cam.R_cam_from_world), ("t", cam.t_cam_from_world_mm),
                            ("dist", cam.dist_coeffs)):
            object.__setattr__(self, name, value)
        object.__setattr__(self, "_camera", cam)

    @property
    def camera(self):
        """This view's :class:`workbench.camera.Camera`, whose world is the left frame."""
        return self._camera

    def to_cam(self, points_left: np.ndarray) -> np.ndarray:
        """(k, 3) left-frame points -> (k, 3) this camera's frame."""
        return points_left @ self.R.T + self.t

    @property
    def centre_left(self) -> np.ndarray:
        """(3,) camera centre in the left frame, ``-R^T t``."""
        return self._camera.centre_world_mm

    def project(self, points_left: np.ndarray) -> np.ndarray:
        """(k, 3) left-frame points -> (k, 2) raw image pixels (OpenCV, lens distortion included)."""
        from workbench.conversions import project_px

        return project_px(self.to_cam(np.asarray(points_left, float)), self.K,
                            self.dist if np.any(self.dist) else None)


@dataclass(frozen=True, eq=False)
class BakeResult:
    """A baked texture and what each camera contributed.

    texture_rgb  : (S, S, 3) uint8
    chart_mask   : (S, S) bool, texel centre lies on a mesh triangle in UV space
    seen_mask    : (S, S) bool, texel sampled by at least one camera (else filled)
    weights      : dict view name -> (S, S) float32 blend weight (0 where not seen)
    stats        : dict of plain numbers (texel counts and fractions per view)
    """

    texture_rgb: np.ndarray
    chart_mask: np.ndarray
    seen_mask: np.ndarray
    weights: dict
    stats: dict


@dataclass(frozen=True, eq=False)
class TexturedMesh:
    """A textured mesh ready for :func:`write_textured_obj` and the glTF writer.

    vertices    : (n', 3) float64, same frame as the input (left camera)
    faces       : (m, 3) int64
    uvs         : (n', 2) float64, v down
    texture_rgb : (S, S, 3) uint8
    vertex_map  : (n',) int64, input vertex of each vertex
    uv_source   : "template" or "xatlas"
    bake        : the :class:`BakeResult`
    """

    vertices: np.ndarray
    faces: np.ndarray
    uvs: np.ndarray
    texture_rgb: np.ndarray
    vertex_map: np.ndarray
    uv_source: str
    bake: BakeResult


# ----------------------------------------------------------------------------- UV layout


def uv_layout(vertices, faces, template=None) -> UVLayout:
    """UVs for a mesh: the template's own for its connectivity, else an xatlas atlas.

    Parameters
    ----------
    vertices : (n, 3) float
        Any frame and unit.
    faces : (m, 3) int, 0-based
    template : workbench.template.Template, optional
        If given and ``faces`` equals ``template.faces`` (same vertex count), its ``uvs`` are
        used unchanged; otherwise, and when omitted, xatlas makes an atlas.

    Returns
    -------
    UVLayout

    Raises
    ------
    ValueError
        If the arrays are malformed.

    Examples
    --------
    >>> v = np.array([[0, 0, 0], [1, 0, 0], [0, 1, 0], [1, 1, 0]], float)
    >>> lay = uv_layout(v, [[0, 1, 2], [1, 3, 2]])
    >>> lay.source, lay.faces.shape, bool(np.all((lay.uvs >= 0) & (lay.uvs <= 1)))
    ('xatlas', (2, 3), True)
    """
    v, f = _checks.triangle_mesh(vertices, faces)
    if template is not None and len(v) == template.n_vertices and np.array_equal(f, template.faces):
        return UVLayout(v, f, np.asarray(template.uvs, float), np.arange(len(v)), "template")
    import xatlas

    vmap, idx, uv = xatlas.parametrize(v.astype(np.float32), f.astype(np.uint32))
    vmap = np.asarray(vmap, np.int64)
    # xatlas's v grows upward like OBJ's; ours grows downward
    uv = np.asarray(uv, np.float64) * [1.0, -1.0] + [0.0, 1.0]
    return UVLayout(v[vmap], np.asarray(idx, np.int64), uv, vmap, "xatlas")


# ----------------------------------------------------------------------------- bake


def bake_texture(vertices_left, faces, uvs, views, config: TextureConfig = TextureConfig()) -> BakeResult:
    """Bake a texture for a mesh from one or more calibrated camera images.

    Parameters
    ----------
    vertices_left : (n, 3) float
        Left-camera frame (OpenCV axes), any unit consistent with the views' ``t``.
    faces : (m, 3) int, 0-based; the winding's normals should point out of the face
        (if most sampled texels face away from the cameras, the winding is taken as reversed)
    uvs : (n, 2) float, v down, in [0, 1]
    views : sequence of View
        The first is normally the left camera (``R = I, t = 0``); all are blended.
    config : TextureConfig

    Returns
    -------
    BakeResult

    Raises
    ------
    ValueError
        On malformed arrays or no views.
    StageError
        If no texel is visible in any view (the mesh is not in front of the cameras).
    """
    from workbench.surface.closest import MeshScene

    v, f = _checks.triangle_mesh(vertices_left, faces)
    uv = _checks.as_array(uvs, "uvs", (len(v), 2))
    views = list(views)
    if not views or not all(isinstance(x, View) for x in views):
        raise ValueError(f"views must be a non-empty sequence of View; got {[type(x).__name__ for x in views]}")
    S = int(config.size_px) if config.size_px is not None else auto_texture_size(v, f, uv, views, config.max_texel_px)
    ras = uv_raster(uv, f, S)                                     # the chart's texels (cached)
    chart, chart_idx, tk = ras.chart, ras.chart_idx, ras.triangle
    # view-independent per-texel values once, in the left frame; each view rotates them
    c0 = v.mean(0)                                                 # float32 stays precise near c0
    X = ras.interp(v - c0)                                         # (k, 3) texel points - c0
    nrm = ras.interp(vertex_normals(v, f))                         # (k, 3) smooth normals
    nrm /= np.maximum(np.sqrt(np.einsum("kc,kc->k", nrm, nrm)), 1e-30)[:, None]
    a_, b_, c_ = (v[f[:, j]] for j in range(3))
    face_n = np.cross(b_ - a_, c_ - a_)                            # (m, 3), for the plane test
    tol = config.depth_tolerance_rel * float(np.linalg.norm(v.max(0) - v.min(0)))
    scene = MeshScene(v, f)                                        # one BVH for every view (left frame)
    used = v[np.unique(f)]

    per_view = [(view, *_view_visibility(view, S, v, f, uv, X, nrm, face_n, a_, tk, scene, used, tol, c0))
                for view in views]                                 # (view, level, image, px, cos, inside, seen)

    # winding reversed (normals into the head) when the median cosine over the unoccluded texels
    # of all views is negative: decided from counts, without gathering and sorting them
    flipped = _median_below_zero([(c, u) for *_, c, _, u in per_view])
    # freed as soon as they are done with, here and below: the bake's heap peak is what a fresh
    # process faults in (docs/PERFORMANCE.md)
    del X, nrm, scene

    k = len(chart_idx)
    wsum = np.zeros(k, np.float32)                                 # per chart texel
    acc = np.zeros((k, 3), np.float32)
    weights, stats = {}, {"size_px": S, "size_source": "config" if config.size_px is not None else "auto",
                          "chart_texels": int(k), "normals_flipped": flipped}
    first = True
    while per_view:
        view, level, image, px, cos, inside, unoccluded = per_view.pop(0)
        c = -cos if flipped else cos
        ok = unoccluded & (c > config.min_cos)
        idx = np.flatnonzero(ok)
        cc = np.clip(c[idx], 0, 1)
        wgt = (cc * cc if config.blend_power == 2 else cc ** config.blend_power).astype(np.float32)
        sample = _sample_rgb(image, px[idx])                       # float: no rounding
        sample *= wgt[:, None]
        if first:                                                  # 0 + x = x: assign, no gather
            acc[idx] = sample
            wsum[idx] = wgt
            first = False
        else:
            acc[idx] += sample
            wsum[idx] += wgt
        wimg = np.zeros(S * S, np.float32)
        wimg[chart_idx[idx]] = wgt
        weights[view.name] = wimg.reshape(S, S)
        stats[f"{view.name}_in_image_fraction"] = float(inside.mean()) if len(inside) else 0.0
        stats[f"{view.name}_visible_fraction"] = float(ok.mean()) if len(ok) else 0.0
        stats[f"{view.name}_pyramid_level"] = level
    seen_k = np.flatnonzero(wsum > 0)
    if not len(seen_k):
        raise StageError("texturing", f"no texel of the {k} on the mesh is visible in any of "
                         f"{len(views)} views (mesh behind the cameras or outside the images?)")
    colour = acc[seen_k] / wsum[seen_k, None]                      # (q, 3) the seen texels
    del acc, wsum
    seen_idx = chart_idx[seen_k]
    if config.fill == "pushpull":
        # colour * weight and weight per texel, as push_pull.push_pull_fill would build them
        cw = np.zeros((S * S, 4), np.float32)
        cw[seen_idx, :3] = colour
        cw[seen_idx, 3] = 1.0
        filled = pull_push(cw.reshape(S, S, 4), 3)
        del cw
        texture = _to_uint8(filled)
        del filled
    else:
        texture = np.zeros((S, S, 3), np.uint8)
    texture.reshape(-1, 3)[seen_idx] = _to_uint8(colour)           # known texels as they are
    seen = np.zeros(S * S, bool)
    seen[seen_idx] = True
    seen = seen.reshape(S, S)
    stats["seen_fraction_of_chart"] = float(len(seen_k) / k)
    stats["filled_texels_on_chart"] = int(k - len(seen_k))
    return BakeResult(texture, chart.copy(), seen, weights, stats)


def _pyramid_level(v, f, uv, view: View, S: int) -> int:
    """The image pyramid level a bake of size ``S`` samples ``view`` at: 0 while the median
    texel covers less than 2 pixels, else ``floor(log2(footprint))`` (the footprint at that
    level is 1-2 pixels, as a bilinear lookup wants), keeping the level at least 16 pixels."""
    r = _median_px_per_uv(v, f, uv, view)
    if r is None or r / S < 2.0:
        return 0
    level = int(math.floor(math.log2(r / S)))
    h, w = view.image_rgb.shape[:2]
    while level > 0 and min(h, w) >> level < 16:
        level -= 1
    return level


def _view_level(view: View, level: int):
    """``(image, K, mask, camera)`` of ``view`` at pyramid ``level``: level 0 is the view itself
    (uint8 image); level L is ``cv2.pyrDown`` applied L times to the float32 image, whose pixel
    ``i`` is centred on pixel ``2^L i`` of the original, so ``K`` scales by ``2^-L`` (centre
    included) and the mask keeps every ``2^L``-th pixel; the lens model is unchanged."""
    if level == 0:
        return view.image_rgb, view.K, view.mask, view.camera
    import cv2

    from workbench.camera import Camera

    img = view.image_rgb.astype(np.float32)
    for _ in range(level):
        img = cv2.pyrDown(img)
    s = 2.0 ** -level
    K = np.diag([s, s, 1.0]) @ view.K
    step = 2 ** level
    mask = None if view.mask is None else np.ascontiguousarray(view.mask[::step, ::step])
    return img, K, mask, Camera(K, view.R, view.t, (img.shape[1], img.shape[0]), view.dist, view.name)


def _to_uint8(values: np.ndarray) -> np.ndarray:
    """float -> uint8 as ``np.clip(np.rint(values), 0, 255)`` (round half to even)."""
    return np.clip(np.rint(values), 0, 255).astype(np.uint8)


def _view_visibility(view: View, S: int, v, f, uv, X, nrm, face_n, a_, tk, scene, used, tol: float, c0):
    """One view's part of :func:`bake_texture`: ``(level, image, px, cos, inside, unoccluded)``
    for the chart's texels (pyramid level and image sampled, (k, 2) pixels, cosine to the ray,
    inside the image, and seen: in front, unoccluded, on the mesh's interior). A function of its
    own so that its image-sized and (k,)-sized temporaries are freed before the next view: a
    fresh process then grows its heap less (docs/PERFORMANCE.md)."""
    import cv2

    # sample the pyramid level whose pixels match the texels (a large image and a small
    # texture would otherwise cost rays and alias in proportion to the image's pixels)
    level = _pyramid_level(v, f, uv, view, S)
    image, Kl, mask, cam = _view_level(view, level)
    h, w = image.shape[:2]
    rigid = np.array_equal(view.R, np.eye(3))                  # parallel rigs: nothing to rotate
    R32 = view.R.astype(np.float32)
    off = (view.R @ c0 + view.t).astype(np.float32)
    if rigid:
        Xc = X + off                                           # = X @ I + off, bit for bit
    else:
        Xc = X @ R32.T
        Xc += off                                              # (k, 3) texel points, this camera
    z = Xc[:, 2]
    front = z > 0
    with np.errstate(divide="ignore", invalid="ignore"):
        px = _project_cam_f32(Xc, Kl, view.dist)               # (k, 2) raw pixels
    px = np.where(front[:, None] & np.isfinite(px), px, np.float32(-1e9))
    nc = nrm if rigid else nrm @ R32.T                         # (k, 3) unit normals, camera frame
    cos = -np.einsum("kc,kc->k", nc, Xc) / np.maximum(np.sqrt(np.einsum("kc,kc->k", Xc, Xc)), 1e-30)
    pxx, pxy = px[:, 0], px[:, 1]
    inside = front & (pxx >= -0.5) & (pxx <= w - 0.5) & (pxy >= -0.5) & (pxy <= h - 0.5)
    col = np.clip(np.rint(pxx), 0, w - 1).astype(np.int64)
    row = np.clip(np.rint(pxy), 0, h - 1).astype(np.int64)
    pix = row * w + col                                        # (k,) nearest pixel, flat
    # first-hit depth per pixel, cast only where an inside texel looks and the ring around it
    # (the 3x3 interior test below reads it); the same rays as a whole-box cast
    need = np.zeros(h * w, np.uint8)
    need[pix[inside]] = 1
    need = cv2.dilate(need.reshape(h, w), np.ones((3, 3), np.uint8)).view(bool)
    zb, norm_xy = first_hit_depth(scene, cam, used, need, want_normalised=bool(np.any(view.dist)))
    # pixels whose 3x3 neighbourhood is all mesh: silhouette pixels mix in the background
    interior = np.isfinite(zb)
    if mask is not None:
        interior &= mask
    interior = cv2.erode(interior.view(np.uint8), np.ones((3, 3), np.uint8)).view(bool)
    # depth at which the nearest pixel's own ray (camera z = 1) meets the texel's triangle
    # plane n . x = c: the texel is not on that ray, so its own depth would carry the slope
    if norm_xy is not None:                                    # lens model: the cast's own rays
        xn, yn = np.take(norm_xy[0], pix), np.take(norm_xy[1], pix)
    else:
        Ki = np.linalg.inv(Kl).astype(np.float32)
        rowf, colf = row.astype(np.float32), col.astype(np.float32)
        yn = Ki[1, 1] * rowf + Ki[1, 2]
        xn = Ki[0, 0] * colf + Ki[0, 1] * rowf + Ki[0, 2]
    n_cam = face_n @ view.R.T                                  # (m, 3)
    c_cam = np.einsum("mc,mc->m", n_cam, view.to_cam(a_))      # (m,)
    ncf = np.take(n_cam.astype(np.float32), tk, axis=0)        # (k, 3)
    num = np.take(c_cam.astype(np.float32), tk)
    den = ncf[:, 0] * xn + ncf[:, 1] * yn + ncf[:, 2]
    with np.errstate(divide="ignore", invalid="ignore"):
        z_plane = np.where(np.abs(den) > 1e-6 * np.abs(num) / np.maximum(np.abs(z), 1e-30), num / den, z)
    unoccluded = inside & (z_plane <= np.take(zb.ravel(), pix) + tol) & np.take(interior.ravel(), pix)
    return level, image, px, cos, inside, unoccluded


def _median_below_zero(values_and_masks) -> bool:
    """``np.median(concatenate([v[m] for v, m in ...])) < 0``, from counts: the median is below
    zero when more than half the values are; at an even split it is the mean of the largest
    negative and the smallest non-negative value."""
    n = neg = 0
    for vals, m in values_and_masks:
        n += int(np.count_nonzero(m))
        neg += int(np.count_nonzero(m & (vals < 0)))
    if n == 0:
        return False
    if n % 2 or neg != n // 2:
        return neg > n // 2
    a = max(float(vals[m & (vals < 0)].max(initial=-np.inf)) for vals, m in values_and_masks)
    b = min(float(vals[m & (vals >= 0)].min(initial=np.inf)) for vals, m in values_and_masks)
    dtype = np.result_type(*(vals.dtype for vals, _ in values_and_masks))
    return bool(np.median(np.array([a, b], dtype)) < 0)


def _sample_rgb(image_rgb: np.ndarray, px: np.ndarray) -> np.ndarray:
    """(q, 2) float32 raw pixel positions -> (q, 3) float32 bilinear samples of a uint8 image,
    border replicated: :func:`workbench.conversions.sample_bilinear` of the image as
    float32, converting only the box around the positions (the taps and the border stay the
    same: the box has a 2-px margin and keeps the image edge where it reaches it)."""
    import cv2

    q = len(px)
    if q == 0:
        return np.zeros((0, 3), np.float32)
    h, w = image_rgb.shape[:2]
    cols = 1024
    rows = -(-q // cols)
    maps = np.zeros((rows * cols, 2), np.float32)
    maps[:q] = px
    mx, my = maps[:q, 0], maps[:q, 1]                              # 1-D reductions: fast
    x0 = min(max(int(math.floor(mx.min())) - 2, 0), w - 1)
    y0 = min(max(int(math.floor(my.min())) - 2, 0), h - 1)
    x1 = max(min(int(math.ceil(mx.max())) + 2, w - 1), x0)
    y1 = max(min(int(math.ceil(my.max())) + 2, h - 1), y0)
    crop = image_rgb[y0:y1 + 1, x0:x1 + 1].astype(np.float32)
    if x0:
        mx -= np.float32(x0)                                       # exact: integer shifts
    if y0:
        my -= np.float32(y0)
    out = cv2.remap(crop, maps.reshape(rows, cols, 2), None, cv2.INTER_LINEAR, borderMode=cv2.BORDER_REPLICATE)
    return out.reshape(rows * cols, 3)[:q]


# the automatic size stops at 2048 (13 texels per mm across a face): a 40 MP capture asked for
# 4096, whose 16.8 M texels took 51 s and 5.2 GB to bake for detail a handheld viewer cannot show;
# TextureConfig.size_px still sets any size
AUTO_MAX_SIZE_PX = 2048


def auto_texture_size(vertices_left, faces, uvs, views, max_texel_px: float = 0.75) -> int:
    """The texture size a bake needs: the smallest power of two in [256, 2048] at which the
    median texel (area-weighted over the triangles in front of the camera) covers at most
    ``max_texel_px`` pixels in the view that sees the surface largest.

    Examples
    --------
    >>> K = np.array([[500.0, 0, 160], [0, 500, 120], [0, 0, 1]])
    >>> v = np.array([[-60.0, -60, 500], [60, -60, 500], [60, 60, 500], [-60, 60, 500]])
    >>> uv = np.array([[0.0, 0], [1, 0], [1, 1], [0, 1]])
    >>> auto_texture_size(v, [[0, 1, 2], [0, 2, 3]], uv, [View(np.zeros((240, 320, 3), np.uint8), K)])
    256
    """
    v, f = _checks.triangle_mesh(vertices_left, faces)
    uv = _checks.as_array(uvs, "uvs", (len(v), 2))

    best = 0.0
    for view in views:
        r = _median_px_per_uv(v, f, uv, view)
        if r is not None:
            best = max(best, r)
    need = best / max_texel_px                                     # texels per unit of UV
    return int(min(AUTO_MAX_SIZE_PX, max(256, 2 ** math.ceil(math.log2(max(need, 1.0))))))


def _median_px_per_uv(v, f, uv, view: View) -> float | None:
    """Pixels per unit of UV (linear) of the median texel of ``view``, area-weighted over the
    triangles in front of the camera; None when none is."""

    def area(q):                                                   # (m, 3, 2) -> (m,)
        return 0.5 * np.abs((q[:, 1, 0] - q[:, 0, 0]) * (q[:, 2, 1] - q[:, 0, 1])
                            - (q[:, 2, 0] - q[:, 0, 0]) * (q[:, 1, 1] - q[:, 0, 1]))

    a_uv = area(uv[f])
    vc = view.to_cam(v)
    ok = (vc[f, 2] > 0).all(1) & (a_uv > 1e-12)
    if not ok.any():
        return None
    a_px = area(view.project(v)[f[ok]])
    r = np.sqrt(a_px / a_uv[ok])                                    # pixels per unit of UV
    order = np.argsort(r, kind="stable")
    cw = np.cumsum(a_uv[ok][order])
    return float(r[order][np.searchsorted(cw, 0.5 * cw[-1])])


def _project_cam_f32(p_cam: np.ndarray, K: np.ndarray, dist: np.ndarray) -> np.ndarray:
    """(k, 3) float32 camera-frame points -> (k, 2) float32 raw pixels (OpenCV lens model)."""
    if not np.any(dist):
        z = p_cam[:, 2]
        K = K.astype(np.float32)
        return np.stack([K[0, 0] * p_cam[:, 0] / z + K[0, 1] * p_cam[:, 1] / z + K[0, 2],
                         K[1, 1] * p_cam[:, 1] / z + K[1, 2]], 1)
    import cv2

    out, _ = cv2.projectPoints(np.ascontiguousarray(p_cam, np.float64).reshape(-1, 1, 3), np.zeros(3),
                               np.zeros(3), K, np.asarray(dist, np.float64))
    return out.reshape(-1, 2).astype(np.float32)


# ----------------------------------------------------------------------------- high level


def view_of(image_rgb, camera, mask=None) -> View:
    """A :class:`View` of ``image_rgb`` (raw, distorted pixels) seen by a
    :class:`workbench.camera.Camera` whose world is the left frame; ``mask`` kept only when it is
    on the image's pixel grid."""
    return View(image_rgb, camera.K, camera.R_cam_from_world, camera.t_cam_from_world_mm, camera.name or "left",
                _raw_mask(mask, image_rgb), camera.dist_coeffs)


def left_view(capture, mask=None) -> View:
    """The left camera of a :class:`workbench.io.Capture` as a :class:`View` (lens distortion
    from ``calib.dist_left``: the image stays raw)."""
    return view_of(capture.left_rgb, capture.calib.camera("left"), mask)


def right_view(capture, R=None, t=None, mask=None) -> View:
    """The right camera of a capture; ``R``, ``t`` (``X_right = R X_left + t``) default to calib.

    Rigs with a known pose carry them in ``calib.json``. For general rigs pass the stereo
    stage's estimate with ``t`` scaled to the mesh unit; without it a ValueError says so.
    """
    try:
        cam = capture.calib.camera("right", R, t)
    except ValueError as exc:
        raise ValueError(f"{capture.path}: {exc}") from None
    return view_of(capture.right_rgb, cam, mask)


def _raw_mask(mask, image):
    """A mask to sample the raw image through, or None when it is absent or on another pixel
    grid (a working image of another size cannot be used as is)."""
    if mask is None:
        return None
    m = np.asarray(mask, bool)
    return m if m.shape == image.shape[:2] else None


def texture_mesh(vertices_left, faces, views, template=None, config: TextureConfig = TextureConfig()
                 ) -> TexturedMesh:
    """UV layout plus bake: the one call the reconstruct pipeline needs.

    Parameters
    ----------
    vertices_left : (n, 3) float, left-camera frame
    faces : (m, 3) int
    views : sequence of View, e.g. ``[left_view(capture)]`` or with ``right_view(capture)``
    template : Template, optional; its UVs are used when the connectivity is the template's
    config : TextureConfig

    Returns
    -------
    TexturedMesh
        With ``vertex_map`` the identity for template meshes (vertex order preserved).
    """
    lay = uv_layout(vertices_left, faces, template)
    bake = bake_texture(lay.vertices, lay.faces, lay.uvs, views, config)
    return TexturedMesh(lay.vertices, lay.faces, lay.uvs, bake.texture_rgb, lay.vertex_map, lay.source, bake)


# ----------------------------------------------------------------------------- evaluation


def render_textured(vertices_left, faces, uvs, texture_rgb, view: View) -> tuple[np.ndarray, np.ndarray]:
    """Render a textured mesh (unshaded) into a view's image grid.

    Returns ``(rgb (h, w, 3) float64 in 0..255, coverage (h, w) bool)``: one ray per pixel
    centre (lens distortion included), the UV of the hit point from its barycentrics
    (perspective-correct) and a bilinear texture lookup with texel centres at (j + 0.5) / S.
    """
    from workbench.conversions import sample_bilinear
    from workbench.render.visibility import visible_surface

    v, f = _checks.triangle_mesh(vertices_left, faces)
    uv = _checks.as_array(uvs, "uvs", (len(v), 2))
    tex = np.asarray(texture_rgb)
    h, w = view.image_rgb.shape[:2]
    hits = visible_surface(v, f, view.camera)
    cov = hits.triangle_ids >= 0
    fk = f[hits.triangle_ids[cov]]
    uvk = np.einsum("kj,kjc->kc", hits.barycentric[cov], uv[fk])
    S_h, S_w = tex.shape[:2]
    out = np.zeros((h, w, 3))
    out[cov] = sample_bilinear(tex.astype(np.float32), uvk * [S_w, S_h] - 0.5)
    return out, cov


def photometric_error(vertices_left, faces, uvs, texture_rgb, view: View, mask=None,
                      erode_px: int = 2) -> dict:
    """Mean / median absolute RGB error (grey levels) of the textured mesh rendered into ``view``.

    Compared on pixels the mesh covers, eroded by ``erode_px`` (silhouette pixels mix face and
    background), and within ``mask`` (h, w) bool if given (e.g. a face mask).
    """
    import cv2

    ren, cov = render_textured(vertices_left, faces, uvs, texture_rgb, view)
    m = cov
    if erode_px > 0:
        k = np.ones((2 * erode_px + 1, 2 * erode_px + 1), np.uint8)
        m = cv2.erode(cov.astype(np.uint8), k).astype(bool)
    if mask is not None:
        m = m & np.asarray(mask, bool)
    if not m.any():
        return {"pixels": 0, "mean_abs": float("nan"), "median_abs": float("nan")}
    err = np.abs(ren[m] - view.image_rgb[m].astype(np.float64)).mean(1)
    return {"pixels": int(m.sum()), "mean_abs": float(err.mean()), "median_abs": float(np.median(err)),
            "p95_abs": float(np.percentile(err, 95))}


def texture_reconstruction(rec, capture, config: TextureConfig = TextureConfig(),
                           blend_right: bool = True) -> TexturedMesh:
    """The texture of a reconstruction, in memory: what ``reconstruct`` and the benchmark bake.

    The skin masks of both views limit the bake; the pipeline writes the result with
    :func:`write_textured_obj` (``face.obj``, ``face.mtl``, ``face_texture.png``).

    Parameters
    ----------
    rec : workbench.pipeline.Reconstruction
        Uses ``rec.vertices_cam_mm`` (left camera frame) and ``rec.template``.
    capture : workbench.io.Capture
    config : TextureConfig
    blend_right : bool
        Also blend the right view (rigs whose pose is in calib.json; general rigs stay
        left-only). The images are sampled raw, through the calibration's lens distortion. Measured on a synthetic rig with a held-out third camera (yaw ~15 deg):
        mean abs error 1.80 -> 1.58 grey levels with exact geometry, 4.46 -> 3.03 with a mis-fitted
        mesh; the price is a softer texture in the left view itself (1.04 -> 1.54).

    Returns
    -------
    TexturedMesh
    """
    sparse = rec.sparse
    views = [left_view(capture, mask=sparse.skin_left.mask)]
    if blend_right and capture.calib.R_right_from_left is not None:
        views.append(right_view(capture, mask=sparse.skin_right.mask))
    return texture_mesh(rec.vertices_cam_mm, rec.template.faces, views, rec.template, config)

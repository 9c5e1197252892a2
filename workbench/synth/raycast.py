"""The synthetic renderer: one camera's exact view of a textured face in front of the scene.

A ray caster: one ray per supersample (box filter), built with numpy from the pixel grid (through
``cv2.undistortPoints`` under distortion, so every sample follows its exact ray), cast at the face
with Open3D's ``RaycastingScene`` (Embree, CPU); the triangle's barycentric coordinates interpolate
UVs and vertex normals (3-D barycentrics are exactly the perspective-correct ones), then bilinear
texture lookup and Lambertian shading ``albedo * (ambient + diffuse * max(0, n.l))`` with one
directional light fixed in the left frame (both views photometrically consistent). The wall, the
board on it, the hand, neck and hair are analytic ray intersections. No shadows, no specular term.

Images, masks, depth maps and every uv are in the raw (distorted) image geometry; depth is Z along
that camera's optical axis (mm) of the first hit of the pixel-centre ray; the mask is where the face
covers >= 50 % of the pixel (fraction of supersamples).
"""
from __future__ import annotations

from dataclasses import dataclass
from functools import lru_cache

import numpy as np

from workbench import _checks
from workbench.camera import Camera
from workbench.conversions import sample_texture_uv
from workbench.synth.conditions import CaptureConditions
from workbench.synth.scene import LABELS, Ellipsoid, Scene, SubjectMesh

DEPTH_UNITS_PER_MM = 10  # depth PNGs store Z in 0.1 mm


def supersample_centres(start_px: int, stop_px: int, s: int) -> np.ndarray:
    """Positions (px) of the s supersamples per pixel of pixels [start_px, stop_px) along one image axis.

    Integer positions are pixel centres, so pixel i's samples sit at i + (k + 0.5) / s - 0.5, k < s.

    >>> supersample_centres(0, 2, 2).tolist()
    [-0.25, 0.25, 0.75, 1.25]
    """
    return (np.arange(start_px * s, stop_px * s) + 0.5) / s - 0.5



@dataclass(frozen=True)
class RenderConfig:
    """Renderer settings."""

    supersampling: int = 3        # s x s samples per pixel, box-filtered (3: one sits on the centre)
    noise_sigma: float = 1.0      # Gaussian sensor noise, grey levels (0..255), per channel
    near_mm: float = 1.0          # triangles with a vertex closer than this are dropped

    def __post_init__(self):
        if not isinstance(self.supersampling, int) or self.supersampling < 1:
            raise ValueError(f"supersampling must be an integer >= 1; got {self.supersampling!r}")
        if not self.noise_sigma >= 0:
            raise ValueError(f"noise_sigma must be >= 0; got {self.noise_sigma}")

    def to_json(self, scene: Scene) -> dict:
        return {
            # the name gt/meta.json has recorded for this renderer from the first captures on
            "name": "workbench.synth.synthetic ray caster (Open3D RaycastingScene / Embree; analytic wall and objects)",
            "supersampling": self.supersampling,
            "shading": f"albedo * ({scene.ambient} + {scene.diffuse} max(0, n.l)), interpolated vertex normals",
            "texture_lookup": "bilinear, texel centres at (j + 0.5) / w",
            "noise_sigma": self.noise_sigma,
            "shadows": "none",
            "rays": "one per supersample through the raw pixel grid (integer = pixel centre), undistorted "
                    "exactly (cv2.undistortPoints to convergence); depth from the pixel-centre ray",
        }


@dataclass(frozen=True, eq=False)
class RenderedView:
    """One camera's render.

    image_rgb : (h, w, 3) uint8, after the camera effects
    depth_mm  : (h, w) float64, Z in that camera's frame of the first hit of the pixel-centre
                ray (face, render-only object or wall), mm
    mask      : (h, w) bool, face covers >= 50 % of the pixel
    coverage  : (h, w) float64, fraction of the pixel's supersamples on the face
    labels    : (h, w) uint8, what the pixel-centre ray hits (:data:`LABELS`)
    hidden_face_samples : supersamples where a render-only object lies in front of the face
                (drawn as face regardless; 0 when the objects are placed as they should be)
    """

    image_rgb: np.ndarray
    depth_mm: np.ndarray
    mask: np.ndarray
    coverage: np.ndarray
    labels: np.ndarray | None = None
    hidden_face_samples: int = 0

    def __post_init__(self):
        h, w = self.depth_mm.shape
        _checks.set_readonly(self, "image_rgb", (h, w, 3), np.uint8)
        _checks.set_readonly(self, "depth_mm", (h, w))
        _checks.set_readonly(self, "mask", (h, w), bool)
        _checks.set_readonly(self, "coverage", (h, w))
        if self.labels is None:
            object.__setattr__(self, "labels", np.where(self.mask, LABELS["face"], LABELS["wall"]))
        _checks.set_readonly(self, "labels", (h, w), np.uint8)

    def depth_png(self) -> np.ndarray:
        """(h, w) uint16 depth in 0.1 mm units (the ``gt/depth_*.png`` encoding)."""
        d = np.round(self.depth_mm * DEPTH_UNITS_PER_MM)
        if d.max() > np.iinfo(np.uint16).max:
            raise ValueError(f"depth_mm exceeds {np.iinfo(np.uint16).max / DEPTH_UNITS_PER_MM} mm; got {d.max() / 10}")
        return d.astype(np.uint16)

    def mask_png(self) -> np.ndarray:
        """(h, w) uint8, 255 on the face, 0 elsewhere."""
        return (self.mask * 255).astype(np.uint8)


# ----------------------------------------------------------------------------- ray casting


_STRIP_SAMPLES = 1_500_000   # supersamples traced at once (bounds memory at any resolution)


@dataclass(frozen=True, eq=False)
class _ViewGeometry:
    """What one camera needs to trace rays: the face in its frame (an Embree scene) and boxes."""

    camera: Camera
    scene: Scene
    mesh: SubjectMesh
    raycaster: object               # open3d.t.geometry.RaycastingScene or None (no face triangles)
    faces: np.ndarray               # (m', 3) the triangles in the raycaster, in its primitive order
    face_box: tuple | None          # (x0, x1, y0, y1) normalized-coordinate box of the face
    object_boxes: tuple             # per scene object: box or None (= test every ray)
    uvs32: np.ndarray               # (n, 2) float32 vertex UVs
    normals32: np.ndarray           # (n, 3) float32 unit vertex normals, left frame
    texture32: np.ndarray           # (h, w, 3) float32 texture in [0, 1]
    near_mm: float


def _normalized_box(points_cam: np.ndarray, near_mm: float):
    """(x0, x1, y0, y1) box of the rays through points (k, 3) of a camera frame; None if any is behind."""
    if np.any(points_cam[:, 2] <= near_mm):
        return None
    x, y = points_cam[:, 0] / points_cam[:, 2], points_cam[:, 1] / points_cam[:, 2]
    return float(x.min()), float(x.max()), float(y.min()), float(y.max())


def _prepare_view(mesh: SubjectMesh, camera: Camera, scene: Scene, near_mm: float) -> _ViewGeometry:
    import open3d as o3d

    v_cam = camera.to_cam(mesh.vertices_left_mm)               # (n, 3), rays from the origin
    faces = mesh.faces[(v_cam[mesh.faces, 2] > near_mm).all(1)]
    raycaster, box = None, None
    if len(faces):
        raycaster = o3d.t.geometry.RaycastingScene()
        raycaster.add_triangles(o3d.core.Tensor(v_cam.astype(np.float32)),
                                o3d.core.Tensor(faces.astype(np.uint32)))
        box = _normalized_box(v_cam[np.unique(faces)], near_mm)
    boxes = []
    for obj in scene.objects:
        lo, hi = obj.local_box()
        corners = np.array([[x, y, z] for x in (lo[0], hi[0]) for y in (lo[1], hi[1]) for z in (lo[2], hi[2])])
        obj_box = _normalized_box(camera.to_cam(corners @ obj.R_left_from_local.T + obj.centre_left_mm), near_mm)
        if obj_box is not None and isinstance(obj, Ellipsoid):
            obj_box = _ellipsoid_box(camera, obj) or obj_box
        boxes.append(obj_box)
    return _ViewGeometry(camera, scene, mesh, raycaster, faces, box, tuple(boxes), mesh.uvs.astype(np.float32),
                         mesh.vertex_normals_left().astype(np.float32),
                         mesh.texture_rgb.astype(np.float32) / np.float32(255.0), near_mm)


def _ellipsoid_box(camera: Camera, obj: "Ellipsoid"):
    """Exact normalized-coordinate box of an ellipsoid's outline (its dual quadric projected).

    A tangent line l of the outline satisfies l^T C* l = 0 with C* = [I | 0] Q* [I | 0]^T;
    lines x = x0 give C*11 - 2 x0 C*13 + x0^2 C*33 = 0. None if the camera is inside it.
    """
    H = np.eye(4)
    H[:3, :3] = camera.R_cam_from_world @ obj.R_left_from_local
    H[:3, 3] = camera.to_cam(obj.centre_left_mm[None])[0]
    C = (H @ np.diag(np.r_[obj.semi_axes_mm ** 2, -1.0]) @ H.T)[:3, :3]
    out = []
    for i in (0, 1):
        disc = C[i, 2] ** 2 - C[i, i] * C[2, 2]
        if not disc > 0 or not C[2, 2] > 0:
            return None
        r = np.sqrt(disc)
        out += sorted([(C[i, 2] - r) / C[2, 2], (C[i, 2] + r) / C[2, 2]])
    pad = 1e-6                                                  # float32 rays on the boundary
    return out[0] - pad, out[1] + pad, out[2] - pad, out[3] + pad


def _in_box(xs: np.ndarray, ys: np.ndarray, box) -> np.ndarray:
    if box is None:
        return np.arange(len(xs))
    x0, x1, y0, y1 = box
    return np.flatnonzero((xs >= x0) & (xs <= x1) & (ys >= y0) & (ys <= y1))


@dataclass(frozen=True, eq=False)
class _Trace:
    label: np.ndarray       # (k,) uint8
    z_mm: np.ndarray | None  # (k,) Z of the first hit in the camera frame (None: not asked for)
    face: np.ndarray        # (k,) bool
    colour: np.ndarray | None   # (k, 3) float32 shaded colour in [0, ~1]
    hidden: int             # face samples with a render-only object in front


def _trace(g: _ViewGeometry, xs: np.ndarray, ys: np.ndarray, shade: bool) -> _Trace:
    """Trace rays (x, y, 1) of the camera frame (xs, ys: (k,) undistorted normalized coordinates).

    The ray parameter is the camera-frame Z, so every t below is a depth. Works in the dtype
    of the coordinates: float32 for the shaded supersamples, float64 for the pixel-centre depth.
    """
    cam, scene = g.camera, g.scene
    k = len(xs)
    Rt = cam.R_cam_from_world.T                                   # left_from_cam rotation
    c0, c1, c2 = (float(v) for v in cam.centre_world_mm)
    identity = not np.any(Rt - np.eye(3))
    if identity:                                                 # left camera: directions are (x, y, 1)
        dx, dy, dz = xs, ys, 1.0
    else:
        r = [[float(v) for v in row] for row in Rt]
        dx = r[0][0] * xs + r[0][1] * ys + r[0][2]
        dy = r[1][0] * xs + r[1][1] * ys + r[1][2]
        dz = r[2][0] * xs + r[2][1] * ys + r[2][2]
        if np.any(dz <= 1e-6):
            raise ValueError("camera sees past the wall's horizon (rays parallel to or away from the wall); "
                             f"camera centre {[c0, c1, c2]}, wall Z {scene.wall_z_left_mm} mm")
    z_wall = (float(scene.wall_z_left_mm) - c2) / dz             # (k,) wall depth
    if np.any(np.asarray(z_wall) <= 0):
        raise ValueError(f"the wall Z = {scene.wall_z_left_mm} mm lies behind the camera at {[c0, c1, c2]}")
    # depths are only kept where needed: the shaded pass without objects needs labels alone
    z = np.broadcast_to(z_wall, (k,)).astype(np.float64) if (scene.objects or not shade) else None
    wall_x, wall_y = c0 + z_wall * dx, c1 + z_wall * dy
    label = np.zeros(k, np.uint8)
    if scene.panel is not None:
        x0, x1, y0, y1 = scene.panel.rect_mm
        label[(wall_x >= x0) & (wall_x <= x1) & (wall_y >= y0) & (wall_y <= y1)] = LABELS["panel"]

    owner = np.full(k, -1, np.int64) if scene.objects else None  # which object is hit first
    obj_z = np.full(k, np.inf) if scene.objects else None        # nearest object hit (for the hidden count)
    hits = []
    for i, (obj, box) in enumerate(zip(scene.objects, g.object_boxes)):
        idx = _in_box(xs, ys, box)
        Ro = obj.R_left_from_local
        M = Ro.T @ Rt                                            # local_from_cam rotation
        o = Ro.T @ (cam.centre_world_mm - obj.centre_left_mm)     # (3,) camera centre, local frame
        xi, yi = xs[idx].astype(np.float64), ys[idx].astype(np.float64)
        t = obj.hit_t(o, *(M[r, 0] * xi + M[r, 1] * yi + M[r, 2] for r in range(3)), g.near_mm)
        obj_z[idx] = np.minimum(obj_z[idx], t)
        win = t < z[idx]
        z[idx[win]] = t[win]
        owner[idx[win]] = i
        label[idx[win]] = LABELS[obj.name]
        hits.append((idx, t, M, o))

    face = np.zeros(k, bool)
    idx = _in_box(xs, ys, g.face_box) if g.raycaster is not None else np.zeros(0, np.int64)
    hidden = 0
    if len(idx):
        import open3d as o3d

        rays = np.zeros((len(idx), 6), np.float32)
        rays[:, 3] = xs[idx]
        rays[:, 4] = ys[idx]
        rays[:, 5] = 1.0
        res = g.raycaster.cast_rays(o3d.core.Tensor(rays))
        t_face = res["t_hit"].numpy().astype(np.float64)
        wall_here = z_wall if np.ndim(z_wall) == 0 else z_wall[idx]
        hit = np.isfinite(t_face) & (t_face < wall_here)
        fi = idx[hit]
        if obj_z is not None:
            # the face has priority over render-only objects; count where one would hide it
            hidden = int(np.sum(obj_z[fi] < t_face[hit]))
            owner[fi] = -1
        face[fi] = True
        if z is not None:
            z[fi] = t_face[hit]
        label[fi] = LABELS["face"]
        prim = res["primitive_ids"].numpy()[hit].astype(np.int64)
        bary_uv = res["primitive_uvs"].numpy()[hit]

    colour = None
    if shade:
        light = scene.light_unit_left
        colour = np.empty((k, 3), np.float32)
        wall_shade = np.float32(scene.ambient + scene.diffuse * max(0.0, -float(light[2])))   # wall normal -z
        on = label == LABELS["wall"]
        wx, wy = np.broadcast_to(wall_x, (k,)), np.broadcast_to(wall_y, (k,))
        colour[on] = scene.wall_albedo(wx[on], wy[on]) * wall_shade
        if scene.panel is not None:
            on = label == LABELS["panel"]
            colour[on] = scene.panel.albedo(wx[on], wy[on]) * wall_shade
        for i, (obj, (idx_o, t_o, M, o)) in enumerate(zip(scene.objects, hits)):
            mine = owner[idx_o] == i
            if not mine.any():
                continue
            sel = idx_o[mine]
            d_loc = np.stack([xs[sel].astype(np.float64), ys[sel].astype(np.float64), np.ones(len(sel))], 1) @ M.T
            p_local, n = obj.surface(o, d_loc, t_o[mine])
            n = n / np.linalg.norm(n, axis=1, keepdims=True)
            n *= np.where(np.einsum("ij,ij->i", n, d_loc) > 0, -1.0, 1.0)[:, None]   # face the viewer
            shade_o = scene.ambient + scene.diffuse * np.maximum(0.0, n @ (obj.R_left_from_local.T @ light))
            colour[sel] = obj.albedo(p_local) * shade_o[:, None].astype(np.float32)
        if face.any():
            f = g.faces[prim]                                         # (h, 3)
            b = np.stack([1.0 - bary_uv[:, 0] - bary_uv[:, 1], bary_uv[:, 0], bary_uv[:, 1]], 1)   # (h, 3) float32
            uv = np.einsum("kj,kjc->kc", b, g.uvs32[f])
            nrm = np.einsum("kj,kjc->kc", b, g.normals32[f])
            shade_f = scene.ambient + scene.diffuse * np.maximum(0.0, (nrm @ light.astype(np.float32))
                                                                 / np.linalg.norm(nrm, axis=1))
            colour[fi] = sample_texture_uv(g.texture32, uv) * shade_f[:, None].astype(np.float32)
    return _Trace(label, z, face, colour, hidden)


def _sample_xy(camera: Camera, u: np.ndarray, v: np.ndarray, dtype=np.float64) -> tuple[np.ndarray, np.ndarray]:
    """(xs, ys), each (len(v) * len(u),) contiguous: normalized rays of the raw-pixel grid u x v (row-major)."""
    if camera.has_distortion:   # iterative undistortion is the slow part: reuse it across captures
        xy = _undistorted_grid(camera.K.tobytes(), camera.dist_coeffs.tobytes(), u.tobytes(), v.tobytes())
        return np.ascontiguousarray(xy[:, 0], dtype), np.ascontiguousarray(xy[:, 1], dtype)
    K = camera.K
    y = (v - K[1, 2]) / K[1, 1]
    if K[0, 1] == 0:
        x = (u - K[0, 2]) / K[0, 0]
        return np.tile(x.astype(dtype), len(v)), np.repeat(y.astype(dtype), len(u))
    xs = (u[None, :] - K[0, 2] - K[0, 1] * y[:, None]) / K[0, 0]
    return xs.ravel().astype(dtype), np.repeat(y.astype(dtype), len(u))


@lru_cache(maxsize=6)
def _undistorted_grid(K: bytes, dist: bytes, u: bytes, v: bytes) -> np.ndarray:
    cam = Camera(np.frombuffer(K).reshape(3, 3), dist_coeffs=np.frombuffer(dist))
    uu, vv = np.meshgrid(np.frombuffer(u), np.frombuffer(v))
    xy = cam.normalized_rays(np.stack([uu.ravel(), vv.ravel()], 1))
    xy.setflags(write=False)
    return xy


def _box_mean(a: np.ndarray, n: int, s: int, w: int) -> np.ndarray:
    """Mean over each pixel's s x s samples: (n * s * w * s[, c]) -> (n, w[, c]) (cv2's exact area filter)."""
    import cv2

    c = a.shape[1:] if a.ndim > 1 else ()
    img = a.reshape(n * s, w * s, *c).astype(np.float32, copy=False)
    if s == 1:
        return img.copy()
    return cv2.resize(img, (w, n), interpolation=cv2.INTER_AREA)


def render_view(mesh: SubjectMesh, camera: Camera, scene: Scene = Scene(), config: RenderConfig = RenderConfig(),
                seed: int = 0, conditions: CaptureConditions = CaptureConditions(), side: str = "left") -> RenderedView:
    """Render one camera's view of a textured mesh in front of the scene's wall and objects.

    Parameters
    ----------
    mesh : SubjectMesh
        Vertices in the LEFT camera frame (mm); the camera's pose maps them into its frame.
    camera : Camera
    scene : Scene
        Wall, board, light and render-only objects (all fixed in the left frame);
        :func:`workbench.synth.placement.place_condition_objects` puts the objects of a
        :class:`CaptureConditions` there.
    config : RenderConfig
        Supersampling, default sensor noise.
    seed : int
        Seed of the sensor noise (use a different one per view).
    conditions, side : CaptureConditions, "left" | "right"
        Only ``conditions.<side>`` is used here: lens distortion (applied to ``camera``) and
        the camera effects.

    Returns
    -------
    RenderedView
        Image, depth at pixel centres (mm), mask, coverage and hit labels, all in the raw
        (distorted) image geometry.

    Examples
    --------
    >>> from workbench.synth.rig import Camera, intrinsics
    >>> from workbench.synth.scene import SubjectMesh
    >>> tri = SubjectMesh(np.array([[-50.0, -50, 500], [50, -50, 500], [0, 50, 500]]),
    ...                    np.array([[0, 2, 1]]), np.full((3, 2), 0.5), np.full((4, 4, 3), 200, np.uint8))
    >>> cam = Camera(intrinsics(100.0, (32, 24)), image_size_px=(32, 24))
    >>> view = render_view(tri, cam, config=RenderConfig(supersampling=1, noise_sigma=0))
    >>> float(view.depth_mm[12, 16]), bool(view.mask[12, 16]), bool(view.mask[0, 0])
    (500.0, True, False)
    """
    view = conditions.view(side)
    camera = view.apply_lens(camera)
    g = _prepare_view(mesh, camera, scene, config.near_mm)
    w, h = camera.image_size_px
    s = config.supersampling
    img = np.empty((h, w, 3), np.float32)
    coverage = np.empty((h, w))
    hidden = 0
    # supersamples (float32 rays: shading only); sample (i, j) sits at ((j + .5) / s - .5, (i + .5) / s - .5)
    u = supersample_centres(0, w, s)
    rows = max(1, _STRIP_SAMPLES // (w * s * s))
    for r0 in range(0, h, rows):
        r1 = min(h, r0 + rows)
        n = r1 - r0
        xs, ys = _sample_xy(camera, u, supersample_centres(r0, r1, s), np.float32)
        tr = _trace(g, xs, ys, shade=True)
        img[r0:r1] = _box_mean(tr.colour, n, s, w)
        # coverage counted exactly (a float mean of 0/1 could land a hair below 0.5)
        coverage[r0:r1] = tr.face.reshape(n, s, w, s).sum(axis=(1, 3)) / (s * s)
        hidden += tr.hidden
    # pixel centres (float64 rays): depth and what is hit
    depth = np.empty((h, w))
    labels = np.empty((h, w), np.uint8)
    rows = max(1, _STRIP_SAMPLES // w)
    for r0 in range(0, h, rows):
        r1 = min(h, r0 + rows)
        tr = _trace(g, *_sample_xy(camera, np.arange(w, dtype=np.float64), np.arange(r0, r1, dtype=np.float64)),
                    shade=False)
        depth[r0:r1] = tr.z_mm.reshape(r1 - r0, w)
        labels[r0:r1] = tr.label.reshape(r1 - r0, w)
    image = view.apply_effects(img * 255.0, view.noise(config.noise_sigma), seed)
    return RenderedView(image, depth, coverage >= 0.5 - 1e-9, coverage, labels, hidden)


def visible_from(mesh: SubjectMesh, camera: Camera, points_left_mm: np.ndarray, tol_mm: float = 0.5) -> np.ndarray:
    """(k,) bool: the segment from the camera centre to each point meets no face triangle first.

    An exact ray test: a depth-map test near an occluding contour (an inner eye corner beside
    the nose at large yaw) would call visible points hidden.
    """
    import open3d as o3d

    scene = o3d.t.geometry.RaycastingScene()
    scene.add_triangles(o3d.core.Tensor(mesh.vertices_left_mm.astype(np.float32)),
                        o3d.core.Tensor(mesh.faces.astype(np.uint32)))
    c = camera.centre_world_mm
    d = points_left_mm - c
    dist = np.linalg.norm(d, axis=1)
    rays = np.hstack([np.broadcast_to(c, d.shape), d / dist[:, None]]).astype(np.float32)
    t = scene.cast_rays(o3d.core.Tensor(rays))["t_hit"].numpy()
    return t >= dist - tol_mm

"""Where things go in the left camera frame: the face (from the template frame, or a head frame
estimated from its key points), and the objects the capture conditions add (a board on the wall, a
hand beside the face, a neck, a hair cap), placed so that they clutter the images without ever
hiding the face.
"""
from __future__ import annotations

import dataclasses
from dataclasses import dataclass

import numpy as np

from workbench import _checks
from workbench.camera import Camera
from workbench.io import KEY_POINT_NAMES
from workbench.synth.conditions import CaptureConditions
from workbench.conversions import rot_x, rot_y, rot_z
from workbench.synth.rig import StereoRig
from workbench.synth.scene import Ellipsoid, NeckCylinder, Panel, Scene, SubjectMesh
from workbench.types import StageError


# ----------------------------------------------------------------------------- the face


@dataclass(frozen=True, eq=False)
class Placement:
    """A rigid map from the template frame to the left camera frame.

    R_left_from_template : (3, 3) float64; ``X_left = R X_template + t``
    t_left_from_template_mm : (3,) float64
    face_centre_left_mm : (3,) float64, where the template's bounding-box centre lands
    """

    R_left_from_template: np.ndarray
    t_left_from_template_mm: np.ndarray
    face_centre_left_mm: np.ndarray

    def __post_init__(self):
        _checks.set_readonly(self, "R_left_from_template", (3, 3))
        _checks.set_readonly(self, "t_left_from_template_mm", (3,))
        _checks.set_readonly(self, "face_centre_left_mm", (3,))

    def apply(self, vertices_template_mm: np.ndarray) -> np.ndarray:
        v = _checks.as_array(vertices_template_mm, "vertices_template_mm", (-1, 3))
        return v @ self.R_left_from_template.T + self.t_left_from_template_mm


def template_placement(vertices_template_mm: np.ndarray, distance_mm: float = 650.0,
                       yaw_pitch_roll_deg=(0.0, 0.0, 0.0), centre_xy_mm=(0.0, 0.0)) -> Placement:
    """The rigid map that puts a face (template frame) in front of the left camera, facing it.

    The template frame (x = subject's left, y up, z toward the viewer) turns into the camera
    frame by ``diag(1, -1, -1)``: facing the camera, the subject's left appears on the image's
    right, up becomes -y and the face looks down -z, at the camera. The head is then turned
    about its bounding-box centre by yaw (about the camera's y axis; positive turns the face
    towards the image's left, i.e. the subject turns to their own right), pitch (about x;
    positive tilts the chin towards the camera) and roll (about z), R_head = R_y(yaw) R_x(pitch) R_z(roll), and that centre is placed at
    (centre_x, centre_y, distance_mm).
    """
    v = _checks.as_array(vertices_template_mm, "vertices_template_mm", (-1, 3))
    if not distance_mm > 0:
        raise ValueError(f"distance_mm must be > 0; got {distance_mm}")
    ypr = _checks.as_array(yaw_pitch_roll_deg, "yaw_pitch_roll_deg", (3,))
    cxy = _checks.as_array(centre_xy_mm, "centre_xy_mm", (2,))
    centre_t = 0.5 * (v.min(0) + v.max(0))  # (3,) bounding-box centre, template frame
    R = rot_y(ypr[0]) @ rot_x(ypr[1]) @ rot_z(ypr[2]) @ np.diag([1.0, -1.0, -1.0])
    c = np.array([cxy[0], cxy[1], float(distance_mm)])
    return Placement(R, c - R @ centre_t, c)


def place_template(template, alpha, distance_mm: float = 650.0, yaw_pitch_roll_deg=(0.0, 0.0, 0.0),
                   centre_xy_mm=(0.0, 0.0)) -> np.ndarray:
    """Deformed template vertices (n, 3) in the left camera frame, mm.

    Parameters
    ----------
    template : workbench.template.Template
    alpha : (p,) float in [-1, 1], deformation coefficients (``template.deform``)
    distance_mm : float
        Z of the face's bounding-box centre (of the *deformed* vertices) in the left frame.
    yaw_pitch_roll_deg : (3,) float
        Head rotation about that centre, see :func:`template_placement`.
    centre_xy_mm : (2,) float
        X, Y of the face centre in the left frame (e.g. (B / 2, 0) to centre it in a parallel rig).

    Examples
    --------
    >>> from workbench.template import load_template
    >>> t = load_template("full")
    >>> v = place_template(t, np.zeros(len(t.parameters)))
    >>> bool(v[t.key_points["left_eye_inner_corner"], 0] > v[t.key_points["right_eye_inner_corner"], 0])
    True
    """
    verts = template.deform(alpha)
    return template_placement(verts, distance_mm, yaw_pitch_roll_deg, centre_xy_mm).apply(verts)


def head_frame_from_key_points(vertices_left_mm: np.ndarray, key_point_vertices) -> Placement:
    """A head frame (x = subject's left, y up, z out of the face) estimated from the key points.

    For meshes without a known template placement: x along the inner eye corners, y from the
    mouth corners to the eyes (orthogonalised), z = x cross y; origin at the vertex mean.
    ``key_point_vertices`` is (5,) in :data:`KEY_POINT_NAMES` order.
    """
    v = _checks.as_array(vertices_left_mm, "vertices_left_mm", (-1, 3))
    kv = np.asarray(key_point_vertices, np.int64)
    k = dict(zip(KEY_POINT_NAMES, v[kv]))
    x = k["left_eye_inner_corner"] - k["right_eye_inner_corner"]
    x /= np.linalg.norm(x)
    y = 0.5 * (k["left_eye_inner_corner"] + k["right_eye_inner_corner"]
               - k["left_mouth_corner"] - k["right_mouth_corner"])
    y -= x * (x @ y)
    y /= np.linalg.norm(y)
    R = np.stack([x, y, np.cross(x, y)], 1)
    c = v.mean(0)
    return Placement(R, c, c)


# ----------------------------------------------------------------------------- placing the condition objects

_HAIR_COLOURS_RGB = ((40, 32, 28), (60, 44, 34), (30, 28, 30), (78, 56, 40))
_BOARD_RGB = {"board": (205.0, 170.0, 140.0), "wood": (188.0, 140.0, 100.0)}
_TUCK_MM = 6.0  # render-only objects stay this far behind every face point near them (README)


def _rounded(a, nd: int = 3) -> list:
    return np.round(np.asarray(a, np.float64), nd).tolist()


def _offsets(radius_mm: float) -> np.ndarray:
    """(k, 2) lateral offsets: the centre and two rings of 8 within ``radius_mm``."""
    ang = np.arange(8) * np.pi / 4
    ring = np.stack([np.cos(ang), np.sin(ang)], 1)
    return np.vstack([[0.0, 0.0], 0.5 * radius_mm * ring, radius_mm * ring])


def _place_hair(vm: np.ndarray, eye_y: float, colour_rgb, rng, seed: int, head_frame: Placement) -> Ellipsoid:
    """A dark cap above and behind the forehead, down to the temples, >= 6 mm behind the face within 20 mm."""
    width = np.ptp(vm[:, 0])
    xc = 0.5 * (vm[:, 0].min() + vm[:, 0].max())
    top = vm[:, 1].max()
    lower = eye_y - rng.uniform(0.0, 0.08) * width               # the cap ends about the temples
    cy = lower + 0.1 * width
    a = 0.62 * width * rng.uniform(0.97, 1.04)                    # wider than the face: seen at the temples
    b = top + rng.uniform(0.26, 0.32) * width - cy                # 40-50 mm of hair above the forehead border
    c = 0.7 * width
    # push the centre back until the cap's front lies >= 6 mm behind every face point within 20 mm
    p = (vm[:, None, :2] + _offsets(20.0)[None]).reshape(-1, 2)   # (n * 17, 2)
    pz = np.repeat(vm[:, 2], 17)
    q = ((p[:, 0] - xc) / a) ** 2 + ((p[:, 1] - cy) / b) ** 2
    use = (q < 1.0) & (p[:, 1] >= lower)
    cz = float(np.min(pz[use] - _TUCK_MM - c * np.sqrt(1.0 - q[use]))) if use.any() else float(vm[:, 2].min() - c)
    centre_m = np.array([xc, cy, cz])
    colour = np.asarray(colour_rgb, np.float64)
    details = {"shape": "ellipsoidal cap (model space) above/behind the forehead border, down to the temples",
               "centre_mm": _rounded(centre_m), "semi_axes_mm": _rounded([a, b, c]),
               "lower_edge_y_mm": round(float(lower), 3), "colour_bgr": _rounded(colour[::-1], 2),
               "note": "tucked >= 6 mm behind every face point within 20 mm"}
    return Ellipsoid("hair", head_frame.apply(centre_m[None])[0], head_frame.R_left_from_template,
                     np.array([a, b, c]), colour, y_local_min_mm=float(lower - cy), texture="hair",
                     noise_seed=seed, details=details)


def _place_neck(vm: np.ndarray, skin_rgb: np.ndarray, rng, seed: int, head_frame: Placement) -> NeckCylinder:
    """An elliptic cylinder below the chin, its closed top hidden in the head, >= 6 mm behind the face within 12 mm."""
    width = np.ptp(vm[:, 0])
    xc = 0.5 * (vm[:, 0].min() + vm[:, 0].max())
    chin = vm[:, 1].min()
    rx = rng.uniform(55.0, 61.0) * width / 155.0                  # 110-122 mm wide for a 155 mm face
    rz = rx * rng.uniform(0.74, 0.80)
    widening, length = 0.12, 300.0
    y_top = chin + 0.28 * width
    p = (vm[:, None, :2] + _offsets(12.0)[None]).reshape(-1, 2)
    pz = np.repeat(vm[:, 2], 17)
    k = 1.0 + widening * np.maximum(y_top - p[:, 1], 0.0) / length
    xr = (p[:, 0] - xc) / (rx * k)
    use = (p[:, 1] <= y_top) & (np.abs(xr) < 1.0)
    axis_z = float(np.min(pz[use] - _TUCK_MM - rz * k[use] * np.sqrt(1.0 - xr[use] ** 2)))
    colour = np.clip(skin_rgb * 0.95, 0, 255)
    top_m = np.array([xc, y_top, axis_z])
    details = {"shape": "elliptic cylinder below the chin (closed top hidden inside the head), model space",
               "radii_x_z_mm": _rounded([rx, rz]), "axis_z_mm": round(axis_z, 3),
               "y_range_mm": _rounded([y_top, y_top - length]), "widening": widening,
               "colour_bgr": _rounded(colour[::-1], 2),
               "note": "tucked >= 6 mm behind every face point within 12 mm; darker under the jaw"}
    return NeckCylinder(head_frame.apply(top_m[None])[0], head_frame.R_left_from_template, np.array([rx, rz]),
                        length, colour, widening, float(chin - y_top), seed, details)


def _face_distance_maps(mesh: SubjectMesh, rig: StereoRig) -> list:
    """Per view: (h, w) float32 distance (px) to the face's projected silhouette (0 on it)."""
    import cv2

    maps = []
    for cam in (rig.left, rig.right):
        w, h = cam.image_size_px
        uv = cam.project(mesh.vertices_left_mm)
        sil = np.full((h, w), 255, np.uint8)
        cv2.fillPoly(sil, [np.round(uv[f] * 16).astype(np.int32) for f in mesh.faces], 0, shift=4)
        maps.append(cv2.distanceTransform(sil, cv2.DIST_L2, 5))
    return maps


def _ellipsoid_outline(cam: Camera, centre: np.ndarray, R: np.ndarray, axes: np.ndarray) -> np.ndarray:
    """(k, 2) convex hull (px) of the projected ellipsoid (dense surface samples)."""
    import cv2

    th, ph = np.meshgrid(np.linspace(0, np.pi, 25), np.linspace(0, 2 * np.pi, 48, endpoint=False))
    unit = np.stack([np.sin(th) * np.cos(ph), np.cos(th), np.sin(th) * np.sin(ph)], -1).reshape(-1, 3)
    uv = cam.project((unit * axes) @ R.T + centre)
    return cv2.convexHull(uv.astype(np.float32)).reshape(-1, 2)


def _place_hand(mesh: SubjectMesh, rig: StereoRig, kp_left: dict, skin_rgb: np.ndarray, rng, seed: int,
                min_gap_px: float = 12.0, attempts: int = 40) -> Ellipsoid:
    """A hand-sized skin ellipsoid beside the lower face: a separate blob, >= 10 px from the face
    silhouette (12 px asked here) and inside both images; StageError if none fits."""
    import cv2

    v = mesh.vertices_left_mm
    dist = _face_distance_maps(mesh, rig)
    width = np.ptp(v[:, 0])
    mouth_y = 0.5 * (kp_left["left_mouth_corner"][1] + kp_left["right_mouth_corner"][1])
    chin_y = v[:, 1].max()                                       # left frame: y down
    first_side = float(rng.choice([-1.0, 1.0]))
    for attempt in range(1, attempts + 1):
        side = first_side if attempt % 2 else -first_side
        axes = np.array([41.0, 57.0, 16.0]) * rng.uniform(0.8, 1.05) * width / 155.0
        R = rot_z(side * rng.uniform(5.0, 35.0)) @ rot_y(rng.uniform(-25.0, 25.0))
        y = mouth_y + rng.uniform(0.1, 1.1) * (chin_y - mouth_y)
        z = float(np.median(v[:, 2])) - rng.uniform(15.0, 45.0)
        half_x = float(np.sqrt(np.sum((R[0] * axes) ** 2)))
        band = v[np.abs(v[:, 1] - y) < 0.5 * axes[1]]
        band = band if len(band) else v
        edge = band[:, 0].max() if side > 0 else band[:, 0].min()
        for step in range(80):
            centre = np.array([edge + side * (half_x + 2.0 * step), y, z])
            gaps = []
            for cam, dmap in zip((rig.left, rig.right), dist):
                w, h = cam.image_size_px
                hull = _ellipsoid_outline(cam, centre, R, axes)
                if hull[:, 0].min() < 1 or hull[:, 1].min() < 1 or hull[:, 0].max() > w - 2 or hull[:, 1].max() > h - 2:
                    break                                        # outside this image
                m = np.zeros((h, w), np.uint8)
                cv2.fillConvexPoly(m, np.round(hull * 16).astype(np.int32), 1, shift=4)
                gaps.append(float(dmap[m > 0].min()))
            if len(gaps) < 2:
                break                                            # moving further out only leaves the image
            if min(gaps) >= min_gap_px:
                colour = np.clip(skin_rgb * rng.uniform(0.96, 1.04, 3), 0, 255)
                details = {"type": "hand",
                           "shape": "ellipsoid (hand-sized blob) beside the lower face, left camera frame",
                           "centre_left_mm": _rounded(centre), "semi_axes_mm": _rounded(axes),
                           "rotation_left": np.round(R, 6).tolist(), "colour_bgr": _rounded(colour[::-1], 2),
                           "placement_attempts": attempt,
                           "note": "separate skin-coloured blob: >= 10 px from the face silhouette in both views"}
                return Ellipsoid("hand", centre, R, axes, colour, texture="skin", noise_seed=seed, details=details)
    raise StageError(f"synthetic: no hand placement >= {min_gap_px} px from the face and inside both images in "
                     f"{attempts} attempts (image {rig.left.image_size_px})")


def _place_panel(mesh: SubjectMesh, rig: StereoRig, scene: Scene, style: str, rng) -> Panel:
    """A board on the wall, larger than the face and continuing behind it in both views."""
    v = mesh.vertices_left_mm
    zw = scene.wall_z_left_mm
    ranges = []
    for cam in (rig.left, rig.right):
        c = cam.centre_world_mm
        t = (zw - c[2]) / (v[:, 2] - c[2])
        p = c + t[:, None] * (v - c)                              # the face's shadow on the wall from this camera
        ranges.append((p[:, 0].min(), p[:, 0].max(), p[:, 1].min(), p[:, 1].max()))
    ranges = np.array(ranges)
    lo, hi = ranges[:, 0].max(), ranges[:, 1].min()               # wall X behind the face in both views
    if hi <= lo:
        raise StageError(f"synthetic: the face's shadows on the wall do not overlap between the views "
                         f"({ranges[:, :2].round(1).tolist()} mm); no panel can touch the face in both")
    w_sh = float(np.mean(ranges[:, 1] - ranges[:, 0]))
    h_sh = float(np.mean(ranges[:, 3] - ranges[:, 2]))
    side = float(rng.choice([-1.0, 1.0]))
    frac = rng.uniform(0.25, 0.4)
    width = rng.uniform(1.35, 1.6) * w_sh
    if side < 0:
        x1 = lo + frac * (hi - lo)
        x0 = x1 - width
    else:
        x0 = hi - frac * (hi - lo)
        x1 = x0 + width
    yc = float(np.mean(ranges[:, 2:4])) + rng.uniform(-0.08, 0.08) * h_sh
    height = rng.uniform(1.15, 1.35) * h_sh
    colour = np.clip(np.asarray(_BOARD_RGB[style]) + rng.uniform(-6.0, 6.0, 3), 0, 255)
    return Panel((x0, x1, yc - height / 2, yc + height / 2), tuple(colour.round(2)), style, 8.0,
                 int(rng.integers(2**31)))


def place_condition_objects(conditions: CaptureConditions, mesh: SubjectMesh, rig: StereoRig,
                            key_point_vertices, scene: Scene = Scene(), head_frame: Placement | None = None,
                            seed: int = 0) -> Scene:
    """The scene with the objects the conditions ask for: board, hand, neck, hair.

    Parameters
    ----------
    conditions : CaptureConditions
    mesh : SubjectMesh
        The face, left frame; its median texture colour is the skin tone of hand and neck.
    rig : StereoRig
        The hand must clear the face by >= 10 px in both views; the board must touch it in both.
    key_point_vertices : (5,) ints, :data:`KEY_POINT_NAMES` order
    scene : Scene
        Wall and light; objects already there are kept.
    head_frame : Placement or None
        Model (template) frame of the face, for the neck and hair (their ``gt/meta.json``
        numbers are in it); None: estimated from the key points.
    seed : int

    Returns
    -------
    Scene
    """
    kv = np.asarray(key_point_vertices, np.int64)
    if head_frame is None:
        head_frame = head_frame_from_key_points(mesh.vertices_left_mm, kv)
    # model-frame vertices: X_model = R^T (X_left - t)
    vm = (mesh.vertices_left_mm - head_frame.t_left_from_template_mm) @ head_frame.R_left_from_template
    kp_left = dict(zip(KEY_POINT_NAMES, mesh.vertices_left_mm[kv]))
    eye_y = float(np.mean(vm[kv[[KEY_POINT_NAMES.index("left_eye_inner_corner"),
                                 KEY_POINT_NAMES.index("right_eye_inner_corner")]], 1]))
    skin = mesh.skin_rgb()
    s_panel, s_hand, s_neck, s_hair = (int(x.generate_state(1)[0]) for x in np.random.SeedSequence(seed).spawn(4))
    panel, objects = scene.panel, list(scene.objects)
    have = {o.name for o in objects}
    for name in conditions.render_only_names:
        if name in have:
            raise ValueError(f"scene already has a {name!r} object; conditions ask for another")
    if conditions.skin_clutter == "panel":
        if panel is not None:
            raise ValueError("scene already has a panel; conditions ask for another")
        panel = _place_panel(mesh, rig, scene, conditions.panel_style, np.random.default_rng(s_panel))
    if conditions.skin_clutter == "hand":
        objects.append(_place_hand(mesh, rig, kp_left, skin, np.random.default_rng(s_hand), s_hand))
    if conditions.neck:
        objects.append(_place_neck(vm, skin, np.random.default_rng(s_neck), s_neck, head_frame))
    if conditions.hair:
        rng = np.random.default_rng(s_hair)
        colour = _HAIR_COLOURS_RGB[int(rng.integers(len(_HAIR_COLOURS_RGB)))]
        objects.append(_place_hair(vm, eye_y, colour, rng, s_hair, head_frame))
    return dataclasses.replace(scene, panel=panel, objects=tuple(objects))

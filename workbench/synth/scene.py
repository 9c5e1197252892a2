"""What stands in front of the synthetic cameras besides the camera itself: the textured face
(:class:`SubjectMesh`), the wall with an optional board on it (:class:`Scene`, :class:`Panel`), and the
render-only objects of real captures (hand, neck, hair: :class:`Ellipsoid`, :class:`NeckCylinder`),
each with its albedo. Everything is fixed in the LEFT camera frame (mm, OpenCV axes).
"""
from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from workbench import _checks
from workbench.conversions import sample_texture_uv
from workbench.synth.textures import lookup, noise_texture, wall_mottle_gain

WALL_STYLES = ("plain", "tiles", "stripes")
# Non-skin wall colours (RGB 0..255): blue / grey / green hues, as in the dev set.
WALL_COLOURS_RGB = {
    "slate": (128, 136, 148),
    "blue_grey": (132, 158, 190),
    "steel_blue": (104, 134, 170),
    "grey": (150, 150, 152),
    "sage": (128, 150, 130),
}


@dataclass(frozen=True, eq=False)
class SubjectMesh:
    """A triangle mesh with per-vertex UVs and an RGB texture.

    vertices_left_mm : (n, 3) float64, left camera frame, mm
    faces            : (m, 3) int64, counter-clockwise seen from outside (outward normals)
    uvs              : (n, 2) float64, v DOWN from the top of the texture; texel (i, j) has its
                       centre at ((j + 0.5) / w, (i + 0.5) / h)
    texture_rgb      : (h, w, 3) uint8
    """

    vertices_left_mm: np.ndarray
    faces: np.ndarray
    uvs: np.ndarray
    texture_rgb: np.ndarray

    def __post_init__(self):
        n = len(self.vertices_left_mm)
        _checks.set_readonly(self, "vertices_left_mm", (-1, 3))
        _checks.set_readonly(self, "faces", (-1, 3), np.int64)
        _checks.set_readonly(self, "uvs", (n, 2))
        tex = np.asarray(self.texture_rgb)
        if tex.ndim != 3 or tex.shape[2] != 3 or tex.dtype != np.uint8:
            raise ValueError(f"texture_rgb must be (h, w, 3) uint8; got {tex.shape} {tex.dtype}")
        _checks.set_readonly(self, "texture_rgb", tex.shape, np.uint8)
        if len(self.faces) and (self.faces.min() < 0 or self.faces.max() >= n):
            raise ValueError(f"faces index outside [0, {n}); got range [{self.faces.min()}, {self.faces.max()}]")

    def vertex_normals_left(self) -> np.ndarray:
        """(n, 3) unit outward vertex normals (area-weighted), left frame."""
        from workbench.geometry import vertex_normals

        return vertex_normals(self.vertices_left_mm, self.faces)

    def skin_rgb(self) -> np.ndarray:
        """(3,) float64 0..255: the median texture colour at the vertices' UVs (the skin tone)."""
        return np.median(sample_texture_uv(self.texture_rgb, self.uvs), axis=0).astype(np.float64) * 255.0


PANEL_STYLES = ("board", "wood")


@dataclass(frozen=True)
class Panel:
    """A skin/wood-toned rectangle painted on the wall (part of the wall: wall depth).

    rect_mm is (x0, x1, y0, y1) in mm on the wall plane, left-frame X and Y; the darker frame
    is ``frame_mm`` wide inside the rectangle.
    """

    rect_mm: tuple
    colour_rgb: tuple = (205.0, 170.0, 140.0)
    style: str = "board"                     # board (beige, low-contrast mottling) | wood (grain)
    frame_mm: float = 8.0
    noise_seed: int = 0

    def __post_init__(self):
        _checks.check_choice(self.style, "panel style", PANEL_STYLES)
        x0, x1, y0, y1 = (float(v) for v in self.rect_mm)
        if not (x1 > x0 and y1 > y0):
            raise ValueError(f"rect_mm must be (x0, x1, y0, y1) with x1 > x0 and y1 > y0; got {self.rect_mm}")
        object.__setattr__(self, "rect_mm", (x0, x1, y0, y1))
        object.__setattr__(self, "colour_rgb", tuple(float(c) for c in self.colour_rgb))

    def to_json(self) -> dict:
        return {"style": self.style, "colour_bgr": [round(c, 2) for c in self.colour_rgb[::-1]],
                "rect_mm": [round(v, 3) for v in self.rect_mm], "frame_mm": self.frame_mm,
                "noise_seed": int(self.noise_seed)}

    def albedo(self, X: np.ndarray, Y: np.ndarray) -> np.ndarray:
        """(k, 3) float32 albedo of board points (k,) in wall mm."""
        x0, x1, y0, y1 = self.rect_mm
        u = (X - x0) / (x1 - x0)
        v = (Y - y0) / (y1 - y0)
        base = np.asarray(self.colour_rgb, np.float32) / 255.0
        if self.style == "wood":
            # grain along the board's height: stripes bent by a slow noise, plus fibre noise
            bend = lookup(noise_texture(self.noise_seed, (8, 6), (256, 256)), u, v)
            fibre = lookup(noise_texture(self.noise_seed + 1, (40, 400), (256, 2048)), u, v)
            grain = np.sin(2 * np.pi * (u * 14.0 + 6.0 * bend))
            gain = 1.0 + 0.07 * grain + 0.6 * fibre
        else:
            # a low-contrast mottled board (the README's "board" style)
            gain = (1.0 + 0.45 * lookup(noise_texture(self.noise_seed, (10, 8), (256, 256)), u, v)
                    + 0.2 * lookup(noise_texture(self.noise_seed + 1, (80, 60), (512, 512)), u, v))
        f = self.frame_mm
        frame = (X - x0 < f) | (x1 - X < f) | (Y - y0 < f) | (y1 - Y < f)
        gain = np.where(frame, gain * 0.8, gain)                   # the darker frame
        return np.clip(gain[:, None] * base, 0.0, 1.0).astype(np.float32)


@dataclass(frozen=True, eq=False)
class Ellipsoid:
    """A render-only ellipsoid (the hand; the hair cap when ``y_local_min_mm`` cuts it).

    centre_left_mm    : (3,) left frame, mm
    R_left_from_local : (3, 3); ``X_left = R X_local + centre``; semi-axes along local x, y, z
    semi_axes_mm      : (3,)
    colour_rgb        : (3,) 0..255 base albedo
    y_local_min_mm    : keep only the surface with local y >= this (an open cap); -inf = whole
    texture           : "skin" (mottled) | "hair" (strands running down from the crown)
    details           : JSON-ready parameters for ``gt/meta.json`` (in the README's keys)
    """

    name: str
    centre_left_mm: np.ndarray
    R_left_from_local: np.ndarray
    semi_axes_mm: np.ndarray
    colour_rgb: np.ndarray
    y_local_min_mm: float = -math.inf
    texture: str = "skin"
    noise_seed: int = 0
    details: dict = field(default_factory=dict)

    def __post_init__(self):
        _checks.check_choice(self.name, "object name", RENDER_ONLY_NAMES)
        _checks.check_choice(self.texture, "texture", ("skin", "hair"))
        _checks.set_readonly(self, "centre_left_mm", (3,))
        _checks.set_readonly(self, "R_left_from_local", (3, 3))
        _checks.set_readonly(self, "semi_axes_mm", (3,))
        _checks.set_readonly(self, "colour_rgb", (3,))
        if np.any(self.semi_axes_mm <= 0):
            raise ValueError(f"semi_axes_mm must be > 0; got {self.semi_axes_mm.tolist()}")

    def local_box(self) -> tuple[np.ndarray, np.ndarray]:
        lo = -self.semi_axes_mm.copy()
        lo[1] = max(lo[1], min(self.y_local_min_mm, self.semi_axes_mm[1]))
        return lo, self.semi_axes_mm

    def hit_t(self, o: np.ndarray, dx: np.ndarray, dy: np.ndarray, dz: np.ndarray, near: float) -> np.ndarray:
        """(k,) ray parameter of the first hit (inf: none) of rays o + t d in the local frame.

        o : (3,) local origin; dx, dy, dz : (k,) local directions (1-D arrays keep it fast).
        """
        a0, a1, a2 = (float(v) for v in self.semi_axes_mm)
        ox, oy, oz = float(o[0]) / a0, float(o[1]) / a1, float(o[2]) / a2   # unit-sphere coordinates
        ux, uy, uz = dx / a0, dy / a1, dz / a2
        A = ux * ux + uy * uy + uz * uz
        B = 2.0 * (ux * ox + uy * oy + uz * oz)
        C = ox * ox + oy * oy + oz * oz - 1.0
        disc = B * B - 4.0 * A * C
        sq = np.sqrt(np.maximum(disc, 0.0))
        t = np.full(len(dx), np.inf)
        for root in ((-B + sq) / (2.0 * A), (-B - sq) / (2.0 * A)):   # far root first: the near one wins
            ok = (disc > 0) & (root > near) & ((o[1] + root * dy) >= self.y_local_min_mm)
            t = np.where(ok, root, t)
        return t

    def surface(self, o: np.ndarray, d: np.ndarray, t: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Local hit points (m, 3) and (unnormalized) local normals (m, 3) of rays o + t d (d: (m, 3))."""
        p = o + t[:, None] * d
        return p, p / self.semi_axes_mm ** 2                       # gradient of |p / a|^2

    def albedo(self, p_local: np.ndarray) -> np.ndarray:
        """(k, 3) float32 0..1 albedo of local surface points (k, 3)."""
        q = p_local / self.semi_axes_mm
        theta = np.arccos(np.clip(q[:, 1], -1.0, 1.0)) / np.pi         # 0 at the top, 1 at the bottom
        phi = (np.arctan2(q[:, 0], q[:, 2]) / (2 * np.pi)) % 1.0
        base = self.colour_rgb.astype(np.float32) / 255.0
        if self.texture == "hair":
            strands = lookup(noise_texture(self.noise_seed, (6, 420), (64, 2048)), phi, theta, wrap=True)
            clumps = lookup(noise_texture(self.noise_seed + 1, (4, 40), (64, 512)), phi, theta, wrap=True)
            gain = 1.0 + 1.6 * strands + 0.5 * clumps                 # high-contrast strands, dark roots
            return np.clip(base * gain[:, None], 0.0, 1.0)
        mottle = lookup(noise_texture(self.noise_seed, (12, 24), (256, 512)), phi, theta, wrap=True)
        fine = lookup(noise_texture(self.noise_seed + 1, (60, 120), (256, 512)), phi, theta, wrap=True)
        g = 1.0 + 0.5 * mottle + 0.25 * fine
        red = 1.0 + 0.25 * mottle                                       # blotchy: the red channel varies most
        return np.clip(base * np.stack([g * red, g, g], 1), 0.0, 1.0)


@dataclass(frozen=True, eq=False)
class NeckCylinder:
    """A render-only neck: an elliptic cylinder along local -y from a closed top, widening downwards.

    top_centre_left_mm : (3,) centre of the closed top ellipse (hidden inside the head)
    R_left_from_local  : (3, 3); local y = up the neck, x across, z front-back
    radii_x_z_mm       : (2,) at the top; radii grow by ``widening`` (fraction) over ``length_mm``
    jaw_y_local_mm     : local y of the chin: the neck is darker just below it
    """

    top_centre_left_mm: np.ndarray
    R_left_from_local: np.ndarray
    radii_x_z_mm: np.ndarray
    length_mm: float
    colour_rgb: np.ndarray
    widening: float = 0.12
    jaw_y_local_mm: float = 0.0
    noise_seed: int = 0
    details: dict = field(default_factory=dict)
    name: str = "neck"

    def __post_init__(self):
        _checks.set_readonly(self, "top_centre_left_mm", (3,))
        _checks.set_readonly(self, "R_left_from_local", (3, 3))
        _checks.set_readonly(self, "radii_x_z_mm", (2,))
        _checks.set_readonly(self, "colour_rgb", (3,))
        if np.any(self.radii_x_z_mm <= 0) or not self.length_mm > 0 or not self.widening >= 0:
            raise ValueError(f"neck radii, length must be > 0 and widening >= 0; got {self.radii_x_z_mm.tolist()}, "
                             f"{self.length_mm}, {self.widening}")

    def local_box(self) -> tuple[np.ndarray, np.ndarray]:
        rx, rz = self.radii_x_z_mm * (1.0 + self.widening)
        return np.array([-rx, -self.length_mm, -rz]), np.array([rx, 0.0, rz])

    @property
    def centre_left_mm(self) -> np.ndarray:
        return self.top_centre_left_mm

    def hit_t(self, o: np.ndarray, dx: np.ndarray, dy: np.ndarray, dz: np.ndarray, near: float) -> np.ndarray:
        """(k,) ray parameter of the first hit (inf: none); local origin o (3,), directions (k,) each."""
        ox, oy, oz = (float(v) for v in o)
        rx2, rz2 = (float(v) for v in self.radii_x_z_mm ** 2)
        g = self.widening / self.length_mm                      # radii scale k(y) = 1 - g y (y <= 0)
        e0, e1 = 1.0 - g * oy, g * dy                           # k along the ray = e0 - e1 t
        A = rz2 * dx * dx + rx2 * dz * dz - rx2 * rz2 * e1 * e1
        B = 2.0 * (rz2 * ox * dx + rx2 * oz * dz + rx2 * rz2 * e0 * e1)
        C = rz2 * ox * ox + rx2 * oz * oz - rx2 * rz2 * e0 * e0
        disc = B * B - 4.0 * A * C
        sq = np.sqrt(np.maximum(disc, 0.0))
        safe_a = np.where(np.abs(A) > 1e-12, A, 1e-12)
        t = np.full(len(dx), np.inf)
        for root in ((-B + sq) / (2.0 * safe_a), (-B - sq) / (2.0 * safe_a)):
            y = oy + root * dy
            ok = (disc > 0) & (root > near) & (y <= 0.0) & (y >= -self.length_mm) & (root < t)
            t = np.where(ok, root, t)
        # the closed top (y = 0)
        tc = -oy / np.where(np.abs(dy) > 1e-12, dy, 1e-12)
        px, pz = ox + tc * dx, oz + tc * dz
        cap = (tc > near) & (px * px / rx2 + pz * pz / rz2 <= 1.0) & (tc < t)
        return np.where(cap, tc, t)

    def surface(self, o: np.ndarray, d: np.ndarray, t: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Local hit points (m, 3) and (unnormalized) local normals (m, 3) of rays o + t d."""
        p = o + t[:, None] * d
        rx2, rz2 = self.radii_x_z_mm ** 2
        g = self.widening / self.length_mm
        k = 1.0 - g * p[:, 1]
        n = np.stack([rz2 * p[:, 0], rx2 * rz2 * g * k, rx2 * p[:, 2]], 1)
        n[np.abs(p[:, 1]) < 1e-9] = (0.0, 1.0, 0.0)            # on the closed top
        return p, n

    def albedo(self, p_local: np.ndarray) -> np.ndarray:
        phi = (np.arctan2(p_local[:, 0], p_local[:, 2]) / (2 * np.pi)) % 1.0
        yy = np.clip(-p_local[:, 1] / self.length_mm, 0.0, 1.0)
        mottle = lookup(noise_texture(self.noise_seed, (10, 16), (256, 512)), phi, yy, wrap=True)
        fine = lookup(noise_texture(self.noise_seed + 1, (50, 80), (256, 512)), phi, yy, wrap=True)
        # darker under the jaw: occluded from the light by the chin, fading over ~35 mm
        below = np.maximum(self.jaw_y_local_mm - p_local[:, 1], 0.0)
        shadow = 1.0 - 0.45 * np.exp(-below / 40.0)
        g = (1.0 + 0.45 * mottle + 0.2 * fine) * shadow
        return np.clip(self.colour_rgb.astype(np.float32) / 255.0 * g[:, None], 0.0, 1.0)


RENDER_ONLY_NAMES = ("hand", "neck", "hair")
# label of what a pixel-centre ray hits first (RenderedView.labels)
LABELS = {"wall": 0, "face": 1, "panel": 2, "hand": 3, "neck": 4, "hair": 5}


@dataclass(frozen=True)
class Scene:
    """Everything but the face: the wall (with an optional board on it), the light, and
    render-only objects (hand, neck, hair) that appear in images and depth maps only.

    The wall is the plane Z = ``wall_z_left_mm`` of the left frame (fronto-parallel to the left
    camera), patterned as a function of its (X, Y) in mm, so both views see one wall.
    ``light_direction_left`` points from the scene towards the (directional) light.
    """

    wall_z_left_mm: float = 1200.0
    wall_colour: str = "slate"               # a key of WALL_COLOURS_RGB
    wall_style: str = "tiles"                # plain | tiles | stripes
    wall_period_mm: float = 180.0            # tile size or stripe pair width
    wall_seed: int = 0                       # seed of the wall's mottling
    light_direction_left: tuple = (-0.18, -0.47, -0.864)   # towards the light: up-left, in front
    ambient: float = 0.45
    diffuse: float = 0.6
    panel: Panel | None = None               # a board painted on the wall
    objects: tuple = ()                      # Ellipsoid / NeckCylinder, render-only

    def __post_init__(self):
        _checks.check_choice(self.wall_style, "wall_style", WALL_STYLES)
        _checks.check_choice(self.wall_colour, "wall_colour", WALL_COLOURS_RGB)
        if not self.wall_z_left_mm > 0:
            raise ValueError(f"wall_z_left_mm must be > 0; got {self.wall_z_left_mm}")
        if not self.wall_period_mm > 0:
            raise ValueError(f"wall_period_mm must be > 0; got {self.wall_period_mm}")
        if not np.linalg.norm(self.light_direction_left) > 0:
            raise ValueError(f"light_direction_left must be non-zero; got {self.light_direction_left}")
        if self.panel is not None and not isinstance(self.panel, Panel):
            raise TypeError(f"panel must be a Panel or None; got {type(self.panel).__name__}")
        object.__setattr__(self, "objects", tuple(self.objects))
        for obj in self.objects:
            if not isinstance(obj, (Ellipsoid, NeckCylinder)):
                raise TypeError(f"objects must be Ellipsoid or NeckCylinder; got {type(obj).__name__}")

    @property
    def light_unit_left(self) -> np.ndarray:
        d = np.asarray(self.light_direction_left, float)
        return d / np.linalg.norm(d)

    def to_json(self) -> tuple[dict, list]:
        """(``background`` section, unit light direction) for ``gt/meta.json``."""
        bg = {"Z": float(self.wall_z_left_mm), "colour": self.wall_colour,
              "colour_rgb": list(WALL_COLOURS_RGB[self.wall_colour]), "style": self.wall_style,
              "period_mm": float(self.wall_period_mm), "noise_seed": int(self.wall_seed)}
        if self.panel is not None:
            bg["panel"] = self.panel.to_json()
        return bg, self.light_unit_left.tolist()

    def wall_albedo(self, X: np.ndarray, Y: np.ndarray) -> np.ndarray:
        """Albedo (..., 3) float32 in [0, 1] of wall points (X, Y) in mm (left frame), any shape."""
        X = np.asarray(X, np.float32)
        Y = np.asarray(Y, np.float32)
        gain = wall_mottle_gain(X, Y, self.wall_seed)
        p = np.float32(self.wall_period_mm)
        if self.wall_style == "tiles":
            half_grout = np.float32(0.0175) * p
            gx = np.abs(np.mod(X + 0.5 * p, p) - 0.5 * p) < half_grout
            gy = np.abs(np.mod(Y + 0.5 * p, p) - 0.5 * p) < half_grout
            tile_id = np.floor(X / p) * np.float32(7.919) + np.floor(Y / p) * np.float32(10.4729)
            gain *= 1.0 + np.float32(0.05) * np.sin(tile_id)  # each tile its own shade
            gain[gx | gy] = 0.62
        elif self.wall_style == "stripes":
            gain *= np.where(np.mod(X, p) < 0.5 * p, np.float32(1.0), np.float32(0.84))
        base = np.asarray(WALL_COLOURS_RGB[self.wall_colour], np.float32) / 255.0
        return np.clip(gain[..., None] * base, 0.0, 1.0)

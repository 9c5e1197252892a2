"""Headless offscreen renders of meshes and point clouds (Open3D Filament on Mesa's CPU Vulkan).

Everything here takes numpy arrays and returns ``(h, w, 3) uint8`` RGB arrays; saving them is
the pipelines' job (:mod:`workbench.io`).

Frames
------
Meshes arrive in one of two frames, chosen with ``frame=``:

- ``"template"``: x = subject's left, y up, z toward the viewer, millimetres;
- ``"camera"``: OpenCV camera frame, x right, y down, z forward, millimetres. For the standard
  views it is turned into the template's axes by a half turn about x, ``(x, -y, -z)``: a face
  looking at the camera then looks at the front view's camera too.

Views
-----
``"front"``, ``"left30"``, ``"right30"`` and ``"profile"`` look at the centre of the mesh's
bounding box from :data:`VIEW_YAW_DEG` degrees of yaw about the template's y axis; positive yaw
moves the camera toward the subject's left (+x), so ``"left30"`` and ``"profile"`` show the
subject's left cheek. Framing is fixed: a vertical field of view of :data:`VERTICAL_FOV_DEG`
that spans :data:`REFERENCE_SIZE_MM` at the look-at point whatever the mesh, so renders of
different runs compare pixel for pixel. The sun light is fixed relative to the camera (from the
viewer's upper left), plus a uniform ambient term (see Shading).

``"camera"`` renders through a calibrated pinhole camera ``camera=dict(K=..., width=...,
height=...)`` (no distortion: undistort the photo first), so that a mesh vertex at ``X`` in
that camera's frame lands at OpenCV's ``u = fx X/Z + cx`` (integer = pixel centre).

Pixel centres
-------------
Measured here (320x240, ``K`` with fx = fy = 300, quads at Z = 500 mm, centroid of the
anti-aliased coverage against the projected quad centre): passing ``K`` to Open3D unchanged
puts the render at (-0.52, -0.47) px from OpenCV's projection, i.e. Open3D treats pixel
*corners* as integers. Passing ``cx + 0.5, cy + 0.5`` brings it to (+0.01, -0.04) px, so every
camera this module sets up is shifted by half a pixel.

Shading
-------
Filament draws every mesh with its *unlit* shader; the shading is computed here per vertex:
albedo x (:data:`AMBIENT_WEIGHT` + :data:`SUN_WEIGHT` max(0, n . l)), with the sun fixed
relative to the camera (from the viewer's upper left) and each normal turned toward the
eye, since both sides of a surface are drawn. Tone mapping is off, so background, unlit and
texture colours come out exactly as given (measured to 1/255).

Renderer
--------
Filament runs in a child process (``_filament_worker.py``), started on the first render and
kept for the process; the parent never loads Filament. Why: on this machine kind (2 cores,
Mesa llvmpipe 22.3.6) a render sometimes gives no image for 10 s to several minutes, the
main thread waiting in Filament's ``BeginFrame`` while an llvmpipe thread runs shader code.
Measured here (468-vertex face, 640x480): never in 662 back-to-back renders of one
renderer, but at the 2nd-10th render once the process, or another, computes for a while
between renders -- as a report does between figures -- and on most renders when one
renderer was reused across jobs in a child process. It happened with the lit and the unlit
shader, with the sun on or off, with ``LP_NUM_THREADS=0``, single-threaded BLAS and empty
keep-alive frames in the gaps, so its cause is not found. What helps: a *new* renderer for
every job (~0.25 s more; 1 stall in 25 busy-gap renders, 0 in 40 idle-gap ones), and a
watchdog: a job that gives no image within :data:`RENDER_TIMEOUT_S` (8 s;
``WORKBENCH_RENDER_TIMEOUT_S`` overrides) has its process killed and is retried in a new one
(~1.5 s to start with a warm shader cache), up to :data:`RENDER_RETRIES` times;
:func:`render_stats` counts the restarts. The first render of the process may compile
shaders (~15 s after a Mesa shader-cache wipe), so it gets :data:`FIRST_RENDER_TIMEOUT_S`:
call :func:`warm_up` once and log its time. Before the first worker, :func:`check_renderer`
probes in a subprocess with a timeout, so that missing libraries raise a ``RuntimeError``
naming them instead of hanging or crashing.
"""
from __future__ import annotations

import os

# Must be set before Open3D initialises its renderer (see PITFALLS.md); open3d is imported
# lazily inside the functions below so that these always come first.
os.environ.setdefault("EGL_PLATFORM", "surfaceless")
os.environ.setdefault("OPEN3D_CPU_RENDERING", "true")

import atexit  # noqa: E402
import math  # noqa: E402
import subprocess  # noqa: E402
import sys  # noqa: E402
import threading  # noqa: E402
import time  # noqa: E402
from dataclasses import dataclass  # noqa: E402

import numpy as np  # noqa: E402

from . import _checks  # noqa: E402

VIEWS = ("front", "left30", "right30", "profile", "camera")
VIEW_YAW_DEG = {"front": 0.0, "left30": 30.0, "right30": -30.0, "profile": 90.0}
FRAMES = ("template", "camera")
REFERENCE_SIZE_MM = 220.0  # spans the vertical field at the look-at point; a face is ~190 mm tall
VERTICAL_FOV_DEG = 30.0  # narrow enough for little perspective distortion at ~410 mm
DEFAULT_SIZE_PX = (640, 480)
DEFAULT_MESH_RGB = (0.78, 0.76, 0.74)  # light neutral grey: shading reads well, not skin-like
DEFAULT_POINT_RGB = (0.10, 0.25, 0.75)
LIGHT_DIR_CAM = (0.45, 0.55, 1.0)  # direction of travel in OpenCV camera axes: from upper left
# Shading is computed here per vertex (Lambert) and drawn with Filament's unlit shader: a white
# surface facing the light shows SUN_WEIGHT + AMBIENT_WEIGHT = 1, so albedo shows unchanged there.
SUN_WEIGHT = 0.7
AMBIENT_WEIGHT = 0.3
PROBE_TIMEOUT_S = 120.0
# A warm render of a face at 640x480 takes 0.1-0.3 s; one that has given nothing after this
# long has stalled (see "Renderer" above) and its process is replaced.
RENDER_TIMEOUT_S = float(os.environ.get("WORKBENCH_RENDER_TIMEOUT_S", "8"))
FIRST_RENDER_TIMEOUT_S = max(RENDER_TIMEOUT_S, PROBE_TIMEOUT_S)  # may compile shaders (~15 s)
WORKER_START_S = 10.0  # a new worker imports Open3D and creates its renderer (~1.5 s here)
RENDER_RETRIES = 3
APT_PACKAGES = "libvulkan1 mesa-vulkan-drivers libusb-1.0-0 libegl1 libgl1"

# cv = opencv camera, gl = Open3D render: the render sits (-0.5, -0.5) px from OpenCV's
# projection unless cx, cy are given half a pixel more (measured, see the module docstring).
_PIXEL_SHIFT_PX = 0.5
# (x, y, z) camera -> (x, -y, -z): turns the OpenCV camera frame into the template's axes.
_TEMPLATE_FROM_CAMERA = np.diag([1.0, -1.0, -1.0])


def _srgb_encode_lut() -> np.ndarray:
    x = np.arange(256) / 255.0
    y = np.where(x <= 0.0031308, 12.92 * x, 1.055 * x ** (1 / 2.4) - 0.055)
    return np.clip(np.rint(y * 255), 0, 255).astype(np.uint8)


_SRGB_ENCODE_LUT = _srgb_encode_lut()  # (256,) uint8, linear -> sRGB code values
_lock = threading.RLock()
_probe: tuple[bool, str] | None = None  # (ok, message), cached for the process


@dataclass(frozen=True, eq=False)
class ViewCamera:
    """A pinhole camera in OpenCV convention, as used for one render.

    K              : (3, 3) float64, pixels; integer pixel coordinates are pixel centres
    cam_from_world : (4, 4) float64, world (render) frame -> OpenCV camera frame, mm
    width, height  : image size, pixels
    """

    K: np.ndarray
    cam_from_world: np.ndarray
    width: int
    height: int

    def __post_init__(self):
        _checks.set_readonly(self, "K", shape=(3, 3))
        _checks.set_readonly(self, "cam_from_world", shape=(4, 4))

    def project(self, points_world_mm: np.ndarray) -> np.ndarray:
        """Project ``(n, 3)`` world points (mm) to ``(n, 2)`` OpenCV pixel coordinates."""
        p = _checks.as_array(points_world_mm, "points_world_mm", (-1, 3))
        cam = p @ self.cam_from_world[:3, :3].T + self.cam_from_world[:3, 3]  # (n, 3)
        uvw = cam @ self.K.T
        return uvw[:, :2] / uvw[:, 2:3]


@dataclass(frozen=True, eq=False)
class RenderResult:
    """One render with its coverage.

    rgb           : (h, w, 3) uint8
    coverage_mask : (h, w) bool, True where geometry was drawn (from the depth buffer)
    depth_mm      : (h, w) float32, distance along the optical axis, inf on background
    camera        : the :class:`ViewCamera` used (world frame = the template's axes for the
                    standard views, the given camera's frame for ``view="camera"``)
    """

    rgb: np.ndarray
    coverage_mask: np.ndarray
    depth_mm: np.ndarray
    camera: ViewCamera


# --------------------------------------------------------------------------- renderer


_PROBE_CODE = """
import os
os.environ.setdefault("EGL_PLATFORM", "surfaceless")
os.environ.setdefault("OPEN3D_CPU_RENDERING", "true")
import numpy as np
import open3d as o3d
r = o3d.visualization.rendering.OffscreenRenderer(64, 64)
img = np.asarray(r.render_to_image())
assert img.shape == (64, 64, 3), img.shape
print("RENDER_PROBE_OK")
"""


def _install_hint() -> str:
    return (
        f"headless rendering needs the Debian packages {APT_PACKAGES} "
        f"(apt-get update && apt-get install -y {APT_PACKAGES}) and the environment "
        "EGL_PLATFORM=surfaceless OPEN3D_CPU_RENDERING=true before Open3D starts its renderer"
    )


def check_renderer(timeout_s: float = PROBE_TIMEOUT_S) -> None:
    """Make sure an offscreen renderer can start, probing once per process in a subprocess.

    The probe creates an ``OffscreenRenderer(64, 64)`` and renders one frame in a child
    Python, so that missing libraries or a hanging driver cannot crash or block this process.
    Its result is cached.

    Parameters
    ----------
    timeout_s : float
        Seconds to wait for the probe; the first render after a shader-cache wipe takes ~15 s.

    Raises
    ------
    RuntimeError
        If the probe failed or timed out; the message names the Debian packages to install.
    """
    global _probe
    with _lock:
        if _probe is None:
            _probe = _run_probe(timeout_s)
        ok, message = _probe
    if not ok:
        raise RuntimeError(message)


def renderer_available(timeout_s: float = PROBE_TIMEOUT_S) -> bool:
    """Return whether :func:`check_renderer` passes (cached), without raising."""
    try:
        check_renderer(timeout_s)
    except RuntimeError:
        return False
    return True


def _run_probe(timeout_s: float) -> tuple[bool, str]:
    env = dict(os.environ)
    env.setdefault("EGL_PLATFORM", "surfaceless")
    env.setdefault("OPEN3D_CPU_RENDERING", "true")
    try:
        proc = subprocess.run(
            [sys.executable, "-c", _PROBE_CODE],
            env=env,
            capture_output=True,
            text=True,
            timeout=timeout_s,
            stdin=subprocess.DEVNULL,
        )
    except subprocess.TimeoutExpired:
        return False, f"offscreen renderer probe timed out after {timeout_s:.0f} s; {_install_hint()}"
    if proc.returncode == 0 and "RENDER_PROBE_OK" in proc.stdout:
        return True, "ok"
    tail = "\n".join((proc.stderr or proc.stdout).strip().splitlines()[-6:])
    return False, (
        f"offscreen renderer probe failed (exit code {proc.returncode}); {_install_hint()}. "
        f"Probe output:\n{tail}"
    )


class _Worker:
    """The Filament child process (``_filament_worker.py``) and the pipes to it."""

    def __init__(self):
        from multiprocessing.connection import Connection

        env = dict(os.environ)
        env.setdefault("EGL_PLATFORM", "surfaceless")
        env.setdefault("OPEN3D_CPU_RENDERING", "true")
        job_r, job_w = os.pipe()
        ans_r, ans_w = os.pipe()
        script = os.path.join(os.path.dirname(os.path.abspath(__file__)), "_filament_worker.py")
        self.proc = subprocess.Popen(
            [sys.executable, "-P", script, str(job_r), str(ans_w)], env=env, pass_fds=(job_r, ans_w),
            stdin=subprocess.DEVNULL, stdout=subprocess.DEVNULL,
        )
        os.close(job_r)
        os.close(ans_w)
        self.jobs = Connection(job_w, readable=False)
        self.answers = Connection(ans_r, writable=False)
        self.n_done = 0
        self.failure = ""  # why the last run gave no answer

    def run(self, job: dict, timeout_s: float):
        """Send a job and return its answer, or None if none came within ``timeout_s``."""
        self.failure = ""
        try:
            self.jobs.send(job)
            if not self.answers.poll(timeout_s):
                self.failure = f"gave no image within {timeout_s:.0f} s"
                return None
            answer = self.answers.recv()
        except (EOFError, OSError):  # the child died (e.g. a driver crash): retried like a stall
            self.failure = f"ended with exit code {self.proc.wait()}"
            return None
        self.n_done += 1
        return answer

    def close(self, kill: bool = False) -> None:
        if not kill:
            try:
                self.jobs.send(None)
                self.proc.wait(timeout=5)
            except (OSError, subprocess.TimeoutExpired):
                kill = True
        if kill:
            self.proc.kill()
            self.proc.wait()
        self.jobs.close()
        self.answers.close()


_worker: _Worker | None = None
_stats = {"renders": 0, "restarts": 0, "render_s": 0.0, "slowest_s": 0.0}


def _close_worker() -> None:
    global _worker
    with _lock:
        if _worker is not None:
            _worker.close()
            _worker = None


atexit.register(_close_worker)


def _run_job(job: dict) -> tuple:
    """Run one job in the Filament worker, restarting it when a render stalls."""
    global _worker
    check_renderer()
    with _lock:
        for attempt in range(1 + RENDER_RETRIES):
            if _worker is None:
                _worker = _Worker()
            if _worker.n_done:
                timeout = RENDER_TIMEOUT_S
            elif _stats["renders"] == 0:
                timeout = FIRST_RENDER_TIMEOUT_S  # may compile shaders
            else:
                timeout = RENDER_TIMEOUT_S + WORKER_START_S
            t0 = time.perf_counter()
            answer = _worker.run(job, timeout)
            dt = time.perf_counter() - t0
            if answer is not None:
                if answer[0] == "error":
                    raise RuntimeError(f"offscreen render failed in the renderer process: {answer[1]}")
                _stats["renders"] += 1
                _stats["render_s"] += dt
                _stats["slowest_s"] = max(_stats["slowest_s"], dt)
                return answer[1], answer[2]
            failure = _worker.failure
            _worker.close(kill=True)
            _worker = None
            _stats["restarts"] += 1
            print(f"[workbench.rendering] the renderer process {failure} (attempt {attempt + 1} "
                  f"of {1 + RENDER_RETRIES}); starting a new one", file=sys.stderr, flush=True)
    raise RuntimeError(
        f"offscreen rendering failed {1 + RENDER_RETRIES} times in a row, each time in a fresh "
        f"renderer process (last: it {failure}); the machine may be overloaded: retry, or raise "
        f"WORKBENCH_RENDER_TIMEOUT_S")


def render_stats() -> dict:
    """Counters of this process's renders: ``renders``, ``restarts`` (stalls recovered),
    ``render_s`` (seconds waiting for images, in all) and ``slowest_s``."""
    with _lock:
        return dict(_stats)


def warm_up(width: int = DEFAULT_SIZE_PX[0], height: int = DEFAULT_SIZE_PX[1]) -> float:
    """Create the renderer and draw a lit, textured mesh and points once; return seconds taken.

    The first call after a Mesa shader-cache wipe compiles shaders (~15 s); callers should log
    the returned time.
    """
    t0 = time.perf_counter()
    v = np.array([[-50.0, -50, 0], [50, -50, 0], [50, 50, 0], [-50, 50, 0]])
    f = np.array([[0, 1, 2], [0, 2, 3]])
    uv = np.array([[0.0, 1], [1, 1], [1, 0], [0, 0]])
    tex = np.full((8, 8, 3), 200, np.uint8)
    render_mesh(v, f, width=width, height=height)
    render_mesh(v, f, uvs=uv, texture=tex, width=width, height=height, point_cloud=v)
    return time.perf_counter() - t0


# --------------------------------------------------------------------------- cameras


def view_camera(
    view: str,
    center_mm,
    width: int = DEFAULT_SIZE_PX[0],
    height: int = DEFAULT_SIZE_PX[1],
) -> ViewCamera:
    """Return the fixed camera of a standard view, looking at ``center_mm``.

    Parameters
    ----------
    view : {"front", "left30", "right30", "profile"}
    center_mm : (3,) float
        Look-at point in the template's axes, mm.
    width, height : int
        Image size, pixels.

    Returns
    -------
    ViewCamera
        World frame = the template's axes (x = subject's left, y up, z toward the viewer).

    Examples
    --------
    >>> cam = view_camera("front", [0.0, 0.0, 0.0], 640, 480)
    >>> cam.project(np.zeros((1, 3))).round(1).tolist()
    [[319.5, 239.5]]
    """
    _checks.check_choice(view, "view", VIEW_YAW_DEG)
    width, height = _check_size(width, height)
    c = _checks.as_array(center_mm, "center_mm", (3,))
    half = math.tan(math.radians(VERTICAL_FOV_DEG) / 2)
    f_px = (height / 2) / half
    distance_mm = (REFERENCE_SIZE_MM / 2) / half
    yaw = math.radians(VIEW_YAW_DEG[view])
    eye = c + distance_mm * np.array([math.sin(yaw), 0.0, math.cos(yaw)])
    z_cam = (c - eye) / distance_mm  # optical axis
    x_cam = np.cross(z_cam, [0.0, 1.0, 0.0])  # image right
    x_cam /= np.linalg.norm(x_cam)
    y_cam = np.cross(z_cam, x_cam)  # image down
    cam_from_world = np.eye(4)
    cam_from_world[:3, :3] = np.stack([x_cam, y_cam, z_cam])
    cam_from_world[:3, 3] = -cam_from_world[:3, :3] @ eye
    K = np.array([[f_px, 0, (width - 1) / 2], [0, f_px, (height - 1) / 2], [0, 0, 1]])
    return ViewCamera(K, cam_from_world, width, height)


def _calibrated_camera(camera, width, height) -> ViewCamera:
    if not isinstance(camera, dict):
        raise ValueError(f"camera must be a dict with K, width, height for view='camera'; got {type(camera).__name__}")
    missing = {"K", "width", "height"} - set(camera)
    if missing:
        raise ValueError(f"camera is missing keys {sorted(missing)}; got keys {sorted(camera)}")
    cw, ch = _check_size(camera["width"], camera["height"])
    if (width is not None and width != cw) or (height is not None and height != ch):
        raise ValueError(f"width, height must be omitted or equal the camera's {cw}x{ch} for view='camera'; got {width}x{height}")
    K = _checks.as_array(camera["K"], "camera['K']", (3, 3))
    if K[0, 0] <= 0 or K[1, 1] <= 0 or abs(K[0, 1]) > 1e-9 or np.any(K[2] != [0, 0, 1]):
        raise ValueError(f"camera['K'] must be [[fx, 0, cx], [0, fy, cy], [0, 0, 1]] with fx, fy > 0; got {K.tolist()}")
    cam_from_mesh = _checks.as_array(camera.get("cam_from_mesh", np.eye(4)), "camera['cam_from_mesh']", (4, 4))
    return ViewCamera(K, cam_from_mesh, cw, ch)


def _check_size(width, height) -> tuple[int, int]:
    w, h = int(width), int(height)
    if w != width or h != height or not (1 <= w <= 8192 and 1 <= h <= 8192):
        raise ValueError(f"width, height must be integers in [1, 8192]; got {width}, {height}")
    return w, h


# --------------------------------------------------------------------------- rendering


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
    return out.copy()  # Open3D needs a writeable buffer; as_array's is read-only


def _resolve_frame(frame, view) -> str:
    if frame is None:
        return "camera" if view == "camera" else "template"
    _checks.check_choice(frame, "frame", FRAMES)
    if view == "camera" and frame != "camera":
        raise ValueError(f"view='camera' needs the mesh in the camera's frame (frame='camera'); got frame={frame!r}")
    return frame


def _vertex_normals(vertices: np.ndarray, faces: np.ndarray) -> np.ndarray:
    """(n, 3) unit area-weighted vertex normals (zero for unused vertices)."""
    a, b, c = (vertices[faces[:, k]] for k in range(3))
    fn = np.cross(b - a, c - a)  # (m, 3), |fn| = twice the area
    vn = np.zeros_like(vertices)
    for k in range(3):
        np.add.at(vn, faces[:, k], fn)
    norm = np.linalg.norm(vn, axis=1, keepdims=True)
    return np.divide(vn, norm, out=np.zeros_like(vn), where=norm > 0)


def _lambert(vertices_world: np.ndarray, normals_world: np.ndarray, cam: ViewCamera) -> np.ndarray:
    """(n,) shade in [0, 1]: ambient plus the camera-fixed sun on normals turned toward the camera.

    Both sides of a surface are drawn, so each normal is flipped to face the eye first.
    """
    R, t = cam.cam_from_world[:3, :3], cam.cam_from_world[:3, 3]
    eye = -R.T @ t  # camera centre in the render world, mm
    n = normals_world * np.where(np.einsum("ij,ij->i", normals_world, eye - vertices_world) < 0, -1.0, 1.0)[:, None]
    to_light = -(R.T @ np.asarray(LIGHT_DIR_CAM, float))
    to_light /= np.linalg.norm(to_light)
    return np.clip(AMBIENT_WEIGHT + SUN_WEIGHT * np.clip(n @ to_light, 0.0, None), 0.0, 1.0)


def _render(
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
    camera=None,
    width=None,
    height=None,
    background=(1.0, 1.0, 1.0),
    want_depth: bool = False,
) -> RenderResult:
    _checks.check_choice(view, "view", VIEWS)
    frame = _resolve_frame(frame, view)
    bg = _checks.as_array(background, "background", (3,))
    if bg.min() < 0 or bg.max() > 1:
        raise ValueError(f"background must be RGB in [0, 1]; got {bg.tolist()}")

    parts = []  # (vertices (n, 3) in the render world, ...)
    if vertices is not None:
        v = _checks.as_array(vertices, "vertices", (-1, 3))
        f = _checks.as_array(faces, "faces", (-1, 3), np.int64)
        if len(v) == 0 or len(f) == 0:
            raise ValueError(f"vertices and faces must be non-empty; got {len(v)} vertices, {len(f)} faces")
        if f.min() < 0 or f.max() >= len(v):
            raise ValueError(f"faces must index vertices in [0, {len(v) - 1}]; got range [{f.min()}, {f.max()}]")
        parts.append(v)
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
        cam = _calibrated_camera(camera, width, height)
        to_world = np.eye(3)
    else:
        if camera is not None:
            raise ValueError(f"camera is only used with view='camera'; got view={view!r}")
        w, h = DEFAULT_SIZE_PX if width is None and height is None else (width, height)
        to_world = _TEMPLATE_FROM_CAMERA if frame == "camera" else np.eye(3)
        allpts = np.concatenate(parts) @ to_world.T
        center = (allpts.min(0) + allpts.max(0)) / 2
        cam = view_camera(view, center, w, h)

    geoms = []  # jobs for the worker, in the render world
    if vertices is not None:
        vw = v @ to_world.T  # (n, 3)
        normals = _vertex_normals(vw, f)
        shade = _lambert(vw, normals, cam)  # (n,) in [0, 1]
        mesh = {"kind": "mesh", "vertices": vw, "faces": f.astype(np.int32), "vertex_normals": normals}
        if texture is not None or uvs is not None:
            if texture is None or uvs is None:
                raise ValueError("uvs and texture must be given together; got only " + ("uvs" if texture is None else "texture"))
            uv = _checks.as_array(uvs, "uvs", (len(v), 2))
            tex = np.asarray(texture)
            if tex.dtype != np.uint8 or tex.ndim != 3 or tex.shape[2] != 3:
                raise ValueError(f"texture must be (H, W, 3) uint8 RGB; got shape {tex.shape}, dtype {tex.dtype}")
            # Open3D's triangle_uvs measure v UP from the bottom row (a texture with "TOP"
            # written in its first rows rendered upside down without this flip).
            tri_uv = uv[f].reshape(-1, 2).copy()  # (3m, 2), 3 per face
            tri_uv[:, 1] = 1.0 - tri_uv[:, 1]
            mesh["triangle_uvs"] = tri_uv
            # Filament decodes the albedo as sRGB and, with tone mapping off, writes linear
            # values: encode first so that the texture's own values come out (measured exact).
            mesh["texture"] = np.ascontiguousarray(_SRGB_ENCODE_LUT[tex])
            tint = (1.0, 1.0, 1.0) if vertex_colors is None else vertex_colors
        else:
            tint = DEFAULT_MESH_RGB if vertex_colors is None else vertex_colors
        # the unlit shader multiplies texture by vertex colour exactly (measured to 1/255)
        mesh["vertex_colors"] = _colors01(tint, len(v), "vertex_colors") * shade[:, None]
        geoms.append(mesh)
    if pts is not None:
        rgb = DEFAULT_POINT_RGB if point_colors is None else point_colors
        geoms.append({"kind": "points", "points": pts @ to_world.T, "point_size": float(point_size_px),
                      "colors": _colors01(rgb, len(pts), "point_colors")})

    # Open3D treats pixel corners as integers: shift the principal point by half a pixel.
    K_o3d = cam.K.copy()
    K_o3d[0, 2] += _PIXEL_SHIFT_PX
    K_o3d[1, 2] += _PIXEL_SHIFT_PX
    job = {"width": cam.width, "height": cam.height, "background": [*map(float, bg), 1.0],
           "K": K_o3d, "cam_from_world": cam.cam_from_world, "want_depth": want_depth, "geoms": geoms}
    rgb, depth = _run_job(job)
    if depth is None:
        depth = np.full(rgb.shape[:2], np.inf, np.float32)
    return RenderResult(rgb=rgb, coverage_mask=np.isfinite(depth), depth_mm=depth, camera=cam)


def render_mesh_layers(
    vertices,
    faces,
    *,
    vertex_colors=None,
    uvs=None,
    texture=None,
    view: str = "front",
    frame: str | None = None,
    camera: dict | None = None,
    width: int | None = None,
    height: int | None = None,
    background=(1.0, 1.0, 1.0),
    point_cloud=None,
    point_colors=None,
) -> RenderResult:
    """Render a mesh like :func:`render_mesh` and also return coverage mask, depth and camera.

    Costs one extra depth pass (~0.1 s at 640x480). Use it for back-projection overlays:
    ``overlay_on_image(photo, res.rgb, res.coverage_mask)``.
    """
    return _render(
        vertices, faces, vertex_colors=vertex_colors, uvs=uvs, texture=texture, view=view,
        frame=frame, camera=camera, width=width, height=height, background=background,
        point_cloud=point_cloud, point_colors=point_colors, want_depth=True,
    )


def render_mesh(
    vertices,
    faces,
    *,
    vertex_colors=None,
    uvs=None,
    texture=None,
    view: str = "front",
    frame: str | None = None,
    camera: dict | None = None,
    width: int | None = None,
    height: int | None = None,
    background=(1.0, 1.0, 1.0),
    point_cloud=None,
    point_colors=None,
) -> np.ndarray:
    """Render a triangle mesh offscreen, shaded by a fixed sun light plus ambient.

    Parameters
    ----------
    vertices : (n, 3) float, mm
        In the template frame (x = subject's left, y up, z toward the viewer) or the OpenCV
        camera frame (x right, y down, z forward), see ``frame``.
    faces : (m, 3) int, 0-based
        Either winding; both sides are drawn.
    vertex_colors : (n, 3) uint8, or float in [0, 1], optional
        Per-vertex colour; default a light neutral grey. With a texture it tints it.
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
    camera : dict, optional
        For ``view="camera"``: ``K`` (3, 3) px, ``width``, ``height`` px, and optionally
        ``cam_from_mesh`` (4, 4), mm, for a mesh given in another frame (default identity).
    width, height : int, optional
        Image size for the standard views (default 640x480); for ``view="camera"`` omit them
        or give the camera's size.
    background : (3,) float in [0, 1]
        Exact background RGB (tone mapping is off).
    point_cloud : (k, 3) float, mm, optional
        Points drawn with the mesh (unlit, 3 px), in the same frame.
    point_colors : (k, 3) uint8 or float in [0, 1], optional

    Returns
    -------
    (h, w, 3) uint8 RGB

    Raises
    ------
    ValueError
        On malformed input.
    RuntimeError
        If no offscreen renderer can start (names the Debian packages to install).

    Examples
    --------
    >>> v = np.array([[-50.0, -50, 0], [50, -50, 0], [0, 50, 0]])
    >>> img = render_mesh(v, [[0, 1, 2]], width=64, height=48)  # doctest: +SKIP
    >>> img.shape  # doctest: +SKIP
    (48, 64, 3)
    """
    return _render(
        vertices, faces, vertex_colors=vertex_colors, uvs=uvs, texture=texture, view=view,
        frame=frame, camera=camera, width=width, height=height, background=background,
        point_cloud=point_cloud, point_colors=point_colors, want_depth=False,
    ).rgb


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
    """Render a point cloud (unlit squares of ``point_size_px``) with the views of :func:`render_mesh`.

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
    return _render(
        None, None, point_cloud=points, point_colors=colors, point_size_px=point_size_px,
        view=view, frame=frame, camera=camera, width=width, height=height, background=background,
    ).rgb


# --------------------------------------------------------------------------- compositing


def overlay_on_image(image_rgb, render_rgb, mask_or_alpha, alpha: float = 0.5) -> np.ndarray:
    """Blend a render over a photo where it was drawn: ``photo * (1 - a) + render * a``.

    Parameters
    ----------
    image_rgb, render_rgb : (h, w, 3) uint8
    mask_or_alpha : (h, w) bool or float in [0, 1]
        Coverage (e.g. :attr:`RenderResult.coverage_mask`) or a soft alpha.
    alpha : float in [0, 1]
        Opacity of the render where the mask is 1.

    Returns
    -------
    (h, w, 3) uint8

    Examples
    --------
    >>> photo = np.zeros((2, 2, 3), np.uint8); ren = np.full((2, 2, 3), 200, np.uint8)
    >>> overlay_on_image(photo, ren, np.array([[True, False], [False, False]]))[:, :, 0].tolist()
    [[100, 0], [0, 0]]
    """
    img = np.asarray(image_rgb)
    ren = np.asarray(render_rgb)
    if img.ndim != 3 or img.shape[2] != 3 or img.dtype != np.uint8:
        raise ValueError(f"image_rgb must be (h, w, 3) uint8; got shape {img.shape}, dtype {img.dtype}")
    if ren.shape != img.shape or ren.dtype != np.uint8:
        raise ValueError(f"render_rgb must be uint8 of the image's shape {img.shape}; got {ren.shape}, {ren.dtype}")
    m = np.asarray(mask_or_alpha)
    if m.shape != img.shape[:2]:
        raise ValueError(f"mask_or_alpha must have shape {img.shape[:2]}; got {m.shape}")
    if not 0.0 <= alpha <= 1.0:
        raise ValueError(f"alpha must be in [0, 1]; got {alpha}")
    a = m.astype(np.float64)
    if a.size and (a.min() < 0 or a.max() > 1):
        raise ValueError(f"mask_or_alpha must lie in [0, 1]; got range [{a.min():.3g}, {a.max():.3g}]")
    a = (a * alpha)[:, :, None]  # (h, w, 1)
    out = img.astype(np.float64) * (1 - a) + ren.astype(np.float64) * a
    return np.clip(np.rint(out), 0, 255).astype(np.uint8)


def image_grid(
    images,
    cols: int,
    labels=None,
    *,
    pad_px: int = 6,
    background: int = 255,
) -> np.ndarray:
    """Tile RGB images into a grid, each under an optional label drawn with ``cv2.putText``.

    Images of different sizes are centred in cells of the largest size; grey images are
    expanded to RGB.

    Parameters
    ----------
    images : sequence of (h, w, 3) or (h, w) uint8
    cols : int, >= 1
    labels : sequence of str, optional, one per image
    pad_px : int
        Gap between cells and around the grid.
    background : int
        Grey level of gaps and label strips.

    Returns
    -------
    (H, W, 3) uint8

    Examples
    --------
    >>> g = image_grid([np.zeros((10, 20, 3), np.uint8)] * 3, cols=2, pad_px=0)
    >>> g.shape
    (20, 40, 3)
    """
    import cv2

    imgs = []
    for i, im in enumerate(images):
        a = np.asarray(im)
        if a.dtype != np.uint8 or not (a.ndim == 2 or (a.ndim == 3 and a.shape[2] == 3)):
            raise ValueError(f"images[{i}] must be (h, w, 3) or (h, w) uint8; got shape {a.shape}, dtype {a.dtype}")
        imgs.append(np.repeat(a[:, :, None], 3, axis=2) if a.ndim == 2 else a)
    if not imgs:
        raise ValueError("images must hold at least one image; got 0")
    if int(cols) != cols or cols < 1:
        raise ValueError(f"cols must be an integer >= 1; got {cols}")
    if labels is not None:
        labels = [str(s) for s in labels]
        if len(labels) != len(imgs):
            raise ValueError(f"labels must have one entry per image ({len(imgs)}); got {len(labels)}")
    if pad_px < 0:
        raise ValueError(f"pad_px must be >= 0; got {pad_px}")
    cols = min(int(cols), len(imgs))
    rows = -(-len(imgs) // cols)
    ch = max(a.shape[0] for a in imgs)
    cw = max(a.shape[1] for a in imgs)
    font, scale, thick = cv2.FONT_HERSHEY_SIMPLEX, 0.55, 1
    strip = 0
    if labels is not None:
        (_, th), base = cv2.getTextSize("Ag", font, scale, thick)
        strip = th + base + 8
    H = rows * (ch + strip) + (rows + 1) * pad_px
    W = cols * cw + (cols + 1) * pad_px
    out = np.full((H, W, 3), background, np.uint8)
    ink = (0, 0, 0) if background > 127 else (255, 255, 255)
    for i, a in enumerate(imgs):
        r, c = divmod(i, cols)
        y0 = pad_px + r * (ch + strip + pad_px)
        x0 = pad_px + c * (cw + pad_px)
        if labels is not None:
            text = labels[i]
            # shorten until it fits the cell
            while text and cv2.getTextSize(text, font, scale, thick)[0][0] > cw - 4:
                text = text[:-2] + "~" if len(text) > 2 else ""
            cv2.putText(out, text, (x0 + 2, y0 + strip - base - 4), font, scale, ink, thick, cv2.LINE_AA)
        oy = y0 + strip + (ch - a.shape[0]) // 2
        ox = x0 + (cw - a.shape[1]) // 2
        out[oy : oy + a.shape[0], ox : ox + a.shape[1]] = a
    return out

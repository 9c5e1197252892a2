"""Tests of workbench.rendering: camera alignment, standard views, textures, compositing."""
from __future__ import annotations

import numpy as np
import pytest

from workbench import rendering

render = pytest.mark.render


@pytest.fixture(scope="module")
def renderer():
    ok = rendering.renderer_available()
    if not ok:
        try:
            rendering.check_renderer()
        except RuntimeError as exc:
            pytest.skip(f"offscreen renderer unavailable: {exc}")
    rendering.warm_up(160, 120)
    return True


def _face_like():
    """A symmetric bump (half ellipsoid), template frame: 150 x 190 mm, nose toward +z."""
    import open3d as o3d

    s = o3d.geometry.TriangleMesh.create_sphere(radius=1.0, resolution=30)
    v = np.asarray(s.vertices) * [75.0, 95.0, 60.0]
    f = np.asarray(s.triangles)
    keep = np.all(v[f][:, :, 2] > -5, axis=1)  # the front half only
    return v, f[keep]


def _quad(x0, x1, y0, y1, z):
    v = np.array([[x0, y0, z], [x1, y0, z], [x1, y1, z], [x0, y1, z]], float)
    return v, np.array([[0, 1, 2], [0, 2, 3]])


# ------------------------------------------------------------------ camera view


@render
def test_camera_view_quad_matches_opencv_projection(renderer):
    K = np.array([[300.0, 0, 159.3], [0, 310.0, 121.8], [0, 0, 1]])
    cam = dict(K=K, width=320, height=240)
    z = 500.0
    v, f = _quad(-43.1, 61.7, -31.9, 52.3, z)
    res = rendering.render_mesh_layers(v, f, vertex_colors=[1.0, 0, 0], view="camera", camera=cam)
    u = K[0, 0] * v[:, 0] / z + K[0, 2]
    w = K[1, 1] * v[:, 1] / z + K[1, 2]
    ys, xs = np.nonzero(res.coverage_mask)
    # OpenCV: pixel i (centre at i) is inside iff umin <= i <= umax
    assert abs(xs.min() - np.ceil(u.min())) <= 1 and abs(xs.max() - np.floor(u.max())) <= 1
    assert abs(ys.min() - np.ceil(w.min())) <= 1 and abs(ys.max() - np.floor(w.max())) <= 1
    # sub-pixel: the centroid of the anti-aliased coverage is the projected quad's centre
    a = 1.0 - res.rgb[:, :, 1].astype(float) / 255.0  # red on white: green channel = 1 - coverage
    gy, gx = np.mgrid[0:240, 0:320]
    cu, cv = (a * gx).sum() / a.sum(), (a * gy).sum() / a.sum()
    assert abs(cu - (u.min() + u.max()) / 2) < 0.2
    assert abs(cv - (w.min() + w.max()) / 2) < 0.2
    assert abs(a.sum() - np.ptp(u) * np.ptp(w)) < 0.02 * np.ptp(u) * np.ptp(w)
    np.testing.assert_allclose(res.depth_mm[res.coverage_mask], z, rtol=1e-4)
    assert np.all(np.isinf(res.depth_mm[~res.coverage_mask]))


@render
def test_camera_view_unlit_points_land_on_projection(renderer):
    K = np.array([[400.0, 0, 100.0], [0, 400.0, 80.0], [0, 0, 1]])
    pts = np.array([[-20.0, -10, 400], [15, 12, 400], [0, 0, 300]])
    img = rendering.render_points(pts, [0, 0, 0], view="camera", camera=dict(K=K, width=200, height=160),
                                  point_size_px=1.0)
    for X, Y, Z in pts:
        u, v = K[0, 0] * X / Z + K[0, 2], K[1, 1] * Y / Z + K[1, 2]
        patch = img[int(round(v)) - 1 : int(round(v)) + 2, int(round(u)) - 1 : int(round(u)) + 2]
        assert patch.min() < 128, (u, v)


def test_camera_view_rejects_bad_camera():
    v, f = _quad(-1, 1, -1, 1, 10)
    with pytest.raises(ValueError, match="missing keys"):
        rendering.render_mesh(v, f, view="camera", camera=dict(K=np.eye(3)))
    with pytest.raises(ValueError, match="frame='camera'"):
        rendering.render_mesh(v, f, view="camera", frame="template", camera=dict(K=np.eye(3), width=8, height=8))
    with pytest.raises(ValueError, match="320x240"):
        rendering.render_mesh(v, f, view="camera", camera=dict(K=np.eye(3), width=320, height=240), width=640)


# ------------------------------------------------------------------ standard views


@render
def test_front_view_centre_drawn_corners_background(renderer):
    v, f = _face_like()
    res = rendering.render_mesh_layers(v, f, view="front")
    assert res.rgb.shape == (480, 640, 3) and res.rgb.dtype == np.uint8
    assert res.coverage_mask[240, 320]
    assert np.any(res.rgb[240, 320] < 250)
    for y, x in [(0, 0), (0, 639), (479, 0), (479, 639)]:
        assert res.rgb[y, x].tolist() == [255, 255, 255]
    # fixed framing: 190 mm tall at the reference scale (220 mm = 480 px), within 3 %
    ys, _ = np.nonzero(res.coverage_mask)
    assert abs((ys.max() - ys.min() + 1) - 190 / rendering.REFERENCE_SIZE_MM * 480) < 0.03 * 415


@render
def test_framing_is_fixed_not_fitted(renderer):
    v, f = _face_like()
    small = rendering.render_mesh_layers(v * 0.5, f, view="front", width=320, height=240).coverage_mask
    big = rendering.render_mesh_layers(v, f, view="front", width=320, height=240).coverage_mask
    ratio = np.sqrt(small.sum() / big.sum())
    assert abs(ratio - 0.5) < 0.05


@render
def test_left30_right30_are_mirror_images_in_silhouette(renderer):
    v, f = _face_like()
    nose = np.argmax(v[:, 2])
    v = v.copy()
    v[nose, 2] += 30.0  # a nose: makes the yaw visible in the silhouette
    left = rendering.render_mesh_layers(v, f, view="left30", width=320, height=240).coverage_mask
    right = rendering.render_mesh_layers(v, f, view="right30", width=320, height=240).coverage_mask

    def iou(a, b):
        return (a & b).sum() / (a | b).sum()

    # the mirror point of pixel column c in a 320-wide image (centre 159.5) is 319 - c
    assert iou(left, right[:, ::-1]) > 0.97
    assert iou(left, right) < iou(left, right[:, ::-1]) - 0.02


@render
def test_left30_shows_subjects_left(renderer):
    # a marker on the subject's left (+x) cheek moves toward the image centre in left30
    v, f = _face_like()
    cam_front = rendering.view_camera("front", (v.min(0) + v.max(0)) / 2, 640, 480)
    cam_left = rendering.view_camera("left30", (v.min(0) + v.max(0)) / 2, 640, 480)
    p = np.array([[60.0, 0.0, 30.0]])
    assert cam_front.project(p)[0, 0] > 320  # subject's left is on the image's right
    assert abs(cam_left.project(p)[0, 0] - 320) < abs(cam_front.project(p)[0, 0] - 320)


@render
def test_camera_frame_matches_template_frame(renderer):
    v, f = _face_like()
    a = rendering.render_mesh(v, f, view="front", width=160, height=120)
    b = rendering.render_mesh(v * [1, -1, -1], f, view="front", frame="camera", width=160, height=120)
    assert np.mean(np.abs(a.astype(int) - b.astype(int))) < 1.0


@render
def test_texture_is_upright_and_not_mirrored(renderer):
    # texture: top half red, bottom-left blue, bottom-right green; uv v down like image rows
    tex = np.zeros((64, 64, 3), np.uint8)
    tex[:32] = (255, 0, 0)
    tex[32:, :32] = (0, 0, 255)
    tex[32:, 32:] = (0, 255, 0)
    v, f = _quad(-60, 60, -60, 60, 0.0)  # template frame: y up
    uv = np.array([[0.0, 1], [1, 1], [1, 0], [0, 0]])  # (-x,-y) = bottom-left -> image bottom row
    img = rendering.render_mesh(v, f, uvs=uv, texture=tex, view="front")
    top, bl, br = img[150, 320], img[330, 260], img[330, 380]
    assert top[0] > 150 and top[1] < 40 and top[2] < 40, top
    assert bl[2] > 150 and bl[0] < 40, bl
    assert br[1] > 150 and br[0] < 40, br


@render
def test_render_points_views(renderer):
    v, _ = _face_like()
    img = rendering.render_points(v, view="profile", width=200, height=150)
    assert img.shape == (150, 200, 3)
    assert (img.sum(axis=2) < 600).sum() > 50
    with pytest.raises(ValueError, match="point_size_px"):
        rendering.render_points(v, point_size_px=0)


@render
def test_render_mesh_with_points_and_background(renderer):
    v, f = _face_like()
    img = rendering.render_mesh(v, f, point_cloud=v[::10] + [0, 0, 2], point_colors=np.zeros((len(v[::10]), 3), np.uint8),
                                background=(0.0, 0.0, 0.0), width=160, height=120)
    assert img[0, 0].tolist() == [0, 0, 0]


def test_render_mesh_rejects_bad_input():
    v, f = _quad(-1, 1, -1, 1, 0)
    with pytest.raises(ValueError, match="view must be one of"):
        rendering.render_mesh(v, f, view="top")
    with pytest.raises(ValueError, match="frame must be one of"):
        rendering.render_mesh(v, f, frame="world")
    with pytest.raises(ValueError, match=r"faces must index vertices in \[0, 3\]; got range \[0, 7\]"):
        rendering.render_mesh(v, [[0, 1, 7]])
    with pytest.raises(ValueError, match=r"vertices must have shape \(n, 3\); got \(4, 2\)"):
        rendering.render_mesh(v[:, :2], f)
    with pytest.raises(ValueError, match="uvs and texture"):
        rendering.render_mesh(v, f, uvs=np.zeros((4, 2)))
    with pytest.raises(ValueError, match="texture must be"):
        rendering.render_mesh(v, f, uvs=np.zeros((4, 2)), texture=np.zeros((4, 4), np.uint8))
    with pytest.raises(ValueError, match="vertex_colors as floats"):
        rendering.render_mesh(v, f, vertex_colors=np.full((4, 3), 2.0))
    with pytest.raises(ValueError, match="width, height"):
        rendering.render_mesh(v, f, width=0, height=10)


# ------------------------------------------------------------------ renderer lifecycle


def test_probe_failure_names_the_debian_packages(monkeypatch):
    monkeypatch.setattr(rendering, "_PROBE_CODE", "import sys; sys.stderr.write('libusb missing'); sys.exit(3)")
    ok, msg = rendering._run_probe(timeout_s=60)
    assert not ok
    assert "libvulkan1 mesa-vulkan-drivers libusb-1.0-0 libegl1 libgl1" in msg
    assert "apt-get install" in msg and "exit code 3" in msg and "libusb missing" in msg


def test_probe_timeout_is_reported(monkeypatch):
    monkeypatch.setattr(rendering, "_PROBE_CODE", "import time; time.sleep(30)")
    ok, msg = rendering._run_probe(timeout_s=0.5)
    assert not ok and "timed out after" in msg


@render
def test_renderer_process_is_reused_and_resized(renderer):
    v, f = _quad(-40, 40, -30, 30, 0.0)
    rendering.render_mesh(v, f, width=160, height=120)
    pid = rendering._worker.proc.pid
    img = rendering.render_mesh(v, f, width=96, height=64)
    assert img.shape == (64, 96, 3)
    assert rendering._worker.proc.pid == pid  # one process; it resizes its renderer
    assert isinstance(rendering.warm_up(96, 64), float)


@render
def test_stalled_render_is_retried_in_a_fresh_process(renderer, monkeypatch):
    v, f = _quad(-40, 40, -30, 30, 0.0)
    before = rendering.render_mesh(v, f, vertex_colors=[0.2, 0.6, 0.9], width=96, height=64)
    pid = rendering._worker.proc.pid
    restarts = rendering.render_stats()["restarts"]
    real_run = rendering._Worker.run
    calls = []

    def stall_once(self, job, timeout_s):
        calls.append(self.proc.pid)
        if len(calls) == 1:  # the worker sleeps past the timeout, as a stalled render does
            return real_run(self, {"sleep_s": 5.0}, 0.5)
        return real_run(self, job, timeout_s)

    monkeypatch.setattr(rendering._Worker, "run", stall_once)
    after = rendering.render_mesh(v, f, vertex_colors=[0.2, 0.6, 0.9], width=96, height=64)
    assert rendering.render_stats()["restarts"] == restarts + 1
    assert calls[0] == pid and calls[1] != pid  # the stalled process was replaced
    np.testing.assert_array_equal(after, before)  # and the retry drew the same image


def test_render_gives_up_after_repeated_stalls(monkeypatch):
    monkeypatch.setattr(rendering, "check_renderer", lambda *a, **k: None)
    monkeypatch.setattr(rendering, "_worker", None)
    monkeypatch.setattr(rendering, "RENDER_RETRIES", 1)

    class Stuck:
        n_done = 1
        failure = "gave no image within 8 s"

        def run(self, job, timeout_s):
            return None

        def close(self, kill=False):
            pass

    monkeypatch.setattr(rendering, "_Worker", Stuck)
    v, f = _quad(-40, 40, -30, 30, 0.0)
    with pytest.raises(RuntimeError, match="failed 2 times in a row.*no image within 8 s"):
        rendering.render_mesh(v, f, width=96, height=64)


def test_view_camera_projects_centre_to_image_centre():
    cam = rendering.view_camera("profile", [10.0, 20.0, 30.0], 641, 481)
    np.testing.assert_allclose(cam.project([[10.0, 20.0, 30.0]]), [[320.0, 240.0]], atol=1e-9)
    # profile looks along -x: a point further along +x is nearer, not sideways
    np.testing.assert_allclose(cam.project([[50.0, 20.0, 30.0]]), [[320.0, 240.0]], atol=1e-9)
    up = cam.project([[10.0, 40.0, 30.0]])
    assert up[0, 1] < 240  # y up -> smaller row


# ------------------------------------------------------------------ compositing


def test_overlay_on_image_blends_inside_mask_only():
    photo = np.full((4, 5, 3), 100, np.uint8)
    ren = np.full((4, 5, 3), 200, np.uint8)
    mask = np.zeros((4, 5), bool)
    mask[1:3, 2:4] = True
    out = rendering.overlay_on_image(photo, ren, mask, alpha=0.25)
    assert out[1, 2].tolist() == [125, 125, 125]
    assert out[0, 0].tolist() == [100, 100, 100]
    soft = rendering.overlay_on_image(photo, ren, np.full((4, 5), 0.5), alpha=1.0)
    assert soft[0, 0].tolist() == [150, 150, 150]
    with pytest.raises(ValueError, match=r"mask_or_alpha must have shape \(4, 5\); got \(5, 4\)"):
        rendering.overlay_on_image(photo, ren, mask.T)
    with pytest.raises(ValueError, match="alpha must be in"):
        rendering.overlay_on_image(photo, ren, mask, alpha=1.5)


def test_image_grid_layout_and_labels():
    imgs = [np.full((30, 40, 3), 10 * i, np.uint8) for i in range(5)]
    g = rendering.image_grid(imgs, cols=3, labels=[f"view {i}" for i in range(5)], pad_px=2)
    assert g.dtype == np.uint8 and g.ndim == 3
    assert g.shape[1] == 3 * 40 + 4 * 2
    assert g.shape[0] > 2 * 30 + 3 * 2  # label strips add height
    # labels drew dark text into the white strips
    assert (g[:, :, 0] < 100).sum() > 20 * 5
    with pytest.raises(ValueError, match="labels must have one entry per image"):
        rendering.image_grid(imgs, cols=2, labels=["a"])
    with pytest.raises(ValueError, match="cols must be"):
        rendering.image_grid(imgs, cols=0)

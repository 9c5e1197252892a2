"""The sender (workbench.affect.tracking): conventions, the fit, the filter, the mapping, a rendered
round trip through MediaPipe, and the dev videos when ../shared is there."""
from __future__ import annotations

import json
import logging

import numpy as np
import pytest

from workbench.acquire.landmarks_auto import face_oval
from workbench.affect import emotion_mapping as em
from workbench.affect import tracking as tk
from workbench.affect import video_tracking as vt
from workbench.conversions import rodrigues, rotation_angle_deg, rotation_vector
from workbench.affect.library import read_fitted_face
from workbench import telepresence as tp

pytest.importorskip("mediapipe")


def _rot(axis, deg):
    from scipy.spatial.transform import Rotation

    return Rotation.from_rotvec(np.radians(deg) * np.asarray(axis, float) / np.linalg.norm(axis)).as_matrix()


def test_emotion_order_is_the_stream_order():
    assert tk.EMOTIONS == tp.EMOTIONS


def test_stream_pose_matches_codec_pose_matrix():
    cam_R = _rot([1, 0.2, 0.1], 175.0)                       # a camera_from_template rotation (y, z flipped)
    for pose in ([10.0, -5.0, 3.0], [-28.0, 14.0, -7.0], [0.0, 0.0, 0.0]):
        R = tk.camera_rotation(pose, cam_R)
        np.testing.assert_allclose(cam_R.T @ R @ cam_R, tp.pose_matrix(*pose), atol=1e-12)
        np.testing.assert_allclose(tk.stream_pose_deg(R, cam_R), pose, atol=1e-9)


@pytest.mark.parametrize("kw, match", [
    (dict(pose_passes=0), r"pose_passes must be an integer in \[1, 10\]; got 0"),
    (dict(pose_iterations=0), r"pose_iterations must be an integer in \[1, 50\]; got 0"),
    (dict(pose_passes=1.5), r"pose_passes must be an integer"),
    (dict(iterations=0), r"iterations must be an integer in \[1, 50\]"),
    (dict(pose_calibration_deg=60.0), r"pose_calibration_deg must lie in \[2, 40\]"),
    (dict(basis="blend"), r"basis"),
    (dict(dead_zone=0.3), r"dead_zone must lie in \[0, 0.3\)"),
    (dict(dead_zone=-0.1), r"dead_zone must lie in"),
    (dict(neutral_frames=-1), r"neutral_frames must be an integer in \[0, 300\]"),
    (dict(neutral_frames=2.5), r"neutral_frames must be an integer"),
    (dict(pose_response_ridge=0.0), r"pose_response_ridge must be a positive number or None"),
    (dict(pose_response_ridge=float("nan")), r"pose_response_ridge must be a positive number or None"),
])
def test_tracker_config_rejects_bad_settings(kw, match):
    with pytest.raises(ValueError, match=match):
        tk.TrackerConfig(**kw)


def test_pose_response_learns_the_turn_response_of_neutral_frames_and_takes_it_off():
    rng = np.random.default_rng(5)
    N_true = rng.normal(0, 0.5, (6, 3))               # intensity per rad of each rotation component
    pr = tk.PoseResponse(6, ridge=0.01)
    rv = rng.uniform(-0.4, 0.4, (40, 3))
    a = rv @ N_true.T + rng.normal(0, 0.005, (40, 6))
    for i in range(tk.PoseResponse.MIN_FRAMES - 1):
        pr.add_neutral(a[i], rv[i])
    np.testing.assert_array_equal(pr.corrected(a[0], rv[0]), a[0])      # too few frames: untouched
    for i in range(tk.PoseResponse.MIN_FRAMES - 1, 40):
        pr.add_neutral(a[i], rv[i])
    assert np.abs(pr.N - N_true).max() < 0.05
    expr = np.array([0.0, 0.6, 0.0, 0.0, 0.3, 0.0])   # an expression at a turn keeps its own part
    turn = np.array([0.1, -0.3, 0.05])
    np.testing.assert_allclose(pr.corrected(expr + N_true @ turn, turn), expr, atol=0.02)


def test_dead_zone_zeroes_the_floor_and_keeps_what_dominates():
    w = np.linspace(0.0, 1.0, 1001)
    out = tk.dead_zone(w, 0.15)
    assert np.all(out[w <= 0.15] == 0.0)
    np.testing.assert_array_equal(out[w >= tk.DOMINANT_WEIGHT], w[w >= tk.DOMINANT_WEIGHT])
    assert np.all(np.diff(out) >= 0)                              # non-decreasing...
    assert np.abs(np.diff(out)).max() < 3 * (w[1] - w[0])        # ...and continuous (slope 2 on the ramp)
    assert tk.dead_zone([0.225], 0.15)[0] == pytest.approx(0.15)
    # the dominant emotion and whether one dominates are unchanged
    rng = np.random.default_rng(3)
    W = rng.uniform(0, 0.6, (500, 6))
    D = tk.dead_zone(W, 0.15)
    top, dtop = W.max(1) >= tk.DOMINANT_WEIGHT, D.max(1) >= tk.DOMINANT_WEIGHT
    np.testing.assert_array_equal(top, dtop)
    np.testing.assert_array_equal(W.argmax(1)[top], D.argmax(1)[top])
    np.testing.assert_array_equal(tk.dead_zone(W, 0.0), W)


def test_rodrigues_and_geodesic():
    R = rodrigues(np.radians([3.0, 0, 4.0]))
    assert rotation_angle_deg(R, np.eye(3)) == pytest.approx(5.0, abs=1e-9)
    np.testing.assert_allclose(rotation_vector(R), np.radians([3.0, 0, 4.0]), atol=1e-12)


def test_one_euro_holds_a_constant_and_follows_a_step():
    f = tk.OneEuro(1.5, 0.5, 1.0)
    out = [f(np.array([0.3]), i / 15) for i in range(10)]
    np.testing.assert_allclose(np.concatenate(out), 0.3)
    out = [f(np.array([1.3]), (10 + i) / 15)[0] for i in range(15)]
    assert out[0] > 0.3 + 0.3            # a fast change passes at once (the cutoff rises with speed)...
    assert out[-1] == pytest.approx(1.3, abs=0.02)   # ...and settles within a second
    assert all(b >= a - 1e-12 for a, b in zip(out, out[1:]))


def test_no_face_stretches():
    from workbench.affect.video_tracking import no_face_stretches

    found = [True] * 5 + [False] * 20 + [True] * 3 + [False] * 4 + [True]
    assert no_face_stretches(found, 15.0) == [(5, 24)]
    assert no_face_stretches(found, 15.0, min_s=0.2) == [(5, 24), (28, 31)]
    assert no_face_stretches([False] * 16, 15.0) == [(0, 15)]


def test_learn_mapping_recovers_the_prototypes():
    rng = np.random.default_rng(1)
    W = rng.uniform(0, 1, (300, 6)) * (rng.uniform(0, 1, (300, 6)) > 0.6)
    Q = rng.normal(0, 0.5, (5, 6))                              # signed: an AU may act in reverse
    A = W @ Q.T + rng.normal(0, 0.01, (300, 5))
    np.testing.assert_allclose(em.learn_mapping(A, W), Q, atol=0.01)
    W1 = W.copy()
    W1[:, 2] = W1[:, 1]                                          # fear never apart from sad
    with pytest.raises(ValueError, match="every emotion"):
        em.learn_mapping(A, W1)


def test_mapping_compares_displacements_not_intensities():
    """Two fields that move the face alike: a prototype written in one is found in the other, and
    the weights stay in [0, 1]."""
    rng = np.random.default_rng(2)
    A = rng.normal(0, 1, (8, 50, 3))
    A[1] = A[0]                                                  # AU 1 moves the face as AU 0 does
    L = em.displacement_metric(A)
    Q = np.zeros((8, 6))
    Q[0, 0] = 1.0                                                # happy: AU 0
    Q[2:, 1:] = rng.normal(0, 1, (6, 5))                         # the others: signed mixes of AUs 2-7
    m = em.Mapping(Q, "test")
    a = np.zeros(8)
    a[1] = 0.8                                                   # happy's displacement, at 0.8, in the other AU
    np.testing.assert_allclose(m.weights(a, None, L), [0.8, 0, 0, 0, 0, 0], atol=1e-6)
    a = 0.5 * Q[:, 3] + 0.25 * Q[:, 5]
    np.testing.assert_allclose(m.weights(a, None, L), [0, 0, 0, 0.5, 0, 0.25], atol=1e-6)
    a = np.zeros(8)
    a[0] = 3.0
    w = m.weights(a, None, L)
    assert w[0] == pytest.approx(1.0) and (w >= 0).all() and (w <= 1).all()
    G = np.einsum("kmi,lmi->kl", A, A)
    np.testing.assert_allclose(L.T @ L, G, rtol=1e-6, atol=1e-6)


# ----------------------------------------------------------------------------- the fit, synthetic landmarks


@pytest.fixture(scope="module")
def template_person(template):
    """The template itself as the person, 620 mm in front of a 1000 px camera."""
    from workbench.affect.library import load_library
    from workbench.geometry import Similarity

    sim = Similarity(np.diag([1.0, -1.0, -1.0]), np.array([0.0, 0.0, 620.0]), 1.0)
    face = sim.apply(np.asarray(template.vertices_mm, float))
    return tk.person_model(template, load_library("full"), face, sim, "au")


K = np.array([[1000.0, 0, 320], [0, 1000.0, 240], [0, 0, 1]])


def _landmarks(person, a, R, T, noise_px=0.0, seed=0):
    c = person.centre_mm
    X = (person.landmarks_mm + np.tensordot(a, person.basis_mm, 1) - c) @ R.T + c + T
    x = X @ K.T
    px = x[:, :2] / x[:, 2:]
    return px + np.random.default_rng(seed).normal(0, noise_px, px.shape)


def test_fit_recovers_pose_and_intensities_from_noisy_landmarks(template_person):
    p = template_person
    names = list(p.basis_names)
    a = np.zeros(len(names))
    a[names.index("AU12")], a[names.index("AU26")] = 0.8, 0.6
    R, T = _rot([0.2, 1, 0.1], 15.0), np.array([4.0, -3.0, 10.0])
    lm = _landmarks(p, a, R, T, noise_px=0.5)
    use = np.setdiff1d(np.arange(468), face_oval())
    # non-negative intensities, and signed ones (the default: an AU may act in reverse, so opposing
    # AUs share a little of the motion)
    for cfg, tol in ((tk.TrackerConfig(iterations=15, min_intensity=0.0), 0.15), (tk.TrackerConfig(iterations=15), 0.2)):
        st = tk.pnp_state(p, lm, K, use, len(a))
        st = tk.fit_frame(p, lm, K, st, use, cfg)
        assert rotation_angle_deg(st.R, R) < 0.5
        assert np.abs(st.a - a).max() < tol, dict(zip(names, st.a.round(2)))
        assert st.residual_px < 0.8
    # the prototype mapping names happy for the library's happy recipe (AU6 + AU12 + ...)
    from workbench.affect.library import load_library

    a2 = np.zeros(len(names))
    for code, x in load_library("full").emotions["happy"].items():
        a2[names.index(code)] = x
    w = tk.Mapping(None, "prototypes").weights(a2, p.prototypes, tk.person_metric(p))
    assert tk.EMOTIONS[int(np.argmax(w))] == "happy" and w.max() == pytest.approx(1.0, abs=1e-6)


@pytest.mark.parametrize("singular", [False, True])
def test_bounded_step_from_normal_equations_is_bvls_on_the_jacobian(singular):
    from scipy.optimize import lsq_linear

    rng = np.random.default_rng(3)
    for trial in range(20):
        J, b = rng.normal(size=(80, 9)), rng.normal(size=80) * 3
        if singular:
            J[:, 8] = J[:, 7]                   # two fields that coincide, ridge 0
        lo = np.r_[np.full(3, -np.inf), -rng.uniform(0, 0.3, 6)]
        hi = np.r_[np.full(3, np.inf), rng.uniform(0, 0.3, 6)]
        x = tk._bounded_ls(J.T @ J, J.T @ b, lo, hi)
        ref = lsq_linear(J, b, bounds=(lo, hi), method="bvls").x
        assert np.all(x >= lo - 1e-12) and np.all(x <= hi + 1e-12)
        cost = lambda v: float(np.sum((J @ v - b) ** 2))
        assert cost(x) == pytest.approx(cost(ref), rel=1e-9, abs=1e-9)
        if not singular:                        # unique minimiser
            np.testing.assert_allclose(x, ref, atol=1e-8)


def test_fit_bounds_hold(template_person):
    p = template_person
    lm = _landmarks(p, np.zeros(len(p.basis_names)), np.eye(3), np.zeros(3))
    lm[61] += [0, 40]                        # a wild outlier on a mouth corner
    use = np.setdiff1d(np.arange(468), face_oval())
    cfg = tk.TrackerConfig(iterations=8)
    st = tk.fit_frame(p, lm, K, tk.pnp_state(p, lm, K, use, len(p.basis_names)), use, cfg)
    assert (st.a >= cfg.min_intensity).all() and (st.a <= cfg.max_intensity).all()
    assert np.abs(st.a).max() < 0.3           # Huber: one outlier does not make an expression
    assert rotation_angle_deg(st.R, np.eye(3)) < 0.5


def _speckle(seed=0):
    """(480, 640, 3) uint8: a blurred noise image, corners everywhere for goodFeaturesToTrack."""
    import cv2

    g = np.random.default_rng(seed).integers(0, 256, (480, 640)).astype(np.uint8)
    g = cv2.GaussianBlur(g, (0, 0), 1.5)
    return np.repeat(g[:, :, None], 3, axis=2)


@pytest.mark.parametrize("region", ["face", "rigid"])
def test_texture_points_are_material_points_of_the_deformed_face(template_person, region):
    p = template_person
    names = list(p.basis_names)
    a = np.zeros(len(names))
    a[names.index("AU12")], a[names.index("AU26")] = 0.8, 0.6
    state = tk.FitState(_rot([0.1, 1, 0], 12.0), np.array([3.0, -2.0, 15.0]), a)
    pts = tk.TexturePoints(p, K, np.zeros(5), min_points=40, region=region, max_points=150)
    img = _speckle()
    pts.refresh(img, state)
    assert len(pts.px) >= 40
    # each point, at the state's expression and pose, projects where it was seen
    mm, A = pts.points()
    c = p.centre_mm
    X = (mm + np.tensordot(a, A, 1) - c) @ state.R.T + c + state.T
    x = X @ K.T
    np.testing.assert_allclose(x[:, :2] / x[:, 2:], pts.px, atol=0.02)
    move = np.linalg.norm(A, axis=2).max(0)
    if region == "rigid":
        assert move.max() < 0.3
    else:
        assert move.max() > 2.0          # some lie where the smile and the open jaw move the skin
    # the same image again: LK keeps every point where it was, with its fields
    mm2, px2, A2 = pts.track(img)
    np.testing.assert_allclose(px2, pts.px, atol=0.05)
    assert A2.shape == (len(names), len(px2), 3)


def _with_reference(person, gray, K_ref=None, dist=None):
    import dataclasses

    return dataclasses.replace(person, reference=tk.ReferenceView(gray, K if K_ref is None else K_ref,
                                                                  np.zeros(5) if dist is None else dist, "test"))


def test_anchors_are_points_of_the_neutral_face_found_again_where_the_frame_moved_them(template_person):
    """Each anchor is where its reference corner's ray meets the neutral face (so at R = I it projects
    onto that corner), only on the rigid part; in a frame whose texture moved by a whole number of
    pixels, LK started where the fit puts them finds them moved by exactly that."""
    p = template_person
    ref = _speckle(1)[:, :, 0]
    anc = tk.AnchorPoints(_with_reference(p, ref), K, np.zeros(5), (640, 480), rigid_mm=2.0, max_points=200)
    assert anc.points_total >= 40
    c = p.centre_mm
    x = p.neutral_mm @ K.T                                   # R = I, T = 0: the reference's pose
    mm_px = anc.mm @ K.T
    np.testing.assert_allclose(mm_px[:, :2] / mm_px[:, 2:], anc.px_ref, atol=0.02)
    assert np.linalg.norm(anc.basis, axis=2).max() < 2.0     # rigid: no field moves them 2 mm
    assert np.isfinite(x).all() and np.allclose(c, p.neutral_mm.mean(0))
    still = tk.FitState(np.eye(3), np.zeros(3), np.zeros(len(p.basis_names)))
    shifted = np.roll(ref, (-3, 4), axis=(0, 1))             # texture 4 px right, 3 px up
    mm, px, A = anc.track(np.repeat(shifted[:, :, None], 3, axis=2), still)
    assert len(mm) >= 0.9 * anc.points_total
    d = px - (mm @ K.T)[:, :2] / (mm @ K.T)[:, 2:]
    assert np.median(np.abs(d - [4.0, -3.0])) < 0.05 and np.percentile(np.abs(d - [4.0, -3.0]), 95) < 0.3, d
    # where the fit puts them far from any texture that matches (beyond the gate), they are dropped
    away = tk.FitState(np.eye(3), np.array([40.0, 0.0, 0.0]), np.zeros(len(p.basis_names)))
    assert anc.track(np.repeat(ref[:, :, None], 3, axis=2), away) is None


def test_anchor_reference_is_resampled_into_another_video_camera(template_person):
    """A video camera with other intrinsics and distortion at the same place sees a reference
    point's texture where that camera projects the point's ray."""
    import cv2

    from workbench.conversions import project_px

    ref = np.zeros((480, 640), np.uint8)
    K_ref = K
    rays = np.array([[-0.12, -0.08, 1.0], [0.1, 0.05, 1.0], [0.0, 0.0, 1.0], [0.2, -0.15, 1.0]])
    for u, v in project_px(rays, K_ref, None):
        cv2.circle(ref, (int(round(u * 16)), int(round(v * 16))), 5 * 16, 255, -1, cv2.LINE_AA, 4)
    K_v = np.array([[1250.0, 0, 402], [0, 1250.0, 298], [0, 0, 1]])
    dist_v = np.array([-0.12, 0.05, 0.001, -0.0005, 0.0])
    g = tk.AnchorPoints._in_camera(tk.ReferenceView(ref, K_ref, np.zeros(5), "test"), K_v, dist_v, (800, 600))
    assert g.shape == (600, 800)
    want = project_px(rays, K_v, dist_v)
    ref_dots = project_px(rays, K_ref, None)
    for (u, v), (u0, v0) in zip(want, ref_dots):
        win = g[int(v) - 12:int(v) + 13, int(u) - 12:int(u) + 13].astype(float)
        yy, xx = np.mgrid[int(v) - 12:int(v) + 13, int(u) - 12:int(u) + 13]
        cen = np.array([(xx * win).sum(), (yy * win).sum()]) / win.sum()
        assert np.linalg.norm(cen - [u, v]) < 0.3, (cen, (u, v))
        assert ref[int(round(v0)), int(round(u0))] == 255
    same = tk.AnchorPoints._in_camera(tk.ReferenceView(ref, K_ref, np.zeros(5), "test"), K_ref, np.zeros(5), (640, 480))
    np.testing.assert_array_equal(same, ref)


def test_config_rejects_a_bad_feature_region():
    with pytest.raises(ValueError, match="feature_region"):
        tk.TrackerConfig(feature_region="cheeks")
    with pytest.raises(ValueError, match="min_features and max_features"):
        tk.TrackerConfig(min_features=200, max_features=100)


def test_stale_mapping_is_ignored_with_a_warning(template_person, tmp_path, caplog):
    path = tmp_path / "m.json"
    path.write_text(json.dumps({"basis": "au", "basis_names": list(template_person.basis_names),
                                "fingerprint": "0000", "prototypes": {e: [0.0] * 14 for e in tk.EMOTIONS}}))
    with caplog.at_level(logging.WARNING, logger="workbench"):
        m = em.load_mapping(template_person, path)
    assert m.prototypes is None and "another basis" in m.source
    assert "re-learn" in caplog.text


def test_shipped_mapping_matches_the_current_library(template_person):
    m = em.load_mapping(template_person, em.MAPPING_FILE)
    assert m.prototypes is not None, ("workbench/affect/track_mapping.json was learned on another emotion basis: "
                                  "python pipelines/learn_track_mapping.py")


# ----------------------------------------------------------------------------- rendered round trip


@pytest.fixture(scope="module")
def sample_recon(repo_root, tmp_path_factory):
    """(reconstruct folder, capture folder) of the bundled sample."""
    from workbench.cli import reconstruct

    out = tmp_path_factory.mktemp("track_recon") / "rec"
    assert reconstruct.main([str(repo_root / "samples" / "sample_capture"), "--out", str(out), "--no-report"]) == 0
    return out, repo_root / "samples" / "sample_capture" / "capture"


def render_clip(recon, script):
    """Frames (BGR) of the reconstruction's textured face in its left camera at (weights, pose_deg)
    per frame, with the truth (weights, R_camera)."""
    from workbench import io
    from workbench.affect.library import load_library
    from workbench.render import rendering

    rdir, cap = recon
    rec = read_fitted_face(rdir)
    person = tk.person_model(rec.template, load_library("full"), rec.vertices_cam_mm, rec.sim, "emotion")
    cal = io.read_calibration(cap / "calib.json")
    tex = io.read_image_rgb(rdir / "face_texture.png")
    c = person.centre_mm
    frames, truth = [], []
    for w, pose in script:
        R = tk.camera_rotation(pose, person.cam_R)
        X = (person.neutral_mm + np.tensordot(np.asarray(w, float), person.basis_mm, 1) - c) @ R.T + c
        img = rendering.render_mesh(X, rec.template.faces, uvs=rec.template.uvs, texture=tex, view="camera",
                                    frame="camera", camera={"K": cal.K_left, "width": cal.image_size_px[0],
                                                            "height": cal.image_size_px[1],
                                                            "cam_from_world": np.eye(4)})
        frames.append(np.ascontiguousarray(img[:, :, ::-1]))
        truth.append((np.asarray(w, float), R))
    return frames, truth


def test_rendered_clip_round_trip(sample_recon):
    e = {n: i for i, n in enumerate(tk.EMOTIONS)}

    def w(**kw):
        v = np.zeros(6)
        for k, x in kw.items():
            v[e[k]] = x
        return v

    script = ([(w(), [0, 0, 0])] * 3 + [(w(happy=0.5), [4, 0, 0])] + [(w(happy=1.0), [8, 0, 0])] * 2
              + [(w(), [0, 0, 0])] + [(w(surprise=0.5), [-3, 3, 1])] + [(w(surprise=1.0), [-6, 5, 2])] * 2)
    frames, truth = render_clip(sample_recon, script)
    rec = read_fitted_face(sample_recon[0])
    # the rendered expressions are in this basis; the clip starts with 3 neutral frames
    cfg = tk.TrackerConfig(min_cutoff_hz=None, basis="emotion", neutral_frames=3)
    person = vt.build_person(rec, cfg, capture_dir=sample_recon[1])
    assert person.calibration.startswith("capture left image")
    cam = vt.default_camera(rec, sample_recon[1])
    with tk.Tracker(person, cam.K, cam.dist_coeffs, tk.Mapping(None, "prototypes"), cfg, cam.image_size_px) as tr:
        out = [tr.step(f, i / 15) for i, f in enumerate(frames)]
    assert all(f.found for f in out)
    assert all(f.weights.min() >= 0 and f.weights.sum() <= 1 + 1e-9 for f in out)     # a blend with neutral
    assert person.reference is not None and min(f.anchors for f in out) >= 10, [f.anchors for f in out]
    err = [rotation_angle_deg(f.R_camera, R) for f, (_, R) in zip(out, truth)]
    # MediaPipe on renders: ~1.5 deg at rest, up to ~3 deg on the first smiling frames turned 8 deg
    # (measured: median 1.69, max 2.81 deg with the anchors, 19-37 of them per frame; 1.88 / 3.26 without)
    assert max(err) < 3.5 and np.median(err) < 2.1, np.round(err, 2)
    for f, (wt, R) in zip(out, truth):
        if wt.max() >= 0.6:
            assert int(np.argmax(f.weights)) == int(np.argmax(wt)) and f.weights.max() >= 0.3, (f.index, f.weights)
        elif wt.max() == 0:
            assert f.weights.max() < 0.3, (f.index, f.weights)
    # the last frames are the same pose: the stream pose follows it
    np.testing.assert_allclose(out[-1].pose_deg, [-6, 5, 2], atol=3.0)


def test_turn_calibration_follows_the_landmarks_as_the_head_turns(sample_recon):
    """The landmark model calibrated for turns (renders at +-20 deg) gives the turn of neutral
    renders turned in between better than the model of the reconstruction's pose alone. Turns are
    measured from the estimate of an unturned render: renders and the capture image differ by a
    constant (the detector sees a face without hair or neck), which the turn calibration leaves alone."""
    from workbench.acquire.landmarks_auto import LandmarkDetector
    from workbench.affect.tracking import FitState, fit_frame
    from workbench.conversions import undistort_px

    poses = [[0, 0, 0], [15, 0, 0], [-12, 0, 0], [0, 10, 0], [0, -10, 0], [10, 8, 3], [20, 0, 0], [0, 15, 0]]
    frames, truth = render_clip(sample_recon, [(np.zeros(6), p) for p in poses])
    rec = read_fitted_face(sample_recon[0])
    cfg = tk.TrackerConfig(min_cutoff_hz=None, basis="emotion")
    person = vt.build_person(rec, cfg, capture_dir=sample_recon[1])
    assert person.pose_gradient_mm is not None and "turns: renders" in person.calibration_text
    assert np.isfinite(person.pose_gradient_mm).all()
    np.testing.assert_array_equal(person.landmarks_at(np.eye(3)), person.landmarks_mm)
    cam = vt.default_camera(rec, sample_recon[1])
    use = np.setdiff1d(np.arange(468), face_oval())
    det = LandmarkDetector(static=True)
    est = {False: [], True: []}
    try:
        for img in frames:
            lm = undistort_px(det(img), cam.K, cam.dist_coeffs)
            for turned in (False, True):
                st = FitState(np.eye(3), np.zeros(3), np.zeros(len(person.basis_names)))
                for _ in range(3):                   # the turned model follows the rotation it starts from
                    st = fit_frame(person, lm, cam.K, st, use, cfg, False, turned=turned)
                est[turned].append(st.R)
    finally:
        det.close()
    err = {k: np.array([rotation_angle_deg(R @ v[0].T, Rt) for R, (_, Rt) in zip(v[1:], truth[1:])])
           for k, v in est.items()}
    plain, turned = err[False], err[True]
    # measured: mean 2.09 -> 1.72 deg (the gradient negated: 2.55, doubled: 2.36)
    assert turned.mean() < 0.95 * plain.mean() and turned.max() < 3.0, (plain.round(2), turned.round(2))


def test_neutral_view_stands_in_for_a_capture_that_moved(sample_recon, tmp_path, caplog):
    """A reconstruction whose capture folder cannot be found calibrates on its own neutral_view.png,
    exactly as on the capture (the same image); without either, the first video frame does, with a
    warning that names the missing capture; a view that does not match its camera is an error."""
    import json
    import shutil

    from workbench import io

    rdir, cap = sample_recon
    moved = tmp_path / "moved"
    shutil.copytree(rdir, moved)
    params = json.loads((moved / "params.json").read_text())
    params["capture_dir"] = "gone/capture"
    (moved / "params.json").write_text(json.dumps(params))
    cfg = tk.TrackerConfig(basis="emotion", pose_calibration_deg=None)
    rec = read_fitted_face(moved)
    on_capture = vt.build_person(rec, cfg, capture_dir=cap)
    on_view = vt.build_person(rec, cfg)
    assert on_view.calibration.startswith("the reconstruction's neutral_view.png")
    np.testing.assert_allclose(on_view.landmarks_mm, on_capture.landmarks_mm, atol=1e-9)
    cam, cam_cap = vt.default_camera(rec), vt.default_camera(rec, cap)       # the video camera by default
    np.testing.assert_allclose(cam.K, cam_cap.K)
    np.testing.assert_allclose(cam.dist_coeffs, cam_cap.dist_coeffs)
    assert cam.image_size_px == cam_cap.image_size_px
    assert np.abs(on_view.landmarks_mm - on_view.neutral_mm).max() > 0.5      # calibrated, not the bare surface
    (moved / "neutral_view.png").unlink()
    with caplog.at_level("WARNING", logger="workbench"):
        bare = vt.build_person(read_fitted_face(moved), cfg)
    assert bare.calibration == "none" and "gone/capture" in caplog.text and "--capture" in caplog.text
    with pytest.raises(io.CaptureError, match="--calib CALIB_JSON"):
        vt.default_camera(read_fitted_face(moved))
    io.write_image_rgb(moved / "neutral_view.png", np.zeros((40, 60, 3), np.uint8))
    with pytest.raises(io.CaptureError, match="neutral_view.png.*60x40.*reconstruct the capture again"):
        vt.build_person(read_fitted_face(moved), cfg)


def test_no_face_frames_hold_the_last_values(sample_recon):
    frames, _ = render_clip(sample_recon, [(np.zeros(6), [5, 0, 0])] * 2)
    rec = read_fitted_face(sample_recon[0])
    person = vt.build_person(rec, capture_dir=sample_recon[1])
    cam = vt.default_camera(rec, sample_recon[1])
    blank = np.full_like(frames[0], 128)
    with tk.Tracker(person, cam.K, cam.dist_coeffs, None, None, cam.image_size_px) as tr:
        a, b = tr.step(frames[0], 0.0), tr.step(frames[1], 1 / 15)
        c = tr.step(blank, 2 / 15)
    assert a.found and b.found and not c.found and c.held
    np.testing.assert_array_equal(c.weights, b.weights)
    np.testing.assert_array_equal(c.R_camera, b.R_camera)


def test_frame_of_another_size_is_refused(sample_recon):
    from workbench.io import CaptureError

    rec = read_fitted_face(sample_recon[0])
    cam = vt.default_camera(rec, sample_recon[1])
    with tk.Tracker(vt.build_person(rec, capture_dir=sample_recon[1]), cam.K, cam.dist_coeffs, None, None, cam.image_size_px) as tr:
        with pytest.raises(CaptureError, match="calibration is for"):
            tr.step(np.zeros((100, 120, 3), np.uint8), 0.0)


# ----------------------------------------------------------------------------- the dev videos


def test_dev_videos(dev_data, tmp_path):
    """Face found on every frame and the pose within the issue's baseline on the dev videos."""
    data = dev_data.parent / "expression_dev"
    if not data.is_dir():
        pytest.skip(f"{data} is absent (the expression dev set)")
    from workbench.eval import tracking as mt

    s = mt.subjects(data)[0]
    rdir = mt.reconstruction(s, tmp_path)
    frames, sec, dur, _, _ = mt.track(s, rdir, tk.TrackerConfig(), em.MAPPING_FILE)
    ev = mt.evaluate(frames, *mt.read_truth(s))
    # measured 1.67 / 3.45 deg with the anchors (2.14 / 3.65 without; 2.55 / 4.95 without the turn calibration)
    assert ev["rotation_error_deg_median"] < 1.95 and ev["rotation_error_deg_p90"] < 4.0, ev
    assert np.median([f.anchors for f in frames]) >= 50
    assert ev["correlation"]["happy"] > 0.7 and ev["correlation"]["surprise"] > 0.8, ev["correlation"]
    # the shipped prototypes were learned on this video too: measured 0.91 (0.87 with the earlier intensity map)
    assert ev["correlation_median"] > 0.8 and ev["correlation"]["fear"] > 0.5, ev["correlation"]


def test_dev_video_of_someone_else_warns(dev_data, tmp_path):
    """Each dev video against the other person's reconstruction: the rigid landmarks' residual says
    so; against the person's own it does not."""
    data = dev_data.parent / "expression_dev"
    if not data.is_dir():
        pytest.skip(f"{data} is absent (the expression dev set)")
    from workbench.eval import tracking as mt
    from workbench.cli import track as cli_track

    s1, s2 = mt.subjects(data)[:2]
    rdirs = {s: mt.reconstruction(s, tmp_path) for s in (s1, s2)}
    for recon_of, video_of in ((s1, s2), (s2, s1), (s1, s1)):
        out = tmp_path / f"t_{recon_of.name}_{video_of.name}"
        assert cli_track.main([str(video_of / "video" / "sender.mp4"), "--reconstruct", str(rdirs[recon_of]),
                               "--capture", str(recon_of / "capture"), "--calib", str(video_of / "video" / "calib.json"),
                               "--out", str(out)]) == 0
        doc = json.loads((out / "track.json").read_text())
        warned = any("someone else" in w for w in doc["warnings"])
        assert warned == (recon_of != video_of), (recon_of.name, video_of.name, doc["rigid_residual_over_eye_distance"])


def test_measure_reuses_a_reconstruction_only_of_the_same_capture(sample_recon, tmp_path):
    """measure_track's WORK/<subject> is rebuilt when it holds another capture's reconstruction
    (another data set's subject_01 is another person), kept when it is this capture's."""
    import shutil

    from workbench import io
    from workbench.eval import tracking as mt

    rdir, cap = sample_recon
    subject = tmp_path / "data" / "subject_01"
    shutil.copytree(cap, subject / "capture")
    work = tmp_path / "work"
    shutil.copytree(rdir, work / "subject_01")
    stamp = (work / "subject_01" / "face.ply").stat().st_mtime_ns
    assert mt.reconstruction(subject, work) == work / "subject_01"
    assert (work / "subject_01" / "face.ply").stat().st_mtime_ns == stamp          # this capture's: reused
    left = io.read_image_rgb(subject / "capture" / "left.png")
    io.write_image_rgb(work / "subject_01" / "neutral_view.png", left[:, ::-1].copy())   # another person's
    mt.reconstruction(subject, work)
    assert np.array_equal(io.read_image_rgb(work / "subject_01" / "neutral_view.png"), left)

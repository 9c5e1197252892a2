"""Parameter estimation: N = P + sum alpha_i d_i, -1 <= alpha_i <= 1 (paper §2.7, eqs 8-9).

Modes
-----
paper : each alpha_i by least squares on its own region alone (n_i - p_i = alpha_i d_i), clamped.
joint : all alpha together with bounds (``scipy.optimize.lsq_linear``), optional Tikhonov
        weight; overlapping regions add up correctly because every vertex row sums all fields.
fine  : joint, then a few rounds against the closest point on the surface for every corner (not
        only the one corner per vertex the Hungarian step keeps): alpha again, then a
        smoothness-regularised per-vertex correction (Laplacian prior, normal component only,
        bounded in mm so noise cannot fold the mesh), then the similarity.

Every mode alternates correspondence and fit (ICP-like): corners are taken into the template
frame with the current similarity, matched to the deformed template by the Hungarian step,
alpha is refit, and the similarity is re-estimated from the matched pairs; it stops when the
RMS residual changes by less than ``tol_mm`` or after ``iterations`` rounds.
"""
from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from workbench.geometry import cross_rows, face_normals, vertex_adjacency, vertex_normals
import scipy.sparse as sp
from scipy.optimize import lsq_linear

from workbench import _checks
from workbench.conversions import rodrigues, skew
from workbench.geometry import Similarity
from workbench.fit.correspondence import Correspondence, CorrespondenceConfig, hungarian_correspondence
from workbench.template import Template
from workbench.surface.closest import MeshScene
from workbench.types import StageError

FIT_MODES = ("none", "paper", "joint", "fine")


@dataclass(frozen=True)
class FitConfig:
    mode: str = "fine"                 # "none" (alignment only), "paper", "joint" or "fine"
    iterations: int = 10               # ICP-like rounds of correspondence + fit at most
    tol_mm: float = 1e-3               # stop when the RMS residual changes less than this
    gate_start_mm: float = 12.0        # first correspondence gate; shrinks to correspondence.gate_mm
    gate_shrink: float = 0.7           # per round
    tikhonov: float = 0.05             # joint mode: weight on |alpha|^2 relative to one matched vertex
    point_to_plane: bool = True        # joint/fine: residual along the vertex normal (corners lie on
                                       # the surface, not at vertices, so tangential offsets are noise)
    refine_similarity: bool = True     # re-estimate the template->camera similarity each round
    refine_scale: bool = True          # ... including its scale (parallel rigs: metric already)
    landmark_weight: float = 5.0       # weight of each of the five landmarks in the refit similarity
    fine_smoothness: float = 2.0       # fine mode: Laplacian weight (larger = smoother correction)
    fine_max_mm: float = 4.0           # fine mode: largest per-vertex correction
    fine_ridge: float = 0.05           # fine mode: pull of each offset toward zero (vs one corner)
    expression: bool = False           # joint/fine: also fit the six emotion prototypes (0..1 each),
                                       # so an expressive capture does not bend the identity shape
                                       # (off: on the dev set it left the median alone and raised p90)
    fine_init_iterations: int = 4      # fine mode: Hungarian rounds before the surface rounds (more
                                       # measured no better on the dev set)
    surface_rounds: int = 4            # fine mode: rounds against the closest surface points
    surface_gate_mm: float = 4.0       # fine mode: corners farther from the surface are ignored
    border_gate_mm: float = 12.0       # fine mode: ... except past the mesh border, where a corner
                                       # within surface_gate_mm of the border's tangent plane is kept
                                       # up to this far (it says how far the face extends: a chin
                                       # longer than the template's)
    min_matches: int = 20              # fewer matched vertices than this is a StageError
    correspondence: CorrespondenceConfig = field(default_factory=CorrespondenceConfig)


@dataclass(frozen=True, eq=False)
class FitResult:
    """A fitted face.

    alpha            : (p,) in [-1, 1], one per template parameter
    offsets_mm       : (n, 3) fine-mode per-vertex correction (zeros otherwise), template frame
    vertices_template_mm : (n, 3) P + D alpha + offsets, template frame
    vertices_cam     : (n, 3) the same in the left-camera frame
    expression       : weights of the emotion prototypes fitted with the shape (joint/fine)
    vertices_neutral_cam : (n, 3) camera frame, the fitted face without that expression
    """

    alpha: np.ndarray
    offsets_mm: np.ndarray
    vertices_template_mm: np.ndarray
    vertices_cam: np.ndarray
    cam_from_template: Similarity
    correspondence: Correspondence
    history: tuple
    mode: str
    clamped: tuple
    expression: dict = field(default_factory=dict)   # emotion -> weight in [0, 1] found in the capture
    vertices_neutral_cam: np.ndarray | None = None    # the face with that expression taken out


def uniform_laplacian(n: int, faces: np.ndarray) -> sp.csr_matrix:
    """(n, n) graph Laplacian L = I - D^-1 A of the mesh edges."""
    A = vertex_adjacency(n, faces)
    deg = np.asarray(A.sum(1)).ravel()
    return (sp.eye(n) - sp.diags(1.0 / np.maximum(deg, 1)) @ A).tocsr()


def _fit_alpha_paper(template: Template, D: np.ndarray, vidx, targets, normals=None) -> np.ndarray:
    """Each alpha_i on its own region: alpha_i = <d_i, n - p> / <d_i, d_i>, clamped.

    With ``normals`` the residual n - p is first projected on the vertex normal.
    """
    alpha = np.zeros(len(template.parameters))
    r = targets - template.vertices_mm[vidx]  # (k, 3)
    if normals is not None:
        nv = normals[vidx]
        r = nv * np.sum(nv * r, axis=1, keepdims=True)
    for i in range(len(alpha)):
        d = D[vidx, :, i]
        den = np.sum(d * d)
        if den > 1e-12:
            alpha[i] = np.sum(d * r) / den
    return np.clip(alpha, -1.0, 1.0)


def _solve_alpha_similarity(Dx, x_rest, c, n, alpha_now, config: FitConfig, T: Similarity, kp=None,
                            fit_alpha: bool = True, lower=None, weights=None):
    """Bounded least squares for alpha together with a small template-frame similarity.

    Rows: for each pair, the position x(alpha) = x_rest + Dx alpha, moved by the similarity
    S(xi) ~ x + omega x (x - c0) + tau + sigma (x - c0), against its target c; point-to-plane
    where ``n`` has a finite normal, point-to-point where its row is NaN (or ``n`` is None).
    Solving shape and pose together avoids the slow zig-zag of alternating them, in which the
    scale absorbs the size parameters.

    Dx : (m, 3, p) basis at the points; x_rest : (m, 3) positions at alpha = 0; c : (m, 3)
    targets (template frame); kp : optional (Dx, x_rest, c, normals, weight) landmark rows.
    ``lower`` : (p,) lower bounds of alpha (default -1; expression weights use 0).
    ``weights`` : (m,) weight of each pair's rows (default 1).
    Returns (alpha (p,), cam_from_template composed with S).
    """
    p = Dx.shape[2] if fit_alpha else 0
    n_sim = (7 if config.refine_scale else 6) if config.refine_similarity else 0
    c0 = (x_rest + Dx @ alpha_now).mean(0)

    def rows(Dx, x_rest, c, n, w):
        x_now = x_rest + Dx @ alpha_now
        d = x_now - c0
        cols = [Dx] if fit_alpha else []
        if n_sim:
            cols += [-skew(d), np.broadcast_to(np.eye(3), (len(d), 3, 3))]
            if n_sim == 7:
                cols.append(d[:, :, None])
        J = np.concatenate(cols, axis=2)                                   # (m, 3, p + n_sim)
        r = c - (x_rest if fit_alpha else x_now)
        w = np.broadcast_to(np.asarray(w, float), (len(d),))
        if n is None:
            return (w[:, None, None] * J).reshape(-1, J.shape[2]), (w[:, None] * r).reshape(-1)
        plane = np.all(np.isfinite(n), axis=1)
        A1 = np.einsum("md,mdq->mq", n[plane], J[plane]) * w[plane, None]
        b1 = np.sum(n[plane] * r[plane], axis=1) * w[plane]
        wp = w[~plane]
        return (np.vstack([A1, (wp[:, None, None] * J[~plane]).reshape(-1, J.shape[2])]),
                np.concatenate([b1, (wp[:, None] * r[~plane]).reshape(-1)]))

    A, b = rows(Dx, x_rest, c, n, 1.0 if weights is None else weights)
    if kp is not None:
        Ak, bk = rows(kp[0], kp[1], kp[2], kp[3], np.sqrt(kp[4]))
        A, b = np.vstack([A, Ak]), np.concatenate([b, bk])
    if A.shape[1] == 0:
        return alpha_now, T
    if config.tikhonov > 0 and p:
        sc = np.sqrt(config.tikhonov) * np.sqrt(np.mean(np.sum(A[:, :p] ** 2, axis=0)) + 1e-12)
        reg = np.zeros((p, A.shape[1]))
        reg[:, :p] = sc * np.eye(p)
        A, b = np.vstack([A, reg]), np.concatenate([b, np.zeros(p)])
    low = np.full(p, -1.0) if lower is None else np.asarray(lower, float)[:p]
    lo = np.r_[low, np.full(n_sim, -np.inf)]
    hi = np.r_[np.full(p, 1.0), np.full(n_sim, np.inf)]
    x = lsq_linear(A, b, bounds=(lo, hi), method="bvls").x
    alpha = np.clip(x[:p], low, 1.0) if fit_alpha else alpha_now
    if not n_sim:
        return alpha, T
    om, tau = x[p:p + 3], x[p + 3:p + 6]
    sS, RS = float(np.exp(x[p + 6])) if n_sim == 7 else 1.0, rodrigues(om)
    tS = c0 + tau - sS * RS @ c0
    # cam_from_template o S: x_cam = s R (sS RS v + tS) + t
    return alpha, Similarity(T.R @ RS, T.scale * T.R @ tS + T.t, T.scale * sS)


def _landmark_rows(template: Template, D, kp_idx, offsets, T: Similarity, landmarks_cam, config: FitConfig):
    """Landmark rows across the viewing ray only: (Dx, x_rest, targets, normals, weight).

    A clicked landmark is precise in the image (about 1 px) but its stereo depth is not (a 1 px
    disparity error is ~6 mm at 650 mm on a 95 mm baseline), so each landmark constrains the two
    directions perpendicular to its camera ray and leaves depth to the corners.
    """
    c = T.inverse_apply(landmarks_cam)                                   # (5, 3) template frame
    ray = T.R.T @ (landmarks_cam / np.linalg.norm(landmarks_cam, axis=1, keepdims=True)).T  # (3, 5)
    ray = ray.T
    u1 = cross_rows(ray, np.broadcast_to([0.0, 0.0, 1.0], ray.shape))
    u1 /= np.maximum(np.linalg.norm(u1, axis=1, keepdims=True), 1e-12)
    u2 = cross_rows(ray, u1)
    idx = np.r_[kp_idx, kp_idx]
    normals = np.vstack([u1, u2])
    return D[idx], template.vertices_mm[idx] + offsets[idx], np.vstack([c, c]), normals, config.landmark_weight


def _refine_similarity_point_to_plane(T: Similarity, src, n_t, dst, kp_src, kp_dst,
                                      config: FitConfig, steps: int = 3) -> Similarity:
    """Gauss-Newton on (rotation, translation, log-scale) for point-to-plane residuals.

    Residual per matched vertex: n_cam . (s R v + t - c); the landmarks add point-to-point rows
    with ``landmark_weight``. Point-to-plane keeps corners that sit between vertices from
    biasing the scale, which point-to-point Horn does at the face border.
    """
    R, t, s = T.R.copy(), T.t.copy(), T.scale
    for _ in range(steps):
        q = s * src @ R.T                    # (k, 3) rotated, scaled template points (camera axes)
        n = n_t @ R.T
        r = np.sum(n * (q + t - dst), axis=1)
        # d/domega: n . (omega x q) = (q x n) . omega ; d/dt: n ; d/dlog s: n . q
        J = np.column_stack([cross_rows(q, n), n, np.sum(n * q, axis=1)])
        if not config.refine_scale:
            J[:, 6] = 0.0
        rows, rhs = [J], [-r]
        if kp_dst is not None:
            qk = s * kp_src @ R.T
            rk = (qk + t - kp_dst).ravel()
            Jk = np.zeros((3 * len(qk), 7))
            for a in range(3):
                e = np.zeros(3)
                e[a] = 1.0
                Jk[a::3, :3] = np.cross(qk, e)   # d(omega x q)_a/d omega = (q x e_a)
                Jk[a::3, 3 + a] = 1.0
                Jk[a::3, 6] = qk[:, a] if config.refine_scale else 0.0
            w = np.sqrt(config.landmark_weight)
            rows.append(w * Jk)
            rhs.append(-w * rk)
        A, b = np.vstack(rows), np.concatenate(rhs)
        x = np.linalg.lstsq(A.T @ A + 1e-9 * np.eye(7), A.T @ b, rcond=None)[0]
        om, dt, dls = x[:3], x[3:6], x[6]
        th = np.linalg.norm(om)
        if th > 1e-12:
            k = om / th
            Kx = np.array([[0, -k[2], k[1]], [k[2], 0, -k[0]], [-k[1], k[0], 0]])
            dR = np.eye(3) + np.sin(th) * Kx + (1 - np.cos(th)) * Kx @ Kx
        else:
            dR = np.eye(3)
        # x_cam = e^dls * dR (s R v) + t + dt  (perturbation applied in the camera frame)
        R = dR @ R
        t = t + dt
        s = s * np.exp(dls)
    return Similarity(R, t, s)


def _closest_on_mesh(verts, faces, pts):
    """Closest surface point of each query: (points (k,3), face ids (k,), barycentrics (k,3))."""
    r = MeshScene(verts, faces).closest(pts)
    return r.points, r.face_ids, r.barycentric


def _surface_round(template: Template, D, prior, alpha, offsets, T, P, kp_idx, landmarks_cam, config: FitConfig,
                   lower=None, pw=None):
    """One fine-mode round against the closest surface points of all corners (template frame).

    ``prior`` : (n, n) dense ``fine_smoothness LᵀL + fine_ridge I`` of the offset solve.
    """
    faces = template.faces
    pts = T.inverse_apply(P)
    base = template.vertices_mm + D @ alpha
    verts = base + offsets
    x, fid, bary = _closest_on_mesh(verts, faces, pts)
    r3 = pts - x
    d = np.linalg.norm(r3, axis=1)
    fn = face_normals(verts, faces[fid])
    along = np.abs(np.sum(fn * r3, axis=1))
    over = along >= 0.8 * d
    inside = over & (d < config.surface_gate_mm)          # corner over the surface: point-to-plane
    beyond = ~over & (along < config.surface_gate_mm) & (d < config.border_gate_mm)  # off the border:
    keep = inside | beyond                                                          # point-to-point
    if inside.sum() < config.min_matches:
        raise StageError("fit", f"{int(inside.sum())} corners lie within {config.surface_gate_mm} mm of the fitted "
                         f"surface, need >= {config.min_matches}")
    # alpha and pose together on the parametric shape alone (offsets are re-solved afterwards;
    # keeping them here lets a uniform normal offset trade against the scale round after round)
    # rows: n . (sum_k b_k (P_k + D_k alpha)) = n . c
    rest = template.vertices_mm
    Db = np.einsum("kc,kcdp->kdp", bary[keep], D[faces[fid[keep]]])   # (m, 3, p)
    xr = np.einsum("kc,kcd->kd", bary[keep], rest[faces[fid[keep]]])  # (m, 3)
    nn = np.where(inside[keep][:, None], fn[keep], np.nan)
    kp_rows = None
    if landmarks_cam is not None:
        kp_rows = _landmark_rows(template, D, kp_idx, np.zeros_like(offsets), T, landmarks_cam, config)
    pw = np.ones(len(P)) if pw is None else pw
    alpha, T = _solve_alpha_similarity(Db, xr, pts[keep], nn, alpha, config, T, kp_rows, lower=lower, weights=pw[keep])
    pts = T.inverse_apply(P)
    # per-vertex normal offsets s: sum_k b_k s_k (n . N_k) = n . (c - sum_k b_k B_k)
    base = template.vertices_mm + D @ alpha
    N = vertex_normals(base, faces)
    m = int(inside.sum())
    fi, bi, ni, pi = fid[inside], bary[inside], fn[inside], pts[inside]
    xb = np.einsum("kc,kcd->kd", bi, base[faces[fi]])
    wi = pw[inside]
    r = np.sum(ni * (pi - xb), axis=1) * wi
    cols = faces[fi]                                                    # (m, 3)
    vals = bi * np.einsum("kd,kcd->kc", ni, N[cols]) * wi[:, None]
    # normal equations of W s = r, W (m, n) with three entries a row, accumulated densely: at
    # n = 468 a dense Cholesky beats building and factorising the sparse matrices
    nv = template.n_vertices
    WtW = np.bincount((cols[:, :, None] * nv + cols[:, None, :]).ravel(),
                      weights=(vals[:, :, None] * vals[:, None, :]).ravel(), minlength=nv * nv).reshape(nv, nv)
    Wtr = np.bincount(cols.ravel(), weights=(vals * r[:, None]).ravel(), minlength=nv)
    sn = np.clip(_solve_spd(WtW + prior, Wtr), -config.fine_max_mm, config.fine_max_mm)
    offsets = sn[:, None] * N
    verts = base + offsets
    # similarity from the same surface pairs (current closest points and their face normals)
    x, fid, bary = _closest_on_mesh(verts, faces, pts[inside])  # after the offsets
    fn = face_normals(verts, faces[fid])
    res = np.sum(fn * (pts[inside] - x), axis=1)
    stats = {"matched": m, "beyond_border": int(beyond.sum()), "rms_normal_mm": float(np.sqrt(np.mean(res ** 2))),
             "rms_mm": float(np.sqrt(np.mean(np.sum((pts[inside] - x) ** 2, axis=1))))}
    return alpha, offsets, T, stats


def _solve_spd(M: np.ndarray, b: np.ndarray) -> np.ndarray:
    """M x = b for symmetric positive (semi)definite M: Cholesky, least squares if it fails."""
    from scipy.linalg import LinAlgError, cho_factor, cho_solve

    try:
        return cho_solve(cho_factor(M), b)
    except LinAlgError:
        return np.linalg.lstsq(M, b, rcond=None)[0]


def fit_template(template: Template, points_cam: np.ndarray, cam_from_template: Similarity,
                 config: FitConfig = FitConfig(), landmarks_cam: np.ndarray | None = None,
                 point_weights: np.ndarray | None = None, expression_fields: dict | None = None) -> FitResult:
    """Fit the parametric template to sparse corners.

    Parameters
    ----------
    template : the template (full or paper variant)
    points_cam : (m, 3) sparse corners, left-camera frame (same units as ``cam_from_template``)
    cam_from_template : the initial similarity (Horn alignment)
    landmarks_cam : (5, 3) optional triangulated key points (order ``io.KEY_POINT_NAMES``),
        used with ``landmark_weight`` when the similarity is re-estimated
    point_weights : (m,) optional weight of each point's rows in the joint and fine solves
        (default 1; the fill points of :mod:`workbench.stereo.fill` are noisier than corners)

    Raises StageError when fewer than ``min_matches`` template vertices find a corner.
    """
    _checks.check_choice(config.mode, "mode", FIT_MODES)
    P = _checks.as_array(points_cam, "points_cam", (-1, 3))
    pw = np.ones(len(P)) if point_weights is None else _checks.as_array(point_weights, "point_weights", (len(P),))
    if np.any(~np.isfinite(pw)) or np.any(pw < 0):
        raise ValueError("point_weights must be finite and >= 0")
    D = template.basis()
    p_shape = D.shape[2]
    lower = np.full(p_shape, -1.0)
    expression_names = ()
    if config.expression and config.mode in ("joint", "fine"):
        if not expression_fields:
            raise ValueError("config.expression needs expression_fields: name -> (n, 3) displacement in the "
                             "template frame, mm (e.g. each emotion of workbench.affect.library.load_library)")
        expression_names = tuple(expression_fields)
        E = np.stack([_checks.as_array(expression_fields[e], f"expression_fields[{e!r}]", (template.n_vertices, 3))
                      for e in expression_names], axis=2)   # (n, 3, k)
        D = np.concatenate([D, E], axis=2)
        lower = np.r_[lower, np.zeros(len(expression_names))]   # an expression is 0..1, never negative
    prior = None
    if config.mode == "fine":
        L = uniform_laplacian(template.n_vertices, template.faces)
        prior = config.fine_smoothness * (L.T @ L).toarray() + config.fine_ridge * np.eye(template.n_vertices)
    from workbench.io import KEY_POINT_NAMES

    kp_idx = [template.key_points[k] for k in KEY_POINT_NAMES]
    alpha = np.zeros(D.shape[2])
    offsets = np.zeros((template.n_vertices, 3))
    T = cam_from_template
    history = []
    prev_rms = np.inf
    gate = config.gate_start_mm
    corr = None
    rounds = min(config.iterations, config.fine_init_iterations) if config.mode == "fine" else config.iterations
    for it in range(max(1, rounds)):
        base = template.vertices_mm + D @ alpha
        verts = base + offsets
        pts_t = T.inverse_apply(P)
        cc = CorrespondenceConfig(gate_mm=max(gate, config.correspondence.gate_mm),
                                  candidate_radius_mm=max(gate, config.correspondence.gate_mm) * 1.5)
        corr = hungarian_correspondence(verts, pts_t, cc)
        if len(corr.vertex_indices) < config.min_matches:
            raise StageError("correspondence", f"{len(corr.vertex_indices)} template vertices have a corner within "
                             f"{cc.gate_mm:.1f} mm, need >= {config.min_matches} ({len(P)} corners; is the "
                             "alignment right?)")
        vidx, targets = corr.vertex_indices, pts_t[corr.point_indices]
        normals = vertex_normals(verts, template.faces)
        kp_rows = None
        if landmarks_cam is not None:
            kp_rows = _landmark_rows(template, D, kp_idx, offsets, T, landmarks_cam, config)
        if config.mode == "paper":
            alpha = _fit_alpha_paper(template, D[:, :, :p_shape], vidx, targets,
                                     normals if config.point_to_plane else None)
        else:  # joint / fine: shape and pose together; none: pose only
            alpha, T = _solve_alpha_similarity(D[vidx], template.vertices_mm[vidx] + offsets[vidx], targets,
                                               normals[vidx] if config.point_to_plane else None, alpha, config, T,
                                               kp_rows, fit_alpha=config.mode != "none", lower=lower,
                                               weights=pw[corr.point_indices])
        base = template.vertices_mm + D @ alpha
        verts = base + offsets
        res = targets - verts[vidx]
        nrm = vertex_normals(verts, template.faces)[vidx]
        rms_plane = float(np.sqrt(np.mean(np.sum(nrm * res, axis=1) ** 2)))
        rms = float(np.sqrt(np.mean(np.sum(res * res, axis=1))))
        history.append({"iteration": it, "gate_mm": cc.gate_mm, "matched": int(len(vidx)), "gated": corr.n_gated,
                        "rms_mm": rms, "rms_normal_mm": rms_plane})
        if config.refine_similarity and config.mode == "paper":
            T = _refine_similarity_point_to_plane(T, verts[vidx], vertex_normals(verts, template.faces)[vidx],
                                                  P[corr.point_indices], verts[kp_idx], landmarks_cam, config)
        converged = gate <= config.correspondence.gate_mm and abs(prev_rms - rms) < config.tol_mm
        prev_rms = rms
        gate *= config.gate_shrink
        if converged:
            break
    if config.mode == "fine":
        for k in range(config.surface_rounds):
            alpha, offsets, T, st = _surface_round(template, D, prior, alpha, offsets, T, P, kp_idx, landmarks_cam,
                                                   config, lower, pw)
            history.append({"iteration": len(history), "stage": "surface", **st})
        verts = template.vertices_mm + D @ alpha + offsets
        pts_t = T.inverse_apply(P)
        corr = hungarian_correspondence(verts, pts_t, config.correspondence)
    verts = template.vertices_mm + D @ alpha + offsets
    shape_alpha, expr = alpha[:p_shape], alpha[p_shape:]
    clamped = tuple(n for n, a in zip(template.parameter_names, shape_alpha) if abs(abs(a) - 1) < 1e-9)
    neutral = template.vertices_mm + D[:, :, :p_shape] @ shape_alpha + offsets
    return FitResult(shape_alpha, offsets, verts, T.apply(verts), T, corr, tuple(history), config.mode, clamped,
                     dict(zip(expression_names, map(float, expr))), T.apply(neutral))

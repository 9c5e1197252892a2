"""Template-to-camera similarity: Horn's closed form from five landmarks, and the box scale.

Paper §2.5. :class:`workbench.geometry.Similarity` maps template-frame millimetres to the left-camera frame
(OpenCV axes; mm for calibrated rigs, unit-baseline units for general rigs):
``x_cam = scale * R @ x_template + t``.
"""
from __future__ import annotations

import numpy as np

from workbench import _checks
from workbench.geometry import Similarity
from workbench.types import StageError


def horn_similarity(src: np.ndarray, dst: np.ndarray, weights: np.ndarray | None = None,
                    with_scale: bool = True) -> Similarity:
    """Closed-form absolute orientation with unit quaternions (Horn 1987), with scale.

    Parameters
    ----------
    src : (n, 3) float, points in the source frame (template mm)
    dst : (n, 3) float, corresponding points in the destination frame
    weights : (n,) float >= 0, optional
    with_scale : if False the scale is fixed to 1 (rigid)

    Returns the least-squares ``dst ≈ scale * R src + t``. Raises StageError when the points
    are degenerate (fewer than 3, or collinear).

    Examples
    --------
    >>> a = np.array([[0, 0, 0], [1, 0, 0], [0, 1, 0], [0, 0, 1.0]])
    >>> T = horn_similarity(a, 2 * a + 1)
    >>> round(T.scale, 6), np.allclose(T.R, np.eye(3))
    (2.0, True)
    """
    a = _checks.as_array(src, "src", (-1, 3))
    b = _checks.as_array(dst, "dst", (len(a), 3))
    w = np.ones(len(a)) if weights is None else _checks.as_array(weights, "weights", (len(a),))
    if len(a) < 3 or w.sum() <= 0:
        raise StageError("alignment", f"Horn alignment needs >= 3 weighted point pairs; got {len(a)}")
    w = w / w.sum()
    ca, cb = w @ a, w @ b
    a0, b0 = a - ca, b - cb
    M = (a0 * w[:, None]).T @ b0  # (3, 3) sum w a b^T
    sv = np.linalg.svd(a0 * np.sqrt(w)[:, None], compute_uv=False)
    if sv[1] < 1e-9 * max(sv[0], 1e-300):
        raise StageError("alignment", f"source points are collinear or coincident (singular values {sv.round(6).tolist()})")
    Sxx, Sxy, Sxz, Syx, Syy, Syz, Szx, Szy, Szz = M.ravel()
    N = np.array([
        [Sxx + Syy + Szz, Syz - Szy, Szx - Sxz, Sxy - Syx],
        [Syz - Szy, Sxx - Syy - Szz, Sxy + Syx, Szx + Sxz],
        [Szx - Sxz, Sxy + Syx, -Sxx + Syy - Szz, Syz + Szy],
        [Sxy - Syx, Szx + Sxz, Syz + Szy, -Sxx - Syy + Szz],
    ])
    evals, evecs = np.linalg.eigh(N)
    q0, qx, qy, qz = evecs[:, -1]
    R = np.array([
        [q0 * q0 + qx * qx - qy * qy - qz * qz, 2 * (qx * qy - q0 * qz), 2 * (qx * qz + q0 * qy)],
        [2 * (qy * qx + q0 * qz), q0 * q0 - qx * qx + qy * qy - qz * qz, 2 * (qy * qz - q0 * qx)],
        [2 * (qz * qx - q0 * qy), 2 * (qz * qy + q0 * qx), q0 * q0 - qx * qx - qy * qy + qz * qz],
    ])
    if with_scale:
        # least-squares scale: minimises sum w |b - s R a - t|^2
        s = float(np.sum(w[:, None] * b0 * (a0 @ R.T)) / np.sum(w[:, None] * a0 * a0))
        if s <= 0:
            raise StageError("alignment", f"Horn alignment gave a non-positive scale {s:.3g} (mirrored landmarks?)")
    else:
        s = 1.0
    return Similarity(R, cb - s * R @ ca, s)


def project(points_cam: np.ndarray, K: np.ndarray) -> np.ndarray:
    """(n, 3) camera-frame points -> (n, 2) pixels (OpenCV: integer = pixel centre)."""
    p = np.asarray(points_cam, float)
    uvw = p @ np.asarray(K, float).T
    return uvw[:, :2] / uvw[:, 2:3]


def box_scale(template_vertices: np.ndarray, cam_from_template: Similarity, K: np.ndarray,
              box_px: tuple, about_template: np.ndarray, outline: np.ndarray | None = None) -> float:
    """The paper's scale step: the factor that makes the projected template touch the skin box.

    The template is scaled about ``about_template`` (a template-frame point, e.g. the key-point
    centroid) until the horizontal extent of its projected outline (``outline`` vertex indices,
    default all) equals the skin bounding box width. Solved by bisection, since projection is
    not linear in the scale. Returns the factor (1 = Horn's scale already touches the box).
    """
    u0, v0, u1, v1 = (float(x) for x in box_px)
    target = u1 - u0
    if target <= 1:
        raise StageError("alignment", f"skin bounding box is {target:.0f} px wide; cannot scale to it")
    V = np.asarray(template_vertices, float)
    if outline is not None:
        V = V[outline]

    def width(f):
        p = project(cam_from_template.rescaled(f, about_template).apply(V), K)
        return p[:, 0].max() - p[:, 0].min()

    lo, hi = 0.25, 4.0
    if not (width(lo) < target < width(hi)):
        raise StageError("alignment", f"template cannot be scaled to the {target:.0f} px skin box "
                         f"(widths {width(lo):.0f}..{width(hi):.0f} px for factors {lo}..{hi})")
    for _ in range(60):
        mid = 0.5 * (lo + hi)
        if width(mid) < target:
            lo = mid
        else:
            hi = mid
    return 0.5 * (lo + hi)

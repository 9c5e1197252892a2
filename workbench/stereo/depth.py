"""Two-view geometry and depth (paper §2.4): the cameras of a stereo pair, depth of pixel pairs
(``Z = f B / d`` on a parallel rig; the paper's closed form and linear triangulation on a general
one, :mod:`workbench.stereo.two_view`'s module docstring), and the relative pose of a general
pair from ``F`` (cheirality, then a robust refinement).
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from workbench import _checks
from workbench.conversions import rodrigues, skew

__all__ = ["TwoViewGeometry", "depth_paper", "depth_parallel", "pose_from_F", "project", "refine_pose", "triangulate",
           "triangulate_linear"]

@dataclass(frozen=True, eq=False)
class TwoViewGeometry:
    """Cameras of a stereo pair, left-camera frame.

    K_left, K_right    : (3, 3) float64 intrinsics, pixels
    R_right_from_left  : (3, 3) float64; ``X_right = R X_left + t``
    t_right_from_left  : (3,) float64; millimetres if ``metric`` else unit norm (unit baseline)
    rig                : "parallel" or "general"
    metric             : True when ``t`` is in millimetres (calibrated parallel rig)
    """

    K_left: np.ndarray
    K_right: np.ndarray
    R_right_from_left: np.ndarray
    t_right_from_left: np.ndarray
    rig: str
    metric: bool

    def __post_init__(self):
        for name in ("K_left", "K_right", "R_right_from_left"):
            _checks.set_readonly(self, name, (3, 3))
        _checks.set_readonly(self, "t_right_from_left", (3,))
        _checks.check_choice(self.rig, "rig", ("parallel", "general"))

    @property
    def P_left(self) -> np.ndarray:
        """(3, 4) projection matrix of the left camera, ``K_l [I | 0]``."""
        return self.K_left @ np.c_[np.eye(3), np.zeros(3)]

    @property
    def P_right(self) -> np.ndarray:
        """(3, 4) projection matrix of the right camera, ``K_r [R | t]``."""
        return self.K_right @ np.c_[self.R_right_from_left, self.t_right_from_left]

    def to_json(self) -> dict:
        return {
            "rig": self.rig,
            "metric": self.metric,
            "units": "mm" if self.metric else "unit baseline (|t| = 1): scale unknown, fixed by the alignment stage",
            "K_left": self.K_left.tolist(),
            "K_right": self.K_right.tolist(),
            "R_right_from_left": self.R_right_from_left.tolist(),
            "t_right_from_left": self.t_right_from_left.tolist(),
            "convention": "X_right = R @ X_left + t",
        }


def depth_parallel(geometry: TwoViewGeometry, uv_l: np.ndarray, uv_r: np.ndarray) -> np.ndarray:
    K = geometry.K_left
    B = float(np.linalg.norm(geometry.t_right_from_left))
    d = uv_l[:, 0] - uv_r[:, 0]  # (n,) disparity, px
    with np.errstate(divide="ignore", invalid="ignore"):
        Z = K[0, 0] * B / d
    v = 0.5 * (uv_l[:, 1] + uv_r[:, 1])
    X = Z * (uv_l[:, 0] - K[0, 2] - K[0, 1] * (v - K[1, 2]) / K[1, 1]) / K[0, 0]
    Y = Z * (v - K[1, 2]) / K[1, 1]
    return np.c_[X, Y, Z]


def triangulate_linear(P_l: np.ndarray, P_r: np.ndarray, uv_l: np.ndarray, uv_r: np.ndarray) -> np.ndarray:
    """Linear (DLT) triangulation of all points at once: (n, 3)."""
    A = np.stack([
        uv_l[:, 0, None] * P_l[2] - P_l[0],
        uv_l[:, 1, None] * P_l[2] - P_l[1],
        uv_r[:, 0, None] * P_r[2] - P_r[0],
        uv_r[:, 1, None] * P_r[2] - P_r[1],
    ], axis=1)  # (n, 4, 4)
    A = A / np.linalg.norm(A, axis=2, keepdims=True)
    _, _, Vt = np.linalg.svd(A)
    X = Vt[:, -1]  # (n, 4)
    with np.errstate(divide="ignore", invalid="ignore"):
        return X[:, :3] / X[:, 3:]


def depth_paper(geometry: TwoViewGeometry, uv_l: np.ndarray, uv_r: np.ndarray) -> np.ndarray:
    """The paper's closed form (eqs 6-7 as read in the module docstring): (n, 3)."""
    p_l = np.c_[uv_l, np.ones(len(uv_l))] @ np.linalg.inv(geometry.K_left).T  # (n, 3), z = 1
    x_r = (np.c_[uv_r, np.ones(len(uv_r))] @ np.linalg.inv(geometry.K_right).T)[:, 0]
    R, T = geometry.R_right_from_left, geometry.t_right_from_left
    with np.errstate(divide="ignore", invalid="ignore"):
        Z = (T[0] - x_r * T[2]) / (x_r * (p_l @ R[2]) - p_l @ R[0])
    return p_l * Z[:, None]


def triangulate(geometry: TwoViewGeometry, uv_left_px: np.ndarray, uv_right_px: np.ndarray) -> np.ndarray:
    """3-D points of pixel pairs, with the same depth code as :func:`reconstruct_sparse`.

    Parameters
    ----------
    geometry : TwoViewGeometry
        From :attr:`SparseResult.geometry` (or built from a calibration).
    uv_left_px, uv_right_px : (n, 2) float64
        Undistorted pixel positions of the same points in the two views.

    Returns
    -------
    (n, 3) float64
        Left-camera frame; mm if ``geometry.metric`` else unit-baseline units. Parallel rigs:
        ``Z = f B / d``; general rigs: linear triangulation. Zero disparity gives inf.

    Examples
    --------
    >>> K = np.array([[1000.0, 0, 320], [0, 1000, 240], [0, 0, 1]])
    >>> g = TwoViewGeometry(K, K, np.eye(3), np.array([-100.0, 0, 0]), "parallel", True)
    >>> triangulate(g, np.array([[420.0, 240.0]]), np.array([[270.0, 240.0]])).round(3).tolist()
    [[66.667, 0.0, 666.667]]
    """
    uv_l = _checks.as_array(uv_left_px, "uv_left_px", (-1, 2))
    uv_r = _checks.as_array(uv_right_px, "uv_right_px", (len(uv_l), 2))
    if geometry.rig == "parallel":
        return depth_parallel(geometry, uv_l, uv_r)
    k = float(np.linalg.norm(geometry.t_right_from_left))  # solve at unit baseline (DLT conditioning)
    P_r = geometry.K_right @ np.c_[geometry.R_right_from_left, geometry.t_right_from_left / k]
    return triangulate_linear(geometry.P_left, P_r, uv_l, uv_r) * k


def project(P: np.ndarray, X: np.ndarray) -> np.ndarray:
    x = np.c_[X, np.ones(len(X))] @ P.T
    return x[:, :2] / x[:, 2:]


def pose_from_F(F: np.ndarray, K_l: np.ndarray, K_r: np.ndarray, uv_l: np.ndarray, uv_r: np.ndarray):
    """E = K_rᵀ F K_l -> (R, t unit, n in front) of the cheirality-consistent decomposition."""
    E = K_r.T @ F @ K_l
    U, _, Vt = np.linalg.svd(E)
    if np.linalg.det(U) < 0:
        U = -U
    if np.linalg.det(Vt) < 0:
        Vt = -Vt
    W = np.array([[0.0, -1, 0], [1, 0, 0], [0, 0, 1]])
    best = None
    for R in (U @ W @ Vt, U @ W.T @ Vt):
        for t in (U[:, 2], -U[:, 2]):
            P_r = K_r @ np.c_[R, t]
            X = triangulate_linear(K_l @ np.c_[np.eye(3), np.zeros(3)], P_r, uv_l, uv_r)
            z_r = X @ R[2] + t[2]
            n_front = int(np.sum((X[:, 2] > 0) & (z_r > 0)))
            if best is None or n_front > best[2]:
                best = (R, t, n_front)
    return best


def refine_pose(R: np.ndarray, t: np.ndarray, K_l, K_r, uv_l, uv_r):
    """Refine (R, unit t) on the inliers by least squares on the Sampson distance (5 DoF).

    ``E = K_rᵀ F K_l`` of an 8-point F is not an exact essential matrix (its two singular
    values differ); projecting it onto the essential manifold moves the epipolar geometry,
    so the pose is re-fitted with K known. Returns (R, t, rms Sampson px).
    """
    from scipy.optimize import least_squares

    hl = np.c_[uv_l, np.ones(len(uv_l))]
    hr = np.c_[uv_r, np.ones(len(uv_r))]
    Kl_inv, Kr_inv = np.linalg.inv(K_l), np.linalg.inv(K_r)
    # t parametrised by a rotation of the initial t (2 DoF tangent step)
    t0 = t / np.linalg.norm(t)
    a = np.cross(t0, [1.0, 0, 0] if abs(t0[0]) < 0.9 else [0, 1.0, 0])
    a /= np.linalg.norm(a)
    b = np.cross(t0, a)

    def unpack(x):
        Rx = rodrigues(x[:3]) @ R
        tx = t0 + x[3] * a + x[4] * b
        return Rx, tx / np.linalg.norm(tx)

    def sampson(xs):  # (k, 5) parameter vectors -> (k, n) signed Sampson distances
        F = np.stack([Kr_inv.T @ skew(tx) @ Rx @ Kl_inv for Rx, tx in map(unpack, xs)])  # (k, 3, 3)
        Fx, Ftx = hl @ F.transpose(0, 2, 1), hr @ F  # (k, n, 3)
        num = np.sum(hr * Fx, axis=2)
        return num / np.sqrt(Fx[..., 0] ** 2 + Fx[..., 1] ** 2 + Ftx[..., 0] ** 2 + Ftx[..., 1] ** 2)

    def resid(x):
        return sampson(x[None])[0]

    def jac(x):
        # scipy's forward differences ("2-point": the same steps), all five in one batch
        h = np.sqrt(np.finfo(float).eps) * np.where(x >= 0, 1.0, -1.0) * np.maximum(1.0, np.abs(x))
        dx = (x + h) - x
        f = sampson(np.vstack([x, x + np.diag(dx)]))  # (6, n)
        return ((f[1:] - f[0]) / dx[:, None]).T  # (n, 5)

    sol = least_squares(resid, np.zeros(5), jac=jac, loss="huber", f_scale=0.5, method="trf")
    Rx, tx = unpack(sol.x)
    return Rx, tx, float(np.sqrt(np.mean(resid(sol.x) ** 2)))

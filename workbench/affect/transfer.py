"""Transfer of an expression from the template to a fitted face (paper §3).

Transfer to a fitted face (both work in the fitted face's own template frame, reached with
the reconstruction's ``camera_from_template`` similarity, so any pose works):

* ``"percentage"`` (the paper's per-vertex percentage deformation). With ``W`` (n, 13) the
  region memberships (one-hot labels smoothed by three rounds of one-ring averaging so that
  scales vary continuously across region borders) and ``E_r`` (3,) the axis-aligned
  bounding-box extents of region ``r`` in the template frame, a vertex's local face
  dimensions are ``E_i = sum_r W_ir E_r``. The source displacement is expressed as a
  percentage ``p_i = 100 d_i / E_i`` (per axis) of the template's dimensions and re-scaled by
  the fitted face's own dimensions, ``d'_i = p_i E'_i / 100``; on the template itself
  ``E' = E`` and the targets come back exactly.
* ``"deformation"`` (deformation transfer, Sumner & Popović, "Deformation transfer for
  triangle meshes", SIGGRAPH 2004). Per source triangle the deformation gradient
  ``Q = V' V^-1`` with ``V = [e1, e2, n / sqrt(|n|)]`` (their 4th-vertex construction); the
  target vertices minimise ``sum_t a_t |(E'_t(x) - Q_t E_t) E_t^+|_F^2`` (``E_t``: the
  target's neutral edge matrix (3, 2), ``E_t^+`` its pseudo-inverse, so the residual is the
  difference of in-plane deformation gradients, ``a_t`` the area): a sparse least-squares
  Poisson system solved by LU of its normal equations, with *anchors* held at the target's
  neutral position: the rim vertices that the source expression does not move.

Frames: every input and output in one template-like frame (the fitted face reached with its
reconstruction's ``camera_from_template`` similarity), millimetres.
"""
from __future__ import annotations

import numpy as np

from workbench import _checks
from workbench.geometry import boundary_vertices, vertex_adjacency
from workbench.template import REGION_NAMES
from workbench.types import StageError

TRANSFER_METHODS = ("percentage", "deformation")
_SMOOTH_ROUNDS = 3       # one-ring averaging rounds of the region memberships (percentage transfer)


def _check_pair(source_neutral, source_target, target_neutral, faces):
    s0 = _checks.as_array(source_neutral, "source_neutral", (-1, 3))
    s1 = _checks.as_array(source_target, "source_target", (len(s0), 3))
    t0 = _checks.as_array(target_neutral, "target_neutral", (len(s0), 3))
    f = _checks.face_indices(faces, len(s0), vertices_name="source_neutral")
    return s0, s1, t0, f


def _neighbours(faces: np.ndarray, n: int):
    return vertex_adjacency(n, faces)


def region_dimensions(vertices, labels) -> np.ndarray:
    """(13, 3) axis-aligned bounding-box extents (mm) of each region of :data:`REGION_NAMES`.

    Regions with no vertex get NaN.
    """
    v = _checks.as_array(vertices, "vertices", (-1, 3))
    lab = _checks.as_array(labels, "labels", (len(v),), np.int64)
    out = np.full((len(REGION_NAMES), 3), np.nan)
    for r in range(len(REGION_NAMES)):
        m = lab == r
        if m.any():
            out[r] = v[m].max(0) - v[m].min(0)
    return out


def local_dimensions(vertices, faces, labels) -> np.ndarray:
    """(n, 3) per-vertex local face dimensions ``E_i = sum_r W_ir E_r`` (mm; module docstring)."""
    v = _checks.as_array(vertices, "vertices", (-1, 3))
    f = _checks.as_array(faces, "faces", (-1, 3), np.int64)
    lab = _checks.as_array(labels, "labels", (len(v),), np.int64)
    E = region_dimensions(v, lab)
    E = np.where(np.isfinite(E), np.maximum(E, 1e-6), 1.0)        # flat or empty regions: no division by 0
    W = np.zeros((len(v), len(REGION_NAMES)))
    W[np.arange(len(v)), lab] = 1.0
    A = _neighbours(f, len(v))
    deg = np.asarray(A.sum(1)).ravel()
    for _ in range(_SMOOTH_ROUNDS):
        W = 0.5 * W + 0.5 * (A @ W) / np.maximum(deg, 1)[:, None]
    W /= W.sum(1, keepdims=True)
    return W @ E


def percentage_transfer(source_neutral, source_target, target_neutral, faces, labels) -> np.ndarray:
    """Transfer an expression by per-vertex percentage deformation (paper §3).

    Parameters
    ----------
    source_neutral, source_target : (n, 3) float, template frame, mm
    target_neutral : (n, 3) float, the fitted face in its template frame (same connectivity)
    faces : (m, 3) int
    labels : (n,) int, region of each vertex (``template.labels``)

    Returns
    -------
    (n, 3) float64, the target with the expression, same frame as ``target_neutral``

    Examples
    --------
    >>> from workbench.template import load_template
    >>> t = load_template("full"); d = np.zeros_like(t.vertices_mm); d[4, 1] = 2.0
    >>> out = percentage_transfer(t.vertices_mm, t.vertices_mm + d, 1.5 * t.vertices_mm, t.faces, t.labels)
    >>> round(float(out[4, 1] - 1.5 * t.vertices_mm[4, 1]), 6)
    3.0
    """
    s0, s1, t0, f = _check_pair(source_neutral, source_target, target_neutral, faces)
    E_src = local_dimensions(s0, f, labels)
    E_tgt = local_dimensions(t0, f, labels)
    percent = 100.0 * (s1 - s0) / E_src                            # (n, 3) % of local dimensions
    return t0 + percent * E_tgt / 100.0


def _frames(v: np.ndarray, f: np.ndarray) -> np.ndarray:
    """(m, 3, 3) Sumner-Popović frames [e1, e2, n / sqrt(|n|)] as columns."""
    e1 = v[f[:, 1]] - v[f[:, 0]]
    e2 = v[f[:, 2]] - v[f[:, 0]]
    n = np.cross(e1, e2)
    n = n / np.sqrt(np.maximum(np.linalg.norm(n, axis=1, keepdims=True), 1e-300))
    return np.stack([e1, e2, n], axis=2)


def rim_vertices(faces, n: int) -> np.ndarray:
    """Sorted vertices on boundary edges (edges with one face)."""
    return boundary_vertices(faces)


def deformation_transfer(source_neutral, source_target, target_neutral, faces, anchors=None,
                         anchor_positions=None) -> np.ndarray:
    """Deformation transfer (Sumner & Popović 2004) as a sparse least-squares Poisson solve.

    Parameters
    ----------
    source_neutral, source_target : (n, 3) float, template frame, mm
    target_neutral : (n, 3) float, the target in the same frame convention, same connectivity
    faces : (m, 3) int, shared by all three
    anchors : (k,) int, optional
        Vertices held fixed. Default: rim vertices the source does not move (displacement
        below 1e-6 mm); if there are none, the least-moving vertex.
    anchor_positions : (k, 3) float, optional
        Where the anchors go; default their ``target_neutral`` position plus the source's
        displacement there (zero for the default anchors).

    Returns
    -------
    (n, 3) float64, the deformed target

    Raises
    ------
    StageError
        If the system is singular (the mesh has a component without an anchor).
    """
    import scipy.sparse as sp
    import scipy.sparse.linalg as spla

    s0, s1, t0, f = _check_pair(source_neutral, source_target, target_neutral, faces)
    n, m = len(s0), len(f)
    disp = np.linalg.norm(s1 - s0, axis=1)
    if anchors is None:
        rim = rim_vertices(f, n)
        anchors = rim[disp[rim] < 1e-6]
        if len(anchors) == 0:
            anchors = np.array([int(np.argmin(disp))])
    anchors = _checks.as_array(anchors, "anchors", (-1,), np.int64)
    if len(anchors) == 0 or anchors.min() < 0 or anchors.max() >= n:
        raise ValueError(f"anchors must be 1 or more vertex indices in [0, {n}); got {anchors.tolist()[:10]}")
    if anchor_positions is None:
        anchor_positions = t0[anchors] + (s1 - s0)[anchors]
    xa = _checks.as_array(anchor_positions, "anchor_positions", (len(anchors), 3))

    Vs, Vd = _frames(s0, f), _frames(s1, f)
    Q = Vd @ np.linalg.inv(Vs)                                     # (m, 3, 3) source gradients
    Et = _frames(t0, f)[:, :, :2]                                  # (m, 3, 2) target edges
    G = np.linalg.inv(np.einsum("mki,mkj->mij", Et, Et))           # (m, 2, 2) (E^T E)^-1
    L = np.linalg.cholesky(G)                                      # (m, 2, 2), L L^T = (E^T E)^-1
    area = 0.5 * np.linalg.norm(np.cross(Et[:, :, 0], Et[:, :, 1]), axis=1)
    sw = np.sqrt(area)[:, None]                                    # (m, 1)
    # residual (E'(x) - Q E) L, one row per (triangle, column c)
    rows, cols, vals = [], [], []
    rhs = np.einsum("mij,mjk,mkc->mci", Q, Et, L) * sw[:, :, None]  # (m, 2, 3)
    for c in range(2):
        r = 2 * np.arange(m) + c
        a, b = L[:, 0, c] * sw[:, 0], L[:, 1, c] * sw[:, 0]
        rows += [r, r, r]
        cols += [f[:, 1], f[:, 2], f[:, 0]]
        vals += [a, b, -(a + b)]
    A = sp.csr_matrix((np.concatenate(vals), (np.concatenate(rows), np.concatenate(cols))), shape=(2 * m, n))
    b = rhs.reshape(2 * m, 3)
    free = np.setdiff1d(np.arange(n), anchors)
    Af, Ac = A[:, free], A[:, anchors]
    rhs_f = b - Ac @ xa
    M = (Af.T @ Af).tocsc()
    try:
        lu = spla.splu(M)
        xf = lu.solve(np.asarray(Af.T @ rhs_f))
    except RuntimeError as exc:
        raise StageError("affect", f"deformation transfer system ({len(free)} free vertices, {len(anchors)} "
                         f"anchors) is singular: {exc}") from exc
    if not np.all(np.isfinite(xf)):
        raise StageError("affect", f"deformation transfer gave non-finite vertices ({len(anchors)} anchors)")
    out = np.empty((n, 3))
    out[free] = xf
    out[anchors] = xa
    return out


def transfer(source_neutral, source_target, target_neutral, faces, labels, method: str = "percentage") -> np.ndarray:
    """Transfer with ``method`` in :data:`TRANSFER_METHODS` (all in one template-like frame)."""
    _checks.check_choice(method, "method", TRANSFER_METHODS)
    if method == "percentage":
        return percentage_transfer(source_neutral, source_target, target_neutral, faces, labels)
    return deformation_transfer(source_neutral, source_target, target_neutral, faces)

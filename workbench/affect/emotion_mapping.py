"""The tracker's emotion mapping: six emotion weights from the basis intensities of a frame
(``workbench.affect.tracking``, module docstring step 4).

Each emotion is a prototype in the basis: ``q_e`` (k intensities), the library's own EMFACS
recipe or one learned on the dev videos by ``pipelines/learn_track_mapping.py`` into
:data:`MAPPING_FILE` (package data). A frame's weights are the ``w >= 0`` with
``sum(w) <= 1`` (an interpolation between the neutral face and the emotions, :func:`blend_weights`)
whose displacement ``sum_e w_e sum_k q_ek A_k`` best explains the frame's, ``sum_k a_k A_k``, on the
person's landmarks (bounded least squares in the metric of the person's own fields ``A_k``,
:func:`displacement_metric`), with ``a`` the intensities relative to the person's neutral.
Compared in millimetres of the face, not intensity by intensity: AUs that move the same points
(the lip AUs) trade intensity between frames and people, which a map on the intensities
themselves learned as rules of one person and missed on another.
The file names the basis it was learned on by a fingerprint and is ignored, with a warning, when
the basis has changed.
"""
from __future__ import annotations

import json
import logging
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from workbench import _checks
from workbench.affect.library import EMOTION_NAMES

log = logging.getLogger("workbench")

EMOTIONS = EMOTION_NAMES[1:]        # the stream's channel order (telepresence.EMOTIONS)
MAPPING_FILE = Path(__file__).resolve().parent / "track_mapping.json"


@dataclass(frozen=True, eq=False)
class Mapping:
    """Emotion weights from intensities by bounded least squares on emotion prototypes (:func:`blend_weights`).

    prototypes : (k, 6) each emotion's basis intensities (a column per emotion), or None = the
                 library's recipes (``PersonModel.prototypes``)
    """

    prototypes: np.ndarray | None
    source: str

    def weights(self, intensities, library_prototypes, metric) -> np.ndarray:
        """(6,) weights of ``intensities`` (k,) relative to the neutral face, each in [0, 1] and
        summing to at most 1; ``metric`` (k, k): :func:`displacement_metric` of the person's fields."""
        Q = library_prototypes if self.prototypes is None else self.prototypes
        L = np.asarray(metric, float)
        return blend_weights(L @ Q, L @ np.asarray(intensities, float))


def blend_weights(M, b) -> np.ndarray:
    """argmin ``|M w - b|`` over ``w >= 0``, ``sum(w) <= 1``: the weights of an interpolation between
    the neutral face and the emotions (the paper's blends; the scanned model's weights sum to at
    most 1 too), the neutral taking ``1 - sum(w)``. Bounded least squares (BVLS) on [0, 1] first;
    when its weights sum past 1 (a displacement explained by several emotions at once, e.g. a
    turned smile read as happy + sad + surprise) the constraint is active at the optimum (the
    problem is convex), and ``w >= 0``, ``sum(w) = 1`` is solved by NNLS with the sum as a heavily
    weighted row (the method of weighting, Van Loan 1985; the sum then lies within 1e-6 of 1; the
    bounds w <= 1 follow). On the dev videos, cross-validated, against the box alone: clear-frame
    accuracy 88.5 / 72.8 % -> 89.4 / 76.3 %, correlation median 0.90 / 0.96 -> 0.91 / 0.96 (sad
    0.42 / 0.57 -> 0.53 / 0.63, anger 0.24 -> 0.56 on subject_01); the sum was active on 46 % of
    the frames."""
    from scipy.optimize import lsq_linear, nnls

    M = np.asarray(M, float)
    b = np.asarray(b, float)
    w = np.clip(lsq_linear(M, b, bounds=(0.0, 1.0), method="bvls").x, 0.0, 1.0)
    if w.sum() <= 1.0 + 1e-9:
        return w
    n = M.shape[1]
    mu = 1e3 * max(1.0, float(np.linalg.norm(M)))
    w = nnls(np.vstack([M, np.full((1, n), mu)]), np.r_[b, mu], maxiter=50 * n)[0]
    return np.clip(w / max(1.0, w.sum()), 0.0, 1.0)


def displacement_metric(basis_mm) -> np.ndarray:
    """(k, k) upper-triangular ``L`` with ``L^T L = G``, ``G_kl = sum_i A_k(i) . A_l(i)`` over the
    fields' points (mm^2): ``|L a|`` is the displacement ``sum_k a_k A_k`` in mm (root sum of
    squares). ``basis_mm``: (k, m, 3) fields at the landmarks the fit uses."""
    A = np.asarray(basis_mm, float)
    A = A.reshape(len(A), -1)
    G = A @ A.T
    G += np.eye(len(G)) * 1e-9 * max(np.trace(G), 1e-12)         # fields that coincide stay solvable
    return np.linalg.cholesky(G).T


def load_mapping(person, path: Path | None = MAPPING_FILE, basis: str = "au") -> Mapping:
    """The learned prototypes of ``path`` if they were learned on this basis (fingerprint), else the
    library's recipes (a warning says why). ``person``: a ``tracking.PersonModel`` (its
    ``fingerprint`` and ``basis_names``)."""
    if path is None:
        return Mapping(None, "library prototypes (no mapping requested)")
    path = Path(path)
    if not path.is_file():
        log.warning("track: %s is missing; emotion weights from the library's prototypes "
                    "(learn one with python pipelines/learn_track_mapping.py)", path.name)
        return Mapping(None, f"library prototypes ({path.name} missing)")
    d = json.loads(path.read_text())
    if d.get("basis") != basis or d.get("fingerprint") != person.fingerprint or \
            tuple(d.get("basis_names", ())) != tuple(person.basis_names) or "prototypes" not in d:
        log.warning("track: %s was learned on another emotion basis or by an older tracker (fingerprint %s, "
                    "now %s); emotion weights from the library's prototypes: re-learn it with "
                    "python pipelines/learn_track_mapping.py", path.name, d.get("fingerprint"), person.fingerprint)
        return Mapping(None, f"library prototypes ({path.name} is for another basis)")
    k = len(person.basis_names)
    try:
        Q = np.array([d["prototypes"][e] for e in EMOTIONS], float).T
    except (KeyError, TypeError, ValueError) as exc:
        raise ValueError(f"{path}: 'prototypes' must give {k} numbers for each of {', '.join(EMOTIONS)}") from exc
    if Q.shape != (k, len(EMOTIONS)) or not np.all(np.isfinite(Q)):
        raise ValueError(f"{path}: 'prototypes' must give {k} finite numbers for each of {', '.join(EMOTIONS)}")
    return Mapping(Q, f"learned ({path.name}, {d.get('learned_on', '?')})")


def learn_mapping(intensities, truth_weights) -> np.ndarray:
    """(k, 6) prototypes: least squares of the intensities (T, k), relative to the neutral face,
    on the true weights (T, 6), ``a = W Q^T``; the true weights must show every emotion."""
    A = np.asarray(intensities, float)
    W = _checks.as_array(truth_weights, "truth_weights", (len(A), len(EMOTIONS)))
    if np.linalg.matrix_rank(W) < len(EMOTIONS):
        raise ValueError("learn_mapping: the true weights do not show every emotion independently "
                         f"(rank {np.linalg.matrix_rank(W)} of {len(EMOTIONS)}); use videos that show all six")
    return np.linalg.lstsq(W, A, rcond=None)[0].T


def prototype_agreement(intensities, truth_weights, metrics, rotations=None) -> dict:
    """How far each emotion's prototype is the same on different people (the scanned model's
    expressions are the same on everyone, so disagreement is what the tracker sees differently).

    Per person ``i`` (lists, one entry each): intensities (T_i, k), true weights (T_i, 6), the
    person's :func:`displacement_metric` (k, k) and optionally the true head rotation vectors
    (T_i, 3, rad). Returns emotion -> ``size_mm`` (each person's own prototype, root sum of
    squares of its displacement over the landmarks), ``cosine`` (the smallest over pairs of people
    and over both of their metrics: 1 = the same displacement), and with rotations
    ``size_without_turn_mm``: the prototype learned beside a linear response to the rotation
    (``a = W Q^T + r N^T``), i.e. what is left of it once the turns the emotion was shown at
    are taken out."""
    n = len(intensities)
    if not (n == len(truth_weights) == len(metrics)) or (rotations is not None and len(rotations) != n):
        raise ValueError("prototype_agreement: one intensities, truth_weights, metrics (and rotations) entry per person")
    Qs = [learn_mapping(a, w) for a, w in zip(intensities, truth_weights)]
    Qr = []
    if rotations is not None:
        for a, w, r in zip(intensities, truth_weights, rotations):
            X = np.c_[np.asarray(w, float), _checks.as_array(r, "rotations", (len(w), 3))]
            Qr.append(np.linalg.lstsq(X, np.asarray(a, float), rcond=None)[0][:len(EMOTIONS)].T)
    L = [np.asarray(m, float) for m in metrics]
    out = {}
    for k, e in enumerate(EMOTIONS):
        cos = [1.0]
        for i in range(n):
            for j in range(i + 1, n):
                for M in (L[i], L[j]):
                    p, q = M @ Qs[i][:, k], M @ Qs[j][:, k]
                    cos.append(float(p @ q / max(np.linalg.norm(p) * np.linalg.norm(q), 1e-12)))
        entry = {"size_mm": [round(float(np.linalg.norm(L[i] @ Qs[i][:, k])), 2) for i in range(n)],
                 "cosine": round(min(cos), 3)}
        if Qr:
            entry["size_without_turn_mm"] = [round(float(np.linalg.norm(L[i] @ Qr[i][:, k])), 2) for i in range(n)]
        out[e] = entry
    return out

"""workbench.affect.emotion_mapping: how the people's own prototypes agree."""
from __future__ import annotations

import numpy as np
import pytest

from workbench.affect import emotion_mapping as em


def test_prototype_agreement_finds_the_emotion_two_people_show_differently_and_the_turn_in_it():
    """Two people with the same prototypes but for sad (another direction on person 2); person 1's
    anger was shown turned, so its learned prototype carries the turn's response, which the
    rotation term takes out."""
    rng = np.random.default_rng(5)
    k, T = 6, 400
    L = [em.displacement_metric(rng.normal(0, 1, (k, 40, 3))) for _ in range(2)]
    Q = rng.normal(0, 0.5, (k, 6))
    N = rng.normal(0, 2.0, (k, 3))                                # intensities per rad of turn
    A, W, R = [], [], []
    for p in range(2):
        Wp = rng.uniform(0, 1, (T, 6)) * (rng.uniform(0, 1, (T, 6)) > 0.6)
        r = rng.normal(0, 0.05, (T, 3))
        if p == 0:
            r[:, 1] += 0.3 * Wp[:, 4]                             # turned by 0.3 rad while angry
        Qp = Q.copy()
        if p == 1:                                            # sad: a direction at right angles to person 1's
            v = rng.normal(0, 0.5, k)
            u = L[1] @ Q[:, 1]
            Qp[:, 1] = np.linalg.solve(L[1], L[1] @ v - (L[1] @ v @ u) / (u @ u) * u)
        A.append(Wp @ Qp.T + r @ N.T + rng.normal(0, 0.005, (T, k)))
        W.append(Wp)
        R.append(r)
    ag = em.prototype_agreement(A, W, L, R)
    assert set(ag) == set(em.EMOTIONS)
    assert ag["sad"]["cosine"] < 0.1 and all(ag[e]["cosine"] > 0.9 for e in ("happy", "fear", "disgust", "surprise"))
    clean = np.linalg.norm(L[0] @ Q[:, 4])
    assert abs(ag["anger"]["size_without_turn_mm"][0] - clean) < 0.05 * clean      # the turn taken out
    assert abs(ag["anger"]["size_mm"][0] - clean) > 0.2 * clean                    # learned with it
    assert "size_without_turn_mm" not in em.prototype_agreement(A, W, L)["happy"]
    with pytest.raises(ValueError, match="one intensities"):
        em.prototype_agreement(A, W, L[:1])


def test_blend_weights_are_an_interpolation():
    """Weights sum to at most 1 (neutral takes the rest): inside that, the box solution; two emotions
    asked for at 0.8 each split the one unit between them; the optimum on the simplex face."""
    from scipy.optimize import lsq_linear

    rng = np.random.default_rng(3)
    M = rng.normal(0, 1, (60, 6))
    b = M @ np.array([0.3, 0.0, 0.2, 0.0, 0.1, 0.0])
    np.testing.assert_allclose(em.blend_weights(M, b), lsq_linear(M, b, bounds=(0, 1)).x, atol=1e-9)
    E = np.zeros((60, 6))
    E[:6, :6] = 10.0 * np.eye(6)                                   # orthogonal emotions of equal size
    w = em.blend_weights(E, E @ np.array([0.8, 0.8, 0, 0, 0, 0]))
    np.testing.assert_allclose(w, [0.5, 0.5, 0, 0, 0, 0], atol=1e-5)
    b = M @ np.array([0.9, 0.7, 0.0, 0.4, 0.0, 0.0]) + rng.normal(0, 0.05, 60)
    w = em.blend_weights(M, b)
    box = lsq_linear(M, b, bounds=(0, 1)).x
    assert box.sum() > 1.5 and abs(w.sum() - 1.0) < 1e-5 and w.min() >= 0.0
    # no point of the simplex face does better (a dense random sample of it)
    cand = rng.dirichlet(np.ones(6) * 0.5, 20000)
    best = np.min(np.sum((cand @ M.T - b) ** 2, axis=1))
    assert np.sum((M @ w - b) ** 2) <= best + 1e-6

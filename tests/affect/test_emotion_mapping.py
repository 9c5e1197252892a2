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

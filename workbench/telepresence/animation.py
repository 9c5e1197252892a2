"""The scripted performance that the telepresence measurement plays: every emotion of the
library and three blends, held and eased, with a slow head motion."""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from workbench import _checks

from workbench.telepresence.receiver import EMOTIONS


@dataclass(frozen=True, eq=False)
class Animation:
    """A scripted performance.

    weights   : (T, 6) float64 on [0, 1], emotions of :data:`EMOTIONS`
    pose_deg  : (T, 3) float64, yaw, pitch, roll (deg)
    states    : tuple of T names of the scripted state each frame belongs to
    """

    fps: int
    weights: np.ndarray
    pose_deg: np.ndarray
    states: tuple

    def __post_init__(self):
        _checks.set_readonly(self, "weights", (-1, len(EMOTIONS)))
        _checks.set_readonly(self, "pose_deg", (len(self.weights), 3))

    @property
    def n_frames(self) -> int:
        return len(self.weights)

    @property
    def duration_s(self) -> float:
        return self.n_frames / self.fps


# every emotion of the library and three blends; each held, then eased into the next
SCRIPT = (
    ("neutral", {}),
    ("happy", {"happy": 1.0}),
    ("happy + surprise", {"happy": 0.5, "surprise": 0.5}),
    ("surprise", {"surprise": 1.0}),
    ("fear", {"fear": 1.0}),
    ("fear + sad", {"fear": 0.4, "sad": 0.6}),
    ("sad", {"sad": 1.0}),
    ("disgust", {"disgust": 1.0}),
    ("anger + disgust", {"anger": 0.6, "disgust": 0.4}),
    ("anger", {"anger": 1.0}),
    ("neutral", {}),
)


def scripted_animation(fps: int = 25, hold_s: float = 0.6, ease_s: float = 0.5, head_motion: bool = True) -> Animation:
    """The measurement animation: :data:`SCRIPT`'s states, each held ``hold_s`` then eased
    (smoothstep) over ``ease_s`` into the next, with a slow head motion (yaw +-8, pitch +-4,
    roll +-2 deg, incommensurate periods). At the defaults: 11.4 s, 285 frames at 25 fps.

    Examples
    --------
    >>> a = scripted_animation()
    >>> a.n_frames, a.duration_s, {n for n, _ in SCRIPT} <= set(a.states)
    (285, 11.4, True)
    """
    if fps < 1 or hold_s < 0 or ease_s <= 0:
        raise ValueError(f"need fps >= 1, hold_s >= 0, ease_s > 0; got {fps}, {hold_s}, {ease_s}")
    keys = [np.array([w.get(e, 0.0) for e in EMOTIONS]) for _, w in SCRIPT]
    rows, states = [], []
    n_hold, n_ease = int(round(hold_s * fps)), int(round(ease_s * fps))
    for i, (name, _) in enumerate(SCRIPT):
        rows += [keys[i]] * n_hold
        states += [name] * n_hold
        if i + 1 < len(SCRIPT):
            for j in range(n_ease):
                x = (j + 1) / (n_ease + 1)
                s = x * x * (3 - 2 * x)
                rows.append((1 - s) * keys[i] + s * keys[i + 1])
                states.append(f"{name} -> {SCRIPT[i + 1][0]}")
    w = np.array(rows)
    t = np.arange(len(w)) / fps
    if head_motion:
        pose = np.stack([8.0 * np.sin(2 * np.pi * t / 5.0), 4.0 * np.sin(2 * np.pi * t / 3.7 + 0.5),
                         2.0 * np.sin(2 * np.pi * t / 7.3 + 1.0)], axis=1)
    else:
        pose = np.zeros((len(w), 3))
    return Animation(int(fps), w, pose, tuple(states))

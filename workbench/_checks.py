"""Shape and dtype validators shared by the stage modules (private)."""
from __future__ import annotations

import numpy as np


def as_array(value, name: str, shape: tuple, dtype=np.float64) -> np.ndarray:
    """Return ``value`` as a read-only array of ``dtype`` with ``shape`` (-1 = any length).

    Raises ValueError naming ``name`` with the expected and actual shapes, and on NaN/inf.
    """
    arr = np.array(value, dtype=dtype, copy=True)
    if arr.ndim != len(shape) or any(s != -1 and s != a for s, a in zip(shape, arr.shape)):
        want = "(" + ", ".join("n" if s == -1 else str(s) for s in shape) + ")"
        raise ValueError(f"{name} must have shape {want}; got {tuple(arr.shape)}")
    if np.issubdtype(arr.dtype, np.floating) and not np.all(np.isfinite(arr)):
        raise ValueError(f"{name} contains NaN or infinite values")
    arr.setflags(write=False)
    return arr


def set_readonly(obj, field: str, shape: tuple, dtype=np.float64) -> None:
    """Validate ``obj.field`` and replace it by a read-only copy (for frozen dataclasses)."""
    object.__setattr__(obj, field, as_array(getattr(obj, field), field, shape, dtype))


def check_choice(value: str, name: str, choices) -> str:
    if value not in choices:
        raise ValueError(f"{name} must be one of {sorted(choices)}; got {value!r}")
    return value


def face_indices(faces, n_vertices: int, faces_name: str = "faces", vertices_name: str = "vertices",
                 allow_empty: bool = False) -> np.ndarray:
    """Validate (m, 3) integer triangle corners indexing ``n_vertices`` points (m >= 1 unless
    ``allow_empty``); returns them read-only int64, or a ValueError naming the argument."""
    raw = np.asarray(faces)
    if raw.size and not np.issubdtype(raw.dtype, np.integer):
        raise ValueError(f"{faces_name} must hold integer vertex indices; got dtype {raw.dtype}")
    f = as_array(raw, faces_name, (-1, 3), dtype=np.int64)
    if len(f) == 0:
        if allow_empty:
            return f
        raise ValueError(f"{faces_name} must hold at least one triangle; got shape (0, 3)")
    lo, hi = int(f.min()), int(f.max())
    if lo < 0 or hi >= n_vertices:
        raise ValueError(f"{faces_name} indices must lie in [0, {n_vertices}); got range [{lo}, {hi}] "
                         f"({vertices_name} has {n_vertices} rows)")
    return f


def triangle_mesh(vertices, faces, vertices_name: str = "vertices", faces_name: str = "faces"):
    """Validate a triangle mesh: (n, 3) float vertices, (m >= 1, 3) integer faces indexing them.

    Returns read-only (vertices float64, faces int64); ValueError naming the argument otherwise.
    """
    vertices = as_array(vertices, vertices_name, (-1, 3))
    return vertices, face_indices(faces, len(vertices), faces_name, vertices_name)

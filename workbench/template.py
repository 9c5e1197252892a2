"""The parametric face template: mesh, regions, key points and bounded deformation fields.

The template deforms as ``N = P + sum_i alpha_i d_i`` with ``-1 <= alpha_i <= 1`` (paper §2.7).
Frame: the template's own (x = subject's left, y up, z toward the viewer), millimetres,
vertex i = MediaPipe landmark i for the full template. Files live in ``meshes/`` and are made by
``pipelines/build_template.py`` (see ``meshes/README.md`` for the schema).
"""
from __future__ import annotations

import json
from dataclasses import dataclass
from functools import cached_property, lru_cache
from pathlib import Path

import numpy as np

from workbench import _checks
from workbench.mesh import Topology

MESHES_DIR = Path(__file__).resolve().parent / "meshes"  # package data: workbench/meshes/
TEMPLATE_VARIANTS = ("full", "paper")

REGION_NAMES = (
    "forehead", "left_brow", "right_brow", "left_eye", "right_eye", "nose",
    "left_cheek", "right_cheek", "upper_lip", "lower_lip", "chin", "left_jaw", "right_jaw",
)


@dataclass(frozen=True, eq=False)
class Parameter:
    """One bounded deformation parameter.

    vertex_indices   : (k,) int64, the vertices it moves (its region plus a falloff band)
    displacements_mm : (k, 3) float64, d_i at alpha = 1 for those vertices (template frame, mm)
    """

    name: str
    vertex_indices: np.ndarray
    displacements_mm: np.ndarray
    description: str
    source: str

    def __post_init__(self):
        _checks.set_readonly(self, "vertex_indices", (-1,), np.int64)
        _checks.set_readonly(self, "displacements_mm", (len(self.vertex_indices), 3))


@dataclass(frozen=True, eq=False)
class Template:
    """The face template.

    vertices_mm   : (n, 3) float64, template frame, mm
    faces         : (m, 3) int64, counter-clockwise seen from outside the face
    uvs           : (n, 2) float64, texture coordinates with v measured DOWN from the image top
    labels        : (n,) int64, index into :data:`REGION_NAMES`
    key_points    : name -> vertex index, for the five alignment points (subject's sides)
    full_index    : (n,) int64, the full-template vertex of each vertex (identity for "full")
    """

    variant: str
    vertices_mm: np.ndarray
    faces: np.ndarray
    uvs: np.ndarray
    labels: np.ndarray
    key_points: dict
    parameters: tuple
    full_index: np.ndarray

    def __post_init__(self):
        n = len(self.vertices_mm)
        _checks.set_readonly(self, "vertices_mm", (-1, 3))
        object.__setattr__(self, "faces", _checks.face_indices(self.faces, n, vertices_name="vertices_mm"))
        _checks.set_readonly(self, "uvs", (n, 2))
        _checks.set_readonly(self, "labels", (n,), np.int64)
        _checks.set_readonly(self, "full_index", (n,), np.int64)

    @property
    def n_vertices(self) -> int:
        return len(self.vertices_mm)

    @cached_property
    def topology(self):
        """The faces' :class:`workbench.mesh.Topology` (edges, boundary), built once."""
        return Topology(self.faces, self.n_vertices)

    @property
    def parameter_names(self) -> tuple[str, ...]:
        return tuple(p.name for p in self.parameters)

    def key_point_array(self, names) -> np.ndarray:
        """(k, 3) template-frame mm positions of the named key points, in the given order."""
        return self.vertices_mm[[self.key_points[n] for n in names]]

    def region_mask(self, region: str) -> np.ndarray:
        _checks.check_choice(region, "region", REGION_NAMES)
        return self.labels == REGION_NAMES.index(region)

    def basis(self) -> np.ndarray:
        """(n, 3, p) float64: d_i of every parameter as a dense per-vertex field (mm)."""
        D = np.zeros((self.n_vertices, 3, len(self.parameters)))
        for i, p in enumerate(self.parameters):
            D[p.vertex_indices, :, i] = p.displacements_mm
        return D

    def deform(self, alpha) -> np.ndarray:
        """Vertices (n, 3) mm of P + sum alpha_i d_i; alpha must lie in [-1, 1]."""
        a = _checks.as_array(alpha, "alpha", (len(self.parameters),))
        if np.any(np.abs(a) > 1 + 1e-12):
            raise ValueError(f"alpha must lie in [-1, 1]; got range [{a.min():.3f}, {a.max():.3f}]")
        return self.vertices_mm + self.basis() @ a


# ----------------------------------------------------------------------------- file format


def template_to_json(t: Template) -> dict:
    """The ``meshes/template_<variant>.json`` document (deterministic, rounded to 1e-4 mm)."""
    r = lambda a, k=4: np.round(np.asarray(a, float), k).tolist()  # noqa: E731
    return {
        "schema": "workbench face template v1",
        "variant": t.variant,
        "units": "mm",
        "frame": "template: x = subject's left, y up, z toward the viewer (MediaPipe canonical face axes)",
        "index_base": 0,
        "uv_convention": "u right, v DOWN from the top of the texture image (v = 1 - v_obj)",
        "vertices_mm": r(t.vertices_mm),
        "faces": t.faces.tolist(),
        "uvs": r(t.uvs, 6),
        "region_names": list(REGION_NAMES),
        "labels": t.labels.tolist(),
        "key_points": dict(t.key_points),
        "full_index": t.full_index.tolist(),
        "parameters": [
            {"name": p.name, "bounds": [-1.0, 1.0], "description": p.description, "source": p.source,
             "vertex_indices": p.vertex_indices.tolist(), "displacements_mm": r(p.displacements_mm)}
            for p in t.parameters
        ],
    }


def template_from_json(d: dict, path: Path | str = "<template>") -> Template:
    try:
        params = tuple(
            Parameter(p["name"], np.array(p["vertex_indices"], np.int64), np.array(p["displacements_mm"], float),
                      p["description"], p["source"])
            for p in d["parameters"]
        )
        if tuple(d["region_names"]) != REGION_NAMES:
            raise ValueError(f"region_names {d['region_names']} differ from {list(REGION_NAMES)}")
        return Template(d["variant"], np.array(d["vertices_mm"], float), np.array(d["faces"], np.int64),
                        np.array(d["uvs"], float), np.array(d["labels"], np.int64), dict(d["key_points"]),
                        params, np.array(d["full_index"], np.int64))
    except (KeyError, TypeError, ValueError) as exc:
        raise ValueError(f"{path}: not a valid template file ({exc})") from exc


@lru_cache(maxsize=4)
def load_template(variant: str = "full", meshes_dir: Path | None = None) -> Template:
    """Load ``meshes/template_<variant>.json`` ("full": 468 vertices, "paper": about 185)."""
    _checks.check_choice(variant, "variant", TEMPLATE_VARIANTS)
    path = Path(meshes_dir or MESHES_DIR) / f"template_{variant}.json"
    if not path.is_file():
        raise FileNotFoundError(f"{path}: template file is missing; regenerate it with "
                                "`python pipelines/build_template.py`")
    return template_from_json(json.loads(path.read_text()), path)

"""The public API in Open3D terms: capture -> textured TriangleMesh and PointCloud -> emotions, smoothing, quality.

Re-exported by ``workbench/__init__.py``; every function is a thin reading of the stages (the
same calls as the pipelines in ``workbench/cli/``), converting at the boundary with
:func:`workbench.geometry.to_open3d` / :func:`~workbench.geometry.from_open3d`. Nothing here
writes files, prints or changes the environment.
"""
from __future__ import annotations

from dataclasses import dataclass, fields
from pathlib import Path

import numpy as np

__all__ = ["Reconstructed", "MeshQuality", "read_capture", "reconstruct", "animate", "smooth", "mesh_quality"]


def read_capture(path):
    """Read and validate a capture folder (``left.png``, ``right.png``, ``calib.json``, ``landmarks.json``).

    ``path`` may also be a folder holding ``capture/`` (the bundled ``samples/sample_capture``).
    Returns a :class:`workbench.io.Capture`; raises :class:`workbench.io.CaptureError`.
    """
    from workbench import io

    return io.read_capture(Path(path))


@dataclass(frozen=True, eq=False)
class Reconstructed:
    """A reconstruction as Open3D geometry, with the numpy-level result kept.

    mesh    : open3d.geometry.TriangleMesh, left-camera frame (OpenCV: x right, y down, z forward),
              mm, template vertex order and connectivity, vertex normals; with a texture,
              ``triangle_uvs`` (v down from the top row) and ``textures[0]`` (the bake, RGB uint8)
    points  : open3d.geometry.PointCloud, the sparse corners, same frame and unit, left-image colours
    result  : workbench.pipeline.Reconstruction (numpy arrays, fit, alignment, timings)
    capture : workbench.io.Capture it came from
    texture : workbench.texture.texturing.TexturedMesh or None (``texture=False``)
    """

    mesh: object
    points: object
    result: object
    capture: object
    texture: object = None

    @property
    def vertices_cam_mm(self) -> np.ndarray:
        """(n, 3) float64 fitted vertices, left-camera frame, mm (read-only view of ``result``)."""
        return self.result.vertices_cam_mm

    @property
    def faces(self) -> np.ndarray:
        """(m, 3) int64 template faces."""
        return self.result.template.faces


def reconstruct(capture, *, matcher: str = "relaxation", fit: str = "fine", template: str = "full",
                landmarks: str | None = None, texture: bool = True) -> Reconstructed:
    """Reconstruct a textured face from a capture, with the options and defaults of ``workbench reconstruct``.

    Parameters
    ----------
    capture : workbench.io.Capture, or a capture folder (str / Path)
    matcher : "svd", "relaxation" or "sift"
    fit : "none", "paper", "joint" or "fine"
    template : "full" (468 vertices) or "paper" (186)
    landmarks : "file", "auto" or None; a folder is read with the capture's landmarks.json
        (``"file"``), or with automatically found key points (``"auto"``, needs
        ``pip install 'workbench[auto]'``); None = file when there is one, else auto.
        A Capture already holds its key points: then only None or "file" are accepted.
    texture : bake the texture (both views where the rig has a pose, within the skin masks)

    Returns
    -------
    Reconstructed

    Raises StageError when the data cannot support a stage, CaptureError for a malformed capture.
    """
    from workbench import _checks, io
    from workbench.pipeline import build_config, reconstruct as _reconstruct
    from workbench.geometry import to_open3d, to_open3d_points

    from workbench.fit.deformation import FIT_MODES
    from workbench.stereo.matching import METHODS
    from workbench.template import TEMPLATE_VARIANTS

    _checks.check_choice(matcher, "matcher", METHODS)
    _checks.check_choice(fit, "fit", FIT_MODES)
    _checks.check_choice(template, "template", TEMPLATE_VARIANTS)
    if landmarks is not None:
        _checks.check_choice(landmarks, "landmarks", ("file", "auto"))
    if isinstance(capture, (str, Path)):
        from workbench.pipeline import read_capture_landmarks

        capture, _ = read_capture_landmarks(Path(capture), landmarks)
    elif not isinstance(capture, io.Capture):
        raise TypeError(f"capture must be a workbench.io.Capture or a capture folder; got {type(capture).__name__}")
    elif landmarks == "auto":
        raise ValueError("landmarks='auto' needs a capture folder, not a Capture (which holds its key points)")
    rec = _reconstruct(capture, build_config(matcher, fit, template))
    tm = None
    if texture:
        from workbench.texture.texturing import texture_reconstruction

        tm = texture_reconstruction(rec, capture)
    mesh = to_open3d(rec.vertices_cam_mm, rec.template.faces,
                     uvs=None if tm is None else tm.uvs, texture_rgb=None if tm is None else tm.texture_rgb)
    points = to_open3d_points(rec.points_cam_mm, rec.sparse.colors_rgb)
    return Reconstructed(mesh, points, rec, capture, tm)


def animate(rec: Reconstructed, emotion, weight: float = 1.0, *, method: str = "percentage"):
    """The fitted face showing an emotion (or a blend), as a TriangleMesh in the camera frame, mm.

    Parameters
    ----------
    rec : Reconstructed
    emotion : str, one of ``workbench.affect.EMOTION_NAMES``, or dict name -> weight (a blend)
    weight : float, 0 = neutral, 1 = the full prototype (only with a name)
    method : "percentage" (the paper's transfer) or "deformation" (Sumner & Popović)

    The mesh keeps the reconstruction's connectivity, UVs and texture, with new vertex normals.
    """
    from workbench.affect.library import EMOTION_NAMES, blend, emotion_frames, load_library
    from workbench.geometry import to_open3d

    if isinstance(emotion, str):
        weights = {emotion: weight}
    elif isinstance(emotion, dict):
        weights = dict(emotion)
    else:
        raise TypeError(f"emotion must be a name or a dict name -> weight; got {type(emotion).__name__}")
    unknown = sorted(set(weights) - set(EMOTION_NAMES))
    if unknown:
        raise ValueError(f"emotion must be among {list(EMOTION_NAMES)}; got {unknown}")
    r = rec.result
    frames = emotion_frames(load_library(r.template.variant), r.template, r.vertices_cam_mm,
                            r.fit.cam_from_template, method, emotions=sorted(set(weights) | {"neutral"}))
    v = blend(frames["neutral"], frames, weights)
    tm = rec.texture
    return to_open3d(v, r.template.faces, uvs=None if tm is None else tm.uvs,
                     texture_rgb=None if tm is None else tm.texture_rgb)


def smooth(mesh, method: str = "loop", iterations: int = 1):
    """Subdivide (``loop``, ``ls3loop``, ``butterfly``) or fair (``taubin``, ``hclaplacian``) a mesh.

    ``mesh``: TriangleMesh or (V, F). Subdivision runs ``iterations`` 1-to-4 splits; fairing
    ``10 * iterations`` steps, as ``workbench smooth`` does. Per-vertex UVs of a template mesh
    are carried (the mesh's texture too). Returns a new TriangleMesh.
    """
    from workbench.geometry import as_arrays, to_open3d
    from workbench.surface import smoothing

    v, f = as_arrays(mesh)
    uvs, tex = _vertex_uvs(mesh, f)
    valid = tuple(smoothing.METHODS) + tuple(smoothing.FAIRING_METHODS)
    if method not in valid:
        raise ValueError(f"method must be one of {list(valid)}; got {method!r}")
    if method in smoothing.METHODS:
        r = smoothing.subdivide(v, f, method, iterations, uvs=uvs)
        return to_open3d(r.vertices, r.faces, uvs=r.uvs, texture_rgb=tex if r.uvs is not None else None)
    r = smoothing.fair(v, f, method, 10 * iterations)
    return to_open3d(r.vertices, r.faces, uvs=uvs, texture_rgb=tex if uvs is not None else None)


def _vertex_uvs(mesh, faces):
    """(per-vertex (n, 2) UVs or None, texture or None) of an Open3D mesh whose corners agree per vertex."""
    if not hasattr(mesh, "triangle_uvs") or len(mesh.triangle_uvs) != 3 * len(faces) or not len(faces):
        return None, None
    tuv = np.asarray(mesh.triangle_uvs).reshape(-1, 3, 2)
    n = len(mesh.vertices)
    uvs = np.full((n, 2), np.nan)
    uvs[faces.ravel()] = tuv.reshape(-1, 2)
    if np.isnan(uvs).any() or not np.allclose(uvs[faces], tuv):
        return None, None  # seams: per-corner UVs differ at a vertex (an xatlas atlas), not carried
    tex = np.asarray(mesh.textures[0]).copy() if len(mesh.textures) else None
    return uvs, tex


@dataclass(frozen=True)
class MeshQuality:
    """The per-mesh measures of ``quality.json`` (its ``before.*`` / ``after.*`` keys).

    Aspect ratio is R / 2r (1 = equilateral); dihedral angles between neighbouring face normals,
    degrees; mean curvature (cotangent Laplacian) in 1 / the mesh's unit at interior vertices.
    """

    n_vertices: int
    n_faces: int
    n_edges: int
    n_boundary_edges: int
    aspect_mean: float
    aspect_median: float
    aspect_p95: float
    aspect_max: float
    dihedral_mean_deg: float
    dihedral_p95_deg: float
    dihedral_max_deg: float
    n_interior_vertices: int
    mean_curvature_mean: float
    mean_curvature_std: float
    mean_curvature_edge_diff_mean: float

    def as_dict(self) -> dict:
        return {f.name: getattr(self, f.name) for f in fields(self)}


def mesh_quality(mesh) -> MeshQuality:
    """Quality measures of a TriangleMesh or (V, F), as ``workbench smooth`` reports them."""
    from workbench.geometry import as_arrays
    from workbench.surface import quality

    return MeshQuality(**quality.mesh_quality(*as_arrays(mesh)))

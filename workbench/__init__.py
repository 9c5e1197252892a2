"""Parametric 3D face modelling and affect synthesis from stereo pairs.

After Mallick & Trivedi, "Parametric face modeling and affect synthesis" (UCSD CVRR).
Units are millimetres; camera frames follow OpenCV (x right, y down, z forward).

The public API (Open3D geometry in and out; see README "Python API")::

    cap  = workbench.read_capture("samples/sample_capture")   # validated Capture
    rec  = workbench.reconstruct(cap)                          # .mesh TriangleMesh, .points PointCloud
    workbench.animate(rec, "happy", 0.7)                       # TriangleMesh (or a dict of weights)
    workbench.smooth(rec.mesh, "loop")                         # TriangleMesh
    workbench.mesh_quality(rec.mesh)                           # MeshQuality

The stages, by the paper's names: :mod:`workbench.stereo`, :mod:`workbench.fit`,
:mod:`workbench.texture`, :mod:`workbench.affect`, :mod:`workbench.surface`,
:mod:`workbench.render`, :mod:`workbench.report`, :mod:`workbench.eval`, :mod:`workbench.synth`,
:mod:`workbench.acquire`, :mod:`workbench.telepresence`; shared: :mod:`workbench.io`,
:mod:`workbench.geometry`, :mod:`workbench.conversions`, :mod:`workbench.types`. The ``workbench`` command is
:mod:`workbench.cli`. Names below are imported on first use, so ``import workbench`` is cheap.
"""
import importlib
import logging

__version__ = "0.1.0"
THREAD_ENV_VARS = ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS", "NUMEXPR_NUM_THREADS",
                   "VECLIB_MAXIMUM_THREADS")
"""The environment variables that set the compute threads of BLAS, OpenMP (Open3D) and numexpr;
they act only when set before numpy is imported (see :mod:`workbench.cli`)."""
log = logging.getLogger("workbench")

_EXPORTS = {
    "read_capture": "workbench.api", "reconstruct": "workbench.api", "animate": "workbench.api",
    "smooth": "workbench.api", "mesh_quality": "workbench.api", "Reconstructed": "workbench.api",
    "MeshQuality": "workbench.api", "to_open3d": "workbench.geometry", "from_open3d": "workbench.geometry",
    "StageError": "workbench.types", "CaptureError": "workbench.io", "Capture": "workbench.io",
}
__all__ = sorted(_EXPORTS)


def __getattr__(name: str):
    if name in _EXPORTS:
        return getattr(importlib.import_module(_EXPORTS[name]), name)
    raise AttributeError(f"module 'workbench' has no attribute {name!r}")


def __dir__():
    return sorted(set(globals()) | set(_EXPORTS))

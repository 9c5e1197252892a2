"""A non-editable install works from any folder: the wheel carries the template, the emotion library and the
viewer as package data, and its ``workbench`` console command runs a reconstruction.

The wheel is built with pip (build isolation fetches setuptools>=77 from the index, or pip's cache); the
dependencies are not installed again: the wheel goes into a ``--target`` folder put first on PYTHONPATH, so
the current venv's numpy, Open3D, ... serve it. Skips, saying so, when no build backend can be had offline.
"""
from __future__ import annotations

import json
import os
import subprocess
import sys

import pytest


@pytest.mark.slow
def test_wheel_installs_and_reconstructs_from_another_folder(repo_root, tmp_path):
    wheels = tmp_path / "wheels"
    r = subprocess.run([sys.executable, "-m", "pip", "wheel", "--no-deps", "-q", str(repo_root), "-w", str(wheels)],
                       capture_output=True, text=True, timeout=600, cwd=tmp_path)
    if r.returncode != 0:
        if "No matching distribution" in r.stderr or "Could not find a version" in r.stderr or "connection" in r.stderr.lower():
            pytest.skip("building the wheel needs setuptools>=77 from the package index (offline?): " + r.stderr[-300:])
        pytest.fail(r.stderr[-3000:])
    (wheel,) = wheels.glob("workbench-*.whl")
    target = tmp_path / "site"
    subprocess.run([sys.executable, "-m", "pip", "install", "-q", "--no-deps", "--no-index", "--target", str(target),
                    str(wheel)], check=True, timeout=300, capture_output=True)
    assert (target / "workbench" / "meshes" / "template_full.json").is_file()
    assert (target / "workbench" / "meshes" / "emotions.json").is_file()
    assert (target / "workbench" / "telepresence" / "web" / "three.bundle.min.js").is_file()
    assert not (target / "workbench" / "telepresence" / "web" / "node_modules").exists()
    exe = target / "bin" / "workbench"
    assert exe.is_file(), "the wheel has no workbench console script"

    work = tmp_path / "elsewhere"
    work.mkdir()
    env = dict(os.environ, PYTHONPATH=str(target))
    where = subprocess.run([sys.executable, "-c", "import workbench; print(workbench.__file__)"], cwd=work, env=env,
                           capture_output=True, text=True, check=True).stdout.strip()
    assert where.startswith(str(target)), f"imported {where}, not the installed wheel"
    capture = repo_root / "samples" / "sample_capture"
    r = subprocess.run([str(exe), "reconstruct", str(capture), "--out", "X", "--no-report"], cwd=work, env=env,
                       capture_output=True, text=True, timeout=600)
    assert r.returncode == 0, r.stderr[-3000:]
    out = work / "X"
    for name in ("face.ply", "sparse.ply", "params.json", "face.obj", "face_texture.png"):
        assert (out / name).is_file(), name
    params = json.loads((out / "params.json").read_text())
    assert params["correspondence"]["template_vertices"] == 468
    for f in out.iterdir():  # no absolute path of this machine in any output
        if f.suffix in (".json", ".obj", ".mtl", ".ply"):
            text = f.read_text(errors="replace")
            assert str(tmp_path) not in text and str(repo_root) not in text, f.name

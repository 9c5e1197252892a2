"""The on-disk cache of derived data (workbench.cache) and the UV raster that uses it."""
from __future__ import annotations

import numpy as np
import pytest

from workbench import cache


def test_round_trip_off_and_unreadable(tmp_path, monkeypatch):
    monkeypatch.setenv("WORKBENCH_CACHE_DIR", str(tmp_path / "c"))
    a = {"x": np.arange(5, dtype=np.int64), "y": np.linspace(0, 1, 4, dtype=np.float32)}
    assert cache.load("uv_raster", "k1") is None
    cache.save("uv_raster", "k1", a)
    b = cache.load("uv_raster", "k1")
    assert set(b) == {"x", "y"} and all(np.array_equal(a[k], b[k]) and a[k].dtype == b[k].dtype for k in a)
    assert all(not b[k].flags.writeable and type(b[k]) is np.ndarray for k in b)   # mapped, read-only
    (tmp_path / "c" / "uv_raster" / "k2").mkdir()
    (tmp_path / "c" / "uv_raster" / "k2" / "x.npy").write_bytes(b"not an array")
    assert cache.load("uv_raster", "k2") is None                 # unreadable: recompute, never fail
    np.save(tmp_path / "c" / "uv_raster" / "k2" / "x.npy", np.arange(1000))
    with open(tmp_path / "c" / "uv_raster" / "k2" / "x.npy", "r+b") as fh:
        fh.truncate(200)                                         # cut short: the header promises more
    assert cache.load("uv_raster", "k2") is None
    cache.save("uv_raster", "k1", {"x": np.zeros(3)})            # already stored: the first copy stays
    assert np.array_equal(cache.load("uv_raster", "k1")["x"], a["x"])
    assert not list((tmp_path / "c" / "uv_raster").glob(".*"))  # no temporary folder left behind
    with pytest.raises(ValueError, match="plain names"):
        cache.save("uv_raster", "../escape", a)
    with pytest.raises(ValueError, match="plain names"):
        cache.save("uv_raster", "k4", {"../x": a["x"]})
    monkeypatch.setenv("WORKBENCH_CACHE_DIR", "off")
    assert cache.cache_dir() is None and cache.load("uv_raster", "k1") is None
    cache.save("uv_raster", "k3", a)                            # a no-op, no error


def test_unwritable_cache_only_costs_the_recomputation(tmp_path, monkeypatch):
    blocker = tmp_path / "file"
    blocker.write_text("x")
    monkeypatch.setenv("WORKBENCH_CACHE_DIR", str(blocker / "sub"))   # a file where a folder should be
    cache.save("uv_raster", "k", {"x": np.zeros(2)})
    assert cache.load("uv_raster", "k") is None


def test_uv_raster_from_disk_equals_the_computed_one(tmp_path, monkeypatch, template):
    from workbench.texture import raster

    monkeypatch.setenv("WORKBENCH_CACHE_DIR", str(tmp_path / "c"))
    monkeypatch.setattr(raster, "_UV_RASTERS", {})
    uv, f = np.asarray(template.uvs, float), np.asarray(template.faces)
    first = raster.uv_raster(uv, f, 128)
    assert len(list((tmp_path / "c" / "uv_raster").glob("v*"))) == 1
    monkeypatch.setattr(raster, "_UV_RASTERS", {})             # a fresh process: only the disk copy
    calls = []
    monkeypatch.setattr(raster, "_raster_sparse", lambda *a, **k: calls.append(1))
    second = raster.uv_raster(uv, f, 128)
    assert not calls                                              # read, not rasterised again
    assert np.array_equal(first.chart, second.chart) and np.array_equal(first.chart_idx, second.chart_idx)
    assert np.array_equal(first.triangle, second.triangle)
    assert (first.weights != second.weights).nnz == 0 and second.weights.dtype == np.float32

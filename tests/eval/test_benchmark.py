"""Tests of workbench/eval/benchmark.py, workbench/eval/benchmark_run.py and pipelines/benchmark.py (issue 7).

The end-to-end tests build a tiny dataset in a temporary folder: one real subject copied from
the shared dev data (skipped when absent), a subject without ``gt/`` and one whose
``left.png`` is corrupt. Texture is off to keep the run short.
"""
from __future__ import annotations

import importlib.util
import json
import math
import shutil
import sys
import types
from pathlib import Path

import numpy as np
import pytest

import workbench
from workbench.eval import benchmark as bm
from workbench.eval.benchmark_run import run_benchmark

REPO = Path(__file__).resolve().parents[2]
GOOD = "subject_04"  # parallel rig: as-is errors are metric
CONFIG = bm.BenchmarkConfig(texture=False)


def _pipeline():
    return importlib.import_module("workbench.cli.benchmark")


@pytest.fixture(scope="module")
def pipeline():
    return _pipeline()


@pytest.fixture(scope="module")
def tiny_dataset(tmp_path_factory, dev_data) -> Path:
    root = tmp_path_factory.mktemp("tiny_dataset")
    shutil.copytree(dev_data / GOOD, root / GOOD)
    shutil.copytree(dev_data / GOOD / "capture", root / "no_gt" / "capture")
    shutil.copytree(dev_data / GOOD, root / "corrupt_left")
    (root / "corrupt_left" / "capture" / "left.png").write_bytes(b"\x89PNG\r\n\x1a\n this is not an image")
    (root / "README.md").write_text("not a subject\n")
    return root


@pytest.fixture(scope="module")
def local_run(tiny_dataset, tmp_path_factory):
    out = tmp_path_factory.mktemp("bench_local1")
    summary = run_benchmark(tiny_dataset, out, CONFIG, workers=1)
    return out, summary


def _finite(x) -> bool:
    return isinstance(x, (int, float)) and not isinstance(x, bool) and math.isfinite(x)


def _canonical(summary: dict) -> str:
    return json.dumps(bm.strip_timings(summary), sort_keys=True)


# ----------------------------------------------------------------------------- end to end


def test_run_completes_and_lists_failures(local_run):
    out, summary = local_run
    assert summary["status"] == "complete"
    assert summary["subjects"] == 3 and summary["succeeded"] == 1
    failed = {f["subject"]: f for f in summary["failed"]}
    assert set(failed) == {"no_gt", "corrupt_left"}
    assert "missing gt/" in failed["no_gt"]["error"]
    assert failed["corrupt_left"]["stage"] == "input"
    assert "left.png" in failed["corrupt_left"]["error"] and "not a readable image" in failed["corrupt_left"]["error"]
    on_disk = json.loads((out / "summary.json").read_text())
    assert _canonical(on_disk) == _canonical(summary)
    for name in ("no_gt", "corrupt_left"):
        assert json.loads((out / "subjects" / name / "metrics.json").read_text())["status"] == "failed"
        assert (out / "subjects" / name / "error.json").is_file()
    for f in ("face.ply", "sparse.ply", "params.json", "timings.json", "metrics.json"):
        assert (out / "subjects" / GOOD / f).is_file(), f
    html = (out / "report.html").read_text()
    assert f"Subject {GOOD}" in html and "Aggregate" in html
    assert (out / "figures" / "scan_to_mesh_hist.png").is_file() and (out / "figures" / "stage_times.png").is_file()


def test_summary_keys_and_plausible_numbers(local_run):
    _, s = local_run
    for key in ("dataset", "subjects", "failed", "config", "scan_to_mesh_mm", "matches", "match_precision_1p5px",
                "sparse_error_mm", "timings_s", "baselines", "smoothing"):
        assert key in s, key
    rigid = s["scan_to_mesh_mm"]["rigid"]
    assert 0.2 < rigid["median"] < 5.0 and rigid["median"] <= rigid["p90"]
    as_is = s["scan_to_mesh_mm"]["as_is_parallel"]
    assert as_is["n"] == 1 and 0.2 < as_is["median"] < 10.0
    assert all(_finite(rigid[k]) and _finite(as_is[k]) for k in ("median", "mean", "p90"))
    assert s["matches"]["median"] >= 20
    assert 0.5 < s["match_precision_1p5px"]["median"] <= 1.0
    assert 0.0 < s["sparse_error_mm"]["median"] < 3.0  # parallel rig: metric as reconstructed
    assert 0.0 < s["landmark_error_mm"]["median"] < 20.0
    assert 0.7 < s["skin_iou"]["left"]["median"] <= 1.0
    assert s["timings_s"]["reconstruct"]["median"] > 0 and "stereo" in s["timings_s"]
    for base in ("template_only", "sift"):
        b = s["baselines"][base]
        assert b["subjects_ok"] == 1 and 0.2 < b["scan_to_mesh_mm"]["rigid"]["median"] < 8.0
        assert _finite(b["matches"]["median"]) and _finite(b["match_precision_1p5px"]["median"])
    assert s["config"]["matcher"] == CONFIG.matcher and s["baselines"]["sift"]["failed"] == []
    for method in bm.SMOOTHING_VARIANTS:
        sm = s["smoothing"][method]
        assert sm["errors"] == [] and 0.2 < sm["scan_to_mesh_mm"]["rigid"]["median"] < 5.0
        assert abs(sm["delta_rigid_median_mm"]["median"]) < 1.0


def test_two_workers_give_identical_results(local_run, tiny_dataset, tmp_path):
    out1, s1 = local_run
    s2 = run_benchmark(tiny_dataset, tmp_path, CONFIG, workers=2, report=False)
    assert s2["execution"]["workers"] == 2
    assert _canonical(s2) == _canonical(s1)
    m1 = json.loads((out1 / "subjects" / GOOD / "metrics.json").read_text())
    m2 = json.loads((tmp_path / "subjects" / GOOD / "metrics.json").read_text())
    assert _canonical(m1) == _canonical(m2)


def test_dask_local_cluster_gives_identical_results(local_run, tiny_dataset, tmp_path):
    distributed = pytest.importorskip("dask.distributed", reason="dask not installed: pip install 'workbench[dask]'")
    _, s1 = local_run
    env = {v: "1" for v in workbench.THREAD_ENV_VARS}
    with distributed.LocalCluster(n_workers=2, threads_per_worker=1, processes=True, dashboard_address=None,
                                  env=env) as cluster:
        s3 = run_benchmark(tiny_dataset, tmp_path, CONFIG, scheduler=cluster.scheduler_address, report=False)
    assert s3["execution"]["scheduler"] == cluster.scheduler_address
    assert _canonical(s3) == _canonical(s1)


# ----------------------------------------------------------------------------- bad input


def test_empty_dataset_is_a_clear_error(tmp_path, pipeline, capsys):
    (tmp_path / "data").mkdir()
    (tmp_path / "data" / "notes.txt").write_text("x")
    with pytest.raises(ValueError, match="no subject folders"):
        run_benchmark(tmp_path / "data", tmp_path / "out", CONFIG)
    assert pipeline.main([str(tmp_path / "data"), "--out", str(tmp_path / "out")]) == 2
    assert "no subject folders" in capsys.readouterr().err
    assert not (tmp_path / "out" / "summary.json").exists()
    with pytest.raises(ValueError, match="not a folder"):
        bm.list_subjects(tmp_path / "missing")


def test_subject_without_capture_fails_with_reason(tmp_path):
    (tmp_path / "s" / "gt").mkdir(parents=True)
    r = bm.run_subject(tmp_path / "s", CONFIG)
    assert r.record["status"] == "failed" and "missing capture/" in r.record["error"] and r.outputs is None


def test_interrupted_run_keeps_finished_subjects(tmp_path, monkeypatch, dev_data):
    data = tmp_path / "data"
    (data / "a_no_gt").mkdir(parents=True)
    shutil.copytree(dev_data / GOOD / "capture", data / "a_no_gt" / "capture")
    (data / "b" / "gt").mkdir(parents=True)

    def interrupted(subjects, config, workers=1, scheduler=None):
        yield bm.run_subject(subjects[0], config)
        raise KeyboardInterrupt

    import workbench.eval.benchmark_run as runner

    monkeypatch.setattr(runner, "iter_results", interrupted)
    with pytest.raises(KeyboardInterrupt):
        run_benchmark(data, tmp_path / "out", CONFIG)
    s = json.loads((tmp_path / "out" / "summary.json").read_text())
    assert s["status"] == "interrupted" and s["completed"] == 1 and s["subjects"] == 2
    assert (tmp_path / "out" / "subjects" / "a_no_gt" / "metrics.json").is_file()


def test_scheduler_without_dask_names_the_extra(monkeypatch, tmp_path):
    monkeypatch.setitem(sys.modules, "dask.distributed", None)  # import fails as if not installed
    (tmp_path / "s").mkdir()
    with pytest.raises(ImportError, match=r"workbench\[dask\]"):
        list(bm.iter_results([tmp_path / "s"], CONFIG, scheduler="tcp://127.0.0.1:1"))


def test_config_rejects_bad_values():
    with pytest.raises(ValueError, match="matcher must be one of"):
        bm.BenchmarkConfig(matcher="sift")
    with pytest.raises(ValueError, match="fit must be one of"):
        bm.BenchmarkConfig(fit="full")
    with pytest.raises(ValueError, match="workers must be an int >= 1; got 0"):
        list(bm.iter_results([], CONFIG, workers=0))
    assert list(bm.BenchmarkConfig(baselines=False).variants()) == ["method"]


# ----------------------------------------------------------------------------- pieces


def test_unrolled_scan_to_mesh_equals_scan_eval():
    from workbench.eval.scan_eval import scan_to_mesh

    u, v = np.meshgrid(np.linspace(-60, 60, 25), np.linspace(-70, 70, 29))
    G = np.c_[u.ravel(), v.ravel(), 600 + 30 * np.exp(-(u.ravel() ** 2 + v.ravel() ** 2) / 2000)]  # (725, 3) bump
    i = np.arange(28)[:, None] * 25 + np.arange(24)[None, :]  # lower-left corner of each quad
    F = np.r_[np.c_[i.ravel(), i.ravel() + 1, i.ravel() + 25], np.c_[i.ravel() + 1, i.ravel() + 26, i.ravel() + 25]]
    pred = G * 1.02 + np.array([1.0, -2.0, 3.0])
    truth = bm._Truth(types.SimpleNamespace(mesh_vertices_mm=G), np.tile(G[362], (5, 1)))
    ours, rigid = bm._scan_to_mesh(truth, pred, F)
    ref = scan_to_mesh(G, G[362], pred, F)
    assert ours == ref
    assert len(rigid) == ref["rigid"]["n"] and np.median(rigid) == ref["rigid"]["median"]


def test_summarize_medians_and_sorting():
    def rec(name, rig, rigid):
        m = {"verified_matches": 10, "match_precision_1p5px": 0.9, "median_match_error_px": 0.3,
             "scan_to_mesh_mm": {k: {"median": rigid, "mean": rigid, "p90": 2 * rigid}
                                 for k in ("as_is", "rigid", "similarity")},
             "timings_s": {"reconstruct": 1.0}}
        return {"subject": name, "status": "ok", "rig": rig, "method": m, "timings_s": {"reconstruct": 1.0}}

    cfg = bm.BenchmarkConfig(baselines=False, smoothing=False, texture=False)
    recs = [rec("b", "general", 3.0), rec("a", "parallel", 1.0), {"subject": "c", "status": "failed", "error": "x"}]
    s = bm.summarize(recs, "d", cfg)
    assert s["subjects"] == 3 and s["failed"] == [{"subject": "c", "stage": "", "error": "x"}]
    assert s["scan_to_mesh_mm"]["rigid"]["median"] == 2.0 and s["scan_to_mesh_mm"]["as_is_parallel"]["median"] == 1.0
    assert s["sparse_error_mm"] == {"median": None, "n": 0}
    assert _canonical(bm.summarize(recs[::-1], "d", cfg)) == _canonical(s)


def test_bar_chart_png():
    img = bm.bar_chart_png(["stereo", "fit", "bad"], [0.3, 0.1, float("nan")], "s", "t")
    assert img.dtype == np.uint8 and img.shape[1:] == (640, 3) and (img < 255).any()
    with pytest.raises(ValueError, match="one length"):
        bm.bar_chart_png(["a"], [1.0, 2.0])

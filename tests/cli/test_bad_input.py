"""The malformed-capture corpus (tests/cli/bad_captures.py) through every pipeline that reads a
capture: exit 2 for invalid input, 1 for a capture the method cannot handle, a one-line message
naming the file/field and the cause, error.json, no traceback and no result files."""
from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import pytest

from bad_captures import CASES, SAMPLE, _small_in_large_frame, make_case, rejection

from workbench.pipeline import RESULT_FILES, STEREO_RESULT_FILES

IDS = [c[0] for c in CASES]
BY_NAME = {c[0]: c for c in CASES}


@pytest.fixture(scope="session")
def corpus(tmp_path_factory):
    root = tmp_path_factory.mktemp("bad_captures")
    return {name: make_case(root, name) for name in IDS}


def _problems(name, rc, stderr, out: Path, result_files) -> list:
    """What is wrong with one rejected run: empty when it was clean (exit code, message naming
    the file/field and cause, no traceback, error.json, no result files)."""
    _, klass, _, code, words = BY_NAME[name]
    bad, line, err = rejection(rc, code, stderr, words, out, result_files)
    if err is None:
        return bad
    if err["stage"] == "internal" or err["error"] not in line:
        bad.append(f"error.json {err} does not match the message {line!r}")
    if code == 2 and not (err["stage"] == "input" and Path(err.get("file") or "").name in line):
        bad.append(f"error.json does not name the input file: {err}")
    return bad


@pytest.mark.parametrize("name", IDS)
def test_reconstruct_rejects_cleanly(corpus, name, tmp_path, capsys):
    from workbench.cli import reconstruct

    out = tmp_path / "out"
    out.mkdir()
    (out / "face.ply").write_text("stale result of an earlier run")
    rc = reconstruct.main([str(corpus[name]), "--out", str(out), "--no-texture", "--no-report", "--landmarks", "file"])
    assert _problems(name, rc, capsys.readouterr().err, out, RESULT_FILES) == []


@pytest.mark.parametrize("name", IDS)
def test_stereo_rejects_cleanly(corpus, name, tmp_path, capsys):
    from workbench.cli import stereo

    out = tmp_path / "out"
    rc = stereo.main([str(corpus[name]), "--out", str(out)])
    assert _problems(name, rc, capsys.readouterr().err, out, STEREO_RESULT_FILES) == []


@pytest.mark.parametrize("name", ["K_string_number", "calib_100000_deep", "left_1x1", "identical_views"])
def test_console_command_rejects_cleanly(corpus, name, tmp_path):
    from workbench.cli import reconstruct

    out = tmp_path / "out"
    r = subprocess.run([sys.executable, "-m", "workbench.cli", "reconstruct", str(corpus[name]), "--out", str(out),
                        "--no-texture", "--no-report"], capture_output=True, text=True, timeout=120)
    assert _problems(name, r.returncode, r.stderr, out, RESULT_FILES) == []


def test_argparse_errors_exit_2(tmp_path, capsys):
    from workbench.cli import reconstruct, stereo

    for main in (reconstruct.main, stereo.main):
        with pytest.raises(SystemExit) as e:
            main([str(tmp_path), "--matcher", "nonsense", "--out", str(tmp_path / "o")])
        assert e.value.code == 2


def test_unexpected_errors_end_as_one_line(tmp_path, capsys, monkeypatch):
    from workbench import io
    from workbench.cli import reconstruct

    def boom(*a, **k):
        raise KeyError("internal")
    monkeypatch.setattr(io, "read_capture", boom)
    rc = reconstruct.main([str(tmp_path), "--out", str(tmp_path / "o"), "--landmarks", "file"])
    err = capsys.readouterr().err
    assert rc == 1 and "Traceback" not in err and len(err.strip().splitlines()) == 1
    assert json.loads((tmp_path / "o" / "error.json").read_text())["stage"] == "internal"


# the identical-views check also compares the clicked face's surroundings: at 160x120 a 58 px
# face in a 6000x4500 frame is 1.5 px, and a flat background alone would read as one image
def test_small_face_on_a_flat_background_is_called_too_small(tmp_path, capsys):
    import shutil

    from workbench.cli import reconstruct

    cap = tmp_path / "cap"
    shutil.copytree(SAMPLE, cap)
    _small_in_large_frame(textured=False)(cap)
    rc = reconstruct.main([str(cap), "--out", str(tmp_path / "out"), "--no-texture", "--no-report", "--landmarks", "file"])
    line = capsys.readouterr().err.strip().splitlines()[-1]
    assert rc == 1 and "face is too small in the frame" in line and "58 px wide" in line, line


def test_corpus_covers_every_class():
    from collections import Counter

    n = Counter(c[1] for c in CASES)
    assert len(CASES) >= 50 and set(n) == {"input files", "images", "calibration", "landmarks", "content", "hostile"}

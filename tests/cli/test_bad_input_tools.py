"""Bad input for calibrate (board image folders) and telepresence (reconstruct folders): the
corpora of tests/cli/bad_captures.py, each case asserting the exit code (2 invalid input, 1 valid
images the method cannot use), a one-line message naming the file/field and the cause, no
traceback, error.json, and no result files."""
from __future__ import annotations

import subprocess
import sys
from collections import Counter
from pathlib import Path

import pytest

from bad_captures import (CALIB_CASES, TELE_CASES, make_board_folder, make_calib_case, make_recon_folder,
                          make_tele_case, rejection)

CALIB = {c[0]: c for c in CALIB_CASES}
TELE = {c[0]: c for c in TELE_CASES}


def _problems(rc, code, err, words, out: Path, result_files=()) -> list:
    """What is wrong with one rejected run; empty when it was clean."""
    bad, line, rec = rejection(rc, code, err, words, out, result_files)
    if rec is None:
        return bad
    if rec["stage"] == "internal" or rec["error"] not in line:
        bad.append(f"error.json {rec} does not match the message {line!r}")
    if code == 2 and not (rec["stage"] == "input" and rec.get("file") and Path(rec["file"]).name in line):
        bad.append(f"error.json does not name the input file: {rec}")
    if code == 1 and rec.get("file") and Path(rec["file"]).name not in line:
        bad.append(f"error.json names a file the message does not: {rec}")
    bad += [f"partial output left: {p.name}" for p in out.iterdir() if p.name.startswith(".")]
    return bad


# ----------------------------------------------------------------------------- calibrate


@pytest.fixture(scope="module")
def boards(tmp_path_factory):
    return make_board_folder(tmp_path_factory.mktemp("boards") / "base")


@pytest.mark.parametrize("name", list(CALIB))
def test_calibrate_rejects_cleanly(boards, name, tmp_path, capsys):
    from workbench.cli import calibrate

    _, _, _, args, code, words = CALIB[name]
    d = make_calib_case(tmp_path, boards, name)
    out = tmp_path / "out" / "calib.json"
    rc = calibrate.main([str(d), "--out", str(out), *args])
    assert _problems(rc, code, capsys.readouterr().err, words, out.parent, ("calib.json", "calib_report")) == []


def test_calibrate_keeps_an_earlier_calibration_and_clears_a_stale_error(boards, tmp_path, capsys):
    from workbench.cli import calibrate

    out = tmp_path / "out" / "calib.json"
    bad = make_calib_case(tmp_path, boards, "calib_empty_image")
    assert calibrate.main([str(bad), "--out", str(out)]) == 2
    assert (out.parent / "error.json").is_file()
    assert calibrate.main([str(boards), "--out", str(out)]) == 0, capsys.readouterr().err
    assert out.is_file() and (out.parent / "calib_report" / "report.html").is_file()
    assert not (out.parent / "error.json").exists()               # the earlier failure no longer holds
    before = out.read_bytes()
    assert calibrate.main([str(bad), "--out", str(out)]) == 2
    # a failed run publishes nothing and leaves a calib.json it did not make (it may be a capture's)
    assert out.read_bytes() == before and (out.parent / "error.json").is_file()
    assert sorted(p.name for p in out.parent.iterdir()) == ["calib.json", "calib_report", "error.json"]


@pytest.mark.parametrize("args", [["--board", "nonsense"], ["--board", "6x6"], ["--square-mm", "-1"],
                                  ["--min-views", "2"], ["--model", "k9"], ["--move-mm", "nan"],
                                  ["--charuco", "DICT_NONSENSE"]])
def test_calibrate_bad_options_are_usage_errors(boards, tmp_path, capsys, args):
    from workbench.cli import calibrate

    with pytest.raises(SystemExit) as e:
        calibrate.main([str(boards), "--out", str(tmp_path / "o" / "calib.json"), *args])
    err = capsys.readouterr().err
    assert e.value.code == 2 and "Traceback" not in err and "error:" in err
    assert not (tmp_path / "o").exists()


# ----------------------------------------------------------------------------- telepresence


@pytest.fixture(scope="module")
def recon(tmp_path_factory, template):
    return make_recon_folder(tmp_path_factory.mktemp("recon") / "base", template)


def test_the_unmutated_reconstruct_folder_loads(recon):
    from workbench.telepresence import read_avatar_source

    face, face_mm, texture = read_avatar_source(recon)
    assert face.vertices_cam_mm.shape == face_mm.shape == (face.template.n_vertices, 3)
    assert texture.shape == (64, 64, 3)


@pytest.mark.parametrize("name", list(TELE))
def test_telepresence_rejects_cleanly(recon, name, tmp_path, capsys):
    from workbench.cli import telepresence
    from workbench.telepresence.measure import RESULT_FILES

    _, _, _, code, words = TELE[name]
    r = make_tele_case(tmp_path, recon, name)
    out = tmp_path / "out"
    out.mkdir()
    (out / "telepresence.json").write_text("stale result of an earlier run")
    rc = telepresence.main([str(r), "--out", str(out)])
    assert _problems(rc, code, capsys.readouterr().err, words, out, RESULT_FILES) == []
    assert [p.name for p in tmp_path.iterdir() if p.name.startswith(".")] == []


@pytest.mark.parametrize("args", [["--video-crf", "x"], ["--video-crf", "99"], ["--video-size", "10x10"],
                                  ["--video-size", "big"], ["--fps", "0"], ["--texture-quality", "0"],
                                  ["--browser-latency", "nan"]])
def test_telepresence_bad_options_are_usage_errors(recon, tmp_path, capsys, args):
    from workbench.cli import telepresence

    with pytest.raises(SystemExit) as e:
        telepresence.main([str(recon), "--out", str(tmp_path / "o"), *args])
    err = capsys.readouterr().err
    assert e.value.code == 2 and "Traceback" not in err and "error:" in err
    assert not (tmp_path / "o").exists()


def test_telepresence_serve_rejects_cleanly(tmp_path, capsys):
    from workbench.cli import telepresence

    rc = telepresence.main([str(tmp_path / "nowhere"), "--serve", "--port", "0", "--seconds", "0"])
    err = capsys.readouterr().err
    assert rc == 2 and "Traceback" not in err and "nowhere: reconstruct folder not found" in err


# ----------------------------------------------------------------------------- both


@pytest.mark.parametrize("tool, name", [("calibrate", "calib_size_mismatch"), ("calibrate", "calib_too_few_pairs"),
                                        ("telepresence", "tele_R_strings")])
def test_console_command_rejects_cleanly(boards, recon, tmp_path, tool, name):
    from workbench.cli import telepresence
    from workbench.telepresence import measure

    if tool == "calibrate":
        _, _, _, args, code, words = CALIB[name]
        src, out, dest, results = make_calib_case(tmp_path, boards, name), tmp_path / "out", \
            tmp_path / "out" / "calib.json", ("calib.json",)
    else:
        _, _, _, code, words = TELE[name]
        args, src, out, results = [], make_tele_case(tmp_path, recon, name), tmp_path / "out", measure.RESULT_FILES
        dest = out
    r = subprocess.run([sys.executable, "-m", "workbench.cli", tool, str(src), "--out", str(dest), *args],
                       capture_output=True, text=True, timeout=120)
    assert _problems(r.returncode, code, r.stderr, words, out, results) == []


def test_corpora_cover_their_classes():
    calib = Counter(c[1] for c in CALIB_CASES)
    tele = Counter(c[1] for c in TELE_CASES)
    assert set(calib) == {"input files", "images", "content", "hostile"} and len(CALIB_CASES) >= 25
    assert set(tele) == {"input files", "params", "meshes", "images", "hostile"} and len(TELE_CASES) >= 30
    assert len(CALIB) == len(CALIB_CASES) and len(TELE) == len(TELE_CASES)      # names are unique

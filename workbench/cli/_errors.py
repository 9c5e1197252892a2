"""How every pipeline fails: one line on stderr, error.json, no result files, an exit code.

Exit codes: 2 invalid input (:class:`workbench.io.CaptureError`, argparse), 1 a valid input the
method cannot handle (:class:`workbench.types.StageError`, a missing optional extra) and, as a
last resort, an unexpected error (stage "internal", one line, no traceback).
"""
from __future__ import annotations

import sys
from pathlib import Path

from workbench import io
from workbench.types import StageError

EXIT_INPUT = 2
EXIT_METHOD = 1


def error_record(exc: BaseException) -> tuple[int, dict]:
    """(exit code, error.json content) for an exception leaving a pipeline."""
    if isinstance(exc, io.CaptureError):
        rec = {"stage": "input", "error": str(exc)}
        if exc.file:
            rec["file"] = exc.file
        if exc.field:
            rec["field"] = exc.field
        return EXIT_INPUT, rec
    if isinstance(exc, StageError):
        rec = {"stage": exc.stage, "error": str(exc)}
        if getattr(exc, "file", None):          # a stage error about one named input (calibrate's images)
            rec["file"] = str(exc.file)
        return EXIT_METHOD, rec
    if isinstance(exc, ImportError):
        return EXIT_METHOD, {"stage": "landmarks", "error": str(exc)}
    msg = f"{type(exc).__name__}: {exc}".splitlines()[0] if str(exc) else type(exc).__name__
    return EXIT_METHOD, {"stage": "internal", "error": f"unexpected error ({msg}); please report it"}


def fail(pipeline: str, exc: BaseException, out_dir: Path | None, result_files=()) -> int:
    """Remove ``result_files`` from ``out_dir``, write ``out_dir/error.json``, print one line."""
    code, rec = error_record(exc)
    if out_dir is not None:
        try:
            out_dir = Path(out_dir)
            out_dir.mkdir(parents=True, exist_ok=True)
            for name in result_files:   # an earlier run's result must not pass for this one's
                (out_dir / name).unlink(missing_ok=True)
            io.write_json(out_dir / "error.json", rec)
        except OSError as write_exc:
            print(f"{pipeline}: could not write error.json to {out_dir}: {write_exc}", file=sys.stderr)
    print(f"{pipeline} failed: {rec['error']}".replace("\n", " "), file=sys.stderr)
    return code

"""The ``workbench`` command: one subcommand per pipeline.

    workbench reconstruct samples/sample_capture --out OUT [--matcher ...] [--no-report]
    workbench --help            lists the subcommands; ``workbench SUB --help`` gives its options

Each subcommand is the module ``workbench/cli/<name>.py`` (its ``main(argv)``), the same code as
``python pipelines/<name>.py``: the scripts in ``pipelines/`` are three-line wrappers.
Modules are imported only for the subcommand that runs, so ``--help`` stays instant.
"""
from __future__ import annotations

import importlib
import os
import sys

from workbench import THREAD_ENV_VARS  # workbench itself imports no numpy

# The commands run the method on one compute thread, as its speed is stated (a ratio to one-
# thread SIFT): its dense algebra is small (468 x 468 at most), where BLAS threads on a few
# cores only contend (docs/PERFORMANCE.md).
# Set before any command imports numpy; a value the user exported wins.
# (the measuring commands force them; benchmark's local workers inherit them)
for _var in THREAD_ENV_VARS:
    os.environ.setdefault(_var, "1")


def _reuse_freed_memory() -> None:
    """glibc's allocator hands every block over 128 KB (the threshold rises only as blocks are
    freed) to mmap and back to the system on free, so a fresh process pays fresh-page faults on
    every image-sized temporary that a long-running one reuses from its heap. Arrays up to 32 MB
    (glibc's ceiling) come from the heap and up to 256 MB of freed heap is kept for reuse: a
    fresh reconstruct 10-20 % faster (docs/PERFORMANCE.md). Not glibc (musl, macOS): unchanged."""
    if not sys.platform.startswith("linux"):
        return
    try:
        import ctypes

        mallopt = ctypes.CDLL(None).mallopt
    except (OSError, AttributeError):
        return
    M_TRIM_THRESHOLD, M_MMAP_THRESHOLD = -1, -3
    mallopt(M_MMAP_THRESHOLD, 32 << 20)
    mallopt(M_TRIM_THRESHOLD, 256 << 20)


_reuse_freed_memory()

# subcommand -> module in workbench/cli/, with its one-line purpose
COMMANDS = {
    "stereo": ("stereo", "stereo front end: capture -> verified sparse 3-D face points"),
    "reconstruct": ("reconstruct", "capture -> textured parametric face (face.ply, face.obj, params.json, report)"),
    "animate": ("animate", "reconstruction -> emotions, blends, glTF avatar"),
    "smooth": ("smooth_compare", "compare subdivision and fairing methods on a mesh (quality.json)"),
    "benchmark": ("benchmark", "method and baselines on a dataset of captures with ground truth"),
    "demo": ("demo", "reconstruct -> animate -> smooth on the bundled sample"),
    "calibrate": ("calibrate", "stereo calibration from ChArUco / chessboard images -> calib.json"),
    "pick-landmarks": ("pick_landmarks", "click the five key points in both views (local web page)"),
    "track": ("track", "video of the person -> emotion weights and head pose per frame (the sender)"),
    "telepresence": ("telepresence", "avatar once, emotion codes after: sizes, timings, viewer"),
    "build-template": ("build_template", "rebuild workbench/meshes/ templates from the canonical face"),
    "build-emotions": ("build_emotions", "rebuild workbench/meshes/emotions.json"),
    "make-sample": ("make_sample", "render the bundled synthetic sample capture"),
    "make-hard-capture": ("make_hard_capture", "render a capture under hard conditions"),
    "make-setup-examples": ("make_setup_examples", "the three acquisition set-ups as worked captures"),
    "measure-calibration": ("measure_calibration", "calibration accuracy on rendered boards"),
    "measure-fit": ("measure_fit", "fit accuracy per parameter setting on a dataset"),
    "measure-robustness": ("measure_robustness", "robustness of the pipeline across datasets"),
    "measure-stereo": ("measure_stereo", "front-end accuracy on a dataset"),
    "measure-track": ("measure_track", "the sender's emotion and pose accuracy on the expression dev videos"),
    "learn-track-mapping": ("learn_track_mapping", "re-learn the sender's emotion mapping on the dev videos"),
    "bench-render": ("bench_render", "core, texture, bake, PNG and render times against SIFT"),
    "measure-affect": ("measure_affect", "emotion readability: renders vs scans, scored by a photo-trained classifier"),
    "bench-server": ("bench_server", "viewers the live telepresence server serves at 25 fps, CPU per viewer"),
}


def _usage() -> str:
    w = max(map(len, COMMANDS))
    lines = ["usage: workbench SUBCOMMAND [options]   (workbench SUBCOMMAND --help)", "", "subcommands:"]
    lines += [f"  {name:<{w}}  {text}" for name, (_, text) in COMMANDS.items()]
    return "\n".join(lines)


def main(argv: list[str] | None = None) -> int:
    """Run ``workbench SUBCOMMAND ARGS``; returns the subcommand's exit status."""
    argv = list(sys.argv[1:] if argv is None else argv)
    if not argv or argv[0] in ("-h", "--help"):
        print(_usage())
        return 0 if argv else 2
    if argv[0] == "--version":
        from workbench import __version__

        print(f"workbench {__version__}")
        return 0
    name, rest = argv[0], argv[1:]
    if name not in COMMANDS:
        print(f"workbench: unknown subcommand {name!r}\n\n{_usage()}", file=sys.stderr)
        return 2
    module = importlib.import_module(f"workbench.cli.{COMMANDS[name][0]}")
    old = sys.argv[0]
    sys.argv[0] = f"workbench {name}"  # argparse's prog in usage and errors
    try:
        rc = module.main(rest)
    finally:
        sys.argv[0] = old
    return int(rc or 0)

"""Reconstruct every subject of a dataset and evaluate it against its ground truth.

    python pipelines/benchmark.py DATASET_DIR --out OUT_DIR [--matcher svd|relaxation]
        [--fit none|paper|joint|fine] [--template full|paper] [--workers N]
        [--scheduler tcp://HOST:PORT] [--no-texture] [--no-baselines] [--no-smoothing] [--no-report]

DATASET_DIR holds subject folders, each with capture/ (read by the reconstruction) and gt/
(read by the evaluation only), as ../shared/data/stereo_dev. Per subject the method runs,
and the baselines (undeformed template: fit "none"; SIFT matching) run beside it.

Writes, as each subject completes:
  OUT_DIR/subjects/<name>/  face.ply, sparse.ply, params.json, timings.json, face.obj/.mtl/
                            _texture.png (the reconstruct outputs) and metrics.json (or
                            error.json + metrics.json)
  OUT_DIR/summary.json      medians over subjects; rewritten after every subject, with
                            "status": "running" until the run is "complete" (or "interrupted")
and at the end OUT_DIR/report.html with its PNG figures (the work is
:func:`workbench.eval.benchmark_run.run_benchmark`).

Subjects run in --workers local processes (spawn, one compute thread each), or on a running
Dask cluster with --scheduler (needs pip install 'workbench[dask]'; the workers need this
package and the dataset at the same path). A text progress line goes to stderr.
Exit status: 0 when at least one subject was evaluated, 1 when every subject failed, 2 when
nothing could run (no subject folders, bad arguments, Dask missing).
"""
from __future__ import annotations

from workbench.cli._paths import REPO

# one compute thread per process: workbench.cli sets it before numpy loads (workers inherit it)
import argparse
import logging
import os
import sys
import time
from pathlib import Path


from workbench import log
from workbench.eval.benchmark import SMOOTHING_VARIANTS, BenchmarkConfig
from workbench.fit.deformation import FIT_MODES
from workbench.stereo.matching import CORNER_MATCHERS
from workbench.template import TEMPLATE_VARIANTS

DEFAULT_DATASET = REPO.parent / "shared" / "data" / "stereo_dev"


class _Progress:
    """One text line on stderr: bar, done/total, failures, elapsed seconds, last subject."""

    def __init__(self, enabled: bool = True, width: int = 24):
        self.total, self.done, self.failed, self.width = 0, 0, 0, width
        self.enabled = enabled
        self.tty = sys.stderr.isatty()
        self.t0 = time.perf_counter()

    def start(self, total: int) -> None:
        self.total, self.t0 = total, time.perf_counter()
        self._show("")

    def step(self, name: str, ok: bool) -> None:
        self.done += 1
        self.failed += 0 if ok else 1
        self._show(f"{name} {'ok' if ok else 'FAILED'}")

    def _show(self, last: str) -> None:
        if not self.enabled:
            return
        n = int(round(self.width * self.done / max(self.total, 1)))
        line = (f"[{'#' * n}{'.' * (self.width - n)}] {self.done}/{self.total} subjects, "
                f"{self.failed} failed, {time.perf_counter() - self.t0:.1f} s  {last}")
        end = "" if self.tty and self.done < self.total else "\n"
        sys.stderr.write(("\r" + line.ljust(100) if self.tty else line) + end)
        sys.stderr.flush()


# ----------------------------------------------------------------------------- CLI


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("dataset", type=Path, nargs="?", default=DEFAULT_DATASET,
                    help="folder of subject folders with capture/ and gt/ (default: %(default)s)")
    ap.add_argument("--out", type=Path, required=True, help="output folder")
    ap.add_argument("--matcher", default=BenchmarkConfig.matcher, choices=CORNER_MATCHERS,
                    help="corner matcher of the method (default: %(default)s, as pipelines/reconstruct.py)")
    ap.add_argument("--fit", default=BenchmarkConfig.fit, choices=FIT_MODES,
                    help="parameter estimation mode; none = alignment only (default: %(default)s)")
    ap.add_argument("--template", default=BenchmarkConfig.template, choices=TEMPLATE_VARIANTS,
                    help="template resolution (default: %(default)s)")
    ap.add_argument("--workers", type=int, default=os.cpu_count() or 1,
                    help="local worker processes (default: the CPU count, %(default)s)")
    ap.add_argument("--scheduler", help="address of a running Dask scheduler, tcp://HOST:PORT (needs workbench[dask])")
    ap.add_argument("--no-texture", action="store_true", help="skip the texture bake of each subject (about 6 s each)")
    ap.add_argument("--no-baselines", action="store_true", help="skip the template-only and SIFT baselines")
    ap.add_argument("--no-smoothing", action="store_true", help=f"skip the smoothing measurements {SMOOTHING_VARIANTS}")
    ap.add_argument("--no-report", action="store_true", help="skip report.html")
    ap.add_argument("--no-progress", action="store_true", help="no progress line on stderr")
    args = ap.parse_args(argv)
    logging.basicConfig(level=logging.WARNING, format="%(message)s")
    from workbench.eval.benchmark_run import run_benchmark

    if args.workers < 1:
        print(f"benchmark: --workers must be >= 1; got {args.workers}", file=sys.stderr)
        return 2
    config = BenchmarkConfig(matcher=args.matcher, fit=args.fit, template=args.template, texture=not args.no_texture,
                             baselines=not args.no_baselines, smoothing=not args.no_smoothing)
    try:
        summary = run_benchmark(args.dataset, args.out, config, workers=args.workers, scheduler=args.scheduler,
                                report=not args.no_report, progress=_Progress(not args.no_progress))
    except ImportError as exc:
        print(f"benchmark: {exc}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print(f"benchmark interrupted; finished subjects are in {args.out}", file=sys.stderr)
        return 130
    except Exception as exc:  # noqa: BLE001 - a bad dataset (exit 2) or, last resort, an internal error (1)
        from workbench.cli._errors import fail

        return fail("benchmark", exc, args.out, ("summary.json", "report.html"))
    s2m = summary["scan_to_mesh_mm"]["rigid"]["median"]
    log.warning("benchmark: %d of %d subjects evaluated (%d failed); rigid scan-to-mesh median %s mm; %s",
                summary["succeeded"], summary["subjects"], len(summary["failed"]),
                "n/a" if s2m is None else f"{s2m:.2f}", args.out / "summary.json")
    return 0 if summary["succeeded"] else 1


if __name__ == "__main__":
    sys.exit(main())

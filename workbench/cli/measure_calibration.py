"""Calibration accuracy on synthetic boards: errors per parameter over board count, coverage,
noise, blur and lens, for each distortion model and stereo mode.

    python pipelines/measure_calibration.py [--seeds 3] [--out reports/measure_calibration]

The scenarios and errors are :mod:`workbench.eval.calibration_eval`. Writes ``table.md`` and
``results.json`` to the output folder and prints the table (medians over seeds; the max over
seeds in ``results.json``).
"""
from __future__ import annotations

from workbench.cli._paths import REPO

import argparse
import sys
import time
from pathlib import Path

from workbench import io
from workbench.eval.calibration_eval import SCENARIOS, TARGETS, markdown_table, run_scenario, summarize_runs


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--seeds", type=int, default=3, help="board sets per scenario; default %(default)s")
    p.add_argument("--scenarios", default="", help="comma-separated scenario name prefixes; default all")
    p.add_argument("--out", type=Path, default=REPO / "reports" / "measure_calibration",
                   help="output folder; default %(default)s")
    args = p.parse_args(argv)
    chosen = {k: v for k, v in SCENARIOS.items()
              if not args.scenarios or any(k.startswith(s.strip()) for s in args.scenarios.split(","))}
    if not chosen:
        print(f"measure_calibration: no scenario matches {args.scenarios!r}; choose from {list(SCENARIOS)}",
              file=sys.stderr)
        return 2
    raw, summary = {}, {}
    for name, spec in chosen.items():
        t0 = time.perf_counter()
        runs = [run_scenario(*spec, seed=s) for s in range(args.seeds)]
        raw[name] = runs
        summary[name] = summarize_runs(runs)
        print(f"{name}: {time.perf_counter() - t0:.1f} s, boards found {[r['_found'] for r in runs]}", flush=True)
    table = markdown_table(summary)
    print(table)
    io.write_text(args.out / "table.md", "Median over seeds (max in parentheses); worst of the two cameras.\n\n" + table)
    io.write_json(args.out / "results.json", {"scenarios": {k: list(v) for k, v in chosen.items()},
                                              "scenario_fields": ["n_views", "coverage", "noise_sigma", "blur_sigma_px", "k3"],
                                              "targets": TARGETS, "summary": summary, "runs": raw})
    return 0


if __name__ == "__main__":
    sys.exit(main())

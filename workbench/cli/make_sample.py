"""Render a synthetic stereo capture (capture/ + gt/) of the workbench face template.

    python pipelines/make_sample.py                       # the bundled samples/sample_capture
    python pipelines/make_sample.py --rig general --seed 7 --out /tmp/general_capture

The face is the full template deformed by a seeded random alpha in [-0.8, 0.8], painted with
the procedural skin texture (workbench.texture.skin_texture), turned by a small random head rotation
and placed about 650 mm in front of the left camera; the rig is a parallel one (baseline
90-100 mm, the face centred between the cameras) or a general one (right camera swung
10-20 deg around the face). The folder follows the stereo dev-set format
(../shared/data/stereo_dev/README.md); gt/landmarks.json holds the five points only.
Other capture conditions: pipelines/make_hard_capture.py.
Every random choice derives from --seed: running twice gives byte-identical files.
"""
from __future__ import annotations

from workbench.cli._paths import REPO

import argparse
import logging
import sys
import time
from pathlib import Path


from workbench import io
from workbench.synth import capture as synth_capture

DEFAULT_OUT = REPO / "samples" / "sample_capture"
DEFAULT_SEED = 2
log = logging.getLogger("workbench.make_sample")


def build_capture(seed: int = DEFAULT_SEED, rig_type: str = "parallel", supersampling: int = 3,
                  click_noise_px: float = 1.0, name: str = "sample_capture"):
    """Draw a subject and a rig from ``seed`` and render them -> (SyntheticCapture, meta dict)."""
    return synth_capture.build_test_capture(rig=rig_type, seed=seed, supersampling=supersampling,
                                            click_noise_px=click_noise_px, name=name,
                                            generator="pipelines/make_sample.py (workbench.synth.synthetic)")


def write_capture_folder(out_dir: Path, capture, meta: dict) -> None:
    """Write ``out_dir/capture`` and ``out_dir/gt`` in the dev-set format through workbench.io."""
    synth_capture.write_capture_folder(out_dir, capture, meta)


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--out", type=Path, default=DEFAULT_OUT, help="output folder (default: %(default)s)")
    ap.add_argument("--rig", choices=io.RIG_TYPES, default="parallel", help="rig type (default: %(default)s)")
    ap.add_argument("--seed", type=int, default=DEFAULT_SEED, help="seed of every random choice (default: %(default)s)")
    ap.add_argument("--supersampling", type=int, default=3,
                    help="s x s samples per pixel (default: %(default)s)")
    ap.add_argument("--click-noise-px", type=float, default=1.0,
                    help="sigma of the click noise on capture/landmarks.json, px (default: %(default)s)")
    ap.add_argument("--name", default="sample_capture", help="subject name recorded in gt/meta.json (default: %(default)s)")
    args = ap.parse_args(argv)
    logging.basicConfig(level=logging.INFO, format="%(message)s")
    t0 = time.perf_counter()
    capture, meta = build_capture(args.seed, args.rig, args.supersampling, args.click_noise_px, args.name)
    write_capture_folder(args.out, capture, meta)
    log.info("wrote %s (%s rig, seed %d) in %.2f s", args.out, args.rig, args.seed, time.perf_counter() - t0)
    return 0


if __name__ == "__main__":
    sys.exit(main())

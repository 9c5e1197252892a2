"""Measure the sender (``workbench.affect.tracking``) on the expression dev videos.

Usage::

    python pipelines/measure_track.py [--data ../shared/data/expression_dev] [--work DIR] [--out JSON]

Per subject of DATA (``subject_*/capture``, ``video/sender.mp4``, ``video/calib.json``,
``video/truth.json``): reconstructs the capture into WORK (once; reused when WORK/<subject> has
params.json), tracks the video and prints the face-found fraction, the dominant emotion on clear
frames with a confusion table, the per-emotion Pearson correlation over the video, the head
rotation error (geodesic angle of ``R_camera`` against ``R_rel``: median, p90) and the speed as a
fraction of real time, with OpenCV SIFT (detect + match of the capture pair, one thread) timed in
the same run as the machine's reference.

The emotion mapping is learned on the dev videos (``learn_track_mapping.py``), so it is measured
cross-validated: learned on every other subject, tested on this one. The in-sample figures (learned
on the same subject), the shipped mapping's (``track_mapping.json``, what ``track`` uses: on people
other than the dev set's, the figure that counts; on the dev videos it includes this subject) and
the library's prototypes (nothing learned) are printed beside it.

The measurement is ``workbench.eval.tracking``. Clear frames (the issue's rule): one true weight >= 0.6 and the others < 0.1, or all < 0.05
(neutral); ours: the largest weight if >= 0.3, else neutral.
"""
from __future__ import annotations

from workbench.cli._paths import REPO

import argparse
import logging
import sys
from pathlib import Path

import numpy as np

from workbench import io
from workbench.eval.reference import sift_reference_s
from workbench.eval.tracking import (CLASSES, agreement_text, evaluate, filter_lag_frames, raw_intensities, read_truth,
                                     reconstruction, subjects, subjects_agreement, track, write_mapping)


def _confusion_text(conf) -> str:
    w = 9
    lines = ["true \\ ours".ljust(12) + "".join(c[:7].rjust(w) for c in CLASSES)]
    for i, row in enumerate(conf):
        lines.append(CLASSES[i].ljust(12) + "".join(str(x).rjust(w) for x in row))
    return "\n".join(lines)


def main(argv=None) -> int:
    from workbench.affect import emotion_mapping as em
    from workbench.affect import tracking as tk

    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--data", type=Path, default=REPO.parent / "shared" / "data" / "expression_dev")
    ap.add_argument("--work", type=Path, default=Path("/tmp/workbench_measure_track"),
                    help="reconstructions of the captures go here (default: %(default)s)")
    ap.add_argument("--out", type=Path, default=None, help="also write the figures as JSON here")
    args = ap.parse_args(argv)
    logging.basicConfig(level=logging.WARNING, format="%(levelname)s %(name)s: %(message)s")
    import cv2

    cv2.setNumThreads(1)
    config = tk.TrackerConfig()
    subs = subjects(args.data)
    rdirs = {s.name: reconstruction(s, args.work) for s in subs}
    raw, persons = {}, {}
    for s in subs:
        raw[s.name], persons[s.name] = raw_intensities(s, rdirs[s.name], config)
    truth = {s.name: read_truth(s) for s in subs}
    mats = {s.name: em.learn_mapping(raw[s.name], truth[s.name][0][:len(raw[s.name])]) for s in subs}
    tmp = args.work / "mappings"
    tmp.mkdir(parents=True, exist_ok=True)
    report = {}
    for s in subs:
        others = [o for o in subs if o is not s]
        A = np.concatenate([raw[o.name] for o in others])
        Wt = np.concatenate([truth[o.name][0][:len(raw[o.name])] for o in others])
        cv_path, in_path = tmp / f"cv_for_{s.name}.json", tmp / f"in_{s.name}.json"
        write_mapping(cv_path, em.learn_mapping(A, Wt), persons[s.name], config.basis, [o.name for o in others])
        write_mapping(in_path, mats[s.name], persons[s.name], config.basis, [s.name])
        sift = sift_reference_s(io.read_capture(s / "capture"))
        rows = {}
        metric = tk.person_metric(persons[s.name])
        shipped = em.load_mapping(persons[s.name], em.MAPPING_FILE)
        runs = (("cross-validated", cv_path), ("in-sample", in_path), ("shipped", em.MAPPING_FILE),
                ("prototypes (nothing learned)", None))
        for label, mp in runs:
            frames, sec, dur, stages, _ = track(s, rdirs[s.name], config, mp)
            ev = evaluate(frames, *truth[s.name])
            ev["track_over_real_time"] = sec / dur
            ev["stages_over_real_time"] = {k: v / dur for k, v in stages.items()}
            ev["track_over_sift"] = sec / len(frames) / sift
            if mp is not None:
                m = em.load_mapping(persons[s.name], mp)
                unf = np.array([m.weights(a, persons[s.name].prototypes, metric) for a in raw[s.name]])
                ev["filter_lag_frames"] = filter_lag_frames([f.weights for f in frames], unf)
            rows[label] = ev
        report[s.name] = {"sift_reference_s": sift, "results": rows}
        print(f"\n=== {s.name}: {rows['cross-validated']['frames']} frames; SIFT reference {sift * 1000:.0f} ms "
              "(machine shared with other jobs)")
        for label, ev in rows.items():
            what = f" (what track uses: {shipped.source})" if label == "shipped" else ""
            print(f"-- mapping {label}{what}: found {ev['found']}/{ev['frames']}, clear-frame accuracy "
                  f"{100 * ev['clear_accuracy']:.1f} % of {ev['clear_frames']}, correlation median "
                  f"{ev['correlation_median']:.2f} (" + ", ".join(f"{e} {c:.2f}" for e, c in ev["correlation"].items())
                  + f"), rotation error median {ev['rotation_error_deg_median']:.2f} deg, p90 "
                  f"{ev['rotation_error_deg_p90']:.2f} deg; track {ev['track_over_real_time']:.2f} x real time "
                  f"({ev['track_over_sift']:.2f} x SIFT per frame)"
                  + (f"; weight filter lag {ev['filter_lag_frames']} frames" if "filter_lag_frames" in ev else ""))
            if mp is not None:
                print(_confusion_text(ev["confusion"]))
    if len(subs) > 1:
        ag = subjects_agreement([raw[s.name] for s in subs], [truth[s.name] for s in subs],
                                [persons[s.name] for s in subs])
        report["prototype_agreement"] = {"people": [s.name for s in subs], **ag}
        print(f"\n=== the prototypes of {', '.join(s.name for s in subs)}")
        print(agreement_text(ag))
    if args.out:
        io.write_json(args.out, report)
    return 0


if __name__ == "__main__":
    sys.exit(main())

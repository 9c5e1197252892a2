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
on the same subject) and the library's prototypes (nothing learned) are printed beside it.

Clear frames: one true weight >= 0.6 and the others < 0.1, or all < 0.05
(neutral); ours: the largest weight if >= 0.3, else neutral.
"""
from __future__ import annotations

from workbench.cli._paths import REPO

import argparse
import json
import logging
import sys
import time
from pathlib import Path

import numpy as np

from workbench import io
from workbench.eval.reference import sift_reference_s

log = logging.getLogger("workbench")
CLASSES = ("neutral", "happy", "sad", "fear", "disgust", "anger", "surprise")


def subjects(data: Path) -> list:
    out = sorted(p for p in Path(data).glob("subject_*") if (p / "video" / "truth.json").is_file())
    if not out:
        raise FileNotFoundError(f"{data}: no subject_*/video/truth.json (the expression dev set)")
    return out


def reconstruction(subject: Path, work: Path) -> Path:
    """WORK/<subject>: the capture reconstructed (reused when present)."""
    rdir = Path(work) / subject.name
    if not (rdir / "params.json").is_file():
        from workbench.cli import reconstruct

        rc = reconstruct.main([str(subject / "capture"), "--out", str(rdir), "--no-report"])
        if rc != 0:
            raise RuntimeError(f"reconstructing {subject / 'capture'} failed (exit {rc})")
    return rdir


def read_truth(subject: Path):
    from workbench.affect.tracking import EMOTIONS

    d = json.loads((subject / "video" / "truth.json").read_text())
    W = np.array([[f["weights"][e] for e in EMOTIONS] for f in d["frames"]])
    R = np.array([f["R_rel"] for f in d["frames"]])
    return W, R


def clear_labels(W) -> tuple:
    """(clear mask, label index into CLASSES) of true weights (T, 6)."""
    W = np.asarray(W)
    one = ((W >= 0.6).sum(1) == 1) & ((W >= 0.1).sum(1) == 1)
    neutral = W.max(1) < 0.05
    return one | neutral, np.where(neutral, 0, W.argmax(1) + 1)


def our_labels(W) -> np.ndarray:
    W = np.asarray(W)
    return np.where(W.max(1) >= 0.3, W.argmax(1) + 1, 0)


def evaluate(frames, W_true, R_true) -> dict:
    """The reported figures for tracked frames against the truth."""
    from workbench.affect.tracking import EMOTIONS, geodesic_deg

    n = min(len(frames), len(W_true))
    W = np.array([f.weights for f in frames[:n]])
    Wt, Rt = np.asarray(W_true)[:n], np.asarray(R_true)[:n]
    clear, truth = clear_labels(Wt)
    ours = our_labels(W)
    conf = np.zeros((7, 7), int)
    for a, b in zip(truth[clear], ours[clear]):
        conf[a, b] += 1
    corr = {}
    for k, e in enumerate(EMOTIONS):
        sa, sb = W[:, k].std(), Wt[:, k].std()
        corr[e] = float(np.corrcoef(W[:, k], Wt[:, k])[0, 1]) if sa > 1e-9 and sb > 1e-9 else 0.0
    err = np.array([geodesic_deg(f.R_camera, r) for f, r in zip(frames[:n], Rt)])
    return {"frames": n, "found": int(sum(f.found for f in frames[:n])),
            "clear_frames": int(clear.sum()), "clear_accuracy": float((truth == ours)[clear].mean()),
            "confusion": conf.tolist(), "correlation": corr, "correlation_median": float(np.median(list(corr.values()))),
            "rotation_error_deg_median": float(np.median(err)), "rotation_error_deg_p90": float(np.percentile(err, 90)),
            "rotation_error_deg_max": float(err.max())}


def track(subject: Path, rdir: Path, config, mapping_path):
    """(frames, seconds of tracking, video duration) with the real Tracker."""
    from workbench.affect.tracking_run import track_video
    from workbench.cli import track as cli_track

    rec, person, camera, mapping, _ = cli_track.prepare(rdir, subject / "video" / "calib.json", subject / "capture",
                                                         config, mapping_path)
    t0 = time.perf_counter()
    res = track_video(subject / "video" / "sender.mp4", rec, person, camera, config, mapping)
    sec = time.perf_counter() - t0
    return res["frames"], sec, len(res["frames"]) / res["info"].fps, res["timings_s"], person


def raw_intensities(subject: Path, rdir: Path, config):
    """(T, k) basis intensities of the tracker without the mapping and the filter (for learning)."""
    import dataclasses

    cfg = dataclasses.replace(config, min_cutoff_hz=None)
    frames, _, _, _, person = track(subject, rdir, cfg, None)
    return np.array([f.intensities for f in frames]), person


def write_mapping(path: Path, M, person, basis: str, learned_on: list) -> None:
    from workbench.affect.tracking import EMOTIONS, feature_names

    signed = M.shape[1] == 2 * len(person.basis_names) + 1
    io.write_json(path, {
        "what": "emotion weights = clip(matrix[e] . features, 0, 1) per emotion e, features as 'inputs' names them "
                "(AU+ / AU- the positive and negative parts of a signed intensity, 1 the offset); intensities of the "
                "tracker's basis fit (workbench.affect.tracking); learned by non-negative least squares of the dev "
                "videos' true weights (another expression model: the Surrey Face Model's scan-based blendshapes) "
                "on the tracked intensities; re-learn with python pipelines/learn_track_mapping.py when "
                "meshes/emotions.json changes (the fingerprint names the basis it was learned on)",
        "basis": basis, "basis_names": list(person.basis_names), "fingerprint": person.fingerprint,
        "inputs": list(feature_names(person.basis_names, signed)),
        "learned_on": learned_on,
        "matrix": {e: [round(float(x), 4) for x in M[k]] for k, e in enumerate(EMOTIONS)},
    })


def filter_lag_frames(filtered, unfiltered, max_lag: int = 6) -> int:
    """The shift (frames) that best aligns the filtered weights with the unfiltered ones."""
    f, u = np.asarray(filtered, float), np.asarray(unfiltered, float)
    best, best_c = 0, -np.inf
    for k in range(max_lag + 1):
        a, b = f[k:].ravel(), u[:len(u) - k].ravel()
        c = float(np.corrcoef(a, b)[0, 1])
        if c > best_c:
            best, best_c = k, c
    return best


def _confusion_text(conf) -> str:
    w = 9
    lines = ["true \\ ours".ljust(12) + "".join(c[:7].rjust(w) for c in CLASSES)]
    for i, row in enumerate(conf):
        lines.append(CLASSES[i].ljust(12) + "".join(str(x).rjust(w) for x in row))
    return "\n".join(lines)


def main(argv=None) -> int:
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
    mats = {s.name: tk.learn_mapping(raw[s.name], truth[s.name][0][:len(raw[s.name])], config.signed) for s in subs}
    tmp = args.work / "mappings"
    tmp.mkdir(parents=True, exist_ok=True)
    report = {}
    for s in subs:
        others = [o for o in subs if o is not s]
        A = np.concatenate([raw[o.name] for o in others])
        Wt = np.concatenate([truth[o.name][0][:len(raw[o.name])] for o in others])
        cv_path, in_path = tmp / f"cv_for_{s.name}.json", tmp / f"in_{s.name}.json"
        write_mapping(cv_path, tk.learn_mapping(A, Wt, config.signed), persons[s.name], config.basis, [o.name for o in others])
        write_mapping(in_path, mats[s.name], persons[s.name], config.basis, [s.name])
        sift = sift_reference_s(io.read_capture(s / "capture"))
        rows = {}
        for label, mp in (("cross-validated", cv_path), ("in-sample", in_path), ("prototypes (nothing learned)", None)):
            frames, sec, dur, stages, _ = track(s, rdirs[s.name], config, mp)
            ev = evaluate(frames, *truth[s.name])
            ev["track_over_real_time"] = sec / dur
            ev["stages_over_real_time"] = {k: v / dur for k, v in stages.items()}
            ev["track_over_sift"] = sec / len(frames) / sift
            if mp is not None:
                m = tk.load_mapping(persons[s.name], mp)
                unf = np.array([m.weights(a, persons[s.name].prototypes) for a in raw[s.name]])
                ev["filter_lag_frames"] = filter_lag_frames([f.weights for f in frames], unf)
            rows[label] = ev
        report[s.name] = {"sift_reference_s": sift, "results": rows}
        print(f"\n=== {s.name}: {rows['cross-validated']['frames']} frames; SIFT reference {sift * 1000:.0f} ms "
              "(machine shared with other jobs)")
        for label, ev in rows.items():
            print(f"-- mapping {label}: found {ev['found']}/{ev['frames']}, clear-frame accuracy "
                  f"{100 * ev['clear_accuracy']:.1f} % of {ev['clear_frames']}, correlation median "
                  f"{ev['correlation_median']:.2f} (" + ", ".join(f"{e} {c:.2f}" for e, c in ev["correlation"].items())
                  + f"), rotation error median {ev['rotation_error_deg_median']:.2f} deg, p90 "
                  f"{ev['rotation_error_deg_p90']:.2f} deg; track {ev['track_over_real_time']:.2f} x real time "
                  f"({ev['track_over_sift']:.2f} x SIFT per frame)"
                  + (f"; weight filter lag {ev['filter_lag_frames']} frames" if "filter_lag_frames" in ev else ""))
            if label != "prototypes (nothing learned)":
                print(_confusion_text(ev["confusion"]))
    if args.out:

        io.write_json(args.out, report)
    return 0


if __name__ == "__main__":
    sys.exit(main())

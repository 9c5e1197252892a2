"""The sender (``workbench.affect.tracking``) measured on the expression dev videos
(``workbench measure-track``, ``workbench learn-track-mapping``).

A subject folder holds ``capture/``, ``video/sender.mp4``, ``video/calib.json`` and
``video/truth.json`` (true emotion weights and head rotation ``R_rel`` per frame). Figures: the
face-found fraction, the dominant emotion on clear frames with a confusion table, the per-emotion
Pearson correlation over the video and the head rotation error (geodesic angle of ``R_camera``
against ``R_rel``).

Clear frames (the issue's rule): one true weight >= 0.6 and the others < 0.1, or all < 0.05
(neutral); ours: the largest weight if >= 0.3, else neutral.
"""
from __future__ import annotations

import json
import time
from pathlib import Path

import numpy as np

from workbench import io

CLASSES = ("neutral", "happy", "sad", "fear", "disgust", "anger", "surprise")


def subjects(data: Path) -> list:
    out = sorted(p for p in Path(data).glob("subject_*") if (p / "video" / "truth.json").is_file())
    if not out:
        raise FileNotFoundError(f"{data}: no subject_*/video/truth.json (the expression dev set)")
    return out


def reconstruction(subject: Path, work: Path) -> Path:
    """WORK/<subject>: the capture reconstructed, reused only when it was made from this capture
    (its ``neutral_view.png`` is the capture's left image: another data set's subject_01 in the
    same WORK is another person)."""
    rdir = Path(work) / subject.name
    if not _made_from(rdir, subject / "capture"):
        from workbench.pipeline import reconstruct_folder

        reconstruct_folder(subject / "capture", rdir, report=False)
    return rdir


def _made_from(rdir: Path, capture: Path) -> bool:
    from workbench import io

    view = rdir / "neutral_view.png"
    if not ((rdir / "params.json").is_file() and view.is_file() and (capture / "left.png").is_file()):
        return False
    a, b = io.read_image_rgb(view), io.read_image_rgb(capture / "left.png")
    return a.shape == b.shape and bool(np.array_equal(a, b))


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
    """The issue's figures for tracked frames against the truth."""
    from workbench.affect.tracking import EMOTIONS
    from workbench.conversions import rotation_angle_deg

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
    err = np.array([rotation_angle_deg(f.R_camera, r) for f, r in zip(frames[:n], Rt)])
    return {"frames": n, "found": int(sum(f.found for f in frames[:n])),
            "clear_frames": int(clear.sum()), "clear_accuracy": float((truth == ours)[clear].mean()),
            "confusion": conf.tolist(), "correlation": corr, "correlation_median": float(np.median(list(corr.values()))),
            "rotation_error_deg_median": float(np.median(err)), "rotation_error_deg_p90": float(np.percentile(err, 90)),
            "rotation_error_deg_max": float(err.max())}


def track(subject: Path, rdir: Path, config, mapping_path):
    """(frames, seconds of tracking, video duration, seconds per stage, person) with the real Tracker."""
    from workbench.affect import video_tracking as vt

    rec, person, camera, mapping, _ = vt.prepare_tracking(rdir, subject / "video" / "calib.json", subject / "capture",
                                                          config, mapping_path)
    t0 = time.perf_counter()
    res = vt.track_video(subject / "video" / "sender.mp4", rec, person, camera, config, mapping)
    sec = time.perf_counter() - t0
    return res["frames"], sec, len(res["frames"]) / res["info"].fps, res["timings_s"], person


def raw_intensities(subject: Path, rdir: Path, config):
    """(T, k) basis intensities of the tracker, relative to the person's neutral, without the
    filter (for learning; the mapping does not change them)."""
    import dataclasses

    cfg = dataclasses.replace(config, min_cutoff_hz=None)
    frames, _, _, _, person = track(subject, rdir, cfg, None)
    return np.array([f.intensities for f in frames]), person


def write_mapping(path: Path, Q, person, basis: str, learned_on: list, agreement: dict | None = None) -> None:
    """Write prototypes ``Q`` (k, 6) (``emotion_mapping.learn_mapping``) as a mapping file, with
    ``emotion_mapping.prototype_agreement`` of the people it was learned on when given."""
    from workbench.affect.emotion_mapping import EMOTIONS

    io.write_json(path, {
        "what": "per emotion, its prototype: the intensities of the tracker's basis (basis_names, workbench.affect."
                "tracking) that the emotion shows at weight 1, relative to the person's neutral; a frame's weights "
                "are the bounded least-squares fit of its intensities by the six, in millimetres of the person's "
                "own fields (workbench.affect.emotion_mapping). Learned by least squares of the tracked "
                "intensities on the dev videos' true weights (another expression model: the Surrey Face Model's "
                "scan-based blendshapes); re-learn with python pipelines/learn_track_mapping.py when "
                "meshes/emotions.json changes (the fingerprint names the basis it was learned on)",
        "basis": basis, "basis_names": list(person.basis_names), "fingerprint": person.fingerprint,
        "learned_on": learned_on,
        "prototypes": {e: [round(float(x), 4) for x in Q[:, k]] for k, e in enumerate(EMOTIONS)},
        **({"agreement": {"what": "per emotion, each person's own prototype (emotion_mapping.prototype_agreement): "
                                  "size_mm = its displacement over the fitted landmarks (root sum of squares, "
                                  "in learned_on's order), cosine = the agreement of the people's directions (1 = "
                                  "the same), size_without_turn_mm = its size learned beside a linear response to "
                                  "the true head rotation",
                          **agreement}} if agreement else {}),
    })


def subjects_agreement(raw: list, truths: list, persons: list) -> dict:
    """``emotion_mapping.prototype_agreement`` of dev subjects: per subject its raw intensities
    (:func:`raw_intensities`), its :func:`read_truth` (weights, rotations) and its person model."""
    from workbench.affect.emotion_mapping import prototype_agreement
    from workbench.affect.tracking import person_metric
    from workbench.conversions import rotation_vector

    return prototype_agreement(raw, [W[:len(a)] for a, (W, _) in zip(raw, truths)],
                               [person_metric(p) for p in persons],
                               [np.array([rotation_vector(r) for r in R[:len(a)]]) for a, (_, R) in zip(raw, truths)])


def agreement_text(agreement: dict) -> str:
    """``emotion_mapping.prototype_agreement``'s figures, a line per emotion."""
    lines = ["each person's own prototype (mm of landmark displacement, root sum of squares), the agreement of "
             "their directions (cosine), and its size once the head's turn is learned beside it:"]
    for e, d in agreement.items():
        lines.append(f"  {e:9s} size {' / '.join(f'{x:.1f}' for x in d['size_mm'])} mm, cosine {d['cosine']:.2f}"
                     + (f", without the turn {' / '.join(f'{x:.1f}' for x in d['size_without_turn_mm'])} mm"
                        if "size_without_turn_mm" in d else ""))
    return "\n".join(lines)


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

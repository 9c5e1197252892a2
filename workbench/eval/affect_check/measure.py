"""Can an observer read the avatar's emotions? Renders of each emotion scored by a photo-trained classifier.

Per person: the neutral capture is reconstructed and animated (the project's own pipelines),
each class (neutral + six emotions) is rendered front and at +-20 deg of yaw in each viewer,
and every image, together with the scan-based expressions of the same person (peak frames of
``video/sender.mp4``), is cropped by a face detector and scored by :mod:`.classifier`.
Nothing here shares a constant with the expression code: the classes come from the
classifier, the emotion names from the project's public list.
"""
from __future__ import annotations

import logging
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from workbench import io
from workbench.conversions import rot_y
from workbench.types import StageError

from .classifier import CLASS_OF_EMOTION, FER_CLASSES

log = logging.getLogger("workbench")

CLASSES = ("neutral", "happy", "sad", "fear", "disgust", "anger", "surprise")
VIEWS = {"front": 0.0, "yaw+20": 20.0, "yaw-20": -20.0}   # camera yaw toward the subject's left, degrees
VIEWERS = ("ours", "three", "telepresence")
RENDER_PX = 480
# the targets the measurement reports pass or fail against
MIN_READ_PER_RENDER = 4
READ_RATE_FLOOR = 0.75
MIN_RATIO = 2.0
MAX_PACKAGE_BYTES = 25_000


@dataclass(frozen=True)
class Person:
    """One person: a capture to reconstruct or a reconstruct folder, and the sender video folder."""

    name: str
    capture_dir: Path | None
    reconstruct_dir: Path | None
    video_dir: Path | None


def find_person(path: Path) -> Person:
    """A person folder (``capture/``, ``video/``), a capture folder or a reconstruct folder."""
    path = Path(path)
    if not path.exists():
        raise io.CaptureError(f"{path}: folder not found (give person folders with capture/ and video/, "
                              "capture folders or reconstruct folders)", file=path)
    if not path.is_dir():
        raise io.CaptureError(f"{path}: is a file, not a person, capture or reconstruct folder", file=path)
    if (path / "capture" / "calib.json").is_file():
        video = path / "video"
        return Person(path.name, path / "capture", None, video if video.is_dir() else None)
    if (path / "calib.json").is_file():
        video = path.parent / "video"
        return Person(path.parent.name if path.name == "capture" else path.name, path, None,
                      video if video.is_dir() else None)
    if (path / "params.json").is_file():
        params = io.read_reconstruct_params(path / "params.json").data
        video, name = None, path.name
        rec = params.get("capture_dir")
        if isinstance(rec, str) and (path / rec / "calib.json").is_file():
            cap = (path / rec).resolve()
            cand = cap.parent / "video"
            video = cand if cand.is_dir() else None
            if cap.name == "capture":         # PERSON/capture: the person's name, as for a capture folder
                name = cap.parent.name
        return Person(name, None, path, video)
    raise io.CaptureError(f"{path}: neither a person folder (capture/calib.json), a capture folder (calib.json) "
                          "nor a reconstruct folder (params.json)", file=path)


# ----------------------------------------------------------------------------- images

def ours_images(anim_dir: Path, rdir: Path, views=VIEWS) -> dict:
    """{(class, view): RGB}: the displayed avatar of ``avatar.glb`` (the states every viewer shows:
    closed lips, mouth interior, eyes, folds) in the project's renderer (workbench.render) under its
    portrait key + fill light (the skin receives the key's cast shadows; the mouth interior, whose
    colours paint its shadow in, does not), in the face's template axes, turned about its vertical
    axis by -yaw (= the camera at +yaw)."""
    from workbench.affect import avatar as avatar_display, gltf
    from workbench.render import rendering

    avatar = gltf.read_avatar(anim_dir / "avatar.glb")
    frames = avatar["frames"]
    missing = [c for c in CLASSES if c not in frames]
    if missing:
        raise StageError("affect", f"{anim_dir / 'avatar.glb'}: no morph target for {', '.join(missing)}")
    neutral = frames["neutral"]
    centre = 0.5 * (neutral.min(0) + neutral.max(0))      # one pivot for every class of a person
    receivers = avatar_display.face_shadow_receivers(avatar["faces"])
    out = {}
    for c in CLASSES:
        for view, yaw in views.items():
            vr = (frames[c] - centre) @ rot_y(-yaw).T + centre
            out[(c, view)] = rendering.render_mesh(vr, avatar["faces"], uvs=avatar["uvs"], texture=avatar["texture_rgb"],
                                                   view="front", width=RENDER_PX, height=RENDER_PX,
                                                   lighting="portrait", shadow_receivers=receivers)
    return out


def browser_images(shots: dict, views=VIEWS) -> dict:
    return {(c, view): shots[(None if c == "neutral" else c, yaw)] for c in CLASSES for view, yaw in views.items()}


# ----------------------------------------------------------------------------- scoring

def score(detector, classifier, rgb: np.ndarray, name: str) -> dict:
    crop = detector.crop(rgb, name)
    p = classifier.classify(crop.gray_64)[0]
    return {"probs": {k: float(f"{v:.6g}") for k, v in zip(FER_CLASSES, p)}, "top": FER_CLASSES[int(p.argmax())],
            "crop_box_px": list(crop.box_px), "detector_score": round(crop.score, 3), "_crop": crop}


def crop_rgb(rgb: np.ndarray, box, size: int = 160) -> np.ndarray:
    """The square colour crop ``box`` = (x0, y0, side) px of an RGB image, edge pixels repeated, at ``size``."""
    import cv2

    x0, y0, s = box
    pad = max(0, -x0, -y0, x0 + s - rgb.shape[1], y0 + s - rgb.shape[0])
    img = cv2.copyMakeBorder(rgb, pad, pad, pad, pad, cv2.BORDER_REPLICATE) if pad else rgb
    return cv2.resize(img[y0 + pad:y0 + pad + s, x0 + pad:x0 + pad + s], (size, size), interpolation=cv2.INTER_AREA)


def annotate(entry: dict, emotion: str) -> dict:
    cls = CLASS_OF_EMOTION[emotion]
    entry["read_as_itself"] = entry["top"] == cls
    entry["p_itself"] = entry["probs"][cls]
    return entry


# ----------------------------------------------------------------------------- summaries

def summarize(results: dict, viewers) -> dict:
    """Per render: classes read of 7; per emotion: read rate against the scans; probability ratios; targets."""
    people = list(results)
    per_render, ratios, rates = [], [], []
    for person in people:
        r = results[person]
        scan = r.get("scan")
        for viewer in viewers:
            for view in r["renders"][viewer]:
                ent = {c: r["renders"][viewer][view][c] for c in CLASSES}
                n = sum(e["read_as_itself"] for e in ent.values())
                per_render.append({"person": person, "viewer": viewer, "view": view, "read_of_7": n,
                                   "read": [c for c in CLASSES if ent[c]["read_as_itself"]]})
                for c in CLASSES[1:]:
                    cls = CLASS_OF_EMOTION[c]
                    p_e, p_n = ent[c]["probs"][cls], ent["neutral"]["probs"][cls]
                    row = {"person": person, "viewer": viewer, "view": view, "emotion": c,
                           "p_emotion_on_render": p_e, "p_emotion_on_neutral_render": p_n,
                           "ratio": _ratio(p_e, p_n)}
                    if scan:
                        row["scan_ratio"] = _ratio(scan[c]["probs"][cls], scan["neutral"]["probs"][cls])
                    ratios.append(row)
    scan_people = [p for p in people if results[p].get("scan")]
    for c in CLASSES:
        row = {"emotion": c}
        for viewer in viewers:
            got = [e[c]["read_as_itself"] for p in people for e in results[p]["renders"][viewer].values()]
            row[f"{viewer}_read"] = f"{sum(got)}/{len(got)}"
            row[f"{viewer}_rate"] = sum(got) / len(got)
        got_s = [results[p]["scan"][c]["read_as_itself"] for p in scan_people]
        row["scan_read"] = f"{sum(got_s)}/{len(got_s)}" if got_s else "no video"
        row["scan_rate"] = sum(got_s) / len(got_s) if got_s else None
        if c != "neutral":
            for viewer in viewers:
                rs = [r["ratio"] for r in ratios if r["emotion"] == c and r["viewer"] == viewer]
                row[f"{viewer}_ratio_median"] = float(np.median(rs))
            cls = CLASS_OF_EMOTION[c]
            ss = [_ratio(results[p]["scan"][c]["probs"][cls], results[p]["scan"]["neutral"]["probs"][cls])
                  for p in scan_people]
            row["scan_ratio_median"] = float(np.median(ss)) if ss else None
        rates.append(row)
    return {"per_render": per_render, "per_emotion": rates, "ratios": ratios,
            "targets": _targets(per_render, rates, ratios, viewers)}


def second_entry(probs: dict, emotion: str) -> dict:
    """A crop's reading by the second classifier (probabilities keyed by our class names)."""
    top = max(probs, key=probs.get)
    return {"probs": {k: float(f"{v:.6g}") for k, v in probs.items()}, "top": top,
            "read_as_itself": top == emotion, "p_itself": float(f"{probs[emotion]:.6g}")}


def second_summary(results: dict, viewers) -> dict:
    """The second classifier's reads: per render (classes read of 7), per class for each viewer and the scans."""
    per_render, read = [], {v: {c: [] for c in CLASSES} for v in (*viewers, "scan")}
    for person, r in results.items():
        for viewer in viewers:
            for view, ent in r["renders"][viewer].items():
                got = [c for c in CLASSES if ent[c]["second_classifier"]["read_as_itself"]]
                per_render.append({"person": person, "viewer": viewer, "view": view, "read_of_7": len(got), "read": got})
                for c in CLASSES:
                    read[viewer][c].append(c in got)
        for c, e in (r.get("scan") or {}).items():
            read["scan"][c].append(e["second_classifier"]["read_as_itself"])
    counts = {v: {c: f"{sum(x)}/{len(x)}" for c, x in d.items() if x} for v, d in read.items()}
    return {"per_render": per_render, "renders_reaching_4": sum(r["read_of_7"] >= 4 for r in per_render),
            "read": counts, "ours_read": counts.get("ours", {})}


def _ratio(p: float, q: float) -> float:
    return float(p / max(q, 1e-9))


def _targets(per_render, rates, ratios, viewers) -> list:
    out = []
    worst = min((r["read_of_7"] for r in per_render), default=0)
    ok = sum(r["read_of_7"] >= MIN_READ_PER_RENDER for r in per_render)
    out.append({"target": f"per render (person x viewer x view) >= {MIN_READ_PER_RENDER} of 7 classes read",
                "measured": f"{ok}/{len(per_render)} renders reach it; worst {worst} of 7",
                "pass": ok == len(per_render)})
    for viewer in viewers:
        fails = []
        for row in rates:
            rate, scan = row[f"{viewer}_rate"], row["scan_rate"]
            if not (rate >= READ_RATE_FLOOR or (scan is not None and rate >= scan)):
                fails.append(f"{row['emotion']} {row[f'{viewer}_read']} (scan {row['scan_read']})")
        out.append({"target": f"{viewer}: each class read at least as often as its scan-based counterpart "
                              f"(or in >= {READ_RATE_FLOOR:.0%} of renders)",
                    "measured": "all classes" if not fails else "short: " + "; ".join(fails), "pass": not fails})
    for viewer in viewers:
        rows = [r for r in ratios if r["viewer"] == viewer]
        bad = [r for r in rows if r["ratio"] < min(MIN_RATIO, r.get("scan_ratio", MIN_RATIO))]
        by_e = {}
        for r in bad:
            by_e.setdefault(r["emotion"], 0)
            by_e[r["emotion"]] += 1
        out.append({"target": f"{viewer}: p(emotion | its render) >= {MIN_RATIO:g} x p(emotion | neutral render), "
                              "or >= the scans' ratio of the same person",
                    "measured": (f"{len(rows) - len(bad)}/{len(rows)} renders reach it"
                                 + ("" if not bad else "; short: " + ", ".join(f"{e} {n}x" for e, n in by_e.items()))),
                    "pass": not bad})
    return out


def table_rows(results: dict, viewers) -> list:
    """One row per person x viewer x view (and per person's scan): top class and p(itself) per class."""
    rows = []
    for person, r in results.items():
        for viewer in viewers:
            for view in r["renders"][viewer]:
                row = {"person": person, "viewer": viewer, "view": view}
                n = 0
                for c in CLASSES:
                    e = r["renders"][viewer][view][c]
                    n += e["read_as_itself"]
                    row[c] = f"{'+' if e['read_as_itself'] else '-'} {e['top']} ({e['p_itself']:.2f})"
                row["read_of_7"] = n
                rows.append(row)
        if r.get("scan"):
            row = {"person": person, "viewer": "scan video", "view": "peak frames"}
            n = 0
            for c in CLASSES:
                e = r["scan"][c]
                n += e["read_as_itself"]
                row[c] = f"{'+' if e['read_as_itself'] else '-'} {e['top']} ({e['p_itself']:.2f})"
            row["read_of_7"] = n
            rows.append(row)
    return rows


def emotion_rows(summary: dict, viewers) -> list:
    """Per class: read counts per viewer and for the scans, median probability ratios (printable)."""
    out = []
    for r in summary["per_emotion"]:
        row = {"class": r["emotion"], **{f"{v} read": r[f"{v}_read"] for v in viewers}, "scan read": r["scan_read"]}
        for v in viewers:
            x = r.get(f"{v}_ratio_median")
            row[f"{v} ratio"] = "" if x is None else f"{x:.2f}"
        x = r.get("scan_ratio_median")
        row["scan ratio"] = "" if x is None else f"{x:.2f}"
        out.append(row)
    return out


def format_table(rows: list) -> str:
    if not rows:
        return ""
    cols = list(dict.fromkeys(k for r in rows for k in r))
    rows = [{c: r.get(c, "") for c in cols} for r in rows]
    w = {c: max(len(c), *(len(str(r[c])) for r in rows)) for c in cols}
    line = lambda r: " | ".join(str(r[c]).ljust(w[c]) for c in cols)  # noqa: E731
    return "\n".join([line({c: c for c in cols}), "-+-".join("-" * w[c] for c in cols), *map(line, rows)])


def _text_tile(text: str, size: int) -> np.ndarray:
    import cv2

    img = np.full((size, size, 3), 255, np.uint8)
    cv2.putText(img, text, (8, size // 2), cv2.FONT_HERSHEY_SIMPLEX, 0.9, (30, 30, 30), 2, cv2.LINE_AA)
    return img


def grid_image(person_result: dict, images: dict, viewers, tile_px: int = 200) -> np.ndarray:
    """Rows = classes; columns = ours front / +20 / -20, the other viewers' front, the scan peak frame:
    the classifier's crop of each (colour), labelled with its top class and p(the row's class)."""
    from workbench.render.compositing import image_grid

    tiles, labels = [], []
    short = {"front": "0", "yaw+20": "+20", "yaw-20": "-20"}
    rend = person_result["renders"]
    first = lambda vw: "front" if "front" in rend[vw] else next(iter(rend[vw]))  # noqa: E731
    cols = ([("ours", v) for v in rend.get("ours", {})] + [(vw, first(vw)) for vw in viewers if vw != "ours"]
            + [("scan", None)])
    for c in CLASSES:
        tiles.append(_text_tile(c, tile_px))
        labels.append("")
        for viewer, view in cols:
            if viewer == "scan":
                e = (person_result.get("scan") or {}).get(c)
                img = images.get(("scan", c))
                head = f"scan f{e['frame']}" if e else "scan: none"
            else:
                e = person_result["renders"][viewer][view][c]
                img = images[(viewer, view, c)]
                head = f"{viewer[:5]} {short.get(view, view)}"
            if e is None or img is None:
                tiles.append(np.full((tile_px, tile_px, 3), 255, np.uint8))
                labels.append(head)
                continue
            tiles.append(crop_rgb(img, e["crop_box_px"], tile_px))
            labels.append(f"{'+' if e['read_as_itself'] else '-'}{head}: {e['top'][:5]} {e['p_itself']:.2f}")
    return image_grid(tiles, len(cols) + 1, labels)

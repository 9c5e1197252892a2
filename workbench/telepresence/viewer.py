"""The receiver page: a self-contained viewer (three.js, the decoder, the template tables) that
plays an avatar package and an emotion stream offline or live from the server."""
from __future__ import annotations

import base64
import json
from pathlib import Path

import numpy as np

from workbench.telepresence.receiver import EMOTICON_MIN_WEIGHT, EMOTICON_OF, EMOTICONS, EMOTIONS, ReceiverModel

WEB_DIR = Path(__file__).resolve().parent / "web"


def _b64(a) -> str:
    return base64.b64encode(np.ascontiguousarray(a).tobytes()).decode("ascii")


def viewer_assets(model: ReceiverModel) -> dict:
    """The receiver's tables as JSON-able base64 little-endian arrays (the app's data, like three.js)."""
    return {
        "template_id": model.template_id, "template_version": model.template_version,
        "rule_version": model.rule_version, "n_vertices": model.n_vertices, "n_faces": len(model.faces),
        "n_regions": int(model.memberships.shape[1]), "emotions": list(EMOTIONS), "emoticons": list(EMOTICONS),
        "emoticon_of": [EMOTICON_OF[e] for e in EMOTIONS], "emoticon_min_weight": EMOTICON_MIN_WEIGHT,
        "faces": _b64(np.asarray(model.faces, "<u2")), "uvs": _b64(np.asarray(model.uvs, "<f4")),
        "labels": _b64(np.asarray(model.labels, "u1")), "template_mm": _b64(np.asarray(model.template_mm, "<f8")),
        "memberships": _b64(np.asarray(model.memberships, "<f4")), "ratios": _b64(np.asarray(model.ratios, "<f4")),
        "display": _display_assets(model),
    }


def _csr_assets(M) -> dict:
    M = M.tocsr()
    return {"rows": int(M.shape[0]), "cols": int(M.shape[1]), "indptr": _b64(np.asarray(M.indptr, "<u4")),
            "indices": _b64(np.asarray(M.indices, "<u2")), "data": _b64(np.asarray(M.data, "<f8"))}


def _display_assets(model: ReceiverModel):
    """The displayed avatar's tables (``affect.avatar.DisplayModel``) for the viewer, or None."""
    d = model.display
    if d is None:
        return None
    from workbench.affect import avatar

    return {
        "n_face": d.n_face, "n_vertices": d.n_vertices, "n_faces": len(d.faces),
        "S": _csr_assets(d.S), "anchor": _csr_assets(d.anchor),
        "faces": _b64(np.asarray(d.faces, "<u2")), "uvs": _b64(np.asarray(d.uvs, "<f4")),
        "closure_pairs": _b64(np.asarray(d.closure_pairs, "<u2")),
        "closure_spread": _b64(np.asarray(d.closure_spread, "<f8")), "n_spread": len(d.closure_spread),
        "lip_press_mm": avatar.LIP_PRESS_MM,
        "offsets": _b64(np.asarray(d.offsets_mm, "<f8")), "follow": _b64(np.asarray(d.follow, "<f8")),
        "jaw": _b64(np.asarray(d.jaw, "<f8")), "jaw_handles": _b64(np.asarray(d.jaw_handles, "<u2")),
        "fold_index": _b64(np.asarray(d.fold_index, "<u2")), "folds": _b64(np.asarray(model.display_folds, "<f8")),
        "palette": avatar.palette_spec(),
    }


def _web_file(name: str) -> str:
    p = WEB_DIR / name
    if not p.is_file():
        hint = " (run `npm ci && npm run build` in workbench/telepresence/web)" if name.startswith("three") else ""
        raise FileNotFoundError(f"{p}: viewer file is missing{hint}")
    return p.read_text(encoding="utf-8")


def _script_json(obj) -> str:
    return json.dumps(obj, separators=(",", ":")).replace("</", "<\\/")


_PAGE = """<!DOCTYPE html>
<html lang="en"><head><meta charset="utf-8"><meta name="viewport" content="width=device-width,initial-scale=1">
<title>{title}</title>
<style>
body{{font:14px system-ui,sans-serif;margin:16px;background:#f4f4f2;color:#222}}
#wrap{{display:flex;gap:16px;align-items:flex-start;flex-wrap:wrap}}
canvas#face{{background:#fff;border:1px solid #ccc;width:400px;height:440px}}
#emoticon{{font-size:72px;line-height:1;width:96px;text-align:center}}
#status{{font:12px ui-monospace,monospace;white-space:pre;background:#fff;border:1px solid #ccc;padding:8px;min-width:320px}}
</style></head><body>
<h1>{title}</h1>
<p>{intro}</p>
<div id="wrap"><canvas id="face" width="400" height="440"></canvas>
<div><div id="emoticon" title="2-bit emoticon level">&#x1F610;</div><div id="status">starting…</div></div></div>
<script>{three}</script>
<script>{client}</script>
<script>
Telepresence.start({config});
</script>
</body></html>
"""


def viewer_html(model: ReceiverModel, *, live: bool, avatar: bytes | None = None, stream: bytes | None = None,
                title: str = "Telepresence viewer") -> str:
    """A self-contained receiver page: three.js (bundled), the decoder, the template tables.

    ``live=True``: connects to ``ws://<page host>/ws`` and reconnects when dropped. ``live=False``:
    plays the embedded ``avatar`` package and ``stream`` file in a loop, no server needed.
    """
    import html

    if not live and (avatar is None or stream is None):
        raise ValueError("an offline viewer needs the avatar package and the stream file")
    cfg = {"assets": viewer_assets(model), "mode": "live" if live else "offline"}
    if not live:
        cfg["avatar"] = base64.b64encode(bytes(avatar)).decode("ascii")
        cfg["stream"] = base64.b64encode(bytes(stream)).decode("ascii")
    intro = ("Live: the avatar package arrives once over the WebSocket, then one emotion packet per frame; "
             "a late joiner starts at the next keyframe and a dropped connection reconnects."
             if live else "Offline: the avatar package and the emotion stream of this run, embedded in the page "
                          "and decoded here, played in a loop.")
    return _PAGE.format(title=html.escape(title), intro=html.escape(intro), three=_web_file("three.bundle.min.js"),
                        client=_web_file("telepresence.js"), config=_script_json(cfg))

"""Frames of the raw-video level: the animated avatar drawn through a fixed camera by the
project's renderer (:mod:`workbench.render.rendering`)."""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from workbench import _checks

from workbench.telepresence.receiver import ReceiverModel


def video_camera(neutral_mm, width: int, height: int):
    """The fixed camera of every video frame: ``workbench.render.camera.view_camera("front")`` at the
    neutral face's bounding-box centre, so head motion shows as motion (a per-frame "front" view
    would re-centre each frame)."""
    from workbench.render.camera import view_camera

    v = np.asarray(neutral_mm, float)
    return view_camera("front", 0.5 * (v.min(0) + v.max(0)), width, height)


@dataclass
class FrameRenderer:
    """Renders face-frame meshes with the template's UVs and one texture through a fixed camera
    (``workbench.render.rendering.render_mesh``, the project's one renderer).

    Called with the template's n vertices it draws the template mesh; with the displayed avatar's
    (``receiver.animate_display``) it draws that, with the palette painted into the texture.
    """

    model: ReceiverModel
    texture_rgb: np.ndarray
    camera: object

    def __call__(self, vertices_mm) -> np.ndarray:
        from workbench.render import rendering

        d = self.model.display
        v = np.asarray(vertices_mm, float)
        if d is not None and v.ndim == 2 and len(v) == d.n_vertices:
            from workbench.affect import avatar

            if getattr(self, "_painted", None) is None:
                self._painted = avatar.paint_palette(self.texture_rgb)
            faces, uvs, tex = d.faces, d.uvs, self._painted
        else:
            v = _checks.as_array(vertices_mm, "vertices_mm", (self.model.n_vertices, 3))
            faces, uvs, tex = np.asarray(self.model.faces), np.asarray(self.model.uvs), self.texture_rgb
        return rendering.render_mesh(v, faces, uvs=uvs, texture=tex, view="camera", frame="camera", camera=self.camera)

"""The affect measurement: can a photo-trained expression classifier read the avatar's emotions?

``classifier`` (fer's FER2013 mini-Xception, numpy forward pass), ``faces`` (the face crop and the
scan video's peak frames), ``browser`` (avatar.glb in three.js and the telepresence receiver, in
headless Chromium), ``measure`` (renders, scores, summaries, the targets). The command is
``workbench measure-affect`` (:mod:`workbench.cli.measure_affect`).
"""

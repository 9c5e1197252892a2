"""The checkout's root folder, for the pipelines' default inputs and outputs.

Defaults such as ``samples/sample_capture``, ``reports/`` and the shared dev data
(``REPO.parent / "shared" / "data"``) are folders of a source checkout; an installed package
has none of them, so there every such argument must be given (``--out`` and the input folder).
"""
from pathlib import Path

REPO = Path(__file__).resolve().parents[2]

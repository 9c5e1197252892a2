"""Learn the tracker's emotion mapping on the expression dev videos.

Usage::

    python pipelines/learn_track_mapping.py [--data ../shared/data/expression_dev] [--work DIR] [--out JSON]

Tracks every dev video without a mapping and without the filter, then fits each emotion's
prototype (the basis intensities, relative to the person's neutral, that the emotion shows at
weight 1) by least squares of the intensities on the videos' true weights, and writes it to ``workbench/affect/track_mapping.json`` (package data; ``--out``
elsewhere). The file names the basis it was learned on (a fingerprint of the AU fields of
``meshes/emotions.json``): run this again whenever the emotion library changes, the tracker
then ignores a stale file with a warning. ``measure_track.py`` reports the mapping
cross-validated (learned on the other subjects) and in-sample. With two or more subjects it also
prints, and stores as ``agreement``, each subject's own prototype per emotion: its size (mm over
the landmarks), how far the subjects agree in direction (cosine) and its size once a linear
response to the true head rotation is learned beside it (``emotion_mapping.prototype_agreement``).
"""
from __future__ import annotations

from workbench.cli._paths import REPO

import argparse
import logging
import sys
from pathlib import Path

import numpy as np


def main(argv=None) -> int:
    from workbench.affect import emotion_mapping as em
    from workbench.affect import tracking as tk
    from workbench.eval import tracking as mt

    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--data", type=Path, default=REPO.parent / "shared" / "data" / "expression_dev")
    ap.add_argument("--work", type=Path, default=Path("/tmp/workbench_measure_track"),
                    help="reconstructions of the captures go here (default: %(default)s)")
    ap.add_argument("--out", type=Path, default=em.MAPPING_FILE, help="default: %(default)s")
    args = ap.parse_args(argv)
    logging.basicConfig(level=logging.WARNING, format="%(levelname)s %(name)s: %(message)s")
    config = tk.TrackerConfig()
    A, truths, persons, names = [], [], [], []
    for s in mt.subjects(args.data):
        a, person = mt.raw_intensities(s, mt.reconstruction(s, args.work), config)
        A.append(a)
        truths.append(mt.read_truth(s))
        persons.append(person)
        names.append(s.name)
    Q = em.learn_mapping(np.concatenate(A), np.concatenate([W[:len(a)] for a, (W, _) in zip(A, truths)]))
    agreement = mt.subjects_agreement(A, truths, persons) if len(A) > 1 else None
    mt.write_mapping(args.out, Q, person, config.basis, names, agreement)
    for k, e in enumerate(tk.EMOTIONS):
        terms = [f"{Q[j, k]:+.2f} {n}" for j, n in enumerate(person.basis_names) if abs(Q[j, k]) >= 0.05]
        print(f"{e:9s}= " + " ".join(terms))
    if agreement:
        print(mt.agreement_text(agreement))
    print(f"wrote {args.out}")
    return 0


if __name__ == "__main__":
    sys.exit(main())

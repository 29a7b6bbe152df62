"""The experiments that regenerate the paper's evidence on the synthetic benchmark (Section 3).

* Study A (:mod:`~sspe.experiments.study_a`): the five pose estimators of Table 2 trained and tested
  on simulated correspondences (the paper's contribution in isolation), beside RANSAC voting + PnP
  on the same fields; feeds :func:`sspe.results.table1`, :func:`~sspe.results.table2` and
  :func:`~sspe.results.claims`.
* Study B (:mod:`~sspe.experiments.study_b`): end to end (PVNet + head, ``sspe.train`` /
  ``sspe.evaluate``) at the ``cpu`` preset, each model beside voting + PnP on its own vectors.
* Study C (:mod:`~sspe.experiments.study_c`): Figure 2 quantified - how well SSPE-r's local and
  SSPE-ours' pairwise features cluster by keypoint.
* Study D (:mod:`~sspe.experiments.study_d`): the paper's choices against its authors' code's.
* Head design (:mod:`~sspe.experiments.head_design`): each change of the pose head, one at a time;
  and the triplet study (same module): the triplet term's balance and the collapse of the features.
* Errors by visibility (:mod:`~sspe.experiments.visibility`, its own command line): every method's
  recall and median errors per bin of the visible fraction, read from any study's evaluation files.

Shared pieces: :mod:`~sspe.scale.studies` (sizes), :mod:`~sspe.experiments.instances` (data),
:mod:`~sspe.experiments.head_training`, :mod:`~sspe.experiments.evaluation`,
:mod:`~sspe.experiments.common` (paths and caches), :mod:`~sspe.experiments.runner` (workers).
The command line is ``python -m sspe.experiments {a,b,c,d,design,triplet,all} --data ROOT --out book/results``.
"""

from __future__ import annotations

from sspe.experiments import head_design, study_a, study_b, study_c, study_d

__all__ = ["STUDIES", "STUDY_NAMES", "study_key"]


#: Study letter -> (what it shows, its ``run(ctx, workers, *, objects, seeds, variants) -> files``, one
#: signature for every study), in the order ``all`` runs them.
STUDIES = {
    "a": ("pose estimators on simulated correspondences (Table 2, Table 1's columns)", study_a.run),
    "b": ("end to end at the CPU preset, beside voting + PnP on the same vectors", study_b.run),
    "c": ("feature clustering by keypoint (Figure 2)", study_c.run),
    "d": ("paper vs authors' code options (SSPE-ours)", study_d.run),
    "design": ("the pose head's design, one change at a time", head_design.run),
    "triplet": ("the triplet term's balance against the pose loss, and the feature collapse", head_design.run_triplet),
}

#: Names that say what each study is; the letters (the keys of :data:`STUDIES`, and the result
#: folders ``study_a`` ... ``study_d``) stay valid everywhere.
STUDY_NAMES = {"heads": "a", "end-to-end": "b", "features": "c", "paper-vs-code": "d", "head-design": "design",
               "triplet": "triplet"}


def study_key(name: str) -> str:
    """The key of :data:`STUDIES` for a study's name or letter (``"heads"`` or ``"a"`` -> ``"a"``)."""
    key = STUDY_NAMES.get(name, name)
    if key not in STUDIES:
        raise ValueError(f"unknown study {name!r}; expected one of {[*STUDY_NAMES, *STUDIES]}")
    return key

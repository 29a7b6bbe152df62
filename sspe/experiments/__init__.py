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

Shared pieces: :mod:`~sspe.experiments.scales` (sizes), :mod:`~sspe.experiments.instances` (data),
:mod:`~sspe.experiments.head_training`, :mod:`~sspe.experiments.evaluation`,
:mod:`~sspe.experiments.common` (paths and caches), :mod:`~sspe.experiments.runner` (workers).
The command line is ``python -m sspe.experiments {a,b,c,d,design,triplet,all} --data ROOT --out book/results``.
"""

from __future__ import annotations

from sspe.experiments import head_design, study_a, study_b, study_c, study_d

__all__ = ["STUDIES"]


def _run_a(ctx, workers=1, objects=None, seeds=None, variants=None):
    return study_a.run(ctx, workers, variants=variants, objects=objects, seeds=seeds)


def _run_b(ctx, workers=1, objects=None, seeds=None, variants=None):
    return study_b.run(ctx, workers, objects=objects, variants=variants, seeds=seeds)


def _run_c(ctx, workers=1, objects=None, seeds=None, variants=None):
    return study_c.run(ctx, workers, seeds=seeds)


def _run_d(ctx, workers=1, objects=None, seeds=None, variants=None):
    return study_d.run(ctx, workers, options=variants, objects=objects, seeds=seeds)


def _run_design(ctx, workers=1, objects=None, seeds=None, variants=None):
    return head_design.run(ctx, workers, options=variants, objects=objects, seeds=seeds)


def _run_triplet(ctx, workers=1, objects=None, seeds=None, variants=None):
    return head_design.run_triplet(ctx, workers, options=variants, objects=objects, seeds=seeds)


#: Study letter -> (what it shows, runner ``(ctx, workers, objects, seeds, variants) -> files``), in
#: the order ``all`` runs them.
STUDIES = {
    "a": ("pose estimators on simulated correspondences (Table 2, Table 1's columns)", _run_a),
    "b": ("end to end at the CPU preset, beside voting + PnP on the same vectors", _run_b),
    "c": ("feature clustering by keypoint (Figure 2)", _run_c),
    "d": ("paper vs authors' code options (SSPE-ours)", _run_d),
    "design": ("the pose head's design, one change at a time", _run_design),
    "triplet": ("the triplet term's balance against the pose loss, and the feature collapse", _run_triplet),
}

"""Study D: where the paper and its authors' code disagree, measured in Study A's setting.

FACTS.md lists the differences between the paper and the authors' public code. Those that a pose
head trained on simulated correspondences exercises are options of SSPE-ours here, each changed
alone from the paper's choices (the library's defaults):

* ``mining=hardest``: batch-hard mining (another reading of the paper's "online") instead of a
  random positive and negative per anchor (the authors' code, which the library follows since the
  paper leaves it open and batch-hard mining collapses the features);
* ``pose_points=cube``: the pose loss on the 8 corners of a unit cube (code) instead of the n
  keypoints (paper, Eq. 6);
* ``schedule=code``: the committed config's schedule, 240 epochs with the rate halved every 20, i.e.
  x0.5 after every twelfth of the steps, instead of /10 after 50, 75 and 90 % (paper);
* ``pose_update=pnp``: augmented poses re-derived by PnP under a 2D similarity warp (code) instead of
  the exact camera-rotation update;
* ``few_pixels=zero_pose``: a mask with fewer than m pixels gives a zero pose that still enters the
  loss (a defect of the code), instead of sampling with replacement.

Not exercised here: L1 vs smooth-L1 vector loss and sampling from the predicted mask (no
correspondence network is trained), evaluation stopping after 1200 images (our test sets are
smaller). Every row keeps the pose head with which the study's files were written,
the ``"pixels"`` head of :data:`sspe.config.HEADS` (the library's default; Study A's heads are the
keypoint head since the head-design study); the ``paper`` row is SSPE-ours with that head.

Output: evaluation files ``<out>/study_d/<scale>/<object>/<option>_<split>_seed<s>.json`` whose
variant and method are ``"SSPE-ours [<option>]"`` (so that Table 2 never mistakes them for its
columns); :func:`study_d_table` summarises them.
"""

from __future__ import annotations

import functools
import math
import time
from collections import defaultdict
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from sspe.config import HEADS, flat_config
from sspe.results import Estimate, Table, as_results, seed_differences, write_results

from sspe.experiments.common import StudyContext, result_is_valid
from sspe.experiments.evaluation import evaluate_heads
from sspe.experiments.runner import run_jobs
from sspe.experiments.study_a import evaluation_payload, method_seconds
from sspe.experiments.study_c import balanced_subsample, clustering_metrics, head_source

__all__ = ["STUDY", "BASE_VARIANT", "Option", "OPTIONS", "OptionStudy", "PAPER_VS_CODE", "method_name",
           "run_object_seed", "jobs", "run", "study_d_table"]

STUDY = "study_d"
BASE_VARIANT = "SSPE-ours"


@dataclass(frozen=True)
class Option:
    """One row of an option study: a variant with config overrides and head-training option changes.

    Attributes:
        description: one line for the tables.
        overrides: :func:`sspe.config.make_config` overrides.
        head_options: :class:`~sspe.experiments.head_training.HeadOptions` changes.
        variant: the variant the row trains (its method name is ``"<variant> [<row>]"``).
        baseline: the row it is compared with (same object and seed); None for a reference row.
        labels: (option better, baseline better) for this row's effect, where the study's labels
            do not fit it (None: the study's).
    """

    description: str
    overrides: dict = field(default_factory=dict)
    head_options: dict = field(default_factory=dict)
    variant: str = BASE_VARIANT
    baseline: str | None = "paper"
    labels: tuple | None = None


#: The options, the paper's choices first.
OPTIONS: dict[str, Option] = {
    "paper": Option("the library's defaults (the paper's choices where it states them)", baseline=None),
    "mining=hardest": Option("triplet: batch-hard (a reading of the paper) vs random (code, default)",
                             {"loss.mining": "hardest"}, labels=("batch-hard better", "random (default) better")),
    "pose_points=cube": Option("pose loss on unit-cube corners (code) vs keypoints (paper)",
                               {"loss.pose_points": "cube"}),
    "schedule=code": Option("lr x0.5 every 1/12 of the steps (code) vs /10 at 50/75/90 % (paper)",
                            {"train.lr_milestones": tuple(k / 12 for k in range(1, 12)),
                             "train.lr_gamma": 0.5}),
    "pose_update=pnp": Option("augmented pose by PnP after a 2D warp (code) vs exact",
                              head_options={"pose_update": "pnp"}),
    "few_pixels=zero_pose": Option("< m mask pixels: zero pose in the loss (code defect) vs resampling",
                                   head_options={"few_pixels": "zero_pose"}),
}


def method_name(option: str, options: dict | None = None) -> str:
    """The variant and method name of an option's results, e.g. ``"SSPE-ours [mining=random]"``."""
    row = (OPTIONS if options is None else options)[option]
    return f"{row.variant} [{option.rpartition('/')[2]}]"


@dataclass(frozen=True)
class OptionStudy:
    """A study of :class:`Option` rows in Study A's setting: where its files go and which grid it runs.

    Attributes:
        name: the results folder (``<out>/<name>/<scale>``) and ``experiment.study`` of its files.
        title: for the tables. options: the rows. objects_field, seeds_field: the
            :class:`~sspe.scale.studies.StudyScale` fields with its grid.
        head: the pose head of every row (a key of :data:`sspe.config.HEADS`) beneath the row's own
            overrides; None: the study scale's (:attr:`sspe.scale.StudyScale.head`). The option
            studies were run before the heads studies took the keypoint head, and keep the pixel head.
        feature_split: where set, each file of this split also records, under
            ``experiment.feature_clustering``, how the head's local features cluster by keypoint on
            its test fields (:func:`sspe.experiments.study_c.clustering_metrics` of a balanced sample
            of ``feature_per_keypoint`` features per keypoint from ``feature_images`` instances, as
            Study C).
    """

    name: str
    title: str
    options: dict
    objects_field: str = "d_objects"
    seeds_field: str = "d_seeds"
    what: str = "SSPE-ours with one paper-vs-code difference changed at a time"
    baseline_word: str = "paper"
    labels: tuple = ("code better", "paper better")
    feature_split: str | None = None
    head: str | None = None

    def overrides(self, option: str) -> dict:
        """The config overrides of row ``option`` (``--set`` keys): :attr:`head`'s, then the row's own."""
        head = flat_config(HEADS[self.head]) if self.head is not None else {}
        return {**head, **self.options[option].overrides}


PAPER_VS_CODE = OptionStudy(STUDY, "Study D: paper vs authors' code", OPTIONS, head="pixels")


def result_path(ctx: StudyContext, option: str, obj: str, split: str, seed: int,
                study: OptionStudy = PAPER_VS_CODE) -> Path:
    return ctx.study_dir(study.name) / obj / f"{option.replace('/', '_')}_{split}_seed{seed}.json"


def _expect(ctx, option, obj, split, seed, study: OptionStudy) -> dict:
    return {"kind": "evaluation", "variant": method_name(option, study.options), "object": obj, "split": split,
            "seed": seed, "dataset": ctx.dataset, "experiment.study": study.name,
            "experiment.scale": ctx.scale.name}


def run_object_seed(ctx: StudyContext, obj: str, seed: int, options: tuple, position: int = 0,
                    study: OptionStudy = PAPER_VS_CODE) -> list[str]:
    """Train (or load) and evaluate the missing (option, split) results of one (object, seed).

    Returns:
        The files written.
    """
    table = study.options
    configs = {o: ctx.config(table[o].variant, seed, **study.overrides(o)) for o in options}
    todo = {s: [o for o in options if not result_is_valid(result_path(ctx, o, obj, s, seed, study),
                                                          _expect(ctx, o, obj, s, seed, study), configs[o])]
            for s in ctx.test_splits}
    needed = [o for o in options if any(o in os_ for os_ in todo.values())]
    if not needed:
        return []
    data = ctx.object_data(obj)
    names = {o: method_name(o, table) for o in needed}
    opts = {o: ctx.options(**table[o].head_options) for o in needed}
    trained = ctx.heads([(configs[o], opts[o]) for o in needed], data, seed, position)
    heads = {names[o]: h for o, (h, _, _) in zip(needed, trained)}
    stats = {o: st for o, (_, st, _) in zip(needed, trained)}
    written = []
    for split, split_options in todo.items():
        if not split_options:
            continue
        inst = data.tests[split]
        results = evaluate_heads({names[o]: heads[names[o]] for o in split_options}, data.model, inst, seed,
                                 ctx.scale.simulator, ctx.test_indices(inst), ctx.scale.eval_batch)
        clustering = (_feature_clustering(ctx, {o: heads[names[o]] for o in split_options}, data, split, seed)
                      if split == study.feature_split else {})
        for o in split_options:
            result = results[names[o]]
            wall = stats[o]["seconds"] + method_seconds(result)
            extra = {"option": o, "description": table[o].description}
            if o in clustering:
                extra["feature_clustering"] = clustering[o]
            payload = evaluation_payload(ctx, study.name, names[o], configs[o], opts[o], data, split, seed,
                                         {names[o]: result}, stats[o], wall, extra)
            path = result_path(ctx, o, obj, split, seed, study)
            path.parent.mkdir(parents=True, exist_ok=True)
            write_results(path, payload)
            written.append(str(path))
    return written


def _feature_clustering(ctx: StudyContext, heads: dict, data, split: str, seed: int) -> dict:
    """{option: Study C's clustering metrics (and the sample size) of the head's local features}."""
    indices = data.tests[split].nonempty()[:ctx.scale.feature_images]
    out = {}
    for option, head in heads.items():
        features, labels, images = head_source(head, data, split, seed, ctx.scale.simulator, indices)()
        keep = balanced_subsample(labels, ctx.scale.feature_per_keypoint, np.random.default_rng([int(seed), 7]))
        metrics = clustering_metrics(features[keep].astype(np.float16), labels[keep], ctx.scale.knn_k, images[keep])
        out[option] = {**{k: float(v) for k, v in metrics.items()}, "k": ctx.scale.knn_k,
                       "n_features": int(len(keep)), "images": int(len(indices))}
    return out


def jobs(ctx: StudyContext, options=None, objects=None, seeds=None, study: OptionStudy = PAPER_VS_CODE) -> list:
    options = tuple(study.options if options is None else options)
    unknown = [o for o in options if o not in study.options]
    if unknown:
        raise ValueError(f"unknown {study.title} option(s) {unknown}; valid options: {list(study.options)}")
    objects = getattr(ctx.scale, study.objects_field) if objects is None else objects
    seeds = getattr(ctx.scale, study.seeds_field) if seeds is None else seeds
    fn = functools.partial(run_object_seed, study=study)
    return [(fn, (ctx, obj, int(seed), options)) for seed in seeds for obj in objects]


def run(ctx: StudyContext, workers: int = 1, *, objects=None, seeds=None, variants=None,
        study: OptionStudy = PAPER_VS_CODE) -> list[str]:
    """Run an option study (default Study D; resumable) and return the files written; ``variants``
    are its option rows (``--variants``; default all)."""
    start = time.perf_counter()
    files = run_jobs(jobs(ctx, variants, objects, seeds, study), workers, ctx.progress,
                     desc=f"{study.title} (object x seed)")
    if ctx.progress:
        print(f"{study.title}: {len(files)} result files written in {time.perf_counter() - start:.1f} s "
              f"under {ctx.study_dir(study.name)}")
    return files


METRICS = ("add_recall", "median_error_pct")


def _effect(est: Estimate | None, higher_is_better: bool, labels: tuple) -> str:
    if est is None or est.ci_low is None:
        return "–"
    option_better, baseline_better = labels
    if est.ci_low > 0:
        return option_better if higher_is_better else baseline_better
    if est.ci_high < 0:
        return baseline_better if higher_is_better else option_better
    return "no detectable difference"


def study_d_table(results, split: str = "test_lmo", metric: str = "add_recall",
                  study: OptionStudy = PAPER_VS_CODE) -> Table:
    """An option study's summary (default Study D): each option's score per object, and its paired
    difference to its baseline row (same object and seed) at the level of seeds
    (:func:`sspe.results.seed_differences`), with a 95 % t-interval over the seeds.

    Args:
        results: typed results or a folder of result files (others than the study's are ignored).
        split: the test split summarised.
        metric: ``"add_recall"`` (ADD(-S) 0.1d recall, %, higher is better) or ``"median_error_pct"``
            (median ADD(-S) error in % of the diameter, :func:`sspe.experiments.summary.median_error_pct`,
            lower is better; pairs with an infinite median are left out of the difference).
        study: which option study.
    """
    from sspe.experiments.summary import median_error_pct

    if metric not in METRICS:
        raise ValueError(f"expected metric in {METRICS}, got {metric!r}")
    results = as_results(results, "evaluation")
    table = study.options
    values: dict = defaultdict(lambda: defaultdict(dict))  # option -> object -> seed -> value
    for r in results:
        option = r.experiment.get("option")
        if r.experiment.get("study") != study.name or r.split != split:
            continue
        if option not in table:
            continue
        m = r.methods[method_name(option, table)]
        values[option][r.object][r.seed] = (m.summary.add_recall if metric == "add_recall"
                                            else median_error_pct(m))
    objects = sorted({o for per in values.values() for o in per})
    rows = []
    for option, spec in table.items():
        if option not in values:
            continue
        per = values[option]
        base = values.get(spec.baseline, {}) if spec.baseline else {}
        cells = [Estimate.of(per[o].values()) if per.get(o) and all(map(math.isfinite, per[o].values()))
                 else None for o in objects]
        diffs, _ = seed_differences(per, base)  # per seed, the mean over objects; the seeds are the replicates
        est = Estimate.of(diffs) if diffs else None
        labels = spec.labels or study.labels
        rows.append([option, spec.description, *cells, est, _effect(est, metric == "add_recall", labels)])
    what = ("ADD(-S) 0.1d recall in %" if metric == "add_recall"
            else "median ADD(-S) error in % of the diameter (lower is better; '–': infinite)")
    notes = [f"{study.title} on simulated correspondences, split {split}: {study.what}; {what}, "
             f"mean ± std over seeds.",
             f"Difference: the paired (same object and seed) difference option − {study.baseline_word}, "
             f"averaged over the objects of each seed, then mean over seeds [95 % t-interval over the seeds]; "
             f"'{study.labels[0]}' / '{study.labels[1]}' where it excludes 0."]
    return Table(f"{study.title} ({split})",
                 ["option", "what", *objects, f"option − {study.baseline_word}", "effect"], rows, notes,
                 show_ci=True)

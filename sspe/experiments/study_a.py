"""Study A: the pose estimators of Table 2 on simulated correspondences (the contribution, isolated).

Only the pose heads are trained (:mod:`sspe.experiments.head_training`): SSPE-m, -r, -rp, -lc and
-ours, per object and seed, on vector fields simulated from the benchmark's training masks and poses;
they are tested on simulated fields of the ``test_lm`` (LINEMOD-like) and ``test_lmo`` (occluded)
instances, beside RANSAC voting + PnP on the same fields (:mod:`sspe.experiments.evaluation`). Since
the correspondences are simulated, differences between the rows come from the pose estimators alone
(pairs, aggregator, triplet term) and from the erasing used to train them - not from how each
variant's loss shapes a CNN, which only the end-to-end study can show.

Output: one :mod:`sspe.results` evaluation file per (variant, object, split, seed),
``<out>/study_a/<scale>/<object>/<variant>_<split>_seed<seed>.json``, with methods ``{variant: the
head, "voting": voting + PnP}``, dataset ``synthetic-<preset>-simulated`` and the config of the variant
at the scale's preset, so that :func:`sspe.results.table1`, :func:`~sspe.results.table2` and
:func:`~sspe.results.claims` read them directly. The key ``experiment`` records the study, the scale,
the simulator, the head-training options and the training statistics. A rerun skips every
(variant, object, split, seed) whose file exists and is valid.
"""

from __future__ import annotations

import time
from pathlib import Path

from sspe.results import SCHEMA, VOTING, write_results

from sspe.experiments.common import StudyContext, result_is_valid
from sspe.experiments.evaluation import evaluate_heads
from sspe.experiments.references import NOISE_PX, REFERENCE_VARIANT, keypoint_config, reference_methods
from sspe.experiments.runner import run_jobs

__all__ = ["STUDY", "result_path", "evaluation_payload", "method_seconds", "run_object_seed", "jobs", "run"]

STUDY = "study_a"


def result_path(ctx: StudyContext, variant: str, obj: str, split: str, seed: int, study: str = STUDY) -> Path:
    """Where the result of (variant, object, split, seed) goes."""
    return ctx.study_dir(study) / obj / f"{variant}_{split}_seed{seed}.json"


def _expect(ctx: StudyContext, variant: str, obj: str, split: str, seed: int, study: str) -> dict:
    return {"kind": "evaluation", "variant": variant, "object": obj, "split": split, "seed": seed,
            "dataset": ctx.dataset, "experiment.study": study, "experiment.scale": ctx.scale.name}


def evaluation_payload(ctx: StudyContext, study: str, variant: str, config, options, data, split: str,
                       seed: int, methods: dict, stats: dict, wall_time_s: float,
                       extra: dict | None = None) -> dict:
    """A :mod:`sspe.results` evaluation payload for one trained head on one split."""
    model = data.model
    experiment = {"study": study, "scale": ctx.scale.name, "simulator": ctx.scale.simulator.to_dict(),
                  "head_training": options.to_dict(), "training": stats, "train_split": ctx.train_split,
                  "train_scenes": ctx.train_scenes, "train_instances": len(data.train),
                  "test_instances": len(ctx.test_indices(data.tests[split])), **(extra or {})}
    if ctx.scale.label:
        experiment["label"] = ctx.scale.label
    return {"schema": SCHEMA, "kind": "evaluation", "variant": variant, "object": model.name,
            "obj_id": model.obj_id, "dataset": ctx.dataset, "split": split, "seed": int(seed),
            "config": config.to_dict(), "experiment": experiment, "methods": methods,
            "provenance": {**ctx.run_provenance(), "wall_time_s": round(wall_time_s, 3)}}


def run_object_seed(ctx: StudyContext, obj: str, seed: int, variants: tuple, position: int = 0) -> list[str]:
    """Train (or load) and evaluate the missing (variant, split) results of one (object, seed), and
    the reference rows of :mod:`sspe.experiments.references` (variant ``"reference"``).

    Returns:
        The files written.
    """
    configs = {v: ctx.config(v, seed) for v in variants}
    todo = {s: [v for v in variants if not result_is_valid(result_path(ctx, v, obj, s, seed),
                                                           _expect(ctx, v, obj, s, seed, STUDY), configs[v])]
            for s in ctx.test_splits}
    refs = [s for s in ctx.test_splits if ctx.scale.references and not result_is_valid(
        result_path(ctx, REFERENCE_VARIANT, obj, s, seed), _expect(ctx, REFERENCE_VARIANT, obj, s, seed, STUDY),
        keypoint_config(ctx.config("SSPE-r", seed)))]
    needed = [v for v in variants if any(v in vs for vs in todo.values())]
    if not needed and not refs:
        return []
    data = ctx.object_data(obj)
    options = ctx.options()
    written = _write_references(ctx, data, obj, seed, refs, options)
    if not needed:
        return written
    trained = ctx.heads([(configs[v], options) for v in needed], data, seed, position)
    heads = {v: h for v, (h, _, _) in zip(needed, trained)}
    stats = {v: st for v, (_, st, _) in zip(needed, trained)}
    for split, split_variants in todo.items():
        if not split_variants:
            continue
        inst = data.tests[split]
        results = evaluate_heads({v: heads[v] for v in split_variants}, data.model, inst, seed,
                                 ctx.scale.simulator, ctx.test_indices(inst), ctx.scale.eval_batch)
        voting = ctx.voting(data, split, seed)
        for v in split_variants:
            path = result_path(ctx, v, obj, split, seed)
            wall = stats[v]["seconds"] + method_seconds(results[v]) + method_seconds(voting)
            payload = evaluation_payload(ctx, STUDY, v, configs[v], options, data, split, seed,
                                         {v: results[v], VOTING: voting}, stats[v], wall)
            path.parent.mkdir(parents=True, exist_ok=True)
            write_results(path, payload)
            written.append(str(path))
    return written


def _write_references(ctx: StudyContext, data, obj: str, seed: int, splits: list, options) -> list[str]:
    """The reference rows on ``splits`` (the keypoint head and voting on the heads' vectors follow the
    pose stream and m of SSPE-r, the erasing shared by every variant but SSPE-m)."""
    written = []
    config = ctx.config("SSPE-r", seed)
    for split in splits:
        methods, stats = reference_methods(ctx, config, options, data, split, seed)
        voting = ctx.voting(data, split, seed)
        wall = stats["seconds"] + sum(method_seconds(m) for m in methods.values()) + method_seconds(voting)
        payload = evaluation_payload(ctx, STUDY, REFERENCE_VARIANT, keypoint_config(config), options, data,
                                     split, seed, {**methods, VOTING: voting}, stats, wall,
                                     {"reference_of": config.variant, "keypoint_noise_px": NOISE_PX})
        path = result_path(ctx, REFERENCE_VARIANT, obj, split, seed)
        path.parent.mkdir(parents=True, exist_ok=True)
        write_results(path, payload)
        written.append(str(path))
    return written


def method_seconds(method: dict) -> float:
    """Total evaluation time of a method result."""
    return (method["summary"]["time_per_image_s"] or 0.0) * len(method["per_image"])


def jobs(ctx: StudyContext, variants=None, objects=None, seeds=None) -> list:
    """The (object, seed) jobs of Study A, seeds outermost (parallel workers start on different objects,
    so each object's instances are read once, then come from the cache)."""
    variants = tuple(ctx.scale.variants if variants is None else variants)
    return [(run_object_seed, (ctx, obj, int(seed), variants))
            for seed in (ctx.scale.seeds if seeds is None else seeds)
            for obj in (ctx.scale.objects if objects is None else objects)]


def run(ctx: StudyContext, workers: int = 1, *, objects=None, seeds=None, variants=None) -> list[str]:
    """Run Study A (resumable) and return the files written (the signature of every study's ``run``)."""
    start = time.perf_counter()
    files = run_jobs(jobs(ctx, variants, objects, seeds), workers, ctx.progress,
                     desc="Study A (object x seed)")
    if ctx.progress:
        print(f"Study A: {len(files)} result files written in {time.perf_counter() - start:.1f} s "
              f"under {ctx.study_dir(STUDY)}")
    return files

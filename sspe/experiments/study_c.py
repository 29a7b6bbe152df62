"""Study C: do the pairwise features cluster by keypoint better than the local ones? (Figure 2)

The paper's Figure 2 shows t-SNE plots of the SSPE-r local features f_ik = Phi_s(u_ik) and of the
SSPE-ours pairwise features f_ih = Phi_s([u_ik, u_il]) (Eq. 1) for holepuncher, coloured by
keypoint, and reads "much better clustering" for the pairs. This study measures it, per seed, on the
features themselves (:mod:`sspe.features`): the cosine silhouette of the keypoint labels and the
k-NN keypoint purity.

Features come from a :data:`FeatureSource` per variant: a callable returning ``(features (N, D),
labels (N,) keypoint index, images (N,) test-instance index)``. :func:`head_source` builds one from
Study A's trained heads on the same simulated test fields (the default); Study B's end-to-end models
plug in through the same :func:`clustering_study` with their own sources and dataset label.

Output under ``<out>/study_c/<scale>/``, per seed: ``features_<object>_<variant>_seed<s>.npz``
(float16 features, int8 labels, int16 image indices, the test instances' ids; a balanced sample of
``feature_per_keypoint`` features per keypoint, so a few thousand in all) and
``feature_clustering_<object>_seed<s>.json``, a :mod:`sspe.results` study file (``study`` =
``"feature_clustering"``, ``payload["silhouette"]`` = {variant: score}, read by
:func:`sspe.results.claims`; also ``knn_purity``, ``cosine_separation`` (the collapse measure:
within- minus between-keypoint mean cosine, :func:`sspe.features.cosine_separation`),
``cosine_separation_per_image`` (the same within each image, averaged), ``k``, the feature files). The metrics are computed
on exactly the stored (float16) features, so the book reproduces them from the npz files.
"""

from __future__ import annotations

import os
import time
from collections.abc import Callable
from pathlib import Path

import numpy as np

from sspe.atomic import atomic_open
from sspe.features import cosine_separation, knn_purity, silhouette_cosine
from sspe.results import SCHEMA, write_results

from sspe.experiments.common import StudyContext, result_is_valid
from sspe.experiments.evaluation import evaluate_heads
from sspe.experiments.runner import run_jobs

__all__ = ["STUDY", "VARIANTS", "FeatureSource", "head_source", "balanced_subsample", "clustering_metrics",
           "clustering_study", "END_TO_END", "feature_path", "result_path", "run_seed", "jobs", "run", "load_features"]

STUDY = "study_c"
#: The two models of Figure 2: SSPE-r's local features and SSPE-ours' pairwise features.
VARIANTS = ("SSPE-r", "SSPE-ours")
FeatureSource = Callable[[], tuple[np.ndarray, np.ndarray, np.ndarray]]


def head_source(head, data, split: str, seed: int, sim, indices) -> FeatureSource:
    """Local features of a pose head on the simulated test fields of ``indices`` (Study A's fields)."""

    def source():
        _, feats = evaluate_heads({"head": head}, data.model, data.tests[split], seed, sim, indices,
                                  features=True)
        blocks, labels, images = [], [], []
        for index, f in feats["head"]:  # f: (n, h, D)
            n, h, _ = f.shape
            blocks.append(f.reshape(n * h, -1))
            labels.append(np.repeat(np.arange(n), h))
            images.append(np.full(n * h, index))
        return np.concatenate(blocks), np.concatenate(labels), np.concatenate(images)

    return source


def balanced_subsample(labels: np.ndarray, per_label: int, rng: np.random.Generator) -> np.ndarray:
    """Sorted indices of at most ``per_label`` random items of each label."""
    keep = []
    for label in np.unique(labels):
        idx = np.flatnonzero(labels == label)
        keep.append(rng.choice(idx, size=min(per_label, len(idx)), replace=False))
    return np.sort(np.concatenate(keep))


def clustering_metrics(features: np.ndarray, labels: np.ndarray, k: int, images: np.ndarray | None = None) -> dict:
    """``{"silhouette", "knn_purity", "cosine_separation"}`` of features grouped by label (the last is
    the collapse measure: within- minus between-keypoint mean cosine, features of every image
    together); with ``images`` (the image of each feature) also ``"cosine_separation_per_image"``,
    the same within each image, averaged (what the triplet term asks for)."""
    f = np.asarray(features, dtype=np.float32)
    out = {"silhouette": silhouette_cosine(f, labels), "knn_purity": knn_purity(f, labels, k=k),
           "cosine_separation": cosine_separation(f, labels)}
    if images is not None:
        out["cosine_separation_per_image"] = cosine_separation(f, labels, groups=np.asarray(images, dtype=np.int64))
    return out


def _save_npz(path: Path, **arrays) -> None:
    with atomic_open(path, "wb") as f:
        np.savez_compressed(f, **arrays)


def load_features(path: str | os.PathLike) -> dict:
    """Read a features file: ``features`` (N, D) float16, ``labels`` (N,), ``images`` (N,), ``ids``
    (I, 3) (scene, image, gt) of the test instances, and the strings ``variant``, ``object``, ``split``."""
    with np.load(path) as data:
        return {k: (str(data[k]) if data[k].dtype.kind == "U" else data[k]) for k in data.files}


#: Sub-folder of ``study_c/<scale>/`` for the features of Study B's end-to-end models.
END_TO_END = "end_to_end"


def feature_path(ctx: StudyContext, obj: str, variant: str, seed: int, subdir: str | None = None) -> Path:
    base = ctx.study_dir(STUDY) if subdir is None else ctx.study_dir(STUDY) / subdir
    return base / f"features_{obj}_{variant}_seed{seed}.npz"


def result_path(ctx: StudyContext, obj: str, seed: int, subdir: str | None = None) -> Path:
    base = ctx.study_dir(STUDY) if subdir is None else ctx.study_dir(STUDY) / subdir
    return base / f"feature_clustering_{obj}_seed{seed}.json"


def clustering_study(ctx: StudyContext, obj: str, obj_id: int, ids: np.ndarray, split: str, seed: int,
                     sources: dict[str, FeatureSource], dataset: str, configs: dict, source_label: str,
                     subdir: str | None = None) -> list[str]:
    """Dump each source's features and write the feature-clustering results file of one seed.

    Args:
        ctx: the study context (output folder, scale: ``feature_per_keypoint``, ``knn_k``).
        obj, obj_id: the object. ids: (I, 3) (scene, image, gt) ids of the test instances the
            sources' image indices refer to. split: the test split the features come from.
        seed: the seed of the models (and of the feature subsample).
        sources: {variant: FeatureSource}.
        dataset: the results' dataset label (``synthetic-cpu-simulated`` for Study A's heads).
        configs: {variant: config dict} of the models.
        source_label: says where the features come from (recorded in the payload).
        subdir: write under ``study_c/<scale>/<subdir>/`` (:data:`END_TO_END` for Study B's models).
    """
    start = time.perf_counter()
    out_dir = result_path(ctx, obj, seed, subdir).parent
    out_dir.mkdir(parents=True, exist_ok=True)
    ids = np.asarray(ids)
    metrics, files, counts = {}, {}, {}
    for variant, source in sources.items():
        features, labels, images = source()
        rng = np.random.default_rng([int(seed), 7])
        keep = balanced_subsample(labels, ctx.scale.feature_per_keypoint, rng)
        f16 = features[keep].astype(np.float16)
        metrics[variant] = clustering_metrics(f16, labels[keep], ctx.scale.knn_k, images[keep])
        used = np.unique(images)
        path = feature_path(ctx, obj, variant, seed, subdir)
        _save_npz(path, features=f16, labels=labels[keep].astype(np.int8),
                  images=np.searchsorted(used, images[keep]).astype(np.int16), ids=ids[used],
                  variant=np.array(variant), object=np.array(obj), split=np.array(split))
        files[variant], counts[variant] = path.name, int(len(keep))
    payload = {
        "schema": SCHEMA, "kind": "study", "study": "feature_clustering", "object": obj,
        "obj_id": int(obj_id), "dataset": dataset, "split": split, "seed": int(seed),
        "config": {"preset": ctx.scale.preset, "scale": ctx.scale.name, "models": configs},
        "payload": {"silhouette": {v: m["silhouette"] for v, m in metrics.items()},
                    "knn_purity": {v: m["knn_purity"] for v, m in metrics.items()},
                    "cosine_separation": {v: m["cosine_separation"] for v, m in metrics.items()},
                    "cosine_separation_per_image": {v: m["cosine_separation_per_image"] for v, m in metrics.items()},
                    "k": ctx.scale.knn_k,
                    "metric": "cosine", "n_features": counts, "features_files": files,
                    "source": source_label},
        "experiment": {"study": STUDY, "scale": ctx.scale.name},
        "provenance": {**ctx.run_provenance(), "wall_time_s": round(time.perf_counter() - start, 3)},
    }
    path = result_path(ctx, obj, seed, subdir)
    write_results(path, payload)
    return [str(out_dir / f) for f in files.values()] + [str(path)]


def run_seed(ctx: StudyContext, seed: int, position: int = 0) -> list[str]:
    """Study C for one seed from Study A's heads (loaded from the head cache, or trained)."""
    obj, split = ctx.scale.feature_object, ctx.scale.feature_split
    expect = {"kind": "study", "study": "feature_clustering", "seed": seed, "dataset": ctx.dataset,
              "experiment.scale": ctx.scale.name}
    if result_is_valid(result_path(ctx, obj, seed), expect) and all(
            feature_path(ctx, obj, v, seed).is_file() for v in VARIANTS):
        return []
    data = ctx.object_data(obj, splits=(split,))
    indices = data.tests[split].nonempty()[:ctx.scale.feature_images]
    configs = {v: ctx.config(v, seed) for v in VARIANTS}
    trained = ctx.heads([(configs[v], ctx.options()) for v in VARIANTS], data, seed, position)
    sources = {v: head_source(head, data, split, seed, ctx.scale.simulator, indices)
               for v, (head, _, _) in zip(VARIANTS, trained)}
    configs = {v: c.to_dict() for v, c in configs.items()}
    return clustering_study(ctx, obj, data.model.obj_id, data.tests[split].ids, split, seed, sources,
                            ctx.dataset, configs,
                            "Study A pose heads on simulated test fields")


def jobs(ctx: StudyContext, seeds=None) -> list:
    return [(run_seed, (ctx, int(s))) for s in (ctx.scale.seeds if seeds is None else seeds)]


def run(ctx: StudyContext, workers: int = 1, *, objects=None, seeds=None, variants=None) -> list[str]:
    """Run Study C (resumable) and return the files written. It compares :data:`VARIANTS` on the
    scale's ``feature_object``: a selection (``objects``, ``variants``) without that object or
    without both variants leaves it out (a note says so), as ``all --objects ...`` expects."""
    left_out = ((objects is not None and ctx.scale.feature_object not in objects)
                or (variants is not None and not set(VARIANTS) <= set(variants)))
    if left_out:
        if ctx.progress:
            print(f"Study C: not run (it needs {ctx.scale.feature_object} and {', '.join(VARIANTS)} in the selection)")
        return []
    files = run_jobs(jobs(ctx, seeds), workers, ctx.progress, desc="Study C (seeds)")
    if ctx.progress:
        print(f"Study C: {len(files)} files written under {ctx.study_dir(STUDY)}")
    return files

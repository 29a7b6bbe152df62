"""Study B: end to end (PVNet + pose head, every loss term) at the scale of a 2-core CPU.

For each object of ``scale.b_objects`` (holepuncher, the paper's t-SNE object, and eggbox, a
symmetric one), each variant of ``scale.b_variants`` (SSPE-r, SSPE-lc, SSPE-ours) and each seed of
``scale.b_seeds``, one model is trained by the project's trainer (``python -m sspe.train`` in a
subprocess, at the :mod:`sspe.config` preset ``scale.preset``) on the synthetic training split and
evaluated by :func:`sspe.evaluate.evaluate` on ``test_lm`` and ``test_lmo``: the learned head and,
on the same network's predicted mask and vectors, the two-stage baseline (RANSAC voting + PnP,
method ``"voting"``).

This is a scaled-down run. The ``cpu`` preset trains on 128 x 128 object windows (the paper: the
whole 640 x 480 image), a half-width ResNet-18, batch 8 for 1500 steps (the paper: batch 32 for 300
epochs of real + synthetic LINEMOD), so the networks' fields are far from PVNet's; every number is
labelled with the preset and the data (dataset ``synthetic-<preset>``, distinct from Study A's
``synthetic-<preset>-simulated``).

Output: ``<out>/study_b/<scale>/<object>/<variant>_<split>_seed<seed>.json`` (:mod:`sspe.results`
evaluation files, with ``experiment`` = the study, the scale and the training run's ``run.json``
summary), and, for ``scale.feature_object``, Study C's clustering of these models' features under
``<out>/study_c/<scale>/end_to_end/`` (:func:`sspe.experiments.study_c.clustering_study`, on the
first ``scale.feature_images`` visible instances of ``scale.feature_split``, the images Study A's
features come from). Training runs live under ``<work>/study_b/<scale>/<object>/``, named by a hash
of their config; an interrupted run resumes from its checkpoint (``sspe.train --resume``) and a
finished one is not retrained.
"""

from __future__ import annotations

import dataclasses
import json
import os
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import torch

from sspe.data.bop import BopDataset
from sspe.config import make_config
from sspe.data.linemod import object_id
from sspe.evaluate import dataset_of, evaluate, load_model, predict
from sspe.experiments.common import StudyContext, digest, result_is_valid
from sspe.experiments.runner import run_jobs
from sspe.experiments import study_c
from sspe.results import SCHEMA, Provenance, write_results
from sspe.provenance import sha256_file
from sspe.runlog import LOG_FILE, read_log

__all__ = ["STUDY", "run_dir", "training_data_digest", "result_path", "train_model", "run_model", "feature_source", "features",
           "field_path", "field_sample", "curve_path", "training_curve", "jobs", "run"]

STUDY = "study_b"


def _config(ctx: StudyContext, variant: str, seed: int):
    return make_config(variant, ctx.scale.preset, **{**ctx.scale.b_overrides, "train.seed": int(seed)})


def run_dir(ctx: StudyContext, obj: str, variant: str, seed: int) -> Path:
    """The training run's folder: named by the variant, the seed and a hash of its config and of the
    contents of its training data (a cache of ``--work``: another dataset at the same path, or an
    edited pose, camera or model, trains a new network), :func:`training_data_digest`."""
    cfg = _config(ctx, variant, seed)
    key = digest(cfg.to_dict(), training_data_digest(ctx.data, cfg, obj), obj)
    return ctx.work / STUDY / ctx.scale.name / obj / f"{variant}_seed{seed}_{key}"


def training_data_digest(root: str | os.PathLike, cfg, obj: str) -> str:
    """What a run's training data is made of: the annotation digest that ``sspe.train`` records
    (:meth:`BopDataset.annotation_digest` of its split: scene files and models) and, for a
    generated benchmark, the digest of the files its ``.complete`` lists (sizes and sha256 of every
    image and mask); for any other dataset, the sha256 of the image and visible mask of every
    training instance of the object (a real dataset has no such list: an edited image is a change
    too)."""
    ds = BopDataset(root, cfg.train.split, obj_id=object_id(obj), min_visib_fract=cfg.train.min_visib_fract,
                    cache_keypoints=False)
    try:
        files = json.loads((Path(root) / ".complete").read_text(encoding="utf-8")).get("files")
    except (OSError, ValueError, AttributeError):
        files = None
    if files is None:
        paths = sorted({p for s in ds.samples for p in (
            ds.image_path(s.scene_id, s.im_id),
            ds.split_dir / f"{s.scene_id:06d}" / "mask_visib" / f"{s.im_id:06d}_{s.gt_id:06d}.png")})
        files = {p.relative_to(Path(root)).as_posix(): sha256_file(p) if p.is_file() else None for p in paths}
    return digest(ds.annotation_digest(), files)


def result_path(ctx: StudyContext, variant: str, obj: str, split: str, seed: int, window: str = "pred") -> Path:
    """The evaluation file of one model on one split; ``window="gt"`` (the oracle window) adds ``_window-gt``."""
    suffix = "" if window == "pred" else f"_window-{window}"
    return ctx.study_dir(STUDY) / obj / f"{variant}_{split}{suffix}_seed{seed}.json"


def _dataset(ctx: StudyContext) -> str:
    return dataset_of(Path(ctx.data))


def _finished(folder: Path) -> bool:
    try:
        info = json.loads((folder / "run.json").read_text(encoding="utf-8"))
    except (OSError, ValueError):
        return False
    return info.get("status") == "finished" and (folder / "last.pt").is_file()


def _count_lines(path: Path) -> int:
    try:
        with open(path, "rb") as fh:
            return sum(1 for _ in fh)
    except OSError:
        return 0


def train_model(ctx: StudyContext, obj: str, variant: str, seed: int, position: int = 0) -> Path:
    """Train (or resume, or reuse) one model with ``python -m sspe.train``; returns its run folder.

    The trainer's output goes to ``<run>/train.log``; a progress bar follows ``<run>/log.jsonl``.

    Raises:
        RuntimeError: the trainer failed (the message ends with the log's last lines).
    """
    folder = run_dir(ctx, obj, variant, seed)
    if _finished(folder):
        return folder
    folder.mkdir(parents=True, exist_ok=True)
    cmd = [sys.executable, "-m", "sspe.train", "--preset", ctx.scale.preset, "--variant", variant,
           "--object", obj, "--data", str(ctx.data), "--out", str(folder), "--resume", "--seed", str(seed),
           "--threads", str(ctx.scale.b_threads)]
    for key, value in ctx.scale.b_overrides.items():
        cmd += ["--set", f"{key}={json.dumps(value)}"]
    total = _config(ctx, variant, seed).train.max_steps
    bar = None
    if ctx.progress:
        from tqdm.auto import tqdm

        bar = tqdm(total=total, desc=f"{variant} {obj} seed {seed}", unit="step", position=position,
                   leave=False, dynamic_ncols=True)
    env = {**os.environ, "OMP_NUM_THREADS": str(ctx.scale.b_threads)}
    log = folder / "train.log"
    with open(log, "ab") as out:
        proc = subprocess.Popen(cmd, stdout=out, stderr=subprocess.STDOUT, env=env)
        try:
            while proc.poll() is None:
                time.sleep(2.0)
                if bar is not None:
                    bar.n = min(_count_lines(folder / LOG_FILE), total or 0)
                    bar.refresh()
        except BaseException:
            proc.terminate()  # the trainer saves a checkpoint on SIGTERM; the rerun resumes
            proc.wait()
            raise
        finally:
            if bar is not None:
                bar.close()
    if proc.returncode != 0 or not _finished(folder):
        tail = log.read_text(encoding="utf-8", errors="replace")[-2000:]
        raise RuntimeError(f"training {variant} {obj} seed {seed} failed (exit {proc.returncode}); "
                           f"command: {' '.join(cmd)}; log {log}:\n{tail}")
    return folder


def _train_summary(folder: Path) -> dict:
    info = json.loads((folder / "run.json").read_text(encoding="utf-8"))
    keep = ("command", "status", "preset", "split", "n_train_instances", "total_steps", "final_step", "threads",
            "device", "world_size")
    out = {k: info.get(k) for k in keep}
    out["wall_time_s"] = info.get("provenance", {}).get("wall_time_s")
    out["git"] = info.get("provenance", {}).get("git")
    out["run_dir"] = str(folder)
    return out


def run_model(ctx: StudyContext, obj: str, variant: str, seed: int, position: int = 0) -> list[str]:
    """Train (or reuse) one model and write its missing evaluation files; returns the files written."""
    dataset = _dataset(ctx)
    todo = [(s, w) for s in ctx.test_splits for w in ctx.scale.b_windows if not result_is_valid(
        result_path(ctx, variant, obj, s, seed, w),
        {"kind": "evaluation", "variant": variant, "object": obj, "split": s, "seed": seed, "dataset": dataset,
         "experiment.study": STUDY, "experiment.scale": ctx.scale.name,
         **({} if w == "pred" else {"evaluation.window": w})})]  # files from before the window option: "pred"
    if not todo:
        return []
    folder = train_model(ctx, obj, variant, seed, position)
    written = []
    for split, window in todo:
        start = time.perf_counter()
        result = evaluate(folder / "last.pt", ctx.data, split, max_images=ctx.scale.b_max_test_images,
                          device="auto", seed=seed, command=ctx.command, progress=ctx.progress,
                          position=position, window=window)
        result = dataclasses.replace(
            result, experiment={"study": STUDY, "scale": ctx.scale.name, "preset": ctx.scale.preset,
                                "training": _train_summary(folder)},
            provenance=Provenance.from_json({**ctx.run_provenance(),
                                             "wall_time_s": round(time.perf_counter() - start, 3)}))
        path = result_path(ctx, variant, obj, split, seed, window)
        path.parent.mkdir(parents=True, exist_ok=True)
        write_results(path, result)
        written.append(str(path))
    return written


def feature_source(checkpoint: Path, data: Path, split: str, indices, seed: int):
    """A :data:`sspe.experiments.study_c.FeatureSource` of an end-to-end model: its head's local
    features on the instances ``indices`` of ``split`` (predicted masks and vectors, as at test time)."""

    def source():
        device = torch.device("cpu")
        model, cfg, ckpt = load_model(checkpoint, device)
        ds = BopDataset(data, split, obj_id=int(ckpt["obj_id"]))
        kpts = ckpt["kpts_3d"].double().numpy()
        blocks, labels, images = [], [], []
        gen, vote = torch.Generator(), torch.Generator()
        for count, i in enumerate(indices):
            s = ds[int(i)]
            gen.manual_seed(seed * 1_000_003 + count)
            vote.manual_seed(seed * 1_000_003 + count)
            with torch.no_grad():
                pred = predict(model, cfg, s["image"], s["K"], kpts, device, gen, vote)
            f = pred.get("features")
            if f is None:  # empty predicted mask: no features from this image
                continue
            n, h, _ = f.shape
            blocks.append(f.reshape(n * h, -1))
            labels.append(np.repeat(np.arange(n), h))
            images.append(np.full(n * h, int(i)))
        if not blocks:
            raise RuntimeError(f"{checkpoint}: the predicted mask is empty on every feature image of {split}")
        return np.concatenate(blocks), np.concatenate(labels), np.concatenate(images)

    return source


def features(ctx: StudyContext, seed: int) -> list[str]:
    """Study C on this study's end-to-end models of ``scale.feature_object`` (when trained)."""
    obj, split = ctx.scale.feature_object, ctx.scale.feature_split
    if obj not in ctx.scale.b_objects or not set(study_c.VARIANTS) <= set(ctx.scale.b_variants):
        return []
    dataset = _dataset(ctx)
    sub = study_c.END_TO_END
    expect = {"kind": "study", "study": "feature_clustering", "seed": seed, "dataset": dataset,
              "experiment.scale": ctx.scale.name}
    if result_is_valid(study_c.result_path(ctx, obj, seed, sub), expect) and all(
            study_c.feature_path(ctx, obj, v, seed, sub).is_file() for v in study_c.VARIANTS):
        return []
    folders = {v: run_dir(ctx, obj, v, seed) for v in study_c.VARIANTS}
    if not all(_finished(f) for f in folders.values()):
        return []
    data = ctx.object_data(obj, splits=(split,))  # the instances in dataset order, as Study A reads them
    inst = data.tests[split]
    indices = inst.nonempty()[:ctx.scale.feature_images]
    sources = {v: feature_source(f / "last.pt", ctx.data, split, indices, seed) for v, f in folders.items()}
    configs = {v: _config(ctx, v, seed).to_dict() for v in study_c.VARIANTS}
    files = study_c.clustering_study(ctx, obj, data.model.obj_id, inst.ids, split, seed, sources, dataset, configs,
                                     "Study B end-to-end models on test images (predicted masks and vectors)",
                                     subdir=sub)
    return files


def field_path(ctx: StudyContext, obj: str, variant: str, seed: int) -> Path:
    return ctx.study_dir(STUDY) / obj / f"field_{variant}_seed{seed}.npz"


def field_sample(ctx: StudyContext, obj: str, variant: str, seed: int) -> list[str]:
    """Store one test view with the trained network's field beside a simulated one (Study A's
    simulator on the same view's true mask and keypoints), for the book's side-by-side figure.

    The view is the most visible of the first ``scale.feature_images`` instances of
    ``scale.feature_split``; the file holds ``image`` (h, w, 3) uint8, ``K`` (3, 3), ``mask_pred``,
    ``mask_gt`` (h, w) bool, ``kpts_2d`` (n, 2) px, ``predicted`` and ``simulated`` (n, 2, h, w)
    float16 fields, ``ids`` (scene, image, gt) and the strings ``variant``, ``object``, ``split``.
    """
    path = field_path(ctx, obj, variant, seed)
    folder = run_dir(ctx, obj, variant, seed)
    if path.is_file() or not _finished(folder):
        return []
    from sspe.geometry import project_points
    from sspe.simulate import simulate_field

    split = ctx.scale.feature_split
    device = torch.device("cpu")
    model, cfg, ckpt = load_model(folder / "last.pt", device)
    ds = BopDataset(ctx.data, split, obj_id=int(ckpt["obj_id"]))
    first = range(min(len(ds), ctx.scale.feature_images))
    index = max(first, key=lambda i: (ds.samples[i].visib_fract, -i))
    s = ds[index]
    kpts = ckpt["kpts_3d"].double().numpy()
    gen, vote = torch.Generator().manual_seed(seed), torch.Generator().manual_seed(seed)
    with torch.no_grad():
        pred = predict(model, cfg, s["image"], s["K"], kpts, device, gen, vote, oracle_mask=s["mask"],
                       keep_field=True)
    f = pred["field"]
    kpts_2d = np.asarray(project_points(kpts, f["K"], s["R"], s["t"]), dtype=np.float64)  # (n, 2) px in the view
    simulated = simulate_field(f["mask_gt"], kpts_2d, np.random.default_rng([int(seed), 11]), ctx.scale.simulator)
    study_c._save_npz(path, image=f["image"], K=f["K"], mask_pred=f["mask_pred"], mask_gt=f["mask_gt"],
                      kpts_2d=kpts_2d, predicted=f["vectors"].astype(np.float16),
                      simulated=simulated.astype(np.float16),
                      ids=np.array([s["scene_id"], s["im_id"], s["gt_id"]]), variant=np.array(variant),
                      object=np.array(obj), split=np.array(split))
    return [str(path)]


CURVE_EVERY = 10  # steps per point of the stored training curves


def curve_path(ctx: StudyContext, obj: str, variant: str, seed: int) -> Path:
    return ctx.study_dir(STUDY) / obj / f"training_{variant}_seed{seed}.json"


def _bin_means(values: np.ndarray, starts: np.ndarray) -> list:
    """Means of ``values`` over the bins that begin at ``starts``, leaving out NaN (steps that did not
    compute the term); None for a bin without a value."""
    ends = np.append(starts[1:], len(values))
    out = []
    for a, b in zip(starts, ends):
        v = values[a:b][~np.isnan(values[a:b])]
        out.append(round(float(v.mean()), 6) if len(v) else None)
    return out


def training_curve(ctx: StudyContext, obj: str, variant: str, seed: int) -> list[str]:
    """Store a finished run's loss curves (``log.jsonl``, every term averaged over
    :data:`CURVE_EVERY` steps) as a :mod:`sspe.results` study file (``study`` =
    ``"training_curve"``, ``payload`` = {"every", "step", "lr", each logged term}), so the book can
    show how far the networks got without the run folders."""
    path = curve_path(ctx, obj, variant, seed)
    folder = run_dir(ctx, obj, variant, seed)
    if path.is_file() or not _finished(folder):
        return []

    log = read_log(folder / LOG_FILE)
    starts = np.arange(0, len(log["step"]), CURVE_EVERY)  # bins of CURVE_EVERY steps, the last one shorter
    counts = np.diff(np.append(starts, len(log["step"])))
    keys = [k for k in ("lr", "total", "seg", "vector", "pose", "triplet") if k in log]
    payload = {"every": CURVE_EVERY, "step": log["step"][starts + counts - 1].astype(int).tolist()}
    payload |= {k: _bin_means(log[k], starts) for k in keys}
    info = json.loads((folder / "run.json").read_text(encoding="utf-8"))
    write_results(path, {
        "schema": SCHEMA, "kind": "study", "study": "training_curve", "variant": variant, "object": obj,
        "obj_id": int(info["obj_id"]), "dataset": _dataset(ctx), "split": info.get("split", "train"),
        "seed": int(seed), "config": json.loads((folder / "config.json").read_text(encoding="utf-8")),
        "payload": payload, "experiment": {"study": STUDY, "scale": ctx.scale.name, "training": _train_summary(folder)},
        "provenance": {**info["provenance"], "wall_time_s": float(info["provenance"].get("wall_time_s") or 0.0)}})
    return [str(path)]


def _grid(ctx: StudyContext, objects=None, variants=None, seeds=None) -> tuple[tuple, tuple, tuple]:
    """(objects, variants, seeds): the given ones, else the scale's."""
    scale = ctx.scale
    return (tuple(scale.b_objects if objects is None else objects),
            tuple(scale.b_variants if variants is None else variants),
            tuple(int(s) for s in (scale.b_seeds if seeds is None else seeds)))


def jobs(ctx: StudyContext, objects=None, variants=None, seeds=None) -> list:
    """One job per (object, variant, seed), seeds outermost."""
    objects, variants, seeds = _grid(ctx, objects, variants, seeds)
    return [(run_model, (ctx, obj, v, seed)) for seed in seeds for obj in objects for v in variants]


def run(ctx: StudyContext, workers: int = 1, *, objects=None, seeds=None, variants=None) -> list[str]:
    """Run Study B (resumable) and return the files written."""
    start = time.perf_counter()
    files = run_jobs(jobs(ctx, objects, variants, seeds), workers, ctx.progress,
                     desc="Study B (object x variant x seed)")
    objects, variants, seeds = _grid(ctx, objects, variants, seeds)
    sample = ctx.scale.feature_object in ctx.scale.b_objects and "SSPE-ours" in ctx.scale.b_variants
    for seed in seeds:
        for obj in objects:
            for variant in variants:
                files += training_curve(ctx, obj, variant, seed)
        files += features(ctx, seed)
        if sample:
            files += field_sample(ctx, ctx.scale.feature_object, "SSPE-ours", seed)
    if ctx.progress:
        print(f"Study B: {len(files)} files written in {time.perf_counter() - start:.1f} s "
              f"under {ctx.study_dir(STUDY)}")
    return files

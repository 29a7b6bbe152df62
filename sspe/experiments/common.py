"""What the studies share: where data, results and caches live, and the caches of heads and voting.

A :class:`StudyContext` (picklable, handed to worker processes) names the dataset, the results
folder, the work folder (caches that are not results: instance crops, trained heads, voting results;
default ``runs/experiments``), the scale and the command that regenerates the results. Trained heads
are cached under a hash of everything that determines them (config, options, simulator, seed, the
object and the contents of the training instances: their poses, cameras and masks, through
:func:`sspe.experiments.instances.instances_digest`), so Studies C and D reuse Study A's heads
instead of retraining identical ones, and an edited annotation or mask trains again. The voting
results are keyed the same way (the test instances' contents). Every cache file is written
atomically; a corrupt, mismatched or wrongly shaped one is recomputed.
"""

from __future__ import annotations

import contextlib
import hashlib
import json
import os
import pickle
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import torch

from sspe.atomic import atomic_open
from sspe.config import Config, make_config
from sspe.provenance import atomic_write_json, provenance
from sspe.results import load_results
from sspe.rundir import claim_folder, clean_temporaries

from sspe.experiments.head_training import HeadOptions, build_head, train_heads
from sspe.experiments.instances import (Instances, ObjectModel, instances_digest, load_instances, load_object,
                                        object_digest, single_object_scenes)
from sspe.scale.studies import StudyScale

__all__ = ["StudyContext", "ObjectData", "digest", "result_is_valid", "dataset_label", "claim_study_folders"]


def digest(*parts) -> str:
    """Short stable hash of JSON-able parts (numpy arrays by their bytes)."""
    h = hashlib.sha1()
    for p in parts:
        if isinstance(p, np.ndarray):
            h.update(np.ascontiguousarray(p).tobytes())
        else:
            h.update(json.dumps(p, sort_keys=True, default=str).encode())
    return h.hexdigest()[:12]


def claim_study_folders(out: str | os.PathLike, work: str | os.PathLike, data: str | os.PathLike) -> contextlib.ExitStack:
    """Claim a study command's ``--out`` and ``--work`` (:func:`sspe.rundir.claim_folder`: neither is
    ``--data`` nor lies in it or in a run or dataset; one owner each) and remove the temporaries a
    killed run left there; leaving the returned stack releases them."""
    claimed = set()
    with contextlib.ExitStack() as stack:
        for option, given in (("--out", out), ("--work", work)):
            folder = Path(given).resolve()
            if folder not in claimed:
                claimed.add(folder)
                stack.enter_context(claim_folder(folder, {"--data": data}, option))
                clean_temporaries(folder)
        return stack.pop_all()  # an error above releases what was claimed


def dataset_label(root: str | os.PathLike) -> str:
    """``synthetic-<preset>-simulated`` for a synthetic benchmark (read from its ``.complete``), else
    ``<folder name>-simulated``."""
    root = Path(root)
    try:
        name = json.loads((root / ".complete").read_text(encoding="utf-8"))["preset"]["name"]
        return f"synthetic-{name}-simulated"
    except (OSError, ValueError, KeyError, TypeError):
        return f"{root.name}-simulated"


def result_is_valid(path: Path, expect: dict, config: Config | None = None) -> bool:
    """Whether ``path`` is a valid results file whose keys match ``expect`` (the resume check) and,
    with ``config``, whose recorded config is that config (a file written before a default changed
    is then measured again, not kept).

    Keys may be dotted to reach into the file's JSON: ``{"experiment.scale": "cpu"}``.
    """
    if not path.is_file():
        return False
    try:
        payload = load_results(path).to_json()
        if config is not None and Config.from_dict(payload.get("config")) != config:
            return False
    except (ValueError, OSError):
        return False
    for key, want in expect.items():
        value = payload
        for part in key.split("."):
            value = value.get(part) if isinstance(value, dict) else None
        if value != want:
            return False
    return True


@dataclass
class ObjectData:
    """An object and its training and test instances."""

    model: ObjectModel
    train: Instances
    tests: dict = field(default_factory=dict)  # split -> Instances


@dataclass(frozen=True)
class StudyContext:
    """Where a study reads and writes, at which scale, and how it is regenerated.

    Attributes:
        data: BOP dataset root. out: results root (e.g. ``book/results``). work: cache root.
        scale: the :class:`StudyScale`. command: the command line recorded in every result.
        train_split: split the heads train on; train_scenes: ``"single"`` (the synthetic
            benchmark's single-object scenes, scene id = object id, when present) or ``"all"``.
        test_splits: splits evaluated (LINEMOD-like and occluded).
        progress: show progress bars.
        started: provenance taken when the run started (git commit and versions of the code that
            ran); a long run spans later commits, so result files record this, not the state at
            the time each file is written. Empty: taken when a result is written.
    """

    data: Path
    out: Path
    work: Path
    scale: StudyScale
    command: str
    train_split: str = "train"
    train_scenes: str = "single"
    test_splits: tuple = ("test_lm", "test_lmo")
    progress: bool = True
    started: dict = field(default_factory=dict)

    def run_provenance(self) -> dict:
        """The provenance of this run: the one taken at its start, else one taken now."""
        return dict(self.started) if self.started else provenance(self.command)

    @property
    def dataset(self) -> str:
        return dataset_label(self.data)

    def config(self, variant: str, seed: int, **overrides) -> Config:
        """The variant's config at this scale (``preset`` = the scale's), with extra overrides."""
        overrides = {**self.scale.config_overrides(seed), **overrides}
        return make_config(variant, preset=self.scale.preset, **overrides)

    def options(self, **changes) -> HeadOptions:
        return HeadOptions(steps=self.scale.steps, batch_size=self.scale.batch_size, **changes)

    def study_dir(self, study: str) -> Path:
        return self.out / study / self.scale.name

    def object_data(self, obj: str, splits=None) -> ObjectData:
        """Load (through the instance cache) the object, its training and its test instances."""
        cache = self.work / "instances"
        scenes = None
        if self.train_scenes == "single":
            scenes = single_object_scenes(self.data, self.train_split, obj)
        train = load_instances(self.data, self.train_split, obj, scene_ids=scenes, min_visib_fract=1e-6,
                               cache_dir=cache)
        model = load_object(self.data, self.train_split, obj)
        tests = {s: load_instances(self.data, s, obj, cache_dir=cache)
                 for s in (self.test_splits if splits is None else splits)}
        return ObjectData(model, train, tests)

    def test_indices(self, inst: Instances) -> np.ndarray:
        """The evaluated instances: all, or the first ``max_test_images`` (dataset order)."""
        n = len(inst) if self.scale.max_test_images is None else min(len(inst), self.scale.max_test_images)
        return np.arange(n)

    # ------------------------------------------------------------------ trained heads
    def head_path(self, config: Config, options: HeadOptions, data: ObjectData, seed: int) -> Path:
        """Cache file of a head: named by the variant and a hash of everything that determines it, so
        identical trainings of two studies (Study D's ``paper`` row and Study A's SSPE-ours) share it."""
        key = digest(config.to_dict(), options.to_dict(), self.scale.simulator.to_dict(), int(seed),
                     data.model.obj_id, object_digest(data.model), instances_digest(data.train))
        name = f"{config.variant}_seed{seed}_{key}.pt"
        return self.work / "heads" / self.scale.name / data.model.name / name

    def heads(self, specs: list, data: ObjectData, seed: int, position: int = 0) -> list:
        """Trained heads of ``specs`` [(config, options)]: loaded from the cache, or trained together
        (:func:`sspe.experiments.head_training.train_heads`) and cached.

        Returns:
            [(head in eval mode, training stats, whether it came from the cache)] in ``specs`` order.
        """
        out: list = [None] * len(specs)
        missing = []
        for i, (config, options) in enumerate(specs):
            path = self.head_path(config, options, data, seed)
            try:
                saved = torch.load(path, weights_only=True)
                head = build_head(config)
                head.load_state_dict(saved["state_dict"])
                out[i] = (head.eval(), json.loads(saved["stats"]), True)
            except (OSError, RuntimeError, KeyError, ValueError, EOFError, TypeError, pickle.UnpicklingError):
                missing.append(i)  # absent, unreadable (also refused by weights-only loading) or stale: train
        if missing:
            trained = train_heads([specs[i] for i in missing], data.model, data.train, self.scale.simulator,
                                  seed, progress=self.progress, position=position,
                                  desc=f"{data.model.name} seed {seed}")
            for i, (head, stats) in zip(missing, trained):
                config, options = specs[i]
                self.save_head(self.head_path(config, options, data, seed), head, config, options, stats)
                out[i] = (head, stats, False)
        return out

    @staticmethod
    def save_head(path: Path, head, config: Config, options: HeadOptions, stats: dict) -> None:
        with atomic_open(path, "wb", parents=True) as f:
            torch.save({"state_dict": head.state_dict(), "config": json.dumps(config.to_dict()),
                        "options": json.dumps(options.to_dict()), "stats": json.dumps(stats)}, f)

    # ------------------------------------------------------------------ voting baseline
    def voting(self, data: ObjectData, split: str, seed: int) -> dict:
        """RANSAC voting + PnP on this seed's test fields of ``split`` (cached: it is the same for
        every variant of the seed)."""
        from sspe.experiments.evaluation import evaluate_voting

        inst = data.tests[split]
        indices = self.test_indices(inst)
        sim = self.scale.simulator
        key = digest(sim.to_dict(), int(seed), split, object_digest(data.model), instances_digest(inst, indices))
        path = self.work / "voting" / self.scale.name / f"{data.model.name}_{split}_seed{seed}_{key}.json"
        if path.is_file():
            try:
                cached = json.loads(path.read_text(encoding="utf-8"))
            except (OSError, ValueError):
                cached = None
            if _is_method_result(cached, len(indices)):
                return cached
        result = evaluate_voting(data.model, inst, seed, sim, indices)
        path.parent.mkdir(parents=True, exist_ok=True)
        atomic_write_json(path, result)
        return result


def _is_method_result(payload, n_images: int) -> bool:
    """Whether a cached voting result has the shape of :func:`sspe.experiments.evaluation.method_result`
    for ``n_images`` images (valid JSON of another shape is recomputed, not a KeyError later)."""
    return (isinstance(payload, dict) and isinstance(payload.get("summary"), dict)
            and "add_recall" in payload["summary"] and isinstance(payload.get("per_image"), list)
            and len(payload["per_image"]) == n_images and all(isinstance(r, dict) for r in payload["per_image"]))

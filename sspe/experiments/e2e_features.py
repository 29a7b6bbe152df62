"""Feature clustering (Study C) of end-to-end networks of SSPE-r and SSPE-ours given as model files.

    python -m sspe.experiments.e2e_features --model SSPE-r=PATH --model SSPE-ours=PATH \\
        --data data/synth/cpu --out book/results --scale cpu-e2e [--seed 0] [--threads T]

The paper's Figure 2 claim, end to end: do the pairwise features of a network trained with the
triplet term cluster by keypoint better than SSPE-r's? Each model (a shipped model, an export or a
run's ``last.pt``, :func:`sspe.evaluate.load_model`) gives its head's features on the first
``scale.feature_images`` visible instances of ``scale.feature_split``, with its own predicted masks
and vectors as at test time (:func:`sspe.experiments.study_b.feature_source`). They are scored by
:func:`sspe.experiments.study_c.clustering_study` into ``<out>/study_c/<scale>/end_to_end/`` (the
folder of Study B's end-to-end clustering), dataset ``synthetic-<preset>``. For networks trained by
``sspe.train`` outside Study B (the shipped model and its siblings). Exit status 2 on bad input.
"""

from __future__ import annotations

import argparse
import shlex
import sys
from pathlib import Path

import torch

from sspe import cli
from sspe.data.bop_files import check_finished
from sspe.experiments import study_b, study_c
from sspe.experiments.common import StudyContext, claim_study_folders
from sspe.scale.studies import SCALES, study_scale
from sspe.provenance import provenance

__all__ = ["run", "main"]


def _models(pairs: list[str]) -> dict[str, Path]:
    models = {}
    for pair in pairs:
        variant, sep, path = pair.partition("=")
        if not sep or not variant or not path:
            raise ValueError(f"--model {pair!r}: expected VARIANT=PATH, e.g. SSPE-r=runs/x/last.pt")
        models[variant] = Path(path)
    if set(models) != set(study_c.VARIANTS):
        raise ValueError(f"--model: expected one model each of {list(study_c.VARIANTS)}, got {sorted(models)}")
    for variant, path in models.items():
        if not path.is_file():
            raise FileNotFoundError(f"--model {variant}={path}: no such file")
    return models


def run(ctx: StudyContext, models: dict[str, Path], seed: int = 0) -> list[str]:
    """Study C on the given models (one per variant of :data:`sspe.experiments.study_c.VARIANTS`);
    returns the files written.

    Raises:
        ValueError: the models are not of one object, or a model's variant is not the one named.
    """
    from sspe.evaluate import dataset_of, load_model

    configs, objects = {}, set()
    for variant, path in models.items():
        _, cfg, ckpt = load_model(path, torch.device("cpu"))
        if cfg.variant != variant:
            raise ValueError(f"--model {variant}={path}: the file holds a {cfg.variant} model")
        configs[variant] = cfg.to_dict()
        objects.add(str(ckpt["object"]))
    if len(objects) != 1:
        raise ValueError(f"--model: the models are of different objects {sorted(objects)}")
    (obj,) = objects
    split = ctx.scale.feature_split
    data = ctx.object_data(obj, splits=(split,))
    inst = data.tests[split]
    indices = inst.nonempty()[:ctx.scale.feature_images]
    sources = {v: study_b.feature_source(p, ctx.data, split, indices, seed) for v, p in models.items()}
    label = ("end-to-end networks on test images (predicted masks and vectors): "
             + ", ".join(f"{v} {p}" for v, p in models.items()))
    return study_c.clustering_study(ctx, obj, data.model.obj_id, inst.ids, split, seed, sources,
                                    dataset_of(Path(ctx.data)), configs, label, subdir=study_c.END_TO_END)


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="python -m sspe.experiments.e2e_features", description=__doc__.splitlines()[0])
    p.add_argument("--model", action="append", default=[], metavar="VARIANT=PATH", required=True,
                   help=f"a model file of each of {', '.join(study_c.VARIANTS)}")
    p.add_argument("--data", required=True, help="BOP dataset root holding the models' object")
    p.add_argument("--out", default="book/results", help="results root (default book/results)")
    p.add_argument("--work", default="runs/experiments", help="cache root (default runs/experiments)")
    p.add_argument("--scale", choices=sorted(SCALES), default="cpu-e2e", help="the study scale (default cpu-e2e)")
    p.add_argument("--seed", type=cli.seed, default=0, help="the models' seed (default 0)")
    p.add_argument("--threads", type=cli.threads, default=None, help="torch CPU threads")
    return p


def main(argv: list[str] | None = None) -> int:
    return cli.main(build_parser(), _main, argv)


def _main(args, argv: list[str]) -> int:
    cli.set_threads(args.threads)
    models = _models(args.model)
    data = Path(args.data)
    if not data.is_dir():
        raise FileNotFoundError(f"--data {data} does not exist")
    check_finished(data)
    command = shlex.join(["python", "-m", "sspe.experiments.e2e_features", *argv])
    with claim_study_folders(args.out, args.work, data):
        ctx = StudyContext(data=data, out=Path(args.out), work=Path(args.work), scale=study_scale(args.scale),
                           command=command, started=provenance(command), progress=False)
        for path in run(ctx, models, args.seed):
            print(f"wrote {path}")
    return 0


if __name__ == "__main__":
    sys.exit(main())

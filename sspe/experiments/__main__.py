"""``python -m sspe.experiments STUDY --data ROOT --out book/results/ [--quick] [--workers N]``.

STUDY is ``heads``, ``end-to-end``, ``features``, ``paper-vs-code``, ``head-design``, ``triplet`` or
``all`` (the letters ``a``-``d`` and ``design`` name the same studies). Runs them on a BOP dataset
(the synthetic benchmark by default) and writes :mod:`sspe.results` files under ``--out``; caches that are not results
(instance crops, trained heads, voting results) go under ``--work``. Every study resumes: rerun the
same command after an interruption. ``all`` runs A, B, C and D in that order (C and D reuse A's trained heads).

One run at a time owns ``--out`` and ``--work`` (:func:`sspe.experiments.common.claim_study_folders`; a
second one exits with status 2 naming the first one's pid; neither may be ``--data`` or lie in it) and
first removes the temporaries a killed run left there.
Exit status 2 on a bad argument or file, with one line naming it (:mod:`sspe.cli`).
"""

from __future__ import annotations

import argparse
import shlex
import sys
import time
from pathlib import Path

from sspe import cli
from sspe.errors import UserError
from sspe.config import VARIANTS
from sspe.data.bop_files import check_finished
from sspe.data.linemod import object_name
from sspe.experiments import STUDIES, STUDY_NAMES, study_key
from sspe.experiments.common import StudyContext, claim_study_folders
from sspe.scale.studies import SCALES, study_scale
from sspe.provenance import provenance


def _list(text: str | None, cast=str, option: str = "") -> tuple | None:
    """``"a,b"`` -> ``("a", "b")``, each item through ``cast`` (ValueError naming ``option``)."""
    if text is None:
        return None
    items = [x.strip() for x in text.split(",") if x.strip()]
    if not items:
        raise ValueError(f"{option}: expected a comma-separated list, got {text!r}")
    out = []
    for item in items:
        try:
            out.append(cast(item))
        except ValueError as err:
            raise ValueError(f"{option}: {err}") from None
    return tuple(out)


def _seed(text: str) -> int:
    """One seed of ``--seeds``, in the range of ``--seed`` (:func:`sspe.cli.seed`)."""
    try:
        return cli.seed(text)
    except argparse.ArgumentTypeError:
        from sspe.config.sections import MAX_SEED

        bound = f"<= {MAX_SEED}" if text.strip().isdigit() else ">= 0"
        raise UserError(f"expected seeds as integers {bound}, got {text!r}") from None


def _variant_names(studies: list[str]) -> list[str]:
    """The names ``--variants`` may hold for these studies: Table 2's variants (Studies A, B) and the
    rows of the option studies (D, design, triplet)."""
    from sspe.experiments import head_design, study_d

    tables = {"a": VARIANTS, "b": VARIANTS, "d": study_d.OPTIONS, "design": head_design.OPTIONS,
              "triplet": head_design.TRIPLET_OPTIONS}
    return list(dict.fromkeys(name for study in studies for name in tables.get(study, ())))


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog="python -m sspe.experiments", description=__doc__.splitlines()[0])
    parser.add_argument("study", choices=[*STUDY_NAMES, *[s for s in STUDIES if s not in STUDY_NAMES], "all"],
                        help="which study (a name, or its letter a-d; 'all' runs every one in order): "
                             + "; ".join(f"{name} ({key}): {STUDIES[key][0]}" for name, key in STUDY_NAMES.items()))
    parser.add_argument("--data", required=True, help="BOP dataset root, e.g. data/synth/cpu")
    parser.add_argument("--out", default="book/results", help="results root (default book/results)")
    parser.add_argument("--work", default="runs/experiments", help="cache root (default runs/experiments)")
    parser.add_argument("--quick", action="store_true", help="the 'tiny' scale: seconds (CI)")
    parser.add_argument("--scale", choices=sorted(SCALES), default=None, help="scale (default cpu; tiny with --quick)")
    parser.add_argument("--workers", type=cli.workers, default=1, help="worker processes (default 1)")
    parser.add_argument("--objects", help="comma-separated objects (default: the scale's)")
    parser.add_argument("--seeds", help="comma-separated seeds (default: the scale's)")
    parser.add_argument("--variants", help="comma-separated variants for Studies A and B, option rows for D and design "
                             "(default: the scale's, all rows)")
    parser.add_argument("--train-split", default="train", help="split the heads train on (default train)")
    parser.add_argument("--train-scenes", choices=("single", "all"), default="single",
                        help="'single': the synthetic benchmark's single-object scenes (default)")
    parser.add_argument("--test-splits", default="test_lm,test_lmo", help="comma-separated test splits")
    parser.add_argument("--no-progress", action="store_true", help="hide progress bars")
    return parser


def main(argv: list[str] | None = None) -> int:
    argv = list(sys.argv[1:] if argv is None else argv)
    parser = build_parser()
    args = parser.parse_args(argv)
    if args.quick and args.scale not in (None, "tiny"):
        parser.error(f"--quick contradicts --scale {args.scale}")
    return cli.run(parser.prog, _main, args, argv)


def _main(args, argv: list[str]) -> int:
    data = Path(args.data)
    if not data.is_dir():
        raise FileNotFoundError(f"--data {data} does not exist; generate the synthetic benchmark with "
                                f"`python data_scripts/make_synthetic.py --preset {'tiny' if args.quick else 'cpu'} "
                                f"--out {data}`")
    check_finished(data)  # also when every result is cached: a benchmark still being generated is refused
    studies = list(STUDIES) if args.study == "all" else [study_key(args.study)]
    selection = {"objects": _list(args.objects, object_name, "--objects"),
                 "seeds": _list(args.seeds, _seed, "--seeds"), "variants": _list(args.variants, str, "--variants")}
    valid = _variant_names(studies)
    unknown = [v for v in selection["variants"] or () if v not in valid]
    if unknown:
        raise ValueError(f"--variants: unknown {unknown} for study {args.study}; valid: {', '.join(valid) or 'none'}")
    test_splits = _list(args.test_splits, str, "--test-splits")
    missing = [s for s in (args.train_split, *test_splits) if not (data / s).is_dir()]
    if missing:
        raise FileNotFoundError(f"--data {data} has no split(s) {missing}; it has "
                                f"{sorted(p.name for p in data.iterdir() if p.is_dir())}")
    scale = study_scale("tiny" if args.quick else (args.scale or "cpu"))
    command = shlex.join(["python", "-m", "sspe.experiments", *argv])
    with claim_study_folders(args.out, args.work, data):
        ctx = StudyContext(data=data, out=Path(args.out), work=Path(args.work), scale=scale,
                           command=command, started=provenance(command),
                           train_split=args.train_split, train_scenes=args.train_scenes,
                           test_splits=test_splits, progress=not args.no_progress)
        start = time.perf_counter()
        for name in studies:
            _, run = STUDIES[name]
            run(ctx, args.workers, **selection)
    if ctx.progress:
        print(f"done in {time.perf_counter() - start:.1f} s")
    return 0


if __name__ == "__main__":
    sys.exit(main())

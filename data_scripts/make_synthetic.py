"""Generate the synthetic LINEMOD-like benchmark in BOP format.

    python data_scripts/make_synthetic.py --preset {tiny,cpu,paper} --out data/synth/<preset> [--workers N] [--seed S]
        [--verify]

Deterministic (same preset and seed give the same files whatever --workers), resumable (rerun after
an interruption to finish), and a no-op on a complete output; --verify checks every file of a complete
output against the sizes and sha256 digests in its .complete and makes again what differs. One process
at a time writes an output. Exit status 2 on a bad argument or file (one line naming it). See
sspe.data.synthetic.generate.
"""

import argparse
import os
import sys

from sspe import cli
from sspe.data.synthetic.generate import generate
from sspe.data.synthetic.presets import PRESETS


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--preset", choices=sorted(PRESETS), default="tiny")
    parser.add_argument("--out", required=True, help="output root, e.g. data/synth/cpu")
    parser.add_argument("--workers", type=int, default=min(2, os.cpu_count() or 1))
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--backend", choices=("auto", "gl", "numpy"), default="auto")
    parser.add_argument("--no-progress", action="store_true", help="hide the progress bar")
    parser.add_argument("--verify", action="store_true",
                        help="check every file of a complete output (size, sha256) and make again what differs")
    args = parser.parse_args(argv)
    if args.workers < 1:
        parser.error(f"--workers: expected a positive integer, got {args.workers}")
    return cli.run("make_synthetic.py", _generate, args)


def _generate(args) -> int:
    summary = generate(args.out, args.preset, seed=args.seed, workers=args.workers, backend=args.backend,
                       progress=not args.no_progress, verify=args.verify)
    print(f"{'split':10s} {'images':>7s} {'instances':>9s} {'objects':>7s} {'visib_fract':>11s} {'visib<0.7':>9s}")
    for split, s in summary["splits"].items():
        visib = "-" if s["mean_visib_fract"] is None else f"{s['mean_visib_fract']:.3f}"
        print(f"{split:10s} {s['images']:7d} {s['instances']:9d} {len(s['objects']):7d} {visib:>11s} "
              f"{s['occluded_instances']:9d}")
    for phase, t in summary["timing"].items():
        print(f"{phase:20s} {t['images']:6d} images {t['seconds']:8.2f} s {t['images_per_second']:7.1f} img/s")
    print(f"{summary['seconds']:.1f} s; summary in {os.path.join(args.out, '.complete')}")
    return 0


if __name__ == "__main__":
    sys.exit(main())

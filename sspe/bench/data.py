"""Data benchmark: images per second of the synthetic benchmark's generator, per kind of image.

``python -m sspe.bench data [--preset tiny] [--scale 5] [--workers 2] [--out FILE.json]`` generates
the preset's images (counts multiplied by ``--scale``, so that each kind has enough images to time)
into a temporary folder, prints a table and writes JSON. Targets on 2 cores (moderngl, 2 workers):
at least 25 single-object and 10 multi-object images per second; the LINEMOD-like ``test_lm`` images
(one target plus distractors) have no target of their own.
"""

from __future__ import annotations

import argparse
import shutil
import tempfile

from sspe.data.synthetic.generate import generate
from sspe.scale.data import PRESETS, synth_preset
from sspe import cli
from sspe.bench import claim_result, write_result
from sspe.provenance import provenance

#: Minimal images per second on 2 cores, per phase of the generator.
TARGETS = {"train/single": 25.0, "train/composite": 10.0, "test_lmo/lmo": 10.0}


def run(preset: str = "tiny", scale: float = 5.0, workers: int = 2, backend: str = "auto", seed: int = 0) -> dict:
    """Generate ``preset`` x ``scale`` in a temporary folder and return the timing summary."""
    p = synth_preset(preset)
    p = p.scaled(scale) if scale != 1 else p
    out = tempfile.mkdtemp(prefix="sspe-bench-data-")
    try:
        summary = generate(out, p, seed=seed, workers=workers, backend=backend, progress=False, log=lambda _: None)
    finally:
        shutil.rmtree(out, ignore_errors=True)
    phases = {}
    for name, t in summary["timing"].items():
        target = TARGETS.get(name)
        phases[name] = {**t, "target_images_per_second": target,
                        "meets_target": None if target is None else t["images_per_second"] >= target}
    return {
        "suite": "data", "preset": p.name, "counts": summary["preset"], "workers": workers,
        "backend": summary["backend"], "startup_seconds": summary["startup_seconds"],
        "total_seconds": summary["seconds"], "phases": phases,
        "meets_targets": all(v["meets_target"] is not False for v in phases.values()),
    }


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(prog="python -m sspe.bench data", description=__doc__.splitlines()[0])
    parser.add_argument("--preset", choices=sorted(PRESETS), default="tiny")
    parser.add_argument("--scale", type=cli.float_in(0, open_low=True), default=5.0, help="multiply the preset's image counts")
    parser.add_argument("--workers", type=cli.workers, default=2)
    parser.add_argument("--backend", choices=("auto", "gl", "numpy"), default="auto")
    parser.add_argument("--seed", type=cli.seed, default=0)
    parser.add_argument("--out", help="write the result as JSON to this file")
    args = parser.parse_args(argv)
    return cli.run(parser.prog, _main, args)


def _main(args) -> int:
    with claim_result(args.out):  # before the benchmark, not after it
        return _report(args, run(args.preset, args.scale, args.workers, args.backend, args.seed))


def _report(args, result: dict) -> int:
    result["provenance"] = provenance()
    print(f"synthetic data: preset {result['preset']}, {args.workers} worker(s), backend "
          f"{','.join(result['backend'])}, start-up {result['startup_seconds']:.1f} s")
    print(f"{'phase':18s} {'images':>7s} {'seconds':>8s} {'img/s':>7s} {'target':>7s}  ok")
    for name, ph in result["phases"].items():
        target = "-" if ph["target_images_per_second"] is None else f"{ph['target_images_per_second']:.0f}"
        ok = {None: "-", True: "yes", False: "NO"}[ph["meets_target"]]
        print(f"{name:18s} {ph['images']:7d} {ph['seconds']:8.2f} {ph['images_per_second']:7.1f} {target:>7s}  {ok}")
    if args.out:
        write_result(args.out, result)
    return 0

"""Training benchmark: what one optimiser step of :func:`sspe.train.train` costs, per preset.

``python -m sspe.bench train --data data/synth/cpu [--presets cpu,cpu-e2e] [--threads 1,2]
[--steps 20] [--out FILE.json] [--quick]`` prints a table and writes JSON.

Each row is a real training run (:func:`sspe.train.train`, SSPE-ours on the holepuncher, the
loader included) into a temporary folder, stopped after ``warm-up + steps`` steps; the cost is the
median of the per-step wall-clock and CPU times of the timed steps in its ``log.jsonl``
(:mod:`sspe.runlog`), so it is what a run of that preset pays per step at that thread count. A
preset with a two-phase schedule (``train.pose_after_steps``) gets a second row with the pose and
triplet terms and the augmentation on from step 0 (``phase 2``); its estimated run time is
``pose_after_steps x phase 1 + (max_steps - pose_after_steps) x phase 2`` (learning-curve points,
start-up and the image cache excluded). Learning-curve points and checkpoints are switched off
during the measurement (they are not training steps), and the samples are loaded in the training
process (``train.num_workers = 0``, the image cache off), so a row is the whole cost of a step on
that many threads; a run with a loader worker moves the loading to another core. The JSON records the load average before
and after: on a shared machine the wall clock also counts time spent waiting for a core, so
timings taken under load are upper bounds.
"""

from __future__ import annotations

import argparse
import os
import statistics
import sys
import tempfile
import time
from pathlib import Path

import numpy as np
import torch

from sspe.bench import claim_result, write_result
from sspe.errors import UserError
from sspe.provenance import provenance

OBJECT = "holepuncher"
VARIANT = "SSPE-ours"
#: Steps run before the timed ones (start-up, allocator, first batches).
WARMUP_STEPS = 3


def measure(data, preset: str, threads: int, steps: int, phase: int = 1) -> dict:
    """Train ``WARMUP_STEPS + steps`` steps of ``preset`` at ``threads`` threads; one result row."""
    from sspe.config import make_config
    from sspe.runlog import LOG_FILE, read_log
    from sspe.train import train

    overrides = {"train.eval_every": 0, "train.ckpt_every": 10**9, "train.cache_images": False,
                 "train.num_workers": 0}
    preset_steps = make_config(VARIANT, preset).train.max_steps
    if preset_steps is not None and preset_steps < WARMUP_STEPS + steps:  # the tiny preset: 4 steps
        overrides["train.max_steps"] = WARMUP_STEPS + steps
    if phase == 2:
        overrides.update({"train.pose_after_steps": 0, "train.augment_after_steps": 0})
    config = make_config(VARIANT, preset, **overrides)
    with tempfile.TemporaryDirectory(prefix="sspe-bench-train-") as tmp:
        start = time.perf_counter()
        train(config, data, OBJECT, Path(tmp) / "run", threads=threads, stop_after_steps=WARMUP_STEPS + steps)
        wall = time.perf_counter() - start
        log = read_log(Path(tmp) / "run" / LOG_FILE)
    step_wall = np.diff(log["time_s"])[WARMUP_STEPS - 1:]  # the timed steps' wall seconds
    step_cpu = np.diff(log["cpu_s"])[WARMUP_STEPS - 1:]
    reference = make_config(VARIANT, preset).train
    return {"preset": preset, "phase": phase, "threads": threads, "steps": int(len(step_wall)),
            "batch_size": config.train.batch_size, "input_size": list(config.train.input_size),
            "base_channels": config.model.base_channels, "m_vectors": config.model.m_vectors,
            "s_per_step_median": float(statistics.median(step_wall)),
            "cpu_s_per_step_median": float(statistics.median(step_cpu)),
            "ms_per_image_median": 1000 * float(statistics.median(step_wall)) / config.train.batch_size,
            "max_steps": reference.max_steps, "pose_after_steps": reference.pose_after_steps,
            "wall_s_with_start_up": wall}


def estimated_minutes(rows: list[dict]) -> dict:
    """{(preset, threads): minutes of training steps for the preset's whole run} from the rows."""
    out = {}
    for r in rows:
        if r["phase"] != 1:
            continue
        second = next((q for q in rows if q["preset"] == r["preset"] and q["threads"] == r["threads"]
                       and q["phase"] == 2), None)
        if r["pose_after_steps"] and second is None:
            continue
        if r["pose_after_steps"]:
            seconds = (r["pose_after_steps"] * r["s_per_step_median"]
                       + (r["max_steps"] - r["pose_after_steps"]) * second["s_per_step_median"])
        else:
            seconds = r["max_steps"] * r["s_per_step_median"]
        out[f"{r['preset']}@{r['threads']}"] = round(seconds / 60, 1)
    return out


def run(data, presets=("cpu", "cpu-e2e"), threads=(1, 2), steps: int = 20, quick: bool = False, argv=()) -> dict:
    """Run the benchmark; returns the result dict (see the module docstring)."""
    from sspe.config import make_config

    if not Path(data).is_dir():
        raise ValueError(f"--data {data}: no such folder; expected a BOP dataset root (make data)")
    for preset in presets:
        make_config(VARIANT, preset)  # an unknown preset fails here, naming the valid ones
    if steps < 2 or any(t < 1 for t in threads):
        raise ValueError(f"expected --steps >= 2 and --threads >= 1, got {steps} and {list(threads)}")
    start, load_before = time.perf_counter(), os.getloadavg()
    rows = []
    for preset in presets:
        two_phase = make_config(VARIANT, preset).train.pose_after_steps > 0
        for t in threads:
            for phase in ((1, 2) if two_phase else (1,)):
                rows.append(measure(data, preset, t, steps, phase))
                print(format_row(rows[-1]), file=sys.stderr)
    info = provenance(["python", "-m", "sspe.bench", "train", *argv])
    info.update(wall_s=time.perf_counter() - start, load_average_before=list(load_before),
                load_average_after=list(os.getloadavg()), torch_threads_default=torch.get_num_threads())
    return {"benchmark": "train", "quick": quick, "provenance": info,
            "settings": {"variant": VARIANT, "object": OBJECT, "data": str(data), "warmup_steps": WARMUP_STEPS,
                         "timed_steps": steps},
            "rows": rows, "estimated_training_minutes": estimated_minutes(rows)}


def cost_table(result: dict):
    """The benchmark's rows as a :class:`sspe.results.Table`, with the estimated minutes of each preset's run."""
    from sspe.results import Table

    if not isinstance(result, dict) or result.get("benchmark") != "train":
        raise ValueError("expected the result of python -m sspe.bench train (book/results/bench/train.json)")
    minutes = result["estimated_training_minutes"]
    rows = []
    for r in result["rows"]:
        phase = "" if not r["pose_after_steps"] else (" (phase 1: seg + vector)" if r["phase"] == 1
                                                      else " (phase 2: all terms, augmented)")
        rows.append([f"{r['preset']}{phase}", r["threads"], f"{r['input_size'][0]} x {r['input_size'][1]}",
                     r["base_channels"], r["batch_size"], round(r["s_per_step_median"], 3),
                     round(r["cpu_s_per_step_median"], 3), round(r["ms_per_image_median"]),
                     f"{minutes[key]:.1f}" if r["phase"] == 1 and (key := f"{r['preset']}@{r['threads']}") in minutes
                     else None])
    prov = result["provenance"]
    notes = [f"{result['settings']['timed_steps']} timed steps of {result['settings']['variant']} on the "
             f"{result['settings']['object']} per row (python -m sspe.bench train; loading in the training process, "
             f"learning-curve points and checkpoints off), torch {prov['versions']['torch']}, load average "
             f"{prov['load_average_before'][0]:.1f} before and {prov['load_average_after'][0]:.1f} after "
             "(on a shared machine the wall clock counts waiting for a core: upper bounds). The run's minutes "
             "are training steps only: pose_after_steps x phase 1 + the rest x phase 2."]
    return Table("Training cost per preset (measured)", ["preset", "threads", "input", "width", "batch", "s per step",
                 "CPU s per step", "ms per image", "run (min)"], rows, notes=notes, digits=3)


def format_row(r: dict) -> str:
    return (f"{r['preset']:>8} phase {r['phase']} {r['threads']} thread(s): {r['s_per_step_median']:.3f} s/step "
            f"({r['ms_per_image_median']:.0f} ms/image at batch {r['batch_size']}, {r['input_size'][0]} px, "
            f"width {r['base_channels']}), CPU {r['cpu_s_per_step_median']:.3f} s/step")


def format_table(result: dict) -> str:
    """Human-readable summary of a result dict."""
    prov = result["provenance"]
    lines = [f"torch {prov['versions']['torch']}, {VARIANT} on {OBJECT}, load average "
             f"{prov['load_average_before'][0]:.1f} -> {prov['load_average_after'][0]:.1f}"]
    lines += [format_row(r) for r in result["rows"]]
    lines += [f"estimated training time {k}: {v} min" for k, v in result["estimated_training_minutes"].items()]
    return "\n".join(lines)


def main(argv=None) -> int:
    from sspe import cli

    argv = list(sys.argv[1:] if argv is None else argv)
    parser = argparse.ArgumentParser(prog="python -m sspe.bench train", description=__doc__.split("\n")[0])
    parser.add_argument("--data", required=True, help="BOP dataset root, e.g. data/synth/cpu")
    parser.add_argument("--presets", default="cpu,cpu-e2e", help="comma-separated presets (default cpu,cpu-e2e)")
    parser.add_argument("--threads", default="1,2", help="comma-separated torch thread counts (default 1,2)")
    parser.add_argument("--steps", type=cli.int_in(1), default=None, help="timed steps per row (default 20, quick 4)")
    parser.add_argument("--out", type=Path, help="write the result JSON here (atomically)")
    parser.add_argument("--quick", action="store_true", help="4 timed steps (seconds per row)")
    args = parser.parse_args(argv)

    def go() -> int:
        try:
            threads = tuple(cli.threads(t) for t in args.threads.split(","))
        except argparse.ArgumentTypeError as err:
            raise UserError(f"--threads: expected comma-separated thread counts: {err}") from None
        steps = args.steps if args.steps is not None else (4 if args.quick else 20)
        with claim_result(args.out, {"--data": args.data}):  # before the benchmark, not after it
            result = run(args.data, tuple(p.strip() for p in args.presets.split(",")), threads, steps, args.quick, argv)
            print(format_table(result))
            if args.out is not None:
                write_result(args.out, result)
        return 0

    return cli.run(parser.prog, go)

"""Sampler benchmark: head-training samples per second, numpy per-sample vs batched torch.

``python -m sspe.bench sampler [--out FILE.json] [--quick]`` prints a table and writes JSON.

Study A trains pose heads on simulated direction vectors; on the numpy path drawing a sample (pose
augmentation, random erasing, the pixel draw, the simulator) costs more than the head's training
step (about 1.2 ms per sample at m = 16). This benchmark times both
samplers of :mod:`sspe.experiments.head_training` on one torch thread, batch 32, m = 16 and 64, with
the default augmentation (SSPE-ours) and simulator:

* ``numpy``: :class:`sspe.experiments.head_training.TrainingSampler`, one sample at a time;
* ``batched``: :class:`sspe.experiments.batch_sampler.BatchedSampler`, a batch at a time.

The instances are synthetic (:func:`synthetic_instances`, no dataset needed): elliptic masks with axes
of 60-120 px (boxes of 60-130 px, 2.8-11k pixels, median ~6k: holepuncher-sized at LINEMOD's
resolution; the synthetic ``cpu`` dataset's holepuncher training masks have a median of 4.6k pixels
and boxes of ~88 px) around the projected centre of a box-shaped object in plausible poses. The two samplers are timed alternately, so that a busy machine slows both alike;
the JSON records the load average before and after, and the rates per second of this process's CPU
time next to the wall-clock ones (on a shared machine the wall clock also counts time spent waiting
for a core).
"""

from __future__ import annotations

import argparse
import os
import statistics
import sys
import time
from pathlib import Path

import cv2
import numpy as np
import torch

from sspe import cli
from sspe.data.linemod import LINEMOD_K
from sspe.geometry import project_points
from sspe.bench import claim_result, write_result
from sspe.provenance import provenance

BATCH = 32
M_VALUES = (16, 64)
EXTENT_MM = np.array([100.0, 80.0, 90.0])  # a holepuncher-sized box


def synthetic_instances(count: int = 64, seed: int = 0, size_px: tuple = (60.0, 120.0), obj_id: int = 1):
    """Box-shaped object and ``count`` instances with elliptic masks, for timing and tests.

    Args:
        count: instances. seed: their random seed.
        size_px: (min, max) of each ellipse axis (full width), uniform, pixels.
        obj_id: the object's id.

    Returns:
        (ObjectModel, Instances): 9 keypoints (centre and box corners, mm); per instance a random
        rotation, a depth of 0.6-1.1 m, the LINEMOD K of a 640 x 480 image and an ellipse with random
        axes and orientation centred on the projected object centre (not the box's true silhouette).
    """
    from sspe.experiments.instances import Instances, ObjectModel

    rng = np.random.default_rng(seed)
    corners = np.array(np.meshgrid(*[[-e / 2, e / 2] for e in EXTENT_MM], indexing="ij")).reshape(3, -1).T
    obj = ObjectModel(obj_id, "synthetic", np.vstack([np.zeros(3), corners]), corners,
                      float(np.linalg.norm(EXTENT_MM)), False)
    Rs, ts, masks, boxes = [], [], [], []
    ys, xs = np.mgrid[0:480, 0:640]
    for _ in range(count):
        R = cv2.Rodrigues(rng.normal(size=3))[0]
        z = rng.uniform(600.0, 1100.0)
        t = np.array([rng.uniform(-0.25, 0.25) * z, rng.uniform(-0.2, 0.2) * z, z])
        cx, cy = project_points(np.zeros((1, 3)), LINEMOD_K, R, t)[0]
        a, b = rng.uniform(*size_px, 2) / 2
        phi = rng.uniform(0, np.pi)
        u, v = (xs - cx) * np.cos(phi) + (ys - cy) * np.sin(phi), (ys - cy) * np.cos(phi) - (xs - cx) * np.sin(phi)
        full = (u / a) ** 2 + (v / b) ** 2 <= 1
        rows, cols = np.flatnonzero(full.any(1)), np.flatnonzero(full.any(0))
        box = (int(cols[0]), int(rows[0]), int(cols[-1]) + 1, int(rows[-1]) + 1) if len(rows) else (0, 0, 0, 0)
        Rs.append(R), ts.append(t), boxes.append(box), masks.append(full[box[1]:box[3], box[0]:box[2]])
    inst = Instances("train", obj_id, np.array([(1, i, 0) for i in range(count)]), np.ones(count),
                     np.repeat(LINEMOD_K[None], count, 0), np.array(Rs), np.array(ts), np.array(boxes),
                     tuple(masks), (480, 640))
    return obj, inst


def _rate(sampler, batches: int) -> tuple[float, float]:
    """Samples per second of ``batches`` batches of BATCH: by the wall clock and by this process's CPU time."""
    wall, cpu = time.perf_counter(), time.process_time()
    for _ in range(batches):
        sampler.batch(BATCH)
    return BATCH * batches / (time.perf_counter() - wall), BATCH * batches / (time.process_time() - cpu)


def run(quick: bool = False, repeats: int | None = None, argv=()) -> dict:
    """Run the benchmark on one torch thread; returns the result dict (see the module docstring)."""
    from sspe.config import make_config
    from sspe.experiments.head_training import HeadOptions, TrainingSampler
    from sspe.experiments.batch_sampler import BatchedSampler
    from sspe.simulate import SimulatorConfig

    threads, cv2_threads = torch.get_num_threads(), cv2.getNumThreads()
    torch.set_num_threads(1)
    cv2.setNumThreads(1)  # the numpy path's warpPerspective: one thread too
    start = time.perf_counter()
    repeats = repeats or (2 if quick else 7)
    batches = {"numpy": 2 if quick else 4, "batched": 10 if quick else 30}
    obj, inst = synthetic_instances()
    pixels = [int(m.sum()) for m in inst.masks]
    load_before = os.getloadavg()
    rows = []
    for m in M_VALUES:
        config = make_config("SSPE-ours", preset="paper", **{"model.m_vectors": m})
        samplers = {"numpy": TrainingSampler(obj, inst, config, HeadOptions(sampler="numpy"), SimulatorConfig(), 0),
                    "batched": BatchedSampler(obj, inst, config, HeadOptions(), SimulatorConfig(), 0)}
        rates: dict[str, list] = {k: [] for k in samplers}
        for s in samplers.values():
            s.batch(BATCH)  # warm-up (work buffers, caches)
        for _ in range(repeats):  # alternate, so that load on the machine hits both alike
            for name, s in samplers.items():
                rates[name].append(_rate(s, batches[name]))
        for name, r in rates.items():
            wall, cpu = statistics.median(x[0] for x in r), statistics.median(x[1] for x in r)
            rows.append({"sampler": name, "m": m, "batch": BATCH, "batches_per_repeat": batches[name],
                         "repeats": repeats, "samples_per_s_median": wall, "samples_per_s_best": max(x[0] for x in r),
                         "ms_per_sample_median": 1000 / wall, "cpu_samples_per_s_median": cpu})
        med = {row["sampler"]: row["samples_per_s_median"] for row in rows[-2:]}
        rows[-1]["speedup_median"] = med["batched"] / med["numpy"]
    torch.set_num_threads(threads)
    cv2.setNumThreads(cv2_threads)
    info = provenance(["python", "-m", "sspe.bench", "sampler", *argv])
    info.update(threads=1, wall_s=time.perf_counter() - start, load_average_before=list(load_before),
                load_average_after=list(os.getloadavg()))
    return {"benchmark": "sampler", "quick": quick, "provenance": info,
            "settings": {"variant": "SSPE-ours", "augment": "paper defaults", "simulator": SimulatorConfig().to_dict(),
                         "instances": len(inst), "mask_pixels_median": statistics.median(pixels),
                         "mask_pixels_range": [min(pixels), max(pixels)], "n_keypoints": len(obj.kpts_3d)},
            "rows": rows}


def format_table(result: dict) -> str:
    """Human-readable summary of a result dict."""
    prov, lines = result["provenance"], []
    lines.append(f"torch {prov['versions']['torch']}, 1 thread, batch {BATCH}, load average "
                 f"{prov['load_average_before'][0]:.1f} -> {prov['load_average_after'][0]:.1f}")
    lines.append(f"{'sampler':>8} {'m':>4} {'samples/s (median)':>19} {'best':>8} {'ms/sample':>10} {'x numpy':>8} "
                 f"{'per CPU s':>10}")
    for row in result["rows"]:
        speed = f"{row['speedup_median']:8.1f}" if "speedup_median" in row else f"{'-':>8}"
        lines.append(f"{row['sampler']:>8} {row['m']:>4} {row['samples_per_s_median']:19.0f} "
                     f"{row['samples_per_s_best']:8.0f} {row['ms_per_sample_median']:10.3f} {speed} "
                     f"{row['cpu_samples_per_s_median']:10.0f}")
    return "\n".join(lines)


def main(argv=None) -> int:
    argv = list(sys.argv[1:] if argv is None else argv)
    parser = argparse.ArgumentParser(prog="python -m sspe.bench sampler", description=__doc__.split("\n")[0])
    parser.add_argument("--out", type=Path, help="write the result JSON here (atomically)")
    parser.add_argument("--quick", action="store_true", help="fewer batches and repeats (seconds)")
    parser.add_argument("--repeats", type=cli.int_in(1), help="timed runs per sampler (default 7, quick 2)")
    args = parser.parse_args(argv)
    return cli.run(parser.prog, _main, args, argv)


def _main(args, argv: list[str]) -> int:
    with claim_result(args.out):  # before the benchmark, not after it
        result = run(args.quick, args.repeats, argv)
        print(format_table(result))
        if args.out is not None:
            write_result(args.out, result)
    return 0

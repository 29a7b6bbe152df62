"""Model benchmark: PVNet forward, the pose head, and RANSAC voting + PnP on the same vectors.

``python -m sspe.bench model [--out FILE.json] [--quick]`` prints a table and writes JSON.

The paper's motivation (Sec. 1, after Hu et al. 2020): RANSAC-based pose estimation is costly
when there are many correspondences, and a learned pose head replaces it. This benchmark times
both on one vector field:

* PVNet (ResNet-18, output stride 8, skip decoder) forward at 640 x 480 and at a reduced
  training resolution, batch 1, inference mode;
* the pose head (SSPE-ours: pairs, mean aggregator) on m = 200 vectors per keypoint, both on
  already sampled vectors and "dense" (sampling and gathering from the fields included);
* RANSAC voting (:func:`sspe.voting.ransac_voting`) + PnP (:func:`sspe.geometry.solve_pnp`) with
  m = 200, 1000, 5000 and all mask pixels (``max_pixels``).

The fields are simulated, not predicted, so that voting behaves as on a trained network: exact
unit vectors to the projected keypoints of a known pose, rotated by Gaussian angular noise, and a
fraction of outlier pixels with random directions. An untrained network's fields would make every
RANSAC run go to its round limit. The voting rows also report the keypoint and pose errors.
"""

import argparse
import math
import platform
import statistics
import sys
import time
from pathlib import Path

import cv2
import numpy as np
import torch

from sspe.data.linemod import LINEMOD_K
from sspe.geometry import project_points
from sspe.metrics import rotation_error_deg, translation_error
from sspe import cli
from sspe.bench import claim_result, write_result
from sspe.provenance import provenance
from sspe.geometry import PnPFailure, solve_pnp
from sspe.voting import ransac_voting

FULL_SIZE = (480, 640)  # (H, W), the paper's input (Sec. 3.1)
REDUCED_SIZE = (240, 320)
M_VALUES = (200, 1000, 5000, None)  # None: all mask pixels
# Object of ~85 mm radius at 700 mm: ~15k mask pixels at 640 x 480 (a large LINEMOD object).
MASK_PIXELS_FULL = 15000
DEPTH_MM = 700.0
KPTS_3D_MM = np.array([[0, 0, 0], [80, 15, -30], [-65, 55, 25], [30, -75, 45], [-50, -35, -70],
                       [70, 60, 55], [-80, 10, 60], [15, 80, -55], [55, -45, -75]], np.float64)


def _timed(fn, repeats, warmup, device):
    """Median and min wall time in seconds of ``repeats`` calls of ``fn()``, and its last value."""
    def sync():
        if device.type == "cuda":
            torch.cuda.synchronize(device)
    for _ in range(warmup):
        fn()
    times = []
    for _ in range(repeats):
        sync()
        start = time.perf_counter()
        value = fn()
        sync()
        times.append(time.perf_counter() - start)
    return {"median_s": statistics.median(times), "min_s": min(times), "repeats": repeats}, value


def _scaled_K(size):
    """LINEMOD K for an (H, W) image that is the 640 x 480 frame resized."""
    K = np.array(LINEMOD_K, np.float64).copy()
    K[0] *= size[1] / FULL_SIZE[1]
    K[1] *= size[0] / FULL_SIZE[0]
    return K


def synthetic_vector_field(size, mask_pixels, noise_deg=3.0, outlier_fraction=0.1, seed=0):
    """A disc mask and a noisy unit-vector field towards the projected keypoints of a known pose.

    Args:
        size: (H, W) image size in pixels.
        mask_pixels: approximate mask area in pixels (a disc around the object's projection).
        noise_deg: standard deviation of the angular noise of the vectors, degrees.
        outlier_fraction: fraction of mask pixels with uniformly random directions.
        seed: random seed.

    Returns:
        dict with ``mask`` (1, H, W) bool, ``vectors`` (1, n, 2, H, W) float32, ``K`` (3, 3),
        ``R`` (3, 3), ``t`` (3,) mm, ``kpts_3d`` (n, 3) mm and ``kpts_2d`` (n, 2) pixels, with
        pixel (u, v) centred at (x, y) = (u, v).
    """
    H, W = size
    K = _scaled_K(size)
    R = cv2.Rodrigues(np.array([0.4, -0.9, 0.3]))[0]
    t = np.array([20.0, -10.0, DEPTH_MM])
    kpts_2d = project_points(KPTS_3D_MM, K, R, t)  # (n, 2)
    g = torch.Generator().manual_seed(seed)
    ys, xs = torch.meshgrid(torch.arange(H, dtype=torch.float64),
                            torch.arange(W, dtype=torch.float64), indexing="ij")
    centre = kpts_2d[0]
    mask = (xs - centre[0]) ** 2 + (ys - centre[1]) ** 2 <= mask_pixels / math.pi
    kp = torch.from_numpy(kpts_2d)
    angle = torch.atan2(kp[:, 1, None, None] - ys, kp[:, 0, None, None] - xs)  # (n, H, W)
    noise = torch.randn(angle.shape, generator=g, dtype=torch.float64) * math.radians(noise_deg)
    angle = angle + noise
    outlier = torch.rand(angle.shape, generator=g) < outlier_fraction
    angle = torch.where(outlier, torch.rand(angle.shape, generator=g, dtype=torch.float64)
                        * 2 * math.pi, angle)
    vectors = torch.stack([angle.cos(), angle.sin()], 1).float()  # (n, 2, H, W)
    return {"mask": mask[None], "vectors": vectors[None], "K": K, "R": R, "t": t,
            "kpts_3d": KPTS_3D_MM, "kpts_2d": kpts_2d}


def bench_pvnet(sizes, base_channels, repeats, warmup, device):
    """PVNet forward time per size, batch 1, no gradient."""
    from sspe.config import make_config
    from sspe.nn import build_model
    config = make_config("PVNet", preset="paper", **{"model.base_channels": base_channels})
    model = build_model(config).to(device).eval()
    rows = []
    for size in sizes:
        images = torch.rand(1, 3, *size, device=device)
        with torch.inference_mode():
            timing, _ = _timed(lambda: model(images), repeats, warmup, device)
        rows.append({"height": size[0], "width": size[1], "base_channels": base_channels, **timing})
    return rows


def bench_head(field, repeats, warmup, device):
    """SSPE-ours pose head time on the field: sampled vectors only, and dense (with sampling)."""
    from sspe.config import make_config
    from sspe.nn import build_model
    head = build_model(make_config("SSPE-ours", preset="paper")).head.to(device).eval()
    vectors = field["vectors"].to(device)
    mask = field["mask"].to(device)
    K = torch.as_tensor(field["K"], dtype=torch.float32, device=device)[None]
    n, m = vectors.shape[1], head.sampled_vectors
    u = torch.randn(1, n, m, 4, device=device)
    with torch.inference_mode():
        sampled, _ = _timed(lambda: head(u), repeats, warmup, device)
        gen = torch.Generator(device=device).manual_seed(0)
        dense, _ = _timed(lambda: head.forward_dense(vectors, mask, K, gen), repeats, warmup,
                          device)
    return {"variant": "SSPE-ours", "m": m, "sampled": sampled, "dense": dense}


def bench_voting(field, m_values, repeats, warmup, device):
    """RANSAC voting and PnP time (and errors) for each number of voting pixels m."""
    mask = field["mask"].to(device)
    vectors = field["vectors"].to(device)
    total = int(mask.sum())
    rows = []
    for m in m_values:
        if m is not None and m >= total:
            continue  # the "all pixels" row covers it
        gen = torch.Generator().manual_seed(0)
        vote = lambda: ransac_voting(mask, vectors, max_pixels=m, generator=gen)  # noqa: E731
        voting, kpts = _timed(vote, repeats, warmup, device)
        kpts = kpts[0].double().cpu().numpy()
        error = np.linalg.norm(kpts - field["kpts_2d"], axis=1).mean()
        row = {"m": total if m is None else m, "all_pixels": m is None, "voting": voting,
               "kpt_error_px": _finite_or_none(error), "pnp": None, "rotation_error_deg": None,
               "translation_error_mm": None}
        if np.isfinite(kpts).all():
            try:
                pnp, (R, t) = _timed(lambda: solve_pnp(field["kpts_3d"], kpts, field["K"]),
                                     repeats, warmup, torch.device("cpu"))
            except PnPFailure:
                pnp = None
            if pnp is not None:
                row.update(pnp=pnp,
                           rotation_error_deg=_finite_or_none(rotation_error_deg(R, field["R"])),
                           translation_error_mm=_finite_or_none(translation_error(t, field["t"])))
        row["total_median_s"] = voting["median_s"] + (row["pnp"] or {"median_s": 0.0})["median_s"]
        rows.append(row)
    return rows


def _run_info(device, argv):
    """Provenance (:func:`sspe.provenance.provenance`) plus the device the timings ran on."""
    info = provenance(["python", "-m", "sspe.bench", "model", *argv])
    name = torch.cuda.get_device_name(device) if device.type == "cuda" else platform.processor()
    info.update(device=str(device), device_name=name or platform.machine(),
                threads=torch.get_num_threads())
    return info


def _finite_or_none(x):
    return float(x) if x is not None and math.isfinite(x) else None


def _ms(seconds):
    return "-" if seconds is None else f"{1000 * seconds:9.2f}"


def format_table(result):
    """Human-readable summary of a result dict."""
    prov = result["provenance"]
    lines = [f"device {prov['device']} ({prov['device_name']}), torch {prov['versions']['torch']}, "
             f"{prov['threads']} threads"]
    for row in result["pvnet_forward"]:
        lines.append(f"PVNet forward {row['width']} x {row['height']} "
                     f"(width {row['base_channels']})  {_ms(row['median_s'])} ms")
    head = result["pose_head"]
    if "skipped" in head:
        lines.append(f"pose head: skipped ({head['skipped']})")
    else:
        lines.append(f"pose head {head['variant']} m={head['m']}: "
                     f"sampled {_ms(head['sampled']['median_s'])} ms, "
                     f"dense {_ms(head['dense']['median_s'])} ms")
    lines.append(f"{'voting pixels m':>16} {'voting ms':>10} {'PnP ms':>9} {'total ms':>10} "
                 f"{'kpt err px':>10} {'rot deg':>8} {'head x faster':>13}")
    for row in result["voting_pnp"]:
        label = f"{row['m']}{' (all)' if row['all_pixels'] else ''}"
        pnp = row["pnp"]["median_s"] if row["pnp"] else None
        rot = "-" if row["rotation_error_deg"] is None else f"{row['rotation_error_deg']:8.3f}"
        kpt = "-" if row["kpt_error_px"] is None else f"{row['kpt_error_px']:10.3f}"
        speed = "-" if row.get("head_speedup") is None else f"{row['head_speedup']:13.1f}"
        lines.append(f"{label:>16} {_ms(row['voting']['median_s']):>10} {_ms(pnp):>9} "
                     f"{_ms(row['total_median_s']):>10} {kpt:>10} {rot:>8} "
                     f"{speed:>13}")
    return "\n".join(lines)


def run(quick=False, repeats=None, device=None, threads=None, argv=()):
    """Run the benchmark and return the result dict (see the module docstring)."""
    device = torch.device(device or ("cuda" if torch.cuda.is_available() else "cpu"))
    if threads is not None:
        torch.set_num_threads(threads)
    repeats = repeats or (1 if quick else 5)
    warmup = 1
    sizes = [REDUCED_SIZE] if quick else [FULL_SIZE, REDUCED_SIZE]
    field_size = sizes[0]
    mask_pixels = MASK_PIXELS_FULL * field_size[0] * field_size[1] // (FULL_SIZE[0] * FULL_SIZE[1])
    start = time.perf_counter()
    field = synthetic_vector_field(field_size, mask_pixels)
    result = {
        "benchmark": "model",
        "quick": quick,
        "provenance": _run_info(device, list(argv)),
        "settings": {"repeats": repeats, "warmup": warmup, "batch": 1, "field_size": field_size,
                     "mask_pixels": int(field["mask"].sum()), "n_keypoints": len(KPTS_3D_MM),
                     "noise_deg": 3.0, "outlier_fraction": 0.1, "n_hypotheses": 128,
                     "inlier_cos": 0.99},
    }
    try:
        result["pvnet_forward"] = bench_pvnet(sizes, 64, repeats, warmup, device)
        result["pose_head"] = bench_head(field, repeats, warmup, device)
    except ImportError as err:  # the network modules are optional for the voting rows
        result["pvnet_forward"] = []
        result["pose_head"] = {"skipped": f"sspe.nn unavailable: {err}"}
    result["voting_pnp"] = bench_voting(field, M_VALUES, repeats, warmup, device)
    head_s = result["pose_head"].get("dense", {}).get("median_s")
    for row in result["voting_pnp"]:  # how many times faster the head is than voting + PnP
        row["head_speedup"] = row["total_median_s"] / head_s if head_s else None
    result["provenance"]["wall_s"] = time.perf_counter() - start
    return result


def main(argv=None) -> int:
    argv = list(sys.argv[1:] if argv is None else argv)
    parser = argparse.ArgumentParser(prog="python -m sspe.bench model",
                                     description=__doc__.split("\n")[0])
    parser.add_argument("--out", type=Path, help="write the result JSON here (atomically)")
    parser.add_argument("--quick", action="store_true", help="320 x 240 only, 1 repeat (seconds)")
    parser.add_argument("--repeats", type=cli.int_in(1), help="timed calls per row (default 5, quick 1)")
    parser.add_argument("--device", help="torch device (default cuda if available, else cpu)")
    parser.add_argument("--threads", type=cli.threads, help="torch CPU threads (default torch's)")
    args = parser.parse_args(argv)
    return cli.run(parser.prog, _main, args, argv)


def _main(args, argv) -> int:
    with claim_result(args.out):  # before the benchmark, not after it
        result = run(args.quick, args.repeats, args.device, args.threads, argv)
        print(format_table(result))
        if args.out is not None:
            write_result(args.out, result)
    return 0

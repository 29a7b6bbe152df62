"""What limits RANSAC voting + PnP on an end-to-end network's own fields, one factor at a time.

    python -m sspe.experiments.e2e_limits --model book/models/holepuncher_SSPE-ours.pt \\
        --data data/synth/cpu --split test_lm --out book/results/e2e_limits/holepuncher_test_lm.json \\
        [--max-images N] [--threads T] [--set train.input_size=[96,96] ...]

Every instance of the model's object in the split (or ``--max-images`` evenly spaced ones) is
voted on (:func:`sspe.voting.voting_pnp`, the per-image seeds of :mod:`sspe.evaluate`) four times,
each row replacing one more piece of the prediction by the truth:

* ``pipeline``: the test pipeline (:func:`sspe.evaluate.predict`): the window from the first
  pass's predicted mask, the second pass's predicted mask and vectors.
* ``oracle_window``: the window cut around the ground-truth mask (``predict(window="gt")``), the
  network's mask and vectors in it: what the first pass costs.
* ``oracle_window_mask``: that window, the network's vectors on the ground-truth mask's pixels:
  what the predicted mask costs.
* ``true_vectors``: that window and mask, the exact vector targets
  (:func:`sspe.data.targets.vector_field_targets`): what the window's resolution allows.

Per row: ADD(-S) recall at 0.1 d (%; the dataset's ``models_info`` diameter), the median rotation
error (deg), the median over images of the median voted-keypoint error in view pixels and in % of
the view's side, and (rows with the network's vectors) the median angular error of the vectors on
the true mask (deg; infinite for a view that holds none of it, a window on another object) and the
mean mask IoU. A median that is infinite is None in the file.

``keypoint_tolerance`` asks the converse: how close must the keypoints be? In the same oracle
windows, the true keypoints are moved by independent isotropic Gaussian noise whose median
distance is each of :data:`TOLERANCE_PX` (view pixels; per-coordinate std = r / sqrt(2 ln 2))
and given to PnP; per level, the ADD(-S) recall and the median keypoint error measured. A
network whose voted keypoints are as far off as a level but score below its recall has errors
that are not independent (they agree across keypoints, e.g. a shift or a scale of the whole set).
``--set`` changes a test-time setting of the model's config (:data:`SETTINGS`: the first pass's, and
``train.input_size``, the side of the object window the second pass sees), e.g. to ask whether the
network reads its fields better from a larger window than it was trained on; the file records the
settings. The file records the model, the data and provenance.
Exit status 2 on bad input (one line naming it).
"""

from __future__ import annotations

import argparse
import math
import sys
from pathlib import Path

import numpy as np
import torch
from tqdm.auto import tqdm

from sspe import cli, metrics
from sspe.data.bop import BopDataset
from sspe.data.targets import vector_field_targets
from sspe.export import TEST_TIME_SETTINGS
from sspe.geometry import PnPFailure, project_points, solve_pnp
from sspe.learning_curve import mask_iou
from sspe.atomic import write_or_rescue
from sspe.provenance import atomic_write_json, provenance
from sspe.rundir import claim_output
from sspe.simulate import angular_errors_deg
from sspe.voting import voting_pnp

__all__ = ["ROWS", "TOLERANCE_PX", "SETTINGS", "limits", "keypoint_noise", "main"]

#: The rows, each replacing one more piece of the prediction by the truth (module docstring).
ROWS = ("pipeline", "oracle_window", "oracle_window_mask", "true_vectors")
#: The settings ``--set`` may change: they act at test time only (module docstring).
SETTINGS = (*TEST_TIME_SETTINGS, "train.input_size")
#: Median keypoint errors (view pixels) of the tolerance levels (module docstring).
TOLERANCE_PX = (0.0, 0.5, 1.0, 1.5, 2.0, 3.0, 4.0, 6.0, 8.0)
#: median of the distance |e| for e ~ N(0, s^2 I_2) (a Rayleigh distribution): s sqrt(2 ln 2)
_RAYLEIGH_MEDIAN = math.sqrt(2.0 * math.log(2.0))


def keypoint_noise(kpts_2d: np.ndarray, median_px, rng: np.random.Generator) -> np.ndarray:
    """Keypoints moved by independent isotropic Gaussian noise of a given median distance.

    Args:
        kpts_2d: (n, 2) keypoints (x, y) in pixels.
        median_px: (L,) median distances r >= 0 of the noise, pixels; per-coordinate std
            s = r / sqrt(2 ln 2), since |e| of e ~ N(0, s^2 I_2) has median s sqrt(2 ln 2).
        rng: the generator of the noise.

    Returns:
        (L, n, 2) float64 noisy keypoints, level by level.
    """
    kpts_2d = np.asarray(kpts_2d, dtype=np.float64)
    r = np.asarray(median_px, dtype=np.float64)
    if kpts_2d.ndim != 2 or kpts_2d.shape[1] != 2:
        raise ValueError(f"expected kpts_2d of shape (n, 2), got {kpts_2d.shape}")
    if r.ndim != 1 or not np.all(np.isfinite(r)) or np.any(r < 0):
        raise ValueError(f"expected median_px a 1-D array of finite values >= 0, got {median_px!r}")
    s = r / _RAYLEIGH_MEDIAN  # (L,) per-coordinate std
    return kpts_2d[None] + s[:, None, None] * rng.standard_normal((len(r), *kpts_2d.shape))


def _vote(mask: np.ndarray, vectors: np.ndarray, kpts_3d: np.ndarray, K: np.ndarray, generator) -> tuple:
    """voting_pnp on one view: (R, t, valid, voted (n, 2) px)."""
    R, t, valid, voted = voting_pnp(torch.from_numpy(mask)[None], torch.from_numpy(vectors)[None], kpts_3d, K,
                                    return_keypoints=True, generator=generator)
    return R[0], t[0], bool(valid[0]), voted[0]


def limits(model, cfg, ckpt: dict, root: str | Path, split: str, max_images: int | None = None,
           progress: bool = False) -> dict:
    """The four rows (module docstring) of a model on a split; returns ``{row: summary}`` and the counts."""
    from sspe.evaluate import image_indices, predict

    device = torch.device("cpu")
    obj_id = int(ckpt["obj_id"])
    ds = BopDataset(root, split, obj_id=obj_id)
    if len(ds) == 0:
        raise ValueError(f"{Path(root) / split}: no instance of object {obj_id}")
    kpts_3d = ckpt["kpts_3d"].double().numpy()  # (n, 3) mm
    points, symmetric = ds.model_points(obj_id), ds.is_symmetric(obj_id)
    diameter = ds.diameter(obj_id, source="models_info")
    add_fn = metrics.add_s if symmetric else metrics.add
    seed = int(cfg.train.seed)
    rows = {r: {"add": [], "rot": [], "kpt_px": [], "kpt_pct": [], "angle": [], "iou": []} for r in ROWS}
    tol_add = [[] for _ in TOLERANCE_PX]  # per level: ADD of each image
    tol_err = [[] for _ in TOLERANCE_PX]  # per level: median keypoint error of each image
    indices = image_indices(len(ds), max_images)
    head_gen, vote_gen = torch.Generator(), torch.Generator()
    for count, i in enumerate(tqdm(indices, disable=not progress, desc=f"limits {ckpt['object']} {split}",
                                   unit="img")):
        s = ds[i]
        per_image = seed * 1_000_003 + count
        for window in ("pred", "gt"):
            head_gen.manual_seed(per_image)
            vote_gen.manual_seed(per_image)
            pred = predict(model, cfg, s["image"], s["K"], kpts_3d, device, head_gen, vote_gen,
                           oracle_mask=s["mask"], keep_field=True, window=window)
            field = pred.get("field")
            row = "pipeline" if window == "pred" else "oracle_window"
            if field is None:  # no view or an empty predicted mask: a failure of this row
                for key, value in (("add", math.inf), ("rot", math.inf), ("kpt_px", math.inf),
                                   ("kpt_pct", math.inf), ("angle", math.inf), ("iou", 0.0)):
                    rows[row][key].append(value)
                continue
            K_view, side = field["K"], float(min(field["image"].shape[:2]))
            kpts_view = project_points(kpts_3d, K_view, s["R"], s["t"])  # (n, 2) view px
            errors = angular_errors_deg(field["vectors"], field["mask_gt"], kpts_view)
            errors = errors[~np.isnan(errors)]  # a zero direction is left out
            angle = float(np.median(errors)) if errors.size else math.inf  # no true pixel in the view: a miss
            iou = mask_iou(field["mask_pred"], field["mask_gt"])
            R, t, valid = pred["methods"]["voting"]
            voted = field.get("kpts_2d_voted", np.full((len(kpts_3d), 2), np.nan))
            cases = [(row, R, t, valid, voted, angle, iou)]
            if window == "gt":
                mask_gt = np.asarray(field["mask_gt"], bool)
                vote_gen.manual_seed(per_image)
                cases.append(("oracle_window_mask", *_vote(mask_gt, field["vectors"], kpts_3d, K_view, vote_gen),
                              angle, 1.0))
                true = vector_field_targets(mask_gt, kpts_view.astype(np.float64)).astype(np.float32)
                noisy = keypoint_noise(kpts_view, TOLERANCE_PX, np.random.default_rng(per_image))
                for level, kpts in enumerate(noisy):
                    try:
                        Rn, tn = solve_pnp(kpts_3d, kpts, K_view)
                        tol_add[level].append(add_fn(points, Rn, tn, s["R"], s["t"]))
                    except PnPFailure:
                        tol_add[level].append(math.inf)
                    tol_err[level].append(float(np.median(np.linalg.norm(kpts - kpts_view, axis=1))))
                vote_gen.manual_seed(per_image)
                cases.append(("true_vectors", *_vote(mask_gt, true, kpts_3d, K_view, vote_gen), 0.0, 1.0))
            for name, R, t, valid, voted, angle, iou in cases:
                dist = np.linalg.norm(np.asarray(voted) - kpts_view, axis=1)
                err = float(np.median(np.where(np.isfinite(dist), dist, np.inf)))
                rows[name]["add"].append(add_fn(points, R, t, s["R"], s["t"]) if valid else math.inf)
                rows[name]["rot"].append(metrics.rotation_error_deg(R, s["R"]) if valid else math.inf)
                rows[name]["kpt_px"].append(err)
                rows[name]["kpt_pct"].append(100.0 * err / side)
                rows[name]["angle"].append(angle)
                rows[name]["iou"].append(iou)

    def median(values):
        v = float(np.median(values)) if values else math.nan
        return v if math.isfinite(v) else None

    out = {}
    for name, r in rows.items():
        correct = metrics.is_correct_add(np.asarray(r["add"]), diameter, metrics.ADD_THRESHOLD)
        out[name] = {"add_recall": 100.0 * float(np.mean(correct)), "rot_err_deg": median(r["rot"]),
                     "kpt_err_px": median(r["kpt_px"]), "kpt_err_pct_of_view": median(r["kpt_pct"]),
                     "angle_deg": None if name == "true_vectors" else median(r["angle"]),
                     "mask_iou": None if name in ("oracle_window_mask", "true_vectors") else float(np.mean(r["iou"]))}
    tolerance = [{"median_px": r, "kpt_err_px": median(e),
                  "add_recall": 100.0 * float(np.mean(metrics.is_correct_add(np.asarray(a), diameter,
                                                                             metrics.ADD_THRESHOLD)))}
                 for r, a, e in zip(TOLERANCE_PX, tol_add, tol_err) if a]
    return {"rows": out, "keypoint_tolerance": tolerance, "n_images": len(indices), "n_instances_in_split": len(ds),
            "metric": "ADD-S" if symmetric else "ADD", "diameter_mm": float(diameter)}


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="python -m sspe.experiments.e2e_limits", description=__doc__.splitlines()[0])
    p.add_argument("--model", required=True, help="a shipped model (book/models/*.pt) or a checkpoint (last.pt)")
    p.add_argument("--data", required=True, help="BOP dataset root holding the model's object")
    p.add_argument("--split", default="test_lm")
    p.add_argument("--out", required=True, help="JSON file to write")
    p.add_argument("--max-images", type=cli.int_in(1), default=None, help="evenly spaced instances (default all)")
    p.add_argument("--threads", type=cli.threads, default=None, help="torch CPU threads")
    p.add_argument("--set", action="append", default=[], metavar="KEY=VALUE",
                   help=f"change a test-time setting ({', '.join(SETTINGS)}), e.g. train.input_size=[96,96]")
    return p


def main(argv: list[str] | None = None) -> int:
    return cli.main(build_parser(), _main, argv)


def _main(args, argv: list[str]) -> int:
    from sspe.config import parse_overrides

    cli.set_threads(args.threads)
    settings = parse_overrides(args.set, SETTINGS)
    with claim_output(args.out, {"--model": args.model, "--data": args.data}):  # not an input; one writer
        return _limits_command(args, argv, settings)


def _limits_command(args, argv: list[str], settings: dict) -> int:
    from sspe.config import apply_overrides
    from sspe.evaluate import load_model

    model, cfg, ckpt = load_model(args.model, torch.device("cpu"))
    cfg = apply_overrides(cfg, settings) if settings else cfg
    if cfg.train.crop != "object":
        raise ValueError(f"{args.model}: its input policy is train.crop={cfg.train.crop!r}; the window rows "
                         "need 'object'")
    result = limits(model, cfg, ckpt, args.data, args.split, args.max_images, progress=True)
    payload = {"kind": "e2e-limits", "model": str(args.model), "object": str(ckpt["object"]),
               "obj_id": int(ckpt["obj_id"]), "variant": cfg.variant, "step": int(ckpt["step"]), "data": str(args.data),
               "split": args.split, "input_size": list(cfg.train.input_size),
               "crop_margin": float(cfg.train.crop_margin),
               "settings": {k: list(v) if isinstance(v, tuple) else v for k, v in settings.items()}, **result,
               "provenance": provenance(["python", "-m", "sspe.experiments.e2e_limits", *argv])}
    write_or_rescue([args.out], lambda staged: atomic_write_json(staged[0], payload, indent=1),
                    "the finished measurement")  # a full disk keeps it
    print(f"{'row':20s} {'ADD %':>6s} {'rot deg':>8s} {'kpt px':>7s} {'kpt %':>6s} {'angle':>6s} {'IoU':>5s}")
    for name, r in result["rows"].items():
        fmt = lambda v, f: "-" if v is None else format(v, f)  # noqa: E731
        print(f"{name:20s} {r['add_recall']:6.1f} {fmt(r['rot_err_deg'], '8.1f')} {fmt(r['kpt_err_px'], '7.2f')} "
              f"{fmt(r['kpt_err_pct_of_view'], '6.1f')} {fmt(r['angle_deg'], '6.1f')} {fmt(r['mask_iou'], '5.2f')}")
    print("true keypoints with independent noise: " + ", ".join(
        f"{t['median_px']:g} px -> {t['add_recall']:.0f} %" for t in result["keypoint_tolerance"]))
    print(f"wrote {args.out}")
    return 0


if __name__ == "__main__":
    sys.exit(main())

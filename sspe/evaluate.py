"""Evaluation of a trained model (paper Section 3.2): ``python -m sspe.evaluate``.

    python -m sspe.evaluate --checkpoint runs/.../last.pt --data data/synth/cpu --split test_lmo \\
        --out results/cpu/SSPE-ours_holepuncher_test_lmo.json [--diameter-source models_info|bop|pvnet] \\
        [--max-images N] [--device auto|cpu|cuda] [--bop-csv OUT.csv [--bop-method NAME]] [--no-vsd]

Every instance of the checkpoint's object in ``SPLIT`` is scored twice on identical correspondences: by
the learned pose head (the variant's own method, keyed by its name) and by the two-stage PVNet baseline,
RANSAC voting + PnP (:func:`sspe.voting.voting_pnp`) on the same network's vectors and predicted mask
(key ``"voting"``, :data:`sspe.results.VOTING`; the only method of a PVNet checkpoint).

Input at test time (the training policy of :mod:`sspe.data.pipeline`, from test-time information
only; the ground-truth mask and pose never enter a prediction):

* ``train.crop = "full"``: one pass on the letterboxed whole image (the image itself at 480 x 640).
* ``train.crop = "object"``: a first pass on the whole image, letterboxed to ``train.first_pass_size``
  (default ``train.input_size``), gives a predicted mask; its window (:func:`sspe.data.windows.mask_window`,
  stray specks and, with ``train.first_pass_near``, components away from the largest dropped) is mapped
  back to the original image, cut out and resized, and a second pass of the same network gives the mask
  and vectors used by both methods. With ``train.first_pass_candidates`` k > 1, up to k windows (one per
  large component, :func:`sspe.data.windows.candidate_windows`) each get a second pass and the one whose
  predicted mask is the most confident (mean foreground probability) is kept. Its cost is in the network time.

The pose head samples its pixels from the predicted mask (``model.sample_test = "pred"``; ``"gt"`` is an
oracle setting and recorded as such). An image whose predicted mask is empty (in either pass) is a counted
failure of every method: ``valid`` False, errors infinite (None in the file).

Metrics (:mod:`sspe.metrics`): ADD at 0.1 d for asymmetric objects, ADD-S for symmetric ones (as the
dataset's ``is_symmetric`` says), the diameter from ``--diameter-source`` (``pvnet``: the paper's protocol
on real data; ``models_info``, the default: the dataset's own, right for the synthetic benchmark), the 2D
projection error at 5 px, rotation (deg) and translation (mm) errors, per-image times of the network (all
passes), the head and voting + PnP; and the BOP challenge's MSSD and MSPD (the symmetries of
``models_info.json``), VSD (``vsd``, an error per tau of ``VSD_TAUS`` x diameter; the model's depth at
both poses by :func:`sspe.data.depth.render_depth`, 10-30 ms each at 640 x 480, against the depth images;
none without them or with ``--no-vsd``: ``evaluation.vsd``), their average recalls AR_MSSD, AR_MSPD,
AR_VSD and ``ar_bop``, the mean of the three (:mod:`sspe.metrics.bop`). Each record keeps the estimate
(``R_est`` row-major, ``t_est_mm``) and its ``score``; ``--bop-csv`` writes one method's estimates
(``--bop-method``, default the variant's own) as the BOP challenge's results file (:mod:`sspe.results.bop`).
Images are taken in dataset order; ``--max-images N`` keeps N evenly spaced ones. The file follows
:mod:`sspe.results`' schema.

The checkpoint must fit the dataset: its keypoints (``kpts_3d``) must be the dataset's keypoints of the
object (within :data:`KEYPOINT_TOLERANCE_MM`) and, where the checkpoint records it, the model file's sha256
the dataset's; otherwise the object of the dataset is not the one the network learned (another mesh,
another scale) and the evaluation is refused, unless ``--allow-other-model`` (recorded in the file:
``evaluation.model_check``).

Exit codes: 0 written, 2 bad input (one line naming the file or argument, :mod:`sspe.cli`; also an ``--out``
or ``--bop-csv`` that cannot be written, found before the evaluation, one that another process is writing,
or one that is an input or lies in a training run or dataset folder: :func:`sspe.rundir.claim_output`).
The two files go in place together; on a full disk the finished evaluation goes to a rescue folder that
the error names (:func:`sspe.atomic.write_or_rescue`).
"""

from __future__ import annotations

import argparse
import contextlib
import json
import math
import sys
import time
from pathlib import Path

import numpy as np
import torch
from tqdm.auto import tqdm

from sspe import cli, metrics
from sspe.checkpoint import load_checkpoint
from sspe.config import Config
from sspe.data import linemod
from sspe.data.bop import BopDataset
from sspe.data.depth import render_depth, split_has_depth
from sspe.data.windows import candidate_windows, letterbox, mask_window, object_window
from sspe.nn import build_model
from sspe.provenance import provenance
from sspe.results import SCHEMA, VOTING, Evaluation, from_json, write_bop_csv, write_results
from sspe.atomic import write_or_rescue
from sspe.rundir import check_not_an_input, claim_output
from sspe.distributed import resolve_device
from sspe.voting import voting_pnp

__all__ = ["main", "build_parser", "load_model", "predict", "evaluate", "dataset_of", "model_check",
           "image_indices"]

#: Largest difference in mm between the checkpoint's keypoints and the dataset's that still counts
#: as the same object (they are written as float64; this absorbs a JSON round trip).
KEYPOINT_TOLERANCE_MM = 1e-6

#: Where the second pass's window comes from (:func:`predict`): the first pass ("pred", the
#: pipeline) or the ground-truth mask ("gt", an oracle diagnostic, recorded as such).
WINDOWS = ("pred", "gt")


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="python -m sspe.evaluate", description=__doc__.splitlines()[0])
    p.add_argument("--checkpoint", required=True, help="a checkpoint written by sspe.train (OUT/last.pt)")
    p.add_argument("--data", required=True, help="BOP dataset root")
    p.add_argument("--split", required=True, help="split to evaluate, e.g. test_lm, test_lmo, test")
    p.add_argument("--out", required=True, help="results JSON file to write")
    p.add_argument("--diameter-source", choices=linemod.DIAMETER_SOURCES, default="models_info")
    p.add_argument("--max-images", type=cli.int_in(1), default=None, help="evaluate N evenly spaced instances")
    p.add_argument("--device", choices=("auto", "cpu", "cuda"), default="auto")
    p.add_argument("--threads", type=cli.threads, default=None, help="torch CPU threads (default: torch's choice)")
    p.add_argument("--dataset-name", default=None, help="label in the results (default: from the root)")
    p.add_argument("--seed", type=cli.seed, default=None, help="seed of pixel draws and RANSAC (default: the run's)")
    p.add_argument("--window", choices=WINDOWS, default="pred",
                   help="second-pass window (crop 'object'): from the first pass (pred, the pipeline) or, "
                        "as an oracle diagnostic, from the ground-truth mask (gt)")
    p.add_argument("--bop-csv", default=None, help="also write the BOP challenge's results file (CSV) of one method")
    p.add_argument("--bop-method", default=None, help="the method of --bop-csv (default: the variant's own)")
    p.add_argument("--no-vsd", action="store_true", help="skip VSD (no depth rendering; AR_VSD not reported)")
    p.add_argument("--allow-other-model", action="store_true",
                   help="evaluate although the dataset's object model differs from the checkpoint's (recorded)")
    return p


def load_model(path: str | Path, device: torch.device) -> tuple[torch.nn.Module, Config, dict]:
    """The network of a checkpoint, in eval mode on ``device``; returns (model, config, checkpoint)."""
    ckpt = load_checkpoint(path)
    try:
        cfg = Config.from_dict(ckpt["config"])
        model = build_model(cfg)
        model.load_state_dict(ckpt["model"])
    except (ValueError, RuntimeError, KeyError) as err:
        raise ValueError(f"{path}: the checkpoint's config and weights do not make a model ({err})") from None
    return model.to(device).eval(), cfg, ckpt


def model_check(ckpt: dict, ds: BopDataset, obj_id: int, allow: bool = False) -> dict:
    """Compare the checkpoint's keypoints and model hash with the dataset's object.

    Returns:
        ``{"keypoints_max_diff_mm": float, "model_sha256_matches": bool or None (not in the checkpoint),
        "matches": bool, "allowed": allow}``.

    Raises:
        ValueError: they differ and not ``allow``; the message names both and the difference.
    """
    kpts_ckpt = ckpt["kpts_3d"].double().numpy()  # (n, 3) mm
    kpts_data = ds.keypoints(obj_id, len(kpts_ckpt))  # (n, 3) mm
    diff = float(np.abs(kpts_ckpt - kpts_data).max())
    saved = ckpt.get("model_sha256")
    same_model = None if saved is None else saved == ds.model_sha256(obj_id)
    problems = []
    if diff > KEYPOINT_TOLERANCE_MM:
        problems.append(f"its keypoints differ from the dataset's by up to {diff:.4g} mm")
    if same_model is False:
        problems.append(f"its model sha256 {saved[:12]}... is not that of "
                        f"{ds.root / 'models' / f'obj_{obj_id:06d}.ply'}")
    if problems and not allow:
        raise ValueError(f"the checkpoint was trained on another model of object {obj_id} than {ds.root} holds: "
                         + "; ".join(problems) + ". Evaluate on the dataset it was trained on, or pass "
                         "--allow-other-model (recorded in the results)")
    return {"keypoints_max_diff_mm": diff, "model_sha256_matches": same_model, "matches": not problems,
            "allowed": bool(allow)}


def dataset_of(root: Path, given: str | None = None) -> str:
    """The results' dataset label: ``given``, else ``synthetic-<preset>`` for a synthetic benchmark
    (from its ``.complete``), else the folder's name."""
    if given:
        return given
    marker = root / ".complete"
    if marker.is_file():
        try:
            preset = json.loads(marker.read_text(encoding="utf-8")).get("preset")
        except (json.JSONDecodeError, AttributeError):
            preset = None
        name = preset.get("name") if isinstance(preset, dict) else preset
        return f"synthetic-{name or root.name}"
    return root.name


def image_indices(n: int, max_images: int | None = None) -> list[int]:
    """The instances ``--max-images`` keeps: all ``n``, or ``max_images`` evenly spaced ones (dataset order)."""
    if max_images is not None and max_images < 1:
        raise ValueError(f"expected --max-images a positive number, got {max_images}")
    if max_images is None or max_images >= n:
        return list(range(n))
    return sorted(set(np.linspace(0, n - 1, max_images).round().astype(int).tolist()))


def _sync(device: torch.device) -> None:
    if device.type == "cuda":
        torch.cuda.synchronize(device)


def _confidence(seg: torch.Tensor) -> float:
    """Mean foreground probability over the predicted mask of a (1, 2, H, W) segmentation (0: empty)."""
    p = seg[0].float().softmax(dim=0)[1]
    mask = p > 0.5
    return float(p[mask].mean()) if bool(mask.any()) else 0.0


def _network_input(view: dict, device: torch.device) -> torch.Tensor:
    image = torch.from_numpy(np.ascontiguousarray(view["image"])).to(device)
    return image.permute(2, 0, 1)[None].float().div_(255.0)  # (1, 3, H, W)


@torch.inference_mode()
def predict(model, cfg: Config, image: np.ndarray, K: np.ndarray, kpts_3d: np.ndarray, device: torch.device,
            head_generator: torch.Generator | None = None, vote_generator: torch.Generator | None = None,
            oracle_mask: np.ndarray | None = None, keep_field: bool = False, window: str = "pred") -> dict:
    """Poses of one image by the head and by voting + PnP, from test-time information only.

    Args:
        model: an :class:`~sspe.nn.SSPEModel` in eval mode.
        cfg: its config (input policy ``train.crop``, ``train.input_size``, ``train.crop_margin``).
        image: (H, W, 3) uint8 RGB; K: (3, 3) its camera matrix.
        kpts_3d: (n, 3) mm, the keypoints the network was trained on (for PnP).
        oracle_mask: (H, W) bool ground-truth mask, used only with ``model.sample_test = "gt"`` and
            ``window="gt"`` (otherwise only carried into ``field["mask_gt"]``).
        window: with ``train.crop = "object"``, where the second pass's window comes from: ``"pred"``
            (the pipeline: the first pass's predicted mask) or ``"gt"`` (an oracle diagnostic:
            :func:`~sspe.data.windows.mask_window` of ``oracle_mask``, which it then requires; no first pass is run).
        keep_field: also return ``field``: the network's input view and output, ``image`` (h, w, 3) uint8,
            ``K`` (3, 3) of the view, ``mask_pred`` (h, w) bool, ``vectors`` (n, 2, h, w) float32 and
            ``mask_gt`` (h, w) bool (``oracle_mask`` in the view; all False without it); with a non-empty
            predicted mask also ``kpts_2d_voted`` (n, 2) float64, the keypoints RANSAC voting found in the
            view's pixels (NaN where none was voted).

    Returns:
        dict with ``methods``: ``{"head": (R, t, valid), "voting": (R, t, valid)}`` (``head`` only with a
        pose head; R (3, 3), t (3,) mm float64 in the original camera frame, NaN when not valid) and
        ``times``: seconds of ``prep``, ``network``, ``head``, ``voting``; ``score``: the mean foreground
        probability of the kept pass's predicted mask (0 when it is empty; the confidence of every method's
        estimate, as the BOP results file records it); with a pose head and a non-empty mask also
        ``features``, the head's (n, h, D) local features (float32 numpy) of this prediction (Figure 2 of
        the paper; :mod:`sspe.experiments.study_b`).
    """
    if window not in WINDOWS:
        raise ValueError(f"expected window one of {WINDOWS}, got {window!r}")
    if window == "gt" and oracle_mask is None:
        raise ValueError("window='gt' (the oracle window) needs oracle_mask, the ground-truth mask")
    times = {"prep": 0.0, "network": 0.0, "head": 0.0, "voting": 0.0}
    h, w = image.shape[:2]
    # the crop functions need a pose and a mask; these placeholders carry no ground truth
    blank = {"image": image, "mask": np.zeros((h, w), bool) if oracle_mask is None else oracle_mask,
             "K": K, "R": np.eye(3), "t": np.array([0.0, 0.0, 1.0])}
    size, crop = cfg.train.input_size, cfg.train.crop
    nan_pose = (np.full((3, 3), np.nan), np.full(3, np.nan), False)
    failed = {"voting": nan_pose} | ({"head": nan_pose} if model.head is not None else {})
    tic = time.perf_counter()
    if crop == "object" and window == "gt":
        found = mask_window(np.asarray(oracle_mask, bool), cfg.train.crop_margin)
        if found is None:
            return {"methods": failed, "times": times, "score": 0.0}
        view = object_window(blank, size, found[0], found[1])
    else:
        view = letterbox(blank, size if crop == "full" else (cfg.train.first_pass_size or size))
    if crop == "object" and window == "pred":
        times["prep"] += time.perf_counter() - tic
        tic = time.perf_counter()
        seg = model.pvnet(_network_input(view, device))["seg"]
        first = (seg[0].argmax(dim=0) == 1).cpu().numpy()  # (h', w') predicted mask of the whole view
        k = cfg.train.first_pass_candidates
        windows = (candidate_windows(first, cfg.train.crop_margin, cfg.train.first_pass_near, k) if k > 1
                   else [w for w in [mask_window(first, cfg.train.crop_margin, near=cfg.train.first_pass_near)]
                         if w is not None])
        _sync(device)
        times["network"] += time.perf_counter() - tic
        if not windows:
            return {"methods": failed, "times": times, "score": 0.0}
        tic = time.perf_counter()
        A = view["K"] @ np.linalg.inv(K)  # view pixel = A @ source pixel (a scale and a shift)
        views = [object_window(blank, size, ((c[0] - A[0, 2]) / A[0, 0], (c[1] - A[1, 2]) / A[1, 1]), side / A[0, 0])
                 for c, side in windows]
        view = views[0]
    x = _network_input(view, device)
    times["prep"] += time.perf_counter() - tic
    tic = time.perf_counter()
    out = model.pvnet(x)
    score = None  # the kept pass's confidence
    if crop == "object" and window == "pred" and len(views) > 1:  # the candidate the network is surest of
        best = _confidence(out["seg"])
        for other in views[1:]:
            o = model.pvnet(_network_input(other, device))
            if (c := _confidence(o["seg"])) > best:
                best, view, out = c, other, o
        score = best
    Kv = torch.as_tensor(view["K"], dtype=torch.float32, device=device)[None]  # (1, 3, 3)
    mask = out["seg"].argmax(dim=1) == 1  # (1, H, W) predicted mask
    empty = not bool(mask.any())
    _sync(device)
    times["network"] += time.perf_counter() - tic
    field = None
    if keep_field:
        field = {"image": view["image"], "K": view["K"], "mask_pred": mask[0].cpu().numpy(),
                 "vectors": out["vectors"][0].float().cpu().numpy(), "mask_gt": np.asarray(view["mask"], bool)}
    if empty:
        return {"methods": failed, "times": times, "score": 0.0} | ({"field": field} if keep_field else {})
    methods = {}
    if model.head is not None:
        tic = time.perf_counter()
        sample_mask = mask if model.config.sample_test == "pred" else torch.from_numpy(view["mask"]).to(device)[None]
        head = model.head.forward_dense(out["vectors"], sample_mask, Kv, head_generator)
        valid = bool(head["valid"][0])
        R, t = head["R"][0].double().cpu().numpy(), head["translation"][0].double().cpu().numpy()
        methods["head"] = (R, t, valid) if valid else nan_pose
        features = head["features"][0].float().cpu().numpy()
        _sync(device)
        times["head"] = time.perf_counter() - tic
    tic = time.perf_counter()
    R, t, valid, voted = voting_pnp(mask, out["vectors"].float(), kpts_3d, view["K"], return_keypoints=True,
                                    generator=vote_generator)
    methods["voting"] = (R[0], t[0], bool(valid[0])) if valid[0] else nan_pose
    if keep_field:
        field["kpts_2d_voted"] = voted[0]  # (n, 2) view pixels
    times["voting"] = time.perf_counter() - tic
    result = {"methods": methods, "times": times, "score": _confidence(out["seg"]) if score is None else score}
    return result | ({"features": features} if model.head is not None else {}) | ({"field": field} if keep_field else {})


def _finite(x: float) -> float | None:
    return float(x) if math.isfinite(x) else None


def _summary(records: list[dict], obj_id: int, diameter: float, symmetric: bool, source: str, time_key: str,
             width: int, with_vsd: bool = False) -> dict:
    """:func:`sspe.metrics.method_summary`, the BOP average recalls and the mean time per image and its parts."""
    parts = ("time_prep_s", "time_network_s", time_key)
    return {**metrics.method_summary(records, obj_id, diameter, symmetric, source),
            **{k: v for k, v in metrics.bop_summary(records, diameter, width, with_vsd).items() if v is not None},
            "time_per_image_s": float(np.mean([sum(r[p] for p in parts) for r in records])) if records else None,
            "time_breakdown_s": {p[5:-2]: float(np.mean([r[p] for r in records])) if records else None for p in parts}}


def evaluate(checkpoint: str | Path, data: str | Path, split: str, diameter_source: str = "models_info",
             max_images: int | None = None, device: str = "auto", dataset_name: str | None = None,
             seed: int | None = None, command: list[str] | None = None, progress: bool = False,
             position: int = 0, allow_other_model: bool = False, window: str = "pred", vsd: bool = True) -> Evaluation:
    """Evaluate a checkpoint on a split; returns the typed result (:class:`sspe.results.Evaluation`; its
    file layout is in the module docstring). ``progress`` shows a tqdm bar over the images (on terminal
    line ``position``); ``allow_other_model`` evaluates although :func:`model_check` finds another object
    model; ``window="gt"`` cuts the second pass's window around the ground-truth mask (an oracle diagnostic
    of the first pass, recorded in ``evaluation.window``); ``vsd=False`` skips VSD and its rendering."""
    if window not in WINDOWS:
        raise ValueError(f"expected --window one of {WINDOWS}, got {window!r}")
    start = time.time()
    dev = resolve_device(device)
    model, cfg, ckpt = load_model(checkpoint, dev)
    obj_id = int(ckpt["obj_id"])
    image_indices(1, max_images)  # checks it before reading the data
    with_vsd = bool(vsd) and split_has_depth(data, split)  # VSD needs the test images' depth
    ds = BopDataset(data, split, obj_id=obj_id, load_depth=with_vsd)
    checked = model_check(ckpt, ds, obj_id, allow_other_model)
    kpts_3d = ckpt["kpts_3d"].double().numpy()  # (n, 3) mm, what the network learned to point at
    points, mesh = ds.model_points(obj_id), (ds.model_mesh(obj_id).vertices, ds.model_mesh(obj_id).faces)  # mm
    symmetric, diameter = ds.is_symmetric(obj_id), ds.diameter(obj_id, source=diameter_source)
    taus = [f * diameter for f in metrics.VSD_TAUS]  # mm, VSD's misalignment tolerances
    syms = metrics.symmetry_transformations(ds.models_info(obj_id))  # (S, 3, 3), (S, 3): BOP's symmetry set
    width = 640
    seed = int(cfg.train.seed if seed is None else seed)
    indices = image_indices(len(ds), max_images)
    names = {"head": cfg.variant, "voting": VOTING}
    records = {k: [] for k in (["head"] if model.head is not None else []) + ["voting"]}
    head_gen, vote_gen = torch.Generator(device=dev), torch.Generator()
    bar = tqdm(indices, disable=not progress, desc=f"{cfg.variant} {ckpt['object']} {split}", unit="img",
               position=position, leave=False, dynamic_ncols=True)
    for count, i in enumerate(bar):
        s = ds[i]
        head_gen.manual_seed(seed * 1_000_003 + count)
        vote_gen.manual_seed(seed * 1_000_003 + count)
        oracle = s["mask"] if model.config.sample_test == "gt" or window == "gt" else None
        pred = predict(model, cfg, s["image"], s["K"], kpts_3d, dev, head_gen, vote_gen, oracle, window=window)
        width = s["image"].shape[1]
        d_gt = render_depth(*mesh, s["K"], s["R"], s["t"], s["image"].shape[:2]) if with_vsd else None  # mm
        for key, (R, t, valid) in pred["methods"].items():
            record = metrics.pose_record(points, s["K"], R, t, s["R"], s["t"], symmetric, valid=bool(valid))
            if record["valid"]:
                bop = metrics.bop_errors(points, s["K"], R, t, s["R"], s["t"], syms)  # None (not finite): left out
                if with_vsd:  # (T,) errors at the taus
                    depth_est = render_depth(*mesh, s["K"], R, t, s["image"].shape[:2])
                    bop["vsd"] = metrics.vsd(s["depth"], depth_est, d_gt, taus, K=s["K"]).tolist()
                record.update({k: v for k, v in bop.items() if v is not None},
                              R_est=np.asarray(R).reshape(9).tolist(), t_est_mm=np.asarray(t).reshape(3).tolist())
            records[key].append({
                "scene_id": s["scene_id"], "im_id": s["im_id"], "gt_id": s["gt_id"],
                "visib_fract": _finite(s["visib_fract"]), **record, "score": float(pred["score"]),
                "time_prep_s": pred["times"]["prep"], "time_network_s": pred["times"]["network"],
                f"time_{key}_s": pred["times"][key],
            })
    methods = {}
    for key, recs in records.items():
        summary = _summary(recs, obj_id, diameter, symmetric, diameter_source, f"time_{key}_s", width, with_vsd)
        methods[names[key]] = {"summary": summary, "per_image": recs}
    prov = {**provenance(command), "wall_time_s": round(time.time() - start, 3)}
    return from_json({
        "schema": SCHEMA, "kind": "evaluation", "variant": cfg.variant, "object": str(ckpt["object"]),
        "obj_id": obj_id, "dataset": dataset_of(Path(data), dataset_name), "split": split, "seed": cfg.train.seed,
        "config": cfg.to_dict(), "methods": methods, "provenance": prov,
        "evaluation": {"checkpoint": str(checkpoint), "step": int(ckpt["step"]), "finished": bool(ckpt.get("finished")),
                       "input_policy": cfg.train.crop, "input_size": list(cfg.train.input_size),
                       "sample_test": model.config.sample_test, "window": window,
                       "symmetric": symmetric, "device": str(dev), "vsd": with_vsd,
                       "max_images": max_images, "n_instances_in_split": len(ds), "seed": seed,
                       "model_check": checked},
    }, f"evaluation of {checkpoint}")


def main(argv: list[str] | None = None) -> int:
    return cli.main(build_parser(), _main, argv)


def _main(args, argv: list[str]) -> int:
    cli.set_threads(args.threads)
    inputs, outputs = {"--checkpoint": args.checkpoint, "--data": args.data}, [Path(args.out)]
    if args.bop_csv is not None:
        check_not_an_input(args.bop_csv, {**inputs, "--out": args.out}, "--bop-csv")
        if not Path(args.bop_csv).resolve().parent.is_dir():
            raise FileNotFoundError(f"--bop-csv {args.bop_csv}: folder {Path(args.bop_csv).parent} does not exist")
        outputs.append(Path(args.bop_csv))
    if args.bop_method is not None:  # a misspelt method fails now, not after the evaluation
        known = (Config.from_dict(load_checkpoint(args.checkpoint)["config"]).variant, VOTING)
        if args.bop_method not in known:
            raise ValueError(f"--bop-method {args.bop_method!r}: expected one of {list(known)}")
    with contextlib.ExitStack() as owned:  # an unwritable or busy output fails now, not after the evaluation
        for path, option in zip(outputs, ("--out", "--bop-csv")):
            owned.enter_context(claim_output(path, inputs, option))
        result = evaluate(args.checkpoint, args.data, args.split, args.diameter_source, args.max_images,
                          args.device, args.dataset_name, args.seed, ["python", "-m", "sspe.evaluate", *argv],
                          allow_other_model=args.allow_other_model, window=args.window, vsd=not args.no_vsd)
        def write(staged):  # the results file and its BOP file go in place together; a full disk keeps them
            write_results(staged[0], result)
            if args.bop_csv is not None:
                write_bop_csv(staged[1], result, args.bop_method)
        write_or_rescue(outputs, write, "the finished evaluation")
    ev = result.evaluation
    if not ev["model_check"]["matches"]:
        print("sspe.evaluate: note: evaluated with another object model than the checkpoint's "
              "(--allow-other-model)", file=sys.stderr)
    if not ev["finished"]:
        print(f"sspe.evaluate: note: the checkpoint is from step {ev['step']} of an unfinished run", file=sys.stderr)
    for name, method in result.methods.items():
        s = method.summary
        proj = "-" if s.proj2d_recall is None else f"{s.proj2d_recall:.1f}"
        ar = "  ".join(f"{k} {'-' if v is None else f'{v:.1f}'} %" for k, v in
                       (("AR_MSSD", s.ar_mssd), ("AR_MSPD", s.ar_mspd), ("AR_VSD", s.ar_vsd)))
        print(f"{result.object} {result.split} {name:10s} {s.metric}@0.1d {s.add_recall:5.1f} %  "
              f"2D@5px {proj} %  {ar}  invalid {s.n_invalid}/{s.n_images}  {1e3 * s.time_per_image_s:.1f} ms/image")
    print(f"wrote {args.out}" + (f" and {args.bop_csv}" if args.bop_csv is not None else ""))
    return 0


if __name__ == "__main__":
    sys.exit(main())

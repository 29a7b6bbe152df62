"""Learning curves of end-to-end training: the network through the full test pipeline, every few steps.

Every ``train.eval_every`` optimiser steps, at step 0 and at the last step, :mod:`sspe.train`
measures the network on a fixed subset of ``train.eval_split`` (``train.eval_images`` evenly spaced
instances of the object, :func:`sspe.evaluate.image_indices`) with :func:`sspe.evaluate.predict`:
a first pass on the letterboxed whole image gives the window (``train.crop = "object"``), a second
pass the mask and vectors, from test-time information only - the pipeline of ``sspe.evaluate``.
:meth:`CurveProbe.measure` returns, per point:

* ``angle_deg``: the median over images of the median angle between the predicted vectors and the
  true directions on the *true* mask's pixels of the second-pass view, all keypoints together
  (:func:`sspe.simulate.angular_errors_deg`; a pixel where a direction is zero is left out);
  ``angle_deg_per_keypoint``: per keypoint.
* ``mask_iou``: the mean over images of the IoU of the predicted and the true mask in that view.
* ``kpt_err_px``: the median over images of the median over keypoints of the distance between
  the RANSAC-voted keypoints and the projected true ones, in the view's pixels;
  ``kpt_err_px_per_keypoint``: per keypoint (the centre keypoint first).
* ``add_recall``: % of images whose RANSAC voting + PnP pose has ADD(-S) below 0.1 d
  (:mod:`sspe.metrics`; ADD-S for symmetric objects, ``metric`` says which; the diameter from the
  dataset's ``models_info``), and ``head_add_recall``, the pose head's (variants with a head);
  ``rot_err_deg`` and ``head_rot_err_deg``: median rotation errors.
* ``oracle_window`` (``train.crop = "object"``): :data:`ORACLE_KEYS` measured again with the
  window cut around the ground-truth mask instead of the first pass's (``predict(window="gt")``),
  an oracle diagnostic: the difference is what the first pass costs.

An image whose first pass finds no object has no view (``n_no_view``): its angle and keypoint
errors count as infinite, its IoU as 0 and its poses as failures, so a network that loses the
object cannot look good on the images it keeps; a median that is infinite is ``null`` in the
file. The probe draws the head's pixels and RANSAC's hypotheses from generators seeded per image
(as ``sspe.evaluate``), and restores every global random state, so that measuring a curve does
not change the weights a run ends with.

The curve of a run is ``OUT/curve.jsonl``, one JSON record per point, appended (and flushed) as
it is measured, with the step, the images seen, the training time so far (wall and CPU seconds
of the training process, evaluation excluded) and the probe's seconds; :func:`read_curve` reads it.
"""

from __future__ import annotations

import json
import math
import os
import time
from pathlib import Path

import numpy as np
import torch

from sspe import checkpoint as ckpt_io
from sspe import metrics
from sspe.data.bop import BopDataset
from sspe.evaluate import image_indices, predict
from sspe.geometry import project_points
from sspe.simulate import angular_errors_deg

__all__ = ["CURVE_FILE", "ORACLE_KEYS", "predict_samples", "CurveProbe", "append_point", "read_curve", "mask_iou"]

#: The learning-curve file of a run folder.
CURVE_FILE = "curve.jsonl"

#: The metrics a point also records with the window cut around the ground-truth mask
#: (``oracle_window``, ``train.crop = "object"`` only): what the first pass costs.
ORACLE_KEYS = ("angle_deg", "mask_iou", "kpt_err_px", "add_recall", "head_add_recall")


def mask_iou(pred: np.ndarray, true: np.ndarray) -> float:
    """|pred & true| / |pred | true| of two (H, W) bool masks (1.0 when both are empty)."""
    pred, true = np.asarray(pred, bool), np.asarray(true, bool)
    if pred.shape != true.shape or pred.ndim != 2:
        raise ValueError(f"expected two (H, W) masks of one shape, got {pred.shape} and {true.shape}")
    union = int((pred | true).sum())
    return 1.0 if union == 0 else int((pred & true).sum()) / union


def _median(values) -> float:
    values = np.asarray(values, dtype=np.float64)
    return float(np.median(values)) if values.size else math.nan


def _median_or_inf(values: np.ndarray) -> float:
    """The median of the values that are not NaN; inf when there is none (an empty true mask)."""
    values = values[~np.isnan(values)]
    return float(np.median(values)) if values.size else math.inf


def _finite(x: float) -> float | None:
    return float(x) if math.isfinite(x) else None


def predict_samples(model, cfg, samples, kpts_3d: np.ndarray, device: torch.device, seed: int,
                    window: str = "pred"):
    """:func:`sspe.evaluate.predict` on each dataset sample, with the field kept, one at a time.

    The head's pixels and RANSAC's hypotheses come from generators seeded per image as in
    ``sspe.evaluate`` (``seed * 1_000_003 + index``), so a sample gives the same prediction here, in
    a curve point and in the chapters. ``model`` must be in eval mode.

    Yields:
        ``predict(..., oracle_mask=sample["mask"], keep_field=True)``'s dict per sample.
    """
    head_gen, vote_gen = torch.Generator(device=device), torch.Generator()
    for count, s in enumerate(samples):
        head_gen.manual_seed(seed * 1_000_003 + count)
        vote_gen.manual_seed(seed * 1_000_003 + count)
        yield predict(model, cfg, s["image"], s["K"], kpts_3d, device, head_gen, vote_gen, oracle_mask=s["mask"],
                      keep_field=True, window=window)


class CurveProbe:
    """The fixed subset of a split that a run's learning curve is measured on.

    Args:
        root: BOP dataset root. split: e.g. ``"test_lm"``. obj_id: the object (BOP id).
        kpts_3d: (n, 3) mm, the keypoints the network learns to point at.
        n_images: instances kept (evenly spaced, as ``sspe.evaluate --max-images``); None: all.
        seed: seed of the per-image generators (the run's ``train.seed``).

    The images are read once, here.

    Raises:
        ValueError: the split is missing or holds no instance of the object.
    """

    def __init__(self, root, split: str, obj_id: int, kpts_3d: np.ndarray, n_images: int | None, seed: int) -> None:
        ds = BopDataset(root, split, obj_id=obj_id)
        if len(ds) == 0:
            raise ValueError(f"{Path(root) / split}: no instance of object {obj_id} to measure a learning curve on "
                             "(train.eval_split)")
        self.split, self.obj_id, self.seed = split, int(obj_id), int(seed)
        self.kpts_3d = np.asarray(kpts_3d, dtype=np.float64)  # (n, 3) mm
        self.indices = image_indices(len(ds), n_images)
        self.samples = [ds[i] for i in self.indices]
        self.ids = [[int(s["scene_id"]), int(s["im_id"]), int(s["gt_id"])] for s in self.samples]
        self.points = ds.model_points(obj_id)  # (N, 3) mm
        self.symmetric = ds.is_symmetric(obj_id)
        self.diameter = ds.diameter(obj_id, source="models_info")

    def _add_error(self, R, t, valid: bool, s: dict) -> float:
        if not valid:
            return math.inf
        return (metrics.add_s if self.symmetric else metrics.add)(self.points, R, t, s["R"], s["t"])

    def measure(self, model, cfg, device: torch.device) -> dict:
        """The curve's metrics of ``model`` (an :class:`~sspe.nn.SSPEModel`) now (module docstring)."""
        was_training = model.training
        state = ckpt_io.rng_state()
        start = time.perf_counter()
        model.eval()
        try:
            out = {"split": self.split, "n_images": len(self.samples), **self._metrics(model, cfg, device, "pred")}
            if cfg.train.crop == "object":
                oracle = self._metrics(model, cfg, device, "gt")
                out["oracle_window"] = {k: oracle[k] for k in ORACLE_KEYS if k in oracle}
        finally:
            model.train(was_training)
            ckpt_io.set_rng_state(state)
        out["eval_s"] = round(time.perf_counter() - start, 3)
        return out

    def _metrics(self, model, cfg, device: torch.device, window: str) -> dict:
        from sspe.metrics import ADD_THRESHOLD

        n = len(self.kpts_3d)
        angles, angles_kp, ious, kpt_errs, kpt_errs_kp = [], [], [], [], []
        add, rot = {"voting": [], "head": []}, {"voting": [], "head": []}
        no_view = 0
        for s, pred in zip(self.samples, predict_samples(model, cfg, self.samples, self.kpts_3d, device,
                                                         self.seed, window)):
            field = pred.get("field")
            if field is None:  # no object in the first pass: no view
                no_view += 1
                angles.append(math.inf)
                angles_kp.append(np.full(n, math.inf))
                ious.append(0.0)
                kpt_errs.append(math.inf)
                kpt_errs_kp.append(np.full(n, math.inf))
            else:
                kpts_view = project_points(self.kpts_3d, field["K"], s["R"], s["t"])  # (n, 2) view px
                errors = angular_errors_deg(field["vectors"], field["mask_gt"], kpts_view)  # (n, P)
                angles.append(_median_or_inf(errors))  # NaN: a zero direction, left out
                angles_kp.append(np.array([_median_or_inf(e) for e in errors]))
                ious.append(mask_iou(field["mask_pred"], field["mask_gt"]))
                voted = field.get("kpts_2d_voted", np.full((n, 2), np.nan))
                dist = np.linalg.norm(voted - kpts_view, axis=1)  # (n,)
                dist = np.where(np.isfinite(dist), dist, np.inf)
                kpt_errs.append(_median(dist))
                kpt_errs_kp.append(dist)
            for key, (R, t, valid) in pred["methods"].items():
                add[key].append(self._add_error(R, t, valid, s))
                rot[key].append(metrics.rotation_error_deg(R, s["R"]) if valid else math.inf)
        out = {
            "n_no_view": no_view,
            "metric": "ADD-S" if self.symmetric else "ADD",
            "angle_deg": _finite(_median(angles)),
            "angle_deg_per_keypoint": [_finite(v) for v in np.median(np.stack(angles_kp), axis=0)],
            "mask_iou": float(np.mean(ious)),
            "kpt_err_px": _finite(_median(kpt_errs)),
            "kpt_err_px_per_keypoint": [_finite(v) for v in np.median(np.stack(kpt_errs_kp), axis=0)],
        }
        for key, prefix in (("voting", ""), ("head", "head_")):
            if add[key]:
                correct = metrics.is_correct_add(np.asarray(add[key]), self.diameter, ADD_THRESHOLD)
                out[f"{prefix}add_recall"] = 100.0 * float(np.mean(correct))
                out[f"{prefix}rot_err_deg"] = _finite(_median(rot[key]))
        return out


def append_point(path: str | os.PathLike, record: dict) -> None:
    """Append one JSON record to a curve file as one write, flushed to disk."""
    line = json.dumps(record, allow_nan=False) + "\n"
    with open(path, "a", encoding="utf-8") as f:
        f.write(line)
        f.flush()
        os.fsync(f.fileno())


def read_curve(path: str | os.PathLike) -> list[dict]:
    """The points of a curve file (a run folder or its ``curve.jsonl``), in step order.

    A torn last line (a run killed while writing it) is left out.

    Raises:
        ValueError: the file is missing, or another line is not a JSON record with a ``step``,
            naming the file and line.
    """
    path = Path(path)
    if path.is_dir():
        path = path / CURVE_FILE
    if not path.is_file():
        raise ValueError(f"{path}: no learning curve (train.eval_every = 0, or the run has not started)")
    lines = path.read_text(encoding="utf-8").splitlines()
    points = []
    for i, line in enumerate(lines):
        if not line.strip():
            continue
        try:
            record = json.loads(line)
            int(record["step"])
        except (json.JSONDecodeError, TypeError, KeyError, ValueError):
            if i == len(lines) - 1:
                break  # torn by a kill mid-write
            raise ValueError(f"{path}: line {i + 1} is not a JSON record with a 'step' ({line[:60]!r})") from None
        points.append(record)
    return sorted(points, key=lambda r: r["step"])

"""How a trained network's direction vectors err, beside the simulator's, and the simulator fitted to it.

    python -m sspe.experiments.field_stats --model book/models/holepuncher_SSPE-ours.pt \\
        --data data/synth/cpu --splits test_lm,test_lmo --out book/results/field_stats/holepuncher_SSPE-ours.json \\
        [--max-images N] [--threads T]

The studies feed the pose heads and voting fields simulated by :mod:`sspe.simulate`; this command
measures how far a real network's fields are from them. Every instance of the model's object in
each split (or ``--max-images`` evenly spaced ones) is run through the network in the window cut
around its true mask (the ``oracle_window`` row of :mod:`sspe.experiments.e2e_limits`), and the
network's vectors on the true visible mask are measured; so are the fields that each simulator
(``pvnet-like``, today's default, and ``fitted``, the one this command fits) draws on the same mask
and keypoints in the same view.

Per image (``records``):

* ``angle_median_deg``, ``angle_p90_deg``: the angular error of the vectors (all keypoints pooled);
  ``over30``, ``over90``: the share of vectors off by more than 30 and 90 deg.
* ``correlation``: the correlation of the signed error of two inlier vectors (|error| < 45 deg) of one
  keypoint that are :data:`LAGS` of the mask box's longer side apart (horizontally and vertically
  pooled): how coherent the errors of nearby pixels are (the simulator's spatially correlated term).
* ``fit``: the simulator's three parameters that best explain the image's errors
  (:func:`fit_image`: an EM fit of its generative model: a bilinear offset field per keypoint on
  the simulator's own node grid, Gaussian noise, uniform outliers), in the simulator's units.
* the network's mask against the true visible one: ``mask_iou``, ``false_positive`` (share of the
  predicted pixels outside the true mask: background, or the occluder in front of the object) and
  ``false_negative`` (share of the true pixels missed). The simulator has no mask errors: it draws
  on the true mask (1, 0, 0).

``summary`` holds the medians over images per split and per visible-fraction bin
(:data:`sspe.experiments.visibility.COARSE_EDGES`), for the network and each simulator, side by
side. ``fitted`` is a :class:`~sspe.simulate.SimulatorConfig` whose uniform ranges have the
quartiles of the network's per-image fits over every measured image (:func:`fit_config`; rounded
to 0.1 deg and 0.01). The file records the model, data and provenance.
Exit status 2 on bad input (one line naming it).
"""

from __future__ import annotations

import argparse
import math
import sys

import numpy as np
import torch
from tqdm.auto import tqdm

from sspe import cli
from sspe.data.bop import BopDataset
from sspe.geometry import project_points
from sspe.learning_curve import mask_iou
from sspe.atomic import write_or_rescue
from sspe.provenance import atomic_write_json, provenance
from sspe.rundir import claim_output
from sspe.simulate import SimulatorConfig, mask_box, offset_basis, signed_angular_errors_deg, simulate_field

__all__ = ["LAGS", "INLIER_DEG", "SOURCES", "fit_image", "error_statistics", "mask_statistics", "fit_config",
           "measure", "summarise", "table", "main"]

#: Pixel distances of the correlation, as fractions of the mask box's longer side.
LAGS = (1 / 16, 1 / 8, 1 / 4, 1 / 2)
#: Vectors within this error count as inliers in the correlation.
INLIER_DEG = 45.0
#: The fields a file compares: the network's and the two simulators' on the same masks.
SOURCES = ("network", "pvnet-like", "fitted")
_STATS = ("angle_median_deg", "angle_p90_deg", "over30", "over90")
_FIT = ("noise_deg", "outlier_fraction", "correlated_deg")


def _wrap(a: np.ndarray) -> np.ndarray:
    return (a + math.pi) % (2 * math.pi) - math.pi


def fit_image(signed_deg: np.ndarray, xs: np.ndarray, ys: np.ndarray, box: tuple, cells: int = 3,
              iterations: int = 30) -> dict:
    """The simulator's parameters that best explain one image's signed errors (EM on its model).

    Model (:mod:`sspe.simulate`): the error of vector (i, p) is, with probability 1 - rho, the
    keypoint's bilinear offset c_i(p) (nodes on the mask box, :func:`~sspe.simulate.offset_basis`)
    plus N(0, sigma_n^2), and with probability rho uniform on the circle. EM alternates the inlier
    responsibilities with a weighted least-squares fit of each keypoint's node grid, sigma_n and rho.
    sigma_c then follows from the inliers' error scale (1.4826 times their median |error|, the
    standard deviation of a normal), which the model puts at sigma_c^2 times the mean of |B_p|^2 (the
    interpolation weights' squares) plus sigma_n^2: an estimate that nodes the mask hardly reaches
    cannot inflate and that a heavy tail of large errors does not dominate, so that the simulator
    reproduces the typical error size (the tails are in ``over30`` and ``over90``, side by side).
    On simulated fields (tests) it recovers sigma_n and rho to a few per cent and sigma_c to about
    10 % (or 10 % of sigma_n where it is smaller); with many outliers and broad noise (rho 0.4,
    sigma_n 15 deg) the outliers inside the inliers' peak read as a sigma_c of a few degrees.

    Args:
        signed_deg: (n, P) signed errors in degrees (NaN: not measured), at pixels ``xs``, ``ys`` (P,).
        box: the mask's box (x0, y0, x1, y1); cells: the simulator's ``correlated_cells``.

    Returns:
        ``{"noise_deg", "outlier_fraction", "correlated_deg"}``.
    """
    a = np.radians(np.asarray(signed_deg, np.float64))
    if a.ndim != 2 or a.shape[1] != len(xs) or len(xs) != len(ys):
        raise ValueError(f"expected signed_deg (n, P) at P pixels, got {a.shape} and {len(xs)}, {len(ys)} pixels")
    valid = np.isfinite(a)
    if not valid.any():
        raise ValueError("expected at least one measured error, got none")
    a = np.where(valid, a, 0.0)
    B = offset_basis(box, xs, ys, cells)  # (P, G)
    c = np.zeros_like(a)
    sigma = max(1.4826 * float(np.median(np.abs(a[valid]))), math.radians(0.5))
    rho = 0.1
    grid = np.zeros((a.shape[0], B.shape[1]))
    for _ in range(iterations):
        r = _wrap(a - c)
        inlier = (1 - rho) * np.exp(-0.5 * (r / sigma) ** 2) / (sigma * math.sqrt(2 * math.pi))
        w = np.where(valid, inlier / (inlier + rho / (2 * math.pi) + 1e-300), 0.0)  # (n, P)
        for k in range(a.shape[0]):  # per keypoint: min_g sum_p w (a - B g)^2 (+ a tiny ridge)
            BtW = B.T * w[k]
            grid[k] = np.linalg.solve(BtW @ B + 1e-6 * np.eye(B.shape[1]), BtW @ a[k])
        c = grid @ B.T
        r = _wrap(a - c)
        total = float(w.sum())
        sigma = max(math.sqrt(float((w * r * r).sum()) / max(total, 1e-12)), math.radians(0.05))
        rho = float(np.clip(1.0 - total / valid.sum(), 1e-4, 1 - 1e-4))
    # sigma_c by a robust moment: an inlier's error is c_i(p) + eps with c_i(p) = B_p . g, g ~ N(0, sigma_c^2 I),
    # so its scale^2 is sigma_c^2 E[|B_p|^2] + sigma_n^2; the scale read as 1.4826 x the median |error| of the inliers
    inliers = valid & (w > 0.5)
    if inliers.any():
        scale = 1.4826 * float(np.median(np.abs(_wrap(a[inliers]))))
        factor = float(np.broadcast_to((B ** 2).sum(1), a.shape)[inliers].mean())
        correlated = min(math.degrees(math.sqrt(max(scale ** 2 - sigma ** 2, 0.0) / factor)), 180.0)
    else:
        correlated = 0.0
    return {"noise_deg": math.degrees(sigma), "outlier_fraction": rho, "correlated_deg": correlated}


def error_statistics(vectors: np.ndarray, mask: np.ndarray, kpts_2d: np.ndarray, cells: int = 3) -> dict | None:
    """The per-image statistics of one field on a mask (module docstring); None for a mask without pixels."""
    box = mask_box(np.asarray(mask, bool))
    if box is None:
        return None
    signed = signed_angular_errors_deg(vectors, mask, kpts_2d)  # (n, P)
    angle = np.abs(signed[np.isfinite(signed)])
    if not angle.size:
        return None
    ys, xs = np.nonzero(mask)
    out = {"angle_median_deg": float(np.median(angle)), "angle_p90_deg": float(np.percentile(angle, 90)),
           "over30": float(np.mean(angle > 30)), "over90": float(np.mean(angle > 90)),
           "correlation": _correlation(signed, np.asarray(mask, bool), box),
           "fit": fit_image(signed, xs, ys, box, cells)}
    return out


def _correlation(signed: np.ndarray, mask: np.ndarray, box: tuple) -> list:
    """Per lag of :data:`LAGS`: the correlation of inlier errors that far apart (None below 50 pairs)."""
    x0, y0, x1, y1 = box
    dense = np.full((len(signed), *mask.shape), np.nan)
    ys, xs = np.nonzero(mask)
    dense[:, ys, xs] = np.where(np.abs(signed) < INLIER_DEG, signed, np.nan)
    dense = dense[:, y0:y1, x0:x1]
    side = max(x1 - x0, y1 - y0)
    out = []
    for lag in LAGS:
        L = max(1, int(round(lag * side)))
        pairs = [(dense[:, :, :-L], dense[:, :, L:]), (dense[:, :-L, :], dense[:, L:, :])]
        u = np.concatenate([p[0].ravel() for p in pairs if p[0].size])
        v = np.concatenate([p[1].ravel() for p in pairs if p[1].size])
        both = np.isfinite(u) & np.isfinite(v)
        if both.sum() < 50 or np.std(u[both]) == 0 or np.std(v[both]) == 0:
            out.append(None)
            continue
        out.append(float(np.corrcoef(u[both], v[both])[0, 1]))
    return out


def mask_statistics(pred: np.ndarray, true: np.ndarray) -> dict:
    """IoU, the share of predicted pixels outside the true mask and of true pixels missed."""
    pred, true = np.asarray(pred, bool), np.asarray(true, bool)
    return {"mask_iou": mask_iou(pred, true),
            "false_positive": float((pred & ~true).sum() / max(int(pred.sum()), 1)),
            "false_negative": float((true & ~pred).sum() / max(int(true.sum()), 1))}


def fit_config(fits: list[dict], cells: int = 3) -> SimulatorConfig:
    """The simulator whose uniform ranges have the per-image fits' quartiles (rounded).

    A uniform on [a, b] has its quartiles at a + (b - a) / 4 and a + 3 (b - a) / 4, so the range is
    [q1 - IQR / 2, q3 + IQR / 2] (clipped to the parameter's bounds): the simulated images' parameters
    have the median and the spread of the measured ones' (a range of percentiles 10-90 would put the
    simulator's median at their mid-point, far above the median of a skewed distribution).
    """
    if not fits:
        raise ValueError("expected at least one per-image fit, got none")
    ranges = {}
    for key, digits, high in zip(_FIT, (1, 2, 1), (180.0, 1.0, 180.0)):
        q1, q3 = np.percentile([f[key] for f in fits], (25, 75))
        iqr = q3 - q1
        lo, hi = (min(max(float(v), 0.0), high) for v in (q1 - iqr / 2, q3 + iqr / 2))
        ranges[key] = (round(lo, digits), round(hi, digits))
    return SimulatorConfig(noise_deg=ranges["noise_deg"], outlier_fraction=ranges["outlier_fraction"],
                           correlated_deg=ranges["correlated_deg"], correlated_cells=cells)


def measure(model, cfg, ckpt: dict, root, splits, max_images: int | None = None, progress: bool = False) -> dict:
    """The records, the fitted simulator and the summary (module docstring) of a model on the splits."""
    from sspe.evaluate import image_indices, predict

    device, obj_id, seed = torch.device("cpu"), int(ckpt["obj_id"]), int(cfg.train.seed)
    kpts_3d = ckpt["kpts_3d"].double().numpy()
    cells = SimulatorConfig().correlated_cells
    records, views = [], []
    head_gen, vote_gen = torch.Generator(), torch.Generator()
    for split in splits:
        ds = BopDataset(root, split, obj_id=obj_id)
        if len(ds) == 0:
            raise ValueError(f"{root}/{split}: no instance of object {obj_id}")
        for count, i in enumerate(tqdm(image_indices(len(ds), max_images), disable=not progress,
                                       desc=f"fields {ckpt['object']} {split}", unit="img")):
            s = ds[i]
            head_gen.manual_seed(seed * 1_000_003 + count)  # as e2e_limits' oracle_window row
            vote_gen.manual_seed(seed * 1_000_003 + count)
            pred = predict(model, cfg, s["image"], s["K"], kpts_3d, device, head_gen, vote_gen,
                           oracle_mask=s["mask"], keep_field=True, window="gt")
            field = pred.get("field")
            rec = {"split": split, "index": int(i), "visib_fract": float(s["visib_fract"]), "network": None}
            if field is not None:
                kpts_view = project_points(kpts_3d, field["K"], s["R"], s["t"])
                stats = error_statistics(field["vectors"], field["mask_gt"], kpts_view, cells)
                if stats is not None:
                    rec["network"] = {**stats, **mask_statistics(field["mask_pred"], field["mask_gt"])}
                    views.append((len(records), field["mask_gt"], kpts_view))
            records.append(rec)
    fits = [r["network"]["fit"] for r in records if r["network"] is not None]
    fitted = fit_config(fits, cells)
    simulators = {"pvnet-like": SimulatorConfig(), "fitted": fitted}
    for j, (index, mask, kpts) in enumerate(tqdm(views, disable=not progress, desc="simulated fields", unit="img")):
        for k, (name, sim) in enumerate(simulators.items()):
            field = simulate_field(mask, kpts, np.random.default_rng([seed, j, k]), sim)
            records[index][name] = error_statistics(field, mask, kpts, cells)
    return {"records": records, "fitted": fitted.to_dict(), "simulators": {k: v.to_dict() for k, v in simulators.items()},
            "summary": summarise(records, splits, SOURCES), "n_images": len(records),
            "n_measured": len(views)}


def summarise(records: list[dict], splits, sources) -> dict:
    """{split or "all": {bin label or "all": {source: medians of the statistics and fits, and n}}}."""
    from sspe.experiments.visibility import COARSE_EDGES, visibility_bin

    labels = [f"{a:g}-{b:g}" for a, b in zip(COARSE_EDGES[:-1], COARSE_EDGES[1:])]
    out = {}
    for split in (*splits, "all"):
        chosen = [r for r in records if split in ("all", r["split"])]
        out[split] = {}
        for b, label in [(None, "all"), *enumerate(labels)]:
            inside = [r for r in chosen if b is None or visibility_bin(r["visib_fract"], COARSE_EDGES) == b]
            out[split][label] = {source: _medians([r.get(source) for r in inside]) for source in sources}
    return out


def _medians(stats: list) -> dict:
    stats = [s for s in stats if s is not None]
    med = lambda values: float(np.median(values)) if values else None  # noqa: E731
    out = {"n": len(stats)}
    for key in (*_STATS, "mask_iou", "false_positive", "false_negative"):
        values = [s[key] for s in stats if key in s]
        if values:
            out[key] = med(values)
    out["correlation"] = [med([s["correlation"][j] for s in stats if s["correlation"][j] is not None])
                          for j in range(len(LAGS))]
    out["fit"] = {key: med([s["fit"][key] for s in stats]) for key in _FIT}
    return out


def table(payload: dict, split: str = "all", visible: str = "all"):
    """The file's side-by-side statistics of one split and visible-fraction bin, a row per source."""
    from sspe.results import Table

    try:
        cells = payload["summary"][split][visible]
    except KeyError:
        raise ValueError(f"expected a field-stats file with split {split!r} and bin {visible!r}; it has "
                         f"{ {k: list(v) for k, v in payload.get('summary', {}).items()} }") from None
    lag = LAGS.index(1 / 8)
    rows = []
    for source in SOURCES:
        m = cells[source]
        if not m["n"]:
            continue
        pct = lambda key: None if m.get(key) is None else round(100 * m[key], 1)  # noqa: E731
        rows.append([source, round(m["angle_median_deg"], 1), pct("over30"), round(m["fit"]["noise_deg"], 1),
                     round(100 * m["fit"]["outlier_fraction"], 1), round(m["fit"]["correlated_deg"], 1),
                     None if m["correlation"][lag] is None else round(m["correlation"][lag], 2),
                     None if "mask_iou" not in m else round(m["mask_iou"], 2), pct("false_positive")])
    images = cells["network"]["n"]
    return Table(f"Direction-vector errors of the {payload['variant']} network on {payload['object']} and of "
                 f"the simulators ({split}, visible {visible}, {images} images)",
                 ["field", "median error (deg)", "> 30 deg (%)", "fit: noise (deg)", "fit: outliers (%)",
                  "fit: correlated (deg)", "correlation at 1/8", "mask IoU", "false-positive pixels (%)"], rows,
                 ["Medians over images. Network: its vectors on the true visible mask in the window cut around "
                  "it; the simulators draw on the same masks and keypoints (their masks are exact). fit: the "
                  "simulator's parameters that explain an image's errors (sspe.experiments.field_stats.fit_image); "
                  "correlation at 1/8: of the errors of two inlier vectors an eighth of the object apart. The "
                  "file also holds the 90th percentile and the share over 90 deg."])


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="python -m sspe.experiments.field_stats", description=__doc__.splitlines()[0])
    p.add_argument("--model", required=True, help="a shipped model (book/models/*.pt) or a checkpoint (last.pt)")
    p.add_argument("--data", required=True, help="BOP dataset root holding the model's object")
    p.add_argument("--splits", default="test_lm,test_lmo", help="comma-separated splits (default test_lm,test_lmo)")
    p.add_argument("--out", required=True, help="JSON file to write")
    p.add_argument("--max-images", type=cli.int_in(1), default=None, help="evenly spaced instances per split")
    p.add_argument("--threads", type=cli.threads, default=None, help="torch CPU threads")
    return p


def main(argv: list[str] | None = None) -> int:
    return cli.main(build_parser(), _main, argv)


def _main(args, argv: list[str]) -> int:
    from sspe.evaluate import load_model

    splits = [s for s in args.splits.split(",") if s]
    if not splits or len(set(splits)) != len(splits):
        raise ValueError(f"--splits: expected distinct comma-separated split names, got {args.splits!r}")
    cli.set_threads(args.threads)
    with claim_output(args.out, {"--model": args.model, "--data": args.data}):
        model, cfg, ckpt = load_model(args.model, torch.device("cpu"))
        if cfg.train.crop != "object":
            raise ValueError(f"{args.model}: its input policy is train.crop={cfg.train.crop!r}; the oracle "
                             "window needs 'object'")
        result = measure(model, cfg, ckpt, args.data, splits, args.max_images, progress=True)
        payload = {"kind": "field-stats", "model": str(args.model), "object": str(ckpt["object"]),
                   "obj_id": int(ckpt["obj_id"]), "variant": cfg.variant, "step": int(ckpt["step"]),
                   "data": str(args.data), "splits": splits, "lags": list(LAGS), "inlier_deg": INLIER_DEG,
                   **result,
                   "provenance": provenance(["python", "-m", "sspe.experiments.field_stats", *argv])}
        write_or_rescue([args.out], lambda staged: atomic_write_json(staged[0], payload, indent=1),
                        "the finished measurement")  # a full disk keeps it
    print(f"{'split':9s} {'bin':8s} {'source':11s} {'n':>4s} {'median':>7s} {'>30':>5s} {'noise':>6s} {'out':>5s} "
          f"{'corr':>5s} {'IoU':>5s}")
    for split, bins in result["summary"].items():
        for label, sources in bins.items():
            for source, m in sources.items():
                if not m["n"]:
                    continue
                fit = m["fit"]
                print(f"{split:9s} {label:8s} {source:11s} {m['n']:4d} {m['angle_median_deg']:7.1f} "
                      f"{m['over30']:5.2f} {fit['noise_deg']:6.1f} {fit['outlier_fraction']:5.2f} "
                      f"{fit['correlated_deg']:5.1f} {m.get('mask_iou', 1.0):5.2f}")
    print(f"fitted simulator: {result['fitted']}")
    print(f"wrote {args.out}")
    return 0


if __name__ == "__main__":
    sys.exit(main())

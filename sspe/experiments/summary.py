"""Error-based summaries of the simulated-correspondence studies (beside the recall tables).

ADD(-S) recall at 0.1 d (:func:`sspe.results.table2`, :func:`sspe.results.claims`) is the paper's
measure, but it saturates: when every head of a small training budget misses the 10 % threshold, all
recalls are near 0 and every claim reads "inconclusive" although the variants' errors differ. These
tables use the median ADD(-S) error of each result, in percent of the object's diameter (an invalid
image counts as an infinite error, so a method failing on more than half the images has an infinite
median and is shown as such): lower is better, and the claims are tested as paired differences
"worse - better" on it, in the direction the paper claims.
"""

from __future__ import annotations

import math
import os
from collections import defaultdict

import numpy as np

from sspe.results import (CLAIMS, Estimate, Table, is_occluded, load_results_dir, preset_label, validate_results,
                          verdict)

__all__ = ["median_error_pct", "error_table", "error_claims", "GAP_ROWS", "gap_table"]


def median_error_pct(method: dict) -> float:
    """Median ADD(-S) error of one method's result in % of the diameter (inf for > 50 % invalid)."""
    diameter = method["summary"].get("diameter_mm")
    if not diameter:
        raise ValueError("expected summary.diameter_mm in the method's result")
    errors = [r["add_error_mm"] if r["valid"] else math.inf for r in method["per_image"]]
    if not errors:
        raise ValueError("expected at least one per-image record")
    return float(np.median(errors)) / diameter * 100.0


def _load(results) -> list[dict]:
    if isinstance(results, (str, os.PathLike)):
        return load_results_dir(results, kind="evaluation")
    return [validate_results(r) for r in results if r["kind"] == "evaluation"]


def _values(results: list[dict], part: str) -> dict:
    """{setting: {method: {object: {seed: median error %}}}}; a method is (variant, method) -> name.
    The option studies' rows (``experiment.option``) are left out, as by :mod:`sspe.results`."""
    out: dict = defaultdict(lambda: defaultdict(lambda: defaultdict(dict)))
    for r in results:
        if is_occluded(r["dataset"], r["split"]) != (part == "occluded") or "option" in r.get("experiment", {}):
            continue
        setting = (r["dataset"], r["split"], preset_label(r))
        for method, m in r["methods"].items():
            if method != r["variant"] and method != "PVNet":
                continue
            name = method if method == r["variant"] else "PVNet"
            if name == "PVNet" and r["variant"] != "SSPE-ours":
                continue  # the same voting result is in every variant's file: take it once
            out[setting][name][r["object"]][r["seed"]] = median_error_pct(m)
    return out


def _finite_estimate(values, digits=1) -> Estimate | None:
    values = list(values)
    if not values or not all(math.isfinite(v) for v in values):
        return None
    return Estimate.of(values, digits=digits)


def error_table(results, part: str = "occluded",
                methods: tuple = ("SSPE-m", "SSPE-r", "SSPE-rp", "SSPE-lc", "SSPE-ours", "PVNet")) -> Table:
    """Median ADD(-S) error (% of the diameter) per object and method, mean ± std over seeds.

    Args:
        results: result payloads or a folder of result files.
        part: ``"occluded"`` or ``"linemod"`` (as :func:`sspe.results.is_occluded` splits them).
        methods: columns, in order (``"PVNet"``: voting + PnP on the same fields).
    """
    if part not in ("occluded", "linemod"):
        raise ValueError(f"expected part 'occluded' or 'linemod', got {part!r}")
    values = _values(_load(results), part)
    columns, sources = ["object"], []
    for setting in sorted(values):
        for name in methods:
            if name in values[setting]:
                columns.append(f"{name} ({'/'.join(setting)})")
                sources.append(values[setting][name])
    objects = sorted({o for src in sources for o in src})
    rows = [[o] + [_finite_estimate(src[o].values()) if o in src else None for src in sources] for o in objects]
    average = ["average"]
    for src in sources:
        seeds = set.intersection(*(set(src[o]) for o in src)) if src else set()
        per_seed = [np.mean([src[o][s] for o in src]) for s in sorted(seeds)]
        average.append(_finite_estimate(per_seed))
    rows.append(average)
    notes = ["Median ADD(-S) error in % of the object's diameter (lower is better; < 10 is the 0.1 d "
             "threshold); mean ± std over seeds; '–' where a median is infinite (most images failed).",
             "Average: per seed, the mean over objects; then mean ± std over seeds."]
    return Table(f"Median ADD(-S) error, % of diameter ({part})", columns, rows, notes)


def error_claims(results) -> Table:
    """The paper's ablation claims (:data:`sspe.results.CLAIMS`) tested on the median ADD(-S) error.

    The effect is the mean paired difference (worse - better) of the median error in % of the
    diameter over objects x seeds of one setting, with a 95 % t-interval; positive is the paper's
    direction. Pairs with an infinite median are left out.
    """
    res = _load(results)
    rows = []
    for name, better, worse, part, _ in CLAIMS:
        found = False
        for setting, cols in sorted(_values(res, part).items()):
            if better not in cols or worse not in cols:
                continue
            a, b = cols[better], cols[worse]
            diffs = [b[o][s] - a[o][s] for o in sorted(set(a) & set(b)) for s in sorted(set(a[o]) & set(b[o]))
                     if math.isfinite(a[o][s]) and math.isfinite(b[o][s])]
            if diffs:
                found = True
                est = Estimate.of(diffs, digits=2)
                rows.append([name, f"{worse} − {better}", "/".join(setting), est, est.n, verdict(est)])
        if not found:
            rows.append([name, f"{worse} − {better}", part, None, 0, "no data"])
    notes = ["Effect: mean paired difference of the median ADD(-S) error (% of diameter), worse − better, "
             "over objects x seeds, ± sample std [95 % t-interval]; 'reproduced' needs the interval above 0."]
    return Table("Claims on the median ADD(-S) error", ["claim", "comparison", "setting", "effect (points)",
                                                         "pairs", "verdict"], rows, notes, show_ci=True)


#: The rows of :func:`gap_table`, in order: the variants, the two reference rows, voting on all pixels.
GAP_ROWS = ("SSPE-m", "SSPE-r", "SSPE-rp", "SSPE-lc", "SSPE-ours", "keypoint head",
            "voting on the head's vectors", "PVNet")


def gap_table(results, split: str = "test_lm", rows: tuple = GAP_ROWS) -> Table:
    """Where the heads lose against voting: each variant beside Study A's reference rows, one split.

    Columns: ADD(-S) 0.1d recall and median ADD(-S) error (% of the diameter), each the object
    average per seed, mean ± std [95 % t-interval] over seeds; the objects and seeds every row has.
    ``"keypoint head"`` is Phi_g given the true keypoints (+1 px noise), ``"voting on the head's
    vectors"`` RANSAC voting + PnP on the m vectors a head reads, ``"PVNet"`` voting on every pixel
    (:mod:`sspe.experiments.references`).

    Args:
        results: result payloads or a folder of result files (one setting: one dataset and scale).
        split: the test split.
        rows: which rows, in order.
    """
    per: dict = defaultdict(lambda: defaultdict(dict))  # row -> (object, seed) -> (recall, median)
    settings = set()
    for r in _load(results):
        if r["split"] != split:
            continue
        for method, m in r["methods"].items():
            name = method if (method == r["variant"] or r["variant"] == "reference") else None
            if name is None or name not in rows:
                continue
            settings.add((r["dataset"], preset_label(r)))
            per[name][(r["object"], r["seed"])] = (m["summary"]["add_recall"], median_error_pct(m))
    if len(settings) > 1:
        raise ValueError(f"expected the results of one setting, got {sorted(settings)}")
    present = [name for name in rows if name in per]
    common = set.intersection(*(set(per[n]) for n in present)) if present else set()
    objects = sorted({o for o, _ in common})
    seeds = sorted({s for o, s in common if all((o2, s) in common for o2 in objects)})
    table_rows = []
    for name in present:
        recall = [np.mean([per[name][(o, s)][0] for o in objects]) for s in seeds]
        median = [np.mean([per[name][(o, s)][1] for o in objects]) for s in seeds]
        table_rows.append([name, Estimate.of(recall) if seeds else None, _finite_estimate(median)])
    setting = "/".join(next(iter(settings))) if settings else "no data"
    notes = [f"{setting}, {split}: object average over {len(objects)} objects per seed, mean ± std over "
             f"{len(seeds)} seeds [95 % t-interval]; median error in % of the diameter (lower is better).",
             "keypoint head: Phi_g on the true 2D keypoints + 1 px noise (perfect keypoints); voting on the "
             "head's vectors: RANSAC + PnP on the m vectors per keypoint a head reads; PVNet: voting on "
             "every mask pixel."]
    return Table(f"Heads against the references ({split})", ["method", "ADD(-S) recall (%)",
                                                              "median error (% d)"], table_rows, notes,
                 show_ci=True)

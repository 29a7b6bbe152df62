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
from collections import defaultdict

import numpy as np

from sspe.config import HEADS, flat_config
from sspe.config.variants import ABLATION_VARIANTS
from sspe.scale.studies import SCALES

from sspe.results import (CLAIMS, EVIDENCE, VOTING, Estimate, Evaluation, Method, Table, as_results, combine_verdicts,
                          is_occluded, preset_label, seed_differences, tally, verdict)

__all__ = ["median_error_pct", "error_table", "error_claims", "GAP_ROWS", "gap_table", "object_average",
           "claim_readings", "bottom_line", "E2E_VOTING_TARGET", "head_of", "head_change_table"]


def median_error_pct(method: Method) -> float:
    """Median ADD(-S) error of one method's result in % of the diameter (inf for > 50 % invalid)."""
    diameter = method.summary.diameter_mm
    if not diameter:
        raise ValueError("expected summary.diameter_mm in the method's result")
    errors = [r.add_error_mm if r.valid else math.inf for r in method.per_image]
    if not errors:
        raise ValueError("expected at least one per-image record")
    return float(np.median(errors)) / diameter * 100.0


def _values(results: list[Evaluation], part: str) -> dict:
    """{setting: {method: {object: {seed: median error %}}}}; a method is (variant, method) -> name.
    The option studies' rows (``experiment.option``) are left out, as by :mod:`sspe.results`."""
    out: dict = defaultdict(lambda: defaultdict(lambda: defaultdict(dict)))
    for r in results:
        if is_occluded(r.dataset, r.split) != (part == "occluded") or "option" in r.experiment:
            continue
        setting = (r.dataset, r.split, preset_label(r))
        for method, m in r.methods.items():
            if method != r.variant and method != VOTING:
                continue
            name = method
            if name == VOTING and r.variant != "SSPE-ours":
                continue  # the same voting result is in every variant's file: take it once
            out[setting][name][r.object][r.seed] = median_error_pct(m)
    return out


def _finite_estimate(values, digits=1) -> Estimate | None:
    values = list(values)
    if not values or not all(math.isfinite(v) for v in values):
        return None
    return Estimate.of(values, digits=digits)


def error_table(results, part: str = "occluded",
                methods: tuple = ("SSPE-m", "SSPE-r", "SSPE-rp", "SSPE-lc", "SSPE-ours", VOTING)) -> Table:
    """Median ADD(-S) error (% of the diameter) per object and method, mean ± std over seeds.

    Args:
        results: typed results (:func:`sspe.results.load_results_dir`) or a folder of result files.
        part: ``"occluded"`` or ``"linemod"`` (as :func:`sspe.results.is_occluded` splits them).
        methods: columns, in order (``"voting"``: voting + PnP on the same fields).
    """
    if part not in ("occluded", "linemod"):
        raise ValueError(f"expected part 'occluded' or 'linemod', got {part!r}")
    values = _values(as_results(results, "evaluation"), part)
    settings = sorted(values)
    shared = len({s[:2] for s in settings}) == 1  # one dataset/split: the presets tell the settings apart
    columns, sources = ["object"], []
    for setting in settings:
        for name in methods:
            if name in values[setting]:
                tag = setting[2] if shared else "/".join(setting)
                columns.append(name if len(settings) == 1 else f"{name} ({tag})")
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
    where = "/".join(settings[0]) if len(settings) == 1 else "/".join(settings[0][:2]) if shared else None
    title = f"Median ADD(-S) error, % of diameter ({part}{'; ' + where if where else ''})"
    return Table(title, columns, rows, notes)


def error_claims(results) -> Table:
    """The paper's ablation claims (:data:`sspe.results.CLAIMS`) tested on the median ADD(-S) error.

    The effect is the paired difference (worse - better) of the median error in % of the diameter,
    at the level of seeds (:func:`sspe.results.seed_differences`), with a 95 % t-interval over the
    seeds; positive is the paper's direction. Pairs with an infinite median are left out.
    """
    res = as_results(results, "evaluation")
    rows = []
    column = {"PVNet": VOTING}  # the paper's two-stage PVNet is our voting + PnP on the same fields
    for claim in CLAIMS:
        name, better, worse = claim.name, claim.better, claim.worse
        found = False
        b, w = column.get(better, better), column.get(worse, worse)
        for setting, cols in sorted(_values(res, claim.part).items()):
            if b not in cols or w not in cols:
                continue
            diffs, n_objects = seed_differences(cols[b], cols[w], lambda a, b: b - a)
            if diffs:
                found = True
                est = Estimate.of(diffs, digits=2)
                rows.append([name, f"{worse} − {better}", "/".join(setting), est, f"{est.n} x {n_objects}",
                             verdict(est)])
        if not found:
            rows.append([name, f"{worse} − {better}", claim.part, None, "0", "no data"])
    notes = ["Effect: the paired difference of the median ADD(-S) error (% of diameter), worse − better, "
             "averaged over the objects of each seed, then mean over seeds ± sample std [95 % t-interval "
             "over the seeds]; pairs with an infinite median are left out; 'reproduced' needs the interval "
             "above 0."]
    return Table("Claims on the median ADD(-S) error", ["claim", "comparison", "setting", "effect (points)",
                                                         "seeds x objects", "verdict"], rows, notes, show_ci=True)


def claim_readings(recall_claims: Table, error_claims_table: Table) -> Table:
    """The ablation claims with both verdicts side by side and one reading per claim and setting
    (:func:`sspe.results.combine_verdicts`, the rule that combines any two measures of one claim).

    Args:
        recall_claims: :func:`sspe.results.claims` (verdict in the last column).
        error_claims_table: :func:`error_claims` of the same files.
    """
    said = recall_claims.columns.index("verdict")
    recall = {(r[0], r[2]): r[said] for r in recall_claims.rows}
    rows = []
    for r in error_claims_table.rows:  # the claims the median error can test, in the paper's order
        on_recall = recall.get((r[0], r[2]), "no data")
        rows.append([r[0], r[2], on_recall, r[-1], combine_verdicts(on_recall, r[-1])])
    return Table("The ablation claims: one reading from the recall and the median error",
                 ["claim", "setting", "recall", "median error", "reading"], rows,
                 ["The recall counts poses within 0.1 d; the median error moves with every pose, also those far "
                  "from the threshold, so it can show an effect the recall cannot. Where they disagree in "
                  "direction the claim is not settled."])


#: The rows of :func:`gap_table`, in order: the variants, the two reference rows, voting on all pixels.
GAP_ROWS = ("SSPE-m", "SSPE-r", "SSPE-rp", "SSPE-lc", "SSPE-ours", "keypoint head",
            "voting on the head's vectors", VOTING)


def gap_table(results, split: str = "test_lm", rows: tuple = GAP_ROWS) -> Table:
    """Where the heads lose against voting: each variant beside Study A's reference rows, one split.

    Columns: ADD(-S) 0.1d recall and median ADD(-S) error (% of the diameter), each the object
    average per seed, mean ± std [95 % t-interval] over seeds; the objects and seeds every row has.
    ``"keypoint head"`` is Phi_g given the true keypoints (+1 px noise), ``"voting on the head's
    vectors"`` RANSAC voting + PnP on the m vectors a head reads, ``"voting"`` voting on every pixel
    (:mod:`sspe.experiments.references`).

    Args:
        results: typed results or a folder of result files (one setting: one dataset and scale).
        split: the test split.
        rows: which rows, in order.
    """
    per: dict = defaultdict(lambda: defaultdict(dict))  # row -> (object, seed) -> (recall, median)
    settings = set()
    for r in as_results(results, "evaluation"):
        if r.split != split:
            continue
        for method, m in r.methods.items():
            name = method if (method == r.variant or r.variant == "reference") else None
            if name is None or name not in rows:
                continue
            settings.add((r.dataset, preset_label(r)))
            per[name][(r.object, r.seed)] = (m.summary.add_recall, median_error_pct(m))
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
             "head's vectors: RANSAC + PnP on the m vectors per keypoint a head reads; voting: voting on "
             "every mask pixel."]
    return Table(f"Heads against the references ({split})", ["method", "ADD(-S) recall (%)",
                                                              "median error (% d)"], table_rows, notes,
                 show_ci=True)


#: The ADD(-S) recall (%) of voting on the shipped end-to-end model's own fields that the ``cpu-e2e``
#: recipe aims at; below it the end-to-end question stays open.
E2E_VOTING_TARGET = 20.0
_ABLATION = ("pairs beat single vectors", "pairs beat SSPE-r's max-pooled single vectors", "the triplet term helps",
             "stronger masking helps")
_HEADLINE = "ours beats two-stage PVNet on the occluded set"


def object_average(results, split: str, method_of) -> dict[str, float]:
    """{method: object-averaged ADD(-S) recall (%), mean over the seeds} of the evaluation files on
    ``split``; ``method_of(r)`` lists the methods of a file to count (e.g. its variant and voting)."""
    per: dict = defaultdict(lambda: defaultdict(list))  # method -> object -> recalls over seeds
    for r in as_results(results, "evaluation"):
        if r.split != split or "option" in r.experiment:
            continue
        for m in method_of(r):
            if m in r.methods:
                per[m][r.object].append(r.methods[m].summary.add_recall)
    return {m: float(np.mean([np.mean(v) for v in objs.values()])) for m, objs in per.items()}


def head_of(r: Evaluation) -> str:
    """The name in :data:`sspe.config.HEADS` of the pose head that a result file's config records
    (``"other"`` for a head that is neither: an option study's row)."""
    flat = flat_config(r.config)
    for name, head in HEADS.items():
        if all(flat.get(k, v) == v for k, v in flat_config(head).items() if k != "model.vote_vectors"):
            return name
    return "other"


def head_change_table(before, after, split: str) -> Table:
    """What a change of the pose head does to Study A, cell by cell: for each variant, its
    object-averaged ADD(-S) recall (%) with the head of ``before`` and with that of ``after`` on the
    (object, seed) cells that both hold, their paired difference per seed (mean over those objects,
    95 % t-interval over seeds, :func:`sspe.results.seed_differences`), and voting on the same cells.

    Args:
        before, after: Study A's evaluation files with one head each (e.g. the committed grid and
            its regeneration after the heads' default changed).
        split: the test split.

    Raises:
        ValueError: a side holds no file of ``split`` or several heads, or the two share no cell.
    """
    sides = []
    for name, results in (("before", before), ("after", after)):
        res = [r for r in as_results(results, "evaluation") if r.split == split and "option" not in r.experiment]
        heads = {head_of(r) for r in res if r.variant in ABLATION_VARIANTS}
        if len(heads) != 1:
            raise ValueError(f"expected the {name} files to hold one pose head on {split}, got {sorted(heads) or 'none'}")
        per = defaultdict(lambda: defaultdict(dict))  # method -> object -> seed -> recall
        for r in res:
            if r.variant in ABLATION_VARIANTS:
                per[r.variant][r.object][r.seed] = r.methods[r.variant].summary.add_recall
                if VOTING in r.methods:
                    per[VOTING][r.object][r.seed] = r.methods[VOTING].summary.add_recall
        sides.append((heads.pop(), per))
    (head_a, a), (head_b, b) = sides
    rows = []
    for variant in [*ABLATION_VARIANTS, VOTING]:
        if variant not in a or variant not in b:
            continue
        cells = {(o, s) for o in set(a[variant]) & set(b[variant]) for s in set(a[variant][o]) & set(b[variant][o])}
        if not cells:
            continue
        objects = sorted({o for o, _ in cells})
        pa, pb = ({o: {s: side[variant][o][s] for s in side[variant][o] if (o, s) in cells} for o in objects}
                  for side in (a, b))
        mean_a = float(np.mean([np.mean(list(v.values())) for v in pa.values()]))
        mean_b = float(np.mean([np.mean(list(v.values())) for v in pb.values()]))
        diffs, _ = seed_differences(pb, pa)
        rows.append([variant, len(cells), ", ".join(objects), round(mean_a, 1), round(mean_b, 1),
                     Estimate.of(diffs) if diffs else None])
    if not rows:
        raise ValueError(f"expected the two sets of files to share an (object, seed) cell on {split}")
    return Table(f"Study A, {head_a} head -> {head_b} head ({split})",
                 ["variant", "cells", "objects", f"{head_a} head %", f"{head_b} head %", "difference"], rows,
                 ["ADD(-S) recall, object-averaged over the (object, seed) cells both sets hold (mean over "
                  "seeds per object); difference: after - before per seed (mean over objects), 95 % "
                  "t-interval over seeds; voting is the same on both sides (the same simulated fields)."],
                 show_ci=True)


def _heads_of(results) -> str:
    """The heads (:func:`head_of`) of the pose-head variants' files, joined: e.g. ``"pixels"``."""
    return " + ".join(sorted({head_of(r) for r in as_results(results, "evaluation")
                              if r.variant in ABLATION_VARIANTS})) or "no"


def _regenerated_row(study_a, regenerated) -> list:
    res = as_results(regenerated, "evaluation")
    cells = sorted({(r.object, r.seed) for r in res if r.variant in ABLATION_VARIANTS})
    grid = len(SCALES["cpu"].objects) * len(SCALES["cpu"].seeds)
    label = f"With the {_heads_of(res)} head? (Study A regenerated so far: {len(cells)} of {grid} cells)"
    same = [r for r in as_results(study_a, "evaluation") if (r.object, r.seed) in set(cells)]
    row, before = _heads_row(label, res), _heads_row("", same)
    if row is None:
        return [label, "not measured", "open"]
    if before is not None:
        row[1] += f" (the {_heads_of(same)} head on the same cells: {before[1]})"
    return row


def _heads_row(label: str, results) -> list | None:
    if not results:
        return None
    heads = {}
    for split in ("test_lm", "test_lmo"):
        heads[split] = object_average(results, split, lambda r: [r.variant, VOTING])
    best = {split: max((m for m in avg if m != VOTING and m in ABLATION_VARIANTS), key=avg.get, default=None)
            for split, avg in heads.items()}
    if None in best.values():
        return None
    cells = "; ".join(f"{split}: best head {best[split]} {heads[split][best[split]]:.1f} %, voting "
                      f"{heads[split][VOTING]:.1f} %" for split in heads)
    behind = [heads[s][VOTING] - heads[s][best[s]] for s in heads]
    status = ("learned; behind voting by " + " / ".join(f"{b:.1f}" for b in behind) + " points"
              if max(behind) > 0 else "learned; at or above voting")
    return [label, cells, status]


def _variants_row(records) -> list:
    """End-to-end networks of several variants trained with one recipe, from their export records
    (:mod:`sspe.export`): the heads and voting on all test_lm instances, through the pipeline."""
    label = "The variants end to end (one recipe, its networks' own fields; test_lm)"
    metrics = {r["variant"]: r["metrics"]["all_test_lm"] for r in records}
    if len(metrics) < 2:
        return [label, "one variant trained" if metrics else "not measured", "open"]
    heads = {v: m["head_add_recall"] for v, m in metrics.items()}
    voting = max(m["add_recall"] for m in metrics.values())
    cells = (", ".join(f"{v} {x:.1f} %" for v, x in sorted(heads.items()))
             + f"; voting on the same networks' fields at most {voting:.1f} %")
    short = [f"{r['variant']} at step {r['step']} of {r['training']['total_steps']}" for r in records
             if "step" in r and r.get("training", {}).get("total_steps", r["step"]) > r["step"]]
    if short:
        cells += " (" + ", ".join(short) + ")"
    objects = sorted({r["object"] for r in records})
    status = (("every head above voting" if min(heads.values()) > voting else "voting not below every head")
              + f"; ranking open (one network per variant, {', '.join(objects)})")
    return [label, cells, status]


def bottom_line(study_a, study_a_long=(), claims_table: Table | None = None, model_metrics: dict | None = None,
                variant_records=None, regenerated=None) -> Table:
    """What the result files say about the paper's method in this setting: five rows, one more with
    ``variant_records``, and one more counting the claims' verdicts per kind of evidence
    (:func:`sspe.results.tally`) when ``claims_table`` is a :func:`sspe.results.claims` table.

    Args:
        study_a: Study A's evaluation files at the ``cpu`` scale (heads on simulated fields).
        study_a_long: its long subset (``cpu-long``), may be empty.
        claims_table: :func:`sspe.results.claims` of the same files (the ablation and headline rows).
        model_metrics: the shipped end-to-end model's ``all_test_lm`` metrics (its record).
        variant_records: export records (:mod:`sspe.export`) of end-to-end networks of several variants
            trained with one recipe, e.g. the shipped model's and ``book/results/end_to_end/`` (None: no row).
        regenerated: Study A's files with another head than ``study_a``'s, on the cells computed so far
            (a regeneration after the heads' default changed): a row for them, beside ``study_a`` on the
            same cells (None: no row).
    """
    rows = []
    for label, res in ((f"Do the pose heads learn? (Study A, cpu, {_heads_of(study_a)} head: simulated fields)",
                        study_a),
                       (f"With a longer budget? (Study A's long subset: {SCALES['cpu-long'].label})", study_a_long)):
        row = _heads_row(label, res)
        rows.append(row or [label, "not measured", "open"])
    if regenerated is not None:
        rows.append(_regenerated_row(study_a, regenerated))
    verdicts, labelled = {}, {}
    if claims_table is not None:
        said = claims_table.columns.index("verdict")
        kind = claims_table.columns.index("evidence") if "evidence" in claims_table.columns else None
        for r in claims_table.rows:
            verdicts.setdefault(r[0], []).append(r[said])
            on = f" ({r[kind]})" if kind is not None and r[kind] in EVIDENCE else ""
            labelled.setdefault(r[0], []).append(r[said] + on)
    ablation = [f"{name}: {', '.join(labelled.get(name, ['no data']))}" for name in _ABLATION]
    n_rep = sum("reproduced" in verdicts.get(name, []) for name in _ABLATION)
    rows.append(["Table 2's ablation (test_lmo)", "; ".join(ablation), f"{n_rep} of {len(_ABLATION)} reproduced"])
    headline = verdicts.get(_HEADLINE, ["no data"])
    rows.append(["Table 1's headline: the learned head beats two-stage voting",
                 ", ".join(labelled.get(_HEADLINE, ["no data"])),
                 "reproduced" if set(headline) == {"reproduced"} else "not reproduced" if "not reproduced" in headline
                 else "open"])
    if claims_table is not None and "evidence" in claims_table.columns:
        counts = tally(claims_table)
        total = sum(c.total() for c in counts.values())
        rows.append(["The paper's claims, by the kind of evidence they rest on",
                     "; ".join(f"{k}: " + ", ".join(f"{n} {v}" for v, n in sorted(c.items()))
                               for k, c in counts.items()),
                     f"{sum(c['reproduced'] for c in counts.values())} of {total} rows reproduced"])
    if model_metrics:
        m = model_metrics
        rows.append(["End to end on a CPU (the shipped model, holepuncher)",
                     f"{m['n_images']} {m['split']} images: head {m['head_add_recall']:.1f} %, voting on its fields "
                     f"{m['add_recall']:.1f} %, mask IoU {m['mask_iou']:.2f}, vector angle {m['angle_deg']:.1f} deg",
                     "open: voting below " + f"{E2E_VOTING_TARGET:g} %" if m["add_recall"] < E2E_VOTING_TARGET
                     else "voting usable"])
    else:
        rows.append(["End to end on a CPU", "no shipped model", "open"])
    if variant_records is not None:
        rows.append(_variants_row(variant_records))
    return Table("The bottom line (computed from the result files)", ["question", "what the files say", "status"],
                 rows, notes=["ADD(-S) 0.1 d recall, object-averaged, mean over seeds; voting is RANSAC voting + "
                              "PnP on the same fields. On the synthetic benchmark, on a CPU: not LINEMOD."])

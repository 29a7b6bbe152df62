"""The paper's claims tested on the result files (Section 3.3): :func:`claims`, one row per claim and
setting, each naming what it rests on.

A row gives the comparison, the setting (dataset, split, preset), the **kind of evidence**
(:data:`EVIDENCE`: pose heads on *simulated fields*, whole models trained *end to end*, or their
*features*) and its **budget** (steps, batch, vectors per keypoint), the paper's effect beside ours
(a paired difference per seed, averaged over the objects, with a t-interval over the seeds), a
verdict (:func:`verdict`) and a **reading**: how many seeds went the paper's way, and, where the
verdict is inconclusive, the smallest effect those seeds could detect and how many seeds would
resolve the paper's effect at the measured seed-to-seed spread (:func:`detectable_effect`,
:func:`seeds_needed`). :func:`tally` counts the verdicts per kind of evidence.

Two measures of one claim combine by one rule, :func:`combine_verdicts`, fixed before any number is
read: the claim stands where both agree, *weakly* where one decides and the other is inconclusive,
and is *contradictory* where they point in opposite directions. The clustering claim ("much better
clustering", read off a t-SNE picture) is a claim about the feature space as a whole, so it needs
both the silhouette (whole groups) and the k-NN purity (neighbourhoods, what t-SNE keeps); the
book's recall and median-error readings (:func:`sspe.experiments.summary.claim_readings`) use the
same rule.
"""

from __future__ import annotations

import math
from collections import Counter, defaultdict
from collections.abc import Mapping

from scipy import optimize, stats

from sspe.results.paper import CLAIMS, PAPER
from sspe.results.schema import Result, as_results
from sspe.results.tables import Estimate, Table, _setting, _source, _values, preset_label

__all__ = ["EVIDENCE", "FLOOR_RECALL", "AT_THE_FLOOR", "POWER", "verdict", "combine_verdicts", "seed_differences",
           "evidence_kind", "budget", "detectable_effect", "seeds_needed", "claims", "tally"]

#: The kinds of evidence a claim row rests on.
EVIDENCE = ("simulated fields", "end to end", "features")
#: Recall (%) below which both sides of a comparison are "at the floor": their difference is noise
#: about nothing learned, so the claims table says so instead of giving a verdict.
FLOOR_RECALL = 5.0
AT_THE_FLOOR = f"both at the floor (< {FLOOR_RECALL:g} %)"
#: The probability with which an effect of the size :func:`detectable_effect` gives is found.
POWER = 0.8
_LEVEL = 0.95
_MAX_SEEDS = 10_000
_PARTS = {"occluded": "occluded", "linemod": "LINEMOD-like"}


def verdict(est: Estimate | None) -> str:
    """``reproduced`` if the interval excludes 0 on the positive side (the paper's direction), ``not
    reproduced`` if it excludes 0 on the negative side, ``inconclusive`` otherwise; ``no data``."""
    if est is None:
        return "no data"
    if est.ci_low is None:
        return "inconclusive"
    if est.ci_low > 0:
        return "reproduced"
    if est.ci_high < 0:
        return "not reproduced"
    return "inconclusive"


def combine_verdicts(first: str, second: str) -> str:
    """One verdict from two measures of one claim (module docstring): the same verdict where they
    agree; ``weakly <v>`` where one decides and the other is inconclusive; ``contradictory`` where
    they point in opposite directions; ``<v> (one metric)`` where the other has no verdict (no data,
    or both sides at the floor)."""
    pair = {first, second}
    if first == second:
        return first
    if pair == {"reproduced", "not reproduced"}:
        return "contradictory: the two metrics disagree"
    silent = {v for v in pair if v == "no data" or v.startswith("both at the floor")}  # no verdict from it
    if silent:
        other = pair - silent
        return f"{next(iter(other))} (one metric)" if other else "no data"
    decided = next(v for v in pair if v != "inconclusive")
    return f"weakly {decided}: one metric {decided}, the other inconclusive"


def _level(a: Mapping, b: Mapping) -> float:
    """Mean of ``a``'s values over the (object, seed) pairs it shares with ``b``."""
    values = [a[o][s] for o in sorted(set(a) & set(b)) for s in sorted(set(a[o]) & set(b[o]))]
    return sum(values) / len(values)


def seed_differences(a: Mapping, b: Mapping, diff=lambda x, y: x - y) -> tuple[list[float], int]:
    """Paired differences at the level of seeds: for each seed, the mean over the objects that both
    sides have at that seed of ``diff(a[o][s], b[o][s])`` (pairs where ``diff`` is not finite are left
    out); returns ([one value per seed], number of objects used).

    The objects are the benchmark's fixed set and the seed is what is drawn at random, so an interval
    over these values (one per seed) treats the seeds, not the objects x seeds, as the independent
    replicates.
    """
    per_seed, objects = [], set()
    for s in sorted({s for o in set(a) & set(b) for s in set(a[o]) & set(b[o])}):
        values = []
        for o in sorted(set(a) & set(b)):
            if s in a[o] and s in b[o] and math.isfinite(d := diff(a[o][s], b[o][s])):
                values.append(d)
                objects.add(o)
        if values:
            per_seed.append(sum(values) / len(values))
    return per_seed, len(objects)


def evidence_kind(r: Result) -> str:
    """What a result file is evidence of (:data:`EVIDENCE`): ``features`` for a feature-clustering
    study, ``simulated fields`` for an evaluation on simulated correspondences (a dataset label
    ending in ``-simulated``: the heads alone), ``end to end`` for any other evaluation."""
    if r.kind == "study":
        return "features"
    return "simulated fields" if r.dataset.endswith("-simulated") else "end to end"


def budget(r: Result) -> str:
    """The training budget behind a result, read from its file: the heads' steps, batch and vectors
    per keypoint (simulated fields), the network's steps, batch and input (end to end), or those of
    the SSPE-ours model whose features a clustering study scored."""
    if r.kind == "study":
        model = r.config.get("models", {}).get("SSPE-ours", {})
        train, m = model.get("train", {}), model.get("model", {}).get("m_vectors")
        who = "heads on simulated fields" if str(r.dataset).endswith("-simulated") else "end-to-end networks"
        return f"{who}: {_steps(train)} x batch {train.get('batch_size', '?')}, m = {m if m else '?'}"
    if evidence_kind(r) == "simulated fields":
        heads = r.experiment.get("head_training", {})
        return (f"heads: {heads.get('steps', '?')} steps x batch {heads.get('batch_size', '?')}, "
                f"m = {r.config.get('model', {}).get('m_vectors', '?')}")
    train = r.config.get("train", {})
    size = train.get("input_size")
    return f"{_steps(train)} x batch {train.get('batch_size', '?')}" + (f", input {size[0]} x {size[1]}" if size else "")


def _steps(train: Mapping) -> str:
    if train.get("max_steps"):
        return f"{train['max_steps']} steps"
    return f"{train['epochs']} epochs" if train.get("epochs") else "? steps"


def detectable_effect(std: float, n: int, level: float = _LEVEL, power: float = POWER) -> float:
    """The smallest true mean difference that ``n`` seeds with seed-to-seed standard deviation ``std``
    find - their ``level`` t-interval lying above zero - with probability ``power``.

    With the mean difference ``delta``, the t statistic of ``n`` normal seeds follows a noncentral t
    distribution with ``n - 1`` degrees of freedom and noncentrality ``delta sqrt(n) / std``; the
    interval lies above zero when it exceeds ``t_{(1 + level) / 2, n - 1}``. The noncentrality that
    makes this happen with probability ``power`` is solved for, and turned back into ``delta``.

    >>> round(detectable_effect(1.0, 3), 2)  # three seeds: over three standard deviations
    3.26
    """
    if n < 2 or not std >= 0:
        raise ValueError(f"expected n >= 2 seeds and std >= 0, got n={n}, std={std}")
    critical = stats.t.ppf(0.5 + level / 2, n - 1)
    nc = optimize.brentq(lambda x: stats.nct.sf(critical, n - 1, x) - power, 0.0, 1e3)
    return nc * std / math.sqrt(n)


def seeds_needed(std: float, effect: float, level: float = _LEVEL, power: float = POWER) -> int | None:
    """The fewest seeds whose :func:`detectable_effect` at ``std`` is at most ``|effect|``; None where
    ``effect`` is 0 or more than :data:`_MAX_SEEDS` would be needed."""
    if effect == 0:
        return None
    if std == 0:
        return 2
    n = 2
    while detectable_effect(std, n, level, power) > abs(effect):
        n *= 2
        if n > _MAX_SEEDS:
            return None
    low = n // 2 + 1 if n > 2 else 2  # bisect between the last two powers of two
    while low < n:
        mid = (low + n) // 2
        if detectable_effect(std, mid, level, power) <= abs(effect):
            n = mid
        else:
            low = mid + 1
    return n


def _reading(diffs: list[float], est: Estimate, said: str, paper_effect, unit: str = "points") -> str:
    """What the seeds behind a row say: how many went the paper's way and, for an inconclusive row,
    the smallest effect they could detect and the seeds the paper's effect needs."""
    n = len(diffs)
    if said.startswith("both at the floor"):
        return "neither side has learned the task at this budget"
    if n < 2:
        return "one seed: no seed-to-seed spread, so no interval"
    with_paper = sum(d > 0 for d in diffs)
    parts = [f"every seed against the paper ({n} of {n})" if with_paper == 0 else
             f"every seed with the paper ({n} of {n})" if with_paper == n else
             f"{with_paper} of {n} seeds with the paper"]
    if said == "inconclusive":
        parts.append(f"{n} seeds detect {detectable_effect(est.std, n):.{est.digits}f} {unit}")
        if isinstance(paper_effect, (int, float)):
            need = seeds_needed(est.std, paper_effect)
            if need is None:
                parts.append(f"the paper's {paper_effect:g} needs over {_MAX_SEEDS} seeds")
            elif need > n:
                parts.append(f"the paper's {paper_effect:g} needs {need} seeds")
            else:
                parts.append(f"the paper's {paper_effect:g} needs {need}, no more than these: the effect here "
                             "is smaller than the paper's")
    return "; ".join(parts)


def _clustering(results: list[Result]) -> dict:
    """{setting: {"silhouette": [...], "knn_purity": [...], "budget": {...}}}: per feature-clustering
    study, the difference SSPE-ours − SSPE-r of each metric it holds."""
    out: dict = defaultdict(lambda: {"silhouette": [], "knn_purity": [], "budget": set()})
    for r in results:
        if r.kind == "study" and r.study == "feature_clustering":
            setting = (r.dataset or "?", r.split or "?", preset_label(r))
            for metric in ("silhouette", "knn_purity"):
                values = r.payload.get(metric, {})
                if isinstance(values, dict) and {"SSPE-ours", "SSPE-r"} <= set(values):
                    out[setting][metric].append(float(values["SSPE-ours"]) - float(values["SSPE-r"]))
            out[setting]["budget"].add(budget(r))
    return {s: v for s, v in out.items() if v["silhouette"] or v["knn_purity"]}


_CLUSTER = "pairwise features cluster better"
_CLUSTER_COMPARISON = "silhouette and k-NN purity, SSPE-ours − SSPE-r"


def _cluster_row(setting: tuple, found: dict) -> list:
    estimates, verdicts, readings = {}, {}, {}
    for metric, name in (("silhouette", "silhouette"), ("knn_purity", "purity")):
        diffs = found[metric]
        est = Estimate.of(diffs, digits=3) if diffs else None
        estimates[name], verdicts[name] = est, verdict(est)
        if est is not None:
            readings[name] = _reading(diffs, est, verdicts[name], None, "in score")
    effect = "; ".join(f"{name} {est.format()}" for name, est in estimates.items() if est is not None)
    combined = combine_verdicts(verdicts["silhouette"], verdicts["purity"])
    n = max(len(found["silhouette"]), len(found["knn_purity"]))
    said = ", ".join(f"{name} {v}" for name, v in verdicts.items())
    if len(set(readings.values())) == 1:
        said += f"; {next(iter(readings.values()))}"
    else:
        said += "".join(f"; {name}: {text}" for name, text in readings.items())
    return [_CLUSTER, _CLUSTER_COMPARISON, "/".join(setting), "t-SNE (qualitative)", effect,
            f"{n} stud{'y' if n == 1 else 'ies'}", "–", "features", " | ".join(sorted(found["budget"])), said,
            combined]


COLUMNS = ["claim", "comparison", "setting", "paper effect", "our effect", "seeds x objects", "levels (%)",
           "evidence", "budget", "reading", "verdict"]


def claims(results) -> Table:
    """Each claim of the paper (:data:`sspe.results.CLAIMS`) with our effect, its 95 % interval, the
    evidence and budget it rests on, a reading of its seeds and a verdict; one row per claim and
    setting (columns :data:`COLUMNS`).

    The effect is the paired difference (better - worse) of ADD(-S) recall, averaged over the objects
    of each seed and then over the seeds of one setting, with a t-interval over the seeds
    (:func:`seed_differences`). A claim with a ``cost_part`` also reports, in its reading, the same
    difference on that other part (stronger masking: its gain on the occluded split, its cost on the
    LINEMOD-like one). The clustering claim combines the silhouette and the k-NN purity differences
    of the feature-clustering studies by :func:`combine_verdicts`.

    Args:
        results: typed results (:func:`sspe.results.load_results_dir`) or a folder of result files.
    """
    res = as_results(results)
    rows = []
    budgets: dict = defaultdict(set)
    kinds: dict = {}
    for r in res:
        if r.kind == "evaluation" and "option" not in r.experiment:
            kinds[_setting(r)] = evidence_kind(r)
            if r.variant != "reference":  # the reference rows read other inputs (true keypoints)
                budgets[_setting(r)].add(budget(r))
    by_part = {part: _values(res, part) for part in ("occluded", "linemod")}
    for claim in CLAIMS:
        found = False
        for setting, cols in sorted(by_part[claim.part].items()):
            diffs, n_objects, la, lb = _compare(cols, claim.better, claim.worse)
            if not diffs:
                continue
            found = True
            est = Estimate.of(diffs)
            said = AT_THE_FLOOR if max(la, lb) < FLOOR_RECALL else verdict(est)
            reading = _reading(diffs, est, said, claim.paper_effect)
            if claim.cost_part:
                reading += "; " + _cost(by_part[claim.cost_part], setting, claim)
            rows.append([claim.name, f"{claim.better} − {claim.worse}", "/".join(setting), claim.paper_effect, est,
                         f"{est.n} x {n_objects}", f"{la:.1f} / {lb:.1f}", kinds[setting],
                         " | ".join(sorted(budgets[setting])), reading, said])
        if not found:
            rows.append([claim.name, f"{claim.better} − {claim.worse}", claim.part, claim.paper_effect, None, "0",
                         "–", "–", "–", "no result files for this comparison", "no data"])
    clustering = _clustering(res)
    rows += [_cluster_row(setting, found) for setting, found in sorted(clustering.items())]
    if not clustering:
        rows.append([_CLUSTER, _CLUSTER_COMPARISON, "-", "t-SNE (qualitative)", None, "0", "–", "–", "–",
                     "no feature-clustering study", "no data"])
    rows.append(["SSPE-ours improves on the previous best (DPVR) on Occlusion LINEMOD",
                 "100 (SSPE-ours / DPVR − 1), %", "-", float(PAPER["claims"]["lmo_gain_over_previous_best_percent"]),
                 None, "0", "–", "–", "–", "DPVR is not part of this companion", "no data"])
    notes = ["Effect (recall points): per seed, the mean over objects of the paired difference; then the "
             "mean over seeds ± sample std [95 % t-interval over the seeds] (seed-level statistics: the "
             "objects are a fixed set, the seeds the replicates). 'reproduced' needs the interval above 0; "
             "one seed gives no interval.",
             "Evidence: 'simulated fields' = pose heads alone on simulated correspondences (Study A); "
             "'end to end' = whole models trained on images, each scored on its own network's vectors; "
             "'features' = Study C's clustering of the features of such models. Budget: read from the files.",
             f"Reading: the seeds on the paper's side; for an inconclusive row, the smallest true effect its "
             f"seeds find with {POWER:.0%} probability at the measured seed-to-seed std, and the seeds an "
             f"effect of the paper's size would need (sspe.results.detectable_effect, seeds_needed).",
             "Clustering: one silhouette and one k-NN purity difference per study (object and seed); the two "
             "verdicts combine by one rule (sspe.results.combine_verdicts): the claim stands where both "
             "agree, weakly where one is inconclusive, and is contradictory where they disagree.",
             f"Levels: the mean recall of each side over the same pairs (better / worse); where both are "
             f"below {FLOOR_RECALL:g} % the row says '{AT_THE_FLOOR}' instead of a verdict: neither side "
             "has learned the task, so their difference says nothing about the claim.",
             "Our PVNet is voting + PnP on the same network's vectors, not PVNet's published model."]
    return Table("Claims of the paper", list(COLUMNS), rows, notes, show_ci=True)


def _compare(cols: Mapping, better: str, worse: str) -> tuple[list[float], int, float, float]:
    a, b = _source(cols, better), _source(cols, worse)
    if not (a and b):
        return [], 0, math.nan, math.nan
    diffs, n_objects = seed_differences(cols[a], cols[b])
    if not diffs:
        return [], 0, math.nan, math.nan
    return diffs, n_objects, _level(cols[a], cols[b]), _level(cols[b], cols[a])


def _cost(other: Mapping, setting: tuple, claim) -> str:
    """The claim's difference on its ``cost_part``, in the setting of the same dataset and preset."""
    dataset, _, preset = setting
    twins = [s for s in sorted(other) if s[0] == dataset and s[2] == preset]
    for twin in twins:
        diffs, _, _, _ = _compare(other[twin], claim.better, claim.worse)
        if diffs:
            est = Estimate.of(diffs)
            return f"the same comparison on the {_PARTS[claim.cost_part]} split ({twin[1]}): {est.format()}"
    return f"not measured on the {_PARTS[claim.cost_part]} split"


def tally(table: Table) -> dict[str, Counter]:
    """{kind of evidence: Counter of verdicts} of a :func:`claims` table, in :data:`EVIDENCE` order;
    the rows that rest on no file are counted under ``"none"``."""
    kind, said = table.columns.index("evidence"), table.columns.index("verdict")
    out: dict[str, Counter] = {k: Counter() for k in EVIDENCE}
    for r in table.rows:
        out.setdefault(r[kind] if r[kind] in EVIDENCE else "none", Counter())[r[said]] += 1
    return {k: c for k, c in out.items() if c}

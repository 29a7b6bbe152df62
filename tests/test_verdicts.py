"""Tests of sspe.results.verdicts: what each claim row rests on (evidence, budget), the missing claim,
the rule that combines two measures of a claim, what an inconclusive row's seeds can resolve, and
the count of verdicts per kind of evidence. Small synthetic result payloads only."""

from __future__ import annotations

import math

import numpy as np
import pytest
from scipy import stats

from sspe import results as res
from sspe.results import verdicts as verdicts

from .test_results import OBJS, SEEDS, evaluation, study


def simulated(variant, obj, seed, recall, split="test_lmo", steps=2000, m=16):
    """A Study A-like evaluation: a pose head on simulated fields."""
    r = evaluation(variant, obj, seed, {variant: recall}, dataset="synthetic-cpu-simulated", split=split)
    r["config"]["model"] = {"m_vectors": m}
    r["experiment"] = {"head_training": {"steps": steps, "batch_size": 32}}
    return r


def end_to_end(variant, obj, seed, recall, split="test_lmo"):
    """A Study B-like evaluation: a whole network trained on images."""
    r = evaluation(variant, obj, seed, {variant: recall}, split=split)
    r["config"]["train"] = {"max_steps": 1500, "batch_size": 8, "input_size": [128, 128]}
    return r


def rows_of(table, name):
    return [dict(zip(table.columns, r)) for r in table.rows if r[0] == name]


def offsets_results(offsets, make=simulated, split="test_lmo", spread=None):
    """Every variant of ``offsets`` on OBJS x SEEDS: recall = 40 + offset + a per-seed wobble."""
    spread = spread or {0: -0.4, 1: 0.1, 2: 0.3}
    return [make(v, o, s, 40.0 + off + spread[s] * (1 + list(offsets).index(v)) + OBJS.index(o), split=split)
            for v, off in offsets.items() for o in OBJS for s in SEEDS]


def test_every_row_names_its_evidence_and_budget():
    files = (offsets_results({"SSPE-lc": 3.0, "SSPE-rp": 1.0, "SSPE-r": 1.0})
             + [end_to_end(v, "can", 0, x) for v, x in (("SSPE-lc", 2.0), ("SSPE-r", 1.0))]
             + [study("can", s, 0.2, 0.1, dataset="synthetic-cpu-simulated") for s in SEEDS])
    for s in files[-3:]:
        s["config"]["models"] = {"SSPE-ours": {"train": {"max_steps": 2000, "batch_size": 32},
                                               "model": {"m_vectors": 16}}}
    t = res.claims(files)
    assert {"evidence", "budget", "reading"} <= set(t.columns) and t.columns[-1] == "verdict"
    pairs = rows_of(t, "pairs beat single vectors")
    assert [(r["evidence"], r["budget"]) for r in pairs] == [
        ("simulated fields", "heads: 2000 steps x batch 32, m = 16")]
    lc_r = {r["evidence"]: r for r in rows_of(t, "pairs beat SSPE-r's max-pooled single vectors")}
    assert lc_r["end to end"]["budget"] == "1500 steps x batch 8, input 128 x 128"
    assert lc_r["end to end"]["verdict"] == res.AT_THE_FLOOR  # 2 % against 1 %: nothing learned
    (cluster,) = rows_of(t, "pairwise features cluster better")
    assert cluster["evidence"] == "features"
    assert cluster["budget"] == "heads on simulated fields: 2000 steps x batch 32, m = 16"
    dpvr = rows_of(t, "SSPE-ours improves on the previous best (DPVR) on Occlusion LINEMOD")[0]
    assert dpvr["evidence"] == "–" and dpvr["verdict"] == "no data"


def test_the_verdicts_are_counted_per_kind_of_evidence():
    files = (offsets_results({"SSPE-lc": 6.0, "SSPE-rp": 1.0, "SSPE-r": 1.0})
             + [end_to_end(v, "can", 0, x) for v, x in (("SSPE-lc", 2.0), ("SSPE-r", 1.0))]
             + [study("can", s, 0.2, 0.1, purity=(0.5, 0.3)) for s in SEEDS])
    t = res.claims(files)
    counts = res.tally(t)
    # by hand: the verdict column grouped by the evidence column
    said, kind = t.columns.index("verdict"), t.columns.index("evidence")
    by_hand: dict = {}
    for r in t.rows:
        key = r[kind] if r[kind] in res.EVIDENCE else "none"
        by_hand.setdefault(key, []).append(r[said])
    assert {k: sorted(c.elements()) for k, c in counts.items()} == {k: sorted(v) for k, v in by_hand.items()}
    assert counts["simulated fields"]["reproduced"] == 2  # lc beats rp and r by 5 points on every seed
    assert counts["end to end"] == {res.AT_THE_FLOOR: 1}
    assert counts["features"] == {"reproduced": 1}
    assert list(counts)[:3] == list(res.EVIDENCE)


def test_the_claims_cover_lc_against_r():
    names = [c.name for c in res.CLAIMS]
    (claim,) = [c for c in res.CLAIMS if (c.better, c.worse) == ("SSPE-lc", "SSPE-r")]
    t2 = res.PAPER["table2"]["average"]
    assert claim.paper_effect == pytest.approx(t2["SSPE-lc"] - t2["SSPE-r"]) and claim.part == "occluded"
    assert len(set(names)) == len(names)
    files = offsets_results({"SSPE-lc": 0.0, "SSPE-r": 3.0})
    (row,) = rows_of(res.claims(files), claim.name)
    assert row["verdict"] == "not reproduced" and row["our effect"].mean < 0


def test_a_row_whose_every_seed_goes_against_the_paper_says_so():
    files = offsets_results({"SSPE-ours": 0.0, "SSPE-r": 0.5}, split="test_lm",
                            spread={0: 0.2, 1: 1.0, 2: 1.9})
    (row,) = rows_of(res.claims(files), "ours beats SSPE-r on LINEMOD")
    diffs = [np.mean([a["methods"]["SSPE-ours"]["summary"]["add_recall"]
                      - b["methods"]["SSPE-r"]["summary"]["add_recall"]
                      for a in files for b in files if a["variant"] == "SSPE-ours" and b["variant"] == "SSPE-r"
                      and a["object"] == b["object"] and a["seed"] == b["seed"] == s]) for s in SEEDS]
    assert all(d < 0 for d in diffs) and row["verdict"] == "inconclusive"
    assert row["reading"].startswith(f"every seed against the paper ({len(SEEDS)} of {len(SEEDS)})")


def test_an_inconclusive_row_says_what_its_seeds_could_detect_and_how_many_would_resolve_the_paper():
    files = offsets_results({"SSPE-lc": 0.5, "SSPE-rp": 0.0}, spread={0: -3.0, 1: 2.0, 2: 0.5})
    (row,) = rows_of(res.claims(files), "pairs beat single vectors")
    est = row["our effect"]
    assert row["verdict"] == "inconclusive" and est.ci_low < 0 < est.ci_high
    detect = res.detectable_effect(est.std, est.n)
    need = res.seeds_needed(est.std, row["paper effect"])
    assert f"{est.n} seeds detect {detect:.1f} points" in row["reading"]
    assert f"the paper's {row['paper effect']:g} needs {need} seeds" in row["reading"]
    assert need > est.n


def test_one_seed_has_no_spread_to_size_an_effect():
    one = [simulated("SSPE-lc", "can", 0, 30.0), simulated("SSPE-rp", "can", 0, 20.0)]
    (row,) = rows_of(res.claims(one), "pairs beat single vectors")
    assert row["verdict"] == "inconclusive" and row["reading"].startswith("one seed")


def test_detectable_effect_is_found_with_the_stated_power():
    """Monte Carlo, independent of the noncentral t: normal seeds with the detectable mean difference
    put their 95 % t-interval above zero in POWER of the draws."""
    rng = np.random.default_rng(0)
    for n, std in ((3, 1.0), (5, 2.5), (12, 0.7)):
        delta = res.detectable_effect(std, n)
        draws = rng.normal(delta, std, size=(40_000, n))
        se = draws.std(axis=1, ddof=1) / math.sqrt(n)
        low = draws.mean(axis=1) - stats.t.ppf(0.975, n - 1) * se
        assert (low > 0).mean() == pytest.approx(res.POWER, abs=0.01), n
    assert res.detectable_effect(0.0, 4) == 0.0
    assert res.detectable_effect(2.0, 5) == pytest.approx(2 * res.detectable_effect(1.0, 5))  # linear in std
    with pytest.raises(ValueError, match="n >= 2"):
        res.detectable_effect(1.0, 1)


def test_seeds_needed_is_the_first_seed_count_that_detects_the_effect():
    for std, effect in ((1.4, 0.5), (1.0, 2.0), (0.3, 5.8), (2.0, -1.0)):
        loop = next(n for n in range(2, 20_000) if res.detectable_effect(std, n) <= abs(effect))
        assert res.seeds_needed(std, effect) == loop
    assert res.seeds_needed(1.0, 0.0) is None and res.seeds_needed(0.0, 1.0) == 2
    assert res.seeds_needed(100.0, 0.01) is None  # more than the search allows


def test_stronger_masking_reports_its_change_on_the_linemod_like_split():
    gain = offsets_results({"SSPE-r": 5.0, "SSPE-m": 0.0}, split="test_lmo")
    cost = offsets_results({"SSPE-r": 0.0, "SSPE-m": 2.0}, split="test_lm")
    (row,) = rows_of(res.claims(gain + cost), "stronger masking helps")
    assert row["verdict"] == "reproduced" and row["setting"].endswith("test_lmo/cpu")
    lm = {(r["object"], r["seed"], r["variant"]): r["methods"][r["variant"]]["summary"]["add_recall"] for r in cost}
    per_seed = [np.mean([lm[o, s, "SSPE-r"] - lm[o, s, "SSPE-m"] for o in OBJS]) for s in SEEDS]
    expected = res.Estimate.of(per_seed).format()
    assert f"the same comparison on the LINEMOD-like split (test_lm): {expected}" in row["reading"]
    (alone,) = rows_of(res.claims(gain), "stronger masking helps")
    assert alone["reading"].endswith("not measured on the LINEMOD-like split")


@pytest.mark.parametrize("silhouette, purity, expected", [
    ((0.2, 0.1), (0.5, 0.3), "reproduced"),
    ((0.1, 0.2), (0.5, 0.3), "contradictory: the two metrics disagree"),
    ((0.1, 0.2), (0.3, 0.5), "not reproduced"),
    (None, (0.5, 0.3), "weakly reproduced: one metric reproduced, the other inconclusive"),
])
def test_the_clustering_claim_combines_silhouette_and_purity_by_one_rule(silhouette, purity, expected):
    wobble = {0: 0.0, 1: 0.01, 2: -0.005}
    files = []
    for s in SEEDS:
        sil = silhouette or ((0.15 + 0.05 * (-1) ** s, 0.15))  # no sign of its own: inconclusive
        files.append(study("can", s, sil[0] + wobble[s], sil[1], purity=(purity[0] + wobble[s], purity[1])))
    (row,) = rows_of(res.claims(files), "pairwise features cluster better")
    assert row["verdict"] == expected
    assert row["our effect"].startswith("silhouette ") and "; purity " in row["our effect"]
    sil_v = res.verdict(res.Estimate.of([f["payload"]["silhouette"]["SSPE-ours"]
                                         - f["payload"]["silhouette"]["SSPE-r"] for f in files]))
    assert row["reading"].startswith(f"silhouette {sil_v}, purity ")


def test_combine_verdicts_is_symmetric_and_keeps_agreement():
    verdicts = ["reproduced", "not reproduced", "inconclusive", "no data", res.AT_THE_FLOOR]
    for a in verdicts:
        assert res.combine_verdicts(a, a) == a
        for b in verdicts:
            assert res.combine_verdicts(a, b) == res.combine_verdicts(b, a)
    assert res.combine_verdicts("no data", res.AT_THE_FLOOR) == "no data"


def test_budget_of_a_paper_scale_network_counts_epochs():
    r = res.from_json(end_to_end("SSPE-ours", "can", 0, 50.0))
    r.config["train"] = {"max_steps": None, "epochs": 300, "batch_size": 32, "input_size": [480, 640]}
    assert res.budget(r) == "300 epochs x batch 32, input 480 x 640"
    assert verdicts.evidence_kind(r) == "end to end"

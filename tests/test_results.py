"""Tests of sspe.results: the paper's numbers, the schema and file I/O, the table and claim builders."""

from __future__ import annotations

import math
import copy
import json

import numpy as np
import pytest
from scipy import stats

from sspe import results as res
from sspe.results import PAPER


# ---------------------------------------------------------------------------------------------
# the paper's numbers
# ---------------------------------------------------------------------------------------------
def _tables():
    yield "table1/occluded", PAPER["table1"]["occluded"]
    yield "table1/linemod", PAPER["table1"]["linemod"]
    yield "table2", PAPER["table2"]


def test_paper_averages_recompute_within_rounding():
    gaps = {}
    for name, table in _tables():
        assert set(table["values"]) == set(table["average"]), name
        for method, per_obj in table["values"].items():
            mean = float(np.mean(list(per_obj.values())))
            gaps[name, method] = table["average"][method] - mean
    # Honest check: each published average is its column mean rounded to one decimal (nearest).
    assert max(abs(g) for g in gaps.values()) <= PAPER["rounding_tolerance"]
    largest = max(gaps, key=lambda k: abs(gaps[k]))
    assert largest in {("table1/occluded", "DPVR"), ("table1/occluded", "SSPE-ours")}
    assert gaps["table1/occluded", "DPVR"] == pytest.approx(-0.0375)
    assert gaps["table2", "SSPE-r"] == pytest.approx(0.0)


def test_paper_tables_shape_and_cross_consistency():
    occ, lm, t2 = PAPER["table1"]["occluded"], PAPER["table1"]["linemod"], PAPER["table2"]
    assert list(occ["values"]) == ["PVNet", "DPVR", "SSPE", "SSPE-r", "SSPE-ours"]
    assert list(lm["values"]) == ["PVNet", "DPVR", "SSPE-r", "SSPE-ours"]
    assert list(t2["values"]) == ["SSPE-m", "SSPE-r", "SSPE-rp", "SSPE-lc", "SSPE-ours"]
    for table in (occ, lm):
        for per_obj in table["values"].values():
            assert list(per_obj) == ["ape", "can", "cat", "driller", "duck", "eggbox", "glue", "holepuncher"]
    # Table 2's SSPE-r and SSPE-ours are Table 1 Part I's numbers for the same five objects.
    for variant in ("SSPE-r", "SSPE-ours"):
        for obj, value in t2["values"][variant].items():
            assert occ["values"][variant][obj] == value
    assert occ["values"]["SSPE-ours"]["can"] == 79.3 and lm["values"]["DPVR"]["ape"] == 69.1
    assert t2["values"]["SSPE-lc"]["glue"] == 55.9


def test_paper_text_claims_follow_from_tables():
    occ, lm, t2 = PAPER["table1"]["occluded"], PAPER["table1"]["linemod"], PAPER["table2"]
    claims = PAPER["claims"]
    # "9 % improvement over the previous best" is relative: 47.4 / 43.5 - 1 = 8.97 %.
    best_prev = max((v, k) for k, v in occ["average"].items() if k not in ("SSPE-ours", "SSPE-r"))
    assert best_prev[1] == claims["lmo_previous_best"] == "DPVR"
    gain = 100 * (occ["average"]["SSPE-ours"] / best_prev[0] - 1)
    assert round(gain) == claims["lmo_gain_over_previous_best_percent"]
    assert t2["average"]["SSPE-r"] - t2["average"]["SSPE-m"] == pytest.approx(claims["masking_gain_points"])

    def n_best(table):
        objs = table["values"]["SSPE-ours"]
        return sum(objs[o] >= max(table["values"][m][o] for m in table["values"]) for o in objs)

    assert n_best(occ) == claims["lmo_objects_best_of_8"] == 5
    assert n_best(lm) == claims["lm_objects_best_of_8"] == 5


# ---------------------------------------------------------------------------------------------
# schema, files
# ---------------------------------------------------------------------------------------------
def _method(recall, n=4, n_invalid=1, metric="ADD"):
    def err(i, value):
        return None if i < n_invalid else value

    records = [{"scene_id": 2, "im_id": i, "gt_id": 0, "visib_fract": 0.5, "add_error_mm": err(i, 3.0),
                "proj2d_px": err(i, 1.5), "rot_err_deg": err(i, 2.0), "trans_err_mm": err(i, 4.0),
                "valid": i >= n_invalid} for i in range(n)]
    summary = {"add_recall": recall, "proj2d_recall": 50.0, "metric": metric, "n_images": n,
               "n_invalid": n_invalid, "mean_rot_err_deg": 2.0, "mean_trans_err_mm": 4.0,
               "time_per_image_s": 0.1}
    return {"summary": summary, "per_image": records}


def evaluation(variant, obj, seed, recalls, dataset="synthetic-cpu", split="test_lmo", preset="cpu"):
    """A valid evaluation payload; ``recalls`` maps method name -> add_recall."""
    return {"schema": res.SCHEMA, "kind": "evaluation", "variant": variant, "object": obj, "obj_id": 5,
            "dataset": dataset, "split": split, "seed": seed, "config": {"preset": preset},
            "provenance": {"command": "python -m sspe.evaluate", "date": "2026-01-01T00:00:00+00:00",
                           "wall_time_s": 12.5},
            "methods": {m: _method(r) for m, r in recalls.items()}}


def study(obj, seed, sil_ours, sil_r, preset="cpu", purity=None, dataset="synthetic-cpu"):
    """A feature-clustering study payload; ``purity`` is (SSPE-ours, SSPE-r) k-NN purities, if any."""
    payload = {"silhouette": {"SSPE-ours": sil_ours, "SSPE-r": sil_r}}
    if purity is not None:
        payload["knn_purity"] = dict(zip(("SSPE-ours", "SSPE-r"), purity))
    return {"schema": res.SCHEMA, "kind": "study", "study": "feature_clustering", "object": obj, "seed": seed,
            "dataset": dataset, "split": "test_lmo", "config": {"preset": preset},
            "provenance": {"command": "python -m sspe.experiments", "date": "2026-01-01T00:00:00+00:00",
                           "wall_time_s": 1.0},
            "payload": payload}


def test_version_1_files_load_with_the_voting_method_renamed(tmp_path):
    """Schema 1 keyed voting + PnP "PVNet" (the variant's and the network's name too); a version-1
    file loads as version 2, its numbers untouched; only load_results upgrades, validation does not."""
    import json

    v2 = evaluation("SSPE-ours", "can", 0, {"SSPE-ours": 80.0, res.VOTING: 70.0})
    v1 = {**v2, "schema": "sspe-results/1",
          "methods": {"SSPE-ours": v2["methods"]["SSPE-ours"], "PVNet": v2["methods"][res.VOTING]}}
    (tmp_path / "v1.json").write_text(json.dumps(v1))
    back = res.load_results(tmp_path / "v1.json")
    assert back.to_json() == json.loads(json.dumps(v2))  # the same file as version 2 would be
    assert list(v1["methods"]) == ["SSPE-ours", "PVNet"]  # upgrade copies, the input is unchanged
    pvnet = {**v1, "variant": "PVNet", "methods": {"PVNet": v1["methods"]["PVNet"]}}  # voting only
    assert list(res.upgrade(pvnet)["methods"]) == [res.VOTING]
    study_v1 = {**study("can", 0, 0.4, 0.2), "schema": "sspe-results/1"}
    assert res.upgrade(study_v1) == {**study_v1, "schema": res.SCHEMA}
    with pytest.raises(ValueError, match="load_results reads it"):
        res.validate_results(v1)
    both = {**v1, "methods": {**v1["methods"], res.VOTING: v2["methods"][res.VOTING]}}
    (tmp_path / "both.json").write_text(json.dumps(both))
    with pytest.raises(ValueError, match="both.json.*both 'PVNet' and 'voting'"):
        res.load_results(tmp_path / "both.json")


def test_the_committed_result_files_load_in_the_current_schema():
    from pathlib import Path

    folder = Path(__file__).resolve().parents[1] / "book" / "results" / "study_a"
    files = sorted(folder.rglob("*.json"))
    if not files:
        pytest.skip("no committed Study A files")
    for r in (res.load_results(p) for p in files[:20]):
        assert r.to_json()["schema"] == res.SCHEMA and "PVNet" not in r.methods
        assert res.VOTING in r.methods


def test_write_load_roundtrip(tmp_path):
    payload = evaluation("SSPE-ours", "can", 0, {"SSPE-ours": 80.0, "voting": 70.0})
    payload["methods"]["voting"]["summary"]["add_recall"] = np.float64(70.0)  # numpy scalars are fine
    path = res.write_results(tmp_path / "can.json", payload)
    back = res.load_results(path)
    assert back.methods["voting"].summary.add_recall == 70.0
    assert back.methods["SSPE-ours"].per_image[0].valid is False
    assert back.to_json() == json.loads(json.dumps(payload, default=float))
    res.write_results(tmp_path / "s.json", study("can", 0, 0.4, 0.2))
    (tmp_path / ".can.json.tmp").write_text("{half")  # an unfinished temp file is skipped
    (tmp_path / "deep").mkdir()
    res.write_results(tmp_path / "deep" / "a.json", evaluation("SSPE-r", "duck", 1, {"SSPE-r": 30.0}))
    loaded = res.load_results_dir(tmp_path)
    assert [r.object for r in loaded] == ["can", "duck", "can"]  # sorted paths: can, deep/a, s
    assert [r.kind for r in res.load_results_dir(tmp_path, kind="study")] == ["study"]
    with pytest.raises(ValueError, match="expected kind"):
        res.load_results_dir(tmp_path, kind="other")
    with pytest.raises(FileNotFoundError):
        res.load_results_dir(tmp_path / "nope")


@pytest.mark.parametrize("mutate, message", [
    (lambda p: p.pop("variant"), "missing key 'variant'"),
    (lambda p: p["methods"]["voting"]["summary"].pop("add_recall"),
     "missing key 'methods.voting.summary.add_recall'"),
    (lambda p: p.update(seed="0"), "bad key 'seed': expected int, got '0'"),
    (lambda p: p.update(seed=True), "bad key 'seed': expected int"),
    (lambda p: p.update(schema="sspe-results/0"), "bad key 'schema'"),
    (lambda p: p.update(kind="eval"), "bad key 'kind'"),
    (lambda p: p["provenance"].pop("wall_time_s"), "missing key 'provenance.wall_time_s'"),
    (lambda p: p["methods"]["voting"]["summary"].update(add_recall=120.0), "percentage in \\[0, 100\\]"),
    (lambda p: p["methods"]["voting"]["summary"].update(metric="ADDS"), "expected 'ADD' or 'ADD-S'"),
    (lambda p: p["methods"]["voting"]["summary"].update(n_images=5), "per_image has 4 records"),
    (lambda p: p["methods"]["voting"]["summary"].update(n_invalid=0), "1 per_image records are not valid"),
    (lambda p: p["methods"]["voting"]["per_image"][2].pop("rot_err_deg"),
     "missing key 'methods.voting.per_image\\[2\\].rot_err_deg'"),
    (lambda p: p["methods"]["voting"]["per_image"][2].update(add_error_mm=float("nan")),
     "per_image\\[2\\].add_error_mm': expected number or None"),
    (lambda p: p.update(methods={}), "at least one method"),
])
def test_validation_names_file_and_key(tmp_path, mutate, message):
    payload = evaluation("SSPE-ours", "can", 0, {"SSPE-ours": 80.0, "voting": 70.0})
    mutate(payload)
    with pytest.raises(ValueError, match=message):
        res.write_results(tmp_path / "bad.json", payload)
    assert not (tmp_path / "bad.json").exists()
    (tmp_path / "bad.json").write_text(json.dumps(payload))
    with pytest.raises(ValueError, match=f"bad.json: .*{message}"):
        res.load_results(tmp_path / "bad.json")


def test_load_errors(tmp_path):
    with pytest.raises(FileNotFoundError, match="does not exist"):
        res.load_results(tmp_path / "missing.json")
    (tmp_path / "broken.json").write_text("{not json")
    with pytest.raises(ValueError, match="broken.json: not valid JSON"):
        res.load_results(tmp_path / "broken.json")
    with pytest.raises(ValueError, match="broken.json: not valid JSON"):
        res.load_results_dir(tmp_path)
    bad_study = study("can", 0, 0.4, 0.2)
    bad_study.pop("payload")
    with pytest.raises(ValueError, match="missing key 'payload'"):
        res.validate_results(bad_study)


# ---------------------------------------------------------------------------------------------
# tables
# ---------------------------------------------------------------------------------------------
OBJS = ("can", "driller", "duck")
SEEDS = (0, 1, 2)


def ablation_results(offsets, part_split="test_lmo"):
    """Evaluation files for the five variants; recall = base(object) + offsets[variant] + seed noise."""
    base = {"can": 70.0, "driller": 60.0, "duck": 30.0}
    noise = {0: -0.3, 1: 0.1, 2: 0.2}
    out = []
    for variant, off in offsets.items():
        for obj in OBJS:
            for seed in SEEDS:
                wobble = 1 + 0.5 * list(offsets).index(variant)  # noise differs between variants
                value = base[obj] + off + noise[seed] * (1 + OBJS.index(obj)) * wobble
                recalls = {variant: value}
                if variant == "SSPE-ours":
                    recalls["voting"] = value - 5.0 + noise[seed]
                out.append(evaluation(variant, obj, seed, recalls, split=part_split))
    return out


OFFSETS = {"SSPE-m": 0.0, "SSPE-r": 5.0, "SSPE-rp": 5.5, "SSPE-lc": 7.0, "SSPE-ours": 8.0}


def test_estimate_against_numpy_and_scipy():
    v = [1.0, 2.5, 4.0, 3.0]
    est = res.Estimate.of(v)
    assert est.mean == pytest.approx(np.mean(v)) and est.std == pytest.approx(np.std(v, ddof=1))
    lo, hi = stats.t.interval(0.95, len(v) - 1, loc=np.mean(v), scale=stats.sem(v))
    assert (est.ci_low, est.ci_high) == pytest.approx((lo, hi))
    one = res.Estimate.of([3.0])
    assert one.std is None and one.ci_low is None and one.format() == "3.0"
    assert est.format() == f"2.6 ± {np.std(v, ddof=1):.1f} [{lo:.1f}, {hi:.1f}]"
    with pytest.raises(ValueError, match="at least one value"):
        res.Estimate.of([])


def test_table2_cells_and_average():
    results = ablation_results(OFFSETS)
    (t,) = res.table2(results)
    assert "ours: synthetic-cpu/test_lmo, preset cpu, 3 seeds" in t.title
    assert t.columns == ["object", *OFFSETS]
    labels = [r[0] for r in t.rows]
    assert labels[:4] == ["can (paper)", "can (ours)", "driller (paper)", "driller (ours)"]
    assert labels[-2:] == ["average (paper)", "average (ours)"] and "glue* (paper)" in labels
    # an object the paper did not measure has our row only
    extra = res.table2(ablation_results(OFFSETS) + [evaluation(v, "ape", s, {v: 3.0}) for v in OFFSETS
                                                     for s in SEEDS])[0]
    assert "ape (ours)" in [r[0] for r in extra.rows] and "ape (paper)" not in [r[0] for r in extra.rows]
    assert t.row("can (paper)")["SSPE-m"] == 71.9
    can = t.row("can (ours)")["SSPE-lc"]
    expected = [r["methods"]["SSPE-lc"]["summary"]["add_recall"] for r in results
                if r["variant"] == "SSPE-lc" and r["object"] == "can"]
    assert can.mean == pytest.approx(np.mean(expected)) and can.n == 3
    assert can.std == pytest.approx(np.std(expected, ddof=1))
    assert t.row("glue* (ours)")["SSPE-lc"] is None  # no glue in our results: paper row stays, ours empty
    # Average: mean over seeds of the per-seed object average (a plain loop).
    per_seed = [np.mean([r["methods"]["SSPE-lc"]["summary"]["add_recall"] for r in results
                         if r["variant"] == "SSPE-lc" and r["seed"] == s]) for s in SEEDS]
    avg = t.row("average (ours)")["SSPE-lc"]
    assert avg.mean == pytest.approx(np.mean(per_seed)) and avg.std == pytest.approx(np.std(per_seed, ddof=1))
    assert t.row("average (paper)")["SSPE-ours"] == 59.6
    md, html = t.to_markdown(), t.to_html()
    assert "| can (paper) | 71.9 |" in md and f"{can.mean:.1f} ± " in md and "–" in md
    assert html.count("<tr>") == len(t.rows) + 1 and "<th>SSPE-m</th>" in html
    # the interval on its own line under the estimate; numbers on one line, text wraps
    assert f'<span class="nb ci">[{can.ci_low:.1f}, {can.ci_high:.1f}]</span>' in html and '<td class="est">' in html
    assert '<td class="num">71.9</td>' in html and '<td class="text">can (paper)</td>' in html
    # LINEMOD-like results do not enter the occluded ablation: the paper's rows only.
    (paper_only,) = res.table2(ablation_results(OFFSETS, "test_lm"))
    assert "ours:" not in paper_only.title and [r[0] for r in paper_only.rows][:2] == ["can", "driller"]


def test_table1_layout_and_pvnet_source():
    results = ablation_results(OFFSETS) + ablation_results({"SSPE-ours": 9.0, "SSPE-r": 4.0}, "test_lm")
    part1, part2 = res.table1(results)
    assert part1.columns == ["object", "PVNet", "DPVR", "SSPE", "SSPE-r", "SSPE-ours"]
    assert "ours: synthetic-cpu/test_lmo" in part1.title
    assert any("PVNet (ours): voting on the vectors of the SSPE-ours models" in n for n in part1.notes)
    assert [r[0] for r in part1.rows][::2] == [f"{o} (paper)" for o in (
        "ape", "can", "cat", "driller", "duck", "eggbox*", "glue*", "holepuncher", "average")]
    pv = [r["methods"]["voting"]["summary"]["add_recall"] for r in results
          if r["variant"] == "SSPE-ours" and r["object"] == "duck" and r["split"] == "test_lmo"]
    duck = part1.row("duck (ours)")
    assert duck["PVNet"].mean == pytest.approx(np.mean(pv)) and duck["DPVR"] is None and duck["SSPE"] is None
    assert part1.row("average (paper)")["DPVR"] == 43.5
    assert any("per-seed mean over 3 objects (3 seeds)" in n for n in part1.notes)
    assert part2.columns == ["object", "PVNet", "DPVR", "SSPE-r", "SSPE-ours"]
    assert "test_lm," in part2.title and "test_lmo" not in part2.title
    # No results of ours: the paper's numbers only, one table per part.
    assert [len(t.columns) for t in res.table1([])] == [6, 5]
    assert res.table1([])[0].row("ape")["PVNet"] is not None
    # A dedicated PVNet model takes precedence over voting on the SSPE-ours network.
    dedicated = [evaluation("PVNet", o, s, {"voting": 11.0}) for o in OBJS for s in SEEDS]
    first = res.table1(results + dedicated)[0]
    assert first.row("can (ours)")["PVNet"].mean == pytest.approx(11.0)
    assert not any("PVNet (ours): voting on the vectors" in n for n in first.notes)


def test_tables_accept_a_folder(tmp_path):
    for i, r in enumerate(ablation_results({"SSPE-ours": 8.0})):
        res.write_results(tmp_path / f"r{i:02d}.json", r)
    from_dir = res.table1(tmp_path)[0]
    from_list = res.table1(ablation_results({"SSPE-ours": 8.0}))[0]
    assert from_dir.to_markdown() == from_list.to_markdown()


def test_html_escapes():
    t = res.Table("a < b", ["x", "y&z"], [["<i>", 1.25]])
    html = t.to_html()
    assert "&lt;i&gt;" in html and "y&amp;z" in html and "<i>" not in html and "1.2" in html


# ---------------------------------------------------------------------------------------------
# claims
# ---------------------------------------------------------------------------------------------
def test_claims_verdicts():
    # lc beats rp everywhere (reproduced); ours is *worse* than lc (not reproduced);
    # r vs m: differences straddle 0 (inconclusive).
    offsets = {"SSPE-m": 5.0, "SSPE-r": 5.0, "SSPE-rp": 5.5, "SSPE-lc": 7.0, "SSPE-ours": 4.0}
    results = ablation_results(offsets)
    t = res.claims(results + [study("can", s, 0.3 + 0.01 * s, 0.1) for s in SEEDS])
    rows = {r[0]: dict(zip(t.columns, r)) for r in t.rows}
    pairs = rows["pairs beat single vectors"]
    assert pairs["verdict"] == "reproduced" and pairs["seeds x objects"] == "3 x 3"
    assert pairs["paper effect"] == 0.5
    assert pairs["our effect"].mean == pytest.approx(1.5) and pairs["our effect"].std > 0
    triplet = rows["the triplet term helps"]
    assert triplet["verdict"] == "not reproduced" and triplet["our effect"].ci_high < 0
    # Paired differences by a plain loop: ours - lc per (object, seed), averaged over objects per seed.
    val = {(r["variant"], r["object"], r["seed"]): r["methods"][r["variant"]]["summary"]["add_recall"]
           for r in results}
    diffs = np.array([[val["SSPE-ours", o, s] - val["SSPE-lc", o, s] for s in SEEDS] for o in OBJS])
    assert triplet["our effect"].mean == pytest.approx(diffs.mean())
    assert triplet["our effect"].std == pytest.approx(np.std(diffs.mean(axis=0), ddof=1))
    assert triplet["our effect"].n == len(SEEDS)
    ours_mean = np.mean([val["SSPE-ours", o, s] for o in OBJS for s in SEEDS])
    lc_mean = np.mean([val["SSPE-lc", o, s] for o in OBJS for s in SEEDS])
    assert triplet["levels (%)"] == f"{ours_mean:.1f} / {lc_mean:.1f}"
    assert rows["stronger masking helps"]["verdict"] == "inconclusive"
    assert rows["stronger masking helps"]["paper effect"] == 5.8
    assert rows["ours beats SSPE-r on LINEMOD"]["verdict"] == "no data"
    assert rows["ours beats two-stage PVNet on the occluded set"]["verdict"] == "reproduced"
    cluster = rows["pairwise features cluster better"]  # silhouettes only: one metric decides
    assert cluster["verdict"] == "reproduced (one metric)" and cluster["our effect"].startswith("silhouette 0.210 ±")
    assert rows["SSPE-ours improves on the previous best (DPVR) on Occlusion LINEMOD"]["verdict"] == "no data"
    assert "not reproduced" in t.to_markdown() and "0.210 ± 0.010" in t.to_markdown()


def test_claims_without_data_and_single_pair():
    t = res.claims([])
    assert {r[-1] for r in t.rows} == {"no data"}
    one = [evaluation("SSPE-lc", "can", 0, {"SSPE-lc": 60.0}),
           evaluation("SSPE-rp", "can", 0, {"SSPE-rp": 50.0})]
    row = res.claims(one).row("pairs beat single vectors")
    assert row["seeds x objects"] == "1 x 1" and row["verdict"] == "inconclusive"  # one seed: no interval


def test_verdict_rules():
    assert res.verdict(None) == "no data"
    assert res.verdict(res.Estimate.of([1.0, 1.1, 0.9])) == "reproduced"
    assert res.verdict(res.Estimate.of([-1.0, -1.1, -0.9])) == "not reproduced"
    assert res.verdict(res.Estimate.of([-1.0, 2.0, 0.5])) == "inconclusive"


def test_claims_one_row_per_setting():
    a = ablation_results({"SSPE-lc": 7.0, "SSPE-rp": 5.0})
    b = copy.deepcopy(a)
    for r in b:
        r["config"]["preset"] = "tiny"
    t = res.claims(a + b)
    settings = [r[2] for r in t.rows if r[0] == "pairs beat single vectors"]
    assert settings == ["synthetic-cpu/test_lmo/cpu", "synthetic-cpu/test_lmo/tiny"]


def test_duplicate_results_rejected():
    r = evaluation("SSPE-lc", "can", 0, {"SSPE-lc": 60.0})
    with pytest.raises(ValueError, match="two results for synthetic-cpu/test_lmo/cpu SSPE-lc/SSPE-lc can seed 0"):
        res.table2([r, copy.deepcopy(r)])


def test_a_labelled_study_size_is_its_own_setting():
    base = ablation_results({"SSPE-m": 5.0, "SSPE-r": 5.0, "SSPE-rp": 5.5, "SSPE-lc": 7.0, "SSPE-ours": 4.0})
    longer = copy.deepcopy(base)
    for r in longer:
        r["experiment"] = {"label": "8000 steps"}
    assert res.preset_label(res.from_json(base[0])) == base[0]["config"]["preset"]
    assert res.preset_label(res.from_json(longer[0])) == f"{base[0]['config']['preset']} [8000 steps]"
    tables = res.table2(base + longer)  # same objects and seeds: two settings, two tables, no clash
    assert len(tables) == 2 and sum("preset cpu [8000 steps]" in t.title for t in tables) == 1


def test_an_oracle_window_evaluation_is_its_own_setting():
    base = ablation_results({"SSPE-m": 5.0, "SSPE-r": 5.0, "SSPE-rp": 5.5, "SSPE-lc": 7.0, "SSPE-ours": 4.0})
    oracle = copy.deepcopy(base)
    for r in oracle:
        r["evaluation"] = {"window": "gt"}
        r["experiment"] = {"label": "6000 steps"}
    preset = base[0]["config"]["preset"]
    assert res.preset_label(res.from_json({**base[0], "evaluation": {"window": "pred"}})) == preset
    assert res.preset_label(res.from_json(oracle[0])) == f"{preset} [6000 steps; oracle window]"
    tables = res.table2(base + oracle)  # same models: two settings, two tables, no clash
    assert len(tables) == 2 and sum("[6000 steps; oracle window]" in t.title for t in tables) == 1


def test_a_results_file_that_is_not_utf8_is_named(tmp_path):
    """Issue 13, item 5: UnicodeDecodeError named no file."""
    path = tmp_path / "r.json"
    path.write_bytes(b'{"schema": "\xe9"}')
    with pytest.raises(ValueError, match=f"{path}: not UTF-8 text"):
        res.load_results(path)


def test_a_comparison_with_both_sides_at_the_floor_gets_no_verdict():
    # lc beats rp by 1 point in every pair, but both stay below the floor: no verdict
    low = [evaluation(v, o, s, {v: value + 0.1 * s}) for o in OBJS for s in SEEDS
           for v, value in (("SSPE-lc", 3.0), ("SSPE-rp", 2.0))]
    row = res.claims(low).row("pairs beat single vectors")
    assert row["our effect"].ci_low > 0 and row["verdict"] == res.AT_THE_FLOOR
    high = [evaluation(v, o, s, {v: value + 0.1 * s}) for o in OBJS for s in SEEDS
            for v, value in (("SSPE-lc", res.FLOOR_RECALL + 1.0), ("SSPE-rp", 2.0))]
    assert res.claims(high).row("pairs beat single vectors")["verdict"] == "reproduced"  # one side above it


def test_seed_differences_average_over_objects_first_then_the_seeds_are_the_replicates():
    rng = np.random.default_rng(3)
    a_arr, b_arr = rng.uniform(0, 50, (4, 3)), rng.uniform(0, 50, (4, 3))  # (objects, seeds)
    a = {f"o{i}": {s: float(a_arr[i, s]) for s in range(3)} for i in range(4)}
    b = {f"o{i}": {s: float(b_arr[i, s]) for s in range(3)} for i in range(4)}
    b["o3"].pop(2)  # one object misses a seed: that seed averages over the other three
    per_seed, n_objects = res.seed_differences(a, b)
    diff = a_arr - b_arr
    expected = [diff[:, 0].mean(), diff[:, 1].mean(), diff[:3, 2].mean()]
    assert per_seed == pytest.approx(expected) and n_objects == 4
    est = res.Estimate.of(per_seed)
    assert est.n == 3  # the interval is over the 3 seeds, not the 11 pairs
    # pairs whose difference is not finite are left out (the median-error claims)
    inf = {"o0": {0: math.inf, 1: 1.0}}
    assert res.seed_differences(inf, {"o0": {0: 1.0, 1: 0.5}}) == ([0.5], 1)


# ---------------------------------------------------------------------------------------------
# typed results
# ---------------------------------------------------------------------------------------------
def test_typed_results_round_trip_with_extra_and_optional_keys():
    payload = evaluation("SSPE-ours", "can", 0, {"SSPE-ours": 80.0, res.VOTING: 70.0})
    payload["evaluation"] = {"window": "gt"}
    payload["methods"][res.VOTING]["summary"]["time_breakdown_s"] = {"network": 0.5}
    payload["methods"][res.VOTING]["per_image"][0]["time_network_s"] = 0.25
    payload["provenance"]["git"] = {"commit": "abc", "dirty": False}
    payload["methods"][res.VOTING]["summary"]["diameter_mm"] = 120.0
    r = res.from_json(payload)
    assert isinstance(r, res.Evaluation) and r.kind == "evaluation"
    assert r.methods[res.VOTING].summary.extra == {"time_breakdown_s": {"network": 0.5}}
    assert r.methods[res.VOTING].per_image[0].extra == {"time_network_s": 0.25}
    assert r.methods["SSPE-ours"].summary.diameter_mm is None and r.evaluation == {"window": "gt"}
    assert r.methods[res.VOTING].summary.diameter_mm == 120.0
    assert r.provenance.git["commit"] == "abc" and r.provenance.hardware is None
    assert r.to_json() == payload  # nothing added, nothing lost
    assert res.evaluation_window(r) == "gt"
    s = res.from_json(study("can", 0, 0.4, 0.2))
    assert isinstance(s, res.StudyResult) and s.payload["silhouette"]["SSPE-ours"] == 0.4
    assert s.variant is None and s.to_json() == study("can", 0, 0.4, 0.2)
    empty = _method(0.0, n=0, n_invalid=0)  # no test image: an empty list, not a tuple
    assert res.Method.from_json(empty).to_json() == empty


def test_typed_results_are_read_by_a_plain_dict_walk_too():
    """Attribute access and the JSON's keys agree on every committed file (a plain loop)."""
    from pathlib import Path

    folder = Path(__file__).resolve().parents[1] / "book" / "results"
    files = sorted(p for p in folder.rglob("*.json") if json.loads(p.read_text()).get("schema", "")
                   .startswith("sspe-results"))[::10]
    assert files
    for path in files:
        raw, r = res.upgrade(json.loads(path.read_text())), res.load_results(path)
        assert r.to_json() == raw, path
        for name, m in (raw.get("methods") or {}).items():
            assert r.methods[name].summary.add_recall == m["summary"]["add_recall"]
            assert [x.add_error_mm for x in r.methods[name].per_image] == [x["add_error_mm"] for x in m["per_image"]]


def test_as_results_checks_what_it_is_given(tmp_path):
    payload = evaluation("SSPE-ours", "can", 0, {"SSPE-ours": 80.0})
    typed = res.as_results([payload, res.from_json(study("can", 0, 0.4, 0.2))])
    assert [r.kind for r in typed] == ["evaluation", "study"]
    assert [r.kind for r in res.as_results(typed, "study")] == ["study"]
    with pytest.raises(TypeError, match=r"results\[1\]: expected a typed result"):
        res.as_results([payload, 3])
    with pytest.raises(TypeError, match="one result payload"):
        res.as_results(payload)
    with pytest.raises(ValueError, match=r"results\[0\]: missing key 'seed'"):
        res.as_results([{k: v for k, v in payload.items() if k != "seed"}])
    with pytest.raises(ValueError, match="expected kind"):
        res.as_results([], "other")


def test_the_schema_is_read_from_the_dataclasses():
    """The keys validate_results checks come from the typed results' fields; written out by hand
    here, they are the schema of the module docstring."""
    from sspe.results.schema import _spec

    num, opt = "number", "number or None"
    assert _spec(res.Summary, False) == {
        "add_recall": num, "proj2d_recall": opt, "metric": "str", "n_images": "int", "n_invalid": "int",
        "mean_rot_err_deg": opt, "mean_trans_err_mm": opt, "time_per_image_s": opt}
    assert _spec(res.Summary, True) == {"diameter_mm": num, "diameter_source": "str", "add_threshold": num,
                                        "proj2d_threshold_px": num, "ar_mssd": num, "ar_mspd": num,
                                        "ar_mssd_mspd": num, "ar_vsd": num, "ar_bop": num}
    assert _spec(res.ImageRecord, True) == {"depth_err_mm": num, "lateral_err_mm": num, "mssd_mm": num,
                                            "mspd_px": num, "R_est": "list", "t_est_mm": "list", "score": num,
                                            "vsd": "list"}
    assert _spec(res.ImageRecord, False) == {
        "scene_id": "int", "im_id": "int", "gt_id": "int", "visib_fract": opt, "add_error_mm": opt,
        "proj2d_px": opt, "rot_err_deg": opt, "trans_err_mm": opt, "valid": "bool"}
    ident = {"variant": "str", "object": "str", "obj_id": "int", "dataset": "str", "split": "str", "seed": "int"}
    assert _spec(res.Evaluation, False) == {**ident, "config": "dict", "methods": "dict", "provenance": "dict"}
    assert _spec(res.StudyResult, True) == {**ident, "experiment": "dict"}
    assert _spec(res.Provenance, False) == {"command": "str", "date": "str", "wall_time_s": num}
    bad = evaluation("SSPE-ours", "can", 0, {"SSPE-ours": 80.0})
    with pytest.raises(ValueError, match="bad key 'experiment': expected dict"):
        res.validate_results({**bad, "experiment": "study_a"})
    with pytest.raises(ValueError, match="bad key 'provenance.git': expected dict"):
        res.validate_results({**bad, "provenance": {**bad["provenance"], "git": "abc"}})

"""Tests of sspe.experiments.summary on hand-made result payloads."""

import math

import numpy as np
import pytest

from sspe.experiments.summary import error_claims, error_table, median_error_pct
from sspe.results import SCHEMA, Method, as_results, validate_results

DIAMETER = 100.0


def method(errors):
    records = [{"scene_id": 2, "im_id": i, "gt_id": 0, "visib_fract": 1.0,
                "add_error_mm": None if e is None else float(e), "proj2d_px": None, "rot_err_deg": None,
                "trans_err_mm": None, "valid": e is not None} for i, e in enumerate(errors)]
    ok = [e for e in errors if e is not None]
    summary = {"add_recall": 100.0 * sum(e < 10 for e in ok) / len(errors), "proj2d_recall": None,
               "metric": "ADD", "n_images": len(errors), "n_invalid": len(errors) - len(ok),
               "mean_rot_err_deg": None, "mean_trans_err_mm": None, "time_per_image_s": None,
               "diameter_mm": DIAMETER}
    return {"summary": summary, "per_image": records}


def payload(variant, obj, seed, errors, voting=None, split="test_lmo", config=None):
    methods = {variant: method(errors)}
    if voting is not None:
        methods["voting"] = method(voting)
    return validate_results({
        "schema": SCHEMA, "kind": "evaluation", "variant": variant, "object": obj, "obj_id": 1,
        "dataset": "synthetic-cpu-simulated", "split": split, "seed": seed, "config": config or {"preset": "cpu"},
        "methods": methods, "provenance": {"command": "c", "date": "d", "wall_time_s": 0.0}})


def median(errors):
    """median_error_pct of a method result with these per-image errors."""
    return median_error_pct(Method.from_json(method(errors)))


def test_median_error_pct_counts_failures_as_infinite():
    assert median([10.0, 30.0, 20.0]) == pytest.approx(20.0)
    assert median([10.0, None, 20.0]) == pytest.approx(20.0)
    assert math.isinf(median([10.0, None, None]))
    with pytest.raises(ValueError, match="diameter"):
        bad = method([1.0])
        del bad["summary"]["diameter_mm"]
        median_error_pct(Method.from_json(bad))


@pytest.fixture
def results():
    out = []
    for seed in range(3):
        for obj, base in (("can", 40.0), ("glue", 60.0)):
            # SSPE-lc is 5 points better than SSPE-rp everywhere; SSPE-ours = SSPE-lc + noise
            out.append(payload("SSPE-rp", obj, seed, [base + seed, base + 10 + seed, base + 20 + seed]))
            out.append(payload("SSPE-lc", obj, seed, [base - 5 + seed, base + 5 + seed, base + 15 + seed]))
            out.append(payload("SSPE-ours", obj, seed, [base + seed, None, None], voting=[1.0, 2.0, 3.0]))
    return out


def test_error_table_cells(results):
    t = error_table(results, "occluded")
    assert t.columns[0] == "object" and len(t.columns) == 5  # rp, lc, ours, voting
    assert t.title.endswith("(occluded; synthetic-cpu-simulated/test_lmo/cpu)")  # one setting: in the caption
    row = t.row("can")
    rp = row["SSPE-rp"]
    assert rp.mean == pytest.approx(np.mean([50.0, 51.0, 52.0])) and rp.n == 3
    assert row["SSPE-ours"] is None  # infinite medians
    assert row["voting"].mean == pytest.approx(2.0)
    avg = t.row("average")["SSPE-lc"]
    assert avg.mean == pytest.approx(np.mean([(45 + s + 65 + s) / 2 for s in range(3)]))
    assert error_table(results, "linemod").rows == [["average"]]
    # two presets of one dataset/split: the preset names the columns
    other = [{**r, "config": {**r["config"], "preset": "tiny"}} for r in results]
    both = error_table(results + other, "occluded")
    assert "SSPE-rp (cpu)" in both.columns and "SSPE-rp (tiny)" in both.columns
    assert both.title.endswith("(occluded; synthetic-cpu-simulated/test_lmo)")
    with pytest.raises(ValueError, match="part"):
        error_table(results, "all")


def test_error_claims(results):
    t = error_claims(results)
    rows = {r[0]: r for r in t.rows}
    pairs = rows["pairs beat single vectors"]
    assert pairs[1] == "SSPE-rp − SSPE-lc" and pairs[3].mean == pytest.approx(5.0) and pairs[4] == "3 x 2"
    assert pairs[3].std == pytest.approx(0.0) and pairs[5] == "reproduced"  # the interval is [5, 5]
    assert rows["the triplet term helps"][5] == "no data"  # SSPE-ours' medians are infinite
    assert rows["stronger masking helps"][5] == "no data"


def test_error_claims_reads_the_papers_pvnet_as_voting():
    """The headline claim names the paper's two-stage PVNet; our files key it "voting"."""
    files = [payload("SSPE-ours", obj, seed, [10.0, 20.0, 30.0], voting=[1.0, 2.0, 3.0])
             for seed in range(2) for obj in ("can", "glue")]
    row = {r[0]: r for r in error_claims(files).rows}["ours beats two-stage PVNet on the occluded set"]
    assert row[1] == "PVNet − SSPE-ours" and row[4] == "2 x 2"
    want = median([1.0, 2.0, 3.0]) - median([10.0, 20.0, 30.0])
    assert row[3].mean == pytest.approx(want) and want < 0 and row[5] == "not reproduced"


def test_training_curve_bins_leave_out_the_steps_without_a_term():
    from sspe.experiments.study_b import _bin_means

    values = np.array([np.nan, np.nan, np.nan, 1.0, 3.0, 5.0, 7.0])
    starts = np.arange(0, len(values), 3)
    expected = []
    for a in starts:  # plain loop
        v = [x for x in values[a:a + 3] if x == x]
        expected.append(round(sum(v) / len(v), 6) if v else None)
    assert _bin_means(values, starts) == expected == [None, 3.0, 7.0]


def test_option_rows_name_their_own_effect_where_the_study_labels_do_not_fit():
    from sspe.experiments import study_d
    from sspe.results import Estimate

    row = study_d.OPTIONS["mining=hardest"]
    assert row.labels == ("batch-hard better", "random (default) better")  # not "code better"
    up, down, flat = Estimate.of([1.0, 1.1, 0.9]), Estimate.of([-1.0, -1.1, -0.9]), Estimate.of([-1.0, 1.0])
    assert study_d._effect(up, True, row.labels) == "batch-hard better"
    assert study_d._effect(down, True, row.labels) == "random (default) better"
    assert study_d._effect(down, False, row.labels) == "batch-hard better"  # lower error is better
    assert study_d._effect(flat, True, row.labels) == "no detectable difference"
    assert study_d._effect(Estimate.of([1.0]), True, row.labels) == "–"


def _evaluation(variant, obj, seed, split, recalls, config=None):
    """An evaluation payload whose methods have these ADD(-S) recalls (%)."""
    r = payload(variant, obj, seed, [1.0], voting=[1.0], split=split, config=config)
    for name, recall in recalls.items():
        r["methods"][name]["summary"]["add_recall"] = recall
    return r


def test_bottom_line_rows_from_the_files():
    from sspe.experiments.summary import bottom_line, object_average
    from sspe.results import Table

    files = []
    for obj, base in (("can", 60.0), ("duck", 40.0)):
        for seed in (0, 1):
            for split, drop in (("test_lm", 0.0), ("test_lmo", 20.0)):
                for variant, off in (("SSPE-m", 0.0), ("SSPE-ours", 5.0)):
                    files.append(_evaluation(variant, obj, seed, split,
                                             {variant: base - drop + off + seed, "voting": base - drop + 30.0}))
    avg = object_average(files, "test_lm", lambda r: [r.variant])
    # the loop: per object the mean over seeds, then the mean over objects
    assert avg["SSPE-ours"] == pytest.approx(np.mean([np.mean([60 + 5 + s for s in (0, 1)]),
                                                     np.mean([40 + 5 + s for s in (0, 1)])]))
    claims = Table("c", ["claim", "verdict"], [["pairs beat single vectors", "reproduced"],
                                               ["ours beats two-stage PVNet on the occluded set", "not reproduced"]])
    metrics = {"n_images": 100, "split": "test_lm", "head_add_recall": 6.0, "add_recall": 1.0, "mask_iou": 0.68,
               "angle_deg": 17.4}
    t = bottom_line(files, [], claims, metrics)
    assert len(t.rows) == 5
    heads = t.rows[0]
    assert "best head SSPE-ours 55.5 %" in heads[1] and "voting 80.0 %" in heads[1] and heads[2].startswith("learned")
    assert t.rows[1][1:] == ["not measured", "open"]
    assert t.rows[2][2] == "1 of 4 reproduced" and t.rows[3][2] == "not reproduced"
    assert t.rows[4][2] == "open: voting below 20 %" and "head 6.0 %" in t.rows[4][1]
    # the variants' export records: the heads and voting on test_lm through the pipeline
    records = [{"variant": v, "object": "holepuncher", "metrics": {"all_test_lm": {"head_add_recall": h,
                                                                                   "add_recall": a}}}
               for v, h, a in (("SSPE-r", 11.0, 1.0), ("SSPE-ours", 15.0, 0.0))]
    six = bottom_line(files, [], claims, metrics, records)
    assert len(six.rows) == 6 and six.rows[:5] == t.rows
    assert six.rows[5][1] == "SSPE-ours 15.0 %, SSPE-r 11.0 %; voting on the same networks' fields at most 1.0 %"
    assert six.rows[5][2] == "every head above voting; ranking open (one network per variant, holepuncher)"
    assert bottom_line(files, [], claims, metrics, records[:1]).rows[5][1:] == ["one variant trained", "open"]
    records[0].update(step=12000, training={"total_steps": 16000})  # a run stopped before its end says so
    assert bottom_line(files, [], claims, metrics, records).rows[5][1].endswith("(SSPE-r at step 12000 of 16000)")
    # a regeneration with another head: its row, and the first head on the same cells beside it
    from sspe.config import HEADS

    assert heads[0] == "Do the pose heads learn? (Study A, cpu, pixels head: simulated fields)"
    new = [_evaluation(r.variant, r.object, r.seed, r.split,
                       {m: v.summary.add_recall + 10.0 for m, v in r.methods.items()}, config=HEADS["keypoints"])
           for r in as_results(files) if r.object == "can"]
    seven = bottom_line(files, [], claims, metrics, records, regenerated=new)
    assert seven.rows[:2] == t.rows[:2] and seven.rows[3:] == bottom_line(files, [], claims, metrics, records).rows[2:]
    label, said, _ = seven.rows[2]
    assert label == "With the keypoints head? (Study A regenerated so far: 2 of 24 cells)"
    assert said.startswith("test_lm: best head SSPE-ours 75.5 %, voting 100.0 %")
    assert "(the pixels head on the same cells: test_lm: best head SSPE-ours 65.5 %, voting 90.0 %" in said


def test_one_reading_per_claim_from_the_two_verdicts():
    from sspe.experiments.summary import claim_readings
    from sspe.results import AT_THE_FLOOR, Table
    from sspe.results import combine_verdicts as reading

    assert reading("reproduced", "reproduced") == "reproduced"
    assert reading("not reproduced", "not reproduced") == "not reproduced"
    assert reading("inconclusive", "inconclusive") == "inconclusive"
    assert reading("not reproduced", "reproduced") == "contradictory: the two metrics disagree"
    assert reading("inconclusive", "reproduced") == "weakly reproduced: one metric reproduced, the other inconclusive"
    assert reading("not reproduced", "inconclusive").startswith("weakly not reproduced")
    assert reading(AT_THE_FLOOR, "reproduced") == "reproduced (one metric)"
    assert reading("no data", "no data") == "no data"
    recall = Table("r", ["claim", "c", "setting", "verdict"], [["a", "x", "s1", "reproduced"],
                                                                ["b", "x", "s1", "inconclusive"]])
    error = Table("e", ["claim", "c", "setting", "verdict"], [["a", "x", "s1", "inconclusive"],
                                                               ["b", "x", "s1", "reproduced"],
                                                               ["c", "x", "s2", "no data"]])
    t = claim_readings(recall, error)
    assert [r[:4] for r in t.rows] == [["a", "s1", "reproduced", "inconclusive"],
                                       ["b", "s1", "inconclusive", "reproduced"], ["c", "s2", "no data", "no data"]]
    assert t.rows[0][4].startswith("weakly reproduced") and t.rows[2][4] == "no data"


def test_head_change_table_pairs_the_cells_both_heads_hold():
    from sspe.config import HEADS
    from sspe.experiments.summary import head_change_table, head_of
    from sspe.results import as_results

    before, after = [], []
    for seed in range(3):
        for k, obj in enumerate(("can", "glue", "ape")):
            # recall = share of errors < 10: before 1/4 (25 %) everywhere, after 2/4 or 3/4 by seed
            before.append(payload("SSPE-r", obj, seed, [1, 20, 30, 40], voting=[1, 1, 1, 40],
                                  config=HEADS["pixels"]))
            if obj != "ape":  # the regeneration has not reached ape yet
                after.append(payload("SSPE-r", obj, seed, [1, 2, 3 if seed else 30, 40], voting=[1, 1, 1, 40],
                                     config=HEADS["keypoints"]))
    assert {head_of(r) for r in as_results(before)} == {"pixels"}
    assert {head_of(r) for r in as_results(after)} == {"keypoints"}
    table = head_change_table(before, after, "test_lmo")
    row = table.row("SSPE-r")
    assert row["cells"] == 6 and row["objects"] == "can, glue"  # ape has no pair
    assert row["pixels head %"] == 25.0
    want = np.mean([50.0, 75.0, 75.0])  # per object the mean over seeds, then over objects
    assert row["keypoints head %"] == pytest.approx(round(want, 1))
    diffs = [25.0, 50.0, 50.0]  # per seed: after - before
    assert row["difference"].mean == pytest.approx(np.mean(diffs)) and row["difference"].n == 3
    assert table.row("voting")["difference"].mean == 0.0
    with pytest.raises(ValueError, match="one pose head"):
        head_change_table(before + after, after, "test_lmo")
    with pytest.raises(ValueError, match="one pose head on test_lm, got none"):
        head_change_table(before, after, "test_lm")

"""Tests of sspe.viz.results: the results chapter's figures and tables, on hand-made result files
whose recalls, curves and bins are known, each checked against a plain recount."""

import matplotlib

matplotlib.use("Agg")

import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402
import pytest  # noqa: E402
from pathlib import Path  # noqa: E402

from sspe.provenance import provenance  # noqa: E402
from sspe.results import SCHEMA, Provenance, StudyResult, Table, from_json, write_results  # noqa: E402
from sspe.viz import results as V  # noqa: E402

DIAMETER = 100.0
PROVENANCE = Provenance(command="test", date="2026-01-01T00:00:00+00:00", wall_time_s=0.0)


@pytest.fixture(autouse=True)
def close_figures():
    yield
    plt.close("all")


def _method(errors, visib):
    recs = [{"scene_id": 1, "im_id": i, "gt_id": 0, "visib_fract": v, "add_error_mm": e, "proj2d_px": None,
             "rot_err_deg": None if e is None else 1.0, "trans_err_mm": None, "valid": e is not None}
            for i, (e, v) in enumerate(zip(errors, visib))]
    hits = sum(e is not None and e < 0.1 * DIAMETER for e in errors)
    return {"summary": {"add_recall": 100 * hits / len(errors), "proj2d_recall": None, "metric": "ADD",
                        "n_images": len(errors), "n_invalid": sum(e is None for e in errors),
                        "mean_rot_err_deg": 1.0, "mean_trans_err_mm": None, "time_per_image_s": None,
                        "diameter_mm": DIAMETER, "add_threshold": 0.1},
            "per_image": recs}


def _payload(variant, obj, split, seed, head_errors, vote_errors, visib):
    prov = {**provenance("python -m sspe.experiments a --test"), "wall_time_s": 1.0}
    return {"schema": SCHEMA, "kind": "evaluation", "variant": variant, "object": obj, "obj_id": 1,
            "dataset": "synthetic-test-simulated", "split": split, "seed": seed, "config": {"preset": "tiny"},
            "methods": {variant: _method(head_errors, visib), "voting": _method(vote_errors, visib)},
            "experiment": {"training": {"wall_time_s": 120.0}}, "provenance": prov}


VISIB = [0.1, 0.3, 0.6, 0.9]


@pytest.fixture
def results():
    out = []
    for seed in (0, 1):
        for obj, shift in (("ape", 0.0), ("can", 20.0)):
            # head: hits where error < 10 mm; seed 1 loses one more hit on ape
            head = [5.0 + shift, 50.0, None, 8.0 + (5.0 if seed and obj == "ape" else 0.0)]
            out.append(_payload("SSPE-r", obj, "test_lmo", seed, head, [1.0, 2.0, 30.0, 3.0], VISIB))
            out.append(_payload("SSPE-ours", obj, "test_lmo", seed, [1.0, 1.0, 1.0, 200.0], [1.0, 2.0, 30.0, 3.0],
                                VISIB))
    return out


def test_load_study_reads_a_folder_and_names_the_command_when_absent(tmp_path, results):
    with pytest.raises(FileNotFoundError, match="make results-b"):
        V.load_study(tmp_path, "study_b")
    with pytest.raises(FileNotFoundError, match="make results-a-long"):
        V.load_study(tmp_path, "study_a", "cpu-long")
    folder = tmp_path / "study_a" / "cpu"
    folder.mkdir(parents=True)
    with pytest.raises(FileNotFoundError, match="make results-a"):
        V.load_study(tmp_path, "study_a")
    for i, r in enumerate(results):
        write_results(folder / f"r{i}.json", r)
    assert len(V.load_study(tmp_path, "study_a")) == len(results)


def test_variant_recalls_match_a_recount(results):
    rec = V.variant_recalls(results, "test_lmo", ["SSPE-r", "SSPE-ours"])
    assert list(rec) == ["SSPE-r", "SSPE-ours", "voting"]
    # SSPE-r errors (mm, hit below 10): ape seed 0 (5, 50, -, 8) 2/4, can (25, 50, -, 8) 1/4: mean
    # 37.5 %; seed 1: ape (5, 50, -, 13) 1/4, can 1/4: 25 %
    assert rec["SSPE-r"] == {0: pytest.approx(37.5), 1: pytest.approx(25.0)}
    assert rec["SSPE-ours"] == {0: pytest.approx(75.0), 1: pytest.approx(75.0)}
    assert rec["voting"] == {0: pytest.approx(75.0), 1: pytest.approx(75.0)}
    only_can = V.variant_recalls(results, "test_lmo", ["SSPE-r"], objects=["can"])
    assert only_can["SSPE-r"] == {0: 25.0, 1: 25.0}
    with pytest.raises(ValueError, match="split"):
        V.variant_recalls(results, "test_lm", ["SSPE-r"])
    with pytest.raises(ValueError, match="list of typed results"):
        V.variant_recalls("folder", "test_lmo", ["SSPE-r"])


def test_error_curves_pool_and_sort_with_failures_infinite(results):
    curves = V.error_curves(results, "test_lmo", ["SSPE-r", "SSPE-ours"])
    assert set(curves) == {"SSPE-r", "SSPE-ours", "voting"}
    loop = sorted(np.inf if e is None else e / DIAMETER
                  for r in results if r["variant"] == "SSPE-r"
                  for e in (x["add_error_mm"] for x in r["methods"]["SSPE-r"]["per_image"]))
    np.testing.assert_array_equal(curves["SSPE-r"], loop)
    assert len(curves["voting"]) == 16  # voting from the first variant's files only
    ax = V.plot_error_cdf(curves)
    assert ax.get_xscale() == "log" and len(ax.get_lines()) == 4  # three curves and the threshold
    with pytest.raises(ValueError, match="non-empty"):
        V.plot_error_cdf({"x": np.array([])})


def test_plot_visibility_draws_every_method_of_the_file(results):
    from sspe.experiments.visibility import by_visibility

    bins = by_visibility(results, "test_lmo", (0, 0.5, 1.0))
    study = {"payload": {"bins": bins, "edges": [0, 0.5, 1.0]}}
    fig = V.plot_visibility(study, methods=["SSPE-r", "voting"], title="t")
    top, bottom = fig.axes[0], fig.axes[1]
    assert top.get_ylim() == (0.0, 100.0) and bottom.get_yscale() == "linear"  # no translation errors recorded
    for rows in bins.values():
        for b in rows:
            b["median_trans_pct"] = 3.0
    assert V.plot_visibility(study).axes[1].get_yscale() == "log"
    np.testing.assert_allclose(top.get_lines()[0].get_ydata(), [b["recall"] for b in bins["SSPE-r"]])
    assert top.get_lines()[1].get_linestyle() == "--"  # voting dashed
    assert [t.get_text() for t in fig.legends[0].get_texts()] == ["SSPE-r", "voting"]
    with pytest.raises(ValueError, match="visibility study file"):
        V.plot_visibility({"payload": {"edges": [0, 1]}})
    with pytest.raises(ValueError, match=r"\['SSPE-x'\] are not in the visibility file"):
        V.plot_visibility(study, methods=["SSPE-x"])


def test_plot_variant_recalls_and_tables(results):
    rec = V.variant_recalls(results, "test_lmo", ["SSPE-r", "SSPE-ours"])
    ax = V.plot_variant_recalls(rec, paper={"SSPE-r": 57.6, "SSPE-ours": 59.6}, title="t")
    assert [t.get_text() for t in ax.get_xticklabels()] == ["SSPE-r", "SSPE-ours", "voting"]
    with pytest.raises(ValueError, match="at least one"):
        V.plot_variant_recalls({})
    table = V.provenance_table({"A": results})
    assert isinstance(table, Table) and table.rows[0][1] == len(results) and table.rows[0][-1].endswith(" CPUs")
    assert table.rows[0][4] == "0, 1"
    with pytest.raises(ValueError, match="no results"):
        V.provenance_table({"A": []})
    e2e = V.end_to_end_table(results)
    assert len(e2e.rows) == len(results) and e2e.rows[0][-1] == pytest.approx(2.0)
    row = next(r for r in e2e.rows if r[0] == "ape" and r[1] == "SSPE-r" and r[3] == 0)
    assert row[4] == 50.0 and row[5] == 75.0


def test_plot_training_curves_draws_one_line_per_model_and_term():
    def study(name, **keys):
        return StudyResult(study=name, config={}, provenance=PROVENANCE, **keys)

    curves = [study("training_curve", object=o, variant=v,
                    payload={"every": 10, "step": [9, 19], "seg": [0.5, 0.1], "vector": [0.6, 0.4]})
              for o in ("ape", "can") for v in ("SSPE-r", "SSPE-ours")]
    fig = V.plot_training_curves(curves + [study("other", payload={})], terms=("seg", "vector"))
    assert len(fig.axes) == 2 and all(len(ax.get_lines()) == 4 for ax in fig.axes)
    with pytest.raises(ValueError, match="training-curve"):
        V.plot_training_curves([study("other", payload={})])


def test_variants_table_reads_export_records():
    import json

    from sspe.export import read_record

    shipped = read_record(Path(__file__).resolve().parents[2] / "book" / "models" / "holepuncher_SSPE-ours.pt")
    other = json.loads(json.dumps(shipped))
    other["variant"] = "SSPE-r"
    other["metrics"]["all_test_lm"]["head_add_recall"] = 7.0
    t = V.variants_table([shipped, other])
    assert [r[:2] for r in t.rows] == [["SSPE-ours", "test_lm"], ["SSPE-ours", "test_lmo"], ["SSPE-r", "test_lm"],
                                       ["SSPE-r", "test_lmo"]]
    lm = shipped["metrics"]["all_test_lm"]
    assert t.rows[0][2:] == [lm["n_images"], lm["head_add_recall"], lm["add_recall"],
                             lm["oracle_window"]["head_add_recall"], lm["oracle_window"]["add_recall"],
                             lm["angle_deg"], lm["mask_iou"],
                             f"{shipped['step']} / {shipped['training']['total_steps']}"]
    assert t.rows[2][3] == 7.0
    with pytest.raises(ValueError, match="export records"):
        V.variants_table([{"variant": "x"}])
    fig = V.plot_variant_curves([shipped, other])
    lines = fig.axes[1].get_lines()
    assert [ln.get_label() for ln in lines] == ["SSPE-ours", "SSPE-r"]
    assert list(lines[0].get_ydata()) == [p["oracle_window"]["head_add_recall"] for p in shipped["curve"]
                                          if "oracle_window" in p]
    with pytest.raises(ValueError, match="learning curve"):
        V.plot_variant_curves([{"variant": "x"}])
    plt.close("all")


def test_window_table_averages_seeds_per_window_like_a_loop(results):
    import copy

    from sspe.results import evaluation_window

    files = []
    for r in results:  # each file twice: through the pipeline, and in the oracle window 10 points higher
        gt = copy.deepcopy(r)
        gt["evaluation"] = {**gt.get("evaluation", {}), "window": "gt"}
        for m in gt["methods"].values():
            m["summary"]["add_recall"] += 10.0
        files += [r, gt]
    assert {evaluation_window(from_json(f)) for f in files} == {"pred", "gt"}
    assert evaluation_window(from_json({k: v for k, v in results[0].items() if k != "evaluation"})) == "pred"
    t = V.window_table(files, "test_lmo")
    obj, variant = "ape", "SSPE-r"
    row = next(x for x in t.rows if x[:2] == [obj, variant])
    mine = [r for r in results if (r["object"], r["variant"], r["split"]) == (obj, variant, "test_lmo")]
    head = [r["methods"][variant]["summary"]["add_recall"] for r in mine]
    vote = [r["methods"]["voting"]["summary"]["add_recall"] for r in mine]
    fmt = lambda v: f"{np.mean(v):.1f}" + (f" [{min(v):.0f}–{max(v):.0f}]" if len(v) > 1 else "")  # noqa: E731
    assert row[2:] == [len(mine), fmt(head), fmt(vote), fmt([h + 10 for h in head]), fmt([v + 10 for v in vote])]
    with pytest.raises(ValueError, match="split 'nope'"):
        V.window_table(files, "nope")


def test_field_sweep_recalls_and_plot(results):
    """The sweep: one variant_recalls per level, a line per method through the seed means."""
    from sspe.viz.fields import plot_field_sweep, sweep_recalls

    worse = [dict(r, methods={k: _method([None if e is None else 3 * e for e in
                                          (x["add_error_mm"] for x in m["per_image"])], VISIB)
                              for k, m in r["methods"].items()}) for r in results]
    sweep = sweep_recalls({0.0: results, 2.0: worse}, "test_lmo", ["SSPE-r", "SSPE-ours"])
    assert set(sweep) == {"SSPE-r", "SSPE-ours", "voting"}
    for name in sweep:
        assert sweep[name][0.0] == V.variant_recalls(results, "test_lmo", ["SSPE-r", "SSPE-ours"])[name]
        assert sweep[name][2.0] == V.variant_recalls(worse, "test_lmo", ["SSPE-r", "SSPE-ours"])[name]
    ax = plot_field_sweep(sweep, title="t")
    lines = ax.get_lines()
    np.testing.assert_allclose(lines[0].get_ydata(), [np.mean(list(sweep["SSPE-r"][x].values())) for x in (0.0, 2.0)])
    assert lines[2].get_linestyle() == "--"  # voting
    assert [t.get_text() for t in ax.get_xticklabels()] == ["clean", "network"]
    with pytest.raises(ValueError, match="at least one field level"):
        sweep_recalls({}, "test_lmo", ["SSPE-r"])


def test_the_sweep_scales_read_their_simulator_from_the_level():
    import dataclasses

    from sspe.scale.studies import SCALES, SWEEP_LEVELS, SWEEP_OBJECTS
    from sspe.simulate import SIMULATORS, simulator_level

    assert SCALES[SWEEP_LEVELS[2.0]].simulator == SIMULATORS["network"]
    assert SCALES[SWEEP_LEVELS[0.0]].simulator == SIMULATORS["clean"] and SWEEP_LEVELS[1.0] == "cpu"
    assert SCALES["fields-1.5"].objects == SWEEP_OBJECTS and SCALES["fields-1.5"].label == "fields at level 1.5"
    assert dataclasses.replace(SCALES["tiny"], field_level=0.5).simulator == simulator_level(0.5)
    with pytest.raises(ValueError, match="level"):
        dataclasses.replace(SCALES["tiny"], field_level=3.0)


def test_make_results_sweep_runs_every_level_but_study_as_own():
    import re

    from sspe.scale.studies import SWEEP_LEVELS

    makefile = (Path(__file__).resolve().parents[2] / "Makefile").read_text()
    scales = re.search(r"^SWEEP_SCALES := (.*)$", makefile, re.M).group(1).split()
    assert scales == [name for level, name in SWEEP_LEVELS.items() if name != "cpu"]

"""Tests of sspe.experiments.visibility: the errors by visible fraction, against a plain recount of
hand-made evaluation files, and its command line."""

import json
import math

import numpy as np
import pytest

from sspe.experiments import visibility as V
from sspe.provenance import provenance
from sspe.results import SCHEMA, load_results, write_results

D = 100.0


def _records(errors, visib, trans):
    return [{"scene_id": 1, "im_id": i, "gt_id": 0, "visib_fract": v, "add_error_mm": e, "proj2d_px": None,
             "rot_err_deg": None if e is None else 2.0 * i, "trans_err_mm": None if e is None else t,
             "valid": e is not None, **({} if e is None else {"depth_err_mm": 0.8 * t, "lateral_err_mm": 0.6 * t})}
            for i, (e, v, t) in enumerate(zip(errors, visib, trans))]


def _method(errors, visib, trans):
    return {"summary": {"add_recall": 0.0, "proj2d_recall": None, "metric": "ADD", "n_images": len(errors),
                        "n_invalid": sum(e is None for e in errors), "mean_rot_err_deg": None,
                        "mean_trans_err_mm": None, "time_per_image_s": None, "diameter_mm": D,
                        "add_threshold": 0.1},
            "per_image": _records(errors, visib, trans)}


VISIB = [0.1, 0.3, 0.45, 0.7, 0.9, 1.0]


def _file(variant, obj, seed, head, vote, split="test_lmo"):
    trans = [5.0, 40.0, 9.0, 20.0, 3.0, 1.0]
    return {"schema": SCHEMA, "kind": "evaluation", "variant": variant, "object": obj, "obj_id": 1,
            "dataset": "synthetic-test-simulated", "split": split, "seed": seed, "config": {"preset": "tiny"},
            "methods": {variant: _method(head, VISIB, trans), "voting": _method(vote, VISIB, trans)},
            "provenance": {**provenance("python -m sspe.experiments a --test"), "wall_time_s": 1.0}}


@pytest.fixture
def files():
    out = []
    for seed in (0, 1):
        for obj in ("ape", "can"):
            out.append(_file("SSPE-r", obj, seed, [5.0, 50.0, None, 8.0 + seed, 12.0, 1.0],
                             [1.0, 2.0, 30.0, 3.0, 4.0, 5.0]))
            out.append(_file("SSPE-ours", obj, seed, [1.0, 1.0, 1.0, 200.0, None, 2.0],
                             [1.0, 2.0, 30.0, 3.0, 4.0, 5.0]))
    out.append(_file("SSPE-r", "ape", 0, [0.0] * 6, [0.0] * 6, split="test_lm"))  # another split: ignored
    return out


def _finite(values):
    m = float(np.median(values)) if values else math.inf
    return m if math.isfinite(m) else None


def _loop(files, method, edges):
    """A plain recount: per bin, the records, the hits and the medians (voting counted once per object-seed)."""
    seen, rows = set(), []
    bins = [{"n": 0, "hit": 0, "add": [], "trans": [], "depth": []} for _ in range(len(edges) - 1)]
    for f in files:
        if f["split"] != "test_lmo" or method not in f["methods"] or (f["object"], f["seed"]) in seen:
            continue
        if method == "voting":
            seen.add((f["object"], f["seed"]))
        for x in f["methods"][method]["per_image"]:
            b = next(i for i in range(len(edges) - 1)
                     if edges[i] <= x["visib_fract"] < edges[i + 1] or (i == len(edges) - 2 and x["visib_fract"] == 1))
            bins[b]["n"] += 1
            ok = x["valid"]
            bins[b]["hit"] += ok and x["add_error_mm"] < 10.0
            bins[b]["add"].append(x["add_error_mm"] if ok else math.inf)
            bins[b]["trans"].append(x["trans_err_mm"] if ok else math.inf)
            bins[b]["depth"].append(x["depth_err_mm"] if ok else math.inf)
    for b in bins:
        rows.append((b["n"], 100.0 * b["hit"] / b["n"] if b["n"] else None,
                     _finite(b["add"]),
                     _finite(b["trans"]), _finite(b["depth"])))
    return rows


@pytest.mark.parametrize("edges", [V.EDGES, V.COARSE_EDGES, (0.0, 1.0)])
def test_by_visibility_matches_a_loop(files, edges):
    pooled = V.by_visibility(files, "test_lmo", edges)
    assert set(pooled) == {"SSPE-r", "SSPE-ours", "voting"}
    for method in pooled:
        got = [(b["n"], b["recall"], b["median_add_pct"], b["median_trans_pct"], b["median_depth_pct"])
               for b in pooled[method]]
        want = _loop(files, method, edges)
        assert len(got) == len(want)
        for g, w in zip(got, want):
            assert g == pytest.approx(w), method
    # voting is in every file of an object and seed and is counted once: 4 object-seeds x 6 records
    assert sum(b["n"] for b in pooled["voting"]) == 24
    assert [b["lo"] for b in pooled["voting"]] == list(edges[:-1])


def test_by_visibility_counts_invalid_poses_as_failures(files):
    pooled = V.by_visibility(files, "test_lmo", (0.0, 0.5, 1.0))
    low = pooled["SSPE-r"][0]  # visib 0.1, 0.3, 0.45: errors 5, 50, invalid; 4 files each
    assert low["n"] == 12 and low["n_invalid"] == 4 and low["recall"] == pytest.approx(100 / 3)
    assert low["median_add_pct"] == 50.0  # median of (5, 50, inf) per file


def test_by_visibility_rejects_bad_input(files):
    with pytest.raises(ValueError, match="increasing bin edges"):
        V.by_visibility(files, "test_lmo", (0.5, 0.2))
    with pytest.raises(ValueError, match="increasing bin edges"):
        V.by_visibility(files, "test_lmo", (0.0, 1.5))
    with pytest.raises(ValueError, match="no evaluation file of split 'val'"):
        V.by_visibility(files, "val")
    bad = json.loads(json.dumps(files[0]))
    bad["methods"]["SSPE-r"]["summary"]["diameter_mm"] = None
    with pytest.raises(ValueError, match="diameter_mm"):
        V.by_visibility([bad], "test_lmo")


def test_the_command_writes_a_study_file_that_loads_and_tabulates(files, tmp_path, capsys):
    folder = tmp_path / "results"
    folder.mkdir()
    for i, f in enumerate(files):
        write_results(folder / f"{i:02d}.json", f)
    out = tmp_path / "vis" / "v.json"
    assert V.main(["--results", str(folder), "--split", "test_lmo", "--edges", "0,0.5,1", "--out", str(out)]) == 0
    study = load_results(out)
    assert study.kind == "study" and study.study == "visibility" and study.payload["files"] == 8
    assert study.payload["objects"] == ["ape", "can"] and study.payload["seeds"] == [0, 1]
    assert study.payload["bins"] == V.by_visibility(files, "test_lmo", (0.0, 0.5, 1.0))
    assert "sspe.experiments.visibility" in study.provenance.command
    t = V.table(study, methods=["voting"])
    assert [r[:3] for r in t.rows] == [["voting", "0.0-0.5", 12], ["voting", "0.5-1.0", 12]]
    for argv, message in ((["--results", str(folder), "--edges", "a,b", "--out", str(out)], "--edges"),
                          (["--results", str(tmp_path / "none"), "--out", str(out)], "does not exist"),
                          (["--results", str(folder), "--out", str(tmp_path / "v.txt")], ".json"),
                          (["--results", str(folder), "--out", str(folder / "v.json")], "inside the --results folder")):
        assert V.main(argv) == 2
        assert message in capsys.readouterr().err

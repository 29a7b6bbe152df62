"""Tests of sspe.experiments.evaluation: identical fields for every method, failures counted,
records and summaries in the sspe.results schema, against direct metric calls."""

import math

import numpy as np
import pytest
import torch

from sspe.config import make_config
from sspe.experiments.evaluation import (evaluate_heads, evaluate_voting, field_rng, head_inputs,
                                         method_result, simulated_fields)
from sspe.experiments.head_training import build_head
from sspe.experiments.instances import load_instances, load_object
from sspe.metrics import add, add_s
from sspe.results import SCHEMA, validate_results
from sspe.simulate import SimulatorConfig

CLEAN = SimulatorConfig(noise_deg=0.0, outlier_fraction=0.0, correlated_deg=0.0)


@pytest.fixture(scope="module")
def ape(tiny_bop_root):
    return load_object(tiny_bop_root, "test", "ape"), load_instances(tiny_bop_root, "test", "ape")


def head(m=8, seed=0):
    torch.manual_seed(seed)
    config = make_config("SSPE-ours", preset="tiny", **{"model.m_vectors": m, "model.local_widths": (16, 16),
                                                         "model.global_widths": (32,)})
    return build_head(config).eval()


def test_rng_is_a_function_of_seed_split_and_instance():
    a = field_rng(0, "test_lmo", (2, 5, 1)).random(3)
    np.testing.assert_array_equal(a, field_rng(0, "test_lmo", (2, 5, 1)).random(3))
    for other in (field_rng(1, "test_lmo", (2, 5, 1)), field_rng(0, "test_lm", (2, 5, 1)),
                  field_rng(0, "test_lmo", (2, 5, 2))):
        assert not np.array_equal(a, other.random(3))


def test_fields_are_reproducible_and_skip_invisible(ape):
    obj, inst = ape
    first = list(simulated_fields(obj, inst, 3, SimulatorConfig()))
    again = list(simulated_fields(obj, inst, 3, SimulatorConfig(), indices=[4, 1]))
    assert [f.index for f in first] == list(range(5)) and [f.index for f in again] == [4, 1]
    invisible = [f.index for f in first if f.mask is None]
    assert invisible == [4]  # image 7, gt 2: hidden behind object 5
    np.testing.assert_array_equal(again[1].vectors, first[1].vectors)
    x0, y0 = inst.boxes[1][:2]
    np.testing.assert_allclose(first[1].K_crop[:2, 2], inst.K[1][:2, 2] - (x0, y0))


def test_voting_on_clean_fields_recovers_the_pose(ape):
    obj, inst = ape
    result = evaluate_voting(obj, inst, 0, CLEAN)
    summary, records = result["summary"], result["per_image"]
    assert summary["n_images"] == 5 and summary["n_invalid"] == 1 and summary["metric"] == "ADD"
    assert not records[4]["valid"] and records[4]["add_error_mm"] is None
    assert all(r["add_error_mm"] < 0.5 and r["rot_err_deg"] < 0.5 for r in records[:4])
    assert summary["add_recall"] == pytest.approx(80.0)  # the invisible instance is a failure
    assert [(r["scene_id"], r["im_id"], r["gt_id"]) for r in records] == [tuple(i) for i in inst.ids.tolist()]


def test_heads_read_identical_inputs_whatever_the_batching(ape):
    obj, inst = ape
    heads = {"a": head(), "b": head()}  # the same weights
    by4 = evaluate_heads(heads, obj, inst, 1, SimulatorConfig(), batch_size=4)
    by1 = evaluate_heads({"a": heads["a"]}, obj, inst, 1, SimulatorConfig(), batch_size=1)
    key = lambda r: {k: v for k, v in r.items()}  # noqa: E731
    assert [key(r) for r in by4["a"]["per_image"]] == [key(r) for r in by4["b"]["per_image"]]
    for r4, r1 in zip(by4["a"]["per_image"], by1["a"]["per_image"]):
        assert r4["valid"] == r1["valid"]
        if r4["valid"]:
            assert r4["add_error_mm"] == pytest.approx(r1["add_error_mm"], rel=1e-5)
    other = evaluate_heads({"a": heads["a"]}, obj, inst, 2, SimulatorConfig())  # another seed, other fields
    assert other["a"]["per_image"][0]["add_error_mm"] != by4["a"]["per_image"][0]["add_error_mm"]


def test_records_match_direct_metric_calls(ape):
    obj, inst = ape
    h = head()
    result, feats = evaluate_heads({"h": h}, obj, inst, 0, SimulatorConfig(), features=True)
    fields = [f for f in simulated_fields(obj, inst, 0, SimulatorConfig()) if f.mask is not None]
    assert [i for i, _ in feats["h"]] == [f.index for f in fields]
    assert feats["h"][0][1].shape == (9, 4, 16)  # (n, m / 2 pairs, D)
    # recompute one record by hand from the head's output on the same inputs
    with torch.no_grad():
        out = h(head_inputs(fields[:1], 9, 8))
    R, t = out["R"][0].double().numpy(), out["translation"][0].double().numpy()
    record = result["h"]["per_image"][0]
    assert record["add_error_mm"] == pytest.approx(add(obj.points, R, t, inst.R[0], inst.t[0]), rel=1e-6)
    errors = [r["add_error_mm"] for r in result["h"]["per_image"]]
    correct = sum(e is not None and e < 0.1 * obj.diameter for e in errors)
    assert result["h"]["summary"]["add_recall"] == pytest.approx(100.0 * correct / 5)


def test_symmetric_objects_use_add_s(tiny_bop_root):
    obj = load_object(tiny_bop_root, "test", 5)
    inst = load_instances(tiny_bop_root, "test", 5)
    h = head()
    result = evaluate_heads({"h": h}, obj, inst, 0, SimulatorConfig())["h"]
    assert result["summary"]["metric"] == "ADD-S"
    field = next(simulated_fields(obj, inst, 0, SimulatorConfig()))
    with torch.no_grad():
        out = h(head_inputs([field], 9, 8))
    R, t = out["R"][0].double().numpy(), out["translation"][0].double().numpy()
    want = add_s(obj.points, R, t, inst.R[0], inst.t[0])
    assert result["per_image"][0]["add_error_mm"] == pytest.approx(want, rel=1e-6)
    assert want <= add(obj.points, R, t, inst.R[0], inst.t[0])


def test_method_result_fits_the_schema(ape):
    obj, inst = ape
    method = evaluate_voting(obj, inst, 0, SimulatorConfig(), indices=[0, 4])
    payload = {"schema": SCHEMA, "kind": "evaluation", "variant": "SSPE-r", "object": "ape", "obj_id": 1,
               "dataset": "x", "split": "test", "seed": 0, "config": {}, "methods": {"voting": method},
               "provenance": {"command": "c", "date": "d", "wall_time_s": 0.0}}
    validate_results(payload)
    empty = method_result(obj, [], 0.0)["summary"]
    assert empty["n_images"] == 0 and empty["add_recall"] == 0.0 and empty["time_per_image_s"] is None
    assert math.isclose(method["summary"]["diameter_mm"], obj.diameter)


def test_sampled_field_holds_exactly_the_pixels_and_vectors_the_heads_read(ape):
    from sspe.experiments.evaluation import instance_generator, sampled_field

    obj, inst = ape
    n, m = len(obj.kpts_3d), 8
    fields = [f for f in simulated_fields(obj, inst, 0, SimulatorConfig()) if f.mask is not None][:3]
    u = head_inputs(fields, n, m)  # (B, n, m, 4): what the heads see (crops padded to one size)
    for b, f in enumerate(fields):
        mask, sparse = sampled_field(torch.from_numpy(f.mask), torch.from_numpy(f.vectors), m,
                                     instance_generator(*f.generator_key))
        K = f.K_crop
        for i in range(n):
            xs = np.rint(u[b, i, :, 0].numpy() * K[0, 0] + K[0, 2]).astype(int)
            ys = np.rint(u[b, i, :, 1].numpy() * K[1, 1] + K[1, 2]).astype(int)
            want = set(zip(xs.tolist(), ys.tolist()))
            got_y, got_x = np.nonzero(np.abs(sparse[i].numpy()).sum(0) > 0)
            assert set(zip(got_x.tolist(), got_y.tolist())) <= want and len(want) == m
            for x, y, dx, dy in zip(xs, ys, u[b, i, :, 2].numpy(), u[b, i, :, 3].numpy()):
                np.testing.assert_allclose(sparse[i, :, y, x].numpy(), [dx, dy], atol=1e-6)
                assert mask[y, x]
        assert int(mask.sum()) <= n * m


def test_voting_on_the_heads_clean_vectors_recovers_the_pose(ape):
    obj, inst = ape
    result = evaluate_voting(obj, inst, 0, CLEAN, sampled_m=8)
    errors = [r["add_error_mm"] for r in result["per_image"] if r["valid"]]
    assert errors and max(errors) < 1e-3 * obj.diameter

"""The model that the book ships (``book/models``, ``make model``): small, safe to load, and its
recorded metrics reproduced on the tiny benchmark that every checkout can generate.

The tolerances allow for another machine's float summation order (a BLAS, a thread count): the
angles and pixel errors are medians over thousands of pixels and a few images, the recalls are
counts of images, which may differ by one image.
"""

import math

import pytest
import torch

from sspe import export
from sspe.checkpoint import FORMAT

from .conftest import BOOK

MODEL = BOOK / "models" / "holepuncher_SSPE-ours.pt"
#: What the shipped model's record shows on the curve's 20 test_lm images of the cpu benchmark and
#: the test keeps from regressing: the median vector angle on the true mask (deg, at most) and the
#: pose head's ADD recall (%, at least). (The recipe's other targets - mask IoU >= 0.85 and voting
#: >= 20 % - are not met by this model: chapter 6.)
FLOORS = {"angle_deg": 10.0, "head_add_recall": 5.0}
TOLERANCE = {"angle_deg": 0.5, "mask_iou": 0.02, "kpt_err_px": 0.5}


def test_the_shipped_model_is_small_and_loads_with_weights_only():
    assert MODEL.stat().st_size <= export.MAX_MB * 1e6
    ckpt = torch.load(MODEL, weights_only=True)  # raises if the file needs arbitrary code to load
    assert ckpt["format"] == FORMAT and ckpt["shipped"]["dtype"] == "float16" and "optimizer" not in ckpt
    assert all(v.dtype == torch.float16 for v in ckpt["model"].values() if v.is_floating_point())
    record = export.read_record(MODEL)  # the file is the one its record describes
    assert record["finished"] and record["step"] == record["training"]["total_steps"]
    for prov in (record["training"]["provenance"], record["provenance"]):
        assert prov["git"]["dirty"] is False, prov["command"]


def test_the_shipped_model_keeps_its_recorded_quality():
    m = export.read_record(MODEL)["metrics"]["curve_images"]
    assert m["split"] == "test_lm" and m["n_images"] >= 20 and m["n_no_view"] == 0
    assert m["angle_deg"] is not None and m["angle_deg"] <= FLOORS["angle_deg"]
    assert m["head_add_recall"] >= FLOORS["head_add_recall"]


@pytest.mark.parametrize("split", export.CHECK_SPLITS)
def test_the_shipped_model_reproduces_its_recorded_metrics(tiny_benchmark, split):
    if tiny_benchmark is None:
        pytest.fail("the tiny benchmark could not be generated (data_scripts/make_synthetic.py is missing)")
    recorded = export.read_record(MODEL)["metrics"][f"check_{split}"]
    again = export.measure(MODEL, tiny_benchmark, split)
    assert again["instances"] == recorded["instances"] and again["n_no_view"] == recorded["n_no_view"]
    for key, tol in TOLERANCE.items():
        if recorded[key] is None:
            assert again[key] is None, key
        else:
            assert again[key] == pytest.approx(recorded[key], abs=tol), key
    one_image = 100.0 / recorded["n_images"]
    for key in ("add_recall", "head_add_recall"):
        assert math.isclose(again[key], recorded[key], abs_tol=one_image + 1e-9), key

"""Regeneration test: one small, fixed configuration of Study A must reproduce committed numbers.

The configuration (:data:`SCALE` on the tiny BOP dataset of ``tests/conftest.py``: ape, SSPE-r and
SSPE-ours, seed 0, 8 training steps, heads trained on the ``test`` split and tested on it) runs the
whole Study A path: instance loading, simulated training batches, shared-batch training, simulated
test fields, both heads and RANSAC voting + PnP, metrics. Any change to the simulator, the sampling,
the training or the evaluation changes the numbers far beyond the tolerance.

The expected numbers, ``tests/experiments/expected_study_a_quick.json``, are written by

    python -m tests.experiments.test_regeneration

Tolerance: every per-image error (ADD(-S) mm, rotation deg, translation mm, 2D projection px) within
``rtol = 1e-3`` and ``atol = 1e-3``; validity flags and recalls equal. This absorbs floating-point
differences between CPUs and library builds (summation order in the kernels), nothing else.
"""

import json
import sys
import tempfile
from pathlib import Path

import numpy as np
import pytest

from sspe.experiments import study_a
from sspe.experiments.common import StudyContext
from sspe.scale.studies import StudyScale

EXPECTED = Path(__file__).with_name("expected_study_a_quick.json")
COMMAND = "python -m tests.experiments.test_regeneration"
SCALE = StudyScale("regen", "tiny", objects=("ape",), seeds=(0,), variants=("SSPE-r", "SSPE-ours"), steps=8,
                   batch_size=4, m_vectors=8, eval_batch=4)
RTOL = ATOL = 1e-3
KEYS = ("add_error_mm", "rot_err_deg", "trans_err_mm", "proj2d_px")


def build_dataset(root: Path) -> Path:
    """The tiny BOP dataset of ``tests/conftest.py`` (the ``tiny_bop_root`` fixture), written to ``root``."""
    from tests.conftest import _SCENES, _write_models, _write_scene

    rng = np.random.default_rng(0)
    _write_models(root / "models")
    for scene_id, (suffix, images) in _SCENES.items():
        _write_scene(root / "test" / f"{scene_id:06d}", suffix, images, rng)
    return root


def run_configuration(base: Path) -> dict:
    """Run the fixed configuration under ``base``; {variant: {method: {summary numbers, per-image lists}}}."""
    data = build_dataset(base / "tiny")
    ctx = StudyContext(data=data, out=base / "results", work=base / "work", scale=SCALE, command=COMMAND,
                       train_split="test", train_scenes="all", test_splits=("test",), progress=False)
    study_a.run(ctx)
    out = {}
    for variant in SCALE.variants:
        payload = json.loads(study_a.result_path(ctx, variant, "ape", "test", 0).read_text())
        out[variant] = {
            method: {"add_recall": m["summary"]["add_recall"], "proj2d_recall": m["summary"]["proj2d_recall"],
                     "valid": [r["valid"] for r in m["per_image"]],
                     **{k: [r[k] for r in m["per_image"]] for k in KEYS}}
            for method, m in payload["methods"].items()}
    return out


def _close(got, want) -> bool:
    if want is None or got is None:
        return got is None and want is None
    return abs(got - want) <= ATOL + RTOL * abs(want)


def test_study_a_regenerates_the_committed_result(tmp_path):
    expected = json.loads(EXPECTED.read_text())
    assert expected["command"] == COMMAND
    got = run_configuration(tmp_path)
    assert set(got) == set(expected["results"])
    for variant, methods in expected["results"].items():
        assert set(got[variant]) == set(methods) == {variant, "voting"}
        for method, want in methods.items():
            have = got[variant][method]
            where = f"{variant}/{method}"
            assert have["valid"] == want["valid"], where
            assert have["add_recall"] == pytest.approx(want["add_recall"]), where
            for key in KEYS:
                bad = [i for i, (a, b) in enumerate(zip(have[key], want[key])) if not _close(a, b)]
                assert not bad and len(have[key]) == len(want[key]), (where, key, bad, have[key], want[key])


def main() -> int:
    """Write :data:`EXPECTED` from a fresh run of the configuration."""
    with tempfile.TemporaryDirectory() as tmp:
        results = run_configuration(Path(tmp))
    payload = {"command": COMMAND, "description": __doc__.split("\n\n")[1].replace("\n", " "),
               "tolerance": {"rtol": RTOL, "atol": ATOL}, "scale": SCALE.to_dict(), "results": results}
    EXPECTED.write_text(json.dumps(payload, indent=1) + "\n")
    print(f"wrote {EXPECTED}")
    return 0


if __name__ == "__main__":
    sys.exit(main())

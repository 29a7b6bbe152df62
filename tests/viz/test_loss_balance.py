"""Tests of sspe.viz.loss_balance on hand-made head-design files whose norms and losses are known,
each checked against a plain recount."""

import matplotlib

matplotlib.use("Agg")

import math  # noqa: E402

import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402
import pytest  # noqa: E402

from sspe.results import Estimate, Evaluation, Provenance, StudyResult  # noqa: E402
from sspe.viz import loss_balance as L  # noqa: E402

STEPS = [0, 5, 10]
DEFAULT, METRES = "SSPE-ours/default", "SSPE-ours/pose_unit=m"
PROVENANCE = Provenance(command="test", date="2026-01-01T00:00:00+00:00", wall_time_s=0.0)


@pytest.fixture(autouse=True)
def close_figures():
    yield
    plt.close("all")


def _payload(option, obj, split, seed, pose_norms, triplet_norms, final, unit_mm, study="head_design", steps=STEPS):
    norms = [{"step": s, "pose": p, "triplet": t} for s, p, t in zip(steps, pose_norms, triplet_norms)]
    loss = {"lambda_p": 0.01, "lambda_t": 0.1, "margin": 0.1, "pose_unit_mm": unit_mm}
    return Evaluation(variant="SSPE-ours [x]", object=obj, obj_id=1, dataset="synthetic-test", split=split,
                      seed=seed, config={"loss": loss}, methods={}, provenance=PROVENANCE,
                      experiment={"study": study, "option": option,
                                  "training": {"gradient_norms_phi_s": norms, "final_loss": final}})


@pytest.fixture
def results():
    out = []
    for seed in (0, 1):
        for split in ("test_lm", "test_lmo"):  # one training, two files: counted once
            out.append(_payload(DEFAULT, "ape", split, seed, [1.0 + seed, 2.0, 3.0], [0.1, 0.2, 0.3 * (1 + seed)],
                                {"pose": 20.0 + seed, "triplet": 0.05, "total": 0.2}, 1.0))
            out.append(_payload(METRES, "ape", split, seed, [0.001, 0.002, 0.0], [0.5, 0.0, 0.0],
                                {"pose": 0.14 + 0.01 * seed, "triplet": 0.1, "total": 0.01}, 1000.0))
    out.append(_payload("SSPE-r/default", "ape", "test_lm", 0, [1, 1, 1], [1, 1, 1], {"pose": 1, "triplet": 1}, 1.0))
    out.append(_payload(DEFAULT, "ape", "test_lm", 5, [1, 1, 1], [1, 1, 1], {"pose": 1, "triplet": 1}, 1.0,
                        study="study_d"))
    no_norms = _payload(DEFAULT, "can", "test_lm", 0, [], [], {"pose": 1.0, "triplet": 1.0}, 1.0)
    out.append(no_norms)  # written before the norms were recorded: left out
    out.append(StudyResult(study="feature_clustering", payload={}, config={}, provenance=PROVENANCE))
    return out


def test_gradient_balance_recounts_the_runs(results):
    balance = L.gradient_balance(results, [METRES, DEFAULT, "SSPE-ours/pose_unit=cm"])
    assert list(balance) == [METRES, DEFAULT]  # the order asked for; an absent row is left out
    d, m = balance[DEFAULT], balance[METRES]
    assert d.runs == (("ape", 0), ("ape", 1)) and m.runs == (("ape", 0), ("ape", 1))
    np.testing.assert_array_equal(d.steps, STEPS)
    np.testing.assert_allclose(d.pose, [[1, 2, 3], [2, 2, 3]])
    np.testing.assert_allclose(d.triplet, [[0.1, 0.2, 0.3], [0.1, 0.2, 0.6]])
    np.testing.assert_allclose(d.final_pose_mm, [20.0, 21.0])
    np.testing.assert_allclose(m.final_pose_mm, [140.0, 150.0])  # metres -> mm
    np.testing.assert_allclose(m.weighted_pose, [0.01 * 0.14, 0.01 * 0.15])  # in the loss's unit
    np.testing.assert_allclose(m.weighted_triplet, [0.01, 0.01])
    assert (m.lambda_p, m.lambda_t, m.margin, m.pose_unit_mm) == (0.01, 0.1, 0.1, 1000.0)


def test_gradient_balance_bad_inputs(results):
    with pytest.raises(ValueError, match="list of typed results"):
        L.gradient_balance("book/results", [DEFAULT])
    with pytest.raises(ValueError, match="option rows"):
        L.gradient_balance(results, DEFAULT)
    odd = results + [_payload(DEFAULT, "cat", "test_lm", 0, [1, 1], [1, 1], {"pose": 1, "triplet": 1}, 1.0,
                              steps=[0, 7])]
    with pytest.raises(ValueError, match="same steps"):
        L.gradient_balance(odd, [DEFAULT])
    mixed = results + [_payload(DEFAULT, "cat", "test_lm", 0, [1, 1, 1], [1, 1, 1], {"pose": 1, "triplet": 1}, 10.0)]
    with pytest.raises(ValueError, match="one loss config"):
        L.gradient_balance(mixed, [DEFAULT])
    assert L.gradient_balance(results, ["SSPE-ours/pose_unit=cm"]) == {}


def test_balance_table_recounts(results):
    balance = L.gradient_balance(results, [DEFAULT, METRES])
    table = L.balance_table(balance)
    row = table.row(DEFAULT)
    assert row["pose-loss unit"] == "1 mm" and row["runs"] == 2
    assert row["L_t"].mean == pytest.approx(0.05) and row["L_t / alpha"].mean == pytest.approx(0.5)
    assert row["L_p (mm)"].mean == pytest.approx(20.5)
    assert row["lambda_p L_p"].mean == pytest.approx(0.205) and row["lambda_t L_t"].mean == pytest.approx(0.005)
    # per run, median over the steps of triplet / pose: [0.1, 0.1, 0.1] -> 0.1; [0.05, 0.1, 0.2] -> 0.1
    assert row["gradient ratio triplet / pose"].mean == pytest.approx(0.1)
    metres = table.row(METRES)
    assert metres["pose-loss unit"] == "1000 mm" and metres["L_t / alpha"].mean == pytest.approx(1.0)
    # [0.5 / 0.001, 0 / 0.002, 0 / 0 left out] -> median of 500 and 0
    assert metres["gradient ratio triplet / pose"].mean == pytest.approx(250.0)
    stuck = L.gradient_balance([_payload(DEFAULT, "ape", "test_lm", 0, [0, 0, 1], [1, 1, 0],
                                         {"pose": 1, "triplet": 1}, 1.0)], [DEFAULT])
    assert L.balance_table(stuck).row(DEFAULT)["gradient ratio triplet / pose"] is None  # median inf
    assert isinstance(row["L_t"], Estimate) and "0.050 ± 0.000" in table.to_markdown()
    assert '<span class="nb">± 0.000</span>' in table.to_html()


def test_plot_gradient_balance_draws_the_medians_and_the_final_terms(results):
    balance = L.gradient_balance(results, [DEFAULT, METRES])
    fig = L.plot_gradient_balance(balance, labels={DEFAULT: "mm", METRES: "m"})
    left, right = fig.axes
    assert left.get_yscale() == "log" and right.get_yscale() == "log"
    medians = {line.get_label(): line.get_ydata() for line in left.get_lines() if not line.get_label().startswith("_")}
    np.testing.assert_allclose(medians[r"mm: $\lambda_p \mathcal{L}_p$"], [1.5, 2.0, 3.0])
    np.testing.assert_allclose(medians[r"mm: $\lambda_t \mathcal{L}_t$"], [0.1, 0.2, 0.45])
    floor = 0.001 / 10  # a tenth of the smallest positive norm stands for zero on the log axis
    np.testing.assert_allclose(medians[r"m: $\lambda_t \mathcal{L}_t$"], [0.5, floor, floor])
    heights = sorted(p.get_height() for p in right.patches)
    np.testing.assert_allclose(heights, sorted([0.205, 0.005, 0.01 * 0.145, 0.01]))
    assert [t.get_text() for t in right.get_xticklabels()] == ["mm", "m"]
    assert any(math.isclose(line.get_ydata()[0], 0.01) for line in right.get_lines())  # lambda_t alpha
    with pytest.raises(ValueError, match="gradient_balance"):
        L.plot_gradient_balance({})

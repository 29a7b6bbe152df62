"""Tests of sspe.viz.training: the teaching run, the training log, the schedule, the presets."""

import matplotlib

matplotlib.use("Agg")

import dataclasses  # noqa: E402
import json  # noqa: E402

import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402
import pytest  # noqa: E402
from matplotlib.figure import Figure  # noqa: E402

from sspe.config import LossConfig, PRESETS, make_config  # noqa: E402
from sspe.results import Table  # noqa: E402
from sspe.runlog import read_log  # noqa: E402
from sspe.scale import book_scale  # noqa: E402
from sspe.viz import training as T  # noqa: E402


@pytest.fixture(autouse=True)
def close_figures():
    yield
    plt.close("all")


def write_log(path, records):
    path.write_text("".join(json.dumps(r) + "\n" for r in records))
    return path


def records(steps=5, pose=True):
    out = []
    loss = LossConfig()
    for s in range(1, steps + 1):
        r = {"step": s, "epoch": 0, "lr": 1e-3, "seg": 0.5 / s, "vector": 0.6 / s, "time_s": 0.1 * s}
        if pose:
            r.update(pose=0.3, triplet=0.2 / s)
        r["total"] = sum(getattr(loss, T.WEIGHTS[k]) * r[k] for k in T.WEIGHTS if k in r)
        out.append(r)
    return out


# --------------------------------------------------------------------------- teaching run


def test_teaching_run_lengths():
    tiny = T.teaching_run(make_config("SSPE-ours", preset="tiny"))
    assert tiny.steps == tiny.preset_steps == PRESETS["tiny"]["train"]["max_steps"]  # the whole tiny preset
    assert not tiny.stops_early and tiny.interrupt_at == tiny.steps // 2
    cpu = T.teaching_run(make_config("SSPE-ours", preset="cpu"))
    assert cpu.steps == book_scale("cpu").teaching_steps < cpu.preset_steps and cpu.stops_early
    assert 1 <= cpu.interrupt_at < cpu.steps


def test_teaching_run_bad_input():
    with pytest.raises(ValueError, match="preset"):
        T.teaching_run(make_config("SSPE-ours", preset="paper"))
    with pytest.raises(ValueError, match="Config"):
        T.teaching_run({"preset": "tiny"})
    with pytest.raises(ValueError, match="at least 2 steps"):
        T.teaching_run(make_config("SSPE-ours", preset="tiny", **{"train.max_steps": 1}))


# --------------------------------------------------------------------------- log


def test_read_log_and_weighted_terms_sum_to_total(tmp_path):
    path = write_log(tmp_path / "log.jsonl", records())
    log = read_log(path)
    assert log["step"].tolist() == [1, 2, 3, 4, 5] and log["seg"].dtype == np.float64
    weighted = T.weighted_terms(log, LossConfig())
    np.testing.assert_allclose(sum(weighted.values()), log["total"], rtol=1e-12)
    for s in range(5):  # plain loop over the records, independent of the vectorised product
        r = records()[s]
        assert weighted["pose"][s] == pytest.approx(LossConfig().lambda_p * r["pose"])


def test_weighted_terms_skip_zero_weights_and_missing_terms(tmp_path):
    log = read_log(write_log(tmp_path / "log.jsonl", records(pose=False)))
    assert "pose" not in log and "triplet" not in log
    pvnet = make_config("PVNet", preset="tiny").loss
    assert set(T.weighted_terms(log, pvnet)) == {"seg", "vector"}
    with pytest.raises(ValueError, match="LossConfig"):
        T.weighted_terms(log, {"lambda_s": 1})


def test_read_log_keeps_the_terms_of_a_two_phase_run(tmp_path):
    # train.pose_after_steps: the pose and triplet terms are logged from step 4 on
    recs = [{k: v for k, v in r.items() if r["step"] >= 4 or k not in ("pose", "triplet")} for r in records(6)]
    for r in recs:
        r["total"] = sum(getattr(LossConfig(), T.WEIGHTS[k]) * r[k] for k in T.WEIGHTS if k in r)
    log = read_log(write_log(tmp_path / "log.jsonl", recs))
    assert np.isnan(log["pose"][:3]).all() and log["pose"][3:].tolist() == [0.3] * 3
    weighted = T.weighted_terms(log, LossConfig())
    assert weighted["triplet"][:3].tolist() == [0.0] * 3  # nothing added to the first phase's totals
    for s, r in enumerate(recs):  # plain loop over the records
        assert sum(w[s] for w in weighted.values()) == pytest.approx(r["total"], rel=1e-12)
    T.plot_loss_curves(log, LossConfig())  # draws with the gap


def test_plot_loss_curves(tmp_path):
    log = read_log(write_log(tmp_path / "log.jsonl", records(steps=12)))
    fig = T.plot_loss_curves(log, LossConfig(), resumed_at=6, smooth=3)
    assert isinstance(fig, Figure) and len(fig.axes) == 2
    raw, weighted = fig.axes
    assert raw.get_yscale() == "log"
    assert len(weighted.collections) == 4  # one stacked band per weighted term
    with pytest.raises(ValueError, match="smooth"):
        T.plot_loss_curves(log, LossConfig(), smooth=0)
    with pytest.raises(ValueError, match="loss terms"):
        T.plot_loss_curves({"step": np.arange(3)}, LossConfig())


def test_plot_learning_curve_draws_each_series_with_gaps_and_targets():
    points = [{"step": s, "images": 8 * s, "train_wall_s": 30.0 * s, "angle_deg": a, "mask_iou": 0.1 * s,
               "kpt_err_px": None if s == 0 else 10.0 / s, "add_recall": 5.0 * s}
              for s, a in enumerate((90.0, 40.0, 12.0))]
    points[2]["head_add_recall"] = 7.0  # the head's recall only where it was measured
    fig = T.plot_learning_curve(points, targets={"angle_deg": 10.0}, pose_after=1)
    assert len(fig.axes) == len(T.CURVE_PANELS)
    angle, iou, kpt, pose = fig.axes
    x, y = angle.lines[0].get_data()
    assert np.allclose(x, [0.0, 0.5, 1.0]) and np.allclose(y, [90, 40, 12])  # minutes
    assert angle.get_yscale() == "log" and iou.get_yscale() == "linear"
    assert any(np.allclose(line.get_ydata(), 10.0) for line in angle.lines[1:])  # the target
    assert np.isnan(kpt.lines[0].get_ydata()[0])  # None: a gap
    assert [line.get_label() for line in pose.lines if not line.get_label().startswith("_")] == [
        "RANSAC voting + PnP", "pose head"]
    assert np.allclose(T.plot_learning_curve(points, x="images").axes[0].lines[0].get_xdata(), [0, 8, 16])
    for p in points:  # the oracle-window twin: dashed, same colour, its own label
        p["oracle_window"] = {"angle_deg": p["angle_deg"] / 2, "add_recall": None}
    angle = T.plot_learning_curve(points).axes[0]
    twin = [line for line in angle.lines if line.get_linestyle() == "--"]
    assert len(twin) == 1 and np.allclose(twin[0].get_ydata(), [45, 20, 6])
    assert twin[0].get_color() == angle.lines[0].get_color() and "true-mask window" in twin[0].get_label()
    assert [t.get_text() for t in angle.figure.legends[0].get_texts()][1] == "window cut around the true mask"
    pose = T.plot_learning_curve(points).axes[3]
    assert not [line for line in pose.lines if line.get_linestyle() == "--"]  # no oracle value: no twin
    with pytest.raises(ValueError, match="x in"):
        T.plot_learning_curve(points, x="epochs")
    with pytest.raises(ValueError, match="'step'"):
        T.plot_learning_curve([{"angle_deg": 1.0}])
    plt.close("all")


# --------------------------------------------------------------------------- schedule


def test_lr_curve_matches_the_paper_milestones():
    train = make_config("SSPE-ours", preset="paper", **{"train.epochs": 10}).train
    steps, lr = T.lr_curve(train, steps_per_epoch=20)  # 200 steps: drops at 100, 150, 180
    assert len(steps) == 200
    expected = np.array([1e-3 * 0.1 ** ((s >= 100) + (s >= 150) + (s >= 180)) for s in range(200)])
    np.testing.assert_allclose(lr, expected, rtol=1e-12)


def test_lr_curve_uses_max_steps():
    train = make_config("SSPE-ours", preset="cpu").train
    steps, lr = T.lr_curve(train, steps_per_epoch=7)
    assert len(steps) == train.max_steps and lr[0] == train.lr and lr[-1] == pytest.approx(train.lr * 1e-3)


def test_plot_lr_schedule_and_bad_input():
    paper = make_config("SSPE-ours", preset="paper", **{"train.epochs": 4}).train
    other = dataclasses.replace(paper, lr_milestones=(0.25, 0.5), lr_gamma=0.5)
    ax = T.plot_lr_schedule({"paper": paper, "other": other}, steps_per_epoch=5)
    assert len(ax.get_lines()) >= 2 and ax.get_yscale() == "log"
    assert ax.get_lines()[0].get_xdata()[-1] == pytest.approx(19 / 5)  # x in epochs
    with pytest.raises(ValueError, match="steps_per_epoch"):
        T.lr_curve(paper, 0)
    with pytest.raises(ValueError, match="TrainConfig"):
        T.lr_curve(make_config("SSPE-ours"), 3)
    with pytest.raises(ValueError, match="non-empty"):
        T.plot_lr_schedule({}, 3)


# --------------------------------------------------------------------------- presets


def test_preset_table_reads_the_configs():
    table = T.preset_table()
    assert isinstance(table, Table) and table.columns == ["setting", *PRESETS]
    row = next(r for r in table.rows if "train.batch_size" in r[0])
    assert row[1:] == [make_config("SSPE-ours", preset=p).train.batch_size for p in PRESETS]
    crop = next(r for r in table.rows if "full_view_prob" in r[0])
    assert crop[list(PRESETS).index("paper") + 1] == "-"  # no object window at the paper's scale
    with pytest.raises(ValueError, match="preset"):
        T.preset_table(["huge"])


def test_lr_curve_follows_the_warm_up():
    train = make_config("SSPE-ours", preset="paper", **{"train.epochs": 10, "train.warmup_steps": 4}).train
    steps, lr = T.lr_curve(train, steps_per_epoch=20)
    np.testing.assert_allclose(lr[:5] / train.lr, [0.25, 0.5, 0.75, 1.0, 1.0])


def test_plot_keypoint_tolerance_draws_levels_and_the_networks_rows():
    row = lambda px, add: {"kpt_err_px": px, "add_recall": add}  # noqa: E731
    lim = {"metric": "ADD", "rows": {"pipeline": row(5.7, 0.0), "oracle_window": row(5.3, 1.0),
                                     "oracle_window_mask": row(None, 0.0), "true_vectors": row(0.0, 100.0)},
           "keypoint_tolerance": [{"median_px": r, "kpt_err_px": r * 1.01, "add_recall": a}
                                  for r, a in ((0.0, 100.0), (2.0, 40.0), (6.0, 3.0))]}
    ax = T.plot_keypoint_tolerance({"test_lm": lim}, target=20.0)
    curve = ax.lines[0]
    assert np.allclose(curve.get_xdata(), [0.0, 2.02, 6.06]) and np.allclose(curve.get_ydata(), [100, 40, 3])
    points = [line for line in ax.lines if line.get_label().startswith("network:")]
    # the rows with the network's vectors and a finite error; not the exact vectors, not a None
    assert [(line.get_xdata()[0], line.get_ydata()[0]) for line in points] == [(5.7, 0.0), (5.3, 1.0)]
    assert any(np.allclose(line.get_ydata(), 20.0) for line in ax.lines)  # the target
    assert ax.get_ylabel().startswith("ADD")
    with pytest.raises(ValueError, match="keypoint_tolerance"):
        T.plot_keypoint_tolerance({"test_lm": {"rows": lim["rows"]}})
    plt.close("all")

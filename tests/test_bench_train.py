"""sspe.bench.train: the training-cost benchmark (not timed here: its numbers are checked for
consistency with the log it reads, and the run-time estimate against the formula)."""

import json

import pytest

from sspe.bench import train as bench_train
from sspe.bench.__main__ import main as bench_main


def test_quick_run_writes_rows_from_the_training_log(synth_root, tmp_path, capsys):
    out = tmp_path / "train.json"
    assert bench_main(["train", "--data", str(synth_root), "--presets", "tiny", "--threads", "1",
                       "--quick", "--out", str(out)]) == 0
    result = json.loads(out.read_text())
    assert result["benchmark"] == "train" and result["provenance"]["command"].startswith("python -m sspe.bench train")
    (row,) = result["rows"]
    assert (row["preset"], row["phase"], row["threads"], row["steps"]) == ("tiny", 1, 1, 4)
    assert 0 < row["cpu_s_per_step_median"] and 0 < row["s_per_step_median"] < row["wall_s_with_start_up"]
    assert row["ms_per_image_median"] == pytest.approx(1000 * row["s_per_step_median"] / row["batch_size"])
    table = bench_train.cost_table(result)
    assert table.rows[0][0] == "tiny" and table.rows[0][-1] == f"{result['estimated_training_minutes']['tiny@1']:.1f}"
    assert "tiny phase 1" in capsys.readouterr().out


def test_estimated_minutes_of_a_two_phase_run():
    base = {"preset": "p", "threads": 2, "max_steps": 1000, "pose_after_steps": 400}
    rows = [dict(base, phase=1, s_per_step_median=0.3), dict(base, phase=2, s_per_step_median=0.6),
            {"preset": "q", "threads": 1, "max_steps": 50, "pose_after_steps": 0, "phase": 1, "s_per_step_median": 1.2}]
    assert bench_train.estimated_minutes(rows) == {"p@2": round((400 * 0.3 + 600 * 0.6) / 60, 1), "q@1": 1.0}
    assert bench_train.estimated_minutes(rows[:1]) == {}  # phase 2 not measured: no estimate


def test_bad_input(tmp_path, capsys):
    assert bench_main(["train", "--data", str(tmp_path / "none")]) == 2
    assert "no such folder" in capsys.readouterr().err
    assert bench_main(["train", "--data", str(tmp_path), "--presets", "huge"]) == 2
    assert "huge" in capsys.readouterr().err
    assert bench_main(["train", "--data", str(tmp_path), "--threads", "one"]) == 2
    with pytest.raises(ValueError, match="sspe.bench train"):
        bench_train.cost_table({"benchmark": "model"})

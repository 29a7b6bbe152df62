"""sspe.runlog: the training log's writer, its truncation on resume and its reader."""

import json

import numpy as np
import pytest

from sspe.runlog import LogWriter, read_log, truncate_log
from sspe.rundir import TEMPORARY


def test_writer_and_reader_round_trip(tmp_path):
    path = tmp_path / "log.jsonl"
    log = LogWriter(path)
    for s in (1, 2, 3):
        log.write({"step": s, "seg": 1.0 / s, "note": "text is kept out of the arrays"})
    log.close()
    out = read_log(path)
    assert out["step"].tolist() == [1, 2, 3] and out["seg"].tolist() == [1.0, 0.5, 1 / 3]
    assert "note" not in out and out["seg"].dtype == np.float64
    with pytest.raises(ValueError, match="needs a 'step'"):
        LogWriter(tmp_path / "other.jsonl").write({"seg": 1.0})


def test_truncate_keeps_the_steps_up_to_the_checkpoint_and_drops_a_torn_line(tmp_path):
    path = tmp_path / "log.jsonl"
    path.write_text("".join(json.dumps({"step": s}) + "\n" for s in range(1, 6)) + '{"step": 6, "se')
    truncate_log(path, 3)
    assert [json.loads(ln)["step"] for ln in path.read_text().splitlines()] == [1, 2, 3]
    assert not [p for p in tmp_path.iterdir() if TEMPORARY.match(p.name)]
    truncate_log(tmp_path / "missing.jsonl", 3)  # nothing to do
    path.write_text('{"step": 1}\nnot json\n{"step": 2}\n')
    with pytest.raises(ValueError, match="line 2 is not a JSON record"):
        truncate_log(path, 5)
    path.write_bytes(b"\xff\xfe")
    with pytest.raises(ValueError, match="not UTF-8"):
        truncate_log(path, 5)


def test_read_log_bad_input(tmp_path):
    with pytest.raises(FileNotFoundError, match="does not exist"):
        read_log(tmp_path / "missing.jsonl")
    (tmp_path / "empty.jsonl").write_text("\n")
    with pytest.raises(ValueError, match="empty"):
        read_log(tmp_path / "empty.jsonl")
    (tmp_path / "bad.jsonl").write_text('{"step": 1}\nnot json\n')
    with pytest.raises(ValueError, match="line 2"):
        read_log(tmp_path / "bad.jsonl")
    (tmp_path / "order.jsonl").write_text('{"step": 2}\n{"step": 1}\n')
    with pytest.raises(ValueError, match="increasing"):
        read_log(tmp_path / "order.jsonl")
    (tmp_path / "nostep.jsonl").write_text('{"loss": 1}\n')
    with pytest.raises(ValueError, match="'step'"):
        read_log(tmp_path / "nostep.jsonl")

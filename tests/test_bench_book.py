"""The chapter-times record of a book build (sspe.bench.book): what it keeps, what it refuses."""

from __future__ import annotations

import json

import pytest

from sspe.bench import book, write_result


def test_record_round_trips_with_provenance(tmp_path):
    record = book.chapter_times_record({"index": 1.234, "03_correspondences": 61.26}, "tiny", 90.0,
                                       ["python", "scripts/build_book.py", "--quick"])
    assert record["kind"] == book.KIND and record["scale"] == "tiny" and record["total_s"] == 90.0
    assert record["chapters"] == {"index": 1.2, "03_correspondences": 61.3}  # to a tenth of a second
    assert record["provenance"]["command"].startswith("python scripts/build_book.py")
    path = tmp_path / "bench" / "chapters_quick.json"
    write_result(path, record)
    assert book.read_chapter_times(path) == json.loads(path.read_text())
    assert book.read_chapter_times(tmp_path / "absent.json") is None  # that build was not timed


@pytest.mark.parametrize("executed, scale, total, match", [
    ({}, "cpu", 1.0, "none"),
    ({"index": -1.0}, "cpu", 1.0, "seconds >= 0"),
    ({"index": float("nan")}, "cpu", 1.0, "seconds >= 0"),
    ({"index": 1.0}, "cpu", 0.0, "total_s"),
    ({"index": 1.0}, "", 1.0, "scale"),
])
def test_bad_records_are_refused(executed, scale, total, match):
    with pytest.raises(ValueError, match=match):
        book.chapter_times_record(executed, scale, total, ["python"])


def test_another_kind_of_file_is_refused(tmp_path):
    path = tmp_path / "model.json"
    path.write_text(json.dumps({"kind": "evaluation", "chapters": {}}))
    with pytest.raises(ValueError, match="model.json: expected a 'chapter-times' record"):
        book.read_chapter_times(path)

"""Smoke test of ``python -m sspe.bench model --quick`` (a few seconds on 2 cores)."""

import json
import math

import pytest

from sspe.bench import model as bench_model
from sspe.bench.__main__ import main as bench_main


def test_quick_run_writes_complete_json(tmp_path, capsys):
    out = tmp_path / "sub" / "model.json"
    assert bench_main(["model", "--quick", "--out", str(out)]) == 0
    assert "voting pixels m" in capsys.readouterr().out
    assert sorted(p.name for p in out.parent.iterdir()) == [".model.json.lock", "model.json"]  # no temporary left
    result = json.loads(out.read_text())
    assert {"benchmark", "quick", "provenance", "settings", "pvnet_forward", "pose_head",
            "voting_pnp"} <= set(result)
    assert result["quick"] is True and result["settings"]["repeats"] == 1
    prov = result["provenance"]
    for key in ("device", "threads", "git", "versions", "hardware", "date", "command", "wall_s"):
        assert key in prov
    assert prov["threads"] >= 1 and "--quick" in prov["command"]
    assert prov["versions"]["torch"] and prov["wall_s"] > 0
    for row in result["pvnet_forward"]:
        assert row["median_s"] > 0 and (row["height"], row["width"]) == (240, 320)
    if "skipped" not in result["pose_head"]:
        assert result["pose_head"]["m"] == 200 and result["pose_head"]["dense"]["median_s"] > 0
    rows = result["voting_pnp"]
    assert [r["m"] for r in rows][:2] == [200, 1000] and rows[-1]["all_pixels"]
    assert rows[-1]["m"] == result["settings"]["mask_pixels"]
    for row in rows:
        assert row["voting"]["median_s"] > 0 and row["kpt_error_px"] < 2.0
        assert row["rotation_error_deg"] < 2.0 and math.isfinite(row["translation_error_mm"])


def test_synthetic_field_matches_its_keypoints():
    field = bench_model.synthetic_vector_field((60, 80), 600, noise_deg=0.0, outlier_fraction=0.0)
    assert field["mask"].shape == (1, 60, 80) and field["vectors"].shape == (1, 9, 2, 60, 80)
    assert abs(int(field["mask"].sum()) - 600) < 40
    ys, xs = field["mask"][0].nonzero(as_tuple=True)
    v = field["vectors"][0, :, :, ys, xs].double()  # (n, 2, m): unit vectors towards the keypoints
    for i, (kx, ky) in enumerate(field["kpts_2d"]):
        to_kpt = [kx - xs.double(), ky - ys.double()]
        cross = v[i, 0] * to_kpt[1] - v[i, 1] * to_kpt[0]
        dot = v[i, 0] * to_kpt[0] + v[i, 1] * to_kpt[1]
        assert cross.abs().max() < 1e-3 and (dot > 0).all()


def test_a_bad_out_fails_before_the_benchmark_and_no_suite_is_an_error(tmp_path, capsys, monkeypatch):
    """Item 13 of issue 13: --out under a file fails at once (exit 2, one line naming it), not after
    the whole benchmark; no suite is exit 2, -h exit 0."""
    monkeypatch.setattr(bench_model, "run", lambda *a, **k: pytest.fail("benchmarked before checking --out"))
    a_file = tmp_path / "a_file"
    a_file.write_text("x")
    assert bench_main(["model", "--quick", "--out", str(a_file / "x.json")]) == 2
    err = capsys.readouterr().err
    assert err.startswith("python -m sspe.bench model: error: ") and str(a_file) in err
    assert err.count("\n") == 1 and "Traceback" not in err
    assert bench_main(["model", "--quick", "--out", str(tmp_path)]) == 2
    assert f"{tmp_path} is a folder" in capsys.readouterr().err
    assert bench_main([]) == 2
    assert "no benchmark given" in capsys.readouterr().err
    assert bench_main(["nope"]) == 2
    assert "unknown benchmark 'nope'" in capsys.readouterr().err
    assert bench_main(["-h"]) == 0
    assert "usage" in capsys.readouterr().out

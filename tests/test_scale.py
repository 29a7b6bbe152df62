"""Tests of sspe.scale: the SSPE_QUICK / SSPE_DATA switch."""

from __future__ import annotations

import re
from pathlib import Path

import pytest

import sspe
from sspe import scale

REPO = Path(sspe.__file__).resolve().parents[1]


@pytest.fixture(autouse=True)
def clean_env(monkeypatch):
    """Each test starts with neither variable set, whatever the caller's environment holds."""
    monkeypatch.delenv("SSPE_QUICK", raising=False)
    monkeypatch.delenv("SSPE_DATA", raising=False)


@pytest.mark.parametrize(
    ("value", "quick", "name"),
    [(None, False, "cpu"), ("", False, "cpu"), ("0", False, "cpu"), ("1", True, "tiny"), (" 1 ", True, "tiny")],
)
def test_quick_switch(monkeypatch, value, quick, name):
    if value is not None:
        monkeypatch.setenv("SSPE_QUICK", value)
    assert scale.is_quick() is quick
    assert scale.scale_name() == name


@pytest.mark.parametrize("value", ["true", "yes", "2", "tiny"])
def test_invalid_quick_value_is_an_error(monkeypatch, value):
    monkeypatch.setenv("SSPE_QUICK", value)
    with pytest.raises(ValueError, match=f"SSPE_QUICK.*got '{value}'"):
        scale.is_quick()
    with pytest.raises(ValueError, match="SSPE_QUICK"):
        scale.data_root(check=False)


@pytest.mark.parametrize(("quick", "name"), [("0", "cpu"), ("1", "tiny")])
def test_default_root_follows_the_scale(monkeypatch, quick, name):
    monkeypatch.setenv("SSPE_QUICK", quick)
    assert scale.data_root(check=False) == REPO / "data" / "synth" / name


def test_override_is_absolute_and_checked(monkeypatch, tmp_path):
    root = tmp_path / "bench"
    root.mkdir()
    (root / ".complete").write_text("{}")
    monkeypatch.chdir(tmp_path)
    monkeypatch.setenv("SSPE_DATA", "bench")  # relative to the working directory
    assert scale.data_root() == root.resolve()
    assert scale.data_root().is_absolute()


def test_missing_folder_names_the_command(monkeypatch, tmp_path):
    monkeypatch.setenv("SSPE_QUICK", "1")
    monkeypatch.setenv("SSPE_DATA", str(tmp_path / "absent"))
    with pytest.raises(FileNotFoundError) as info:
        scale.data_root()
    message = str(info.value)
    assert "does not exist" in message
    assert "SSPE_QUICK=1 make data" in message
    assert f"make_synthetic.py --preset tiny --out {tmp_path / 'absent'}" in message


def test_incomplete_folder_is_refused(monkeypatch, tmp_path):
    (tmp_path / "models").mkdir()  # generation started but never wrote its marker
    monkeypatch.setenv("SSPE_DATA", str(tmp_path))
    with pytest.raises(FileNotFoundError, match=r"incomplete \(no \.complete marker\).*`make data`"):
        scale.data_root()
    assert scale.data_root(check=False) == tmp_path.resolve()


def test_book_scales_hold_every_live_demonstration_size():
    from sspe.config import PRESETS
    from sspe.scale.studies import SCALES

    assert set(scale.BOOK_SCALES) == {"tiny", "cpu"} <= set(PRESETS)  # one vocabulary with the presets
    tiny, cpu = scale.book_scale("tiny"), scale.book_scale("cpu")
    for s in (tiny, cpu):
        assert s.study_scale in SCALES and s.live_steps >= 2
        assert s.constraints.probe_vectors % 2 == 0 and s.constraints.mlp_vectors % 2 == 0  # pairs
        assert 1 <= s.augmentation.panels <= s.augmentation.statistic_draws
    assert tiny.constraints.probe_scenes <= cpu.constraints.probe_scenes
    assert tiny.tsne.per_keypoint == 40 and cpu.tsne.per_keypoint is None  # cpu: the whole file
    assert tiny.teaching_steps is None and cpu.teaching_steps < PRESETS["cpu"]["train"]["max_steps"]
    with pytest.raises(ValueError, match="book scale"):
        scale.book_scale("paper")


def test_book_scale_follows_sspe_quick(monkeypatch):
    monkeypatch.setenv(scale.QUICK_ENV, "1")
    assert scale.book_scale().name == "tiny"
    monkeypatch.setenv(scale.QUICK_ENV, "0")
    assert scale.book_scale().name == "cpu"


def test_the_scale_tables_share_one_lookup():
    from sspe.scale.data import PRESETS, synth_preset
    from sspe.scale.studies import SCALES, study_scale

    for get, table, what in ((synth_preset, PRESETS, "synthetic preset"), (study_scale, SCALES, "study scale"),
                             (scale.book_scale, scale.BOOK_SCALES, "book scale")):
        for name, entry in table.items():
            assert get(name) is entry and get(entry) is entry
        with pytest.raises(ValueError, match=re.escape(f"unknown {what} 'nope'; expected one of {list(table)}")):
            get("nope")


def test_study_scales_train_the_keypoint_head_with_its_vote_vectors():
    from sspe.config import make_config
    from sspe.scale.studies import SCALES, StudyScale

    cpu = make_config("SSPE-r", preset="cpu", **SCALES["cpu"].config_overrides(0))
    assert (cpu.model.translation, cpu.model.keypoint_inputs, cpu.loss.pose_split) == ("keypoints", True, True)
    assert (cpu.model.m_vectors, cpu.model.sampled_vectors) == (16, 64)  # Phi_s reads 16, the vote 64
    long = make_config("SSPE-m", preset="cpu", **SCALES["cpu-long"].config_overrides(1))
    assert long.model.m_vectors == long.model.sampled_vectors == 64  # M is at least m
    pixels = StudyScale("p", "cpu", head="pixels")  # a head without a voting layer reads m vectors
    cfg = make_config("SSPE-r", preset="cpu", **pixels.config_overrides(0))
    assert (cfg.model.translation, cfg.model.vote_vectors, cfg.loss.pose_split) == ("size", 0, False)
    with pytest.raises(ValueError, match="unknown head 'voting' of study scale 'x'"):
        StudyScale("x", "cpu", head="voting")
    with pytest.raises(ValueError, match="vote_vectors an int >= 0"):
        StudyScale("x", "cpu", vote_vectors=-1)

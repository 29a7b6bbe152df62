"""Tests of sspe.checkpoint: RNG round trip, atomic safe files, refusing foreign or mismatched ones."""

import random

import numpy as np
import pytest
import torch

from sspe import checkpoint as C
from sspe.config import make_config


def _ckpt(**changes):
    cfg = make_config("SSPE-ours", "tiny")
    ckpt = {"format": C.FORMAT, "step": 3, "variant": "SSPE-ours", "object": "ape", "obj_id": 1,
            "n_keypoints": 9, "kpts_3d": torch.zeros(9, 3, dtype=torch.float64), "config": cfg.to_dict(),
            "model": {"w": torch.arange(4.0)}, "rng": C.rng_state()}
    ckpt.update(changes)
    return ckpt


def test_rng_state_round_trip():
    random.seed(1), np.random.seed(2), torch.manual_seed(3)
    state = C.rng_state()
    expected = (random.random(), np.random.rand(), torch.rand(1).item())
    random.seed(9), np.random.seed(9), torch.manual_seed(9)
    C.set_rng_state(state)
    assert (random.random(), np.random.rand(), torch.rand(1).item()) == expected


def test_save_and_load_weights_only(tmp_path):
    path = C.save_checkpoint(tmp_path / "last.pt", _ckpt())
    plain = torch.load(path, weights_only=True)  # loads without unpickling any code
    assert plain["step"] == 3 and torch.equal(plain["model"]["w"], torch.arange(4.0))
    loaded = C.load_checkpoint(path)
    C.set_rng_state(loaded["rng"])  # the stored states are usable after a safe load
    assert [p.name for p in tmp_path.iterdir()] == ["last.pt"]  # no temporary file left


def test_failed_write_keeps_the_old_file(tmp_path, monkeypatch):
    path = C.save_checkpoint(tmp_path / "last.pt", _ckpt(step=1))

    def broken(obj, f):
        f.write(b"partial")
        raise OSError("disk full")

    monkeypatch.setattr(torch, "save", broken)
    with pytest.raises(OSError, match="disk full"):
        C.save_checkpoint(path, _ckpt(step=2))
    monkeypatch.undo()
    assert C.load_checkpoint(path)["step"] == 1
    assert [p.name for p in tmp_path.iterdir()] == ["last.pt"]


def test_load_refuses_missing_foreign_and_broken_files(tmp_path):
    with pytest.raises(FileNotFoundError, match="does not exist"):
        C.load_checkpoint(tmp_path / "none.pt")
    junk = tmp_path / "junk.pt"
    junk.write_bytes(b"not a torch file")
    with pytest.raises(ValueError, match="not a readable sspe checkpoint"):
        C.load_checkpoint(junk)
    foreign = tmp_path / "foreign.pt"
    torch.save({"state_dict": {}}, foreign)
    with pytest.raises(ValueError, match="not an sspe training checkpoint"):
        C.load_checkpoint(foreign)
    torch.save([1, 2], foreign)
    with pytest.raises(ValueError, match="not an sspe training checkpoint"):
        C.load_checkpoint(foreign)
    bad = _ckpt()
    del bad["kpts_3d"]
    torch.save(bad, foreign)
    with pytest.raises(ValueError, match="lacks key"):
        C.load_checkpoint(foreign)
    with pytest.raises(ValueError, match="lacks key"):
        C.save_checkpoint(tmp_path / "x.pt", bad)
    with pytest.raises(FileNotFoundError, match="does not exist"):
        C.save_checkpoint(tmp_path / "no" / "x.pt", _ckpt())


def test_check_compatible():
    ckpt = _ckpt()
    model = make_config("SSPE-ours", "tiny").to_dict()["model"]
    C.check_compatible(ckpt, "SSPE-ours", 1, 9, model)  # the same run: accepted
    C.check_compatible(ckpt, "SSPE-ours", 1, 9, {**model, "pretrained": "/w.pth"})  # weights file only
    with pytest.raises(ValueError, match=r"variant 'SSPE-ours' \(checkpoint\) vs 'SSPE-r'"):
        C.check_compatible(ckpt, "SSPE-r", 1, 9, model)
    with pytest.raises(ValueError, match=r"object id 1 \(checkpoint\) vs 5"):
        C.check_compatible(ckpt, "SSPE-ours", 5, 9, model)
    with pytest.raises(ValueError, match="keypoint count 9"):
        C.check_compatible(ckpt, "SSPE-ours", 1, 8, {**model, "n_keypoints": 8})
    with pytest.raises(ValueError, match="model.base_channels 16"):
        C.check_compatible(ckpt, "SSPE-ours", 1, 9, {**model, "base_channels": 32})


def test_each_kind_of_unreadable_file_has_its_own_message_without_torchs_unsafe_advice(tmp_path):
    """Issue 26: every torch.load failure read alike and carried torch's advice to retry with
    weights_only=False (unsafe for a file of unknown origin)."""
    good = tmp_path / "good.pt"
    C.save_checkpoint(good, _ckpt())
    truncated = tmp_path / "truncated.pt"
    truncated.write_bytes(good.read_bytes()[: good.stat().st_size // 2])
    pickled = tmp_path / "pickled.pt"
    torch.save({"format": C.FORMAT, "array": np.zeros(3)}, pickled)  # a numpy array: not weights-only
    empty = tmp_path / "empty.pt"
    empty.write_bytes(b"")
    for path, reason in ((truncated, "truncated or corrupt"), (empty, "truncated or corrupt"),
                         (pickled, "it holds Python objects other than tensors and plain types")):
        with pytest.raises(ValueError) as info:
            C.load_checkpoint(path)
        text = str(info.value)
        assert text.startswith(f"{path} is not a readable sspe checkpoint: {reason}"), text
        assert "weights_only" not in text and "\n" not in text and "\x1b" not in text, text


def test_a_full_disk_names_the_checkpoint(tmp_path, monkeypatch):
    """Issue 26: torch's writer reported a full disk as ``RuntimeError: [enforce fail at inline_container.cc]``."""
    import errno
    import io

    from sspe.errors import is_user_error

    path = tmp_path / "last.pt"
    C.save_checkpoint(path, _ckpt())
    before = path.read_bytes()

    class Full(io.FileIO):
        def write(self, data):
            raise OSError(errno.ENOSPC, "No space left on device")

    import builtins

    real_open = builtins.open
    monkeypatch.setattr(builtins, "open", lambda f, mode="r", *a, **k: Full(f, "w") if "w" in mode and
                        str(f).endswith(".tmp") else real_open(f, mode, *a, **k))
    with pytest.raises(OSError) as info:
        C.save_checkpoint(path, _ckpt(step=2))
    monkeypatch.undo()
    assert info.value.filename == str(path) and is_user_error(info.value)
    assert path.read_bytes() == before and [p.name for p in tmp_path.iterdir()] == ["last.pt"]

"""Training checkpoints: atomic writes, safe loading, RNG states, compatibility checks.

Not a section of the paper: the machinery that lets the paper's long schedule (Section 3.1, 300
epochs) survive interruptions. A checkpoint is a dict of plain types and tensors only, so that it
loads with ``torch.load(..., weights_only=True)`` (no arbitrary code runs on loading a file):

* ``format`` (:data:`FORMAT`), ``step`` (optimiser steps done), ``total_steps``, ``finished``;
* ``variant``, ``object`` (name), ``obj_id``, ``n_keypoints``, ``kpts_3d`` ((n, 3) float64 mm,
  the keypoints the network was trained to point at), ``model_sha256`` (of the object's model
  file; absent in older checkpoints), ``config`` (:meth:`Config.to_dict`);
* ``model``, ``optimizer``, ``scheduler``: state dicts;
* ``rng``: :func:`rng_state` (Python, NumPy's global generator and torch's, CUDA's where present);
* ``data``: the data-order state (``seed``, ``epoch``, ``batch`` within the epoch,
  ``steps_per_epoch``, ``world_size``) and the data trained on (``root`` as given, ``digest``:
  :meth:`sspe.data.bop.BopDataset.annotation_digest`; absent in older checkpoints).
"""

from __future__ import annotations

import os
import random
from pathlib import Path
from typing import Any

import numpy as np
import torch

from sspe.atomic import atomic_open

__all__ = ["FORMAT", "rng_state", "set_rng_state", "save_checkpoint", "load_checkpoint", "check_compatible"]

FORMAT = "sspe-checkpoint/1"
_REQUIRED = ("format", "step", "variant", "object", "obj_id", "n_keypoints", "kpts_3d", "config", "model")


def rng_state() -> dict[str, Any]:
    """The global random generators' states as lists and tensors (``weights_only``-loadable)."""
    version, internal, gauss = random.getstate()
    name, keys, pos, has_gauss, cached = np.random.get_state(legacy=True)
    state = {
        "python": [int(version), [int(v) for v in internal], gauss],
        "numpy": {"name": str(name), "keys": torch.from_numpy(np.asarray(keys, dtype=np.int64)),
                  "pos": int(pos), "has_gauss": int(has_gauss), "cached_gaussian": float(cached)},
        "torch": torch.get_rng_state(),
    }
    if torch.cuda.is_available():
        state["cuda"] = torch.cuda.get_rng_state_all()
    return state


def set_rng_state(state: dict[str, Any]) -> None:
    """Restore the states saved by :func:`rng_state` (CUDA's only where it was saved and is present)."""
    version, internal, gauss = state["python"]
    random.setstate((int(version), tuple(int(v) for v in internal), gauss))
    np_state = state["numpy"]
    np.random.set_state((np_state["name"], np_state["keys"].numpy().astype(np.uint32), np_state["pos"],
                         np_state["has_gauss"], np_state["cached_gaussian"]))
    torch.set_rng_state(state["torch"])
    if "cuda" in state and torch.cuda.is_available() and len(state["cuda"]) == torch.cuda.device_count():
        torch.cuda.set_rng_state_all(state["cuda"])


def save_checkpoint(path: str | os.PathLike, checkpoint: dict[str, Any]) -> Path:
    """Write ``checkpoint`` atomically: a temporary file in the same folder, fsync, then rename.

    A reader (or a resumed run after a crash mid-write) sees the old file or the new one, never half.
    """
    path = Path(path)
    if not path.parent.is_dir():
        raise FileNotFoundError(f"cannot write checkpoint {path}: folder {path.parent} does not exist")
    missing = [k for k in _REQUIRED if k not in checkpoint]
    if missing:
        raise ValueError(f"checkpoint lacks key(s) {missing}")
    with atomic_open(path, "wb") as f:
        torch.save(checkpoint, f)
    return path


def load_checkpoint(path: str | os.PathLike, map_location: str | torch.device = "cpu") -> dict[str, Any]:
    """Load a checkpoint with ``weights_only=True`` and check that it is one of ours.

    Raises:
        FileNotFoundError: no file at ``path``.
        ValueError: the file is not a torch file, not loadable safely, or not an sspe checkpoint.
    """
    path = Path(path)
    if not path.is_file():
        raise FileNotFoundError(f"checkpoint {path} does not exist (training writes OUT/last.pt)")
    try:
        ckpt = torch.load(path, map_location=map_location, weights_only=True)
    except Exception as err:  # torch raises UnpicklingError, RuntimeError, EOFError, ... for bad files
        first = str(err).strip().splitlines()[0] if str(err).strip() else type(err).__name__
        raise ValueError(f"{path} is not a readable sspe checkpoint ({first})") from None
    if not isinstance(ckpt, dict) or ckpt.get("format") != FORMAT:
        got = ckpt.get("format") if isinstance(ckpt, dict) else type(ckpt).__name__
        raise ValueError(f"{path} is not an sspe training checkpoint: expected format {FORMAT!r}, got {got!r} "
                         "(checkpoints are written by `python -m sspe.train`)")
    missing = [k for k in _REQUIRED if k not in ckpt]
    if missing:
        raise ValueError(f"{path}: checkpoint lacks key(s) {missing}")
    return ckpt


def check_compatible(ckpt: dict[str, Any], variant: str, obj_id: int, n_keypoints: int,
                     model_config: dict[str, Any], where: str = "checkpoint") -> None:
    """Refuse to resume ``ckpt`` into a run of another variant, object, keypoint count or network.

    Args:
        ckpt: a loaded checkpoint.
        variant, obj_id, n_keypoints: what the new run trains.
        model_config: the new run's ``config.to_dict()["model"]``.
        where: names the file in messages.

    Raises:
        ValueError: naming each field that differs, with the checkpoint's and the run's values.
    """
    diffs = []
    for name, theirs, ours in (("variant", ckpt["variant"], variant), ("object id", int(ckpt["obj_id"]), int(obj_id)),
                               ("keypoint count", int(ckpt["n_keypoints"]), int(n_keypoints))):
        if theirs != ours:
            diffs.append(f"{name} {theirs!r} (checkpoint) vs {ours!r} (this run)")
    saved = ckpt["config"].get("model", {})
    for key in sorted(set(saved) | set(model_config)):
        if key != "pretrained" and saved.get(key) != model_config.get(key):
            diffs.append(f"model.{key} {saved.get(key)!r} (checkpoint) vs {model_config.get(key)!r} (this run)")
    if diffs:
        raise ValueError(f"cannot resume from {where}: it was trained for another model: " + "; ".join(diffs)
                         + ". Use another --out, or the checkpoint's own --variant/--object/--preset.")

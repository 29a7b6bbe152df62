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

import io
import os
import pickle
import random
import re
import struct
import zipfile
from pathlib import Path
from typing import Any

import numpy as np
import torch

from sspe.atomic import atomic_open
from sspe.errors import UserError

__all__ = ["FORMAT", "rng_state", "set_rng_state", "save_checkpoint", "load_weights_only", "load_checkpoint",
           "check_compatible"]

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
    The checkpoint is serialised in memory first, so that a full disk is an ``OSError`` naming
    ``path`` (torch's own writer reports it as an unnamed ``RuntimeError``).
    """
    path = Path(path)
    if not path.parent.is_dir():
        raise FileNotFoundError(f"cannot write checkpoint {path}: folder {path.parent} does not exist")
    missing = [k for k in _REQUIRED if k not in checkpoint]
    if missing:
        raise ValueError(f"checkpoint lacks key(s) {missing}")
    buffer = io.BytesIO()
    torch.save(checkpoint, buffer)
    with atomic_open(path, "wb") as f:
        f.write(buffer.getbuffer())
    return path


def load_weights_only(path: str | os.PathLike, map_location: str | torch.device = "cpu",
                      what: str = "torch file") -> Any:
    """``torch.load(path, weights_only=True)`` with one clear message for each kind of bad file.

    Args:
        what: what the file should be, for the messages (``"sspe checkpoint"``).

    Raises:
        FileNotFoundError: no file at ``path``.
        UserError: ``PATH is not a readable WHAT: REASON``, the file truncated or corrupt, not a
            torch file, or holding objects other than tensors and plain types (which are never
            loaded: no code of a file runs here). torch's advice to load with
            ``weights_only=False`` (unsafe for a file of unknown origin) is left out.
    """
    path = Path(path)
    if not path.is_file():
        raise FileNotFoundError(f"{path} does not exist")
    try:
        return torch.load(path, map_location=map_location, weights_only=True)
    except pickle.UnpicklingError as err:
        if "Weights only load failed" in str(err):
            found = re.search(r"Unsupported global: GLOBAL (\S+)", str(err))
            reason = (f"it holds Python objects other than tensors and plain types"
                      f"{f' ({found.group(1)})' if found else ''}, which are not loaded (they could run code)")
        else:
            reason = f"not a torch file ({_first_line(err)})"
    except OSError as err:
        if err.filename is not None:  # a permission, a vanished file: the system's own message names it
            raise
        reason = f"truncated or corrupt ({_first_line(err)})"  # torch's zip reader: [Errno 22] on a cut file
    except (RuntimeError, EOFError, zipfile.BadZipFile) as err:
        reason = f"truncated or corrupt ({_first_line(err)})"
    except (KeyError, ValueError, TypeError, AttributeError, IndexError, UnicodeDecodeError, struct.error) as err:
        reason = f"not a torch file ({type(err).__name__}: {_first_line(err)})"
    raise UserError(f"{path} is not a readable {what}: {reason}")


def _first_line(err: BaseException) -> str:
    """The first sentence of ``err``'s message (torch's advice after it left out), or its type."""
    text = str(err).strip().splitlines()[0].strip() if str(err).strip() else ""
    return text.split(". ")[0].rstrip(".") or type(err).__name__


def load_checkpoint(path: str | os.PathLike, map_location: str | torch.device = "cpu") -> dict[str, Any]:
    """Load a checkpoint with ``weights_only=True`` and check that it is one of ours.

    Raises:
        FileNotFoundError: no file at ``path``.
        UserError: the file is not a torch file, not loadable safely (:func:`load_weights_only`),
            or not an sspe checkpoint.
    """
    path = Path(path)
    if not path.is_file():
        raise FileNotFoundError(f"checkpoint {path} does not exist (training writes OUT/last.pt)")
    ckpt = load_weights_only(path, map_location, "sspe checkpoint")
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

"""The files of a BOP dataset, one at a time: images, model meshes, the JSON annotation files and
masks, each read with an error that names the file and what was expected (:class:`sspe.data.bop.BopDataset`
indexes and serves them).
"""

from __future__ import annotations

import math
import os
from pathlib import Path
from typing import Any

import numpy as np
from PIL import Image

from sspe.errors import UserError
from sspe.provenance import read_json
from sspe.rundir import lock_holder
from sspe.scale import COMPLETE_MARKER

__all__ = ["DAMAGED_HINT", "NAMES_FILE", "ROTATION_TOLERANCE", "object_names", "resolve_object", "read_image",
           "read_model_mesh", "read_json_file", "read_dict", "numbers_of", "int_key", "read_mask", "visib_from_masks",
           "select_keypoints", "rotation_defects", "camera_defects", "check_finished"]


#: Appended to the error about an unreadable image or model file.
DAMAGED_HINT = ("restore the file; for the synthetic benchmark, rerun "
                 "`python data_scripts/make_synthetic.py` on it with --verify")


def check_finished(root: str | os.PathLike) -> None:
    """Refuse a dataset that is still being written: its lock is held (the synthetic generator, the
    downloader, :func:`sspe.rundir.lock_holder`), or it is a synthetic benchmark whose generation
    did not finish (``.config.json``, which the generator writes first, without ``.complete``,
    which it writes last). Reading either would train or score on part of the data.

    Raises:
        UserError: naming the folder and the holder's pid, or the command that finishes it.
    """
    root = Path(root)
    holder = lock_holder(root)
    if holder is not None:
        raise UserError(f"dataset {root} is still being written by {holder} (it holds {root / '.lock'}): "
                        "wait for it to finish")
    if (root / ".config.json").is_file() and not (root / COMPLETE_MARKER).is_file():
        try:
            config = read_json(root / ".config.json", "")
            options = f" --preset {config['preset']['name']} --seed {int(config['seed'])}"
            options += "".join(f" --{option} ..." for key, option in (("camera", "camera"), ("object", "mesh"))
                               if config.get(key) is not None)
        except (ValueError, KeyError, TypeError):
            options = " ..."
        raise UserError(f"dataset {root} is an unfinished synthetic benchmark (.config.json but no {COMPLETE_MARKER}: its "
                        f"generation was interrupted); finish it with `python data_scripts/make_synthetic.py "
                        f"--out {root}{options}`")


def read_image(path: str | os.PathLike, mode: str | None = None) -> np.ndarray:
    """The pixels of an image file (``mode``, e.g. ``"RGB"``, converts them; None keeps the file's).

    Raises:
        FileNotFoundError: no such file. ValueError: the file cannot be decoded (empty, truncated,
            not an image), naming the file.
    """
    path = Path(path)
    if not path.is_file():
        raise FileNotFoundError(f"missing image {path}")
    try:
        with Image.open(path) as im:
            return np.asarray(im.convert(mode) if mode else im)
    except (OSError, SyntaxError, ValueError, Image.DecompressionBombError) as err:
        raise ValueError(f"{path}: not a readable image ({str(err).strip() or type(err).__name__}); "
                         f"{DAMAGED_HINT}") from None


def check_image_size(path: str | os.PathLike, split: str, array: np.ndarray, image: np.ndarray) -> np.ndarray:
    """``array`` (a mask or a depth image read from ``path``) if it has ``image``'s height and width;
    else a :class:`UserError` naming the file, the split and both sizes."""
    if array.shape[:2] != image.shape[:2]:
        raise UserError(f"{path} (split {split!r}): expected the size of its image, {image.shape[1]} x "
                        f"{image.shape[0]}, got {array.shape[1]} x {array.shape[0]}")
    return array


def read_model_mesh(path: str | os.PathLike):
    """The ``trimesh.Trimesh`` of a model file (mm, vertices as stored, not processed).

    Raises:
        FileNotFoundError: no such file. ValueError: the file cannot be parsed (empty, truncated,
            not a mesh), naming the file.
    """
    import trimesh

    path = Path(path)
    if not path.is_file():
        raise FileNotFoundError(f"missing model {path}")
    try:
        mesh = trimesh.load(path, force="mesh", process=False)
    except Exception as err:  # noqa: BLE001 - trimesh raises ValueError, IndexError, struct.error, ...
        raise ValueError(f"{path}: not a readable model ({str(err).strip() or type(err).__name__}); "
                         f"{DAMAGED_HINT}") from None
    if len(mesh.vertices) == 0:
        raise ValueError(f"{path}: not a readable model (no vertices); {DAMAGED_HINT}")
    return mesh


#: A dataset's object names, ``models/names.json`` (``{"id": "name"}``): written by the synthetic
#: benchmark of a user's object (:mod:`sspe.data.synthetic.custom`), optional elsewhere.
NAMES_FILE = "names.json"


def object_names(root: str | os.PathLike) -> dict[int, str]:
    """The object names of a BOP dataset: ``models/names.json`` where present; else LINEMOD's names
    (:data:`sspe.data.linemod.OBJECT_NAMES`) when every id of its ``models/models_info.json`` is
    LINEMOD's (1-15) or it has none; else none (T-LESS, YCB-V, ...: objects go by id)."""
    from sspe.data import linemod

    models = Path(root) / "models"
    path = models / NAMES_FILE
    if path.is_file():
        data = read_dict(path)
        names = {int_key(path, k): v for k, v in data.items()}
        bad = [k for k, v in names.items() if not (isinstance(v, str) and v.strip() and not v.strip().isdigit())]
        if bad:
            raise ValueError(f"{path}: object {bad[0]}: expected a name (a word that is not a number), "
                             f"got {names[bad[0]]!r}")
        return {k: v.strip() for k, v in names.items()}
    info = models / "models_info.json"
    ids = {int_key(info, k) for k in read_dict(info)} if info.is_file() else set()
    return dict(linemod.OBJECT_NAMES) if ids <= set(linemod.OBJECT_NAMES) else {}


def resolve_object(root: str | os.PathLike, name_or_id: str | int) -> tuple[int, str]:
    """(BOP id, name) of ``--object``: an id, or a name of :func:`object_names` (case-insensitive).

    An id the dataset has no name for is named by its digits.

    Raises:
        ValueError: not a positive id nor a known name; the message lists the names.
    """
    names = object_names(root)
    if isinstance(name_or_id, (int, np.integer)) and not isinstance(name_or_id, bool) and name_or_id > 0:
        oid = int(name_or_id)
        return oid, names.get(oid, str(oid))
    text = str(name_or_id).strip()
    if text.isdigit() and int(text) > 0:
        return int(text), names.get(int(text), text)
    by_name = {v.lower(): k for k, v in names.items()}
    if text.lower() in by_name:
        oid = by_name[text.lower()]
        return oid, names[oid]
    known = ", ".join(f"{k} {v}" for k, v in sorted(names.items())) or "none (give the object's id)"
    raise ValueError(f"unknown object {name_or_id!r} in {root}; its objects by name: {known}")


def read_json_file(path: Path) -> Any:
    return read_json(path, f"missing BOP file {path}")


def read_dict(path: Path) -> dict:
    data = read_json_file(path)
    if not isinstance(data, dict):
        raise ValueError(f"{path}: expected an object keyed by id, got {type(data).__name__}")
    return data


def numbers_of(path: Path, where: str, entry: Any, key: str, length: int) -> list:
    """``entry[key]`` as a flat list of ``length`` finite numbers, or ValueError naming file and key."""
    if not isinstance(entry, dict) or key not in entry:
        raise ValueError(f"{path}: {where}: missing key {key!r}")
    value = entry[key]
    values = value if isinstance(value, list) else [value]
    if not all(type(v) in (int, float) and math.isfinite(v) for v in values):
        raise ValueError(f"{path}: {where}: key {key!r} must hold finite numbers, got {value!r}")
    if len(values) != length:
        raise ValueError(f"{path}: {where}: key {key!r} expected {length} numbers, got {len(values)}")
    return values


#: How far a ground-truth rotation may be from one: the largest entry of |R^T R - I| and |det R - 1|
#: (BOP files keep 6 to 8 digits; a rotation written with 4 decimals is still well inside).
ROTATION_TOLERANCE = 1e-3


def rotation_defects(R: np.ndarray, tol: float = ROTATION_TOLERANCE) -> dict[int, str]:
    """The matrices of ``R`` (N, 3, 3) that are not rotations (orthonormal and det +1 to ``tol``):
    ``{index: what is wrong}`` (the deviation found), for a message that names the file.

    >>> rotation_defects(np.stack([np.eye(3), 2 * np.eye(3)]))
    {1: 'not a rotation (expected R^T R = I and det R = +1 to 0.001; got max |R^T R - I| = 3, det R = 8)'}
    """
    R = np.asarray(R, dtype=np.float64).reshape(-1, 3, 3)  # (N, 3, 3)
    if not len(R):
        return {}
    off = np.abs(np.einsum("nji,njk->nik", R, R) - np.eye(3)).max(axis=(1, 2))  # (N,)
    det = np.linalg.det(R)  # (N,)
    bad = np.flatnonzero(~((off <= tol) & (np.abs(det - 1.0) <= tol)))
    return {int(i): f"not a rotation (expected R^T R = I and det R = +1 to {tol:g}; got max |R^T R - I| = "
                    f"{off[i]:.3g}, det R = {det[i]:.4g})" for i in bad}


def camera_defects(K: np.ndarray) -> dict[int, str]:
    """The matrices of ``K`` (N, 3, 3) that are not pinhole camera matrices ``[[fx, s, cx], [0, fy, cy],
    [0, 0, 1]]`` with positive finite focal lengths (so invertible): ``{index: what is wrong}``."""
    K = np.asarray(K, dtype=np.float64).reshape(-1, 3, 3)  # (N, 3, 3)
    ok = (np.isfinite(K).all(axis=(1, 2)) & (K[:, 0, 0] > 0) & (K[:, 1, 1] > 0) & (K[:, 1, 0] == 0)
          & (K[:, 2] == np.array([0.0, 0.0, 1.0])).all(axis=1))  # (N,)
    return {int(i): "not a camera matrix (expected [fx, s, cx, 0, fy, cy, 0, 0, 1] with positive focal lengths, "
                    f"so invertible; got {[float(v) for v in K[i].reshape(-1)]})" for i in np.flatnonzero(~ok)}


def int_key(path: Path, key: str) -> int:
    try:
        return int(key)
    except ValueError:
        raise ValueError(f"{path}: key {key!r} is not an integer id") from None


def read_mask(path: Path) -> np.ndarray:
    """(H, W) bool mask from a BOP mask png (non-zero is inside)."""
    if not path.is_file():
        raise FileNotFoundError(f"missing mask {path}")
    arr = read_image(path)
    return arr.any(axis=-1) if arr.ndim == 3 else arr > 0


def visib_from_masks(scene_dir: Path, im_id: int, gt_id: int) -> float:
    """BOP's visib_fract, |visible mask| / |full silhouette|, from mask_visib/ and mask/ (NaN if absent)."""
    full_path = scene_dir / "mask" / f"{im_id:06d}_{gt_id:06d}.png"
    if not full_path.is_file():
        return math.nan
    n_full = int(read_mask(full_path).sum())
    n_visib = int(read_mask(scene_dir / "mask_visib" / f"{im_id:06d}_{gt_id:06d}.png").sum())
    return n_visib / n_full if n_full else 0.0


def select_keypoints(points: np.ndarray, n: int) -> np.ndarray:
    from sspe.geometry import select_keypoints  # imported here: geometry is optional at index time

    return np.asarray(select_keypoints(points, n=n), dtype=np.float64)

"""Masks, poses and cameras of one object's instances, read once from a BOP split (Studies A, C, D).

The simulated-correspondence studies need, per object and split, only each instance's visible mask,
K, R, t and ids - no image. :func:`load_instances` reads them through :class:`sspe.data.bop.BopDataset`
and keeps each mask as the crop of its bounding box; with a cache folder the result is also stored as
one compressed ``.npz`` (keyed by the dataset's annotation files, so an edited dataset is re-read),
which makes later runs skip the image decoding. :func:`load_object` gathers what the metrics and the
pose loss need: keypoints, model points, diameter (``models_info``) and symmetry.
"""

from __future__ import annotations

import hashlib
import json
import os
import zipfile
import zlib
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from sspe.atomic import atomic_open
from sspe.data.bop import BopDataset
from sspe.data.linemod import object_id, object_name
from sspe.nn.pose_head import estimate_size_prior
from sspe.simulate import mask_box

__all__ = ["ObjectModel", "Instances", "load_object", "load_instances", "single_object_scenes", "size_prior_of",
           "keypoint_size_prior"]

_FORMAT = 1


@dataclass(frozen=True)
class ObjectModel:
    """What the experiments need to know about one object.

    Attributes:
        obj_id: BOP id. name: LINEMOD name.
        kpts_3d: (n, 3) keypoints in mm (bbox centre + farthest points, ``BopDataset.keypoints``).
        points: (N, 3) model vertices in mm (for ADD(-S) and the 2D projection metric).
        diameter: mm, from the dataset's ``models_info.json``.
        symmetric: scored with ADD-S (``BopDataset.is_symmetric``).
    """

    obj_id: int
    name: str
    kpts_3d: np.ndarray
    points: np.ndarray
    diameter: float
    symmetric: bool


@dataclass(frozen=True)
class Instances:
    """The annotated instances of one object in one split.

    Attributes:
        split: split name. obj_id: BOP id.
        ids: (N, 3) int (scene_id, im_id, gt_id).
        visib_fract: (N,) visible fraction (NaN where unknown).
        K, R: (N, 3, 3); t: (N, 3) mm (model -> camera).
        boxes: (N, 4) int (x0, y0, x1, y1) of the visible mask, exclusive ends; (0, 0, 0, 0) if empty.
        masks: N bool arrays, the visible mask cropped to its box (shape (0, 0) if empty).
        image_hw: (H, W) of the images.
    """

    split: str
    obj_id: int
    ids: np.ndarray
    visib_fract: np.ndarray
    K: np.ndarray
    R: np.ndarray
    t: np.ndarray
    boxes: np.ndarray
    masks: tuple
    image_hw: tuple

    def __len__(self) -> int:
        return len(self.ids)

    def full_mask(self, i: int) -> np.ndarray:
        """The (H, W) bool visible mask of instance i."""
        out = np.zeros(self.image_hw, bool)
        x0, y0, x1, y1 = self.boxes[i]
        out[y0:y1, x0:x1] = self.masks[i]
        return out

    def nonempty(self) -> np.ndarray:
        """Indices of the instances with at least one visible pixel."""
        return np.flatnonzero([m.size > 0 and m.any() for m in self.masks])


def single_object_scenes(root: str | os.PathLike, split: str, obj: int | str) -> list[int] | None:
    """Scenes of ``split`` that show ``obj`` alone, per the synthetic benchmark's convention.

    The generator (``sspe.data.synthetic``) renders an object's single-object training images in the
    scene whose id is the object id. Returns ``[obj_id]`` when that scene exists, else None (all scenes).
    """
    oid = object_id(obj)
    return [oid] if (Path(root) / split / f"{oid:06d}").is_dir() else None


def load_object(root: str | os.PathLike, split: str, obj: int | str, n_keypoints: int = 9) -> ObjectModel:
    """Keypoints, model points, diameter and symmetry of ``obj`` (any split of the dataset that has it)."""
    oid = object_id(obj)
    ds = BopDataset(root, split, obj_id=oid, cache_keypoints=False)
    return ObjectModel(oid, object_name(oid), ds.keypoints(oid, n_keypoints),
                       np.array(ds.model_points(oid)), ds.diameter(oid, "models_info"), ds.is_symmetric(oid))


def _cache_key(root: Path, split: str, oid: int, scene_ids, min_visib_fract: float) -> str:
    files = sorted((root / split).glob("*/scene_gt*.json"))
    stamp = [(p.relative_to(root).as_posix(), p.stat().st_size, p.stat().st_mtime_ns) for p in files]
    text = json.dumps([_FORMAT, str(root.resolve()), split, oid, scene_ids, min_visib_fract, stamp])
    return hashlib.sha1(text.encode()).hexdigest()[:16]


def _pack(inst: Instances) -> dict:
    flat = np.concatenate([m.reshape(-1) for m in inst.masks]) if len(inst) else np.zeros(0, bool)
    sizes = np.array([m.shape for m in inst.masks], np.int64).reshape(-1, 2)
    return {"ids": inst.ids, "visib_fract": inst.visib_fract, "K": inst.K, "R": inst.R, "t": inst.t,
            "boxes": inst.boxes, "sizes": sizes, "bits": np.packbits(flat), "n_bits": np.int64(flat.size),
            "image_hw": np.array(inst.image_hw), "split": np.array(inst.split),
            "obj_id": np.int64(inst.obj_id)}


def _unpack(data) -> Instances:
    flat = np.unpackbits(data["bits"], count=int(data["n_bits"])).astype(bool)
    masks, start = [], 0
    for h, w in data["sizes"]:
        masks.append(flat[start:start + h * w].reshape(h, w))
        start += h * w
    return Instances(str(data["split"]), int(data["obj_id"]), data["ids"], data["visib_fract"], data["K"],
                     data["R"], data["t"], data["boxes"], tuple(masks),
                     tuple(int(v) for v in data["image_hw"]))


def load_instances(root: str | os.PathLike, split: str, obj: int | str, *, scene_ids=None,
                   min_visib_fract: float = 0.0, cache_dir: str | os.PathLike | None = None,
                   progress: bool = False) -> Instances:
    """Read the instances of ``obj`` in ``split`` (all of them, as BopDataset lists them).

    Args:
        root: BOP dataset root.
        split: split folder, e.g. ``"train"``, ``"test_lm"``, ``"test_lmo"``.
        obj: object id or LINEMOD name.
        scene_ids: keep only these scenes (None: all).
        min_visib_fract: keep instances with at least this visible fraction (0: all, also the
            invisible ones, which the evaluation counts as failures).
        cache_dir: folder for the ``.npz`` cache (created); None reads the dataset every time.
        progress: show a tqdm bar while reading.
    """
    root = Path(root)
    oid = object_id(obj)
    scene_list = None if scene_ids is None else sorted(int(s) for s in scene_ids)
    cache = None
    if cache_dir is not None:
        key = _cache_key(root, split, oid, scene_list, float(min_visib_fract))
        cache = Path(cache_dir) / f"{object_name(oid)}_{split}_{key}.npz"
        if cache.is_file():
            try:
                with np.load(cache) as data:
                    return _unpack(data)
            except (OSError, ValueError, KeyError, EOFError, zipfile.BadZipFile, zlib.error):
                pass  # a truncated or corrupt cache: read the dataset again and rewrite it
    ds = BopDataset(root, split, obj_id=oid, scene_ids=scene_list, min_visib_fract=min_visib_fract,
                    cache_keypoints=False)
    ids, visib, Ks, Rs, ts, boxes, masks = [], [], [], [], [], [], []
    image_hw = None
    indices = range(len(ds))
    if progress:
        from tqdm.auto import tqdm

        indices = tqdm(indices, desc=f"read {object_name(oid)}/{split}", leave=False)
    for i in indices:
        s = ds[i]
        image_hw = s["mask"].shape
        box = mask_box(s["mask"])
        x0, y0, x1, y1 = box if box is not None else (0, 0, 0, 0)
        ids.append((s["scene_id"], s["im_id"], s["gt_id"]))
        visib.append(s["visib_fract"])
        Ks.append(s["K"])
        Rs.append(s["R"])
        ts.append(s["t"])
        boxes.append((x0, y0, x1, y1))
        masks.append(np.ascontiguousarray(s["mask"][y0:y1, x0:x1]))
    inst = Instances(split, oid, np.array(ids, np.int64).reshape(-1, 3), np.array(visib, np.float64),
                     np.array(Ks, np.float64).reshape(-1, 3, 3), np.array(Rs, np.float64).reshape(-1, 3, 3),
                     np.array(ts, np.float64).reshape(-1, 3), np.array(boxes, np.int64).reshape(-1, 4),
                     tuple(masks), tuple(image_hw) if image_hw else (0, 0))
    if cache is not None:
        with atomic_open(cache, "wb", parents=True) as f:
            np.savez_compressed(f, **_pack(inst))
    return inst


def size_prior_of(instances: Instances, anchor: str = "pixels", kpts_3d=None) -> float:
    """k of the ``"size"`` translation for one object: :func:`sspe.nn.pose_head.estimate_size_prior`
    over its (non-empty) training instances' visible pixels and depths (``anchor="pixels"``) or
    their true projected keypoints and depths (``anchor="keypoints"``, with ``kpts_3d`` (n, 3) mm:
    the frame of the head's voted keypoints)."""
    if anchor == "keypoints":
        if kpts_3d is None:
            raise ValueError("expected kpts_3d for the keypoint anchor's k")
        return keypoint_size_prior(np.asarray(kpts_3d, np.float64), instances)
    if anchor != "pixels":
        raise ValueError(f"expected anchor 'pixels' or 'keypoints', got {anchor!r}")
    xy, depths = [], []
    for i in instances.nonempty():
        ys, xs = np.nonzero(instances.masks[i])
        x0, y0 = int(instances.boxes[i][0]), int(instances.boxes[i][1])
        K = instances.K[i]
        xy.append(np.stack([(xs + x0 - K[0, 2]) / K[0, 0], (ys + y0 - K[1, 2]) / K[1, 1]], axis=1))
        depths.append(float(instances.t[i][2]))
    if not xy:
        raise ValueError(f"no non-empty training instance of object {instances.obj_id} to estimate k from")
    return estimate_size_prior(xy, depths)


def keypoint_size_prior(kpts_3d: np.ndarray, instances: Instances) -> float:
    """k over the training poses: the median of z s, s the RMS radius of the projected keypoints."""
    usable = instances.nonempty()
    if len(usable) == 0:
        raise ValueError(f"no non-empty training instance of object {instances.obj_id} to estimate k from")
    R, t = instances.R[usable], instances.t[usable]
    X = np.einsum("bij,nj->bni", R, kpts_3d) + t[:, None]  # (N, n, 3) camera frame
    return estimate_size_prior(list(X[..., :2] / X[..., 2:3]), t[:, 2])

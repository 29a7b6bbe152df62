"""Masks, poses and cameras of one object's instances, read once from a BOP split (Studies A, C, D).

The simulated-correspondence studies need, per object and split, only each instance's visible mask,
K, R, t and ids - no image. :func:`load_instances` reads them through :class:`sspe.data.bop.BopDataset`
and keeps each mask as the crop of its bounding box; with a cache folder the result is also stored as
one compressed ``.npz``, keyed by a content digest of every file the instances are read from (the
scenes' ``scene_gt.json``, ``scene_camera.json`` and ``scene_gt_info.json``, the models, and each
instance's ``mask_visib/`` and ``mask/`` png: :func:`instances_key`), so that an edited pose, camera
or mask is read again; this makes later runs skip the image decoding. :func:`instances_digest` is
the digest of what was read, for the caches built on the instances (heads, voting). :func:`load_object` gathers what the metrics and the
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
from sspe.provenance import sha256_file
from sspe.simulate import mask_box

__all__ = ["ObjectModel", "Instances", "load_object", "load_instances", "single_object_scenes", "size_prior_of",
           "keypoint_size_prior", "instances_key", "instances_digest", "object_digest"]

_FORMAT = 2  # 2: keyed by the files' contents (1: by scene_gt*.json's sizes and times)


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


def instances_key(ds: BopDataset, split: str, oid: int, scene_ids, min_visib_fract: float) -> str:
    """Content digest of everything :func:`load_instances` reads for ``ds``'s samples: the scene
    files and models (:meth:`BopDataset.annotation_digest`) and each sample's visible and full mask
    files (their sha256; the images are read for their size only and are not part of it)."""
    h = hashlib.sha256(json.dumps([_FORMAT, split, oid, scene_ids, min_visib_fract]).encode())
    h.update(ds.annotation_digest().encode())
    for sample in ds.samples:
        scene_dir = ds.split_dir / f"{sample.scene_id:06d}"
        for folder in ("mask_visib", "mask"):
            path = scene_dir / folder / f"{sample.im_id:06d}_{sample.gt_id:06d}.png"
            h.update(f"{folder}/{path.name}\0{sha256_file(path) if path.is_file() else '-'}\n".encode())
    return h.hexdigest()[:16]


def instances_digest(inst: Instances, indices=None) -> str:
    """sha256 of the instances' contents (ids, visible fractions, K, R, t, boxes, masks, image size),
    of all of them or of ``indices``: the key of a cache computed from them."""
    idx = np.arange(len(inst)) if indices is None else np.asarray(indices, np.int64).reshape(-1)
    h = hashlib.sha256(json.dumps([inst.split, int(inst.obj_id), list(inst.image_hw)]).encode())
    for array in (inst.ids[idx], inst.visib_fract[idx], inst.K[idx], inst.R[idx], inst.t[idx], inst.boxes[idx]):
        h.update(np.ascontiguousarray(array).tobytes())
    for i in idx:
        mask = inst.masks[int(i)]
        h.update(np.array(mask.shape, np.int64).tobytes() + np.packbits(mask.reshape(-1)).tobytes())
    return h.hexdigest()


def object_digest(obj: ObjectModel) -> str:
    """sha256 of what the metrics and pose loss read of an object (keypoints, points, diameter, symmetry)."""
    h = hashlib.sha256(json.dumps([int(obj.obj_id), float(obj.diameter), bool(obj.symmetric)]).encode())
    for array in (obj.kpts_3d, obj.points):
        h.update(np.ascontiguousarray(np.asarray(array, np.float64)).tobytes())
    return h.hexdigest()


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
    ds = BopDataset(root, split, obj_id=oid, scene_ids=scene_list, min_visib_fract=min_visib_fract,
                    cache_keypoints=False)
    if cache_dir is not None:
        key = instances_key(ds, split, oid, scene_list, float(min_visib_fract))
        cache = Path(cache_dir) / f"{object_name(oid)}_{split}_{key}.npz"
        if cache.is_file():
            try:
                with np.load(cache) as data:
                    return _unpack(data)
            except (OSError, ValueError, KeyError, EOFError, zipfile.BadZipFile, zlib.error):
                pass  # a truncated or corrupt cache: read the dataset again and rewrite it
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

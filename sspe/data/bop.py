"""BOP-format datasets: LINEMOD (``lm``), Occlusion LINEMOD (``lmo``) and the synthetic benchmark.

The paper's experiments (Sec. 3.2) train and evaluate one model per object on LINEMOD and
Occlusion LINEMOD. :class:`BopDataset` reads them, and the project's synthetic benchmark, from the BOP
layout::

    root/models/obj_XXXXXX.ply                      (mm) and models/models_info.json
    root/<split>/<scene:06d>/rgb|gray/<im:06d>.png|jpg
    root/<split>/<scene:06d>/mask_visib/<im:06d>_<gt:06d>.png, mask/, depth/
    root/<split>/<scene:06d>/scene_gt.json, scene_camera.json, scene_gt_info.json

Choices where the BOP format leaves room:

* **One sample per annotated instance** of the selected object. By default every annotated instance is
  listed, also those with no visible pixel (``min_visib_fract=0.0`` keeps ``visib_fract >= 0``): the
  paper evaluates on all 1214 Occlusion LINEMOD test images and states no visibility cut, so none is
  made. The BOP challenge counts instances with ``visib_fract >= 0.1``: pass ``min_visib_fract=0.1``
  or its ``targets`` file. For training, a positive ``min_visib_fract`` avoids empty masks.
* **visib_fract** comes from ``scene_gt_info.json``. Where that file is absent the index holds NaN and
  ``ds[i]`` computes it as ``|mask_visib| / |mask|`` when ``mask/`` exists (NaN otherwise); a positive
  ``min_visib_fract`` then reads those masks while indexing (the only case in which indexing reads images).
* **Symmetry**: ``symmetric_ids=None`` takes it from ``models_info.json`` (non-empty
  ``symmetries_discrete`` or ``symmetries_continuous``); an explicit collection, e.g.
  :data:`sspe.data.linemod.SYMMETRIC_OBJECT_IDS` (the PVNet lineage's eggbox and glue), is used as is.
* ``depth_scale`` defaults to 1.0 where ``scene_camera.json`` omits it.
"""

from __future__ import annotations

import hashlib
import json
import math
import os
from pathlib import Path
from typing import Any, Iterable, NamedTuple

import numpy as np

from sspe.data import linemod
from sspe.data.bop_files import (camera_defects, check_finished, check_image_size, int_key, numbers_of, object_names, read_dict, read_image, read_json_file,
                                read_mask, read_model_mesh, resolve_object, rotation_defects, select_keypoints,
                                visib_from_masks)
from sspe.errors import UserError
from sspe.provenance import atomic_write_json, sha256_file

__all__ = ["BopDataset", "BopSample", "GET_DATA_HINT", "IMAGE_SUFFIXES"]

#: How to obtain a dataset; appended to the error raised for a missing root.
GET_DATA_HINT = (
    "get the real data with `python data_scripts/download_bop.py lm --out data/` (or `lmo`), or "
    "generate the synthetic benchmark with "
    "`python data_scripts/make_synthetic.py --preset cpu --out data/synth/cpu`"
)
IMAGE_SUFFIXES = (".png", ".jpg", ".jpeg", ".tif", ".tiff")


class BopSample(NamedTuple):
    """Index record of one annotated object instance (no image data)."""

    scene_id: int
    im_id: int
    gt_id: int  # position of the instance in scene_gt.json[im_id]
    obj_id: int
    visib_fract: float  # from scene_gt_info.json; NaN where that file is absent


class BopDataset:
    """Object instances of one split of a BOP dataset, one sample per annotated instance.

    Indexing reads only the JSON files; ``ds[i]`` loads the images. The dataset keeps no open file and
    pickles without its mesh cache, so it works in ``torch.utils.data.DataLoader`` workers.

    Args:
        root: dataset root holding ``models/`` and the split folders (e.g. ``data/lm``).
        split: split folder, e.g. ``"test"``, ``"train_pbr"``, ``"test_lmo"``.
        obj_id: keep only this object (id, or LINEMOD name such as ``"ape"``); None keeps all.
        scene_ids: keep only these scenes; None keeps all.
        targets: path to a BOP targets json (e.g. ``test_targets_bop19.json``); keeps the instances
            whose (scene_id, im_id, obj_id) it lists.
        min_visib_fract: keep instances with ``visib_fract >= min_visib_fract`` (default 0: all).
        load_depth: add ``depth`` (H, W) float32 mm to each sample.
        symmetric_ids: ids scored as symmetric; None reads ``models_info.json`` (see module docstring).
        cache_keypoints: also keep keypoints in ``models/keypoints_obj_XXXXXX.json`` when writable.

    ``ds[i]`` is a dict: ``image`` (H, W, 3) uint8 RGB, ``mask`` (H, W) bool visible part, ``K`` (3, 3)
    float64, ``R`` (3, 3) float64 model->camera, ``t`` (3,) float64 mm, ``obj_id``, ``scene_id``,
    ``im_id``, ``gt_id`` (int), ``visib_fract`` (float) and, with ``load_depth``, ``depth``.

    >>> ds = BopDataset("data/lmo", "test", obj_id="ape")  # doctest: +SKIP
    >>> ds[0]["R"].shape, ds.diameter("ape", source="pvnet")  # doctest: +SKIP
    ((3, 3), 97.4298)
    """

    def __init__(
        self,
        root: str | os.PathLike,
        split: str,
        obj_id: int | str | None = None,
        *,
        scene_ids: Iterable[int] | None = None,
        targets: str | os.PathLike | None = None,
        min_visib_fract: float = 0.0,
        load_depth: bool = False,
        symmetric_ids: Iterable[int] | None = None,
        cache_keypoints: bool = True,
    ) -> None:
        self.root = Path(root)
        self.split = str(split)
        self.load_depth = bool(load_depth)
        self.cache_keypoints = bool(cache_keypoints)
        self.min_visib_fract = float(min_visib_fract)
        if not 0.0 <= self.min_visib_fract <= 1.0:
            raise ValueError(f"min_visib_fract: expected a value in [0, 1], got {min_visib_fract!r}")
        self._symmetric_ids = None if symmetric_ids is None else frozenset(int(i) for i in symmetric_ids)
        if not self.root.is_dir():
            raise FileNotFoundError(f"BOP dataset root {self.root} does not exist; {GET_DATA_HINT}")
        check_finished(self.root)  # not a benchmark still being generated or downloaded
        self.split_dir = self.root / self.split
        if not self.split_dir.is_dir():
            raise FileNotFoundError(
                f"split {self.split!r} not found in {self.root}; splits present: {self.splits(self.root)}"
            )
        scenes = {int(p.name): p for p in sorted(self.split_dir.iterdir())
                  if p.is_dir() and p.name.isdigit()}
        if not scenes:
            raise FileNotFoundError(f"no scene folders (6-digit names) in {self.split_dir}")
        if scene_ids is not None:
            wanted = sorted({int(s) for s in scene_ids})
            unknown = [s for s in wanted if s not in scenes]
            if unknown:
                raise ValueError(f"scene_ids: scenes {unknown} not in {self.split_dir}; "
                                 f"present: {sorted(scenes)}")
            scenes = {s: scenes[s] for s in wanted}
        target_set = None if targets is None else self._read_targets(Path(targets))
        wanted_obj = None if obj_id is None else self._parse_obj(obj_id)
        self._meshes: dict[int, Any] = {}
        self._points: dict[int, np.ndarray] = {}
        self._keypoints: dict[tuple[int, int], np.ndarray] = {}
        self._models_info: dict[int, dict] | None = None
        self._build_index(scenes, wanted_obj, target_set)
        if wanted_obj is not None and wanted_obj not in self.annotated_obj_ids:
            raise ValueError(
                f"object {obj_id!r} is not annotated in scenes {sorted(scenes)} of {self.split_dir}; "
                f"{self._present()}"
            )

    # ------------------------------------------------------------------ index
    @staticmethod
    def splits(root: str | os.PathLike) -> list[str]:
        """Names of the folders of ``root`` that hold scene folders (the splits present)."""
        root = Path(root)
        if not root.is_dir():
            return []
        return sorted(
            p.name for p in root.iterdir()
            if p.is_dir() and any(c.is_dir() and c.name.isdigit() for c in p.iterdir())
        )

    def _read_targets(self, path: Path) -> set[tuple[int, int, int]]:
        data = read_json_file(path)
        if not isinstance(data, list):
            raise ValueError(f"{path}: expected a list of targets, got {type(data).__name__}")
        out = set()
        for i, entry in enumerate(data):
            for key in ("scene_id", "im_id", "obj_id"):
                if not isinstance(entry, dict) or key not in entry:
                    raise ValueError(f"{path}: target {i}: missing key {key!r}")
            out.add((int(entry["scene_id"]), int(entry["im_id"]), int(entry["obj_id"])))
        return out

    def object_id(self, obj: int | str) -> int:
        """The BOP id of ``obj``: an id, or a name (``models/names.json``, or LINEMOD's; case-insensitive).

        Raises:
            ValueError: neither; the message lists the dataset's objects.
        """
        return self._parse_obj(obj)

    def _parse_obj(self, obj_id: int | str) -> int:
        if isinstance(obj_id, (int, np.integer)) and not isinstance(obj_id, bool) and obj_id > 0:
            return int(obj_id)
        if isinstance(obj_id, str) and obj_id.strip().isdigit() and int(obj_id) > 0:
            return int(obj_id)
        try:
            return resolve_object(self.root, obj_id)[0]  # models/names.json, or LINEMOD's names
        except ValueError:
            raise ValueError(f"unknown object {obj_id!r}; {self._present()}") from None

    def _present(self) -> str:
        ids = getattr(self, "annotated_obj_ids", ())
        where = "objects annotated there" if ids else f"objects with models in {self.root}"
        if not ids:
            ids = tuple(sorted(int(p.stem[4:]) for p in (self.root / "models").glob("obj_*.ply")
                               if p.stem[4:].isdigit()))
        known = object_names(self.root)
        names = [f"{i} ({known[i]})" if i in known else str(i) for i in ids]
        return f"{where}: {', '.join(names) or 'none'}"

    def _build_index(self, scenes: dict[int, Path], wanted_obj: int | None, target_set) -> None:
        samples: list[BopSample] = []
        rows: list[list] = []  # per sample: R row-major (9), t mm (3), K row-major (9), depth_scale
        annotated: set[int] = set()
        for scene_id, scene_dir in scenes.items():
            gt_path, cam_path = scene_dir / "scene_gt.json", scene_dir / "scene_camera.json"
            info_path = scene_dir / "scene_gt_info.json"
            scene_gt, scene_cam = read_dict(gt_path), read_dict(cam_path)
            scene_info = read_dict(info_path) if info_path.is_file() else None
            for key in sorted(scene_gt, key=lambda k: int_key(gt_path, k)):
                im_id, instances, cam = int_key(gt_path, key), scene_gt[key], None
                if not isinstance(instances, list):
                    raise ValueError(f"{gt_path}: image {key!r}: expected a list of instances")
                infos = None if scene_info is None else scene_info.get(key)
                if scene_info is not None and (not isinstance(infos, list) or len(infos) != len(instances)):
                    raise ValueError(f"{info_path}: image {key!r}: expected {len(instances)} entries "
                                     "as in scene_gt.json")
                for gt_id, inst in enumerate(instances):
                    where = f"image {key!r} instance {gt_id}"
                    oid = int(numbers_of(gt_path, where, inst, "obj_id", 1)[0])
                    annotated.add(oid)
                    if (wanted_obj is not None and oid != wanted_obj) or (
                        target_set is not None and (scene_id, im_id, oid) not in target_set
                    ):
                        continue
                    if infos is not None:
                        visib = float(numbers_of(info_path, where, infos[gt_id], "visib_fract", 1)[0])
                    elif self.min_visib_fract > 0:  # the slow path: read the masks now
                        visib = visib_from_masks(scene_dir, im_id, gt_id)
                        if math.isnan(visib):
                            raise ValueError(f"min_visib_fract={self.min_visib_fract} needs visib_fract, but "
                                             f"{info_path} and {scene_dir / 'mask'} are both absent")
                    else:
                        visib = math.nan
                    if self.min_visib_fract > 0 and not visib >= self.min_visib_fract:
                        continue
                    if cam is None:
                        if key not in scene_cam:
                            raise ValueError(f"{cam_path}: missing image {key!r} (listed in {gt_path.name})")
                        cam = numbers_of(cam_path, f"image {key!r}", scene_cam[key], "cam_K", 9) + (
                            numbers_of(cam_path, f"image {key!r}", scene_cam[key], "depth_scale", 1)
                            if "depth_scale" in scene_cam[key] else [1.0]
                        )
                    R = numbers_of(gt_path, where, inst, "cam_R_m2c", 9)  # row-major 3 x 3
                    t = numbers_of(gt_path, where, inst, "cam_t_m2c", 3)  # mm
                    samples.append(BopSample(scene_id, im_id, gt_id, oid, visib))
                    rows.append(R + t + cam)
        self.samples: list[BopSample] = samples
        self.annotated_obj_ids: tuple[int, ...] = tuple(sorted(annotated))
        #: Objects with at least one sample in this dataset.
        self.obj_ids: tuple[int, ...] = tuple(sorted({s.obj_id for s in samples}))
        table = np.asarray(rows, dtype=np.float64).reshape(len(samples), 22)  # (N, 22)
        self._R = table[:, :9].reshape(-1, 3, 3)  # (N, 3, 3) model -> camera
        self._t = table[:, 9:12]  # (N, 3) mm
        self._K = table[:, 12:21].reshape(-1, 3, 3)  # (N, 3, 3)
        self._depth_scale = table[:, 21]  # (N,) mm per depth unit
        self._check_index()

    def _check_index(self) -> None:
        """Poses are rotations, cameras pinhole matrices, depth scales and visible fractions in range;
        else UserError naming the file, the image and the instance (checked where they are read)."""
        checks = [("scene_gt.json", "cam_R_m2c", rotation_defects(self._R)),
                  ("scene_camera.json", "cam_K", camera_defects(self._K)),
                  ("scene_camera.json", "depth_scale", {int(i): f"expected a positive number, got {self._depth_scale[i]}"
                                                        for i in np.flatnonzero(~(self._depth_scale > 0))}),
                  ("scene_gt_info.json", "visib_fract", {int(i): f"expected a fraction in [0, 1], got {s.visib_fract}"
                                                         for i, s in enumerate(self.samples) if not 0 <= s.visib_fract <= 1
                                                         and not math.isnan(s.visib_fract)})]
        for name, key, bad in checks:
            if bad:
                i, why = min(bad.items())
                s = self.samples[i]
                where = f"image '{s.im_id}'" + ("" if name == "scene_camera.json" else f" instance {s.gt_id}")
                raise UserError(f"{self.split_dir / f'{s.scene_id:06d}' / name}: {where}: key {key!r}: {why}")

    # ------------------------------------------------------------------ samples
    def __len__(self) -> int:
        return len(self.samples)

    def __repr__(self) -> str:
        return (f"BopDataset(root={str(self.root)!r}, split={self.split!r}, samples={len(self)}, "
                f"obj_ids={self.obj_ids})")

    def image_path(self, scene_id: int, im_id: int) -> Path:
        """Path of the colour (``rgb/``) or grayscale (``gray/``) image, found by file stem."""
        scene_dir = self.split_dir / f"{scene_id:06d}"
        for sub in ("rgb", "gray"):
            for suffix in IMAGE_SUFFIXES:
                path = scene_dir / sub / f"{im_id:06d}{suffix}"
                if path.is_file():
                    return path
        raise FileNotFoundError(f"no image {im_id:06d}.png|jpg in {scene_dir / 'rgb'} "
                                f"or {scene_dir / 'gray'}")

    def __getitem__(self, index: int) -> dict[str, Any]:
        if not -len(self) <= index < len(self):
            raise IndexError(f"index {index} out of range for a dataset of {len(self)} samples")
        index = index % len(self)
        s = self.samples[index]
        scene_dir = self.split_dir / f"{s.scene_id:06d}"
        image = read_image(self.image_path(s.scene_id, s.im_id), "RGB").astype(np.uint8, copy=False)  # (H, W, 3)
        mask_path = scene_dir / "mask_visib" / f"{s.im_id:06d}_{s.gt_id:06d}.png"
        mask = check_image_size(mask_path, self.split, read_mask(mask_path), image)  # (H, W)
        visib = s.visib_fract
        if math.isnan(visib):  # no scene_gt_info.json: from the masks, NaN without mask/
            visib = visib_from_masks(scene_dir, s.im_id, s.gt_id)
        sample = {
            "image": image, "mask": mask, "K": self._K[index].copy(), "R": self._R[index].copy(),
            "t": self._t[index].copy(), "obj_id": s.obj_id, "scene_id": s.scene_id, "im_id": s.im_id,
            "gt_id": s.gt_id, "visib_fract": float(visib),
        }
        if self.load_depth:
            candidates = [scene_dir / "depth" / f"{s.im_id:06d}{x}" for x in (".png", ".tif")]
            depth_path = next((p for p in candidates if p.is_file()), None)
            if depth_path is None:
                raise FileNotFoundError(f"load_depth=True but no depth image {s.im_id:06d}.png "
                                        f"in {scene_dir / 'depth'}")
            raw = check_image_size(depth_path, self.split, read_image(depth_path), image).astype(np.float32)  # (H, W)
            sample["depth"] = raw * np.float32(self._depth_scale[index])  # (H, W) mm
        return sample

    def __getstate__(self) -> dict:
        state = self.__dict__.copy()
        state["_meshes"], state["_points"] = {}, {}  # reloaded on demand in each worker
        return state

    # ------------------------------------------------------------------ models
    def _model_path(self, obj_id: int) -> Path:
        path = self.root / "models" / f"obj_{obj_id:06d}.ply"
        if not path.is_file():
            raise FileNotFoundError(f"missing model {path}; {self._present()}")
        return path

    def model_mesh(self, obj_id: int | str):
        """The object's ``trimesh.Trimesh`` in mm (``models/obj_XXXXXX.ply``, vertices as stored)."""
        oid = self._parse_obj(obj_id)
        if oid not in self._meshes:
            self._meshes[oid] = read_model_mesh(self._model_path(oid))
        return self._meshes[oid]

    def model_sha256(self, obj_id: int | str) -> str:
        """Hex sha256 of the object's model file (``models/obj_XXXXXX.ply``)."""
        return sha256_file(self._model_path(self._parse_obj(obj_id)))

    def annotation_digest(self) -> str:
        """Hex sha256 identifying what this dataset's samples are made of: the three scene files of
        every scene with a sample, ``models/models_info.json`` and the models of its objects (file
        names and contents; the images are not read: an edited image keeps the digest)."""
        digest = hashlib.sha256()
        files = [self.split_dir / f"{scene:06d}" / name for scene in sorted({s.scene_id for s in self.samples})
                 for name in ("scene_gt.json", "scene_camera.json", "scene_gt_info.json")]
        files += [self.root / "models" / "models_info.json"] + [self._model_path(o) for o in self.obj_ids]
        for path in files:
            if path.is_file():
                digest.update(f"{path.relative_to(self.root).as_posix()}\0{sha256_file(path)}\n".encode())
        return digest.hexdigest()

    def model_points(self, obj_id: int | str) -> np.ndarray:
        """(N, 3) float64 model vertices in mm (cached, read-only array)."""
        oid = self._parse_obj(obj_id)
        if oid not in self._points:
            points = np.array(self.model_mesh(oid).vertices, dtype=np.float64)  # (N, 3) mm
            points.flags.writeable = False  # shared cache: copy before modifying
            self._points[oid] = points
        return self._points[oid]

    def models_info(self, obj_id: int | str) -> dict:
        """The object's entry of ``models/models_info.json`` (diameter, min/size, symmetries)."""
        oid = self._parse_obj(obj_id)
        if self._models_info is None:
            path = self.root / "models" / "models_info.json"
            data = read_dict(path)
            self._models_info = {int_key(path, k): v for k, v in data.items()}
        if oid not in self._models_info:
            raise ValueError(f"object {oid} not in {self.root / 'models' / 'models_info.json'}; "
                             f"it lists {sorted(self._models_info)}")
        return self._models_info[oid]

    def diameter(self, obj_id: int | str, source: str = "models_info") -> float:
        """Object diameter in mm (max distance between two model vertices).

        Args:
            obj_id: object id or LINEMOD name.
            source: ``"models_info"`` (this dataset's ``models_info.json``), ``"bop"`` or ``"pvnet"``
                (the published tables of :func:`sspe.data.linemod.reference_diameter_mm`; ``"pvnet"``
                is the paper's protocol).
        """
        if source not in linemod.DIAMETER_SOURCES:
            raise ValueError(f"source: expected one of {linemod.DIAMETER_SOURCES}, got {source!r}")
        oid = self._parse_obj(obj_id)
        if source != "models_info":
            return linemod.reference_diameter_mm(oid, source)
        path = self.root / "models" / "models_info.json"
        diameter = float(numbers_of(path, f"object {oid}", self.models_info(oid), "diameter", 1)[0])
        if not diameter > 0:
            raise UserError(f"{path}: object {oid}: key 'diameter': expected a positive length in mm, got {diameter:g}")
        return diameter

    def is_symmetric(self, obj_id: int | str) -> bool:
        """Whether the object is scored with ADD-S: ``symmetric_ids`` if given, else models_info.json."""
        oid = self._parse_obj(obj_id)
        if self._symmetric_ids is not None:
            return oid in self._symmetric_ids
        info = self.models_info(oid)
        return bool(info.get("symmetries_discrete")) or bool(info.get("symmetries_continuous"))

    def keypoints(self, obj_id: int | str, n: int = 9) -> np.ndarray:
        """(n, 3) float64 keypoints in mm: bbox centre, then n - 1 farthest model vertices.

        Computed once per object by :func:`sspe.geometry.select_keypoints`, kept in memory and, with
        ``cache_keypoints`` and a writable ``models/``, in ``models/keypoints_obj_XXXXXX.json`` (keyed by
        the model's sha256, so an edited model is recomputed).
        """
        oid = self._parse_obj(obj_id)
        if isinstance(n, bool) or not isinstance(n, (int, np.integer)) or n < 1:
            raise ValueError(f"n: expected a positive number of keypoints, got {n!r}")
        n = int(n)
        if (oid, n) in self._keypoints:
            return self._keypoints[(oid, n)].copy()
        model_path = self._model_path(oid)
        cache_path = model_path.with_name(f"keypoints_obj_{oid:06d}.json")
        digest = sha256_file(model_path) if self.cache_keypoints else None
        kpts = self._read_keypoint_cache(cache_path, n, digest) if self.cache_keypoints else None
        if kpts is None:
            kpts = select_keypoints(self.model_points(oid), n)
            if kpts.shape != (n, 3):
                raise ValueError(f"select_keypoints returned shape {kpts.shape}, expected ({n}, 3)")
            if self.cache_keypoints and os.access(cache_path.parent, os.W_OK):
                record = {"obj_id": oid, "n": n, "model_sha256": digest, "keypoints_mm": kpts.tolist()}
                try:
                    atomic_write_json(cache_path, record)
                except OSError:
                    pass  # a read-only or full disk only loses the on-disk cache
        self._keypoints[(oid, n)] = kpts
        return kpts.copy()

    @staticmethod
    def _read_keypoint_cache(path: Path, n: int, digest: str | None) -> np.ndarray | None:
        try:
            with open(path, encoding="utf-8") as f:
                record = json.load(f)
            kpts = np.asarray(record["keypoints_mm"], dtype=np.float64)
            if record["model_sha256"] != digest or kpts.shape != (n, 3) or not np.all(np.isfinite(kpts)):
                return None
            return kpts
        except (OSError, ValueError, KeyError, TypeError):
            return None

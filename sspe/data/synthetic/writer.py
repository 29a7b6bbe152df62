"""BOP-format output of the synthetic benchmark: models, images, masks, per-scene JSON.

Layout (as BOP, readable by :class:`sspe.data.bop.BopDataset`)::

    <out>/.config.json                     preset and seed (a resumed run must match them)
    <out>/.complete                        summary, written last (timings: not deterministic)
    <out>/camera.json
    <out>/models/obj_XXXXXX.ply            binary PLY: x y z nx ny nz (float32, mm), red green blue
    <out>/models/models_info.json          diameter, min_*, size_*, symmetries_discrete (or _continuous)
    <out>/models/names.json                a custom benchmark's {"id": "name"} (sspe.data.synthetic.custom)
    <out>/distractors/obj_XXXXXX.ply       a custom benchmark's unannotated stand-ins, and their models_info.json
    <out>/<split>/<scene:06d>/rgb/<im:06d>.jpg|png
    <out>/<split>/<scene:06d>/depth/<im:06d>.png          uint16, mm (depth_scale 1.0)
    <out>/<split>/<scene:06d>/mask/<im:06d>_<gt:06d>.png  full silhouette, 0/255
    <out>/<split>/<scene:06d>/mask_visib/<im:06d>_<gt:06d>.png
    <out>/<split>/<scene:06d>/scene_gt.json, scene_camera.json, scene_gt_info.json

Every file is written atomically (temporary file, then rename). An image's annotations first go to a
small shard ``<scene>/.shards/<im:06d>.json``, written after its image files, so a shard marks a
finished image; :func:`assemble_scene` merges the shards into the three scene files, then removes them.
"""

from __future__ import annotations

import json
import shutil
from pathlib import Path

import cv2
import numpy as np

from sspe.atomic import atomic_write_bytes as _atomic_bytes
from sspe.provenance import read_json

SCENE_FILES = ("scene_gt.json", "scene_camera.json", "scene_gt_info.json")
SHARDS = ".shards"
# Fast lossless settings (measured: 8-bit masks ~0.6 ms, 640 x 480 rgb ~13 ms with cv2 5.1).
PNG_PARAMS = [cv2.IMWRITE_PNG_COMPRESSION, 1, cv2.IMWRITE_PNG_STRATEGY, cv2.IMWRITE_PNG_STRATEGY_RLE,
              cv2.IMWRITE_PNG_FILTER, cv2.IMWRITE_PNG_FILTER_UP]
MASK_PNG_PARAMS = [cv2.IMWRITE_PNG_COMPRESSION, 1, cv2.IMWRITE_PNG_STRATEGY, cv2.IMWRITE_PNG_STRATEGY_RLE,
                   cv2.IMWRITE_PNG_FILTER, cv2.IMWRITE_PNG_FILTER_NONE]
JPEG_PARAMS = [cv2.IMWRITE_JPEG_QUALITY, 95]


def atomic_write_bytes(path: Path, data: bytes) -> None:
    """Write ``data`` to ``path`` atomically (:mod:`sspe.atomic`), creating its folder; no fsync:
    a benchmark cut short by a crash is regenerated (its shards are resumable), not read."""
    _atomic_bytes(path, data, durable=False, parents=True)


def dumps_keyed(data: dict) -> str:
    """JSON text of a dict keyed by integers, one key per line in numeric order (BOP's style)."""
    lines = [f"  {json.dumps(str(k))}: {json.dumps(data[k])}" for k in sorted(data, key=int)]
    return "{\n" + ",\n".join(lines) + "\n}\n"


def atomic_write_json(path: Path, data, keyed: bool = False) -> None:
    """Write JSON atomically; ``keyed`` uses :func:`dumps_keyed`, else indented JSON."""
    text = dumps_keyed(data) if keyed else json.dumps(data, indent=2) + "\n"
    atomic_write_bytes(path, text.encode("utf-8"))


def _encode(ext: str, img: np.ndarray, params=None) -> bytes:
    ok, buf = cv2.imencode(ext, img, params or (JPEG_PARAMS if ext == ".jpg" else PNG_PARAMS))
    if not ok:
        raise RuntimeError(f"could not encode a {img.shape} {img.dtype} image as {ext}")
    return buf.tobytes()


# --------------------------------------------------------------------------- models
def ply_bytes(vertices: np.ndarray, normals: np.ndarray, colors: np.ndarray, faces: np.ndarray,
              comment: str = "") -> bytes:
    """Binary little-endian PLY with float32 positions (mm) and normals, uchar RGB, int faces."""
    floats, colours = ("x", "y", "z", "nx", "ny", "nz"), ("red", "green", "blue")
    vdt = np.dtype([(c, "<f4") for c in floats] + [(c, "u1") for c in colours])
    v = np.empty(len(vertices), vdt)
    for k, c in enumerate("xyz"):
        v[c], v["n" + c] = vertices[:, k], normals[:, k]
    for k, c in enumerate(colours):
        v[c] = colors[:, k]
    f = np.empty(len(faces), np.dtype([("n", "u1"), ("idx", "<i4", (3,))]))
    f["n"], f["idx"] = 3, faces
    header = ["ply", "format binary_little_endian 1.0"] + ([f"comment {comment}"] if comment else [])
    header += [f"element vertex {len(v)}"] + [f"property float {c}" for c in floats]
    header += [f"property uchar {c}" for c in colours]
    header += [f"element face {len(f)}", "property list uchar int vertex_indices", "end_header"]
    return ("\n".join(header) + "\n").encode("ascii") + v.tobytes() + f.tobytes()


def read_ply(path: Path) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(V, 3) float64 vertices (mm), (F, 3) int64 faces, (V, 3) uint8 colours of a model PLY.

    Raises:
        FileNotFoundError: no such file. ValueError: not a readable PLY, naming the file.
    """
    from sspe.data.bop_files import read_model_mesh

    mesh = read_model_mesh(path)
    colors = np.asarray(mesh.visual.vertex_colors)[:, :3].astype(np.uint8)
    return np.asarray(mesh.vertices, np.float64), np.asarray(mesh.faces, np.int64), colors


def model_files(objects: list, folder: str = "models") -> dict[str, bytes]:
    """The bytes of ``<folder>/obj_XXXXXX.ply`` and ``<folder>/models_info.json`` of the built objects,
    keyed by their path relative to the output root."""
    from sspe.data.synthetic.objects import models_info_entry

    files, info = {}, {}
    for obj in objects:
        normals = obj.to_trimesh().vertex_normals
        files[f"{folder}/obj_{obj.obj_id:06d}.ply"] = ply_bytes(
            obj.vertices, normals, obj.colors, obj.faces,
            comment=(f"object {obj.obj_id} ({obj.name}) {obj.source}, mm" if obj.source
                     else f"procedural stand-in for LINEMOD object {obj.obj_id} ({obj.name}), mm"))
        info[obj.obj_id] = models_info_entry(obj)
    files[f"{folder}/models_info.json"] = dumps_keyed(info).encode("utf-8")
    return files


def _write_files(out: Path, files: dict[str, bytes], only_differing: bool) -> list[str]:
    written = []
    for rel, data in files.items():
        path = Path(out) / rel
        if only_differing and path.is_file() and path.stat().st_size == len(data) and path.read_bytes() == data:
            continue
        atomic_write_bytes(path, data)
        written.append(rel)
    return written


def write_models(out: Path, objects: list, only_differing: bool = False, folder: str = "models") -> list[str]:
    """Write the models of the built objects (:func:`model_files`) under ``out/folder``.

    Args:
        only_differing: write only the files whose bytes on disk differ (or are missing).

    Returns:
        The paths written, relative to ``out``.
    """
    return _write_files(out, model_files(objects, folder), only_differing)


def write_names(out: Path, names: dict, only_differing: bool = False) -> list[str]:
    """Write ``models/names.json`` (``{"id": "name"}``, BOP-style keyed JSON); returns the paths written."""
    from sspe.data.synthetic.custom import NAMES_FILE

    data = dumps_keyed({int(k): str(v) for k, v in names.items()}).encode("utf-8")
    return _write_files(out, {f"models/{NAMES_FILE}": data}, only_differing)


def write_camera(out: Path, K: np.ndarray, width: int, height: int) -> None:
    """BOP ``camera.json`` at the dataset root."""
    atomic_write_json(Path(out) / "camera.json", {
        "cx": float(K[0, 2]), "cy": float(K[1, 2]), "depth_scale": 1.0, "fx": float(K[0, 0]),
        "fy": float(K[1, 1]), "height": int(height), "width": int(width)})


# --------------------------------------------------------------------------- images
def image_files(scene_dir: Path, im_id: int, n_gt: int, rgb_ext: str) -> list[Path]:
    """Paths of every file one image owns (rgb, depth, and the two masks per instance)."""
    files = [scene_dir / "rgb" / f"{im_id:06d}{rgb_ext}", scene_dir / "depth" / f"{im_id:06d}.png"]
    for k in range(n_gt):
        name = f"{im_id:06d}_{k:06d}.png"
        files += [scene_dir / "mask" / name, scene_dir / "mask_visib" / name]
    return files


def write_image(scene_dir: Path, im_id: int, record, rgb_ext: str) -> dict:
    """Write one :class:`~sspe.data.synthetic.scenes.ImageRecord`'s files and its shard.

    Returns:
        The shard: ``{"gt": [...], "camera": {...}, "info": [...]}`` in BOP's per-image form.
    """
    scene_dir = Path(scene_dir)
    depth = np.clip(np.round(record.depth), 0, 65535).astype(np.uint16)  # mm, depth_scale 1.0
    atomic_write_bytes(scene_dir / "rgb" / f"{im_id:06d}{rgb_ext}", _encode(rgb_ext, record.rgb[..., ::-1]))
    atomic_write_bytes(scene_dir / "depth" / f"{im_id:06d}.png", _encode(".png", depth))
    for k, (full, visib) in enumerate(zip(record.masks, record.masks_visib)):
        name = f"{im_id:06d}_{k:06d}.png"
        full_png = _encode(".png", full.view(np.uint8) * np.uint8(255), MASK_PNG_PARAMS)
        same = record.info[k]["px_count_visib"] == int(full.sum())  # unoccluded: the same mask
        visib_png = full_png if same else _encode(".png", visib.view(np.uint8) * np.uint8(255), MASK_PNG_PARAMS)
        atomic_write_bytes(scene_dir / "mask" / name, full_png)
        atomic_write_bytes(scene_dir / "mask_visib" / name, visib_png)
    shard = {
        "gt": [{"cam_R_m2c": [float(x) for x in np.asarray(R).reshape(-1)],
                "cam_t_m2c": [float(x) for x in np.asarray(t).reshape(-1)], "obj_id": int(oid)}
               for oid, R, t in record.gt],
        "camera": {"cam_K": [float(x) for x in record.K.reshape(-1)], "depth_scale": 1.0},
        "info": record.info,
    }
    atomic_write_json(scene_dir / SHARDS / f"{im_id:06d}.json", shard)
    return shard


def read_shards(scene_dir: Path) -> dict[int, dict]:
    """im_id -> shard of every finished image whose shard is still on disk."""
    folder = Path(scene_dir) / SHARDS
    if not folder.is_dir():
        return {}
    out = {}
    for path in folder.glob("*.json"):
        if path.stem.isdigit():
            out[int(path.stem)] = read_json(path, f"missing shard {path}")
    return out


def read_scene(scene_dir: Path) -> dict[int, dict]:
    """im_id -> shard-like record from the three scene files ({} unless all three exist)."""
    paths = [Path(scene_dir) / name for name in SCENE_FILES]
    if not all(p.is_file() for p in paths):
        return {}
    gt, cam, info = (read_json(p, f"missing scene file {p}") for p in paths)
    for p, data in zip(paths, (gt, cam, info)):
        if not isinstance(data, dict):
            raise ValueError(f"{p}: expected an object keyed by image id, got {type(data).__name__}")
    return {int(k): {"gt": gt[k], "camera": cam[k], "info": info[k]} for k in gt if k in cam and k in info}


def assemble_scene(scene_dir: Path, im_ids) -> None:
    """Write the scene files from existing scene files and shards (shards win), then drop the shards.

    Args:
        scene_dir: the scene folder.
        im_ids: every image id the scene must hold.

    Raises:
        RuntimeError: if an image has neither a shard nor a scene entry.
    """
    scene_dir = Path(scene_dir)
    records = read_scene(scene_dir)
    records.update(read_shards(scene_dir))
    missing = [i for i in im_ids if i not in records]
    if missing:
        raise RuntimeError(f"{scene_dir}: no annotations for images {missing[:5]} (of {len(missing)})")
    ids = sorted(im_ids)
    atomic_write_json(scene_dir / "scene_gt_info.json", {i: records[i]["info"] for i in ids}, keyed=True)
    atomic_write_json(scene_dir / "scene_camera.json", {i: records[i]["camera"] for i in ids}, keyed=True)
    atomic_write_json(scene_dir / "scene_gt.json", {i: records[i]["gt"] for i in ids}, keyed=True)
    shutil.rmtree(scene_dir / SHARDS, ignore_errors=True)

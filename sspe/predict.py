"""The pose of a trained model's object in your own images: ``python -m sspe.predict``.

Not a section of the paper: the test pipeline of :func:`sspe.evaluate.predict` (Section 3.2: the
first pass, the object window, the second pass, then the pose head and RANSAC voting + PnP on the
same correspondences) on image files instead of a benchmark split, without any ground truth.

    python -m sspe.predict --checkpoint book/models/holepuncher_SSPE-ours.pt --image IMG_OR_FOLDER \\
        (--camera scene_camera.json [--im-id N] | --camera camera.json | --K fx,fy,cx,cy) \\
        [--object holepuncher] [--out poses.json] [--overlay out.png] [--model-file obj.ply] [--seed S]

* ``--image``: one image file, or a folder whose image files (png, jpg, jpeg, bmp, tif, tiff) are
  taken in name order (a progress bar). Any size; the pipeline letterboxes it.
* The camera: ``--K fx,fy,cx,cy`` (pixels), or ``--camera`` a BOP ``camera.json`` (``fx``, ``fy``,
  ``cx``, ``cy``) or ``scene_camera.json`` (``cam_K`` per image id: ``--im-id``, else the image's
  file stem, ``000003.png`` -> 3, else the one K that every entry shares). The focal lengths must
  be positive and the principal point inside the image.
* ``--out``: the poses as JSON (:func:`predict_images`' payload): per image and per method (the
  pose head keyed by the variant's name, ``voting`` for RANSAC voting + PnP, as in the result files
  of :mod:`sspe.evaluate`) ``R`` (3 x 3, row-major nested lists, model to camera), ``t_mm`` (mm),
  ``valid``, ``time_s``; the image's ``score`` (mean foreground probability of the predicted
  mask, shared by both methods) and ``times_s``. Without ``--out`` the poses are printed.
* ``--overlay``: the image with, per method, the posed model's 3D bounding box and keypoints
  projected (:func:`draw_overlay`); for a folder of images, a folder of ``<stem>.png``. The box is
  that of ``--model-file`` (a PLY in mm), else of the checkpoint's keypoints (recorded as ``box``).
  The overlay is drawn with OpenCV on the image's pixels here, not by :mod:`sspe.viz` (figures for
  the book, which no command imports).
* ``--object``: the object you expect (name or BOP id); a checkpoint of another object is refused.

Seeds: each image's pixel draws and RANSAC start from ``--seed`` (default the run's) as
:func:`sspe.evaluate.evaluate` seeds its first image, so an image gets the same pose whatever else
is in the folder, and the first instance of an evaluation gets the evaluation's pose.

``--out`` and ``--overlay`` are claimed before the work (:mod:`sspe.rundir`): neither may be an input
(an overlay folder is not the ``--image`` folder, whose images it would replace) or lie in a run or
dataset folder, and one process at a time writes each.

Exit codes: 0 written, 2 bad input (one line naming the file or argument, :mod:`sspe.cli`).
"""

from __future__ import annotations

import argparse
import contextlib
import math
import sys
from pathlib import Path

import cv2
import numpy as np
import torch
from tqdm.auto import tqdm

from sspe import cli
from sspe.atomic import atomic_write_bytes
from sspe.data.bop_files import camera_defects, read_image, read_model_mesh
from sspe.distributed import resolve_device
from sspe.evaluate import load_model, predict
from sspe.geometry import BOX_EDGES, box_corners, project_points
from sspe.provenance import atomic_write_json, read_json
from sspe.rundir import claim_folder, claim_output
from sspe.results import VOTING

__all__ = ["IMAGE_SUFFIXES", "parse_K", "read_camera", "check_K", "image_files", "check_object", "predict_image",
           "draw_overlay", "predict_images", "build_parser", "main"]

#: The image files a folder given as ``--image`` contributes.
IMAGE_SUFFIXES = (".png", ".jpg", ".jpeg", ".bmp", ".tif", ".tiff")
#: BGR colours of the methods in the overlay (head first, then voting), and of the legend's text.
COLOURS_BGR = ((255, 0, 255), (255, 255, 0), (0, 165, 255), (0, 255, 255))


def parse_K(text: str, name: str = "--K") -> np.ndarray:
    """The (3, 3) camera matrix of ``"fx,fy,cx,cy"`` (pixels).

    >>> parse_K("572.4,573.6,325.3,242.0")[0]
    array([572.4,   0. , 325.3])
    """
    try:
        fx, fy, cx, cy = (float(v) for v in str(text).split(","))
    except ValueError:
        raise ValueError(f"{name}: expected four numbers fx,fy,cx,cy, got {text!r}") from None
    return np.array([[fx, 0.0, cx], [0.0, fy, cy], [0.0, 0.0, 1.0]])


def _image_id(path: Path | None) -> int | None:
    return int(path.stem) if path is not None and path.stem.isdigit() else None


def read_camera(path: str | Path, im_id: int | None = None, image: str | Path | None = None) -> np.ndarray:
    """The (3, 3) K of a BOP ``camera.json`` or of one entry of a ``scene_camera.json``.

    Args:
        path: the file.
        im_id: the entry of a ``scene_camera.json``; None takes the image file's stem when it is
            an image id of the file, else the K that all entries share.
        image: the image file (for its stem).

    Raises:
        FileNotFoundError, ValueError: a missing or malformed file, an ``im_id`` it does not hold,
            or entries with different K and no id to choose one; the message names the file.
    """
    path = Path(path)
    data = read_json(path, f"--camera: camera file {path} does not exist")
    if isinstance(data, dict) and {"fx", "fy", "cx", "cy"} <= set(data):
        return parse_K(",".join(str(data[k]) for k in ("fx", "fy", "cx", "cy")), f"--camera {path}")
    if not (isinstance(data, dict) and data and all(isinstance(v, dict) and "cam_K" in v for v in data.values())):
        raise ValueError(f"--camera {path}: expected a BOP camera.json (fx, fy, cx, cy) or scene_camera.json "
                         "(cam_K per image id)")
    entries = {}
    for key, entry in data.items():
        K = np.asarray(entry["cam_K"], dtype=np.float64)
        if not key.isdigit() or K.size != 9:
            raise ValueError(f"--camera {path}: entry {key!r}: expected an image id with 9 numbers in cam_K")
        entries[int(key)] = K.reshape(3, 3)
    wanted = im_id if im_id is not None else _image_id(None if image is None else Path(image))
    if im_id is not None and im_id not in entries:
        raise ValueError(f"--im-id {im_id}: not in {path} (it holds ids {min(entries)}..{max(entries)})")
    if wanted in entries:
        return entries[wanted]
    first = next(iter(entries.values()))
    if all(np.array_equal(K, first) for K in entries.values()):
        return first
    raise ValueError(f"--camera {path}: its images have different K and {image} names none of its ids; give --im-id")


def check_K(K: np.ndarray, hw: tuple[int, int], source: str) -> np.ndarray:
    """``K`` as float64 (3, 3) if it is a pinhole camera for an image of size ``hw``
    (:func:`sspe.data.bop_files.camera_defects`, and the principal point inside the image); else
    ValueError naming ``source``."""
    K = np.asarray(K, dtype=np.float64)
    if K.shape != (3, 3):
        raise ValueError(f"{source}: expected a 3 x 3 camera matrix, got {K.tolist()}")
    for why in camera_defects(K).values():  # the one check of a camera matrix, as BopDataset reads them
        raise ValueError(f"{source}: {why}")
    cx, cy = K[0, 2], K[1, 2]
    if not (0 < cx < hw[1] and 0 < cy < hw[0]):
        raise ValueError(f"{source}: the principal point ({cx:g}, {cy:g}) is not inside the "
                         f"{hw[1]} x {hw[0]} image")
    return K


def image_files(path: str | Path) -> list[Path]:
    """``[path]`` for a file, the image files of a folder (:data:`IMAGE_SUFFIXES`, name order)."""
    path = Path(path)
    if path.is_dir():
        files = sorted(p for p in path.iterdir() if p.is_file() and p.suffix.lower() in IMAGE_SUFFIXES)
        if not files:
            raise ValueError(f"--image {path}: a folder without image files ({', '.join(IMAGE_SUFFIXES)})")
        return files
    if not path.is_file():
        raise FileNotFoundError(f"--image {path}: no such file or folder")
    return [path]


def check_object(ckpt: dict, checkpoint: str | Path, expected: str | int | None) -> None:
    """Raise ValueError when ``expected`` (a name or a BOP id) is not the checkpoint's object."""
    if expected is None:
        return
    text = str(expected).strip().lower()
    if text not in (str(ckpt["object"]).lower(), str(int(ckpt["obj_id"]))):
        raise ValueError(f"--checkpoint {checkpoint} is a model of object {ckpt['object']} (id {int(ckpt['obj_id'])}), "
                         f"not of --object {expected}")


def predict_image(model, cfg, ckpt: dict, image: np.ndarray, K: np.ndarray, device: torch.device,
                  seed: int | None = None) -> dict:
    """One image through :func:`sspe.evaluate.predict`, seeded as the first image of an evaluation.

    Args:
        model, cfg, ckpt: :func:`sspe.evaluate.load_model` of a checkpoint.
        image: (H, W, 3) uint8 RGB; K: (3, 3) its camera.
        seed: of the pixel draws and RANSAC (default ``cfg.train.seed``).

    Returns:
        ``{"score", "times_s", "methods": {name: {"valid", "R" (3 x 3 lists) or None, "t_mm" or
        None, "time_s"}}}``; names as in the result files (the variant's name for the head, ``voting``).
    """
    seed = int(cfg.train.seed if seed is None else seed)
    head_gen, vote_gen = torch.Generator(device=device), torch.Generator()
    head_gen.manual_seed(seed * 1_000_003)
    vote_gen.manual_seed(seed * 1_000_003)
    kpts_3d = ckpt["kpts_3d"].double().numpy()  # (n, 3) mm
    pred = predict(model, cfg, image, K, kpts_3d, device, head_gen, vote_gen)
    times = pred["times"]
    names = {"head": cfg.variant, "voting": VOTING}
    methods = {}
    for key, (R, t, valid) in pred["methods"].items():
        ok = bool(valid) and bool(np.isfinite(R).all() and np.isfinite(t).all())
        methods[names[key]] = {"valid": ok, "R": np.asarray(R).tolist() if ok else None,
                               "t_mm": np.asarray(t).reshape(3).tolist() if ok else None,
                               "time_s": times["prep"] + times["network"] + times[key]}
    return {"score": float(pred["score"]), "times_s": dict(times), "methods": methods}


def draw_overlay(image: np.ndarray, K: np.ndarray, corners: np.ndarray, kpts_3d: np.ndarray, poses: dict) -> np.ndarray:
    """The image with each pose's projected 3D box and keypoints, and a legend (OpenCV lines).

    Args:
        image: (H, W, 3) uint8 RGB; K: (3, 3).
        corners: (8, 3) box corners in mm (:func:`sspe.geometry.box_corners`); kpts_3d: (n, 3) mm.
        poses: label -> (R (3, 3), t (3,) mm), or None for a failed estimate (listed as failed).

    Returns:
        (H, W, 3) uint8 RGB, a new array.
    """
    out = np.ascontiguousarray(image[..., ::-1])  # BGR for OpenCV
    h, w = out.shape[:2]
    thick = max(1, round(max(h, w) / 320))
    for k, (label, pose) in enumerate(poses.items()):
        colour = COLOURS_BGR[k % len(COLOURS_BGR)]
        text = label if pose is not None else f"{label} (failed)"
        cv2.putText(out, text, (8, 20 + 22 * k), cv2.FONT_HERSHEY_SIMPLEX, 0.6, colour, thick, cv2.LINE_AA)
        if pose is None:
            continue
        R, t = np.asarray(pose[0], np.float64), np.asarray(pose[1], np.float64)
        box = project_points(corners, K, R, t)  # (8, 2)
        for a, b in BOX_EDGES:
            if np.isfinite(box[[a, b]]).all():
                p, q = (tuple(int(round(v)) for v in box[i]) for i in (a, b))
                cv2.line(out, p, q, colour, thick, cv2.LINE_AA)
        for u, v in project_points(kpts_3d, K, R, t):  # (n, 2)
            if math.isfinite(u) and math.isfinite(v):
                cv2.circle(out, (int(round(u)), int(round(v))), 2 + thick, colour, -1, cv2.LINE_AA)
    return np.ascontiguousarray(out[..., ::-1])


def _write_png(path: Path, rgb: np.ndarray) -> None:
    ok, buf = cv2.imencode(".png", np.ascontiguousarray(rgb[..., ::-1]))
    if not ok:
        raise RuntimeError(f"could not encode the overlay {path}")
    atomic_write_bytes(path, buf.tobytes(), parents=True)


def predict_images(checkpoint: str | Path, image: str | Path, K: str | None = None, camera: str | Path | None = None,
                   im_id: int | None = None, obj: str | int | None = None, overlay: str | Path | None = None,
                   model_file: str | Path | None = None, device: str = "auto", seed: int | None = None,
                   progress: bool = False) -> dict:
    """Poses of one image or of a folder of images (module docstring); returns the payload that
    ``--out`` holds: the checkpoint's ``variant``, ``object``, ``obj_id``, ``seed``, ``box`` and
    ``images``, one entry per file (``image``, ``height``, ``width``, ``K``, :func:`predict_image`'s
    keys). ``overlay`` writes the drawings (a file for one image, a folder for a folder)."""
    if (K is None) == (camera is None):
        raise ValueError("give the camera as exactly one of --K fx,fy,cx,cy and --camera FILE")
    if im_id is not None and camera is None:
        raise ValueError("--im-id chooses an entry of --camera scene_camera.json; give --camera")
    files = image_files(image)
    dev = resolve_device(device)
    model, cfg, ckpt = load_model(checkpoint, dev)
    check_object(ckpt, checkpoint, obj)
    kpts_3d = ckpt["kpts_3d"].double().numpy()
    corners = box_corners(kpts_3d if model_file is None else np.asarray(read_model_mesh(model_file).vertices))
    folder = Path(image).is_dir()
    entries = []
    for path in tqdm(files, disable=not progress or len(files) == 1, desc="predict", unit="img", leave=False):
        try:
            rgb = read_image(path, "RGB").astype(np.uint8, copy=False)  # (H, W, 3)
        except ValueError:
            raise ValueError(f"--image {path}: not a readable image file") from None
        K_img = (parse_K(K) if camera is None else read_camera(camera, im_id, path))
        K_img = check_K(K_img, rgb.shape[:2], "--K" if camera is None else f"--camera {camera} for {path.name}")
        entry = {"image": str(path), "height": int(rgb.shape[0]), "width": int(rgb.shape[1]), "K": K_img.tolist(),
                 **predict_image(model, cfg, ckpt, rgb, K_img, dev, seed)}
        entries.append(entry)
        if overlay is not None:
            poses = {name: (m["R"], m["t_mm"]) if m["valid"] else None for name, m in entry["methods"].items()}
            target = Path(overlay) / f"{path.stem}.png" if folder else Path(overlay)
            _write_png(target, draw_overlay(rgb, K_img, corners, kpts_3d, poses))
    return {"kind": "sspe-predictions", "checkpoint": str(checkpoint), "variant": cfg.variant,
            "object": str(ckpt["object"]), "obj_id": int(ckpt["obj_id"]),
            "seed": int(cfg.train.seed if seed is None else seed), "device": str(dev),
            "box": "keypoints" if model_file is None else str(model_file), "images": entries}


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="python -m sspe.predict", description=__doc__.splitlines()[0])
    p.add_argument("--checkpoint", required=True, help="a checkpoint of sspe.train or a shipped model (sspe.export)")
    p.add_argument("--image", required=True, help="an image file, or a folder of them")
    cam = p.add_mutually_exclusive_group(required=True)
    cam.add_argument("--K", default=None, help="the camera as fx,fy,cx,cy (pixels)")
    cam.add_argument("--camera", default=None, help="a BOP camera.json or scene_camera.json")
    p.add_argument("--im-id", type=cli.int_in(0), default=None, help="the entry of --camera scene_camera.json (default: the file stem)")
    p.add_argument("--object", default=None, help="the object expected (name or BOP id); another is refused")
    p.add_argument("--out", default=None, help="JSON file of the poses (default: print them)")
    p.add_argument("--overlay", default=None, help="PNG of the drawn poses (a folder for a folder of images)")
    p.add_argument("--model-file", default=None, help="the object's mesh (PLY, mm) for the box (default: the keypoints')")
    p.add_argument("--device", choices=("auto", "cpu", "cuda"), default="auto")
    p.add_argument("--threads", type=cli.threads, default=None, help="torch CPU threads (default: torch's choice)")
    p.add_argument("--seed", type=cli.seed, default=None, help="seed of pixel draws and RANSAC (default: the run's)")
    p.add_argument("--no-progress", action="store_true", help="hide the progress bar")
    return p


def main(argv: list[str] | None = None) -> int:
    return cli.main(build_parser(), _main, argv)


def _main(args, argv: list[str]) -> int:
    cli.set_threads(args.threads)
    if args.out is not None and not Path(args.out).resolve().parent.is_dir():
        raise FileNotFoundError(f"--out {args.out}: folder {Path(args.out).parent} does not exist")
    with contextlib.ExitStack() as owned:  # outputs claimed first: not an input, one writer each
        inputs = {"--checkpoint": args.checkpoint, "--image": args.image, "--camera": args.camera,
                  "--model-file": args.model_file}
        if args.out is not None:
            owned.enter_context(claim_output(args.out, inputs))
        if args.overlay is not None:  # a folder of overlays for a folder of images
            claim = claim_folder if Path(args.image).is_dir() else claim_output
            owned.enter_context(claim(args.overlay, {**inputs, "--out": args.out}, "--overlay"))
        return _predict(args)


def _predict(args) -> int:
    payload = predict_images(args.checkpoint, args.image, args.K, args.camera, args.im_id, args.object, args.overlay,
                             args.model_file, args.device, args.seed, progress=not args.no_progress)
    for entry in payload["images"]:
        for name, m in entry["methods"].items():
            pose = ("failed" if not m["valid"] else
                    f"t = [{', '.join(f'{v:.1f}' for v in m['t_mm'])}] mm, R = {np.round(m['R'], 4).tolist()}")
            print(f"{Path(entry['image']).name} {name:10s} score {entry['score']:.3f}  {pose}  "
                  f"{1e3 * m['time_s']:.0f} ms")
    if args.out is not None:
        atomic_write_json(args.out, payload)
        print(f"wrote {args.out}")
    if args.overlay is not None:
        print(f"wrote {args.overlay}")
    return 0


if __name__ == "__main__":
    sys.exit(main())

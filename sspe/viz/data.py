"""Figures of the data chapter: BOP folders, object renders, masks, visibility and keypoints.

Helpers for ``book/02_data.md`` (paper Sec. 3, "Training" and "Evaluation": the LINEMOD and
Occlusion LINEMOD data in BOP format, and the n = 9 keypoints chosen by farthest point sampling).
They read what :class:`sspe.data.bop.BopDataset` returns and draw it; none of them changes data.
:func:`as_image`, :func:`as_mask` and :func:`set_view` are shared with :mod:`sspe.viz.correspondences`.

Pixel convention (as everywhere in ``sspe``): pixel (u, v) - column u, row v - has its centre at
(x, y) = (u, v); images are shown with ``imshow`` so that data coordinates are these pixels.
"""

from __future__ import annotations

import fnmatch
import math
import os
from pathlib import Path
from typing import Sequence

import matplotlib.pyplot as plt
import numpy as np
import torch
from matplotlib.colors import to_rgb

from sspe.viz.style import COLOURS, PALETTE, WIDTH_IN

__all__ = [
    "MASK_COLORS", "SSPE_FILES", "as_image", "as_mask", "set_view", "bop_tree", "orbit_pose", "render_models",
    "plot_image_grid", "overlay_masks", "plot_masks", "plot_visib_hist", "plot_keypoints_3d",
    "plot_keypoints_2d", "image_instances",
]

#: Colours (RGB in [0, 1]) given to masks in turn by :func:`overlay_masks` and :func:`plot_masks`: the
#: book's colour-blind-safe palette (:data:`sspe.viz.style.PALETTE`).
MASK_COLORS: tuple[tuple[float, float, float], ...] = tuple(tuple(float(c) for c in to_rgb(h)) for h in PALETTE)
#: Files that ``sspe`` itself adds to a dataset (``BopDataset.keypoints``' cache), hidden by bop_tree.
SSPE_FILES = ("keypoints_obj_*.json",)


# --------------------------------------------------------------------------- shared checks


def _int(name: str, value, low: int = 1) -> int:
    if isinstance(value, bool) or not isinstance(value, (int, np.integer)) or value < low:
        raise ValueError(f"expected {name} an int >= {low}, got {value!r}")
    return int(value)


def as_image(image, name: str = "image") -> np.ndarray:
    """(H, W, 3) array of an RGB image; a (3, H, W) float tensor in [0, 1] (a network input) -> uint8."""
    if isinstance(image, torch.Tensor):
        image = image.detach().cpu().numpy()
        if image.ndim == 3 and image.shape[0] == 3:
            image = np.clip(image.transpose(1, 2, 0) * 255.0, 0, 255).round().astype(np.uint8)
    image = np.asarray(image)
    if image.ndim != 3 or image.shape[2] != 3:
        raise ValueError(f"expected {name} of shape (H, W, 3) (or a (3, H, W) tensor), got {image.shape}")
    return image


def as_mask(mask, hw: Sequence[int], name: str = "mask") -> np.ndarray:
    """(H, W) bool array of a numpy or torch mask of shape ``hw``."""
    if isinstance(mask, torch.Tensor):
        mask = mask.detach().cpu().numpy()
    mask = np.asarray(mask)
    if mask.shape != tuple(hw):
        raise ValueError(f"expected {name} of shape {tuple(hw)}, got {mask.shape}")
    return mask.astype(bool)


def set_view(ax, points, zoom: float | None, hw: Sequence[int]) -> None:
    """Whole image (``zoom`` None) or a square view on the (k, 2) points' box enlarged ``zoom`` (>= 1) times."""
    if zoom is not None and not (isinstance(zoom, (int, float)) and zoom >= 1):
        raise ValueError(f"expected zoom None or a number >= 1, got {zoom!r}")
    H, W = hw
    points = np.asarray(points, dtype=np.float64).reshape(-1, 2)
    points = points[np.isfinite(points).all(axis=1)]
    if zoom is None or points.size == 0:
        ax.set_xlim(-0.5, W - 0.5)
        ax.set_ylim(H - 0.5, -0.5)
        return
    lo, hi = points.min(axis=0), points.max(axis=0)
    centre, half = 0.5 * (lo + hi), 0.5 * float(zoom) * max(float(np.max(hi - lo)), 8.0)
    ax.set_xlim(centre[0] - half, centre[0] + half)
    ax.set_ylim(centre[1] + half, centre[1] - half)


# --------------------------------------------------------------------------- the BOP folder tree


def bop_tree(root: str | os.PathLike, max_scenes: int = 1, max_files: int = 3,
             hide: Sequence[str] = SSPE_FILES) -> str:
    """Text drawing of a BOP dataset's folder tree, long listings shortened.

    Shows ``models/``, every split, the first ``max_scenes`` scene folders of each split and, in them,
    each image folder with its file count and first ``max_files`` names. Hidden files (the synthetic
    benchmark's ``.complete``) and names matching a glob pattern of ``hide`` are left out.

    Args:
        root: dataset root (holds ``models/`` and the split folders).
        max_scenes: scene folders shown per split; max_files: file names shown per folder.
        hide: glob patterns of names to leave out (default: the keypoint cache of ``BopDataset``).

    Returns:
        The tree, one entry per line, folders ending in ``/``; FileNotFoundError if root is no folder.
    """
    root = Path(root)
    if not root.is_dir():
        raise FileNotFoundError(f"expected root a BOP dataset folder, got {str(root)!r} (not a folder)")
    max_scenes, max_files = _int("max_scenes", max_scenes), _int("max_files", max_files)
    lines = [f"{root.name}/"]

    def names(folder: Path) -> list[Path]:
        return sorted(p for p in folder.iterdir()
                      if not p.name.startswith(".") and not any(fnmatch.fnmatch(p.name, h) for h in hide))

    def walk(folder: Path, prefix: str, depth: int) -> None:
        entries = names(folder)
        subdirs = [p for p in entries if p.is_dir()]
        scenes = [p for p in subdirs if p.name.isdigit()]
        if scenes:  # a split: the first scenes only
            shown = [p for p in entries if p not in scenes] + scenes[:max_scenes]
            hidden, what = len(scenes) - min(len(scenes), max_scenes), "scene folders"
        elif depth >= 1 and not subdirs:  # a folder of files (models/)
            shown, hidden, what = entries[:max_files], len(entries) - min(len(entries), max_files), "files"
        else:
            shown, hidden, what = entries, 0, ""
        items = [(p.name, p) for p in shown] + ([(f"... {hidden} more {what}", None)] if hidden else [])
        for k, (label, path) in enumerate(items):
            branch, cont = ("└── ", "    ") if k == len(items) - 1 else ("├── ", "│   ")
            if path is None or path.is_file():
                lines.append(prefix + branch + label)
            elif depth >= 2 and not any(p.is_dir() for p in path.iterdir()):  # rgb/, mask/, ...
                files = [p.name for p in names(path) if p.is_file()]
                listed = ", ".join(files[:max_files]) + (", ..." if len(files) > max_files else "")
                lines.append(prefix + branch + f"{label}/  ({len(files)} files: {listed})")
            else:
                lines.append(prefix + branch + label + "/")
                walk(path, prefix + cont, depth + 1)

    walk(root, "", 0)
    return "\n".join(lines)


# --------------------------------------------------------------------------- object renders


def orbit_pose(elevation_deg: float, azimuth_deg: float, distance_mm: float,
               up: Sequence[float] = (0.0, 0.0, 1.0)) -> tuple[np.ndarray, np.ndarray]:
    """Pose of a camera on a sphere around the model origin, looking at it, ``up`` shown upwards.

    The camera sits at ``distance_mm * (cos e cos a, cos e sin a, sin e)`` in the model frame; its
    optical axis (z) points at the origin and the image's "up" (-y, OpenCV) is the projection of ``up``.

    Args:
        elevation_deg: angle above the model's xy plane, in (-90, 90); azimuth_deg: about z from +x.
        distance_mm: distance from the origin, > 0.
        up: (3,) model direction shown upwards, not parallel to the viewing direction.

    Returns:
        R (3, 3) model -> camera and t (3,) mm (``X_c = R X_m + t``; t = (0, 0, distance_mm)).
    """
    if not (isinstance(distance_mm, (int, float)) and distance_mm > 0):
        raise ValueError(f"expected distance_mm > 0, got {distance_mm!r}")
    if not -90.0 < float(elevation_deg) < 90.0:
        raise ValueError(f"expected elevation_deg in (-90, 90), got {elevation_deg!r}")
    e, a = math.radians(float(elevation_deg)), math.radians(float(azimuth_deg))
    position = np.array([math.cos(e) * math.cos(a), math.cos(e) * math.sin(a), math.sin(e)])
    z = -position  # optical axis: towards the origin
    up = np.asarray(up, dtype=np.float64)
    if up.shape != (3,):
        raise ValueError(f"expected up of shape (3,), got {up.shape}")
    y = -(up - (up @ z) * z)  # image y points down: minus the part of up across the axis
    if np.linalg.norm(y) < 1e-9 * max(1.0, float(np.linalg.norm(up))):
        raise ValueError(f"expected up not parallel to the viewing direction, got {up.tolist()}")
    y /= np.linalg.norm(y)
    R = np.stack([np.cross(y, z), y, z])  # rows: camera axes in model coordinates (x = y cross z)
    return R, -R @ (float(distance_mm) * position)


def render_models(dataset, obj_ids: Sequence[int] | None = None, size: int = 192, elevation_deg: float = 30.0,
                  azimuth_deg: float = -60.0, fill: float = 0.85, background: Sequence[int] = (255, 255, 255),
                  backend: str = "numpy") -> dict[int, np.ndarray]:
    """Render each object model of a dataset alone, centred, from one viewpoint.

    Uses the synthetic benchmark's renderer (:class:`sspe.data.synthetic.Renderer`, Lambert shading of
    the PLY's vertex colours; grey without them) from :func:`orbit_pose`, three diameters away, with a
    focal length that makes the diameter span ``fill`` of the side.

    Args:
        dataset: a :class:`~sspe.data.bop.BopDataset` (its ``model_mesh`` and ``diameter``).
        obj_ids: objects to render; default ``dataset.obj_ids``.
        size: side of the square renders in pixels (>= 8).
        elevation_deg, azimuth_deg: viewpoint; fill: fraction of the side the diameter spans, (0, 1].
        background: RGB uint8 colour of the pixels that show no object.
        backend: ``"numpy"`` (the same pixels on every machine), ``"gl"`` or ``"auto"``.

    Returns:
        obj_id -> (size, size, 3) uint8 RGB render.
    """
    from sspe.data.synthetic.render import Light, Renderer, RenderMesh

    size = _int("size", size, 8)
    if not 0 < fill <= 1:
        raise ValueError(f"expected fill in (0, 1], got {fill!r}")
    background = np.asarray(background)
    if background.shape != (3,):
        raise ValueError(f"expected background an RGB triple, got shape {background.shape}")
    ids = [int(i) for i in (dataset.obj_ids if obj_ids is None else obj_ids)]
    meshes = {}
    for oid in ids:
        mesh = dataset.model_mesh(oid)
        colors = getattr(mesh.visual, "vertex_colors", None)
        if colors is None or len(colors) != len(mesh.vertices):
            colors = np.full((len(mesh.vertices), 3), 180, np.uint8)
        meshes[oid] = RenderMesh.from_arrays(mesh.vertices, mesh.faces, np.asarray(colors)[:, :3])
    renderer = Renderer(meshes, size, size, backend=backend)
    light = Light(direction=tuple(np.array([-0.3, -0.5, -1.0]) / np.linalg.norm([-0.3, -0.5, -1.0])))
    out, c = {}, (size - 1) / 2
    try:
        for oid in ids:
            diameter = float(dataset.diameter(oid))
            distance = 3.0 * diameter
            focal = fill * size * distance / diameter
            K = np.array([[focal, 0.0, c], [0.0, focal, c], [0.0, 0.0, 1.0]])
            rendering = renderer.render([(oid, *orbit_pose(elevation_deg, azimuth_deg, distance))], K, light)
            rgb = rendering.rgb.copy()
            rgb[rendering.instance == 0] = background
            out[oid] = rgb
    finally:
        renderer.close()
    return out


# --------------------------------------------------------------------------- images and masks


def plot_image_grid(images: Sequence[np.ndarray], titles: Sequence[str] | None = None, ncols: int = 4,
                    size: float | None = None):
    """Show (H, W, 3) images in a grid (``size`` inches per cell, default the book's column width over
    ``ncols``; one optional title each); returns the Figure."""
    images = [as_image(im, f"images[{k}]") for k, im in enumerate(images)]
    if not images:
        raise ValueError("expected at least one image, got none")
    if titles is not None and len(titles) != len(images):
        raise ValueError(f"expected {len(images)} titles (one per image), got {len(titles)}")
    ncols = min(_int("ncols", ncols), len(images))
    nrows = math.ceil(len(images) / ncols)
    h, w = images[0].shape[:2]
    if size is None:
        size = WIDTH_IN / ncols
    elif not size > 0:
        raise ValueError(f"expected size > 0 inches per cell, got {size!r}")
    fig, axes = plt.subplots(nrows, ncols, figsize=(size * ncols, (size * h / w + 0.3) * nrows), squeeze=False)
    for k, ax in enumerate(axes.flat):
        ax.axis("off")
        if k < len(images):
            ax.imshow(images[k])
            if titles is not None:
                ax.set_title(titles[k], fontsize=9)
    fig.tight_layout()
    return fig


def overlay_masks(image: np.ndarray, masks: Sequence[np.ndarray], colors=None, alpha: float = 0.45) -> np.ndarray:
    """Tint the pixels of each (H, W) bool mask with its colour (later masks over earlier ones).

    Args:
        image: (H, W, 3) uint8 RGB; masks: (H, W) bool masks.
        colors: one RGB triple in [0, 1] per mask; default :data:`MASK_COLORS` in turn.
        alpha: weight of the colour, in [0, 1].

    Returns:
        (H, W, 3) uint8 RGB copy of the image with the masks blended in.
    """
    image = as_image(image)
    if not 0 <= alpha <= 1:
        raise ValueError(f"expected alpha in [0, 1], got {alpha!r}")
    masks = [as_mask(m, image.shape[:2], f"masks[{k}]") for k, m in enumerate(masks)]
    colors = [MASK_COLORS[k % len(MASK_COLORS)] for k in range(len(masks))] if colors is None else list(colors)
    if len(colors) != len(masks):
        raise ValueError(f"expected {len(masks)} colors (one per mask), got {len(colors)}")
    out = image.astype(np.float64)
    for mask, color in zip(masks, colors):
        out[mask] = (1 - alpha) * out[mask] + alpha * 255.0 * np.asarray(color, dtype=np.float64)[:3]
    return np.clip(np.round(out), 0, 255).astype(np.uint8)


def plot_masks(image: np.ndarray, masks: Sequence[np.ndarray], labels: Sequence[str] | None = None, ax=None,
               alpha: float = 0.45, title: str | None = None):
    """Show an image with (H, W) bool masks tinted and outlined, one colour and legend label each; returns the Axes."""
    image = as_image(image)
    masks = [as_mask(m, image.shape[:2], f"masks[{k}]") for k, m in enumerate(masks)]
    if labels is not None and len(labels) != len(masks):
        raise ValueError(f"expected {len(masks)} labels (one per mask), got {len(labels)}")
    if ax is None:
        _, ax = plt.subplots(figsize=(6, 6 * image.shape[0] / image.shape[1]))
    ax.imshow(overlay_masks(image, masks, alpha=alpha))
    for k, mask in enumerate(masks):
        color = MASK_COLORS[k % len(MASK_COLORS)]
        if mask.any():
            ax.contour(mask.astype(float), levels=[0.5], colors=[color], linewidths=1.0)
        if labels is not None:
            ax.plot([], [], color=color, lw=4, label=labels[k])
    if labels is not None and masks:
        ax.legend(loc="upper right", fontsize=9, framealpha=0.8)
    set_view(ax, [], None, image.shape[:2])
    ax.axis("off")
    ax.set_title(title or "", fontsize=9)
    return ax


def plot_visib_hist(visib_fract: Sequence[float], bins: int = 20, ax=None, threshold: float | None = None,
                    label: str | None = None):
    """Histogram of instances' visible fractions (BOP's ``visib_fract``, NaN left out) over ``bins`` bins of [0, 1].

    ``threshold`` draws a dashed line (e.g. BOP's 0.1 rule); ``label`` labels the bars. Returns the Axes.
    """
    values = np.asarray(visib_fract, dtype=np.float64).reshape(-1)
    values = values[np.isfinite(values)]
    if values.size == 0:
        raise ValueError("expected at least one finite visib_fract, got none")
    if values.min() < 0 or values.max() > 1:
        raise ValueError(f"expected visib_fract in [0, 1], got values in [{values.min()}, {values.max()}]")
    bins = _int("bins", bins)
    if ax is None:
        _, ax = plt.subplots(figsize=(5, 3))
    ax.hist(values, bins=np.linspace(0.0, 1.0, bins + 1), color=MASK_COLORS[0], edgecolor="white", label=label)
    if threshold is not None:
        ax.axvline(threshold, color="k", ls="--", lw=1, label=f"visib_fract = {threshold:g}")
    ax.set_xlabel("visible fraction of the object (visib_fract)")
    ax.set_ylabel("instances")
    ax.set_xlim(0, 1)
    if threshold is not None or label is not None:
        ax.legend(fontsize=9)
    return ax


# --------------------------------------------------------------------------- keypoints


def _points(points, name: str) -> np.ndarray:
    points = np.asarray(points, dtype=np.float64)
    if points.ndim != 2 or points.shape[1] != 3 or len(points) == 0:
        raise ValueError(f"expected {name} of shape (N, 3) with N >= 1, got {points.shape}")
    return points


def plot_keypoints_3d(points: np.ndarray, keypoints: np.ndarray, ax=None, max_points: int = 3000, seed: int = 0,
                      title: str | None = None):
    """3D scatter of model vertices (grey) with the keypoints (numbered, red; the first as a star).

    Args:
        points: (N, 3) model vertices in mm; at most ``max_points`` are drawn (a subset fixed by ``seed``).
        keypoints: (n, 3) keypoints in mm, e.g. :meth:`BopDataset.keypoints` (bbox centre first).
        ax: a 3D axes (``projection="3d"``); default a new figure.
        title: axes title.

    Returns:
        The 3D Axes, with equal scale on the three axes.
    """
    points, keypoints = _points(points, "points"), _points(keypoints, "keypoints")
    max_points = _int("max_points", max_points)
    if ax is None:
        ax = plt.figure(figsize=(5, 5)).add_subplot(projection="3d")
    elif getattr(ax, "name", "") != "3d":
        raise ValueError(f"expected a 3D axes (projection='3d'), got a {getattr(ax, 'name', type(ax).__name__)!r} axes")
    if len(points) > max_points:
        points = points[np.random.default_rng(seed).choice(len(points), max_points, replace=False)]
    ax.scatter(*points.T, s=1, c="0.6", alpha=0.35, depthshade=False)
    ax.scatter(*keypoints[1:].T, s=40, c=COLOURS["vermillion"], depthshade=False, label="farthest points")
    ax.scatter(*keypoints[:1].T, s=120, c=COLOURS["vermillion"], marker="*", depthshade=False, label="bbox centre")
    for k, p in enumerate(keypoints):
        ax.text(*p, f" {k}", fontsize=9, color="darkred")
    ax.set_box_aspect(tuple(np.maximum(points.max(axis=0) - points.min(axis=0), 1e-6)))
    ax.set_xlabel("x (mm)")
    ax.set_ylabel("y (mm)")
    ax.set_zlabel("z (mm)")
    ax.legend(loc="upper left", fontsize=9)
    ax.set_title(title or "", fontsize=10)
    return ax


def plot_keypoints_2d(image: np.ndarray, kpts_2d: np.ndarray, ax=None, mask: np.ndarray | None = None,
                      zoom: float | None = None, color: str = COLOURS["vermillion"], title: str | None = None):
    """Show projected keypoints on an image, numbered (the first, the bbox centre, as a star).

    Args:
        image: (H, W, 3) uint8 RGB; mask: optional (H, W) bool visible mask to tint.
        kpts_2d: (n, 2) keypoints in pixels (x, y); NaN entries (behind the camera) are skipped.
        ax: axes to draw in; default a new figure.
        zoom: None shows the whole image; a number >= 1 the keypoints' box enlarged that many times.
        color, title: marker colour and axes title.

    Returns:
        The matplotlib Axes.
    """
    image = as_image(image)
    kpts = np.asarray(kpts_2d, dtype=np.float64)
    if kpts.ndim != 2 or kpts.shape[1] != 2:
        raise ValueError(f"expected kpts_2d of shape (n, 2), got {kpts.shape}")
    if ax is None:
        _, ax = plt.subplots(figsize=(6, 6 * image.shape[0] / image.shape[1]))
    ax.imshow(image if mask is None else overlay_masks(image, [as_mask(mask, image.shape[:2])]))
    ok = np.isfinite(kpts).all(axis=1)
    rest = ok & (np.arange(len(kpts)) > 0)
    style = {"c": color, "edgecolors": "white", "linewidths": 0.8, "zorder": 3}
    ax.scatter(kpts[rest, 0], kpts[rest, 1], s=30, **style)
    if ok[0]:
        ax.scatter(kpts[:1, 0], kpts[:1, 1], s=120, marker="*", **style)
    for k in np.flatnonzero(ok):
        ax.annotate(str(k), kpts[k], xytext=(4, -4), textcoords="offset points", color="white", fontsize=9,
                    bbox={"boxstyle": "round,pad=0.1", "fc": color, "ec": "none", "alpha": 0.8})
    set_view(ax, kpts, zoom, image.shape[:2])
    ax.axis("off")
    ax.set_title(title or "", fontsize=9)
    return ax


def image_instances(dataset, scene_id: int, im_id: int | None = None) -> list[dict]:
    """The samples (``ds[i]`` dicts) of every annotated instance of one image of a BopDataset.

    ``im_id`` None takes the scene's first image in the dataset; the order is ``scene_gt.json``'s.
    ValueError if the dataset has no instance of that scene or image.
    """
    in_scene = [(i, s) for i, s in enumerate(dataset.samples) if s.scene_id == scene_id]
    if not in_scene:
        raise ValueError(f"no instance of scene {scene_id} in {dataset!r}")
    im_id = in_scene[0][1].im_id if im_id is None else im_id
    indices = [i for i, s in in_scene if s.im_id == im_id]
    if not indices:
        raise ValueError(f"no instance of scene {scene_id} image {im_id} in {dataset!r}")
    return [dataset[i] for i in indices]

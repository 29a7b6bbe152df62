"""Training samples made visible: pose-consistent augmentation and the network's input views (Sec. 3.1).

The paper augments its training images with scaling, translation, rotation, occlusion (random
erasing), blur and colour jitter; geometric changes must move image, mask, 2D keypoints and pose
target together (:mod:`sspe.data.augment`), and the network sees either a window around the object
or the whole letterboxed image (:mod:`sspe.data.pipeline`). This module draws such samples:

* :func:`keypoint_residual_px`: how far a sample's 2D keypoints are from its pose's projection;
* :func:`plot_sample`, :func:`plot_sample_grid`: samples with the mask outline, the 2D keypoints and
  the 3D keypoints projected by the pose, e.g. several augmentation draws per row;
* :func:`plot_input_views`: the dataset image with the object window, then the input views;
* the sizes of the training chapter's augmentation figures are :attr:`sspe.scale.BookScale.augmentation`.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence

import matplotlib.pyplot as plt
import numpy as np
from matplotlib.axes import Axes
from matplotlib.figure import Figure
from matplotlib.patches import Rectangle

from sspe.geometry import project_points
from sspe.viz.style import WIDTH_IN

__all__ = ["keypoint_residual_px", "plot_sample", "plot_sample_grid", "plot_input_views"]


def keypoint_residual_px(sample: Mapping) -> np.ndarray:
    """Distance between a sample's 2D keypoints and the projection of its 3D keypoints under its pose.

    Zero (to rounding) when image keypoints and pose target agree, as after ``pose_update="exact"``;
    the PnP residual after ``"pnp"``.

    Args:
        sample: dict with ``kpts_2d`` (n, 2) px, ``kpts_3d`` (n, 3) mm, ``K``, ``R``, ``t`` (mm).

    Returns:
        (n,) distances in pixels.
    """
    missing = [k for k in ("kpts_2d", *_POSE_KEYS) if k not in sample]
    if missing:
        raise ValueError(f"sample is missing key(s) {missing}")
    kpts_2d, projected = np.asarray(sample["kpts_2d"], dtype=np.float64), _projected(sample)
    if kpts_2d.shape != projected.shape:
        raise ValueError(f"expected kpts_2d (n, 2) and kpts_3d (n, 3), got {kpts_2d.shape} and "
                         f"{np.shape(sample['kpts_3d'])}")
    return np.linalg.norm(projected - kpts_2d, axis=1)


_POSE_KEYS = ("kpts_3d", "K", "R", "t")


def _projected(sample: Mapping) -> np.ndarray:
    """(n, 2) pixels: the sample's 3D keypoints projected under its K, R, t."""
    return project_points(*(np.asarray(sample[k], np.float64) for k in _POSE_KEYS))


def _image(sample: Mapping) -> np.ndarray:
    image = np.asarray(sample["image"])
    if image.ndim == 3 and image.shape[0] == 3 and image.shape[2] != 3:  # (3, H, W) tensor layout
        image = np.moveaxis(image, 0, -1)
    if image.ndim != 3 or image.shape[2] != 3:
        raise ValueError(f"expected image of shape (H, W, 3) or (3, H, W), got {image.shape}")
    return image if image.dtype == np.uint8 else np.clip(image, 0, 1)


def plot_sample(ax: Axes, sample: Mapping, title: str | None = None) -> Axes:
    """A training sample: image, visible-mask outline, 2D keypoints (crosses) and, when the sample has
    ``kpts_3d``, ``K``, ``R`` and ``t``, the 3D keypoints projected under its pose (rings).

    Args:
        ax: axes to draw in.
        sample: dict with ``image`` ((H, W, 3) uint8, or (3, H, W) float in [0, 1]), optional ``mask``
            (H, W) bool, ``kpts_2d`` (n, 2) px and the pose keys above.
        title: axes title.
    """
    if "image" not in sample:
        raise ValueError(f"expected a sample with an 'image', got keys {sorted(sample)}")
    image = _image(sample)
    H, W = image.shape[:2]
    ax.imshow(image)
    if sample.get("mask") is not None:
        mask = np.asarray(sample["mask"], dtype=bool)
        if mask.shape != (H, W):
            raise ValueError(f"expected mask of shape {(H, W)} (the image's), got {mask.shape}")
        if mask.any() and not mask.all():
            ax.contour(mask.astype(float), levels=[0.5], colors="yellow", linewidths=0.8)
    if all(k in sample for k in _POSE_KEYS):
        proj = _projected(sample)
        ax.scatter(proj[:, 0], proj[:, 1], s=60, facecolors="none", edgecolors="cyan", linewidths=1.2,
                   label="3D keypoints projected by the pose")
    if "kpts_2d" in sample:
        k2 = np.asarray(sample["kpts_2d"], dtype=np.float64)
        ax.scatter(k2[:, 0], k2[:, 1], s=25, marker="x", c="red", linewidths=1.2, label="2D keypoints")
    ax.set_xlim(-0.5, W - 0.5)
    ax.set_ylim(H - 0.5, -0.5)
    ax.set_xticks([])
    ax.set_yticks([])
    if title:
        ax.set_title(title, fontsize=9)
    return ax


def plot_sample_grid(rows: Mapping[str, Sequence[Mapping]], titles: Mapping[str, Sequence[str]] | None = None,
                     size: float | None = None) -> Figure:
    """Rows of samples (:func:`plot_sample`), each row labelled, e.g. several augmentation draws.

    Args:
        rows: {row label: samples}; rows may differ in length.
        titles: optional {row label: one title per sample}.
        size: inches per panel (default: the row fills the book's column, :data:`sspe.viz.style.WIDTH_IN`).
    """
    if not isinstance(rows, Mapping) or not rows or any(len(v) == 0 for v in rows.values()):
        raise ValueError("expected a non-empty mapping of row label -> non-empty list of samples")
    ncols = max(len(v) for v in rows.values())
    size = WIDTH_IN / ncols if size is None else size
    fig, axes = plt.subplots(len(rows), ncols, figsize=(size * ncols, size * len(rows) + 0.4), squeeze=False)
    for r, (label, samples) in enumerate(rows.items()):
        names = list((titles or {}).get(label, [None] * len(samples)))
        if len(names) != len(samples):
            raise ValueError(f"expected {len(samples)} titles for row {label!r}, got {len(names)}")
        for c in range(ncols):
            ax = axes[r, c]
            if c < len(samples):
                plot_sample(ax, samples[c], names[c])
            else:
                ax.axis("off")
        axes[r, 0].set_ylabel(label, fontsize=10)
    handles, labels = axes[0, 0].get_legend_handles_labels()
    if handles:
        fig.legend(handles, labels, loc="lower center", ncol=len(handles), fontsize=9, frameon=False)
    fig.tight_layout(rect=(0, 0.06 if handles else 0, 1, 1))
    return fig


def plot_input_views(source: Mapping, window: tuple | None, views: Mapping[str, Mapping]) -> Figure:
    """The original image with the object window drawn, then the network's input views.

    Args:
        source: the dataset sample (``image`` (H, W, 3), ``mask``, optional pose keys and ``kpts_3d``).
        window: ((cx, cy), side) of :func:`sspe.data.windows.mask_window`, or None.
        views: {title: sample} of the inputs made from ``source`` (object window, letterboxed image).
    """
    if not isinstance(views, Mapping):
        raise ValueError(f"expected views as a mapping title -> sample, got {type(views).__name__}")
    widths = [_image(v).shape[1] / _image(v).shape[0] for v in (source, *views.values())]
    fig, axes = plt.subplots(1, 1 + len(views), figsize=(WIDTH_IN, WIDTH_IN / sum(widths) + 0.5), squeeze=False,
                             gridspec_kw={"width_ratios": widths})
    plot_sample(axes[0, 0], source, "dataset image")
    if window is not None:
        (cx, cy), side = window
        if not side > 0:
            raise ValueError(f"expected a positive window side, got {side!r}")
        axes[0, 0].add_patch(Rectangle((cx - side / 2, cy - side / 2), side, side, fill=False, ec="lime", lw=1.5))
    for ax, (title, view) in zip(axes[0, 1:], views.items()):
        plot_sample(ax, view, title)
    fig.tight_layout()
    return fig

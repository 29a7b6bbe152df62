"""The local and global constraints, made visible (Sections 2.1 and 2.2, Eqs. 1-4).

Local constraint (Sec. 2.1). A direction vector u = [x, y, dx, dy] says only that its keypoint lies
on the ray from (x, y) along (dx, dy); two vectors pointing at the same keypoint fix it as the
intersection of their lines. :func:`plot_vector_field` and :func:`plot_line_constraint` draw
the exact direction vectors of :func:`sspe.probes.synthetic_scenes` (the probes themselves, which
train and fit, are in :mod:`sspe.probes`).

Global constraint (Sec. 2.2). :func:`plot_feature_geometry` and :func:`plot_similarity_matrix` show
features grouped by keypoint, before and after :func:`sspe.probes.fit_triplet`.

The sizes of the book's live demos are :attr:`sspe.scale.BookScale.constraints`.
"""

from __future__ import annotations

import math

import matplotlib.pyplot as plt
import numpy as np
import torch
import torch.nn.functional as F
from matplotlib.axes import Axes

from sspe.losses import cosine_matrix
from sspe.voting import line_intersections
from sspe.viz.style import PALETTE

__all__ = [
    "keypoint_colours", "plot_vector_field",
    "plot_line_constraint", "plot_feature_geometry", "plot_similarity_matrix",
]


# --------------------------------------------------------------------------- synthetic direction vectors


def _check_grouped(features: torch.Tensor) -> torch.Tensor:
    if not isinstance(features, torch.Tensor) or features.dim() != 3 or features.shape[0] < 2 or features.shape[1] < 1:
        shape = tuple(features.shape) if isinstance(features, torch.Tensor) else type(features).__name__
        raise ValueError(f"expected features of shape (n, h, D) with n >= 2 keypoints, got {shape}")
    return features.detach().double()


# --------------------------------------------------------------------------- plots


def keypoint_colours(n: int) -> list:
    """n distinct colours, one per keypoint: the book's colour-blind-safe palette and grey for up to
    nine (the paper's n), matplotlib's tab20 beyond."""
    if n <= len(PALETTE) + 1:
        return list((*PALETTE, "#999999")[:n])
    cmap = plt.get_cmap("tab20")
    return [cmap(i % cmap.N) for i in range(n)]


def _mask_image(ax: Axes, mask, points=None, frame: str = "object") -> None:
    """Draw the mask; ``frame="object"`` zooms on the mask and ``points`` ((k, 2) x, y), ``"image"`` not."""
    mask = np.asarray(mask, dtype=bool)
    if mask.ndim != 2:
        raise ValueError(f"expected mask of shape (H, W), got {mask.shape}")
    if frame not in ("object", "image"):
        raise ValueError(f"expected frame 'object' or 'image', got {frame!r}")
    H, W = mask.shape
    ax.imshow(mask, cmap="Greys", vmin=0, vmax=3, origin="upper")
    ax.set_xticks([])
    ax.set_yticks([])
    ys, xs = np.nonzero(mask)
    extra = np.empty((0, 2)) if points is None else np.asarray(points, float).reshape(-1, 2)
    pts = np.concatenate([np.stack([xs, ys], 1).reshape(-1, 2), extra])
    if frame == "image" or len(pts) == 0:
        ax.set_xlim(-0.5, W - 0.5)
        ax.set_ylim(H - 0.5, -0.5)
        return
    lo, hi = pts.min(0), pts.max(0)
    half = 0.5 * (hi - lo).max() + 0.12 * max(H, W)  # a square window with a margin
    cx, cy = (lo + hi) / 2
    ax.set_xlim(cx - half, cx + half)
    ax.set_ylim(cy + half, cy - half)


def plot_vector_field(ax: Axes, mask, field, kpt, stride: int = 4, colour="C3", frame: str = "object") -> Axes:
    """The unit vectors of one keypoint on the mask (every ``stride``-th pixel) and the keypoint.

    Args:
        ax: where to draw.
        mask: (H, W) bool mask.
        field: (2, H, W) vectors (dx, dy) of one keypoint (:func:`sspe.data.targets.vector_field_targets`).
        kpt: (2,) keypoint (x, y) in pixels.
        stride: pixel step between arrows (>= 1).
        colour: arrow and keypoint colour.
        frame: ``"object"`` zooms on the mask and the keypoint, ``"image"`` shows the whole image.
    """
    mask, field = np.asarray(mask, dtype=bool), np.asarray(field, dtype=float)
    if field.shape != (2, *mask.shape):
        raise ValueError(f"expected field of shape (2, {mask.shape[0]}, {mask.shape[1]}), got {field.shape}")
    if not (isinstance(stride, int) and stride >= 1):
        raise ValueError(f"expected stride a positive int, got {stride!r}")
    _mask_image(ax, mask, kpt, frame)
    ys, xs = np.nonzero(mask[::stride, ::stride])
    ys, xs = ys * stride, xs * stride
    ax.quiver(xs, ys, field[0, ys, xs], field[1, ys, xs], angles="xy", scale_units="xy", scale=1.0 / (0.8 * stride),
              color=colour, width=0.004)
    ax.plot(*np.asarray(kpt, dtype=float), marker="*", markersize=14, color=colour, markeredgecolor="k")
    return ax


def plot_line_constraint(ax: Axes, mask, pixels, directions, kpt=None, colours=("C0", "C2"),
                         frame: str = "object") -> Axes:
    """What direction vectors say about their keypoint: one gives a ray, two give a point.

    Each vector is drawn as an arrow at its pixel and its line across the image. With one vector,
    dots mark candidate keypoints along the ray (all equally consistent: a 1D ambiguity); with two
    or more, the intersection of the first two (:func:`sspe.voting.line_intersections`) is marked.

    Args:
        ax: where to draw.
        mask: (H, W) bool mask.
        pixels: (k, 2) pixel positions (x, y), k >= 1.
        directions: (k, 2) directions (dx, dy).
        kpt: optional (2,) true keypoint (x, y) in pixels.
        colours: colours of the vectors, cycled.
        frame: ``"object"`` zooms on the mask, the pixels and the keypoint; ``"image"`` shows it all.
    """
    p, d = np.atleast_2d(np.asarray(pixels, float)), np.atleast_2d(np.asarray(directions, float))
    if p.shape != d.shape or p.shape[1] != 2:
        raise ValueError(f"expected pixels and directions of one shape (k, 2), got {p.shape}, {d.shape}")
    _mask_image(ax, mask, p if kpt is None else np.vstack([p, np.reshape(np.asarray(kpt, float), (1, 2))]), frame)
    H, W = np.asarray(mask).shape
    reach = 2.0 * math.hypot(H, W)
    for k in range(len(p)):
        c = colours[k % len(colours)]
        unit = d[k] / max(np.linalg.norm(d[k]), 1e-12)
        ax.plot(*np.stack([p[k] - reach * unit, p[k] + reach * unit]).T, color=c, lw=1.0, ls=":")
        ax.annotate("", xy=p[k] + 0.15 * min(H, W) * unit, xytext=p[k],
                    arrowprops=dict(arrowstyle="-|>", color=c, lw=2.0))
        ax.plot(*p[k], "o", color=c, markersize=6, markeredgecolor="k")
    if len(p) == 1:
        unit = d[0] / max(np.linalg.norm(d[0]), 1e-12)
        (x0, x1), (y1, y0) = ax.get_xlim(), ax.get_ylim()
        spacing = (x1 - x0) / 8
        cands = p[0] + np.arange(spacing, reach, spacing)[:, None] * unit  # along the ray
        inside = ((cands[:, 0] >= max(x0, 0)) & (cands[:, 0] <= min(x1, W - 1))
                  & (cands[:, 1] >= max(y0, 0)) & (cands[:, 1] <= min(y1, H - 1)))  # in the image and the view
        ax.plot(*cands[inside].T, "x", color="C3", markersize=7, label="candidate keypoints")
    else:
        point, ok = line_intersections(*(torch.as_tensor(a, dtype=torch.float64) for a in (p[0], d[0], p[1], d[1])))
        if bool(ok):
            ax.plot(*point.numpy(), "x", color="C3", markersize=12, mew=3, label="intersection")
    if kpt is not None:
        ax.plot(*np.asarray(kpt, float), marker="*", markersize=13, color="gold", markeredgecolor="k",
                linestyle="none", label="true keypoint")
    ax.legend(loc="lower right", fontsize=9, framealpha=0.9)
    return ax


def plot_feature_geometry(ax: Axes, features: torch.Tensor, title: str | None = None) -> Axes:
    """Features coloured by keypoint: on the unit circle (D = 2) or as a 2D PCA of the unit vectors.

    Args:
        ax: where to draw.
        features: (n, h, D) features of n keypoints (D >= 2).
        title: optional axes title.
    """
    f = _check_grouped(features)
    n, h, D = f.shape
    if D < 2:
        raise ValueError(f"expected features of dimension D >= 2, got {D}")
    unit = F.normalize(f.reshape(n * h, D), dim=1)  # cosine similarity only sees directions (Eq. 3)
    if D == 2:
        xy = unit.numpy()
        t = np.linspace(0, 2 * np.pi, 200)
        ax.plot(np.cos(t), np.sin(t), color="0.8", lw=1)
        ax.set_xlabel("feature 1 / norm")
        ax.set_ylabel("feature 2 / norm")
    else:
        centred = unit - unit.mean(0)
        _, _, V = torch.linalg.svd(centred, full_matrices=False)
        xy = (centred @ V[:2].T).numpy()
        ax.set_xlabel("principal component 1")
        ax.set_ylabel("principal component 2")
    for i, c in enumerate(keypoint_colours(n)):
        ax.scatter(*xy[i * h:(i + 1) * h].T, s=14, color=c, label=f"keypoint {i + 1}")
    ax.set_aspect("equal", adjustable="datalim")
    if title:
        ax.set_title(title)
    return ax


def plot_similarity_matrix(ax: Axes, features: torch.Tensor, title: str | None = None):
    """Heat map of the cosine similarities S (Eq. 3) of (n, h, D) features, grouped by keypoint.

    Args:
        ax: where to draw.
        features: (n, h, D) features of n keypoints, h each (one image).
        title: optional axes title.

    Returns:
        The AxesImage (for a colour bar); lines separate the keypoints' blocks.
    """
    f = _check_grouped(features)
    n, h, D = f.shape
    image = ax.imshow(cosine_matrix(f.reshape(n * h, D)).numpy(), cmap="RdBu_r", vmin=-1, vmax=1, interpolation="nearest")
    for k in range(1, n):
        ax.axhline(k * h - 0.5, color="k", lw=0.5)
        ax.axvline(k * h - 0.5, color="k", lw=0.5)
    ticks = (np.arange(n) + 0.5) * h - 0.5
    ax.set_xticks(ticks, [str(i + 1) for i in range(n)])
    ax.set_yticks(ticks, [str(i + 1) for i in range(n)])
    ax.set_xlabel("keypoint")
    ax.set_ylabel("keypoint")
    if title:
        ax.set_title(title)
    return image

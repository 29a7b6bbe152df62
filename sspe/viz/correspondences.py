"""Figures of the correspondences chapter: PVNet's layers, vector fields, RANSAC voting, poses.

Helpers for ``book/03_correspondences.md`` (paper Sec. 2: the correspondence estimator, PVNet,
predicts a segmentation and, for every object pixel, unit vectors towards the n 2D keypoints; the
two-stage baseline turns them into keypoints by RANSAC voting and into a pose by PnP).

* :func:`architecture_summary` / :func:`format_summary`: PVNet's layers with output shape, stride,
  dilation and parameter count, measured by running the network once.
* :func:`field_to_rgb`, :func:`plot_vector_field`, :func:`plot_field_panels`: one keypoint's vector
  field as colours (hue = direction) and as arrows.
* :func:`voting_hypotheses`, :func:`plot_voting`: one round of RANSAC hypotheses for a keypoint
  (built from :mod:`sspe.voting`'s own pieces) with their inlier counts.
* :func:`plot_pose_boxes`: poses drawn as projected 3D bounding boxes (:func:`sspe.geometry.box_corners`).

Pixel convention (as in :mod:`sspe.data.targets` and :mod:`sspe.voting`): pixel (u, v) - column u,
row v - has its centre at (x, y) = (u, v); x right, y down.
"""

from __future__ import annotations

from typing import Mapping, Sequence

import matplotlib.pyplot as plt
import numpy as np
import torch
from matplotlib.colors import hsv_to_rgb
from torch import nn

from sspe.geometry import BOX_EDGES, as_hw, box_corners, project_points
from sspe.viz.data import _int, as_image, as_mask, overlay_masks, set_view
from sspe.viz.style import COLOURS, WIDTH_IN
from sspe.voting import count_inliers, inlier_mask, line_intersections

__all__ = [
    "architecture_summary", "format_summary", "field_to_rgb", "direction_wheel",
    "plot_vector_field", "plot_field_panels", "voting_hypotheses", "plot_voting",
    "plot_pose_boxes",
]




# --------------------------------------------------------------------------- architecture


def _stages(pvnet: nn.Module) -> list[tuple[str, nn.Module]]:
    """PVNet's stages in forward order: the trunk's children, then the decoder's."""
    backbone = [(f"backbone.{name}", m) for name, m in pvnet.backbone.named_children()]
    decoder = [(name, m) for name, m in pvnet.named_children() if name != "backbone"]
    return backbone + decoder


def _dilation(module: nn.Module) -> int:
    convs = [m for m in module.modules() if isinstance(m, nn.Conv2d)]
    return max((max(c.dilation) for c in convs), default=1)


def architecture_summary(model: nn.Module, input_hw: Sequence[int]) -> list[dict]:
    """PVNet's stages with the shapes they produce, found by one forward pass on a blank image.

    Args:
        model: a :class:`sspe.nn.PVNet` or a model holding one as ``.pvnet`` (the pose head is not run).
        input_hw: (H, W) of the input image.

    Returns:
        One dict per stage, in forward order: ``name``, ``out_shape`` (C, H, W), ``stride`` (input /
        output height), ``dilation`` (the largest of its convolutions, else 1) and ``params``; the
        last row is the output layer (``convraw``, 2 + 2n channels at stride 1).
    """
    pvnet = getattr(model, "pvnet", model)
    if not hasattr(pvnet, "backbone") or not hasattr(pvnet, "convraw"):
        raise ValueError(f"expected a PVNet or a model with a .pvnet, got {type(model).__name__}")
    H, W = as_hw(input_hw, "input_hw", minimum=8)
    rows, hooks = [], []
    for name, module in _stages(pvnet):
        def record(mod, _inputs, output, name=name):
            rows.append({"name": name, "out_shape": tuple(output.shape[1:]), "stride": H / output.shape[2],
                         "dilation": _dilation(mod), "params": sum(p.numel() for p in mod.parameters())})
        hooks.append(module.register_forward_hook(record))
    param = next(pvnet.parameters())
    was_training = pvnet.training
    try:
        pvnet.eval()
        with torch.no_grad():
            pvnet(torch.zeros(1, pvnet.in_channels, H, W, dtype=param.dtype, device=param.device))
    finally:
        for hook in hooks:
            hook.remove()
        pvnet.train(was_training)
    return rows


def format_summary(rows: Sequence[Mapping]) -> str:
    """Text table of :func:`architecture_summary`'s rows, with the total parameter count."""
    if not rows:
        raise ValueError("expected at least one row, got none")
    header = f"{'stage':<18} {'output (C, H, W)':<18} {'stride':>6} {'dilation':>8} {'params':>10}"
    lines = [header, "-" * len(header)]
    for r in rows:
        shape = "(" + ", ".join(str(s) for s in r["out_shape"]) + ")"
        lines.append(f"{r['name']:<18} {shape:<18} {r['stride']:>6g} {r['dilation']:>8} {r['params']:>10,}")
    lines.append("-" * len(header))
    lines.append(f"{'total':<18} {'':<18} {'':>6} {'':>8} {sum(r['params'] for r in rows):>10,}")
    return "\n".join(lines)


# --------------------------------------------------------------------------- vector fields


def _field_array(vectors, name: str = "vectors") -> np.ndarray:
    if isinstance(vectors, torch.Tensor):
        vectors = vectors.detach().cpu().numpy()
    vectors = np.asarray(vectors, dtype=np.float64)
    if vectors.ndim != 3 or vectors.shape[0] != 2:
        raise ValueError(f"expected {name} of shape (2, H, W) (dx, dy of one keypoint), got {vectors.shape}")
    return vectors


def field_to_rgb(vectors, mask=None) -> np.ndarray:
    """(H, W, 3) float RGB of one keypoint's (2, H, W) field: hue = direction, saturation = length (<= 1).

    Hue 0 (red) is +x (right) and grows towards +y (down), as on :func:`direction_wheel`; pixels
    outside the optional (H, W) bool ``mask`` are white. Numpy or torch inputs.
    """
    v = _field_array(vectors)
    angle = np.arctan2(v[1], v[0])  # (H, W) in (-pi, pi], image y down
    hsv = np.stack([(angle / (2 * np.pi)) % 1.0, np.clip(np.hypot(v[0], v[1]), 0.0, 1.0),
                    np.ones_like(angle)], axis=-1)
    rgb = hsv_to_rgb(hsv)
    if mask is not None:
        rgb[~as_mask(mask, v.shape[1:])] = 1.0
    return rgb


def direction_wheel(size: int = 64) -> np.ndarray:
    """(size, size, 3) RGB key of :func:`field_to_rgb`: the colour of each unit direction."""
    size = _int("size", size, 4)
    c = (size - 1) / 2
    ys, xs = np.mgrid[0:size, 0:size].astype(np.float64)
    dx, dy = (xs - c) / c, (ys - c) / c
    inside = np.hypot(dx, dy) <= 1.0
    return field_to_rgb(np.stack([dx, dy]), inside)


def plot_vector_field(image, vectors, mask, keypoint_xy=None, step: int | None = None, ax=None,
                      color: str = "yellow", title: str | None = None, arrows: int = 14,
                      zoom: float | None = None):
    """Arrows of one keypoint's vector field over the image, on a grid of mask pixels.

    Args:
        image: (H, W, 3) uint8 RGB (or the network's (3, H, W) float tensor).
        vectors: (2, H, W) vectors of one keypoint (their direction is drawn); mask: (H, W) bool.
        keypoint_xy: optional (2,) keypoint (x, y) to mark.
        step: grid spacing in pixels; default: ``arrows`` arrows across the mask's larger side.
        ax, color, title: axes to draw in (default a new figure), arrow colour, axes title.
        zoom: None shows the whole image; >= 1 the box of the mask and keypoint, enlarged.

    Returns:
        The matplotlib Axes.
    """
    image = as_image(image)
    v = _field_array(vectors)
    if v.shape[1:] != image.shape[:2]:
        raise ValueError(f"expected vectors of shape (2, {image.shape[0]}, {image.shape[1]}), got {v.shape}")
    mask = as_mask(mask, image.shape[:2])
    step = None if step is None else _int("step", step)
    if ax is None:
        _, ax = plt.subplots(figsize=(5, 5 * image.shape[0] / image.shape[1]))
    ax.imshow(image)
    ys, xs = np.nonzero(mask)
    view = np.stack([xs, ys], axis=1).astype(np.float64)
    if keypoint_xy is not None:
        view = np.concatenate([view, np.asarray(keypoint_xy, dtype=np.float64).reshape(1, 2)])
    if xs.size:
        if step is None:
            extent = max(xs.max() - xs.min(), ys.max() - ys.min()) + 1
            step = max(1, int(round(extent / max(1, arrows))))
        keep = (xs % step == 0) & (ys % step == 0)
        xs, ys = xs[keep], ys[keep]
        d = v[:, ys, xs]
        norm = np.hypot(d[0], d[1])
        ok = norm > 0
        d = d[:, ok] / norm[ok] * 0.8 * step  # unit directions, 0.8 grid cells long
        ax.quiver(xs[ok], ys[ok], d[0], d[1], angles="xy", scale_units="xy", scale=1.0, color=color,
                  width=0.004, headwidth=4)
    if keypoint_xy is not None:
        kx, ky = (float(c) for c in np.asarray(keypoint_xy, dtype=np.float64).reshape(2))
        ax.scatter([kx], [ky], s=90, marker="x", c="red", linewidths=2, zorder=4)
    set_view(ax, view, zoom, image.shape[:2])
    ax.axis("off")
    ax.set_title(title or "", fontsize=9)
    return ax


def plot_field_panels(image, rows: Mapping[str, tuple], keypoint: int = 0, kpts_2d=None, size: float = WIDTH_IN / 3,
                      zoom: float | None = None):
    """Compare masks and vector fields, one row per source (e.g. ground truth, prediction).

    Columns: the image with the row's mask tinted; the field of keypoint ``keypoint`` coloured by
    direction (:func:`field_to_rgb`, key in the corner); its arrows (:func:`plot_vector_field`).

    Args:
        image: (H, W, 3) uint8 RGB (or the network's (3, H, W) float tensor).
        rows: label -> (mask (H, W) bool, vectors (n, 2, H, W)), numpy or torch.
        keypoint: which keypoint's field to show; kpts_2d: optional (n, 2) keypoints to mark.
        size: inches per panel; zoom: as for :func:`plot_vector_field` (square panels).

    Returns:
        The matplotlib Figure.
    """
    image = as_image(image)
    if not rows:
        raise ValueError("expected at least one row (label -> (mask, vectors)), got none")
    kp = None
    if kpts_2d is not None:
        kp = np.asarray(kpts_2d.detach().cpu() if isinstance(kpts_2d, torch.Tensor) else kpts_2d, dtype=np.float64)
        if kp.ndim != 2 or kp.shape[1] != 2:
            raise ValueError(f"expected kpts_2d of shape (n, 2), got {kp.shape}")
    H, W = image.shape[:2]
    aspect = 1.0 if zoom is not None else H / W
    fig, axes = plt.subplots(len(rows), 3, figsize=(3 * size, len(rows) * size * aspect + 0.4), squeeze=False)
    for r, (label, (mask, vectors)) in enumerate(rows.items()):
        mask = as_mask(mask, (H, W), f"rows[{label!r}] mask")
        field = vectors.detach().cpu().numpy() if isinstance(vectors, torch.Tensor) else np.asarray(vectors)
        if field.ndim != 4 or field.shape[1] != 2 or field.shape[2:] != (H, W):
            raise ValueError(f"expected rows[{label!r}] vectors of shape (n, 2, {H}, {W}), got {field.shape}")
        if not 0 <= keypoint < field.shape[0]:
            raise ValueError(f"expected keypoint in [0, {field.shape[0]}), got {keypoint!r}")
        target = None if kp is None else kp[keypoint]
        axes[r, 0].imshow(overlay_masks(image, [mask]))
        axes[r, 0].set_title(f"{label}: mask", fontsize=9)
        axes[r, 1].imshow(field_to_rgb(field[keypoint], mask))
        axes[r, 1].set_title(f"{label}: direction to keypoint {keypoint}", fontsize=9)
        key = axes[r, 1].inset_axes([0.74, 0.74, 0.25, 0.25])
        key.imshow(direction_wheel())
        key.axis("off")
        if target is not None:
            for ax in axes[r, :2]:
                ax.scatter([target[0]], [target[1]], s=60, marker="x", c="k", linewidths=1.5)
        plot_vector_field(image, field[keypoint], mask, keypoint_xy=target, ax=axes[r, 2],
                          title=f"{label}: arrows", zoom=zoom)
        ys, xs = np.nonzero(mask)
        view = np.stack([xs, ys], axis=1).astype(np.float64)
        if target is not None:
            view = np.concatenate([view, target[None]])
        for ax in axes[r, :2]:
            set_view(ax, view, zoom, (H, W))
            ax.axis("off")
    fig.tight_layout()
    return fig


# --------------------------------------------------------------------------- RANSAC voting


def voting_hypotheses(mask, vectors, n_hypotheses: int = 128, inlier_cos: float = 0.99,
                      generator: torch.Generator | None = None) -> dict[str, np.ndarray]:
    """One round of RANSAC hypotheses for one keypoint, with the inliers of the best.

    Built from :func:`sspe.voting.line_intersections` and :func:`sspe.voting.count_inliers`, the
    pieces of :func:`sspe.voting.ransac_voting`: each hypothesis is the intersection of the lines of
    two distinct random mask pixels, and its score the number of pixels whose vector points at it
    (cosine > ``inlier_cos``). Parallel pairs give no hypothesis and are dropped.

    Args:
        mask: (H, W) bool object mask; vectors: (2, H, W) of the keypoint (numpy or torch; zero
            vectors do not vote); at least two pixels must vote.
        n_hypotheses: pixel pairs drawn; inlier_cos: the threshold on the cosine, in (0, 1).
        generator: torch generator for the pairs (default: seeded with 0).

    Returns:
        dict: ``hypotheses`` (h, 2) float64 pixels (x, y), ``counts`` (h,) their inliers, ``pixels``
        (m, 2) the voting pixels (x, y), ``best_inliers`` (m,) bool, those voting for the best.
    """
    v = _field_array(vectors)
    mask = as_mask(mask, v.shape[1:])
    n_hypotheses = _int("n_hypotheses", n_hypotheses)
    if not 0 < inlier_cos < 1:
        raise ValueError(f"expected inlier_cos in (0, 1), got {inlier_cos!r}")
    ys, xs = np.nonzero(mask)
    d = v[:, ys, xs].T  # (m, 2)
    norm = np.hypot(d[:, 0], d[:, 1])
    keep = norm > 1e-8
    if keep.sum() < 2:
        raise ValueError(f"expected at least 2 mask pixels with a non-zero vector, got {int(keep.sum())}")
    pixels = torch.from_numpy(np.stack([xs[keep], ys[keep]], axis=1).astype(np.float64))  # (m, 2)
    dirs = torch.from_numpy(d[keep] / norm[keep, None])  # (m, 2) unit
    m = pixels.shape[0]
    gen = torch.Generator().manual_seed(0) if generator is None else generator
    i1 = torch.randint(m, (n_hypotheses,), generator=gen)
    i2 = (i1 + torch.randint(1, m, (n_hypotheses,), generator=gen)) % m  # != i1
    hyp, ok = line_intersections(pixels[i1], dirs[i1], pixels[i2], dirs[i2])  # (h, 2), (h,)
    hyp = hyp[ok]
    counts = count_inliers(hyp[None], pixels, dirs[None], inlier_cos)[0]  # (h,)
    best_inliers = np.zeros(m, dtype=bool)
    if hyp.shape[0]:
        best = hyp[int(counts.argmax())][None]  # (1, 2)
        best_inliers = inlier_mask(best, pixels, dirs[None], inlier_cos, torch.ones(1, m, dtype=torch.bool))[0].numpy()
    return {"hypotheses": hyp.numpy(), "counts": counts.numpy(), "pixels": pixels.numpy(),
            "best_inliers": best_inliers}


def plot_voting(image, votes: Mapping[str, np.ndarray], voted=None, truth=None, ax=None,
                title: str | None = None, zoom: float | None = 2.0, legend: bool = True):
    """Show RANSAC hypotheses (coloured by inlier count), the best one's inliers and the result.

    Args:
        image: (H, W, 3) uint8 RGB (or the network's (3, H, W) float tensor).
        votes: :func:`voting_hypotheses`' dict.
        voted, truth: optional (2,) keypoints: :func:`sspe.voting.ransac_voting`'s and the true one.
        ax, title: axes to draw in (default a new figure) and its title.
        zoom: the view is the box of the mask pixels and keypoints enlarged this many times (>= 1),
            so that a keypoint outside the image shows too; None shows the whole image.
        legend: draw the legend below the axes; False leaves it to the caller (one legend for
            several panels: ``fig.legend(*ax.get_legend_handles_labels())``).

    Returns:
        The matplotlib Axes (with a colour bar of the inlier counts).
    """
    image = as_image(image)
    for key in ("hypotheses", "counts", "pixels", "best_inliers"):
        if key not in votes:
            raise ValueError(f"expected votes from voting_hypotheses with key {key!r}, got keys {sorted(votes)}")
    hyp, counts = np.asarray(votes["hypotheses"]), np.asarray(votes["counts"])
    pixels, inl = np.asarray(votes["pixels"]), np.asarray(votes["best_inliers"], dtype=bool)
    if ax is None:
        _, ax = plt.subplots(figsize=(6, 6 * image.shape[0] / image.shape[1]))
    H, W = image.shape[:2]
    ax.imshow(image, alpha=0.6)
    ax.scatter(pixels[~inl, 0], pixels[~inl, 1], s=2, c="0.3", marker="s", linewidths=0, label="other mask pixels")
    ax.scatter(pixels[inl, 0], pixels[inl, 1], s=2, c=COLOURS["green"], marker="s", linewidths=0,
               label="inliers of the best")
    order = np.argsort(counts)  # best drawn last, on top
    sc = ax.scatter(hyp[order, 0], hyp[order, 1], c=counts[order], cmap="viridis", s=14,
                    edgecolors="k", linewidths=0.3, label="hypotheses", zorder=3)
    plt.colorbar(sc, ax=ax, fraction=0.04, pad=0.02, label="inliers")
    if len(hyp):
        best = hyp[int(counts.argmax())]
        ax.scatter([best[0]], [best[1]], s=160, marker="*", c="gold", edgecolors="k", zorder=4,
                   label="best hypothesis")
    if voted is not None:
        vx, vy = np.asarray(voted, dtype=np.float64).reshape(2)
        ax.scatter([vx], [vy], s=120, marker="+", c="magenta", linewidths=2, zorder=5, label="voted (refined)")
    if truth is not None:
        tx, ty = np.asarray(truth, dtype=np.float64).reshape(2)
        ax.scatter([tx], [ty], s=90, marker="x", c="red", linewidths=2, zorder=5, label="ground truth")
    view = [pixels] + [np.asarray(p, dtype=np.float64).reshape(1, 2) for p in (voted, truth) if p is not None]
    set_view(ax, np.concatenate(view), zoom, (H, W))
    ax.set_aspect("equal")
    if legend:
        ax.legend(loc="upper center", bbox_to_anchor=(0.5, -0.01), ncol=3, fontsize=9, markerscale=1.5,
                  framealpha=0.8)
    ax.set_xticks([])
    ax.set_yticks([])
    ax.set_title(title or "", fontsize=9)
    return ax


# --------------------------------------------------------------------------- 3D boxes

def plot_pose_boxes(image, K, points, poses: Mapping[str, tuple], ax=None, colors: Sequence[str] | None = None,
                    title: str | None = None, zoom: float | None = None):
    """Draw poses as the model's 3D bounding box projected into the image.

    Args:
        image: (H, W, 3) uint8 RGB (or the network's (3, H, W) float tensor); K: its (3, 3) camera.
        points: (N, 3) model points (mm), whose bounding box is drawn.
        poses: label -> (R (3, 3), t (3,) mm); a non-finite pose (a failed estimate) is listed as failed.
        ax, colors, title: axes (default a new figure), one colour per pose, axes title.
        zoom: None shows the whole image; >= 1 the projected corners' box, enlarged.

    Returns:
        The matplotlib Axes.
    """
    image = as_image(image)
    K = np.asarray(K, dtype=np.float64)
    if K.shape != (3, 3):
        raise ValueError(f"expected K of shape (3, 3), got {K.shape}")
    corners = box_corners(points)
    colors = list(colors) if colors is not None else ["lime", "magenta", "cyan", "orange", "yellow"]
    if len(colors) < len(poses):
        raise ValueError(f"expected at least {len(poses)} colors (one per pose), got {len(colors)}")
    if ax is None:
        _, ax = plt.subplots(figsize=(6, 6 * image.shape[0] / image.shape[1]))
    ax.imshow(image)
    drawn = [np.zeros((0, 2))]
    for (label, (R, t)), color in zip(poses.items(), colors):
        R, t = np.asarray(R, dtype=np.float64), np.asarray(t, dtype=np.float64).reshape(-1)
        if R.shape != (3, 3) or t.shape != (3,):
            raise ValueError(f"expected poses[{label!r}] as (R (3, 3), t (3,)), got {R.shape} and {t.shape}")
        if not (np.isfinite(R).all() and np.isfinite(t).all()):
            ax.plot([], [], color=color, lw=2, ls=":", label=f"{label} (failed)")
            continue
        uv = project_points(corners, K, R, t)  # (8, 2)
        drawn.append(uv)
        for k, (a, b) in enumerate(BOX_EDGES):
            ax.plot(uv[[a, b], 0], uv[[a, b], 1], color=color, lw=1.5, label=label if k == 0 else None)
    set_view(ax, np.concatenate(drawn), zoom, image.shape[:2])
    ax.axis("off")
    if poses:
        ax.legend(loc="upper right", fontsize=9, framealpha=0.8)
    ax.set_title(title or "", fontsize=9)
    return ax

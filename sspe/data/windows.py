"""Windows of an image: where the network looks, with the camera matrix adjusted exactly.

Every view the network reads is :func:`crop_and_resize` of a sample, ``K' = A K`` with R and t
unchanged, so 3D pose targets stay in the camera frame of the original image:

* :func:`letterbox`: the whole image scaled to fit, centred and zero-padded (the ``"full"`` input
  policy and the first, whole-image pass);
* :func:`object_window`: a square window of a given centre and side, resized to the input size (the
  ``"object"`` policy); :func:`mask_window` finds that centre and side from a visible mask (in
  training the ground-truth mask, at test time the first pass's prediction), and
  :func:`candidate_windows` gives one window per large predicted component;
* :func:`first_pass_tile`: a random tile of the image letterboxed at the first pass's scale (the
  whole-image training views of ``train.full_view_size``).

:mod:`sspe.data.pipeline` applies them per the input policy (``config.train.crop``).
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence

import cv2
import numpy as np

from sspe.data.augment import check_sample
from sspe.geometry import as_hw, project_points

__all__ = ["COMPONENT_FRACTION", "crop_and_resize", "letterbox", "mask_window", "candidate_windows",
           "object_window", "first_pass_tile"]

#: Components of a mask smaller than this fraction of its largest one are dropped by mask_window.
COMPONENT_FRACTION = 0.2


def letterbox(sample: Mapping, out_hw: Sequence[int]) -> dict:
    """The whole image scaled to fit ``out_hw`` (aspect kept), centred, zero-padded; K adjusted.

    Args:
        sample: dict with ``image`` (H, W, 3) uint8, ``mask`` (H, W) bool, ``K``, ``R``, ``t`` (mm)
            and optionally ``kpts_3d`` (n, 3) mm.
        out_hw: (height, width) of the network input.

    Returns:
        :func:`crop_and_resize`'s dict (``kpts_2d`` with ``kpts_3d``).
    """
    h, w = np.asarray(sample["mask"]).shape
    out_h, out_w = (int(v) for v in out_hw)
    scale = min(out_h / h, out_w / w)
    return crop_and_resize(sample, (out_h, out_w), center=((w - 1) / 2, (h - 1) / 2), scale=scale)


def mask_window(mask: np.ndarray, margin: float = 1.5,
                near: float | None = None) -> tuple[tuple[float, float], float] | None:
    """Square window around the object of a (possibly noisy) visible mask.

    The mask's 8-connected components smaller than ``COMPONENT_FRACTION`` of the largest are
    dropped (stray false positives of a predicted mask; an occluder that splits a true mask leaves
    comparable pieces, which are kept); with ``near``, so are those whose box lies farther from the
    largest component's box than ``near`` times that box's larger side (a false positive on another
    object, away from this one: a first pass's window would grow to cover both). The window is
    centred on the box of what remains and its side is ``margin`` times the box's larger side.

    Args:
        mask: (H, W) bool mask.
        margin: side / larger box side, >= 1.
        near: None (every comparable component), or the largest gap, in units of the largest
            component's larger box side, at which a component still counts (``train.first_pass_near``).

    Returns:
        ((cx, cy), side) in the mask's pixels (centres at integers), or None for an empty mask.
    """
    mask = np.asarray(mask)
    if mask.ndim != 2:
        raise ValueError(f"expected mask of shape (H, W), got {mask.shape}")
    if not margin >= 1:
        raise ValueError(f"expected margin >= 1, got {margin!r}")
    if near is not None and not near >= 0:
        raise ValueError(f"expected near None or >= 0, got {near!r}")
    if not mask.any():
        return None
    count, labels, stats, _ = cv2.connectedComponentsWithStats(mask.astype(np.uint8), connectivity=8)
    areas = stats[1:, cv2.CC_STAT_AREA]  # (count - 1,) component areas, label 0 is background
    keep = np.flatnonzero(areas >= COMPONENT_FRACTION * areas.max()) + 1
    x0s, y0s = stats[:, cv2.CC_STAT_LEFT], stats[:, cv2.CC_STAT_TOP]
    x1s, y1s = x0s + stats[:, cv2.CC_STAT_WIDTH] - 1, y0s + stats[:, cv2.CC_STAT_HEIGHT] - 1  # inclusive
    if near is not None:
        big = int(np.argmax(areas)) + 1
        reach = near * max(stats[big, cv2.CC_STAT_WIDTH], stats[big, cv2.CC_STAT_HEIGHT])
        gap_x = np.maximum(0, np.maximum(x0s[keep] - x1s[big], x0s[big] - x1s[keep]))  # box-to-box gaps
        gap_y = np.maximum(0, np.maximum(y0s[keep] - y1s[big], y0s[big] - y1s[keep]))
        keep = keep[np.maximum(gap_x, gap_y) <= reach]
    x0, y0, x1, y1 = x0s[keep].min(), y0s[keep].min(), x1s[keep].max(), y1s[keep].max()
    side = float(margin) * float(max(x1 - x0 + 1, y1 - y0 + 1))
    return (0.5 * (x0 + x1), 0.5 * (y0 + y1)), side


def candidate_windows(mask: np.ndarray, margin: float, near: float, k: int) -> list:
    """Up to ``k`` windows of a predicted mask, one per seed: each of its ``k`` largest comparable
    components (area order) with the components within ``near`` of it (:func:`mask_window`);
    the same window twice is kept once. The first is ``mask_window(mask, margin, near)``.

    Returns:
        A list of ((cx, cy), side); empty for an empty mask.
    """
    mask = np.asarray(mask, bool)
    if not (isinstance(k, int) and k >= 1):
        raise ValueError(f"expected k a positive int, got {k!r}")
    if not mask.any():
        return []
    count, labels, stats, _ = cv2.connectedComponentsWithStats(mask.astype(np.uint8), connectivity=8)
    areas = stats[1:, cv2.CC_STAT_AREA]
    seeds = [int(c) + 1 for c in np.argsort(-areas, kind="stable")[:k]
             if areas[c] >= COMPONENT_FRACTION * areas.max()]
    out = []
    for seed in seeds:  # the seed, and the comparable components near it that are not larger
        keep = np.zeros_like(mask)
        keep[labels == seed] = True
        x0, y0, w, h = (int(v) for v in stats[seed, :4])
        reach = near * max(w, h)
        for c in range(1, count):
            if c == seed or areas[c - 1] < COMPONENT_FRACTION * areas.max() or areas[c - 1] > areas[seed - 1]:
                continue  # a larger component is another seed's object
            cx0, cy0, cw, ch = (int(v) for v in stats[c, :4])
            gap = max(0, cx0 - (x0 + w - 1), x0 - (cx0 + cw - 1), cy0 - (y0 + h - 1), y0 - (cy0 + ch - 1))
            if gap <= reach:
                keep |= labels == c
        window = mask_window(keep, margin)
        if window not in out:
            out.append(window)
    return out


def object_window(sample: Mapping, out_hw: Sequence[int], center: Sequence[float], side: float) -> dict:
    """Cut the square window of ``side`` source pixels centred at ``center`` and resize it to ``out_hw``.

    Returns:
        :func:`crop_and_resize`'s dict (zero padding outside the image, K' = A K).
    """
    if not side > 0:
        raise ValueError(f"expected a positive window side, got {side!r}")
    out_h, out_w = (int(v) for v in out_hw)
    return crop_and_resize(sample, (out_h, out_w), center=tuple(center), scale=min(out_h, out_w) / side)


def first_pass_tile(sample: Mapping, full_hw: Sequence[int], out_hw: Sequence[int],
                    rng: np.random.Generator) -> dict:
    """A random ``out_hw`` tile of the whole image letterboxed to ``full_hw``: the first pass's view.

    With probability 1/2 (and a visible object) the tile contains the centre of the object's
    visible-mask box, uniformly placed around it; otherwise it lies uniformly anywhere in the
    letterboxed image. Its scale is the first pass's, so the network learns to segment the object,
    and to find nothing, among the clutter it will see there (``train.full_view_size``).

    Returns:
        :func:`crop_and_resize`'s dict of size ``out_hw`` (K' = A K, zero padding outside).
    """
    full_h, full_w = (int(v) for v in full_hw)
    out_h, out_w = (int(v) for v in out_hw)
    if full_h < out_h or full_w < out_w:
        raise ValueError(f"expected the letterboxed size {tuple(full_hw)} at least the tile's {tuple(out_hw)}")
    view = letterbox(sample, (full_h, full_w))
    mask = np.asarray(view["mask"], bool)
    draw = rng.random()
    if draw < 0.5 and mask.any():
        ys, xs = np.nonzero(mask)
        cx, cy = 0.5 * (xs.min() + xs.max()), 0.5 * (ys.min() + ys.max())  # the box centre, view px
        cx += rng.uniform(-0.5, 0.5) * (out_w - 1)
        cy += rng.uniform(-0.5, 0.5) * (out_h - 1)
    else:
        cx = rng.uniform(0.5 * (out_w - 1), full_w - 1 - 0.5 * (out_w - 1))
        cy = rng.uniform(0.5 * (out_h - 1), full_h - 1 - 0.5 * (out_h - 1))
    return crop_and_resize(view, (out_h, out_w), center=(float(cx), float(cy)), scale=1.0)


def crop_and_resize(
    sample: Mapping,
    out_hw: tuple[int, int],
    center: tuple[float, float] | None = None,
    scale: float | None = None,
    *,
    margin: float = 1.5,
) -> dict:
    """Crop a window around the object and resize it to ``out_hw``, adjusting K exactly.

    The window, ``out_hw / scale`` source pixels (rounded to whole pixels) centred on ``center``, is
    cut out (zero padding outside the image) and resized with ``cv2.resize`` (area averaging when
    shrinking, bilinear when enlarging); the mask uses nearest neighbour at the same pixel centres.
    The map from source to output pixels is the affine ``A``, and ``K' = A K`` with R, t unchanged.

    Args:
        sample: dict with ``image`` (H, W, 3) uint8, ``mask`` (H, W) bool, ``K``, ``R``, ``t`` and
            optionally ``kpts_3d`` (n, 3) mm (then ``kpts_2d`` is returned).
        out_hw: (height, width) of the output in pixels.
        center: (x, y) window centre in source pixels; default the projected centre of the 3D
            keypoints' bbox, or the centre of the mask's bbox without keypoints.
        scale: output pixels per source pixel; default fits the object's extent (the 2D keypoints'
            bbox, or the mask bbox) times ``margin`` into the shorter output side.
        margin: extent multiplier for the default scale.

    Returns:
        New dict with ``image`` (out_h, out_w, 3), ``mask`` (out_h, out_w), ``K`` = A K, ``R``, ``t``
        and ``kpts_2d`` when ``kpts_3d`` is given.
    """
    s = check_sample(sample, ("image", "mask", "K", "R", "t"))
    out_h, out_w = as_hw(out_hw, "out_hw")
    if center is None or scale is None:
        if "kpts_3d" in s:
            pts = project_points(s["kpts_3d"], s["K"], s["R"], s["t"])
            lo, hi = pts.min(axis=0), pts.max(axis=0)
        elif s["mask"].any():
            ys, xs = np.nonzero(s["mask"])
            lo, hi = np.array([xs.min(), ys.min()]), np.array([xs.max(), ys.max()])
        else:
            raise ValueError("crop_and_resize needs kpts_3d or a non-empty mask unless center and "
                             "scale are given")
        if center is None:
            center = 0.5 * (lo + hi)
        if scale is None:
            if margin <= 0:
                raise ValueError(f"expected margin > 0, got {margin}")
            scale = min(out_h, out_w) / (margin * max(float(np.max(hi - lo)), 1.0))
    cx, cy = (float(v) for v in center)
    scale = float(scale)
    if not scale > 0:
        raise ValueError(f"expected scale > 0, got {scale}")
    ws, hs = max(1, round(out_w / scale)), max(1, round(out_h / scale))
    x0, y0 = round(cx - (ws - 1) / 2), round(cy - (hs - 1) / 2)

    h, w = s["mask"].shape
    crop = np.zeros((hs, ws, 3), np.uint8)
    crop_mask = np.zeros((hs, ws), bool)
    sx0, sy0, sx1, sy1 = max(x0, 0), max(y0, 0), min(x0 + ws, w), min(y0 + hs, h)
    if sx0 < sx1 and sy0 < sy1:
        crop[sy0 - y0:sy1 - y0, sx0 - x0:sx1 - x0] = s["image"][sy0:sy1, sx0:sx1]
        crop_mask[sy0 - y0:sy1 - y0, sx0 - x0:sx1 - x0] = s["mask"][sy0:sy1, sx0:sx1]
    fx, fy = out_w / ws, out_h / hs
    interp = cv2.INTER_AREA if fx < 1 or fy < 1 else cv2.INTER_LINEAR
    s["image"] = cv2.resize(crop, (out_w, out_h), interpolation=interp)
    # Nearest source pixel of each output pixel centre: x_src = (x_out + 0.5) / fx - 0.5.
    cols = np.minimum(((np.arange(out_w) + 0.5) / fx).astype(int), ws - 1)
    rows = np.minimum(((np.arange(out_h) + 0.5) / fy).astype(int), hs - 1)
    s["mask"] = crop_mask[rows[:, None], cols[None, :]]
    # cv2.resize maps a crop pixel x_c to fx (x_c + 0.5) - 0.5, and x_c = x_src - x0.
    A = np.array([[fx, 0, fx * (0.5 - x0) - 0.5], [0, fy, fy * (0.5 - y0) - 0.5], [0, 0, 1.0]])
    s["K"] = A @ s["K"]  # K' = A K
    if "kpts_3d" in s:
        s["kpts_2d"] = project_points(s["kpts_3d"], s["K"], s["R"], s["t"])
    return s

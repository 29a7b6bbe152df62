"""Pose-consistent data augmentation (paper Section 3.1, "Training").

The paper augments training images with "scaling, translation, rotation, occlusion (random erasing),
gaussian blurring and colour jittering". Geometric changes must move the image, the visible mask, the
2D keypoints and the 3D pose target together; photometric ones touch the image only.

Geometric methods (``pose_update``):

* ``"exact"`` (default). An in-plane rotation by ``theta`` about the viewing ray of the object centre
  and a shift of the object by ``(dx, dy)`` pixels are both rotations ``R_c`` of the camera about its
  centre. Their image warp is the homography ``H = K R_c K^-1`` (exact for every pixel, applied with
  ``cv2.warpPerspective``) and the pose update is ``R' = R_c R``, ``t' = R_c t``. A zoom by ``s`` about
  the object's projected centre ``c`` is the image warp ``S = [[s, 0, (1 - s) c_x], [0, s, (1 - s) c_y],
  [0, 0, 1]]`` and, by ``scale_mode``:

  - ``"depth"`` (default, K stays fixed): the object is moved along its viewing ray to ``1 / s`` of its
    depth, ``t' = X_c / s - R' c_m`` (``c_m`` the model-frame centre, ``X_c`` its camera-frame
    position). The centre stays exact; a point at depth offset ``d_z`` from the centre whose zoomed
    image lies ``r`` px from ``c`` lands at ``r (Z + d_z) / (Z + s d_z)``, an error of
    ``r |1 - s| |d_z| / |Z + s d_z|`` (e.g. 60 px x 0.2 x 100 mm / 1120 mm ~ 1.1 px at the rim of
    a 200 mm object 1 m away zoomed by 1.2). ``kpts_2d`` is the projection under the new pose, so
    pose and keypoints agree exactly; image and keypoints agree to within that error.
  - ``"intrinsics"``: exact, ``K' = S K`` with the pose unchanged. Use it only when the model reads
    ``sample["K"]``: a network with an implicit fixed K would learn the wrong depth.

* ``"pnp"`` (the authors' code): a 2D similarity (rotation by ``theta`` and zoom by ``s`` about the
  projected centre, then the shift) warps image, mask and 2D keypoints; the pose is re-derived by
  PnP (``sspe.geometry.solve_pnp``: EPnP, then iterative refinement) under the fixed K. A similarity
  of a perspective image is not a perspective image, so the returned keypoints (the warped ones)
  and the projection of the PnP pose differ by the PnP residual: for a 100 x 80 x 60 mm box at
  0.7 m, rotations up to 30 deg, zooms of 0.8-1.2 and shifts up to 36 px we measured at most
  0.55 px near the optical axis and 1.4 px 0.18 m off it; it grows with the distance from the
  principal point.

Random erasing (Zhong et al. 2020) hides part of the OBJECT: a rectangle whose area is a fraction
(uniform in ``erase_fraction``; 10-30 % for SSPE-m, 30-90 % otherwise) of the area of the bounding box
of the visible mask, with a log-uniform aspect ratio (restricted so that the rectangle fits inside that
box), placed uniformly inside the box and filled with uniform noise or one random colour. Erased pixels
leave the mask: they are occluded now.

:func:`augment` applies, in this order: the geometric warp (the mask by nearest neighbour; a draw
that leaves too little of the object visible is redrawn), random erasing, Gaussian blur, colour
jitter, so the erased patch is blurred and jittered like a real occluder.

Pixel convention: integer coordinates are pixel centres (OpenCV); pixel (row v, col u) covers
``[u - 0.5, u + 0.5] x [v - 0.5, v + 0.5]``. All randomness comes from the ``numpy.random.Generator``
passed in, so results are deterministic given its seed.
"""

from __future__ import annotations

from collections.abc import Mapping

import cv2
import numpy as np

from sspe.config import AugmentConfig
from sspe.geometry import project_points, solve_pnp

__all__ = [
    "POSE_UPDATES", "SCALE_MODES", "ERASE_FILLS", "check_sample", "warp_sample", "random_erase", "gaussian_blur",
    "color_jitter", "augment",
]

POSE_UPDATES = ("exact", "pnp")
SCALE_MODES = ("depth", "intrinsics")
ERASE_FILLS = ("random", "noise", "colour")


# -- input checks and small helpers ----------------------------------------------------------------
def check_sample(sample: Mapping, keys: tuple[str, ...]) -> dict:
    """Validate the keys this module uses and return a shallow copy with numpy arrays."""
    if not isinstance(sample, Mapping):
        raise ValueError(f"expected sample to be a dict, got {type(sample).__name__}")
    missing = [k for k in keys if k not in sample]
    if missing:
        raise ValueError(f"sample is missing key(s) {missing}; it has {sorted(sample)}")
    out = dict(sample)
    image = np.asarray(sample["image"])
    if image.ndim != 3 or image.shape[2] != 3 or image.dtype != np.uint8:
        raise ValueError(f"expected image of shape (H, W, 3) uint8, got {image.shape} {image.dtype}")
    mask = np.asarray(sample["mask"])
    if mask.shape != image.shape[:2]:
        raise ValueError(f"expected mask of shape {image.shape[:2]} (H, W), got {mask.shape}")
    out["image"], out["mask"] = image, mask != 0
    for key, shape in (("K", (3, 3)), ("R", (3, 3)), ("t", (3,))):
        if key in keys:
            arr = np.asarray(sample[key], dtype=np.float64)
            if arr.shape != shape:
                raise ValueError(f"expected {key} of shape {shape}, got {arr.shape}")
            out[key] = arr
    if "kpts_3d" in sample:
        kpts = np.asarray(sample["kpts_3d"], dtype=np.float64)
        if kpts.ndim != 2 or kpts.shape[1] != 3 or len(kpts) == 0:
            raise ValueError(f"expected kpts_3d of shape (n, 3) with n >= 1, got {kpts.shape}")
        out["kpts_3d"] = kpts
    return out


def _check_range(name: str, value, lo: float = -np.inf, hi: float = np.inf) -> tuple[float, float]:
    """Return ``value`` as a (lo, hi) float pair inside [lo, hi], or raise ValueError."""
    try:
        a, b = (float(v) for v in value)
    except (TypeError, ValueError):
        raise ValueError(f"expected {name} as a (lo, hi) pair of numbers, got {value!r}") from None
    if not a <= b:
        raise ValueError(f"expected {name} with lo <= hi, got ({a}, {b})")
    if a < lo or b > hi:
        raise ValueError(f"expected {name} inside [{lo}, {hi}], got ({a}, {b})")
    return a, b


def _check_prob(name: str, p) -> float:
    p = float(p)
    if not 0.0 <= p <= 1.0:
        raise ValueError(f"expected {name} in [0, 1], got {p}")
    return p


def _choice(name: str, value: str, options: tuple[str, ...]) -> str:
    if value not in options:
        raise ValueError(f"expected {name} in {options}, got {value!r}")
    return value


def _apply_homography(H: np.ndarray, pts: np.ndarray) -> np.ndarray:
    """Map (n, 2) pixels by a 3 x 3 homography."""
    hom = np.c_[pts, np.ones(len(pts))] @ H.T
    return hom[:, :2] / hom[:, 2:3]


def _axis_angle(axis: np.ndarray, angle: float) -> np.ndarray:
    """Rotation matrix of ``angle`` radians about the unit ``axis`` (Rodrigues)."""
    R, _ = cv2.Rodrigues((np.asarray(axis, dtype=np.float64) * angle).reshape(3, 1))
    return R


def _object_centre(sample: dict) -> np.ndarray:
    """Model-frame centre (3,) mm: the centre of the bounding box of the 3D keypoints."""
    kpts = sample["kpts_3d"]
    return 0.5 * (kpts.min(axis=0) + kpts.max(axis=0))


# -- geometric warp (deterministic given its parameters) -------------------------------------------
def warp_sample(
    sample: Mapping,
    *,
    rotate_deg: float = 0.0,
    shift_px: tuple[float, float] = (0.0, 0.0),
    scale: float = 1.0,
    pose_update: str = "exact",
    scale_mode: str = "depth",
) -> dict:
    """Rotate, shift and zoom one sample about its object, keeping image, mask, K, pose consistent.

    Args:
        sample: dict with ``image`` (H, W, 3) uint8, ``mask`` (H, W) bool, ``K`` (3, 3), ``R`` (3, 3)
            model->camera, ``t`` (3,) mm and ``kpts_3d`` (n, 3) model keypoints in mm.
        rotate_deg: in-plane rotation in degrees about the object's projected centre (positive turns
            the picture clockwise as displayed with y down).
        shift_px: (dx, dy) pixels by which the object's projected centre moves.
        scale: zoom factor about the (shifted) projected centre, > 0 (> 1 enlarges the object).
        pose_update: ``"exact"`` (camera-rotation homography) or ``"pnp"`` (2D similarity + PnP).
        scale_mode: for ``"exact"``, ``"depth"`` (fixed K) or ``"intrinsics"`` (K' = S K).

    Returns:
        A new dict (other keys copied) with warped ``image`` and ``mask``, ``K``, ``R``, ``t`` (mm)
        and ``kpts_2d`` (n, 2) pixels. ``visib_fract`` (if present) still describes the input.
    """
    s = check_sample(sample, ("image", "mask", "K", "R", "t", "kpts_3d"))
    _choice("pose_update", pose_update, POSE_UPDATES)
    _choice("scale_mode", scale_mode, SCALE_MODES)
    scale = float(scale)
    if not scale > 0:
        raise ValueError(f"expected scale > 0, got {scale}")
    dx, dy = (float(v) for v in shift_px)
    K, R, t, kpts_3d = s["K"], s["R"], s["t"], s["kpts_3d"]
    if pose_update == "pnp" and len(kpts_3d) < 4:
        raise ValueError(f"pose_update='pnp' needs >= 4 keypoints, got {len(kpts_3d)}")
    theta = np.deg2rad(float(rotate_deg))

    c_m = _object_centre(s)
    X_c = R @ c_m + t  # (3,) camera-frame object centre, mm
    if X_c[2] <= 0:
        raise ValueError(f"expected the object centre in front of the camera, got depth {X_c[2]} mm")
    c_px = project_points(c_m[None], K, R, t)[0]
    c2 = c_px + (dx, dy)
    # Zoom about the new centre: S maps pixels, S = [[s, 0, (1 - s) c_x], [0, s, (1 - s) c_y]].
    S = np.array([[scale, 0, (1 - scale) * c2[0]], [0, scale, (1 - scale) * c2[1]], [0, 0, 1.0]])

    # Camera rotation: in-plane turn about the object's viewing ray, then the ray of c_px -> c2.
    R_rot = _axis_angle(X_c / np.linalg.norm(X_c), theta)
    K_inv = np.linalg.inv(K)
    r1 = K_inv @ np.r_[c_px, 1.0]
    r2 = K_inv @ np.r_[c2, 1.0]
    r1, r2 = r1 / np.linalg.norm(r1), r2 / np.linalg.norm(r2)
    cross = np.cross(r1, r2)
    sin_a = np.linalg.norm(cross)
    R_shift = np.eye(3) if sin_a < 1e-12 else _axis_angle(cross / sin_a, np.arctan2(sin_a, r1 @ r2))
    R_c = R_shift @ R_rot
    R_new = R_c @ R  # R' = R_c R
    t_new = R_c @ t  # t' = R_c t
    K_new = K.copy()

    if pose_update == "exact":
        H = S @ K @ R_c @ K_inv  # source pixel -> target pixel
        if scale_mode == "intrinsics":
            K_new = S @ K  # K' = S K, pose unchanged: exact
        else:
            t_new = (R_new @ c_m + t_new) / scale - R_new @ c_m  # depth / s along the ray
        kpts_2d = project_points(kpts_3d, K_new, R_new, t_new)
    else:
        cos, sin = np.cos(theta), np.sin(theta)
        rot = np.array([[cos, -sin, 0], [sin, cos, 0], [0, 0, 1.0]])
        to_c = np.array([[1, 0, -c_px[0]], [0, 1, -c_px[1]], [0, 0, 1.0]])
        from_c = np.array([[1, 0, c2[0]], [0, 1, c2[1]], [0, 0, 1.0]])
        H = from_c @ np.diag([scale, scale, 1.0]) @ rot @ to_c  # 2D similarity
        kpts_2d = _apply_homography(H, project_points(kpts_3d, K, R, t))
        R_new, t_new = solve_pnp(kpts_3d, kpts_2d, K)  # EPnP + iterative refinement

    h, w = s["mask"].shape
    s["image"] = cv2.warpPerspective(s["image"], H, (w, h), flags=cv2.INTER_LINEAR,
                                     borderMode=cv2.BORDER_CONSTANT, borderValue=0)
    s["mask"] = _warp_mask(s["mask"], H)
    s["K"], s["R"], s["t"], s["kpts_2d"] = K_new, R_new, t_new, kpts_2d
    return s


def _warp_mask(mask: np.ndarray, H: np.ndarray) -> np.ndarray:
    h, w = mask.shape
    out = cv2.warpPerspective(mask.astype(np.uint8), H, (w, h), flags=cv2.INTER_NEAREST,
                              borderMode=cv2.BORDER_CONSTANT, borderValue=0)
    return out.astype(bool)


# -- random erasing and photometric operations -----------------------------------------------------
def random_erase(
    image: np.ndarray,
    mask: np.ndarray,
    rng: np.random.Generator,
    fraction: tuple[float, float] = (0.3, 0.9),
    aspect: tuple[float, float] = (0.3, 3.3),
    fill: str = "random",
) -> tuple[np.ndarray, np.ndarray, tuple[int, int, int, int] | None]:
    """Erase a random rectangle inside the bounding box of the visible object (Zhong et al.).

    Args:
        image: (H, W, 3) uint8.
        mask: (H, W) bool visible mask.
        rng: random generator.
        fraction: (lo, hi) range of the rectangle's area as a fraction of the mask's bbox area.
        aspect: (lo, hi) range of the rectangle's height / width, sampled log-uniformly.
        fill: ``"noise"`` (uniform per-pixel noise), ``"colour"`` (one random colour) or
            ``"random"`` (either, with probability 1/2).

    Returns:
        (image, mask, box): new arrays, erased pixels removed from the mask, and the rectangle as
        (x0, y0, x1, y1) with exclusive ends, or None when the mask is empty (nothing erased).
    """
    lo, hi = _check_range("erase_fraction", fraction, 0.0, 1.0)
    a_lo, a_hi = _check_range("erase_aspect", aspect, 1e-6)
    _choice("erase_fill", fill, ERASE_FILLS)
    image, mask = np.array(image), np.array(mask, dtype=bool)
    ys, xs = np.nonzero(mask)
    if len(xs) == 0:
        return image, mask, None
    bx0, by0, bx1, by1 = xs.min(), ys.min(), xs.max() + 1, ys.max() + 1
    bw, bh = bx1 - bx0, by1 - by0
    frac = rng.uniform(lo, hi)
    area = frac * bw * bh
    # Aspect r = h / w with h * w = area fits inside the bbox iff r in [frac bh / bw, bh / (frac bw)].
    f_lo, f_hi = frac * bh / bw, bh / (max(frac, 1e-12) * bw)
    r_lo, r_hi = max(a_lo, f_lo), min(a_hi, f_hi)
    if r_lo > r_hi:  # no overlap: take the feasible aspect nearest to the requested range
        r_lo = r_hi = f_hi if f_hi < a_lo else f_lo
    r = np.exp(rng.uniform(np.log(r_lo), np.log(r_hi)))
    h_e = int(np.clip(round(np.sqrt(area * r)), 1, bh))
    w_e = int(np.clip(round(area / h_e), 1, bw))
    x0 = int(rng.integers(bx0, bx1 - w_e + 1))
    y0 = int(rng.integers(by0, by1 - h_e + 1))
    if fill == "random":
        fill = "noise" if rng.random() < 0.5 else "colour"
    if fill == "noise":
        patch = rng.integers(0, 256, size=(h_e, w_e, 3), dtype=np.uint8)
    else:
        patch = rng.integers(0, 256, size=3, dtype=np.uint8)
    image[y0:y0 + h_e, x0:x0 + w_e] = patch
    mask[y0:y0 + h_e, x0:x0 + w_e] = False
    return image, mask, (x0, y0, x0 + w_e, y0 + h_e)


def gaussian_blur(image: np.ndarray, sigma: float) -> np.ndarray:
    """Blur an (H, W, 3) uint8 image with a Gaussian of ``sigma`` pixels (0 returns a copy)."""
    if sigma < 0:
        raise ValueError(f"expected sigma >= 0, got {sigma}")
    if sigma == 0:
        return np.array(image)
    return cv2.GaussianBlur(image, (0, 0), sigmaX=float(sigma), sigmaY=float(sigma))


def color_jitter(
    image: np.ndarray,
    rng: np.random.Generator,
    brightness: float = 0.1,
    contrast: float = 0.1,
    saturation: float = 0.05,
    hue: float = 0.05,
) -> np.ndarray:
    """Random brightness, contrast, saturation and hue changes (in that order) of an RGB image.

    Factors are uniform in ``[max(0, 1 - x), 1 + x]`` for brightness, contrast and saturation; the
    hue shifts by a uniform fraction of the colour circle in ``[-hue, hue]`` (hue <= 0.5).

    Args:
        image: (H, W, 3) uint8 RGB.
        rng: random generator.

    Returns:
        (H, W, 3) uint8.
    """
    for name, v in (("brightness", brightness), ("contrast", contrast), ("saturation", saturation)):
        if v < 0:
            raise ValueError(f"expected {name} >= 0, got {v}")
    if not 0 <= hue <= 0.5:
        raise ValueError(f"expected hue in [0, 0.5], got {hue}")
    img = image.astype(np.float32) / 255.0
    gray_w = np.array([0.299, 0.587, 0.114], dtype=np.float32)
    fb = rng.uniform(max(0.0, 1 - brightness), 1 + brightness)
    fc = rng.uniform(max(0.0, 1 - contrast), 1 + contrast)
    fs = rng.uniform(max(0.0, 1 - saturation), 1 + saturation)
    fh = rng.uniform(-hue, hue)
    img = np.clip(img * fb, 0, 1)
    mean = float((img @ gray_w).mean())
    img = np.clip((img - mean) * fc + mean, 0, 1)
    gray = (img @ gray_w)[..., None]
    img = np.clip((img - gray) * fs + gray, 0, 1)
    if fh != 0:
        hsv = cv2.cvtColor(img, cv2.COLOR_RGB2HSV)  # float32: H in [0, 360)
        hsv[..., 0] = np.mod(hsv[..., 0] + 360.0 * fh, 360.0)
        img = np.clip(cv2.cvtColor(hsv, cv2.COLOR_HSV2RGB), 0, 1)
    return np.round(img * 255.0).astype(np.uint8)


# -- the training-time pipeline --------------------------------------------------------------------
def augment(
    sample: Mapping,
    rng: np.random.Generator,
    cfg: AugmentConfig | None = None,
    *,
    geometric_prob: float = 1.0,
    scale_mode: str = "depth",
    min_visible: float = 0.5,
    max_tries: int = 10,
    erase_aspect: tuple[float, float] = (0.3, 3.3),
    erase_fill: str = "random",
    jitter_prob: float = 1.0,
) -> dict:
    """Augment one training sample: geometric warp, random erasing, Gaussian blur, colour jitter.

    Args:
        sample: dict with ``image`` (H, W, 3) uint8, ``mask`` (H, W) bool, ``K`` (3, 3), ``R``
            (3, 3), ``t`` (3,) mm and ``kpts_3d`` (n, 3) mm, as from ``BopDataset`` plus keypoints.
        rng: the only source of randomness.
        cfg: the ranges and probabilities (:class:`sspe.config.AugmentConfig`, the run's
            ``config.augment``; default its defaults): the zoom ``scale_range``, the shift
            ``translate_frac`` x the image size, the in-plane rotation ``rotate_deg``, the
            ``pose_update`` (:func:`warp_sample`), random erasing (``erase_prob``,
            ``erase_fraction``, :func:`random_erase`), blur (``blur_prob``, ``blur_sigma`` px) and
            colour jitter (``brightness``, ``contrast``, ``saturation``, ``hue``, :func:`color_jitter`).
        geometric_prob: probability of the geometric warp (1: every sample).
        scale_mode: see :func:`warp_sample`.
        min_visible: a draw is kept if the warped mask keeps at least this fraction of the expected
            pixel count (input count x scale^2); otherwise it is redrawn, up to ``max_tries`` times,
            after which the geometric warp is skipped.
        erase_aspect, erase_fill: the erased rectangle's aspect range and fill (:func:`random_erase`).
        jitter_prob: probability of the colour jitter.

    Returns:
        New dict with ``image``, ``mask``, ``K``, ``R``, ``t`` and ``kpts_2d`` (n, 2) consistent.
    """
    cfg = AugmentConfig() if cfg is None else cfg
    if not isinstance(cfg, AugmentConfig):  # its fields were validated when it was made
        raise ValueError(f"expected cfg a sspe.config.AugmentConfig (config.augment), got {type(cfg).__name__}")
    s = check_sample(sample, ("image", "mask", "K", "R", "t", "kpts_3d"))
    p_geo, p_jit = _check_prob("geometric_prob", geometric_prob), _check_prob("jitter_prob", jitter_prob)
    s_lo, s_hi = (float(v) for v in cfg.scale_range)
    r_lo, r_hi = (float(v) for v in cfg.rotate_deg)
    sig_lo, sig_hi = (float(v) for v in cfg.blur_sigma)
    tr = float(cfg.translate_frac)
    _check_range("erase_aspect", erase_aspect, 1e-6)
    _choice("scale_mode", scale_mode, SCALE_MODES)
    _choice("erase_fill", erase_fill, ERASE_FILLS)
    if not 0.0 <= min_visible <= 1.0:
        raise ValueError(f"expected min_visible in [0, 1], got {min_visible}")
    if int(max_tries) < 1:
        raise ValueError(f"expected max_tries >= 1, got {max_tries}")
    h, w = s["mask"].shape

    out = None
    if rng.random() < p_geo:
        n_visible = int(s["mask"].sum())
        for _ in range(int(max_tries)):
            zoom = rng.uniform(s_lo, s_hi)
            shift = (rng.uniform(-tr, tr) * w, rng.uniform(-tr, tr) * h)
            cand = warp_sample(s, rotate_deg=rng.uniform(r_lo, r_hi), shift_px=shift, scale=zoom,
                               pose_update=cfg.pose_update, scale_mode=scale_mode)
            if n_visible == 0 or cand["mask"].sum() >= min_visible * n_visible * zoom**2:
                out = cand
                break
    if out is None:
        out = s
        out["image"], out["mask"] = s["image"].copy(), s["mask"].copy()
        out["kpts_2d"] = project_points(s["kpts_3d"], s["K"], s["R"], s["t"])

    if rng.random() < cfg.erase_prob:
        out["image"], out["mask"], _ = random_erase(out["image"], out["mask"], rng, cfg.erase_fraction,
                                                    erase_aspect, erase_fill)
    if rng.random() < cfg.blur_prob:
        out["image"] = gaussian_blur(out["image"], rng.uniform(sig_lo, sig_hi))
    if rng.random() < p_jit:
        out["image"] = color_jitter(out["image"], rng, cfg.brightness, cfg.contrast, cfg.saturation, cfg.hue)
    return out

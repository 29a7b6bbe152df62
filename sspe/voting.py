"""RANSAC voting and PnP: the two-stage PVNet baseline.

The correspondence estimator (PVNet, Peng et al. 2019) predicts, for every pixel of the object
mask, a unit vector towards each of the n 2D keypoints. The two-stage baseline of the paper's
Table 1 ("PVNet" columns) turns these vectors into keypoints by RANSAC voting and the keypoints
into a pose by PnP. The end-to-end models (SSPE, SSPE-ours; paper Sec. 2) replace both steps with
the pose head; the paper's motivation (Sec. 1) is that RANSAC is costly with many correspondences.

Voting, per keypoint, vectorised over keypoints, hypotheses and pixels:

1. a hypothesis is the intersection of the lines of two distinct random mask pixels;
2. a pixel p with unit vector d is an inlier of hypothesis h if cos(d, h - p) > ``inlier_cos``
   (0.99 in PVNet);
3. ``n_hypotheses`` hypotheses a round (128 in PVNet); the best one (most inliers) is kept;
4. stop when ``1 - (1 - w^2)^(hypotheses drawn) >= confidence`` for every keypoint, w the inlier
   ratio of its best hypothesis (the standard RANSAC rule for a two-point sample), or after
   ``max_rounds`` rounds (20, as in PVNet's code);
5. refine by least squares over the inliers of the best hypothesis: the point minimising the sum
   of squared perpendicular distances to the inlier lines.

Pixel convention: pixel (u, v) -- column u, row v -- has its centre at the integer coordinates
x = u, y = v; x points right and y down. This is the convention of
``sspe.data.targets.vector_field_targets`` and of projecting with the camera matrix K.
"""

import math

import numpy as np
import torch

from sspe.geometry import PnPFailure, solve_pnp

__all__ = [
    "PARALLEL_EPS", "ZERO_VECTOR_EPS", "line_intersections", "count_inliers", "least_squares_intersection",
    "inlier_mask", "ransac_voting", "voting_pnp",
]

# Two unit vectors whose cross product is below this are treated as parallel (no hypothesis).
PARALLEL_EPS = 1e-6
# Vectors shorter than this carry no direction and are ignored.
ZERO_VECTOR_EPS = 1e-8
# Elements of one (n, hypotheses, pixels) chunk while counting inliers: bounds memory; on a CPU
# chunks that stay in cache are fastest (measured: 2^18 about twice as fast as 2^22 at 15k pixels).
_CHUNK_ELEMENTS = {"cpu": 1 << 18}
_CHUNK_ELEMENTS_DEFAULT = 1 << 24


def _cross(a, b):
    """2D cross product a_x b_y - a_y b_x of (..., 2) tensors -> (...)."""
    return a[..., 0] * b[..., 1] - a[..., 1] * b[..., 0]


def line_intersections(p1, d1, p2, d2):
    """Intersections of the lines p1 + s d1 and p2 + r d2.

    Args:
        p1, p2: (..., 2) points on the lines in pixels (x, y).
        d1, d2: (..., 2) line directions (any non-zero length).

    Returns:
        points: (..., 2) intersections in pixels; NaN where the lines are parallel.
        ok: (...) bool, False where ``|cross(d1, d2)| / (|d1| |d2|) < PARALLEL_EPS``.
    """
    det = _cross(d1, d2)
    ok = det.abs() > PARALLEL_EPS * d1.norm(dim=-1) * d2.norm(dim=-1)
    # p1 + s d1 = p2 + r d2  =>  s = cross(p2 - p1, d2) / cross(d1, d2)
    s = _cross(p2 - p1, d2) / torch.where(ok, det, torch.ones_like(det))
    points = p1 + s.unsqueeze(-1) * d1
    return torch.where(ok.unsqueeze(-1), points, torch.full_like(points, math.nan)), ok


def _points_at(ex, ey, dx, dy, inlier_cos):
    """Inlier test: cos((dx, dy), (ex, ey)) > inlier_cos, with (ex, ey) = hypothesis - pixel."""
    dot = ex * dx + ey * dy
    # cos > c  <=>  dot > 0 and dot^2 > c^2 |e|^2 (no square root needed, c > 0); e = 0 fails
    return (dot > 0) & (dot * dot > inlier_cos * inlier_cos * (ex * ex + ey * ey))


def count_inliers(hypotheses, pixels, directions, inlier_cos=0.99, valid=None):
    """Number of pixels whose vector points at each hypothesis.

    Args:
        hypotheses: (n, H, 2) candidate keypoints in pixels (x, y), H per keypoint.
        pixels: (m, 2) pixel coordinates (x, y).
        directions: (n, m, 2) unit vectors of the pixels towards each of the n keypoints.
        inlier_cos: a pixel p is an inlier of h if cos(directions, h - p) > inlier_cos (> 0).
        valid: optional (n, m) bool, pixels that may vote for each keypoint.

    Returns:
        (n, H) int64 inlier counts. A pixel that coincides with h is not an inlier.
    """
    n, n_hyp, _ = hypotheses.shape
    m = pixels.shape[0]
    counts = torch.zeros(n, n_hyp, dtype=torch.int64, device=hypotheses.device)
    budget = _CHUNK_ELEMENTS.get(hypotheses.device.type, _CHUNK_ELEMENTS_DEFAULT)
    chunk = max(1, budget // max(1, n * n_hyp))
    hx, hy = hypotheses[..., 0:1], hypotheses[..., 1:2]  # (n, H, 1)
    for start in range(0, m, chunk):
        stop = min(m, start + chunk)
        ex = hx - pixels[None, None, start:stop, 0]  # (n, H, c): h - p
        ey = hy - pixels[None, None, start:stop, 1]
        inlier = _points_at(ex, ey, directions[:, None, start:stop, 0],
                            directions[:, None, start:stop, 1], inlier_cos)
        if valid is not None:
            inlier &= valid[:, None, start:stop]
        counts += inlier.sum(-1)
    return counts


def least_squares_intersection(pixels, directions, inliers):
    """Point closest to a set of lines in the least-squares sense, per keypoint.

    Minimises sum_i (n_i . (x - p_i))^2 over the inlier lines through pixels p_i with unit
    direction d_i and normal n_i = (-d_y, d_x): the 2x2 normal equations
    (sum n_i n_i^T) x = sum n_i n_i^T p_i, solved in float64 about the inliers' mean.

    Args:
        pixels: (m, 2) pixel coordinates (x, y).
        directions: (n, m, 2) unit line directions.
        inliers: (n, m) bool, lines used for each of the n points.

    Returns:
        points: (n, 2) float64 least-squares points in pixels; NaN where ill-posed.
        ok: (n,) bool, False where fewer than two non-parallel inlier lines exist.
    """
    p = pixels.to(torch.float64)
    w = inliers.to(torch.float64)  # (n, m)
    normals = torch.stack([-directions[..., 1], directions[..., 0]], -1).to(torch.float64)
    total = w.sum(1).clamp_min(1.0)  # (n,)
    origin = (w @ p) / total[:, None]  # (n, 2)
    q = p[None] - origin[:, None]  # (n, m, 2) pixels about the origin
    wn = normals * w[..., None]  # (n, m, 2)
    A = torch.einsum("nmi,nmj->nij", wn, normals)  # (n, 2, 2): sum n n^T
    b = torch.einsum("nmi,nm->ni", wn, (normals * q).sum(-1))  # (n, 2): sum n (n . p)
    det = A[:, 0, 0] * A[:, 1, 1] - A[:, 0, 1] * A[:, 1, 0]
    trace = A[:, 0, 0] + A[:, 1, 1]
    ok = det > PARALLEL_EPS * trace * trace
    safe = torch.where(ok, det, torch.ones_like(det))
    x = (A[:, 1, 1] * b[:, 0] - A[:, 0, 1] * b[:, 1]) / safe
    y = (A[:, 0, 0] * b[:, 1] - A[:, 1, 0] * b[:, 0]) / safe
    points = torch.stack([x, y], -1) + origin
    return torch.where(ok[:, None], points, torch.full_like(points, math.nan)), ok


def _check_voting_inputs(mask, vectors):
    if not isinstance(mask, torch.Tensor) or not isinstance(vectors, torch.Tensor):
        raise ValueError(f"expected torch tensors for mask and vectors, got {type(mask).__name__} "
                         f"and {type(vectors).__name__}")
    if mask.dim() != 3 or mask.dtype != torch.bool:
        raise ValueError(f"expected mask of shape (B, H, W) and dtype bool, got "
                         f"{tuple(mask.shape)} {mask.dtype}")
    B, H, W = mask.shape
    if vectors.dim() != 5 or vectors.shape[2] != 2 or vectors.shape[0] != B \
            or tuple(vectors.shape[3:]) != (H, W):
        raise ValueError(f"expected vectors of shape (B, n, 2, H, W) = ({B}, n, 2, {H}, {W}) for "
                         f"mask {tuple(mask.shape)}, got {tuple(vectors.shape)}")
    if not vectors.is_floating_point():
        raise ValueError(f"expected floating-point vectors, got {vectors.dtype}")
    if vectors.device != mask.device:
        raise ValueError(f"expected mask and vectors on one device, got {mask.device} and "
                         f"{vectors.device}")


def _vote_image(mask, vectors, n_hypotheses, inlier_cos, max_rounds, confidence, max_pixels,
                generator, refine):
    """RANSAC voting on one image: mask (H, W), vectors (n, 2, H, W) -> (n, 2), (n,) counts."""
    device = vectors.device
    dtype = torch.float64 if vectors.dtype == torch.float64 else torch.float32
    gen_device = generator.device if generator is not None else device
    n = vectors.shape[0]
    nan_kpts = torch.full((n, 2), math.nan, dtype=dtype, device=device)
    zero_counts = torch.zeros(n, dtype=torch.int64, device=device)
    ys, xs = torch.nonzero(mask, as_tuple=True)
    m = xs.numel()
    if m < 2:
        return nan_kpts, zero_counts
    if max_pixels is not None and m > max_pixels:
        keep = torch.randperm(m, generator=generator, device=gen_device)[:max_pixels]
        keep = keep.to(device).sort().values
        ys, xs, m = ys[keep], xs[keep], max_pixels
    pixels = torch.stack([xs, ys], -1).to(dtype)  # (m, 2) as (x, y)
    d = vectors[:, :, ys, xs].transpose(1, 2).to(dtype)  # (n, m, 2)
    norm = d.norm(dim=-1)  # (n, m)
    valid = norm > ZERO_VECTOR_EPS
    d = torch.where(valid[..., None], d / norm.clamp_min(ZERO_VECTOR_EPS)[..., None],
                    torch.zeros_like(d))
    n_valid = valid.sum(1)  # (n,)
    votable = n_valid >= 2  # keypoints with at least one pixel pair
    if not bool(votable.any()):
        return nan_kpts, zero_counts

    # Valid pixels of each keypoint first, in raster order: sample positions within them.
    order = torch.argsort((~valid).to(torch.int8), dim=1, stable=True)  # (n, m)
    cnt = n_valid.clamp_min(2).to(torch.float64)[:, None]  # (n, 1)
    best_counts = torch.full((n,), -1, dtype=torch.int64, device=device)
    best_hyp = torch.full((n, 2), math.nan, dtype=dtype, device=device)
    rows = torch.arange(n, device=device)
    for rnd in range(1, max_rounds + 1):
        u = torch.rand(2, n, n_hypotheses, generator=generator, device=gen_device,
                       dtype=torch.float64).to(device)
        i1 = torch.minimum(torch.floor(u[0] * cnt), cnt - 1)  # (n, H), uniform in [0, cnt)
        i2 = (i1 + 1 + torch.minimum(torch.floor(u[1] * (cnt - 1)), cnt - 2)) % cnt  # != i1
        j1 = order.gather(1, i1.long())  # (n, H) pixel indices
        j2 = order.gather(1, i2.long())
        hyp, ok = line_intersections(pixels[j1], d[rows[:, None], j1],
                                     pixels[j2], d[rows[:, None], j2])  # (n, H, 2), (n, H)
        counts = count_inliers(torch.where(ok[..., None], hyp, torch.zeros_like(hyp)),
                               pixels, d, inlier_cos, valid)
        counts = torch.where(ok & votable[:, None], counts, torch.full_like(counts, -1))
        round_best, idx = counts.max(1)  # (n,)
        better = round_best > best_counts
        best_counts = torch.where(better, round_best, best_counts)
        best_hyp = torch.where(better[:, None], hyp[rows, idx], best_hyp)
        # Standard RANSAC stopping rule for two-point samples: P(no all-inlier pair) <= 1 - conf.
        ratio = best_counts.clamp_min(0).to(torch.float64) / n_valid.clamp_min(1)
        p_miss = (1.0 - ratio * ratio).clamp(0.0, 1.0) ** (rnd * n_hypotheses)
        if bool(((1.0 - p_miss) >= confidence)[votable].all()):
            break

    found = best_counts > 0  # a hypothesis that some pixel votes for
    best_counts = best_counts.clamp_min(0)
    kpts = torch.where(found[:, None], best_hyp, nan_kpts)
    if refine and bool(found.any()):
        inliers = inlier_mask(kpts.nan_to_num(0.0), pixels, d, inlier_cos, valid)
        refined, ok = least_squares_intersection(pixels, d, inliers & found[:, None])
        kpts = torch.where(ok[:, None], refined.to(dtype), kpts)
    return kpts, best_counts


def inlier_mask(points, pixels, directions, inlier_cos, valid):
    """(n, m) bool: pixel i votes for point k, the test of :func:`count_inliers` (points (n, 2),
    pixels (m, 2), directions (n, m, 2) unit, valid (n, m) bool)."""
    e = points[:, None, :] - pixels[None]  # (n, m, 2)
    return _points_at(e[..., 0], e[..., 1], directions[..., 0], directions[..., 1],
                      inlier_cos) & valid


def ransac_voting(mask, vectors, n_hypotheses=128, inlier_cos=0.99, max_rounds=20,
                  confidence=0.99, max_pixels=None, generator=None, refine=True,
                  return_inliers=False):
    """2D keypoints from a per-pixel unit-vector field by RANSAC voting (PVNet).

    Images are processed one after another, all keypoints of an image at once; the device
    follows the inputs. With one ``generator``, a batched call equals consecutive per-image
    calls that share that generator. A CPU generator may drive inputs on another device (the
    random numbers are drawn on the generator's device), which makes results device-independent
    up to floating-point rounding.

    Args:
        mask: (B, H, W) bool object mask.
        vectors: (B, n, 2, H, W) float vectors (dx, dy) from each pixel towards each keypoint,
            x right and y down; pixel (u, v) has its centre at (x, y) = (u, v). Vectors are
            normalised here; zero vectors (norm < 1e-8) do not vote. Values outside the mask are
            ignored.
        n_hypotheses: hypotheses per keypoint and round (PVNet: 128).
        inlier_cos: a pixel is an inlier if cos(vector, hypothesis - pixel) > inlier_cos,
            in (0, 1) (PVNet: 0.99).
        max_rounds: at most this many rounds (PVNet's code: 20).
        confidence: stop once every keypoint satisfies 1 - (1 - w^2)^(hypotheses drawn) >=
            confidence, w the inlier ratio of its best hypothesis; in (0, 1).
        max_pixels: if set (>= 2), vote with a uniform random subset of this many mask pixels.
        generator: optional ``torch.Generator`` for reproducible sampling.
        refine: refine the best hypothesis by least squares over its inliers.
        return_inliers: also return the inlier counts of the best hypotheses.

    Returns:
        keypoints: (B, n, 2) float (x, y) in pixels, float64 for float64 vectors, else
        float32. NaN where a keypoint cannot be voted: a mask of fewer than 2 pixels, fewer
        than 2 non-zero vectors, or only parallel pixel pairs (e.g. all lines coincide); the
        caller counts these as failures. Keypoints many mask radii away from the mask are
        located less precisely, since their lines are nearly parallel.
        inliers: (B, n) int64 inlier counts, only with ``return_inliers=True`` (0 where NaN).

    >>> mask = torch.zeros(1, 8, 8, dtype=torch.bool); mask[0, 2:6, 2:6] = True
    >>> ys, xs = torch.meshgrid(torch.arange(8.), torch.arange(8.), indexing="ij")
    >>> v = torch.stack([5.0 - xs, 1.0 - ys])[None, None]  # towards (x, y) = (5, 1)
    >>> ransac_voting(mask, v, generator=torch.Generator().manual_seed(0)).round()
    tensor([[[5., 1.]]])
    """
    _check_voting_inputs(mask, vectors)
    if int(n_hypotheses) != n_hypotheses or n_hypotheses < 1:
        raise ValueError(f"expected n_hypotheses a positive integer, got {n_hypotheses!r}")
    if int(max_rounds) != max_rounds or max_rounds < 1:
        raise ValueError(f"expected max_rounds a positive integer, got {max_rounds!r}")
    if not 0.0 < inlier_cos < 1.0:
        raise ValueError(f"expected inlier_cos in (0, 1), got {inlier_cos!r}")
    if not 0.0 < confidence < 1.0:
        raise ValueError(f"expected confidence in (0, 1), got {confidence!r}")
    if max_pixels is not None and (int(max_pixels) != max_pixels or max_pixels < 2):
        raise ValueError(f"expected max_pixels None or an integer >= 2, got {max_pixels!r}")
    if generator is not None and not isinstance(generator, torch.Generator):
        raise ValueError(f"expected generator a torch.Generator, got {type(generator).__name__}")
    results = [_vote_image(mask[b], vectors[b], int(n_hypotheses), float(inlier_cos),
                           int(max_rounds), float(confidence),
                           None if max_pixels is None else int(max_pixels), generator, refine)
               for b in range(mask.shape[0])]
    dtype = torch.float64 if vectors.dtype == torch.float64 else torch.float32
    n = vectors.shape[1]
    if not results:
        kpts = torch.zeros(0, n, 2, dtype=dtype, device=vectors.device)
        counts = torch.zeros(0, n, dtype=torch.int64, device=vectors.device)
    else:
        kpts = torch.stack([r[0] for r in results])  # (B, n, 2)
        counts = torch.stack([r[1] for r in results])  # (B, n)
    return (kpts, counts) if return_inliers else kpts


def voting_pnp(mask, vectors, kpts_3d, K, pnp_method="epnp+iterative", return_keypoints=False,
               **voting_kwargs):
    """Two-stage PVNet pose: RANSAC voting, then PnP, for a batch of images.

    Args:
        mask: (B, H, W) bool predicted object masks (torch).
        vectors: (B, n, 2, H, W) predicted vectors (torch), as in :func:`ransac_voting`.
        kpts_3d: (n, 3) or (B, n, 3) model keypoints (numpy or torch), e.g. in mm.
        K: (3, 3) or (B, 3, 3) camera matrices (numpy or torch).
        pnp_method: see :func:`solve_pnp`.
        return_keypoints: also return the voted 2D keypoints.
        **voting_kwargs: passed to :func:`ransac_voting` (``generator``, ``max_pixels``, ...).

    Returns:
        R: (B, 3, 3) float64 numpy rotations model -> camera, NaN where not valid.
        t: (B, 3) float64 numpy translations in the unit of ``kpts_3d``, NaN where not valid.
        valid: (B,) bool numpy. PnP uses the keypoints that were voted (finite); an image is
        not valid when fewer than 4 are (e.g. an empty mask) or PnP fails.
        kpts_2d: (B, n, 2) float64 numpy voted keypoints, only with ``return_keypoints``.
    """
    _check_voting_inputs(mask, vectors)
    B, n = vectors.shape[:2]
    kpts_3d = _batched_numpy(kpts_3d, (n, 3), B, "kpts_3d")
    K = _batched_numpy(K, (3, 3), B, "K")
    kpts_2d = ransac_voting(mask, vectors, **voting_kwargs).detach().cpu().numpy()
    kpts_2d = kpts_2d.astype(np.float64)
    R = np.full((B, 3, 3), np.nan)
    t = np.full((B, 3), np.nan)
    valid = np.zeros(B, dtype=bool)
    for b in range(B):
        use = np.isfinite(kpts_2d[b]).all(1)
        if use.sum() < 4:
            continue
        try:
            R[b], t[b] = solve_pnp(kpts_3d[b][use], kpts_2d[b][use], K[b], pnp_method)
        except PnPFailure:
            continue
        valid[b] = True
    return (R, t, valid, kpts_2d) if return_keypoints else (R, t, valid)


def _batched_numpy(value, shape, B, name):
    """numpy/torch (*shape) or (B, *shape) -> float64 numpy (B, *shape)."""
    if isinstance(value, torch.Tensor):
        value = value.detach().cpu().numpy()
    value = np.asarray(value, dtype=np.float64)
    if value.shape == shape:
        return np.broadcast_to(value, (B,) + shape)
    if value.shape != (B,) + shape:
        raise ValueError(f"expected {name} of shape {shape} or {(B,) + shape}, got {value.shape}")
    return value

"""A differentiable voting layer: each keypoint's 2D position from its m direction vectors.

PVNet's RANSAC voting (:mod:`sspe.voting`) finds the point where most of a keypoint's vector lines
meet; it is not differentiable. This layer computes a robust estimate of that point inside the pose
head, so that the head can anchor its translation on where the vectors point, not on where the
visible pixels are (occlusion moves the pixels' centroid and shrinks their spread; the keypoints of
a rigid object stay where they are). It is a component beyond the paper, named ``anchor="keypoints"``
in :mod:`sspe.nn.pose_head`.

Vector k of keypoint i is the line through its pixel p_k with direction d_k, normal
n_k = (-d_y, d_x) / |d|. The keypoint X_i minimises the weighted squared distances to the lines:

    X_i = argmin_X  sum_k w_k (n_k . (X - p_k))^2 + lambda |X - X_prior|^2
        = (sum_k w_k n_k n_k^T + lambda I)^-1 (sum_k w_k n_k n_k^T p_k + lambda X_prior)

1. Start: the coordinate-wise median of the intersections of every pair of lines (robust to a
   minority of outlier vectors, as RANSAC's hypotheses are intersections of two lines).
2. Iteratively reweighted least squares with Cauchy weights w_k = 1 / (1 + (r_k / sigma)^2), r_k the
   distance of X to line k, for ``iterations`` rounds: each round the closed-form 2x2 solve above.

Everything is differentiable (the median passes its gradient to the element it picks). A zero vector
(padding, or a pixel without a prediction) has no line and weight 0; the ridge lambda keeps the
system invertible (all lines parallel, or no vector) by pulling X towards ``X_prior``.

The translation the keypoints imply (:func:`translation_from_keypoints`, the head's
``translation="keypoints"``): given a rotation R and the voted keypoints x_i (normalised camera
coordinates) of the 3D keypoints P_i, the t that best reprojects them. With q_i = R P_i the
projection is x_i = (q_i,xy + t_xy) / (q_i,z + t_z), linear in t once multiplied out:

    [1, 0, -x_i; 0, 1, -y_i] t = x_i q_i,z - q_i,xy          (two rows per keypoint)

solved by weighted least squares (3x3), then reweighted ``iterations`` times by 1 / (q_i,z + t_z)^2
(so that the algebraic residual becomes the reprojection error) times Cauchy weights on that error
(scale ``sigma`` times the keypoints' RMS spread), so that a keypoint voted far off counts little.
"""

from __future__ import annotations

import torch

__all__ = ["line_normals", "pairwise_intersections", "weighted_line_point", "vote_keypoints",
           "translation_from_keypoints"]

_EPS = 1e-12


def line_normals(u: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
    """Unit normals of the vectors' lines and the lines' weights (0 for a zero vector).

    Args:
        u: (..., 4) direction vectors [x, y, dx, dy].

    Returns:
        (normals (..., 2), has_line (...)): n = (-dy, dx) / |d|, and 1.0 where |d| > 0 else 0.0.
    """
    d = u[..., 2:4]
    norm = torch.linalg.vector_norm(d, dim=-1)
    has_line = (norm > 1e-8).to(u.dtype)
    normals = torch.stack([-d[..., 1], d[..., 0]], dim=-1) / norm.clamp_min(1e-8)[..., None]
    return normals * has_line[..., None], has_line


def pairwise_intersections(u: torch.Tensor, limit: float) -> torch.Tensor:
    """The intersection of every pair (k, l), k < l, of one keypoint's lines, clamped to +-limit.

    Args:
        u: (B, n, m, 4) direction vectors (m >= 2).
        limit: coordinates are clamped to [-limit, limit] (near-parallel pairs meet far away).

    Returns:
        (B, n, m (m - 1) / 2, 2) intersection points, in the input's units.
    """
    m = u.shape[2]
    k, l = torch.triu_indices(m, m, offset=1, device=u.device)
    p, d = u[..., :2], u[..., 2:4]
    p_k, d_k, p_l, d_l = p[:, :, k], d[:, :, k], p[:, :, l], d[:, :, l]  # (B, n, P, 2)

    def cross(a, b):
        return a[..., 0] * b[..., 1] - a[..., 1] * b[..., 0]

    den = cross(d_k, d_l)  # (B, n, P)
    safe = torch.where(den.abs() < 1e-9, torch.full_like(den, 1e-9), den.abs()) * torch.where(den < 0, -1.0, 1.0)
    a = cross(p_l - p_k, d_l) / safe  # p_k + a d_k = p_l + b d_l
    return (p_k + a[..., None] * d_k).clamp(-limit, limit)


def weighted_line_point(u: torch.Tensor, weights: torch.Tensor, prior: torch.Tensor, ridge: float) -> torch.Tensor:
    """The point nearest to the weighted lines (closed-form 2x2 solve, the module's equation).

    Args:
        u: (B, n, m, 4) direction vectors. weights: (B, n, m) >= 0.
        prior: (B, n, 2) X_prior. ridge: lambda > 0, relative to the sum of the weights (+1).

    Returns:
        (B, n, 2) X.
    """
    normals, has_line = line_normals(u)
    w = weights * has_line  # (B, n, m)
    nn_t = normals[..., :, None] * normals[..., None, :]  # (B, n, m, 2, 2): n n^T
    A = (w[..., None, None] * nn_t).sum(2)  # (B, n, 2, 2): sum_k w_k n_k n_k^T
    b = (w[..., None, None] * nn_t @ u[..., :2, None]).sum(2)[..., 0]  # (B, n, 2): sum_k w_k n_k n_k^T p_k
    lam = ridge * (w.sum(2) + 1.0)  # (B, n)
    a11, a12, a22 = A[..., 0, 0] + lam, A[..., 0, 1], A[..., 1, 1] + lam
    b = b + lam[..., None] * prior
    det = a11 * a22 - a12 * a12  # > 0: A is positive semi-definite, lam > 0
    x = (a22 * b[..., 0] - a12 * b[..., 1]) / det
    y = (a11 * b[..., 1] - a12 * b[..., 0]) / det
    return torch.stack([x, y], dim=-1)


def vote_keypoints(u: torch.Tensor, sigma: float = 0.1, iterations: int = 3, ridge: float = 1e-4,
                   limit: float = 10.0) -> torch.Tensor:
    """Each keypoint's 2D position from its direction vectors (the module docstring's two steps).

    Args:
        u: (B, n, m, 4) direction vectors [x, y, dx, dy] (x, y in any units; the pose head passes
            them relative to the pixels' centroid in units of their RMS radius, where sigma and
            limit are of order 1).
        sigma: the Cauchy weights' scale, in the units of x, y.
        iterations: IRLS rounds after the median start (0: the median of the intersections).
        ridge: lambda relative to the total weight; X_prior is the mean of the keypoint's pixels.
        limit: the intersections and the result are kept within +-limit.

    Returns:
        (B, n, 2) the keypoints, in the units of x, y.

    >>> p = torch.tensor([[0.0, 0.0], [1.0, 0.0], [0.0, 1.0]])
    >>> d = torch.nn.functional.normalize(torch.tensor([2.0, 2.0]) - p, dim=-1)  # towards (2, 2)
    >>> u = torch.cat([p, d], dim=-1)[None, None]  # (1, 1, 3, 4)
    >>> [round(v, 4) for v in vote_keypoints(u, ridge=1e-9)[0, 0].tolist()]
    [2.0, 2.0]
    """
    if u.dim() != 4 or u.shape[-1] != 4 or u.shape[2] < 2:
        raise ValueError(f"expected direction vectors of shape (B, n, m >= 2, 4), got {tuple(u.shape)}")
    if not (sigma > 0 and ridge > 0 and limit > 0) or not (isinstance(iterations, int) and iterations >= 0):
        raise ValueError(f"expected sigma, ridge, limit > 0 and iterations an int >= 0, got "
                         f"{sigma!r}, {ridge!r}, {limit!r}, {iterations!r}")
    _, has_line = line_normals(u)
    prior = (u[..., :2] * has_line[..., None]).sum(2) / has_line.sum(2).clamp_min(1.0)[..., None]  # (B, n, 2)
    X = pairwise_intersections(u, limit).median(dim=2).values  # (B, n, 2) step 1
    for _ in range(iterations):  # step 2
        normals, _ = line_normals(u)
        r = (normals * (X[:, :, None] - u[..., :2])).sum(-1)  # (B, n, m) distance to each line
        w = 1.0 / (1.0 + (r / sigma).square())  # Cauchy weights
        X = weighted_line_point(u, w, prior, ridge)
    return X.clamp(-limit, limit)


def translation_from_keypoints(R: torch.Tensor, X: torch.Tensor, kpts_3d: torch.Tensor, iterations: int = 3,
                               sigma: float = 0.1) -> torch.Tensor:
    """The translation that best reprojects the 3D keypoints onto the voted ones, given R (module docstring).

    Args:
        R: (B, 3, 3) rotations. X: (B, n, 2) keypoints in normalised camera coordinates (n >= 2).
        kpts_3d: (n, 3) or (B, n, 3) 3D keypoints in the object frame (mm; t comes in their units).
        iterations: reweighting rounds after the first solve (0: plain algebraic least squares).
        sigma: the Cauchy weights' scale, relative to the keypoints' RMS spread about their centroid.

    Returns:
        (B, 3) t, in the units of ``kpts_3d`` (computed in float64, returned in X's dtype).

    >>> P = torch.tensor([[0.0, 0, 0], [50, 0, 0], [0, 50, 0], [0, 0, 50]])
    >>> t = torch.tensor([[10.0, -20.0, 800.0]])
    >>> X = (P + t[:, None])[..., :2] / (P + t[:, None])[..., 2:]
    >>> [round(v, 3) for v in translation_from_keypoints(torch.eye(3)[None], X, P)[0].tolist()]
    [10.0, -20.0, 800.0]
    """
    if R.dim() != 3 or tuple(R.shape[1:]) != (3, 3):
        raise ValueError(f"expected R of shape (B, 3, 3), got {tuple(R.shape)}")
    B = R.shape[0]
    if X.dim() != 3 or X.shape[0] != B or X.shape[2] != 2 or X.shape[1] < 2:
        raise ValueError(f"expected X of shape ({B}, n >= 2, 2), got {tuple(X.shape)}")
    n = X.shape[1]
    if tuple(kpts_3d.shape) not in ((n, 3), (B, n, 3)):
        raise ValueError(f"expected kpts_3d of shape ({n}, 3) or ({B}, {n}, 3), got {tuple(kpts_3d.shape)}")
    if not (isinstance(iterations, int) and iterations >= 0) or not sigma > 0:
        raise ValueError(f"expected iterations an int >= 0 and sigma > 0, got {iterations!r}, {sigma!r}")
    R64, X64 = R.to(torch.float64), X.to(torch.float64)
    P = kpts_3d.to(device=R.device, dtype=torch.float64).expand(B, n, 3)
    q = torch.einsum("bij,bnj->bni", R64, P)  # (B, n, 3): q_i = R P_i
    ones, zeros = torch.ones_like(X64[..., 0]), torch.zeros_like(X64[..., 0])
    M = torch.stack([torch.stack([ones, zeros, -X64[..., 0]], -1),
                     torch.stack([zeros, ones, -X64[..., 1]], -1)], dim=-2)  # (B, n, 2, 3)
    b = X64 * q[..., 2:3] - q[..., :2]  # (B, n, 2): x_i q_i,z - q_i,xy
    spread = (X64 - X64.mean(1, keepdim=True)).square().sum(-1).mean(1).sqrt().clamp_min(1e-6)  # (B,)
    w = torch.ones_like(X64[..., 0])  # (B, n)
    eye = torch.eye(3, dtype=torch.float64, device=R.device)
    for it in range(iterations + 1):
        A = torch.einsum("bn,bnki,bnkj->bij", w, M, M)  # sum_i w_i M_i^T M_i
        rhs = torch.einsum("bn,bnki,bnk->bi", w, M, b)
        A = A + 1e-12 * A.diagonal(dim1=-2, dim2=-1).sum(-1)[:, None, None] * eye  # keeps A invertible
        t = torch.linalg.solve(A, rhs)  # (B, 3)
        if it == iterations:
            break
        z = (q[..., 2] + t[:, None, 2]).clamp_min(1e-6)  # (B, n) depths of the keypoints
        r = (torch.einsum("bnki,bi->bnk", M, t) - b) / z[..., None]  # reprojection errors (B, n, 2)
        cauchy = 1.0 / (1.0 + (torch.linalg.vector_norm(r, dim=-1) / (sigma * spread[:, None])).square())
        w = cauchy / z.square()
    return t.to(X.dtype)

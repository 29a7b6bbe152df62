"""Rigid-body geometry: quaternions, transforms, pinhole projection, keypoint selection and PnP.

Implements the geometric building blocks of the paper's Approach (Sec. 2): the pose head predicts a
unit quaternion ``q = (w, x, y, z)`` and a translation ``t`` (mm) that are turned into a rotation
matrix for the pose loss; the ``n = 9`` 3D keypoints ``p_i`` are chosen as in PVNet (the bounding-box
centre, then farthest point sampling on the model vertices seeded from it), and projected with the
camera matrix ``K`` to give the 2D keypoints whose direction vectors the network regresses.

Conventions: ``R`` and ``t`` map model coordinates to camera coordinates, ``X_c = R X_m + t``;
pixels are ``(x, y)`` = (column, row); quaternions are scalar-first ``(w, x, y, z)``.
"""

from __future__ import annotations

from typing import Any

import cv2
import numpy as np
import torch

__all__ = [
    "PnPFailure",
    "solve_pnp",
    "quaternion_to_rotation_matrix",
    "rotation_matrix_to_quaternion",
    "transform_points",
    "project_points",
    "farthest_point_sampling",
    "select_keypoints",
    "box_corners",
    "BOX_EDGES",
    "as_hw",
]


def as_hw(value: Any, name: str, minimum: int = 1) -> tuple[int, int]:
    """An image size (H, W) in pixels from a pair of whole numbers, each at least ``minimum``;
    ValueError names the argument ``name`` otherwise."""
    try:
        H, W = value
        pair = (int(H), int(W))
    except (TypeError, ValueError):
        raise ValueError(f"expected {name} as (H, W), got {value!r}") from None
    if pair != (H, W):
        raise ValueError(f"expected {name} as whole pixels, got {value!r}")
    if min(pair) < minimum:
        raise ValueError(f"expected {name} of at least ({minimum}, {minimum}), got {pair}")
    return pair


# --------------------------------------------------------------------------- quaternions


def _check_float_tensor(x: Any, name: str, trailing: tuple[int, ...], pattern: str) -> None:
    if not isinstance(x, torch.Tensor):
        raise ValueError(f"expected {name} as a torch.Tensor of shape {pattern}, got {type(x).__name__}")
    if x.ndim < len(trailing) or tuple(x.shape[x.ndim - len(trailing):]) != trailing:
        raise ValueError(f"expected {name} of shape {pattern}, got {tuple(x.shape)}")
    if not x.is_floating_point():
        raise ValueError(f"expected {name} with a floating-point dtype, got {x.dtype}")


def quaternion_to_rotation_matrix(q: torch.Tensor) -> torch.Tensor:
    """Convert quaternions ``(w, x, y, z)`` to rotation matrices.

    ``q`` is normalised first, so any non-zero scaling of a quaternion gives the same rotation, and
    the result is differentiable with respect to the unnormalised ``q`` (what a pose head outputs).

    Args:
        q: (..., 4) quaternions, scalar first, any floating dtype and device.

    Returns:
        (..., 3, 3) rotation matrices, same dtype and device as ``q``.

    Raises:
        ValueError: if ``q`` has the wrong shape or dtype, or any quaternion has zero norm (below the
            dtype's smallest normal number) or non-finite entries.

    >>> quaternion_to_rotation_matrix(torch.tensor([2.0, 0.0, 0.0, 0.0]))
    tensor([[1., 0., 0.],
            [0., 1., 0.],
            [0., 0., 1.]])
    """
    _check_float_tensor(q, "q", (4,), "(..., 4)")
    norm = torch.linalg.vector_norm(q, dim=-1, keepdim=True)  # (..., 1)
    bad = ~torch.isfinite(norm) | (norm < torch.finfo(q.dtype).tiny)
    if bool(bad.any()):
        index = tuple(int(i) for i in torch.nonzero(bad[..., 0])[0].tolist())
        where = f"q[{', '.join(map(str, index))}]" if index else "q"
        raise ValueError(
            f"quaternion {where} = {q[index].tolist()} has zero or non-finite norm (expected a "
            f"non-zero finite (w, x, y, z)); cannot convert it to a rotation matrix"
        )
    w, x, y, z = torch.unbind(q / norm, dim=-1)
    # R(q) for a unit quaternion (Hamilton convention, scalar first).
    row0 = torch.stack([1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)], dim=-1)
    row1 = torch.stack([2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)], dim=-1)
    row2 = torch.stack([2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)], dim=-1)
    return torch.stack([row0, row1, row2], dim=-2)  # (..., 3, 3)


def rotation_matrix_to_quaternion(R: torch.Tensor) -> torch.Tensor:
    """Convert rotation matrices to unit quaternions ``(w, x, y, z)`` with ``w >= 0``.

    Shepperd's method: of the four algebraically equivalent formulas, each uses the one whose
    pivot ``4 c^2`` (``c`` in w, x, y, z) is largest, so no formula divides by a small number.

    Args:
        R: (..., 3, 3) rotation matrices, any floating dtype and device.

    Returns:
        (..., 4) unit quaternions, scalar first, ``w >= 0`` (for 180-degree rotations, ``w = 0`` and
        the sign of the vector part is whichever the pivot formula gives).

    Raises:
        ValueError: if ``R`` has the wrong shape or dtype, or non-finite entries.
    """
    _check_float_tensor(R, "R", (3, 3), "(..., 3, 3)")
    if not bool(torch.isfinite(R).all()):
        raise ValueError("expected finite rotation matrices R, got non-finite entries")
    r = R.unbind(dim=-1)  # columns; r[j][..., i] = R[..., i, j]
    m = [[r[j][..., i] for j in range(3)] for i in range(3)]  # m[i][j] = R[..., i, j]
    trace = m[0][0] + m[1][1] + m[2][2]
    # Each row is 4 c * (w, x, y, z) for the pivot component c (w, x, y, z in turn).
    candidates = torch.stack(
        [
            torch.stack([1 + trace, m[2][1] - m[1][2], m[0][2] - m[2][0], m[1][0] - m[0][1]], -1),
            torch.stack([m[2][1] - m[1][2], 1 + m[0][0] - m[1][1] - m[2][2], m[0][1] + m[1][0],
                         m[0][2] + m[2][0]], -1),
            torch.stack([m[0][2] - m[2][0], m[0][1] + m[1][0], 1 - m[0][0] + m[1][1] - m[2][2],
                         m[1][2] + m[2][1]], -1),
            torch.stack([m[1][0] - m[0][1], m[0][2] + m[2][0], m[1][2] + m[2][1],
                         1 - m[0][0] - m[1][1] + m[2][2]], -1),
        ],
        dim=-2,
    )  # (..., 4, 4)
    pivots = torch.diagonal(candidates, dim1=-2, dim2=-1)  # (..., 4) = 4 c^2
    best = pivots.argmax(dim=-1)  # (...,)
    index = best[..., None, None].expand(*best.shape, 1, 4)
    q = torch.gather(candidates, -2, index).squeeze(-2)  # (..., 4)
    q = q / torch.linalg.vector_norm(q, dim=-1, keepdim=True)
    return torch.where(q[..., :1] < 0, -q, q)


# --------------------------------------------------------------------------- transforms


def _as_common(arrays: dict[str, Any]) -> tuple[dict[str, Any], bool]:
    """Convert inputs to one array kind: torch if any is a tensor, else float64 numpy."""
    tensors = [a for a in arrays.values() if isinstance(a, torch.Tensor)]
    if not tensors:
        out = {}
        for name, a in arrays.items():
            try:
                out[name] = np.asarray(a, dtype=np.float64)
            except (TypeError, ValueError) as err:
                raise ValueError(f"expected {name} as a numeric array, got {type(a).__name__}") from err
        return out, False
    device = tensors[0].device
    for t in tensors:
        if t.device != device:
            raise ValueError(f"expected all tensors on one device, got {device} and {t.device}")
    dtype = torch.get_default_dtype()
    float_dtypes = [t.dtype for t in tensors if t.is_floating_point()]
    if float_dtypes:
        dtype = float_dtypes[0]
        for d in float_dtypes[1:]:
            dtype = torch.promote_types(dtype, d)
    out = {}
    for name, a in arrays.items():
        out[name] = torch.as_tensor(np.asarray(a) if not isinstance(a, torch.Tensor) else a,
                                    dtype=dtype, device=device)
    return out, True


def _check_trailing(x: Any, name: str, trailing: tuple[int, ...], pattern: str) -> None:
    shape = tuple(x.shape)
    if len(shape) < len(trailing) or shape[len(shape) - len(trailing):] != trailing:
        raise ValueError(f"expected {name} of shape {pattern}, got {shape}")


def _prepare_pose(points: Any, R: Any, t: Any, extra: dict[str, Any] | None = None):
    arrays, is_torch = _as_common({"points": points, "R": R, "t": t, **(extra or {})})
    p, R, t = arrays["points"], arrays["R"], arrays["t"]
    _check_trailing(p, "points", (3,), "(..., N, 3)")
    if p.ndim < 2:
        raise ValueError(f"expected points of shape (..., N, 3), got {tuple(p.shape)}")
    _check_trailing(R, "R", (3, 3), "(..., 3, 3)")
    if t.ndim >= 2 and tuple(t.shape[-2:]) == (3, 1):  # column vectors, as cv2 returns them
        t = t[..., 0]
    _check_trailing(t, "t", (3,), "(..., 3) or (..., 3, 1)")
    batch = [tuple(p.shape[:-2]), tuple(R.shape[:-2]), tuple(t.shape[:-1])]
    try:
        np.broadcast_shapes(*batch)
    except ValueError as err:
        raise ValueError(
            f"batch shapes of points {tuple(p.shape)}, R {tuple(R.shape)} and t {tuple(t.shape)} "
            f"do not broadcast: {batch[0]}, {batch[1]}, {batch[2]}"
        ) from err
    return arrays, p, R, t, is_torch


def _transform(p, R, t, is_torch: bool):
    Rt = R.transpose(-1, -2) if is_torch else np.swapaxes(R, -1, -2)
    return p @ Rt + t[..., None, :]  # (..., N, 3): X_c = R X_m + t per point


def transform_points(points: Any, R: Any, t: Any) -> Any:
    """Apply rigid transforms ``X' = R X + t`` to point sets.

    Numpy inputs give float64 numpy output. If any input is a torch tensor, the others are
    converted to tensors on its device with the promoted floating dtype, and the output is a tensor
    (differentiable in all inputs).

    Args:
        points: (..., N, 3) points, e.g. model points in mm.
        R: (..., 3, 3) rotation matrices (model -> camera).
        t: (..., 3) or (..., 3, 1) translations, same units as ``points``.
            Batch dimensions of the three arguments broadcast.

    Returns:
        (..., N, 3) transformed points.

    Raises:
        ValueError: on wrong shapes (naming expected and received shapes) or batch dimensions that do
            not broadcast.
    """
    _, p, R, t, is_torch = _prepare_pose(points, R, t)
    return _transform(p, R, t, is_torch)


def project_points(points: Any, K: Any, R: Any, t: Any) -> Any:
    """Project 3D points with a pinhole camera: ``s [x, y, 1]^T = K (R X + t)``.

    Points at or behind the camera plane (camera depth ``z <= 0``) have no image: their pixels are
    returned as NaN (and, for tensors, get zero gradient), so a caller can detect them with
    ``isfinite``; the other points are unaffected.

    Args:
        points: (..., N, 3) model points, e.g. in mm.
        K: (..., 3, 3) camera matrices (pixels).
        R: (..., 3, 3) rotation matrices (model -> camera).
        t: (..., 3) or (..., 3, 1) translations, same units as ``points``.
            Batch dimensions broadcast; numpy / torch handling as in :func:`transform_points`.

    Returns:
        (..., N, 2) pixel coordinates ``(x, y)`` = (column, row).

    Raises:
        ValueError: on wrong shapes or batch dimensions that do not broadcast.
    """
    arrays, p, R, t, is_torch = _prepare_pose(points, R, t, {"K": K})
    K = arrays["K"]
    _check_trailing(K, "K", (3, 3), "(..., 3, 3)")
    x_cam = _transform(p, R, t, is_torch)  # (..., N, 3)
    try:
        h = x_cam @ (K.transpose(-1, -2) if is_torch else np.swapaxes(K, -1, -2))  # (..., N, 3)
    except (RuntimeError, ValueError) as err:
        raise ValueError(
            f"batch shape of K {tuple(K.shape)} does not broadcast with the points {tuple(x_cam.shape)}"
        ) from err
    z = x_cam[..., 2:3]  # depth decides visibility, independent of K's last row
    in_front = z > 0
    if is_torch:
        w = torch.where(in_front, h[..., 2:3], torch.ones_like(z))
        uv = torch.where(in_front, h[..., :2] / w, torch.full_like(h[..., :2], float("nan")))
    else:
        w = np.where(in_front, h[..., 2:3], 1.0)
        uv = np.where(in_front, h[..., :2] / w, np.nan)
    return uv


# --------------------------------------------------------------------------- keypoints and 3D boxes
#: The 12 edges of :func:`box_corners`' box as pairs of corner indices: along z, y, then x.
BOX_EDGES: tuple[tuple[int, int], ...] = ((0, 1), (2, 3), (4, 5), (6, 7), (0, 2), (1, 3), (4, 6), (5, 7),
                                         (0, 4), (1, 5), (2, 6), (3, 7))


def box_corners(points: Any) -> np.ndarray:
    """(8, 3) corners of the axis-aligned bounding box of (N, 3) model points; corner k has x from
    bit 2 of k, y from bit 1 and z from bit 0 (0: min, 1: max), so its edges are :data:`BOX_EDGES`."""
    p = _as_points(points)
    bits = np.array([[(k >> 2) & 1, (k >> 1) & 1, k & 1] for k in range(8)])
    return np.where(bits == 1, p.max(axis=0), p.min(axis=0))



def _as_points(points: Any, name: str = "points") -> np.ndarray:
    if isinstance(points, torch.Tensor):
        points = points.detach().cpu().numpy()
    try:
        arr = np.asarray(points, dtype=np.float64)
    except (TypeError, ValueError) as err:
        raise ValueError(f"expected {name} as an (N, 3) array, got {type(points).__name__}") from err
    if arr.ndim != 2 or arr.shape[1] != 3 or arr.shape[0] == 0:
        raise ValueError(f"expected {name} of shape (N, 3) with N >= 1, got {arr.shape}")
    if not np.isfinite(arr).all():
        raise ValueError(f"expected finite {name}, got non-finite coordinates")
    return arr


def farthest_point_sampling(
    points: Any, n: int, start: int | Any, return_indices: bool = False
) -> np.ndarray | tuple[np.ndarray, np.ndarray]:
    """Greedy farthest point sampling: each new point maximises its distance to those chosen.

    Vectorised over the points, O(N n) time and O(N) memory. Ties go to the lowest index.

    Args:
        points: (N, 3) candidate points, e.g. model vertices in mm (numpy, torch or a sequence).
        n: number of points to return, ``1 <= n <= N`` (duplicated points in ``points`` may be
            returned more than once once all distinct points are taken).
        start: either an int index into ``points`` (that point is returned first), or a (3,) seed
            point that only initialises the distances and is not returned (PVNet seeds with the
            bounding-box centre).
        return_indices: also return the indices of the chosen points.

    Returns:
        (n, 3) float64 chosen points, in selection order; with ``return_indices``, also (n,) int64
        indices into ``points``.

    Raises:
        ValueError: on wrong shapes, ``n`` out of range or an out-of-range ``start`` index.
    """
    pts = _as_points(points)
    N = pts.shape[0]
    if isinstance(n, bool) or not isinstance(n, (int, np.integer)) or not 1 <= int(n) <= N:
        raise ValueError(f"expected n an int in [1, {N}] (number of points), got {n!r}")
    n = int(n)
    indices = np.empty(n, dtype=np.int64)
    if isinstance(start, (int, np.integer)) and not isinstance(start, bool):
        if not -N <= int(start) < N:
            raise ValueError(f"expected start index in [0, {N}), got {start}")
        indices[0] = int(start) % N
        min_d2 = np.sum((pts - pts[indices[0]]) ** 2, axis=1)  # (N,)
        first = 1
    else:
        seed = np.asarray(start.detach().cpu() if isinstance(start, torch.Tensor) else start,
                          dtype=np.float64)
        if seed.shape != (3,) or not np.isfinite(seed).all():
            raise ValueError(f"expected start an int index or a finite (3,) point, got shape {seed.shape}")
        min_d2 = np.sum((pts - seed) ** 2, axis=1)  # (N,)
        first = 0
    for k in range(first, n):
        indices[k] = int(np.argmax(min_d2))
        np.minimum(min_d2, np.sum((pts - pts[indices[k]]) ** 2, axis=1), out=min_d2)
    chosen = pts[indices].copy()
    return (chosen, indices) if return_indices else chosen


def select_keypoints(points_or_mesh: Any, n: int = 9) -> np.ndarray:
    """Select the ``n`` 3D keypoints of an object as PVNet does.

    The axis-aligned bounding-box centre of the vertices comes first, then ``n - 1`` vertices chosen
    by farthest point sampling seeded from that centre (the centre itself is not a vertex).

    Args:
        points_or_mesh: (N, 3) model vertices (mm), or a mesh with ``vertices`` (``trimesh.Trimesh``).
        n: number of keypoints, ``1 <= n <= N + 1``; the paper uses 9.

    Returns:
        (n, 3) float64 keypoints in the model frame.

    Raises:
        ValueError: on wrong shapes or ``n`` out of range.
    """
    if not isinstance(points_or_mesh, (np.ndarray, torch.Tensor)) and hasattr(points_or_mesh, "vertices"):
        points_or_mesh = points_or_mesh.vertices
    pts = _as_points(points_or_mesh, "points_or_mesh")
    if isinstance(n, bool) or not isinstance(n, (int, np.integer)) or not 1 <= int(n) <= pts.shape[0] + 1:
        raise ValueError(f"expected n an int in [1, {pts.shape[0] + 1}] (vertices + 1), got {n!r}")
    centre = 0.5 * (pts.min(axis=0) + pts.max(axis=0))  # (3,)
    if int(n) == 1:
        return centre[None, :]
    far = farthest_point_sampling(pts, int(n) - 1, start=centre)  # (n - 1, 3)
    return np.concatenate([centre[None, :], far], axis=0)


# --------------------------------------------------------------------------- PnP
class PnPFailure(RuntimeError):
    """Raised by :func:`solve_pnp` when OpenCV cannot produce a finite pose."""


_PNP_METHODS = ("epnp+iterative", "epnp", "iterative")


def solve_pnp(kpts_3d, kpts_2d, K, method="epnp+iterative"):
    """Object pose from 2D-3D keypoint correspondences with OpenCV.

    Args:
        kpts_3d: (n, 3) keypoints in the model frame (any length unit, e.g. mm), n >= 4.
        kpts_2d: (n, 2) their image positions (x, y) in pixels, pixel centres at integers.
        K: (3, 3) camera matrix; no lens distortion.
        method: ``"epnp+iterative"`` (EPnP, then Levenberg-Marquardt refinement of the
            reprojection error from the EPnP pose; PVNet's choice), ``"epnp"`` or
            ``"iterative"`` (OpenCV's own initialisation, which needs n >= 6 for non-planar
            points).

    Returns:
        R: (3, 3) float64 rotation model -> camera.
        t: (3,) float64 translation, in the unit of ``kpts_3d``.

    Raises:
        ValueError: bad shapes, n < 4, non-finite values or an unknown method.
        PnPFailure: OpenCV reports failure, raises, or returns a non-finite pose.
    """
    kpts_3d = np.asarray(kpts_3d, dtype=np.float64)
    kpts_2d = np.asarray(kpts_2d, dtype=np.float64)
    K = np.asarray(K, dtype=np.float64)
    if kpts_3d.ndim != 2 or kpts_3d.shape[1] != 3:
        raise ValueError(f"expected kpts_3d of shape (n, 3), got {kpts_3d.shape}")
    if kpts_2d.shape != (kpts_3d.shape[0], 2):
        raise ValueError(f"expected kpts_2d of shape ({kpts_3d.shape[0]}, 2) to match kpts_3d "
                         f"{kpts_3d.shape}, got {kpts_2d.shape}")
    if kpts_3d.shape[0] < 4:
        raise ValueError(f"expected at least 4 correspondences, got {kpts_3d.shape[0]}")
    if K.shape != (3, 3):
        raise ValueError(f"expected K of shape (3, 3), got {K.shape}")
    for name, value in (("kpts_3d", kpts_3d), ("kpts_2d", kpts_2d), ("K", K)):
        if not np.isfinite(value).all():
            raise ValueError(f"expected finite {name}, got {int((~np.isfinite(value)).sum())} "
                             f"non-finite values")
    if method not in _PNP_METHODS:
        raise ValueError(f"expected method one of {_PNP_METHODS}, got {method!r}")
    obj = np.ascontiguousarray(kpts_3d.reshape(-1, 1, 3))
    img = np.ascontiguousarray(kpts_2d.reshape(-1, 1, 2))
    try:
        if method == "iterative":
            ok, rvec, tvec = cv2.solvePnP(obj, img, K, None, flags=cv2.SOLVEPNP_ITERATIVE)
        else:
            ok, rvec, tvec = cv2.solvePnP(obj, img, K, None, flags=cv2.SOLVEPNP_EPNP)
            if ok and method == "epnp+iterative":
                ok, rvec, tvec = cv2.solvePnP(obj, img, K, None, rvec, tvec,
                                              useExtrinsicGuess=True,
                                              flags=cv2.SOLVEPNP_ITERATIVE)
    except cv2.error as err:
        raise PnPFailure(f"cv2.solvePnP ({method}) raised: {err}") from err
    if not ok or rvec is None or tvec is None or not (np.isfinite(rvec).all()
                                                      and np.isfinite(tvec).all()):
        raise PnPFailure(f"cv2.solvePnP ({method}) found no finite pose")
    R, _ = cv2.Rodrigues(rvec)
    return R.astype(np.float64), tvec.reshape(3).astype(np.float64)

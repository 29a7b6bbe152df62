"""Probes of the two constraints (Sections 2.1 and 2.2, Eqs. 1-4) on synthetic scenes.

Local constraint (Sec. 2.1). A direction vector u = [x, y, dx, dy] says only that its keypoint lies
on the ray from (x, y) along (dx, dy); two vectors pointing at the same keypoint fix it as the
intersection of their lines. :func:`synthetic_scenes` makes exact direction vectors on random
elliptic masks with the library's own target and sampling code; :func:`keypoint_probe` measures how
well a linear read-out (:func:`ridge_probe`) of frozen Phi_s features recovers the keypoint from a
single vector versus a pair (Eq. 1), in the coordinates Phi_s reads (:func:`head_frame_keypoints`).

Global constraint (Sec. 2.2). :func:`fit_triplet` minimises the triplet regularisation of Eq. (2)
(cosine similarity, Eq. 3; :func:`sspe.losses.triplet_regularization`) alone, for free features or
for a pose head's Phi_s. :mod:`sspe.viz.constraints` draws what these compute.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Iterable

import numpy as np
import torch

from sspe.data.targets import vector_field_targets
from sspe.losses import triplet_regularization
from sspe.nn import PoseHead, gather_direction_vectors, sample_pixels
from sspe.nn.pose_head import normalise_inputs

__all__ = ["camera_matrix", "synthetic_scenes", "ridge_probe", "head_frame_keypoints", "keypoint_probe",
           "fit_triplet"]


def camera_matrix(image_size: tuple) -> torch.Tensor:
    """(3, 3) float32 pinhole K for an (H, W) image: focal max(H, W) px, principal point at the centre."""
    H, W = _check_size(image_size)
    f = float(max(H, W))
    return torch.tensor([[f, 0.0, (W - 1) / 2], [0.0, f, (H - 1) / 2], [0.0, 0.0, 1.0]])


def _check_size(image_size) -> tuple[int, int]:
    if not (len(image_size) == 2 and all(isinstance(s, int) and s >= 8 for s in image_size)):
        raise ValueError(f"expected image_size an (H, W) pair of ints >= 8, got {image_size!r}")
    return image_size[0], image_size[1]


def synthetic_scenes(n_scenes: int, n_keypoints: int, m_vectors: int, image_size: tuple = (64, 64),
                     spread: float = 1.5, generator: torch.Generator | None = None) -> dict:
    """Random elliptic object masks with n keypoints each and m exact direction vectors per keypoint.

    Each mask is a rotated ellipse; its keypoints are uniform in the ellipse's box enlarged by
    ``spread`` (so some lie outside the visible mask, as occluded keypoints do). The vector field is
    :func:`sspe.data.targets.vector_field_targets`, the pixels come from
    :func:`sspe.nn.sample_pixels` and the vectors from :func:`sspe.nn.gather_direction_vectors`:
    exactly what the pose head receives from a perfect correspondence estimator.

    Args:
        n_scenes: S, scenes (>= 1).
        n_keypoints: n, keypoints per scene (>= 1).
        m_vectors: m, direction vectors per keypoint (>= 1).
        image_size: (H, W) in pixels.
        spread: keypoint box / ellipse box (> 0).
        generator: torch.Generator for reproducible scenes.

    Returns:
        dict with ``mask`` (S, H, W) bool, ``kpts_2d`` (S, n, 2) pixels (x, y), ``K`` (3, 3),
        ``u`` (S, n, m, 4) direction vectors [x_n, y_n, dx, dy] (normalised camera coordinates) and
        ``kpts_norm`` (S, n, 2), the keypoints in the same normalised coordinates.
    """
    for name, value in (("n_scenes", n_scenes), ("n_keypoints", n_keypoints), ("m_vectors", m_vectors)):
        if not (isinstance(value, int) and value >= 1):
            raise ValueError(f"expected {name} a positive int, got {value!r}")
    if not spread > 0:
        raise ValueError(f"expected spread > 0, got {spread!r}")
    H, W = _check_size(image_size)
    S, n, side = n_scenes, n_keypoints, min(H, W)
    rand = lambda *shape: torch.rand(*shape, generator=generator)  # noqa: E731
    centre = torch.tensor([W / 2, H / 2]) + (rand(S, 2) - 0.5) * 0.3 * side  # (S, 2) px
    axes = (0.12 + 0.13 * rand(S, 2)) * side  # (S, 2) semi-axes, px
    angle = rand(S) * math.pi
    rot = torch.stack([torch.cos(angle), -torch.sin(angle), torch.sin(angle), torch.cos(angle)], 1).view(S, 2, 2)
    ys, xs = torch.meshgrid(torch.arange(H, dtype=torch.float32), torch.arange(W, dtype=torch.float32), indexing="ij")
    rel = torch.stack([xs, ys], -1)[None] - centre[:, None, None]  # (S, H, W, 2)
    local = torch.einsum("sji,shwj->shwi", rot, rel)  # rotate into the ellipse's frame
    mask = ((local / axes[:, None, None]) ** 2).sum(-1) <= 1.0  # (S, H, W)
    box = (2 * rand(S, n, 2) - 1) * spread * axes[:, None]  # (S, n, 2) in the ellipse's frame
    kpts = centre[:, None] + torch.einsum("sij,snj->sni", rot, box)  # (S, n, 2) px
    K = camera_matrix(image_size)
    u = []
    for start in range(0, S, 16):  # dense fields in chunks: (16, n, 2, H, W) at a time
        sl = slice(start, start + 16)
        field = vector_field_targets(mask[sl], kpts[sl])
        pixels, _ = sample_pixels(mask[sl], n, m_vectors, generator)
        u.append(gather_direction_vectors(field, pixels, K.expand(field.shape[0], 3, 3)))
    kpts_norm = (kpts - K[:2, 2]) / torch.stack([K[0, 0], K[1, 1]])
    return {"mask": mask, "kpts_2d": kpts, "K": K, "u": torch.cat(u), "kpts_norm": kpts_norm}


# --------------------------------------------------------------------------- linear probe


def ridge_probe(train_x: torch.Tensor, train_y: torch.Tensor, test_x: torch.Tensor, test_y: torch.Tensor,
                ridge: float = 1e-6) -> torch.Tensor:
    """Fit a linear map (with bias) from features to targets by ridge regression; test errors.

    The features are standardised with the training statistics; the penalty is ``ridge`` times the
    number of training rows. Solved in float64.

    Args:
        train_x: (N, D) features; train_y: (N, T) targets.
        test_x: (M, D) features; test_y: (M, T) targets.
        ridge: penalty (>= 0).

    Returns:
        (M,) Euclidean test errors in the targets' unit.
    """
    if train_x.dim() != 2 or test_x.dim() != 2 or train_x.shape[1] != test_x.shape[1]:
        raise ValueError(f"expected train_x (N, D) and test_x (M, D), got {tuple(train_x.shape)}, {tuple(test_x.shape)}")
    if tuple(train_y.shape[:1]) != tuple(train_x.shape[:1]) or tuple(test_y.shape[:1]) != tuple(test_x.shape[:1]) \
            or train_y.dim() != 2 or test_y.shape[1:] != train_y.shape[1:]:
        raise ValueError(f"expected train_y ({train_x.shape[0]}, T) and test_y ({test_x.shape[0]}, T), "
                         f"got {tuple(train_y.shape)}, {tuple(test_y.shape)}")
    if not ridge >= 0:
        raise ValueError(f"expected ridge >= 0, got {ridge!r}")
    X, Xt = train_x.double(), test_x.double()
    mean, std = X.mean(0), X.std(0).clamp_min(1e-12)
    X = torch.cat([(X - mean) / std, torch.ones(len(X), 1, dtype=X.dtype)], 1)  # (N, D + 1)
    Xt = torch.cat([(Xt - mean) / std, torch.ones(len(Xt), 1, dtype=X.dtype)], 1)
    A = X.T @ X + ridge * len(X) * torch.eye(X.shape[1], dtype=X.dtype)
    w = torch.linalg.lstsq(A, X.T @ train_y.double()).solution  # (D + 1, T)
    return torch.linalg.vector_norm(Xt @ w - test_y.double(), dim=1)


def _check_scenes(scenes) -> dict:
    if not isinstance(scenes, dict) or "u" not in scenes or "kpts_norm" not in scenes or "K" not in scenes:
        raise ValueError("expected scenes from synthetic_scenes (a dict with 'u', 'kpts_norm' and 'K')")
    return scenes


def head_frame_keypoints(head: PoseHead, scenes: dict) -> tuple[torch.Tensor, torch.Tensor]:
    """The scenes' keypoints in the coordinates that ``head``'s Phi_s reads, and pixels per unit there.

    With ``input_norm="centroid"`` Phi_s sees x' = (x - c) / s (step 0, :func:`sspe.nn.pose_head.normalise_inputs`,
    c and s of each scene's n*m sampled pixels), so a keypoint there is (kpt - c) / s and one unit is
    s * f pixels; with ``input_norm="none"`` it is the keypoint in normalised camera coordinates and
    one unit is f pixels (f = K[0, 0]).

    Args:
        head: the pose head. scenes: from :func:`synthetic_scenes`.

    Returns:
        (kpts (S, n, 2), pixels_per_unit (S,)).
    """
    if not isinstance(head, PoseHead):
        raise ValueError(f"expected a PoseHead, got {type(head).__name__}")
    scenes = _check_scenes(scenes)
    kpts, f = scenes["kpts_norm"], float(scenes["K"][0, 0])
    if head.input_norm == "none":
        return kpts, torch.full(kpts.shape[:1], f, dtype=kpts.dtype)
    _, c, s = normalise_inputs(scenes["u"])  # c (S, 2), s (S,)
    return (kpts - c[:, None]) / s[:, None, None], f * s  # (S, n, 2), (S,)


def keypoint_probe(head: PoseHead, train: dict, test: dict, ridge: float = 1e-6) -> torch.Tensor:
    """How well a linear read-out of ``head``'s local features locates their keypoint.

    Every local feature (f_ik of one vector, or f_ih of one pair, Eq. 1) is a row; its target is the
    keypoint it belongs to, in the coordinates Phi_s reads (:func:`head_frame_keypoints`: relative to
    the sampled pixels' centroid in units of their RMS radius for the default head), since a feature
    of those inputs cannot know where the centroid is. Phi_s stays frozen; only the linear probe is
    fitted (:func:`ridge_probe`).

    Args:
        head: the pose head whose Phi_s makes the features (single vectors or pairs).
        train, test: scenes from :func:`synthetic_scenes` (same n as the head; even m for pairs).
        ridge: the probe's penalty.

    Returns:
        (rows,) test errors in pixels (in the head's units times their size in pixels).
    """
    if not isinstance(head, PoseHead):
        raise ValueError(f"expected a PoseHead, got {type(head).__name__}")
    rows = []
    for scenes in (train, test):
        kpts, pixels_per_unit = head_frame_keypoints(head, scenes)  # (S, n, 2), (S,)
        with torch.no_grad():
            f = head(scenes["u"])["features"]  # (S, n, h, D)
        y = kpts[:, :, None, :].expand(*f.shape[:3], 2)  # (S, n, h, 2)
        scale = pixels_per_unit[:, None, None].expand(f.shape[:3])  # (S, n, h)
        rows.append((f.reshape(-1, f.shape[-1]), y.reshape(-1, 2), scale.reshape(-1)))
    errors = ridge_probe(rows[0][0], rows[0][1], rows[1][0], rows[1][1], ridge)
    return errors * rows[1][2].double()


# --------------------------------------------------------------------------- triplet regularisation


def fit_triplet(parameters: Iterable[torch.nn.Parameter], features: Callable[[], torch.Tensor], steps: int,
                lr: float, margin: float = 0.1, mining: str = "hardest", seed: int = 0) -> dict:
    """Minimise the triplet term of Eq. (2) alone with Adam; record it at every step.

    Args:
        parameters: what the optimiser changes (a free feature tensor, or ``head.phi_s.parameters()``).
        features: callable returning the (B, n, h, D) features from the current parameters.
        steps: Adam steps (>= 1); lr: its learning rate (> 0).
        margin: alpha of Eq. (2).
        mining: ``"hardest"`` or ``"random"`` (see :func:`sspe.losses.triplet_regularization`).
        seed: seed of the random mining's generator.

    Returns:
        dict with ``loss`` (steps,) the optimised term per step and ``hardest`` (steps,) the
        batch-hard term of the same features (a common yardstick for both minings), float64 numpy.
    """
    if not (isinstance(steps, int) and steps >= 1) or not lr > 0:
        raise ValueError(f"expected steps a positive int and lr > 0, got {steps!r}, {lr!r}")
    parameters = list(parameters)
    optimiser = torch.optim.Adam(parameters, lr=lr)
    generator = torch.Generator().manual_seed(seed)
    loss_hist, hard_hist = [], []
    for _ in range(steps):
        f = features()
        loss = triplet_regularization(f, margin, mining, generator=generator)
        with torch.no_grad():
            hard = loss if mining == "hardest" else triplet_regularization(f, margin, "hardest")
        optimiser.zero_grad()
        loss.backward()
        optimiser.step()
        loss_hist.append(loss.item())
        hard_hist.append(hard.item())
    return {"loss": np.array(loss_hist), "hardest": np.array(hard_hist)}

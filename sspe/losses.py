"""The loss of Eq. (7): L = lambda_s L_s + lambda_k L_k + lambda_p L_p + lambda_t L_t (Section 2).

* L_s, :func:`segmentation_loss`: cross entropy of the object/background logits (PVNet).
* L_k, :func:`vector_loss`: L1 (paper) or smooth-L1 (code) regression of the vector fields on mask
  pixels (PVNet).
* L_p, :func:`pose_loss`, Eq. (6): mean 3D distance of the n keypoints under the two poses.
* L_t, :func:`triplet_regularization`, Eqs. (2)-(3): cosine-similarity triplet hinge on the local
  features, grouped by keypoint.

Samples whose mask was empty (``valid`` False) are left out of L_p and L_t; a term with no valid
sample is an exact zero that still depends on the inputs (so backward works). Every term is
computed in float32 at least, so the losses are safe under mixed precision (bf16 activations).
"""

from __future__ import annotations

import torch
import torch.nn.functional as F

from sspe.config import LossConfig

__all__ = [
    "segmentation_loss", "vector_loss", "pose_loss", "unit_cube_points", "triplet_regularization",
    "cosine_similarity", "cosine_matrix", "total_loss",
]


def _shape(x) -> object:
    return tuple(x.shape) if isinstance(x, torch.Tensor) else type(x).__name__


def _masked_batch_mean(per_sample: torch.Tensor, valid: torch.Tensor | None) -> torch.Tensor:
    """Mean of (B,) values over the valid samples; 0 * sum when none is valid."""
    if valid is None:
        return per_sample.mean()
    if tuple(valid.shape) != tuple(per_sample.shape):
        raise ValueError(f"expected valid of shape {tuple(per_sample.shape)}, got {_shape(valid)}")
    valid = valid.to(torch.bool)
    count = valid.sum()
    total = torch.where(valid, per_sample, torch.zeros_like(per_sample)).sum()
    return total / count.clamp_min(1).to(per_sample.dtype)


def segmentation_loss(logits: torch.Tensor, mask: torch.Tensor) -> torch.Tensor:
    """Cross entropy of the two-class segmentation, mean over all pixels of the batch.

    Args:
        logits: (B, 2, H, W) logits, channel 1 = object.
        mask: (B, H, W) bool ground-truth object mask.

    Returns:
        Scalar loss.
    """
    if logits.dim() != 4 or logits.shape[1] != 2:
        raise ValueError(f"expected logits of shape (B, 2, H, W), got {_shape(logits)}")
    if not isinstance(mask, torch.Tensor) or tuple(mask.shape) != (logits.shape[0], *logits.shape[2:]):
        raise ValueError(f"expected mask of shape {(logits.shape[0], *logits.shape[2:])}, got {_shape(mask)}")
    return F.cross_entropy(logits, mask.long())


def vector_loss(pred: torch.Tensor, target: torch.Tensor, mask: torch.Tensor, kind: str = "l1") -> torch.Tensor:
    """Vector-field regression on the mask's pixels (PVNet's L_k).

    Per image: the element-wise loss summed over the mask pixels and the 2n channels, divided by
    (mask pixels x 2n), i.e. the mean per vector component on the object; then the mean over the
    images whose mask is non-empty. clean-pvnet divides by the mask pixels of the whole batch and by
    2n instead (large objects then weigh more); per image keeps every training image equally
    important, and both agree for a single image, so lambda_k = 1 keeps its meaning.

    Args:
        pred: (B, n, 2, H, W) predicted vectors.
        target: (B, n, 2, H, W) unit target vectors (:func:`sspe.data.targets.vector_field_targets`).
        mask: (B, H, W) bool object mask.
        kind: ``"l1"`` (paper) or ``"smooth_l1"`` (authors' code; beta = 1).

    Returns:
        Scalar loss.
    """
    if kind not in ("l1", "smooth_l1"):
        raise ValueError(f"expected kind 'l1' or 'smooth_l1', got {kind!r}")
    if pred.dim() != 5 or pred.shape[2] != 2:
        raise ValueError(f"expected pred of shape (B, n, 2, H, W), got {_shape(pred)}")
    if not isinstance(target, torch.Tensor) or target.shape != pred.shape:
        raise ValueError(f"expected target of shape {tuple(pred.shape)}, got {_shape(target)}")
    B, n, _, H, W = pred.shape
    if not isinstance(mask, torch.Tensor) or tuple(mask.shape) != (B, H, W):
        raise ValueError(f"expected mask of shape ({B}, {H}, {W}), got {_shape(mask)}")
    dtype = torch.promote_types(pred.dtype, torch.float32)  # sums over many pixels need >= fp32
    weight = mask.to(dtype)[:, None, None]  # (B, 1, 1, H, W)
    diff = (pred.to(dtype) - target.to(dtype)) * weight
    if kind == "l1":
        elem = diff.abs()
    else:
        elem = F.smooth_l1_loss(diff, torch.zeros_like(diff), reduction="none", beta=1.0)
    per_image = elem.sum(dim=(1, 2, 3, 4))  # (B,)
    pixels = mask.reshape(B, -1).sum(dim=1)  # (B,)
    per_image = per_image / (pixels.clamp_min(1) * 2 * n).to(dtype)
    return _masked_batch_mean(per_image, pixels > 0)


def unit_cube_points(side_mm: float = 1000.0, dtype=torch.float32, device=None) -> torch.Tensor:
    """The 8 corners of the authors' code's pose-loss cube, centred at the origin.

    Their poses are in metres and the cube has side 1, i.e. 1000 mm; the side does not follow the
    pose loss's unit (``loss.pose_unit_mm``), which only scales the loss.

    Returns:
        (8, 3) corners (+-side_mm / 2 on each axis), mm.
    """
    signs = torch.tensor([[sx, sy, sz] for sx in (-1, 1) for sy in (-1, 1) for sz in (-1, 1)],
                         dtype=dtype, device=device)
    return 0.5 * side_mm * signs


def pose_loss(
    R_hat: torch.Tensor,
    t_hat: torch.Tensor,
    R: torch.Tensor,
    t: torch.Tensor,
    points: torch.Tensor,
    valid: torch.Tensor | None = None,
    unit_mm: float = 1.0,
) -> torch.Tensor:
    """Eq. (6): L_p = 1/n sum_i ||(R_hat p_i + t_hat) - (R p_i + t)||, mean over the batch.

    Units: translations and points come in mm; the distance is returned in units of ``unit_mm``
    mm, by default mm. The unit sets lambda_p L_p against the other terms of Eq. (7) (the paper
    does not state it). In mm, lambda_p = 0.01 makes a 10 mm mean keypoint error cost 0.1, the
    order of L_s and L_k, and keeps the pose term above the triplet term (lambda_t L_t <= 0.1 alpha);
    in metres (clean-pvnet's poses, ``unit_mm=1000``) lambda_p L_p is about 1e-4 and the triplet
    term dominates a head's training and collapses its features (the head-design study,
    :mod:`sspe.experiments.head_design`, measures both).

    Args:
        R_hat: (B, 3, 3) predicted rotations.
        t_hat: (B, 3) predicted translations, mm.
        R: (B, 3, 3) ground-truth rotations.
        t: (B, 3) ground-truth translations, mm.
        points: (n, 3) or (B, n, 3) 3D points in model coordinates, mm (the keypoints, or
            :func:`unit_cube_points`).
        valid: optional (B,) bool; samples with False are left out.
        unit_mm: the loss's length unit in mm (1000: metres).

    Returns:
        Scalar mean distance in units of ``unit_mm`` mm.
    """
    if R_hat.dim() != 3 or tuple(R_hat.shape[1:]) != (3, 3):
        raise ValueError(f"expected R_hat of shape (B, 3, 3), got {_shape(R_hat)}")
    B = R_hat.shape[0]
    for name, x, want in (("t_hat", t_hat, (B, 3)), ("R", R, (B, 3, 3)), ("t", t, (B, 3))):
        if not isinstance(x, torch.Tensor) or tuple(x.shape) != want:
            raise ValueError(f"expected {name} of shape {want}, got {_shape(x)}")
    if not isinstance(points, torch.Tensor) or points.dim() not in (2, 3) or points.shape[-1] != 3 or (
        points.dim() == 3 and points.shape[0] != B
    ):
        raise ValueError(f"expected points of shape (n, 3) or ({B}, n, 3), got {_shape(points)}")
    if not unit_mm > 0:
        raise ValueError(f"expected unit_mm > 0, got {unit_mm}")
    dtype = torch.promote_types(R_hat.dtype, torch.float32)
    R_hat, t_hat = R_hat.to(dtype), t_hat.to(dtype)
    p = points.to(dtype).expand(B, *points.shape[-2:]) if points.dim() == 2 else points.to(dtype)  # (B, n, 3)
    # Eq. (6): difference of the transformed points, (R_hat - R) p + (t_hat - t)
    diff = p @ (R_hat - R.to(dtype)).transpose(1, 2) + (t_hat - t.to(dtype))[:, None, :]  # (B, n, 3)
    dist = torch.linalg.vector_norm(diff, dim=-1) / unit_mm  # (B, n)
    return _masked_batch_mean(dist.mean(dim=1), valid)


def cosine_similarity(a: torch.Tensor, b: torch.Tensor) -> torch.Tensor:
    """Eq. (3), ``S(a, b) = dot(a, b) / (|a| |b|)``, over the last dimension (broadcast over the others)."""
    return (_unit(a) * _unit(b)).sum(-1)


def cosine_matrix(features: torch.Tensor) -> torch.Tensor:
    """Eq. (3) for every pair: (..., N, D) -> (..., N, N), S_jk = S(f_j, f_k)."""
    f = _unit(features)
    return f @ f.transpose(-1, -2)


def _unit(x: torch.Tensor) -> torch.Tensor:
    return F.normalize(x, dim=-1, eps=1e-8)  # x / max(|x|, 1e-8): a zero feature stays zero


def triplet_regularization(
    features: torch.Tensor,
    margin: float = 0.1,
    mining: str = "hardest",
    generator: torch.Generator | None = None,
    valid: torch.Tensor | None = None,
) -> torch.Tensor:
    """Eqs. (2)-(3): triplet hinge on cosine similarities of features grouped by keypoint.

    L_t = 2/(nm) sum_i sum_h max(S_neg - S_pos + alpha, 0) over the n*h anchors f_ih, where the
    positive is a feature of the same keypoint i (not the anchor itself) and the negative one of
    another keypoint j != i, in the same image. Mining (the paper says "online"):

    * ``"hardest"``: batch-hard - the least similar positive and the most similar negative.
    * ``"random"``: one uniformly random positive and one random negative per anchor (authors' code).
      ``generator`` draws, in this order, three (B, n, h) ``torch.randint`` tensors: the positive's
      offset among the h - 1 other features of the anchor's keypoint, the negative keypoint's offset
      among the n - 1 others, and the negative's index among that keypoint's h features.

    Args:
        features: (B, n, h, D) local features, h >= 2 per keypoint, n >= 2 keypoints.
        margin: alpha.
        mining: ``"hardest"`` or ``"random"``.
        generator: torch.Generator for ``"random"`` (reproducibility).
        valid: optional (B,) bool; images with False are left out.

    Returns:
        Scalar: mean over anchors, then over (valid) images.
    """
    if features.dim() != 4 or features.shape[1] < 2 or features.shape[2] < 2:
        raise ValueError(f"expected features of shape (B, n, h, D) with n >= 2 and h >= 2, got {_shape(features)}")
    if mining not in ("hardest", "random"):
        raise ValueError(f"expected mining 'hardest' or 'random', got {mining!r}")
    B, n, h, D = features.shape
    features = features.to(torch.promote_types(features.dtype, torch.float32))  # cosines in >= fp32
    if mining == "hardest":
        S = cosine_matrix(features.reshape(B, n * h, D))  # (B, N, N) Eq. (3) for all pairs, N = n h
        group = torch.arange(n, device=features.device).repeat_interleave(h)  # (N,) keypoint of each feature
        same = group[:, None] == group[None, :]
        eye = torch.eye(n * h, dtype=torch.bool, device=features.device)
        big = torch.tensor(4.0, dtype=S.dtype, device=S.device)  # beyond the cosine range [-1, 1]
        s_pos = torch.where(same & ~eye, S, big).amin(dim=2)  # (B, N) least similar positive
        s_neg = torch.where(~same, S, -big).amax(dim=2)  # (B, N) most similar negative
    else:
        dev = features.device
        k = torch.arange(h, device=dev).view(1, 1, h)
        i = torch.arange(n, device=dev).view(1, n, 1)
        r = torch.randint(h - 1, (B, n, h), device=dev, generator=generator)
        pos = r + (r >= k).long()  # uniform over the h - 1 other features of keypoint i
        jr = torch.randint(n - 1, (B, n, h), device=dev, generator=generator)
        j = jr + (jr >= i).long()  # uniform over the other keypoints
        d = torch.randint(h, (B, n, h), device=dev, generator=generator)
        flat = features.reshape(B, n * h, D)
        f_pos = torch.gather(flat, 1, (i * h + pos).reshape(B, -1, 1).expand(B, n * h, D))
        f_neg = torch.gather(flat, 1, (j * h + d).reshape(B, -1, 1).expand(B, n * h, D))
        s_pos = cosine_similarity(flat, f_pos)  # (B, N)
        s_neg = cosine_similarity(flat, f_neg)  # (B, N)
    hinge = torch.relu(s_neg - s_pos + margin)  # Eq. (2)
    return _masked_batch_mean(hinge.mean(dim=1), valid)


def total_loss(outputs: dict, batch: dict, config: LossConfig, generator: torch.Generator | None = None):
    """Eq. (7): the weighted sum of the terms whose weight is positive.

    Args:
        outputs: the model's dict (``seg``, ``vectors``; with a head ``R``, ``translation``,
            ``features``, ``valid``).
        batch: ``mask`` (B, H, W) bool, ``vectors`` (B, n, 2, H, W) targets, and for the pose loss
            ``R`` (B, 3, 3), ``t`` (B, 3) mm and, with ``pose_points="keypoints"``, ``kpts_3d``
            (n, 3) or (B, n, 3) mm.
        config: the loss section of a config.
        generator: for random triplet mining.

    Returns:
        (total, terms): the scalar loss and a dict with each computed term (``seg``, ``vector``,
        ``pose``, ``triplet``; unweighted, detached) and ``total``. With ``config.pose_split``, ``pose``
        is L_p(R_hat, t) + L_p(sg(R_hat), t_hat) (:class:`sspe.config.LossConfig`): the rotation's
        gradient is that of its own error, the translation's that of Eq. (6) with R_hat held.
    """
    if not isinstance(config, LossConfig):
        raise ValueError(f"expected a LossConfig, got {type(config).__name__}")
    terms: dict[str, torch.Tensor] = {}
    weighted = []
    if config.lambda_s > 0:
        terms["seg"] = segmentation_loss(outputs["seg"], batch["mask"])
        weighted.append(config.lambda_s * terms["seg"])
    if config.lambda_k > 0:
        terms["vector"] = vector_loss(outputs["vectors"], batch["vectors"], batch["mask"], config.vector_loss)
        weighted.append(config.lambda_k * terms["vector"])
    if config.lambda_p > 0 or config.lambda_t > 0:
        missing = [k for k in ("R", "translation", "features", "valid") if k not in outputs]
        if missing:
            raise ValueError(f"lambda_p or lambda_t > 0 needs pose-head outputs; missing {missing}")
    if config.lambda_p > 0:
        if config.pose_points == "cube":
            points = unit_cube_points(dtype=outputs["R"].dtype, device=outputs["R"].device)
        else:
            if "kpts_3d" not in batch:
                raise ValueError("pose_points='keypoints' needs batch['kpts_3d'] ((n, 3) or (B, n, 3) mm)")
            points = batch["kpts_3d"]
        if config.pose_split:  # the rotation's error with the true t, plus the translation's with R held
            terms["pose"] = (pose_loss(outputs["R"], batch["t"].to(outputs["R"].dtype), batch["R"], batch["t"], points,
                                       valid=outputs["valid"], unit_mm=config.pose_unit_mm)
                             + pose_loss(outputs["R"].detach(), outputs["translation"], batch["R"], batch["t"], points,
                                         valid=outputs["valid"], unit_mm=config.pose_unit_mm))
        else:
            terms["pose"] = pose_loss(outputs["R"], outputs["translation"], batch["R"], batch["t"], points,
                                      valid=outputs["valid"], unit_mm=config.pose_unit_mm)
        weighted.append(config.lambda_p * terms["pose"])
    if config.lambda_t > 0:
        terms["triplet"] = triplet_regularization(outputs["features"], config.margin, config.mining,
                                                  generator=generator, valid=outputs["valid"])
        weighted.append(config.lambda_t * terms["triplet"])
    if not weighted:
        raise ValueError("all loss weights are zero; nothing to optimise")
    total = torch.stack(weighted).sum()
    report = {k: v.detach() for k, v in terms.items()}
    report["total"] = total.detach()
    return total, report

"""Differentiable pieces of the pose head (:mod:`sspe.nn.pose_head`): Zhou et al.'s 6D rotation, the
rotation that takes the optical axis to a viewing ray (the allocentric frame), and a clamp that
passes its gradient through.
"""

from __future__ import annotations

import torch

__all__ = ["rotation_6d_to_matrix", "ray_rotation", "clamp_through"]


def rotation_6d_to_matrix(r: torch.Tensor) -> torch.Tensor:
    """Zhou et al. (2019): (..., 6) -> (..., 3, 3) by Gram-Schmidt on the two 3-vectors (columns)."""
    a1, a2 = r[..., :3], r[..., 3:6]
    b1 = torch.nn.functional.normalize(a1, dim=-1, eps=1e-8)  # b1 = a1 / |a1|
    b2 = torch.nn.functional.normalize(a2 - (b1 * a2).sum(-1, keepdim=True) * b1, dim=-1, eps=1e-8)
    b3 = torch.linalg.cross(b1, b2, dim=-1)  # b3 = b1 x b2
    return torch.stack([b1, b2, b3], dim=-1)  # columns [b1 b2 b3]


def ray_rotation(t: torch.Tensor) -> torch.Tensor:
    """The smallest rotation taking the optical axis e_z to the ray t / |t|: (B, 3) -> (B, 3, 3).

    Rodrigues for the axis-angle between e_z and r: with v = e_z x r = (-r_y, r_x, 0) and
    c = r_z, R = I + [v]_x + [v]_x^2 / (1 + c) (c > -1: the object is in front of the camera).
    """
    r = torch.nn.functional.normalize(t, dim=-1, eps=1e-12)
    rx, ry, rz = r.unbind(-1)
    zero = torch.zeros_like(rx)
    vx = torch.stack([torch.stack([zero, zero, rx], -1), torch.stack([zero, zero, ry], -1),
                      torch.stack([-rx, -ry, zero], -1)], dim=-2)  # [v]_x for v = (-r_y, r_x, 0)
    eye = torch.eye(3, dtype=t.dtype, device=t.device).expand_as(vx)
    return eye + vx + vx @ vx / (1 + rz).clamp_min(1e-6)[:, None, None]


def clamp_through(x: torch.Tensor, limit: float) -> torch.Tensor:
    """``x`` clamped to [-limit, limit] in the forward pass, with the identity as its gradient.

    ``x.clamp`` has gradient 0 where it clamps, so an output once pushed past the limit can never
    come back; here the gradient reaches ``x`` everywhere (a straight-through clamp), so the
    optimiser can move it back. The values are exactly ``x.clamp(-limit, limit)``.
    """
    if not limit > 0:
        raise ValueError(f"expected limit > 0, got {limit!r}")
    return _ClampThrough.apply(x, float(limit))


class _ClampThrough(torch.autograd.Function):
    @staticmethod
    def forward(ctx, x: torch.Tensor, limit: float) -> torch.Tensor:
        return x.clamp(-limit, limit)

    @staticmethod
    def backward(ctx, grad: torch.Tensor):
        return grad, None

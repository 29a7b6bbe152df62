"""The end-to-end network of Figure 1: correspondence estimator + pose estimator (Section 2).

PVNet predicts segmentation logits and vector fields; the pose head samples m direction vectors
per keypoint from a mask, gathers them from the predicted fields and regresses the pose, so every
loss term reaches the backbone. The PVNet variant (``config.model.pose_head`` False) is the same
network without a pose head: its pose comes from RANSAC voting + PnP (:mod:`sspe.voting`).

Which mask the pixels come from is a config choice, read at each forward from the module's mode:
``model.sample_train`` while training (default ``"gt"``: the ground-truth mask passed as ``mask``)
and ``model.sample_test`` in eval mode (default ``"pred"``: argmax of the predicted segmentation,
computed without gradient).
"""

from __future__ import annotations

import torch
from torch import nn

from sspe.config import Config, ModelConfig
from sspe.nn.pose_head import PoseHead
from sspe.nn.pvnet import PVNet

__all__ = ["SSPEModel", "build_model", "MIN_TRAIN_PIXELS"]

#: A training sample whose sampling mask has fewer pixels than this is left out of the pose and
#: triplet terms (``valid`` False while training): the head reads the depth from the pixels' spread
#: (``"size"`` translation, z = k / s), and a mask of a pixel or two (an instance almost hidden, or
#: erased by the augmentation) gives s ~ 0 and z of kilometres. In an end-to-end run one such
#: sample made a 5.6 km pose loss, whose gradient drove the head's log-depth to its clamp within 30
#: steps (``sspe.config``, ``cpu-e2e``).
MIN_TRAIN_PIXELS = 16


class SSPEModel(nn.Module):
    """PVNet with an optional SSPE pose head, configured by a :class:`~sspe.config.ModelConfig`.

    Args:
        config: the model section of a config.
    """

    def __init__(self, config: ModelConfig) -> None:
        super().__init__()
        if not isinstance(config, ModelConfig):
            raise ValueError(f"expected a ModelConfig, got {type(config).__name__}")
        self.config = config
        self.pvnet = PVNet(config.n_keypoints, config.in_channels, config.base_channels)
        if config.pretrained is not None:
            self.pvnet.backbone.load_pretrained(config.pretrained)
        self.head: PoseHead | None = None
        if config.pose_head:
            self.head = PoseHead.from_config(config)

    def forward(
        self,
        images: torch.Tensor,
        K: torch.Tensor | None = None,
        mask: torch.Tensor | None = None,
        generator: torch.Generator | None = None,
    ) -> dict[str, torch.Tensor]:
        """Run both stages.

        Args:
            images: (B, C, H, W) float images in [0, 1] (normalised inside, see :mod:`sspe.nn.pvnet`).
            K: (B, 3, 3) camera matrices of these images (crop/resize applied); needed with a head.
            mask: (B, H, W) bool ground-truth masks, needed when the active sampling source is
                ``"gt"``; ignored for ``"pred"``.
            generator: optional torch.Generator (on the images' device) for the pixel draw.

        Returns:
            dict with ``seg`` (B, 2, H, W) logits and ``vectors`` (B, n, 2, H, W) raw vector fields;
            with a pose head also ``quaternion`` (B, 4), ``R`` (B, 3, 3), ``translation`` (B, 3) mm,
            ``features`` (B, n, h, D), ``valid`` (B,) bool (False for an empty mask, and while
            training for one of fewer than :data:`MIN_TRAIN_PIXELS` pixels), ``pixels`` (B, n, m) flat indices and
            ``sample_mask`` (B, H, W) bool, the mask the pixels were drawn from.
        """
        out = self.pvnet(images)
        if self.head is None:
            return out
        B, _, H, W = images.shape
        if K is None or tuple(K.shape) != (B, 3, 3):
            got = None if K is None else tuple(K.shape)
            raise ValueError(f"expected K of shape ({B}, 3, 3) for the pose head, got {got}")
        source = self.config.sample_train if self.training else self.config.sample_test
        if source == "gt":
            if mask is None or tuple(mask.shape) != (B, H, W):
                got = None if mask is None else tuple(mask.shape)
                mode = "training" if self.training else "eval"
                raise ValueError(
                    f"expected mask of shape ({B}, {H}, {W}) ({mode} samples from the ground-truth mask), got {got}"
                )
            sample_mask = mask.to(torch.bool)
        else:
            sample_mask = out["seg"].detach().argmax(dim=1) == 1  # (B, H, W)
        out.update(self.head.forward_dense(out["vectors"], sample_mask, K, generator))
        if self.training:
            out["valid"] = out["valid"] & (sample_mask.flatten(1).sum(dim=1) >= MIN_TRAIN_PIXELS)
        out["sample_mask"] = sample_mask
        return out


def build_model(config: Config | ModelConfig) -> SSPEModel:
    """Build the network of a config (a full :class:`~sspe.config.Config` or its model section)."""
    if isinstance(config, Config):
        config = config.model
    return SSPEModel(config)

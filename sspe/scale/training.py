"""The training presets (scales) of :func:`sspe.config.make_config`: ``tiny`` (CI), ``cpu``,
``cpu-e2e`` and ``paper``, as section overrides of the defaults (which are the paper's values).
What each is for is in :mod:`sspe.config`; what a step of each costs is measured by
``python -m sspe.bench train``.
"""

from __future__ import annotations

from typing import Any

__all__ = ["PRESETS", "HEADS"]

#: Named pose heads, as section overrides of a config: what the head-design study
#: (:mod:`sspe.experiments.head_design`) compared, one name for each head a study runs with.
#:
#: * ``"pixels"``: the library's default head (:class:`sspe.config.ModelConfig`): Phi_g's translation
#:   from the sampled pixels' centroid and RMS radius (``model.translation = "size"``), one pose loss.
#: * ``"keypoints"`` (beyond the paper): the head-design study's winner on both test splits, the heads
#:   studies' head (:class:`sspe.scale.studies.StudyScale`): t solved from the head's rotation and the keypoints
#:   that a differentiable voting layer finds from the vectors, the voted keypoints also as Phi_g's
#:   inputs, and the pose loss split so that the rotation learns from its own error. The vectors the
#:   voting layer reads (``model.vote_vectors``) are the study scale's. Not yet the end-to-end
#:   trainer's default: the end-to-end studies measured the pixel head.
HEADS: dict[str, dict[str, dict[str, Any]]] = {
    "pixels": {"model": {"translation": "size", "anchor": "pixels", "keypoint_inputs": False, "vote_vectors": 0},
               "loss": {"pose_split": False}},
    "keypoints": {"model": {"translation": "keypoints", "keypoint_inputs": True},
                  "loss": {"pose_split": True}},
}

#: Per-preset section overrides of the defaults (which are the paper's values).
PRESETS: dict[str, dict[str, dict[str, Any]]] = {
    # CI: seconds. 64 x 64 input, a 16-channel ResNet-18, a few optimiser steps; the pose head
    # keeps the paper's size (it costs little next to the backbone).
    "tiny": {
        "model": {"base_channels": 16},
        "train": {"input_size": (64, 64), "batch_size": 2, "epochs": 1, "max_steps": 4, "crop": "object",
                  "num_workers": 0, "log_every": 1, "ckpt_every": 2},
    },
    # The book's embedded default on a 2-core CPU (book/results/bench/train.json: its cost).
    "cpu": {
        "model": {"base_channels": 32},
        "train": {"input_size": (128, 128), "batch_size": 8, "epochs": 12, "max_steps": 1500, "crop": "object",
                  "num_workers": 1, "log_every": 20, "ckpt_every": 200},
    },
    # End-to-end training on 2 CPU cores: the shipped model's recipe (sspe.config).
    "cpu-e2e": {
        "model": {"base_channels": 32, "m_vectors": 64},
        "loss": {"pose_unit_mm": 1000.0},
        "train": {"input_size": (64, 64), "batch_size": 8, "epochs": 128, "max_steps": 16000, "crop": "object",
                  "lr": 1e-3, "warmup_steps": 100, "augment_after_steps": 3000, "pose_after_steps": 4000,
                  "cache_images": True, "eval_every": 500, "eval_images": 20, "eval_split": "test_lm",
                  "first_pass_size": (256, 256), "full_view_size": (256, 256), "first_pass_near": 0.5,
                  "first_pass_candidates": 3,
                  "num_workers": 1, "log_every": 20, "ckpt_every": 500},
    },
    # Section 3.1: 640 x 480, batch 32, 300 epochs, Adam 1e-3 /10 at 50/75/90 %, ResNet-18.
    "paper": {
        "model": {"base_channels": 64},
        "train": {"input_size": (480, 640), "batch_size": 32, "epochs": 300, "crop": "full",
                  "num_workers": 8, "ckpt_every": 1000},
    },
}

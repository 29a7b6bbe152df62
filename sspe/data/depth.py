"""Depth maps for the BOP challenge's VSD (:func:`sspe.metrics.bop.vsd`): the model rendered at a pose,
and whether a split has the test images' depth.

:func:`render_depth` draws one object mesh alone with the synthetic benchmark's numpy z-buffer
(:func:`sspe.data.synthetic.raster.rasterize`: OpenCV pinhole camera, pixel centres at integer
(u, v), exact perspective depth, front faces only), whatever the dataset: the BOP toolkit renders
with OpenGL, which agrees with it to rasterisation rounding at the silhouette. A pose that puts part
of the mesh at or behind the camera (an estimate can) is drawn without the faces that have a vertex
nearer than :data:`NEAR_MM` (no clipping against the near plane); one wholly behind draws nothing.
"""

from __future__ import annotations

import os
from pathlib import Path
from typing import Any

import numpy as np

from sspe.data.synthetic.raster import rasterize
from sspe.geometry import as_hw

__all__ = ["NEAR_MM", "render_depth", "split_has_depth"]

#: Faces with a vertex nearer than this (mm, camera-frame z) are not drawn.
NEAR_MM = 1.0


def render_depth(vertices: Any, faces: Any, K: Any, R: Any, t: Any, size: Any) -> np.ndarray:
    """(H, W) float64 camera-frame depth in mm of the mesh at pose (R, t), 0 off the object.

    Args:
        vertices: (V, 3) model vertices, mm; faces: (F, 3) vertex indices, outward winding.
        K: (3, 3) camera matrix; R: (3, 3), t: (3,) mm, model to camera.
        size: (H, W) of the image (:func:`sspe.geometry.as_hw`).
    """
    v = np.asarray(vertices, np.float64)
    f = np.asarray(faces)
    if v.ndim != 2 or v.shape[1] != 3 or not len(v) or not np.isfinite(v).all():
        raise ValueError(f"expected vertices (V, 3) finite with V >= 1, got shape {v.shape}")
    if f.ndim != 2 or f.shape[1] != 3 or not np.issubdtype(f.dtype, np.integer) or (f.size and (f.min() < 0 or f.max() >= len(v))):
        raise ValueError(f"expected faces (F, 3) integer indices into the {len(v)} vertices, got shape {f.shape}")
    K, R = np.asarray(K, np.float64), np.asarray(R, np.float64)
    t = np.asarray(t, np.float64).reshape(-1)
    if K.shape != (3, 3) or not np.isfinite(K).all():
        raise ValueError(f"expected K a finite (3, 3) matrix, got shape {K.shape}")
    if R.shape != (3, 3) or t.shape != (3,) or not (np.isfinite(R).all() and np.isfinite(t).all()):
        raise ValueError(f"expected R (3, 3) and t (3,) finite, got shapes {R.shape} and {t.shape}")
    h, w = as_hw(size, "size")
    cam = v @ R.T + t  # (V, 3)
    keep = (cam[f, 2] >= NEAR_MM).all(axis=1)  # (F,)
    if not keep.any():
        return np.zeros((h, w))
    used, local = np.unique(f[keep], return_inverse=True)
    return rasterize(cam[used], local.reshape(-1, 3), K, w, h)[2]


def split_has_depth(root: str | os.PathLike, split: str) -> bool:
    """Whether every scene of ``root/split`` has a non-empty ``depth/`` folder (BOP's test depth images)."""
    scenes = [p for p in sorted((Path(root) / split).iterdir()) if p.is_dir() and p.name.isdigit()] \
        if (Path(root) / split).is_dir() else []
    return bool(scenes) and all((p / "depth").is_dir() and any((p / "depth").iterdir()) for p in scenes)

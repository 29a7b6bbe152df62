"""The camera of a synthetic benchmark (``make_synthetic.py --camera fx,fy,cx,cy,W,H``).

Not a section of the paper: the default is LINEMOD's camera at 640 x 480 (:data:`LINEMOD_CAMERA`,
the paper's data). Another camera is recorded in the benchmark's ``camera.json`` and in every
``scene_camera.json`` entry (``cam_K``), as BOP datasets carry theirs, and in ``.config.json`` and
``.complete`` (a benchmark is resumed only with the camera it was started with). The view
distances are multiplied by :func:`focal_scale`, the focal length over LINEMOD's, so that an object
keeps its size in pixels whatever the lens (the image size of an object is f * size / distance).
"""

from __future__ import annotations

import math
from collections.abc import Mapping

import numpy as np

from sspe.data.linemod import IMAGE_HEIGHT, IMAGE_WIDTH, LINEMOD_K

__all__ = ["LINEMOD_CAMERA", "KEYS", "camera_spec", "camera_K", "focal_scale"]

#: The keys of a camera, in ``--camera``'s order (pixels).
KEYS = ("fx", "fy", "cx", "cy", "width", "height")
#: LINEMOD's camera (the default benchmark's).
LINEMOD_CAMERA = {"fx": float(LINEMOD_K[0, 0]), "fy": float(LINEMOD_K[1, 1]), "cx": float(LINEMOD_K[0, 2]),
                  "cy": float(LINEMOD_K[1, 2]), "width": IMAGE_WIDTH, "height": IMAGE_HEIGHT}
#: Image sides the generator renders (pixels): big enough for a network's window, small enough to render.
SIDE_RANGE = (64, 4096)


def camera_spec(value: str | Mapping | None) -> dict | None:
    """A checked camera from ``"fx,fy,cx,cy,W,H"`` or a mapping of :data:`KEYS` (a BOP
    ``camera.json``'s content holds them); None stays None (LINEMOD's).

    >>> camera_spec("600,600,320,240,640,480")["fx"]
    600.0

    Raises:
        ValueError: naming ``--camera``: not six numbers, focal lengths not positive, image sides
            not whole numbers in :data:`SIDE_RANGE`, or the principal point outside the image.
    """
    if value is None:
        return None
    if isinstance(value, Mapping):
        missing = [k for k in KEYS if k not in value]
        if missing:
            raise ValueError(f"--camera: expected the keys {list(KEYS)}, {missing} missing")
        numbers = [value[k] for k in KEYS]
    else:
        numbers = str(value).split(",")
    try:
        fx, fy, cx, cy, w, h = (float(v) for v in numbers)
    except (TypeError, ValueError):
        raise ValueError(f"--camera: expected six numbers fx,fy,cx,cy,W,H, got {value!r}") from None
    if not all(math.isfinite(v) for v in (fx, fy, cx, cy)) or not (fx > 0 and fy > 0):
        raise ValueError(f"--camera: expected positive finite focal lengths, got fx={fx:g}, fy={fy:g}")
    if not (w.is_integer() and h.is_integer() and all(SIDE_RANGE[0] <= s <= SIDE_RANGE[1] for s in (w, h))):
        raise ValueError(f"--camera: expected the image width and height as whole numbers in {SIDE_RANGE}, "
                         f"got {w:g} x {h:g}")
    if not (0 < cx < w and 0 < cy < h):
        raise ValueError(f"--camera: the principal point ({cx:g}, {cy:g}) is not inside the {w:g} x {h:g} image")
    return {"fx": fx, "fy": fy, "cx": cx, "cy": cy, "width": int(w), "height": int(h)}


def camera_K(camera: Mapping | None) -> np.ndarray:
    """(3, 3) K of a camera (None: LINEMOD's)."""
    c = LINEMOD_CAMERA if camera is None else camera
    return np.array([[c["fx"], 0.0, c["cx"]], [0.0, c["fy"], c["cy"]], [0.0, 0.0, 1.0]])


def focal_scale(camera: Mapping | None) -> float:
    """The factor on the view distances: the camera's mean focal length over LINEMOD's (1 for None)."""
    c = LINEMOD_CAMERA if camera is None else camera
    return (c["fx"] + c["fy"]) / (LINEMOD_CAMERA["fx"] + LINEMOD_CAMERA["fy"])

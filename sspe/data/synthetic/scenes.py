"""Poses and images of the synthetic benchmark's four kinds of image (paper Sec. 3.2).

* ``single`` (split ``train``, one scene per object): one object at a random pose: a view from the
  upper part of the view sphere (elevation -10..90 deg, uniform on the sphere), any in-plane rotation,
  0.5 to 1.2 m away, anywhere in the image as long as it stays mostly in view; random background.
* ``composite`` (split ``train``, scene 0): the paper's cut-and-paste recipe, rendered: 3 to 6
  different objects at independent random poses (bounding spheres kept apart; half of them aimed at an
  object already placed, so that they overlap in the image) on one background, each annotated, masks
  and visib_fract exact under mutual occlusion (one shared depth buffer).
* ``lm`` (split ``test_lm``, one scene per object): a LINEMOD-like test image: one annotated target
  fully in view (in-plane rotation within +-45 deg, 0.6 to 1.1 m) and up to three unannotated
  distractor objects around it, kept to mild occlusion (target visib_fract >= 0.8).
* ``lmo`` (split ``test_lmo``, scene 2): an Occlusion-LINEMOD-like image: all eight objects standing
  (or, sometimes, lying) close together on a virtual table, seen from 15 to 65 deg elevation, so that
  objects in front hide those behind; every instance annotated.

Annotations follow BOP: full silhouette (``mask``, rendered alone, also beyond the image border for
the pixel counts), visible part (``mask_visib``), ``bbox_obj``, ``bbox_visib``, ``px_count_all``,
``px_count_valid``, ``px_count_visib``, ``visib_fract``.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import cv2
import numpy as np

from sspe.data.synthetic import raster
from sspe.data.synthetic.backgrounds import BackgroundBank
from sspe.data.synthetic.render import Light, Renderer
from sspe.data.synthetic.shapes import rotation_about, rotation_z_to

KINDS = ("single", "composite", "lm", "lmo")
DISTANCE_MM = (500.0, 1200.0)
ELEVATION_DEG = (-10.0, 90.0)
LM_DISTANCE_MM = (600.0, 1100.0)
LM_INPLANE_DEG = 45.0
LM_MIN_TARGET_VISIB = 0.8
LM_ATTEMPTS = 4
COMPOSITE_OBJECTS = (3, 6)
COMPOSITE_OVERLAP_PROB = 0.5  # chance that a composite object is placed over an earlier one
LMO_SPREAD_MM = (80.0, 150.0)  # radius of the disc the objects stand in
LMO_GAP = 0.7  # footprint circles may overlap by 30 % (they over-estimate the footprints)
LMO_ELEVATION_DEG = (10.0, 55.0)


@dataclass
class ImageRecord:
    """One generated image and its BOP annotations (annotated instances only).

    Attributes:
        rgb: (H, W, 3) uint8; depth: (H, W) float32 mm (0 = background); K: (3, 3) float64.
        gt: list of (obj_id, R (3, 3) model->camera, t (3,) mm).
        masks, masks_visib: lists of (H, W) bool full and visible masks, one per gt.
        info: list of BOP ``scene_gt_info`` dicts, one per gt.
    """

    rgb: np.ndarray
    depth: np.ndarray
    K: np.ndarray
    gt: list = field(default_factory=list)
    masks: list = field(default_factory=list)
    masks_visib: list = field(default_factory=list)
    info: list = field(default_factory=list)


def look_at(view_dir: np.ndarray, up: np.ndarray) -> np.ndarray:
    """(3, 3) rotation whose rows are camera axes (x right, y down, z = ``view_dir``) in the frame of
    ``view_dir`` and ``up``; image up follows ``up`` (a fallback axis when they are parallel)."""
    z = view_dir / np.linalg.norm(view_dir)
    up = np.asarray(up, dtype=np.float64)
    if np.linalg.norm(np.cross(z, up)) < 1e-6:
        up = np.array([0.0, 1.0, 0.0]) if abs(z[1]) < 0.9 else np.array([1.0, 0.0, 0.0])
    y = -(up - (up @ z) * z)
    y /= np.linalg.norm(y)
    return np.stack([np.cross(y, z), y, z])


def bbox_of(mask: np.ndarray, offset=(0, 0)) -> list[int]:
    """BOP bbox [x, y, width, height] of a bool mask (shifted by ``offset``), [-1, -1, -1, -1] if empty."""
    cols, rows = np.flatnonzero(mask.any(axis=0)), np.flatnonzero(mask.any(axis=1))
    if len(cols) == 0:
        return [-1, -1, -1, -1]
    x0, y0 = int(cols[0]) + offset[0], int(rows[0]) + offset[1]
    return [x0, y0, int(cols[-1] - cols[0]) + 1, int(rows[-1] - rows[0]) + 1]


class SceneMaker:
    """Draws the images of :data:`KINDS` from a per-image random generator.

    Args:
        renderer: :class:`~sspe.data.synthetic.render.Renderer` holding the objects' meshes.
        vertices: obj_id -> (V, 3) model vertices in mm (as stored in the PLY files).
        K: (3, 3) intrinsics.
        banks: ``{"train": BackgroundBank, "test": BackgroundBank}``.
        annotated: the ids annotated in composites and ``lmo`` images (default every object); the
            others are distractors: rendered, occluding, never annotated (a custom benchmark's
            stand-ins). Every composite then shows an annotated object.
        distance_scale: per object, a factor on its view distances (default 1: LINEMOD-sized).
        focal_scale: a factor on every view distance, the camera's focal length over LINEMOD's
            (:func:`sspe.data.synthetic.camera.focal_scale`), so objects keep their size in pixels.
    """

    def __init__(self, renderer: Renderer, vertices: dict[int, np.ndarray], K: np.ndarray,
                 banks: dict[str, BackgroundBank], annotated=None, distance_scale: dict | None = None,
                 focal_scale: float = 1.0):
        self.renderer, self.K = renderer, np.asarray(K, dtype=np.float64)
        self.W, self.H = renderer.width, renderer.height
        self.vertices = {k: np.asarray(v, dtype=np.float64) for k, v in vertices.items()}
        self.radius = {k: float(np.linalg.norm(v, axis=1).max()) for k, v in self.vertices.items()}
        self.obj_ids = tuple(sorted(self.vertices))
        self.banks = banks
        self.annotated = frozenset(self.obj_ids if annotated is None else (int(o) for o in annotated))
        if not self.annotated <= set(self.obj_ids):
            raise ValueError(f"annotated: expected ids among {self.obj_ids}, got {sorted(self.annotated)}")
        self.distance_scale = {int(k): float(v) for k, v in (distance_scale or {}).items()}
        if not focal_scale > 0:
            raise ValueError(f"focal_scale: expected a positive factor, got {focal_scale!r}")
        self.focal_scale = float(focal_scale)

    # ------------------------------------------------------------------ poses
    def _ray(self, u: float, v: float) -> np.ndarray:
        r = np.linalg.solve(self.K, np.array([u, v, 1.0]))
        return r / np.linalg.norm(r)

    def view_pose(self, rng, obj_id: int, distance=DISTANCE_MM, inplane_deg=180.0, margin=0.5, near=None):
        """Random pose: view from elevation/azimuth, in-plane turn, distance, image position.

        ``margin`` is the fraction of the object's projected bounding radius kept inside the image
        around its centre (0.5: at most half the radius may leave the image). ``near`` (u, v, sigma)
        draws the image position around (u, v) instead of uniformly. Returns R, t (mm).
        """
        lo, hi = np.sin(np.deg2rad(ELEVATION_DEG))
        elev, azim = np.arcsin(rng.uniform(lo, hi)), rng.uniform(0, 2 * np.pi)
        cam = np.array([np.cos(elev) * np.cos(azim), np.cos(elev) * np.sin(azim), np.sin(elev)])
        R = rotation_about([0, 0, 1], rng.uniform(-inplane_deg, inplane_deg)) @ look_at(-cam, [0, 0, 1])
        d = rng.uniform(*distance) * self.distance_scale.get(obj_id, 1.0) * self.focal_scale
        r_px = self.K[0, 0] * self.radius[obj_id] / d
        mx, my = min(margin * r_px, self.W / 2 - 1), min(margin * r_px, self.H / 2 - 1)
        if near is None:
            u, v = rng.uniform(mx, self.W - 1 - mx), rng.uniform(my, self.H - 1 - my)
        else:
            u, v = np.asarray(near[:2]) + rng.normal(0.0, near[2], size=2)
            u, v = np.clip(u, mx, self.W - 1 - mx), np.clip(v, my, self.H - 1 - my)
        ray = self._ray(u, v)
        return rotation_z_to(ray) @ R, d * ray

    def _light(self, rng) -> Light:
        d = np.array([rng.uniform(-1, 1), rng.uniform(-1, 1), -rng.uniform(0.3, 1.5)])
        return Light(tuple(d / np.linalg.norm(d)), rng.uniform(0.5, 0.9), rng.uniform(0.15, 0.45))

    def _apart(self, t, oid, placed) -> bool:
        return all(np.linalg.norm(t - t2) >= self.radius[oid] + self.radius[o2] for o2, _, t2 in placed)

    # ------------------------------------------------------------------ kinds
    def make(self, kind: str, rng: np.random.Generator, obj_id: int | None = None) -> ImageRecord:
        """One image of ``kind`` (``single`` and ``lm`` need ``obj_id``)."""
        if kind not in KINDS:
            raise ValueError(f"kind: expected one of {KINDS}, got {kind!r}")
        if kind in ("single", "lm") and obj_id not in self.vertices:
            raise ValueError(f"obj_id: expected one of {self.obj_ids} for kind {kind!r}, got {obj_id!r}")
        return getattr(self, f"_{kind}")(rng, obj_id)

    def _single(self, rng, obj_id) -> ImageRecord:
        R, t = self.view_pose(rng, obj_id)
        return self._compose(rng, [(obj_id, R, t)], 1, self.banks["train"])

    def _composite(self, rng, _=None) -> ImageRecord:
        n = int(rng.integers(COMPOSITE_OBJECTS[0], COMPOSITE_OBJECTS[1] + 1))
        placed = []
        order = rng.permutation(self.obj_ids)[:n]
        if len(self.annotated) < len(self.obj_ids):  # distractors: the annotated objects come first
            targets = sorted(self.annotated)
            order = np.array(targets + [o for o in order if o not in self.annotated][:max(n - len(targets), 0)])
        for oid in order:
            near = None
            if placed and rng.random() < COMPOSITE_OVERLAP_PROB:  # aim at an object already placed
                o2, _, t2 = placed[int(rng.integers(len(placed)))]
                near = (*raster.project(t2[None], self.K)[0], 0.7 * self.K[0, 0] * self.radius[o2] / t2[2])
            for _ in range(30):
                R, t = self.view_pose(rng, int(oid), near=near)
                if self._apart(t, int(oid), placed):
                    placed.append((int(oid), R, t))
                    break
        placed.sort(key=lambda inst: inst[0] not in self.annotated)  # stable: unchanged with no distractor
        n_annotated = sum(inst[0] in self.annotated for inst in placed)
        return self._compose(rng, placed, n_annotated, self.banks["train"])

    def _lm(self, rng, obj_id) -> ImageRecord:
        target = (obj_id,) + self.view_pose(rng, obj_id, LM_DISTANCE_MM, LM_INPLANE_DEG, margin=1.0)
        others = [o for o in self.obj_ids if o != obj_id]
        for attempt in range(LM_ATTEMPTS):  # the last attempt has no distractor
            scene = [target]
            n = int(rng.integers(1, 4)) if attempt < LM_ATTEMPTS - 1 else 0
            for oid in rng.permutation(others)[:n]:
                R, t = self.view_pose(rng, int(oid), LM_DISTANCE_MM, 180.0, margin=0.3)
                if self._apart(t, int(oid), scene):
                    scene.append((int(oid), R, t))
            record = self._compose(rng, scene, 1, self.banks["test"])
            if record.info[0]["visib_fract"] >= LM_MIN_TARGET_VISIB:
                break
        return record

    def _lmo(self, rng, _=None) -> ImageRecord:
        placed_w = []  # (oid, R_world, t_world, footprint radius)
        spread = rng.uniform(LMO_SPREAD_MM[0], LMO_SPREAD_MM[1])
        for oid in rng.permutation(self.obj_ids):
            oid = int(oid)
            R_w = rotation_about([0, 0, 1], rng.uniform(0, 360))
            if rng.random() < 0.15:  # lying on its side
                R_w = R_w @ rotation_about([1, 0, 0] if rng.random() < 0.5 else [0, 1, 0], 90.0)
            v = self.vertices[oid] @ R_w.T
            rho = float(np.linalg.norm(v[:, :2], axis=1).max())
            for tries in range(400):
                r = spread * (1 + tries / 100) * np.sqrt(rng.random())
                a = rng.uniform(0, 2 * np.pi)
                p = np.array([r * np.cos(a), r * np.sin(a)])
                if all(np.linalg.norm(p - q[2][:2]) >= LMO_GAP * (rho + q[3]) for q in placed_w):
                    break
            placed_w.append((oid, R_w, np.array([p[0], p[1], -v[:, 2].min()]), rho))
        xy = np.array([q[2][:2] for q in placed_w])
        centre = np.array([*xy.mean(axis=0), 50.0])
        extent = max(np.linalg.norm(q[2][:2] - centre[:2]) + q[3] for q in placed_w)
        d = max(rng.uniform(750.0, 1050.0) * self.focal_scale, self.K[0, 0] * extent / 230.0)
        elev, azim = np.deg2rad(rng.uniform(*LMO_ELEVATION_DEG)), rng.uniform(0, 2 * np.pi)
        cam = centre + d * np.array([np.cos(elev) * np.cos(azim), np.cos(elev) * np.sin(azim), np.sin(elev)])
        ray = self._ray(self.K[0, 2] + rng.uniform(-40, 40), self.K[1, 2] + rng.uniform(-30, 30))
        R_wc = rotation_z_to(ray) @ rotation_about([0, 0, 1], rng.uniform(-15, 15)) @ look_at(centre - cam, [0, 0, 1])
        t_wc = -R_wc @ cam
        scene = sorted(((oid, R_wc @ R_w, R_wc @ t_w + t_wc) for oid, R_w, t_w, _ in placed_w),
                       key=lambda inst: (inst[0] not in self.annotated, inst[0]))  # annotated first
        return self._compose(rng, scene, sum(inst[0] in self.annotated for inst in scene), self.banks["test"])

    # ------------------------------------------------------------------ image and annotations
    def _compose(self, rng, scene, n_annotated: int, bank: BackgroundBank) -> ImageRecord:
        """Render ``scene`` (annotated instances first) over a background and annotate."""
        rendering = self.renderer.render(scene, self.K, self._light(rng))
        rgb = bank.sample(rng)
        cv2.copyTo(rendering.rgb, (rendering.instance > 0).view(np.uint8), rgb)  # objects over background
        if rng.random() < 0.4:
            rgb = cv2.GaussianBlur(rgb, (0, 0), rng.uniform(0.3, 1.0))
        if rng.random() < 0.5:  # sensor noise; OpenCV's generator (4x faster), seeded from this image's
            noise = np.empty(rgb.shape, np.float32)
            cv2.setRNGSeed(int(rng.integers(2**31)))
            cv2.randn(noise, 0.0, float(rng.uniform(1.0, 4.0)))
            rgb = cv2.add(rgb, noise, dtype=cv2.CV_8U)
        record = ImageRecord(rgb, rendering.depth, self.K.copy())
        boxes = [self._projected_box(oid, R, t) for oid, R, t in scene]
        for k in range(n_annotated):
            oid, R, t = scene[k]
            visib = rendering.mask(k)
            full, all_count, bbox_obj = self._full_mask(k, scene, boxes, visib)
            visib &= full  # the visible part lies inside the silhouette (guards rasterisation ties)
            n_visib = int(visib.sum())
            record.gt.append((oid, R, t))
            record.masks.append(full)
            record.masks_visib.append(visib)
            record.info.append({
                "bbox_obj": bbox_obj,
                "bbox_visib": bbox_of(visib),
                "px_count_all": all_count,
                "px_count_valid": int((full & (rendering.depth > 0)).sum()),
                "px_count_visib": n_visib,
                "visib_fract": n_visib / all_count if all_count else 0.0,
            })
        return record

    def _projected_box(self, oid, R, t) -> tuple[int, int, int, int]:
        uv = raster.project(self.vertices[oid] @ R.T + t, self.K)
        x0, y0 = np.floor(uv.min(axis=0)).astype(int) - 1
        x1, y1 = np.ceil(uv.max(axis=0)).astype(int) + 1
        return int(x0), int(y0), int(x1), int(y1)

    def _full_mask(self, k, scene, boxes, visib):
        """Full silhouette in the image, its pixel count including beyond the border, and bbox_obj."""
        x0, y0, x1, y1 = boxes[k]
        inside = x0 >= 0 and y0 >= 0 and x1 < self.W and y1 < self.H
        alone = all(b[2] < x0 or b[0] > x1 or b[3] < y0 or b[1] > y1 for j, b in enumerate(boxes) if j != k)
        if inside and alone:  # nothing else can cover it and nothing is cut off: visible == full
            return visib.copy(), int(visib.sum()), bbox_of(visib)
        cw, ch = self.renderer.max_canvas
        x0, y0 = max(x0, (self.W - cw) // 2), max(y0, (self.H - ch) // 2)
        x1, y1 = min(x1, x0 + cw - 1), min(y1, y0 + ch - 1)
        K = self.K.copy()
        K[0, 2] -= x0
        K[1, 2] -= y0
        oid, R, t = scene[k]
        sil = self.renderer.silhouette(oid, R, t, K, x1 - x0 + 1, y1 - y0 + 1)
        full = np.zeros((self.H, self.W), bool)
        ix0, iy0, ix1, iy1 = max(x0, 0), max(y0, 0), min(x1, self.W - 1), min(y1, self.H - 1)
        if ix1 >= ix0 and iy1 >= iy0:
            full[iy0:iy1 + 1, ix0:ix1 + 1] = sil[iy0 - y0:iy1 - y0 + 1, ix0 - x0:ix1 - x0 + 1]
        return full, int(sil.sum()), bbox_of(sil, offset=(x0, y0))

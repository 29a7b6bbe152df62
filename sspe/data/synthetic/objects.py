"""Procedural stand-ins for the eight Occlusion-LINEMOD objects (paper Sec. 3.2).

The real LINEMOD meshes cannot be downloaded here, so the synthetic benchmark renders crude but
recognisable look-alikes with the same ids and names: 1 ape, 5 can (a watering can), 6 cat,
8 driller, 9 duck, 10 eggbox, 11 glue, 12 holepuncher. Each is a deterministic boolean union
(manifold3d) of primitives from :mod:`sspe.data.synthetic.shapes`, scaled so that its diameter (max
vertex distance) equals the real object's BOP diameter, centred on its bounding-box centre (BOP's
convention), with texture-like vertex colours from :mod:`sspe.data.synthetic.textures`.

Eggbox and glue are symmetric under a half turn about their z axis, colours included, and declare it
as BOP does (``symmetries_discrete``); the six others are clearly asymmetric. Axes: z up (the objects
stand on z = min_z), the "front" of animals and tools faces +y.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
from scipy.spatial import ConvexHull, cKDTree
from scipy.spatial.distance import pdist

from sspe.data import linemod
from sspe.data.synthetic import shapes as sh
from sspe.data.synthetic.textures import Style, colorize

#: The eight objects of Occlusion LINEMOD, built by :func:`build_object`.
OBJECT_IDS: tuple[int, ...] = linemod.LMO_OBJECT_IDS

#: Objects whose recipes are symmetric under a half turn about z: those the PVNet lineage scores
#: with ADD-S (eggbox, glue).
HALF_TURN_SYMMETRIC: frozenset[int] = linemod.SYMMETRIC_OBJECT_IDS


@dataclass
class ProceduralObject:
    """A built stand-in object.

    Attributes:
        obj_id: BOP object id; name: LINEMOD name.
        vertices: (V, 3) float64 mm (values exactly representable in float32, as stored in the PLY).
        faces: (F, 3) int64 vertex indices, outward winding.
        colors: (V, 3) uint8 RGB vertex colours.
        symmetries: list of (4, 4) float64 model-frame transforms (mm) mapping the object onto itself,
            identity excluded (BOP ``symmetries_discrete``).
        symmetries_continuous: BOP ``symmetries_continuous`` entries (``{"axis": [x, y, z], "offset":
            [x, y, z]}``, mm) of a declared continuous symmetry (a user's object,
            :mod:`sspe.data.synthetic.custom`); none for the stand-ins.
        source: where the model comes from, for the PLY's comment (empty: a procedural stand-in).
    """

    obj_id: int
    name: str
    vertices: np.ndarray
    faces: np.ndarray
    colors: np.ndarray
    symmetries: list[np.ndarray] = field(default_factory=list)
    symmetries_continuous: list[dict] = field(default_factory=list)
    source: str = ""

    @property
    def diameter(self) -> float:
        """Max distance between two vertices, mm."""
        return mesh_diameter(self.vertices)

    def to_trimesh(self):
        """The object as a ``trimesh.Trimesh`` with vertex colours."""
        import trimesh

        rgba = np.concatenate([self.colors, np.full((len(self.colors), 1), 255, np.uint8)], axis=1)
        return trimesh.Trimesh(self.vertices, self.faces, vertex_colors=rgba, process=False)


def mesh_diameter(vertices: np.ndarray) -> float:
    """Max distance between two of the (V, 3) ``vertices`` (found on the convex hull), mm."""
    vertices = np.asarray(vertices, dtype=np.float64)
    hull = vertices[ConvexHull(vertices).vertices]
    return float(pdist(hull).max())


def models_info_entry(obj: ProceduralObject) -> dict:
    """BOP ``models_info.json`` entry: diameter, min_x/y/z, size_x/y/z (mm), symmetries_discrete."""
    v = obj.vertices
    lo, hi = v.min(axis=0), v.max(axis=0)
    entry = {"diameter": obj.diameter}
    for k, axis in enumerate("xyz"):
        entry[f"min_{axis}"] = float(lo[k])
    for k, axis in enumerate("xyz"):
        entry[f"size_{axis}"] = float(hi[k] - lo[k])
    if obj.symmetries:
        entry["symmetries_discrete"] = [[float(x) + 0.0 for x in S.reshape(-1)] for S in obj.symmetries]  # no -0.0
    if obj.symmetries_continuous:
        entry["symmetries_continuous"] = [dict(s) for s in obj.symmetries_continuous]
    return entry


# --------------------------------------------------------------------------- recipes
# Each recipe returns (parts, styles): parts are (mesh, style index) pairs in design mm (close to the
# final size), built at a vertex spacing ``e`` in mm. Positions avoid coplanar faces between parts.

def _c(*rgb):
    return tuple(x / 255.0 for x in rgb)


def _ape():
    e = 2.6
    styles = [
        Style((_c(120, 72, 38), _c(70, 40, 20)), "bands", 14.0, (0.2, 0.3, 1.0)),  # body fur
        Style((_c(222, 184, 135), _c(170, 120, 80)), "spots", 12.0),  # face
        Style((_c(95, 55, 28), _c(160, 100, 60)), "stripes", 11.0, (1.0, 0.2, 0.3)),  # limbs
        Style((_c(230, 150, 140), _c(150, 70, 60)), "checks", 8.0),  # ears, hands
    ]
    parts = [
        (sh.placed(sh.ellipsoid([21.0, 17.5, 25.5], e), t=[0.3, 0.2, 30.1]), 0),
        (sh.placed(sh.ellipsoid([16.2, 15.1, 15.7], e), t=[0.0, 3.1, 63.7]), 0),
        (sh.placed(sh.ellipsoid([9.6, 6.3, 7.4], e), t=[0.0, 15.9, 59.3]), 1),
        (sh.placed(sh.ellipsoid([5.3, 3.1, 5.9], e), t=[-15.7, 1.1, 68.3]), 3),
        (sh.placed(sh.ellipsoid([5.1, 3.3, 5.6], e), t=[15.3, 0.9, 67.9]), 3),
        (sh.capsule([-17.9, 0.4, 43.8], [-27.3, 7.1, 73.6], 5.9, e), 2),  # raised arm
        (sh.placed(sh.ellipsoid([6.2, 6.8, 5.4], e), t=[-26.8, 8.3, 78.1]), 3),  # hand on head
        (sh.capsule([18.2, 0.3, 43.1], [23.4, 13.2, 17.9], 5.7, e), 2),  # hanging arm
        (sh.capsule([-10.1, 1.2, 11.7], [-14.3, 21.6, 6.4], 6.9, e), 2),  # legs, feet forward
        (sh.capsule([10.3, 1.1, 12.2], [15.9, 19.8, 6.1], 6.7, e), 2),
    ]
    return parts, styles


def _can():
    e = 4.2
    styles = [
        Style((_c(196, 198, 205), _c(120, 125, 140)), "bands", 18.0, (0.0, 0.0, 1.0)),  # body
        Style((_c(40, 110, 190), _c(220, 220, 230)), "checks", 24.0),  # lid, rose
        Style((_c(200, 60, 40), _c(240, 200, 60)), "stripes", 16.0, (0.0, 1.0, 1.0)),  # spout
        Style((_c(50, 50, 55), _c(110, 110, 120)), "stripes", 12.0, (1.0, 0.0, 0.3)),  # handle
    ]
    spout_dir = np.array([0.0, 0.72, 0.69])
    parts = [
        (sh.lathe(sh.profile_cylinder(48.7, 0.0, 112.3, fillet=6.1), e), 0),
        (sh.lathe(sh.profile_cone(31.2, 14.9, 108.4, 124.7), e), 1),
        (sh.between(lambda L: sh.profile_cone(12.9, 6.1, 0.0, L), [0.0, 30.1, 22.7], [0.0, 118.3, 107.9], e), 2),
        (sh.placed(sh.lathe(sh.profile_cone(5.0, 14.1, 0.0, 12.2), e), sh.rotation_z_to(spout_dir),
                   [0.0, 116.1, 105.8]), 1),
        (sh.placed(sh.torus(36.1, 8.3, e), sh.rotation_about([0, 1, 0], 90.0), [0.0, -45.9, 77.3]), 3),
    ]
    return parts, styles


def _cat():
    e = 3.4
    styles = [
        Style((_c(200, 130, 60), _c(110, 65, 30)), "stripes", 15.0, (0.15, 0.25, 1.0)),  # tabby fur
        Style((_c(240, 235, 225), _c(200, 190, 175)), "spots", 14.0),  # chest, snout, paws
        Style((_c(90, 55, 30), _c(190, 120, 60)), "bands", 10.0, (1.0, 1.0, 0.0)),  # tail, ears
    ]
    parts = [
        (sh.placed(sh.ellipsoid([29.3, 37.8, 43.1], e), t=[0.0, -2.1, 44.2]), 0),
        (sh.placed(sh.ellipsoid([15.1, 10.2, 24.3], e), t=[0.0, 27.3, 47.1]), 1),  # chest
        (sh.placed(sh.ellipsoid([24.8, 22.3, 21.9], e), t=[0.0, 21.7, 101.4]), 0),  # head
        (sh.placed(sh.ellipsoid([9.7, 6.1, 7.3], e), t=[0.0, 41.9, 95.2]), 1),  # snout
        (sh.placed(sh.lathe(sh.profile_cone(8.9, 0.0, 0.0, 19.3), e), sh.rotation_about([0, 1, 0], -16.0),
                   [-12.7, 20.1, 115.9]), 2),
        (sh.placed(sh.lathe(sh.profile_cone(9.1, 0.0, 0.0, 18.7), e), sh.rotation_about([0, 1, 0], 15.0),
                   [13.1, 19.7, 116.2]), 2),
        (sh.capsule([-11.9, 24.3, 44.7], [-12.4, 33.1, 6.9], 7.6, e), 1),  # front legs
        (sh.capsule([12.2, 24.1, 44.9], [12.6, 32.7, 7.1], 7.4, e), 1),
        (sh.capsule([4.1, -36.2, 9.3], [36.3, -31.4, 7.2], 6.1, e), 2),  # tail curling to the right
        (sh.capsule([36.3, -31.4, 7.2], [46.2, 1.9, 8.8], 5.6, e), 2),
    ]
    return parts, styles


def _driller():
    e = 5.2
    styles = [
        Style((_c(40, 150, 70), _c(20, 90, 40)), "bands", 30.0, (1.0, 0.0, 0.2)),  # motor housing
        Style((_c(35, 35, 38), _c(150, 150, 160)), "checks", 14.0),  # chuck, bit
        Style((_c(30, 30, 30), _c(70, 140, 80)), "stripes", 20.0, (0.0, 0.3, 1.0)),  # handle
        Style((_c(25, 25, 25), _c(200, 40, 30)), "checks", 30.0),  # battery, trigger
    ]
    x = sh.rotation_z_to([1.0, 0.0, 0.0])
    parts = [
        (sh.placed(sh.lathe(sh.profile_cylinder(31.7, -89.3, 58.9, fillet=10.2), e), x), 0),
        (sh.placed(sh.lathe(sh.profile_cone(22.1, 17.3, 56.1, 88.7), e), x), 1),
        (sh.placed(sh.lathe(sh.profile_cone(17.3, 6.2, 88.7, 108.3), e), x), 1),
        (sh.between(lambda L: sh.profile_cylinder(3.9, 0.0, L), [104.9, 0.0, 0.0], [119.3, 0.0, 0.0], e), 1),
        (sh.placed(sh.grid_box([45.3, 31.7, 118.2], e), sh.rotation_about([0, 1, 0], -14.0), [-0.8, 0.3, -62.1]), 2),
        (sh.placed(sh.grid_box([12.2, 13.1, 24.7], e), sh.rotation_about([0, 1, 0], -14.0), [29.1, 0.2, -33.9]), 3),
        (sh.placed(sh.grid_box([86.3, 61.9, 31.1], e), t=[-14.1, 0.1, -128.3]), 3),
    ]
    return parts, styles


def _duck():
    e = 2.7
    styles = [
        Style((_c(250, 215, 40), _c(230, 170, 20)), "bands", 13.0, (0.3, 1.0, 0.4)),  # body
        Style((_c(245, 120, 20), _c(200, 70, 10)), "stripes", 6.0, (1.0, 0.0, 0.0)),  # beak
        Style((_c(250, 230, 90), _c(40, 40, 40)), "spots", 9.0),  # head
        Style((_c(230, 190, 30), _c(250, 240, 150)), "checks", 9.0),  # wings, tail
    ]
    parts = [
        (sh.placed(sh.ellipsoid([29.1, 41.3, 24.2], e), t=[0.0, 0.0, 24.9]), 0),
        (sh.placed(sh.ellipsoid([19.9, 19.1, 20.3], e), t=[0.0, 21.4, 60.7]), 2),
        (sh.placed(sh.ellipsoid([9.6, 14.3, 4.9], e), sh.rotation_about([1, 0, 0], -10.0), [0.0, 40.7, 56.3]), 1),
        (sh.placed(sh.lathe(sh.profile_cone(11.3, 0.0, 0.0, 24.1), e), sh.rotation_z_to([0.0, -0.8, 0.6]),
                   [0.0, -33.2, 30.1]), 3),
        (sh.placed(sh.ellipsoid([6.3, 22.1, 12.2], e), sh.rotation_about([1, 0, 0], 12.0), [-25.1, -6.3, 31.4]), 3),
        (sh.placed(sh.ellipsoid([6.1, 21.7, 12.4], e), sh.rotation_about([1, 0, 0], 12.0), [25.3, -5.9, 30.9]), 3),
    ]
    return parts, styles


def _eggbox():
    e = 3.6
    styles = [
        Style((_c(225, 205, 185), _c(175, 150, 125)), "checks", 26.0),  # carton
        Style((_c(235, 220, 200), _c(150, 110, 90)), "bands", 9.0, (1.0, 0.0, 0.2)),  # cups
    ]
    parts = [(sh.placed(sh.grid_box([141.3, 92.7, 31.9], e), t=[0.0, 0.0, 15.95]), 0)]
    for x in (-45.7, 0.0, 45.7):
        for y in (-22.9, 22.9):
            parts.append((sh.placed(sh.ellipsoid([20.3, 19.7, 17.1], e), t=[x, y, 30.3]), 1))
    return parts, styles


def _glue():
    e = 3.4
    styles = [
        Style((_c(250, 250, 245), _c(40, 90, 200)), "bands", 22.0, (0.0, 0.2, 1.0)),  # label
        Style((_c(240, 120, 30), _c(250, 210, 60)), "stripes", 9.0, (0.0, 0.0, 1.0)),  # cap, nozzle
    ]
    body = sh.lathe(sh.profile_cylinder(29.3, 0.0, 121.3, fillet=7.3), e)
    body.vertices = body.vertices * [1.0, 17.9 / 29.3, 1.0]  # elliptic cross-section
    shoulder = sh.lathe(sh.profile_cone(26.1, 11.0, 118.1, 139.7), e)
    shoulder.vertices = shoulder.vertices * [1.0, 16.3 / 26.1, 1.0]
    parts = [
        (body, 0),
        (shoulder, 1),
        (sh.lathe(sh.profile_cone(7.3, 3.1, 136.2, 163.9), e), 1),
        (sh.lathe(sh.profile_cylinder(9.8, 128.3, 141.1, fillet=1.5), e), 1),
    ]
    return parts, styles


def _holepuncher():
    e = 3.4
    styles = [
        Style((_c(30, 30, 35), _c(90, 90, 100)), "checks", 18.0),  # base
        Style((_c(30, 80, 200), _c(20, 40, 120)), "stripes", 14.0, (1.0, 0.3, 0.0)),  # lever
        Style((_c(190, 190, 200), _c(100, 100, 110)), "bands", 8.0, (0.0, 0.0, 1.0)),  # punches, hinge
        Style((_c(220, 50, 40), _c(250, 200, 50)), "spots", 8.0),  # knob, guide
    ]
    parts = [
        (sh.placed(sh.grid_box([118.3, 61.7, 18.9], e), t=[0.0, 0.0, 9.45]), 0),
        (sh.placed(sh.grid_box([98.1, 30.3, 27.2], e), t=[0.7, -12.9, 30.1]), 0),
        (sh.placed(sh.grid_box([108.7, 41.1, 9.3], e), sh.rotation_about([1, 0, 0], 9.0), [0.3, 1.9, 49.8]), 1),
        (sh.lathe(sh.profile_cylinder(9.7, 12.1, 43.3), e), 2),
        (sh.placed(sh.lathe(sh.profile_cylinder(9.7, 12.1, 43.3), e), t=[31.3, 12.7, 0.0]), 2),
        (sh.placed(sh.lathe(sh.profile_cylinder(7.1, -56.2, 56.9), e), sh.rotation_z_to([1, 0, 0]),
                   [0.0, -24.1, 47.3]), 2),
        (sh.placed(sh.ellipsoid([9.6, 9.9, 10.3], e), t=[58.7, -8.1, 30.4]), 3),  # side knob
        (sh.placed(sh.grid_box([22.1, 8.3, 6.1], e), t=[-41.3, 32.7, 21.7]), 3),  # paper guide
    ]
    return parts, styles


_RECIPES = {1: _ape, 5: _can, 6: _cat, 8: _driller, 9: _duck, 10: _eggbox, 11: _glue, 12: _holepuncher}


def _half_turn(axis) -> np.ndarray:
    """(4, 4) half turn about ``axis`` through the origin."""
    S = np.eye(4)
    S[:3, :3] = sh.rotation_about(axis, 180.0).round(12)
    return S


def _canonical(points: np.ndarray, S3: np.ndarray) -> np.ndarray:
    """For each point p pick a fixed one of {p, S3 p} (the same for both), so lookups respect S3."""
    g = np.array([0.8173, 0.4431, 0.3689])
    g = g - S3 @ g  # S3 negates this direction: the two candidates have opposite keys
    key = points @ g
    return np.where((key < 0)[:, None], points @ S3.T, points)


def build_object(obj_id: int | str) -> ProceduralObject:
    """Build the procedural stand-in of a LINEMOD object (deterministic).

    Args:
        obj_id: one of the 8 Occlusion-LINEMOD ids (1, 5, 6, 8, 9, 10, 11, 12) or its name.

    Returns:
        The object in mm, diameter equal to :data:`sspe.data.linemod.DIAMETERS_BOP_MM` (to float32
        rounding), bounding box centred at the origin.

    >>> build_object("duck").name
    'duck'
    """
    oid = linemod.object_id(obj_id)
    if oid not in _RECIPES:
        raise ValueError(f"obj_id: expected one of {OBJECT_IDS} (Occlusion LINEMOD), got {obj_id!r}")
    parts, styles = _RECIPES[oid]()
    mesh = sh.union([p for p, _ in parts])
    part_vertices = np.concatenate([p.vertices for p, _ in parts])
    part_labels = np.concatenate([np.full(len(p.vertices), k) for p, k in parts])
    symmetric = oid in HALF_TURN_SYMMETRIC
    axis = np.array([0.0, 0.0, 1.0])

    scale = linemod.DIAMETERS_BOP_MM[oid] / mesh_diameter(mesh.vertices)
    verts = np.asarray(mesh.vertices) * scale
    part_vertices = part_vertices * scale
    lo, hi = verts.min(axis=0), verts.max(axis=0)
    centre = (lo + hi) / 2
    if symmetric:
        centre = axis * (centre @ axis)  # keep the symmetry axis through the origin
    verts = (verts - centre).astype(np.float32).astype(np.float64)
    part_vertices = part_vertices - centre

    symmetries: list[np.ndarray] = []
    lookup = verts
    if symmetric:
        S = _half_turn(axis)
        symmetries.append(S)
        lookup = _canonical(verts, S[:3, :3])
    _, nearest = cKDTree(part_vertices).query(lookup)
    labels = part_labels[nearest]
    rgb = colorize(verts, labels, styles, seed=1000 + oid, symmetry_axis=axis if symmetric else None)
    colors = np.round(rgb * 255).astype(np.uint8)
    return ProceduralObject(oid, linemod.OBJECT_NAMES[oid], verts, np.asarray(mesh.faces, dtype=np.int64),
                            colors, symmetries)

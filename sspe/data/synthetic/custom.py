"""A user's own object for the synthetic benchmark: a mesh file in, a BOP model out.

:func:`load_custom_object` reads any mesh trimesh reads (PLY, OBJ with MTL and textures, STL, OFF,
GLB, ...) and returns it as a :class:`~sspe.data.synthetic.objects.ProceduralObject` that the
generator renders and writes like the eight stand-ins (:func:`sspe.data.synthetic.generate.generate`
with ``custom=``):

* **Parts**: a file of several meshes (a GLB scene, an OBJ with several groups) is concatenated
  into one, each part in its place. Meshes that are not watertight, hold duplicate faces or
  several parts are rendered as they are; the visible mask comes from the depth test.
  Vertices no face uses are dropped (they are not on the surface, and BOP's diameter and the
  farthest-point keypoints are computed from the model's vertices).
* **Units**: ``units`` (mm, cm or m; the file's numbers times 1, 10 or 1000) or ``diameter_mm`` (the
  mesh scaled so that its diameter, the largest distance between two vertices, is that many mm).
  The diameter after scaling must lie in :data:`DIAMETER_RANGE_MM`.
* **Frame**: centred on its bounding-box centre (BOP's convention), axes as in the file.
* **Colour**: a texture (UV coordinates and an image) is sampled at the vertices after the faces are
  split until no edge is longer than :data:`TEXTURE_EDGE_FRACTION` of the diameter (at most
  :data:`MAX_FACES` faces), so the texture's detail survives as vertex colours; vertex or face
  colours are used as they are; a mesh with neither gets :data:`NEUTRAL_RGB`.
* **Symmetry**: declared, not detected: one of :data:`SYMMETRIES`, written to ``models_info.json``
  as BOP does (``symmetries_discrete`` 4 x 4 transforms, or ``symmetries_continuous`` axes).

Bad input raises :class:`ValueError` naming the file and what is wrong (empty, unreadable, no
faces, a degenerate extent, a diameter outside the range with the options that fix it).
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from sspe.data.synthetic.objects import ProceduralObject, mesh_diameter

__all__ = ["UNITS", "SYMMETRIES", "DIAMETER_RANGE_MM", "NEUTRAL_RGB", "DISTRACTORS", "NAMES_FILE", "load_custom_object",
           "symmetry_entry", "custom_spec", "build_custom", "BenchmarkObjects", "benchmark_objects"]

#: Millimetres per unit of the mesh file (``--mesh-units``).
UNITS = {"mm": 1.0, "cm": 10.0, "m": 1000.0}

#: Declared symmetries (``--symmetry``): none, a half turn about a model axis through the
#: bounding-box centre, or any rotation about z (a body of revolution).
SYMMETRIES = ("none", "half-turn-x", "half-turn-y", "half-turn-z", "continuous-z")

#: Diameters (mm) the benchmark's camera and distances make sense for (LINEMOD's objects: 100-300).
DIAMETER_RANGE_MM = (10.0, 2000.0)

#: Colour of a mesh without texture or colours (a neutral light grey).
NEUTRAL_RGB = (180, 180, 180)

#: A textured mesh's faces are split until no edge is longer than this fraction of its diameter.
TEXTURE_EDGE_FRACTION = 0.02

#: Upper bound on the faces of a mesh after the splitting (render time grows with it).
MAX_FACES = 200_000


def _fail(path: Path, what: str) -> ValueError:
    return ValueError(f"{path}: {what}")


def _read(path: Path):
    """The file as one trimesh.Trimesh (parts concatenated), or ValueError."""
    import trimesh

    if not path.is_file():
        raise _fail(path, "no such mesh file")
    if path.stat().st_size == 0:
        raise _fail(path, "the mesh file is empty")
    try:
        loaded = trimesh.load(str(path), process=False)
    except Exception as err:  # noqa: BLE001 - any reader error is a malformed file
        raise _fail(path, f"cannot read a mesh ({type(err).__name__}: {err})") from None
    if isinstance(loaded, trimesh.Scene):
        geometry = [g for g in loaded.dump() if isinstance(g, trimesh.Trimesh)] if loaded.geometry else []
        if not geometry:
            raise _fail(path, "holds no triangle mesh (no faces)")
        loaded = geometry[0] if len(geometry) == 1 else _concatenate(geometry)
    if not isinstance(loaded, trimesh.Trimesh):
        raise _fail(path, f"holds no triangle mesh (read a {type(loaded).__name__}: no faces)")
    if len(loaded.faces) == 0:
        raise _fail(path, "the mesh has no faces")
    if not np.isfinite(np.asarray(loaded.vertices)).all():
        raise _fail(path, "the mesh has vertices that are not finite numbers")
    return loaded


def _concatenate(meshes: list):
    """Several parts as one mesh with per-vertex colours (textures sampled per part first)."""
    import trimesh

    parts = []
    for m in meshes:
        v, f, c = _vertex_colours(m, edge=None)
        parts.append(trimesh.Trimesh(v, f, vertex_colors=c, process=False))
    return trimesh.util.concatenate(parts)


def _sample_texture(image, uv: np.ndarray) -> np.ndarray:
    """(V, 3) uint8 colours of a PIL texture at (V, 2) UV coordinates (wrapped, bilinear)."""
    tex = np.asarray(image.convert("RGB"), dtype=np.float64)  # (h, w, 3), row 0 at the top
    h, w = tex.shape[:2]
    u = np.mod(uv[:, 0], 1.0) * (w - 1)
    v = (1.0 - np.mod(uv[:, 1], 1.0)) * (h - 1)  # UV's v points up
    x0, y0 = np.floor(u).astype(int), np.floor(v).astype(int)
    x1, y1 = np.minimum(x0 + 1, w - 1), np.minimum(y0 + 1, h - 1)
    fx, fy = (u - x0)[:, None], (v - y0)[:, None]
    top = tex[y0, x0] * (1 - fx) + tex[y0, x1] * fx
    bottom = tex[y1, x0] * (1 - fx) + tex[y1, x1] * fx
    return np.clip(np.round(top * (1 - fy) + bottom * fy), 0, 255).astype(np.uint8)


def _vertex_colours(mesh, edge: float | None) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(vertices, faces, (V, 3) uint8 colours) of a mesh: texture sampled, colours kept, or neutral.

    A textured mesh's faces are first split until every edge is at most ``edge`` (None: not split).
    """
    import trimesh

    vertices = np.asarray(mesh.vertices, np.float64)
    faces = np.asarray(mesh.faces, np.int64)
    visual = mesh.visual
    if isinstance(visual, trimesh.visual.TextureVisuals):
        uv = getattr(visual, "uv", None)
        image = getattr(visual.material, "image", None) if visual.material is not None else None
        if image is None:
            image = getattr(visual.material, "baseColorTexture", None)
        if uv is not None and len(uv) == len(vertices) and image is not None:
            uv = np.asarray(uv, np.float64)
            if edge is not None:
                vertices, faces, uv = _split(vertices, faces, uv, edge)
            return vertices, faces, _sample_texture(image, uv)
        colour = getattr(visual.material, "main_color", None) if visual.material is not None else None
        if colour is not None:  # a material colour without an image
            return vertices, faces, np.tile(np.asarray(colour, np.uint8)[:3], (len(vertices), 1))
    if isinstance(visual, trimesh.visual.ColorVisuals) and visual.kind in ("vertex", "face"):
        return vertices, faces, np.asarray(visual.vertex_colors, np.uint8)[:, :3]
    return vertices, faces, np.tile(np.asarray(NEUTRAL_RGB, np.uint8), (len(vertices), 1))


def _split(vertices: np.ndarray, faces: np.ndarray, uv: np.ndarray, edge: float):
    """Split every face in four (UVs interpolated) until no edge exceeds ``edge`` or MAX_FACES is near."""
    import trimesh

    while len(faces) * 4 <= MAX_FACES:
        tri = vertices[faces]  # (F, 3, 3)
        longest = np.linalg.norm(tri - np.roll(tri, 1, axis=1), axis=2).max()
        if longest <= edge:
            break
        vertices, faces, attrs = trimesh.remesh.subdivide(vertices, faces, vertex_attributes={"uv": uv})
        uv = np.asarray(attrs["uv"], np.float64)
    return vertices, faces, uv


def symmetry_entry(symmetry: str) -> dict:
    """The ``models_info.json`` keys of a declared symmetry (:data:`SYMMETRIES`), BOP's format."""
    if symmetry not in SYMMETRIES:
        raise ValueError(f"symmetry: expected one of {SYMMETRIES}, got {symmetry!r}")
    if symmetry == "none":
        return {}
    if symmetry == "continuous-z":
        return {"symmetries_continuous": [{"axis": [0.0, 0.0, 1.0], "offset": [0.0, 0.0, 0.0]}]}
    k = "xyz".index(symmetry[-1])
    S = -np.eye(4)
    S[k, k], S[3, 3] = 1.0, 1.0  # a half turn about axis k
    return {"symmetries_discrete": [[float(x) + 0.0 for x in S.reshape(-1)]]}


def load_custom_object(path: str | Path, *, name: str | None = None, obj_id: int = 1, units: str = "mm",
                       diameter_mm: float | None = None, symmetry: str = "none") -> ProceduralObject:
    """Read a mesh file as the benchmark's object (module docstring).

    Args:
        path: the mesh file.
        name: the object's name (default the file's stem, lower case).
        obj_id: its BOP object id (a positive int).
        units: of the file's coordinates, a key of :data:`UNITS`; ignored with ``diameter_mm``.
        diameter_mm: scale the mesh to this diameter instead.
        symmetry: one of :data:`SYMMETRIES`.

    Returns:
        The object: vertices (V, 3) float64 mm (float32-representable, as stored), faces, (V, 3) uint8
        colours; ``symmetries`` holds a discrete symmetry's transform (a continuous one is only in
        :func:`symmetry_entry`).

    Raises:
        ValueError: bad arguments, or a file that is not a usable mesh (the message names it).
    """
    path = Path(path)
    if units not in UNITS:
        raise ValueError(f"units: expected one of {sorted(UNITS)}, got {units!r}")
    if symmetry not in SYMMETRIES:
        raise ValueError(f"symmetry: expected one of {SYMMETRIES}, got {symmetry!r}")
    if isinstance(obj_id, bool) or not isinstance(obj_id, (int, np.integer)) or obj_id < 1:
        raise ValueError(f"obj_id: expected a positive integer, got {obj_id!r}")
    if diameter_mm is not None and not (isinstance(diameter_mm, (int, float)) and math.isfinite(diameter_mm)
                                        and diameter_mm > 0):
        raise ValueError(f"diameter_mm: expected a positive number, got {diameter_mm!r}")
    name = (name if name is not None else path.stem).strip()
    if not name or any(c.isspace() for c in name) or name.isdigit():
        raise ValueError(f"name: expected a word that is not a number (it names the object on command lines), "
                         f"got {name!r}")
    import trimesh

    mesh = _read(path)
    used = np.unique(np.asarray(mesh.faces).reshape(-1))
    vertices, faces, colours = _vertex_colours(mesh, edge=None)
    if len(used) < len(vertices):  # drop vertices no face uses
        remap = np.full(len(vertices), -1, np.int64)
        remap[used] = np.arange(len(used))
        vertices, faces, colours = vertices[used], remap[faces], colours[used]
    extent = vertices.max(axis=0) - vertices.min(axis=0)
    if len(vertices) < 4 or np.sort(extent)[1] <= 1e-9 * max(float(extent.max()), 1e-300):
        raise _fail(path, f"degenerate extent {extent.tolist()} (the mesh is a point or a line)")
    try:
        diameter = mesh_diameter(vertices)
    except Exception:  # noqa: BLE001 - a flat mesh has no 3D convex hull
        diameter = float(np.linalg.norm(extent))
    scale = UNITS[units] if diameter_mm is None else float(diameter_mm) / diameter
    lo_d, hi_d = DIAMETER_RANGE_MM
    if not lo_d <= diameter * scale <= hi_d:
        how = (f"--diameter-mm {diameter_mm:g}" if diameter_mm is not None
               else f"--mesh-units {units} (its diameter is {diameter:.6g} file units)")
        raise _fail(path, f"a diameter of {diameter * scale:.6g} mm with {how}, outside {lo_d:g}-{hi_d:g} mm; "
                          "pass --mesh-units mm|cm|m for the file's units or --diameter-mm D to scale it")
    vertices = vertices * scale
    if isinstance(mesh.visual, trimesh.visual.TextureVisuals):  # split the faces at the final scale
        textured = trimesh.Trimesh(vertices, faces, process=False)
        uv = np.asarray(mesh.visual.uv, np.float64)[used] if len(used) < len(mesh.vertices) else mesh.visual.uv
        textured.visual = trimesh.visual.TextureVisuals(uv=uv, material=mesh.visual.material)
        vertices, faces, colours = _vertex_colours(textured, edge=TEXTURE_EDGE_FRACTION * diameter * scale)
    lo, hi = vertices.min(axis=0), vertices.max(axis=0)
    vertices = (vertices - (lo + hi) / 2).astype(np.float32).astype(np.float64)
    declared = symmetry_entry(symmetry)
    discrete = [np.array(S, np.float64).reshape(4, 4) for S in declared.get("symmetries_discrete", [])]
    return ProceduralObject(int(obj_id), name, vertices, np.asarray(faces, np.int64), colours, discrete,
                            declared.get("symmetries_continuous", []), source=f"from {path.name}")


# --------------------------------------------------------------------------- the benchmark's objects
#: Internal ids of the eight stand-ins when they are a custom benchmark's distractors (rendered,
#: never annotated; their models go to ``<out>/distractors/``, not to BOP's ``models/``).
DISTRACTOR_ID_OFFSET = 1000

#: The distances of the benchmark's views suit LINEMOD-sized objects; a custom object's own
#: distances are multiplied by its diameter over this one (mm, the eight stand-ins' mean diameter).
REFERENCE_DIAMETER_MM = 170.0


def custom_spec(mesh: str | Path, *, name: str | None = None, obj_id: int = 1, units: str = "mm",
                diameter_mm: float | None = None, symmetry: str = "none") -> dict:
    """The recorded settings of a custom benchmark's object (checked by loading the mesh now).

    Returns:
        ``{"mesh": absolute path, "mesh_sha256", "name", "obj_id", "units", "diameter_mm", "symmetry"}``,
        what ``.config.json`` records (a resumed run must give the same) and
        :func:`build_custom` rebuilds the object from.
    """
    from sspe.provenance import sha256_file

    obj = load_custom_object(mesh, name=name, obj_id=obj_id, units=units, diameter_mm=diameter_mm,
                             symmetry=symmetry)
    path = Path(mesh).resolve()
    return {"mesh": str(path), "mesh_sha256": sha256_file(path), "name": obj.name, "obj_id": obj.obj_id,
            "units": units, "diameter_mm": None if diameter_mm is None else float(diameter_mm),
            "symmetry": symmetry}


def build_custom(spec: dict) -> ProceduralObject:
    """The object of a :func:`custom_spec` (ValueError if its mesh file changed since)."""
    from sspe.provenance import sha256_file

    path = Path(spec["mesh"])
    if not path.is_file():
        raise ValueError(f"{path}: the custom object's mesh file is gone")
    if sha256_file(path) != spec["mesh_sha256"]:
        raise ValueError(f"{path}: the mesh file changed since this benchmark was started; choose another --out")
    return load_custom_object(path, name=spec["name"], obj_id=spec["obj_id"], units=spec["units"],
                              diameter_mm=spec["diameter_mm"], symmetry=spec["symmetry"])


#: Folder of a custom benchmark's distractor models (not BOP's ``models/``: never annotated).
DISTRACTORS = "distractors"

#: A custom benchmark's names file (``models/names.json``, ``{"id": "name"}``), which the command
#: lines read to accept ``--object NAME`` (:func:`sspe.data.bop_files.object_names`).
NAMES_FILE = "names.json"


@dataclass(frozen=True)
class BenchmarkObjects:
    """The objects of a synthetic benchmark.

    Attributes:
        targets: the annotated object ids (models in ``models/``).
        names: id -> name of the targets.
        distractors: ids of objects rendered but never annotated (models in :data:`DISTRACTORS`).
        custom: the :func:`custom_spec` of a custom benchmark (None: the eight stand-ins).
    """

    targets: tuple[int, ...]
    names: dict
    distractors: tuple[int, ...] = ()
    custom: dict | None = None

    def model_path(self, oid: int) -> str:
        """The model file of ``oid``, relative to the output root."""
        return f"{DISTRACTORS if oid in self.distractors else 'models'}/obj_{oid:06d}.ply"

    def model_files(self) -> list[str]:
        """Every model-side file the generator writes, relative to the output root."""
        files = [self.model_path(oid) for oid in self.targets] + ["models/models_info.json"]
        if self.distractors:
            files += [self.model_path(oid) for oid in self.distractors] + [f"{DISTRACTORS}/models_info.json"]
        if self.custom is not None:
            files.append(f"models/{NAMES_FILE}")
        return files

    def build(self) -> tuple[list[ProceduralObject], list[ProceduralObject]]:
        """The target and distractor objects, built (a custom object from its mesh file)."""
        from sspe.data.synthetic.objects import build_object

        if self.custom is None:
            return [build_object(oid) for oid in self.targets], []
        distractors = [dataclasses.replace(build_object(oid - DISTRACTOR_ID_OFFSET), obj_id=oid)
                       for oid in self.distractors]
        return [build_custom(self.custom)], distractors


def benchmark_objects(custom: dict | None) -> BenchmarkObjects:
    """The eight stand-ins (``custom`` None), or a custom object with the stand-ins as distractors."""
    from sspe.data.linemod import OBJECT_NAMES
    from sspe.data.synthetic.objects import OBJECT_IDS

    if custom is None:
        return BenchmarkObjects(tuple(OBJECT_IDS), {oid: OBJECT_NAMES[oid] for oid in OBJECT_IDS})
    return BenchmarkObjects((int(custom["obj_id"]),), {int(custom["obj_id"]): custom["name"]},
                            tuple(DISTRACTOR_ID_OFFSET + oid for oid in OBJECT_IDS), custom)

"""Mesh files written by the tests themselves, in several formats (no file is downloaded).

* :func:`textured_obj`: a 120 x 80 x 60 mm box as OBJ + MTL + PNG texture (each face a colour of its
  own: its texture region), UVs per face corner.
* :func:`coloured_ply`: a cylinder with vertex colours (red top half, blue bottom half) plus a loose,
  open quad (not watertight), a duplicated face and two vertices no face uses, in mm.
* :func:`stl_in_metres`: an asymmetric "L" bracket 0.15 m across, as binary STL (no colour).
"""

from __future__ import annotations

from pathlib import Path

import cv2
import numpy as np

#: The colour of each box face in :func:`textured_obj`'s texture (RGB), in the order of ``_BOX_FACES``.
FACE_COLOURS = [(230, 40, 40), (40, 200, 40), (40, 40, 230), (230, 230, 40), (40, 220, 220), (220, 40, 220)]

# (normal axis, sign) of the six faces; each face gets the texture cell k of a 3 x 2 grid
_BOX_FACES = [(0, 1), (0, -1), (1, 1), (1, -1), (2, 1), (2, -1)]


def textured_obj(folder: Path, size=(120.0, 80.0, 60.0)) -> Path:
    """Write ``box.obj``, ``box.mtl`` and ``box.png`` into ``folder``; returns the OBJ's path."""
    folder.mkdir(parents=True, exist_ok=True)
    cell = 32
    tex = np.zeros((2 * cell, 3 * cell, 3), np.uint8)
    for k, rgb in enumerate(FACE_COLOURS):
        r, c = divmod(k, 3)
        tex[r * cell:(r + 1) * cell, c * cell:(c + 1) * cell] = rgb
    cv2.imwrite(str(folder / "box.png"), tex[..., ::-1])
    (folder / "box.mtl").write_text("newmtl boxmat\nKa 1 1 1\nKd 1 1 1\nmap_Kd box.png\n")
    half = np.asarray(size) / 2
    lines = ["mtllib box.mtl", "o box", "usemtl boxmat"]
    v_count = 0
    faces = []
    for k, (axis, sign) in enumerate(_BOX_FACES):
        u_axis, v_axis = [a for a in range(3) if a != axis]
        corners = []
        for du, dv in ((-1, -1), (1, -1), (1, 1), (-1, 1)):
            p = np.zeros(3)
            p[axis], p[u_axis], p[v_axis] = sign * half[axis], du * half[u_axis], dv * half[v_axis]
            corners.append(p)
        if np.dot(np.cross(corners[1] - corners[0], corners[2] - corners[0]), np.eye(3)[axis] * sign) < 0:
            corners = corners[::-1]
        r, c = divmod(k, 3)
        # UV cell k, inset by a quarter cell so that bilinear sampling stays inside the face's colour
        u0, u1 = (c + 0.25) / 3, (c + 0.75) / 3
        v0, v1 = 1 - (r + 0.75) / 2, 1 - (r + 0.25) / 2
        for p, (u, v) in zip(corners, ((u0, v0), (u1, v0), (u1, v1), (u0, v1))):
            lines.append(f"v {p[0]:.6f} {p[1]:.6f} {p[2]:.6f}")
            lines.append(f"vt {u:.6f} {v:.6f}")
        a = v_count + 1
        faces += [f"f {a}/{a} {a + 1}/{a + 1} {a + 2}/{a + 2}", f"f {a}/{a} {a + 2}/{a + 2} {a + 3}/{a + 3}"]
        v_count += 4
    path = folder / "box.obj"
    path.write_text("\n".join(lines + faces) + "\n")
    return path


def coloured_ply(folder: Path) -> Path:
    """Write ``cylinder.ply`` (ASCII, vertex colours, a loose open quad, a duplicate face, unused vertices)."""
    import trimesh

    folder.mkdir(parents=True, exist_ok=True)
    cyl = trimesh.creation.cylinder(radius=40.0, height=100.0, sections=24)
    v = np.asarray(cyl.vertices)
    f = np.asarray(cyl.faces)
    colours = np.where((v[:, 2] > 0)[:, None], [[220, 30, 30]], [[30, 30, 220]]).astype(np.uint8)
    quad_v = np.array([[50.0, -10, -20], [70, -10, -20], [70, 10, 20], [50, 10, 20]])  # a flap beside it
    quad_f = np.array([[0, 1, 2], [0, 2, 3]]) + len(v)
    unused = np.array([[500.0, 500, 500], [-500, -500, -500]])  # far away: they must not count
    vertices = np.concatenate([v, quad_v, unused])
    faces = np.concatenate([f, quad_f, f[:1]])  # the first face twice
    colours = np.concatenate([colours, np.full((4, 3), 200, np.uint8), np.zeros((2, 3), np.uint8)])
    lines = ["ply", "format ascii 1.0", f"element vertex {len(vertices)}", "property float x", "property float y",
             "property float z", "property uchar red", "property uchar green", "property uchar blue",
             f"element face {len(faces)}", "property list uchar int vertex_indices", "end_header"]
    lines += [f"{x:.6f} {y:.6f} {z:.6f} {r} {g} {b}" for (x, y, z), (r, g, b) in zip(vertices, colours)]
    lines += [f"3 {a} {b} {c}" for a, b, c in faces]
    path = folder / "cylinder.ply"
    path.write_text("\n".join(lines) + "\n")
    return path


def stl_in_metres(folder: Path) -> Path:
    """Write ``bracket.stl``: two boxes forming an L, 0.15 m on its long side, in metres."""
    import trimesh

    folder.mkdir(parents=True, exist_ok=True)
    a = trimesh.creation.box((0.15, 0.03, 0.04))
    b = trimesh.creation.box((0.03, 0.09, 0.04))
    b.apply_translation((0.06, 0.06, 0.0))
    path = folder / "bracket.stl"
    trimesh.util.concatenate([a, b]).export(str(path))
    return path

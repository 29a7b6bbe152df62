"""Generate the synthetic LINEMOD-like benchmark in BOP format.

    python data_scripts/make_synthetic.py --preset {tiny,cpu,paper} --out data/synth/<preset> [--workers N] [--seed S]
        [--verify] [--camera fx,fy,cx,cy,W,H | --camera camera.json]

--camera renders with another camera than LINEMOD's (pixels; or a BOP camera.json with fx, fy, cx, cy,
width, height), recorded in camera.json and every scene_camera.json; the view distances follow the focal
length, so the objects keep their size in pixels (sspe.data.synthetic.camera).

Your own object: the same splits for one object from a mesh file (PLY, OBJ + MTL + textures, STL, OFF,
GLB, ... whatever trimesh reads), the eight stand-ins as unannotated distractors and occluders:

    python data_scripts/make_synthetic.py --preset tiny --mesh PATH --out DIR [--name NAME] [--object-id 1]
        [--mesh-units {mm,cm,m} | --diameter-mm D] [--symmetry none|half-turn-z|...]

(sspe.data.synthetic.custom: units, colours, symmetries). Train on it with
``python -m sspe.train ... --data DIR --object NAME``.

Deterministic (same preset and seed give the same files whatever --workers), resumable (rerun after
an interruption to finish), and a no-op on a complete output; --verify checks every file of a complete
output against the sizes and sha256 digests in its .complete and makes again what differs. One process
at a time writes an output. Exit status 2 on a bad argument or file (one line naming it). See
sspe.data.synthetic.generate.
"""

import argparse
import os
import sys

from sspe import cli
from sspe.data.synthetic.camera import camera_spec
from sspe.data.synthetic.custom import SYMMETRIES, UNITS, custom_spec
from sspe.data.synthetic.generate import generate
from sspe.provenance import read_json
from sspe.scale.data import PRESETS


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(prog="make_synthetic.py", description=__doc__.splitlines()[0])
    parser.add_argument("--preset", choices=sorted(PRESETS), default="tiny")
    parser.add_argument("--out", required=True, help="output root, e.g. data/synth/cpu")
    parser.add_argument("--workers", type=cli.workers, default=min(2, os.cpu_count() or 1))
    parser.add_argument("--seed", type=cli.seed, default=0)
    parser.add_argument("--camera", default=None,
                        help="fx,fy,cx,cy,W,H (pixels) or a BOP camera.json (default: LINEMOD's, 640 x 480)")
    parser.add_argument("--backend", choices=("auto", "gl", "numpy"), default="auto")
    parser.add_argument("--no-progress", action="store_true", help="hide the progress bar")
    parser.add_argument("--verify", action="store_true",
                        help="check every file of a complete output (size, sha256) and make again what differs")
    own = parser.add_argument_group("your own object (a benchmark of one object from a mesh file)")
    own.add_argument("--mesh", default=None, help="mesh file of the object (PLY, OBJ, STL, OFF, GLB, ...)")
    own.add_argument("--name", default=None, help="its name on command lines (default: the file's stem)")
    own.add_argument("--object-id", type=cli.int_in(1, 999999), default=1, help="its BOP object id (default 1)")
    own.add_argument("--mesh-units", choices=sorted(UNITS), default="mm", help="units of the file (default mm)")
    own.add_argument("--diameter-mm", type=cli.float_in(0, open_low=True), default=None,
                     help="scale the mesh to this diameter in mm instead of --mesh-units")
    own.add_argument("--symmetry", choices=SYMMETRIES, default="none",
                     help="declared symmetry, written to models_info.json as BOP does (default none)")
    args = parser.parse_args(argv)
    if args.mesh is None and (args.name is not None or args.diameter_mm is not None or args.symmetry != "none"
                              or args.object_id != 1 or args.mesh_units != "mm"):
        parser.error("--name, --object-id, --mesh-units, --diameter-mm and --symmetry describe --mesh; give --mesh")
    return cli.run(parser.prog, _generate, args)


def _generate(args) -> int:
    custom = None if args.mesh is None else custom_spec(
        args.mesh, name=args.name, obj_id=args.object_id, units=args.mesh_units, diameter_mm=args.diameter_mm,
        symmetry=args.symmetry)
    camera = args.camera
    if camera is not None and camera.endswith(".json"):
        camera = camera_spec(read_json(camera, f"--camera: camera file {camera} does not exist"))
    summary = generate(args.out, args.preset, seed=args.seed, workers=args.workers, backend=args.backend,
                       progress=not args.no_progress, verify=args.verify, custom=custom, camera=camera)
    print(f"{'split':10s} {'images':>7s} {'instances':>9s} {'objects':>7s} {'visib_fract':>11s} {'visib<0.7':>9s}")
    for split, s in summary["splits"].items():
        visib = "-" if s["mean_visib_fract"] is None else f"{s['mean_visib_fract']:.3f}"
        print(f"{split:10s} {s['images']:7d} {s['instances']:9d} {len(s['objects']):7d} {visib:>11s} "
              f"{s['occluded_instances']:9d}")
    for phase, t in summary["timing"].items():
        print(f"{phase:20s} {t['images']:6d} images {t['seconds']:8.2f} s {t['images_per_second']:7.1f} img/s")
    print(f"{summary['seconds']:.1f} s; summary in {os.path.join(args.out, '.complete')}")
    return 0


if __name__ == "__main__":
    sys.exit(main())

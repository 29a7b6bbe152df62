"""Generate the synthetic LINEMOD-like benchmark in BOP format: deterministic, resumable, parallel.

The embedded default dataset of the companion (the paper's Sec. 3.2 data recipe, rendered offline):

========== ========================= ===========================================================
split      scene ids                 images
========== ========================= ===========================================================
train      1, 5, 6, 8, 9, 10, 11, 12 single-object renders of that object (rgb as jpg, q 95)
train      0                         multi-object cut-and-paste composites, all instances annotated
test_lm    1, 5, ..., 12             LINEMOD-like: that object annotated, mild clutter (png)
test_lmo   2                         Occlusion-LINEMOD-like: all eight objects annotated (png)
========== ========================= ===========================================================

Your own object (``custom``, :mod:`sspe.data.synthetic.custom`): the same splits for that one object
(scene = its id), the eight stand-ins rendered as unannotated distractors and occluders: every
composite shows it with two to five of them, the ``test_lmo`` scenes stand it among all eight; only
it is annotated, and only its model is in ``models/`` (theirs in ``distractors/``). Its view
distances scale with its diameter (:data:`~sspe.data.synthetic.custom.REFERENCE_DIAMETER_MM`).

The camera is LINEMOD's at 640 x 480 unless ``camera`` names another (:mod:`sspe.data.synthetic.camera`:
recorded in ``camera.json`` and ``scene_camera.json``, view distances scaled by its focal length).

Training rgb is jpg at quality 95 (as BOP's ``train_pbr``; 3-4x smaller and faster to write), test rgb
png (lossless, as BOP's LINEMOD test images), so evaluation sees no compression artefacts.

Determinism: image ``(split, scene, im)`` draws everything from
``SeedSequence([seed, split code, scene, im])``, so the files do not depend on ``workers`` or on the
order in which images are made. They do depend on the renderer backend (GL and numpy differ in a few
edge pixels); each image is made by one backend, so its annotations always match it.

Resume: an image is done when its shard (or scene-file entry) and all its files exist; a run redoes
only missing images, reassembles the scene files, and writes ``<out>/.complete`` (the summary) as its
very last step. The models are rebuilt on every resume and rewritten where the files differ.

Integrity: ``.complete`` lists every file written with its size and sha256 (``files``). A complete
output is left untouched, unless ``verify``: then every file is checked against that list and those
that differ or are missing are made again (an image's files with its image, a scene file with its
scene). One process at a time writes an output (:func:`sspe.rundir.claim_folder`).
"""

from __future__ import annotations

import dataclasses
import multiprocessing as mp
import os
import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from sspe.data.linemod import LMO_TEST_SCENE
from sspe.data.synthetic import writer
from sspe.data.synthetic.camera import LINEMOD_CAMERA, camera_K, camera_spec, focal_scale
from sspe.data.synthetic.custom import DISTRACTORS, REFERENCE_DIAMETER_MM, BenchmarkObjects, benchmark_objects
from sspe.data.synthetic.objects import OBJECT_IDS, mesh_diameter
from sspe.scale.data import SynthPreset, synth_preset
from sspe.provenance import read_json, sha256_file
from sspe.cli import worker_signals
from sspe.errors import UserError
from sspe.rundir import LOCK_NAME, TEMPORARY, claim_folder, clean_temporaries

SPLITS = ("train", "test_lm", "test_lmo")
SPLIT_CODES = {"train": 1, "test_lm": 2, "test_lmo": 3}
COMPOSITE_SCENE = 0
FORMAT_VERSION = 1
_STATE: dict = {}


@dataclass(frozen=True)
class Job:
    """One image to make: where it goes and what kind of image it is."""

    split: str
    scene_id: int
    im_id: int
    kind: str
    obj_id: int | None

    @property
    def rgb_ext(self) -> str:
        return ".jpg" if self.split == "train" else ".png"


def phases(preset: SynthPreset,
           targets: tuple[int, ...] = OBJECT_IDS) -> list[tuple[str, str, list[tuple[int, int | None, int]]]]:
    """(split, kind, [(scene_id, obj_id, n_images), ...]) in generation order; ``targets``: the
    annotated objects (the eight stand-ins, or a custom benchmark's object)."""
    return [
        ("train", "single", [(oid, oid, preset.train_per_object) for oid in targets]),
        ("train", "composite", [(COMPOSITE_SCENE, None, preset.train_composites)]),
        ("test_lm", "lm", [(oid, oid, preset.test_lm_per_object) for oid in targets]),
        ("test_lmo", "lmo", [(LMO_TEST_SCENE, None, preset.test_lmo)]),
    ]


def image_rng(seed: int, split: str, scene_id: int, im_id: int) -> np.random.Generator:
    """The random generator of one image (independent of every other image)."""
    return np.random.default_rng(np.random.SeedSequence([int(seed), SPLIT_CODES[split], int(scene_id), int(im_id)]))


# --------------------------------------------------------------------------- workers
def _init_worker(out: str, backend: str, single_thread: bool) -> None:
    """Load models, backgrounds and a renderer (its own GL context) into this process, which ends with
    the generator (:func:`sspe.cli.worker_signals`). A failure is kept and raised by the first job: a
    ``Pool`` would restart a failing initializer forever."""
    worker_signals()
    try:
        _load_state(out, backend, single_thread)
    except Exception as err:  # noqa: BLE001 - re-raised in _run_job
        _STATE.clear()
        _STATE["error"] = err


def _load_state(out: str, backend: str, single_thread: bool) -> None:
    import cv2

    from sspe.data.synthetic.backgrounds import BackgroundBank, load_sources
    from sspe.data.synthetic.render import Renderer, RenderMesh
    from sspe.data.synthetic.scenes import SceneMaker

    if single_thread:  # one process per core: keep llvmpipe and OpenCV from oversubscribing
        os.environ["LP_NUM_THREADS"] = "1"
        cv2.setNumThreads(1)
    objects, camera = benchmark_objects(_recorded(Path(out), "object")), _recorded(Path(out), "camera")
    W, H = (camera or LINEMOD_CAMERA)["width"], (camera or LINEMOD_CAMERA)["height"]
    vertices, meshes = {}, {}
    for oid in objects.targets + objects.distractors:
        v, f, c = writer.read_ply(Path(out) / objects.model_path(oid))
        vertices[oid], meshes[oid] = v, RenderMesh.from_arrays(v, f, c)
    renderer = Renderer(meshes, W, H, backend=backend)
    sources = load_sources()
    banks = {"train": BackgroundBank(False, W, H, sources=sources), "test": BackgroundBank(True, W, H, sources=sources)}
    scale = {oid: mesh_diameter(vertices[oid]) / REFERENCE_DIAMETER_MM for oid in objects.targets} \
        if objects.custom else None
    _STATE.update(out=Path(out), renderer=renderer,
                  maker=SceneMaker(renderer, vertices, camera_K(camera), banks, annotated=objects.targets,
                                   distance_scale=scale, focal_scale=focal_scale(camera)))


def _run_job(args: tuple[Job, int]) -> tuple[Job, list[float], str]:
    """Make and write one image; returns the job, its visib_fracts and the backend used."""
    job, seed = args
    if "error" in _STATE:
        raise RuntimeError(f"worker set-up failed: {_STATE['error']}") from _STATE["error"]
    rng = image_rng(seed, job.split, job.scene_id, job.im_id)
    record = _STATE["maker"].make(job.kind, rng, job.obj_id)
    scene_dir = _STATE["out"] / job.split / f"{job.scene_id:06d}"
    writer.write_image(scene_dir, job.im_id, record, job.rgb_ext)
    return job, [i["visib_fract"] for i in record.info], _STATE["renderer"].backend


def _recorded(out: Path, key: str) -> dict | None:
    """What ``<out>/.config.json`` records as ``key``: the custom ``"object"`` (None: the eight
    stand-ins) or the ``"camera"`` (None: LINEMOD's)."""
    return read_json(out / ".config.json", f"missing {out / '.config.json'}").get(key)


def _ready(_: int) -> int:
    time.sleep(0.2)  # lets every worker finish its initializer before timing starts
    return os.getpid()


# --------------------------------------------------------------------------- bookkeeping
def _listing(folder: Path) -> set[str]:
    return set(os.listdir(folder)) if folder.is_dir() else set()


def _todo(out: Path, split: str, kind: str, scene_id: int, obj_id, n: int) -> tuple[list[Job], bool]:
    """Jobs of one scene still to make, and whether its scene files must be (re)written."""
    scene_dir = out / split / f"{scene_id:06d}"
    scene_records = writer.read_scene(scene_dir)
    shards = writer.read_shards(scene_dir)
    records = {**scene_records, **shards}
    present = {sub: _listing(scene_dir / sub) for sub in ("rgb", "depth", "mask", "mask_visib")}
    jobs = []
    ext = Job(split, scene_id, 0, kind, obj_id).rgb_ext
    for im in range(n):
        rec = records.get(im)
        done = rec is not None and all(
            p.name in present[p.parent.name] for p in writer.image_files(scene_dir, im, len(rec["gt"]), ext))
        if not done:
            jobs.append(Job(split, scene_id, im, kind, obj_id))
    stale = bool(jobs) or bool(shards) or set(scene_records) != set(range(n))
    return jobs, stale


def _write_models(out: Path, objects: BenchmarkObjects) -> list[str]:
    """Build the models and write those whose files differ from what is on disk (or are missing)."""
    targets, distractors = objects.build()
    written = writer.write_models(out, targets, only_differing=True)
    if distractors:
        written += writer.write_models(out, distractors, only_differing=True, folder=DISTRACTORS)
    if objects.custom:
        written += writer.write_names(out, objects.names, only_differing=True)
    return written


def manifest(out: str | os.PathLike, preset: SynthPreset, objects: BenchmarkObjects | None = None) -> dict[str, list]:
    """``{path relative to out: [size in bytes, sha256]}`` of every file the generator wrote there
    (models, ``camera.json``, scene files, and each annotated image's rgb, depth and masks)."""
    out = Path(out)
    objects = objects or benchmark_objects(None)
    paths = objects.model_files() + ["camera.json"]
    for split, kind, scenes in phases(preset, objects.targets):
        for scene_id, obj_id, n in scenes:
            if n == 0:
                continue  # a scene without images has no files
            scene_dir = out / split / f"{scene_id:06d}"
            ext = Job(split, scene_id, 0, kind, obj_id).rgb_ext
            paths += [f"{split}/{scene_id:06d}/{name}" for name in writer.SCENE_FILES]
            for im, rec in sorted(writer.read_scene(scene_dir).items()):
                paths += [p.relative_to(out).as_posix() for p in writer.image_files(scene_dir, im, len(rec["gt"]), ext)]
    return {rel: [(out / rel).stat().st_size, sha256_file(out / rel)] for rel in paths}


def verify_files(out: str | os.PathLike, files: dict) -> list[tuple[str, str]]:
    """The files of a :func:`manifest` that differ on disk: ``[(relative path, what differs)]``."""
    out, bad = Path(out), []
    for rel, (size, digest) in files.items():
        path = out / rel
        if not path.is_file():
            bad.append((rel, "missing"))
        elif path.stat().st_size != size:
            bad.append((rel, f"{path.stat().st_size} bytes, expected {size}"))
        elif sha256_file(path) != digest:
            bad.append((rel, "sha256 differs"))
    return bad


def _check_config(out: Path, preset: SynthPreset, seed: int, custom: dict | None = None,
                  camera: dict | None = None) -> None:
    config = {"format": FORMAT_VERSION, "preset": dataclasses.asdict(preset), "seed": int(seed)}
    if custom is not None:
        config["object"] = custom
    if camera is not None:  # LINEMOD's is not recorded: benchmarks made before --camera resume as they are
        config["camera"] = camera
    path = out / ".config.json"
    if path.is_file():
        old = read_json(path, f"missing {path}")
        if old != config:
            raise ValueError(f"{out} holds a synthetic benchmark made with {old}, not {config}; "
                             "choose another --out or delete it")
    else:
        _check_ours(out)
        writer.atomic_write_json(path, config)


def _check_ours(out: Path) -> None:
    """Refuse a folder with more than a lock and temporaries but no ``.config.json`` (written first):
    not ours (another dataset, any BOP folder), it would lose its ``models/`` and ``camera.json``."""
    foreign = [] if not out.is_dir() or (out / ".config.json").is_file() else sorted(
        p.name for p in out.iterdir() if p.name != LOCK_NAME and not TEMPORARY.match(p.name))
    if foreign:
        shown = ", ".join(foreign[:5]) + (", ..." if len(foreign) > 5 else "")
        raise UserError(f"--out {out} already holds files that the generator did not write ({shown}; no .config.json): "
                        "choose a new or empty folder")


def summarize(out: str | os.PathLike, preset: SynthPreset, objects: BenchmarkObjects | None = None) -> dict:
    """Per-split statistics of a generated output (images, instances, objects, mean visib_fract)."""
    out = Path(out)
    objects = objects or benchmark_objects(None)
    splits = {}
    for split, kind, scenes in phases(preset, objects.targets):
        s = splits.setdefault(split, {"images": 0, "instances": 0, "objects": set(), "visib": [], "scenes": {}})
        for scene_id, obj_id, _ in scenes:
            records = writer.read_scene(out / split / f"{scene_id:06d}")
            s["images"] += len(records)
            for rec in records.values():
                s["instances"] += len(rec["gt"])
                s["objects"].update(g["obj_id"] for g in rec["gt"])
                s["visib"] += [i["visib_fract"] for i in rec["info"]]
            what = "composites" if kind == "composite" else "all objects" if kind == "lmo" else objects.names[obj_id]
            s["scenes"][str(scene_id)] = f"{kind}: {what}"
    for s in splits.values():
        visib = s.pop("visib")
        s["objects"] = sorted(s["objects"])
        s["mean_visib_fract"] = float(np.mean(visib)) if visib else None
        s["occluded_instances"] = int(np.sum(np.asarray(visib) < 0.7))
    return splits


# --------------------------------------------------------------------------- main entry
def generate(out: str | os.PathLike, preset: str | SynthPreset = "tiny", seed: int = 0, workers: int = 1,
             backend: str = "auto", progress: bool = True, log=print, verify: bool = False,
             custom: dict | None = None, camera: str | dict | None = None) -> dict:
    """Generate (or finish, or repair) the synthetic benchmark in ``out``.

    Args:
        out: output root (created).
        preset: ``"tiny"``, ``"cpu"``, ``"paper"`` or a :class:`SynthPreset`.
        seed: dataset seed.
        workers: processes; 1 renders in this process, more use spawned workers, each with its own GL
            context.
        backend: renderer backend, ``"auto"``, ``"gl"`` or ``"numpy"``.
        progress: show a tqdm bar.
        log: callable for one-line messages.
        verify: on a complete output, check every file against the sizes and sha256 digests of
            ``.complete`` and make again what differs (see the module docstring).
        custom: a user's object (:func:`sspe.data.synthetic.custom.custom_spec`): the benchmark of that
            one object, the eight stand-ins as unannotated distractors and occluders (module docstring).
        camera: ``"fx,fy,cx,cy,W,H"`` or a mapping (:func:`sspe.data.synthetic.camera.camera_spec`);
            None is LINEMOD's. View distances follow its focal length.

    Returns:
        The summary also written to ``<out>/.complete`` (``already_complete`` True if nothing ran,
        ``verified_files`` the number of files checked by ``verify``).

    Raises:
        FolderBusy: another process is writing ``out``. ValueError: bad arguments, ``out`` made
            with another preset or seed, or a file of it unreadable (named).
    """
    from sspe.data.synthetic.render import BACKENDS

    preset, camera = synth_preset(preset), camera_spec(camera)
    if not isinstance(workers, int) or workers < 1:
        raise ValueError(f"workers: expected a positive integer, got {workers!r}")
    if backend not in BACKENDS:
        raise ValueError(f"backend: expected one of {BACKENDS}, got {backend!r}")
    out = Path(out)
    _check_ours(out)  # before the lock: a folder that the generator did not make gets no .lock
    with claim_folder(out, own=(".config.json", ".complete", "models/models_info.json")):  # not in a run or dataset
        return _generate(out, preset, seed, workers, backend, progress, log, verify, custom, camera)


def _read_complete(complete: Path, preset: SynthPreset, seed: int, custom: dict | None, camera: dict | None) -> dict:
    again = "delete it and rerun to check the output and write it again"
    try:
        summary = read_json(complete, f"missing {complete}")
    except ValueError as err:
        raise ValueError(f"{err}; {again}") from None
    if not isinstance(summary, dict):
        raise ValueError(f"{complete}: expected a JSON object, got {type(summary).__name__}; {again}")
    if summary.get("preset") != dataclasses.asdict(preset) or summary.get("seed") != seed:
        raise ValueError(f"{complete.parent} is complete for another preset or seed ({summary.get('preset')}, "
                         f"seed {summary.get('seed')}); choose another --out")
    if summary.get("object") != custom:
        raise ValueError(f"{complete.parent} is complete for another object ({summary.get('object')}); "
                         "choose another --out")
    if summary.get("camera") != camera:
        raise ValueError(f"{complete.parent} is complete for another camera ({summary.get('camera') or 'LINEMOD'}); "
                         "choose another --out")
    return summary


def _generate(out: Path, preset: SynthPreset, seed: int, workers: int, backend: str, progress: bool, log,
              verify: bool, custom: dict | None, camera: dict | None) -> dict:
    complete = out / ".complete"
    if complete.is_file():
        summary = _read_complete(complete, preset, seed, custom, camera)
        if not verify:
            log(f"{out}: already complete ({preset.name}, seed {seed}); nothing to do (--verify checks every file)")
            return {**summary, "already_complete": True}
        files = summary.get("files")
        if not isinstance(files, dict):
            log(f"{complete} lists no files (an older version wrote it): checking the models and that every "
                "image's files exist, then listing them")
            bad = []
        else:
            bad = verify_files(out, files)
            if not bad:
                log(f"{out}: complete; all {len(files)} files have their recorded size and sha256")
                return {**summary, "already_complete": True, "verified_files": len(files)}
            shown = "; ".join(f"{rel} ({why})" for rel, why in bad[:5])
            log(f"{out}: {len(bad)} of {len(files)} files differ from {complete.name}, making them again: {shown}"
                + (" ..." if len(bad) > 5 else ""))
        for rel, _ in bad:
            (out / rel).unlink(missing_ok=True)
        complete.unlink()  # not complete until every file is back
    t_start = time.perf_counter()
    _check_config(out, preset, seed, custom, camera)
    objects = benchmark_objects(custom)
    clean_temporaries(out)
    rewritten = _write_models(out, objects)
    if rewritten:
        log(f"{out}: wrote models {rewritten}")
    cam = camera or LINEMOD_CAMERA
    writer.write_camera(out, camera_K(camera), cam["width"], cam["height"])

    plan = []  # (split, kind, [(scene_id, n, jobs, stale)])
    for split, kind, scenes in phases(preset, objects.targets):
        items = []
        for scene_id, obj_id, n in scenes:
            jobs, stale = _todo(out, split, kind, scene_id, obj_id, n)
            items.append((scene_id, n, jobs, stale))
        plan.append((split, kind, items))
    n_todo = sum(len(j) for _, _, items in plan for _, _, j, _ in items)
    log(f"{out}: {n_todo} images to make ({preset.name}, seed {seed}, {workers} worker(s))")

    pool, backends, timing = None, set(), {}
    t0 = time.perf_counter()
    if n_todo and workers == 1:
        _load_state(str(out), backend, single_thread=False)
    elif n_todo:
        pool = mp.get_context("spawn").Pool(workers, _init_worker, (str(out), backend, True))
        pool.map(_ready, range(workers), chunksize=1)
    startup = time.perf_counter() - t0
    bar = None
    if progress and n_todo:
        from tqdm import tqdm

        bar = tqdm(total=n_todo, unit="img", desc="synthetic")
    failed = True
    try:
        for split, kind, items in plan:
            jobs = [(job, seed) for _, _, js, _ in items for job in js]
            remaining = {scene_id: len(js) for scene_id, _, js, _ in items}
            sizes = {scene_id: n for scene_id, n, _, _ in items}
            t_phase = time.perf_counter()
            if bar is not None:
                bar.set_description(f"{split}/{kind}")
            results = map(_run_job, jobs) if pool is None else pool.imap_unordered(_run_job, jobs, chunksize=2)
            for job, _, used in results:
                backends.add(used)
                remaining[job.scene_id] -= 1
                if remaining[job.scene_id] == 0:
                    writer.assemble_scene(out / split / f"{job.scene_id:06d}", range(sizes[job.scene_id]))
                if bar is not None:
                    bar.update(1)
            for scene_id, n, js, stale in items:  # scenes with nothing to make but stale files
                if stale and not js:
                    writer.assemble_scene(out / split / f"{scene_id:06d}", range(n))
            if jobs:
                seconds = time.perf_counter() - t_phase
                timing[f"{split}/{kind}"] = {"images": len(jobs), "seconds": round(seconds, 3),
                                             "images_per_second": round(len(jobs) / seconds, 2)}
        failed = False
    finally:
        if bar is not None:
            bar.close()
        if pool is not None:
            if failed:  # an error or an interruption: stop the workers now (written files are whole)
                pool.terminate()
            else:
                pool.close()
            pool.join()
        elif "renderer" in _STATE:
            _STATE.pop("renderer").close()
        _STATE.clear()

    summary = {
        "preset": dataclasses.asdict(preset), "seed": seed, "format": FORMAT_VERSION,
        **({"object": custom} if custom is not None else {}), **({"camera": camera} if camera is not None else {}),
        "splits": summarize(out, preset, objects), "generated_images": n_todo, "workers": workers,
        "backend": sorted(backends), "startup_seconds": round(startup, 3), "timing": timing,
        "seconds": round(time.perf_counter() - t_start, 3), "files": manifest(out, preset, objects),
    }
    writer.atomic_write_json(complete, summary)  # the last step: marks the output complete
    return summary

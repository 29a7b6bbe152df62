"""The small trained model that the book ships: ``python -m sspe.export``.

Not a section of the paper: it turns a finished training run (``python -m sspe.train``, e.g. the
``cpu-e2e`` recipe of ``make model``) into a file that the chapters load, and measures it.

    python -m sspe.export --checkpoint runs/model/holepuncher/last.pt \\
        --out book/models/holepuncher_SSPE-ours.pt --data data/synth/cpu --check-data data/synth/tiny

* The model file is a training checkpoint (:mod:`sspe.checkpoint`) reduced to what a prediction
  needs: the config, the object, its keypoints and the weights, the floating-point ones in half
  precision (:func:`shipped_checkpoint`); no optimiser, scheduler or random states. It loads with
  ``torch.load(..., weights_only=True)`` through :func:`sspe.checkpoint.load_checkpoint`, and
  :func:`sspe.evaluate.load_model` turns it into a float32 network like any checkpoint. A file
  over ``--max-mb`` (10 MB) is refused. ``--set`` changes a test-time setting of the stored
  config (:data:`TEST_TIME_SETTINGS`, e.g. the first pass's size), recorded in ``shipped``.
* The record beside it (``OUT`` with ``.json``) holds the file's sha256 and size, the training
  run's ``run.json`` (its command, commit and times) and learning curve (``curve.jsonl``, float32
  weights), the export's provenance, and the metrics of the *shipped* weights
  (:class:`sspe.learning_curve.CurveProbe`: median vector angle on the true mask, mask IoU, voted
  keypoint error, RANSAC voting + PnP and pose-head ADD(-S) recall, through the full test
  pipeline): on the curve's own images of ``--data`` (``curve_images``: the curve's last point and
  the shipped weights measured on the same images, with the same seeds), on every instance of the
  object in ``test_lm`` and ``test_lmo`` of ``--data`` (``all_test_lm``, ``all_test_lmo``) and of
  ``--check-data`` (``check_test_lm``, ``check_test_lmo``), the tiny benchmark that the tests and
  the QUICK build have, where the test of the model (``tests/book/test_model.py``) measures the
  file again and compares. Each of these also records the ``oracle_window`` metrics (the window
  cut around the true mask instead of the first pass's). ``limits`` holds, per test split of
  ``--data``, :func:`sspe.experiments.e2e_limits.limits`: voting + PnP with one more piece of the
  prediction replaced by the truth at a time (window, mask, vectors).

Nothing is destroyed on the way: the pair is written to temporaries beside ``OUT``, measured and
checked there, and put in place only when complete (a kill, a bad ``--check-data`` or a too small
``--max-mb`` leave a previous pair as it was); ``OUT`` may be neither an input nor a file of a
training run or dataset folder; two exports into one ``OUT`` cannot both run (the second is refused).

Exit codes: 0 written, 2 bad input (one line naming the file or argument, :mod:`sspe.cli`).
"""

from __future__ import annotations

import argparse
import json
import math
import shutil
import sys
import time
from pathlib import Path

import torch

from sspe import cli
from sspe.atomic import rescue_and_raise, staged_files
from sspe.checkpoint import FORMAT, load_checkpoint, save_checkpoint
from sspe.config import Config, apply_overrides, parse_overrides
from sspe.learning_curve import CURVE_FILE, CurveProbe, read_curve
from sspe.errors import UserError
from sspe.evaluate import load_model
from sspe.provenance import atomic_write_json, provenance, read_json, sha256_file
from sspe.rundir import check_not_an_input, lock_output

__all__ = ["MAX_MB", "SHIPPED_KEYS", "TEST_TIME_SETTINGS", "shipped_checkpoint", "measure", "record_path", "read_record", "load_shipped",
           "export", "main"]

#: Largest model file, MB (10^6 bytes), that the repository ships.
MAX_MB = 10.0
#: The checkpoint keys a shipped model keeps (the rest are training state).
SHIPPED_KEYS = ("format", "step", "total_steps", "finished", "variant", "object", "obj_id", "n_keypoints",
                "kpts_3d", "model_sha256", "config", "model")
#: The splits of ``--check-data`` that the record measures (every instance of the object).
CHECK_SPLITS = ("test_lm", "test_lmo")
#: Settings that ``--set`` may change at export: they act at test time only, not on the weights.
TEST_TIME_SETTINGS = ("train.first_pass_size", "train.first_pass_near", "train.first_pass_candidates")


def shipped_checkpoint(ckpt: dict, dtype: torch.dtype = torch.float16, settings: dict | None = None) -> dict:
    """``ckpt`` reduced to :data:`SHIPPED_KEYS`, floating-point weights cast to ``dtype``.

    Integer buffers (BatchNorm's ``num_batches_tracked``) keep their type. ``settings``
    (``{"train.first_pass_size": (256, 256)}``, keys of :data:`TEST_TIME_SETTINGS`) change the
    stored config; they are listed in ``shipped["settings"]``.

    Raises:
        ValueError: ``ckpt`` is not a training checkpoint, ``dtype`` is not floating point, or a
            setting is not a test-time one or not valid.
    """
    if not isinstance(ckpt, dict) or ckpt.get("format") != FORMAT or "model" not in ckpt:
        raise ValueError(f"expected a training checkpoint (format {FORMAT!r}), got "
                         f"{ckpt.get('format') if isinstance(ckpt, dict) else type(ckpt).__name__!r}")
    if not dtype.is_floating_point:
        raise ValueError(f"expected a floating-point dtype, got {dtype}")
    settings = dict(settings or {})
    other = sorted(set(settings) - set(TEST_TIME_SETTINGS))
    if other:
        raise ValueError(f"--set {other[0]}: only the test-time settings {list(TEST_TIME_SETTINGS)} may change at export")
    out = {k: ckpt[k] for k in SHIPPED_KEYS if k in ckpt}
    if settings:
        out["config"] = apply_overrides(Config.from_dict(ckpt["config"]), settings).to_dict()
    out["model"] = {k: v.to(dtype) if v.is_floating_point() else v for k, v in ckpt["model"].items()}
    out["shipped"] = {"dtype": str(dtype).removeprefix("torch."), "from_step": int(ckpt["step"]),
                      "settings": {k: list(v) if isinstance(v, tuple) else v for k, v in settings.items()}}
    return out


def measure(model_file: str | Path, root: str | Path, split: str, n_images: int | None = None,
            seed: int | None = None) -> dict:
    """The learning-curve metrics (:meth:`CurveProbe.measure`) of a model file on a split, on CPU.

    Args:
        model_file: a checkpoint or a shipped model.
        root: BOP dataset root holding the model's object.
        split: e.g. ``"test_lm"``.
        n_images: evenly spaced instances (default every instance).
        seed: of the per-image generators (default the model's ``train.seed``).
    """
    device = torch.device("cpu")
    model, cfg, ckpt = load_model(model_file, device)
    probe = CurveProbe(root, split, int(ckpt["obj_id"]), ckpt["kpts_3d"].double().numpy(), n_images=n_images,
                       seed=cfg.train.seed if seed is None else int(seed))
    point = probe.measure(model, cfg, device)
    point["instances"] = probe.ids
    return point


def _limits(model_file: str | Path, root: str | Path, split: str) -> dict:
    """:func:`sspe.experiments.e2e_limits.limits` of a model file on every instance of a split, on CPU."""
    from sspe.experiments.e2e_limits import limits  # the studies sit above export: imported where used

    model, cfg, ckpt = load_model(model_file, torch.device("cpu"))
    return limits(model, cfg, ckpt, root, split)


def record_path(model_file: str | Path) -> Path:
    """The record of a model file: the same path with ``.json``."""
    return Path(model_file).with_suffix(".json")


def read_record(model_file: str | Path) -> dict:
    """The record of a shipped model file, checked against the file (its sha256 and size).

    Raises:
        FileNotFoundError: the model file or its record is missing (``make model`` writes both).
        ValueError: the record is not a shipped-model record, or the file is not the one it describes.
    """
    model_file = Path(model_file)
    if not model_file.is_file():
        raise FileNotFoundError(f"model file {model_file} does not exist (`make model` trains and writes it)")
    record = read_json(record_path(model_file), f"{record_path(model_file)} does not exist (written by sspe.export)")
    if not isinstance(record, dict) or record.get("kind") != "shipped-model":
        raise ValueError(f"{record_path(model_file)}: not a shipped-model record (kind 'shipped-model')")
    if record.get("size_bytes") != model_file.stat().st_size or record.get("sha256") != sha256_file(model_file):
        raise ValueError(f"{model_file} is not the file its record describes (size or sha256 differ): "
                         "export it again with `make model`")
    return record


def load_shipped(model_file: str | Path, device: str | torch.device = "cpu") -> tuple[torch.nn.Module, object, dict, dict]:
    """A shipped model in eval mode (float32) with its config, checkpoint dict and checked record."""
    record = read_record(model_file)
    model, cfg, ckpt = load_model(model_file, torch.device(device))
    return model, cfg, ckpt, record


def export(checkpoint: str | Path, out: str | Path, data: str | Path, check_data: str | Path,
           max_mb: float = MAX_MB, allow_unfinished: bool = False, command: list[str] | None = None,
           settings: dict | None = None) -> dict:
    """Write the shipped model ``out`` and its record (module docstring); returns the record.

    Nothing of a previous pair at ``out`` changes until the new one is complete: both files are
    written to temporaries beside their targets (:func:`sspe.atomic.staged_files`), measured and
    checked there, and put in place together at the end (the model, then the record that vouches
    for it). One export at a time writes an ``out`` (:func:`sspe.rundir.lock_output`).

    Raises:
        ValueError: the run is unfinished (unless ``allow_unfinished``), has no learning curve, the
            file would exceed ``max_mb``, ``out`` is an input or lies in a run or dataset folder, a
            dataset folder is missing, or another export is writing ``out``.
        FileNotFoundError: a missing checkpoint or run folder file.
    """
    start = time.time()
    prov = provenance(command)  # the tree as the export starts (it then rewrites the tracked model file)
    checkpoint, out = Path(checkpoint), Path(out)
    if out.suffix != ".pt":
        raise UserError(f"expected --out a .pt file, got {out}")
    if not (isinstance(max_mb, (int, float)) and math.isfinite(max_mb) and max_mb > 0):
        raise UserError(f"expected --max-mb a number > 0, got {max_mb}")
    inputs = {"--checkpoint": checkpoint, "--data": data, "--check-data": check_data}
    check_not_an_input(out, inputs)
    check_not_an_input(record_path(out), inputs, option="the record of --out")
    for option, root in (("--data", data), ("--check-data", check_data)):
        if not Path(root).is_dir():
            raise UserError(f"{option} {root}: no such dataset folder (expected a BOP dataset root)")
    ckpt = load_checkpoint(checkpoint)
    if not ckpt.get("finished") and not allow_unfinished:
        raise UserError(f"{checkpoint}: the run has not finished (step {ckpt['step']} of "
                        f"{ckpt.get('total_steps')}); resume it, or pass --allow-unfinished")
    run_dir = checkpoint.parent
    run_info = read_json(run_dir / "run.json", f"{run_dir / 'run.json'} does not exist (written by sspe.train)")
    curve = read_curve(run_dir / CURVE_FILE)
    curve_info = run_info.get("curve") if isinstance(run_info, dict) else None
    if not curve or not isinstance(curve_info, dict):
        raise UserError(f"{run_dir}: the run has no learning curve (train.eval_every = 0)")
    shipped = shipped_checkpoint(ckpt, settings=settings)
    with lock_output(out, record_path(out)), staged_files(out, record_path(out)) as (model_tmp, record_tmp):
        save_checkpoint(model_tmp, shipped)
        size = model_tmp.stat().st_size
        if size > max_mb * 1e6:
            raise UserError(f"{out}: {size / 1e6:.2f} MB is over --max-mb {max_mb:g}; train a smaller model "
                            "(nothing was written)")
        record = {
            "kind": "shipped-model", "model_file": out.name, "sha256": sha256_file(model_tmp), "size_bytes": size,
            "dtype": "float16", "variant": ckpt["variant"], "object": ckpt["object"], "obj_id": int(ckpt["obj_id"]),
            "step": int(ckpt["step"]), "finished": bool(ckpt.get("finished")), "training": run_info, "curve": curve,
            "metrics": _metrics(model_tmp, data, check_data, curve_info, int(ckpt["config"]["train"]["seed"])),
            "limits": {split: {"data": str(data), **_limits(model_tmp, data, split)} for split in CHECK_SPLITS},
            "provenance": {**prov, "wall_time_s": round(time.time() - start, 3)},
        }
        try:
            atomic_write_json(record_tmp, record)
        except OSError as err:  # a full disk after minutes of measuring: keep the measured pair elsewhere
            rescue_and_raise(err, [out, record_path(out)],
                             lambda paths: (shutil.copyfile(model_tmp, paths[0]), atomic_write_json(paths[1], record)),
                             "the measured model and its record")
        _check_pair(model_tmp, record_tmp, out)
    return record


def _metrics(model_file: Path, data, check_data, curve_info: dict, seed: int) -> dict:
    """The record's ``metrics``: the curve's own images, then every instance of the test splits."""
    metrics = {"curve_images": {"data": str(data), **measure(model_file, data, curve_info["split"],
                                                             len(curve_info["instances"]), seed=seed)}}
    for split in CHECK_SPLITS:
        metrics[f"all_{split}"] = {"data": str(data), **measure(model_file, data, split)}
        metrics[f"check_{split}"] = {"data": str(check_data), **measure(model_file, check_data, split)}
    return metrics


def _check_pair(model_file: Path, record_file: Path, out: Path) -> None:
    """The staged pair as :func:`read_record` and :func:`load_shipped` will read it, before it goes in place."""
    load_checkpoint(model_file)
    record = read_json(record_file, f"{record_file} vanished while exporting {out}")
    if record.get("size_bytes") != model_file.stat().st_size or record.get("sha256") != sha256_file(model_file):
        raise RuntimeError(f"{out}: the staged model changed while it was measured")  # a bug, not bad input


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="python -m sspe.export", description=__doc__.splitlines()[0])
    p.add_argument("--checkpoint", required=True, help="the run's last.pt (its folder holds run.json, curve.jsonl)")
    p.add_argument("--out", required=True, help="model file to write (.pt); its record goes beside it (.json)")
    p.add_argument("--data", required=True, help="the benchmark the run was trained on (its curve's images)")
    p.add_argument("--check-data", required=True, help="the tiny benchmark the tests measure the file on again")
    p.add_argument("--max-mb", type=cli.float_in(0, open_low=True), default=MAX_MB, help=f"refuse a larger file (default {MAX_MB:g})")
    p.add_argument("--allow-unfinished", action="store_true", help="export a run that has not finished")
    p.add_argument("--threads", type=cli.threads, default=None, help="torch CPU threads (default: torch's choice)")
    p.add_argument("--set", action="append", default=[], metavar="KEY=VALUE",
                   help=f"change a test-time setting of the shipped config ({', '.join(TEST_TIME_SETTINGS)}), "
                        "e.g. train.first_pass_size=[256,256]")
    return p


def main(argv: list[str] | None = None) -> int:
    return cli.main(build_parser(), _main, argv)


def _main(args, argv: list[str]) -> int:
    cli.set_threads(args.threads)
    settings = parse_overrides(args.set, TEST_TIME_SETTINGS)
    record = export(args.checkpoint, args.out, args.data, args.check_data, args.max_mb, args.allow_unfinished,
                    ["python", "-m", "sspe.export", *argv], settings)
    m = record["metrics"]["curve_images"]
    print(json.dumps({"model": args.out, "size_mb": round(record["size_bytes"] / 1e6, 2),
                      "angle_deg": m["angle_deg"], "mask_iou": round(m["mask_iou"], 3),
                      "add_recall": m.get("add_recall"), "head_add_recall": m.get("head_add_recall")}))
    return 0


if __name__ == "__main__":
    sys.exit(main())

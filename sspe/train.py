"""Training of one model for one object (paper Section 3.1): ``python -m sspe.train``.

    python -m sspe.train --preset {tiny,cpu,paper} --variant SSPE-ours --object holepuncher \\
        --data data/synth/cpu --out runs/cpu/SSPE-ours/holepuncher [--resume] [--seed S] \\
        [--set train.batch_size=16 --set loss.mining=random ...] [--device auto|cpu|cuda]
    torchrun --nproc_per_node 8 -m sspe.train --preset paper ...   # DistributedDataParallel

Section 3.1: one model per object; Adam, learning rate 1e-3 divided by 10 after 50 %, 75 % and 90 %
of the iterations (a step-based schedule over ``epochs x steps per epoch``, or ``train.max_steps``);
the loss of Eq. (7) with the variant's weights (:func:`sspe.losses.total_loss`). Batch size is the
total over all processes (32 for ``paper``), split evenly between them.

The pose head's k (``size_prior_mm`` of the ``"size"`` translation) is estimated once, at the start
of a new run, from the training split's visible masks and depths
(:func:`sspe.experiments.head_training.size_prior_of`, as the head studies do), and travels with
the weights (a buffer), in the checkpoint (``size_prior_mm``) and in ``run.json``.

Recipe options of ``config.train`` beyond the paper, all off by default: a linear learning-rate
warm-up (``warmup_steps``, :func:`lr_factor`); an augmentation curriculum (``augment_after_steps``,
:mod:`sspe.data.pipeline`); a two-phase schedule (``pose_after_steps``: lambda_p = lambda_t = 0
before that step, the segmentation and vector terms alone); decoded images cached in memory
(``cache_images``); and a learning curve (``eval_every``, ``OUT/curve.jsonl``, :mod:`sspe.learning_curve`).

On CUDA, bf16 autocast (fp16 with loss scaling where bf16 is unsupported) and channels-last
(``train.amp``, ``train.channels_last``); on a CPU, float32. ``OUT`` receives ``config.json``,
``run.json`` (command, versions, hardware, status), ``log.jsonl`` (every loss term of every step),
``curve.jsonl`` (with ``train.eval_every``) and ``last.pt`` (every ``train.ckpt_every`` steps, at the
end, on SIGTERM / Ctrl-C), see
:mod:`sspe.checkpoint`. ``--resume`` continues from ``OUT/last.pt``; on a CPU an interrupted and
resumed run ends with exactly the weights of an uninterrupted one, because every random draw
depends only on (seed, step) or (seed, epoch, sample) and all states are restored.

One run owns ``OUT`` (:func:`sspe.rundir.lock_folder`): a second process started on it exits with
status 2, naming the first one's pid, and touches nothing; the owner first removes the
temporaries that a killed run left. ``--resume`` refuses settings that differ from the
checkpoint's (every config field but ``train.log_every``, ``train.num_workers`` and
``train.ckpt_every``, and the data: :meth:`BopDataset.annotation_digest`), listing them;
``--new-settings`` continues with the new ones (the learning rate and schedule included) and
records the differences in ``run.json`` (``resumed_with_changes``) and on stderr. A run that
fails ends with ``run.json`` status ``"failed"`` and the error.

Exit codes: 0 done (or stopped at ``--stop-after-steps``), 2 bad input (one line naming the file
or argument, :mod:`sspe.cli`), 3 non-finite loss (the last good checkpoint is kept), 128 + signal
number after SIGTERM (143) or SIGINT (130).
"""

from __future__ import annotations

import argparse
import contextlib
import dataclasses
import functools
import json
import math
import os
import signal
import sys
import time
from pathlib import Path

import numpy as np
import torch
from tqdm import tqdm

from sspe import checkpoint as ckpt_io
from sspe.atomic import atomic_write_text
from sspe import cli, distributed
from sspe.config import PRESETS, VARIANTS, Config, make_config, parse_override
from sspe.data import linemod
from sspe.data.bop import BopDataset
from sspe.data.pipeline import PoseDataset, add_targets, make_loader
from sspe.learning_curve import CURVE_FILE, CurveProbe, append_point
from sspe.losses import total_loss
from sspe.nn import build_model
from sspe.provenance import atomic_write_json, provenance
from sspe.rundir import clean_temporaries, lock_folder

__all__ = ["main", "build_parser", "parse_overrides", "lr_factor", "size_prior", "resolve_device",
           "setting_changes", "STOP_ENV", "UNTRACKED_SETTINGS"]

#: Environment variable equivalent to ``--stop-after-steps`` (simulates an interruption).
STOP_ENV = "SSPE_STOP_AFTER"
TERMS = ("total", "seg", "vector", "pose", "triplet")
#: Config fields that do not change what a run computes (progress display, loader processes, how
#: often checkpoints are written, the image cache, how often the learning curve is measured):
#: ``--resume`` accepts other values of these.
UNTRACKED_SETTINGS = ("train.log_every", "train.num_workers", "train.ckpt_every", "train.cache_images",
                      "train.eval_every")


class NonFiniteLoss(RuntimeError):
    """A loss term was NaN or infinite."""


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="python -m sspe.train", description=__doc__.splitlines()[0])
    p.add_argument("--preset", choices=list(PRESETS), default="tiny")
    p.add_argument("--variant", choices=list(VARIANTS), default="SSPE-ours")
    p.add_argument("--object", required=True, help="object name (e.g. holepuncher) or BOP id")
    p.add_argument("--data", required=True, help="BOP dataset root (synthetic benchmark or lm/lmo)")
    p.add_argument("--out", required=True, help="run folder for checkpoints and logs")
    p.add_argument("--resume", action="store_true", help="continue from OUT/last.pt if present")
    p.add_argument("--new-settings", action="store_true",
                   help="with --resume: continue although settings differ from the checkpoint's (recorded)")
    p.add_argument("--seed", type=int, default=None, help="seed (default: the config's train.seed)")
    p.add_argument("--set", dest="overrides", action="append", default=[], metavar="KEY=VALUE",
                   help="override a config field, e.g. train.batch_size=16 (JSON, parsed against the field's type)")
    p.add_argument("--device", choices=("auto", "cpu", "cuda"), default="auto")
    p.add_argument("--threads", type=int, default=None, help="torch CPU threads (default: torch's choice)")
    p.add_argument("--stop-after-steps", type=int, default=None, help=argparse.SUPPRESS)
    return p


def parse_overrides(items: list[str]) -> dict:
    """``["train.lr=0.01", "train.input_size=[96, 96]"]`` -> ``{"train.lr": 0.01, "train.input_size":
    (96, 96)}``, each value parsed against its field's type (:func:`sspe.config.parse_override`)."""
    out = {}
    for item in items:
        key, eq, raw = item.partition("=")
        if not eq or not key.strip():
            raise ValueError(f"expected --set KEY=VALUE (e.g. train.batch_size=16), got {item!r}")
        out[key.strip()] = parse_override(key.strip(), raw)
    return out


def setting_changes(saved: dict, current: dict) -> list[str]:
    """The settings of ``current`` that differ from ``saved`` (two :meth:`Config.to_dict`), but for
    :data:`UNTRACKED_SETTINGS`: ``["train.lr 0.001 (checkpoint) vs 0.5 (this run)", ...]``."""
    def flat(config: dict) -> dict:
        out = {"variant": config.get("variant")}
        for section, values in config.items():
            if isinstance(values, dict):
                out.update({f"{section}.{key}": value for key, value in values.items()})
        return out

    before, after = flat(saved), flat(current)
    return [f"{key} {before.get(key)!r} (checkpoint) vs {after.get(key)!r} (this run)"
            for key in sorted(set(before) | set(after))
            if key not in UNTRACKED_SETTINGS and before.get(key) != after.get(key)]


def lr_factor(step: int, total_steps: int, milestones: tuple, gamma: float, warmup_steps: int = 0) -> float:
    """Multiplier of the base rate after ``step`` optimiser steps (the rate of step ``step + 1``).

    gamma per milestone fraction of ``total_steps`` passed, times the linear warm-up
    min(1, (step + 1) / warmup_steps) when ``warmup_steps`` > 0 (``train.warmup_steps``).

    >>> [lr_factor(s, 100, (0.5,), 0.1, warmup_steps=4) for s in (0, 1, 3, 50)]
    [0.25, 0.5, 1.0, 0.1]
    """
    factor = gamma ** sum(step >= round(m * total_steps) for m in milestones)
    if warmup_steps > 0:
        factor *= min(1.0, (step + 1) / warmup_steps)
    return factor


def size_prior(root, split: str, obj_id: int, min_visib_fract: float) -> float:
    """k (mm) of the pose head's ``"size"`` translation for ``obj_id``, from the visible masks and
    depths of the training instances of ``split`` that a run trains on
    (:func:`sspe.experiments.head_training.size_prior_of`)."""
    # here, not at the top: sspe.experiments imports sspe.evaluate, which imports this module
    from sspe.experiments.head_training import size_prior_of
    from sspe.experiments.instances import load_instances

    return size_prior_of(load_instances(root, split, obj_id, min_visib_fract=min_visib_fract))


def resolve_device(name: str, local_rank: int = 0) -> torch.device:
    """``auto`` -> CUDA when available, else CPU; ``cuda`` without a GPU is an error."""
    if name == "cuda" or (name == "auto" and torch.cuda.is_available()):
        if not torch.cuda.is_available():
            raise ValueError("--device cuda: no CUDA device is available; use --device cpu or auto")
        return torch.device("cuda", local_rank)
    return torch.device("cpu")


def _object(name: str) -> tuple[int, str]:
    oid = int(name) if name.strip().isdigit() else linemod.object_id(name)  # lists the valid names
    return oid, linemod.OBJECT_NAMES.get(oid, str(oid))


class _Stop:
    """Records SIGTERM / SIGINT so that the loop can save and leave between steps."""

    def __init__(self) -> None:
        self.signum = 0
        self._old = {}

    def install(self) -> None:
        for sig in (signal.SIGTERM, signal.SIGINT):
            self._old[sig] = signal.signal(sig, self._handle)

    def _handle(self, signum, frame) -> None:
        self.signum = signum

    def restore(self) -> None:
        for sig, old in self._old.items():
            signal.signal(sig, old)


def _command(argv: list[str], info: distributed.DistInfo) -> list[str]:
    if info.active:
        return ["torchrun", "--nproc_per_node", str(info.local_world_size), "-m", "sspe.train", *argv]
    return ["python", "-m", "sspe.train", *argv]


def _rewrite_log(path: Path, keep_until: int) -> None:
    """Drop log lines past ``keep_until`` (written after the checkpoint a run resumes from).

    A torn last line (the process was killed while writing it, so after the last checkpoint) is
    dropped too.

    Raises:
        ValueError: another line is not a JSON record with a ``step``, naming the file and line.
    """
    if not path.is_file():
        return
    try:
        lines = path.read_text(encoding="utf-8").splitlines()
    except UnicodeDecodeError as err:
        raise ValueError(f"{path}: not UTF-8 text (byte {err.start}); expected the run's JSON lines") from None
    kept = []
    for i, line in enumerate(lines):
        if not line.strip():
            continue
        try:
            step = json.loads(line)["step"]
        except (json.JSONDecodeError, TypeError, KeyError):
            if i == len(lines) - 1:
                break  # torn by a kill mid-write
            raise ValueError(f"{path}: line {i + 1} is not a JSON record with a 'step' ({line[:60]!r}); "
                             "expected one record per optimiser step") from None
        if step <= keep_until:
            kept.append(line)
    atomic_write_text(path, "".join(ln + "\n" for ln in kept))


def main(argv: list[str] | None = None) -> int:
    argv = list(sys.argv[1:] if argv is None else argv)
    args = build_parser().parse_args(argv)
    stop = _Stop()
    stop.install()
    threads = torch.get_num_threads()
    try:
        return cli.run("sspe.train", _train, args, argv, stop)
    finally:  # leave the calling process as it was (main() also runs in-process, e.g. in tests)
        stop.restore()
        torch.set_num_threads(threads)


def _train(args, argv: list[str], stop: _Stop) -> int:
    if args.new_settings and not args.resume:
        raise ValueError("--new-settings continues a checkpoint with other settings: it needs --resume")
    overrides = parse_overrides(args.overrides)
    if args.seed is not None:
        overrides["train.seed"] = args.seed
    cfg: Config = make_config(args.variant, args.preset, **overrides)
    if args.threads is not None:
        if args.threads < 1:
            raise ValueError(f"expected --threads a positive number, got {args.threads}")
        torch.set_num_threads(args.threads)
    obj_id, obj_name = _object(args.object)
    out = Path(args.out)
    stop_after = args.stop_after_steps or (int(os.environ[STOP_ENV]) if os.environ.get(STOP_ENV) else None)
    device = resolve_device(args.device, distributed.from_env().local_rank)
    info = distributed.init(device.type == "cuda")
    try:
        return _run(cfg, obj_id, obj_name, args, argv, out, device, info, stop, stop_after)
    finally:
        distributed.shutdown(info)


def _run(cfg, obj_id, obj_name, args, argv, out, device, info, stop, stop_after) -> int:
    run = _Run(cfg, obj_id, obj_name, args, argv, out, device, info)  # reads the data, touches no file of OUT
    lock = lock_folder(out) if info.is_main else None  # one owner; a second process stops here
    try:
        run.start(args, argv)
        return run.loop(stop, stop_after)
    finally:
        if lock is not None:
            lock.release()


class _Run:
    """The state of one training run: data, model, optimiser, schedule, files (rank 0 writes).

    Construction reads the data and builds the model; :meth:`start` (holding ``OUT``'s lock)
    cleans, restores the checkpoint and writes the run's files.
    """

    def __init__(self, cfg: Config, obj_id: int, obj_name: str, args, argv, out: Path, device, info) -> None:
        tc = self.tc = cfg.train
        self.cfg, self.obj_id, self.obj_name = cfg, obj_id, obj_name
        self.out, self.device, self.info = out, device, info
        self.use_cuda = device.type == "cuda"
        torch.manual_seed(tc.seed)  # the model's initial weights
        np.random.seed(tc.seed % 2**32)
        bop = BopDataset(args.data, tc.split, obj_id=obj_id, min_visib_fract=tc.min_visib_fract)
        self.data = PoseDataset(bop, obj_id, cfg, train=True)
        self.data_root, self.data_digest = str(args.data), bop.annotation_digest()
        self.model_sha256 = bop.model_sha256(obj_id)
        if tc.batch_size % info.world_size:
            raise ValueError(f"expected train.batch_size divisible by the {info.world_size} processes, "
                             f"got {tc.batch_size}")
        self.per_rank = tc.batch_size // info.world_size
        self.loader, self.sampler = make_loader(self.data, self.per_rank, tc.num_workers, info.rank, info.world_size,
                                                targets=not self.use_cuda, pin_memory=self.use_cuda)
        self.steps_per_epoch = self.sampler.num_samples // self.per_rank
        if self.steps_per_epoch == 0:
            raise ValueError(f"{len(self.data)} training instances of {obj_name} make no batch of {self.per_rank} "
                             "per process; lower train.batch_size or use more data")
        self.total_steps = tc.epochs * self.steps_per_epoch if tc.max_steps is None else tc.max_steps

        self.model = build_model(cfg).to(device)
        self.optimizer = torch.optim.Adam(self.model.parameters(), lr=tc.lr)
        schedule = functools.partial(lr_factor, total_steps=self.total_steps, milestones=tc.lr_milestones,
                                     gamma=tc.lr_gamma, warmup_steps=tc.warmup_steps)
        self.scheduler = torch.optim.lr_scheduler.LambdaLR(self.optimizer, schedule)
        # two phases (train.pose_after_steps): the segmentation and vector terms alone first
        self.first_phase_loss = dataclasses.replace(cfg.loss, lambda_p=0.0, lambda_t=0.0)
        self.probe = None
        if tc.eval_every > 0 and info.is_main:  # read the curve's images now: a missing split fails early
            self.probe = CurveProbe(args.data, tc.eval_split, obj_id, self.data.kpts_3d, tc.eval_images, tc.seed)
        self.last = out / "last.pt"
        self.step, self.resumed_from, self.changes = 0, None, []
        self.size_prior_mm = None  # k of the "size" translation: a new run's estimate, a resumed run's own
        head = self.model.head
        if head is not None and head.translation == "size" and not (args.resume and self.last.exists()):
            self.size_prior_mm = size_prior(args.data, tc.split, obj_id, tc.min_visib_fract)
        self.clock = {"train_wall_s": 0.0, "train_cpu_s": 0.0}  # training time so far, evaluation excluded

    def start(self, args, argv) -> None:
        """Clean ``OUT``, restore the checkpoint (``--resume``), write config.json and run.json."""
        cfg, tc, info, out, device = self.cfg, self.tc, self.info, self.out, self.device
        if info.is_main:
            removed = clean_temporaries(out)
            if removed:
                print(f"sspe.train: removed {len(removed)} temporary file(s) of an earlier run in {out}",
                      file=sys.stderr)
        self._restore(args.resume, args.new_settings)
        self.last_saved = self.resumed_from
        head = self.model.head
        if head is not None and head.translation == "size":
            if self.resumed_from is None:  # a new run: k of this object, from its training split
                head.size_prior_mm.fill_(self.size_prior_mm)
            self.size_prior_mm = float(head.size_prior_mm)  # a resumed run's came with the weights

        self.amp_dtype = None
        if self.use_cuda and tc.amp:
            self.amp_dtype = torch.bfloat16 if torch.cuda.is_bf16_supported() else torch.float16
        self.scaler = torch.amp.GradScaler("cuda", enabled=self.amp_dtype == torch.float16)
        if self.use_cuda and tc.channels_last:
            self.model = self.model.to(memory_format=torch.channels_last)
        self.net = self.model
        if info.active:
            ids = [device.index] if self.use_cuda else None
            self.net = torch.nn.parallel.DistributedDataParallel(  # the head has no gradient in phase one
                self.model, device_ids=ids, find_unused_parameters=tc.pose_after_steps > 0)

        command = _command(argv, info)
        amp = str(self.amp_dtype).replace("torch.", "") if self.amp_dtype else None
        self.run_info = {
            "command": " ".join(command), "object": self.obj_name, "obj_id": self.obj_id, "variant": cfg.variant,
            "preset": cfg.preset, "data": str(args.data), "split": tc.split, "n_train_instances": len(self.data),
            "steps_per_epoch": self.steps_per_epoch, "total_steps": self.total_steps,
            "world_size": info.world_size, "device": str(device), "amp": amp, "threads": torch.get_num_threads(),
            "resumed_from": self.resumed_from, "size_prior_mm": self.size_prior_mm, "status": "running",
            "provenance": provenance(command)}
        if self.probe is not None:
            self.run_info["curve"] = {"file": CURVE_FILE, "split": self.probe.split, "every": tc.eval_every,
                                      "instances": self.probe.ids}
        if self.changes:
            self.run_info["resumed_with_changes"] = self.changes
        if info.is_main:
            _rewrite_log(out / "log.jsonl", self.step)
            # the points after the checkpoint are measured again; a new run measures step 0 again
            _rewrite_log(out / CURVE_FILE, self.step if self.step > 0 else -1)
            atomic_write_json(out / "config.json", cfg.to_dict())
            atomic_write_json(out / "run.json", self.run_info)
        self.started = time.time()

    def _restore(self, resume: bool, new_settings: bool = False) -> None:
        if self.last.exists() and not resume:
            raise ValueError(f"{self.out} already holds a checkpoint ({self.last}); pass --resume to continue it "
                             "or choose another --out")
        if not resume:
            return
        if not self.last.exists():
            if self.info.is_main:
                print(f"sspe.train: no checkpoint in {self.out}; starting a new run", file=sys.stderr)
            return
        ckpt = ckpt_io.load_checkpoint(self.last)
        ckpt_io.check_compatible(ckpt, self.cfg.variant, self.obj_id, self.cfg.model.n_keypoints,
                                 self.cfg.to_dict()["model"], str(self.last))
        changes = setting_changes(ckpt["config"], self.cfg.to_dict())
        saved_digest = ckpt["data"].get("digest")
        if saved_digest is not None and saved_digest != self.data_digest:
            changes.append(f"--data {ckpt['data'].get('root')!r} (checkpoint) vs {self.data_root!r} (this run): "
                           "other annotations or models")
        if changes and not new_settings:
            raise ValueError(f"cannot resume {self.last}: this run's settings differ from the checkpoint's: "
                             + "; ".join(changes) + f". Resume with the checkpoint's settings ({self.out / 'config.json'}),"
                             " or add --new-settings to continue with these (recorded in run.json)")
        self.model.load_state_dict(ckpt["model"])
        self.optimizer.load_state_dict(ckpt["optimizer"])
        self.scheduler.load_state_dict(ckpt["scheduler"])
        ckpt_io.set_rng_state(ckpt["rng"])
        self.step = self.resumed_from = int(ckpt["step"])
        self.clock.update(ckpt.get("clock", {}))
        if changes:  # the loaded states carry the old rate: apply this run's rate and schedule
            tc = self.tc
            factor = lr_factor(self.step, self.total_steps, tc.lr_milestones, tc.lr_gamma, tc.warmup_steps)
            self.scheduler.base_lrs = [tc.lr] * len(self.optimizer.param_groups)
            for group in self.optimizer.param_groups:
                group["initial_lr"], group["lr"] = tc.lr, tc.lr * factor
            self.changes = changes
            if self.info.is_main:
                print(f"sspe.train: note: resuming {self.last} with new settings (--new-settings): "
                      + "; ".join(changes), file=sys.stderr)
        before = (ckpt["data"].get("steps_per_epoch"), ckpt["data"].get("world_size"))
        if before != (self.steps_per_epoch, self.info.world_size) and self.info.is_main:
            print(f"sspe.train: note: the data order changed since the checkpoint (steps per epoch, processes: "
                  f"{before} -> {(self.steps_per_epoch, self.info.world_size)})", file=sys.stderr)

    def save(self) -> None:
        """Write ``last.pt`` (rank 0)."""
        self.last_saved = self.step
        if not self.info.is_main:
            return
        epoch, batch = divmod(self.step, self.steps_per_epoch)
        ckpt_io.save_checkpoint(self.last, {
            "format": ckpt_io.FORMAT, "step": self.step, "total_steps": self.total_steps,
            "finished": self.step >= self.total_steps, "variant": self.cfg.variant, "object": self.obj_name,
            "obj_id": self.obj_id, "n_keypoints": self.cfg.model.n_keypoints,
            "kpts_3d": torch.from_numpy(self.data.kpts_3d), "model_sha256": self.model_sha256,
            "size_prior_mm": self.size_prior_mm, "clock": dict(self.clock), "config": self.cfg.to_dict(),
            "model": self.model.state_dict(), "optimizer": self.optimizer.state_dict(),
            "scheduler": self.scheduler.state_dict(), "rng": ckpt_io.rng_state(),
            "data": {"seed": self.tc.seed, "epoch": epoch, "batch": batch, "steps_per_epoch": self.steps_per_epoch,
                     "world_size": self.info.world_size, "root": self.data_root, "digest": self.data_digest},
        })

    def finish(self, status: str, **extra) -> None:
        """Record the outcome in ``run.json`` (rank 0)."""
        if self.info.is_main:
            self.run_info.update(status=status, final_step=self.step, **extra)
            self.run_info["provenance"]["wall_time_s"] = round(time.time() - self.started, 3)
            atomic_write_json(self.out / "run.json", self.run_info)

    def curve_point(self) -> None:
        """Measure the network now and append the point to ``OUT/curve.jsonl`` (rank 0, with a probe)."""
        if self.probe is None:
            return
        point = self.probe.measure(self.model, self.cfg, self.device)
        record = {"step": self.step, "images": self.step * self.tc.batch_size,
                  "epoch": round(self.step / self.steps_per_epoch, 4),
                  "lr": self.optimizer.param_groups[0]["lr"],
                  **{k: round(v, 3) for k, v in self.clock.items()}, **point}
        append_point(self.out / CURVE_FILE, record)

    def train_step(self, batch: dict, generator: torch.Generator, stop: _Stop) -> tuple[dict, bool]:
        """One optimiser step; returns the loss terms (mean over ranks) and whether a rank was signalled."""
        batch = {k: v.to(self.device, non_blocking=True) for k, v in batch.items()}
        if "vectors" not in batch:
            add_targets(batch)
        images = batch["image"]
        if self.use_cuda and self.tc.channels_last:
            images = images.contiguous(memory_format=torch.channels_last)
        with torch.autocast("cuda", dtype=self.amp_dtype) if self.amp_dtype else contextlib.nullcontext():
            outputs = self.net(images, K=batch["K"], mask=batch["mask"], generator=generator)
        loss_cfg = self.cfg.loss if self.step >= self.tc.pose_after_steps else self.first_phase_loss
        loss, terms = total_loss(outputs, batch, loss_cfg, generator=generator)
        values = [terms.get(k, torch.zeros((), device=self.device)).float() for k in TERMS]
        flag = torch.tensor(float(stop.signum != 0), device=self.device)
        reduced = distributed.all_reduce(torch.stack([*values, flag]), self.info)  # sums over ranks
        means = {k: v / self.info.world_size for k, v in zip(TERMS, reduced.tolist()) if k in terms}
        bad = [f"{k} = {v}" for k, v in means.items() if not math.isfinite(v)]
        if bad:  # every rank sees the reduced values, so all of them stop here
            raise NonFiniteLoss(f"non-finite loss at step {self.step + 1}: {', '.join(bad)}")
        self.optimizer.zero_grad(set_to_none=True)
        self.scaler.scale(loss).backward()
        self.scaler.step(self.optimizer)
        self.scaler.update()
        self.scheduler.step()
        self.step += 1
        return means, reduced[-1].item() > 0

    def loop(self, stop: _Stop, stop_after: int | None) -> int:
        """Train to ``total_steps``, a signal, ``stop_after`` or a non-finite loss; returns the exit code."""
        info, tc = self.info, self.tc
        generator = torch.Generator(device=self.device)
        bar = tqdm(total=self.total_steps, initial=self.step, disable=not info.is_main, dynamic_ncols=True,
                   mininterval=0.5, desc=f"{self.cfg.variant} {self.obj_name}", file=sys.stderr)
        log = open(self.out / "log.jsonl", "a", encoding="utf-8") if info.is_main else None
        cpu0 = time.process_time()
        self.model.train()
        try:
            if self.step == 0 and tc.eval_every > 0:
                self.curve_point()  # the untrained network
            while self.step < self.total_steps:
                epoch, batch_in_epoch = divmod(self.step, self.steps_per_epoch)
                self.sampler.set_epoch(epoch, batch_in_epoch * self.per_rank)
                tic, cpu_tic = time.perf_counter(), time.process_time()
                for batch in self.loader:
                    generator.manual_seed((tc.seed * 1_000_003 + self.step) * 1009 + info.rank)  # pixels, mining
                    terms, signalled = self.train_step(batch, generator, stop)
                    toc, cpu_toc = time.perf_counter(), time.process_time()
                    self.clock["train_wall_s"] += toc - tic
                    self.clock["train_cpu_s"] += cpu_toc - cpu_tic
                    ips, tic, cpu_tic = tc.batch_size / max(toc - tic, 1e-9), toc, cpu_toc
                    if info.is_main:
                        record = {"step": self.step, "epoch": epoch, "lr": self.optimizer.param_groups[0]["lr"],
                                  **{k: round(v, 6) for k, v in terms.items()}, "images_per_s": round(ips, 2),
                                  "time_s": round(time.time() - self.started, 3),
                                  "cpu_s": round(time.process_time() - cpu0, 3)}
                        log.write(json.dumps(record) + "\n")
                        log.flush()
                        if self.step % tc.log_every == 0 or self.step == self.total_steps:
                            shown = {k: f"{v:.4g}" for k, v in terms.items()} | {"img/s": f"{ips:.1f}"}
                            bar.set_postfix(shown, refresh=False)
                        bar.update(1)
                    at_end = self.step >= self.total_steps
                    if tc.eval_every > 0 and (self.step % tc.eval_every == 0 or at_end):
                        self.curve_point()  # before the checkpoint of this step: a resumed run keeps it
                        tic, cpu_tic = time.perf_counter(), time.process_time()  # evaluation is not training time
                    if self.step % tc.ckpt_every == 0 or at_end or signalled or self.step == stop_after:
                        self.save()
                    if signalled:
                        signum = signal.Signals(stop.signum or signal.SIGTERM)  # another rank's signal
                        self.finish("interrupted", signal=signum.name)
                        print(f"sspe.train: {signum.name} at step {self.step}: checkpoint saved to {self.last}; "
                              "continue with --resume", file=sys.stderr)
                        return 128 + int(signum)
                    if self.step == stop_after:
                        self.finish("stopped")
                        print(f"sspe.train: stopped after step {self.step} (--stop-after-steps); "
                              f"checkpoint {self.last}", file=sys.stderr)
                        return 0
                    if at_end:
                        break
        except NonFiniteLoss as err:
            kept = ("no checkpoint was written" if self.last_saved is None
                    else f"the last good checkpoint is {self.last} (step {self.last_saved})")
            self.finish("failed", error=str(err))
            print(f"sspe.train: {err}; training stopped, {kept}", file=sys.stderr)
            return 3
        except Exception as err:  # a bad file met mid-run (exit 2) or a bug: run.json says so
            self.finish("failed", error=cli.message(err))
            raise
        finally:
            bar.close()
            if log is not None:
                log.close()
        digests = distributed.gather_objects(distributed.parameter_digest(self.model), info)
        self.finish("finished", parameter_digests=digests, ranks_agree=len(set(digests)) == 1)
        if len(set(digests)) != 1:
            print("sspe.train: warning: the processes ended with different parameters", file=sys.stderr)
        return 0


if __name__ == "__main__":
    sys.exit(main())

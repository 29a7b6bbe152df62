"""The state of one training run (paper Section 3.1), driven by :func:`sspe.train.train`.

:class:`Trainer` holds the data, the model, the optimiser and its schedule, the checkpoint and the
run's files (rank 0 writes): construction reads the data and builds the model, touching no file of
the run folder; :meth:`Trainer.start` (holding the folder's lock) cleans it, restores the checkpoint
and writes ``config.json`` and ``run.json``; then, per optimiser step, :meth:`Trainer.train_step`,
:meth:`Trainer.record` (``log.jsonl``, the progress bar) and :meth:`Trainer.after_step` (the
learning-curve point, the checkpoint, and whether the run stops here).
"""

from __future__ import annotations

import contextlib
import dataclasses
import functools
import json
import math
import signal
import sys
import threading
import time
from pathlib import Path

import numpy as np
import torch
from tqdm import tqdm

from sspe import checkpoint as ckpt_io
from sspe import cli, distributed
from sspe.config import Config, flat_config
from sspe.data.bop import BopDataset
from sspe.data.pipeline import PoseDataset, add_targets, make_loader
from sspe.learning_curve import CURVE_FILE, CurveProbe, append_point
from sspe.losses import total_loss
from sspe.nn import build_model
from sspe.provenance import atomic_write_json, provenance
from sspe.rundir import clean_temporaries
from sspe.runlog import LOG_FILE, TERMS, LogWriter, truncate_log
from sspe.schedule import lr_factor

__all__ = ["Trainer", "RunSummary", "NonFiniteLoss", "SignalStop", "setting_changes", "size_prior",
           "UNTRACKED_SETTINGS"]

#: Config fields that do not change what a run computes (progress display, loader processes, how
#: often checkpoints are written, the image cache, how often the learning curve is measured):
#: ``--resume`` accepts other values of these.
UNTRACKED_SETTINGS = ("train.log_every", "train.num_workers", "train.ckpt_every", "train.cache_images",
                      "train.eval_every")


class NonFiniteLoss(RuntimeError):
    """A loss term was NaN or infinite; the message names the last good checkpoint."""


@dataclasses.dataclass(frozen=True)
class RunSummary:
    """How a call of :func:`train` ended.

    Attributes:
        out: the run folder.
        status: ``"finished"``, ``"stopped"`` (``stop_after_steps``) or ``"interrupted"`` (a signal).
        step: the last optimiser step taken (the checkpoint's).
        total_steps: the run's length.
        resumed_from: the step the call resumed from (None for a new run).
        exit_code: what ``python -m sspe.train`` exits with: 0, or 128 + the signal's number.
        run: the run's ``run.json`` (command, provenance, timings; rank 0's, {} on other ranks).
    """

    out: Path
    status: str
    step: int
    total_steps: int
    resumed_from: int | None
    exit_code: int
    run: dict

    @property
    def checkpoint(self) -> Path:
        return self.out / "last.pt"


def setting_changes(saved: dict, current: dict) -> list[str]:
    """The settings of ``current`` that differ from ``saved`` (two :meth:`Config.to_dict`), but for
    :data:`UNTRACKED_SETTINGS`: ``["train.lr 0.001 (checkpoint) vs 0.5 (this run)", ...]``."""
    before = {"variant": saved.get("variant"), **flat_config(saved)}
    after = {"variant": current.get("variant"), **flat_config(current)}
    return [f"{key} {before.get(key)!r} (checkpoint) vs {after.get(key)!r} (this run)"
            for key in sorted(set(before) | set(after))
            if key not in UNTRACKED_SETTINGS and before.get(key) != after.get(key)]


def size_prior(root, split: str, obj_id: int, min_visib_fract: float, anchor: str = "pixels",
               kpts_3d=None) -> float:
    """k (mm) of the pose head's ``"size"`` translation for ``obj_id``, from the visible masks (or,
    with ``anchor="keypoints"``, the projected keypoints ``kpts_3d``) and depths of the training
    instances of ``split`` that a run trains on (:func:`sspe.experiments.instances.size_prior_of`)."""
    # here, not at the top: sspe.experiments imports sspe.evaluate, which imports this module
    from sspe.experiments.instances import load_instances, size_prior_of

    return size_prior_of(load_instances(root, split, obj_id, min_visib_fract=min_visib_fract), anchor, kpts_3d)


class SignalStop:
    """Records SIGTERM / SIGINT so that the loop can save and leave between steps."""

    def __init__(self) -> None:
        self.signum = 0
        self._old = {}

    def install(self) -> None:
        if threading.current_thread() is not threading.main_thread():
            return  # signal handlers can only be set from the main thread; a signal then acts as usual
        for sig in (signal.SIGTERM, signal.SIGINT):
            self._old[sig] = signal.signal(sig, self._handle)

    def _handle(self, signum, frame) -> None:
        self.signum = signum

    def restore(self) -> None:
        for sig, old in self._old.items():
            signal.signal(sig, old)
        self._old = {}


class Trainer:
    """The state of one training run: data, model, optimiser, schedule, files (rank 0 writes).

    Construction reads the data and builds the model; :meth:`start` (holding ``OUT``'s lock)
    cleans, restores the checkpoint and writes the run's files.
    """

    def __init__(self, cfg: Config, obj_id: int, obj_name: str, data, out: Path, device, info, resume: bool) -> None:
        tc = self.tc = cfg.train
        self.cfg, self.obj_id, self.obj_name = cfg, obj_id, obj_name
        self.out, self.device, self.info = out, device, info
        self.use_cuda = device.type == "cuda"
        torch.manual_seed(tc.seed)  # the model's initial weights
        np.random.seed(tc.seed % 2**32)
        bop = BopDataset(data, tc.split, obj_id=obj_id, min_visib_fract=tc.min_visib_fract)
        self.data = PoseDataset(bop, obj_id, cfg, train=True)
        self.data_root, self.data_digest = str(data), bop.annotation_digest()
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
            self.probe = CurveProbe(data, tc.eval_split, obj_id, self.data.kpts_3d, tc.eval_images, tc.seed)
        self.last = out / "last.pt"
        self.step, self.resumed_from, self.changes = 0, None, []
        self.size_prior_mm = None  # k of the "size" translation: a new run's estimate, a resumed run's own
        head = self.model.head
        if head is not None and head.translation == "size" and not (resume and self.last.exists()):
            self.size_prior_mm = size_prior(data, tc.split, obj_id, tc.min_visib_fract, head.anchor,
                                            self.data.kpts_3d)
        self.clock = {"train_wall_s": 0.0, "train_cpu_s": 0.0}  # training time so far, evaluation excluded

    def start(self, resume: bool, new_settings: bool, command: list[str]) -> None:
        """Clean ``OUT``, restore the checkpoint (``--resume``), write config.json and run.json."""
        cfg, tc, info, out, device = self.cfg, self.tc, self.info, self.out, self.device
        if info.is_main:
            removed = clean_temporaries(out)
            if removed:
                print(f"sspe.train: removed {len(removed)} temporary file(s) of an earlier run in {out}",
                      file=sys.stderr)
        self._restore(resume, new_settings)
        self.last_saved = self.resumed_from
        head = self.model.head
        if head is not None and head.translation == "size":
            if self.resumed_from is None:  # a new run: k of this object, from its training split
                head.size_prior_mm.fill_(self.size_prior_mm)
            self.size_prior_mm = float(head.size_prior_mm)  # a resumed run's came with the weights
        if head is not None and head.translation == "keypoints" and self.resumed_from is None:
            head.keypoints_mm.copy_(torch.as_tensor(self.data.kpts_3d, dtype=torch.float32))  # this object's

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

        amp = str(self.amp_dtype).replace("torch.", "") if self.amp_dtype else None
        self.run_info = {
            "command": " ".join(command), "object": self.obj_name, "obj_id": self.obj_id, "variant": cfg.variant,
            "preset": cfg.preset, "data": self.data_root, "split": tc.split, "n_train_instances": len(self.data),
            "steps_per_epoch": self.steps_per_epoch, "total_steps": self.total_steps,
            "world_size": info.world_size, "device": str(device), "amp": amp, "threads": torch.get_num_threads(),
            "resumed_from": self.resumed_from, "size_prior_mm": self.size_prior_mm, "status": "running",
            "history": self._history(), "provenance": provenance(command)}
        if self.probe is not None:
            self.run_info["curve"] = {"file": CURVE_FILE, "split": self.probe.split, "every": tc.eval_every,
                                      "instances": self.probe.ids}
        if self.changes:
            self.run_info["resumed_with_changes"] = self.changes
        if info.is_main:
            truncate_log(out / LOG_FILE, self.step)
            # the points after the checkpoint are measured again; a new run measures step 0 again
            truncate_log(out / CURVE_FILE, self.step if self.step > 0 else -1)
            atomic_write_json(out / "config.json", cfg.to_dict())
            atomic_write_json(out / "run.json", self.run_info)
        self.started = time.time()

    def _history(self) -> list[dict]:
        """The earlier invocations whose steps this run continues (empty for a new run): for each,
        the steps it contributed (``from_step`` to ``to_step``, the checkpoint resumed from), its
        command, git state, date and status, from the run.json it left (a run resumed several times
        keeps them all, so the commits behind every step stay on record)."""
        if self.resumed_from is None:
            return []
        try:
            earlier = json.loads((self.out / "run.json").read_text(encoding="utf-8"))
        except (OSError, ValueError):
            return [{"from_step": None, "to_step": self.resumed_from, "command": None, "git": None, "date": None,
                     "status": "unknown (no readable run.json)"}]
        prov = earlier.get("provenance") or {}
        return [*earlier.get("history", []),
                {"from_step": earlier.get("resumed_from") or 0, "to_step": self.resumed_from,
                 "command": earlier.get("command"), "git": prov.get("git"), "date": prov.get("date"),
                 "status": earlier.get("status")}]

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

    def train_step(self, batch: dict, generator: torch.Generator, stop: SignalStop) -> tuple[dict, bool]:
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

    @contextlib.contextmanager
    def outputs(self):
        """Open ``log.jsonl`` and the progress bar for the step loop; record a failure in run.json."""
        self.bar = tqdm(total=self.total_steps, initial=self.step, disable=not self.info.is_main, dynamic_ncols=True,
                        mininterval=0.5, desc=f"{self.cfg.variant} {self.obj_name}", file=sys.stderr)
        self.log = LogWriter(self.out / LOG_FILE) if self.info.is_main else None
        self.cpu0 = time.process_time()
        self.model.train()
        try:
            yield
        except NonFiniteLoss as err:
            kept = ("no checkpoint was written" if self.last_saved is None
                    else f"the last good checkpoint is {self.last} (step {self.last_saved})")
            self.finish("failed", error=str(err))
            raise NonFiniteLoss(f"{err}; training stopped, {kept}") from None
        except Exception as err:  # a bad file met mid-run (exit 2) or a bug: run.json says so
            self.finish("failed", error=cli.message(err))
            raise
        finally:
            self.bar.close()
            if self.log is not None:
                self.log.close()

    def epoch_batches(self):
        """The batches of the current epoch from the current step on (the sampler skips those done)."""
        self.epoch, batch_in_epoch = divmod(self.step, self.steps_per_epoch)
        self.sampler.set_epoch(self.epoch, batch_in_epoch * self.per_rank)
        self.tic = (time.perf_counter(), time.process_time())
        return self.loader

    def step_seed(self) -> int:
        """The seed of the next step's random draws: a function of (seed, step, rank) only, so that
        an interrupted and resumed run draws what an uninterrupted one does."""
        return (self.tc.seed * 1_000_003 + self.step) * 1009 + self.info.rank

    def record(self, terms: dict) -> None:
        """Count the step's time as training time; log it and show it (rank 0)."""
        toc = (time.perf_counter(), time.process_time())
        self.clock["train_wall_s"] += toc[0] - self.tic[0]
        self.clock["train_cpu_s"] += toc[1] - self.tic[1]
        ips, self.tic = self.tc.batch_size / max(toc[0] - self.tic[0], 1e-9), toc
        if not self.info.is_main:
            return
        self.log.write({"step": self.step, "epoch": self.epoch, "lr": self.optimizer.param_groups[0]["lr"],
                        **{k: round(v, 6) for k, v in terms.items()}, "images_per_s": round(ips, 2),
                        "time_s": round(time.time() - self.started, 3),
                        "cpu_s": round(time.process_time() - self.cpu0, 3)})
        if self.step % self.tc.log_every == 0 or self.step == self.total_steps:
            self.bar.set_postfix({k: f"{v:.4g}" for k, v in terms.items()} | {"img/s": f"{ips:.1f}"}, refresh=False)
        self.bar.update(1)

    def after_step(self, signalled: bool, stop: SignalStop, stop_after: int | None) -> RunSummary | None:
        """The learning-curve point and the checkpoint due at this step; a summary when the run stops."""
        tc, at_end = self.tc, self.step >= self.total_steps
        if tc.eval_every > 0 and (self.step % tc.eval_every == 0 or at_end):
            self.curve_point()  # before the checkpoint of this step: a resumed run keeps it
            self.tic = (time.perf_counter(), time.process_time())  # evaluation is not training time
        if self.step % tc.ckpt_every == 0 or at_end or signalled or self.step == stop_after:
            self.save()
        if signalled:
            signum = signal.Signals(stop.signum or signal.SIGTERM)  # another rank's signal
            self.finish("interrupted", signal=signum.name)
            print(f"sspe.train: {signum.name} at step {self.step}: checkpoint saved to {self.last}; "
                  "continue with --resume", file=sys.stderr)
            return self.summary("interrupted", 128 + int(signum))
        if self.step == stop_after:
            self.finish("stopped")
            print(f"sspe.train: stopped after step {self.step} (--stop-after-steps); checkpoint {self.last}",
                  file=sys.stderr)
            return self.summary("stopped", 0)
        return self.finished() if at_end else None

    def finished(self) -> RunSummary:
        digests = distributed.gather_objects(distributed.parameter_digest(self.model), self.info)
        self.finish("finished", parameter_digests=digests, ranks_agree=len(set(digests)) == 1)
        if len(set(digests)) != 1:
            print("sspe.train: warning: the processes ended with different parameters", file=sys.stderr)
        return self.summary("finished", 0)

    def summary(self, status: str, exit_code: int) -> RunSummary:
        return RunSummary(self.out, status, self.step, self.total_steps, self.resumed_from, exit_code,
                          dict(self.run_info) if self.info.is_main else {})


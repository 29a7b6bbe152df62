"""Training of one model for one object (paper Section 3.1): ``python -m sspe.train``::

    python -m sspe.train --preset {tiny,cpu,paper} --variant SSPE-ours --object holepuncher \\
        --data data/synth/cpu --out runs/cpu/SSPE-ours/holepuncher [--resume] [--seed S] \\
        [--set train.batch_size=16 --set loss.mining=random ...] [--device auto|cpu|cuda]
    torchrun --nproc_per_node 8 -m sspe.train --preset paper ...   # DistributedDataParallel

or from Python, with the same behaviour and files (:func:`train`; the run's state is
:class:`sspe.trainer.Trainer`)::

    summary = train(make_config("SSPE-ours", "cpu"), "data/synth/cpu", "holepuncher", "runs/x")

Section 3.1: one model per object; Adam, learning rate 1e-3 divided by 10 after 50 %, 75 % and 90 %
of the iterations (a step-based schedule over ``epochs x steps per epoch``, or ``train.max_steps``);
the loss of Eq. (7) with the variant's weights (:func:`sspe.losses.total_loss`). Batch size is the
total over all processes (32 for ``paper``), split evenly between them.

The pose head's k (``size_prior_mm`` of the ``"size"`` translation) is estimated once, at the start
of a new run, from the training split's visible masks and depths
(:func:`sspe.experiments.instances.size_prior_of`, as the head studies do), and travels with
the weights (a buffer), in the checkpoint (``size_prior_mm``) and in ``run.json``.

Recipe options of ``config.train`` beyond the paper, all off by default: a linear learning-rate
warm-up (``warmup_steps``, :func:`sspe.schedule.lr_factor`); an augmentation curriculum (``augment_after_steps``,
:mod:`sspe.data.pipeline`); a two-phase schedule (``pose_after_steps``: lambda_p = lambda_t = 0
before that step, the segmentation and vector terms alone); decoded images cached in memory
(``cache_images``); and a learning curve (``eval_every``, ``OUT/curve.jsonl``, :mod:`sspe.learning_curve`).

On CUDA, bf16 autocast (fp16 with loss scaling where bf16 is unsupported) and channels-last
(``train.amp``, ``train.channels_last``); on a CPU, float32. ``OUT`` receives ``config.json``,
``run.json`` (command, versions, hardware, status, and ``history``: the earlier invocations a
resumed run continues), ``log.jsonl`` (every loss term of every step, :mod:`sspe.runlog`),
``curve.jsonl`` (with ``train.eval_every``) and ``last.pt`` (every ``train.ckpt_every`` steps, at the
end, on SIGTERM / Ctrl-C, :mod:`sspe.checkpoint`). ``--resume`` continues from ``OUT/last.pt``; on
a CPU an interrupted and resumed run ends with exactly the weights of an uninterrupted one,
because every random draw depends only on (seed, step) or (seed, epoch, sample) and all states
are restored.

One run owns ``OUT`` (:func:`sspe.rundir.claim_folder`): a second process started on it exits with
status 2, naming the first one's pid, and touches nothing, as does one whose ``OUT`` is ``--data``,
lies inside it or inside another run or dataset; the owner first removes the temporaries that a
killed run left. ``--resume`` refuses settings that differ from the
checkpoint's (every config field but ``train.log_every``, ``train.num_workers`` and
``train.ckpt_every``, and the data: :meth:`sspe.data.bop.BopDataset.annotation_digest`), listing them;
``--new-settings`` continues with the new ones (the learning rate and schedule included) and
records the differences in ``run.json`` (``resumed_with_changes``) and on stderr. A run that
fails ends with ``run.json`` status ``"failed"`` and the error.

Exit codes: 0 done (or stopped at ``--stop-after-steps``), 2 bad input (one line naming the file
or argument, :mod:`sspe.cli`), 3 non-finite loss (the last good checkpoint is kept), 128 + signal
number after SIGTERM (143) or SIGINT (130).
"""

from __future__ import annotations

import argparse
import json
import os
import sys
from pathlib import Path

import torch

from sspe import cli, distributed
from sspe.config import PRESETS, VARIANTS, Config, flat_config, make_config, parse_overrides  # noqa: F401 (re-exported)
from sspe.data.bop_files import resolve_object
from sspe.distributed import resolve_device
from sspe.rundir import claim_folder
from sspe.trainer import (UNTRACKED_SETTINGS, NonFiniteLoss, RunSummary, SignalStop, Trainer,
                          setting_changes, size_prior)

__all__ = ["train", "RunSummary", "NonFiniteLoss", "main", "build_parser", "parse_overrides", "equivalent_command",
           "STOP_ENV", "UNTRACKED_SETTINGS", "setting_changes", "size_prior"]

#: Environment variable equivalent to ``--stop-after-steps`` (simulates an interruption).
STOP_ENV = "SSPE_STOP_AFTER"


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
    p.add_argument("--seed", type=cli.seed, default=None, help="seed (default: the config's train.seed)")
    p.add_argument("--set", dest="overrides", action="append", default=[], metavar="KEY=VALUE",
                   help="override a config field, e.g. train.batch_size=16 (JSON, parsed against the field's type)")
    p.add_argument("--device", choices=("auto", "cpu", "cuda"), default="auto")
    p.add_argument("--threads", type=cli.threads, default=None, help="torch CPU threads (default: torch's choice)")
    p.add_argument("--stop-after-steps", type=cli.int_in(1), default=None, help=argparse.SUPPRESS)
    return p


def _object(name: str | int, data) -> tuple[int, str]:
    """(BOP id, name) of ``--object`` in the dataset ``data`` (:func:`sspe.data.bop_files.resolve_object`:
    an id, a name of its ``models/names.json``, or a LINEMOD name)."""
    return resolve_object(data, name)  # the message lists the valid names


def equivalent_command(config: Config, data, object: str | int, out, *, resume: bool = False,
                       new_settings: bool = False, device: str = "auto", threads: int | None = None) -> list[str]:
    """The ``python -m sspe.train`` command line that trains what :func:`train` was called with:
    the preset and variant, and a ``--set`` for every field that differs from the preset's."""
    base = make_config(config.variant, config.preset).to_dict()
    preset_fields = flat_config(base)
    sets = [f"--set={key}={json.dumps(value)}" for key, value in flat_config(config.to_dict()).items()
            if preset_fields.get(key) != value]
    return ["python", "-m", "sspe.train", "--preset", config.preset, "--variant", config.variant,
            "--object", str(object), "--data", str(data), "--out", str(out), *sets,
            *(["--resume"] if resume else []), *(["--new-settings"] if new_settings else []),
            *(["--device", device] if device != "auto" else []),
            *(["--threads", str(threads)] if threads is not None else [])]


def train(config: Config, data: str | os.PathLike, object: str | int, out: str | os.PathLike, *,
          resume: bool = False, new_settings: bool = False, device: str = "auto", threads: int | None = None,
          stop_after_steps: int | None = None, command: list[str] | None = None) -> RunSummary:
    """Train one network for one object (paper Section 3.1) into the run folder ``out``.

    Args:
        config: the run's settings (:func:`sspe.config.make_config`).
        data: BOP dataset root (the synthetic benchmark, ``lm`` or ``lmo``).
        object: a LINEMOD object name or a BOP id.
        out: the run folder (``config.json``, ``run.json``, ``log.jsonl``, ``curve.jsonl``, ``last.pt``).
        resume: continue from ``out/last.pt`` (a new run when there is none).
        new_settings: with ``resume``, continue although ``config`` differs from the checkpoint's.
        device: ``"auto"``, ``"cpu"`` or ``"cuda"`` (:func:`sspe.distributed.resolve_device`).
        threads: torch CPU threads during the call (default: torch's); restored afterwards.
        stop_after_steps: save and stop after this step (an interruption on purpose).
        command: the command line recorded in ``run.json`` (default: :func:`equivalent_command`).

    Returns:
        A :class:`RunSummary`; a signal (SIGTERM, Ctrl-C) saves the checkpoint and returns status
        ``"interrupted"``.

    Raises:
        ValueError: bad settings, data or folder (another run owning ``out`` included), naming them.
        NonFiniteLoss: a NaN or infinite loss; the last good checkpoint is kept.
    """
    if not isinstance(config, Config):
        raise ValueError(f"expected config a sspe.config.Config (make_config), got {type(config).__name__}")
    if new_settings and not resume:
        raise ValueError("--new-settings continues a checkpoint with other settings: it needs --resume")
    if threads is not None and threads < 1:
        raise ValueError(f"expected --threads a positive number, got {threads}")
    if stop_after_steps is not None and stop_after_steps < 1:
        raise ValueError(f"expected stop_after_steps >= 1, got {stop_after_steps}")
    obj_id, obj_name = _object(object, data)
    stop, old_threads = SignalStop(), torch.get_num_threads()
    stop.install()
    if threads is not None:
        torch.set_num_threads(threads)
    dev = resolve_device(device, distributed.from_env().local_rank)
    info = distributed.init(dev.type == "cuda")
    try:
        if command is None:
            command = equivalent_command(config, data, object, out, resume=resume, new_settings=new_settings,
                                         device=device, threads=threads)
        if info.active:  # python -m sspe.train ... -> torchrun --nproc_per_node N -m sspe.train ...
            command = ["torchrun", "--nproc_per_node", str(info.local_world_size), *command[1:]]
        run = Trainer(config, obj_id, obj_name, data, Path(out), dev, info, resume)  # touches no file of out
        # one owner; a second process stops here, as does an --out that is the data or lies in it
        lock = claim_folder(out, {"--data": data}, own=("run.json", "last.pt")) if info.is_main else None
        try:
            run.start(resume, new_settings, command)
            return _loop(run, stop, stop_after_steps)
        finally:
            if lock is not None:
                lock.release()
    finally:
        distributed.shutdown(info)
        stop.restore()
        torch.set_num_threads(old_threads)


def _loop(run: Trainer, stop: SignalStop, stop_after: int | None) -> RunSummary:
    """The step loop: to ``total_steps``, a signal, ``stop_after`` or a non-finite loss."""
    generator = torch.Generator(device=run.device)
    with run.outputs():  # log.jsonl, the progress bar; run.json records a failure
        if run.step == 0 and run.tc.eval_every > 0:
            run.curve_point()  # the untrained network
        while run.step < run.total_steps:  # one pass per epoch; a resumed run starts mid-epoch
            for batch in run.epoch_batches():
                generator.manual_seed(run.step_seed())  # the step's pixels and triplet mining
                terms, signalled = run.train_step(batch, generator, stop)  # run.step += 1
                run.record(terms)
                ended = run.after_step(signalled, stop, stop_after)  # curve point, checkpoint, stop?
                if ended is not None:
                    return ended
    return run.finished()


def main(argv: list[str] | None = None) -> int:
    """``python -m sspe.train ...``: parse the arguments and call :func:`train`; returns the exit code."""
    return cli.main(build_parser(), _main, argv)


def _main(args, argv: list[str]) -> int:
    overrides = parse_overrides(args.overrides)
    if args.seed is not None:
        overrides["train.seed"] = args.seed
    stop_after = args.stop_after_steps or (int(os.environ[STOP_ENV]) if os.environ.get(STOP_ENV) else None)
    try:
        summary = train(make_config(args.variant, args.preset, **overrides), args.data, args.object, args.out,
                        resume=args.resume, new_settings=args.new_settings, device=args.device,
                        threads=args.threads, stop_after_steps=stop_after,
                        command=["python", "-m", "sspe.train", *argv])
    except NonFiniteLoss as err:
        print(f"sspe.train: {err}", file=sys.stderr)
        return 3
    return summary.exit_code


if __name__ == "__main__":
    sys.exit(main())

"""Training made visible: loss curves, the learning-rate schedule and the presets (Section 3.1).

The paper trains with the loss of Eq. (7), L = lambda_s L_s + lambda_k L_k + lambda_p L_p + lambda_t L_t,
and Adam at 1e-3 divided by 10 after 50, 75 and 90 % of the data. This module draws what
:mod:`sspe.train` does (the training samples themselves are :mod:`sspe.viz.augmentation`'s):

* :func:`weighted_terms`, :func:`plot_loss_curves`: every term of a run's ``log.jsonl``
  (:func:`sspe.runlog.read_log`), raw and weighted by the lambdas of Eq. (7);
* :func:`lr_curve`, :func:`plot_lr_schedule`: the step-based schedule of :func:`sspe.schedule.lr_factor`;
* :func:`preset_table`: the presets of :mod:`sspe.config` side by side;
* :func:`teaching_run`: the length of the book's live training run (:attr:`sspe.scale.BookScale.teaching_steps`);
* :data:`CURVE_PANELS`, :func:`plot_learning_curve`: a run's learning curve (``curve.jsonl``,
  :mod:`sspe.learning_curve`) against training time, with the targets drawn;
* :func:`plot_keypoint_tolerance`: voting + PnP's recall against the keypoints' error
  (:func:`sspe.experiments.e2e_limits.limits`), with the network's own keypoints marked.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from dataclasses import dataclass

import matplotlib.pyplot as plt
import numpy as np
from matplotlib.axes import Axes
from matplotlib.figure import Figure

import sspe.config as sspe_config
from sspe.config import Config, LossConfig, TrainConfig
from sspe.results import Table
from sspe.runlog import TERMS
from sspe.scale import BOOK_SCALES
from sspe.viz.style import COLOURS, WIDTH_IN, panels
from sspe.schedule import lr_factor

__all__ = [
    "TeachingRun", "teaching_run", "CODE_EPOCHS", "WEIGHTS", "weighted_terms",
    "plot_loss_curves", "CURVE_PANELS", "plot_learning_curve", "plot_keypoint_tolerance", "lr_curve", "plot_lr_schedule", "PRESET_FIELDS", "preset_table",
]


#: Epochs of the schedule in the authors' committed config (the rate halved every 20 epochs).
CODE_EPOCHS = 240




@dataclass(frozen=True)
class TeachingRun:
    """The live run of the training chapter: two invocations of the trainer, the second resuming.

    Attributes:
        steps: optimiser steps of the whole live run.
        interrupt_at: the first invocation stops after this step (``--stop-after-steps``), the second
            continues from its checkpoint (``--resume``).
        preset_steps: the preset's own ``train.max_steps`` (the full run).
        threads: torch threads of the trainer (``--threads``): 1, because the preset's loader worker
            takes the second of the two cores.
    """

    steps: int
    interrupt_at: int
    preset_steps: int
    threads: int = 1

    @property
    def stops_early(self) -> bool:
        """Whether the second invocation also needs ``--stop-after-steps`` (a prefix of the preset's run)."""
        return self.steps < self.preset_steps


def teaching_run(config: Config) -> TeachingRun:
    """The live run's length for ``config``'s preset (:attr:`sspe.scale.BookScale.teaching_steps`).

    Raises:
        ValueError: the preset has no teaching length (``paper``) or no ``train.max_steps``.
    """
    if not isinstance(config, Config):
        raise ValueError(f"expected a Config, got {type(config).__name__}")
    if config.preset not in BOOK_SCALES or config.train.max_steps is None:
        raise ValueError(f"expected a config of preset {sorted(BOOK_SCALES)} with train.max_steps, got preset "
                         f"{config.preset!r} (max_steps {config.train.max_steps!r})")
    total = config.train.max_steps
    limit = BOOK_SCALES[config.preset].teaching_steps
    steps = total if limit is None else min(total, limit)
    if steps < 2:
        raise ValueError(f"expected at least 2 steps for a run that is interrupted and resumed, got {steps}")
    return TeachingRun(steps=steps, interrupt_at=steps // 2, preset_steps=total)


# --------------------------------------------------------------------------- the training log

#: Loss term of ``log.jsonl`` -> its weight in :class:`~sspe.config.LossConfig` (Eq. 7).
WEIGHTS = {"seg": "lambda_s", "vector": "lambda_k", "pose": "lambda_p", "triplet": "lambda_t"}


def weighted_terms(log: Mapping[str, np.ndarray], loss: LossConfig) -> dict[str, np.ndarray]:
    """Each logged term times its lambda of Eq. (7); their sum is the logged ``total``.

    Args:
        log: :func:`sspe.runlog.read_log`'s dict.
        loss: the run's loss config (its lambdas).

    Returns:
        {term: (S,) weighted values} for the terms in the log whose weight is positive; 0 at the
        steps where the term was not computed (NaN in :func:`sspe.runlog.read_log`: the first phase of a
        two-phase run), which added nothing to that step's total.
    """
    if not isinstance(loss, LossConfig):
        raise ValueError(f"expected a LossConfig, got {type(loss).__name__}")
    return {t: getattr(loss, w) * np.nan_to_num(np.asarray(log[t], dtype=np.float64), nan=0.0)
            for t, w in WEIGHTS.items() if t in log and getattr(loss, w) > 0}


_TERM_LABEL = {"total": r"$\mathcal{L}$ (total)", "seg": r"$\mathcal{L}_s$ (seg)",
               "vector": r"$\mathcal{L}_k$ (vector)", "pose": r"$\mathcal{L}_p$ (pose)",
               "triplet": r"$\mathcal{L}_t$ (triplet)"}
_TERM_COLOUR = {"total": "black", "seg": COLOURS["blue"], "vector": COLOURS["orange"], "pose": COLOURS["green"],
                "triplet": COLOURS["vermillion"]}


def plot_loss_curves(log: Mapping[str, np.ndarray], loss: LossConfig, resumed_at: int | None = None,
                     smooth: int = 1) -> Figure:
    """Every loss term of a run: raw (log scale), and weighted by Eq. (7)'s lambdas (stacked).

    Args:
        log: :func:`sspe.runlog.read_log`'s dict.
        loss: the run's loss config.
        resumed_at: optional step after which the run was resumed (a dashed line).
        smooth: width of a moving average drawn over the raw curves (1: none).

    Returns:
        A Figure with two Axes: raw terms, and the weighted contributions with the total.
    """
    terms = [t for t in TERMS if t in log]
    if "step" not in log or not terms:
        raise ValueError(f"expected a log with 'step' and loss terms {TERMS}, got keys {sorted(log)}")
    if isinstance(smooth, bool) or not isinstance(smooth, int) or smooth < 1:
        raise ValueError(f"expected smooth a positive int, got {smooth!r}")
    steps = np.asarray(log["step"])
    fig, (ax_raw, ax_w) = panels(2, cols=1, height=3.6, sharex=True)
    for t in terms:
        y = np.asarray(log[t], dtype=np.float64)
        line, = ax_raw.plot(steps, y, color=_TERM_COLOUR[t], alpha=0.35 if smooth > 1 else 1.0,
                            label=_TERM_LABEL[t])
        if smooth > 1 and len(y) >= smooth:
            kernel = np.ones(smooth) / smooth
            ax_raw.plot(steps[smooth - 1:], np.convolve(y, kernel, mode="valid"), color=line.get_color())
    ax_raw.set_yscale("log")
    ax_raw.set_title("each term, unweighted")
    weighted = weighted_terms(log, loss)
    names = list(weighted)
    ax_w.stackplot(steps, *[weighted[t] for t in names], colors=[_TERM_COLOUR[t] for t in names], alpha=0.6,
                   labels=[f"{getattr(loss, WEIGHTS[t]):g} x {_TERM_LABEL[t]}" for t in names])
    if "total" in log:
        ax_w.plot(steps, log["total"], color="black", lw=1, label=_TERM_LABEL["total"])
    ax_w.set_title(r"weighted by $\lambda$ (Eq. 7): what the optimiser sees")
    for ax in (ax_raw, ax_w):
        if resumed_at is not None:
            ax.axvline(resumed_at, color="0.4", ls="--", lw=1)
            ax.annotate("resumed", (resumed_at, 0), xycoords=("data", "axes fraction"), xytext=(3, 4),
                        textcoords="offset points", fontsize=9, color="0.3")
        ax.grid(alpha=0.3)
        ax.legend(fontsize=9, ncol=2, framealpha=0.8)
    ax_w.set_xlabel("optimiser step")  # the panels share it
    ax_raw.set_ylabel("loss")
    fig.tight_layout()
    return fig


# --------------------------------------------------------------------------- the learning curve

#: The panels of :func:`plot_learning_curve`: (title, [(key of a curve point, label)], y label, log scale).
CURVE_PANELS = (
    ("vector field", [("angle_deg", "median angle on the true mask")], "degrees", True),
    ("mask", [("mask_iou", "IoU with the true mask")], "IoU", False),
    ("keypoints", [("kpt_err_px", "voted keypoint error (median)")], "view pixels", True),
    ("pose", [("add_recall", "RANSAC voting + PnP"), ("head_add_recall", "pose head")], "ADD(-S) recall (%)", False),
)


def plot_learning_curve(points: Sequence[Mapping], targets: Mapping[str, float] | None = None,
                        x: str = "minutes", pose_after: int | None = None) -> Figure:
    """A run's learning curve: the four panels of :data:`CURVE_PANELS` against training time.

    Args:
        points: the records of :func:`sspe.learning_curve.read_curve` (step order).
        targets: optional key -> value drawn as a dotted line in its panel (e.g. ``{"angle_deg": 10}``).
        x: ``"minutes"`` (training wall-clock, evaluation excluded), ``"images"`` or ``"step"``.
        pose_after: optional step at which the pose terms joined (a dashed line).

    Returns:
        A Figure with one Axes per panel. A missing value (``None``: an infinite median) is a gap.
        Where the points record ``oracle_window`` (the window cut around the true mask instead of
        the first pass's, :mod:`sspe.learning_curve`), each series has a dashed twin of its colour.
    """
    if not points or any("step" not in p for p in points):
        raise ValueError("expected learning-curve points with a 'step' (sspe.learning_curve.read_curve)")
    axis = {"minutes": lambda p: p["train_wall_s"] / 60.0, "images": lambda p: p["images"], "step": lambda p: p["step"]}
    if x not in axis:
        raise ValueError(f"expected x in {sorted(axis)}, got {x!r}")
    xs = np.array([axis[x](p) for p in points], dtype=np.float64)
    fig, axes = panels(len(CURVE_PANELS), cols=2, height=2.9)
    oracle_drawn = False
    for ax, (title, series, ylabel, log_scale) in zip(axes, CURVE_PANELS):
        for key, label in series:
            if not any(key in p for p in points):
                continue
            ys = np.array([np.nan if p.get(key) is None else p[key] for p in points], dtype=np.float64)
            line, = ax.plot(xs, ys, marker="o", ms=3, label=label)
            oracle = [p.get("oracle_window", {}).get(key) for p in points]
            if any(v is not None for v in oracle):  # the same network on windows cut around the true mask
                ax.plot(xs, np.array([np.nan if v is None else v for v in oracle], dtype=np.float64), ls="--",
                        marker=".", ms=3, color=line.get_color(), label=f"_{label}, true-mask window")
                oracle_drawn = True
            if targets and key in targets:
                ax.axhline(targets[key], color="0.3", ls=":", lw=1.2)
                ax.annotate(f"target {targets[key]:g}", (0, targets[key]), xycoords=("axes fraction", "data"),
                            xytext=(3, 3), textcoords="offset points", fontsize=9, color="0.3")
        if pose_after is not None and x == "step":
            ax.axvline(pose_after, color="0.5", ls="--", lw=1)
        elif pose_after is not None:
            at = [xv for xv, p in zip(xs, points) if p["step"] >= pose_after]
            if at:
                ax.axvline(at[0], color="0.5", ls="--", lw=1)
        if log_scale:
            ax.set_yscale("log")
        ax.set_title(title, fontsize=10)
        ax.set_xlabel({"minutes": "training minutes", "images": "training images", "step": "optimiser step"}[x])
        ax.set_ylabel(ylabel)
        ax.grid(alpha=0.3)
        if len(series) > 1:
            ax.legend(fontsize=9)
    if oracle_drawn:  # one key for the line styles, below the panels
        from matplotlib.lines import Line2D

        styles = [Line2D([], [], color="0.3", marker="o", ms=3, label="through the test pipeline (first-pass window)"),
                  Line2D([], [], color="0.3", ls="--", marker=".", ms=3, label="window cut around the true mask")]
        fig.legend(handles=styles, loc="lower center", ncol=2, fontsize=9, frameon=False)
        fig.tight_layout(rect=(0, 0.05, 1, 1))
    else:
        fig.tight_layout()
    return fig


def plot_keypoint_tolerance(limits: Mapping[str, Mapping], ax: Axes | None = None, target: float | None = None) -> Axes:
    """How close the keypoints must be: recall of PnP on noisy true keypoints against their error.

    Args:
        limits: split -> the output of :func:`sspe.experiments.e2e_limits.limits` (a model record's
            ``limits``): its ``keypoint_tolerance`` levels are drawn as a line, and its rows with the
            network's vectors as points at their median voted-keypoint error and recall.
        ax: optional Axes to draw on.
        target: optional recall (%) drawn as a dotted line.

    Returns:
        The Axes: x the median keypoint error (view pixels), y the ADD(-S) recall at 0.1 d (%).
    """
    if not limits or any("keypoint_tolerance" not in lim or "rows" not in lim for lim in limits.values()):
        raise ValueError("expected split -> limits with 'rows' and 'keypoint_tolerance' "
                         "(sspe.experiments.e2e_limits.limits)")
    if ax is None:
        _, ax = plt.subplots(figsize=(WIDTH_IN, 3.8))
    markers = {"pipeline": ("o", "test pipeline"), "oracle_window": ("s", "window from the true mask"),
               "oracle_window_mask": ("^", "+ the true mask")}
    for split, lim in limits.items():
        tol = lim["keypoint_tolerance"]
        line, = ax.plot([t["kpt_err_px"] for t in tol], [t["add_recall"] for t in tol], marker=".",
                        label=f"true keypoints + independent noise ({split})")
        for row, (marker, label) in markers.items():
            r = lim["rows"].get(row)
            if r is not None and r["kpt_err_px"] is not None:
                ax.plot([r["kpt_err_px"]], [r["add_recall"]], marker=marker, ls="none", ms=7, mfc="none",
                        color=line.get_color(), label=f"network: {label} ({split})")
    if target is not None:
        ax.axhline(target, color="0.3", ls=":", lw=1.2)
    ax.set_xlabel("median voted-keypoint error (view pixels)")
    ax.set_ylabel(f"{next(iter(limits.values())).get('metric', 'ADD')} recall at 0.1 d (%)")
    ax.set_ylim(-3, 103)
    ax.grid(alpha=0.3)
    ax.legend(fontsize=9)
    return ax


# --------------------------------------------------------------------------- the schedule


def _total_steps(train: TrainConfig, steps_per_epoch: int) -> int:
    return train.max_steps if train.max_steps is not None else train.epochs * steps_per_epoch


def lr_curve(train: TrainConfig, steps_per_epoch: int) -> tuple[np.ndarray, np.ndarray]:
    """The learning rate at every optimiser step of a run (:func:`sspe.schedule.lr_factor`).

    Args:
        train: the train section (``lr``, ``lr_milestones``, ``lr_gamma``, ``epochs``, ``max_steps``).
        steps_per_epoch: optimiser steps per epoch (training instances // batch size).

    Returns:
        (steps, lr): (T,) step indices 0..T-1 and the rate used at each, T the run's total steps.
    """
    if not isinstance(train, TrainConfig):
        raise ValueError(f"expected a TrainConfig, got {type(train).__name__}")
    if isinstance(steps_per_epoch, bool) or not isinstance(steps_per_epoch, int) or steps_per_epoch < 1:
        raise ValueError(f"expected steps_per_epoch a positive int, got {steps_per_epoch!r}")
    total = _total_steps(train, steps_per_epoch)
    steps = np.arange(total)
    lr = np.array([train.lr * lr_factor(int(s), total, train.lr_milestones, train.lr_gamma,
                                         warmup_steps=train.warmup_steps) for s in steps])
    return steps, lr


def plot_lr_schedule(schedules: Mapping[str, TrainConfig], steps_per_epoch: int, ax: Axes | None = None) -> Axes:
    """Learning rate against epochs for one or more train configs (log scale), milestones marked.

    Args:
        schedules: {label: train section}.
        steps_per_epoch: optimiser steps per epoch, shared by the schedules.
        ax: axes to draw in; default a new figure.
    """
    if not isinstance(schedules, Mapping) or not schedules:
        raise ValueError(f"expected a non-empty mapping label -> TrainConfig, got {schedules!r}")
    if ax is None:
        _, ax = plt.subplots(figsize=(WIDTH_IN, 3.2))
    for k, (label, train) in enumerate(schedules.items()):
        steps, lr = lr_curve(train, steps_per_epoch)
        colour = f"C{k}"
        ax.step(steps / steps_per_epoch, lr, where="post", color=colour, label=label)
        total = len(steps)
        if k == 0:
            for m in train.lr_milestones:
                epoch = round(m * total) / steps_per_epoch
                ax.axvline(epoch, color=colour, ls=":", lw=1)
                ax.annotate(f"{100 * m:g} %", (epoch, 1), xycoords=("data", "axes fraction"), xytext=(2, -10),
                            textcoords="offset points", fontsize=9, color=colour)
    ax.set_yscale("log")
    ax.set_xlabel("epoch")
    ax.set_ylabel("learning rate")
    ax.grid(alpha=0.3)
    ax.legend(fontsize=9, loc="lower left")
    return ax


# --------------------------------------------------------------------------- presets

#: (label, section, field) rows of :func:`preset_table`.
PRESET_FIELDS = (
    ("network input (H, W) px", "train", "input_size"),
    ("input policy", "train", "crop"),
    ("whole-image share of training samples", "train", "full_view_prob"),
    ("ResNet-18 base width", "model", "base_channels"),
    ("keypoints n", "model", "n_keypoints"),
    ("vectors per keypoint m", "model", "m_vectors"),
    ("batch size", "train", "batch_size"),
    ("epochs", "train", "epochs"),
    ("optimiser steps (max_steps)", "train", "max_steps"),
    ("loader workers", "train", "num_workers"),
    ("checkpoint every (steps)", "train", "ckpt_every"),
)


def preset_table(names: Sequence[str] = tuple(sspe_config.PRESETS), variant: str = "SSPE-ours") -> Table:
    """The presets side by side, read from :func:`sspe.config.make_config` (one row per field)."""
    names = list(names)
    unknown = [n for n in names if n not in sspe_config.PRESETS]
    if not names or unknown:
        raise ValueError(f"expected preset names from {list(sspe_config.PRESETS)}, got {names}")
    configs = [sspe_config.make_config(variant, preset=n) for n in names]
    rows = []
    for label, section, name in PRESET_FIELDS:
        values = [getattr(getattr(c, section), name) for c in configs]
        cells = []
        for c, v in zip(configs, values):
            if name == "full_view_prob" and c.train.crop != "object":
                v = "-"
            elif name == "max_steps" and v is None:
                v = "epochs x steps per epoch"
            elif name == "input_size":
                v = f"{v[0]} x {v[1]}"
            cells.append(v)
        rows.append([f"{label} ({section}.{name})", *cells])
    return Table(f"Presets of sspe.config ({variant})", ["setting", *names], rows, digits=2)



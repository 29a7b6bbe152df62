"""The balance of Eq. (7)'s pose and triplet terms on Phi_s, read from head-training statistics (Sec. 2.2).

L = lambda_s L_s + lambda_k L_k + lambda_p L_p + lambda_t L_t (Eq. 7). In a pose head both last terms
reach Phi_s: the pose loss through Phi_g and the pose, the triplet term (Eq. 2) on the features
directly. Which of them steers Phi_s is a matter of the size of their gradients there, and the pose
term's size is set by its length unit (``loss.pose_unit_mm``; :func:`sspe.losses.pose_loss`).

The trainer of the option studies (:mod:`sspe.experiments.head_training`) records, for heads with
both terms, ``experiment.training.gradient_norms_phi_s`` in every evaluation file: at 11 steps the norm
of the gradient of lambda_p L_p and of lambda_t L_t over Phi_s's parameters; and ``final_loss``, each
term's mean over the last 10 % of the steps. This module reads them:

* :func:`gradient_balance`: per option row of a study (e.g. ``"SSPE-ours/default"`` and
  ``"SSPE-ours/pose_unit=m"`` of :mod:`sspe.experiments.head_design`), the norms of every run (object x
  seed) and its final losses, the pose loss converted to mm;
* :func:`plot_gradient_balance`: the two norms over training, and the final weighted terms;
* :func:`balance_table`: the final losses against the margin, and the ratio of the norms.
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass

import numpy as np
from matplotlib.figure import Figure

from sspe.results import Estimate, Table, as_results
from sspe.viz.style import panels

__all__ = ["Balance", "gradient_balance", "plot_gradient_balance", "balance_table"]

TERMS = ("pose", "triplet")


@dataclass(frozen=True)
class Balance:
    """One option row's runs (object x seed; each training once, whichever split its file scores).

    Attributes:
        option: the row, e.g. ``"SSPE-ours/pose_unit=m"``.
        runs: ((object, seed), ...) in sorted order.
        steps: (S,) the steps at which the norms were recorded (the same for every run).
        pose, triplet: (R, S) norms of the gradients of lambda_p L_p and lambda_t L_t over Phi_s's
            parameters, one row per run.
        final_pose_mm: (R,) L_p over the last 10 % of the steps, mm (the file's unit times pose_unit_mm).
        final_triplet: (R,) L_t over the last 10 % of the steps.
        lambda_p, lambda_t, margin, pose_unit_mm: the runs' loss config (equal within a row).
    """

    option: str
    runs: tuple
    steps: np.ndarray
    pose: np.ndarray
    triplet: np.ndarray
    final_pose_mm: np.ndarray
    final_triplet: np.ndarray
    lambda_p: float
    lambda_t: float
    margin: float
    pose_unit_mm: float

    @property
    def weighted_pose(self) -> np.ndarray:
        """(R,) lambda_p L_p in the loss's own unit: what the optimiser saw."""
        return self.lambda_p * self.final_pose_mm / self.pose_unit_mm

    @property
    def weighted_triplet(self) -> np.ndarray:
        """(R,) lambda_t L_t."""
        return self.lambda_t * self.final_triplet


def gradient_balance(results: Sequence[Mapping], options: Sequence[str], study: str = "head_design") -> dict:
    """The recorded gradient norms and final losses of ``options``' runs.

    Args:
        results: typed evaluation results (:func:`sspe.results.load_results_dir`); files of other studies
            or rows are ignored, and so are runs whose training recorded no gradient norms (a head
            with one of the two terms, or a file written before they were recorded).
        options: the rows wanted (``experiment.option``).
        study: ``experiment.study`` of the files.

    Returns:
        {option: :class:`Balance`} for the options that have at least one run with norms, in the
        order of ``options``.

    Raises:
        ValueError: ``results`` is not a list of typed results, or the runs of a row recorded the norms at
            different steps or trained with different loss configs.
    """
    if isinstance(results, (str, bytes, Mapping)) or not isinstance(results, Sequence):
        raise ValueError(f"expected results a list of typed results, got {type(results).__name__}")
    if isinstance(options, str) or not options:
        raise ValueError(f"expected options a non-empty list of option rows, got {options!r}")
    runs: dict = {o: {} for o in options}
    for r in as_results(results, "evaluation"):
        e = r.experiment
        option = e.get("option")
        if e.get("study") != study or option not in runs:
            continue
        training = e.get("training") if isinstance(e.get("training"), Mapping) else {}
        norms = training.get("gradient_norms_phi_s") or []
        final = training.get("final_loss") or {}
        if not norms or not all(t in final for t in TERMS):
            continue
        runs[option].setdefault((r.object, int(r.seed)), (norms, final, r.config["loss"]))
    out = {}
    for option in options:
        found = runs[option]
        if not found:
            continue
        keys = sorted(found)
        steps = [tuple(int(g["step"]) for g in found[k][0]) for k in keys]
        if len(set(steps)) != 1:
            raise ValueError(f"expected the runs of {option!r} to record the norms at the same steps, got {set(steps)}")
        losses = {(c["lambda_p"], c["lambda_t"], c["margin"], c["pose_unit_mm"]) for _, _, c in found.values()}
        if len(losses) != 1:
            raise ValueError(f"expected one loss config in the runs of {option!r}, got {sorted(losses)}")
        lambda_p, lambda_t, margin, unit = (float(x) for x in losses.pop())
        norms = {t: np.array([[float(g[t]) for g in found[k][0]] for k in keys]) for t in TERMS}  # (R, S)
        out[option] = Balance(option, tuple(keys), np.array(steps[0]), norms["pose"], norms["triplet"],
                              np.array([float(found[k][1]["pose"]) * unit for k in keys]),
                              np.array([float(found[k][1]["triplet"]) for k in keys]),
                              lambda_p, lambda_t, margin, unit)
    return out


def _floor(balance: Mapping[str, Balance]) -> float:
    """A tenth of the smallest positive norm: where a zero norm is drawn on the log axis."""
    values = np.concatenate([np.concatenate([b.pose.ravel(), b.triplet.ravel()]) for b in balance.values()])
    positive = values[values > 0]
    return float(positive.min()) / 10 if len(positive) else 1e-12


def plot_gradient_balance(balance: Mapping[str, Balance], labels: Mapping[str, str] | None = None) -> Figure:
    """Left: |grad lambda_p L_p| and |grad lambda_t L_t| on Phi_s over training (median over runs,
    thin lines: each run); right: the final lambda_p L_p and lambda_t L_t of each row (bars: mean over
    runs; dots: runs) beside lambda_t alpha, the weighted triplet term of collapsed features.

    Args:
        balance: :func:`gradient_balance`'s dict.
        labels: optional legend label per option (default: the option).

    Returns:
        The Figure (two Axes, log scales; a zero norm is drawn at a tenth of the smallest positive one).
    """
    if not isinstance(balance, Mapping) or not balance or not all(isinstance(b, Balance) for b in balance.values()):
        raise ValueError("expected a non-empty {option: Balance} dict from gradient_balance")
    labels = dict(labels or {})
    floor = _floor(balance)
    fig, (ax, bars) = panels(2, cols=1, height=3.4)
    styles = {"pose": ("-", r"$\lambda_p \mathcal{L}_p$"), "triplet": ("--", r"$\lambda_t \mathcal{L}_t$")}
    for i, (option, b) in enumerate(balance.items()):
        colour = f"C{i}"
        for term in TERMS:
            ls, name = styles[term]
            values = np.maximum(getattr(b, term), floor)  # (R, S)
            for run in values:
                ax.plot(b.steps, run, color=colour, ls=ls, lw=0.6, alpha=0.35)
            ax.plot(b.steps, np.median(values, axis=0), color=colour, ls=ls, lw=2,
                    label=f"{labels.get(option, option)}: {name}")
    ax.set_yscale("log")
    ax.set_xlabel("head-training step")
    ax.set_ylabel(r"gradient norm on $\Phi_s$")
    ax.set_title(r"$\|\nabla_{\Phi_s}\|$ of the two terms (median over runs)")
    ax.grid(alpha=0.3, which="both")
    ax.legend(fontsize=9)
    width = 0.38
    x = np.arange(len(balance))
    for j, (term, attr) in enumerate((("pose", "weighted_pose"), ("triplet", "weighted_triplet"))):
        values = [getattr(b, attr) for b in balance.values()]
        offset = (j - 0.5) * width
        bars.bar(x + offset, [float(np.mean(v)) for v in values], width, color=f"C{2 + j}", alpha=0.7,
                 label=styles[term][1] + " (final)")
        for k, v in enumerate(values):
            bars.plot(np.full(len(v), x[k] + offset), v, "k.", ms=4)
    collapsed = {b.lambda_t * b.margin for b in balance.values()}
    for level in collapsed:
        bars.axhline(level, color="0.3", ls=":", lw=1)
    bars.annotate(r"$\lambda_t \alpha$: collapsed features", (0, max(collapsed)), xycoords=("axes fraction", "data"),
                  xytext=(3, 3), textcoords="offset points", fontsize=9, color="0.3")
    bars.set_xticks(x, [labels.get(o, o) for o in balance], fontsize=9)
    bars.set_yscale("log")
    bars.set_title("final weighted terms (last 10 % of the steps)")
    bars.grid(alpha=0.3, axis="y", which="both")
    bars.legend(fontsize=9, loc="lower right")
    fig.tight_layout()
    return fig


def _ratio(b: Balance) -> np.ndarray:
    """(R,) per run: the median over the recorded steps of |grad lambda_t L_t| / |grad lambda_p L_p|
    (inf where only the pose gradient is zero; steps where both are zero are left out)."""
    both_zero = (b.pose == 0) & (b.triplet == 0)
    r = np.where(b.pose > 0, b.triplet / np.where(b.pose > 0, b.pose, 1.0), math.inf)
    r = np.where(both_zero, np.nan, r)
    return np.array([np.median(row[~np.isnan(row)]) if (~np.isnan(row)).any() else np.nan for row in r])


def balance_table(balance: Mapping[str, Balance], title: str = "The pose and triplet terms at the end of training"
                  ) -> Table:
    """One row per option: pose-loss unit, runs, final L_t and L_t / alpha, final L_p (mm), the weighted
    terms and the median ratio of the gradient norms (mean ± std over runs)."""
    if not isinstance(balance, Mapping) or not all(isinstance(b, Balance) for b in balance.values()):
        raise ValueError("expected an {option: Balance} dict from gradient_balance")
    rows = []
    for option, b in balance.items():
        ratio = _ratio(b)
        rows.append([option, f"{b.pose_unit_mm:g} mm", len(b.runs), Estimate.of(b.final_triplet, digits=3),
                     Estimate.of(b.final_triplet / b.margin, digits=2), Estimate.of(b.final_pose_mm, digits=1),
                     Estimate.of(b.weighted_pose, digits=4), Estimate.of(b.weighted_triplet, digits=4),
                     Estimate.of(ratio, digits=3) if np.all(np.isfinite(ratio)) else None])
    notes = ["Means ± std over runs (object x seed); the final losses are means over the last 10 % of the steps.",
             "L_t / alpha = 1: the value of collapsed features (every cosine 1). L_p is converted to mm; "
             "lambda_p L_p is in the loss's own unit, as the optimiser saw it.",
             "Gradient ratio: per run, the median over the recorded steps of |grad lambda_t L_t| / "
             "|grad lambda_p L_p| on Phi_s, steps where both are zero left out ('–': not finite)."]
    return Table(title, ["option", "pose-loss unit", "runs", "L_t", "L_t / alpha", "L_p (mm)", "lambda_p L_p",
                         "lambda_t L_t", "gradient ratio triplet / pose"], rows, notes)

"""Figures and tables of the results chapter (Section 3.3: Tables 1 and 2, read from result files).

The tables in the paper's layout are :func:`sspe.results.table1`, :func:`~sspe.results.table2` and
:func:`~sspe.results.claims`; this module adds what a reader wants to see beside them:

* :func:`load_study` reads one study's files (with the command that writes them when absent);
* :func:`provenance_table`: which command, commit, date and machine wrote each study's files;
* :func:`variant_recalls` / :func:`plot_variant_recalls`: object-averaged ADD(-S) recall per variant,
  one dot per seed, the paper's averages beside them;
* :func:`error_curves` / :func:`plot_error_cdf`: the whole distribution of the ADD(-S) error in
  units of the diameter (the recall is this curve read at 0.1);
* :func:`plot_visibility`: recall and the median translation error against the visible
  fraction of the object (why the occluded set is harder);
* :func:`end_to_end_table`: Study B's models, head against voting + PnP on the same vectors;
  :func:`window_table`: the same, averaged over seeds, through the pipeline and in the oracle window
  side by side; :func:`variants_table`: end-to-end models from their export records;
  :func:`plot_training_curves`: their stored loss curves.

Every function takes typed results (:func:`sspe.results.load_results_dir`) of evaluation files;
the learned head of a file is its method named like its variant, voting + PnP is ``"voting"``
(:data:`sspe.results.VOTING`).
"""

from __future__ import annotations

import os
from collections import defaultdict
from collections.abc import Mapping, Sequence
from pathlib import Path

import matplotlib.pyplot as plt
import numpy as np
from matplotlib.axes import Axes

from sspe.results import VOTING, Evaluation, Table, as_results, evaluation_window, load_results_dir, preset_label
from sspe.viz.style import WIDTH_IN, panels

__all__ = ["STUDY_COMMANDS", "load_study", "provenance_table", "variant_recalls", "plot_variant_recalls",
           "error_curves", "plot_error_cdf", "plot_visibility",
           "plot_training_curves", "end_to_end_table", "window_table", "variants_table",
           "plot_variant_curves", "BOOK_SCALES", "study_dir"]

#: The command that writes each study's files (from the repository root).
STUDY_COMMANDS = {"study_a": "make results-a", "study_b": "make results-b", "study_c": "make results-c",
                  "study_d": "make results-d", "study_a/cpu-long": "make results-a-long",
                  "head_design": "make results-design"}


#: The study scales whose folders the chapters read, in order of preference: the book's (``cpu``),
#: then CI's (``tiny``). The other scales (``cpu-long``, the sweep's ``fields-*``, ...) are read by
#: name where a chapter shows them.
BOOK_SCALES = ("cpu", "tiny")


def study_dir(root: str | os.PathLike, study: str) -> Path | None:
    """``<root>/<study>/<scale>`` for the first of :data:`BOOK_SCALES` that exists, else None."""
    for scale in BOOK_SCALES:
        folder = Path(root) / study / scale
        if folder.is_dir():
            return folder
    return None


def load_study(root: str | os.PathLike, study: str, scale: str = "cpu") -> list[dict]:
    """The evaluation files of ``<root>/<study>/<scale>/``.

    Raises:
        FileNotFoundError: the folder is absent or holds no evaluation file (the message names the
            command that writes it).
    """
    folder = Path(root) / study / scale
    hint = STUDY_COMMANDS.get(f"{study}/{scale}", STUDY_COMMANDS.get(study, "python -m sspe.experiments"))
    if not folder.is_dir():
        raise FileNotFoundError(f"no results folder {folder}; write it with `{hint}`")
    results = load_results_dir(folder, kind="evaluation")
    if not results:
        raise FileNotFoundError(f"{folder} holds no evaluation result; write them with `{hint}`")
    return results


def _check_results(results, name: str = "results") -> list[Evaluation]:
    if isinstance(results, (str, os.PathLike, Mapping)) or not isinstance(results, Sequence):
        raise ValueError(f"expected {name} a list of typed results (sspe.results.load_results_dir), "
                         f"got {type(results).__name__}")
    out = as_results(results, "evaluation")
    if not out:
        raise ValueError(f"expected {name} to hold evaluation results, got none of {len(results)}")
    return out


def provenance_table(studies: Mapping[str, Sequence]) -> Table:
    """One row per study: files, dataset, preset, seeds, commits, dates, command and machine.

    Args:
        studies: {study label: typed results (any kind)}.
    """
    if not isinstance(studies, Mapping) or not studies:
        raise ValueError("expected studies a non-empty {label: results} mapping")
    rows = []
    for label, results in studies.items():
        if not results:
            raise ValueError(f"study {label!r}: no results")
        results = as_results(results)
        prov = [r.provenance for r in results]
        commits = sorted({(p.git or {}).get("commit", "?")[:8] + ("+dirty" if (p.git or {}).get("dirty") else "")
                          for p in prov})
        dates = sorted(p.date[:16].replace("T", " ") for p in prov)
        commands = sorted({p.command for p in prov})
        cpus = sorted({str((p.hardware or {}).get("cpu_count", "?")) for p in prov})
        rows.append([label, len(results), ", ".join(sorted({r.dataset or "?" for r in results})),
                     ", ".join(sorted({preset_label(r) for r in results})),
                     ", ".join(str(s) for s in sorted({r.seed for r in results if r.seed is not None})),
                     ", ".join(commits), f"{dates[0]} – {dates[-1]}" if dates else "?",
                     " | ".join(commands), f"{'/'.join(cpus)} CPUs"])
    return Table("Where the numbers come from", ["study", "files", "dataset", "preset", "seeds", "commit(s)",
                                                 "written (UTC)", "command", "machine"], rows,
                 ["'+dirty': the working tree had uncommitted changes when the run started."])


def _methods(r: Mapping, voting: bool) -> list[str]:
    """The file's head (keyed by its variant) and, with ``voting``, ``"voting"``, where present."""
    return [k for k in (r.variant, VOTING if voting else None) if k is not None and k in r.methods]


def variant_recalls(results, split: str, variants: Sequence[str], objects: Sequence[str] | None = None) -> dict:
    """Object-averaged ADD(-S) recall per seed: {variant: {seed: recall %}} plus ``"voting"`` (voting
    on the first variant's fields), over ``objects`` (default: every object of the files)."""
    res = [r for r in _check_results(results) if r.split == split]
    if not res:
        raise ValueError(f"no results on split {split!r}")
    per: dict = defaultdict(lambda: defaultdict(dict))  # name -> seed -> object -> recall
    for r in res:
        if objects is not None and r.object not in objects:
            continue
        if r.variant in variants:
            per[r.variant][r.seed][r.object] = r.methods[r.variant].summary.add_recall
        if r.variant == variants[0] and VOTING in r.methods:
            per[VOTING][r.seed][r.object] = r.methods[VOTING].summary.add_recall
    wanted = set(objects) if objects is not None else {o for s in per.values() for d in s.values() for o in d}
    return {name: {seed: float(np.mean([d[o] for o in sorted(wanted)])) for seed, d in sorted(per[name].items())
                   if set(d) >= wanted}
            for name in [*variants, VOTING] if name in per}


def plot_variant_recalls(recalls: Mapping[str, Mapping[int, float]], paper: Mapping[str, float] | None = None,
                         ax: Axes | None = None, title: str | None = None) -> Axes:
    """Bars: mean over seeds; dots: seeds; hollow diamonds: the paper's averages (``paper``)."""
    if not recalls:
        raise ValueError("expected recalls for at least one variant")
    ax = ax or plt.subplots(figsize=(WIDTH_IN, 3.6))[1]
    names = list(recalls)
    for i, name in enumerate(names):
        values = np.array(list(recalls[name].values()), dtype=float)
        colour = "0.55" if name == VOTING else f"C{i}"
        ax.bar(i, values.mean() if len(values) else 0.0, color=colour, alpha=0.35, width=0.7)
        ax.scatter(np.full(len(values), i) + np.linspace(-0.12, 0.12, len(values)), values, color=colour,
                   zorder=3, s=18, label="our seeds" if i == 0 else None)
        if paper and name in paper:
            ax.scatter([i], [paper[name]], marker="D", facecolors="none", edgecolors="k", s=46, zorder=4,
                       label="paper (real data)" if not any(n in paper for n in names[:i]) else None)
    ax.set_xticks(range(len(names)), names, rotation=15)
    ax.set_ylabel("ADD(-S) recall at 0.1 d (%)")
    ax.set_ylim(0, 100)
    ax.grid(axis="y", alpha=0.3)
    ax.legend(loc="upper right", fontsize=9)
    if title:
        ax.set_title(title, fontsize=10)
    return ax


def error_curves(results, split: str, variants: Sequence[str], voting: bool = True) -> dict[str, np.ndarray]:
    """Pooled ADD(-S) errors in units of the diameter (inf for failures), sorted: {method: (N,)}.

    ``voting`` adds ``"voting"`` from the files of the first variant.
    """
    res = [r for r in _check_results(results) if r.split == split]
    out: dict = defaultdict(list)
    for r in res:
        if r.variant not in variants:
            continue
        for key in _methods(r, voting and r.variant == variants[0]):
            m = r.methods[key]
            d = m.summary.diameter_mm
            if not d:
                raise ValueError(f"{r.object} {r.variant}: the summary has no diameter_mm")
            out[key] += [np.inf if x.add_error_mm is None or not x.valid
                                                       else x.add_error_mm / d for x in m.per_image]
    if not out:
        raise ValueError(f"no results of {list(variants)} on split {split!r}")
    order = [v for v in variants if v in out] + [k for k in out if k not in variants]
    return {k: np.sort(np.asarray(out[k], dtype=float)) for k in order}


def plot_error_cdf(curves: Mapping[str, np.ndarray], threshold: float = 0.1, ax: Axes | None = None,
                   title: str | None = None) -> Axes:
    """Fraction of test instances with an ADD(-S) error below x (x in diameters, log scale)."""
    if not curves:
        raise ValueError("expected at least one error curve")
    ax = ax or plt.subplots(figsize=(WIDTH_IN, 3.6))[1]
    for i, (name, errs) in enumerate(curves.items()):
        errs = np.sort(np.asarray(errs, dtype=float))
        if errs.ndim != 1 or not len(errs):
            raise ValueError(f"curve {name!r}: expected a non-empty 1-D array")
        frac = np.arange(1, len(errs) + 1) / len(errs) * 100
        finite = np.isfinite(errs)
        ax.step(np.clip(errs[finite], 1e-3, None), frac[finite], where="post", label=name,
                color="0.3" if name == VOTING else f"C{i}", lw=2 if name == VOTING else 1.4,
                ls="--" if name == VOTING else "-")
    ax.axvline(threshold, color="k", lw=0.8, ls=":")
    ax.text(threshold, 2, f" {threshold:g} d", fontsize=9)
    ax.set_xscale("log")
    ax.set_xlim(5e-3, 5)
    ax.set_ylim(0, 100)
    ax.set_xlabel("ADD(-S) error / object diameter")
    ax.set_ylabel("instances below (%)")
    ax.grid(alpha=0.3, which="both")
    ax.legend(fontsize=9, loc="upper left")
    if title:
        ax.set_title(title, fontsize=10)
    return ax


def plot_visibility(study, methods: Sequence[str] | None = None, title: str | None = None):
    """Recall and the median translation error against the visible fraction, one line per method,
    from a visibility study file (:mod:`sspe.experiments.visibility`); the records per bin as grey
    bars behind the recall. Voting is dashed grey.

    Args:
        study: the study file (typed, :func:`sspe.results.load_results`) or its payload dict.
        methods: the methods drawn, in this order (default all in the file).

    Returns:
        The figure (two panels stacked: recall, median translation error in % of the diameter, log scale).
    """
    p = study.payload if hasattr(study, "payload") else study.get("payload") if isinstance(study, Mapping) else None
    if not isinstance(p, Mapping) or "bins" not in p or "edges" not in p:
        raise ValueError("expected a visibility study file (python -m sspe.experiments.visibility)")
    names = list(p["bins"]) if methods is None else list(methods)
    missing = [m for m in names if m not in p["bins"]]
    if missing:
        raise ValueError(f"methods {missing} are not in the visibility file; it has {sorted(p['bins'])}")
    edges = np.asarray(p["edges"], dtype=float)
    centres = (edges[:-1] + edges[1:]) / 2
    fig, (top, bottom) = plt.subplots(2, 1, figsize=(WIDTH_IN, 5.6), sharex=True)
    counts = [b["n"] for b in p["bins"][names[0]]]
    twin = top.twinx()
    twin.bar(centres, counts, width=np.diff(edges) * 0.9, color="0.9", zorder=0)
    twin.set_ylabel("records per bin", color="0.5")
    top.set_zorder(twin.get_zorder() + 1)
    top.patch.set_visible(False)
    for i, name in enumerate(names):
        bins = p["bins"][name]
        style_kw = dict(color="0.3", ls="--") if name == VOTING else dict(color=f"C{i % 10}", ls="-")
        recall = [np.nan if b["recall"] is None else b["recall"] for b in bins]
        trans = [np.nan if b["median_trans_pct"] is None else b["median_trans_pct"] for b in bins]
        top.plot(centres, recall, marker="o", label=name, **style_kw)
        bottom.plot(centres, trans, marker="o", **style_kw)
    top.set_ylabel("ADD(-S) recall (%)")
    top.set_ylim(0, 100)
    top.grid(alpha=0.3)
    if any(b["median_trans_pct"] for name in names for b in p["bins"][name]):
        bottom.set_yscale("log")
    else:
        bottom.text(0.5, 0.5, "no translation errors recorded", transform=bottom.transAxes, ha="center",
                    color="0.5")
    bottom.set_ylabel("median translation\nerror (% of d)")
    bottom.set_xlabel("visible fraction of the object (visib_fract)")
    bottom.set_xlim(edges[0], edges[-1])
    bottom.grid(alpha=0.3, which="both")
    fig.legend(*top.get_legend_handles_labels(), loc="lower center", ncol=3, fontsize=9, frameon=False)
    if title:
        top.set_title(title, fontsize=10)
    fig.tight_layout(rect=(0, 0.12, 1, 1))
    return fig


def plot_training_curves(curves: Sequence, terms: Sequence[str] = ("seg", "vector", "pose"),
                         figsize: tuple | None = None):
    """Study B's stored loss curves (``study == "training_curve"`` files), one panel per term, one
    line per model (log scale).

    Returns:
        The matplotlib Figure.
    """
    curves = [c for c in as_results(curves, "study") if c.study == "training_curve"]
    if not curves:
        raise ValueError("expected at least one training-curve result (study 'training_curve')")
    if not terms:
        raise ValueError("expected at least one loss term")
    if figsize is None:
        fig, axes = panels(len(terms), cols=2, height=2.9)
    else:
        fig, grid = plt.subplots(1, len(terms), figsize=figsize, squeeze=False)
        axes = list(grid[0])
    for ax, term in zip(axes, terms):
        for i, c in enumerate(sorted(curves, key=lambda c: (c.object, c.variant))):
            if term in c.payload:
                ax.plot(c.payload["step"], c.payload[term], color=f"C{i}", lw=1.2,
                        label=f"{c.variant} {c.object}")
        ax.set_yscale("log")
        ax.set_title({"seg": "segmentation (CE)", "vector": "vectors (L1)", "pose": "pose (m)",
                      "triplet": "triplet", "total": "total"}.get(term, term), fontsize=10)
        ax.set_xlabel("optimiser step")
        ax.grid(alpha=0.3, which="both")
    axes[0].set_ylabel(f"loss (mean of {curves[0].payload.get('every', 1)} steps)")
    axes[-1].legend(fontsize=9)
    fig.tight_layout()
    return fig


def end_to_end_table(results) -> Table:
    """Study B: per (object, variant, split, seed) the head's and voting's recall and errors, and the cost."""
    def pair(a, b, fmt="{:.1f}"):
        return " / ".join("–" if v is None else fmt.format(v) for v in (a, b))

    rows = []
    for r in sorted(_check_results(results), key=lambda r: (r.object, r.variant, r.split, r.seed)):
        head, vote = r.methods[r.variant].summary, r.methods[VOTING].summary
        train = r.experiment.get("training", {})
        wall = train.get("wall_time_s")
        rows.append([r.object, r.variant, r.split, r.seed, head.add_recall, vote.add_recall,
                     pair(head.mean_rot_err_deg, vote.mean_rot_err_deg),
                     pair(head.n_invalid, head.n_images, "{:d}"), None if wall is None else wall / 60])
    return Table("End to end (Study B): the learned head against voting + PnP on the same network's vectors",
                 ["object", "variant", "split", "seed", "head ADD(-S) %", "voting ADD(-S) %",
                  "rot. err. head / voting (deg)", "empty masks / instances", "training (min)"], rows,
                 ["Both methods read the same predicted mask and vectors of one network; an image whose "
                  "predicted mask is empty is a failure of both.", "Mean rotation errors over valid images."])


def window_table(results, split: str) -> Table:
    """Study B on one split: per (object, variant), the head's and voting's ADD(-S) recall averaged
    over seeds, through the test pipeline (the first pass's window) and in the oracle window (cut
    around the true mask), with the range over seeds in brackets when there are several.

    Raises:
        ValueError: no evaluation of ``split`` among ``results``.
    """
    cells: dict = defaultdict(lambda: defaultdict(dict))  # (object, variant) -> (window, method) -> {seed: recall}
    for r in _check_results(results):
        if r.split != split:
            continue
        for method in (r.variant, VOTING):
            key = (evaluation_window(r), "head" if method == r.variant else "voting")
            cells[(r.object, r.variant)][key][r.seed] = r.methods[method].summary.add_recall
    if not cells:
        raise ValueError(f"expected evaluations of split {split!r}, got none")

    def cell(values: Mapping) -> str | None:
        if not values:
            return None
        v = np.array([values[k] for k in sorted(values)])
        return f"{v.mean():.1f}" + (f" [{v.min():.0f}–{v.max():.0f}]" if len(v) > 1 else "")

    rows = []
    for (obj, variant), by in sorted(cells.items()):
        seeds = sorted({s for values in by.values() for s in values})
        rows.append([obj, variant, len(seeds)] + [cell(by.get((w, m), {})) for w in ("pred", "gt")
                                                  for m in ("head", "voting")])
    return Table(f"End to end on {split}: ADD(-S) recall (%), mean over seeds [range]",
                 ["object", "variant", "seeds", "head", "voting", "head, oracle window", "voting, oracle window"],
                 rows, ["head and voting read the same network's predicted mask and vectors; the oracle window "
                        "is cut around the true mask (as a perfect detector would), so it leaves the first "
                        "pass out of the comparison."])


def variants_table(records: Sequence[Mapping]) -> Table:
    """End-to-end models trained with one recipe, side by side from their export records
    (:mod:`sspe.export`): per variant and split, the learned head's and voting's ADD(-S) recall
    through the test pipeline and in the oracle window, the field's angle and the mask IoU.

    Raises:
        ValueError: a record without the metrics of an export.
    """
    rows = []
    for rec in records:
        metrics = rec.get("metrics") if isinstance(rec, Mapping) else None
        if not isinstance(metrics, Mapping) or "all_test_lm" not in metrics:
            raise ValueError("expected export records (sspe.export) with metrics['all_test_lm']")
        for split in ("test_lm", "test_lmo"):
            m = metrics.get(f"all_{split}")
            if not m:
                continue
            oracle = m.get("oracle_window", {})
            rows.append([rec["variant"], split, m["n_images"], m["head_add_recall"], m["add_recall"],
                         oracle.get("head_add_recall"), oracle.get("add_recall"), m["angle_deg"], m["mask_iou"],
                         f"{rec['step']} / {rec['training']['total_steps']}"])
    return Table("End to end with one recipe: the variants' own networks, every test instance",
                 ["variant", "split", "instances", "head ADD(-S) %", "voting ADD(-S) %",
                  "head, oracle window %", "voting, oracle window %", "vector angle (deg)", "mask IoU",
                  "trained steps"], rows,
                 ["Each variant's network trained end to end with the same recipe and seed; head and voting read "
                  "its predicted mask and vectors. Oracle window: the second pass's window cut around the true "
                  "mask. Vector angle: median angular error of the predicted vectors on the true mask."])


def plot_variant_curves(records: Sequence[Mapping]) -> plt.Figure:
    """The learning curves of end-to-end networks of several variants (their export records'
    ``curve``), in the oracle window, which does not depend on the first pass's test-time settings:
    the median vector angle and the head's ADD(-S) recall on the curve's images against the step.

    Raises:
        ValueError: a record without a curve.
    """
    fig, (ax_angle, ax_head) = panels(2, cols=2, height=3.2)
    for rec in records:
        curve = rec.get("curve") if isinstance(rec, Mapping) else None
        if not curve:
            raise ValueError("expected export records (sspe.export) with a learning curve")
        points = [p for p in curve if isinstance(p.get("oracle_window"), Mapping)]
        steps = [p["step"] for p in points]
        angle = [p["oracle_window"]["angle_deg"] for p in points]
        head = [p["oracle_window"]["head_add_recall"] for p in points]
        ax_angle.plot(steps, [np.nan if a is None else a for a in angle], marker=".", label=rec["variant"])
        ax_head.plot(steps, head, marker=".", label=rec["variant"])
    n = records[0]["curve"][-1].get("n_images", "?")
    ax_angle.set(xlabel="optimiser step", ylabel="median vector angle (deg)", yscale="log",
                 title="the field, in the oracle window")
    ax_head.set(xlabel="optimiser step", ylabel="head ADD(-S) recall (%)",
                title=f"the head, oracle window ({n} images)")
    for ax in (ax_angle, ax_head):
        ax.grid(alpha=0.3)
    ax_head.legend(fontsize=9)
    fig.tight_layout()
    return fig
